// Front ends: visual odometry / SLAM that turns frames into poses, keyframes and a sparse map.
//
// Threads (DESIGN.md "Threads"): the host calls track() from its tracking thread and
// background_step() from the front end's own mapping thread, possibly at the same time; the
// front end guards its sparse map between those two. Everything else (configure, start, stop,
// sparse_points, finish) is called while neither of them runs. In `mode: sequential` all calls
// come from one thread in a fixed order, so the run is deterministic.
//
// Out-parameters (TrackingResult, FrontendOutput) arrive default-constructed on every call; the
// host takes what they hold after an ok return (a failed track stops the run).
//
// A front end never touches a map. What maps need it puts into FrontendOutput, which the host
// delivers to every map in order: keyframes first, then corrections, then sparse points.
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "orbeez/sdk/data.h"
#include "orbeez/sdk/plugin.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

enum class TrackingState : int {
  not_initialized = 0,  // no frame processed yet
  initializing = 1,     // collecting parallax / first frame (monocular) - no pose yet
  ok = 2,               // pose estimated
  lost = 3,             // tracking failed for this frame (relocalisation pending)
};

inline const char* to_string(TrackingState state) noexcept {
  switch (state) {
    case TrackingState::not_initialized: return "not_initialized";
    case TrackingState::initializing: return "initializing";
    case TrackingState::ok: return "ok";
    case TrackingState::lost: return "lost";
  }
  return "unknown";
}

// What a front end hands to the maps. Keyframes are immutable once here; sparse points are new
// or updated landmarks (same landmark_id = update). Corrections move published keyframes.
struct FrontendOutput {
  std::vector<KeyframePtr> keyframes;
  std::vector<PoseCorrection> corrections;
  std::vector<SparsePoint> sparse_points;
  bool empty() const { return keyframes.empty() && corrections.empty() && sparse_points.empty(); }
};

// Host-side facts the front end may use to decide about keyframes.
struct TrackContext {
  // The paper's second keyframe condition (Sec. IV, Fig. 3): when the mapping side (the
  // keyframe queue of any map) is full, a frame that would become a keyframe is not made one.
  // The host sets this in realtime mode with pipeline.on_full: drop; in sequential mode, and with
  // on_full: block (the host then waits for room instead), it is always false.
  bool maps_busy = false;
};

struct TrackingResult {
  TrackingState state = TrackingState::not_initialized;
  bool has_pose = false;
  SE3 T_world_cam;                // valid when has_pose
  std::uint32_t tracked_points = 0;  // landmarks matched in this frame
  bool keyframe_dropped = false;  // a keyframe was due but withheld because maps_busy
  FrontendOutput output;          // usually empty; a keyframe when one was made
};

// What a front end holds after a run (SDK 1.3; Frontend::stats). The host writes it to
// metrics.json as frontend_keyframes / frontend_points / frontend_memory_bytes (+ extra), so a
// run's memory can be attributed: maps report theirs in MapStats, the front end here.
struct FrontendStats {
  std::uint64_t keyframes = 0;     // keyframes in the front end's own map
  std::uint64_t points = 0;        // live landmarks (not culled)
  // Host memory the front end holds, in bytes: its map's containers and the pixels of the
  // published keyframes it keeps references to (each image counted once, here and not by the
  // maps that share it). Payload sizes; allocator overhead is not included.
  std::uint64_t memory_bytes = 0;
  // Front-end-specific numbers, flat keys with units in the name (e.g. {"keyframes_skipped", 3}).
  std::vector<std::pair<std::string, double>> extra;
};

class Frontend : public Plugin {
 public:
  // Tracks one frame (tracking thread). `frame`'s pixels are valid only during this call. Frames
  // come in increasing Frame::index order, each at most once. A keyframe made here goes into
  // result.output.keyframes with the frame's pose; the host does not set keyframe ids.
  virtual Status track(const Frame& frame, const TrackContext& context, TrackingResult& result) = 0;

  // One unit of background work (local mapping, BA, loop closing) on the front end's mapping
  // thread. Returns quickly when there is nothing to do and sets `did_work` accordingly, so the
  // host can wait on new keyframes instead of spinning. Default: no background work.
  virtual Status background_step(FrontendOutput& output, bool& did_work) {
    did_work = false;
    return Status::ok();
  }

  // After the last frame: finish pending background work (e.g. a final BA) and emit its output.
  virtual Status finish(FrontendOutput& output) { return Status::ok(); }

  // Snapshot of the whole sparse map (for sparse.ply).
  virtual Status sparse_points(std::vector<SparsePoint>& points) const { return Status::ok(); }

  // SDK 1.3 (the host calls it only on plugins built for >= 1.3): what the front end holds, after
  // finish() and before stop(), while neither track() nor background_step() runs.
  virtual Status stats(FrontendStats& stats) const { return Status::ok(); }
};

ORBEEZ_SDK_NAMESPACE_END
