// Monocular two-view initialization (paper Sec. IV-B; ORB-SLAM2's Initializer, Mur-Artal et al.
// 2015 Sec. IV): a homography H (planar / low-parallax scenes) and a fundamental matrix F
// (general scenes) computed in parallel RANSAC from the same 8-point minimal sets, scored by a
// chi-square-truncated symmetric transfer error, the model picked by R_H = S_H / (S_H + S_F),
// decomposed (H: Faugeras' 8 solutions, F: E = K^T F K, 4 solutions), and every candidate motion
// checked by triangulating the inliers (cheirality, reprojection error, parallax).
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/SVD>
#include <algorithm>
#include <array>
#include <cmath>
#include <numeric>
#include <random>
#include <exception>
#include <thread>
#include <vector>

#include "orb_geometry.h"

namespace orbeez::orb {
namespace {

constexpr int kMinimalSet = 8;
constexpr double kChi2OneDof = 3.841;  // 95% chi-square, 1 DOF: point-to-epipolar-line distance
constexpr double kChi2TwoDof = 5.991;  // 95% chi-square, 2 DOF: point-to-point transfer error
// cos of the parallax below which a triangulated point's depth sign is trustworthy (~0.36 deg);
// nearer-parallel rays count as consistent with every motion (ORB-SLAM2).
constexpr double kCosParallaxUsable = 0.99998;
constexpr double kRadToDeg = 180.0 / 3.14159265358979323846;

using MinimalSet = std::array<int, kMinimalSet>;
using Indices = std::vector<int>;

// Hartley normalization as ORB-SLAM2: centroid at the origin, mean absolute deviation 1 per axis.
struct Normalized {
  std::vector<Eigen::Vector2d> points;
  Eigen::Matrix3d T = Eigen::Matrix3d::Identity();  // normalized = T * pixel
};

Normalized normalize(const std::vector<Eigen::Vector2d>& pixels) {
  Normalized out;
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (const auto& p : pixels) mean += p;
  mean /= static_cast<double>(pixels.size());
  Eigen::Vector2d deviation = Eigen::Vector2d::Zero();
  for (const auto& p : pixels) deviation += (p - mean).cwiseAbs();
  deviation /= static_cast<double>(pixels.size());
  const double sx = deviation.x() > 0 ? 1.0 / deviation.x() : 1.0;
  const double sy = deviation.y() > 0 ? 1.0 / deviation.y() : 1.0;
  out.points.reserve(pixels.size());
  for (const auto& p : pixels) out.points.emplace_back(sx * (p.x() - mean.x()), sy * (p.y() - mean.y()));
  out.T << sx, 0, -sx * mean.x(), 0, sy, -sy * mean.y(), 0, 0, 1;
  return out;
}

// Null vector of an (n x 9) system via its 9x9 normal matrix: with normalized coordinates the
// squared condition number is harmless and this is ~10x cheaper than an SVD of A per hypothesis.
Eigen::Matrix<double, 9, 1> null_vector(const Eigen::Matrix<double, Eigen::Dynamic, 9>& A) {
  const Eigen::Matrix<double, 9, 9> AtA = A.transpose() * A;
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 9, 9>> eig(AtA);
  return eig.eigenvectors().col(0);  // eigenvalues ascending
}

// Normalized DLT for x2 ~ H21 x1 over the given matches: the 8 points of the shared minimal set
// (an over-determined DLT, as ORB-SLAM2) or all inliers for the final re-estimate.
template <typename IndexRange>
Eigen::Matrix3d homography_dlt(const Normalized& n1, const Normalized& n2, const IndexRange& set) {
  const int count = static_cast<int>(set.size());
  Eigen::Matrix<double, Eigen::Dynamic, 9> A(2 * count, 9);
  for (int k = 0; k < count; ++k) {
    const Eigen::Vector2d& a = n1.points[set[k]];
    const Eigen::Vector2d& b = n2.points[set[k]];
    A.row(2 * k) << 0, 0, 0, -a.x(), -a.y(), -1, b.y() * a.x(), b.y() * a.y(), b.y();
    A.row(2 * k + 1) << a.x(), a.y(), 1, 0, 0, 0, -b.x() * a.x(), -b.x() * a.y(), -b.x();
  }
  const Eigen::Matrix<double, 9, 1> h = null_vector(A);
  Eigen::Matrix3d Hn;
  Hn << h(0), h(1), h(2), h(3), h(4), h(5), h(6), h(7), h(8);
  return n2.T.inverse() * Hn * n1.T;
}

// Normalized 8-point algorithm for x2^T F21 x1 = 0 with the rank-2 constraint enforced.
template <typename IndexRange>
Eigen::Matrix3d fundamental_8point(const Normalized& n1, const Normalized& n2, const IndexRange& set) {
  const int count = static_cast<int>(set.size());
  Eigen::Matrix<double, Eigen::Dynamic, 9> A(count, 9);
  for (int k = 0; k < count; ++k) {
    const Eigen::Vector2d& a = n1.points[set[k]];
    const Eigen::Vector2d& b = n2.points[set[k]];
    A.row(k) << b.x() * a.x(), b.x() * a.y(), b.x(), b.y() * a.x(), b.y() * a.y(), b.y(), a.x(), a.y(), 1;
  }
  const Eigen::Matrix<double, 9, 1> f = null_vector(A);
  Eigen::Matrix3d Fn;
  Fn << f(0), f(1), f(2), f(3), f(4), f(5), f(6), f(7), f(8);
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(Fn, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Vector3d s = svd.singularValues();
  s(2) = 0;
  const Eigen::Matrix3d F_rank2 = svd.matrixU() * s.asDiagonal() * svd.matrixV().transpose();
  return n2.T.transpose() * F_rank2 * n1.T;
}

struct ModelScore {
  double score = 0;
  std::vector<char> inlier;
};

// Symmetric transfer error of H in both images; each side beyond the 2-DOF 95% gate makes the
// match an outlier, each side within it scores (gate - chi2).
ModelScore score_homography(const Eigen::Matrix3d& H21, const std::vector<Eigen::Vector2d>& p1,
                            const std::vector<Eigen::Vector2d>& p2, double inv_sigma2) {
  ModelScore out;
  out.inlier.assign(p1.size(), 0);
  const Eigen::Matrix3d H12 = H21.inverse();
  if (!H12.allFinite()) return out;
  for (std::size_t i = 0; i < p1.size(); ++i) {
    bool in = true;
    const Eigen::Vector3d to2 = H21 * p1[i].homogeneous();
    const double chi2_in2 = (p2[i] - to2.hnormalized()).squaredNorm() * inv_sigma2;
    if (!(chi2_in2 <= kChi2TwoDof)) {
      in = false;
    } else {
      out.score += kChi2TwoDof - chi2_in2;
    }
    const Eigen::Vector3d to1 = H12 * p2[i].homogeneous();
    const double chi2_in1 = (p1[i] - to1.hnormalized()).squaredNorm() * inv_sigma2;
    if (!(chi2_in1 <= kChi2TwoDof)) {
      in = false;
    } else {
      out.score += kChi2TwoDof - chi2_in1;
    }
    out.inlier[i] = in ? 1 : 0;
  }
  return out;
}

// Point-to-epipolar-line distances in both images, gated at the 1-DOF 95% chi-square but scored
// against the 2-DOF value so S_F and S_H are on the same scale (ORB-SLAM2).
ModelScore score_fundamental(const Eigen::Matrix3d& F21, const std::vector<Eigen::Vector2d>& p1,
                             const std::vector<Eigen::Vector2d>& p2, double inv_sigma2) {
  ModelScore out;
  out.inlier.assign(p1.size(), 0);
  for (std::size_t i = 0; i < p1.size(); ++i) {
    bool in = true;
    const Eigen::Vector3d line2 = F21 * p1[i].homogeneous();
    const double d2 = line2.dot(p2[i].homogeneous());
    const double chi2_in2 = d2 * d2 / line2.head<2>().squaredNorm() * inv_sigma2;
    if (!(chi2_in2 <= kChi2OneDof)) {
      in = false;
    } else {
      out.score += kChi2TwoDof - chi2_in2;
    }
    const Eigen::Vector3d line1 = F21.transpose() * p2[i].homogeneous();
    const double d1 = line1.dot(p1[i].homogeneous());
    const double chi2_in1 = d1 * d1 / line1.head<2>().squaredNorm() * inv_sigma2;
    if (!(chi2_in1 <= kChi2OneDof)) {
      in = false;
    } else {
      out.score += kChi2TwoDof - chi2_in1;
    }
    out.inlier[i] = in ? 1 : 0;
  }
  return out;
}

struct RansacModel {
  Eigen::Matrix3d M = Eigen::Matrix3d::Zero();
  ModelScore best;
};

// Best-scoring hypothesis over the minimal sets, then re-estimated from all its inliers while
// that raises the score (a least-squares fit over hundreds of matches is far more accurate than
// any 8-point hypothesis; ORB-SLAM2 stops at the hypothesis).
template <typename Estimate, typename Score>
RansacModel ransac(const std::vector<MinimalSet>& sets, Estimate estimate, Score score) {
  RansacModel result;
  result.best.score = -1;
  for (const MinimalSet& set : sets) {
    const Eigen::Matrix3d M = estimate(set);
    if (!M.allFinite()) continue;
    ModelScore s = score(M);
    if (s.score > result.best.score) {
      result.M = M;
      result.best = std::move(s);
    }
  }
  for (int refinement = 0; refinement < 3 && result.best.score > 0; ++refinement) {
    Indices inliers;
    for (std::size_t i = 0; i < result.best.inlier.size(); ++i) {
      if (result.best.inlier[i]) inliers.push_back(static_cast<int>(i));
    }
    if (inliers.size() < static_cast<std::size_t>(kMinimalSet)) break;
    const Eigen::Matrix3d M = estimate(inliers);
    if (!M.allFinite()) break;
    ModelScore s = score(M);
    if (!(s.score > result.best.score)) break;
    result.M = M;
    result.best = std::move(s);
  }
  return result;
}

struct MotionCheck {
  int good = 0;  // inliers triangulated consistently with this motion (ORB-SLAM2's nGood)
  double parallax_deg = 0;
  std::vector<Eigen::Vector3d> points;
  std::vector<bool> triangulated;  // good and with enough parallax to trust the depth
};

// Triangulates the inliers with camera 1 = [I | 0] and camera 2 = [R | t] and counts the points
// in front of both cameras with reprojection error below 4 sigma^2 in both images. The parallax
// reported is that of the 51st-largest-parallax point (at least ~50 points have this much).
MotionCheck check_motion(const PinholeK& K, const Eigen::Matrix3d& R, const Eigen::Vector3d& t,
                         const std::vector<Eigen::Vector2d>& p1, const std::vector<Eigen::Vector2d>& p2,
                         const std::vector<char>& inlier, double sigma) {
  MotionCheck out;
  out.points.assign(p1.size(), Eigen::Vector3d::Zero());
  out.triangulated.assign(p1.size(), false);
  const sdk::SE3 T21(R, t);
  const auto P1 = projection_matrix(K, sdk::SE3::identity());
  const auto P2 = projection_matrix(K, T21);
  const Eigen::Vector3d center2 = -R.transpose() * t;
  const double max_error2 = 4.0 * sigma * sigma;
  std::vector<double> cos_parallax;
  cos_parallax.reserve(p1.size());
  for (std::size_t i = 0; i < p1.size(); ++i) {
    if (!inlier[i]) continue;
    Eigen::Vector3d X;
    if (!triangulate_dlt(P1, P2, p1[i], p2[i], X)) continue;
    const Eigen::Vector3d ray1 = X, ray2 = X - center2;
    const double cos_par = ray1.dot(ray2) / (ray1.norm() * ray2.norm());
    const bool depth_sign_reliable = cos_par < kCosParallaxUsable;
    if (X.z() <= 0 && depth_sign_reliable) continue;
    const Eigen::Vector3d X2 = R * X + t;
    if (X2.z() <= 0 && depth_sign_reliable) continue;
    if ((K.project(X) - p1[i]).squaredNorm() > max_error2) continue;
    if ((K.project(X2) - p2[i]).squaredNorm() > max_error2) continue;
    cos_parallax.push_back(cos_par);
    out.points[i] = X;
    ++out.good;
    out.triangulated[i] = depth_sign_reliable;
  }
  if (!cos_parallax.empty()) {
    std::sort(cos_parallax.begin(), cos_parallax.end());  // ascending cos = descending parallax
    const std::size_t index = std::min<std::size_t>(50, cos_parallax.size() - 1);
    out.parallax_deg = std::acos(std::clamp(cos_parallax[index], -1.0, 1.0)) * kRadToDeg;
  }
  return out;
}

struct Motion {
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
};

// E = U diag(1,1,0) V^T: R in {U W V^T, U W^T V^T}, t = +-u3 (Hartley & Zisserman Result 9.19).
std::vector<Motion> decompose_essential(const Eigen::Matrix3d& E) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(E, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d U = svd.matrixU(), V = svd.matrixV();
  Eigen::Matrix3d W;
  W << 0, -1, 0, 1, 0, 0, 0, 0, 1;
  Eigen::Matrix3d R1 = U * W * V.transpose();
  if (R1.determinant() < 0) R1 = -R1;
  Eigen::Matrix3d R2 = U * W.transpose() * V.transpose();
  if (R2.determinant() < 0) R2 = -R2;
  const Eigen::Vector3d t = U.col(2).normalized();
  return {{R1, t}, {R2, t}, {R1, -t}, {R2, -t}};
}

// Faugeras & Lustman's decomposition of a calibrated homography A = K^-1 H K = d R + t n^T into
// its 8 candidate motions (4 for d' = +d2, 4 for d' = -d2), with |t| = 1. Empty when two
// singular values coincide (pure rotation or no motion: the decomposition is undefined).
std::vector<Motion> decompose_homography(const PinholeK& K, const Eigen::Matrix3d& H21) {
  Eigen::Matrix3d K_matrix;
  K_matrix << K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1;
  const Eigen::Matrix3d A = K_matrix.inverse() * H21 * K_matrix;
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(A, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d U = svd.matrixU(), V = svd.matrixV();
  const Eigen::Matrix3d Vt = V.transpose();
  const double s = U.determinant() * Vt.determinant();
  const double d1 = svd.singularValues()(0), d2 = svd.singularValues()(1), d3 = svd.singularValues()(2);
  if (d1 / d2 < 1.00001 || d2 / d3 < 1.00001) return {};

  const double d1s = d1 * d1, d2s = d2 * d2, d3s = d3 * d3;
  const double aux1 = std::sqrt((d1s - d2s) / (d1s - d3s));
  const double aux3 = std::sqrt((d2s - d3s) / (d1s - d3s));
  const double x1[4] = {aux1, aux1, -aux1, -aux1};
  const double x3[4] = {aux3, -aux3, aux3, -aux3};
  std::vector<Motion> motions;
  motions.reserve(8);

  // d' = d2.
  const double sin_theta_abs = std::sqrt((d1s - d2s) * (d2s - d3s)) / ((d1 + d3) * d2);
  const double cos_theta = (d2s + d1 * d3) / ((d1 + d3) * d2);
  const double sin_theta[4] = {sin_theta_abs, -sin_theta_abs, -sin_theta_abs, sin_theta_abs};
  for (int i = 0; i < 4; ++i) {
    Eigen::Matrix3d Rp;
    Rp << cos_theta, 0, -sin_theta[i], 0, 1, 0, sin_theta[i], 0, cos_theta;
    const Eigen::Vector3d tp = Eigen::Vector3d(x1[i], 0, -x3[i]) * (d1 - d3);
    motions.push_back({s * U * Rp * Vt, (U * tp).normalized()});
  }
  // d' = -d2.
  const double sin_phi_abs = std::sqrt((d1s - d2s) * (d2s - d3s)) / ((d1 - d3) * d2);
  const double cos_phi = (d1 * d3 - d2s) / ((d1 - d3) * d2);
  const double sin_phi[4] = {sin_phi_abs, -sin_phi_abs, -sin_phi_abs, sin_phi_abs};
  for (int i = 0; i < 4; ++i) {
    Eigen::Matrix3d Rp;
    Rp << cos_phi, 0, sin_phi[i], 0, -1, 0, sin_phi[i], 0, -cos_phi;
    const Eigen::Vector3d tp = Eigen::Vector3d(x1[i], 0, x3[i]) * (d1 + d3);
    motions.push_back({s * U * Rp * Vt, (U * tp).normalized()});
  }
  return motions;
}

// Checks every candidate motion and accepts the best only if it is unambiguous, triangulates
// enough of the inliers and has enough parallax.
bool select_motion(const PinholeK& K, const std::vector<Motion>& motions,
                   const std::vector<Eigen::Vector2d>& p1, const std::vector<Eigen::Vector2d>& p2,
                   const std::vector<char>& inlier, const TwoViewOptions& options, TwoViewResult& result) {
  if (motions.empty()) {
    result.failure = "homography decomposition undefined (pure rotation or no camera motion)";
    return false;
  }
  const int inlier_count = static_cast<int>(std::count(inlier.begin(), inlier.end(), 1));
  std::vector<MotionCheck> checks;
  checks.reserve(motions.size());
  int best = -1;
  for (std::size_t m = 0; m < motions.size(); ++m) {
    checks.push_back(check_motion(K, motions[m].R, motions[m].t, p1, p2, inlier, options.sigma));
    if (best < 0 || checks[m].good > checks[best].good) best = static_cast<int>(m);
  }
  int second_good = 0;
  for (std::size_t m = 0; m < checks.size(); ++m) {
    if (static_cast<int>(m) != best) second_good = std::max(second_good, checks[m].good);
  }
  const MotionCheck& chosen = checks[best];
  result.parallax_deg = chosen.parallax_deg;
  if (chosen.good < options.min_triangulated ||
      chosen.good < options.min_triangulated_fraction * inlier_count) {
    result.failure = "too few triangulated points (" + std::to_string(chosen.good) + " of " +
                     std::to_string(inlier_count) + " inliers)";
    return false;
  }
  if (second_good >= options.min_model_ratio * chosen.good) {
    result.failure = "ambiguous motion: the second-best decomposition explains " +
                     std::to_string(second_good) + " of the best's " + std::to_string(chosen.good) +
                     " points (too little parallax)";
    return false;
  }
  if (chosen.parallax_deg < options.min_parallax_deg) {
    result.failure = "parallax " + std::to_string(chosen.parallax_deg) + " deg below min_parallax_deg";
    return false;
  }
  result.T_cam2_cam1 = sdk::SE3(motions[best].R, motions[best].t);
  result.points_cam1 = chosen.points;
  result.triangulated = chosen.triangulated;
  return true;
}

// Two-view bundle adjustment of the accepted motion and its points (camera 1 fixed): the
// linear F / H estimates minimize an algebraic error, this the reprojection error (the ML
// estimate under Gaussian pixel noise). The free scale is reset to |t| = 1 afterwards; points
// the adjustment rejects as chi-square outliers are no longer reported as triangulated.
void refine_two_view(const PinholeK& K, const std::vector<Eigen::Vector2d>& p1,
                     const std::vector<Eigen::Vector2d>& p2, double sigma, TwoViewResult& result) {
  std::vector<BaKeyframe> keyframes = {{sdk::SE3::identity(), true}, {result.T_cam2_cam1, false}};
  std::vector<Eigen::Vector3d> points;
  std::vector<int> match_of_point;
  std::vector<BaObservation> observations;
  const double inv_sigma2 = 1.0 / (sigma * sigma);
  for (std::size_t i = 0; i < p1.size(); ++i) {
    if (!result.triangulated[i]) continue;
    const int point = static_cast<int>(points.size());
    points.push_back(result.points_cam1[i]);
    match_of_point.push_back(static_cast<int>(i));
    observations.push_back({0, point, p1[i], inv_sigma2, 0.0});
    observations.push_back({1, point, p2[i], inv_sigma2, 0.0});
  }
  BundleAdjustmentOptions options;
  options.iterations = 10;
  const BundleAdjustmentResult ba = bundle_adjust(K, keyframes, points, observations, options);
  const double baseline = keyframes[1].T_cam_world.translation().norm();
  if (!ba.ok || !(baseline > 1e-9)) return;  // keep the linear estimate
  const double scale = 1.0 / baseline;
  result.T_cam2_cam1 =
      sdk::SE3(keyframes[1].T_cam_world.rotation(), scale * keyframes[1].T_cam_world.translation());
  for (std::size_t p = 0; p < points.size(); ++p) {
    const int i = match_of_point[p];
    result.points_cam1[i] = scale * points[p];
    if (ba.outlier[2 * p] || ba.outlier[2 * p + 1]) result.triangulated[i] = false;
  }
}

bool finite_pixels(const std::vector<Eigen::Vector2d>& pixels) {
  return std::all_of(pixels.begin(), pixels.end(), [](const Eigen::Vector2d& p) { return p.allFinite(); });
}

}  // namespace

TwoViewResult initialize_two_view(const PinholeK& K, const std::vector<Eigen::Vector2d>& pixels1,
                                  const std::vector<Eigen::Vector2d>& pixels2,
                                  const TwoViewOptions& options) {
  TwoViewResult result;
  const std::size_t n = pixels1.size();
  if (pixels2.size() != n) {
    result.failure = "pixels1 and pixels2 differ in size (one entry per match expected)";
    return result;
  }
  if (!(K.fx > 0 && K.fy > 0 && std::isfinite(K.cx) && std::isfinite(K.cy))) {
    result.failure = "invalid intrinsics (fx, fy must be positive and finite)";
    return result;
  }
  if (!(options.sigma > 0) || options.ransac_iterations < 1) {
    result.failure = "invalid options (sigma must be > 0, ransac_iterations >= 1)";
    return result;
  }
  if (n < static_cast<std::size_t>(std::max(kMinimalSet, options.min_triangulated))) {
    result.failure = "too few matches (" + std::to_string(n) + "); need at least 8 and min_triangulated";
    return result;
  }
  if (!finite_pixels(pixels1) || !finite_pixels(pixels2)) {
    result.failure = "non-finite pixel coordinates in the matches";
    return result;
  }

  // The same random minimal sets for both models (fixed seed: deterministic initialization).
  std::mt19937_64 rng(options.seed);
  std::vector<int> pool(n);
  std::vector<MinimalSet> sets(options.ransac_iterations);
  for (MinimalSet& set : sets) {
    std::iota(pool.begin(), pool.end(), 0);
    for (int k = 0; k < kMinimalSet; ++k) {  // partial Fisher-Yates: 8 distinct indices
      std::uniform_int_distribution<std::size_t> pick(k, n - 1);
      std::swap(pool[k], pool[pick(rng)]);
      set[k] = pool[k];
    }
  }
  const Normalized n1 = normalize(pixels1), n2 = normalize(pixels2);
  const double inv_sigma2 = 1.0 / (options.sigma * options.sigma);

  // H in a second thread, F in this one (ORB-SLAM2 runs them concurrently too).
  // An exception on that thread (bad_alloc) is carried back here: escaping a std::thread it would
  // call std::terminate and take the host process down. The thread is joined on every way out.
  RansacModel homography;
  std::exception_ptr homography_error;
  std::thread homography_thread([&] {
    try {
      homography = ransac(
          sets, [&](const auto& set) { return homography_dlt(n1, n2, set); },
          [&](const Eigen::Matrix3d& H) { return score_homography(H, pixels1, pixels2, inv_sigma2); });
    } catch (...) {
      homography_error = std::current_exception();
    }
  });
  RansacModel fundamental;
  try {
    fundamental = ransac(
        sets, [&](const auto& set) { return fundamental_8point(n1, n2, set); },
        [&](const Eigen::Matrix3d& F) { return score_fundamental(F, pixels1, pixels2, inv_sigma2); });
  } catch (...) {
    homography_thread.join();
    throw;
  }
  homography_thread.join();
  if (homography_error) std::rethrow_exception(homography_error);

  const double total = std::max(0.0, homography.best.score) + std::max(0.0, fundamental.best.score);
  if (!(total > 0)) {
    result.failure = "no homography or fundamental matrix explains any match";
    return result;
  }
  const double ratio_h = std::max(0.0, homography.best.score) / total;
  result.used_homography = ratio_h > options.homography_ratio;
  if (result.used_homography) {
    result.success = select_motion(K, decompose_homography(K, homography.M), pixels1, pixels2,
                                   homography.best.inlier, options, result);
  } else {
    Eigen::Matrix3d K_matrix;
    K_matrix << K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1;
    const Eigen::Matrix3d E = K_matrix.transpose() * fundamental.M * K_matrix;
    result.success =
        select_motion(K, decompose_essential(E), pixels1, pixels2, fundamental.best.inlier, options, result);
  }
  if (result.success) refine_two_view(K, pixels1, pixels2, options.sigma, result);
  if (!result.success) {
    result.T_cam2_cam1 = sdk::SE3::identity();
    result.points_cam1.clear();
    result.triangulated.clear();
  }
  return result;
}

}  // namespace orbeez::orb
