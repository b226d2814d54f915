#include "sim3.h"

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <Eigen/SVD>
#include <algorithm>
#include <cmath>
#include <random>

namespace orbeez::orb::loop {

bool align_points(const std::vector<Eigen::Vector3d>& x, const std::vector<Eigen::Vector3d>& y, bool with_scale,
                  Sim3& out) {
  const std::size_t n = x.size();
  if (n < 3 || y.size() != n) return false;
  Eigen::Vector3d mx = Eigen::Vector3d::Zero(), my = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    mx += x[i];
    my += y[i];
  }
  mx /= static_cast<double>(n);
  my /= static_cast<double>(n);
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  double var_x = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d a = x[i] - mx, b = y[i] - my;
    cov += b * a.transpose();
    var_x += a.squaredNorm();
  }
  cov /= static_cast<double>(n);
  var_x /= static_cast<double>(n);
  if (!(var_x > 1e-18) || !cov.allFinite()) return false;
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d sv = svd.singularValues();
  // Collinear (or coincident) points leave the rotation about their line undetermined.
  if (!(sv(1) > 1e-9 * std::max(sv(0), 1e-300))) return false;
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  if (svd.matrixU().determinant() * svd.matrixV().determinant() < 0) D(2, 2) = -1;  // a reflection otherwise
  const Eigen::Matrix3d R = svd.matrixU() * D * svd.matrixV().transpose();
  const double s = with_scale ? (sv.asDiagonal() * D).trace() / var_x : 1.0;
  if (!(s > 0) || !std::isfinite(s)) return false;
  out = Sim3(Eigen::Quaterniond(R), my - s * (R * mx), s);
  return true;
}

namespace {

double reprojection_chi(const PinholeK& K, const Eigen::Vector3d& p, const Eigen::Vector2d& pixel, double sigma2) {
  if (!(p.z() > 0)) return std::numeric_limits<double>::infinity();
  return (K.project(p) - pixel).squaredNorm() / sigma2;
}

}  // namespace

bool sim3_inlier(const PinholeK& K, const Sim3Match& m, const Sim3& S_12, const Sim3& S_21, double chi2) {
  return reprojection_chi(K, S_12 * m.p2, m.pixel1, m.sigma2_1) < chi2 &&
         reprojection_chi(K, S_21 * m.p1, m.pixel2, m.sigma2_2) < chi2;
}

Sim3Result estimate_sim3_ransac(const PinholeK& K, const std::vector<Sim3Match>& matches, const Sim3Options& options) {
  Sim3Result result;
  const int n = static_cast<int>(matches.size());
  if (n < std::max(3, options.min_inliers)) {
    result.failure = "too few matches (" + std::to_string(n) + ")";
    return result;
  }
  std::mt19937_64 rng(options.seed);
  std::uniform_int_distribution<int> pick(0, n - 1);
  std::vector<int> best_inliers;
  Sim3 best;
  for (int it = 0; it < options.max_iterations; ++it) {
    int a = pick(rng), b = pick(rng), c = pick(rng);
    if (a == b || a == c || b == c) continue;
    Sim3 S;
    if (!align_points({matches[static_cast<std::size_t>(a)].p2, matches[static_cast<std::size_t>(b)].p2,
                       matches[static_cast<std::size_t>(c)].p2},
                      {matches[static_cast<std::size_t>(a)].p1, matches[static_cast<std::size_t>(b)].p1,
                       matches[static_cast<std::size_t>(c)].p1},
                      !options.fix_scale, S))
      continue;
    const Sim3 S_21 = S.inverse();
    std::vector<int> inliers;
    for (int i = 0; i < n; ++i)
      if (sim3_inlier(K, matches[static_cast<std::size_t>(i)], S, S_21, options.chi2)) inliers.push_back(i);
    if (inliers.size() > best_inliers.size()) {
      best_inliers = std::move(inliers);
      best = S;
      // Early exit once the set is overwhelming (ORB-SLAM2 stops at its RANSAC probability).
      if (best_inliers.size() > 0.9 * n) break;
    }
  }
  if (static_cast<int>(best_inliers.size()) < options.min_inliers) {
    result.failure = "RANSAC found " + std::to_string(best_inliers.size()) + " inliers of " + std::to_string(n) +
                     " (need " + std::to_string(options.min_inliers) + ")";
    return result;
  }
  // Re-estimate from all inliers, and keep the re-estimate only if it explains at least as many.
  std::vector<Eigen::Vector3d> x, y;
  for (int i : best_inliers) {
    x.push_back(matches[static_cast<std::size_t>(i)].p2);
    y.push_back(matches[static_cast<std::size_t>(i)].p1);
  }
  Sim3 refit;
  if (align_points(x, y, !options.fix_scale, refit)) {
    const Sim3 refit_21 = refit.inverse();
    std::vector<int> inliers;
    for (int i = 0; i < n; ++i)
      if (sim3_inlier(K, matches[static_cast<std::size_t>(i)], refit, refit_21, options.chi2)) inliers.push_back(i);
    if (inliers.size() >= best_inliers.size()) {
      best_inliers = std::move(inliers);
      best = refit;
    }
  }
  result.success = true;
  result.S_12 = best;
  result.inliers = std::move(best_inliers);
  return result;
}

