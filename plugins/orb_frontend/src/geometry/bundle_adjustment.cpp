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
#include "schur_kernels.h"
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


// ---------------------------------------------------------------------------------------------
// The native stage solver (BundleAdjustmentOptions::solver == native): Levenberg-Marquardt on
// the reduced camera system, the same iteration Ceres' DENSE_SCHUR path makes, without its
// general-problem bookkeeping (per-solve program and block-structure building, a mutex per cell
// update). Per iteration, with r_i and J_i = [A_i (pose, 6 cols) | B_i (point, 3 cols)] of every
// observation (IRLS-weighted by sqrt(rho') in the robust stage, which is what Ceres' corrector
// does for Huber, whose rho'' <= 0):
//   U_k = sum A^T A, V_p = sum B^T B, W_i = A_i^T B_i, g = J^T r, all damped by diag / radius;
//   S = U - sum_p sum_{i,j in p} W_i V_p^-1 W_j^T,  S dx = -g_k + sum W V^-1 g_p  (dense Cholesky,
//   schur_kernels.h),
//   dp = V_p^-1 (-g_p - sum_i W_i^T dx_k(i)).
// Steps follow Ceres' LevenbergMarquardtStrategy: initial radius 1e4, ratio of actual to model
// cost change > 1e-3 accepts (radius /= max(1/3, 1 - (2 rho - 1)^3)), else radius /= nu, nu *= 2;
// a trial step that puts a point behind a camera is rejected (Ceres gives up after 5 such steps
// in a row; this solver goes on shrinking the radius). It stops at the iteration count, the time
// cap, a candidate changing the cost by at most 1e-6 of it (not applied, as in Ceres) or a step
// below 1e-8 of the parameters' size.
// Relative-pose terms add their blocks to U and S directly. Single-threaded and deterministic.
struct NativeStageOutcome {
  bool usable = true;
  int iterations = 0;  // iterations completed (successful or not), as Ceres' summary counts them
};

template <int kRows>
struct ObservationLinearization {
  Eigen::Matrix<double, kRows, 1> r;
  Eigen::Matrix<double, kRows, 6> A;  // d r / d left tangent of the pose
  Eigen::Matrix<double, kRows, 3> B;  // d r / d point
};

// The residual and tangent Jacobians of one observation at its pose and point (the cost's own
// Evaluate: the pose Jacobian's first 6 ambient columns are the left-tangent one).
template <int kRows>
ObservationLinearization<kRows> linearize_observation(const detail::PosePointCost<kRows>& cost, double* const* params) {
  ObservationLinearization<kRows> lin;
  Eigen::Matrix<double, kRows, 7, Eigen::RowMajor> J7;
  Eigen::Matrix<double, kRows, 3, Eigen::RowMajor> J3;
  double* jacobians[2] = {J7.data(), J3.data()};
  cost.Evaluate(params, lin.r.data(), jacobians);
  lin.A = J7.template leftCols<6>();
  lin.B = J3;
  return lin;
}

