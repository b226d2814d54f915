// Geometric verification of a loop candidate (ORB-SLAM2 Sim3Solver, Mur-Artal et al. 2015 Sec.
// VII-B): a similarity (monocular: the scale drifts) or rigid (RGB-D: metric depth) transform
// between the two keyframes' cameras from their matched map points, by Horn's closed form
// (Umeyama's SVD variant, with or without scale) inside RANSAC on minimal sets of three, the
// hypotheses scored by the reprojection error in both images; then a Ceres refinement of the
// two-way reprojection error.
//
// Conventions: S_12 maps camera-2 coordinates into camera 1 (x1 = s R x2 + t). Pixels are
// undistorted; sigma2 is the pyramid-level variance of each pixel. Thread-compatible.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "orb_geometry.h"
#include "orbeez/sdk/geometry.h"

namespace orbeez::orb::loop {

struct Sim3 {
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  double s = 1.0;

  Sim3() = default;
  Sim3(const Eigen::Quaterniond& rotation, const Eigen::Vector3d& translation, double scale)
      : q(rotation.normalized()), t(translation), s(scale) {}
  explicit Sim3(const sdk::SE3& T) : q(T.rotation()), t(T.translation()), s(1.0) {}

  Eigen::Vector3d operator*(const Eigen::Vector3d& x) const { return s * (q * x) + t; }
  Sim3 operator*(const Sim3& o) const { return Sim3(q * o.q, s * (q * o.t) + t, s * o.s); }
  Sim3 inverse() const {
    const Eigen::Quaterniond qi = q.conjugate();
    return Sim3(qi, -(qi * t) / s, 1.0 / s);
  }
  // The rigid pose a Sim3 of a camera (world -> camera) stands for: [R | t / s] (ORB-SLAM2's
  // conversion after the Sim3 pose graph; the world is rescaled around the camera).
  sdk::SE3 to_se3() const { return sdk::SE3(q, t / s); }
};

// Closed-form least-squares transform y ~ S x (Horn 1987 / Umeyama 1991) for >= 3 pairs; scale
// fixed to 1 when !with_scale. False for a degenerate configuration (collinear points).
bool align_points(const std::vector<Eigen::Vector3d>& x, const std::vector<Eigen::Vector3d>& y, bool with_scale,
                  Sim3& out);

struct Sim3Match {
  Eigen::Vector3d p1{0, 0, 0}, p2{0, 0, 0};      // the matched map points in camera 1 / camera 2
  Eigen::Vector2d pixel1{0, 0}, pixel2{0, 0};    // their features, undistorted
  double sigma2_1 = 1.0, sigma2_2 = 1.0;         // level variances
};

struct Sim3Options {
  bool fix_scale = false;       // RGB-D: SE3 only
  int max_iterations = 300;
  int min_inliers = 20;         // ORB-SLAM2: 20 in RANSAC
  double chi2 = 9.21;           // 2 DOF 99% in pixels^2 / sigma2, both images
  std::uint64_t seed = 0;
};

struct Sim3Result {
  bool success = false;
  Sim3 S_12;
  std::vector<int> inliers;  // ascending indices into the matches
  std::string failure;
};

// RANSAC over minimal sets of three matches; the best hypothesis is re-estimated from all its
// inliers. Deterministic for a given seed.
Sim3Result estimate_sim3_ransac(const PinholeK& K, const std::vector<Sim3Match>& matches, const Sim3Options& options);

// Two-way reprojection refinement (ORB-SLAM2 OptimizeSim3): 5 robust + 5 plain iterations around
// a chi-square re-classification. Updates S_12 and `inlier` (size matches; in: considered
// matches) and returns the inlier count.
int refine_sim3(const PinholeK& K, const std::vector<Sim3Match>& matches, Sim3& S_12, std::vector<bool>& inlier,
                bool fix_scale, double chi2 = 10.0);

// Whether match m reprojects within chi2 * sigma2 in both images under S_12.
bool sim3_inlier(const PinholeK& K, const Sim3Match& m, const Sim3& S_12, const Sim3& S_21, double chi2);

}  // namespace orbeez::orb::loop
