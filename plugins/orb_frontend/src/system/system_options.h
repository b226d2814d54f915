// Options of the tracking + local mapping system (paper Sec. IV-A/B after ORB-SLAM2) and the
// calibration every stage shares. Plain values with in-class defaults; the plugin fills them from
// its ParamSpec table and check() names the first bad value.
#pragma once

#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "orb_features.h"
#include "orb_geometry.h"
#include "orbeez/sdk/camera.h"

namespace orbeez::orb {

enum class SensorMode { monocular, rgbd, from_frame };

struct SystemOptions {
  SensorMode sensor = SensorMode::from_frame;  // from_frame: RGB-D when the first frame has depth
  OrbOptions orb;

  // RGB-D: virtual stereo baseline in metres (bf = fx * baseline, orb_geometry.h) and the
  // close/far split of ORB-SLAM2's ThDepth: points closer than close_depth_factor * baseline are
  // "close" (reliable depth). Depths above max_depth (metres, 0 = keep all) are ignored.
  double stereo_baseline = 0.08;
  double close_depth_factor = 40.0;
  double max_depth = 0.0;
  // Multiplies the host's depth (already metres, sdk/data.h); only for data whose depth scale
  // the dataset reader got wrong. Published keyframe depth is scaled the same way.
  double depth_factor = 1.0;

  // Keyframe decision (ORB-SLAM2 NeedNewKeyFrame): fewer tracked points than this ratio of the
  // reference keyframe's (monocular / RGB-D), or more than max_frames since the last one
  // (0 = the sequence's frame rate, 30 when unknown).
  double keyframe_ratio_mono = 0.9;
  double keyframe_ratio_rgbd = 0.9;
  int keyframe_max_frames = 0;
  // A new keyframe also takes the frame's pose-optimization outlier matches (ORB-SLAM2 hands them
  // over "so that bundle adjustment will finally decide"); local BA removes those that stay
  // outliers.
  bool keyframe_keeps_outliers = true;
  // RGB-D: only outliers whose image reprojection alone passes this chi2 gate (2 DOF) are handed
  // over, i.e. matches flagged by their depth disagreement; an image mismatch is left out and its
  // feature gets a fresh point from the keyframe's own depth (see tracker.h). Monocular outliers
  // all go (no depth to make a point from; ORB-SLAM2).
  double keyframe_outlier_chi2 = 5.991;
  // RGB-D: a frame the rule above chose is not made a keyframe when at least this fraction of its
  // inlier points with close depth is already observed by three keyframes at the same or a finer
  // scale (ORB-SLAM2's keyframe-culling criterion, 0.9 there, applied before creation because
  // the maps keep every keyframe; Tracker::redundant_fraction). Bounds the map on revisits.
  // 0 = off. Monocular never (its new points come after the keyframe exists; README).
  double keyframe_redundancy_rgbd = 0.9;
  // RGB-D: a keyframe's feature that no tracked point matched gets no fresh point from its depth
  // when a live point already stands there (projects within 2 px x the level's scale, depth
  // within 1 cm + 2 %): the feature joins that point if their descriptors are within TH_HIGH
  // (100), else it stays without one (Tracker::FreshPointStats counts these cases either way).
  // Off by default: fewer points and keyframes everywhere, but not better tracking everywhere
  // (sequential, loop closing on: 7-Scenes RGB-D 3.49 -> 3.47 cm, synthetic orbit 3600 frames
  // 140 -> 121 keyframes at 0.91 cm both, the 10 fps two-lap orbit 3.88 -> 5.58 cm; README).
  bool keyframe_point_dedup_rgbd = false;
  // Every map point also keeps the descriptor of its newest keyframe observation, and a feature
  // matches the point by the nearer of the two (projection searches, fusion, loop matching).
  bool point_recent_descriptor = false;

  // Tracking: motion-model search window th * 1.2^level px around the predicted pixel
  // (ORB-SLAM2: 15, 7 only for a rectified stereo rig); doubled once when too few matches.
  double motion_window = 15.0;
  // Monocular: lost with at most this many keyframes in the map -> reset and initialize again
  // (ORB-SLAM2: 5); 0 = never reset.
  int reset_max_keyframes = 5;

