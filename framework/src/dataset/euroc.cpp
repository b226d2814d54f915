// EuRoC MAV (ASL layout): mav0/cam0/data.csv ("timestamp_ns,filename"), mav0/cam0/sensor.yaml
// (intrinsics, radial-tangential distortion, T_BS), and ground truth either as cam0_groundtruth.txt
// in the dataset root (ORB-SLAM3's per-image cam0 poses) or as the body ground truth
// mav0/state_groundtruth_estimate0/data.csv, moved to the camera with the sensors' T_BS.
#include <algorithm>
#include <sstream>

#include <yaml-cpp/yaml.h>

#include "sequence.h"

namespace orbeez::dataset_detail {

namespace {

// The files start with OpenCV's "%YAML:1.0" directive, which yaml-cpp rejects.
YAML::Node load_opencv_yaml(const std::string& path) {
  std::istringstream lines(read_text_file(path));
  std::string text, line;
  while (std::getline(lines, line)) {
    if (line.rfind("%YAML", 0) == 0) continue;
    text += line + "\n";
  }
  try {
    return YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw DatasetError("'" + path + "': " + e.what());
  }
}

sdk::SE3 read_T_BS(const YAML::Node& sensor, const std::string& path) {
  if (!sensor["T_BS"]) return sdk::SE3::identity();
  try {
    const auto data = sensor["T_BS"]["data"].as<std::vector<double>>();
    if (data.size() != 16) throw DatasetError("'" + path + "': T_BS.data should hold 16 numbers");
    Eigen::Matrix4d T;
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) T(r, c) = data[static_cast<std::size_t>(r * 4 + c)];
    return sdk::SE3::from_matrix(T);
  } catch (const YAML::Exception& e) {
    throw DatasetError("'" + path + "' T_BS: " + e.what());
  }
}

sdk::Camera read_camera(const YAML::Node& sensor, const std::string& path) {
  sdk::Camera c;
  try {
    const auto intrinsics = sensor["intrinsics"].as<std::vector<double>>();
    const auto resolution = sensor["resolution"].as<std::vector<int>>();
    if (intrinsics.size() != 4 || resolution.size() != 2) {
      throw DatasetError("'" + path + "': expected intrinsics [fu, fv, cu, cv] and resolution [w, h]");
    }
    c.fx = intrinsics[0], c.fy = intrinsics[1], c.cx = intrinsics[2], c.cy = intrinsics[3];
    c.width = resolution[0], c.height = resolution[1];
    const std::string model =
        sensor["distortion_model"] ? sensor["distortion_model"].as<std::string>() : "radial-tangential";
    if (sensor["distortion_coefficients"]) {
      if (model != "radial-tangential" && model != "radtan") {
        throw DatasetError("'" + path + "': distortion model '" + model +
                           "' is not supported (radial-tangential only); set dataset.camera");
      }
      const auto d = sensor["distortion_coefficients"].as<std::vector<double>>();
      if (d.size() < 4 || d.size() > 5)
        throw DatasetError("'" + path + "': expected 4 or 5 distortion coefficients");
      std::copy(d.begin(), d.end(), c.distortion.begin());  // k1 k2 p1 p2 [k3], OpenCV order
      c.model = sdk::CameraModel::pinhole_radtan;
    }
  } catch (const YAML::Exception& e) {
    throw DatasetError("'" + path + "': " + e.what());
  }
  return c;
}

Trajectory read_gt(const std::string& path) {
  try {
    Trajectory t = read_trajectory(path, TrajectoryFormat::euroc_csv);
    std::stable_sort(t.begin(), t.end(),
                     [](const StampedPose& a, const StampedPose& b) { return a.timestamp < b.timestamp; });
    return t;
  } catch (const std::runtime_error& e) {
    throw DatasetError(e.what());
  }
}

}  // namespace

