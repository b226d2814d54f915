// optimize_pose (Eq. 6) and its analytic Jacobians against synthetic ground truth.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <vector>

#include "ceres_terms.h"
#include "geometry_scene.h"
#include "orb_geometry.h"

namespace orbeez::orb {
namespace {

using test::kDegToRad;

// Central differences of the residual through sdk::SE3::exp (left increment), against the
// analytic 2x6 / 2x3 Jacobians.
TEST(GeometryPoseOptimization, ReprojectionJacobianMatchesCentralDifferences) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(7);
  for (int trial = 0; trial < 20; ++trial) {
    const sdk::SE3 T(rng.rotation(rng.uniform(0, 0.5)),
                     Eigen::Vector3d(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1)));
    const Eigen::Vector3d p_cam(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(1.5, 6));
    const Eigen::Vector3d X = T.inverse() * p_cam;
    const Eigen::Vector2d pixel = K.project(p_cam) + rng.pixel_noise(3.0);
    Eigen::Vector2d r;
    Eigen::Matrix<double, 2, 6> J_pose;
    Eigen::Matrix<double, 2, 3> J_point;
    reprojection_jacobian(K, T, X, pixel, r, J_pose, J_point);
    EXPECT_NEAR((r - (pixel - K.project(p_cam))).norm(), 0.0, 1e-9);

    const double h = 1e-6;
    for (int k = 0; k < 6; ++k) {
      Eigen::Matrix<double, 6, 1> xi = Eigen::Matrix<double, 6, 1>::Zero();
      xi(k) = h;
      const Eigen::Vector2d r_plus = pixel - K.project(sdk::SE3::exp(xi) * T * X);
      const Eigen::Vector2d r_minus = pixel - K.project(sdk::SE3::exp(-xi) * T * X);
      const Eigen::Vector2d numeric = (r_plus - r_minus) / (2 * h);
      EXPECT_NEAR((numeric - J_pose.col(k)).norm(), 0.0, 1e-5 * std::max(1.0, numeric.norm()))
          << "pose column " << k;
    }
    for (int k = 0; k < 3; ++k) {
      Eigen::Vector3d dX = Eigen::Vector3d::Zero();
      dX(k) = h;
      const Eigen::Vector2d numeric =
          ((pixel - K.project(T * (X + dX))) - (pixel - K.project(T * (X - dX)))) / (2 * h);
      EXPECT_NEAR((numeric - J_point.col(k)).norm(), 0.0, 1e-5 * std::max(1.0, numeric.norm()))
          << "point column " << k;
    }
  }
}

// The RGB-D residual's third row (u_r = u - bf / z) against central differences, and the
// manifold's Plus against SE3::exp.
TEST(GeometryPoseOptimization, DepthResidualJacobianMatchesCentralDifferences) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(8);
  for (int trial = 0; trial < 10; ++trial) {
    const sdk::SE3 T(rng.rotation(rng.uniform(0, 0.5)), Eigen::Vector3d(rng.uniform(-1, 1), 0.3, -0.2));
    const Eigen::Vector3d p_cam(rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.8, 4));
    const Eigen::Vector3d X = T.inverse() * p_cam;
    const Eigen::Vector3d measured = detail::measurement<3>(K, K.project(p_cam), p_cam.z() + 0.05);
    double pose[7];
    detail::pack_pose(T, pose);
    Eigen::Vector3d r;
    Eigen::Matrix<double, 3, 7, Eigen::RowMajor> J_pose;
    Eigen::Matrix<double, 3, 3, Eigen::RowMajor> J_point;
    const double sqrt_info = 0.8;
    ASSERT_TRUE(detail::evaluate_observation<3>(K, pose, X.data(), measured, sqrt_info, r.data(),
                                                J_pose.data(), J_point.data()));
    const double h = 1e-6;
    detail::LeftSe3Manifold manifold;
    for (int k = 0; k < 6; ++k) {
      double delta[6] = {0, 0, 0, 0, 0, 0};
      double plus[7], minus[7];
      delta[k] = h;
      manifold.Plus(pose, delta, plus);
      delta[k] = -h;
      manifold.Plus(pose, delta, minus);
      Eigen::Vector3d r_plus, r_minus;
      ASSERT_TRUE(detail::evaluate_observation<3>(K, plus, X.data(), measured, sqrt_info, r_plus.data(),
                                                  nullptr, nullptr));
      ASSERT_TRUE(detail::evaluate_observation<3>(K, minus, X.data(), measured, sqrt_info, r_minus.data(),
                                                  nullptr, nullptr));
      const Eigen::Vector3d numeric = (r_plus - r_minus) / (2 * h);
      EXPECT_NEAR((numeric - J_pose.block<3, 1>(0, k)).norm(), 0.0, 1e-5 * std::max(1.0, numeric.norm()));
    }
    EXPECT_EQ(J_pose.col(6).norm(), 0.0);
    // Manifold Minus inverts Plus.
    const double step[6] = {0.01, -0.02, 0.03, 0.004, -0.005, 0.006};
    double moved[7], back[6];
    manifold.Plus(pose, step, moved);
    manifold.Minus(moved, pose, back);
    for (int k = 0; k < 6; ++k) EXPECT_NEAR(back[k], step[k], 1e-12);
  }
}

