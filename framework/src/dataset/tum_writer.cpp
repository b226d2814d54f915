#include "orbeez/framework/tum_writer.h"

#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <stdexcept>

#include "orbeez/framework/io.h"

namespace orbeez {
namespace fs = std::filesystem;

TumSequenceWriter::TumSequenceWriter(std::string dir, std::string what, std::string fix) : dir_(std::move(dir)) {
  for (const fs::path& d : {fs::path(dir_), fs::path(dir_) / "rgb", fs::path(dir_) / "depth"}) {
    std::error_code ec;
    fs::create_directories(d, ec);
    if (ec) {
      throw std::runtime_error("cannot write " + what + " to '" + dir_ + "': creating '" + d.string() +
                               "' failed: " + ec.message() + "; " + fix);
    }
    if (::access(d.c_str(), W_OK) != 0) {
      throw std::runtime_error("cannot write " + what + " to '" + dir_ + "': '" + d.string() +
                               "' is not writable: " + std::strerror(errno) + "; " + fix);
    }
  }
  // An earlier sequence's rgb.txt would make the folder read as a dataset before finish().
  std::error_code ignored;
  fs::remove(fs::path(dir_) / "rgb.txt", ignored);
  rgb_list_ << "# color images\n# timestamp filename\n";
  depth_list_ << "# depth maps (16-bit, metres x " << kDepthScale << ", 0 = no depth)\n# timestamp filename\n";
  ground_truth_ << "# T_world_cam of each frame\n# timestamp tx ty tz qx qy qz qw\n";
}

std::string TumSequenceWriter::format_timestamp(double t) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "%.6f", t);
  return buffer;
}

cv::Mat TumSequenceWriter::depth_to_u16(const sdk::DepthView& depth_m) {
  cv::Mat depth16(depth_m.height, depth_m.width, CV_16UC1);
  for (int y = 0; y < depth16.rows; ++y) {
    auto* row = depth16.ptr<std::uint16_t>(y);
    for (int x = 0; x < depth16.cols; ++x) {
      const double scaled = std::round(static_cast<double>(depth_m.at(x, y)) * kDepthScale);
      // `!(>= 1)` also takes NaN; a depth past the format's range is unknown, not the range's end.
      row[x] = !(scaled >= 1.0) || scaled > 65535.0 ? std::uint16_t{0} : static_cast<std::uint16_t>(scaled);
    }
  }
  return depth16;
}

void TumSequenceWriter::add(double timestamp, const cv::Mat& bgr8, const sdk::DepthView& depth_m,
                            const sdk::SE3& T_world_cam) {
  const std::string stamp = format_timestamp(timestamp);
  if (!std::isfinite(timestamp) || (frames_ > 0 && !(timestamp > last_time_ && stamp != last_stamp_))) {
    throw std::invalid_argument("frame at time " + stamp + " does not follow the one at " + last_stamp_ +
                                ": a TUM sequence needs strictly increasing timestamps (1 us apart at least)");
  }
  if (!depth_m.empty() && (depth_m.width != bgr8.cols || depth_m.height != bgr8.rows)) {
    throw std::invalid_argument("depth map " + std::to_string(depth_m.width) + "x" + std::to_string(depth_m.height) +
                                " at time " + stamp + " is not the colour image's size " +
                                std::to_string(bgr8.cols) + "x" + std::to_string(bgr8.rows));
  }
  write_image_atomic((fs::path(dir_) / "rgb" / (stamp + ".png")).string(), bgr8);
  const cv::Mat depth16 =
      depth_m.empty() ? cv::Mat::zeros(bgr8.rows, bgr8.cols, CV_16UC1) : depth_to_u16(depth_m);
  write_image_atomic((fs::path(dir_) / "depth" / (stamp + ".png")).string(), depth16);
  rgb_list_ << stamp << " rgb/" << stamp << ".png\n";
  depth_list_ << stamp << " depth/" << stamp << ".png\n";
  const Eigen::Vector3d& t = T_world_cam.translation();
  const Eigen::Quaterniond& q = T_world_cam.rotation();
  char line[256];
  std::snprintf(line, sizeof line, "%s %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", stamp.c_str(), t.x(), t.y(), t.z(),
                q.x(), q.y(), q.z(), q.w());
  ground_truth_ << line;
  last_stamp_ = stamp;
  last_time_ = timestamp;
  ++frames_;
}

void TumSequenceWriter::finish(const sdk::Camera& c, const std::string& comment) {
  const fs::path root(dir_);
  write_text_atomic((root / "depth.txt").string(), depth_list_.str());
  write_text_atomic((root / "groundtruth.txt").string(), ground_truth_.str());
  const bool radtan = c.has_distortion();
  std::string one_line = comment;
  for (char& ch : one_line)
    if (ch == '\n' || ch == '\r') ch = ' ';  // a comment must stay one YAML comment line
  std::ostringstream yaml;
  yaml.precision(17);  // the intrinsics round-trip exactly
  yaml << "# " << one_line << "\ncamera: {model: " << (radtan ? "pinhole_radtan" : "pinhole") << ", width: " << c.width
       << ", height: " << c.height << ", fx: " << c.fx << ", fy: " << c.fy << ", cx: " << c.cx << ", cy: " << c.cy
       << ", distortion: [";
  for (int k = 0; k < 5; ++k) yaml << (k ? ", " : "") << (radtan ? c.distortion[k] : 0.0);
  yaml << "]}\ndepth_scale: " << kDepthScale << "\n";
  write_text_atomic((root / "camera.yaml").string(), yaml.str());
  // rgb.txt last: it is what marks the folder as a TUM sequence (dataset.cpp's format detection).
  write_text_atomic((root / "rgb.txt").string(), rgb_list_.str());
}

}  // namespace orbeez
