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

void interrupt_run(int signal_number) {
  const std::string dir = test::make_temp_dir("interrupt");
  // 600 frames paced at 30 fps take 20 s; the signal comes once the progress line of frame 60 (a decile)
  // is out (a fixed 2 s sleep saw only 10 frames on a machine at load 11: start-up is slow).
  std::ofstream(dir + "/config.yaml") << "dataset:\n  format: synthetic\n  sensor: rgbd\n"
                                         "  synthetic: {seed: 2, frames: 600, width: 96, height: 72, fps: 30}\n"
                                         "frontend: {plugin: replay_frontend, params: {keyframe_every: 5}}\n"
                                         "maps: [{plugin: points_map, name: points, params: {voxel_size: 0.03}}]\n"
                                         "pipeline: {mode: realtime, pace: dataset}\n"
                                         "evaluation: {render_stride: 50, save_renders: 1}\n"
                                         "output: {dir: " + dir + "/run}\n";
  const std::string cmd = "ORBEEZ_PLUGIN_PATH=" + std::string(ORBEEZ_BUILD_PLUGIN_DIR) + " " + ORBEEZ_CLI +
                          " run " + dir + "/config.yaml > " + dir + "/log.txt 2>&1 & pid=$!; " +
                          "for i in $(seq 300); do grep -q \"tracking 60/600\" " + dir +
                          "/log.txt && break; sleep 0.1; done; kill -" +
                          std::to_string(signal_number) + " $pid; wait $pid; echo $? > " + dir + "/rc.txt";
  ASSERT_EQ(std::system(("bash -c '" + cmd + "'").c_str()), 0);
  int rc = -1;
  std::ifstream(dir + "/rc.txt") >> rc;
  std::ifstream log_file(dir + "/log.txt");
  std::stringstream log;
  log << log_file.rdbuf();
  EXPECT_EQ(rc, 128 + signal_number) << log.str();
  EXPECT_NE(log.str().find("interrupted; results cover the frames tracked so far"), std::string::npos) << log.str();
  const std::string run = dir + "/run";
  ASSERT_TRUE(fs::exists(run + "/metrics.json")) << log.str();
  std::ifstream metrics_file(run + "/metrics.json");
  const nlohmann::json m = nlohmann::json::parse(metrics_file);
  EXPECT_TRUE(m["interrupted"].get<bool>());
  const std::size_t tracked = data_lines(run + "/trajectory.txt");
  EXPECT_GT(tracked, 10u);
  EXPECT_LT(tracked, 600u);
  EXPECT_EQ(m["frames"].get<std::size_t>(), tracked);
  for (const char* f : {"report.html", "frames.csv", "trajectory.png", "maps/points/dense.ply", "sparse.ply"}) {
    EXPECT_TRUE(fs::exists(run + "/" + f)) << f;
  }
  // Nothing half-written: no temporary names left behind.
  for (const auto& e : fs::recursive_directory_iterator(run)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos) << e.path();
  }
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
  std::ofstream(dir + "/config.yaml") << "dataset:\n  format: synthetic\n  sensor: rgbd\n"
                                         "  synthetic: {seed: 2, frames: 1500, width: 96, height: 72, fps: 30}\n"
                                         "frontend: {plugin: replay_frontend, params: {keyframe_every: 50}}\n"
                                         "maps: [{plugin: points_map, name: points, params: {voxel_size: 0.03}}]\n"
                                         "pipeline: {mode: sequential}\n"
                                         "evaluation: {render_stride: 1, save_renders: 1}\n"
                                         "output: {dir: " + dir + "/run}\n";
  const std::string cmd = "ORBEEZ_PLUGIN_PATH=" + std::string(ORBEEZ_BUILD_PLUGIN_DIR) + " " + ORBEEZ_CLI +
                          " run " + dir + "/config.yaml > " + dir + "/log.txt 2>&1 & pid=$!; " +
                          "for i in $(seq 1200); do grep -q \"evaluating\\.\\.\\.\" " + dir +
                          "/log.txt && break; sleep 0.1; done; sleep 0.5; kill -TERM $pid; wait $pid; echo $? > " + dir +
                          "/rc.txt";
  ASSERT_EQ(std::system(("bash -c '" + cmd + "'").c_str()), 0);
  int rc = -1;
  std::ifstream(dir + "/rc.txt") >> rc;
  std::ifstream log_file(dir + "/log.txt");
  std::stringstream log;
  log << log_file.rdbuf();
  EXPECT_EQ(rc, 128 + SIGTERM) << log.str();
  EXPECT_NE(log.str().find("evaluation interrupted; metrics.json covers what was evaluated"), std::string::npos)
      << log.str();
  const std::string run = dir + "/run";
  ASSERT_TRUE(fs::exists(run + "/metrics.json")) << log.str();
  std::ifstream metrics_file(run + "/metrics.json");
  const nlohmann::json m = nlohmann::json::parse(metrics_file);
  EXPECT_TRUE(m["interrupted"].get<bool>());
  EXPECT_TRUE(m["evaluation_interrupted"].get<bool>());
  // Tracking was whole; the renders stopped part way (at least the first, not all 1500).
  EXPECT_EQ(m["frames"].get<std::size_t>(), 1500u);
  EXPECT_EQ(data_lines(run + "/trajectory.txt"), 1500u);
  EXPECT_LT(m["ate_rmse_m"].get<double>(), 1e-6);
  ASSERT_TRUE(m.contains("rendered_frames")) << m.dump();
  EXPECT_GE(m["rendered_frames"].get<int>(), 1);
  EXPECT_LT(m["rendered_frames"].get<int>(), 1500);
  for (const char* f : {"report.html", "frames.csv", "trajectory.png", "maps/points/dense.ply", "sparse.ply"}) {
    EXPECT_TRUE(fs::exists(run + "/" + f)) << f;
  }
  for (const auto& e : fs::recursive_directory_iterator(run)) {
    EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos) << e.path();
  }
}

}  // namespace
}  // namespace orbeez
