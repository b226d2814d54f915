#include "orbeez/framework/dataset.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <vector>

#include <yaml-cpp/yaml.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "orbeez/framework/io.h"
#include "orbeez/framework/synthetic.h"
#include "sequence.h"

namespace orbeez {

namespace fs = std::filesystem;
using namespace dataset_detail;

sdk::Frame LoadedFrame::as_frame(const sdk::Camera& camera) const {
  sdk::Frame frame;
  frame.index = index;
  frame.timestamp = timestamp;
  frame.camera = camera;
  frame.color = color.view();
  if (!depth.empty()) frame.depth = depth.view();
  if (T_world_cam_gt) frame.T_world_cam_groundtruth = &*T_world_cam_gt;
  return frame;
}

namespace dataset_detail {

bool is_directory(const std::string& path) {
  std::error_code ec;
  return fs::is_directory(path, ec);
}

bool is_file(const std::string& path) {
  std::error_code ec;
  return fs::is_regular_file(path, ec);
}

std::string join_path(const std::string& a, const std::string& b) {
  return (fs::path(a) / b).string();
}

std::string folder_name(const std::string& path) {
  fs::path p(path);
  if (p.filename().empty()) p = p.parent_path();
  std::string name = p.filename().string();
  if (name == "." || name == "..") name = fs::absolute(p).lexically_normal().filename().string();
  return name;
}

std::string read_text_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw DatasetError("cannot open '" + path + "'");
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::string trim(const std::string& s) {
  const auto begin = s.find_first_not_of(" \t\r\n");
  if (begin == std::string::npos) return "";
  return s.substr(begin, s.find_last_not_of(" \t\r\n") - begin + 1);
}

std::string to_lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

std::vector<std::string> split_whitespace(const std::string& line) {
  std::istringstream stream(line);
  std::vector<std::string> fields;
  std::string field;
  while (stream >> field) fields.push_back(field);
  return fields;
}

double parse_double(const std::string& text, const std::string& file, std::size_t line) {
  char* end = nullptr;
  const double value = std::strtod(text.c_str(), &end);
  if (text.empty() || end != text.c_str() + text.size()) {
    throw DatasetError("'" + file + "' line " + std::to_string(line) + ": '" + text +
                       "' is not a number; fix that line or copy the file again from the original dataset");
  }
  return value;
}

std::vector<double> read_numbers(const std::string& path) {
  std::string text = read_text_file(path);
  std::replace(text.begin(), text.end(), ',', ' ');
  std::vector<double> values;
  std::size_t line_number = 0;
  std::istringstream lines(text);
  std::string line;
  while (std::getline(lines, line)) {
    ++line_number;
    for (const std::string& field : split_whitespace(line))
      values.push_back(parse_double(field, path, line_number));
  }
  return values;
}

std::optional<sdk::SE3> read_pose_matrix_file(const std::string& path) {
  const std::vector<double> v = read_numbers(path);
  if (v.size() != 16 && v.size() != 12) {
    throw DatasetError("pose file '" + path + "' holds " + std::to_string(v.size()) +
                       " numbers; expected a 4x4 matrix (16)");
  }
  Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
  for (int r = 0; r < static_cast<int>(v.size()) / 4; ++r)
    for (int c = 0; c < 4; ++c) T(r, c) = v[static_cast<std::size_t>(r * 4 + c)];
  if (!T.allFinite()) return std::nullopt;
  return sdk::SE3::from_matrix(T);
}

std::vector<long> associate_timestamps(const std::vector<double>& a, const std::vector<double>& b,
                                       double max_dt) {
  struct Candidate {
    double dt;
    std::size_t i, j;
  };
  std::vector<Candidate> candidates;
  for (std::size_t i = 0; i < a.size(); ++i) {
    auto it = std::lower_bound(b.begin(), b.end(), a[i] - max_dt);
    for (; it != b.end() && *it <= a[i] + max_dt; ++it) {
      candidates.push_back({std::abs(*it - a[i]), i, static_cast<std::size_t>(it - b.begin())});
    }
  }
  std::stable_sort(candidates.begin(), candidates.end(),
                   [](const Candidate& x, const Candidate& y) { return x.dt < y.dt; });
  std::vector<long> match(a.size(), -1);
  std::vector<bool> b_used(b.size(), false);
  for (const Candidate& c : candidates) {
    if (match[c.i] >= 0 || b_used[c.j]) continue;
    match[c.i] = static_cast<long>(c.j);
    b_used[c.j] = true;
  }
  return match;
}

CameraFile read_camera_yaml(const std::string& path) {
  CameraFile result;
  try {
    const YAML::Node root = YAML::LoadFile(path);
    const YAML::Node cam = root["camera"] ? root["camera"] : root;
    sdk::Camera& c = result.camera;
    const std::string model = cam["model"] ? cam["model"].as<std::string>() : "pinhole";
    c.width = cam["width"].as<int>();
    c.height = cam["height"].as<int>();
    c.fx = cam["fx"].as<double>();
    c.fy = cam["fy"].as<double>();
    c.cx = cam["cx"].as<double>();
    c.cy = cam["cy"].as<double>();
    if (cam["distortion"]) {
      const auto d = cam["distortion"].as<std::vector<double>>();
      if (d.size() > 5) throw DatasetError("camera file '" + path + "': distortion has more than 5 values");
      std::copy(d.begin(), d.end(), c.distortion.begin());
    }
    if (model == "pinhole_radtan" || model == "radtan") {
      c.model = sdk::CameraModel::pinhole_radtan;
    } else if (model == "pinhole") {
      // A plain pinhole with coefficients given means the user wants them applied.
      c.model = std::any_of(c.distortion.begin(), c.distortion.end(), [](double d) { return d != 0.0; })
                    ? sdk::CameraModel::pinhole_radtan
                    : sdk::CameraModel::pinhole;
    } else {
      throw DatasetError("camera file '" + path + "': unknown model '" + model +
                         "' (use pinhole or pinhole_radtan)");
    }
    if (root["depth_scale"]) result.depth_scale = root["depth_scale"].as<double>();
  } catch (const YAML::Exception& e) {
    throw DatasetError("camera file '" + path + "': " + e.what());
  }
  if (!result.camera.valid()) throw DatasetError("camera file '" + path + "': invalid size or focal length");
  return result;
}

namespace {
// Why the encoded bytes of a PNG or JPEG stop short, "" when they end as the format ends (or are
// neither). libjpeg decodes a cut JPEG into a partly grey frame with only a warning on stderr,
// and libpng prints its own error line before OpenCV gives up: both are told here, as one line.
std::string truncation_of(const std::vector<unsigned char>& bytes) {
  // Whether the marker lies within the last `window` bytes.
  const auto ends_with_within = [&](const unsigned char* marker, std::size_t n, std::size_t window) {
    const std::size_t from = bytes.size() > window ? bytes.size() - window : 0;
    return std::search(bytes.begin() + static_cast<std::ptrdiff_t>(from), bytes.end(), marker, marker + n) !=
           bytes.end();
  };
  static const unsigned char png_signature[] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (bytes.size() >= 8 && std::equal(png_signature, png_signature + 8, bytes.begin())) {
    // The IEND chunk closes every PNG: its type, then a 4-byte CRC.
    static const unsigned char iend[] = {'I', 'E', 'N', 'D', 0xae, 0x42, 0x60, 0x82};
    return ends_with_within(iend, 8, 16) ? "" : "a PNG without its closing IEND chunk";
  }
  if (bytes.size() >= 3 && bytes[0] == 0xff && bytes[1] == 0xd8 && bytes[2] == 0xff) {
    // The end-of-image marker FF D9 (some writers pad after it). Inside the entropy-coded data a
    // 0xff byte is always followed by 0x00 or a restart marker, so FF D9 there means the end.
    static const unsigned char eoi[] = {0xff, 0xd9};
    return ends_with_within(eoi, 2, 64) ? "" : "a JPEG without its end-of-image marker";
  }
  return "";
}
}  // namespace

cv::Mat read_image(const std::string& path, const std::string& what) {
  // Checked first so that a missing file is told apart from an undecodable one.
  if (!is_file(path)) {
    throw DatasetError(what + " '" + path + "' does not exist; check dataset.path and the sequence's file list");
  }
  std::ifstream in(path, std::ios::binary);
  std::vector<unsigned char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string truncated = truncation_of(bytes);
  if (!truncated.empty()) {
    throw DatasetError(what + " '" + path + "' is truncated (" + truncated +
                       "); copy the file again from the original dataset");
  }
  cv::Mat image = bytes.empty() ? cv::Mat() : cv::imdecode(bytes, cv::IMREAD_UNCHANGED);
  if (image.empty()) {
    throw DatasetError(what + " '" + path +
                       "' cannot be decoded (corrupt or not an image); copy the file again from the original dataset");
  }
  return image;
}

void image_size(const std::string& path, int& width, int& height) {
  const cv::Mat image = read_image(path, "image");
  width = image.cols;
  height = image.rows;
}

namespace {

cv::Mat to_8bit(const cv::Mat& image) {
  if (image.depth() == CV_8U) return image;
  cv::Mat converted;
  if (image.depth() == CV_16U) {
    image.convertTo(converted, CV_8U, 1.0 / 257.0);
  } else if (image.depth() == CV_32F || image.depth() == CV_64F) {
    image.convertTo(converted, CV_8U, 255.0);
  } else {
    image.convertTo(converted, CV_8U);
  }
  return converted;
}

// RGBA renders (NeRF-synthetic) are composited onto white, the convention their ground truth
// images are evaluated with.
cv::Mat composite_on_white(const cv::Mat& bgra) {
  cv::Mat bgr(bgra.rows, bgra.cols, CV_8UC3);
  for (int y = 0; y < bgra.rows; ++y) {
    const cv::Vec4b* src = bgra.ptr<cv::Vec4b>(y);
    cv::Vec3b* dst = bgr.ptr<cv::Vec3b>(y);
    for (int x = 0; x < bgra.cols; ++x) {
      const int alpha = src[x][3];
      for (int c = 0; c < 3; ++c)
        dst[x][c] = static_cast<uchar>((src[x][c] * alpha + 255 * (255 - alpha) + 127) / 255);
    }
  }
  return bgr;
}

class SequenceDataset final : public Dataset {
 public:
  SequenceDataset(SequenceSpec spec, const DatasetOptions& options)
      : spec_(std::move(spec)), options_(options) {
    if (options.camera) spec_.camera = *options.camera;
    if (!spec_.camera.valid()) {
      throw DatasetError("dataset '" + options.path + "': no valid camera intrinsics; set dataset.camera");
    }
    if (options.stride == 0) throw DatasetError("dataset.stride must be at least 1");
    if (spec_.frames.empty())
      throw DatasetError("dataset '" + options.path + "' (" + spec_.name + ") has no frames");

    load_depth_ = options.sensor == sdk::SensorType::rgbd;
    if (load_depth_) {
      const bool any_depth = std::any_of(spec_.frames.begin(), spec_.frames.end(),
                                         [](const FrameRecord& f) { return !f.depth_path.empty(); });
      if (!any_depth) {
        throw DatasetError("dataset '" + options.path + "' (" + spec_.name +
                           ") has no depth images; use sensor: monocular");
      }
      depth_scale_ = options.depth_scale > 0.0 ? options.depth_scale : spec_.default_depth_scale;
      if (!(depth_scale_ > 0.0)) {
        throw DatasetError("dataset '" + options.path + "': unknown depth scale; set dataset.depth_scale");
      }
    }

    for (std::size_t i = options.start; i < spec_.frames.size(); i += options.stride) {
      if (options.max_frames > 0 && selected_.size() >= options.max_frames) break;
      selected_.push_back(i);
    }
    if (selected_.empty()) {
      throw DatasetError("dataset '" + options.path + "' has " + std::to_string(spec_.frames.size()) +
                         " frames, none left after dataset.start=" + std::to_string(options.start) +
                         "; lower dataset.start");
    }
    if (options.depth_camera) {
      if (!options.depth_camera->valid()) {
        throw DatasetError("dataset '" + options.path +
                           "': dataset.depth_camera has invalid intrinsics; give width, height, fx, fy, cx, cy");
      }
      // The ground truth follows the colour camera, the one the frames are now expressed in.
      const sdk::SE3 T_depth_color = options.T_color_depth.inverse();
      for (FrameRecord& f : spec_.frames)
        if (f.T_world_cam_gt) f.T_world_cam_gt = *f.T_world_cam_gt * T_depth_color;
    }
    for (std::size_t full_index : selected_) {
      const FrameRecord& f = spec_.frames[full_index];
      if (f.T_world_cam_gt) ground_truth_.push_back({f.timestamp, *f.T_world_cam_gt});
    }

    const double span = spec_.frames[selected_.back()].timestamp - spec_.frames[selected_.front()].timestamp;
    if (selected_.size() >= 2 && span > 0.0) {
      frame_rate_ = static_cast<double>(selected_.size() - 1) / span;
    } else {
      frame_rate_ =
          (spec_.nominal_rate > 0.0 ? spec_.nominal_rate : 30.0) / static_cast<double>(options.stride);
    }
  }

