// Loop closing through the plugin's entry points on the framework's synthetic room, with exact
// ground truth. Every test runs in one process (one ctest entry, see cmake/loop.cmake) so the
// two renderings, the slow part, are made once:
//  - an orbit (returns exactly to its start; 150 frames at 10 fps: one lap of ~6.7 m, 2.4 deg and
//    ~4.5 cm per frame, wide enough for monocular parallax) run a little past its start, with an
//    injected drift. RGB-D: the frames carry Gaussian image noise (8 grey levels), so tracking
//    random-walks (~20 cm over the lap, SE3-aligned). Monocular (clean frames): the front end is
//    given a focal length 2% too long, so rotations are under-estimated and the scale drifts
//    (~16% over the lap). With loop closing on, the revisit is detected and the corrected keyframe
//    trajectory's ATE must drop to at most half of the same run with loop closing off (RGB-D: SE3
//    verification and pose graph; monocular: Sim3, so the scale drift is corrected). A focal error
//    is no good drift for RGB-D: it also warps the depth back-projection, which no loop can undo
//    (measured: 9.3 -> 4.4 cm, a ratio that hangs on how well the tracker does otherwise);
//  - a sweep (never revisits): no loop may be accepted, RGB-D and monocular;
//  - relocalization through the place index after a jump back along the orbit (a kidnapped
//    camera);
//  - the global BA after a loop solves with the map unlocked (a frame is tracked meanwhile) and a
//    stop request (the host's shutdown) ends it at once, and finish() after it returns promptly;
//  - keyframes tracking makes while that global BA solves follow its correction (spanning tree):
//    they end as close to the ground truth as the keyframes the BA held.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <future>
#include <functional>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "dataset_options.h"
#include "system_helpers.h"

