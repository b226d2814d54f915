// Tracking (paper Sec. IV-A, ORB-SLAM2 Tracking without its god-class wiring): initialization
// (RGB-D from the first frame's depth, monocular from two views), frame-to-frame tracking with a
// constant-velocity motion model (fallback: the reference keyframe), local-map tracking, the
// keyframe decision and relocalization. Runs on the tracking thread; every call here expects the
// caller (OrbSystem) to hold the map mutex.
#pragma once

#include <cstdint>
#include <deque>
#include <functional>
#include <string>
#include <vector>

#include "matching.h"
#include "orb_geometry.h"
#include "orbeez/sdk/frontend.h"
#include "sparse_map.h"
#include "system_options.h"
#include "track_frame.h"

namespace orbeez::orb {

struct TrackerOutput {
  sdk::TrackingState state = sdk::TrackingState::not_initialized;
  bool has_pose = false;
  sdk::SE3 T_world_cam;
  int tracked_points = 0;
  bool keyframe_dropped = false;
  std::vector<int> new_keyframes;  // created by this frame, in id order (monocular init: two)
  std::vector<int> new_points;     // created by this frame (RGB-D keyframe points, init map)
};

// Pose-only optimization (Eq. 6) of a frame against its matched map points; sets the frame's
// outlier flags and returns the inliers.
int optimize_frame_pose(const SparseMap& map, const Calibration& calibration, const SystemOptions& options,
                        TrackFrame& frame);

class Tracker {
 public:
  Tracker(const SystemOptions& options, const Calibration& calibration, SparseMap& map);

  // Tracks one frame. `mapping_queue` is the number of keyframes waiting for local mapping.
  void track(TrackFrame& frame, const sdk::Frame& images, bool maps_busy, std::size_t mapping_queue,
             TrackerOutput& out);

  // Relocalization against the whole map: candidate keyframes by descriptor agreement, PnP in
  // RANSAC, pose optimization and a projection search. On success sets frame.T_cam_world and its
  // matches and returns true.
  bool relocalize(TrackFrame& frame);

  // Diagnostics (initialization attempts, losses, relocalizations) go here when set.
  void set_log(std::function<void(const std::string&)> log) { log_ = std::move(log); }
  // Relocalization candidates from a place index (descriptors, at most n, best first); without
  // one relocalize() scores every keyframe by brute force.
  using CandidateSource = std::function<std::vector<int>(const std::vector<Descriptor>&, int)>;
  void set_relocalization_candidates(CandidateSource source) { relocalization_candidates_ = std::move(source); }

  // Frames per second the keyframe interval is based on (from the timestamps when not set).
  int keyframe_max_frames() const { return max_frames_; }

  // Monocular maps abandoned so far: tracking lost while the map had at most
  // SystemOptions::reset_max_keyframes keyframes (ORB-SLAM2 Tracking::Track: "Track lost soon
  // after initialisation, reseting..."). The frame that lost tracking starts a new initialization.
  int resets() const { return resets_; }

  // Frames the keyframe rule chose but the redundancy test (SystemOptions::keyframe_redundancy_rgbd)
  // turned down: the scene they see is already covered by the map's keyframes.
  int redundant_candidates() const { return redundant_candidates_; }

  // RGB-D keyframe points from depth (ORB-SLAM2 CreateNewKeyFrame), and how many of their
  // candidates an existing live point already stood for: one that projects within 2 px (x the level's scale)
  // of the feature in the new keyframe, at a depth within 1 cm + 2 % of the measured one. Split by
  // why tracking missed it: it was not among the local map's points, or it was but its
  // descriptor was further than ORB-SLAM2's TH_HIGH (100) from the feature, or it was close.
  struct FreshPointStats {
    long long candidates = 0;  // features without a point that the keyframe's depth could give one
    long long created = 0;     // points made (all candidates unless keyframe_point_dedup_rgbd)
    long long duplicating = 0;
    long long duplicating_not_local = 0;
    long long duplicating_far_descriptor = 0;
    long long duplicating_close_descriptor = 0;
  };
  const FreshPointStats& fresh_point_stats() const { return fresh_points_; }