  std::string name() const override { return spec_.name; }
  const sdk::Camera& camera() const override { return spec_.camera; }
  std::size_t size() const override { return selected_.size(); }
  bool has_depth() const override { return load_depth_; }
  double timestamp(std::size_t i) const override { return record(i).timestamp; }
  const Trajectory& ground_truth() const override { return ground_truth_; }
  double frame_rate() const override { return frame_rate_; }

  LoadedFrame load(std::size_t i) const override {
    const FrameRecord& f = record(i);
    LoadedFrame frame;
    frame.index = selected_[i];
    frame.timestamp = f.timestamp;
    frame.T_world_cam_gt = f.T_world_cam_gt;
    frame.color = load_color(f.color_path);
    if (load_depth_ && !f.depth_path.empty()) {
      frame.depth = options_.depth_camera
                        ? register_depth(load_depth(f.depth_path, *options_.depth_camera), *options_.depth_camera,
                                         options_.T_color_depth, spec_.camera)
                        : load_depth(f.depth_path, spec_.camera);
    }
    return frame;
  }

 private:
  const FrameRecord& record(std::size_t i) const {
    if (i >= selected_.size()) {
      throw std::out_of_range("frame " + std::to_string(i) + " of a dataset with " +
                              std::to_string(selected_.size()) + " frames");
    }
    return spec_.frames[selected_[i]];
  }

