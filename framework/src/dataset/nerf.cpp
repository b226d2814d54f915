// NeRF / instant-ngp / nerfstudio transforms.json (or transforms_train.json): per-frame file_path
// and 4x4 camera-to-world transform_matrix in the OpenGL/Blender camera convention (x right,
// y up, looking down -z), intrinsics as camera_angle_x or fl_x/fl_y/cx/cy/w/h.
#include <cmath>

#include <nlohmann/json.hpp>

#include "sequence.h"

namespace orbeez::dataset_detail {

namespace {

// Views have no capture times; they are played back as if taken at this rate.
constexpr double kNerfRateHz = 30.0;

std::string resolve_image(const std::string& root, const std::string& file_path) {
  const std::string base = join_path(root, file_path);
  if (is_file(base)) return base;
  for (const char* ext : {".png", ".jpg", ".jpeg", ".PNG", ".JPG"}) {
    if (is_file(base + ext)) return base + ext;
  }
  return base;  // loading reports the missing file by name
}

double number(const nlohmann::json& j, const char* key, const std::string& path) {
  if (!j.contains(key) || !j[key].is_number()) {
    throw DatasetError("'" + path + "': '" + key + "' is missing or not a number");
  }
  return j[key].get<double>();
}

}  // namespace

SequenceSpec read_nerf(const DatasetOptions& options) {
  const std::string& root = options.path;
  std::string file = join_path(root, "transforms.json");
  if (!is_file(file)) file = join_path(root, "transforms_train.json");
  if (!is_file(file))
    throw DatasetError("NeRF dataset '" + root +
                       "' has no transforms.json or transforms_train.json; check dataset.path or dataset.format");

  nlohmann::json json;
  try {
    json = nlohmann::json::parse(read_text_file(file));
  } catch (const nlohmann::json::parse_error& e) {
    // e.byte: where the parser stopped (the library's own text names the JSON grammar rule).
    throw DatasetError("'" + file + "' is not valid JSON (stopped at byte " + std::to_string(e.byte) +
                       "); copy it again from the original dataset");
  } catch (const nlohmann::json::exception& e) {
    throw DatasetError("'" + file + "': " + e.what() + "; copy it again from the original dataset");
  }
  if (!json.contains("frames") || !json["frames"].is_array() || json["frames"].empty()) {
    throw DatasetError("'" + file + "' has no frames");
  }

  SequenceSpec spec;
  spec.name = "nerf:" + folder_name(root);
  spec.nominal_rate = kNerfRateHz;

  // OpenGL camera axes -> OpenCV camera axes: flip y and z (right-multiply by diag(1, -1, -1)).
  Eigen::Matrix4d gl_to_cv = Eigen::Matrix4d::Identity();
  gl_to_cv(1, 1) = -1.0;
  gl_to_cv(2, 2) = -1.0;

  std::size_t index = 0;
  for (const auto& entry : json["frames"]) {
    if (!entry.contains("file_path") || !entry.contains("transform_matrix")) {
      throw DatasetError("'" + file + "' frame " + std::to_string(index) +
                         ": needs file_path and transform_matrix");
    }
    Eigen::Matrix4d T;
    try {
      const auto rows = entry["transform_matrix"].get<std::vector<std::vector<double>>>();
      if (rows.size() < 3 || rows.size() > 4) throw DatasetError("bad size");
      T.setIdentity();
      for (std::size_t r = 0; r < rows.size(); ++r) {
        if (rows[r].size() != 4) throw DatasetError("bad size");
        for (std::size_t c = 0; c < 4; ++c) T(static_cast<int>(r), static_cast<int>(c)) = rows[r][c];
      }
    } catch (const std::exception&) {
      throw DatasetError("'" + file + "' frame " + std::to_string(index) +
                         ": transform_matrix is not a 4x4 matrix");
    }
    FrameRecord frame;
    frame.timestamp = static_cast<double>(index) / kNerfRateHz;
    frame.color_path = resolve_image(root, entry["file_path"].get<std::string>());
    frame.T_world_cam_gt = sdk::SE3::from_matrix(T * gl_to_cv);
    spec.frames.push_back(frame);
    ++index;
  }

  sdk::Camera& c = spec.camera;
  if (json.contains("w") && json.contains("h")) {
    c.width = static_cast<int>(number(json, "w", file));
    c.height = static_cast<int>(number(json, "h", file));
  } else {
    image_size(spec.frames.front().color_path, c.width, c.height);
  }
  if (json.contains("fl_x")) {
    c.fx = number(json, "fl_x", file);
    c.fy = json.contains("fl_y") ? number(json, "fl_y", file) : c.fx;
    // instant-ngp/COLMAP put the top-left pixel's centre at (0.5, 0.5); ours is at (0, 0).
    c.cx = (json.contains("cx") ? number(json, "cx", file) : 0.5 * c.width) - 0.5;
    c.cy = (json.contains("cy") ? number(json, "cy", file) : 0.5 * c.height) - 0.5;
    const double k1 = json.value("k1", 0.0), k2 = json.value("k2", 0.0), p1 = json.value("p1", 0.0),
                 p2 = json.value("p2", 0.0), k3 = json.value("k3", 0.0);
    c.distortion = {{k1, k2, p1, p2, k3}};
    if (k1 != 0.0 || k2 != 0.0 || p1 != 0.0 || p2 != 0.0 || k3 != 0.0)
      c.model = sdk::CameraModel::pinhole_radtan;
  } else if (json.contains("camera_angle_x")) {
    c.fx = 0.5 * c.width / std::tan(0.5 * number(json, "camera_angle_x", file));
    c.fy = json.contains("camera_angle_y")
               ? 0.5 * c.height / std::tan(0.5 * number(json, "camera_angle_y", file))
               : c.fx;
    // A Blender render's optical axis passes through the image centre.
    c.cx = 0.5 * c.width - 0.5;
    c.cy = 0.5 * c.height - 0.5;
  } else if (!options.camera) {
    throw DatasetError("'" + file + "' has neither camera_angle_x nor fl_x; set dataset.camera");
  }
  return spec;
}

}  // namespace orbeez::dataset_detail