namespace orbeez::orb::test {
namespace {

constexpr std::size_t kOrbitFrames = 150;  // one lap
constexpr double kOrbitFps = 10;           // sets the lap's length (the generator walks at 0.45 m/s)
constexpr std::size_t kRgbdRevisit = 30;   // frames fed again after the lap (the revisit)
constexpr std::size_t kMonoRevisit = 20;
constexpr double kRgbdNoise = 8;           // grey levels (std-dev) of the RGB-D orbit's image noise
constexpr int kWidth = 320, kHeight = 240;

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// The orbit rendered clean (monocular: the focal error is its drift) or with image noise
// (RGB-D: the tracker's own drift under sensor noise, which a loop removes; monocular does not
// track through that noise at 320x240).
CachedDataset render_orbit(double noise_px) {
  const auto t0 = std::chrono::steady_clock::now();
  DatasetOptions o = orbeez::test::synthetic_rgbd(SyntheticOptions{}.seed, kOrbitFrames, kWidth, kHeight);
  o.synthetic.fps = kOrbitFps;
  o.synthetic.path = "orbit";
  o.synthetic.noise_px = noise_px;
  CachedDataset d(*open_dataset(o), true);
  std::printf("orbit (noise %.0f) rendered in %.1f s\n", noise_px, seconds_since(t0));
  return d;
}
const CachedDataset& orbit() {
  static const CachedDataset cached = render_orbit(0.0);
  return cached;
}
const CachedDataset& noisy_orbit() {
  static const CachedDataset cached = render_orbit(kRgbdNoise);
  return cached;
}
const CachedDataset& sweep() {
  static const CachedDataset cached = [] {
    const auto t0 = std::chrono::steady_clock::now();
    CachedDataset d(*open_synthetic(sdk::SensorType::rgbd, 100, "sweep", kWidth, kHeight), true);
    std::printf("sweep rendered in %.1f s\n", seconds_since(t0));
    return d;
  }();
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
  std::size_t ok_frames = 0, keyframes = 0;
  std::vector<std::string> loop_lines;
  double seconds = 0;
};

LoopRun run(const Dataset& dataset, bool loop_closing, Alignment alignment, const std::string& sensor,
            const std::string& features) {
  const auto t0 = std::chrono::steady_clock::now();
  TestHost host;
  auto fe = make_frontend(host, {{"sensor", sensor}, {"features", features}, {"loop_closing", loop_closing ? "true" : "false"},
                                 {"final_ba_seconds", "0"}});
  EXPECT_TRUE(fe);
  LoopRun r;
  if (!fe) return r;
  const RunLog log = run_sequential(*fe, dataset, dataset.size());
  r.ok_frames = log.ok_frames();
  r.keyframes = log.keyframes.size();
  if (log.trajectory.size() < 3 || log.keyframes.size() < 3) {
    ADD_FAILURE() << sensor << ": too little tracked (" << log.trajectory.size() << " frames)";
    return r;
  }
  r.ate_frames = compute_ate(log.trajectory, dataset.ground_truth(), alignment, 1e-3).translation.rmse;
  r.ate_keyframes = compute_ate(corrected_keyframes(log), dataset.ground_truth(), alignment, 1e-3).translation.rmse;
  for (const std::string& l : host.lines)
    if (l.find("loop closed") != std::string::npos) r.loop_lines.push_back(l);
  r.loops = static_cast<int>(r.loop_lines.size());
  EXPECT_EQ(count_lines(host, "did not converge"), 0);
  r.seconds = seconds_since(t0);
  return r;
}

struct LoopLine {
  unsigned query_kf = 0, query_frame = 0, loop_kf = 0, loop_frame = 0;
  double scale = 0;
};

// "loop closed: keyframe Q (frame F) <-> keyframe L (frame G), N matches, scale S, ..."
bool parse_loop_line(const std::string& line, LoopLine& out) {
  const std::size_t at = line.find("keyframe");
  const std::size_t sc = line.find("scale ");
  if (at == std::string::npos || sc == std::string::npos) return false;
  return std::sscanf(line.c_str() + at, "keyframe %u (frame %u) <-> keyframe %u (frame %u)", &out.query_kf,
                     &out.query_frame, &out.loop_kf, &out.loop_frame) == 4 &&
         std::sscanf(line.c_str() + sc, "scale %lf", &out.scale) == 1;
}

void print(const char* what, const LoopRun& off, const LoopRun& on) {
  std::printf("%s: keyframe ATE off %.4f m, on %.4f m (frames: %.4f / %.4f), loops %d, tracked %zu / %zu, "
              "keyframes %zu / %zu, %.1f s + %.1f s\n",
              what, off.ate_keyframes, on.ate_keyframes, off.ate_frames, on.ate_frames, on.loops, off.ok_frames,
              on.ok_frames, off.keyframes, on.keyframes, off.seconds, on.seconds);
  for (const std::string& l : on.loop_lines) std::printf("  %s\n", l.c_str());
}

TEST(OrbLoopSystem, RgbdOrbitWithDriftIsClosedAndAteHalves) {
  const DriftedLoop dataset(noisy_orbit(), kRgbdRevisit, 0.0, true);
  const LoopRun off = run(dataset, false, Alignment::se3, "rgbd", "600");
  const LoopRun on = run(dataset, true, Alignment::se3, "rgbd", "600");
  print("RGB-D orbit, image noise 8", off, on);
  EXPECT_EQ(off.loops, 0);
  EXPECT_EQ(off.ok_frames, dataset.size());
  EXPECT_EQ(on.ok_frames, dataset.size());
  EXPECT_GT(off.ate_keyframes, 0.05) << "the drift the noise causes must be visible";
  ASSERT_GE(on.loops, 1) << "the revisit is detected";
  EXPECT_LE(on.ate_keyframes, 0.5 * off.ate_keyframes);
  // The loop is closed at the revisit: a keyframe at the lap's end or after it against one from
  // its start (the revisit frame F shows source frame F - kOrbitFrames + 1).
  LoopLine first;
  ASSERT_TRUE(parse_loop_line(on.loop_lines.front(), first)) << on.loop_lines.front();
  EXPECT_GE(first.query_frame, kOrbitFrames - 5) << on.loop_lines.front();
  EXPECT_LE(first.loop_frame, kRgbdRevisit + 10) << on.loop_lines.front();
  EXPECT_EQ(first.scale, 1.0) << "RGB-D loops are rigid (SE3)";
}

// Monocular: the same orbit without depth. Verification estimates a Sim3 and the pose graph frees
// every keyframe's scale, so the scale drift the focal error causes over the lap is corrected.
TEST(OrbLoopSystem, MonocularOrbitWithDriftIsClosedBySim3AndAteHalves) {
  const DriftedLoop dataset(orbit(), kMonoRevisit, 0.02, false);
  const LoopRun off = run(dataset, false, Alignment::sim3, "monocular", "400");
  const LoopRun on = run(dataset, true, Alignment::sim3, "monocular", "400");
  print("monocular orbit, focal +2%", off, on);
  EXPECT_EQ(off.loops, 0);
  // Two frames initialize (the two-view reference and the first tracked frame).
  EXPECT_GE(off.ok_frames, dataset.size() - 5);
  EXPECT_GE(on.ok_frames, dataset.size() - 5);
  EXPECT_GT(off.ate_keyframes, 0.03) << "the injected drift must be visible (Sim3-aligned)";
  ASSERT_GE(on.loops, 1) << "the revisit is detected";
  EXPECT_LE(on.ate_keyframes, 0.5 * off.ate_keyframes);
  LoopLine first;
  ASSERT_TRUE(parse_loop_line(on.loop_lines.front(), first)) << on.loop_lines.front();
  EXPECT_GE(first.query_frame, kOrbitFrames - 5) << on.loop_lines.front();
  EXPECT_LE(first.loop_frame, kMonoRevisit + 10) << on.loop_lines.front();
  // The scale drift is there (the loop's similarity is far from 1) and was the loop's to fix.
  EXPECT_GT(std::abs(std::log(first.scale)), std::log(1.05)) << on.loop_lines.front();
}

TEST(OrbLoopSystem, NoLoopOnTheSweep) {
  const DriftedLoop rgbd(sweep(), 0, 0.02, true);
  const LoopRun r = run(rgbd, true, Alignment::se3, "rgbd", "600");
  for (const std::string& l : r.loop_lines) std::printf("  false RGB-D loop: %s\n", l.c_str());
  EXPECT_EQ(r.loops, 0) << "no loop on a path that never revisits";
  EXPECT_EQ(r.ok_frames, rgbd.size());
  const DriftedLoop mono(sweep(), 0, 0.02, false);
  const LoopRun m = run(mono, true, Alignment::sim3, "monocular", "400");
  for (const std::string& l : m.loop_lines) std::printf("  false monocular loop: %s\n", l.c_str());
  std::printf("sweep: RGB-D %zu/%zu tracked, %zu keyframes, %.1f s; monocular %zu/%zu, %zu keyframes, %.1f s\n",
              r.ok_frames, rgbd.size(), r.keyframes, r.seconds, m.ok_frames, mono.size(), m.keyframes, m.seconds);
  EXPECT_EQ(m.loops, 0) << "no monocular loop on a path that never revisits";
  // Measured 91/100 tracked (initialization takes the first frames), 70 keyframes.
  EXPECT_GE(m.ok_frames, 0.8 * static_cast<double>(mono.size())) << "the monocular run must track to be a check";
  EXPECT_GE(m.keyframes, 30u);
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

// A host whose stop_requested() the test sets (the host's shutdown flag) and whose log lines go
// through a hook (called on the thread that logs: here the mapping side, inside background_step).
class HookHost final : public sdk::HostContext {
 public:
  void log(sdk::LogLevel, const std::string& message) noexcept override {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      lines.push_back(message);
    }
    if (hook) hook(message);
  }
  bool log_enabled(sdk::LogLevel level) const noexcept override { return level >= sdk::LogLevel::info; }
  int thread_budget() const noexcept override { return 1; }
  std::string output_dir() const override { return "/tmp"; }
  std::uint64_t seed() const noexcept override { return 0; }
  sdk::ComputeBackend* compute_backend() noexcept override { return nullptr; }
  sdk::Status render_map(const std::string&, const sdk::RenderRequest&, sdk::RenderResult&) override {
    return sdk::Status::not_found("no maps in this test");
  }
  bool stop_requested() const noexcept override { return stop.load(); }

  std::atomic<bool> stop{false};
  std::function<void(const std::string&)> hook;
  std::vector<std::string> lines;
  int count(const std::string& needle) {
    std::lock_guard<std::mutex> lock(mutex_);
    return static_cast<int>(std::count_if(lines.begin(), lines.end(),
                                          [&](const std::string& l) { return l.find(needle) != std::string::npos; }));
  }

 private:
  std::mutex mutex_;
};

// The global BA after a loop runs on the mapping side (background_step) with the map unlocked: a
// frame is tracked on another thread while it runs. Shutdown (stop_requested) then ends it at its
// next Ceres iteration, and finish() (whose final BA would take up to 60 s here) returns at once.
// Caps are 60 s, so only the stop can make either prompt.
TEST(OrbLoopSystem, GlobalBaLetsTrackingRunAndStopsAtShutdown) {
  const DriftedLoop dataset(noisy_orbit(), kRgbdRevisit, 0.0, true);
  HookHost host;
  FrontendPtr fe(static_cast<sdk::Frontend*>(orbeez_plugin_exports::create()));
  ASSERT_TRUE(fe->configure(make_params({{"sensor", "rgbd"}, {"features", "600"}, {"loop_closing", "true"},
                                         {"loop_global_ba_seconds", "60"}, {"final_ba_seconds", "60"}}),
                            host)
                  .is_ok());
  ASSERT_TRUE(fe->start().is_ok());

  std::size_t next = 0;  // next frame to track
  bool tracked_during_ba = false;
  sdk::TrackingState state_during_ba = sdk::TrackingState::not_initialized;
  std::chrono::steady_clock::time_point stop_time;
  host.hook = [&](const std::string& line) {
    if (line.find("global BA after the loop") == std::string::npos || host.stop.load()) return;
    // The mapping side is inside background_step, about to solve: track the next frame from
    // another thread, as the host's tracking thread would. If the BA held the map, this waits.
    const LoadedFrame f = dataset.load(next);
    auto tracked = std::async(std::launch::async, [&] {
      sdk::TrackingResult result;
      const bool ok = fe->track(f.as_frame(dataset.camera()), sdk::TrackContext{}, result).is_ok();
      state_during_ba = result.state;
      return ok;
    });
    tracked_during_ba = tracked.wait_for(std::chrono::seconds(20)) == std::future_status::ready && tracked.get();
    ++next;
    stop_time = std::chrono::steady_clock::now();
    host.stop = true;  // shutdown requested while the global BA is about to run
  };

  double background_after_stop = -1;
  while (next < dataset.size() && !host.stop.load()) {
    const LoadedFrame f = dataset.load(next++);
    sdk::TrackingResult result;
    ASSERT_TRUE(fe->track(f.as_frame(dataset.camera()), sdk::TrackContext{}, result).is_ok());
    for (int round = 0; round < 1000; ++round) {
      sdk::FrontendOutput out;
      bool did_work = false;
      ASSERT_TRUE(fe->background_step(out, did_work).is_ok());
      if (host.stop.load() && background_after_stop < 0) background_after_stop = seconds_since(stop_time);
      if (!did_work || host.stop.load()) break;
    }
  }
  ASSERT_TRUE(host.stop.load()) << "a loop was closed and its global BA started";
  EXPECT_TRUE(tracked_during_ba) << "tracking ran while the global BA solved";
  EXPECT_EQ(state_during_ba, sdk::TrackingState::ok);
  EXPECT_EQ(host.count("global BA cancelled"), 1);
  const auto t_finish = std::chrono::steady_clock::now();
  sdk::FrontendOutput out;
  EXPECT_TRUE(fe->finish(out).is_ok());
  const double finish_seconds = seconds_since(t_finish);
  std::printf("background_step returned %.3f s after the stop request, finish() took %.3f s\n", background_after_stop,
              finish_seconds);
  // Prompt: far below the 60 s caps (one Ceres iteration of this map takes milliseconds).
  EXPECT_GE(background_after_stop, 0);
  EXPECT_LT(background_after_stop, 5.0);
  EXPECT_LT(finish_seconds, 5.0);
  EXPECT_TRUE(fe->stop().is_ok());
}

// Frames tracked while the global BA after a loop solves: the hook (the mapping side, map
// unlocked, about to solve) tracks the next `frames_during` frames on another thread, as the
// host's tracking thread would meanwhile; tracking makes keyframes there (queued for the mapper,
// already in the map) against the poses before the BA. Afterwards every frame runs sequentially.
// Poses are what the maps hold: each keyframe as published, then its corrections.
struct DuringBaRun {
  LoopRun run;
  std::vector<std::uint64_t> during;  // keyframes made while the global BA solved
  int followed = -1;                  // "N keyframes made during it followed their spanning-tree parent"
  // The global BA's own step (maps' poses just before it was applied -> just after):
  double held_shift = 0;    // mean centre shift of the keyframes it held
  double during_shift = 0;  // mean centre shift of those made during it
  // Median reprojection error (px) of the keyframes' published observations of the landmarks the
  // BA held into those points, as the maps hold both right after the BA, for the keyframes made
  // during it and the held ones: a keyframe left at its pose before the BA no longer fits the
  // points the BA moved.
  double during_reprojection = 0, held_reprojection = 0;
  // At the end of the run (SE3-aligned keyframe trajectory): mean centre error of those made
  // during it, of the ones it held.
  double during_error = 0, held_error = 0;
};

DuringBaRun run_tracking_during_global_ba(const Dataset& dataset, std::size_t frames_during) {
  const auto t0 = std::chrono::steady_clock::now();
  DuringBaRun out;
  HookHost host;
  FrontendPtr fe(static_cast<sdk::Frontend*>(orbeez_plugin_exports::create()));
  EXPECT_TRUE(fe->configure(make_params({{"sensor", "rgbd"}, {"features", "600"}, {"loop_closing", "true"},
                                         {"loop_global_ba_seconds", "30"}, {"final_ba_seconds", "0"}}),
                            host)
                  .is_ok());
  EXPECT_TRUE(fe->start().is_ok());
  RunLog log;
  std::map<std::uint64_t, sdk::SE3> pose, created, before_ba, after_ba;
  std::map<std::uint64_t, double> stamp;
  std::map<std::uint64_t, Eigen::Vector3d> points, after_ba_points;
  std::size_t held_points = 0;  // landmarks emitted when the BA started (ids 0 .. held_points - 1: RGB-D emits them all)
  auto take = [&](const sdk::FrontendOutput& o) {
    for (const auto& p : o.sparse_points) points[p.landmark_id] = p.position_world;
    for (const auto& k : o.keyframes) {
      log.keyframes.push_back(k);
      pose[k->id] = created[k->id] = k->T_world_cam;
      stamp[k->id] = k->timestamp;
    }
    for (const auto& c : o.corrections) {
      log.corrections.push_back(c);
      pose[c.keyframe_id] = c.T_world_cam;
    }
  };
  std::size_t next = 0;
  bool failed = false;
  auto track_next = [&](bool during) {
    const LoadedFrame f = dataset.load(next++);
    sdk::TrackingResult result;
    if (!fe->track(f.as_frame(dataset.camera()), sdk::TrackContext{}, result).is_ok()) failed = true;
    if (result.state == sdk::TrackingState::ok && result.has_pose) log.trajectory.push_back({f.timestamp, result.T_world_cam});
    take(result.output);
    if (during)
      for (const auto& k : result.output.keyframes) out.during.push_back(k->id);
  };
  bool hooked = false;
  host.hook = [&](const std::string& line) {
    const std::size_t applied = line.find("global BA applied after");
    int n = 0;
    if (applied != std::string::npos && out.followed < 0 &&
        std::sscanf(line.c_str() + applied, "global BA applied after %*f ms; %d keyframes made during it", &n) == 1)
      out.followed = n;
    if (hooked || line.find("global BA after the loop") == std::string::npos) return;
    hooked = true;
    held_points = points.size();
    auto tracked = std::async(std::launch::async, [&] {
      for (std::size_t k = 0; k < frames_during && next < dataset.size(); ++k) track_next(true);
    });
    tracked.wait();
  };
  while (next < dataset.size() && !failed) {
    track_next(false);
    for (int round = 0; round < 1000; ++round) {
      sdk::FrontendOutput o;
      bool did_work = false;
      EXPECT_TRUE(fe->background_step(o, did_work).is_ok());
      const bool applying = out.followed >= 0 && after_ba.empty();
      // The corrections before the BA's (the local BA's and the pose graph's) come in the same
      // output, each block in ascending keyframe id (OrbSystem::background_step; the BA's ends
      // with the keyframes it carried along, made after every one it held): the last block is the
      // BA's, what precedes it the state the keyframes made during it were tracked against.
      if (applying) {
        std::size_t last_block = 0;
        for (std::size_t i = 1; i < o.corrections.size(); ++i)
          if (o.corrections[i].keyframe_id <= o.corrections[i - 1].keyframe_id) last_block = i;
        before_ba = pose;
        for (std::size_t i = 0; i < last_block; ++i) before_ba[o.corrections[i].keyframe_id] = o.corrections[i].T_world_cam;
      }
      take(o);
      if (applying) {
        after_ba = pose;
        after_ba_points = points;
      }
      if (!did_work) break;
    }
  }
  EXPECT_FALSE(failed);
  sdk::FrontendOutput o;
  EXPECT_TRUE(fe->finish(o).is_ok());
  take(o);
  EXPECT_TRUE(fe->stop().is_ok());
  out.run.ok_frames = log.ok_frames();
  out.run.keyframes = log.keyframes.size();
  out.run.loops = host.count("loop closed");
  out.run.seconds = seconds_since(t0);
  if (log.keyframes.size() < 3 || out.during.empty() || after_ba.empty()) return out;
  const AteResult ate = compute_ate(corrected_keyframes(log), dataset.ground_truth(), Alignment::se3, 1e-3);
  out.run.ate_keyframes = ate.translation.rmse;
  out.run.ate_frames = compute_ate(log.trajectory, dataset.ground_truth(), Alignment::se3, 1e-3).translation.rmse;
  auto is_during = [&](std::uint64_t id) { return std::find(out.during.begin(), out.during.end(), id) != out.during.end(); };
  // The BA's step, and how well keyframes and points fit each other right after it.
  std::map<std::uint64_t, sdk::KeyframePtr> keyframe;
  for (const auto& k : log.keyframes) keyframe[k->id] = k;
  std::vector<double> during_px, held_px;
  std::size_t n_held = 0, n_during = 0;
  for (const auto& [id, T] : after_ba) {
    const bool during = is_during(id);
    if (!during && id >= out.during.front()) continue;
    std::vector<double>& px = during ? during_px : held_px;
    const sdk::Keyframe& kf = *keyframe[id];
    const sdk::SE3 T_cam_world = T.inverse();
    for (const sdk::Observation& ob : kf.observations) {
      // The landmarks the BA held, not the ones these keyframes made from depth (which moved
      // with them, or not, alike).
      if (ob.landmark_id >= held_points) continue;
      auto it = after_ba_points.find(ob.landmark_id);
      if (it == after_ba_points.end()) continue;
      const Eigen::Vector3d pc = T_cam_world * it->second;
      if (!(pc.z() > 0)) continue;
      const Eigen::Vector2d uv(kf.camera.fx * pc.x() / pc.z() + kf.camera.cx, kf.camera.fy * pc.y() / pc.z() + kf.camera.cy);
      px.push_back((uv - ob.pixel.cast<double>()).norm());
    }
    if (!before_ba.count(id)) continue;
    const double shift = (T.translation() - before_ba[id].translation()).norm();
    if (during) {
      out.during_shift += shift;
      ++n_during;
    } else {
      out.held_shift += shift;
      ++n_held;
    }
  }
  if (n_held) out.held_shift /= static_cast<double>(n_held);
  if (n_during) out.during_shift /= static_cast<double>(n_during);
  auto median = [](std::vector<double> v) {
    if (v.empty()) return -1.0;
    std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  out.during_reprojection = median(during_px);
  out.held_reprojection = median(held_px);
  // The end of the run against the ground truth.
  n_held = n_during = 0;
  for (const auto& [id, T] : pose) {
    const StampedPose* truth = nullptr;
    for (const StampedPose& g : dataset.ground_truth())
      if (std::abs(g.timestamp - stamp[id]) < 1e-6) truth = &g;
    if (truth == nullptr) continue;
    const double e = (ate.alignment.apply(T.translation()) - truth->T_world_cam.translation()).norm();
    if (is_during(id)) {
      out.during_error += e;
      ++n_during;
    } else if (id < out.during.front()) {
      out.held_error += e;
      ++n_held;
    }
  }
  if (n_during) out.during_error /= static_cast<double>(n_during);
  if (n_held) out.held_error /= static_cast<double>(n_held);
  return out;
}

// The RGB-D orbit of RgbdOrbitWithDriftIsClosedAndAteHalves fed 60 frames past its start, with 30
// frames tracked while the global BA after the loop solves. The keyframes made then were placed
// against the poses the pose graph left; the BA moves the map under them, and its correction must
// reach them through the spanning tree (LocalMapper::propagate_global_correction): their
// position relative to the trajectory before them must not jump by the BA's step.
TEST(OrbLoopSystem, KeyframesTrackedDuringTheGlobalBaFollowItsCorrection) {
  const DriftedLoop dataset(noisy_orbit(), 2 * kRgbdRevisit, 0.0, true);
  const DuringBaRun r = run_tracking_during_global_ba(dataset, kRgbdRevisit);
  std::printf("RGB-D orbit, 30 frames tracked during the global BA: %zu keyframes made then (%d followed); the BA "
              "moved the keyframes it held by %.4f m, those made during it by %.4f m; right after it their observations "
              "reproject into the points at %.2f px (median) vs %.2f px for the held ones; at the end their error "
              "%.4f m vs %.4f m of the held ones, keyframe ATE %.4f m (frames %.4f), loops %d, tracked %zu / %zu, %.1f s\n",
              r.during.size(), r.followed, r.held_shift, r.during_shift, r.during_reprojection, r.held_reprojection,
              r.during_error, r.held_error, r.run.ate_keyframes, r.run.ate_frames, r.run.loops, r.run.ok_frames,
              dataset.size(), r.run.seconds);
  ASSERT_GE(r.run.loops, 1);
  EXPECT_EQ(r.run.ok_frames, dataset.size());
  ASSERT_GE(r.during.size(), 1u) << "tracking made keyframes while the BA solved";
  EXPECT_EQ(r.followed, static_cast<int>(r.during.size()));
  // Measured (deterministic here): the BA moved the held keyframes 7.7 cm, the ones made during it
  // 3.8 cm with them (0 when they are left behind); their observations then reproject at 1.75 px
  // (2.22 px left behind; held keyframes 1.16 px). Later local BAs pull stale keyframes in too,
  // so the end-of-run ATE does not tell the two apart (2.85 / 2.51 cm, single runs).
  EXPECT_GT(r.held_shift, 0.01) << "the BA must move the map for this to be a check";
  EXPECT_GT(r.during_shift, 0.25 * r.held_shift) << "the keyframes made during the BA moved with it";
  EXPECT_LT(r.during_reprojection, 3.0);
}

}  // namespace
}  // namespace orbeez::orb::test
