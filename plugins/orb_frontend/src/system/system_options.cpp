#include "system_options.h"

#include <algorithm>
#include <cmath>
#include <sstream>

namespace orbeez::orb {

std::string SystemOptions::check() const {
  std::ostringstream problem;
  if (orb.features < 50) problem << "parameter 'features' must be >= 50 (got " << orb.features << ")";
  else if (orb.levels < 1 || orb.levels > 16) problem << "parameter 'levels' must be in [1, 16] (got " << orb.levels << ")";
  else if (!(orb.scale_factor > 1.0f && orb.scale_factor < 4.0f))
    problem << "parameter 'scale_factor' must be in (1, 4) (got " << orb.scale_factor << ")";
  else if (orb.fast_threshold_min < 1 || orb.fast_threshold_min > orb.fast_threshold)
    problem << "parameter 'fast_threshold_min' must be in [1, fast_threshold] (got " << orb.fast_threshold_min
            << ", fast_threshold " << orb.fast_threshold << ")";
  else if (!(stereo_baseline > 0)) problem << "parameter 'stereo_baseline' must be > 0 metres";
  else if (!(keyframe_ratio_mono > 0 && keyframe_ratio_mono <= 1) || !(keyframe_ratio_rgbd > 0 && keyframe_ratio_rgbd <= 1))
    problem << "parameters 'keyframe_ratio_mono/rgbd' must be in (0, 1]";
  else if (!(depth_factor > 0)) problem << "parameter 'depth_factor' must be > 0 (got " << depth_factor << ")";
  else if (!(keyframe_outlier_chi2 >= 0))
    problem << "parameter 'keyframe_outlier_chi2' must be >= 0 (got " << keyframe_outlier_chi2 << ")";
  else if (!(keyframe_redundancy_rgbd >= 0 && keyframe_redundancy_rgbd <= 1))
    problem << "parameter 'keyframe_redundancy_rgbd' must be in [0, 1] (got " << keyframe_redundancy_rgbd << ")";
  else if (!(motion_window > 0)) problem << "parameter 'motion_window' must be > 0 pixels (got " << motion_window << ")";
  else if (reset_max_keyframes < 0)
    problem << "parameter 'reset_max_keyframes' must be >= 0 (got " << reset_max_keyframes << ")";
  else if (depth_alignment_neighbors < 0 || !(depth_alignment_weight > 0) || !std::isfinite(depth_alignment_weight) ||
           depth_alignment_factor < 1 || depth_alignment_factor > 16)
    problem << "parameters 'depth_alignment_neighbors' >= 0, 'depth_alignment_weight' > 0, 'depth_alignment_factor' in "
               "[1, 16] (got "
            << depth_alignment_neighbors << ", " << depth_alignment_weight << ", " << depth_alignment_factor << ")";
  else if (!(depth_model_voxel >= 0.002) || !(depth_model_voxel <= 0.5))
    problem << "parameter 'depth_model_voxel' must be in [0.002, 0.5] metres (got " << depth_model_voxel << ")";
  else if (!(chi2_mono > 0) || !(chi2_depth > 0))
    problem << "parameters 'chi2_mono' and 'chi2_depth' must be > 0";
  else if (!(loop_min_score_ratio >= 0 && loop_min_score_ratio <= 1) || loop_consistency < 1 || loop_min_inliers < 6 ||
           loop_min_matches < loop_min_inliers || loop_merge_distance < 0 || loop_merge_distance > 256 ||
           !(loop_pose_graph_seconds > 0) || !(loop_global_ba_seconds >= 0))
    problem << "loop parameters: loop_min_score_ratio in [0, 1], loop_consistency >= 1, loop_min_inliers >= 6, "
               "loop_min_matches >= loop_min_inliers, loop_merge_distance in [0, 256], loop_pose_graph_seconds > 0, "
               "loop_global_ba_seconds >= 0";
  if (problem.str().empty()) return "";
  return problem.str() + "; set frontend.params accordingly";
}

int Calibration::predict_level(double distance, double max_distance) const {
  if (!(distance > 0)) return 0;
  const double ratio = max_distance / distance;
  int level = static_cast<int>(std::ceil(std::log(ratio) / log_scale_factor));
  return std::clamp(level, 0, levels - 1);
}

Calibration make_calibration(const sdk::Camera& camera, const OrbExtractor& extractor, bool rgbd,
                             const SystemOptions& options) {
  Calibration c;
  c.camera = camera;
  c.K.fx = camera.fx;
  c.K.fy = camera.fy;
  c.K.cx = camera.cx;
  c.K.cy = camera.cy;
  c.K.bf = rgbd ? camera.fx * options.stereo_baseline : 0.0;
  compute_undistorted_bounds(camera, c.bounds_min, c.bounds_max);
  c.levels = extractor.options().levels;
  c.scale_factor = extractor.options().scale_factor;
  c.log_scale_factor = std::log(c.scale_factor);
  c.scale = extractor.scale_factors();
  c.inv_scale = extractor.inv_scale_factors();
  c.sigma2 = extractor.level_sigma2();
  c.inv_sigma2 = extractor.inv_level_sigma2();
  c.rgbd = rgbd;
  c.close_depth = options.stereo_baseline * options.close_depth_factor;
  return c;
}

}  // namespace orbeez::orb
