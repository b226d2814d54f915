// Absolute pose from 2D-3D correspondences (relocalization, paper Sec. IV-B after ORB-SLAM2):
// OpenGV's P3P (Kneip et al. 2011) in OpenGV's RANSAC, then optimize_pose (Eq. 6) on all
// correspondences from the RANSAC pose.
#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <memory>
#include <opengv/absolute_pose/CentralAbsoluteAdapter.hpp>
#include <opengv/sac/Ransac.hpp>
#include <opengv/sac_problems/absolute_pose/AbsolutePoseSacProblem.hpp>
#include <string>
#include <vector>

#include "ceres_terms.h"
#include "orb_geometry.h"

namespace orbeez::orb {
namespace {

using opengv::sac_problems::absolute_pose::AbsolutePoseSacProblem;

// OpenGV scores a hypothesis by 1 - cos(angle) between bearing and reprojected ray with one
// threshold for all points. ORB-SLAM2 gates each match in pixels scaled by its pyramid level's
// sigma, so this problem keeps OpenGV's P3P hypotheses and sampling but scores e^2 / sigma^2 in
// level-0 pixels; the RANSAC threshold is then max_reprojection_px^2.
class LevelScaledPnpProblem final : public AbsolutePoseSacProblem {
 public:
  LevelScaledPnpProblem(adapter_t& adapter, const PinholeK& K, const std::vector<Eigen::Vector2d>& pixels,
                        const std::vector<Eigen::Vector3d>& points_world,
                        const std::vector<double>& inv_sigma2, std::uint64_t seed)
      : AbsolutePoseSacProblem(adapter, KNEIP, /*randomSeed=*/false),
        K_(K),
        pixels_(pixels),
        points_(points_world),
        inv_sigma2_(inv_sigma2) {
    // OpenGV seeds its mt19937 with time(0) (randomSeed = true) or 12345, and its generator holds
    // a copy of the engine bound at construction: reseed and rebind for a caller-chosen seed.
    rng_alg_.seed(static_cast<unsigned>(seed ^ (seed >> 32)));
    rng_gen_ = std::make_shared<std::function<int()>>(std::bind(*rng_dist_, rng_alg_));
  }

  void getSelectedDistancesToModel(const model_t& T_world_cam, const std::vector<int>& indices,
                                   std::vector<double>& scores) const override {
    // OpenGV's model is [R | t] with R camera -> world and t the camera centre in the world.
    const Eigen::Matrix3d R_cam_world = T_world_cam.leftCols<3>().transpose();
    const Eigen::Vector3d center = T_world_cam.col(3);
    scores.resize(indices.size());
    for (std::size_t k = 0; k < indices.size(); ++k) {
      const int i = indices[k];
      const Eigen::Vector3d p_cam = R_cam_world * (points_[i] - center);
      scores[k] = p_cam.z() > detail::kMinDepth
                      ? (pixels_[i] - K_.project(p_cam)).squaredNorm() * inv_sigma2_[i]
                      : std::numeric_limits<double>::max();
    }
  }

 private:
  PinholeK K_;
  const std::vector<Eigen::Vector2d>& pixels_;
  const std::vector<Eigen::Vector3d>& points_;
  const std::vector<double>& inv_sigma2_;
};

std::string validate(const PinholeK& K, const std::vector<Eigen::Vector2d>& pixels,
                     const std::vector<Eigen::Vector3d>& points_world, const std::vector<float>& sigma2,
                     const PnpOptions& options) {
  if (!detail::valid_intrinsics(K)) return "invalid intrinsics (fx, fy must be positive and finite)";
  if (pixels.size() != points_world.size()) return "pixels and points_world differ in size (one per match)";
  if (!sigma2.empty() && sigma2.size() != pixels.size()) return "sigma2 must be empty or one per match";
  if (options.max_iterations < 1 || !(options.max_reprojection_px > 0) || options.min_inliers < 4) {
    return "invalid options (max_iterations >= 1, max_reprojection_px > 0, min_inliers >= 4)";
  }
  for (std::size_t i = 0; i < pixels.size(); ++i) {
    if (!pixels[i].allFinite() || !points_world[i].allFinite() ||
        (!sigma2.empty() && !(sigma2[i] > 0 && std::isfinite(sigma2[i])))) {
      return "correspondence " + std::to_string(i) + " has a non-finite value or sigma2 <= 0";
    }
  }
  if (pixels.size() < static_cast<std::size_t>(options.min_inliers)) {
    return "too few correspondences (" + std::to_string(pixels.size()) + " < min_inliers " +
           std::to_string(options.min_inliers) + ")";
  }
  return {};
}

}  // namespace

PnpResult solve_pnp_ransac(const PinholeK& K, const std::vector<Eigen::Vector2d>& pixels,
                           const std::vector<Eigen::Vector3d>& points_world, const std::vector<float>& sigma2,
                           const PnpOptions& options) {
  PnpResult result;
  result.failure = validate(K, pixels, points_world, sigma2, options);
  if (!result.failure.empty()) return result;

  const std::size_t n = pixels.size();
  opengv::bearingVectors_t bearings;
  opengv::points_t points;
  bearings.reserve(n);
  points.reserve(n);
  std::vector<double> inv_sigma2(n, 1.0);
  for (std::size_t i = 0; i < n; ++i) {
    bearings.push_back(K.bearing(pixels[i]));
    points.push_back(points_world[i]);
    if (!sigma2.empty()) inv_sigma2[i] = 1.0 / sigma2[i];
  }
  opengv::absolute_pose::CentralAbsoluteAdapter adapter(bearings, points);
  opengv::sac::Ransac<AbsolutePoseSacProblem> ransac(
      options.max_iterations, options.max_reprojection_px * options.max_reprojection_px, 0.99);
  ransac.sac_model_ =
      std::make_shared<LevelScaledPnpProblem>(adapter, K, pixels, points_world, inv_sigma2, options.seed);
  if (!ransac.computeModel(0) || static_cast<int>(ransac.inliers_.size()) < options.min_inliers) {
    result.failure =
        "RANSAC found no pose with min_inliers inliers (" + std::to_string(ransac.inliers_.size()) + ")";
    return result;
  }
  const opengv::transformation_t& T_world_cam = ransac.model_coefficients_;
  sdk::SE3 T_cam_world = sdk::SE3(Eigen::Matrix3d(T_world_cam.leftCols<3>()), T_world_cam.col(3)).inverse();

  // Refinement on every correspondence from the RANSAC pose: the robust first rounds and the
  // chi-square reclassification at the same per-level pixel gate decide the final inliers.
  std::vector<PoseObservation> observations(n);
  for (std::size_t i = 0; i < n; ++i) {
    observations[i].pixel = pixels[i];
    observations[i].point_world = points_world[i];
    observations[i].inv_sigma2 = inv_sigma2[i];
  }
  PoseOptimizationOptions refine;
  refine.chi2_mono = options.max_reprojection_px * options.max_reprojection_px;
  const int inliers = optimize_pose(K, observations, T_cam_world, refine);
  if (inliers < options.min_inliers) {
    result.failure = "only " + std::to_string(inliers) + " inliers after refinement (< min_inliers)";
    return result;
  }
  for (std::size_t i = 0; i < n; ++i) {
    if (!observations[i].outlier) result.inliers.push_back(static_cast<int>(i));
  }
  result.T_cam_world = T_cam_world;
  result.success = true;
  return result;
}

}  // namespace orbeez::orb
