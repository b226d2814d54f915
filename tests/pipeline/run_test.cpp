// run_pipeline on the synthetic sequence with the example plugins: sequential runs are
// deterministic; realtime runs use the threaded pipeline and count dropped keyframes.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "orbeez/framework/config.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/run.h"
#include "test_support.h"

namespace orbeez {
namespace {

std::string read_file(const std::string& path) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

RunConfig small_config(const std::string& out, const std::string& mode) {
  const std::string yaml = R"(
dataset:
  format: synthetic
  sensor: rgbd
  synthetic: {seed: 3, frames: 40, width: 96, height: 72}
frontend:
  plugin: replay_frontend
  params: {keyframe_every: 4, keyframe_distance: 0, keyframe_angle_deg: 0}
maps:
  - plugin: points_map
    name: points
    params: {voxel_size: 0.05}
pipeline:
  mode: )" + mode + R"(
  pace: max
evaluation:
  render_stride: 8
output:
  dir: )" + out + "\n";
  return parse_config(yaml, "run_test.yaml");
}

TEST(RunPipeline, SequentialRunsAreDeterministic) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  const std::string a = test::make_temp_dir("run-a"), b = test::make_temp_dir("run-b");
  const RunSummary ra = run_pipeline(small_config(a, "sequential"), registry);
  const RunSummary rb = run_pipeline(small_config(b, "sequential"), registry);
  EXPECT_EQ(read_file(a + "/trajectory.txt"), read_file(b + "/trajectory.txt"));
  EXPECT_EQ(read_file(a + "/keyframes.txt"), read_file(b + "/keyframes.txt"));
  EXPECT_EQ(read_file(a + "/dense.ply"), read_file(b + "/dense.ply"));
  for (const char* key : {"keyframes", "psnr_db", "ssim", "depth_l1_m", "ate_rmse_m", "map_points_dense_points"}) {
    ASSERT_TRUE(ra.metrics.contains(key)) << key;
    EXPECT_EQ(ra.metrics[key], rb.metrics[key]) << key;
  }
  EXPECT_EQ(ra.metrics["keyframes"], 10);  // frames 0, 4, ..., 36
  EXPECT_EQ(ra.metrics["frames"], 40);
  EXPECT_EQ(ra.metrics["tracked_fraction"], 1.0);
}

// SDK 1.3: the host writes what the front end holds (Frontend::stats) next to the maps' memory.
// replay_frontend keeps no keyframes; it holds its sparse points (one per 32-px grid cell with
// depth) and the trajectory it replays from a file (none here: the ground truth).
TEST(RunPipeline, MetricsSayWhatTheFrontEndHolds) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  const std::string dir = test::make_temp_dir("run-frontend-stats");
  const RunSummary r = run_pipeline(small_config(dir, "sequential"), registry);
  for (const char* key : {"frontend_keyframes", "frontend_points", "frontend_memory_bytes",
                          "frontend_keyframes_published"})
    ASSERT_TRUE(r.metrics.contains(key)) << key;
  EXPECT_EQ(r.metrics["frontend_keyframes"], 0);
  EXPECT_EQ(r.metrics["frontend_keyframes_published"], r.metrics["keyframes"]);
  EXPECT_EQ(r.metrics["frontend_points"], r.metrics["sparse_points"]);
  EXPECT_GT(r.metrics["frontend_points"].get<double>(), 0);
  // The points (a few kB): not zero, not the images.
  const double points = r.metrics["frontend_points"].get<double>();
  EXPECT_GE(r.metrics["frontend_memory_bytes"].get<double>(), points * sizeof(sdk::SparsePoint));
  EXPECT_LT(r.metrics["frontend_memory_bytes"].get<double>(), 96 * 72 * 3);
}

// SDK 1.2: plugins learn whether they must bound their work by counts (sequential) or may cap it
// by wall clock (realtime); the fixture map reports what its HostContext said.
TEST(RunPipeline, HostContextSaysWhetherTheRunMustBeDeterministic) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR, ORBEEZ_TEST_PLUGIN_DIR});
  for (const std::string mode : {"sequential", "realtime"}) {
    SCOPED_TRACE(mode);
    RunConfig config = small_config(test::make_temp_dir("run-det-" + mode), mode);
    config.maps[0].plugin = "throwing_map";
    config.maps[0].name = "fixture";
    config.maps[0].params.clear();
    const RunSummary summary = run_pipeline(config, registry);
    ASSERT_TRUE(summary.metrics.contains("map_fixture_host_deterministic"));
    EXPECT_EQ(summary.metrics["map_fixture_host_deterministic"], mode == "sequential" ? 1.0 : 0.0);
  }
}

