// Micro-benchmark of the geometry solvers on synthetic scenes: median wall time per call of
// optimize_pose (300 / 1000 points, mono and RGB-D), initialize_two_view, solve_pnp_ransac and
// bundle adjustment windows of 10-300 keyframes (native solver against Ceres' dense and sparse
// Schur), the relative-pose residual with its Jacobians in closed form against central differences
// (its form before, the baseline), and the native solver's dense Cholesky against Eigen's LLT. Usage:
// bench_orb_geometry [repetitions]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <random>
#include <vector>

#include "orb_geometry.h"
#include "schur_kernels.h"

namespace {

using orbeez::sdk::SE3;
using namespace orbeez::orb;

constexpr double kDeg = 3.14159265358979323846 / 180.0;

PinholeK camera() {
  PinholeK K;
  K.fx = 520;
  K.fy = 515;
  K.cx = 320;
  K.cy = 240;
  K.bf = 40;
  return K;
}

struct Rng {
  std::mt19937 engine{1234};
  double uniform(double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(engine); }
  double normal(double s) { return std::normal_distribution<double>(0, s)(engine); }
  Eigen::Vector3d unit() { return Eigen::Vector3d(normal(1), normal(1), normal(1)).normalized(); }
  Eigen::Quaterniond rotation(double a) { return Eigen::Quaterniond(Eigen::AngleAxisd(a, unit())); }
};

Eigen::Vector3d point_in_view(Rng& rng, const PinholeK& K, const SE3& T_world_cam, double near, double far) {
  const double z = rng.uniform(near, far);
  return T_world_cam * Eigen::Vector3d((rng.uniform(10, 630) - K.cx) / K.fx * z,
                                       (rng.uniform(10, 470) - K.cy) / K.fy * z, z);
}

double median_ms(int repetitions, const std::function<void()>& setup, const std::function<void()>& run) {
  std::vector<double> ms;
  for (int r = 0; r < repetitions; ++r) {
    setup();
    const auto t0 = std::chrono::steady_clock::now();
    run();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::nth_element(ms.begin(), ms.begin() + ms.size() / 2, ms.end());
  return ms[ms.size() / 2];
}

void bench_pose(int repetitions, int count, bool depth) {
  const PinholeK K = camera();
  Rng rng;
  const SE3 T_gt(rng.rotation(0.2), Eigen::Vector3d(0.1, 0.2, -0.1));
  std::vector<PoseObservation> reference;
  for (int i = 0; i < count; ++i) {
    PoseObservation o;
    o.point_world = point_in_view(rng, K, T_gt.inverse(), 1, 6);
    const Eigen::Vector3d p = T_gt * o.point_world;
    o.pixel = K.project(p) + Eigen::Vector2d(rng.normal(0.7), rng.normal(0.7));
    if (rng.uniform(0, 1) < 0.1) o.pixel += Eigen::Vector2d(30, -20);  // 10% outliers
    o.depth = depth ? p.z() : 0.0;
    reference.push_back(o);
  }
  std::vector<PoseObservation> observations;
  SE3 T;
  int inliers = 0;
  const double ms = median_ms(
      repetitions,
      [&] {
        observations = reference;
        T = SE3(rng.rotation(1 * kDeg) * T_gt.rotation(), T_gt.translation() + 0.02 * rng.unit());
      },
      [&] { inliers = optimize_pose(K, observations, T); });
  std::printf("optimize_pose %-5s %4d points      median %7.3f ms  (inliers %d)\n", depth ? "rgbd" : "mono",
              count, ms, inliers);
}

void bench_two_view(int repetitions) {
  const PinholeK K = camera();
  Rng rng;
  const SE3 T21(rng.rotation(4 * kDeg), Eigen::Vector3d(-0.3, 0.05, 0.05));
  std::vector<Eigen::Vector2d> p1, p2;
  while (p1.size() < 500) {
    const Eigen::Vector3d X = point_in_view(rng, K, SE3(), 2, 8);
    const Eigen::Vector2d u2 = K.project(T21 * X);
    if (u2.x() < 0 || u2.x() > 640 || u2.y() < 0 || u2.y() > 480) continue;
    p1.push_back(K.project(X) + Eigen::Vector2d(rng.normal(0.7), rng.normal(0.7)));
    p2.push_back(rng.uniform(0, 1) < 0.1
                     ? Eigen::Vector2d(rng.uniform(0, 640), rng.uniform(0, 480))
                     : Eigen::Vector2d(u2 + Eigen::Vector2d(rng.normal(0.7), rng.normal(0.7))));
  }
  bool ok = false;
  const double ms = median_ms(
      repetitions, [] {}, [&] { ok = initialize_two_view(K, p1, p2, TwoViewOptions{}).success; });
  std::printf("initialize_two_view 500 matches   median %7.3f ms  (success %d)\n", ms, ok ? 1 : 0);
}

void bench_pnp(int repetitions) {
  const PinholeK K = camera();
  Rng rng;
  const SE3 T(rng.rotation(0.5), Eigen::Vector3d(1, -0.5, 2));
  std::vector<Eigen::Vector2d> pixels;
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < 300; ++i) {
    points.push_back(point_in_view(rng, K, T.inverse(), 1, 8));
    pixels.push_back(rng.uniform(0, 1) < 0.3
                         ? Eigen::Vector2d(rng.uniform(0, 640), rng.uniform(0, 480))
                         : Eigen::Vector2d(K.project(T * points.back()) +
                                           Eigen::Vector2d(rng.normal(0.7), rng.normal(0.7))));
  }
  std::size_t inliers = 0;
  const double ms = median_ms(
      repetitions, [] {},
      [&] { inliers = solve_pnp_ransac(K, pixels, points, {}, PnpOptions{}).inliers.size(); });
  std::printf("solve_pnp_ransac 300 matches 30%%  median %7.3f ms  (inliers %zu)\n", ms, inliers);
}

// A local BA window of `window` keyframes (two fixed) along a 0.15 m-a-keyframe path, each of
// `point_count` points observed by every keyframe that sees it, solved with the dense and with
// the sparse Schur complement on the same inputs (BundleAdjustmentOptions::dense_schur_max_poses;
// the same solution, the ratio is the solver's).
void bench_ba(int repetitions, int window, int point_count) {
  const PinholeK K = camera();
  Rng rng;
  std::vector<SE3> gt;
  for (int k = 0; k < window; ++k) {
    gt.push_back(SE3(rng.rotation(2 * kDeg), Eigen::Vector3d(0.15 * k, 0.1 * std::sin(k), 0.05 * k)).inverse());
  }
  std::vector<Eigen::Vector3d> points_gt;
  std::vector<BaObservation> observations;
  for (int p = 0; p < point_count; ++p) {
    points_gt.push_back(point_in_view(rng, K, gt[(p * 7) % window].inverse(), 3, 7));
    for (int k = 0; k < window; ++k) {
      const Eigen::Vector3d pc = gt[k] * points_gt.back();
      const Eigen::Vector2d uv = K.project(pc);
      if (pc.z() < 0.5 || uv.x() < 0 || uv.x() > 640 || uv.y() < 0 || uv.y() > 480) continue;
      observations.push_back({k, p, uv + Eigen::Vector2d(rng.normal(0.7), rng.normal(0.7)), 1.0, 0.0});
    }
  }
  std::vector<BaKeyframe> keyframes;
  std::vector<Eigen::Vector3d> points;
  BundleAdjustmentResult result;
  // 0: the native solver (BaSolver::native), 1: Ceres' dense Schur, 2: Ceres' sparse Schur, all
  // from the same start; the native solution's largest pose difference to Ceres' dense one.
  const char* names[3] = {"native      ", "Ceres dense ", "Ceres sparse"};
  double ms[3] = {0, 0, 0};
  std::vector<BaKeyframe> solution[3];
  for (int solver = 0; solver < 3; ++solver) {
    BundleAdjustmentOptions options;
    options.max_seconds = 60;
    options.solver = solver == 0 ? BaSolver::native : BaSolver::ceres;
    if (solver == 2) options.dense_schur_max_poses = 0;
    Rng perturbation;  // the same start for every solver
    ms[solver] = median_ms(
        repetitions,
        [&] {
          keyframes.clear();
          for (int k = 0; k < window; ++k) {
            const bool fixed = k < 2;
            keyframes.push_back({fixed ? gt[k]
                                       : SE3(perturbation.rotation(1 * kDeg) * gt[k].rotation(),
                                             gt[k].translation() + 0.03 * perturbation.unit()),
                                 fixed});
          }
          points = points_gt;
          for (Eigen::Vector3d& X : points) X += 0.03 * perturbation.unit();
        },
        [&] { result = bundle_adjust(K, keyframes, points, observations, options); });
    solution[solver] = keyframes;
    std::printf("bundle_adjust %d kf (2 fixed), %zu pts, %zu obs, %s median %8.3f ms  (cost %.0f -> %.0f)\n", window,
                points.size(), observations.size(), names[solver], ms[solver], result.initial_cost,
                result.final_cost);
  }
  double max_dt = 0;
  for (int k = 0; k < window; ++k)
    max_dt = std::max(max_dt, (solution[0][k].T_cam_world.inverse().translation() -
                               solution[1][k].T_cam_world.inverse().translation())
                                  .norm());
  std::printf("  Ceres dense / native: %.2fx, Ceres sparse / native: %.2fx, Ceres dense / sparse: %.2fx; native vs "
              "Ceres dense: camera centres within %.2e m\n",
              ms[1] / ms[0], ms[2] / ms[0], ms[1] / ms[2], max_dt);
}

// The Jacobians as relative_pose_residual computed them before the closed form: central
// differences of the residual, 24 more SE3 logs per term.
void relative_pose_residual_numeric(const SE3& T_a, const SE3& T_b, const BaRelativePose& term,
                                    Eigen::Matrix<double, 6, 1>& r, Eigen::Matrix<double, 6, 6>& J_a,
                                    Eigen::Matrix<double, 6, 6>& J_b) {
  using Vector6d = Eigen::Matrix<double, 6, 1>;
  const SE3 measured_inverse = term.T_a_b.inverse();
  auto error = [&](const SE3& Ta, const SE3& Tb) -> Vector6d {
    return term.sqrt_information * (Ta * Tb.inverse() * measured_inverse).log();
  };
  r = error(T_a, T_b);
  constexpr double h = 1e-6;
  for (int k = 0; k < 6; ++k) {
    Vector6d d = Vector6d::Zero();
    d(k) = h;
    J_a.col(k) = (error(SE3::exp(d) * T_a, T_b) - error(SE3::exp(-d) * T_a, T_b)) / (2 * h);
    J_b.col(k) = (error(T_a, SE3::exp(d) * T_b) - error(T_a, SE3::exp(-d) * T_b)) / (2 * h);
  }
}

void bench_relative_residual(int repetitions) {
  Rng rng;
  constexpr int kTerms = 1000;
  std::vector<SE3> T_a, T_b;
  std::vector<BaRelativePose> terms(kTerms);
  for (int i = 0; i < kTerms; ++i) {
    T_a.push_back(SE3(rng.rotation(20 * kDeg), rng.unit()));
    T_b.push_back(SE3(rng.rotation(20 * kDeg), rng.unit()));
    terms[i].T_a_b = SE3(rng.rotation(2 * kDeg), 0.02 * rng.unit()) * T_a[i] * T_b[i].inverse();
  }
  Eigen::Matrix<double, 6, 1> r;
  Eigen::Matrix<double, 6, 6> J_a, J_b;
  double sink = 0;
  const double closed = median_ms(repetitions, [] {}, [&] {
    for (int i = 0; i < kTerms; ++i) {
      relative_pose_residual(T_a[i], T_b[i], terms[i], r, &J_a, &J_b);
      sink += J_a(0, 0) + J_b(5, 5);
    }
  });
  const double numeric = median_ms(repetitions, [] {}, [&] {
    for (int i = 0; i < kTerms; ++i) {
      relative_pose_residual_numeric(T_a[i], T_b[i], terms[i], r, J_a, J_b);
      sink += J_a(0, 0) + J_b(5, 5);
    }
  });
  std::printf("relative_pose_residual + Jacobians, %d terms: closed form %7.3f ms, central differences "
              "%7.3f ms (baseline), ratio %.1fx\n",
              kTerms, closed, numeric, numeric / closed);
  volatile double keep = sink;  // the loops' results stay observable, so they are not optimized away
  (void)keep;
}

// The native solver's dense Cholesky (schur::cholesky_solve, blocked, target_clones) against
// Eigen's LLT (this build's Eigen: SSE2) on the same SPD matrix, n^3 / 3 flops each.
void bench_cholesky(int repetitions, int n) {
  Rng rng;
  Eigen::MatrixXd G(n, n);
  for (int j = 0; j < n; ++j)
    for (int i = 0; i < n; ++i) G(i, j) = rng.normal(1);
  const Eigen::MatrixXd A = G * G.transpose() + n * Eigen::MatrixXd::Identity(n, n);
  const Eigen::VectorXd b = Eigen::VectorXd::Ones(n);
  Eigen::VectorXd x_eigen(n), x_native(n);
  Eigen::MatrixXd work;
  const double eigen_ms = median_ms(repetitions, [&] { work = A; }, [&] {
    const Eigen::LLT<Eigen::MatrixXd> llt(work);
    x_eigen = llt.solve(b);
  });
  const double native_ms = median_ms(repetitions, [&] { work = A; }, [&] {
    if (!schur::cholesky_solve(work.data(), n, work.outerStride(), b.data(), x_native.data())) x_native.setZero();
  });
  const double gflop = std::pow(static_cast<double>(n), 3) / 3.0 * 1e-9;
  std::printf("dense Cholesky + solve n=%4d: Eigen LLT %8.3f ms (%5.1f GFLOP/s), native %8.3f ms (%5.1f GFLOP/s), "
              "%.2fx; solutions within %.1e (relative)\n",
              n, eigen_ms, gflop / (eigen_ms * 1e-3), native_ms, gflop / (native_ms * 1e-3), eigen_ms / native_ms,
              (x_native - x_eigen).norm() / x_eigen.norm());
}

}  // namespace

int main(int argc, char** argv) {
  const int repetitions = argc > 1 ? std::max(1, std::atoi(argv[1])) : 50;
  bench_pose(repetitions, 300, false);
  bench_pose(repetitions, 1000, false);
  bench_pose(repetitions, 300, true);
  bench_pose(repetitions, 1000, true);
  bench_two_view(std::max(1, repetitions / 5));
  bench_pnp(repetitions);
  bench_ba(std::max(1, repetitions / 5), 10, 1000);
  bench_ba(std::max(1, repetitions / 10), 40, 3000);
  bench_ba(std::max(1, repetitions / 20), 100, 5000);
  bench_ba(std::max(1, repetitions / 40), 200, 10000);
  bench_ba(std::max(1, repetitions / 40), 300, 15000);
  bench_relative_residual(repetitions);
  for (const int n : {60, 240, 600, 1200, 1920}) bench_cholesky(std::max(3, repetitions / (n >= 1200 ? 10 : 2)), n);
  return 0;
}
