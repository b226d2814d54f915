// Internal pieces of a run shared by run.cpp and evaluate_run.cpp.
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "host_context_impl.h"
#include "orbeez/framework/config.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/evaluation.h"
#include "orbeez/framework/map_worker.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/versioned_compute.h"

namespace orbeez {

// The paper's ablation (poses from L_rpj only vs L_rpj + L_pht): a map that refines the poses it
// trains on (nerf_map with pose_refinement) writes them to maps/<name>/refined_keyframes.txt
// (TUM) when saved. For each such map: "keyframe_ate_rmse_m" (the front end's keyframes) and
// "map_<name>_refined_keyframe_ate_rmse_m" (the same keyframes as the map refined them), both
// aligned as the run's trajectory is. Empty when no map wrote the file.
nlohmann::json evaluate_refined_keyframes(const Trajectory& keyframes, const Trajectory& groundtruth,
                                          const RunConfig& config,
                                          const std::vector<std::pair<std::string, std::string>>& map_dirs);

// Throws RunError "<what>: <status>" when a plugin call failed.
void check_status(const sdk::Status& status, const std::string& what);
// The typed parameters of plugin `plugin` (of `kind`) from `raw`: RegistryError when the registry
// has no such plugin, ConfigError (naming `where`) when a parameter does not validate.
sdk::ParamSet plugin_params(const Registry& registry, const std::string& plugin, sdk::PluginKind kind,
                            const RawParams& raw, const std::string& where);

// A map plugin with its optional compute backend and their host contexts.
struct MapInstance {
  std::string name;
  std::string plugin;
  std::string compute_plugin;  // the backend actually used ("" = none)
  std::unique_ptr<HostContextImpl> compute_context;
  PluginPtr<sdk::ComputeBackend> compute;
  // What the map is given: `compute` behind the SDK-minor gate (declared after it, before the
  // map, so it outlives the map and dies before the backend).
  std::unique_ptr<VersionedCompute> compute_view;
  std::unique_ptr<HostContextImpl> context;
  PluginPtr<sdk::Map> map;
  std::uint32_t sdk_minor = 0;  // the map plugin's descriptor (render_map_at_time)
  std::string dir;              // maps/<name>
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

// A map's name in outputs (maps/<name>/, metric keys): `name`, else the plugin's.
std::string map_name(const MapConfig& map);

// The trajectory alignment the run's config asks for (evaluation.align resolved by sensor).
Alignment run_alignment(const RunConfig& config);

// The trajectory part of metrics.json (ate_*, rpe_*, tracked_fraction is the caller's) and the
// alignment for rendering along the ground truth (pose_alignment: positions and orientations;
// identity when not computed).
// `aligned` tells whether the ATE (and so `alignment`) could be computed.
nlohmann::json evaluate_trajectory(const Trajectory& estimate, const Trajectory& groundtruth,
                                   const RunConfig& config, Sim3& alignment, bool& aligned);

// ATE of the poses as the front end tracked them (trajectory_online.txt, before later keyframe
// corrections reached them; AnchoredTrajectory): "ate_online_rmse_m", "_median_m", "_max_m",
// aligned as the run's trajectory is. Empty when it cannot be computed.
nlohmann::json evaluate_online_trajectory(const Trajectory& online, const Trajectory& groundtruth,
                                          const RunConfig& config);

// Renders each map along the ground-truth poses of the dataset (every render_stride-th frame),
// compares with the real images and returns per-map metrics (psnr_db, ssim, depth_l1_m - mean
// over frames of the per-frame mean over pixels valid in both -, depth_hit_fraction,
// rendered_frames, render_ms_mean) and, unless renders_dir is empty, writes the saved renders and
// renders_dir/<map>_frames.csv there. `alignment` maps the estimate (= map) frame into ground truth;
// ground-truth poses are mapped back through it so maps are rendered in their own frame. With
// `at_estimate`, the same frames are rendered at the estimate's pose nearest in time (within
// association_max_dt; frames without one are skipped) instead, used as given (map frame); depths
// are still scaled into metres by alignment.scale.
// Every render gets the frame's timestamp (dataset.timestamp), for maps with per-frame appearance.
using RenderFunction = TimedRenderFunction;
// `cancelled` (optional, polled per frame: a signal during the evaluation) ends it early: the
// metrics then cover the frames rendered so far and say evaluation_interrupted: true.
using CancelFunction = std::function<bool()>;
nlohmann::json evaluate_renders(const Dataset& dataset, const RunConfig& config, const Sim3& alignment,
                                const std::string& map_name, const RenderFunction& render,
                                const std::string& renders_dir, const Trajectory* at_estimate = nullptr,
                                const CancelFunction& cancelled = {});

// Every map's render metrics into `metrics` (map_<name>_<key>; the first map's also as the run's
// headline <key>), along the ground truth into renders_dir; with evaluation.render_at_estimate
// also at the poses of `estimate` (map frame), as est_<key>, nothing saved. Used by `orbeez run`
// and `orbeez eval`.
void merge_map_render_metrics(nlohmann::json& metrics, const Dataset& dataset, const RunConfig& config,
                              const Sim3& alignment, const Trajectory& estimate,
                              std::vector<std::unique_ptr<MapInstance>>& maps, const std::string& renders_dir,
                              const CancelFunction& cancelled = {});

// Reconstruction metrics of every map's saved geometry (evaluation.geometry in config.h): the
// dense cloud (<dir>/dense.ply) and the mesh (<dir>/mesh.ply) of each (name, dir) in `map_dirs`
// that has them, brought into the ground-truth frame by `alignment`, against the ground-truth
// depth of `dataset` (reopened with depth when the run was monocular; skipped with a log line
// where the dataset has none). Keys map_<name>_cloud_* / map_<name>_mesh_* and, for the first map
// with each, the same without the map prefix; geometry_reference_points. A file that does not
// read is a warning and no metric, not a failed evaluation. With `plot_dir`, each scored set is
// also drawn there as <name>_cloud.png / <name>_mesh.png (plot_geometry; a plot that cannot be
// written is a warning). With `sparse_ply` (the run's sparse.ply, the front end's landmarks) and
// points in it, that cloud is scored too, also for a run without maps: keys sparse_cloud_*, plot
// sparse_cloud.png (its recall is low by nature; its precision and accuracy say how good the front
// end's points are). (sparse_points is another metric: the run's count of points handed to maps.)
// Removes every key evaluate_map_geometry writes from `metrics` (an earlier evaluation's, which
// `orbeez eval` must not keep where it computes nothing this time).
void drop_geometry_metrics(nlohmann::json& metrics);
nlohmann::json evaluate_map_geometry(const Dataset& dataset, const RunConfig& config, const Sim3& alignment,
                                     const std::vector<std::pair<std::string, std::string>>& map_dirs,
                                     const std::string& plot_dir = "", const std::string& sparse_ply = "",
                                     const CancelFunction& cancelled = {});

// The ground-truth pose T_world_cam_gt in the map's (= estimate's) frame, through the alignment
// that maps the estimate into the ground truth (p_gt = s R p_est + t).
sdk::SE3 to_map_frame(const sdk::SE3& T_world_cam_gt, const Sim3& alignment);
// An image as BGR CV_32FC3 in [0,1], resized (INTER_AREA) to `size`.
cv::Mat to_rgb_float(const sdk::ColorImage& image, cv::Size size);
// Depth (metres) as a TURBO false-colour BGR image over [0, max_depth]; no depth is black.
cv::Mat colorize_depth(const cv::Mat& depth, double max_depth);

// Loads the config of a finished run folder (config.resolved.yaml) with a clear error when the
// folder is not one.
RunConfig load_run_config(const std::string& run_dir);
// Creates the run's maps (create_maps into `scratch_dir`) and loads each one's snapshot from
// run_dir/maps/<name>. Maps whose plugin cannot load snapshots are dropped with a warning, so
// `maps` holds only maps that show the run's state.
void load_run_maps(const RunConfig& config, const Registry& registry, const std::string& run_dir,
                   const std::string& scratch_dir, const std::atomic<bool>* stop_flag,
                   std::vector<std::unique_ptr<MapInstance>>& maps);

// Writes a coloured point cloud as binary little-endian PLY, atomically.
void write_ply(const std::string& path, const sdk::PointCloud& cloud);

}  // namespace orbeez
