// Photometric pose refinement (pose_refinement.h) against ground truth: SO(3) exponential and left
// Jacobian against finite differences; the end-to-end d(loss)/d(keyframe pose) of camera rays ->
// field -> compositing -> colour loss -> input gradients -> ray gradients -> pose chain against
// central differences on a tiny field; and on a synthetic scene with known poses, keyframes given
// perturbed poses converge towards the truth with refinement on and stay put with it off. The
// kernels come from the gpu_cpu plugin through the host's registry (skipped while it is not built).
#include <gtest/gtest.h>

#include <unistd.h>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <memory>
#include <random>
#include <sstream>

#include "nerf_engine.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/versioned_compute.h"
#include "orbeez/sdk/orbeez_sdk.h"
#include "color_extrinsic.h"
#include "keyframe_exposure.h"
#include "pose_refinement.h"
#include "ray_frames.h"
#include "test_host.h"

namespace {
using namespace orbeez::sdk;
using namespace orbeez::nerf;
using Vector6d = Eigen::Matrix<double, 6, 1>;

constexpr double kPi = 3.14159265358979323846;
constexpr double kPriorWeight = 10.0;

TEST(PoseRefinementMath, So3ExpAndLeftJacobianMatchFiniteDifferences) {
  const Eigen::Vector3d phi(0.3, -0.2, 0.5);
  // Exp is a rotation about phi by |phi|.
  const Eigen::Matrix3d R = so3_exp(phi);
  EXPECT_NEAR((R * R.transpose() - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
  EXPECT_NEAR((R * phi - phi).norm(), 0.0, 1e-12);
  EXPECT_NEAR(std::acos((R.trace() - 1) / 2), phi.norm(), 1e-12);
  // Exp(phi + delta) = Exp(J_l(phi) delta) Exp(phi) to first order.
  const Eigen::Matrix3d J = so3_left_jacobian(phi);
  for (int a = 0; a < 3; ++a) {
    Eigen::Vector3d delta = Eigen::Vector3d::Zero();
    delta[a] = 1e-6;
    const Eigen::Matrix3d lhs = so3_exp(phi + delta) * R.transpose();  // ~ I + [J delta]x
    const Eigen::Vector3d w((lhs(2, 1) - lhs(1, 2)) / 2, (lhs(0, 2) - lhs(2, 0)) / 2, (lhs(1, 0) - lhs(0, 1)) / 2);
    EXPECT_NEAR((w / 1e-6 - J.col(a)).norm(), 0.0, 1e-5) << "column " << a;
  }
  // Small angles: the series branch agrees with the closed form.
  const Eigen::Vector3d tiny(2e-7, -1e-7, 3e-7);
  EXPECT_NEAR((so3_left_jacobian(tiny) - Eigen::Matrix3d::Identity()).norm(), 0.5 * std::sqrt(2.0) * tiny.norm(), 1e-12);
  // A zero delta gives the base pose bit for bit (refinement off reproduces the unrefined map).
  PoseRefiner refiner;
  refiner.resize(2);
  const SE3 base(Eigen::Quaterniond(0.9, 0.1, -0.3, 0.2), Eigen::Vector3d(0.5, -1, 2));
  const SE3 same = refiner.refined(1, base);
  EXPECT_EQ(same.translation(), base.translation());
  EXPECT_EQ(same.rotation().coeffs(), base.rotation().coeffs());
}

// The prior towards the front end's pose (PoseRefinementOptions::prior_*_weight): its gradient is
// that of L = mean over the step's rays of 1/2 (w_t |tau_k(r)|^2 + w_r |phi_k(r)|^2), checked by
// central differences of L as written; weights 0 leave the gradient exactly the data term's.
TEST(PoseRefinementMath, PriorGradientIsTheRayMeanOfTheWeightedCorrection) {
  PoseRefinementOptions o;
  o.enabled = true;
  o.prior_translation_weight = 40.0;
  o.prior_rotation_weight = 7.0;
  // Rays: keyframe 0 twice, keyframe 2 three times, one ray of no keyframe; keyframe 1 none.
  const std::vector<std::uint32_t> ray_record = {0, 2, 2, ~0u, 0, 2};
  const std::size_t N = ray_record.size();
  const std::vector<float> zeros(3 * N, 0.0f), dirs = [&] {
    std::vector<float> d(3 * N, 0.0f);
    for (std::size_t i = 0; i < N; ++i) d[3 * i + 2] = 1.0f;
    return d;
  }();
  const std::vector<Eigen::Vector3d> tau = {{0.01, -0.02, 0.005}, {0.03, 0.0, 0.0}, {-0.004, 0.008, 0.02}};
  const std::vector<Eigen::Vector3d> phi = {{0.002, 0.01, -0.004}, {0.0, 0.05, 0.0}, {-0.007, 0.0, 0.003}};
  const auto prior_loss = [&](std::size_t k, const Vector6d& x) {
    double L = 0;
    for (const std::uint32_t r : ray_record) {
      if (r >= tau.size()) continue;
      const Eigen::Vector3d t = r == k ? Eigen::Vector3d(x.head<3>()) : tau[r];
      const Eigen::Vector3d p = r == k ? Eigen::Vector3d(x.tail<3>()) : phi[r];
      L += 0.5 * (o.prior_translation_weight * t.squaredNorm() + o.prior_rotation_weight * p.squaredNorm());
    }
    return L / static_cast<double>(N);
  };
  PoseRefiner refiner(o);
  refiner.resize(3);
  for (std::size_t k = 0; k < 3; ++k) refiner.set_delta(k, tau[k], phi[k]);
  refiner.accumulate(ray_record, dirs, zeros, zeros, 0.4);  // zero data gradients: the prior alone
  for (std::size_t k = 0; k < 3; ++k) {
    Vector6d x0;
    x0 << tau[k], phi[k];
    Vector6d numeric;
    for (int i = 0; i < 6; ++i) {
      Vector6d hi = x0, lo = x0;
      hi[i] += 1e-6;
      lo[i] -= 1e-6;
      numeric[i] = (prior_loss(k, hi) - prior_loss(k, lo)) / 2e-6;
    }
    EXPECT_NEAR((refiner.delta(k).gradient - numeric).norm(), 0.0, 1e-8 * (1.0 + numeric.norm())) << "keyframe " << k;
  }
  EXPECT_TRUE(refiner.delta(1).gradient.isZero(0.0));  // no rays on it this step: no prior term either
  EXPECT_NEAR(refiner.delta(0).gradient[0], 2.0 / 6.0 * 40.0 * 0.01, 1e-12);  // (n_k / N) w_t tau
  // Off: accumulate adds nothing.
  PoseRefiner plain;
  plain.resize(3);
  for (std::size_t k = 0; k < 3; ++k) plain.set_delta(k, tau[k], phi[k]);
  plain.accumulate(ray_record, dirs, zeros, zeros, 0.4);
  for (std::size_t k = 0; k < 3; ++k) EXPECT_TRUE(plain.delta(k).gradient.isZero(0.0));
}

// ---------------------------------------------------------------------------------------------
// The gpu_cpu backend through the registry.

struct LoadedBackend {
  std::unique_ptr<orbeez::Registry> registry;
  std::unique_ptr<orbeez::test::TestHost> host;
  orbeez::PluginPtr<ComputeBackend> backend;
  std::string why;
};

ParamValue default_value(ParamType type, const std::string& text) {
  switch (type) {
    case ParamType::boolean: return text == "true";
    case ParamType::integer: return static_cast<std::int64_t>(std::stoll(text));
    case ParamType::real: return std::stod(text);
    case ParamType::string: return text;
    case ParamType::real_list: return std::vector<double>{};
  }
  return text;
}

LoadedBackend load_gpu_cpu() {
  LoadedBackend b;
  try {
    b.registry = std::make_unique<orbeez::Registry>(std::vector<std::string>{NERF_TEST_PLUGIN_DIR});
    const orbeez::PluginInfo* info = b.registry->find("gpu_cpu");
    if (!info) {
      b.why = "the gpu_cpu plugin is not built (" NERF_TEST_PLUGIN_DIR "/orbeez_gpu_cpu.so); build target gpu_cpu";
      return b;
    }
    ParamSet params;
    for (const auto& p : info->params) params.set(p.name, default_value(p.type, p.default_value));
    b.host = std::make_unique<orbeez::test::TestHost>();
    b.backend = b.registry->create_compute("gpu_cpu");
    const Status s = b.backend->configure(params, *b.host);
    if (!s.is_ok() || !b.backend->start().is_ok()) {
      b.why = "gpu_cpu configure/start: " + s.to_string();
      b.backend.reset();
    }
  } catch (const std::exception& e) {
    b.why = std::string("gpu_cpu could not be loaded: ") + e.what();
    b.backend.reset();
  }
  return b;
}

#define REQUIRE_GPU_CPU(var)          \
  LoadedBackend var = load_gpu_cpu(); \
  if (!var.backend) GTEST_SKIP() << var.why

#define ASSERT_OK(expr)                          \
  do {                                           \
    const ::orbeez::sdk::Status s_ = (expr);     \
    ASSERT_TRUE(s_.is_ok()) << s_.to_string();   \
  } while (false)

FieldConfig tiny_field() {
  FieldConfig c;
  c.grid.levels = 8;
  c.grid.log2_table_size = 15;
  c.grid.base_resolution = 8;
  c.grid.per_level_scale = std::exp(std::log(256.0 / 8.0) / 7.0);
  c.density_hidden = c.color_hidden = 32;
  return c;
}

// The kernels of the pose-gradient chain on a random tiny field: camera rays of a pose -> samples
// at fixed distances t_i along each ray (as the contract's ray_gradients assumes) -> field ->
// compositing -> colour loss, and with gradients the backward pass to dL/do, dL/dd per ray.
class GradientChain {
 public:
  explicit GradientChain(ComputeBackend& be) : be_(be) {
    // Coarse levels (4 .. 24 cells): the random field's kinks (cell faces, ReLUs) are far apart
    // compared with the difference step, so central differences are meaningful.
    field_ = tiny_field();
    field_.grid.base_resolution = 4;
    field_.grid.per_level_scale = std::exp(std::log(24.0 / 4.0) / 7.0);
    const FieldLayout layout = field_layout(field_);
    std::mt19937 rng(5);
    std::uniform_real_distribution<float> u(-1.0f, 1.0f);
    std::vector<float> params(layout.total);
    for (std::uint64_t i = 0; i < layout.hash_count; ++i) params[i] = 0.5f * u(rng);
    for (std::uint64_t i = layout.hash_count; i < layout.total; ++i) params[i] = 0.4f * u(rng);
    camera.width = 24;
    camera.height = 16;
    camera.fx = camera.fy = 20.0;
    camera.cx = 11.5;
    camera.cy = 7.5;
    w2f.scale = 0.4;  // field units per metre: the chain's scale is not 1
    w2f.offset = Eigen::Vector3d(0.5, 0.5, 0.5);
    rays = static_cast<std::uint32_t>(camera.width * camera.height);
    S_ = rays * kPerRay;
    std::vector<float> target(4 * rays);
    for (auto& x : target) x = 0.5f + 0.5f * u(rng);
    p_ = alloc(layout.total * 4), origins_ = alloc(rays * 12), dirs_ = alloc(rays * 12);
    pos_ = alloc(S_ * 12), sdir_ = alloc(S_ * 12), t_ = alloc(S_ * 4), dt_ = alloc(S_ * 4), ranges_ = alloc(rays * 8);
    sigma_ = alloc(S_ * 4), rgb_ = alloc(S_ * 12), ray_rgb_ = alloc(rays * 12), tgt_ = alloc(rays * 16);
    d_ray_ = alloc(rays * 12), g_sigma_ = alloc(S_ * 4), g_rgb_ = alloc(S_ * 12), gp_ = alloc(S_ * 12),
    gd_ = alloc(S_ * 12), go_ray_ = alloc(rays * 12), gd_ray_ = alloc(rays * 12);
    EXPECT_TRUE(be_.upload(p_, 0, params.data(), params.size() * 4).is_ok());
    EXPECT_TRUE(be_.upload(tgt_, 0, target.data(), target.size() * 4).is_ok());
    tv_.resize(S_);
    std::vector<float> dtv(S_, 0.8f / kPerRay);
    std::vector<std::uint32_t> rv(2 * rays);
    for (std::uint32_t r = 0; r < rays; ++r) {
      rv[2 * r] = r * kPerRay;
      rv[2 * r + 1] = kPerRay;
      for (std::uint32_t i = 0; i < kPerRay; ++i) tv_[r * kPerRay + i] = 0.15f + dtv[0] * (static_cast<float>(i) + 0.5f);
    }
    EXPECT_TRUE(be_.upload(t_, 0, tv_.data(), S_ * 4).is_ok());
    EXPECT_TRUE(be_.upload(dt_, 0, dtv.data(), S_ * 4).is_ok());
    EXPECT_TRUE(be_.upload(ranges_, 0, rv.data(), rv.size() * 4).is_ok());
    EXPECT_TRUE(be_.create_workspace(ws_).is_ok());
    composite_.background[0] = composite_.background[1] = composite_.background[2] = 1.0f;
    composite_.min_transmittance = 0.0f;  // smooth in the inputs
  }
  ~GradientChain() { EXPECT_TRUE(be_.release_workspace(ws_).is_ok()); }

  // Loss of the camera at `pose`; with `grads`, also each ray's field-space direction and dL/do,
  // dL/dd (rays x 3).
  struct RayGrads {
    std::vector<float> d, go, gd;
  };
  double loss(const SE3& pose, RayGrads* grads) {
    const RayFrame frame = make_ray_frame(camera, pose, w2f);
    EXPECT_TRUE(be_.camera_rays(frame, 0, rays, RayBatch{origins_, dirs_, rays}).is_ok());
    std::vector<float> o(3 * rays), d(3 * rays), x(3 * S_), xd(3 * S_);
    EXPECT_TRUE(be_.download(origins_, 0, o.data(), o.size() * 4).is_ok());
    EXPECT_TRUE(be_.download(dirs_, 0, d.data(), d.size() * 4).is_ok());
    for (std::uint32_t r = 0; r < rays; ++r)
      for (std::uint32_t i = r * kPerRay; i < (r + 1) * kPerRay; ++i)
        for (int k = 0; k < 3; ++k) {
          x[3 * i + k] = o[3 * r + k] + tv_[i] * d[3 * r + k];
          xd[3 * i + k] = d[3 * r + k];
        }
    EXPECT_TRUE(be_.upload(pos_, 0, x.data(), x.size() * 4).is_ok());
    EXPECT_TRUE(be_.upload(sdir_, 0, xd.data(), xd.size() * 4).is_ok());
    const SampleBatch samples{pos_, sdir_, t_, dt_, ranges_, S_};
    const FieldQuery query{pos_, sdir_, S_, false};
    EXPECT_TRUE(be_.field_forward(field_, p_, query, FieldOutput{sigma_, rgb_}, ws_).is_ok());
    EXPECT_TRUE(
        be_.composite_forward(composite_, samples, rays, sigma_, rgb_, CompositeOutput{ray_rgb_, {}, {}, {}}).is_ok());
    double loss = 0;
    EXPECT_TRUE(be_.color_loss(LossConfig{}, ray_rgb_, tgt_, rays, d_ray_, loss).is_ok());
    if (grads) {
      EXPECT_TRUE(be_.composite_backward(composite_, samples, rays, sigma_, rgb_, CompositeOutput{ray_rgb_, {}, {}, {}},
                                         d_ray_, BufferHandle{}, g_sigma_, g_rgb_)
                      .is_ok());
      EXPECT_TRUE(be_.field_backward_inputs(field_, p_, query, g_sigma_, g_rgb_, ws_, BufferHandle{},
                                            FieldInputGradients{gp_, gd_})
                      .is_ok());
      EXPECT_TRUE(be_.ray_gradients(samples, rays, gp_, gd_, RayGradients{go_ray_, gd_ray_}).is_ok());
      grads->d = d;
      grads->go.resize(3 * rays);
      grads->gd.resize(3 * rays);
      EXPECT_TRUE(be_.download(go_ray_, 0, grads->go.data(), grads->go.size() * 4).is_ok());
      EXPECT_TRUE(be_.download(gd_ray_, 0, grads->gd.data(), grads->gd.size() * 4).is_ok());
    }
    return loss;
  }

  Camera camera;
  WorldToField w2f;
  std::uint32_t rays = 0;

 private:
  static constexpr std::uint32_t kPerRay = 24;
  BufferHandle alloc(std::size_t bytes) {
    BufferHandle h;
    EXPECT_TRUE(be_.alloc(bytes, h).is_ok());
    return h;
  }
  ComputeBackend& be_;
  FieldConfig field_;
  std::uint32_t S_ = 0;
  std::vector<float> tv_;
  BufferHandle p_, origins_, dirs_, pos_, sdir_, t_, dt_, ranges_, sigma_, rgb_, ray_rgb_, tgt_, d_ray_, g_sigma_, g_rgb_,
      gp_, gd_, go_ray_, gd_ray_;
  WorkspaceHandle ws_;
  CompositeConfig composite_;
};

// Central differences of `loss` in the 6 parameters (3 translations, 3 rotations) around x0.
template <typename Loss>
Vector6d central_differences(const Loss& loss, const Vector6d& x0) {
  Vector6d numeric;
  for (int k = 0; k < 6; ++k) {
    const double h = 5e-5;  // metres / radians: above fp32 noise, far below the finest cell (4 cm)
    Vector6d plus = x0, minus = x0;
    plus[k] += h;
    minus[k] -= h;
    numeric[k] = (loss(plus) - loss(minus)) / (2 * h);
  }
  return numeric;
}

// d(colour loss)/d(keyframe pose correction) through every kernel of the chain, against central
// differences of the same loss, on a random tiny field and a camera with a non-trivial pose.
TEST(PoseRefinementBackend, PoseGradientMatchesCentralDifferences) {
  REQUIRE_GPU_CPU(b);
  GradientChain chain(*b.backend);
  const SE3 base(Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d(0.2, 1, 0.1).normalized())),
                 Eigen::Vector3d(-0.4, 0.1, -1.1));
  // Loss at a pose correction x = (tau, phi); with `gradient`, also the analytic dL/d(tau, phi).
  auto loss_at = [&](const Vector6d& x, Vector6d* gradient) {
    const Eigen::Vector3d tau = x.head<3>(), phi = x.tail<3>();
    GradientChain::RayGrads g;
    const double loss = chain.loss(apply_pose_delta(base, tau, phi), gradient ? &g : nullptr);
    if (gradient) {
      PoseRefiner refiner;
      refiner.resize(1);
      refiner.set_delta(0, tau, phi);
      refiner.accumulate(std::vector<std::uint32_t>(chain.rays, 0u), g.d, g.go, g.gd, chain.w2f.scale);
      *gradient = refiner.delta(0).gradient;
    }
    return loss;
  };
  // At a non-zero correction, so the left Jacobian matters.
  Vector6d x0;
  x0 << 0.01, -0.02, 0.015, 0.02, 0.05, -0.03;
  Vector6d analytic;
  const double loss0 = loss_at(x0, &analytic);
  ASSERT_TRUE(std::isfinite(loss0));
  ASSERT_GT(analytic.norm(), 1e-4);
  const Vector6d numeric = central_differences([&](const Vector6d& x) { return loss_at(x, nullptr); }, x0);
  std::cout << "[ pose grad] analytic " << analytic.transpose() << "\n[ pose grad] numeric  " << numeric.transpose()
            << "\n";
  for (int k = 0; k < 6; ++k) EXPECT_NEAR(analytic[k], numeric[k], 0.03 * numeric.norm()) << "component " << k;
  EXPECT_GT(analytic.dot(numeric), 0.995 * analytic.norm() * numeric.norm());
}

// d(colour loss)/d(colour extrinsic) (color_extrinsic.h): the camera rendered is the depth pose
// times T_depth_color = (Exp(phi), tau), at a non-zero extrinsic and a rotated depth pose (so both
// the R_wd^T and the J_l in the chain matter), against central differences; and the keyframe
// gradient of pose refinement at that non-zero extrinsic, whose rotation also swings the colour
// camera's centre about the depth camera's (the lever term of PoseRefiner::accumulate).
TEST(ColorExtrinsicBackend, ExtrinsicAndLeverGradientsMatchCentralDifferences) {
  REQUIRE_GPU_CPU(b);
  GradientChain chain(*b.backend);
  const SE3 depth_pose(Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(-0.3, 1, 0.4).normalized())),
                       Eigen::Vector3d(-0.3, 0.2, -1.0));
  auto extrinsic_loss = [&](const Vector6d& x, Vector6d* gradient) {
    ColorExtrinsic extrinsic;
    extrinsic.set(x.head<3>(), x.tail<3>());
    GradientChain::RayGrads g;
    const double loss = chain.loss(extrinsic.color_pose(depth_pose), gradient ? &g : nullptr);
    if (gradient) {
      extrinsic.accumulate(std::vector<std::uint32_t>(chain.rays, 0u), {depth_pose.rotation_matrix()}, g.d, g.go, g.gd,
                           chain.w2f.scale);
      *gradient = extrinsic.gradient();
    }
    return loss;
  };
  Vector6d e0;
  e0 << 0.03, -0.01, 0.02, 0.04, -0.06, 0.03;  // 3.7 cm, 4.3 degrees: a Kinect-sized offset
  Vector6d analytic;
  ASSERT_TRUE(std::isfinite(extrinsic_loss(e0, &analytic)));
  ASSERT_GT(analytic.norm(), 1e-4);
  Vector6d numeric = central_differences([&](const Vector6d& x) { return extrinsic_loss(x, nullptr); }, e0);
  std::cout << "[ rig grad ] analytic " << analytic.transpose() << "\n[ rig grad ] numeric  " << numeric.transpose()
            << "\n";
  for (int k = 0; k < 6; ++k) EXPECT_NEAR(analytic[k], numeric[k], 0.03 * numeric.norm()) << "component " << k;
  EXPECT_GT(analytic.dot(numeric), 0.995 * analytic.norm() * numeric.norm());

  // Keyframe correction (tau_k, phi_k) of the depth pose with the colour camera 15 cm from it (a
  // long lever, so the term is well above the differences' noise; at 3.7 cm it is ~2 %).
  ColorExtrinsic rig;
  rig.set(4.0 * e0.head<3>(), e0.tail<3>());
  auto keyframe_loss = [&](const Vector6d& x, Vector6d* gradient) {
    const SE3 depth = apply_pose_delta(depth_pose, x.head<3>(), x.tail<3>());
    GradientChain::RayGrads g;
    const double loss = chain.loss(rig.color_pose(depth), gradient ? &g : nullptr);
    if (gradient) {
      PoseRefiner refiner;
      refiner.resize(1);
      refiner.set_delta(0, x.head<3>(), x.tail<3>());
      refiner.accumulate(std::vector<std::uint32_t>(chain.rays, 0u), g.d, g.go, g.gd, chain.w2f.scale,
                         {Eigen::Vector3d(depth.rotation_matrix() * rig.tau())});
      *gradient = refiner.delta(0).gradient;
    }
    return loss;
  };
  Vector6d k0;
  k0 << 0.01, -0.02, 0.015, 0.02, 0.05, -0.03;
  ASSERT_TRUE(std::isfinite(keyframe_loss(k0, &analytic)));
  numeric = central_differences([&](const Vector6d& x) { return keyframe_loss(x, nullptr); }, k0);
  std::cout << "[ lever    ] analytic " << analytic.transpose() << "\n[ lever    ] numeric  " << numeric.transpose()
            << "\n";
  for (int k = 0; k < 6; ++k) EXPECT_NEAR(analytic[k], numeric[k], 0.03 * numeric.norm()) << "component " << k;
  EXPECT_GT(analytic.dot(numeric), 0.995 * analytic.norm() * numeric.norm());
  // Without the lever term the keyframe's rotation gradient misses the centre's swing.
  {
    const SE3 depth = apply_pose_delta(depth_pose, k0.head<3>(), k0.tail<3>());
    GradientChain::RayGrads g;
    chain.loss(rig.color_pose(depth), &g);
    PoseRefiner refiner;
    refiner.resize(1);
    refiner.set_delta(0, k0.head<3>(), k0.tail<3>());
    refiner.accumulate(std::vector<std::uint32_t>(chain.rays, 0u), g.d, g.go, g.gd, chain.w2f.scale);
    const double miss = (refiner.delta(0).gradient - numeric).lpNorm<Eigen::Infinity>() / numeric.norm();
    std::cout << "[ lever    ] without the lever term: largest component error " << miss << " of the norm\n";
    EXPECT_GT(miss, 0.05);
  }
  // Zero extrinsic: the colour pose is the depth pose bit for bit (the option off changes nothing).
  const ColorExtrinsic off;
  const SE3 same = off.color_pose(depth_pose);
  EXPECT_EQ(same.translation(), depth_pose.translation());
  EXPECT_EQ(same.rotation().coeffs(), depth_pose.rotation().coeffs());
}

