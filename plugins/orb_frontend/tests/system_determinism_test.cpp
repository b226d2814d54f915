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

}  // namespace
}  // namespace orbeez::orb::test
