// Loop closing through the plugin's entry points on the framework's synthetic room, with exact
// ground truth:
//  - an orbit (returns to its start) run a bit past its start, with an injected drift: the
//    front end is given a focal length 2% too long (a calibration error), so every rotation is
//    under-estimated and the trajectory does not close. With loop closing on, the revisit is
//    detected and the corrected keyframe trajectory's ATE must drop to at most half of the same
//    run with loop closing off;
//  - a sweep (never revisits): no loop may be accepted;
//  - relocalization through the place index after a jump back along the orbit (a kidnapped
//    camera).
#include <algorithm>
#include <cstdio>
#include <map>
#include <string>

#include <gtest/gtest.h>

#include "system_helpers.h"

namespace orbeez::orb::test {
namespace {

constexpr std::size_t kOrbitFrames = 150;  // one lap
constexpr std::size_t kRevisitFrames = 45; // fed again after the lap: the revisit
constexpr int kWidth = 320, kHeight = 240;

const CachedDataset& orbit() {
  static const CachedDataset cached(*open_synthetic(sdk::SensorType::rgbd, kOrbitFrames, "orbit", kWidth, kHeight), true);
  return cached;
}
const CachedDataset& sweep() {
  static const CachedDataset cached(*open_synthetic(sdk::SensorType::rgbd, 100, "sweep", kWidth, kHeight), true);
  return cached;
}

// A source sequence, then its first `revisit` frames again (new indices and timestamps, same
// images and ground truth), seen through a camera whose focal length is off by `focal_error`.
class DriftedLoop final : public Dataset {
 public:
  DriftedLoop(const Dataset& source, std::size_t revisit, double focal_error, bool depth)
      : source_(source), revisit_(revisit), depth_(depth && source.has_depth()), camera_(source.camera()) {
    camera_.fx *= 1.0 + focal_error;
    camera_.fy *= 1.0 + focal_error;
    for (std::size_t i = 0; i < size(); ++i) {
      const LoadedFrame f = load(i);
      if (f.T_world_cam_gt) ground_truth_.push_back({f.timestamp, *f.T_world_cam_gt});
    }
  }
  std::string name() const override { return source_.name() + "+revisit"; }
  const sdk::Camera& camera() const override { return camera_; }
  std::size_t size() const override { return source_.size() + revisit_; }
  bool has_depth() const override { return depth_; }
  double timestamp(std::size_t i) const override { return source_.timestamp(0) + static_cast<double>(i) / frame_rate(); }
  LoadedFrame load(std::size_t i) const override {
    LoadedFrame f = source_.load(i < source_.size() ? i : i - source_.size() + 1);
    f.index = i;
    f.timestamp = timestamp(i);
    if (!depth_) f.depth = sdk::DepthImage();
    return f;
  }
  const Trajectory& ground_truth() const override { return ground_truth_; }
  double frame_rate() const override { return source_.frame_rate(); }