struct PoseScene {
  sdk::SE3 T_cam_world;
  std::vector<PoseObservation> observations;
  std::vector<bool> injected_outlier;
};

PoseScene make_scene(test::SceneRng& rng, int count, double noise_px, double outlier_fraction) {
  const PinholeK K = test::test_camera();
  PoseScene scene;
  scene.T_cam_world = sdk::SE3(rng.rotation(0.3), Eigen::Vector3d(0.2, -0.1, 0.3));
  const auto points = test::points_in_view(rng, K, scene.T_cam_world.inverse(), count, 1.0, 6.0);
  for (const Eigen::Vector3d& X : points) {
    PoseObservation o;
    o.point_world = X;
    const Eigen::Vector3d p_cam = scene.T_cam_world * X;
    o.pixel = K.project(p_cam) + rng.pixel_noise(noise_px);
    // Levels 0-3 as ORB would give them; noise is level-0 sized, so the information is loose.
    const int level = static_cast<int>(rng.uniform(0, 4));
    o.inv_sigma2 = 1.0 / std::pow(1.2, 2 * level);
    const bool bad = rng.uniform(0, 1) < outlier_fraction;
    if (bad) {
      const double angle = rng.uniform(0, 2 * 3.14159265358979);
      o.pixel += rng.uniform(20, 60) * Eigen::Vector2d(std::cos(angle), std::sin(angle));
    }
    scene.observations.push_back(o);
    scene.injected_outlier.push_back(bad);
  }
  return scene;
}

TEST(GeometryPoseOptimization, ConvergesFromPerturbedPoseToGroundTruth) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(11);
  for (int trial = 0; trial < 5; ++trial) {
    PoseScene scene = make_scene(rng, 300, 0.7, 0.0);
    sdk::SE3 T = rng.perturb(scene.T_cam_world, 0.05, 3.0 * kDegToRad);
    const int inliers = optimize_pose(K, scene.observations, T);
    EXPECT_GE(inliers, 290);
    // 300 points at 0.7 px: the pose is determined to a few mm / hundredths of a degree.
    EXPECT_LT((T.translation() - scene.T_cam_world.translation()).norm(), 0.01);
    EXPECT_LT(test::rotation_error_deg(T, scene.T_cam_world), 0.1);
  }
}

TEST(GeometryPoseOptimization, MarksInjectedOutliers) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(12);
  PoseScene scene = make_scene(rng, 400, 0.5, 0.25);
  sdk::SE3 T = rng.perturb(scene.T_cam_world, 0.05, 3.0 * kDegToRad);
  const int inliers = optimize_pose(K, scene.observations, T);
  int injected = 0, caught = 0, false_alarms = 0;
  for (std::size_t i = 0; i < scene.observations.size(); ++i) {
    injected += scene.injected_outlier[i] ? 1 : 0;
    if (scene.injected_outlier[i] && scene.observations[i].outlier) ++caught;
    if (!scene.injected_outlier[i] && scene.observations[i].outlier) ++false_alarms;
  }
  ASSERT_GT(injected, 60);
  EXPECT_EQ(caught, injected);
  EXPECT_LE(false_alarms, 2);  // 0.5 px noise vs a 2.45-sigma (1 px at level 0) gate
  EXPECT_EQ(inliers, static_cast<int>(scene.observations.size()) - caught - false_alarms);
  EXPECT_LT((T.translation() - scene.T_cam_world.translation()).norm(), 0.01);
  EXPECT_LT(test::rotation_error_deg(T, scene.T_cam_world), 0.1);
}

