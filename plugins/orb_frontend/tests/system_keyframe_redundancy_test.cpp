// The RGB-D keyframe redundancy test (tracker.cpp need_new_keyframe, SystemOptions::
// keyframe_redundancy_rgbd) on a revisit: one lap of the synthetic orbit maps the room, then the
// same lap is flown again about a centimetre and a degree off, as a hand-held camera does on every
// lap of a long run. The failure it guards against needs ~1400 frames at 30 fps to start by
// itself (20-minute soak: a revisit frame dips under the ratio of an old keyframe, the keyframe it
// makes adds fresh depth points that the next frames match instead of the established ones, so
// they dip too, a cascade of 5-6 keyframes every few laps: 452 keyframes, +602 MB). Here the ratio
// rule is made trigger-happy (0.98) so the cascade starts at once where the two passes join, and
// the redundancy threshold is 0.7: the join's candidates measure 0.62-0.89 (exploring: 0.4-0.6).
// The default, 0.9, was measured on the soak-length runs (plugins/orb_frontend/README.md).
// The images come from the framework's own renderer, posed by the test.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "dataset/synthetic_scene.h"
#include "system_helpers.h"

namespace orbeez::orb::test {
namespace {

constexpr double kFps = 15;
constexpr std::size_t kLapFrames = 231;  // ~6.9 m at 0.45 m/s, 15 fps

// Lap 1 of the orbit, then lap 1 again through T_world_cam * T_offset, the offset (0.9 cm right,
// 0.9 cm up, 1.5 deg yaw, 0.9 deg pitch in the camera frame) ramped in over the first 30 frames of
// the second pass so tracking sees smooth motion.
class OffsetRevisit final : public Dataset {
 public:
  OffsetRevisit()
      : options_(make_options()), camera_(synthetic::make_camera(options_)), scene_(options_.seed),
        renderer_(scene_, camera_) {
    const synthetic::CameraPath path(options_);
    for (std::size_t f = 0; f < kLapFrames; ++f) ground_truth_.push_back({path.timestamp(f), path.pose(f)});
    for (std::size_t f = 0; f < kLapFrames; ++f) {
      const double x = std::min(1.0, f / 30.0), ramp = x * x * (3 - 2 * x);
      const double deg = 3.14159265358979 / 180;
      const Eigen::Matrix3d R = (Eigen::AngleAxisd(ramp * 1.5 * deg, Eigen::Vector3d::UnitY()) *
                                 Eigen::AngleAxisd(ramp * 0.9 * deg, Eigen::Vector3d::UnitX()))
                                    .toRotationMatrix();
      const sdk::SE3 offset(R, ramp * Eigen::Vector3d(0.009, -0.009, 0));
      ground_truth_.push_back({path.timestamp(kLapFrames + f), path.pose(f) * offset});
    }
  }
  std::string name() const override { return "synthetic offset revisit"; }
  const sdk::Camera& camera() const override { return camera_; }
  std::size_t size() const override { return ground_truth_.size(); }
  bool has_depth() const override { return true; }
  double timestamp(std::size_t i) const override { return ground_truth_.at(i).timestamp; }
  const Trajectory& ground_truth() const override { return ground_truth_; }
  double frame_rate() const override { return kFps; }
  LoadedFrame load(std::size_t i) const override {
    LoadedFrame frame;
    frame.index = i;
    frame.timestamp = ground_truth_.at(i).timestamp;
    frame.T_world_cam_gt = ground_truth_[i].T_world_cam;
    renderer_.render(ground_truth_[i].T_world_cam, &frame.color, &frame.depth);
    return frame;
  }