  static void check_size(const cv::Mat& image, const std::string& path, const sdk::Camera& camera,
                         const char* camera_key) {
    if (image.cols == camera.width && image.rows == camera.height) return;
    throw DatasetError("image '" + path + "' is " + std::to_string(image.cols) + "x" + std::to_string(image.rows) +
                       " but the camera is " + std::to_string(camera.width) + "x" + std::to_string(camera.height) +
                       "; fix " + camera_key);
  }
  void check_size(const cv::Mat& image, const std::string& path) const {
    check_size(image, path, spec_.camera, "dataset.camera");
  }

  sdk::ColorImage load_color(const std::string& path) const {
    cv::Mat image = read_image(path, "image");
    image = to_8bit(image);
    if (image.channels() == 4) image = composite_on_white(image);
    if (spec_.color_mode == ColorMode::grey && image.channels() == 3) {
      cv::cvtColor(image, image, cv::COLOR_BGR2GRAY);
    } else if (spec_.color_mode == ColorMode::rgb && image.channels() == 1) {
      cv::cvtColor(image, image, cv::COLOR_GRAY2BGR);
    }
    if (spec_.resize_color_to_camera &&
        (image.cols != spec_.camera.width || image.rows != spec_.camera.height)) {
      cv::resize(image, image, cv::Size(spec_.camera.width, spec_.camera.height), 0, 0, cv::INTER_AREA);
    }
    check_size(image, path);
    return from_bgr_mat(image);
  }

