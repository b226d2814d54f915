// Stopping a realtime run from outside: SIGTERM (what a job scheduler sends) or SIGINT (Ctrl-C)
// ends tracking after the current frame; the run still evaluates and writes every output,
// metrics.json says `interrupted: true`, and the exit code is 128 + the signal.
#include <gtest/gtest.h>

#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "test_support.h"

namespace orbeez {
namespace {
namespace fs = std::filesystem;

std::size_t data_lines(const std::string& path) {
  std::ifstream in(path);
  std::string line;
  std::size_t n = 0;
  while (std::getline(in, line)) n += !line.empty() && line[0] != '#';
  return n;
}

struct SignalledRun {
  int rc = -1;
  std::string log;
  std::string run;        // the output folder
  nlohmann::json metrics;  // its metrics.json; null when there is none
};

// Runs `config_text` (output under dir/run) with the CLI and sends `signal_number` once the log
// shows `log_pattern` (a grep regex) plus `delay_s`.
SignalledRun run_and_signal(const std::string& dir, const std::string& config_text, const std::string& log_pattern,
                            double delay_s, int signal_number) {
  std::ofstream(dir + "/config.yaml") << config_text << "output: {dir: " << dir << "/run}\n";
  const std::string cmd = "ORBEEZ_PLUGIN_PATH=" + std::string(ORBEEZ_BUILD_PLUGIN_DIR) + " " + ORBEEZ_CLI +
                          " run " + dir + "/config.yaml > " + dir + "/log.txt 2>&1 & pid=$!; " +
                          "for i in $(seq 1200); do grep -q \"" + log_pattern + "\" " + dir +
                          "/log.txt && break; sleep 0.1; done; sleep " + std::to_string(delay_s) + "; kill -" +
                          std::to_string(signal_number) + " $pid; wait $pid; echo $? > " + dir + "/rc.txt";
  SignalledRun r;
  if (std::system(("bash -c '" + cmd + "'").c_str()) != 0) return r;
  std::ifstream(dir + "/rc.txt") >> r.rc;
  std::ifstream log_file(dir + "/log.txt");
  std::stringstream log;
  log << log_file.rdbuf();
  r.log = log.str();
  r.run = dir + "/run";
  if (fs::exists(r.run + "/metrics.json")) {
    std::ifstream metrics_file(r.run + "/metrics.json");
    r.metrics = nlohmann::json::parse(metrics_file);
  }
  return r;
}

// Every output of a run is there, and nothing is half-written (no temporary names left behind).
void expect_outputs_whole(const std::string& run) {
  for (const char* f : {"report.html", "frames.csv", "trajectory.png", "maps/points/dense.ply", "sparse.ply"}) {
    EXPECT_TRUE(fs::exists(run + "/" + f)) << f;
  }
  for (const auto& e : fs::recursive_directory_iterator(run)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos) << e.path();
  }
}

void interrupt_run(int signal_number) {
  const std::string dir = test::make_temp_dir("interrupt");
  // 600 frames paced at 30 fps take 20 s; the signal comes once the progress line of frame 60 (a decile)
  // is out (a fixed 2 s sleep saw only 10 frames on a machine at load 11: start-up is slow).
  const SignalledRun r = run_and_signal(dir,
                                        "dataset:\n  format: synthetic\n  sensor: rgbd\n"
                                        "  synthetic: {seed: 2, frames: 600, width: 96, height: 72, fps: 30}\n"
                                        "frontend: {plugin: replay_frontend, params: {keyframe_every: 5}}\n"
                                        "maps: [{plugin: points_map, name: points, params: {voxel_size: 0.03}}]\n"
                                        "pipeline: {mode: realtime, pace: dataset}\n"
                                        "evaluation: {render_stride: 50, save_renders: 1}\n",
                                        "tracking 60/600", 0, signal_number);
  EXPECT_EQ(r.rc, 128 + signal_number) << r.log;
  EXPECT_NE(r.log.find("interrupted; results cover the frames tracked so far"), std::string::npos) << r.log;
  ASSERT_TRUE(r.metrics.is_object()) << "no metrics.json\n" << r.log;
  const nlohmann::json& m = r.metrics;
  EXPECT_TRUE(m["interrupted"].get<bool>());
  const std::size_t tracked = data_lines(r.run + "/trajectory.txt");
  EXPECT_GT(tracked, 10u);
  EXPECT_LT(tracked, 600u);
  EXPECT_EQ(m["frames"].get<std::size_t>(), tracked);
  expect_outputs_whole(r.run);
}

TEST(Interrupt, SigtermWritesPartialResults) { interrupt_run(SIGTERM); }
TEST(Interrupt, SigintWritesPartialResults) { interrupt_run(SIGINT); }

// A signal that arrives while the run evaluates (renders along 1500 poses here) ends the
// evaluation at its next frame: metrics.json, the report and every output are still written, with
// what was evaluated, evaluation_interrupted and interrupted true, exit code 128 + the signal.
// Before, the evaluation did not look at the signal, and a scheduler's second signal killed the
// process with nothing written (the 20-minute soak, 2026-12-25).
TEST(Interrupt, SigtermDuringTheEvaluationEndsItAndWritesTheResults) {
  const std::string dir = test::make_temp_dir("interrupt-eval");
  const SignalledRun r = run_and_signal(dir,
                                        "dataset:\n  format: synthetic\n  sensor: rgbd\n"
                                        "  synthetic: {seed: 2, frames: 1500, width: 96, height: 72, fps: 30}\n"
                                        "frontend: {plugin: replay_frontend, params: {keyframe_every: 50}}\n"
                                        "maps: [{plugin: points_map, name: points, params: {voxel_size: 0.03}}]\n"
                                        "pipeline: {mode: sequential}\n"
                                        "evaluation: {render_stride: 1, save_renders: 1}\n",
                                        "evaluating\\.\\.\\.", 0.5, SIGTERM);
  EXPECT_EQ(r.rc, 128 + SIGTERM) << r.log;
  EXPECT_NE(r.log.find("evaluation interrupted; metrics.json covers what was evaluated"), std::string::npos) << r.log;
  ASSERT_TRUE(r.metrics.is_object()) << "no metrics.json\n" << r.log;
  const nlohmann::json& m = r.metrics;
  EXPECT_TRUE(m["interrupted"].get<bool>());
  EXPECT_TRUE(m["evaluation_interrupted"].get<bool>());
  // Tracking was whole; the renders (9 s here) stopped part way. On a machine slow enough that the
  // signal comes before the first render, there are no render metrics at all; never all 1500.
  EXPECT_EQ(m["frames"].get<std::size_t>(), 1500u);
  EXPECT_EQ(data_lines(r.run + "/trajectory.txt"), 1500u);
  EXPECT_LT(m["ate_rmse_m"].get<double>(), 1e-6);
  if (m.contains("rendered_frames")) {
    EXPECT_GE(m["rendered_frames"].get<int>(), 1);
    EXPECT_LT(m["rendered_frames"].get<int>(), 1500);
    EXPECT_NE(r.log.find("interrupted after"), std::string::npos) << r.log;
  }
  EXPECT_FALSE(m.contains("cloud_precision")) << "the geometry metrics come after the renders";
  expect_outputs_whole(r.run);
}

}  // namespace
}  // namespace orbeez
