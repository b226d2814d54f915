// Replica as rendered for NICE-SLAM: results/frameNNNNNN.jpg, results/depthNNNNNN.png (scaled by
// 6553.5), traj.txt with one row-major 4x4 T_world_cam (OpenCV camera convention) per line, and
// cam_params.json (in the scene folder or its parent) with the renderer's intrinsics.
#include <algorithm>
#include <filesystem>
#include <sstream>

#include <nlohmann/json.hpp>

#include "sequence.h"

namespace orbeez::dataset_detail {

namespace {
constexpr double kReplicaDepthScale = 6553.5;
constexpr double kReplicaRateHz = 30.0;  // rendered views: no capture times
}  // namespace

SequenceSpec read_replica(const DatasetOptions& options) {
  namespace fs = std::filesystem;
  const std::string& root = options.path;
  const std::string results = join_path(root, "results");
  std::vector<std::string> colors;
  std::error_code ec;
  for (fs::directory_iterator it(results, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.rfind("frame", 0) == 0 && (name.size() > 4 && (name.substr(name.size() - 4) == ".jpg" ||
                                                            name.substr(name.size() - 4) == ".png"))) {
      colors.push_back(it->path().string());
    }
  }
  std::sort(colors.begin(), colors.end());
  if (colors.empty()) throw DatasetError("Replica dataset '" + root + "' has no results/frame*.jpg images");

  SequenceSpec spec;
  spec.name = "replica:" + folder_name(root);
  spec.nominal_rate = kReplicaRateHz;
  spec.default_depth_scale = kReplicaDepthScale;
  // NICE-SLAM's configs/Replica/replica.yaml values, used when no cam_params.json is found.
  sdk::Camera& c = spec.camera;
  c.width = 1200, c.height = 680, c.fx = 600.0, c.fy = 600.0, c.cx = 599.5, c.cy = 339.5;
  for (const std::string& dir : {root, join_path(root, "..")}) {
    const std::string params = join_path(dir, "cam_params.json");
    if (!is_file(params)) continue;
    try {
      const auto camera = nlohmann::json::parse(read_text_file(params)).at("camera");
      c.width = camera.at("w").get<int>(), c.height = camera.at("h").get<int>();
      c.fx = camera.at("fx").get<double>(), c.fy = camera.at("fy").get<double>();
      c.cx = camera.at("cx").get<double>(), c.cy = camera.at("cy").get<double>();
      if (camera.contains("scale")) spec.default_depth_scale = camera["scale"].get<double>();
    } catch (const nlohmann::json::exception& e) {
      throw DatasetError("'" + params + "': " + e.what());
    }
    break;
  }

  std::vector<sdk::SE3> poses;
  const std::string traj = join_path(root, "traj.txt");
  if (is_file(traj)) {
    std::istringstream lines(read_text_file(traj));
    std::string line;
    std::size_t line_number = 0;
    while (std::getline(lines, line)) {
      ++line_number;
      const auto fields = split_whitespace(line);
      if (fields.empty()) continue;
      if (fields.size() != 16) {
        throw DatasetError("'" + traj + "' line " + std::to_string(line_number) +
                           ": expected 16 numbers (4x4)");
      }
      Eigen::Matrix4d T;
      for (int k = 0; k < 16; ++k)
        T(k / 4, k % 4) = parse_double(fields[static_cast<std::size_t>(k)], traj, line_number);
      poses.push_back(sdk::SE3::from_matrix(T));
    }
  }

  for (std::size_t i = 0; i < colors.size(); ++i) {
    FrameRecord frame;
    frame.timestamp = static_cast<double>(i) / kReplicaRateHz;
    frame.color_path = colors[i];
    const std::string name = fs::path(colors[i]).filename().string();
    const std::string depth =
        join_path(results, "depth" + fs::path(name.substr(5)).replace_extension(".png").string());
    if (is_file(depth)) frame.depth_path = depth;
    if (i < poses.size()) frame.T_world_cam_gt = poses[i];
    spec.frames.push_back(frame);
  }
  return spec;
}

}  // namespace orbeez::dataset_detail
