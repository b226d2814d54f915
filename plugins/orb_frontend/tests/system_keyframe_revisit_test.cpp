// The keyframe decision on revisits (tracker.cpp need_new_keyframe), on the framework's synthetic
// orbit, which returns exactly to its start: two laps with loop closing on. The first lap maps
// the room; on the second the camera sees what the first lap's keyframes already hold, so a
// decision that compares like with like (the frame's tracked points against what its reference
// keyframe tracked when it was made) adds few keyframes there. The rule this replaced compared the
// frame against every point local mapping had attached to the reference since (points
// triangulated with later keyframes, fused duplicates); a frame re-finds about half of those, so
// nearly every frame fell under the 0.9 ratio and the second lap added more keyframes than the
// first, and without keyframe culling the map grows for as long as the camera moves. Measured
// here: that rule 24 keyframes in lap 1, 83 in lap 2, SE3 ATE 6.86 cm; this one 64 and 2,
// 3.55-3.65 cm (two runs: the local BA's time cap makes the numbers load-dependent).
#include <cstdio>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "dataset_options.h"
#include "system_helpers.h"

namespace orbeez::orb::test {
namespace {

// The orbit generator walks its ~6.7 m closed path at 0.45 m/s: one lap is 15 s of frames.
constexpr double kFps = 10;
constexpr std::size_t kLapFrames = 150;
constexpr std::size_t kFrames = 2 * kLapFrames;

TEST(OrbKeyframeRevisit, SecondLapOfAnOrbitAddsFewKeyframes) {
  DatasetOptions o = orbeez::test::synthetic_rgbd(SyntheticOptions{}.seed, kFrames, 320, 240);
  o.synthetic.fps = kFps;
  o.synthetic.path = "orbit";
  const auto orbit = open_dataset(o);
  TestHost host;
  auto fe = make_frontend(host, {{"loop_closing", "true"}});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *orbit, kFrames);
  EXPECT_EQ(log.ok_frames(), kFrames) << "every frame tracked";
  sdk::FrontendStats stats;
  ASSERT_TRUE(fe->stats(stats).is_ok());
  const double skipped = stat_value(stats, "keyframe_candidates_redundant");

  std::size_t first_lap = 0, second_lap = 0;
  for (const auto& kf : log.keyframes) (kf->frame_index < kLapFrames ? first_lap : second_lap)++;
  const double ate = compute_ate(log.trajectory, orbit->ground_truth(), Alignment::se3, 1e-3).translation.rmse;
  std::printf("orbit 2 laps at %.0f fps, loop closing on: keyframes %zu in lap 1, %zu in lap 2, %.0f turned down "
              "as redundant; SE3 ATE %.2f cm\n",
              kFps, first_lap, second_lap, skipped, 100 * ate);
  ASSERT_GE(first_lap, 5u) << "the first lap maps the room";
  // The revisit is seen from the same path: a few keyframes where tracking thins out (the
  // interval and close-point conditions), not a second map of the room.
  EXPECT_LE(second_lap, first_lap / 4) << "lap 1: " << first_lap << ", lap 2: " << second_lap;
  // Fewer keyframes must not cost accuracy: exact depth, a closed loop.
  EXPECT_LT(ate, 0.05) << "SE3 ATE RMSE " << ate << " m";
}

}  // namespace
}  // namespace orbeez::orb::test
