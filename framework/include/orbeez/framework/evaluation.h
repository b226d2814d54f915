// Evaluation: trajectory error (ATE after Umeyama alignment, RPE) and image metrics of renders
// (PSNR, SSIM, Depth L1), following the paper's protocol (Sec. V-A "Metrics"): renders along
// the ground-truth trajectory are compared with the real images.
#pragma once

#include <cstddef>
#include <limits>
#include <cstdint>
#include <string>
#include <unordered_map>
#include <memory>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "orbeez/framework/trajectory.h"

namespace orbeez {

enum class Alignment { none, se3, sim3 };

// Similarity transform dst ~ scale * R * src + t.
struct Sim3 {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  double scale = 1.0;
  Eigen::Vector3d apply(const Eigen::Vector3d& p) const { return scale * (R * p) + t; }
};

// Least-squares alignment of corresponding points (Umeyama 1991, Eq. 40-42); with_scale = false
// gives the rigid (SE3) solution. Needs >= 3 non-collinear points; throws std::invalid_argument
// otherwise.
Sim3 umeyama_alignment(const std::vector<Eigen::Vector3d>& src, const std::vector<Eigen::Vector3d>& dst,
                       bool with_scale);

// Pairs estimate and ground truth by nearest timestamp within max_dt (|dt| <= max_dt, seconds;
// each estimate and each ground-truth pose used at most once), like TUM's associate.py: all
// candidate pairs are accepted greedily from the smallest |dt|. Sorted by estimate timestamp.
struct AssociatedPair {
  std::size_t estimate_index;
  std::size_t groundtruth_index;
};
std::vector<AssociatedPair> associate(const Trajectory& estimate, const Trajectory& groundtruth, double max_dt);

struct ErrorStats {
  double rmse = 0, mean = 0, median = 0, std = 0, min = 0, max = 0;
  std::size_t count = 0;
};
// Statistics of `errors` (std is the population standard deviation, as numpy.std in TUM's
// scripts; median of an even count is the mean of the two middle values). All NaN, count 0, when
// `errors` is empty.
ErrorStats error_stats(std::vector<double> errors);

struct AteResult {
  ErrorStats translation;          // metres, after alignment
  Sim3 alignment;                  // maps the estimate into the ground-truth frame
  std::size_t matched = 0;         // associated pairs used
  std::vector<double> errors;      // per matched pair
};
// Absolute trajectory error (Sturm et al. 2012, Eq. 3-4): associates by timestamp, aligns the
// estimate positions to the ground-truth positions (Umeyama; Alignment::none leaves them as they
// are, with an identity `alignment`) and measures |p_gt - S p_est| per pair.
// Throws std::invalid_argument when fewer than 3 poses associate (names the problem).
AteResult compute_ate(const Trajectory& estimate, const Trajectory& groundtruth, Alignment alignment,
                      double max_dt = 0.02);

// The estimate -> ground-truth similarity for RENDERING along the ground truth (not a metric):
// ATE's alignment fits positions only, which leaves the rotation about a near-straight path
// undetermined (a 7-Scenes slice moves ~1 m mostly along one line) and renders from those poses
// look the wrong way. This one fits, per associated pair, the camera centre and three points one
// lever arm ahead along the camera's axes (p + l R e_k), so orientations count as much as
// positions; l is the ground truth's RMS spread about its centroid (at least 0.1 m) and l / s on
// the estimate's side, s the scale of the position-only fit (1 for se3). Alignment::none gives
// the identity. Throws std::invalid_argument like compute_ate.
Sim3 pose_alignment(const Trajectory& estimate, const Trajectory& groundtruth, Alignment alignment,
                    double max_dt = 0.02);

struct RpeResult {
  ErrorStats translation;  // metres per delta
  ErrorStats rotation;     // radians per delta
  double delta_s = 1.0;
  // How large the estimate's motions are against the ground truth's, over the same pairs: the
  // median of angle(est_delta) / angle(gt_delta) over pairs whose ground-truth rotation exceeds
  // 1 degree, and of |scale * trans(est_delta)| / |trans(gt_delta)| over pairs whose ground-truth
  // translation exceeds 1 cm. 1 is right; a wrong focal length, or anything else that makes a
  // tracker under- or over-rotate, moves the first away from 1 while ATE (after alignment) and
  // the RPE above hide what kind of error it is. Both are independent of the world frames and of
  // a fixed camera-to-body offset (conjugation keeps rotation angles; translation norms change
  // only through the offset's lever arm). NaN when no pair qualifies; *_pairs count those used.
  double rotation_ratio = std::numeric_limits<double>::quiet_NaN();
  // Per camera axis (x right, y down, z forward: tilt, pan, roll): the least-squares slope of the
  // estimate's relative rotation vector component on the ground truth's, sum(e_k g_k) / sum(g_k^2),
  // over the same pairs. A focal length too long shrinks tilt and pan but leaves roll (z) at 1,
  // which tells it apart from a tracker that under-rotates about every axis. Meaningful when
  // both trajectories use the same camera axes (as TUM-style files do); NaN for an axis the
  // ground truth never turns about.
  Eigen::Vector3d rotation_axis_ratio = Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  double translation_ratio = std::numeric_limits<double>::quiet_NaN();
  std::size_t rotation_ratio_pairs = 0;
  std::size_t translation_ratio_pairs = 0;
};
// Relative pose error over pairs of frames `delta_s` seconds apart (TUM's evaluate_rpe.py with a
// fixed delta; Sturm et al. 2012, Eq. 1): E = (Q_a^-1 Q_b)^-1 (P_a^-1 P_b) for every associated
// frame a and the associated frame b nearest to t_a + delta_s, which must lie within
// min(delta_s / 2, max(max_dt, half the median frame spacing)) of it (otherwise a is skipped, e.g.
// at the end of the trajectory). Translation error |trans(E)|, rotation error angle(E).
// For monocular runs the estimate's relative translations are first multiplied by `scale` (pass
// the Sim3 ATE alignment's scale). Statistics are NaN when no pair qualifies.
RpeResult compute_rpe(const Trajectory& estimate, const Trajectory& groundtruth, double delta_s = 1.0,
                      double max_dt = 0.02, double scale = 1.0);

// Image metrics. Images are CV_32FC3/CV_32FC1 in [0,1] or CV_8UC3/CV_8UC1 (scaled to [0,1]).
// Both images must have the same size and channel count; throws std::invalid_argument otherwise.
// PSNR in dB with peak 1.0, MSE over all pixels and channels (= cv::PSNR(a, b, 255) for 8 bit);
// identical images give +infinity (cv::PSNR returns ~361 dB there).
double psnr(const cv::Mat& a, const cv::Mat& b);
// PSNR of `render` against `real` after the per-channel affine colour map (gain and offset) that
// fits them best in least squares, applied to `render` and clipped to [0,1]: the colour-corrected
// PSNR of mip-NeRF 360-style evaluations (there a 3x3 matrix plus offset; here the gain and bias
// of a camera's exposure and white balance, as nerf_map's keyframe_exposure models them). It
// tells a field's geometry and texture from the real images' exposure changes, which a map
// trained across auto-exposed views cannot know at an unseen pose. Same inputs as psnr(); a
// constant channel in `render` gets gain 0 and its mean as offset.
double psnr_color_corrected(const cv::Mat& render, const cv::Mat& real);
// SSIM (Wang et al. 2004): 11x11 Gaussian window, sigma 1.5, C1 = 0.01^2, C2 = 0.03^2 on [0,1],
// averaged over channels and the "valid" windows (those wholly inside the image, as the authors'
// ssim_index.m); images smaller than 11x11 use same-size filtering with reflected borders.
double ssim(const cv::Mat& a, const cv::Mat& b);
// Mean |a - b| in metres over pixels where both depths are valid (> 0 and finite); NaN if none.
// Single-channel CV_32F or CV_64F depth maps of equal size; throws std::invalid_argument otherwise.
double depth_l1(const cv::Mat& estimate, const cv::Mat& groundtruth);

// Reconstruction metrics of a point set (a dense cloud, or points sampled on a mesh) against
// reference surface points (the ground-truth depth back-projected), both in metres and in one
// frame, as NeRF-SLAM papers report them (NICE-SLAM, Zhu et al. 2022: accuracy, completion,
// completion ratio) together with precision / recall / F-score at one radius (Knapitsch et al.
// 2017, Tanks and Temples):
//   accuracy_m   mean distance from each point to its nearest reference point
//   completion_m mean distance from each reference point to its nearest point
//   precision    fraction of points within `radius` of the reference
//   recall       fraction of reference points within `radius` of a point (completion ratio)
//   fscore       2 precision recall / (precision + recall), 0 when both are 0
// Distances are exact nearest neighbours (a k-d tree). Non-finite points are left out (and out of
// the counts). Either set empty: counts only, the rest NaN.
// Uses up to `threads` threads; results do not depend on their number.
struct GeometryMetrics {
  std::size_t points = 0, reference_points = 0;
  double accuracy_m = 0, completion_m = 0, precision = 0, recall = 0, fscore = 0;
};
// The per-point distances behind GeometryMetrics (for plot_geometry): the finite points and
// reference points, each with its distance (metres) to the nearest point of the other set.
struct GeometryDistances {
  std::vector<Eigen::Vector3f> points, reference;
  std::vector<float> point_distance, reference_distance;
};
// `distances`, when given, receives them; where one set is empty, the other's distances are all
// +infinity.
GeometryMetrics compare_point_sets(const std::vector<Eigen::Vector3f>& points,
                                   const std::vector<Eigen::Vector3f>& reference, double radius, int threads = 1,
                                   GeometryDistances* distances = nullptr);
// The reference side prepared once (its finite points and their k-d tree), for scoring several
// sets against one ground truth without rebuilding the tree each time (the 7-Scenes reference has
// 1.3 M points). Immutable after construction; may be shared by threads.
class GeometryReference {
 public:
  explicit GeometryReference(const std::vector<Eigen::Vector3f>& points);
  ~GeometryReference();
  GeometryReference(GeometryReference&&) noexcept;
  GeometryReference& operator=(GeometryReference&&) noexcept;
  std::size_t size() const;  // finite points