 private:
  static SyntheticOptions make_options() {
    SyntheticOptions o;
    o.frames = kLapFrames;  // the path's laps and wobble cycles are fitted to this length
    o.fps = kFps;
    o.width = 320;
    o.height = 240;
    o.path = "orbit";
    return o;
  }
  SyntheticOptions options_;
  sdk::Camera camera_;
  synthetic::Scene scene_;
  synthetic::Renderer renderer_;
  Trajectory ground_truth_;
};

struct PassResult {
  std::size_t first = 0, second = 0;
  double candidates = 0, ate = 0;
  double candidates_for_points = 0, points_made = 0, duplicating = 0, not_local = 0, far_descriptor = 0,
         close_descriptor = 0;
  std::size_t live_points = 0;
};

PassResult fly(const CachedDataset& data, const std::string& redundancy, const std::string& dedup = "false") {
  TestHost host;
  auto fe = make_frontend(host, {{"keyframe_redundancy_rgbd", redundancy},
                                 {"keyframe_ratio_rgbd", "0.98"},
                                 {"keyframe_point_dedup_rgbd", dedup}});
  EXPECT_TRUE(fe);
  PassResult r;
  if (!fe) return r;
  const RunLog log = run_sequential(*fe, data, data.size());
  EXPECT_EQ(log.ok_frames(), data.size()) << "every frame tracked (redundancy " << redundancy << ")";
  for (const auto& kf : log.keyframes) (kf->frame_index < kLapFrames ? r.first : r.second)++;
  sdk::FrontendStats stats;
  EXPECT_TRUE(fe->stats(stats).is_ok());
  r.candidates = stat_value(stats, "keyframe_candidates_redundant");
  r.candidates_for_points = stat_value(stats, "keyframe_depth_point_candidates");
  r.points_made = stat_value(stats, "keyframe_depth_points_made");
  r.duplicating = stat_value(stats, "keyframe_depth_points_duplicating");
  r.not_local = stat_value(stats, "keyframe_depth_points_duplicating_not_local");
  r.far_descriptor = stat_value(stats, "keyframe_depth_points_duplicating_far_descriptor");
  r.close_descriptor = stat_value(stats, "keyframe_depth_points_duplicating_close_descriptor");
  r.live_points = stats.points;
  EXPECT_EQ(stats.keyframes, log.keyframes.size());
  r.ate = compute_ate(log.trajectory, data.ground_truth(), Alignment::se3, 1e-3).translation.rmse;
  std::printf("redundancy %s, dedup %s: keyframes %zu in pass 1, %zu in the offset pass 2; %.0f frames turned "
              "down; depth points: %.0f candidates, %.0f made, %.0f duplicating a live point (not local %.0f, "
              "descriptor far %.0f / close %.0f); %zu live points; SE3 ATE %.2f cm\n",
              redundancy.c_str(), dedup.c_str(), r.first, r.second, r.candidates, r.candidates_for_points,
              r.points_made, r.duplicating,
              r.not_local, r.far_descriptor, r.close_descriptor, r.live_points, 100 * r.ate);
  return r;
}

// The rendered frames and the run with both options off (deterministic, ~40 s on 2 cores),
// computed once per process: shared when the binary runs the tests below together; ctest runs
// each in its own process, and each then computes its own.
const CachedDataset& revisit_frames() {
  static const OffsetRevisit source;
  static const CachedDataset data(source, true);
  return data;
}
const PassResult& run_with_both_off() {
  static const PassResult off = fly(revisit_frames(), "0", "false");
  return off;
}

TEST(OrbKeyframeRedundancy, AnOffsetRevisitAddsFewKeyframesWhereTheRatioRuleAloneAddsMany) {
  const CachedDataset& data = revisit_frames();
  const PassResult& off = run_with_both_off();
  const PassResult on = fly(data, "0.7");
  // Measured: off 105 + 9 keyframes, 4.78 cm; on 104 + 0, 19 frames turned down, 4.10 cm.
  ASSERT_GE(off.first, 30u) << "the first pass maps the room";
  EXPECT_GE(off.second, 5u) << "without the test the revisit must add keyframes, or this test proves nothing";
  EXPECT_LE(on.second, off.second / 4) << "off: " << off.second << ", on: " << on.second;
  EXPECT_GT(on.candidates, 0);
  EXPECT_EQ(off.candidates, 0);
  // Exploring is (nearly) untouched: there the frame tracks the last keyframes' own depth points,
  // seen by one or two keyframes.
  EXPECT_GE(on.first + 3, off.first);
  // And the map it keeps tracks as well: exact depth, one room.
  EXPECT_LT(on.ate, 0.06) << "SE3 ATE RMSE " << on.ate << " m";
  EXPECT_LT(on.ate, off.ate * 1.2 + 0.005);
}

// The cascade's cause (keyframe_point_dedup_rgbd): a keyframe's features that tracking did not
// match get fresh depth points although live points stand there already (within 2 px x scale and
// 1 cm + 2 % of depth). On the exact synthetic room these are real duplicates: their count per
// px^2 falls from ~8000 within 0.25 px to ~190 at 2-4 px (600-frame orbit, README). With the
// option they are not made (their feature joins the point if the descriptors agree), so the map
// holds fewer points and the offset pass's frames keep matching the established ones.
TEST(OrbKeyframeRedundancy, KeyframeDepthPointsAreNotMadeWhereALivePointStands) {
  const PassResult& off = run_with_both_off();
  const PassResult on = fly(revisit_frames(), "0", "true");
  // Measured: off 105 + 9 keyframes, 49 889 candidates, all made, 25 443 duplicating, 14 708 live
  // points, 4.78 cm; on 105 + 7, 56 261 candidates, 27 144 duplicating and not made, 12 173 live
  // points, 3.13 cm.
  ASSERT_GT(off.candidates_for_points, 10000);
  EXPECT_EQ(off.points_made, off.candidates_for_points) << "without the option every candidate gets a point";
  EXPECT_GT(off.duplicating, 0.2 * off.candidates_for_points) << "the duplicates the option is for";
  EXPECT_EQ(on.points_made, on.candidates_for_points - on.duplicating) << "with it, none of them";
  EXPECT_LT(on.live_points, 0.9 * off.live_points);
  EXPECT_LE(on.second, off.second);
  EXPECT_LT(on.ate, off.ate * 1.2 + 0.005) << "the map it keeps tracks as well";
}

// SDK 1.3 stats: what the front end holds, checked against what it published.
TEST(OrbKeyframeRedundancy, StatsCountTheKeyframesPointsAndTheImagesHeld) {
  const OffsetRevisit source;
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, source, 60);
  sdk::FrontendStats stats;
  ASSERT_TRUE(fe->stats(stats).is_ok());
  ASSERT_GE(log.keyframes.size(), 2u);
  EXPECT_EQ(stats.keyframes, log.keyframes.size());
  std::vector<std::uint64_t> ids;
  std::uint64_t image_bytes = 0;
  for (const auto& p : log.points) ids.push_back(p.landmark_id);
  for (const auto& kf : log.keyframes) image_bytes += kf->color.size() + kf->depth.size() * sizeof(float);
  std::sort(ids.begin(), ids.end());
  ids.erase(std::unique(ids.begin(), ids.end()), ids.end());
  EXPECT_GT(stats.points, 0u);
  EXPECT_LE(stats.points, ids.size()) << "live points are among those emitted";
  // The images (230 + 307 kB per 320 x 240 keyframe), each keyframe's 1000 features (32-byte
  // descriptors + keypoints) and every point (position, normal, descriptor: > 100 bytes); an
  // upper bound of 200 kB per keyframe on top catches an overcount.
  const std::uint64_t features = log.keyframes.size() * 1000 * 32;
  EXPECT_GE(stats.memory_bytes, image_bytes + features + stats.points * 100);
  EXPECT_LE(stats.memory_bytes, image_bytes + log.keyframes.size() * 200000 + stats.points * 1000);
}

}  // namespace
}  // namespace orbeez::orb::test