// Reference: the same 4-round chi-square schedule solved by Ceres (LEVENBERG_MARQUARDT,
// DENSE_NORMAL_CHOLESKY, the switchable Huber and the left-SE3 manifold of ceres_terms.h), which is
// what optimize_pose ran on before its dedicated solver. Returns the inliers, sets the flags.
int optimize_pose_with_ceres(const PinholeK& K, std::vector<PoseObservation>& observations, sdk::SE3& T,
                             const PoseOptimizationOptions& options = {}) {
  struct Term {
    std::size_t observation;
    std::unique_ptr<detail::PoseOnlyCost<2>> mono;
    std::unique_ptr<detail::PoseOnlyCost<3>> depth;
    double chi2(const double* pose) const { return mono ? mono->chi2(pose) : depth->chi2(pose); }
  };
  std::vector<Term> terms;
  for (std::size_t i = 0; i < observations.size(); ++i) {
    const PoseObservation& o = observations[i];
    if (o.outlier) continue;
    Term t{i, nullptr, nullptr};
    if (detail::uses_depth(K, o.depth)) {
      t.depth = std::make_unique<detail::PoseOnlyCost<3>>(K, o.point_world, detail::measurement<3>(K, o.pixel, o.depth),
                                                          std::sqrt(o.inv_sigma2));
    } else {
      t.mono = std::make_unique<detail::PoseOnlyCost<2>>(K, o.point_world, o.pixel, std::sqrt(o.inv_sigma2));
    }
    terms.push_back(std::move(t));
  }
  detail::SwitchableHuberLoss huber_mono(std::sqrt(options.chi2_mono)), huber_depth(std::sqrt(options.chi2_depth));
  detail::LeftSe3Manifold manifold;
  ceres::Problem::Options po;
  po.cost_function_ownership = po.loss_function_ownership = po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(po);
  double initial[7], pose[7], result[7];
  detail::pack_pose(T, initial);
  std::copy(initial, initial + 7, pose);
  std::copy(initial, initial + 7, result);
  problem.AddParameterBlock(pose, 7, &manifold);
  for (Term& t : terms) {
    if (t.mono) problem.AddResidualBlock(t.mono.get(), &huber_mono, pose);
    if (t.depth) problem.AddResidualBlock(t.depth.get(), &huber_depth, pose);
  }
  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_NORMAL_CHOLESKY;
  so.max_num_iterations = options.iterations_per_round;
  so.logging_type = ceres::SILENT;
  std::vector<char> outlier(terms.size(), 0);
  for (int round = 0; round < options.rounds; ++round) {
    std::copy(initial, initial + 7, pose);
    for (std::size_t k = 0; k < terms.size(); ++k) {
      const bool in = outlier[k] == 0 && std::isfinite(terms[k].chi2(pose));
      (terms[k].mono ? terms[k].mono->active : terms[k].depth->active) = in;
    }
    huber_mono.enabled = huber_depth.enabled = round < options.rounds - 1;
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem, &summary);
    if (!summary.IsSolutionUsable()) break;
    std::copy(pose, pose + 7, result);
    for (std::size_t k = 0; k < terms.size(); ++k)
      outlier[k] = terms[k].chi2(pose) > (terms[k].mono ? options.chi2_mono : options.chi2_depth) ? 1 : 0;
  }
  T = detail::unpack_pose(result);
  int inliers = 0;
  for (std::size_t k = 0; k < terms.size(); ++k) {
    observations[terms[k].observation].outlier = outlier[k] != 0;
    inliers += outlier[k] ? 0 : 1;
  }
  return inliers;
}

// The dedicated Levenberg-Marquardt reproduces the Ceres solve it replaced: same pose (to far
// below the ~mm accuracy the data allow) and the same outlier flags, monocular and RGB-D, with
// 0-30% gross outliers, from 1-10 cm / 1-5 degree starts; one round and Huber-free too.
TEST(GeometryPoseOptimization, MatchesTheCeresSolve) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(21);
  int cases = 0, flags_compared = 0;
  double max_translation = 0, max_rotation_deg = 0;
  for (int trial = 0; trial < 24; ++trial) {
    const bool depth = trial % 2 == 1;
    PoseScene scene = make_scene(rng, 60 + 40 * (trial % 6), 0.7, 0.1 * (trial % 4));
    if (depth) {
      for (PoseObservation& o : scene.observations) {
        o.depth = (scene.T_cam_world * o.point_world).z() + rng.normal(0.01);
      }
    }
    PoseOptimizationOptions options;
    if (trial % 8 == 7) options.rounds = 1;
    if (trial % 8 == 5) options.iterations_per_round = 3;
    const sdk::SE3 start = rng.perturb(scene.T_cam_world, rng.uniform(0.01, 0.1), rng.uniform(1, 5) * kDegToRad);
    std::vector<PoseObservation> ours = scene.observations, reference = scene.observations;
    sdk::SE3 T_ours = start, T_ref = start;
    const int inliers_ours = optimize_pose(K, ours, T_ours, options);
    const int inliers_ref = optimize_pose_with_ceres(K, reference, T_ref, options);
    EXPECT_EQ(inliers_ours, inliers_ref) << "trial " << trial;
    EXPECT_LT((T_ours.translation() - T_ref.translation()).norm(), 1e-9) << "trial " << trial;
    EXPECT_LT(test::rotation_error_deg(T_ours, T_ref), 1e-7) << "trial " << trial;
    max_translation = std::max(max_translation, (T_ours.translation() - T_ref.translation()).norm());
    max_rotation_deg = std::max(max_rotation_deg, test::rotation_error_deg(T_ours, T_ref));
    for (std::size_t i = 0; i < ours.size(); ++i) {
      EXPECT_EQ(ours[i].outlier, reference[i].outlier) << "trial " << trial << " observation " << i;
      ++flags_compared;
    }
    ++cases;
  }
  EXPECT_EQ(cases, 24);
  EXPECT_GT(flags_compared, 2000);
  std::printf("largest difference to Ceres: %.3g m, %.3g deg over %d flags\n", max_translation, max_rotation_deg,
              flags_compared);
}