// ---------------------------------------------------------------------------------------------
// Convergence on a synthetic scene with known poses.

// Two textured planes (a floor-like plane z = 2 m and a slanted one) seen by a ring of cameras
// looking at them: depth varies across each image, so rotations and translations of a camera
// change the image differently, and the test knows every pixel's colour exactly.
struct TwoPlaneScene {
  Camera camera;
  TwoPlaneScene() {
    camera.width = 64;
    camera.height = 48;
    camera.fx = camera.fy = 52.0;
    camera.cx = 31.5;
    camera.cy = 23.5;
  }
  // Spatial frequencies times `detail` (1: ~30 px periods at 64x48; higher makes small camera
  // offsets visible in the colours).
  double detail = 1.0;
  Eigen::Vector3d texture(double x, double y, double z) const {
    const double f = detail;
    return Eigen::Vector3d(0.5 + 0.35 * std::sin(f * (5.0 * x + 1.3 * z)), 0.5 + 0.35 * std::cos(f * (4.0 * y - 0.7 * x)),
                           0.5 + 0.35 * std::sin(f * (3.0 * (x + y) + 2.0 * z)));
  }
  // Closest hit of the ray c + t d with the planes z = 2.2 and x + 0.6 z = 1.4 (clipped to x > 0).
  static bool hit(const Eigen::Vector3d& c, const Eigen::Vector3d& d, Eigen::Vector3d& p) {
    double best = 1e300;
    if (std::abs(d.z()) > 1e-9) {
      const double t = (2.2 - c.z()) / d.z();
      if (t > 0) best = t;
    }
    const Eigen::Vector3d n(1, 0, 0.6);
    if (std::abs(n.dot(d)) > 1e-9) {
      const double t = (1.4 - n.dot(c)) / n.dot(d);
      const Eigen::Vector3d q = c + t * d;
      if (t > 0 && t < best && q.x() > 0.05) best = t;
    }
    if (best > 1e200) return false;
    p = c + best * d;
    return true;
  }
  SE3 pose(int i, int n) const {
    const double a = 2.0 * kPi * i / n;
    const Eigen::Vector3d c(0.5 * std::cos(a), 0.5 * std::sin(a), 0.1 * std::sin(2 * a));
    const Eigen::Vector3d target(0.35 + 0.1 * std::cos(a + 1), 0.1 * std::sin(a + 1), 1.6);
    const Eigen::Vector3d z = (target - c).normalized();
    const Eigen::Vector3d x = -Eigen::Vector3d(0, 1, 0).cross(z).normalized();
    const Eigen::Vector3d y = z.cross(x);
    Eigen::Matrix3d R;
    R << x, y, z;
    return SE3(R, c);
  }
  KeyframePtr keyframe(std::uint64_t id, const SE3& truth, const SE3& given) const {
    auto k = std::make_shared<Keyframe>();
    k->id = id;
    k->frame_index = id;
    k->timestamp = static_cast<double>(id);
    k->T_world_cam = given;
    k->camera = camera;
    k->color = ColorImage(camera.width, camera.height, 3);
    for (int v = 0; v < camera.height; ++v)
      for (int u = 0; u < camera.width; ++u) {
        const Eigen::Vector3d d = truth.rotation() * camera.ray_direction(Eigen::Vector2d(u, v));
        Eigen::Vector3d p;
        const Eigen::Vector3d c = hit(truth.translation(), d, p) ? texture(p.x(), p.y(), p.z()) : Eigen::Vector3d(0, 0, 0);
        for (int ch = 0; ch < 3; ++ch) k->color.at(u, v, ch) = static_cast<std::uint8_t>(std::lround(255 * c[ch]));
      }
    return k;
  }
};

