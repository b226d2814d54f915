#include "track_frame.h"

#include <cmath>
#include <sstream>

#include <opencv2/imgproc.hpp>

namespace orbeez::orb {

int TrackFrame::matched_inliers() const {
  int n = 0;
  for (std::size_t i = 0; i < map_points.size(); ++i)
    if (map_points[i] != kNoPoint && !outlier[i]) ++n;
  return n;
}

cv::Mat to_gray(const sdk::ColorView& color) {
  const cv::Mat view(color.height, color.width, color.channels == 3 ? CV_8UC3 : CV_8UC1,
                     const_cast<std::uint8_t*>(color.data), color.row_stride());
  cv::Mat gray;
  if (color.channels == 3) {
    cv::cvtColor(view, gray, cv::COLOR_RGB2GRAY);
  } else {
    gray = view.clone();
  }
  return gray;
}

void build_track_frame(const sdk::Frame& frame, const cv::Mat& gray, const OrbExtractor& extractor,
                       const Calibration& calibration, bool use_depth, const SystemOptions& options,
                       TrackFrame& out) {
  out = TrackFrame{};
  out.index = frame.index;
  out.timestamp = frame.timestamp;
  extractor.extract(gray, out.features);
  undistort_keypoints(calibration.camera, out.features);
  const std::size_t n = out.features.size();
  out.depth.assign(n, 0.0f);
  out.map_points.assign(n, kNoPoint);
  out.outlier.assign(n, false);
  if (!use_depth || frame.depth.empty()) return;
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector2f& px = out.features.keypoints[i].pixel;
    const int u = static_cast<int>(std::lround(px.x())), v = static_cast<int>(std::lround(px.y()));
    if (u < 0 || v < 0 || u >= frame.depth.width || v >= frame.depth.height) continue;
    const float d = frame.depth.at(u, v) * static_cast<float>(options.depth_factor);
    if (!std::isfinite(d) || !(d > 0.0f)) continue;
    if (options.max_depth > 0 && d > options.max_depth) continue;
    out.depth[i] = d;
  }
}

std::string check_frame(const sdk::Frame& frame, const sdk::Camera& configured, bool need_depth) {
  std::ostringstream problem;
  const sdk::Camera& c = frame.camera;
  if (!(std::isfinite(c.fx) && std::isfinite(c.fy) && std::isfinite(c.cx) && std::isfinite(c.cy)) || !c.valid()) {
    problem << "frame " << frame.index << " has invalid intrinsics (fx " << c.fx << ", fy " << c.fy << ", size "
            << c.width << "x" << c.height << "); fix the dataset's camera calibration";
  } else if (frame.color.empty()) {
    problem << "frame " << frame.index << " has an empty colour image; check the dataset's image files";
  } else if (frame.color.channels != 1 && frame.color.channels != 3) {
    problem << "frame " << frame.index << " has " << frame.color.channels
            << " colour channels; orb_frontend takes RGB (3) or grey (1)";
  } else if (frame.color.width != c.width || frame.color.height != c.height) {
    problem << "frame " << frame.index << " is " << frame.color.width << "x" << frame.color.height
            << " but the camera is " << c.width << "x" << c.height << "; fix the camera override or the images";
  } else if (configured.valid() && (c.width != configured.width || c.height != configured.height ||
                                    c.fx != configured.fx || c.fy != configured.fy)) {
    problem << "frame " << frame.index << " changes the camera (" << c.width << "x" << c.height << " fx " << c.fx
            << ") from the first frame's (" << configured.width << "x" << configured.height << " fx " << configured.fx
            << "); one run takes one camera";
  } else if (need_depth && frame.depth.empty()) {
    problem << "frame " << frame.index << " has no depth but orb_frontend runs RGB-D; set dataset.sensor: rgbd "
            << "or frontend.params.sensor: monocular";
  } else if (need_depth && (frame.depth.width != c.width || frame.depth.height != c.height)) {
    problem << "frame " << frame.index << " depth is " << frame.depth.width << "x" << frame.depth.height
            << ", colour " << c.width << "x" << c.height << "; depth must be registered to colour";
  }
  return problem.str();
}

}  // namespace orbeez::orb