  // Depth in metres in the image's own camera (`camera`: the dataset camera, or the depth camera
  // when depth is registered).
  sdk::DepthImage load_depth(const std::string& path, const sdk::Camera& camera) const {
    const cv::Mat raw = read_image(path, "depth image");
    if (raw.channels() != 1 || (raw.depth() != CV_16U && raw.depth() != CV_32F)) {
      throw DatasetError("depth image '" + path +
                         "' is not a 1-channel 16-bit or float image; check the sequence's depth list names depth maps");
    }
    check_size(raw, path, camera, options_.depth_camera ? "dataset.depth_camera" : "dataset.camera");
    cv::Mat metres(raw.rows, raw.cols, CV_32FC1);
    const float inv_scale = static_cast<float>(1.0 / depth_scale_);
    const float max_depth = static_cast<float>(options_.max_depth);
    for (int y = 0; y < raw.rows; ++y) {
      float* dst = metres.ptr<float>(y);
      for (int x = 0; x < raw.cols; ++x) {
        float d = 0.0f;
        if (raw.depth() == CV_16U) {
          const std::uint16_t value = raw.ptr<std::uint16_t>(y)[x];
          if (value != 0 && (!spec_.depth_invalid_raw || value != *spec_.depth_invalid_raw))
            d = value * inv_scale;
        } else {
          const float value = raw.ptr<float>(y)[x];
          if (std::isfinite(value) && value > 0.0f) d = value * inv_scale;
        }
        if (max_depth > 0.0f && d > max_depth) d = 0.0f;
        dst[x] = d;
      }
    }
    return depth_from_mat(metres);
  }