struct PoseError {
  double translation_m = 0, rotation_deg = 0;
};
PoseError pose_error(const SE3& a, const SE3& b) {
  PoseError e;
  e.translation_m = (a.translation() - b.translation()).norm();
  e.rotation_deg = a.rotation().angularDistance(b.rotation()) * 180.0 / kPi;
  return e;
}

NerfOptions scene_options(bool refine) {
  NerfOptions o;
  o.field = tiny_field();
  o.field.grid.log2_table_size = 16;
  o.grid_resolution = 32;
  o.target_samples = 1u << 14;
  o.initial_rays = 1024;
  o.occupancy_warmup = 64;
  o.bounds.aabb = {-1.0, -1.2, -0.4, 1.6, 1.2, 2.6};
  o.seed = 7;
  o.pose_refinement.enabled = refine;
  o.pose_refinement.start_step = 100;
  o.pose_refinement.fixed_keyframes = 6;  // anchors: the map the perturbed keyframes align to
  return o;
}

// Keyframes 0..5 are exact and fixed (anchors); 6..9 get 2 cm / 1 degree errors in random
// directions. With refinement off every pose stays bit for bit what the front end gave; with it
// on the anchors stay and only the free keyframes move, by bounded amounts. Convergence of the
// free keyframes towards the truth is printed (README: it was not reached in this budget).
TEST(PoseRefinementBackend, OffKeepsPosesOnMovesOnlyTheFreeKeyframes) {
  REQUIRE_GPU_CPU(b);
  const TwoPlaneScene scene;
  const int n = 10, fixed = 6;
  std::mt19937 rng(3);
  std::normal_distribution<double> g(0.0, 1.0);
  std::vector<SE3> truth, given;
  for (int i = 0; i < n; ++i) {
    truth.push_back(scene.pose(i, n));
    if (i < fixed) {
      given.push_back(truth.back());
      continue;
    }
    const Eigen::Vector3d dt = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized() * 0.02;
    const Eigen::Vector3d axis = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
    given.push_back(SE3(Eigen::Matrix3d(Eigen::AngleAxisd(kPi / 180.0, axis).toRotationMatrix() *
                                        truth.back().rotation_matrix()),
                        Eigen::Vector3d(truth.back().translation() + dt)));
  }
  const std::uint64_t steps = 250;
  for (bool refine : {false, true}) {
    NerfEngine engine(scene_options(refine), *b.backend);
    for (int i = 0; i < n; ++i) ASSERT_OK(engine.add_keyframe(scene.keyframe(i, truth[i], given[i])));
    StepResult r;
    const auto t0 = std::chrono::steady_clock::now();
    ASSERT_OK(engine.step(StepBudget{0, steps}, r));
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const std::vector<PoseCorrection> refined = engine.refined_poses();
    std::vector<SE3> now = given;
    for (const auto& c : refined) now[c.keyframe_id] = c.T_world_cam;
    double before_t = 0, before_r = 0, after_t = 0, after_r = 0;
    for (int i = fixed; i < n; ++i) {
      before_t += pose_error(given[i], truth[i]).translation_m / (n - fixed);
      before_r += pose_error(given[i], truth[i]).rotation_deg / (n - fixed);
      after_t += pose_error(now[i], truth[i]).translation_m / (n - fixed);
      after_r += pose_error(now[i], truth[i]).rotation_deg / (n - fixed);
    }
    std::cout << "[ pose ref ] refinement " << (refine ? "on " : "off") << ": free keyframes' mean error "
              << 100 * before_t << " cm / " << before_r << " deg -> " << 100 * after_t << " cm / " << after_r
              << " deg after " << steps << " steps (" << seconds << " s), loss " << r.loss << "\n";
    ASSERT_TRUE(std::isfinite(r.loss));
    if (!refine) {
      EXPECT_TRUE(refined.empty());  // the poses stay exactly what the front end gave
      for (std::size_t i = 0; i < engine.training_frames().size() && i < static_cast<std::size_t>(n); ++i) {
        const RayFrame expected = make_ray_frame(scene.camera, given[i], engine.world_to_field());
        for (int k = 0; k < 3; ++k) EXPECT_EQ(engine.training_frames()[i].t_field_cam[k], expected.t_field_cam[k]);
        for (int k = 0; k < 9; ++k) EXPECT_EQ(engine.training_frames()[i].R_field_cam[k], expected.R_field_cam[k]);
      }
      continue;
    }
    // Every free keyframe moved, no anchor did, and the steps are bounded by Adam's step size.
    EXPECT_EQ(refined.size(), static_cast<std::size_t>(n - fixed));
    const double max_move = (steps - 100) * 1e-3 * 1.01;
    for (const auto& c : refined) {
      EXPECT_GE(c.keyframe_id, static_cast<std::uint64_t>(fixed));
      const PoseDelta& d = engine.pose_refiner().delta(c.keyframe_id);
      EXPECT_LE(d.steps, steps - 100);  // one Adam step per training step with rays on it
      EXPECT_GE(d.steps, steps - 110);
      EXPECT_GT(d.tau.norm() + d.phi.norm(), 0.0);
      EXPECT_LT(d.tau.lpNorm<Eigen::Infinity>(), max_move);
      EXPECT_LT(d.phi.lpNorm<Eigen::Infinity>(), max_move);
      // What is reported is what is trained on.
      const RayFrame expected = make_ray_frame(scene.camera, c.T_world_cam, engine.world_to_field());
      bool found = false;
      for (const RayFrame& f : engine.training_frames()) {
        if (f.pixel_offset != engine.training_frames()[0].pixel_offset + c.keyframe_id * 64ull * 48 * 4) continue;
        found = true;
        for (int k = 0; k < 3; ++k) EXPECT_FLOAT_EQ(f.t_field_cam[k], expected.t_field_cam[k]);
      }
      EXPECT_TRUE(found);
    }
    // save() writes the poses trained on next to the snapshot (TUM lines, timestamp = frame id here).
    const std::string dir = ::testing::TempDir() + "/nerf_pose_refinement_" + std::to_string(::getpid());
    std::filesystem::create_directories(dir);
    ASSERT_OK(engine.save(dir));
    std::ifstream in(dir + "/refined_keyframes.txt");
    ASSERT_TRUE(in.good());
    std::string text;
    std::getline(in, text);  // header
    int lines = 0;
    while (std::getline(in, text)) {
      std::istringstream row(text);
      double stamp, tx, ty, tz, qx, qy, qz, qw;
      ASSERT_TRUE(static_cast<bool>(row >> stamp >> tx >> ty >> tz >> qx >> qy >> qz >> qw)) << text;
      const SE3 written(Eigen::Quaterniond(qw, qx, qy, qz), Eigen::Vector3d(tx, ty, tz));
      const int id = static_cast<int>(std::lround(stamp));
      ASSERT_EQ(id, lines);
      EXPECT_LT(pose_error(written, now[id]).translation_m, 1e-8);
      EXPECT_LT(pose_error(written, now[id]).rotation_deg, 1e-5);
      ++lines;
    }
    EXPECT_EQ(lines, n);
    std::filesystem::remove_all(dir);
    MapStats stats;
    ASSERT_OK(engine.stats(stats));
    double pose_steps = -1;
    for (const auto& kv : stats.extra)
      if (kv.first == "pose_refinement_steps") pose_steps = kv.second;
    EXPECT_GE(pose_steps, static_cast<double>(steps - 110));
    EXPECT_LE(pose_steps, static_cast<double>(steps - 100));
  }
}

