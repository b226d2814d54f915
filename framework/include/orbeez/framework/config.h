// The run configuration: one YAML file per run, parsed strictly in one place.
//
// Everything the host needs is read here into typed structs whose in-class initialisers are the
// documented defaults, so the rest of the host never touches YAML. The parser rejects what it
// does not understand instead of guessing: unknown keys (with the nearest valid key), duplicate
// keys, wrong types, out-of-range numbers and unknown enum values all throw ConfigError with one
// line naming the file, the line (or the --set that caused it), the key path, the problem and
// the fix.
//
// Plugin parameters are the exception: their meaning depends on the plugin, so they are kept as
// raw text (RawParam) here and checked later with validate_params() against the ParamSpecs the
// plugin declares, once the plugin is known.
//
// Schema (defaults shown; see examples/configs/ for complete files):
//   dataset:     format (required), path (required unless synthetic), sensor, start, stride,
//                max_frames, depth_scale, max_depth, association_max_dt, camera {...},
//                synthetic {...}                                       -> DatasetOptions
//   frontend:    plugin (required), params {...}                       -> PluginConfig
//   maps:        list of {plugin (required), name, compute, params}   -> MapConfig
//   pipeline:    mode, pace, keyframe_queue, on_full, map_step_ms, map_steps_per_keyframe, map_nice,
//                train_after_s, train_after_steps, threads, seed       -> PipelineConfig
//   evaluation:  enabled, render_stride, max_render_frames, render_scale, align, rpe_delta_s,
//                association_max_dt, save_renders, render_at_estimate  -> EvaluationConfig
//   output:      dir (required), overwrite                             -> OutputConfig
//   log:         level                                                 -> LogConfig
#pragma once

#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "orbeez/framework/dataset.h"
#include "orbeez/sdk/params.h"

namespace orbeez {

// Any problem with a run config or a plugin's parameters. what() is one line meant for the user.
struct ConfigError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// One plugin parameter as written in the config, before its type is known: a scalar's text or
// the texts of a list of scalars (nested maps and lists are rejected when the config is parsed).
struct RawParam {
  bool is_list = false;
  std::string text;                // the scalar's text when !is_list
  std::vector<std::string> items;  // the items' texts when is_list
  // Where it came from, for error messages: the 1-based line in the config file (0 when not
  // from the file), or the --set string that set it (empty when from the file).
  int line = 0;
  std::string override_text;

  static RawParam scalar(std::string text, int line = 0);
  static RawParam list(std::vector<std::string> items, int line = 0);
};
// Compares the value only (not where it came from), so a config equals its to_yaml round trip.
bool operator==(const RawParam& a, const RawParam& b);
inline bool operator!=(const RawParam& a, const RawParam& b) { return !(a == b); }

// Parameters in the order they were written (the order is kept for printing and round trips).
using RawParams = std::vector<std::pair<std::string, RawParam>>;

// A plugin choice with its untyped parameters (frontend:, maps[i].compute.params).
struct PluginConfig {
  std::string plugin;
  RawParams params;
};
bool operator==(const PluginConfig& a, const PluginConfig& b);

// maps[i].compute: `compute: NAME` or `compute: {plugin: NAME, fallback: OTHER, params: {...}}`.
// An empty `plugin` means the map did not ask for a compute backend.
struct ComputeConfig {
  std::string plugin;
  std::string fallback;  // used when `plugin` cannot be created (e.g. no GPU); empty = none
  RawParams params;