SequenceSpec read_euroc(const DatasetOptions& options) {
  std::string root = options.path;
  std::string mav0 = join_path(root, "mav0");
  if (!is_directory(mav0) && is_directory(join_path(root, "cam0"))) {  // pointed at mav0 itself
    mav0 = root;
    root = join_path(root, "..");
  }
  const std::string cam0 = join_path(mav0, "cam0");
  const std::string list = join_path(cam0, "data.csv");
  if (!is_file(list)) throw DatasetError("EuRoC dataset '" + options.path + "' has no mav0/cam0/data.csv");

  SequenceSpec spec;
  spec.name = "euroc:" + folder_name(options.path);
  spec.color_mode = ColorMode::grey;
  spec.nominal_rate = 20.0;

  const std::string sensor_file = join_path(cam0, "sensor.yaml");
  sdk::SE3 T_body_cam;
  if (is_file(sensor_file)) {
    const YAML::Node sensor = load_opencv_yaml(sensor_file);
    spec.camera = read_camera(sensor, sensor_file);
    T_body_cam = read_T_BS(sensor, sensor_file);
    if (sensor["rate_hz"]) spec.nominal_rate = sensor["rate_hz"].as<double>();
  } else if (!options.camera) {
    throw DatasetError("EuRoC dataset '" + options.path +
                       "' has no mav0/cam0/sensor.yaml; set dataset.camera");
  }

  std::istringstream lines(read_text_file(list));
  std::string line;
  std::size_t line_number = 0;
  while (std::getline(lines, line)) {
    ++line_number;
    const std::string trimmed = trim(line);
    if (trimmed.empty() || trimmed[0] == '#') continue;
    const auto comma = trimmed.find(',');
    if (comma == std::string::npos) {
      throw DatasetError("'" + list + "' line " + std::to_string(line_number) +
                         ": expected 'timestamp,filename'");
    }
    const std::string stamp = trim(trimmed.substr(0, comma));
    char* end = nullptr;
    const long double ns = std::strtold(stamp.c_str(), &end);
    if (stamp.empty() || end != stamp.c_str() + stamp.size()) {
      throw DatasetError("'" + list + "' line " + std::to_string(line_number) + ": '" + stamp +
                         "' is not a number");
    }
    FrameRecord frame;
    frame.timestamp = static_cast<double>(ns / 1e9L);
    frame.color_path = join_path(join_path(cam0, "data"), trim(trimmed.substr(comma + 1)));
    spec.frames.push_back(frame);
  }
  std::stable_sort(spec.frames.begin(), spec.frames.end(),
                   [](const FrameRecord& a, const FrameRecord& b) { return a.timestamp < b.timestamp; });

  Trajectory gt;
  const std::string cam_gt_file = join_path(root, "cam0_groundtruth.txt");
  const std::string body_gt_file = join_path(join_path(mav0, "state_groundtruth_estimate0"), "data.csv");
  if (is_file(cam_gt_file)) {
    // Positions are the cam0 centre. The stored quaternion is the inverse of the camera-to-world
    // rotation: with it inverted the camera's y axis points down (gravity, world -z) and agrees
    // with body ground truth * T_BS; as stored, y would lie horizontal. So invert it here.
    gt = read_gt(cam_gt_file);
    for (StampedPose& p : gt)
      p.T_world_cam = sdk::SE3(p.T_world_cam.rotation().conjugate(), p.T_world_cam.translation());
  } else if (is_file(body_gt_file)) {
    // The estimate is of the ground-truth sensor S' (its own T_BS, usually identity):
    // T_world_cam = T_world_S' * T_S'_body * T_body_cam.
    sdk::SE3 T_body_gtsensor;
    const std::string gt_sensor_file =
        join_path(join_path(mav0, "state_groundtruth_estimate0"), "sensor.yaml");
    if (is_file(gt_sensor_file))
      T_body_gtsensor = read_T_BS(load_opencv_yaml(gt_sensor_file), gt_sensor_file);
    const sdk::SE3 T_gtsensor_cam = T_body_gtsensor.inverse() * T_body_cam;
    gt = read_gt(body_gt_file);
    for (StampedPose& p : gt) p.T_world_cam = p.T_world_cam * T_gtsensor_cam;
  }
  if (!gt.empty()) {
    std::vector<double> frame_times, gt_times;
    for (const FrameRecord& f : spec.frames) frame_times.push_back(f.timestamp);
    for (const StampedPose& p : gt) gt_times.push_back(p.timestamp);
    const std::vector<long> match = associate_timestamps(frame_times, gt_times, options.association_max_dt);
    for (std::size_t i = 0; i < spec.frames.size(); ++i)
      if (match[i] >= 0) spec.frames[i].T_world_cam_gt = gt[static_cast<std::size_t>(match[i])].T_world_cam;
  }
  return spec;
}

}  // namespace orbeez::dataset_detail