// The prior against ground truth: every keyframe is given its exact pose, so the true correction
// is zero and whatever refinement moves is error. Photometric refinement on the small noisy scene
// walks the free keyframes away from the truth; with the prior towards the given pose (weights as
// the 7-Scenes runs, README) they stay measurably closer to it, and the renders still fit.
TEST(PoseRefinementBackend, PriorKeepsExactPosesCloserToTheTruth) {
  REQUIRE_GPU_CPU(b);
  const TwoPlaneScene scene;
  const int n = 10;
  std::vector<SE3> truth;
  for (int i = 0; i < n; ++i) truth.push_back(scene.pose(i, n));
  const std::uint64_t steps = 300;
  double error_t[2] = {0, 0}, error_r[2] = {0, 0}, loss[2] = {0, 0};
  for (int with_prior = 0; with_prior < 2; ++with_prior) {
    NerfOptions o = scene_options(true);
    o.pose_refinement.fixed_keyframes = 1;
    o.pose_refinement.prior_translation_weight = with_prior ? kPriorWeight : 0.0;
    o.pose_refinement.prior_rotation_weight = with_prior ? kPriorWeight : 0.0;
    NerfEngine engine(o, *b.backend);
    for (int i = 0; i < n; ++i) ASSERT_OK(engine.add_keyframe(scene.keyframe(i, truth[i], truth[i])));
    StepResult r;
    ASSERT_OK(engine.step(StepBudget{0, steps}, r));
    ASSERT_TRUE(std::isfinite(r.loss));
    loss[with_prior] = r.loss;
    std::vector<SE3> now = truth;
    for (const auto& c : engine.refined_poses()) now[c.keyframe_id] = c.T_world_cam;
    for (int i = 1; i < n; ++i) {
      error_t[with_prior] += pose_error(now[i], truth[i]).translation_m / (n - 1);
      error_r[with_prior] += pose_error(now[i], truth[i]).rotation_deg / (n - 1);
    }
    std::cout << "[ pose ref ] exact poses, prior " << (with_prior ? kPriorWeight : 0.0) << ": free keyframes' mean error "
              << 100 * error_t[with_prior] << " cm / " << error_r[with_prior] << " deg after " << steps
              << " steps, loss " << r.loss << "\n";
  }
  EXPECT_GT(error_t[0] + error_r[0], 0.0);  // refinement without the prior does move them
  EXPECT_LT(error_t[1], 0.5 * error_t[0]);
  EXPECT_LT(error_r[1], 0.5 * error_r[0]);
  EXPECT_LT(loss[1], 1.5 * loss[0]);
}