TEST(GeometryPoseOptimization, CallerFlaggedObservationsAreIgnored) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(13);
  PoseScene scene = make_scene(rng, 100, 0.5, 0.0);
  // Gross errors the caller already knows about: they must neither move the pose nor come back.
  for (int i = 0; i < 30; ++i) {
    scene.observations[i].pixel += Eigen::Vector2d(80, -60);
    scene.observations[i].outlier = true;
  }
  sdk::SE3 T = rng.perturb(scene.T_cam_world, 0.03, 2.0 * kDegToRad);
  EXPECT_EQ(optimize_pose(K, scene.observations, T), 70);
  for (int i = 0; i < 30; ++i) EXPECT_TRUE(scene.observations[i].outlier);
  EXPECT_LT((T.translation() - scene.T_cam_world.translation()).norm(), 0.01);
}

TEST(GeometryPoseOptimization, FewerThanThreeObservationsLeavePoseUntouched) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(14);
  PoseScene scene = make_scene(rng, 2, 0.5, 0.0);
  const sdk::SE3 start = rng.perturb(scene.T_cam_world, 0.05, 0.05);
  sdk::SE3 T = start;
  EXPECT_EQ(optimize_pose(K, scene.observations, T), 0);
  EXPECT_EQ((T.translation() - start.translation()).norm(), 0.0);
  std::vector<PoseObservation> none;
  EXPECT_EQ(optimize_pose(K, none, T), 0);
  PinholeK bad = K;
  bad.fx = 0;
  scene = make_scene(rng, 50, 0.5, 0.0);
  EXPECT_EQ(optimize_pose(bad, scene.observations, T), 0);
  EXPECT_EQ((T.translation() - start.translation()).norm(), 0.0);
}

// The virtual right coordinate constrains depth: with few points in a narrow field of view the
// monocular residual leaves the translation along the optical axis loose, RGB-D pins it.
TEST(GeometryPoseOptimization, DepthResidualImprovesDepthDirection) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(15);
  double mono_sq = 0, depth_sq = 0;
  const int trials = 20;
  for (int trial = 0; trial < trials; ++trial) {
    const sdk::SE3 T_gt(rng.rotation(0.1), Eigen::Vector3d(0.1, 0.0, 0.2));
    std::vector<PoseObservation> mono, depth;
    for (int i = 0; i < 25; ++i) {
      // Central 40 x 30 px window (a ~4 degree field of view) at 0.6-1 m: the image scale change
      // that carries depth motion in the monocular residual is tiny, while u_r moves by
      // bf / z^2 ~ 60 px per metre.
      const double z = rng.uniform(0.6, 1.0);
      const Eigen::Vector3d p_cam((rng.uniform(300, 340) - K.cx) / K.fx * z,
                                  (rng.uniform(225, 255) - K.cy) / K.fy * z, z);
      PoseObservation o;
      o.point_world = T_gt.inverse() * p_cam;
      o.pixel = K.project(p_cam) + rng.pixel_noise(1.0);
      mono.push_back(o);
      o.depth = p_cam.z() + rng.normal(0.003);  // Kinect-like ~3 mm at 0.8 m
      depth.push_back(o);
    }
    const sdk::SE3 start = rng.perturb(T_gt, 0.05, 2.0 * kDegToRad);
    sdk::SE3 T_mono = start, T_depth = start;
    ASSERT_GT(optimize_pose(K, mono, T_mono), 15);
    ASSERT_GT(optimize_pose(K, depth, T_depth), 15);
    // Camera position error along the camera's optical axis.
    const Eigen::Vector3d axis = T_gt.inverse().rotation() * Eigen::Vector3d::UnitZ();
    const double e_mono = axis.dot(T_mono.inverse().translation() - T_gt.inverse().translation());
    const double e_depth = axis.dot(T_depth.inverse().translation() - T_gt.inverse().translation());
    mono_sq += e_mono * e_mono;
    depth_sq += e_depth * e_depth;
  }
  const double rms_mono = std::sqrt(mono_sq / trials), rms_depth = std::sqrt(depth_sq / trials);
  EXPECT_LT(rms_depth, 0.5 * rms_mono) << "mono " << rms_mono << " m, rgbd " << rms_depth << " m";
}

}  // namespace
}  // namespace orbeez::orb
