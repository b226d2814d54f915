// Internal pieces of a run shared by run.cpp and evaluate_run.cpp.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "host_context_impl.h"
#include "orbeez/framework/config.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/evaluation.h"
#include "orbeez/framework/registry.h"

namespace orbeez {

// Throws RunError "<what>: <status>" when a plugin call failed.
void check_status(const sdk::Status& status, const std::string& what);

// A map plugin with its optional compute backend and their host contexts.
struct MapInstance {
  std::string name;
  std::string plugin;
  std::string compute_plugin;  // the backend actually used ("" = none)
  std::unique_ptr<HostContextImpl> compute_context;
  PluginPtr<sdk::ComputeBackend> compute;
  std::unique_ptr<HostContextImpl> context;
  PluginPtr<sdk::Map> map;
  std::string dir;  // maps/<name>
};

// Creates, configures and starts the maps of `config` (compute backends first, with fallback).
// Each instance is appended to `maps` before it is configured, so the caller's cleanup stops
// (plugin.h: stop() follows even a failed configure) and destroys whatever was created when a
// later step throws.
void create_maps(const RunConfig& config, const Registry& registry, const std::string& output_dir,
                 int threads_per_map, const std::atomic<bool>* stop_flag,
                 std::vector<std::unique_ptr<MapInstance>>& maps);

// Stops every map and its backend (errors ignored): cleanup on failure paths.
void stop_maps(std::vector<std::unique_ptr<MapInstance>>& maps) noexcept;

// A seed for one plugin, derived from the run's seed and the plugin's place in the config, so
// plugins do not share random streams.
std::uint64_t plugin_seed(std::uint64_t run_seed, const std::string& label);

// The trajectory part of metrics.json (ate_*, rpe_*, tracked_fraction is the caller's) and the
// alignment that maps the estimate into the ground-truth frame (identity when not computed).
// `aligned` tells whether the ATE (and so `alignment`) could be computed.
nlohmann::json evaluate_trajectory(const Trajectory& estimate, const Trajectory& groundtruth,
                                   const RunConfig& config, Sim3& alignment, bool& aligned);

// Renders each map along the ground-truth poses of the dataset (every render_stride-th frame),
// compares with the real images and returns per-map metrics (psnr_db, ssim, depth_l1_m - mean
// over frames of the per-frame mean over pixels valid in both -, depth_hit_fraction,
// rendered_frames, render_ms_mean). `alignment` maps the estimate (= map) frame into ground truth;
// ground-truth poses are mapped back through it so maps are rendered in their own frame.
using RenderFunction = std::function<sdk::Status(const sdk::RenderRequest&, sdk::RenderResult&)>;
nlohmann::json evaluate_renders(const Dataset& dataset, const RunConfig& config, const Sim3& alignment,
                                const std::string& map_name, const RenderFunction& render,
                                const std::string& renders_dir);

// Writes a coloured point cloud as binary little-endian PLY, atomically.
void write_ply(const std::string& path, const sdk::PointCloud& cloud);

}  // namespace orbeez
