// Pose-only optimization (paper Eq. 6, ORB-SLAM2's Optimizer::PoseOptimization) with analytic
// Jacobians on the left SE3 tangent, solved by a dedicated Levenberg-Marquardt on the 6x6 normal
// equations.
//
// Why not Ceres here (it was, up to this file's history): the problem has one 6-dof block and a
// few hundred 2- or 3-row residuals, solved 4 rounds x up to 10 iterations twice per frame. Ceres'
// per-Solve setup (program, evaluator, linear solver) and per-iteration bookkeeping (ambient 7-wide
// Jacobians times the manifold's PlusJacobian, block-sparse storage) cost several times the
// arithmetic itself; the tracker spent ~3 ms per 1000-point call in it (bench_orb_geometry). The
// iteration below is Ceres' own LM (the trust-region strategy of ceres::LEVENBERG_MARQUARDT with
// its default constants and stopping tests), so results match the Ceres solve to ~1e-9
// (geometry_pose_optimization_test compares the two on the same problems).
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include <Eigen/Cholesky>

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

using Matrix6 = Eigen::Matrix<double, 6, 6>;
using Vector6 = Eigen::Matrix<double, 6, 1>;

// One observation's term of Eq. 6: measured (u, v) or (u, v, u_r) and the whitening
// sqrt(1 / sigma_level^2); `rows` is 2 (monocular) or 3 (with the RGB-D virtual right coordinate).
struct PoseTerm {
  int observation = 0;
  int rows = 2;
  Eigen::Vector3d point{0, 0, 0};
  Eigen::Vector3d measured{0, 0, 0};
  double sqrt_info = 1;
  bool active = true;
};

// A pose as the solver iterates it: rotation matrix and translation of T_cam_world.
struct PoseState {
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  explicit PoseState(const sdk::SE3& T) : R(T.rotation_matrix()), t(T.translation()) {}
};

// Whitened residual e = sqrt_info * (measured - predicted) of one term at (R, t) (kRows = the
// term's rows), and optionally its Jacobian d e / d xi (kRows x 6) for the left increment
// xi = (rho, phi): d p_cam / d xi = [I | -[p_cam]x] (same derivation as
// detail::evaluate_observation). False when the point is not in front of the camera (no residual
// is defined there).
template <int kRows>
bool evaluate(const PinholeK& K, const PoseTerm& term, const PoseState& pose, Eigen::Matrix<double, kRows, 1>& e,
              Eigen::Matrix<double, kRows, 6>* J) {
  const Eigen::Vector3d p = pose.R * term.point + pose.t;
  if (!(p.z() > detail::kMinDepth)) return false;
  const double iz = 1.0 / p.z();
  const double u = K.fx * p.x() * iz + K.cx;
  const double v = K.fy * p.y() * iz + K.cy;
  e(0) = term.sqrt_info * (term.measured(0) - u);
  e(1) = term.sqrt_info * (term.measured(1) - v);
  if constexpr (kRows == 3) e(2) = term.sqrt_info * (term.measured(2) - (u - K.bf * iz));
  if (J == nullptr) return true;
  const double iz2 = iz * iz;
  const double s = -term.sqrt_info;
  // d e / d p_cam, then times [I | -[p]x]: column block 3-5 is (d e / d p) x p, row by row.
  Eigen::Matrix<double, kRows, 3> J_p;
  J_p.row(0) << s * K.fx * iz, 0.0, -s * K.fx * p.x() * iz2;
  J_p.row(1) << 0.0, s * K.fy * iz, -s * K.fy * p.y() * iz2;
  if constexpr (kRows == 3) J_p.row(2) << s * K.fx * iz, 0.0, s * (-K.fx * p.x() * iz2 + K.bf * iz2);
  J->template leftCols<3>() = J_p;
  J->template rightCols<3>() = -J_p * hat(p);
  return true;
}

// chi2 = e^T Omega e of a term at a pose; +inf when the point is behind the camera.
double term_chi2(const PinholeK& K, const PoseTerm& term, const PoseState& pose) {
  constexpr double kBehind = std::numeric_limits<double>::infinity();
  if (term.rows == 3) {
    Eigen::Vector3d e;
    return evaluate<3>(K, term, pose, e, nullptr) ? e.squaredNorm() : kBehind;
  }
  Eigen::Vector2d e;
  return evaluate<2>(K, term, pose, e, nullptr) ? e.squaredNorm() : kBehind;
}