 private:
  friend GeometryMetrics compare_point_sets(const std::vector<Eigen::Vector3f>& points,
                                            const GeometryReference& reference, double radius, int threads,
                                            GeometryDistances* distances);
  struct Impl;
  std::unique_ptr<const Impl> impl_;
};
GeometryMetrics compare_point_sets(const std::vector<Eigen::Vector3f>& points, const GeometryReference& reference,
                                   double radius, int threads = 1, GeometryDistances* distances = nullptr);

// Points spread uniformly over a triangle mesh's surface: each triangle gets floor(area x
// density) samples plus one more with probability equal to the remainder (so the expected count is
// area x density), at uniform barycentric positions; `max_samples` lowers the density so that
// 95 % of it is expected, and stops there in any case.
// Degenerate triangles get none. Deterministic for a given seed. Throws std::invalid_argument for
// an index past the vertices.
std::vector<Eigen::Vector3f> sample_mesh_surface(const std::vector<Eigen::Vector3f>& vertices,
                                                 const std::vector<Eigen::Vector3i>& triangles,
                                                 double samples_per_m2, std::size_t max_samples,
                                                 std::uint64_t seed = 1);

// One point per occupied voxel of edge `voxel` (metres): the mean of the points in it, in the
// order the voxels are first met. Non-finite points are dropped. Voxel keys hold 21 bits per axis
// (+-2^20 voxels around the origin, 10 km at 1 cm); points farther out share keys.
// VoxelMeans gathers points incrementally (memory by voxel, not by point), voxel_downsample at once.
class VoxelMeans {
 public:
  explicit VoxelMeans(double voxel);  // throws std::invalid_argument unless voxel > 0
  void add(const Eigen::Vector3f& p);
  std::vector<Eigen::Vector3f> means() const;
  std::size_t size() const { return sums_.size(); }

