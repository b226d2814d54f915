// Timestamped camera trajectories and their file formats.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "orbeez/sdk/geometry.h"

namespace orbeez {

struct StampedPose {
  double timestamp = 0.0;  // seconds
  sdk::SE3 T_world_cam;
};

using Trajectory = std::vector<StampedPose>;

enum class TrajectoryFormat { tum, euroc_csv, kitti };

// Writes "timestamp tx ty tz qx qy qz qw" lines (TUM RGB-D format), atomically.
// Throws std::runtime_error with a one-line message on failure.
void write_trajectory_tum(const std::string& path, const Trajectory& trajectory);

// Reads TUM ("#" comments allowed), EuRoC csv (timestamp in ns, position, quaternion w x y z)
// or KITTI (12 numbers per line, row-major 3x4 T_world_cam; timestamps = line index / rate,
// or taken from `kitti_times` when given). The format is detected from the content when
// `format` is empty. Throws std::runtime_error naming the file and line on malformed input.
Trajectory read_trajectory(const std::string& path, std::optional<TrajectoryFormat> format = std::nullopt,
                           const std::vector<double>* kitti_times = nullptr);

// The trajectory of a run whose keyframes move after their frames were tracked (local BA, loop
// closing, the final BA). Each frame keeps its pose relative to the keyframe it was tracked
// against - the newest keyframe made up to that frame, itself for a keyframe - and its final
// pose follows that keyframe's corrections: T_world_frame = T_world_kf(now) * T_kf_frame.
// ORB-SLAM2 writes its trajectory the same way (relative to each frame's reference keyframe), so
// ATE is comparable with its published numbers; the poses as tracked stay available (online()).
// Limits: a correction is rigid (SE3), so a frame's offset from its keyframe keeps its length
// when a monocular loop closure rescales the map around them. Not thread-safe (the host locks).
class AnchoredTrajectory {
 public:
  // A keyframe the front end made, at its pose then (before the frame anchored to it is added).
  void add_keyframe(std::uint64_t id, const sdk::SE3& T_world_kf);
  // A later pose of a known keyframe; returns false (nothing changes) for an unknown id.
  bool correct_keyframe(std::uint64_t id, const sdk::SE3& T_world_kf);
  // A tracked frame, anchored to the newest keyframe added so far (none yet: it stays as tracked).
  void add_frame(double timestamp, const sdk::SE3& T_world_cam);

  std::size_t size() const { return online_.size(); }
  const Trajectory& online() const { return online_; }  // poses as tracked
  // Every frame through its keyframe's current pose. A frame whose keyframe never moved keeps its
  // tracked pose bit for bit (a run without corrections writes what it tracked).
  Trajectory corrected() const;

 private:
  struct Anchor {
    std::int64_t keyframe = -1;  // index into keyframes_, -1 = none
    sdk::SE3 T_kf_frame;
    sdk::SE3 T_world_kf_then;    // the keyframe's pose when the frame was added
  };
  Trajectory online_;
  std::vector<Anchor> anchors_;         // one per frame
  std::vector<sdk::SE3> keyframes_;     // current poses
  std::unordered_map<std::uint64_t, std::size_t> index_of_;  // keyframe id -> keyframes_ index
};

}  // namespace orbeez
