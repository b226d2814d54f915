// Sequential runs are reproducible whatever the machine's load: when the host says the run must
// be deterministic (HostContext::deterministic(), SDK 1.2), no solve is cut by a wall-clock cap
// (local BA, final BA, loop pose graph, global BA); their iteration counts bound them instead.
#include <gtest/gtest.h>

#include "system_helpers.h"

namespace orbeez::orb::test {
namespace {

TEST(OrbSystemDeterminism, WallClockCapsDoNotCutSolvesInDeterministicRuns) {
  // 30 frames of the synthetic sweep (RGB-D, 320x240): a dozen keyframes, a local BA after each.
  const CachedDataset dataset(*open_synthetic(sdk::SensorType::rgbd, 30, "sweep", 320, 240), true);
  // A 1 ms cap stops every local BA after its first iteration or so; a 10 min cap never does.
  const std::map<std::string, std::string> tight{{"ba_max_seconds", "0.001"}, {"final_ba_seconds", "0.001"}};
  const std::map<std::string, std::string> loose{{"ba_max_seconds", "600"}, {"final_ba_seconds", "600"}};
  auto run = [&](const std::map<std::string, std::string>& params) {
    TestHost host;
    host.deterministic_run = true;
    auto fe = make_frontend(host, params);
    EXPECT_TRUE(fe);
    return fe ? run_sequential(*fe, dataset, dataset.size()) : RunLog{};
  };
  const RunLog a = run(tight), b = run(loose);
  ASSERT_GE(b.corrections.size(), 5u) << "local BA must have run";
  ASSERT_EQ(a.trajectory.size(), b.trajectory.size());
  for (std::size_t i = 0; i < a.trajectory.size(); ++i) {
    EXPECT_EQ(a.trajectory[i].T_world_cam.translation(), b.trajectory[i].T_world_cam.translation()) << i;
    EXPECT_EQ(a.trajectory[i].T_world_cam.rotation().coeffs(), b.trajectory[i].T_world_cam.rotation().coeffs()) << i;
  }
  ASSERT_EQ(a.corrections.size(), b.corrections.size());
  for (std::size_t i = 0; i < a.corrections.size(); ++i) {
    EXPECT_EQ(a.corrections[i].T_world_cam.translation(), b.corrections[i].T_world_cam.translation()) << i;
  }
}

// ba_interrupt_on_keyframe acts only when a keyframe is queued while a local BA solves, which a
// sequential run never lets happen (background_step drains the queue before the next frame):
// the option on, the run is the same to the last bit, and the new stats say every local BA ran
// to its end.
TEST(OrbSystemDeterminism, BaInterruptNeverFiresInSequentialRuns) {
  const CachedDataset dataset(*open_synthetic(sdk::SensorType::rgbd, 30, "sweep", 320, 240), true);
  auto run = [&](const char* interrupt, sdk::FrontendStats& stats) {
    TestHost host;
    host.deterministic_run = true;
    auto fe = make_frontend(host, {{"ba_interrupt_on_keyframe", interrupt}});
    EXPECT_TRUE(fe);
    if (!fe) return RunLog{};
    RunLog log = run_sequential(*fe, dataset, dataset.size());
    EXPECT_TRUE(fe->stats(stats).is_ok());
    return log;
  };
  sdk::FrontendStats on_stats, off_stats;
  const RunLog on = run("true", on_stats), off = run("false", off_stats);
  auto stat = [](const sdk::FrontendStats& s, const std::string& key) {
    for (const auto& [k, v] : s.extra)
      if (k == key) return v;
    ADD_FAILURE() << "no stat " << key;
    return -1.0;
  };
  EXPECT_GE(stat(on_stats, "local_ba_count"), 2.0);  // 3 in these 30 frames
  EXPECT_EQ(stat(on_stats, "local_ba_count"), stat(off_stats, "local_ba_count"));
  EXPECT_EQ(stat(on_stats, "local_ba_interrupted"), 0.0);
  EXPECT_GT(stat(on_stats, "local_ba_ms_mean"), 0.0);
  // The windows' sizes: free poses (the first keyframe is fixed), more observations than points
  // (RGB-D points from one keyframe's depth, most seen again: 2 175 / 1 336 here), and at least
  // one iteration each (every local BA solved here).
  EXPECT_GE(stat(on_stats, "local_ba_free_poses_mean"), 1.0);
  EXPECT_GT(stat(on_stats, "local_ba_points_mean"), 20.0);
  EXPECT_GT(stat(on_stats, "local_ba_observations_mean"), 1.2 * stat(on_stats, "local_ba_points_mean"));
  EXPECT_GE(stat(on_stats, "local_ba_iterations_mean"), 1.0);
  ASSERT_EQ(on.trajectory.size(), off.trajectory.size());
  for (std::size_t i = 0; i < on.trajectory.size(); ++i) {
    EXPECT_EQ(on.trajectory[i].T_world_cam.translation(), off.trajectory[i].T_world_cam.translation()) << i;
  }
}

}  // namespace
}  // namespace orbeez::orb::test
