// Writes frames as a TUM RGB-D sequence, the layout `dataset.format: tum` reads
// (framework/src/dataset/tum.cpp), so whatever is written can be run again as a dataset:
//   rgb/<stamp>.png     8-bit colour
//   depth/<stamp>.png   16-bit depth, metres x kDepthScale (the TUM convention), 0 = no depth
//   rgb.txt, depth.txt  "timestamp filename" per frame
//   groundtruth.txt     T_world_cam per frame (TUM trajectory: timestamp tx ty tz qx qy qz qw)
//   camera.yaml         the camera (model, size, intrinsics, radtan coefficients) and depth_scale
// Used by `orbeez synth` (the synthetic sequence) and `orbeez render --sequence` (a map's renders).
#pragma once

#include <sstream>
#include <string>

#include <opencv2/core.hpp>

#include "orbeez/sdk/camera.h"
#include "orbeez/sdk/geometry.h"
#include "orbeez/sdk/image.h"

namespace orbeez {

class TumSequenceWriter {
 public:
  static constexpr double kDepthScale = 5000.0;

  // Creates `dir`, `dir`/rgb and `dir`/depth and checks they are writable; throws
  // std::runtime_error "cannot write <what> to '<dir>': ...; <fix>" otherwise.
  TumSequenceWriter(std::string dir, std::string what, std::string fix);

  // Writes one frame's images (each file atomically). `bgr8` is CV_8UC3 (or CV_8UC1); depth is in
  // metres and pixels <= 0, non-finite or past 65535 / kDepthScale m (13.1 m) are written as 0.
  // An empty depth writes an all-zero map of the colour's size. Frames must come in strictly
  // increasing time at the file names' precision (1 us): throws std::invalid_argument otherwise,
  // and for a depth map of another size than the colour.
  void add(double timestamp, const cv::Mat& bgr8, const sdk::DepthView& depth_m, const sdk::SE3& T_world_cam);

  // Writes the three lists and camera.yaml (`comment` as its first line, after "# "). Until then
  // the folder has no rgb.txt and no dataset reader opens it, so an interrupted write is never
  // taken for a shorter sequence.
  void finish(const sdk::Camera& camera, const std::string& comment);

  std::size_t frames() const { return frames_; }
  const std::string& dir() const { return dir_; }

  // 6 decimals, as the file names and lists carry a timestamp.
  static std::string format_timestamp(double t);
  // Metres -> CV_16UC1 at kDepthScale, by the rule of add().
  static cv::Mat depth_to_u16(const sdk::DepthView& depth_m);

 private:
  std::string dir_;
  std::ostringstream rgb_list_, depth_list_, ground_truth_;
  std::string last_stamp_;
  double last_time_ = 0.0;
  std::size_t frames_ = 0;
};

}  // namespace orbeez