 private:
  const Dataset& source_;
  std::size_t revisit_;
  bool depth_;
  sdk::Camera camera_;
  Trajectory ground_truth_;
};

// Keyframe poses after every correction (what the maps hold at the end of the run).
Trajectory corrected_keyframes(const RunLog& log) {
  std::map<std::uint64_t, sdk::SE3> pose;
  std::map<std::uint64_t, double> stamp;
  for (const auto& kf : log.keyframes) {
    pose[kf->id] = kf->T_world_cam;
    stamp[kf->id] = kf->timestamp;
  }
  for (const auto& c : log.corrections) pose[c.keyframe_id] = c.T_world_cam;
  Trajectory t;
  for (const auto& [id, T] : pose) t.push_back({stamp[id], T});
  return t;
}

int count_lines(const TestHost& host, const std::string& needle) {
  return static_cast<int>(std::count_if(host.lines.begin(), host.lines.end(),
                                        [&](const std::string& l) { return l.find(needle) != std::string::npos; }));
}

struct LoopRun {
  double ate_frames = 0, ate_keyframes = 0;
  int loops = 0;
  std::size_t ok_frames = 0;
  std::vector<std::string> loop_lines;
};

LoopRun run(const Dataset& dataset, bool loop_closing, Alignment alignment, const std::string& sensor) {
  TestHost host;
  auto fe = make_frontend(host, {{"sensor", sensor}, {"features", "600"}, {"loop_closing", loop_closing ? "true" : "false"},
                                 {"final_ba_seconds", "0"}});
  EXPECT_TRUE(fe);
  LoopRun r;
  if (!fe) return r;
  const RunLog log = run_sequential(*fe, dataset, dataset.size());
  r.ok_frames = log.ok_frames();
  r.ate_frames = compute_ate(log.trajectory, dataset.ground_truth(), alignment, 1e-3).translation.rmse;
  r.ate_keyframes = compute_ate(corrected_keyframes(log), dataset.ground_truth(), alignment, 1e-3).translation.rmse;
  for (const std::string& l : host.lines)
    if (l.find("loop closed") != std::string::npos) r.loop_lines.push_back(l);
  r.loops = static_cast<int>(r.loop_lines.size());
  EXPECT_EQ(count_lines(host, "did not converge"), 0);
  return r;
}

TEST(OrbLoopSystem, RgbdOrbitWithDriftIsClosedAndAteHalves) {
  const DriftedLoop dataset(orbit(), kRevisitFrames, 0.02, true);
  const LoopRun off = run(dataset, false, Alignment::se3, "rgbd");
  const LoopRun on = run(dataset, true, Alignment::se3, "rgbd");
  std::printf("RGB-D orbit, focal +2%%: keyframe ATE off %.4f m, on %.4f m (frames: %.4f / %.4f), loops %d\n",
              off.ate_keyframes, on.ate_keyframes, off.ate_frames, on.ate_frames, on.loops);
  for (const std::string& l : on.loop_lines) std::printf("  %s\n", l.c_str());
  EXPECT_EQ(off.loops, 0);
  EXPECT_EQ(off.ok_frames, dataset.size());
  EXPECT_EQ(on.ok_frames, dataset.size());
  EXPECT_GT(off.ate_keyframes, 0.02) << "the injected drift must be visible";
  ASSERT_GE(on.loops, 1) << "the revisit is detected";
  EXPECT_LE(on.ate_keyframes, 0.5 * off.ate_keyframes);
  // The loop is closed at the revisit: a keyframe after the lap against one from its start.
  const std::string& first = on.loop_lines.front();
  unsigned q_kf = 0, q_frame = 0, l_kf = 0, l_frame = 0;
  ASSERT_EQ(std::sscanf(first.c_str() + first.find("keyframe"), "keyframe %u (frame %u) <-> keyframe %u (frame %u)", &q_kf,
                        &q_frame, &l_kf, &l_frame),
            4)
      << first;
  EXPECT_GE(q_frame, kOrbitFrames - 5) << first;
  // The revisit frame q_frame shows source frame q_frame - kOrbitFrames + 1; the loop keyframe is near it.
  EXPECT_LE(l_frame, kRevisitFrames + 10) << first;
}

TEST(OrbLoopSystem, NoLoopOnTheSweep) {
  const DriftedLoop dataset(sweep(), 0, 0.02, true);
  const LoopRun on = run(dataset, true, Alignment::se3, "rgbd");
  for (const std::string& l : on.loop_lines) std::printf("  false loop: %s\n", l.c_str());
  EXPECT_EQ(on.loops, 0) << "no loop on a path that never revisits";
  EXPECT_EQ(on.ok_frames, dataset.size());
}

// Relocalization queries the place index: after 80 frames of the orbit the camera "jumps" back
// to frames 25..40 (a kidnapped camera). Tracking must report the loss, then recover the pose
// from the index's candidates by PnP. The recovered pose of an image must agree with the pose
// the same image was tracked at on the first pass (the map's own frame: at 320x240 the
// front end drifts by centimetres against the ground truth over 80 frames, so the first pass,
// not the ground truth, is the reference for where the map puts that image).
TEST(OrbLoopSystem, RelocalizationThroughThePlaceIndexAfterAJump) {
  const CachedDataset& source = orbit();
  std::vector<std::size_t> order;
  for (std::size_t i = 0; i < 80; ++i) order.push_back(i);
  for (std::size_t i = 25; i <= 40; ++i) order.push_back(i);
  TestHost host;
  auto fe = make_frontend(host, {{"sensor", "rgbd"}, {"features", "600"}, {"final_ba_seconds", "0"}});
  ASSERT_TRUE(fe);
  std::map<std::size_t, sdk::SE3> first_pass;
  int lost = 0, recovered = 0, wrong = 0;
  bool after_jump_lost = false;
  for (std::size_t k = 0; k < order.size(); ++k) {
    LoadedFrame f = source.load(order[k]);
    f.index = k;
    f.timestamp = source.timestamp(0) + static_cast<double>(k) / source.frame_rate();
    sdk::TrackingResult result;
    ASSERT_TRUE(fe->track(f.as_frame(source.camera()), sdk::TrackContext{}, result).is_ok());
    for (int round = 0; round < 100; ++round) {
      sdk::FrontendOutput out;
      bool did_work = false;
      ASSERT_TRUE(fe->background_step(out, did_work).is_ok());
      if (!did_work) break;
    }
    if (k < 80) {
      if (result.state == sdk::TrackingState::ok && result.has_pose) first_pass[order[k]] = result.T_world_cam;
      continue;
    }
    if (result.state == sdk::TrackingState::lost) {
      ++lost;
      after_jump_lost = true;
      continue;
    }
    if (result.state != sdk::TrackingState::ok || !after_jump_lost || !first_pass.count(order[k])) continue;
    const sdk::SE3 error = first_pass[order[k]].inverse() * result.T_world_cam;
    const double dt = error.translation().norm(), dr = sdk::rotation_angle(error.rotation()) * 180 / M_PI;
    // The relocalized frame itself and the next two (tracked from it) are checked; later frames
    // only need to keep tracking (they drift on as any tracked frame does here).
    const bool checked = recovered + wrong < 3;
    const bool good = dt < 0.08 && dr < 3.0;  // a wrong place is metres / tens of degrees off
    std::printf("frame %zu (image %zu): %.3f m, %.2f deg from its first-pass pose\n", k, order[k], dt, dr);
    if (checked && !good) ++wrong;
    else ++recovered;
  }
  sdk::FrontendOutput out;
  ASSERT_TRUE(fe->finish(out).is_ok());
  EXPECT_GE(lost, 1) << "the jump is detected as a loss";
  EXPECT_GE(recovered, 10) << "relocalized and tracked on after the jump";
  EXPECT_EQ(wrong, 0) << "the relocalized pose (and the two after) within 8 cm / 3 deg of the first pass";
}

}  // namespace
}  // namespace orbeez::orb::test