  SequenceSpec spec_;
  DatasetOptions options_;
  bool load_depth_ = false;
  double depth_scale_ = 1.0;
  std::vector<std::size_t> selected_;
  Trajectory ground_truth_;
  double frame_rate_ = 30.0;
};

bool has_file_matching(const std::string& dir, const std::string& prefix, const std::string& infix) {
  std::error_code ec;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.rfind(prefix, 0) == 0 && name.find(infix) != std::string::npos) return true;
  }
  return false;
}

std::string detect_format(const std::string& path) {
  if (is_file(join_path(path, "transforms.json")) || is_file(join_path(path, "transforms_train.json"))) {
    return "nerf";
  }
  if (is_file(join_path(path, "rgb.txt"))) return "tum";
  if (is_directory(join_path(path, "mav0")) || is_file(join_path(path, "cam0/data.csv"))) return "euroc";
  if (is_directory(join_path(path, "image_0")) || is_directory(join_path(path, "image_l"))) return "kitti";
  if (has_file_matching(path, "frame-", ".color.")) return "7scenes";
  if (is_directory(join_path(path, "results")) && is_file(join_path(path, "traj.txt"))) return "replica";
  if (is_directory(join_path(path, "color")) && is_directory(join_path(path, "pose"))) return "scannet";
  throw DatasetError("cannot detect the dataset format of '" + path +
                     "' (no rgb.txt, mav0/, image_0/, frame-*.color.*, transforms.json, results/+traj.txt "
                     "or color/+pose/); set dataset.format");
}

std::string formats_list() {
  std::string list;
  for (const std::string& f : dataset_formats()) list += (list.empty() ? "" : ", ") + f;
  return list;
}

}  // namespace

std::unique_ptr<Dataset> make_sequence_dataset(SequenceSpec spec, const DatasetOptions& options) {
  return std::make_unique<SequenceDataset>(std::move(spec), options);
}

}  // namespace dataset_detail

