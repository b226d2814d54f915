// `orbeez eval RUN_DIR`: recompute a finished run's metrics from what it saved.
#include <filesystem>
#include <fstream>

#include <spdlog/spdlog.h>

#include "orbeez/framework/io.h"
#include "orbeez/framework/metrics_json.h"
#include "orbeez/framework/report.h"
#include "orbeez/framework/run.h"
#include "run_components.h"

namespace orbeez {
namespace fs = std::filesystem;

RunConfig load_run_config(const std::string& run_dir) {
  const std::string config_path = run_dir + "/config.resolved.yaml";
  if (!fs::exists(config_path)) {
    throw RunError("'" + run_dir + "' is not a run folder (no config.resolved.yaml); pass the output.dir of a run");
  }
  // metrics.json is the last thing a run writes: without it the run failed or never finished, and
  // writing one here would make a broken folder look like a finished run.
  if (!fs::exists(run_dir + "/metrics.json")) {
    throw RunError("run folder '" + run_dir + "' has no metrics.json: that run did not finish; run it again "
                   "with `orbeez run " + config_path + " --set output.overwrite=true`");
  }
  return load_config(config_path);
}

void load_run_maps(const RunConfig& config, const Registry& registry, const std::string& run_dir,
                   const std::string& scratch_dir, const std::atomic<bool>* stop_flag,
                   std::vector<std::unique_ptr<MapInstance>>& maps) {
  create_maps(config, registry, scratch_dir, thread_budget(config.pipeline),
              stop_flag, maps);
  for (auto it = maps.begin(); it != maps.end();) {
    MapInstance& instance = **it;
    const sdk::Status loaded = instance.map->load(run_dir + "/maps/" + instance.name);
    if (loaded.code() == sdk::StatusCode::unimplemented) {
      spdlog::warn("map '{}' ({}) cannot load snapshots; it is left out (its metrics from the run are kept)", instance.name, instance.plugin);
      (void)instance.map->stop();
      if (instance.compute) (void)instance.compute->stop();
      it = maps.erase(it);
      continue;
    }
    check_status(loaded, "map '" + instance.name + "' load");
    ++it;
  }
}

RunSummary evaluate_run_dir(const std::string& run_dir, const Registry& registry) {
  RunConfig config = load_run_config(run_dir);
  const std::string trajectory_path = run_dir + "/trajectory.txt";
  if (!fs::exists(trajectory_path)) {
    throw RunError("run folder '" + run_dir + "' has no trajectory.txt; that run did not finish: run it again with "
                   "orbeez run " + run_dir + "/config.resolved.yaml");
  }
  const Trajectory estimate = read_trajectory(trajectory_path, TrajectoryFormat::tum);
  std::unique_ptr<Dataset> dataset = open_dataset(config.dataset);

  nlohmann::json metrics = nlohmann::json::object();
  {
    std::ifstream previous(run_dir + "/metrics.json");
    if (previous) {
      try {
        metrics = nlohmann::json::parse(previous);
      } catch (const std::exception&) {
        spdlog::warn("{}/metrics.json is not valid JSON; writing a fresh one", run_dir);
        metrics = nlohmann::json::object();
      }
    }
  }
  Sim3 alignment;
  if (dataset->ground_truth().empty()) {
    throw RunError("dataset '" + config.dataset.path + "' has no ground truth to evaluate against");
  }
  bool aligned = false;
  if (estimate.size() >= 3) {
    merge_json(metrics, evaluate_trajectory(estimate, dataset->ground_truth(), config, alignment, aligned));
  }
  if (fs::is_regular_file(run_dir + "/trajectory_online.txt")) {
    merge_json(metrics, evaluate_online_trajectory(read_trajectory(run_dir + "/trajectory_online.txt",
                                                                   TrajectoryFormat::tum),
                                                   dataset->ground_truth(), config));
  }
  const std::string abs_dir = fs::absolute(run_dir).string();
  std::vector<std::pair<std::string, std::string>> map_dirs;
  for (const MapConfig& m : config.maps) map_dirs.emplace_back(map_name(m), abs_dir + "/maps/" + map_name(m));
  if (fs::is_regular_file(run_dir + "/keyframes.txt")) {
    merge_json(metrics, evaluate_refined_keyframes(read_trajectory(run_dir + "/keyframes.txt", TrajectoryFormat::tum),
                                                   dataset->ground_truth(), config, map_dirs));
  }
  if (!aligned && effective_align(config.evaluation.align, config.dataset.sensor) != AlignMode::none) {
    spdlog::warn("no trajectory alignment to the ground truth: render metrics are skipped");
    write_json_atomic(run_dir + "/metrics.json", metrics);
    return RunSummary{abs_dir, metrics};
  }

  // Renders: recreate each map from its snapshot.
  std::atomic<bool> stop{false};
  std::vector<std::unique_ptr<MapInstance>> maps;
  // Stops every created plugin however this function is left.
  struct StopAll {
    std::vector<std::unique_ptr<MapInstance>>& maps;
    ~StopAll() { stop_maps(maps); }
  } stop_all{maps};
  load_run_maps(config, registry, abs_dir, abs_dir + "/eval", &stop, maps);
  merge_map_render_metrics(metrics, *dataset, config, alignment, estimate, maps, abs_dir + "/renders");
  drop_geometry_metrics(metrics);
  merge_json(metrics, evaluate_map_geometry(*dataset, config, alignment, map_dirs, abs_dir + "/geometry",
                                          abs_dir + "/sparse.ply"));
  std::error_code ec;
  fs::remove_all(abs_dir + "/eval", ec);
  write_json_atomic(run_dir + "/metrics.json", metrics);
  try {
    write_run_report(abs_dir);
  } catch (const std::exception& e) {
    spdlog::warn("report.html not written: {}", e.what());
  }
  return RunSummary{abs_dir, metrics};
}

}  // namespace orbeez