// A rig with a known colour-camera offset: every keyframe's pose is the exact depth-camera pose,
// its colour image is rendered from T_world_depth * T_depth_color (2.66 cm, 1.5 degrees). With
// color_extrinsic_refinement the one shared extrinsic is learned from the colour loss and comes
// close to the truth; off, the colour camera stays at the depth camera (the whole offset). The
// recovered extrinsic also survives save -> load.
TEST(ColorExtrinsicBackend, RecoversAKnownColourCameraOffset) {
  REQUIRE_GPU_CPU(b);
  TwoPlaneScene scene;
  scene.detail = 4.0;  // ~8 px periods: a 1.5 degree offset (~1.4 px) changes the colours
  const int n = 10;
  const Eigen::Vector3d true_tau(0.025, -0.008, 0.004);
  const Eigen::Vector3d true_phi = Eigen::Vector3d(0.3, 1.0, -0.4).normalized() * (1.5 * kPi / 180.0);
  const SE3 T_depth_color(so3_exp(true_phi), true_tau);
  // The ring of views, rolled by -30 / 0 / +30 degrees about their optical axes: without roll a
  // rotation of the colour camera about its optical axis looks like one rotation of the whole
  // scene from every view of the ring, which the field absorbs.
  const double ring = 0.5;
  auto depth_pose = [&](int i) {
    const double a = 2.0 * kPi * i / n;
    const Eigen::Vector3d c(ring * std::cos(a), ring * std::sin(a), 0.1 * std::sin(2 * a));
    const Eigen::Vector3d target(0.35 + 0.1 * std::cos(a + 1), 0.1 * std::sin(a + 1), 1.8);
    const Eigen::Vector3d z = (target - c).normalized();
    const Eigen::Vector3d x = -Eigen::Vector3d(0, 1, 0).cross(z).normalized();
    Eigen::Matrix3d R;
    R << x, z.cross(x), z;
    const double roll = (i % 3 - 1) * 30.0 * kPi / 180.0;
    return SE3(Eigen::Matrix3d(R * Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitZ()).toRotationMatrix()), c);
  };
  const std::uint64_t warm = 100, steps = 500;
  for (bool learn : {false, true}) {
    NerfOptions o = scene_options(false);
    o.color_extrinsic.enabled = learn;
    o.color_extrinsic.rotation_lr = 5e-4;
    o.color_extrinsic.translation_lr = o.color_extrinsic.rotation_lr;
    o.color_extrinsic.start_step = warm;
    NerfEngine engine(o, *b.backend);
    for (int i = 0; i < n; ++i) {
      ASSERT_OK(engine.add_keyframe(scene.keyframe(i, depth_pose(i) * T_depth_color, depth_pose(i))));
    }
    StepResult r;
    const auto t0 = std::chrono::steady_clock::now();
    // The field first learns the scene through the true rig, then the rig is reset to zero (the
    // colour camera at the depth camera) and training goes on, learning it or not. From a cold
    // start (zero rig from step 0) the young field co-adapts to the wrong rig instead: 400 - 600
    // steps left 1.3 - 1.7 degrees and 2.5 - 3.7 cm of the 1.5 degree / 2.7 cm offset (README).
    engine.set_color_extrinsic(true_tau, true_phi);
    ASSERT_OK(engine.step(StepBudget{0, warm}, r));
    engine.set_color_extrinsic(Eigen::Vector3d::Zero(), Eigen::Vector3d::Zero());
    ASSERT_OK(engine.step(StepBudget{0, learn ? steps : 50}, r));  // off: nothing can move, fewer suffice
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const ColorExtrinsic& e = engine.color_extrinsic();
    const PoseError error = pose_error(e.T_depth_color(), T_depth_color);
    std::cout << "[ rig      ] learn " << (learn ? "on " : "off") << ": T_depth_color tau " << 100 * e.tau().transpose()
              << " cm (truth " << 100 * true_tau.transpose() << "), phi " << (180 / kPi) * e.phi().transpose()
              << " deg (truth " << (180 / kPi) * true_phi.transpose() << "); error " << 100 * error.translation_m
              << " cm / " << error.rotation_deg << " deg after " << engine.training_steps() - warm << " steps ("
              << seconds << " s), " << e.steps() << " extrinsic steps, loss " << r.loss << "\n";
    ASSERT_TRUE(std::isfinite(r.loss));
    if (!learn) {
      EXPECT_TRUE(e.zero());  // as reset: nothing learns it
      EXPECT_EQ(e.steps(), 0u);
      continue;
    }
    EXPECT_EQ(e.steps(), steps);  // every step's rays come from some keyframe
    // The offset the colour images were taken with (1.5 degrees, 2.66 cm), recovered to a third
    // of it (measured: 0.04 degrees, 0.33 cm).
    EXPECT_LT(error.rotation_deg, 0.5);
    EXPECT_LT(error.translation_m, 0.009);
    // The training rays start at the colour camera: keyframe 0's RayFrame is its depth pose times
    // the learned extrinsic.
    const RayFrame expected = make_ray_frame(scene.camera, e.color_pose(depth_pose(0)), engine.world_to_field());
    for (int k = 0; k < 3; ++k) EXPECT_FLOAT_EQ(engine.training_frames()[0].t_field_cam[k], expected.t_field_cam[k]);
    // save -> load keeps it (color_extrinsic.txt next to the snapshot).
    const std::string dir = ::testing::TempDir() + "/nerf_color_extrinsic_" + std::to_string(::getpid());
    std::filesystem::create_directories(dir);
    ASSERT_OK(engine.save(dir));
    NerfEngine loaded(o, *b.backend);
    ASSERT_OK(loaded.load(dir));
    EXPECT_EQ(loaded.color_extrinsic().tau(), e.tau());
    EXPECT_EQ(loaded.color_extrinsic().phi(), e.phi());
    std::filesystem::remove_all(dir);
    MapStats stats;
    ASSERT_OK(engine.stats(stats));
    double tx = 0;
    for (const auto& kv : stats.extra)
      if (kv.first == "color_extrinsic_tx_m") tx = kv.second;
    EXPECT_EQ(tx, e.tau().x());
  }
}

// ---------------------------------------------------------------------------------------------
// Per-keyframe exposure / white balance (keyframe_exposure.h).

// The exposure of a moment (render_at_time): linear in time between the keyframes around it, the
// nearer end's outside their span, none without times; the file keeps the times, and a file of
// the seven-column format before them still reads.
TEST(KeyframeExposureMath, AtTimeInterpolatesBetweenTheKeyframesAroundIt) {
  KeyframeExposureOptions options;
  options.enabled = true;
  KeyframeExposure e(options);
  e.resize(4);
  Eigen::Vector3d s, b;
  EXPECT_FALSE(e.at_time(1.0, s, b)) << "no keyframe has a time";
  EXPECT_TRUE(s.isZero(0.0) && b.isZero(0.0));
  // Arrival order need not be time order; record 3 has no time.
  e.set(0, Eigen::Vector3d(0.1, 0.2, 0.3), Eigen::Vector3d(0.01, 0.02, 0.03));
  e.set(1, Eigen::Vector3d(-0.3, 0.0, 0.1), Eigen::Vector3d(0.0, -0.04, 0.05));
  e.set(2, Eigen::Vector3d(0.5, 0.5, 0.5), Eigen::Vector3d(0.1, 0.1, 0.1));
  e.set(3, Eigen::Vector3d(9, 9, 9), Eigen::Vector3d(9, 9, 9));
  e.set_timestamp(0, 2.0);
  e.set_timestamp(1, 1.0);
  e.set_timestamp(2, 4.0);
  ASSERT_TRUE(e.at_time(1.5, s, b));
  EXPECT_LT((s - Eigen::Vector3d(-0.1, 0.1, 0.2)).norm(), 1e-15);
  EXPECT_LT((b - Eigen::Vector3d(0.005, -0.01, 0.04)).norm(), 1e-15);
  ASSERT_TRUE(e.at_time(3.5, s, b));  // 1/4 of record 0, 3/4 of record 2
  EXPECT_LT((s - Eigen::Vector3d(0.4, 0.425, 0.45)).norm(), 1e-15);
  EXPECT_LT((b - Eigen::Vector3d(0.0775, 0.08, 0.0825)).norm(), 1e-15);
  ASSERT_TRUE(e.at_time(2.0, s, b));  // exactly a keyframe's time
  EXPECT_EQ(s, e.correction(0).log_gain);
  ASSERT_TRUE(e.at_time(-7.0, s, b));
  EXPECT_EQ(s, e.correction(1).log_gain);
  EXPECT_EQ(b, e.correction(1).bias);
  ASSERT_TRUE(e.at_time(99.0, s, b));
  EXPECT_EQ(s, e.correction(2).log_gain);
  EXPECT_FALSE(e.at_time(std::numeric_limits<double>::quiet_NaN(), s, b));

  const std::string dir = ::testing::TempDir() + "/nerf_exposure_times_" + std::to_string(::getpid());
  std::filesystem::create_directories(dir);
  const std::vector<std::uint64_t> ids = {10, 11, 12, 13};
  ASSERT_TRUE(e.write(dir + "/e.txt", ids));
  EXPECT_FALSE(std::filesystem::exists(dir + "/e.txt.tmp"));
  KeyframeExposure back(options);
  ASSERT_TRUE(back.read(dir + "/e.txt", ids));
  for (std::size_t k = 0; k < 3; ++k) {
    EXPECT_EQ(back.correction(k).log_gain, e.correction(k).log_gain);
    EXPECT_EQ(back.correction(k).timestamp, e.correction(k).timestamp);
  }
  EXPECT_TRUE(std::isnan(back.correction(3).timestamp));
  EXPECT_EQ(back.untimed(), 1u);
  {
    std::ofstream old(dir + "/old.txt");
    old << "# keyframe_id log_gain_r log_gain_g log_gain_b bias_r bias_g bias_b\n10 0.1 0.2 0.3 0.01 0.02 "
           "0.03\n";
  }
  KeyframeExposure before_times(options);
  ASSERT_TRUE(before_times.read(dir + "/old.txt", ids));
  EXPECT_EQ(before_times.correction(0).log_gain, Eigen::Vector3d(0.1, 0.2, 0.3));
  EXPECT_FALSE(before_times.at_time(1.0, s, b));
  EXPECT_EQ(before_times.untimed(), 4u);
  {
    std::ofstream bad(dir + "/bad.txt");
    bad << "10 0.1 0.2 0.3 0.01 0.02 0.03 yesterday\n";
  }
  EXPECT_FALSE(before_times.read(dir + "/bad.txt", ids));
  std::filesystem::remove_all(dir);
}

