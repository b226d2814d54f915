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
//   config.resolved.yaml, trajectory.txt, keyframes.txt (TUM), metrics.json, trajectory.png,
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
};

struct RunSummary {
  std::string output_dir;
  nlohmann::json metrics;  // what metrics.json holds
};

// Runs the whole job for `config` and writes its output folder. Throws RunError (user-facing),
// ConfigError (bad plugin parameters) or DatasetError.
RunSummary run_pipeline(const RunConfig& config, const Registry& registry, const RunCallbacks& callbacks = {});

// Recomputes metrics.json for an existing run folder: trajectory metrics from trajectory.txt and
// the dataset named in config.resolved.yaml, render metrics by loading each map's snapshot
// (Map::load) when the plugin supports it.
RunSummary evaluate_run_dir(const std::string& run_dir, const Registry& registry);

}  // namespace orbeez
