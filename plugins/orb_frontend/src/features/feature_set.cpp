// FeatureSet's grid and the undistortion of keypoints.
#include <algorithm>
#include <cmath>
#include <limits>

#include "orb_features.h"

namespace orbeez::orb {

std::size_t FeatureSet::memory_bytes() const {
  return keypoints.capacity() * sizeof(Keypoint) + descriptors.capacity() * sizeof(Descriptor) +
         (cell_start_.capacity() + cell_items_.capacity()) * sizeof(int);
}

void FeatureSet::build_grid(const Eigen::Vector2f& bounds_min, const Eigen::Vector2f& bounds_max) {
  bounds_min_ = bounds_min;
  const float width = std::max(bounds_max.x() - bounds_min.x(), 1.0f);
  const float height = std::max(bounds_max.y() - bounds_min.y(), 1.0f);
  inv_cell_w_ = static_cast<float>(kGridCols) / width;
  inv_cell_h_ = static_cast<float>(kGridRows) / height;
  // Keypoints outside the bounds (possible at the strongly distorted corners) go to the border
  // cell, not away: features_in_area clamps its cell range the same way and checks exactly.
  constexpr std::size_t cells = static_cast<std::size_t>(kGridCols * kGridRows);
  std::vector<int> cell_of(keypoints.size());
  cell_start_.assign(cells + 1, 0);
  for (std::size_t i = 0; i < keypoints.size(); ++i) {
    const Eigen::Vector2f& p = keypoints[i].undistorted;
    const int cx =
        std::clamp(static_cast<int>(std::floor((p.x() - bounds_min_.x()) * inv_cell_w_)), 0, kGridCols - 1);
    const int cy =
        std::clamp(static_cast<int>(std::floor((p.y() - bounds_min_.y()) * inv_cell_h_)), 0, kGridRows - 1);
    cell_of[i] = cy * kGridCols + cx;
    ++cell_start_[static_cast<std::size_t>(cell_of[i]) + 1];
  }
  for (std::size_t c = 0; c < cells; ++c) cell_start_[c + 1] += cell_start_[c];
  // Counting sort by cell; a stable pass in index order keeps each cell ascending.
  cell_items_.resize(keypoints.size());
  std::vector<int> next(cell_start_.begin(), cell_start_.end() - 1);
  for (std::size_t i = 0; i < keypoints.size(); ++i)
    cell_items_[static_cast<std::size_t>(next[static_cast<std::size_t>(cell_of[i])]++)] = static_cast<int>(i);
}

std::vector<int> FeatureSet::features_in_area(float x, float y, float radius, int min_level,
                                              int max_level) const {
  std::vector<int> found;
  features_in_area(x, y, radius, min_level, max_level, found);
  return found;
}

void FeatureSet::features_in_area(float x, float y, float radius, int min_level, int max_level,
                                  std::vector<int>& found) const {
  found.clear();
  if (!(radius >= 0) || !std::isfinite(x) || !std::isfinite(y)) return;
  const auto accept = [&](int i) {
    const Keypoint& kp = keypoints[static_cast<std::size_t>(i)];
    if (min_level >= 0 && kp.level < min_level) return false;
    if (max_level >= 0 && kp.level > max_level) return false;
    return std::abs(kp.undistorted.x() - x) < radius && std::abs(kp.undistorted.y() - y) < radius;
  };
  if (cell_start_.empty()) {
    for (std::size_t i = 0; i < keypoints.size(); ++i)
      if (accept(static_cast<int>(i))) found.push_back(static_cast<int>(i));
    return;
  }
  // Cell range of the window, clamped to the grid (border cells hold the out-of-bounds points).
  const auto cell_of = [](float v, float inv, int cells) {
    const float c = std::floor(v * inv);
    if (!(c > 0)) return 0;
    if (c >= static_cast<float>(cells - 1)) return cells - 1;
    return static_cast<int>(c);
  };
  const int cx0 = cell_of(x - radius - bounds_min_.x(), inv_cell_w_, kGridCols);
  const int cx1 = cell_of(x + radius - bounds_min_.x(), inv_cell_w_, kGridCols);
  const int cy0 = cell_of(y - radius - bounds_min_.y(), inv_cell_h_, kGridRows);
  const int cy1 = cell_of(y + radius - bounds_min_.y(), inv_cell_h_, kGridRows);
  for (int cy = cy0; cy <= cy1; ++cy) {
    // The cells cx0..cx1 of one row are contiguous in cell_items_.
    const std::size_t row = static_cast<std::size_t>(cy * kGridCols);
    const int begin = cell_start_[row + static_cast<std::size_t>(cx0)];
    const int end = cell_start_[row + static_cast<std::size_t>(cx1) + 1];
    for (int k = begin; k < end; ++k) {
      const int i = cell_items_[static_cast<std::size_t>(k)];
      if (accept(i)) found.push_back(i);
    }
  }
  // Ascending index order (callers break descriptor ties by the first candidate).
  std::sort(found.begin(), found.end());
}

namespace {
Eigen::Vector2f undistort_pixel(const sdk::Camera& camera, const Eigen::Vector2f& pixel) {
  const Eigen::Vector2d xy = camera.pixel_to_normalized(pixel.cast<double>());
  return {static_cast<float>(camera.fx * xy.x() + camera.cx),
          static_cast<float>(camera.fy * xy.y() + camera.cy)};
}
}  // namespace

void undistort_keypoints(const sdk::Camera& camera, FeatureSet& features) {
  const bool distorted = camera.has_distortion();
  for (Keypoint& kp : features.keypoints)
    kp.undistorted = distorted ? undistort_pixel(camera, kp.pixel) : kp.pixel;
  Eigen::Vector2f bounds_min, bounds_max;
  compute_undistorted_bounds(camera, bounds_min, bounds_max);
  features.build_grid(bounds_min, bounds_max);
}

void compute_undistorted_bounds(const sdk::Camera& camera, Eigen::Vector2f& bounds_min,
                                Eigen::Vector2f& bounds_max) {
  // The image covers pixel centres 0..w-1, i.e. the extent [-0.5, w - 0.5] (sdk/camera.h).
  const float x0 = -0.5f, y0 = -0.5f, x1 = static_cast<float>(camera.width) - 0.5f,
              y1 = static_cast<float>(camera.height) - 0.5f;
  if (!camera.has_distortion()) {
    bounds_min = {x0, y0};
    bounds_max = {x1, y1};
    return;
  }
  // Barrel distortion pulls the edge midpoints in less than the corners and pincushion more, so
  // both are sampled; the extent is their bounding box.
  const float xm = 0.5f * (x0 + x1), ym = 0.5f * (y0 + y1);
  const Eigen::Vector2f samples[8] = {{x0, y0}, {x1, y0}, {x0, y1}, {x1, y1},
                                      {xm, y0}, {xm, y1}, {x0, ym}, {x1, ym}};
  bounds_min.setConstant(std::numeric_limits<float>::max());
  bounds_max.setConstant(std::numeric_limits<float>::lowest());
  for (const auto& s : samples) {
    const Eigen::Vector2f u = undistort_pixel(camera, s);
    bounds_min = bounds_min.cwiseMin(u);
    bounds_max = bounds_max.cwiseMax(u);
  }
}

}  // namespace orbeez::orb
