// KITTI odometry: image_0/ (or image_l/) grey images NNNNNN.png, calib.txt (first line P0, with or
// without its "P0:" label), poses.txt (3x4 T_world_cam per frame), times.txt (seconds) if present.
#include <algorithm>
#include <filesystem>
#include <sstream>

#include "sequence.h"

namespace orbeez::dataset_detail {

namespace {

constexpr double kKittiRateHz = 10.0;

sdk::Camera read_calib(const std::string& path) {
  std::istringstream lines(read_text_file(path));
  std::string line;
  std::size_t line_number = 0;
  while (std::getline(lines, line)) {
    ++line_number;
    auto fields = split_whitespace(line);
    if (fields.empty()) continue;
    if (fields[0].back() == ':') {
      if (fields[0] != "P0:") continue;
      fields.erase(fields.begin());
    }
    if (fields.size() < 12) {
      throw DatasetError("'" + path + "' line " + std::to_string(line_number) +
                         ": expected P0 as 12 numbers");
    }
    sdk::Camera c;
    c.fx = parse_double(fields[0], path, line_number);
    c.cx = parse_double(fields[2], path, line_number);
    c.fy = parse_double(fields[5], path, line_number);
    c.cy = parse_double(fields[6], path, line_number);
    return c;
  }
  throw DatasetError("'" + path + "' has no P0 line");
}

}  // namespace

SequenceSpec read_kitti(const DatasetOptions& options) {
  namespace fs = std::filesystem;
  const std::string& root = options.path;
  std::string image_dir;
  for (const char* candidate : {"image_0", "image_l"}) {
    if (is_directory(join_path(root, candidate))) {
      image_dir = join_path(root, candidate);
      break;
    }
  }
  if (image_dir.empty())
    throw DatasetError("KITTI dataset '" + root + "' has no image_0/ or image_l/ folder");

  std::vector<std::string> images;
  std::error_code ec;
  for (fs::directory_iterator it(image_dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string ext = to_lower(it->path().extension().string());
    if (ext == ".png" || ext == ".jpg") images.push_back(it->path().string());
  }
  std::sort(images.begin(), images.end());  // zero-padded names sort in frame order
  if (images.empty()) throw DatasetError("KITTI folder '" + image_dir + "' has no images");

  SequenceSpec spec;
  spec.name = "kitti:" + folder_name(root);
  spec.color_mode = ColorMode::grey;
  spec.nominal_rate = kKittiRateHz;
  const std::string calib = join_path(root, "calib.txt");
  if (is_file(calib)) {
    spec.camera = read_calib(calib);
  } else if (!options.camera) {
    throw DatasetError("KITTI dataset '" + root + "' has no calib.txt; set dataset.camera");
  }
  image_size(images.front(), spec.camera.width, spec.camera.height);

  std::vector<double> times;
  const std::string times_file = join_path(root, "times.txt");
  if (is_file(times_file)) {
    times = read_numbers(times_file);
    if (times.size() < images.size()) {
      throw DatasetError("'" + times_file + "' has " + std::to_string(times.size()) + " times for " +
                         std::to_string(images.size()) + " images");
    }
  }
  Trajectory poses;
  const std::string poses_file = join_path(root, "poses.txt");
  if (is_file(poses_file)) {
    try {
      poses = read_trajectory(poses_file, TrajectoryFormat::kitti);
    } catch (const std::runtime_error& e) {
      throw DatasetError(e.what());
    }
  }

  for (std::size_t i = 0; i < images.size(); ++i) {
    FrameRecord frame;
    frame.timestamp = times.empty() ? static_cast<double>(i) / kKittiRateHz : times[i];
    frame.color_path = images[i];
    if (i < poses.size()) frame.T_world_cam_gt = poses[i].T_world_cam;
    spec.frames.push_back(frame);
  }
  return spec;
}

}  // namespace orbeez::dataset_detail