NativeStageOutcome solve_stage_native(const std::vector<BaTerm>& terms, const std::vector<BaObservation>& observations,
                                      const std::vector<int>& active, bool robust, int max_iterations,
                                      const BundleAdjustmentOptions& options, const std::vector<BaKeyframe>& keyframes,
                                      const std::vector<BaRelativePose>& relative,
                                      std::vector<std::array<double, 7>>& poses, std::vector<Eigen::Vector3d>& points,
                                      double seconds_left, StopCallback& callback) {
  NativeStageOutcome outcome;
  const auto start = std::chrono::steady_clock::now();
  const double delta_mono = std::sqrt(options.chi2_mono), delta_depth = std::sqrt(options.chi2_depth);
  // Free pose slots (fixed keyframes stay constant) and the points in the stage.
  std::vector<int> slot(keyframes.size(), -1);
  int free_poses = 0;
  auto use_pose = [&](int k) {
    if (!keyframes[static_cast<std::size_t>(k)].fixed && slot[static_cast<std::size_t>(k)] < 0)
      slot[static_cast<std::size_t>(k)] = free_poses++;
  };
  for (int i : active) use_pose(observations[static_cast<std::size_t>(i)].keyframe);
  for (const BaRelativePose& r : relative) {
    use_pose(r.keyframe_a);
    use_pose(r.keyframe_b);
  }
  std::vector<int> point_slot(points.size(), -1);
  std::vector<int> stage_points;
  for (int i : active) {
    const int p = observations[static_cast<std::size_t>(i)].point;
    if (point_slot[static_cast<std::size_t>(p)] < 0) {
      point_slot[static_cast<std::size_t>(p)] = static_cast<int>(stage_points.size());
      stage_points.push_back(p);
    }
  }
  // Observations grouped by point (the Schur complement's per-point sums), as positions in `active`.
  std::vector<std::vector<int>> by_point(stage_points.size());
  for (std::size_t a = 0; a < active.size(); ++a) {
    const int p = observations[static_cast<std::size_t>(active[a])].point;
    by_point[static_cast<std::size_t>(point_slot[static_cast<std::size_t>(p)])].push_back(static_cast<int>(a));
  }

  // IRLS weight sqrt(rho'(s)) and rho(s) of the Huber kernel on s = chi2.
  auto robustify = [&](const BaTerm& term, double chi2, double& rho) {
    const double delta = term.mono ? delta_mono : delta_depth;
    if (!robust || chi2 <= delta * delta) {
      rho = chi2;
      return 1.0;
    }
    const double root = std::sqrt(chi2);
    rho = 2.0 * delta * root - delta * delta;
    return std::sqrt(delta / root);
  };
  // 0.5 sum rho over the stage's observations plus the relative terms; +inf when a point is
  // behind its camera or a term is not finite.
  auto cost_at = [&](const std::vector<std::array<double, 7>>& x_poses, const std::vector<Eigen::Vector3d>& x_points) {
    double cost = 0;
    for (int i : active) {
      const BaObservation& o = observations[static_cast<std::size_t>(i)];
      const double chi2 = terms[static_cast<std::size_t>(i)].chi2(x_poses[static_cast<std::size_t>(o.keyframe)].data(),
                                                                    x_points[static_cast<std::size_t>(o.point)].data());
      if (!std::isfinite(chi2)) return std::numeric_limits<double>::infinity();
      double rho = 0;
      robustify(terms[static_cast<std::size_t>(i)], chi2, rho);
      cost += 0.5 * rho;
    }
    for (const BaRelativePose& r : relative) {
      Eigen::Matrix<double, 6, 1> e;
      relative_pose_residual(detail::unpack_pose(x_poses[static_cast<std::size_t>(r.keyframe_a)].data()),
                             detail::unpack_pose(x_poses[static_cast<std::size_t>(r.keyframe_b)].data()), r, e, nullptr,
                             nullptr);
      if (!e.allFinite()) return std::numeric_limits<double>::infinity();
      cost += 0.5 * e.squaredNorm();
    }
    return cost;
  };

  const int np = static_cast<int>(stage_points.size());
  const int n6 = 6 * free_poses;
  Eigen::MatrixXd S(n6, n6);
  Eigen::VectorXd g_pose(n6), b(n6), dx(n6), lm_pose(n6);
  std::vector<Eigen::Matrix3d> V(static_cast<std::size_t>(np)), V_inv(static_cast<std::size_t>(np));
  std::vector<Eigen::Vector3d> g_point(static_cast<std::size_t>(np)), lm_point(static_cast<std::size_t>(np)),
      dp(static_cast<std::size_t>(np));
  std::vector<Eigen::Matrix<double, 6, 3>> W(active.size());  // by position in `active`
  // Of one point's observations with a free pose: Y_i = W_i V^-1 (6x3 column-major, back to
  // back), their pose slots and their W_i.
  std::vector<double> Y;
  std::vector<int> ks;
  std::vector<const double*> W_free;
  // sum_p sum_{i,j in p} W_i V_p^-1 W_j^T on and above the diagonal, packed (schur_kernels.h).
  std::vector<double> reduction(schur::packed_size(free_poses));

  // Fills S with U (and the relative terms' pose-pose blocks), g, V and W at the current state.
  auto linearize = [&]() {
    S.setZero();
    g_pose.setZero();
    for (int q = 0; q < np; ++q) {
      V[static_cast<std::size_t>(q)].setZero();
      g_point[static_cast<std::size_t>(q)].setZero();
    }
    auto add = [&](std::size_t a, auto lin, double weight) {
      const BaObservation& o = observations[static_cast<std::size_t>(active[a])];
      lin.r *= weight;
      lin.A *= weight;
      lin.B *= weight;
      const int q = point_slot[static_cast<std::size_t>(o.point)];
      V[static_cast<std::size_t>(q)].noalias() += lin.B.transpose() * lin.B;
      g_point[static_cast<std::size_t>(q)].noalias() += lin.B.transpose() * lin.r;
      const int k = slot[static_cast<std::size_t>(o.keyframe)];
      if (k < 0) return;
      S.block<6, 6>(6 * k, 6 * k).noalias() += lin.A.transpose() * lin.A;
      g_pose.segment<6>(6 * k).noalias() += lin.A.transpose() * lin.r;
      W[a].noalias() = lin.A.transpose() * lin.B;
    };
    for (std::size_t a = 0; a < active.size(); ++a) {
      const int i = active[a];
      const BaObservation& o = observations[static_cast<std::size_t>(i)];
      const BaTerm& term = terms[static_cast<std::size_t>(i)];
      double* params[2] = {poses[static_cast<std::size_t>(o.keyframe)].data(), points[static_cast<std::size_t>(o.point)].data()};
      double rho = 0;
      if (term.mono) {
        const auto lin = linearize_observation(*term.mono, params);
        add(a, lin, robustify(term, lin.r.squaredNorm(), rho));
      } else {
        const auto lin = linearize_observation(*term.depth, params);
        add(a, lin, robustify(term, lin.r.squaredNorm(), rho));
      }
    }
    for (const BaRelativePose& r : relative) {
      Eigen::Matrix<double, 6, 1> e;
      Eigen::Matrix<double, 6, 6> J_a, J_b;
      relative_pose_residual(detail::unpack_pose(poses[static_cast<std::size_t>(r.keyframe_a)].data()),
                             detail::unpack_pose(poses[static_cast<std::size_t>(r.keyframe_b)].data()), r, e, &J_a, &J_b);
      const int a = slot[static_cast<std::size_t>(r.keyframe_a)], c = slot[static_cast<std::size_t>(r.keyframe_b)];
      if (a >= 0) {
        S.block<6, 6>(6 * a, 6 * a).noalias() += J_a.transpose() * J_a;
        g_pose.segment<6>(6 * a).noalias() += J_a.transpose() * e;
      }
      if (c >= 0) {
        S.block<6, 6>(6 * c, 6 * c).noalias() += J_b.transpose() * J_b;
        g_pose.segment<6>(6 * c).noalias() += J_b.transpose() * e;
      }
      if (a >= 0 && c >= 0) {
        S.block<6, 6>(6 * a, 6 * c).noalias() += J_a.transpose() * J_b;
        S.block<6, 6>(6 * c, 6 * a).noalias() += J_b.transpose() * J_a;
      }
    }
  };

  double cost = cost_at(poses, points);
  if (!std::isfinite(cost)) {
    outcome.usable = false;
    return outcome;
  }
  // Iteration 0: the initial evaluation (polled, as Ceres' callback is).
  ceres::IterationSummary summary;
  summary.iteration = 0;
  if (callback(summary) != ceres::SOLVER_CONTINUE) return outcome;
  double radius = 1e4, nu = 2.0;
  bool relinearize = true;
  Eigen::MatrixXd S_undamped;
  std::vector<std::array<double, 7>> trial_poses;
  std::vector<Eigen::Vector3d> trial_points;
  for (int iteration = 1; iteration <= max_iterations; ++iteration) {
    if (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() > seconds_left) break;
    if (relinearize) {
      linearize();
      S_undamped = S;  // U with the relative blocks, before damping and elimination
      relinearize = false;
    } else {
      S = S_undamped;
    }
    // Damping: diag(J^T J) / radius, the diagonal clamped to [1e-6, 1e32] as Ceres does.
    for (int j = 0; j < n6; ++j) {
      lm_pose(j) = std::clamp(S(j, j), 1e-6, 1e32) / radius;
      S(j, j) += lm_pose(j);
    }
    b = -g_pose;
    std::fill(reduction.begin(), reduction.end(), 0.0);
    bool solvable = true;
    for (int q = 0; q < np && solvable; ++q) {
      Eigen::Matrix3d Vd = V[static_cast<std::size_t>(q)];
      for (int j = 0; j < 3; ++j) {
        lm_point[static_cast<std::size_t>(q)](j) = std::clamp(Vd(j, j), 1e-6, 1e32) / radius;
        Vd(j, j) += lm_point[static_cast<std::size_t>(q)](j);
      }
      const Eigen::LLT<Eigen::Matrix3d> llt(Vd);
      if (llt.info() != Eigen::Success) {
        solvable = false;
        break;
      }
      V_inv[static_cast<std::size_t>(q)] = llt.solve(Eigen::Matrix3d::Identity());
      ks.clear();
      Y.clear();
      W_free.clear();
      for (int a : by_point[static_cast<std::size_t>(q)]) {
        const int k = slot[static_cast<std::size_t>(observations[static_cast<std::size_t>(active[static_cast<std::size_t>(a)])].keyframe)];
        if (k < 0) continue;  // a fixed pose has no row in S
        const Eigen::Matrix<double, 6, 3> Yk = W[static_cast<std::size_t>(a)] * V_inv[static_cast<std::size_t>(q)];
        b.segment<6>(6 * k).noalias() += Yk * g_point[static_cast<std::size_t>(q)];
        ks.push_back(k);
        Y.insert(Y.end(), Yk.data(), Yk.data() + 18);
        W_free.push_back(W[static_cast<std::size_t>(a)].data());
      }
      schur::accumulate_point(reduction.data(), static_cast<int>(ks.size()), ks.data(), Y.data(), W_free.data());
    }
    if (solvable && n6 > 0) {
      // S = U + damping - the reduction, both triangles (a pair of one point's observations in
      // one keyframe put both cross terms in its diagonal block), for the Cholesky.
      schur::subtract_packed(reduction.data(), free_poses, S.data(), S.outerStride());
      // Factored in place (S is refilled or reset from S_undamped before the next solve).
      solvable = schur::cholesky_solve(S.data(), n6, S.outerStride(), b.data(), dx.data()) && dx.allFinite();
    }
    bool accepted = false;
    if (solvable) {
      double step_sq = dx.squaredNorm(), x_sq = 0;
      for (int q = 0; q < np; ++q) {
        Eigen::Vector3d rhs = -g_point[static_cast<std::size_t>(q)];
        for (int a : by_point[static_cast<std::size_t>(q)]) {
          const int k = slot[static_cast<std::size_t>(observations[static_cast<std::size_t>(active[static_cast<std::size_t>(a)])].keyframe)];
          if (k >= 0) rhs.noalias() -= W[static_cast<std::size_t>(a)].transpose() * dx.segment<6>(6 * k);
        }
        dp[static_cast<std::size_t>(q)] = V_inv[static_cast<std::size_t>(q)] * rhs;
        step_sq += dp[static_cast<std::size_t>(q)].squaredNorm();
        x_sq += points[static_cast<std::size_t>(stage_points[static_cast<std::size_t>(q)])].squaredNorm();
      }
      for (std::size_t k = 0; k < keyframes.size(); ++k)
        if (slot[k] >= 0) x_sq += Eigen::Map<const Eigen::Matrix<double, 7, 1>>(poses[k].data()).squaredNorm();
      // The model's decrease for the damped step: 0.5 (-g^T d + d^T D d), D the damping added.
      double model = 0;
      for (int j = 0; j < n6; ++j) model += -g_pose(j) * dx(j) + lm_pose(j) * dx(j) * dx(j);
      for (int q = 0; q < np; ++q)
        for (int j = 0; j < 3; ++j)
          model += -g_point[static_cast<std::size_t>(q)](j) * dp[static_cast<std::size_t>(q)](j) +
                   lm_point[static_cast<std::size_t>(q)](j) * dp[static_cast<std::size_t>(q)](j) * dp[static_cast<std::size_t>(q)](j);
      model *= 0.5;
      if (std::sqrt(step_sq) <= 1e-8 * (std::sqrt(x_sq) + 1e-8)) break;  // parameter tolerance
      trial_poses = poses;
      trial_points = points;
      for (std::size_t k = 0; k < keyframes.size(); ++k) {
        if (slot[k] < 0) continue;
        const Eigen::Matrix<double, 6, 1> xi = dx.segment<6>(6 * slot[k]);
        detail::pack_pose(sdk::SE3::exp(xi) * detail::unpack_pose(poses[k].data()), trial_poses[k].data());
      }
      for (int q = 0; q < np; ++q)
        trial_points[static_cast<std::size_t>(stage_points[static_cast<std::size_t>(q)])] += dp[static_cast<std::size_t>(q)];
      const double trial_cost = cost_at(trial_poses, trial_points);
      // Function tolerance, as Ceres checks it: on the candidate, kept or not, before the
      // acceptance test; converged, the candidate is not applied and no callback follows.
      if (std::isfinite(trial_cost) && std::abs(cost - trial_cost) <= 1e-6 * cost) break;
      const double ratio = model > 0 ? (cost - trial_cost) / model : -1.0;
      if (std::isfinite(trial_cost) && ratio > 1e-3) {
        accepted = true;
        poses.swap(trial_poses);
        points.swap(trial_points);
        cost = trial_cost;
        radius = radius / std::max(1.0 / 3.0, 1.0 - std::pow(2.0 * ratio - 1.0, 3));
        radius = std::min(radius, 1e16);
        nu = 2.0;
        relinearize = true;
      }
    }
    if (!accepted) {
      radius /= nu;
      nu *= 2.0;
      if (radius < 1e-32) break;
    }
    // Counted as Ceres counts them: an iteration that ends in convergence (above) is not one.
    outcome.iterations = iteration;
    summary.iteration = iteration;
    if (callback(summary) != ceres::SOLVER_CONTINUE) break;
  }
  return outcome;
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
  // What is left of the wall-clock cap, read when a stage's solve starts.
  const auto seconds_left = [&] {
    return std::max(1e-3, options.max_seconds - std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  };
  auto solve = [&](const std::vector<char>& excluded, bool robust, int iterations) {
    // The stage's observations (a point behind its camera at the start has no defined residual:
    // left out this stage) and its free poses (the relative terms bring in theirs), for either
    // solver.
    std::vector<int> active;
    std::vector<char> free(keyframes.size(), 0);
    for (std::size_t i = 0; i < observations.size(); ++i) {
      if (excluded[i]) continue;
      const BaObservation& o = observations[i];
      if (!std::isfinite(terms[i].chi2(poses[o.keyframe].data(), points[o.point].data()))) continue;
      active.push_back(static_cast<int>(i));
      free[static_cast<std::size_t>(o.keyframe)] = !keyframes[static_cast<std::size_t>(o.keyframe)].fixed;
    }
    for (const BaRelativePose& r : relative)
      for (int k : {r.keyframe_a, r.keyframe_b}) free[static_cast<std::size_t>(k)] = !keyframes[static_cast<std::size_t>(k)].fixed;
    const int free_poses = static_cast<int>(std::count(free.begin(), free.end(), 1));
    const bool dense = free_poses <= options.dense_schur_max_poses;
    if (robust) {
      std::vector<char> in_stage(points.size(), 0);
      for (int i : active) in_stage[static_cast<std::size_t>(observations[static_cast<std::size_t>(i)].point)] = 1;
      result.free_poses = free_poses;
      result.stage_points = static_cast<int>(std::count(in_stage.begin(), in_stage.end(), 1));
      result.stage_observations = static_cast<int>(active.size());
    }
    // Beyond dense_schur_max_poses the sparse Ceres path below takes over from the native solver.
    if (options.solver == BaSolver::native && dense) {
      result.dense_schur = true;
      if (active.empty() && relative.empty()) return true;
      const NativeStageOutcome outcome = solve_stage_native(terms, observations, active, robust, iterations, options,
                                                            keyframes, relative, poses, points, seconds_left(), stop_callback);
      result.iterations += outcome.iterations;
      return outcome.usable || stop_callback.stopped;
    }
    ceres::Problem::Options problem_options;
    problem_options.cost_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    problem_options.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    problem_options.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    ceres::Problem problem(problem_options);
    std::vector<char> pose_added(keyframes.size(), 0);
    // A keyframe's pose block, added on first use (fixed ones constant).
    auto pose_block = [&](int k) {
      double* pose = poses[static_cast<std::size_t>(k)].data();
      if (!pose_added[static_cast<std::size_t>(k)]) {
        problem.AddParameterBlock(pose, 7, &manifold);
        if (keyframes[static_cast<std::size_t>(k)].fixed) problem.SetParameterBlockConstant(pose);
        pose_added[static_cast<std::size_t>(k)] = 1;
      }
      return pose;
    };
    for (int i : active) {
      const BaObservation& o = observations[static_cast<std::size_t>(i)];
      const BaTerm& term = terms[static_cast<std::size_t>(i)];
      ceres::LossFunction* loss = robust ? (term.mono ? &huber_mono : &huber_depth) : nullptr;
      problem.AddResidualBlock(term.cost(), loss, pose_block(o.keyframe), points[o.point].data());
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
    solver_options.linear_solver_type = dense ? ceres::DENSE_SCHUR : ceres::SPARSE_SCHUR;
    result.dense_schur = dense;
    solver_options.max_num_iterations = iterations;
    solver_options.num_threads = options.threads;
    solver_options.logging_type = ceres::SILENT;
    solver_options.minimizer_progress_to_stdout = false;
    solver_options.max_solver_time_in_seconds = seconds_left();
    if (options.stop || options.interrupt) solver_options.callbacks.push_back(&stop_callback);
    ceres::Solver::Summary summary;
    ceres::Solve(solver_options, &problem, &summary);
    result.iterations += std::max(0, static_cast<int>(summary.iterations.size()) - 1);  // without iteration 0, the initial evaluation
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