// dL/d(log-gain, bias) and dL/dC of the correction C' = exp(s_k) C + b_k through the backend's
// colour loss (l2 and huber), with the prior on, against central differences of the same loss:
// 3 keyframes, random colours and targets, one ray record that belongs to no keyframe.
TEST(KeyframeExposureBackend, CorrectionGradientMatchesCentralDifferences) {
  REQUIRE_GPU_CPU(b);
  ComputeBackend& be = *b.backend;
  const std::uint32_t rays = 300;
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::vector<float> rgb(3 * rays), target(4 * rays);
  std::vector<std::uint32_t> record(rays);
  for (auto& x : rgb) x = 0.1f + 0.8f * u(rng);
  for (auto& x : target) x = u(rng);
  for (std::uint32_t i = 0; i < rays; ++i) record[i] = i == 7 ? ~0u : i % 3;
  BufferHandle pred, tgt, d_pred;
  ASSERT_OK(be.alloc(rays * 12, pred));
  ASSERT_OK(be.alloc(rays * 16, tgt));
  ASSERT_OK(be.alloc(rays * 12, d_pred));
  ASSERT_OK(be.upload(tgt, 0, target.data(), target.size() * 4));
  KeyframeExposureOptions o;
  o.enabled = true;
  o.prior_weight = 0.3;
  for (LossKind kind : {LossKind::l2, LossKind::huber}) {
    LossConfig loss_config;
    loss_config.kind = kind;
    // The loss of corrections x (6 per keyframe) and colours c; with outputs, the analytic gradients.
    auto loss_at = [&](const std::vector<double>& x, const std::vector<float>& c, std::vector<double>* d_x,
                       std::vector<float>* d_c) {
      KeyframeExposure exposure(o);
      exposure.resize(3);
      for (int k = 0; k < 3; ++k)
        exposure.set(k, Eigen::Vector3d(x[6 * k], x[6 * k + 1], x[6 * k + 2]),
                     Eigen::Vector3d(x[6 * k + 3], x[6 * k + 4], x[6 * k + 5]));
      std::vector<float> corrected;
      exposure.apply(record, c, corrected);
      EXPECT_TRUE(be.upload(pred, 0, corrected.data(), corrected.size() * 4).is_ok());
      double loss = 0;
      EXPECT_TRUE(be.color_loss(loss_config, pred, tgt, rays, d_pred, loss).is_ok());
      // The prior's value, 1/2 w (|s_k|^2 + |b_k|^2) averaged over the rays.
      for (std::uint32_t i = 0; i < rays; ++i) {
        if (record[i] >= 3) continue;
        for (int j = 0; j < 6; ++j) loss += 0.5 * o.prior_weight * x[6 * record[i] + j] * x[6 * record[i] + j] / rays;
      }
      if (d_x) {
        std::vector<float> d(3 * rays);
        EXPECT_TRUE(be.download(d_pred, 0, d.data(), d.size() * 4).is_ok());
        exposure.backward(record, c, d);
        d_x->resize(18);
        for (int k = 0; k < 3; ++k)
          for (int j = 0; j < 6; ++j) (*d_x)[6 * k + j] = exposure.correction(k).gradient[j];
        *d_c = d;
      }
      return loss;
    };
    const std::vector<double> x0 = {0.1,  -0.05, 0.2, 0.03,  -0.02, 0.01, -0.15, 0.08, 0.0,
                                    -0.04, 0.05,  0.0, 0.0,  0.0,   0.0,  0.0,   0.0,  0.0};
    std::vector<double> analytic;
    std::vector<float> analytic_c;
    ASSERT_TRUE(std::isfinite(loss_at(x0, rgb, &analytic, &analytic_c)));
    double worst = 0, norm = 0;
    for (int j = 0; j < 18; ++j) {
      const double h = 1e-3;  // the loss is a quadratic (l2) or piecewise quadratic (huber) in x
      std::vector<double> plus = x0, minus = x0;
      plus[j] += h;
      minus[j] -= h;
      const double numeric = (loss_at(plus, rgb, nullptr, nullptr) - loss_at(minus, rgb, nullptr, nullptr)) / (2 * h);
      worst = std::max(worst, std::abs(numeric - analytic[j]));
      norm = std::max(norm, std::abs(numeric));
    }
    // dL/dC of a few rays (one of each keyframe and the ray of no keyframe).
    double worst_c = 0, norm_c = 0;
    for (std::uint32_t i : {0u, 1u, 2u, 7u}) {
      for (int ch = 0; ch < 3; ++ch) {
        const float h = 2e-3f;
        std::vector<float> plus = rgb, minus = rgb;
        plus[3 * i + ch] += h;
        minus[3 * i + ch] -= h;
        const double numeric = (loss_at(x0, plus, nullptr, nullptr) - loss_at(x0, minus, nullptr, nullptr)) / (2.0 * h);
        worst_c = std::max(worst_c, std::abs(numeric - analytic_c[3 * i + ch]));
        norm_c = std::max(norm_c, std::abs(numeric));
      }
    }
    std::cout << "[ exposure ] " << (kind == LossKind::l2 ? "l2   " : "huber") << " dL/d(s, b): largest error " << worst
              << " of largest " << norm << "; dL/dC: " << worst_c << " of " << norm_c << "\n";
    ASSERT_GT(norm, 1e-4);
    EXPECT_LT(worst, 2e-3 * norm);
    EXPECT_LT(worst_c, 2e-2 * norm_c);  // fp32 loss at h = 2e-3 on single colours
  }
  for (BufferHandle h : {pred, tgt, d_pred}) ASSERT_OK(be.release(h));
  // The identity changes nothing: C' = C bit for bit.
  KeyframeExposure identity(o);
  identity.resize(3);
  std::vector<float> same;
  identity.apply(record, rgb, same);
  EXPECT_EQ(same, rgb);
}

