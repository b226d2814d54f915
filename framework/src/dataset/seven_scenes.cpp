// Microsoft 7-Scenes: frame-NNNNNN.color.png|jpg, frame-NNNNNN.depth.png (mm), frame-NNNNNN.pose.txt
// (4x4 T_world_cam). Recorded at 30 Hz without timestamps.
#include <algorithm>
#include <filesystem>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include <spdlog/spdlog.h>

#include "sequence.h"

namespace orbeez::dataset_detail {

namespace {
constexpr double kSevenScenesRateHz = 30.0;
constexpr double kMillimetresPerMetre = 1000.0;
}  // namespace

SequenceSpec read_7scenes(const DatasetOptions& options) {
  namespace fs = std::filesystem;
  const std::string& root = options.path;

  // Frame number -> colour file, in numeric order.
  std::map<long, std::string> colors;
  std::error_code ec;
  for (fs::directory_iterator it(root, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    const std::string prefix = "frame-";
    const auto color_at = name.find(".color.");
    if (name.rfind(prefix, 0) != 0 || color_at == std::string::npos) continue;
    const std::string number = name.substr(prefix.size(), color_at - prefix.size());
    if (number.empty() || !std::all_of(number.begin(), number.end(), ::isdigit)) continue;
    colors[std::stol(number)] = it->path().string();
  }
  if (colors.empty()) throw DatasetError("7-Scenes dataset '" + root + "' has no frame-*.color.* images");

  SequenceSpec spec;
  spec.name = "7scenes:" + folder_name(root);
  spec.nominal_rate = kSevenScenesRateHz;
  spec.default_depth_scale = kMillimetresPerMetre;
  spec.depth_invalid_raw = 65535;

  // The Kinect depth camera's intrinsics, published with the dataset.
  sdk::Camera& camera = spec.camera;
  camera.width = 640;
  camera.height = 480;
  camera.fx = camera.fy = 585.0;
  camera.cx = 320.0;
  camera.cy = 240.0;
  const std::string intrinsics_file = join_path(root, "camera-intrinsics.txt");
  if (is_file(intrinsics_file)) {
    const std::vector<double> K = read_numbers(intrinsics_file);
    if (K.size() != 9) {
      throw DatasetError("'" + intrinsics_file + "' should hold a 3x3 matrix (9 numbers, got " + std::to_string(K.size()) +
                         "); fix it, or remove it to use the published 585 px intrinsics");
    }
    camera.fx = K[0];
    camera.cx = K[2];
    camera.fy = K[4];
    camera.cy = K[5];
  }
  image_size(colors.begin()->second, camera.width, camera.height);

  // A sequence is recorded whole: a colour image, a depth map and a pose per frame number. Files
  // missing from a copy are named here rather than passing silently (a missing depth map made an
  // RGB-D frame colour-only, a missing pose dropped the frame from the ground truth).
  std::vector<std::string> missing_depth, missing_pose;
  long gaps = 0, first_gap = -1;
  long previous = colors.begin()->first - 1;
  for (const auto& [number, color_path] : colors) {
    if (number != previous + 1) {
      gaps += number - previous - 1;
      if (first_gap < 0) first_gap = previous + 1;
    }
    previous = number;
    char stem[32];
    std::snprintf(stem, sizeof(stem), "frame-%06ld", number);
    FrameRecord frame;
    frame.timestamp = static_cast<double>(number) / kSevenScenesRateHz;
    frame.color_path = color_path;
    const std::string depth_path = join_path(root, std::string(stem) + ".depth.png");
    if (is_file(depth_path)) {
      frame.depth_path = depth_path;
    } else {
      missing_depth.push_back(depth_path);
    }
    const std::string pose_path = join_path(root, std::string(stem) + ".pose.txt");
    if (is_file(pose_path)) {
      frame.T_world_cam_gt = read_pose_matrix_file(pose_path);
    } else {
      missing_pose.push_back(pose_path);
    }
    spec.frames.push_back(frame);
  }
  const std::size_t total = spec.frames.size();
  const bool rgbd = options.sensor == sdk::SensorType::rgbd;
  if (rgbd && !missing_depth.empty() && missing_depth.size() < total) {
    throw DatasetError("7-Scenes dataset '" + root + "': depth map '" + missing_depth.front() + "' is missing (" +
                       std::to_string(missing_depth.size()) + " of " + std::to_string(total) +
                       " frames have none); copy it again, or run colour-only with dataset.sensor: mono");
  }
  if (!missing_pose.empty() && missing_pose.size() < total) {
    spdlog::warn("7-Scenes dataset '{}': {} of {} frames have no pose file (the first: '{}'); they are left out of "
                 "the ground truth",
                 root, missing_pose.size(), total, missing_pose.front());
  }
  if (gaps > 0) {
    spdlog::warn("7-Scenes dataset '{}': {} frame numbers have no colour image (the first: frame-{:06d}); the "
                 "sequence skips them",
                 root, gaps, first_gap);
  }
  return spec;
}

}  // namespace orbeez::dataset_detail