// SDK 1.4: every evaluation render reaches a 1.4 map through Map::render_at_time with its frame's
// timestamp (the fixture logs them): those of frames 0, 8, ..., 32 of the dataset, as
// renders/<map>_frames.csv lists them.
TEST(RunPipeline, EvaluationRendersCarryTheFramesTimestamps) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR, ORBEEZ_TEST_PLUGIN_DIR});
  const std::string dir = test::make_temp_dir("run-render-times");
  RunConfig config = small_config(dir, "sequential");
  config.maps[0].plugin = "throwing_map";
  config.maps[0].name = "fixture";
  config.maps[0].params.clear();
  const RunSummary summary = run_pipeline(config, registry);
  EXPECT_EQ(summary.metrics["map_fixture_rendered_frames"], 5);  // frames 0, 8, ..., 32
  std::vector<double> csv_times;
  std::istringstream csv(read_file(dir + "/renders/fixture_frames.csv"));
  std::string line;
  std::getline(csv, line);  // header
  while (std::getline(csv, line)) {
    const std::size_t a = line.find(','), b = line.find(',', a + 1);
    csv_times.push_back(std::stod(line.substr(a + 1, b - a - 1)));
  }
  std::vector<double> map_times;
  std::istringstream logged(read_file(dir + "/maps/fixture/render_times.txt"));
  for (double t; logged >> t;) map_times.push_back(t);
  const std::unique_ptr<Dataset> dataset = open_dataset(config.dataset);
  ASSERT_EQ(csv_times.size(), 5u);
  ASSERT_EQ(map_times.size(), csv_times.size());
  for (std::size_t i = 0; i < csv_times.size(); ++i) {
    EXPECT_EQ(map_times[i], dataset->timestamp(8 * i)) << i;
    EXPECT_EQ(csv_times[i], dataset->timestamp(8 * i)) << i;  // the CSV keeps 17 digits
  }
  EXPECT_GT(csv_times.back(), csv_times.front());
}

TEST(RunPipeline, RealtimeRunUsesThreadsAndCompletes) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  const std::string out = test::make_temp_dir("run-rt");
  RunConfig config = small_config(out, "realtime");
  config.pipeline.keyframe_queue = 1;
  const RunSummary r = run_pipeline(config, registry);
  EXPECT_EQ(r.metrics["frames"], 40);
  EXPECT_EQ(r.metrics["tracked_fraction"], 1.0);
  // Every keyframe the front end made either reached the map or was counted as dropped.
  const int made = r.metrics["keyframes"];
  const int received = r.metrics["map_points_keyframes"];
  const int dropped = r.metrics["map_points_keyframes_dropped"];
  EXPECT_EQ(made, received + dropped);
  EXPECT_GT(received, 0);
  EXPECT_LT(r.metrics["ate_rmse_m"].get<double>(), 1e-9);
}

// on_full: block makes every keyframe the drop policy withholds: the front end is never told the
// maps are busy, the push waits for room, and the map receives as many keyframes as a sequential
// run makes. The map (the throwing_map fixture, throwing nowhere) takes 250 ms a keyframe, so the
// keyframe queue of one is full most of the time (tracking four frames takes far less, even on a
// loaded machine); with drop that costs keyframes.
TEST(RunPipeline, RealtimeWithOnFullBlockWithholdsNoKeyframe) {
#ifndef ORBEEZ_TEST_PLUGIN_DIR
  GTEST_SKIP() << "fixture plugins not configured";
#else
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR, ORBEEZ_TEST_PLUGIN_DIR});
  if (!registry.find("throwing_map")) GTEST_SKIP() << "fixture plugin throwing_map not built (test_fixture_plugins)";
  const auto config_for = [](const std::string& mode, QueueFullPolicy on_full) {
    RunConfig config = small_config(test::make_temp_dir("run-" + mode), mode);
    config.maps[0].plugin = "throwing_map";
    config.maps[0].params = {{"keyframe_ms", RawParam::scalar("250")}};
    config.pipeline.keyframe_queue = 1;
    config.pipeline.on_full = on_full;
    config.evaluation.enabled = false;
    return config;
  };
  const RunSummary sequential = run_pipeline(config_for("sequential", QueueFullPolicy::drop), registry);
  const RunSummary drop = run_pipeline(config_for("realtime", QueueFullPolicy::drop), registry);
  const RunSummary block = run_pipeline(config_for("realtime", QueueFullPolicy::block), registry);
  ASSERT_GT(sequential.metrics["keyframes"].get<int>(), 5);
  EXPECT_GT(drop.metrics["keyframes_dropped"].get<int>(), 0) << "the map was never busy: the test shows nothing";
  EXPECT_EQ(block.metrics["keyframes_dropped"], 0);
  EXPECT_EQ(block.metrics["keyframes"], sequential.metrics["keyframes"]);
  EXPECT_EQ(block.metrics["map_points_keyframes"], sequential.metrics["keyframes"]);
#endif
}

