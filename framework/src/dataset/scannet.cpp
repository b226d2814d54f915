// ScanNet exports (SensReader): color/N.jpg, depth/N.png (mm), pose/N.txt (4x4 T_world_cam, inf
// where tracking was lost), intrinsic/intrinsic_color.txt and intrinsic_depth.txt (4x4 K).
// Colour (1296x968) and depth (640x480) differ in size: with depth the colour is resized to the
// depth camera, otherwise the colour camera is used at full size.
#include <algorithm>
#include <cctype>
#include <filesystem>
#include <map>

#include "sequence.h"

namespace orbeez::dataset_detail {

namespace {

constexpr double kScannetDepthScale = 1000.0;
constexpr double kScannetRateHz = 30.0;

sdk::Camera read_intrinsic(const std::string& path) {
  const std::vector<double> K = read_numbers(path);
  if (K.size() != 16 && K.size() != 9) throw DatasetError("'" + path + "' should hold a 4x4 or 3x3 matrix");
  const std::size_t row = K.size() == 16 ? 4 : 3;
  sdk::Camera c;
  c.fx = K[0];
  c.cx = K[2];
  c.fy = K[row + 1];
  c.cy = K[row + 2];
  return c;
}

// Files named by frame number ("12.jpg"), in numeric order.
std::map<long, std::string> numbered_files(const std::string& dir) {
  namespace fs = std::filesystem;
  std::map<long, std::string> files;
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string stem = it->path().stem().string();
    if (stem.empty() || !std::all_of(stem.begin(), stem.end(), ::isdigit)) continue;
    files[std::stol(stem)] = it->path().string();
  }
  return files;
}

}  // namespace

SequenceSpec read_scannet(const DatasetOptions& options) {
  const std::string& root = options.path;
  const auto colors = numbered_files(join_path(root, "color"));
  if (colors.empty()) throw DatasetError("ScanNet dataset '" + root + "' has no color/N.jpg images");
  const auto depths = numbered_files(join_path(root, "depth"));
  const auto poses = numbered_files(join_path(root, "pose"));

  SequenceSpec spec;
  spec.name = "scannet:" + folder_name(root);
  spec.nominal_rate = kScannetRateHz;
  spec.default_depth_scale = kScannetDepthScale;
  const bool rgbd = options.sensor == sdk::SensorType::rgbd;
  const std::string intrinsic =
      join_path(join_path(root, "intrinsic"), rgbd ? "intrinsic_depth.txt" : "intrinsic_color.txt");
  if (is_file(intrinsic)) {
    spec.camera = read_intrinsic(intrinsic);
  } else if (!options.camera) {
    throw DatasetError("ScanNet dataset '" + root + "' has no " + intrinsic + "; set dataset.camera");
  }
  if (rgbd && !depths.empty()) {
    image_size(depths.begin()->second, spec.camera.width, spec.camera.height);
    spec.resize_color_to_camera = true;
  } else {
    image_size(colors.begin()->second, spec.camera.width, spec.camera.height);
  }

  for (const auto& [number, color_path] : colors) {
    FrameRecord frame;
    frame.timestamp = static_cast<double>(number) / kScannetRateHz;
    frame.color_path = color_path;
    if (const auto d = depths.find(number); d != depths.end()) frame.depth_path = d->second;
    if (const auto p = poses.find(number); p != poses.end())
      frame.T_world_cam_gt = read_pose_matrix_file(p->second);
    spec.frames.push_back(frame);
  }
  return spec;
}

}  // namespace orbeez::dataset_detail