sdk::DepthImage register_depth(const sdk::DepthImage& depth, const sdk::Camera& depth_camera,
                               const sdk::SE3& T_color_depth, const sdk::Camera& color_camera) {
  if (depth.width() != depth_camera.width || depth.height() != depth_camera.height || depth.channels() != 1) {
    throw std::invalid_argument("register_depth: the depth image is " + std::to_string(depth.width()) + "x" +
                                std::to_string(depth.height()) + " but the depth camera is " +
                                std::to_string(depth_camera.width) + "x" + std::to_string(depth_camera.height));
  }
  const int W = color_camera.width, H = color_camera.height;
  sdk::DepthImage out(W, H, 1, 0.0f);
  const Eigen::Matrix3d R = T_color_depth.rotation_matrix();
  const Eigen::Vector3d t = T_color_depth.translation();
  // Half the side of a depth pixel's square in colour pixels per metre of colour depth ratio:
  // a depth pixel at z_d spans z_d / f_d metres, which at z_c is f_c z_d / (f_d z_c) pixels.
  const double half_x = 0.5 * color_camera.fx / depth_camera.fx;
  const double half_y = 0.5 * color_camera.fy / depth_camera.fy;
  for (int v = 0; v < depth.height(); ++v) {
    for (int u = 0; u < depth.width(); ++u) {
      const double z_d = depth.at(u, v);
      if (!(z_d > 0.0)) continue;
      const Eigen::Vector3d X_d(z_d * (u - depth_camera.cx) / depth_camera.fx,
                                z_d * (v - depth_camera.cy) / depth_camera.fy, z_d);
      const Eigen::Vector3d X_c = R * X_d + t;
      if (!(X_c.z() > 1e-6)) continue;
      const double uc = color_camera.fx * X_c.x() / X_c.z() + color_camera.cx;
      const double vc = color_camera.fy * X_c.y() / X_c.z() + color_camera.cy;
      // (1e-9 px of slack: neighbouring footprints meet exactly, so rounding must not drop the
      // pixel centre on their common edge.)
      const double ratio = z_d / X_c.z() + 1e-9;
      // Colour pixels (centres at integer coordinates) inside the footprint; at least the nearest.
      int x0 = static_cast<int>(std::ceil(uc - half_x * ratio)), x1 = static_cast<int>(std::floor(uc + half_x * ratio));
      int y0 = static_cast<int>(std::ceil(vc - half_y * ratio)), y1 = static_cast<int>(std::floor(vc + half_y * ratio));
      if (x1 < x0) x0 = x1 = static_cast<int>(std::lround(uc));
      if (y1 < y0) y0 = y1 = static_cast<int>(std::lround(vc));
      x0 = std::max(x0, 0), y0 = std::max(y0, 0), x1 = std::min(x1, W - 1), y1 = std::min(y1, H - 1);
      const float z_c = static_cast<float>(X_c.z());
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) {
          float& d = out.at(x, y);
          if (d == 0.0f || z_c < d) d = z_c;
        }
    }
  }
  return out;
}

std::vector<std::string> dataset_formats() {
  return {"tum", "7scenes", "euroc", "kitti", "nerf", "replica", "scannet", "synthetic", "auto"};
}

std::unique_ptr<Dataset> open_dataset(const DatasetOptions& options) {
  std::string format = to_lower(options.format);
  if (format == "synthetic") return make_synthetic_dataset(options.synthetic, options);

  const std::vector<std::string> known = dataset_formats();
  if (std::find(known.begin(), known.end(), format) == known.end()) {
    throw DatasetError("unknown dataset format '" + options.format + "'; use one of: " + formats_list());
  }
  if (options.path.empty()) throw DatasetError("dataset.path is empty; set it to the dataset folder");
  if (!is_directory(options.path)) {
    std::error_code ec;
    const bool exists = std::filesystem::exists(options.path, ec);
    throw DatasetError("dataset folder '" + options.path + (exists ? "' is not a folder" : "' does not exist") +
                       "; set dataset.path to the dataset's root folder");
  }
  if (format == "auto") format = detect_format(options.path);

  SequenceSpec spec;
  if (format == "tum") {
    spec = read_tum(options);
  } else if (format == "7scenes") {
    spec = read_7scenes(options);
  } else if (format == "euroc") {
    spec = read_euroc(options);
  } else if (format == "kitti") {
    spec = read_kitti(options);
  } else if (format == "nerf") {
    spec = read_nerf(options);
  } else if (format == "replica") {
    spec = read_replica(options);
  } else {
    spec = read_scannet(options);
  }
  return make_sequence_dataset(std::move(spec), options);
}

}  // namespace orbeez
