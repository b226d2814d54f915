// TUM RGB-D: rgb.txt / depth.txt lists ("timestamp filename"), groundtruth.txt in TUM trajectory
// format; frames are associated by nearest timestamp like TUM's associate.py.
#include <algorithm>
#include <fstream>
#include <iomanip>
#include <regex>
#include <sstream>

#include "sequence.h"

namespace orbeez::dataset_detail {

namespace {

// TUM depth pngs: 5000 units per metre.
constexpr double kTumDepthScale = 5000.0;

struct ListEntry {
  double timestamp;
  std::string file;
};

std::vector<ListEntry> read_list(const std::string& path) {
  const std::string text = read_text_file(path);
  std::istringstream lines(text);
  std::string line;
  std::size_t line_number = 0;
  std::vector<ListEntry> entries;
  while (std::getline(lines, line)) {
    ++line_number;
    const std::string trimmed = trim(line);
    if (trimmed.empty() || trimmed[0] == '#') continue;
    const auto fields = split_whitespace(trimmed);
    if (fields.size() < 2) {
      throw DatasetError("'" + path + "' line " + std::to_string(line_number) +
                         ": expected 'timestamp filename'");
    }
    entries.push_back({parse_double(fields[0], path, line_number), fields[1]});
  }
  std::stable_sort(entries.begin(), entries.end(),
                   [](const ListEntry& a, const ListEntry& b) { return a.timestamp < b.timestamp; });
  return entries;
}

// First lines of a file (its comment header names the recording, e.g. "rgbd_dataset_freiburg3_...").
std::string header_of(const std::string& path) {
  std::ifstream lines(path);  // only the first lines: groundtruth.txt can be megabytes
  std::string header, line;
  for (int i = 0; i < 5 && std::getline(lines, line); ++i) header += line + "\n";
  return header;
}

// 1, 2 or 3 from "freiburg3" or "fr3" as a word part (e.g. "tum_fr3_long_office"), else 0.
int freiburg_number(const std::string& text) {
  static const std::regex pattern("(freiburg|(^|[^a-z0-9])fr)_?([123])([^0-9]|$)");
  std::smatch match;
  const std::string lower = to_lower(text);
  if (std::regex_search(lower, match, pattern)) return match[3].str()[0] - '0';
  return 0;
}

// Calibrations published on the TUM RGB-D website ("file formats" / "camera calibration");
// fr2's distortion is from the same page (also ORB-SLAM's TUM2.yaml). fr3 images are undistorted.
sdk::Camera tum_camera(int freiburg) {
  sdk::Camera c;
  c.width = 640;
  c.height = 480;
  if (freiburg == 1) {
    c.model = sdk::CameraModel::pinhole_radtan;
    c.fx = 517.3, c.fy = 516.5, c.cx = 318.6, c.cy = 255.3;
    c.distortion = {{0.2624, -0.9531, -0.0054, 0.0026, 1.1633}};
  } else if (freiburg == 2) {
    c.model = sdk::CameraModel::pinhole_radtan;
    c.fx = 520.9, c.fy = 521.0, c.cx = 325.1, c.cy = 249.7;
    c.distortion = {{0.2312, -0.7849, -0.0033, -0.0001, 0.9172}};
  } else {
    c.fx = 535.4, c.fy = 539.2, c.cx = 320.1, c.cy = 247.6;
  }
  return c;
}

}  // namespace

SequenceSpec read_tum(const DatasetOptions& options) {
  const std::string& root = options.path;
  const std::string rgb_list = join_path(root, "rgb.txt");
  if (!is_file(rgb_list)) {
    throw DatasetError("TUM dataset '" + root + "' has no rgb.txt; check dataset.path (a TUM RGB-D sequence folder) "
                       "or dataset.format");
  }
  const std::vector<ListEntry> rgb = read_list(rgb_list);
  if (rgb.empty()) throw DatasetError("'" + rgb_list + "' lists no images; it needs 'timestamp filename' lines");

  SequenceSpec spec;
  spec.name = "tum:" + folder_name(root);
  spec.nominal_rate = 30.0;
  spec.default_depth_scale = kTumDepthScale;

  const std::string camera_file = join_path(root, "camera.yaml");
  if (is_file(camera_file)) {
    const CameraFile file = read_camera_yaml(camera_file);
    spec.camera = file.camera;
    if (file.depth_scale > 0.0) spec.default_depth_scale = file.depth_scale;
  } else if (!options.camera) {
    // The folder name usually names the sequence; trimmed copies keep the official list headers.
    int freiburg = freiburg_number(folder_name(root));
    if (freiburg == 0) freiburg = freiburg_number(header_of(rgb_list));
    if (freiburg == 0) freiburg = freiburg_number(header_of(join_path(root, "groundtruth.txt")));
    if (freiburg == 0) {
      throw DatasetError("TUM dataset '" + root +
                         "': cannot tell the camera (freiburg1/2/3) from the folder name or file headers; "
                         "set dataset.camera");
    }
    spec.camera = tum_camera(freiburg);
  }

  std::vector<double> rgb_times;
  for (const ListEntry& e : rgb) rgb_times.push_back(e.timestamp);

  // Depth: only when it is to be loaded, since a frame without depth is then dropped.
  std::vector<long> depth_match(rgb.size(), -1);
  std::vector<ListEntry> depth;
  const std::string depth_list = join_path(root, "depth.txt");
  const bool want_depth = options.sensor == sdk::SensorType::rgbd;
  if (want_depth && is_file(depth_list)) {
    depth = read_list(depth_list);
    std::vector<double> depth_times;
    for (const ListEntry& e : depth) depth_times.push_back(e.timestamp);
    depth_match = associate_timestamps(rgb_times, depth_times, options.association_max_dt);
  }

  Trajectory gt;
  const std::string gt_file = join_path(root, "groundtruth.txt");
  if (is_file(gt_file)) {
    try {
      gt = read_trajectory(gt_file, TrajectoryFormat::tum);
    } catch (const std::runtime_error& e) {
      throw DatasetError(e.what());
    }
    std::stable_sort(gt.begin(), gt.end(),
                     [](const StampedPose& a, const StampedPose& b) { return a.timestamp < b.timestamp; });
  }
  std::vector<double> gt_times;
  for (const StampedPose& p : gt) gt_times.push_back(p.timestamp);
  const std::vector<long> gt_match = associate_timestamps(rgb_times, gt_times, options.association_max_dt);

  for (std::size_t i = 0; i < rgb.size(); ++i) {
    FrameRecord frame;
    frame.timestamp = rgb[i].timestamp;
    frame.color_path = join_path(root, rgb[i].file);
    if (want_depth && !depth.empty()) {
      if (depth_match[i] < 0) continue;  // RGB-D needs both images, as associate.py pairs them
      frame.depth_path = join_path(root, depth[static_cast<std::size_t>(depth_match[i])].file);
    }
    if (gt_match[i] >= 0) frame.T_world_cam_gt = gt[static_cast<std::size_t>(gt_match[i])].T_world_cam;
    spec.frames.push_back(frame);
  }
  // A ground-truth file that matches no frame is almost always a wrong file or clock; evaluating
  // nothing silently would hide it.
  if (!gt.empty() && !spec.frames.empty() &&
      std::none_of(spec.frames.begin(), spec.frames.end(), [](const FrameRecord& f) { return f.T_world_cam_gt; })) {
    std::ostringstream why;
    why << std::fixed << std::setprecision(3) << "TUM dataset '" << root << "': the ground truth in groundtruth.txt ("
        << gt.front().timestamp << " .. " << gt.back().timestamp << " s) covers none of the frames (" << spec.frames.front().timestamp << " .. "
        << spec.frames.back().timestamp << " s) within " << options.association_max_dt
        << " s; check the file or dataset.association_max_dt";
    throw DatasetError(why.str());
  }
  if (spec.frames.empty()) {
    throw DatasetError("TUM dataset '" + root + "': no rgb image has a depth image within " +
                       std::to_string(options.association_max_dt) +
                       " s; check depth.txt or "
                       "dataset.association_max_dt");
  }
  return spec;
}

}  // namespace orbeez::dataset_detail