 private:
  bool initialize_rgbd(TrackFrame& frame, const sdk::Frame& images, TrackerOutput& out);
  bool initialize_monocular(TrackFrame& frame, const sdk::Frame& images, TrackerOutput& out);
  void update_last_frame();
  bool track_reference_keyframe(TrackFrame& frame);
  bool track_motion_model(TrackFrame& frame);
  bool track_local_map(TrackFrame& frame);
  void update_local_map(const TrackFrame& frame);
  bool need_new_keyframe(const TrackFrame& frame, std::size_t mapping_queue);
  // ORB-SLAM2 KeyFrameCulling's redundancy measure, applied to a keyframe candidate: the fraction
  // of the frame's inlier points (RGB-D: those with a close depth, as ORB-SLAM2 counts for
  // stereo; the decision uses it for RGB-D only) that at least three keyframes already observe at the same or a finer scale (octave
  // <= the frame's + 1). 0 when no point qualifies.
  double redundant_fraction(const TrackFrame& frame) const;
  // The keyframe ratio rule's two sides. Frame: its inliers on points of observation weight
  // >= min_weight (SparseMap::observation_weight). Reference keyframe: the same count for the
  // first frame tracked after it was made (remember_reference_inliers).
  int established_inliers(const TrackFrame& frame, int min_weight) const;
  int reference_inliers(int min_weight) const;
  void remember_reference_inliers(int keyframe_id, int inliers);
  int ratio_min_weight() const { return map_.live_keyframes() <= 2 ? 2 : 3; }
  int create_keyframe(TrackFrame& frame, const sdk::Frame& images, TrackerOutput& out);
  // For RGB-D keyframe creation: the live points not observed by `kf`, projected into it and
  // bucketed by 8 px cells, and the lookup of one that duplicates feature `i` at `depth`
  // (FreshPointStats' rule); kNoPoint if none.
  struct ProjectedIndex {
    static constexpr float kCell = 8.f;  // px
    int cols = 0, rows = 0;
    std::vector<std::vector<std::pair<int, Eigen::Vector3f>>> cells;  // (point, (u, v, z))
  };
  ProjectedIndex project_live_points(const KeyframeData& kf) const;
  int find_duplicate(const ProjectedIndex& index, const KeyframeData& kf, std::size_t feature, float depth) const;
  // Copies of the SDK keyframe (images, observations) for a map keyframe. Features flagged in
  // `withheld` (the frame's pose-optimization outliers, which the map keyframe keeps for the BA
  // to judge) are not published as observations: SDK keyframes are immutable.
  void publish_keyframe(KeyframeData& kf, const sdk::ColorView& color, const sdk::DepthView& depth,
                        const sdk::Camera& camera, const std::vector<bool>* withheld = nullptr);
  void discard_outliers(TrackFrame& frame) const;
  // RGB-D hand-over test: the match of `feature` to `point_id`, a pose-optimization outlier, has
  // an image reprojection chi2 (2 DOF, without the depth term) <= keyframe_outlier_chi2.
  bool image_consistent(const TrackFrame& frame, std::size_t feature, int point_id) const;
  // Retires the current map (points bad, keyframes retired, origin moved past them) and makes
  // `frame` the new monocular initialization reference.
  void reset_map(const TrackFrame& frame, const sdk::Frame& images);
  // Remembers a tracked monocular pose and its median scene depth while a reset is possible.
  void remember_anchor(const TrackFrame& frame);

  void log(const std::string& message) const {
    if (log_) log_(message);
  }

  const SystemOptions& options_;
  const Calibration& calibration_;
  SparseMap& map_;
  std::function<void(const std::string&)> log_;
  CandidateSource relocalization_candidates_;

  bool initialized_ = false;
  bool lost_ = false;
  TrackFrame last_frame_;
  bool have_last_frame_ = false;
  sdk::SE3 T_last_reference_;  // last frame relative to its reference keyframe (follows BA)
  bool have_velocity_ = false;
  sdk::SE3 velocity_;          // T_cur_last of the last two frames
  int reference_keyframe_ = -1;
  std::uint64_t last_keyframe_frame_ = 0;
  std::uint64_t last_relocalization_frame_ = 0;
  bool relocalized_ = false;
  int max_frames_ = 30;
  bool have_first_timestamp_ = false;
  double first_timestamp_ = 0;
  std::uint64_t first_index_ = 0;
  bool frame_rate_known_ = false;
  int last_inliers_ = 0;
  std::vector<int> reference_inliers_;      // by keyframe id; -1: none recorded
  int keyframe_awaiting_first_frame_ = -1;  // made by the last frame: its count is the next frame's
  int redundant_candidates_ = 0;
  FreshPointStats fresh_points_;
  std::vector<int> local_keyframes_;
  std::vector<int> local_points_;

  // Monocular reset: the map after a reset starts at the last pose tracked before it, scaled so
  // its median scene depth matches the one seen there (the trajectory continues in one frame, up
  // to the motion while lost; ORB-SLAM2 instead starts a new world at identity).
  int resets_ = 0;
  bool have_last_ok_ = false;
  sdk::SE3 T_world_last_ok_;
  double last_ok_median_depth_ = 0;
  bool have_anchor_ = false;
  sdk::SE3 T_world_anchor_;
  double anchor_median_depth_ = 0;

  // Monocular initialization reference.
  bool have_init_frame_ = false;
  TrackFrame init_frame_;
  sdk::ColorImage init_color_;
  double init_timestamp_ = 0;
};

}  // namespace orbeez::orb