  bool requested() const { return !plugin.empty(); }
};
bool operator==(const ComputeConfig& a, const ComputeConfig& b);

struct MapConfig {
  std::string plugin;
  std::string name;  // unique among maps; defaults to the plugin name; [A-Za-z0-9_.-]+
  ComputeConfig compute;
  RawParams params;
};
bool operator==(const MapConfig& a, const MapConfig& b);

enum class PipelineMode { sequential, realtime };
enum class Pace { dataset, max };            // realtime: feed at the dataset's frame rate or flat out
enum class QueueFullPolicy { drop, block };  // realtime: what a full keyframe queue does

struct PipelineConfig {
  PipelineMode mode = PipelineMode::sequential;
  Pace pace = Pace::dataset;
  std::size_t keyframe_queue = 8;                   // >= 1
  QueueFullPolicy on_full = QueueFullPolicy::drop;  // sequential mode always blocks
  double map_step_ms = 20.0;                        // > 0; budget of one Map::step (realtime)
  std::size_t map_steps_per_keyframe = 10;          // sequential: Map::step calls per keyframe
  double train_after_s = 0.0;                       // realtime: extra training after tracking
  std::size_t train_after_steps = 0;                // sequential: extra Map::step calls
  std::size_t threads = 0;                          // thread budget; 0 = hardware (thread_budget)
  std::uint64_t seed = 0;
  // Realtime: nice value (0..19) of every map thread (workers, and the threads maps and their
  // compute backends start while configuring): tracking is latency-bound, training best-effort,
  // so on a machine with few cores the scheduler lets tracking run first. 0 keeps one priority.
  int map_nice = 10;
};
bool operator==(const PipelineConfig& a, const PipelineConfig& b);
// How many threads a run may use: `threads`, or the hardware's count where it is 0 (at least 1).
// The plugins' budget (HostContext::thread_budget, split between tracking and maps in realtime) and
// the bound on the host's own loops (the geometry metrics), so `threads: 1` keeps a run on one core.
int thread_budget(const PipelineConfig& pipeline);

// `auto` is a keyword, hence `automatic` (written `auto` in YAML).
enum class AlignMode { automatic, se3, sim3, none };

struct EvaluationConfig {
  bool enabled = true;
  std::size_t render_stride = 1;      // >= 1; evaluate renders on every n-th ground-truth frame
  std::size_t max_render_frames = 0;  // 0 = no limit
  double render_scale = 1.0;          // in (0, 1]; fraction of the camera resolution
  AlignMode align = AlignMode::automatic;
  double rpe_delta_s = 1.0;          // > 0
  double association_max_dt = 0.02;  // > 0; seconds, estimate <-> ground truth
  std::size_t save_renders = 4;      // render/real PNG pairs to save
  // Also render each map at the front end's own (corrected) pose of the same frames and score
  // those renders (metrics est_psnr_db, est_ssim, est_depth_l1_m; map_<name>_est_*): what the
  // map learnt, apart from how well the trajectory agrees with the ground truth. The headline
  // metrics stay along the ground truth, as the paper's. Doubles the render time.
  bool render_at_estimate = false;
  // Novel-view evaluation (NeRF practice, e.g. 70 of lego's 80 views for training): with N > 1,
  // every N-th frame (the last of each group of N: index % N == N - 1, counted after
  // dataset.start/stride) is held out - never shown to the front end - and the render metrics
  // are computed on the held-out frames only. 0 = off (renders along every frame).
  std::size_t holdout_every = 0;
  // PSNR over training time (the paper's Fig. 6): when a map's accumulated training time
  // (seconds inside Map::step) reaches each of these, its worker renders `progress_frames`
  // evaluation views (the same selection rules: ground truth, hold-out, render_scale) and
  // records PSNR / SSIM / Depth L1 in maps/<name>/progress.csv. Increasing, > 0; empty = off.
  std::vector<double> progress_at_s;
  std::size_t progress_frames = 5;  // >= 1
  // Reconstruction metrics (evaluation.h: compare_point_sets) of each map's saved dense cloud
  // (dense.ply) and mesh (mesh.ply, sampled at one point per geometry_voxel^2 of surface) against
  // the dataset's ground-truth depth of every geometry_stride-th frame, back-projected at its
  // ground-truth pose (every 2nd pixel, then one point per geometry_voxel); the maps' points are
  // brought into the ground-truth frame by the trajectory alignment. Skipped (with a line in the
  // log) where the dataset has no depth images. metrics: map_<name>_{cloud,mesh}_{accuracy_m,
  // completion_m,precision,recall,fscore,points}, the first map's also without the prefix.
  bool geometry = true;
  double geometry_radius = 0.05;     // > 0, metres: the precision / recall radius
  std::size_t geometry_stride = 1;   // >= 1; 1: all the depth the sensor saw, as the maps could
  // At most this many frames make the reference (the stride grows to ceil(frames / this) where
  // geometry_stride alone would take more): a long sequence's reference would otherwise cost a
  // load per frame (a 20-minute synthetic run: 36 000 renders). 0 = no cap.
  std::size_t geometry_max_frames = 1000;
  double geometry_voxel = 0.01;      // >= 0.0001, metres
};
// Whether sequence frame `index` is held out for evaluation.
inline bool is_held_out(const EvaluationConfig& e, std::size_t index) {
  return e.holdout_every > 1 && index % e.holdout_every == e.holdout_every - 1;
}
bool operator==(const EvaluationConfig& a, const EvaluationConfig& b);

// The alignment `auto` stands for: SE(3) when depth fixes the scale, Sim(3) for monocular.
AlignMode effective_align(AlignMode align, sdk::SensorType sensor);

struct OutputConfig {
  std::string dir;        // required; kept as written (relative to the working directory)
  bool overwrite = true;  // false: refuse an existing non-empty folder
};
bool operator==(const OutputConfig& a, const OutputConfig& b);

enum class LogLevel { trace, debug, info, warn, error };

struct LogConfig {
  LogLevel level = LogLevel::info;
};
bool operator==(const LogConfig& a, const LogConfig& b);

struct RunConfig {
  // Name of the config file as the user gave it (or parse_config's source_name), for messages.
  // Not part of operator==.
  std::string source;
  DatasetOptions dataset;  // `path` is absolute (resolved against the config file's folder)
  PluginConfig frontend;
  std::vector<MapConfig> maps;
  PipelineConfig pipeline;
  EvaluationConfig evaluation;
  OutputConfig output;
  LogConfig log;
};
// Field-by-field equality of everything parsed (ignores `source` and where params came from).
bool operator==(const RunConfig& a, const RunConfig& b);
inline bool operator!=(const RunConfig& a, const RunConfig& b) { return !(a == b); }

bool operator==(const SyntheticOptions& a, const SyntheticOptions& b);
bool operator==(const DatasetOptions& a, const DatasetOptions& b);
bool same_camera(const sdk::Camera& a, const sdk::Camera& b);

// Reads and parses the config file at `path`. `overrides` are --set strings "a.b=c" applied to
// the YAML tree before it is parsed, so they go through the same checks as the file:
//   pipeline.mode=realtime, maps.0.params.voxel_size=0.05 (or maps[0].params.voxel_size=0.05),
//   frontend.params.keyframe_every=5, dataset.camera.distortion=[0.1,0,0,0,0].
// The value is parsed as YAML (numbers, [lists], {maps}); a missing key along the path is
// created (and then validated like any other key), and `maps.N` with N = the number of maps
// appends a new map. Relative dataset paths resolve against the config file's folder.
// Throws ConfigError for a missing or unreadable file, invalid YAML, a malformed override or
// any schema violation.
RunConfig load_config(const std::string& path, const std::vector<std::string>& overrides = {});

// As load_config, from text: `source_name` names it in messages and `base_dir` is the folder
// relative dataset paths resolve against (empty = the current working directory).
RunConfig parse_config(const std::string& yaml_text, const std::string& source_name,
                       const std::vector<std::string>& overrides = {}, const std::string& base_dir = "");

// The fully resolved config as YAML: every default written out, the dataset path absolute, map
// names explicit. parse_config(to_yaml(c), ...) == c. Saved next to a run's results so the run
// can be repeated exactly.
std::string to_yaml(const RunConfig& config);

// Valid values of the config's enums, as written in YAML.
const char* to_string(PipelineMode mode);
const char* to_string(Pace pace);
const char* to_string(QueueFullPolicy policy);
const char* to_string(AlignMode align);
const char* to_string(LogLevel level);
// Format names accepted in dataset.format: dataset_formats() plus the built-in names and "auto".
std::vector<std::string> config_dataset_formats();

// Checks a plugin's raw parameters against the parameters it declares and returns them typed,
// with every declared parameter present (missing ones get the spec's default). `where` names
// the plugin's place in the config for messages, e.g. param_where(config, "maps[0]"); the
// message then reads
//   "config 'demo.yaml' maps[0] (points_map), line 12: unknown parameter 'voxle_size' (did you
//    mean 'voxel_size'?); run `orbeez plugins --params points_map` to list them".
// Throws ConfigError for an unknown name, a wrong type, a value out of [min, max] or not among
// the choices (naming the value and what is allowed), and for a spec whose default does not
// satisfy its own rules (a bug in the plugin, named as such).
sdk::ParamSet validate_params(const std::string& plugin_name, const sdk::ParamSpec* specs, std::size_t count,
                              const RawParams& raw, const std::string& where);

// "config 'demo.yaml' <section>" for validate_params' `where` (section: "frontend", "maps[0]",
// "maps[0].compute").
std::string param_where(const RunConfig& config, const std::string& section);

// A parameter value as a user would write it in YAML: true, 16, 0.02, l2, [0, 0.5].
std::string format_param_value(const sdk::ParamValue& value);

// `raw` followed by every declared parameter it leaves out, at the plugin's default (as the
// plugin wrote it): what config.resolved.yaml records, so rerunning it reproduces the run even
// after a plugin changes a default. Call after validate_params accepted `raw`.
RawParams with_declared_defaults(const sdk::ParamSpec* specs, std::size_t count, const RawParams& raw);

}  // namespace orbeez