  // Local mapping.
  int triangulation_neighbors_mono = 20;  // covisible keyframes searched for new points
  int triangulation_neighbors_rgbd = 10;
  int ba_iterations = 10;
  double ba_max_seconds = 0.5;
  // ORB-SLAM2's abort-BA flag (LocalMapping::InsertKeyFrame sets mbAbortBA): a keyframe queued
  // for local mapping ends the running local BA at its next iteration, keeping what it reached,
  // so the new keyframe is processed (and the next one accepted) sooner. Only in realtime runs
  // does a keyframe arrive during a BA; sequential runs drain the queue first and are unchanged.
  // On, as ORB-SLAM2: measured on 7-Scenes realtime (README "Local BA interrupted by a new
  // keyframe"), monocular 1.5x the keyframes and ATE 3.25-3.31 -> 3.20-3.23 cm; RGB-D unchanged.
  bool ba_interrupt_on_keyframe = true;
  // Which solver runs every bundle adjustment (local, initial, global, final; orb_geometry.h
  // BaSolver): native (Levenberg-Marquardt on the dense reduced camera system, up to 320 free
  // poses) or ceres.
  BaSolver ba_solver = BaSolver::native;
  double chi2_mono = 5.991;   // 2 DOF 95% (Huber width sqrt of it)
  double chi2_depth = 7.815;  // 3 DOF 95%
  // RGB-D dense depth alignment (orb_geometry.h "dense depth alignment"; README "Dense depth
  // terms in local BA"): each new keyframe's depth is aligned by point-to-plane ICP to that of
  // the previous keyframe and of its best covisible ones, up to this many (0 = off, ORB-SLAM2),
  // and every alignment that converges enters local and global BA as a relative-pose term with
  // information depth_alignment_weight * sum J^T J / sigma^2 (sigma 1 cm per residual). Depth
  // reduced by depth_alignment_factor (4: 640x480 -> 160x120).
  int depth_alignment_neighbors = 0;
  double depth_alignment_weight = 1.0;
  int depth_alignment_factor = 4;
  // Frame-to-model instead of pairwise (README "Frame-to-model depth terms"): the partners'
  // depths are fused into one TSDF (voxel depth_model_voxel, truncation 3 voxels) at their
  // current poses and the new keyframe is aligned once to its ray-cast; the result is shared out
  // as one relative-pose term per partner, each with 1/N of the alignment's information.
  bool depth_alignment_model = false;
  double depth_model_voxel = 0.02;  // m

  // Monocular initialization: the reference frame is replaced after this many frames without a
  // successful two-view initialization (and when too few matches survive).
  int init_reset_frames = 30;
  int init_min_matches = 100;

  // Relocalization: inliers needed to accept a recovered pose (ORB-SLAM: 50).
  int relocalization_min_inliers = 50;
  int relocalization_candidates = 5;

  double final_ba_seconds = 2.0;  // global BA in finish(); 0 = none

  // Loop closing (src/loop, src/system/loop_closing.h; README "Loop closing"). The place index
  // is built in any case (relocalization queries it); detection and correction only when on.
  bool loop_closing = false;
  double loop_min_score_ratio = 0.5;  // of the best covisible neighbour's tf-idf score
  int loop_consistency = 3;           // consecutive consistent detections
  int loop_min_inliers = 20;          // Sim3/SE3 RANSAC inliers (ORB-SLAM2: 20)
  int loop_min_matches = 40;          // after the guided search (ORB-SLAM2: 40)
  int loop_merge_distance = 50;       // bits: descriptor -> visual word
  double loop_pose_graph_seconds = 2.0;
  double loop_global_ba_seconds = 1.0;  // global BA after a loop (0 = none)

  std::uint64_t seed = 0;
  int threads = 1;  // Ceres threads for BA
  // The host's HostContext::deterministic() (sequential runs): the *_seconds caps above are then
  // ignored and the solves' iteration counts alone bound them, so a run does not depend on the
  // machine's load. Realtime runs keep the caps (the mapper must keep up with the camera).
  bool deterministic = false;
  // A solve's wall-clock cap: `seconds`, or none (infinity) in deterministic runs.
  double solve_seconds(double seconds) const {
    return deterministic ? std::numeric_limits<double>::infinity() : seconds;
  }

  // "" when valid, else a message naming the parameter and the fix.
  std::string check() const;
};

// Camera and pyramid facts every matcher and solver needs. Built once per run.
struct Calibration {
  sdk::Camera camera;
  PinholeK K;  // K.bf set for RGB-D
  Eigen::Vector2f bounds_min{0, 0}, bounds_max{0, 0};  // undistorted image extent
  int levels = 8;
  float scale_factor = 1.2f;
  float log_scale_factor = 0.f;
  std::vector<float> scale, inv_scale, sigma2, inv_sigma2;
  bool rgbd = false;
  double close_depth = 0.0;  // metres; see SystemOptions::close_depth_factor

  bool in_image(double u, double v) const {
    return u >= bounds_min.x() && u < bounds_max.x() && v >= bounds_min.y() && v < bounds_max.y();
  }
  // Pyramid level at which a point at `distance` would be detected, given the largest distance
  // at which it stays visible (ORB-SLAM MapPoint::PredictScale).
  int predict_level(double distance, double max_distance) const;
};

Calibration make_calibration(const sdk::Camera& camera, const OrbExtractor& extractor, bool rgbd,
                             const SystemOptions& options);

}  // namespace orbeez::orb
