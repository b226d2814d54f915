// Sparse points from colour at known poses; the method is in the header.
#include "point_triangulator.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include <Eigen/Cholesky>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

namespace replay {
namespace {
using orbeez::sdk::Camera;
using orbeez::sdk::ColorView;
using orbeez::sdk::SE3;

// ORB's pyramid scale (OpenCV's default, as ORB-SLAM): a feature of octave o is measured on an
// image 1.2^o times smaller, so its pixel uncertainty is 1.2^o times larger.
constexpr double kScaleFactor = 1.2;

double octave_scale(int octave) { return std::pow(kScaleFactor, std::max(0, octave)); }

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

int hamming(const std::array<std::uint64_t, 4>& a, const std::array<std::uint64_t, 4>& b) {
  return __builtin_popcountll(a[0] ^ b[0]) + __builtin_popcountll(a[1] ^ b[1]) + __builtin_popcountll(a[2] ^ b[2]) +
         __builtin_popcountll(a[3] ^ b[3]);
}

cv::Mat grey_image(const ColorView& color) {
  const int type = color.channels == 3 ? CV_8UC3 : CV_8UC1;
  // OpenCV does not write through this header; the const_cast only fits its constructor.
  const cv::Mat wrapped(color.height, color.width, type, const_cast<std::uint8_t*>(color.data), color.row_stride());
  if (color.channels == 1) return wrapped;
  cv::Mat grey;
  cv::cvtColor(wrapped, grey, cv::COLOR_RGB2GRAY);
  return grey;
}

std::array<std::uint8_t, 3> pixel_color(const ColorView& color, const Eigen::Vector2f& pixel) {
  const int u = std::clamp(static_cast<int>(std::lround(pixel.x())), 0, color.width - 1);
  const int v = std::clamp(static_cast<int>(std::lround(pixel.y())), 0, color.height - 1);
  if (color.channels == 3) return {color.at(u, v, 0), color.at(u, v, 1), color.at(u, v, 2)};
  const std::uint8_t g = color.at(u, v, 0);
  return {g, g, g};
}

}  // namespace

std::size_t PointTriangulator::memory_bytes() const {
  std::size_t bytes = poses_.capacity() * sizeof(KeyframePose) + landmarks_.capacity() * sizeof(Landmark) +
                      (active_.capacity() + free_.capacity()) * sizeof(std::size_t);
  for (std::size_t index : active_) bytes += landmarks_[index].views.capacity() * sizeof(View);
  for (const KeyframeFeatures& f : window_) {
    bytes += f.features.capacity() * sizeof(View) + f.rays.capacity() * sizeof(Eigen::Vector3d) +
             f.descriptors.capacity() * sizeof(Descriptor) + f.landmark.capacity() * sizeof(std::int64_t);
  }
  return bytes;
}

void PointTriangulator::add_keyframe(const SE3& T_world_cam, const Camera& camera, const ColorView& color,
                                     std::uint64_t& next_id, std::vector<TriangulatedPoint>& points,
                                     std::vector<KeyframeObservation>& observations) {
  KeyframeFeatures frame;
  frame.keyframe = static_cast<std::uint32_t>(poses_.size());
  poses_.push_back(KeyframePose{T_world_cam, T_world_cam.inverse(), camera});

  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;
  cv::Ptr<cv::ORB> orb = cv::ORB::create(options_.features, static_cast<float>(kScaleFactor), 8);
  orb->detectAndCompute(grey_image(color), cv::noArray(), keypoints, descriptors);
  frame.features.reserve(keypoints.size());
  for (std::size_t k = 0; k < keypoints.size(); ++k) {
    View view;
    view.keyframe = frame.keyframe;
    view.octave = keypoints[k].octave;
    view.pixel = Eigen::Vector2f(keypoints[k].pt.x, keypoints[k].pt.y);
    const Eigen::Vector2d xy = camera.pixel_to_normalized(view.pixel.cast<double>());
    frame.features.push_back(view);
    frame.rays.emplace_back(xy.x(), xy.y(), 1.0);
    Descriptor d;
    std::memcpy(d.data(), descriptors.ptr<std::uint8_t>(static_cast<int>(k)), sizeof(Descriptor));
    frame.descriptors.push_back(d);
  }
  frame.landmark.assign(frame.features.size(), -1);

  std::vector<std::size_t> touched;
  for (auto older = window_.rbegin(); older != window_.rend(); ++older) match_pair(frame, *older, color, touched);

  std::sort(touched.begin(), touched.end());
  touched.erase(std::unique(touched.begin(), touched.end()), touched.end());
  for (std::size_t index : touched) {
    Landmark& l = landmarks_[index];
    if (l.views.size() < static_cast<std::size_t>(options_.min_views)) continue;
    TriangulatedPoint p;
    p.first_publication = !l.published;
    if (!l.published) {
      l.published = true;
      l.id = next_id++;
      ++published_;
    }
    p.id = l.id;
    p.position_world = l.position;
    p.color = l.color;
    p.views = static_cast<std::uint32_t>(l.views.size());
    points.push_back(p);
  }
  for (std::size_t k = 0; k < frame.features.size(); ++k) {
    if (frame.landmark[k] < 0) continue;
    const Landmark& l = landmarks_[static_cast<std::size_t>(frame.landmark[k])];
    if (l.published) observations.push_back(KeyframeObservation{l.id, frame.features[k].pixel, l.position});
  }
  window_.push_back(std::move(frame));
  while (window_.size() > static_cast<std::size_t>(options_.window) + 1) window_.pop_front();
  // A landmark that no keyframe of the window sees can gain no view and is referenced by no
  // feature of the window: the caller holds what was published of it, so its slot is reused.
  // Memory and this scan stay bounded by the window's landmarks, however long the run.
  const std::uint32_t oldest = window_.front().keyframe;
  for (std::size_t k = 0; k < active_.size();) {
    Landmark& l = landmarks_[active_[k]];
    if (l.views.back().keyframe < oldest) {
      l = Landmark{};
      free_.push_back(active_[k]);
      active_[k] = active_.back();
      active_.pop_back();
    } else {
      ++k;
    }
  }
}

void PointTriangulator::match_pair(KeyframeFeatures& newer, KeyframeFeatures& older, const ColorView& newer_color,
                                   std::vector<std::size_t>& touched) {
  const KeyframePose& pose_new = poses_[newer.keyframe];
  const KeyframePose& pose_old = poses_[older.keyframe];
  const SE3 T_new_old = pose_new.T_cam_world * pose_old.T_world_cam;
  const Eigen::Vector3d t = T_new_old.translation();
  // A pure rotation has no epipolar geometry and no depth to triangulate.
  if (!(t.norm() > 1e-4)) return;
  const Eigen::Matrix3d E = skew(t) * T_new_old.rotation().toRotationMatrix();
  const double focal = 0.5 * (pose_new.camera.fx + pose_new.camera.fy);

  // Epipolar line of each older feature in the newer image (normalised coordinates), scaled so
  // that |line . ray| is the distance in pixels.
  std::vector<Eigen::Vector3d> lines(older.rays.size());
  for (std::size_t j = 0; j < older.rays.size(); ++j) {
    const Eigen::Vector3d l = E * older.rays[j];
    const double n = std::hypot(l.x(), l.y());
    // A feature at the epipole has no line; NaN makes it fail every distance test below.
    lines[j] = n > 0 ? Eigen::Vector3d(l * (focal / n)) : Eigen::Vector3d::Constant(std::nan(""));
  }

  constexpr int kNone = std::numeric_limits<int>::max();
  // For each older feature, the newer feature that matched it best (and its distance).
  std::vector<std::int64_t> match_of_older(older.rays.size(), -1);
  std::vector<int> distance_of_older(older.rays.size(), kNone);
  for (std::size_t i = 0; i < newer.rays.size(); ++i) {
    if (newer.landmark[i] >= 0) continue;  // matched to a newer keyframe of the window already
    const int octave = newer.features[i].octave;
    const double bound = options_.max_epipolar_px * octave_scale(octave);
    int best = kNone, second = kNone;
    std::int64_t best_j = -1;
    for (std::size_t j = 0; j < older.rays.size(); ++j) {
      if (std::abs(older.features[j].octave - octave) > 1) continue;
      if (!(std::abs(lines[j].dot(newer.rays[i])) <= bound)) continue;
      const int d = hamming(newer.descriptors[i], older.descriptors[j]);
      if (d < best) {
        second = best;
        best = d;
        best_j = static_cast<std::int64_t>(j);
      } else if (d < second) {
        second = d;
      }
    }
    if (best_j < 0 || best > options_.max_hamming) continue;
    if (second != kNone && !(best < options_.ratio * second)) continue;
    const std::size_t j = static_cast<std::size_t>(best_j);
    if (best < distance_of_older[j]) {
      distance_of_older[j] = best;
      match_of_older[j] = static_cast<std::int64_t>(i);
    }
  }

  const double min_parallax_cos = std::cos(options_.min_parallax_deg * M_PI / 180.0);
  for (std::size_t j = 0; j < older.rays.size(); ++j) {
    if (match_of_older[j] < 0) continue;
    const std::size_t i = static_cast<std::size_t>(match_of_older[j]);
    const View& view_new = newer.features[i];
    if (older.landmark[j] >= 0) {
      const std::size_t index = static_cast<std::size_t>(older.landmark[j]);
      Landmark& l = landmarks_[index];
      // One view per keyframe (another feature of this keyframe may have joined it already).
      bool seen_here = false;
      for (const View& v : l.views) seen_here = seen_here || v.keyframe == newer.keyframe;
      if (seen_here) continue;
      std::vector<View> views = l.views;
      views.push_back(view_new);
      Eigen::Vector3d point;
      if (!triangulate(views, point)) continue;
      bool ok = true;
      for (const View& v : views) ok = ok && consistent(point, v);
      if (!ok) continue;
      l.views = std::move(views);
      l.position = point;
      newer.landmark[i] = static_cast<std::int64_t>(index);
      touched.push_back(index);
      continue;
    }
    const View& view_old = older.features[j];
    Landmark l;
    l.views = {view_old, view_new};
    if (!triangulate(l.views, l.position)) continue;
    if (!consistent(l.position, view_old) || !consistent(l.position, view_new)) continue;
    const Eigen::Vector3d ray_old = (l.position - pose_old.T_world_cam.translation()).normalized();
    const Eigen::Vector3d ray_new = (l.position - pose_new.T_world_cam.translation()).normalized();
    if (ray_old.dot(ray_new) > min_parallax_cos) continue;
    l.color = pixel_color(newer_color, view_new.pixel);
    std::size_t index = landmarks_.size();
    if (free_.empty()) {
      landmarks_.push_back(std::move(l));
    } else {
      index = free_.back();
      free_.pop_back();
      landmarks_[index] = std::move(l);
    }
    active_.push_back(index);
    older.landmark[j] = static_cast<std::int64_t>(index);
    newer.landmark[i] = static_cast<std::int64_t>(index);
    touched.push_back(index);
  }
}

bool PointTriangulator::triangulate(const std::vector<View>& views, Eigen::Vector3d& point) const {
  // Minimises sum_k |(I - d_k d_k^T)(p - c_k)|^2 over p: each view's ray from its centre c_k
  // along the unit direction d_k.
  Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
  Eigen::Vector3d b = Eigen::Vector3d::Zero();
  for (const View& v : views) {
    const KeyframePose& pose = poses_[v.keyframe];
    const Eigen::Vector2d xy = pose.camera.pixel_to_normalized(v.pixel.cast<double>());
    const Eigen::Vector3d d = (pose.T_world_cam.rotation() * Eigen::Vector3d(xy.x(), xy.y(), 1.0)).normalized();
    const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - d * d.transpose();
    A += P;
    b += P * pose.T_world_cam.translation();
  }
  // Parallel rays leave A with a (near) zero eigenvalue along them.
  const Eigen::LDLT<Eigen::Matrix3d> ldlt(A);
  if (ldlt.info() != Eigen::Success || !(ldlt.vectorD().minCoeff() > 1e-9)) return false;
  point = ldlt.solve(b);
  if (!point.allFinite()) return false;
  // The ray midpoint weighs each view by metres, not pixels, and is biased towards the nearer
  // camera at small parallax: a few Gauss-Newton steps on the reprojection errors (in undistorted
  // normalised coordinates, each view weighted by 1 / its octave's scale^2) finish it.
  std::vector<Eigen::Vector2d> observed(views.size());
  for (std::size_t k = 0; k < views.size(); ++k) {
    observed[k] = poses_[views[k].keyframe].camera.pixel_to_normalized(views[k].pixel.cast<double>());
  }
  for (int iteration = 0; iteration < 5; ++iteration) {
    Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
    Eigen::Vector3d g = Eigen::Vector3d::Zero();
    for (std::size_t k = 0; k < views.size(); ++k) {
      const KeyframePose& pose = poses_[views[k].keyframe];
      const Eigen::Matrix3d R = pose.T_cam_world.rotation().toRotationMatrix();
      const Eigen::Vector3d p = pose.T_cam_world * point;
      if (!(p.z() > 1e-6)) return false;
      const double inv_z = 1.0 / p.z();
      const Eigen::Vector2d r(p.x() * inv_z - observed[k].x(), p.y() * inv_z - observed[k].y());
      Eigen::Matrix<double, 2, 3> J_p;
      J_p << inv_z, 0, -p.x() * inv_z * inv_z, 0, inv_z, -p.y() * inv_z * inv_z;
      const Eigen::Matrix<double, 2, 3> J = J_p * R;
      const double scale = octave_scale(views[k].octave);
      const double w = 1.0 / (scale * scale);
      H += w * J.transpose() * J;
      g += w * J.transpose() * r;
    }
    const Eigen::LDLT<Eigen::Matrix3d> step(H);
    if (step.info() != Eigen::Success) break;
    const Eigen::Vector3d delta = step.solve(-g);
    if (!delta.allFinite()) break;
    point += delta;
    if (delta.norm() < 1e-7 * (1.0 + point.norm())) break;
  }
  return point.allFinite();
}

bool PointTriangulator::consistent(const Eigen::Vector3d& point, const View& view) const {
  const KeyframePose& pose = poses_[view.keyframe];
  const Eigen::Vector3d p_cam = pose.T_cam_world * point;
  if (!(p_cam.z() > 0)) return false;
  const Eigen::Vector2d error = pose.camera.project(p_cam) - view.pixel.cast<double>();
  const double bound = options_.max_error_px * octave_scale(view.octave);
  return error.squaredNorm() <= bound * bound;
}

}  // namespace replay