// config.resolved.yaml names every parameter each plugin ran with, the defaults it was not given
// included, and it is itself a config that runs the same job.
TEST(RunPipeline, ResolvedConfigRecordsEveryPluginDefault) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  const std::string out = test::make_temp_dir("run-resolved");
  run_pipeline(small_config(out, "sequential"), registry);
  const RunConfig resolved = load_config(out + "/config.resolved.yaml");
  const auto has = [](const RawParams& params, const std::string& name) {
    for (const auto& [key, value] : params)
      if (key == name) return true;
    return false;
  };
  const PluginInfo* frontend = registry.find("replay_frontend");
  const PluginInfo* map = registry.find("points_map");
  ASSERT_TRUE(frontend && map);
  for (const auto& spec : frontend->param_specs()) EXPECT_TRUE(has(resolved.frontend.params, spec.name)) << spec.name;
  for (const auto& spec : map->param_specs()) EXPECT_TRUE(has(resolved.maps.at(0).params, spec.name)) << spec.name;
  // What the config gave stays as given (keyframe_every 4, voxel_size 0.05), not the defaults.
  for (const auto& [key, value] : resolved.frontend.params) {
    if (key == "keyframe_every") {
      EXPECT_EQ(value.text, "4");
    }
  }
  for (const auto& [key, value] : resolved.maps.at(0).params) {
    if (key == "voxel_size") {
      EXPECT_EQ(value.text, "0.05");
    }
  }
  // Rerunning the resolved config gives the same trajectory.
  RunConfig again = resolved;
  again.output.dir = test::make_temp_dir("run-resolved-again");
  run_pipeline(again, registry);
  EXPECT_EQ(read_file(again.output.dir + "/trajectory.txt"), read_file(out + "/trajectory.txt"));
}

// metrics.json says where the time went, by stage; the stages fit in the run's wall time.
TEST(RunPipeline, MetricsTimeEachStage) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  RunConfig config = small_config(test::make_temp_dir("run-stages"), "sequential");
  config.pipeline.train_after_steps = 3;
  const RunSummary r = run_pipeline(config, registry);
  double stages = 0;
  for (const char* key : {"frontend_background_s", "frontend_finish_s", "train_after_wall_s", "saving_s", "evaluation_s"}) {
    ASSERT_TRUE(r.metrics.contains(key)) << key;
    EXPECT_GE(r.metrics[key].get<double>(), 0.0) << key;
    stages += r.metrics[key].get<double>();
  }
  // Renders along the ground truth take time; so does writing the map.
  EXPECT_GT(r.metrics["evaluation_s"].get<double>(), 0.0);
  EXPECT_GT(r.metrics["saving_s"].get<double>(), 0.0);
  EXPECT_LE(r.metrics["train_after_wall_s"].get<double>() + r.metrics["saving_s"].get<double>() +
                r.metrics["evaluation_s"].get<double>(),
            r.metrics["wall_time_s"].get<double>());
  EXPECT_LE(r.metrics["frontend_background_s"].get<double>() + r.metrics["frontend_finish_s"].get<double>(),
            r.metrics["tracking_wall_s"].get<double>() + 1e-6);
  EXPECT_GT(stages, 0.0);
}

// orb_frontend extracts features on at most the threads the host gives it (HostContext::
// thread_budget): one under pipeline.threads: 1, two (its most) with two.
TEST(RunPipeline, OrbFrontendKeepsToItsThreadBudget) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  if (!registry.find("orb_frontend")) GTEST_SKIP() << "plugin orb_frontend is not built";
  for (const int threads : {1, 2}) {
    RunConfig config = small_config(test::make_temp_dir("run-orb-threads"), "sequential");
    config.frontend.plugin = "orb_frontend";
    config.frontend.params = {{"sensor", RawParam::scalar("rgbd")}};
    config.maps.clear();
    config.dataset.synthetic.frames = 3;
    config.dataset.synthetic.width = 320;
    config.dataset.synthetic.height = 240;
    config.evaluation.enabled = false;
    config.pipeline.threads = static_cast<std::size_t>(threads);
    const RunSummary r = run_pipeline(config, registry);
    ASSERT_TRUE(r.metrics.contains("frontend_feature_threads"));
    EXPECT_EQ(r.metrics["frontend_feature_threads"].get<double>(), threads) << "pipeline.threads " << threads;
  }
}

TEST(RunPipeline, RealtimePacedAtTheDatasetRate) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  const std::string out = test::make_temp_dir("run-paced");
  RunConfig config = small_config(out, "realtime");
  config.pipeline.pace = Pace::dataset;
  config.dataset.synthetic.frames = 15;  // 0.5 s at 30 Hz
  config.evaluation.enabled = false;
  const RunSummary r = run_pipeline(config, registry);
  // 15 frames at 30 Hz span 14/30 s: pacing must not let tracking finish much sooner.
  EXPECT_GE(r.metrics["tracking_wall_s"].get<double>(), 14.0 / 30.0 - 0.02);
}

}  // namespace
}  // namespace orbeez
