// Pose-only optimization (paper Eq. 6, ORB-SLAM2's Optimizer::PoseOptimization) with Ceres and
// analytic Jacobians on the left SE3 tangent.
#include <cmath>
#include <memory>
#include <vector>

#include "ceres_terms.h"
#include "orb_geometry.h"

namespace orbeez::orb {

void reprojection_jacobian(const PinholeK& K, const sdk::SE3& T_cam_world, const Eigen::Vector3d& point_world,
                           const Eigen::Vector2d& pixel, Eigen::Vector2d& residual,
                           Eigen::Matrix<double, 2, 6>& J_pose, Eigen::Matrix<double, 2, 3>& J_point) {
  double pose[7];
  detail::pack_pose(T_cam_world, pose);
  Eigen::Matrix<double, 2, 7, Eigen::RowMajor> J7;
  Eigen::Matrix<double, 2, 3, Eigen::RowMajor> J3;
  if (!detail::evaluate_observation<2>(K, pose, point_world.data(), pixel, 1.0, residual.data(), J7.data(),
                                       J3.data())) {
    // Behind the camera the projection (and so the residual) is undefined.
    residual.setConstant(std::numeric_limits<double>::quiet_NaN());
    J_pose.setConstant(std::numeric_limits<double>::quiet_NaN());
    J_point.setConstant(std::numeric_limits<double>::quiet_NaN());
    return;
  }
  J_pose = J7.leftCols<6>();
  J_point = J3;
}

namespace {

// One observation's term: which residual size it uses and its Ceres objects (owned here, the
// problem does not take ownership so the flags can be flipped between rounds).
struct PoseTerm {
  int observation = 0;
  std::unique_ptr<detail::PoseOnlyCost<2>> mono;
  std::unique_ptr<detail::PoseOnlyCost<3>> depth;
  double chi2(const double* pose) const { return mono ? mono->chi2(pose) : depth->chi2(pose); }
  void set_active(bool active) {
    if (mono) {
      mono->active = active;
    } else {
      depth->active = active;
    }
  }
};

bool finite_observation(const PoseObservation& o) {
  return o.pixel.allFinite() && o.point_world.allFinite() && std::isfinite(o.inv_sigma2) &&
         o.inv_sigma2 > 0 && std::isfinite(o.depth);
}

}  // namespace

int optimize_pose(const PinholeK& K, std::vector<PoseObservation>& observations, sdk::SE3& T_cam_world,
                  const PoseOptimizationOptions& options) {
  if (!detail::valid_intrinsics(K) || !T_cam_world.translation().allFinite() ||
      !T_cam_world.rotation().coeffs().allFinite()) {
    return 0;
  }
  // Observations flagged by the caller, or unusable (non-finite, no information), take no part.
  std::vector<PoseTerm> terms;
  terms.reserve(observations.size());
  for (std::size_t i = 0; i < observations.size(); ++i) {
    PoseObservation& o = observations[i];
    if (o.outlier) continue;
    if (!finite_observation(o)) {
      o.outlier = true;
      continue;
    }
    PoseTerm term;
    term.observation = static_cast<int>(i);
    const double sqrt_info = std::sqrt(o.inv_sigma2);
    if (detail::uses_depth(K, o.depth)) {
      term.depth = std::make_unique<detail::PoseOnlyCost<3>>(
          K, o.point_world, detail::measurement<3>(K, o.pixel, o.depth), sqrt_info);
    } else {
      term.mono = std::make_unique<detail::PoseOnlyCost<2>>(K, o.point_world, o.pixel, sqrt_info);
    }
    terms.push_back(std::move(term));
  }
  if (terms.size() < 3) return 0;

  detail::SwitchableHuberLoss huber_mono(std::sqrt(options.chi2_mono));
  detail::SwitchableHuberLoss huber_depth(std::sqrt(options.chi2_depth));
  detail::LeftSe3Manifold manifold;
  ceres::Problem::Options problem_options;
  problem_options.cost_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  problem_options.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  problem_options.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(problem_options);

  double initial_pose[7], pose[7];
  detail::pack_pose(T_cam_world, initial_pose);
  std::copy(initial_pose, initial_pose + 7, pose);
  problem.AddParameterBlock(pose, 7, &manifold);
  for (PoseTerm& term : terms) {
    if (term.mono) {
      problem.AddResidualBlock(term.mono.get(), options.robust ? &huber_mono : nullptr, pose);
    } else {
      problem.AddResidualBlock(term.depth.get(), options.robust ? &huber_depth : nullptr, pose);
    }
  }

  ceres::Solver::Options solver_options;
  solver_options.linear_solver_type = ceres::DENSE_NORMAL_CHOLESKY;  // one 6-dof block: J^T J is 6x6
  solver_options.max_num_iterations = std::max(1, options.iterations_per_round);
  solver_options.num_threads = 1;
  solver_options.logging_type = ceres::SILENT;
  solver_options.minimizer_progress_to_stdout = false;

  // Outlier flags at the current estimate. Start "all in" like ORB-SLAM2.
  std::vector<char> outlier(terms.size(), 0);
  double result_pose[7];
  std::copy(initial_pose, initial_pose + 7, result_pose);
  bool optimized = false;
  const int rounds = std::max(1, options.rounds);
  for (int round = 0; round < rounds; ++round) {
    // ORB-SLAM2 restarts every round from the input pose with the current inlier set, so a pose
    // dragged by outliers in round 0 does not bias the later rounds. A point behind the camera
    // at that pose cannot be linearized and sits the round out.
    std::copy(initial_pose, initial_pose + 7, pose);
    int active = 0;
    for (std::size_t k = 0; k < terms.size(); ++k) {
      const bool in = outlier[k] == 0 && std::isfinite(terms[k].chi2(pose));
      terms[k].set_active(in);
      active += in ? 1 : 0;
    }
    if (active < 3) break;
    // Huber in all but the last round (ORB-SLAM2: robust kernel removed after round 2 of 4).
    huber_mono.enabled = huber_depth.enabled = round < rounds - 1;

    ceres::Solver::Summary summary;
    ceres::Solve(solver_options, &problem, &summary);
    if (!summary.IsSolutionUsable()) break;
    std::copy(pose, pose + 7, result_pose);
    optimized = true;
    // Re-classify every term, outliers included: a correspondence can come back (chi2 test of
    // Eq. 6's e^T Omega e at 95%).
    for (std::size_t k = 0; k < terms.size(); ++k) {
      const double threshold = terms[k].mono ? options.chi2_mono : options.chi2_depth;
      outlier[k] = terms[k].chi2(pose) > threshold ? 1 : 0;
    }
  }
  if (!optimized) return 0;

  T_cam_world = detail::unpack_pose(result_pose);
  int inliers = 0;
  for (std::size_t k = 0; k < terms.size(); ++k) {
    observations[terms[k].observation].outlier = outlier[k] != 0;
    inliers += outlier[k] == 0 ? 1 : 0;
  }
  return inliers;
}

}  // namespace orbeez::orb