// Robust weight of Eq. 6's kernel on the squared whitened residual s: Huber rho(s) = s (s <= a^2),
// 2 a sqrt(s) - a^2 otherwise (ceres::HuberLoss, g2o's Huber with delta a). The normal equations
// use rho'(s) as the weight of J^T J and J^T e: iteratively reweighted least squares, which is what
// both g2o and Ceres' Corrector do for a kernel whose rho'' <= 0.
struct Kernel {
  bool enabled = false;
  double delta2 = 0;  // a^2
  double rho(double s) const { return enabled && s > delta2 ? 2.0 * std::sqrt(delta2 * s) - delta2 : s; }
  double weight(double s) const { return enabled && s > delta2 ? std::sqrt(delta2 / s) : 1.0; }
};

struct Linearization {
  Matrix6 H = Matrix6::Zero();  // sum w J^T J
  Vector6 g = Vector6::Zero();  // sum w J^T e (gradient of the cost below)
  double cost = 0;              // 0.5 * sum rho(e^T e)
};

// Adds one term's w J^T J and w J^T e with fixed-size products (Eigen unrolls them). Not
// selfadjointView::rankUpdate: it dispatches this 6x6 update to its blocked dynamic-size kernel,
// which cost more than the whole rest of the solve.
template <int kRows>
void accumulate(const Eigen::Matrix<double, kRows, 6>& J, const Eigen::Matrix<double, kRows, 1>& e, double w,
                Linearization& out) {
  const Eigen::Matrix<double, 6, kRows> wJt = w * J.transpose();
  out.g.noalias() += wJt * e;
  out.H.noalias() += wJt * J;  // fixed 6 x kRows x 6: unrolled, the full square is cheaper than a loop
}

template <int kRows>
bool add_term(const PinholeK& K, const PoseTerm& term, const Kernel& kernel, const PoseState& pose,
              Linearization& out) {
  Eigen::Matrix<double, kRows, 1> e;
  Eigen::Matrix<double, kRows, 6> J;
  if (!evaluate<kRows>(K, term, pose, e, &J)) return false;
  const double s = e.squaredNorm();
  out.cost += kernel.rho(s);
  accumulate<kRows>(J, e, kernel.weight(s), out);
  return true;
}

// The normal equations and cost at `pose` over the active terms; false when one of them is behind
// the camera there (Ceres rejects such a trial step the same way: its cost function fails).
bool linearize(const PinholeK& K, const std::vector<PoseTerm>& terms, const Kernel& mono, const Kernel& depth,
               const PoseState& pose, Linearization& out) {
  out = Linearization{};
  for (const PoseTerm& term : terms) {
    if (!term.active) continue;
    const bool ok = term.rows == 3 ? add_term<3>(K, term, depth, pose, out) : add_term<2>(K, term, mono, pose, out);
    if (!ok) return false;
  }
  out.cost *= 0.5;
  return true;
}