namespace {

// Two-way reprojection residual of one match under S_12 = (q, t, exp(log_s)).
struct Sim3ReprojectionCost {
  Sim3ReprojectionCost(const PinholeK& K, const Sim3Match& m) : K_(K), m_(m) {}
  template <typename T>
  bool operator()(const T* q, const T* t, const T* log_s, T* residual) const {
    const T s = ceres::exp(log_s[0]);
    // Ceres quaternions are (w, x, y, z).
    const T p2[3] = {T(m_.p2.x()), T(m_.p2.y()), T(m_.p2.z())};
    T rp2[3];
    ceres::UnitQuaternionRotatePoint(q, p2, rp2);
    const T x1[3] = {s * rp2[0] + t[0], s * rp2[1] + t[1], s * rp2[2] + t[2]};
    // Inverse: x2 = R^T (x1 - t) / s.
    const T qc[4] = {q[0], -q[1], -q[2], -q[3]};
    const T d[3] = {T(m_.p1.x()) - t[0], T(m_.p1.y()) - t[1], T(m_.p1.z()) - t[2]};
    T rd[3];
    ceres::UnitQuaternionRotatePoint(qc, d, rd);
    const T x2[3] = {rd[0] / s, rd[1] / s, rd[2] / s};
    const T w1 = T(1.0 / std::sqrt(m_.sigma2_1)), w2 = T(1.0 / std::sqrt(m_.sigma2_2));
    if (x1[2] <= T(1e-9) || x2[2] <= T(1e-9)) {  // behind a camera: a large constant penalty
      for (int i = 0; i < 4; ++i) residual[i] = T(1e3);
      return true;
    }
    residual[0] = w1 * (T(K_.fx) * x1[0] / x1[2] + T(K_.cx) - T(m_.pixel1.x()));
    residual[1] = w1 * (T(K_.fy) * x1[1] / x1[2] + T(K_.cy) - T(m_.pixel1.y()));
    residual[2] = w2 * (T(K_.fx) * x2[0] / x2[2] + T(K_.cx) - T(m_.pixel2.x()));
    residual[3] = w2 * (T(K_.fy) * x2[1] / x2[2] + T(K_.cy) - T(m_.pixel2.y()));
    return true;
  }
  PinholeK K_;
  Sim3Match m_;
};

}  // namespace

int refine_sim3(const PinholeK& K, const std::vector<Sim3Match>& matches, Sim3& S_12, std::vector<bool>& inlier,
                bool fix_scale, double chi2) {
  inlier.resize(matches.size(), true);
  double q[4] = {S_12.q.w(), S_12.q.x(), S_12.q.y(), S_12.q.z()};
  double t[3] = {S_12.t.x(), S_12.t.y(), S_12.t.z()};
  double log_s[1] = {std::log(S_12.s)};
  for (int round = 0; round < 2; ++round) {
    ceres::Problem problem;
    int used = 0;
    for (std::size_t i = 0; i < matches.size(); ++i) {
      if (!inlier[i]) continue;
      auto* cost = new ceres::AutoDiffCostFunction<Sim3ReprojectionCost, 4, 4, 3, 1>(new Sim3ReprojectionCost(K, matches[i]));
      problem.AddResidualBlock(cost, round == 0 ? new ceres::HuberLoss(std::sqrt(chi2)) : nullptr, q, t, log_s);
      ++used;
    }
    if (used < 3) break;
    problem.SetManifold(q, new ceres::QuaternionManifold());
    if (fix_scale) problem.SetParameterBlockConstant(log_s);
    ceres::Solver::Options o;
    o.max_num_iterations = 5;
    o.linear_solver_type = ceres::DENSE_QR;
    o.num_threads = 1;
    ceres::Solver::Summary summary;
    ceres::Solve(o, &problem, &summary);
    if (!summary.IsSolutionUsable()) break;
    S_12 = Sim3(Eigen::Quaterniond(q[0], q[1], q[2], q[3]), Eigen::Vector3d(t[0], t[1], t[2]), std::exp(log_s[0]));
    const Sim3 S_21 = S_12.inverse();
    for (std::size_t i = 0; i < matches.size(); ++i)
      if (inlier[i]) inlier[i] = sim3_inlier(K, matches[i], S_12, S_21, chi2);
  }
  return static_cast<int>(std::count(inlier.begin(), inlier.end(), true));
}

}  // namespace orbeez::orb::loop