// Known exposures: keyframe k of the two-plane scene is taken with gains g_k (up to +-12 %) and
// biases b_k (up to +-0.03) per channel, keyframe 0 at the identity (the gauge); exact depth is
// supervised. With keyframe_exposure the learned corrections come close to the truth and held-out
// views rendered at the identity match their neutral images better than the field trained without
// it, which has to fit the images' disagreement with view-dependent colour. A correction is
// compared by its effect on the scene's colours, max over c in {0.15, 0.85} (the textures' range)
// of |g c + b - g_true c - b_true|: the data fix that, while the split of a small change between
// gain and bias is only weakly determined (it trades g against b at mid-grey).
TEST(KeyframeExposureBackend, RecoversKnownGainsAndBiasesAndImprovesHeldOutPsnr) {
  REQUIRE_GPU_CPU(b);
  const TwoPlaneScene scene;
  const int n = 10;
  std::vector<Eigen::Vector3d> true_log_gain(n), true_bias(n);
  for (int k = 0; k < n; ++k)
    for (int c = 0; c < 3; ++c) {
      true_log_gain[k][c] = k == 0 ? 0.0 : std::log(1.0 + 0.12 * std::sin(1.7 * k + 2.1 * c));
      true_bias[k][c] = k == 0 ? 0.0 : 0.03 * std::cos(1.1 * k + 0.9 * c);
    }
  auto expose = [&](Keyframe& k, int i) {
    for (int v = 0; v < scene.camera.height; ++v)
      for (int x = 0; x < scene.camera.width; ++x)
        for (int c = 0; c < 3; ++c) {
          const double value = std::exp(true_log_gain[i][c]) * k.color.at(x, v, c) / 255.0 + true_bias[i][c];
          k.color.at(x, v, c) = static_cast<std::uint8_t>(std::lround(255 * std::clamp(value, 0.0, 1.0)));
        }
  };
  // Exact depth (z along the optical axis) for depth supervision.
  auto add_depth = [&](Keyframe& k) {
    k.depth = DepthImage(scene.camera.width, scene.camera.height, 1);
    for (int v = 0; v < scene.camera.height; ++v)
      for (int x = 0; x < scene.camera.width; ++x) {
        const Eigen::Vector3d d_cam = scene.camera.ray_direction(Eigen::Vector2d(x, v));
        Eigen::Vector3d p;
        k.depth.at(x, v) = TwoPlaneScene::hit(k.T_world_cam.translation(), k.T_world_cam.rotation() * d_cam, p)
                               ? static_cast<float>((k.T_world_cam.rotation().inverse() * (p - k.T_world_cam.translation())).z())
                               : 0.0f;
      }
  };
  // The colour error of correction (s, b) against keyframe k's truth over the textures' range.
  auto colour_error = [&](const Eigen::Vector3d& s, const Eigen::Vector3d& bias, int k) {
    double worst = 0;
    for (double c : {0.15, 0.85})
      for (int ch = 0; ch < 3; ++ch)
        worst = std::max(worst, std::abs(std::exp(s[ch]) * c + bias[ch] - std::exp(true_log_gain[k][ch]) * c -
                                         true_bias[k][ch]));
    return worst;
  };
  const std::uint64_t steps = 400;
  double psnr[2] = {0, 0}, error[2] = {0, 0};
  // Held-out view i (halfway between keyframes i and i + 1, at time i + 0.5) as the camera took it:
  // the exposure drifts linearly from keyframe i's to i + 1's (the last one keeps keyframe n-1's).
  auto held_exposed = [&](int i) {
    const SE3 held_pose = scene.pose(2 * i + 1, 2 * n);
    auto held = std::make_shared<Keyframe>(*scene.keyframe(99, held_pose, held_pose));
    const int j = std::min(i + 1, n - 1);
    for (int v = 0; v < scene.camera.height; ++v)
      for (int x = 0; x < scene.camera.width; ++x)
        for (int c = 0; c < 3; ++c) {
          const double s = 0.5 * (true_log_gain[i][c] + true_log_gain[j][c]);
          const double b0 = 0.5 * (true_bias[i][c] + true_bias[j][c]);
          const double value = std::exp(s) * held->color.at(x, v, c) / 255.0 + b0;
          held->color.at(x, v, c) = static_cast<std::uint8_t>(std::lround(255 * std::clamp(value, 0.0, 1.0)));
        }
    return held;
  };
  auto squared_error = [](const RenderResult& out, const Keyframe& truth, double& se, double& values) {
    for (std::size_t p = 0; p < out.color.size(); ++p) {
      const double d = out.color.data()[p] - truth.color.data()[p] / 255.0;
      se += d * d;
    }
    values += static_cast<double>(out.color.size());
  };
  for (int on = 0; on < 2; ++on) {
    NerfOptions o = scene_options(false);
    o.keyframe_exposure.enabled = on;
    o.keyframe_exposure.learning_rate = 2e-3;
    o.keyframe_exposure.start_step = 100;
    // Depth supervision pins the geometry: colour-only, 10 views of a tiny field leave it free
    // enough to explain each view's exposure with floaters (measured without depth: held-out
    // 18.5 -> 19.7 dB, colour error 0.124 -> 0.065; the 7-Scenes fog hypothesis in miniature).
    o.depth_weight = 0.1f;
    NerfEngine engine(o, *b.backend);
    for (int i = 0; i < n; ++i) {
      auto k = std::make_shared<Keyframe>(*scene.keyframe(i, scene.pose(i, n), scene.pose(i, n)));
      expose(*k, i);
      add_depth(*k);
      ASSERT_OK(engine.add_keyframe(k));
    }
    StepResult r;
    const auto t0 = std::chrono::steady_clock::now();
    ASSERT_OK(engine.step(StepBudget{0, steps}, r));
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    ASSERT_TRUE(std::isfinite(r.loss));
    // Held out: the n poses halfway between neighbouring keyframes of the ring, neutral exposure.
    double se = 0, values = 0;
    for (int i = 0; i < n; ++i) {
      const SE3 held_pose = scene.pose(2 * i + 1, 2 * n);
      const KeyframePtr held = scene.keyframe(99, held_pose, held_pose);
      RenderRequest request;
      request.camera = scene.camera;
      request.T_world_cam = held_pose;
      request.want_depth = false;
      RenderResult out;
      ASSERT_OK(engine.render(request, out));
      ASSERT_EQ(out.color.size(), held->color.size());
      for (std::size_t p = 0; p < out.color.size(); ++p) {
        const double d = out.color.data()[p] - held->color.data()[p] / 255.0;
        se += d * d;
      }
      values += static_cast<double>(out.color.size());
    }
    psnr[on] = 10.0 * std::log10(values / se);
    const KeyframeExposure& e = engine.keyframe_exposure();
    ASSERT_EQ(e.size(), static_cast<std::size_t>(n));
    for (int k = 0; k < n; ++k)
      error[on] = std::max(error[on], colour_error(e.correction(k).log_gain, e.correction(k).bias, k));
    std::cout << "[ exposure ] " << (on ? "on " : "off") << ": held-out PSNR " << psnr[on]
              << " dB at the identity (10 views); largest colour error of a keyframe's correction " << error[on]
              << " after " << steps << " steps (" << seconds << " s)\n";
    if (!on) {
      for (int k = 0; k < n; ++k) EXPECT_TRUE(e.correction(k).identity());
      continue;
    }
    EXPECT_TRUE(e.correction(0).identity());  // the gauge
    EXPECT_EQ(e.correction(1).steps, steps - 100);
    // Renders at a time (SDK 1.4, render_at_time): keyframe k's correction at its own time, the
    // interpolation between, the last one's after the span, the neutral render without a time
    // (before the span is keyframe 0's, the gauge's identity here: KeyframeExposureMath checks it).
    RenderRequest request;
    request.camera = scene.camera;
    request.T_world_cam = scene.pose(3, 2 * n);
    request.want_depth = false;
    RenderResult neutral, at_nan, at_kf, at_half, at_after;
    ASSERT_OK(engine.render(request, neutral));
    ASSERT_OK(engine.render_at_time(request, std::numeric_limits<double>::quiet_NaN(), at_nan));
    ASSERT_OK(engine.render_at_time(request, 3.0, at_kf));
    ASSERT_OK(engine.render_at_time(request, 3.25, at_half));
    ASSERT_OK(engine.render_at_time(request, 40.0, at_after));
    EXPECT_EQ(at_nan.color.size(), neutral.color.size());
    EXPECT_TRUE(
        std::equal(neutral.color.data(), neutral.color.data() + neutral.color.size(), at_nan.color.data()));
    auto expect_corrected = [&](const RenderResult& got, const Eigen::Vector3d& s,
                                const Eigen::Vector3d& bias, const char* what) {
      SCOPED_TRACE(what);
      ASSERT_EQ(got.color.size(), neutral.color.size());
      double worst = 0;
      for (std::size_t p = 0; p < neutral.color.size(); ++p) {
        const int ch = static_cast<int>(p % 3);
        const double want = std::clamp(std::exp(s[ch]) * neutral.color.data()[p] + bias[ch], 0.0, 1.0);
        worst = std::max(worst, std::abs(got.color.data()[p] - want));
      }
      EXPECT_LT(worst, 1e-6);
    };
    expect_corrected(at_kf, e.correction(3).log_gain, e.correction(3).bias, "t = 3: keyframe 3's");
    expect_corrected(at_half, 0.75 * e.correction(3).log_gain + 0.25 * e.correction(4).log_gain,
                     0.75 * e.correction(3).bias + 0.25 * e.correction(4).bias,
                     "t = 3.25: 3/4 of 3 and 1/4 of 4");
    expect_corrected(at_after, e.correction(n - 1).log_gain, e.correction(n - 1).bias,
                     "after the last keyframe");
    // Against held-out views taken at their own (drifting) exposure, the render at their time
    // beats the neutral one.
    double se_neutral = 0, se_timed = 0, values_neutral = 0, values_timed = 0;
    for (int i = 0; i < n; ++i) {
      const KeyframePtr held = held_exposed(i);
      request.T_world_cam = scene.pose(2 * i + 1, 2 * n);
      RenderResult plain, timed;
      ASSERT_OK(engine.render(request, plain));
      ASSERT_OK(engine.render_at_time(request, i + 0.5, timed));
      squared_error(plain, *held, se_neutral, values_neutral);
      squared_error(timed, *held, se_timed, values_timed);
    }
    const double psnr_neutral = 10.0 * std::log10(values_neutral / se_neutral);
    const double psnr_timed = 10.0 * std::log10(values_timed / se_timed);
    std::cout << "[ exposure ] held-out views at their own exposure: neutral render " << psnr_neutral
              << " dB, render at their time " << psnr_timed << " dB\n";
    EXPECT_GT(psnr_timed, psnr_neutral + 5.0);  // measured 28.27 -> 36.99 dB

    // save -> load keeps the corrections (keyframe_exposure.txt next to the snapshot).
    const std::string dir = ::testing::TempDir() + "/nerf_keyframe_exposure_" + std::to_string(::getpid());
    std::filesystem::create_directories(dir);
    ASSERT_OK(engine.save(dir));
    NerfEngine loaded(o, *b.backend);
    ASSERT_OK(loaded.load(dir));
    for (int k = 0; k < n; ++k) {
      EXPECT_EQ(loaded.keyframe_exposure().correction(k).log_gain, e.correction(k).log_gain);
      EXPECT_EQ(loaded.keyframe_exposure().correction(k).bias, e.correction(k).bias);
      EXPECT_EQ(loaded.keyframe_exposure().correction(k).timestamp,
                static_cast<double>(k));  // the keyframe's
    }
    // The loaded map renders at a time as the saved one did; with render_at_time off, neutral.
    request.T_world_cam = scene.pose(3, 2 * n);
    RenderResult loaded_half;
    ASSERT_OK(loaded.render_at_time(request, 3.25, loaded_half));
    ASSERT_EQ(loaded_half.color.size(), at_half.color.size());
    EXPECT_TRUE(std::equal(at_half.color.data(), at_half.color.data() + at_half.color.size(),
                           loaded_half.color.data()));
    NerfOptions off = o;
    off.keyframe_exposure_render_at_time = false;
    NerfEngine loaded_off(off, *b.backend);
    ASSERT_OK(loaded_off.load(dir));
    RenderResult off_half;
    ASSERT_OK(loaded_off.render_at_time(request, 3.25, off_half));
    ASSERT_EQ(off_half.color.size(), neutral.color.size());
    EXPECT_TRUE(
        std::equal(neutral.color.data(), neutral.color.data() + neutral.color.size(), off_half.color.data()));
    // The keyframes' times travel in the snapshot too (version 3): without the exposure table a
    // loaded map still knows them, and a re-saved one writes them into refined_keyframes.txt
    // (which before took them from the keyframes restored from pixels: 0).
    std::filesystem::remove(dir + "/" + kKeyframeExposureFile);
    NerfOptions refine = o;
    refine.pose_refinement.enabled = true;
    NerfEngine no_table(refine, *b.backend);
    ASSERT_OK(no_table.load(dir));
    for (int k = 0; k < n; ++k)
      EXPECT_EQ(no_table.keyframe_exposure().correction(k).timestamp, static_cast<double>(k));
    const std::string again = dir + "/again";
    std::filesystem::create_directories(again);
    ASSERT_OK(no_table.save(again));
    std::ifstream refined(again + "/refined_keyframes.txt");
    std::vector<double> stamps;
    for (std::string line; std::getline(refined, line);)
      if (!line.empty() && line[0] != '#') stamps.push_back(std::stod(line));
    ASSERT_EQ(stamps.size(), static_cast<std::size_t>(n));
    for (int k = 0; k < n; ++k) EXPECT_EQ(stamps[k], static_cast<double>(k)) << k;
    std::filesystem::remove_all(dir);
  }
  // Measured (seed 7, 400 steps): 28.6 -> 34.3 dB, colour error 0.124 -> 0.027.
  EXPECT_GT(psnr[1], psnr[0] + 3.0);
  EXPECT_LT(error[1], 0.35 * error[0]);
}

