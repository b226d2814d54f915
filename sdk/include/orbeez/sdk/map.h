// Maps: dense scene representations fed by a front end (NeRF, TSDF, point clouds).
//
// Threads: the host serialises every call to one Map instance - never two at the same time; work
// calls come from the map's worker thread, render requests from other maps are queued onto it,
// configure/save/evaluation may come from the host's main thread while the worker is idle or
// gone - so a map needs no locking for its own state. Keyframes arrive in id order. All poses are
// T_world_cam in metres (geometry.h); images follow image.h.
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "orbeez/sdk/data.h"
#include "orbeez/sdk/plugin.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

class ComputeBackend;

// How much work one step() may do. `seconds` bounds wall time in realtime mode; `iterations`
// bounds work units (training steps, integrated keyframes) so sequential runs are
// deterministic. A value of 0 means "no bound of that kind"; at least one bound is set.
struct StepBudget {
  double seconds = 0.0;
  std::uint64_t iterations = 0;
};

struct StepResult {
  std::uint64_t iterations = 0;  // work units done in this call
  double loss = 0.0;             // the map's training loss after the step (NaN if none)
  bool idle = false;             // nothing left to do until new input arrives
};

struct MapStats {
  std::uint64_t keyframes = 0;       // keyframes held
  std::uint64_t iterations = 0;      // total work units so far
  std::uint64_t memory_bytes = 0;    // host + device memory held
  double loss = 0.0;                 // latest loss (NaN if the map does not train)
  // Map-specific numbers for metrics.json, flat keys with SI units in the name
  // (e.g. {"occupied_voxels", 1234}, {"integration_ms", 3.1}).
  std::vector<std::pair<std::string, double>> extra;
};

class Map : public Plugin {
 public:
  // Takes shared, read-only ownership of the keyframe (kept as long as the map needs it).
  virtual Status add_keyframe(const KeyframePtr& keyframe) = 0;
  // Moves published keyframes to the absolute poses given (ids unknown to the map are ignored).
  virtual Status apply_corrections(const std::vector<PoseCorrection>& corrections) = 0;
  // New or updated landmarks (same landmark_id replaces).
  virtual Status add_sparse_points(const std::vector<SparsePoint>& points) { return Status::ok(); }
  // Train / integrate within the budget, then return: the host calls it again (the map keeps its
  // own progress). With nothing to do, return promptly with result.idle = true. The host may
  // give no step after the last input: in a realtime run without train_after_s the front end's
  // last keyframes and corrections can arrive after the last step. So render, export_points and
  // save must show every keyframe, correction and sparse point received so far, stepped or not
  // (a map that integrates in step() catches up first; a map that trains shows what it has
  // learned), and MapStats::keyframes counts every keyframe held, integrated or waiting.
  virtual Status step(const StepBudget& budget, StepResult& result) = 0;
  // Renders colour, depth and opacity from any camera and pose (request.camera gives the size).
  virtual Status render(const RenderRequest& request, RenderResult& result) = 0;
  // The map's dense point cloud (NeRF: ray-casting triangulation; TSDF: surface voxels), world
  // frame. Return unimplemented when the map has none; the host then writes no dense.ply.
  virtual Status export_points(PointCloud& cloud) = 0;
  // Writes the map's state into `dir` (exists; the map's own subfolder) / reads it back. Called
  // after the last step, with no worker running.
  virtual Status save(const std::string& dir) = 0;
  virtual Status load(const std::string& dir) { return Status::unimplemented("load"); }
  virtual Status stats(MapStats& stats) const = 0;
  // SDK 1.4. Renders as render() does, with the appearance the scene had at `timestamp` (seconds,
  // the dataset's clock, as Keyframe::timestamp): a map that learns a per-keyframe appearance
  // (exposure, white balance) shows that of its keyframes nearest in time, so a render at a
  // tracked frame's pose and time can be compared with that frame's image. Geometry (depth,
  // opacity) never depends on the time. The host calls it only on maps whose descriptor says
  // sdk_minor >= 4 and only with a finite timestamp; otherwise, and by this default, render().
  virtual Status render_at_time(const RenderRequest& request, double timestamp, RenderResult& result) {
    (void)timestamp;
    return render(request, result);
  }
};

ORBEEZ_SDK_NAMESPACE_END