// Ceres' default LEVENBERG_MARQUARDT trust region (trust_region_minimizer.cc,
// levenberg_marquardt_strategy.cc): the step solves (H + D / radius) dx = -g with
// D = diag(H) clamped to [1e-6, 1e32], initial radius 1e4; a step is taken when the relative
// decrease of the cost against the model's predicted decrease exceeds 1e-3, and then the radius
// grows by 1 / max(1/3, 1 - (2 rho - 1)^3); a rejected step divides it by v (2, doubling each
// time). Stops after `max_iterations` steps (taken or not, as Ceres counts them), when a trial
// step changes the cost by <= 1e-6 relative (function tolerance; the step is not taken), on a
// step <= 1e-8 (|x| + 1e-8) (parameter tolerance, |x| of the 7-double quaternion + translation
// block) or a gradient max-norm <= 1e-10. Returns whether a usable (finite) estimate came out;
// `T` holds it.
bool levenberg_marquardt(const PinholeK& K, const std::vector<PoseTerm>& terms, const Kernel& mono,
                         const Kernel& depth, int max_iterations, sdk::SE3& T) {
  constexpr double kInitialRadius = 1e4, kMaxRadius = 1e16, kMinRadius = 1e-32;
  constexpr double kMinDiagonal = 1e-6, kMaxDiagonal = 1e32;
  constexpr double kMinRelativeDecrease = 1e-3;
  constexpr double kFunctionTolerance = 1e-6, kParameterTolerance = 1e-8, kGradientTolerance = 1e-10;
  Linearization lin;
  if (!linearize(K, terms, mono, depth, PoseState(T), lin)) return false;
  double radius = kInitialRadius, decrease_factor = 2.0;
  for (int iteration = 0; iteration < max_iterations; ++iteration) {
    if (lin.g.lpNorm<Eigen::Infinity>() <= kGradientTolerance) break;
    Matrix6 A = lin.H;
    A.diagonal() += lin.H.diagonal().cwiseMax(kMinDiagonal).cwiseMin(kMaxDiagonal) / radius;
    const Vector6 dx = A.ldlt().solve(-lin.g);
    // |x| of the ambient block: the unit quaternion and the translation.
    const double x_norm = std::sqrt(1.0 + T.translation().squaredNorm());
    const bool finite_step = dx.allFinite();
    if (finite_step && dx.norm() <= kParameterTolerance * (x_norm + kParameterTolerance)) break;
    const sdk::SE3 T_new = finite_step ? sdk::SE3::exp(dx) * T : T;
    // The trial point is linearized right away (not only costed): nearly every step is taken,
    // and then that linearization is the next iteration's, one pass over the terms per step.
    Linearization lin_new;
    const double new_cost = finite_step && linearize(K, terms, mono, depth, PoseState(T_new), lin_new)
                                ? lin_new.cost
                                : std::numeric_limits<double>::infinity();
    // Converged when the trial step changes the cost by <= 1e-6 relative; as in Ceres the trial
    // point is then not taken.
    const double cost_change = lin.cost - new_cost;
    if (std::abs(cost_change) <= kFunctionTolerance * lin.cost) break;
    // Model decrease of the linearized cost: -(g^T dx + 0.5 dx^T H dx).
    const double model_decrease = finite_step ? -(lin.g.dot(dx) + 0.5 * dx.dot(lin.H * dx)) : 0.0;
    const double relative_decrease =
        std::isfinite(new_cost) && model_decrease > 0 ? cost_change / model_decrease : -1.0;
    if (relative_decrease > kMinRelativeDecrease) {
      T = T_new;
      lin = lin_new;
      const double r = 2.0 * relative_decrease - 1.0;
      radius = std::min(kMaxRadius, radius / std::max(1.0 / 3.0, 1.0 - r * r * r));
      decrease_factor = 2.0;
    } else {
      radius /= decrease_factor;
      decrease_factor *= 2.0;
      if (radius < kMinRadius) break;
    }
  }
  return T.translation().allFinite() && T.rotation().coeffs().allFinite();
}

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
    term.point = o.point_world;
    term.sqrt_info = std::sqrt(o.inv_sigma2);
    if (detail::uses_depth(K, o.depth)) {
      term.rows = 3;
      term.measured = detail::measurement<3>(K, o.pixel, o.depth);
    } else {
      term.rows = 2;
      term.measured << o.pixel, 0.0;
    }
    terms.push_back(term);
  }
  if (terms.size() < 3) return 0;

  Kernel huber_mono, huber_depth;
  huber_mono.delta2 = options.chi2_mono;
  huber_depth.delta2 = options.chi2_depth;
  const int iterations = std::max(1, options.iterations_per_round);


  // Outlier flags at the current estimate. Start "all in" like ORB-SLAM2.
  std::vector<char> outlier(terms.size(), 0);
  const PoseState initial_state(T_cam_world);
  sdk::SE3 result = T_cam_world;
  bool optimized = false;
  const int rounds = std::max(1, options.rounds);
  for (int round = 0; round < rounds; ++round) {
    // ORB-SLAM2 restarts every round from the input pose with the current inlier set, so a pose
    // dragged by outliers in round 0 does not bias the later rounds. A point behind the camera
    // at that pose cannot be linearized and sits the round out.
    int active = 0;
    for (std::size_t k = 0; k < terms.size(); ++k) {
      terms[k].active = outlier[k] == 0 && std::isfinite(term_chi2(K, terms[k], initial_state));
      active += terms[k].active ? 1 : 0;
    }
    if (active < 3) break;
    // Huber in all but the last round (ORB-SLAM2: robust kernel removed after round 2 of 4).
    huber_mono.enabled = huber_depth.enabled = options.robust && round < rounds - 1;

    sdk::SE3 T = T_cam_world;
    if (!levenberg_marquardt(K, terms, huber_mono, huber_depth, iterations, T)) break;
    result = T;
    optimized = true;
    // Re-classify every term, outliers included: a correspondence can come back (chi2 test of
    // Eq. 6's e^T Omega e at 95%).
    const PoseState state(T);
    for (std::size_t k = 0; k < terms.size(); ++k) {
      const double threshold = terms[k].rows == 2 ? options.chi2_mono : options.chi2_depth;
      outlier[k] = term_chi2(K, terms[k], state) > threshold ? 1 : 0;
    }
  }
  if (!optimized) return 0;

  T_cam_world = result;
  int inliers = 0;
  for (std::size_t k = 0; k < terms.size(); ++k) {
    observations[static_cast<std::size_t>(terms[k].observation)].outlier = outlier[k] != 0;
    inliers += outlier[k] == 0 ? 1 : 0;
  }
  return inliers;
}

}  // namespace orbeez::orb
