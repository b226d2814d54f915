// Microsoft 7-Scenes: frame-NNNNNN.color.png|jpg, frame-NNNNNN.depth.png (mm), frame-NNNNNN.pose.txt
// (4x4 T_world_cam). Recorded at 30 Hz without timestamps.
#include <algorithm>
#include <filesystem>
#include <map>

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
    if (K.size() != 9) throw DatasetError("'" + intrinsics_file + "' should hold a 3x3 matrix");
    camera.fx = K[0];
    camera.cx = K[2];
    camera.fy = K[4];
    camera.cy = K[5];
  }
  image_size(colors.begin()->second, camera.width, camera.height);

  for (const auto& [number, color_path] : colors) {
    char stem[32];
    std::snprintf(stem, sizeof(stem), "frame-%06ld", number);
    FrameRecord frame;
    frame.timestamp = static_cast<double>(number) / kSevenScenesRateHz;
    frame.color_path = color_path;
    const std::string depth_path = join_path(root, std::string(stem) + ".depth.png");
    if (is_file(depth_path)) frame.depth_path = depth_path;
    const std::string pose_path = join_path(root, std::string(stem) + ".pose.txt");
    if (is_file(pose_path)) frame.T_world_cam_gt = read_pose_matrix_file(pose_path);
    spec.frames.push_back(frame);
  }
  return spec;
}

}  // namespace orbeez::dataset_detail
