// Running a config: the host's pipeline (DESIGN.md "Threads") and the run's outputs.
//
// realtime:   a loader thread reads frames (paced at the dataset's rate unless pace: max), the
//             tracking thread calls Frontend::track, the front end's mapping thread calls
//             background_step, and each map has a worker that takes keyframes from a bounded
//             queue (full -> drop or block) and trains between them.
// sequential: the same components on one thread in a fixed order - track, deliver, background
//             steps until idle, map steps - so a run is deterministic for a seed.
// Afterwards: optional further training, evaluation (ATE/RPE, renders along the ground truth:
// PSNR, SSIM, Depth L1), and the output folder:
//   config.resolved.yaml, trajectory.txt (each frame through its keyframe's final pose),
//   trajectory_online.txt (as tracked), keyframes.txt (TUM), metrics.json, trajectory.png,
//   sparse.ply, maps/<name>/ (map snapshot + dense.ply), renders/ (render vs real PNGs).
#pragma once

#include <atomic>
#include <functional>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "orbeez/framework/config.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/trajectory.h"

namespace orbeez {

// A user-facing failure of a run (bad plugin, plugin Status error, unwritable output...): one
// line naming the problem and the fix. The CLI prints it and exits with code 2.
struct RunError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct RunProgress {
  std::size_t frames_done = 0;
  std::size_t frames_total = 0;
  std::size_t keyframes = 0;
  double tracking_fps = 0.0;
  std::string stage;  // "tracking", "training", "evaluating", "saving"
};

struct RunCallbacks {
  std::function<void(const RunProgress&)> progress;  // called from the tracking/main thread
  // When set and it becomes true (Ctrl-C), tracking stops after the current frame; the run then
  // evaluates and writes what it has, and metrics.json says `interrupted: true`.
  const std::atomic<bool>* interrupt = nullptr;
  // When set and it becomes true, the evaluation stops at its next frame: the metrics then cover
  // what was evaluated, with evaluation_interrupted (and interrupted) true. `interrupt` rising
  // during the evaluation does the same (a run interrupted while tracking has used it already).
  const std::atomic<bool>* cancel_evaluation = nullptr;
};

struct RunSummary {
  std::string output_dir;
  nlohmann::json metrics;  // what metrics.json holds
};

// Runs the whole job for `config` and writes its output folder. Throws RunError (user-facing),
// ConfigError (bad plugin parameters) or DatasetError.
RunSummary run_pipeline(const RunConfig& config, const Registry& registry, const RunCallbacks& callbacks = {});

// Checks, without creating anything, that every plugin `config` names (front end, maps, their
// compute backends) is available with the right kind and that its parameters validate; throws
// RegistryError or ConfigError as a run's set-up would. `orbeez compare` checks every row first.
void check_run_plugins(const RunConfig& config, const Registry& registry);

// `config` with every plugin's parameters complete: the ones it leaves out follow at the
// plugin's declared default (with_declared_defaults). What config.resolved.yaml records, so
// rerunning it reproduces the run even after a plugin changes a default; plugins the registry
// does not know keep their parameters as given.
RunConfig with_plugin_defaults(const RunConfig& config, const Registry& registry);

// Recomputes metrics.json for an existing run folder: trajectory metrics from trajectory.txt and
// the dataset named in config.resolved.yaml, render metrics by loading each map's snapshot
// (Map::load) when the plugin supports it.
RunSummary evaluate_run_dir(const std::string& run_dir, const Registry& registry);

// `orbeez render RUN_DIR`: renders the run's maps (loaded from their snapshots) along a
// trajectory and writes one PNG per pose and map - colour beside false-colour depth - into
// out_dir, plus an MP4 per map when ffmpeg is on the PATH.
struct RenderRunOptions {
  // TUM trajectory (timestamp tx ty tz qx qy qz qw) of T_world_cam in the map's frame, e.g. the
  // run's own trajectory.txt. Empty: the dataset's ground truth, brought into the map's frame by
  // the run's trajectory alignment (as the evaluation renders are).
  std::string poses;
  std::string out_dir;       // default RUN_DIR/render
  double scale = 1.0;        // of the dataset camera
  std::size_t stride = 1;    // every stride-th pose
  std::string map;           // only this map ("" = all that load)
  bool video = true;         // MP4 via ffmpeg when available
  // Also write each map's renders as a TUM RGB-D sequence in OUT/<map>_sequence (tum_writer.h:
  // colour, metric 16-bit depth, the poses as groundtruth.txt, camera.yaml), so the renders can be
  // run again as a dataset, e.g. fused by tsdf_map into a mesh. Needs strictly increasing stamps.
  // Depth and pose translations are in metres: the map frame scaled by the run's trajectory
  // alignment (a monocular map's Sim3 scale; 1 with depth); without a ground truth to align to, a
  // monocular map's sequence stays in map units (with a warning).
  bool sequence = false;
  std::function<void(std::size_t done, std::size_t total)> progress;
};
struct RenderRunResult {
  std::string out_dir;
  std::size_t frames = 0;            // PNGs written per map
  std::vector<std::string> videos;   // MP4 files written
  std::vector<std::string> sequences;  // TUM sequence folders written (options.sequence)
};
RenderRunResult render_run_dir(const std::string& run_dir, const Registry& registry, const RenderRunOptions& options);

// `orbeez export RUN_DIR`: the run's geometry in files other tools open: per map the dense
// cloud (Map::export_points of the loaded snapshot) and its mesh when the map saved one
// (mesh.ply), and the front end's sparse cloud. Returns the files written.
std::vector<std::string> export_run_dir(const std::string& run_dir, const Registry& registry,
                                        const std::string& out_dir);

}  // namespace orbeez
