// One frame as the tracker sees it: features (undistorted, on a grid), per-feature depth for
// RGB-D, the map point matched to each feature and its outlier flag, and the pose estimate.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "orb_features.h"
#include "orbeez/sdk/data.h"
#include "sparse_map.h"
#include "system_options.h"

namespace orbeez::orb {

struct TrackFrame {
  std::uint64_t index = 0;
  double timestamp = 0;
  FeatureSet features;
  std::vector<float> depth;     // per feature, metres, 0 = none
  std::vector<int> map_points;  // per feature, map point id or kNoPoint
  std::vector<bool> outlier;    // per feature, from the last pose optimization
  sdk::SE3 T_cam_world;
  int reference_keyframe = -1;

  std::size_t size() const { return features.size(); }
  Eigen::Vector3d camera_center() const { return T_cam_world.inverse().translation(); }
  // Number of features matched to a live map point and not flagged outlier.
  int matched_inliers() const;
};

// 8-bit grey image of the frame's colour (RGB -> luma with OpenCV's weights, grey copied).
cv::Mat to_gray(const sdk::ColorView& color);

// Extracts, undistorts and (RGB-D) samples depth at each keypoint's raw pixel, times
// options.depth_factor; depths outside (0, options.max_depth] (0 = no limit) or not finite
// become 0.
void build_track_frame(const sdk::Frame& frame, const cv::Mat& gray, const OrbExtractor& extractor,
                       const Calibration& calibration, bool use_depth, const SystemOptions& options,
                       TrackFrame& out);

// "" if the frame can be tracked, else what is wrong and how to fix it.
std::string check_frame(const sdk::Frame& frame, const sdk::Camera& configured, bool need_depth);

}  // namespace orbeez::orb