// SDK 1.5 moved three pieces of the training step onto the backend (the occupancy grid's adaptive
// threshold and masks, the per-keyframe exposure's affine, near-camera gradient scaling). A
// backend built for SDK 1.4 (the host's proxy then answers unimplemented) gets the host path, which
// does the same arithmetic after a download. Both paths train the exposed two-plane scene to the
// same result: the per-step loss, the occupancy, the learned corrections and a held-out render
// agree within float rounding grown over the steps (gains are f32 on the device, f64 on the host).
TEST(KeyframeExposureBackend, StepHelpersOnTheBackendMatchTheHostPath) {
  REQUIRE_GPU_CPU(b);
  const TwoPlaneScene scene;
  const int n = 8;
  struct Trained {
    std::vector<double> losses;
    std::vector<Eigen::Vector3d> log_gain, bias;
    double occupied = -1, near_factor = -1, on_host = -1;
    std::vector<float> render, density, early_density;
    std::vector<std::uint8_t> bits, early_bits;
  };
  auto train = [&](ComputeBackend& backend, bool on_backend) {
    Trained t;
    NerfOptions o = scene_options(false);
    o.step_helpers_on_backend = on_backend;
    o.keyframe_exposure.enabled = true;
    o.keyframe_exposure.learning_rate = 2e-3;
    o.keyframe_exposure.start_step = 20;
    o.keyframe_exposure.prior_weight = 1e-3;
    o.near_gradient_scale_m = 0.8;
    o.clip_to_content = true;  // the aabb's box: a mask and a mean over part of the grid
    o.occupancy_warmup = 16;
    o.occupancy_late_threshold = 0.002f;
    o.occupancy_late_step = 64;
    o.carve_free_space = true;  // sparse points seed the grid and carve their sight lines
    o.carve_margin = 0.2;
    NerfEngine engine(o, backend);
    std::uint64_t landmark = 0;
    for (int i = 0; i < n; ++i) {
      auto k = std::make_shared<Keyframe>(*scene.keyframe(i, scene.pose(i, n), scene.pose(i, n)));
      for (int v = 0; v < scene.camera.height; ++v)  // keyframe i a few per cent brighter than i - 1
        for (int x = 0; x < scene.camera.width; ++x)
          for (int c = 0; c < 3; ++c)
            k->color.at(x, v, c) = static_cast<std::uint8_t>(std::min(255.0, k->color.at(x, v, c) * (1.0 + 0.03 * i)));
      std::vector<SparsePoint> points;
      for (int v = 3; v < scene.camera.height; v += 7)
        for (int x = 3; x < scene.camera.width; x += 7) {
          const Eigen::Vector3d c = k->T_world_cam.translation();
          const Eigen::Vector3d d = k->T_world_cam.rotation() * scene.camera.ray_direction(Eigen::Vector2d(x, v));
          Eigen::Vector3d hit;
          if (!TwoPlaneScene::hit(c, d, hit)) continue;
          points.push_back(SparsePoint{++landmark, hit, {{128, 128, 128}}, 1});
          k->observations.push_back(Observation{landmark, Eigen::Vector2f(x, v), hit});
        }
      EXPECT_TRUE(engine.add_sparse_points(points).is_ok());
      EXPECT_TRUE(engine.add_keyframe(k).is_ok());
      if (i == n / 2) {  // seeding and carving between steps too, not only before the first
        for (int step = 0; step < 10; ++step) {
          StepResult r;
          EXPECT_TRUE(engine.step(StepBudget{0, 1}, r).is_ok());
          t.losses.push_back(r.loss);
        }
        EXPECT_TRUE(engine.download_grid(t.early_density, t.early_bits).is_ok());
      }
    }
    for (int step = 0; step < 120; ++step) {
      StepResult r;
      EXPECT_TRUE(engine.step(StepBudget{0, 1}, r).is_ok());
      t.losses.push_back(r.loss);
    }
    for (int k = 0; k < n; ++k) {
      t.log_gain.push_back(engine.keyframe_exposure().correction(k).log_gain);
      t.bias.push_back(engine.keyframe_exposure().correction(k).bias);
    }
    EXPECT_TRUE(engine.download_grid(t.density, t.bits).is_ok());
    MapStats stats;
    EXPECT_TRUE(engine.stats(stats).is_ok());
    for (const auto& kv : stats.extra) {
      if (kv.first == "occupied_fraction") t.occupied = kv.second;
      if (kv.first == "near_gradient_mean_factor") t.near_factor = kv.second;
      if (kv.first == "training_helpers_on_host") t.on_host = kv.second;
    }
    RenderRequest request;
    request.camera = scene.camera;
    request.T_world_cam = scene.pose(3, 2 * n);
    request.want_depth = false;
    RenderResult out;
    EXPECT_TRUE(engine.render(request, out).is_ok());
    t.render.assign(out.color.data(), out.color.data() + out.color.size());
    return t;
  };
  const Trained device = train(*b.backend, true);
  orbeez::VersionedCompute sdk14(*b.backend, "gpu_cpu", 4);
  const Trained host = train(sdk14, true);
  EXPECT_EQ(device.on_host, 0.0);
  EXPECT_EQ(host.on_host, 4.0);  // finalize, mark cells, affine, near scaling
  // step_helpers_on_backend: false takes the same host path on a current backend.
  const Trained forced = train(*b.backend, false);
  EXPECT_EQ(forced.on_host, 4.0);
  EXPECT_EQ(forced.losses, host.losses);
  ASSERT_EQ(device.losses.size(), host.losses.size());
  // Before the exposure starts (step 20) the paths differ only in summation order: equal losses,
  // and after 10 steps (seeding, carving, clipping) the same grid.
  EXPECT_EQ(device.early_density, host.early_density);
  EXPECT_EQ(device.early_bits, host.early_bits);
  ASSERT_EQ(device.bits.size(), host.bits.size());
  std::size_t differing = 0, set = 0;
  for (std::size_t i = 0; i < host.bits.size(); ++i) {
    differing += static_cast<std::size_t>(__builtin_popcount(device.bits[i] ^ host.bits[i]));
    set += static_cast<std::size_t>(__builtin_popcount(host.bits[i]));
  }
  EXPECT_LT(differing, set / 50 + 1) << "occupancy bits of the two paths after 130 steps";
  for (int i = 0; i < 20; ++i) EXPECT_NEAR(device.losses[i], host.losses[i], 1e-6 * host.losses[i]) << "step " << i;
  double worst_loss = 0;
  for (std::size_t i = 0; i < host.losses.size(); ++i)
    worst_loss = std::max(worst_loss, std::abs(device.losses[i] - host.losses[i]) / host.losses[i]);
  std::cout << "[ helpers  ] device vs host path: largest relative loss difference " << worst_loss
            << ", occupied " << device.occupied << " / " << host.occupied << ", near factor "
            << device.near_factor << " / " << host.near_factor << "\n";
  EXPECT_LT(worst_loss, 0.02);
  EXPECT_NEAR(device.occupied, host.occupied, 0.01);
  EXPECT_GT(device.occupied, 0.0);
  EXPECT_LT(device.occupied, 1.0);
  EXPECT_NEAR(device.near_factor, host.near_factor, 0.01);
  EXPECT_LT(device.near_factor, 1.0);  // some samples were scaled
  double moved = 0;
  for (int k = 0; k < n; ++k) {
    moved = std::max(moved, host.log_gain[k].cwiseAbs().maxCoeff());
    EXPECT_LT((device.log_gain[k] - host.log_gain[k]).cwiseAbs().maxCoeff(), 2e-3) << "keyframe " << k;
    EXPECT_LT((device.bias[k] - host.bias[k]).cwiseAbs().maxCoeff(), 2e-3) << "keyframe " << k;
  }
  EXPECT_GT(moved, 0.02);  // the corrections did learn (100 steps at about 2e-3 each)
  ASSERT_EQ(device.render.size(), host.render.size());
  double se = 0;
  for (std::size_t p = 0; p < host.render.size(); ++p) se += (device.render[p] - host.render[p]) * (device.render[p] - host.render[p]);
  const double psnr_between = 10.0 * std::log10(static_cast<double>(host.render.size()) / std::max(se, 1e-30));
  EXPECT_GT(psnr_between, 35.0) << "the two paths' renders differ";
}

}  // namespace
