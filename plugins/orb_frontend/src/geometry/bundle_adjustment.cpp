// Local bundle adjustment (paper Eq. 7-8, ORB-SLAM2's Optimizer::LocalBundleAdjustment) with
// Ceres: keyframe poses on the left-SE3 manifold, points in R^3, analytic Jacobians, a Schur
// complement solver that eliminates the points first.
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "ceres_terms.h"
#include "orb_geometry.h"

namespace orbeez::orb {
namespace {

// Polls the caller's predicates after Ceres' initial evaluation and after every iteration.
// `stop` (shutdown) aborts: the solve reports cancelled and its inputs are restored.
// `interrupt` (ORB-SLAM2's abort-BA flag: a new keyframe waits) ends the solve at the current
// iterate, which Ceres writes back (SOLVER_TERMINATE_SUCCESSFULLY), so the iterations done so
// far are kept. It takes effect from a stage's first iteration on, never at its initial
// evaluation: a stage ended there would classify outliers at the unoptimized state.
class StopCallback final : public ceres::IterationCallback {
 public:
  StopCallback(const std::function<bool()>& stop, const std::function<bool()>& interrupt)
      : stop_(stop), interrupt_(interrupt) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary& summary) override {
    if (stop_ && stop_()) {
      stopped = true;
      return ceres::SOLVER_ABORT;
    }
    // Polled at iteration 0 too (the caller may count polls), but only obeyed after it.
    if (interrupt_ && interrupt_() && summary.iteration > 0) {
      interrupted = true;
      return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
    }
    return ceres::SOLVER_CONTINUE;
  }
  bool stopped = false;
  bool interrupted = false;

 private:
  const std::function<bool()>& stop_;
  const std::function<bool()>& interrupt_;
};

struct BaTerm {
  std::unique_ptr<detail::PosePointCost<2>> mono;
  std::unique_ptr<detail::PosePointCost<3>> depth;
  ceres::CostFunction* cost() const {
    return mono ? static_cast<ceres::CostFunction*>(mono.get())
                : static_cast<ceres::CostFunction*>(depth.get());
  }
  double chi2(const double* pose, const double* point) const {
    return mono ? mono->chi2(pose, point) : depth->chi2(pose, point);
  }
};

// Keyframe-to-keyframe term (BaRelativePose): 6 residuals, both poses on the left-SE3 manifold
// (Jacobians in the first 6 ambient columns, as ceres_terms.h's costs).
class RelativePoseCost final : public ceres::SizedCostFunction<6, 7, 7> {
 public:
  explicit RelativePoseCost(const BaRelativePose& term) : term_(term) {}
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    Eigen::Matrix<double, 6, 1> r;
    Eigen::Matrix<double, 6, 6> J_a, J_b;
    const bool want_a = jacobians != nullptr && jacobians[0] != nullptr;
    const bool want_b = jacobians != nullptr && jacobians[1] != nullptr;
    relative_pose_residual(detail::unpack_pose(parameters[0]), detail::unpack_pose(parameters[1]), term_, r,
                           want_a ? &J_a : nullptr, want_b ? &J_b : nullptr);
    Eigen::Map<Eigen::Matrix<double, 6, 1>>{residuals} = r;
    if (want_a) {
      Eigen::Map<Eigen::Matrix<double, 6, 7, Eigen::RowMajor>> J(jacobians[0]);
      J.leftCols<6>() = J_a;
      J.col(6).setZero();
    }
    if (want_b) {
      Eigen::Map<Eigen::Matrix<double, 6, 7, Eigen::RowMajor>> J(jacobians[1]);
      J.leftCols<6>() = J_b;
      J.col(6).setZero();
    }
    return r.allFinite();
  }

 private:
  BaRelativePose term_;
};

std::string validate(const PinholeK& K, const std::vector<BaKeyframe>& keyframes,
                     const std::vector<Eigen::Vector3d>& points,
                     const std::vector<BaObservation>& observations, const BundleAdjustmentOptions& options) {
  if (!detail::valid_intrinsics(K)) return "invalid intrinsics (fx, fy must be positive and finite, bf >= 0)";
  if (options.iterations < 1 || !(options.max_seconds > 0) || options.threads < 1) {
    return "invalid options (iterations >= 1, max_seconds > 0, threads >= 1)";
  }
  for (std::size_t k = 0; k < keyframes.size(); ++k) {
    const sdk::SE3& T = keyframes[k].T_cam_world;
    if (!T.translation().allFinite() || !T.rotation().coeffs().allFinite()) {
      return "keyframe " + std::to_string(k) + " has a non-finite pose";
    }
  }
  for (std::size_t p = 0; p < points.size(); ++p) {
    if (!points[p].allFinite()) return "point " + std::to_string(p) + " is not finite";
  }
  for (std::size_t i = 0; i < observations.size(); ++i) {
    const BaObservation& o = observations[i];
    if (o.keyframe < 0 || o.keyframe >= static_cast<int>(keyframes.size()) || o.point < 0 ||
        o.point >= static_cast<int>(points.size())) {
      return "observation " + std::to_string(i) + " refers to keyframe " + std::to_string(o.keyframe) +
             " / point " + std::to_string(o.point) + " out of range";
    }
    if (!o.pixel.allFinite() || !(o.inv_sigma2 > 0) || !std::isfinite(o.inv_sigma2) ||
        !std::isfinite(o.depth)) {
      return "observation " + std::to_string(i) + " has a non-finite pixel/depth or inv_sigma2 <= 0";
    }
  }
  return {};
}