 private:
  double voxel_;
  std::unordered_map<std::uint64_t, std::size_t> index_;
  std::vector<Eigen::Vector3d> sums_;
  std::vector<std::size_t> counts_;
};
std::vector<Eigen::Vector3f> voxel_downsample(const std::vector<Eigen::Vector3f>& points, double voxel);

// Top-view (the two axes of largest ground-truth extent) and side-view (largest and smallest)
// plot of estimate (aligned) vs ground truth, equal scale on both axes of a panel, ticks in
// metres, written atomically as PNG (1600x860). An empty estimate draws the ground truth only.
// Throws std::runtime_error (from write_image_atomic) when the file cannot be written.
void plot_trajectories(const std::string& png_path, const Trajectory& estimate_aligned,
                       const Trajectory& groundtruth, const std::string& title);

// Where a map's geometry is right and where it is missing, as two top views (the two axes of
// largest reference extent, as plot_trajectories): left, the map's points coloured by their
// distance to the reference surface (accuracy / precision); right, the reference points coloured
// by their distance to the map (completion / recall). Each 2x2-pixel bin shows the mean distance
// of the points projecting into it on distance_colour's scale (0 .. 2 radius), the panels share
// one scale and fit the 0.5-99.5 % extent of both sets (whose longest two axes are the view).
// Non-finite points are left out. PNG 1600x860, written atomically; throws std::runtime_error
// when the file cannot be written. An empty set draws an empty panel.
void plot_geometry(const std::string& png_path, const GeometryDistances& distances, double radius,
                   const std::string& title);
// The plot's colour (BGR) for a distance: green at 0, yellow at `radius`, red from 2 radius on.
cv::Vec3b distance_colour(double distance, double radius);

// Applies a Sim3 to every pose of a trajectory (rotations by R, positions by the full Sim3).
Trajectory transform_trajectory(const Trajectory& trajectory, const Sim3& s);

}  // namespace orbeez
