// ORB features for the front end (paper Sec. IV-A, after ORB-SLAM2): an image pyramid, FAST
// corners with an initial and a fallback threshold, an even spatial distribution per level
// (quadtree), intensity-centroid orientation and 256-bit rBRIEF descriptors; plus the descriptor
// distance, a spatial grid for radius queries and the matching helpers every stage shares.
//
// Units: pixels of the level-0 (full-resolution) image, OpenCV's pixel-centre convention
// (sdk/camera.h). Thread safety: an OrbExtractor is immutable after construction; extract() may
// run concurrently on different images.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "orbeez/sdk/camera.h"
#include "orbeez/sdk/status.h"

namespace orbeez::orb {

// 256-bit binary descriptor, bit i of the rBRIEF test pattern in word i/64, bit i%64.
using Descriptor = std::array<std::uint64_t, 4>;

// Hamming distance between two descriptors (0..256), popcount based.
int hamming(const Descriptor& a, const Descriptor& b);

struct OrbOptions {
  int features = 1000;         // target total over all levels (ORB-SLAM2: 1000, KITTI 2000)
  int levels = 8;              // pyramid levels
  float scale_factor = 1.2f;   // between consecutive levels
  int fast_threshold = 20;     // initial FAST threshold
  int fast_threshold_min = 7;  // fallback in a cell where the initial one finds nothing
  int cell_size = 30;          // FAST cell side in level pixels (ORB-SLAM2: 30)
  int threads = 2;             // levels are split over this many threads (1 = caller only)

  // ok, or invalid_argument naming the first bad field and its valid range.
  sdk::Status check() const;
};

struct Keypoint {
  Eigen::Vector2f pixel{0, 0};        // raw (distorted) image coordinates, level-0 pixels
  Eigen::Vector2f undistorted{0, 0};  // same point through the pinhole of the same K
  float angle_deg = 0;                // intensity-centroid orientation, [0, 360)
  float response = 0;                 // FAST/Harris score used for the distribution
  int level = 0;                      // pyramid level it was detected at
};

// Keypoints of one image with their descriptors (same index) and a grid over the undistorted
// image for radius queries.
class FeatureSet {
 public:
  std::vector<Keypoint> keypoints;
  std::vector<Descriptor> descriptors;

  std::size_t size() const { return keypoints.size(); }

  // Builds the grid over the undistorted coordinates. `bounds_min/max` is the undistorted image's
  // extent (compute_undistorted_bounds). Call after keypoints are final (undistort_keypoints
  // calls it).
  void build_grid(const Eigen::Vector2f& bounds_min, const Eigen::Vector2f& bounds_max);

  // Indices of keypoints whose undistorted position lies within `radius` (square window, as
  // ORB-SLAM) of (x, y), optionally restricted to levels [min_level, max_level] (-1 = no limit).
  // Ascending index order. Without a grid (build_grid not called) every keypoint is scanned.
  std::vector<int> features_in_area(float x, float y, float radius, int min_level = -1,
                                    int max_level = -1) const;
  // Same query into `found` (cleared first), so a caller looping over many windows reuses one
  // buffer instead of allocating per query (the tracker makes ~2000 queries per frame).
  void features_in_area(float x, float y, float radius, int min_level, int max_level,
                        std::vector<int>& found) const;

  // Heap bytes held (keypoints, descriptors, the grid's arrays), for memory accounting.
  std::size_t memory_bytes() const;

 private:
  static constexpr int kGridCols = 64, kGridRows = 48;
  Eigen::Vector2f bounds_min_{0, 0};
  float inv_cell_w_ = 0, inv_cell_h_ = 0;
  // The grid in compressed rows: the keypoints of cell c (row-major, kGridCols * kGridRows
  // cells) are cell_items_[cell_start_[c] .. cell_start_[c + 1]), ascending. Two flat arrays
  // instead of one vector per cell: a FeatureSet is copied per frame (last frame, keyframes),
  // and 3072 small vectors made that copy and the build a few thousand allocations.
  std::vector<int> cell_start_;
  std::vector<int> cell_items_;
};

class OrbExtractor {
 public:
  // Throws std::invalid_argument with options.check()'s message for invalid options.
  explicit OrbExtractor(const OrbOptions& options);

  // Detects and describes features in an 8-bit single-channel image (CV_8UC1, continuous or
  // not). Fills `out.keypoints` (pixel, angle, response, level; undistorted = pixel) and
  // `out.descriptors`. Deterministic for a given image (also across `threads`). Keypoints are
  // ordered by level. Throws std::invalid_argument (message as extract_checked) on a bad image.
  void extract(const cv::Mat& gray, FeatureSet& out) const;
  // Same, but a bad image (empty, not CV_8UC1, smaller than 2 * 16 + 1 pixels a side) gives
  // invalid_argument naming the problem, and `out` is left empty.
  sdk::Status extract_checked(const cv::Mat& gray, FeatureSet& out) const;

  const OrbOptions& options() const { return options_; }
  // Per level: scale (1.2^level), its inverse, sigma^2 = scale^2 and 1/sigma^2 (for the
  // reprojection-error information matrices, Eq. 6-8).
  const std::vector<float>& scale_factors() const { return scale_; }
  const std::vector<float>& inv_scale_factors() const { return inv_scale_; }
  const std::vector<float>& level_sigma2() const { return sigma2_; }
  const std::vector<float>& inv_level_sigma2() const { return inv_sigma2_; }
  // Target keypoint count per level: a geometric series of ratio 1/scale_factor summing to
  // options.features (ORB-SLAM2's split).
  const std::vector<int>& features_per_level() const { return features_per_level_; }

 private:
  OrbOptions options_;
  std::vector<float> scale_, inv_scale_, sigma2_, inv_sigma2_;
  std::vector<int> features_per_level_;
};

// Sets each keypoint's `undistorted` from `pixel` with the camera's distortion (identity for
// pinhole cameras) and builds the grid over the undistorted image bounds.
void undistort_keypoints(const sdk::Camera& camera, FeatureSet& features);

// Extent of the undistorted image (corners and edge midpoints undistorted), for the grid.
void compute_undistorted_bounds(const sdk::Camera& camera, Eigen::Vector2f& bounds_min,
                                Eigen::Vector2f& bounds_max);

struct DescriptorMatch {
  int query = -1;  // index in the first set
  int train = -1;  // index in the second set
  int distance = 256;
};

// Keeps the matches whose keypoint rotation difference falls in the three most populated bins
// of a 30-bin histogram (ORB-SLAM's rotation consistency check). `angle_query/train` give each
// match's two keypoint angles in degrees.
std::vector<DescriptorMatch> filter_by_rotation(const std::vector<DescriptorMatch>& matches,
                                                const std::vector<Keypoint>& query,
                                                const std::vector<Keypoint>& train);

// Window matching for monocular initialization and frame-to-frame search: for each keypoint of
// `query` at level 0..max_level, candidates of `train` at levels 0..max_level within `radius` of
// its undistorted position, best distance <= max_distance, best < ratio * second best,
// one-to-one (a later better match replaces an earlier one), then the rotation check when
// `check_rotation`. max_level = 0 is ORB-SLAM2's SearchForInitialization. Sorted by query.
std::vector<DescriptorMatch> match_in_window(const FeatureSet& query, const FeatureSet& train, float radius,
                                             int max_distance = 50, float ratio = 0.9f,
                                             bool check_rotation = true, int max_level = 0);

}  // namespace orbeez::orb