// 0.5 * sum chi2 (Ceres' cost convention) over the observations not flagged in `outlier`.
double inlier_cost(const std::vector<BaTerm>& terms, const std::vector<BaObservation>& observations,
                   const std::vector<std::array<double, 7>>& poses,
                   const std::vector<Eigen::Vector3d>& points, const std::vector<char>& outlier) {
  double cost = 0;
  for (std::size_t i = 0; i < terms.size(); ++i) {
    if (outlier[i]) continue;
    cost += 0.5 * terms[i].chi2(poses[observations[i].keyframe].data(), points[observations[i].point].data());
  }
  return cost;
}

}  // namespace

BundleAdjustmentResult bundle_adjust(const PinholeK& K, std::vector<BaKeyframe>& keyframes,
                                     std::vector<Eigen::Vector3d>& points,
                                     const std::vector<BaObservation>& observations,
                                     const BundleAdjustmentOptions& options,
                                     const std::vector<BaRelativePose>& relative) {
  BundleAdjustmentResult result;
  result.failure = validate(K, keyframes, points, observations, options);
  for (std::size_t i = 0; i < relative.size() && result.failure.empty(); ++i) {
    const BaRelativePose& r = relative[i];
    const int n = static_cast<int>(keyframes.size());
    if (r.keyframe_a < 0 || r.keyframe_a >= n || r.keyframe_b < 0 || r.keyframe_b >= n || r.keyframe_a == r.keyframe_b ||
        !r.sqrt_information.allFinite() || !r.T_a_b.translation().allFinite() ||
        !r.T_a_b.rotation().coeffs().allFinite()) {
      result.failure = "relative pose term " + std::to_string(i) + " has keyframes out of range or non-finite values";
    }
  }
  if (!result.failure.empty()) return result;
  std::vector<std::unique_ptr<RelativePoseCost>> relative_costs;
  for (const BaRelativePose& r : relative) relative_costs.push_back(std::make_unique<RelativePoseCost>(r));
  result.outlier.assign(observations.size(), false);
  if (observations.empty() && relative.empty()) {
    result.ok = true;
    return result;
  }

  std::vector<std::array<double, 7>> poses(keyframes.size());
  for (std::size_t k = 0; k < keyframes.size(); ++k)
    detail::pack_pose(keyframes[k].T_cam_world, poses[k].data());
  const std::vector<Eigen::Vector3d> input_points = points;

  std::vector<BaTerm> terms(observations.size());
  for (std::size_t i = 0; i < observations.size(); ++i) {
    const BaObservation& o = observations[i];
    const double sqrt_info = std::sqrt(o.inv_sigma2);
    if (detail::uses_depth(K, o.depth)) {
      terms[i].depth = std::make_unique<detail::PosePointCost<3>>(
          K, detail::measurement<3>(K, o.pixel, o.depth), sqrt_info);
    } else {
      terms[i].mono = std::make_unique<detail::PosePointCost<2>>(K, o.pixel, sqrt_info);
    }
  }
  // Inputs kept to evaluate the initial cost once the final inlier set is known.
  const std::vector<std::array<double, 7>> input_poses = poses;

  detail::LeftSe3Manifold manifold;
  ceres::HuberLoss huber_mono(std::sqrt(options.chi2_mono)), huber_depth(std::sqrt(options.chi2_depth));
  const auto start = std::chrono::steady_clock::now();

  // One stage: the observations not excluded, robust or not. Returns Ceres' verdict.
  StopCallback stop_callback(options.stop, options.interrupt);
  auto solve = [&](const std::vector<char>& excluded, bool robust, int iterations) {
    ceres::Problem::Options problem_options;
    problem_options.cost_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    problem_options.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    problem_options.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    ceres::Problem problem(problem_options);
    std::vector<char> pose_added(keyframes.size(), 0);
    int free_poses = 0;
    // A keyframe's pose block, added on first use (fixed ones constant).
    auto pose_block = [&](int k) {
      double* pose = poses[static_cast<std::size_t>(k)].data();
      if (!pose_added[static_cast<std::size_t>(k)]) {
        problem.AddParameterBlock(pose, 7, &manifold);
        if (keyframes[static_cast<std::size_t>(k)].fixed) {
          problem.SetParameterBlockConstant(pose);
        } else {
          ++free_poses;
        }
        pose_added[static_cast<std::size_t>(k)] = 1;
      }
      return pose;
    };
    for (std::size_t i = 0; i < observations.size(); ++i) {
      if (excluded[i]) continue;
      const BaObservation& o = observations[i];
      // A point behind a camera at the start has no defined residual: leave it out this stage.
      if (!std::isfinite(terms[i].chi2(poses[o.keyframe].data(), points[o.point].data()))) continue;
      ceres::LossFunction* loss = robust ? (terms[i].mono ? &huber_mono : &huber_depth) : nullptr;
      problem.AddResidualBlock(terms[i].cost(), loss, pose_block(o.keyframe), points[o.point].data());
    }
    // Relative terms bring in their poses too.
    for (std::size_t i = 0; i < relative.size(); ++i) {
      double* pose_a = pose_block(relative[i].keyframe_a);  // a first: argument order is unspecified
      double* pose_b = pose_block(relative[i].keyframe_b);
      problem.AddResidualBlock(relative_costs[i].get(), nullptr, pose_a, pose_b);
    }
    if (problem.NumResidualBlocks() == 0) return true;
    ceres::Solver::Options solver_options;
    // Points are eliminated first (Ceres finds the independent set). The reduced camera system
    // of a BA window is nearly dense (the window is a covisibility neighbourhood), so a dense
    // Cholesky beats the sparse one's per-solve ordering and block bookkeeping up to a few hundred
    // poses (BundleAdjustmentOptions::dense_schur_max_poses; same solution either way).
    solver_options.linear_solver_type =
        free_poses <= options.dense_schur_max_poses ? ceres::DENSE_SCHUR : ceres::SPARSE_SCHUR;
    result.dense_schur = solver_options.linear_solver_type == ceres::DENSE_SCHUR;
    solver_options.max_num_iterations = iterations;
    solver_options.num_threads = options.threads;
    solver_options.logging_type = ceres::SILENT;
    solver_options.minimizer_progress_to_stdout = false;
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    solver_options.max_solver_time_in_seconds = std::max(1e-3, options.max_seconds - elapsed);
    if (options.stop || options.interrupt) solver_options.callbacks.push_back(&stop_callback);
    ceres::Solver::Summary summary;
    ceres::Solve(solver_options, &problem, &summary);
    return summary.IsSolutionUsable() || stop_callback.stopped;
  };
  // A cancelled BA changes nothing: the points Ceres moved in place are restored.
  auto cancelled = [&]() {
    if (!stop_callback.stopped) return false;
    points = input_points;
    result.cancelled = true;
    result.failure = "cancelled (stop requested)";
    return true;
  };
  auto classify = [&](std::vector<char>& outlier) {
    for (std::size_t i = 0; i < observations.size(); ++i) {
      const double threshold = terms[i].mono ? options.chi2_mono : options.chi2_depth;
      outlier[i] = terms[i].chi2(poses[observations[i].keyframe].data(),
                                 points[observations[i].point].data()) > threshold
                       ? 1
                       : 0;
    }
  };

  // Stage 1 (ORB-SLAM2: 5 iterations): robust solve over everything.
  std::vector<char> outlier(observations.size(), 0);
  const bool robust_ok = solve(outlier, true, std::max(1, options.iterations / 2));
  if (cancelled()) return result;
  if (!robust_ok) {
    result.failure = "Ceres found no usable solution in the robust stage";
    return result;
  }
  // Stage 2: chi-square outliers out, plain least squares on the rest.
  classify(outlier);
  // Interrupted in the robust stage: ORB-SLAM2 skips the second one (bDoMore = false) and keeps
  // the robust estimate with its chi-square outliers.
  if (!stop_callback.interrupted) {
    const bool plain_ok = solve(outlier, false, options.iterations);
    if (cancelled()) return result;
    if (!plain_ok) {
      result.failure = "Ceres found no usable solution after outlier removal";
      return result;
    }
    classify(outlier);
  }
  result.interrupted = stop_callback.interrupted;

  // A point with no inlier left is restored: nothing trustworthy moved it.
  std::vector<char> has_inlier(points.size(), 0);
  for (std::size_t i = 0; i < observations.size(); ++i) {
    if (!outlier[i]) has_inlier[observations[i].point] = 1;
  }
  for (std::size_t p = 0; p < points.size(); ++p) {
    if (!has_inlier[p]) points[p] = input_points[p];
  }
  for (std::size_t k = 0; k < keyframes.size(); ++k) {
    if (!keyframes[k].fixed) keyframes[k].T_cam_world = detail::unpack_pose(poses[k].data());
  }
  for (std::size_t i = 0; i < observations.size(); ++i) result.outlier[i] = outlier[i] != 0;
  // Both costs over the final inliers, so they measure the fit and not how many outliers exist.
  result.initial_cost = inlier_cost(terms, observations, input_poses, input_points, outlier);
  result.final_cost = inlier_cost(terms, observations, poses, points, outlier);
  result.ok = true;
  return result;
}

}  // namespace orbeez::orb
