// The tracking + local mapping system on the framework's synthetic room (exact poses and depth):
// RGB-D and monocular tracking accuracy, keyframes and their observations, BA corrections,
// sparse points, determinism and bad input, all through the plugin's guarded entry points.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <set>
#include <vector>

#include <Eigen/Geometry>

#include <gtest/gtest.h>

#include "system_helpers.h"

namespace orbeez::orb::test {
namespace {

using sdk::TrackingState;

double ate_rmse(const RunLog& log, const Dataset& dataset, Alignment alignment) {
  return compute_ate(log.trajectory, dataset.ground_truth(), alignment, 1e-3).translation.rmse;
}


// One rendering of the synthetic "sweep" path (an open hand-held path through the textured room)
// for every test: RGB-D frames, and the first `frames` of them with or without depth.
constexpr std::size_t kSweepFrames = 90;
const CachedDataset& sweep() {
  static const CachedDataset cached(*open_synthetic(sdk::SensorType::rgbd, kSweepFrames, "sweep"), true);
  return cached;
}
std::unique_ptr<Dataset> sweep_slice(std::size_t frames, bool depth) {
  return std::make_unique<CachedDataset>(sweep(), depth, frames);
}

TEST(OrbSystemSynthetic, RgbdTracksEveryFrameWithSmallError) {
  auto dataset = sweep_slice(90, true);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *dataset, dataset->size());
  ASSERT_EQ(log.states.size(), dataset->size());
  EXPECT_EQ(log.first_ok, 0) << "RGB-D initializes on the first frame";
  EXPECT_EQ(log.ok_frames(), dataset->size()) << "every frame tracked";
  const double ate = ate_rmse(log, *dataset, Alignment::se3);
  // Exact depth and rendering: the error is sub-centimetre (pixel quantization of the features).
  // Handing every pose-optimization outlier (mostly mismatches on the room's repeated texture)
  // to the new keyframe made it 1.77 cm; only image-consistent ones go now (README "Results").
  EXPECT_LT(ate, 0.01) << "ATE RMSE " << ate << " m";
  // Relative rotations at their true size (7-Scenes came out at 0.85 of its ground truth; README
  // "Known limits": its colour focal length, not the tracker). 10 frames here turn ~10 degrees.
  const double rotation_ratio = median_rotation_ratio(log.trajectory, dataset->ground_truth(), 10);
  EXPECT_NEAR(rotation_ratio, 1.0, 0.01) << "median rotation ratio over 10-frame gaps";
  std::printf("sweep 640x480 RGB-D, %zu frames: SE3 ATE %.2f cm, %zu keyframes, rotation ratio %.4f\n",
              dataset->size(), 100 * ate, log.keyframes.size(), rotation_ratio);
  // No alignment at all: the first frame is the world origin only up to the ground truth's own
  // first pose, so compare relative to it instead: the frame-0 pose is identity.
  EXPECT_LT(log.trajectory.front().T_world_cam.translation().norm(), 1e-12);
}

// Exact depth agrees with the exact images: the dense terms (depth_alignment_neighbors), pairwise
// or frame-to-model (depth_alignment_model), must not pull the poses anywhere, and every keyframe
// after the first gets its terms.
void expect_dense_terms_stay_exact(bool model) {
  auto dataset = sweep_slice(90, true);
  TestHost host;
  auto fe = make_frontend(host, {{"depth_alignment_neighbors", "3"},
                                 {"depth_alignment_weight", "100"},
                                 {"depth_alignment_model", model ? "true" : "false"}});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *dataset, dataset->size());
  EXPECT_EQ(log.ok_frames(), dataset->size()) << "every frame tracked";
  const double ate = ate_rmse(log, *dataset, Alignment::se3);
  EXPECT_LT(ate, 0.01) << "ATE RMSE " << ate << " m";
  const double rotation_ratio = median_rotation_ratio(log.trajectory, dataset->ground_truth(), 10);
  EXPECT_NEAR(rotation_ratio, 1.0, 0.01) << "median rotation ratio over 10-frame gaps";
  sdk::FrontendStats stats;
  ASSERT_TRUE(fe->stats(stats).is_ok());
  const double edges = stat_value(stats, "depth_alignment_edges");
  const double tried = stat_value(stats, "depth_alignment_tried");
  EXPECT_GE(edges, static_cast<double>(log.keyframes.size()) - 1.0) << "as many terms as keyframes after the first, or more";
  // Pairwise: one alignment per partner; frame-to-model: one per keyframe, shared by its partners.
  if (model) EXPECT_EQ(tried, static_cast<double>(log.keyframes.size()) - 1.0);
  else EXPECT_EQ(tried, edges);
  EXPECT_EQ(stat_value(stats, "depth_alignment_refused"), 0.0) << "exact depth of a textured room";
  EXPECT_GE(stat_value(stats, "depth_alignment_ba_terms"), edges) << "every term reached a BA";
  std::printf("sweep RGB-D + dense depth terms%s: SE3 ATE %.2f cm, %zu keyframes, %.0f alignments, %.0f terms, "
              "rotation ratio %.4f\n",
              model ? " (frame-to-model)" : "", 100 * ate, log.keyframes.size(), tried, edges, rotation_ratio);
}

TEST(OrbSystemSynthetic, RgbdWithDenseDepthTermsStaysExact) { expect_dense_terms_stay_exact(false); }

TEST(OrbSystemSynthetic, RgbdWithFrameToModelDepthTermsStaysExact) { expect_dense_terms_stay_exact(true); }

// Regression guard for the low-resolution RGB-D case (README "Results"): the first 100 frames of
// the README demo's orbit (seed 7, 240 frames, 320x240). When keyframes took over every
// pose-optimization outlier (12be517), ~25% of the matches at this resolution - nearly all image
// mismatches on the repeated texture, consistent at the true pose for < 5% of them - became
// keyframe observations: SE3 ATE 9.8 cm, Sim3 4.3 cm, scale 0.83 on these frames (3.1 cm / 2.2 cm
// / 0.95 before it; 3.3 cm / 1.3 cm / 0.93 with the image-consistency gate and ratio 0.9).
TEST(OrbSystemSynthetic, RgbdOrbitAtLowResolutionKeepsItsScale) {
  const auto orbit = open_synthetic(sdk::SensorType::rgbd, 240, "orbit", 320, 240);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  constexpr std::size_t kFrames = 100;
  const RunLog log = run_sequential(*fe, *orbit, kFrames);
  EXPECT_EQ(log.ok_frames(), kFrames) << "every frame tracked";
  const double se3 = ate_rmse(log, *orbit, Alignment::se3);
  const AteResult sim3 = compute_ate(log.trajectory, orbit->ground_truth(), Alignment::sim3, 1e-3);
  EXPECT_LT(se3, 0.045) << "SE3 ATE RMSE " << se3 << " m";
  EXPECT_LT(sim3.translation.rmse, 0.02) << "Sim3 ATE RMSE " << sim3.translation.rmse << " m";
  // Exact depth fixes the scale; an estimate too large by > 10% is inconsistent geometry.
  EXPECT_NEAR(sim3.alignment.scale, 1.0, 0.1) << "Sim3 scale " << sim3.alignment.scale;
  std::printf("orbit 320x240, %zu frames: SE3 ATE %.2f cm, Sim3 ATE %.2f cm, scale %.3f, %zu keyframes\n", kFrames,
              100 * se3, 100 * sim3.translation.rmse, sim3.alignment.scale, log.keyframes.size());
}

TEST(OrbSystemSynthetic, KeyframesCarryObservationsAndIncreasingIds) {
  auto dataset = sweep_slice(60, true);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *dataset, dataset->size());
  ASSERT_GE(log.keyframes.size(), 2u);
  std::set<std::uint64_t> landmarks;
  for (const auto& p : log.points) landmarks.insert(p.landmark_id);
  for (std::size_t k = 0; k < log.keyframes.size(); ++k) {
    const sdk::Keyframe& kf = *log.keyframes[k];
    EXPECT_EQ(kf.id, k) << "ids increase from 0 in publication order";
    EXPECT_EQ(kf.color.width(), dataset->camera().width);
    EXPECT_FALSE(kf.depth.empty()) << "RGB-D keyframes carry a depth copy";
    EXPECT_GE(kf.observations.size(), 100u);
    const LoadedFrame frame = dataset->load(kf.frame_index);
    ASSERT_TRUE(frame.T_world_cam_gt.has_value());
    // Observations: the landmark projects onto its raw pixel with the keyframe's pose, and its
    // position agrees with the ground-truth depth at that pixel (world frame = first camera).
    int consistent = 0;
    const sdk::SE3 T_cam_world = kf.T_world_cam.inverse();
    for (const sdk::Observation& o : kf.observations) {
      EXPECT_TRUE(landmarks.count(o.landmark_id)) << "observed landmark emitted as a sparse point";
      const Eigen::Vector3d pc = T_cam_world * o.position_world;
      ASSERT_GT(pc.z(), 0);
      const Eigen::Vector2d uv = kf.camera.project(pc);
      if ((uv - o.pixel.cast<double>()).norm() < 3.0) ++consistent;
    }
    EXPECT_GT(consistent, 0.9 * kf.observations.size()) << "keyframe " << kf.id;
  }
}

TEST(OrbSystemSynthetic, LocalBundleAdjustmentCorrectsPublishedKeyframes) {
  auto dataset = sweep_slice(90, true);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *dataset, dataset->size());
  ASSERT_GE(log.keyframes.size(), 3u);
  ASSERT_FALSE(log.corrections.empty()) << "local BA moved keyframes";
  std::map<std::uint64_t, sdk::SE3> poses;
  for (const auto& kf : log.keyframes) poses[kf->id] = kf->T_world_cam;
  for (const auto& c : log.corrections) {
    ASSERT_TRUE(poses.count(c.keyframe_id)) << "a correction names a published keyframe";
    poses[c.keyframe_id] = c.T_world_cam;
  }
  // Corrected keyframe poses stay (or get) close to the ground truth (SE3-aligned).
  Trajectory keyframes;
  for (const auto& kf : log.keyframes) keyframes.push_back({kf->timestamp, poses[kf->id]});
  const double ate = compute_ate(keyframes, dataset->ground_truth(), Alignment::se3, 1e-3).translation.rmse;
  EXPECT_LT(ate, 0.015) << "keyframe ATE after corrections " << ate;
}

TEST(OrbSystemSynthetic, SparsePointsLieOnTheRenderedSurfaces) {
  auto dataset = sweep_slice(40, true);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *dataset, dataset->size());
  std::vector<sdk::SparsePoint> points;
  ASSERT_TRUE(fe->sparse_points(points).is_ok());
  ASSERT_GT(points.size(), 300u);
  std::map<std::uint64_t, Eigen::Vector3d> final_position;
  for (const auto& p : points) final_position[p.landmark_id] = p.position_world;
  // Final keyframe poses: as published, then every correction in order.
  std::map<std::uint64_t, sdk::SE3> T_world_cam;
  for (const auto& kf : log.keyframes) T_world_cam[kf->id] = kf->T_world_cam;
  for (const auto& c : log.corrections) T_world_cam[c.keyframe_id] = c.T_world_cam;
  int checked = 0, on_surface = 0;
  std::vector<double> errors;
  for (const auto& kf : log.keyframes) {
    const sdk::SE3 T_cam_world = T_world_cam.at(kf->id).inverse();
    for (const sdk::Observation& o : kf->observations) {
      auto it = final_position.find(o.landmark_id);
      if (it == final_position.end()) continue;  // culled later
      const int u = static_cast<int>(std::lround(o.pixel.x())), v = static_cast<int>(std::lround(o.pixel.y()));
      const float depth = kf->depth.at(u, v);
      if (!(depth > 0)) continue;
      const Eigen::Vector3d pc = T_cam_world * it->second;
      ++checked;
      errors.push_back(std::abs(pc.z() - depth));
      // The point at its final position, seen from the final pose of a keyframe observing it, is
      // at the rendered (exact) depth of the observed pixel (1% + 1 cm).
      if (std::abs(pc.z() - depth) < 0.01 * depth + 0.01) ++on_surface;
    }
  }
  ASSERT_GT(checked, 500);
  std::sort(errors.begin(), errors.end());
  const double median = errors[errors.size() / 2];
  std::printf("depth error: median %.4f m, 75%% %.4f m, 90%% %.4f m\n", median, errors[errors.size() * 3 / 4],
              errors[errors.size() * 9 / 10]);
  // Loose bounds (measured: median 1.6 cm, 68% within 1% + 1 cm at 2-4 m): FAST corners sit on
  // occlusion edges and slanted surfaces, where the depth at the rounded pixel differs from the
  // point's by the per-pixel depth step. A map with wrong points (e.g. a scale or pose error) is
  // off by decimetres.
  EXPECT_LT(median, 0.025);
  EXPECT_GT(on_surface, 0.6 * checked) << on_surface << " of " << checked;
}

TEST(OrbSystemSynthetic, MonocularInitializesAndTracksUpToScale) {
  auto dataset = sweep_slice(kSweepFrames, false);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *dataset, dataset->size());
  ASSERT_GE(log.first_ok, 1) << "monocular needs a second view";
  EXPECT_LE(log.first_ok, 40);
  for (int i = 0; i < log.first_ok; ++i) EXPECT_EQ(log.states[static_cast<std::size_t>(i)], TrackingState::initializing);
  const std::size_t after_init = dataset->size() - static_cast<std::size_t>(log.first_ok);
  EXPECT_GE(log.ok_frames(), 0.95 * after_init);
  const AteResult ate = compute_ate(log.trajectory, dataset->ground_truth(), Alignment::sim3, 1e-3);
  // Path length ~1 m; sim3-aligned error within a couple of centimetres.
  EXPECT_LT(ate.translation.rmse, 0.03) << "Sim3 ATE " << ate.translation.rmse << " scale " << ate.alignment.scale;
  // Rotations are scale free: monocular must get their size right too.
  const double rotation_ratio = median_rotation_ratio(log.trajectory, dataset->ground_truth(), 10);
  EXPECT_NEAR(rotation_ratio, 1.0, 0.01) << "median rotation ratio over 10-frame gaps";
  std::printf("sweep 640x480 mono: Sim3 ATE %.2f cm, rotation ratio %.4f\n", 100 * ate.translation.rmse,
              rotation_ratio);
  ASSERT_GE(log.keyframes.size(), 2u);
  EXPECT_TRUE(log.keyframes[0]->depth.empty());
  EXPECT_LT(log.keyframes[0]->frame_index, log.keyframes[1]->frame_index) << "first keyframe is the reference frame";
}

// The sweep with featureless (uniform grey) frames at `blank` indices: a camera covered for a
// moment, so tracking is lost there for certain.
class BlankedDataset final : public Dataset {
 public:
  BlankedDataset(std::unique_ptr<Dataset> source, std::set<std::size_t> blank)
      : source_(std::move(source)), blank_(std::move(blank)) {}
  std::string name() const override { return source_->name(); }
  const sdk::Camera& camera() const override { return source_->camera(); }
  std::size_t size() const override { return source_->size(); }
  bool has_depth() const override { return source_->has_depth(); }
  double timestamp(std::size_t i) const override { return source_->timestamp(i); }
  LoadedFrame load(std::size_t i) const override {
    LoadedFrame frame = source_->load(i);
    if (blank_.count(i)) std::fill(frame.color.data(), frame.color.data() + frame.color.size(), std::uint8_t{90});
    return frame;
  }
  const Trajectory& ground_truth() const override { return source_->ground_truth(); }
  double frame_rate() const override { return source_->frame_rate(); }

 private:
  std::unique_ptr<Dataset> source_;
  std::set<std::size_t> blank_;
};

TEST(OrbSystemSynthetic, MonocularLostSoonAfterInitializationResetsAndInitializesAgain) {
  // Where the plain sweep initializes, then a loss one frame later (<= 5 keyframes in the map).
  TestHost host0;
  auto plain = make_frontend(host0, {});
  ASSERT_TRUE(plain);
  const RunLog reference = run_sequential(*plain, *sweep_slice(40, false), 40, false);
  ASSERT_GE(reference.first_ok, 1);
  const std::size_t lost_at = static_cast<std::size_t>(reference.first_ok) + 1;
  ASSERT_LE(lost_at + 2, kSweepFrames);

  BlankedDataset dataset(sweep_slice(kSweepFrames, false), {lost_at, lost_at + 1, lost_at + 2});
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, dataset, dataset.size());
  ASSERT_EQ(log.first_ok, reference.first_ok) << "same initialization before the loss";
  // The young map is dropped: initializing again, never "lost" (which would mean waiting for a
  // relocalization in a map of a handful of keyframes).
  for (std::size_t i = lost_at; i < lost_at + 3; ++i)
    EXPECT_EQ(log.states[i], TrackingState::initializing) << "frame " << i;
  std::size_t again = 0;
  for (std::size_t i = lost_at + 3; i < log.states.size() && again == 0; ++i)
    if (log.states[i] == TrackingState::ok) again = i;
  ASSERT_GT(again, 0u) << "re-initialized after the reset";
  EXPECT_LE(again, lost_at + 3 + 40);
  for (std::size_t i = lost_at; i < log.states.size(); ++i)
    EXPECT_NE(log.states[i], TrackingState::lost) << "frame " << i;

  // Keyframe ids stay unique and increasing across the reset (the first map's were published).
  ASSERT_GE(log.keyframes.size(), 4u);
  for (std::size_t k = 0; k < log.keyframes.size(); ++k) EXPECT_EQ(log.keyframes[k]->id, k);
  const double loss_time = dataset.timestamp(lost_at);
  std::size_t before = 0;
  for (const auto& kf : log.keyframes) before += kf->timestamp < loss_time ? 1 : 0;
  EXPECT_LE(before, 5u);

  // The new map tracks the rest of the sweep as well as a fresh start does (Sim3, exact poses).
  Trajectory after;
  for (const auto& pose : log.trajectory)
    if (pose.timestamp > loss_time) after.push_back(pose);
  const std::size_t remaining = dataset.size() - again;
  EXPECT_GE(after.size(), 0.95 * remaining);
  const AteResult ate = compute_ate(after, dataset.ground_truth(), Alignment::sim3, 1e-3);
  EXPECT_LT(ate.translation.rmse, 0.03) << "Sim3 ATE after the reset " << ate.translation.rmse;
}

TEST(OrbSystemSynthetic, MonocularLostWithAnEstablishedMapWaitsForRelocalization) {
  // With more than 5 keyframes a loss is "lost" (relocalization), not a reset: the map is kept.
  BlankedDataset dataset(sweep_slice(kSweepFrames, false), {kSweepFrames - 5});
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, dataset, kSweepFrames - 4, false);
  std::size_t before = 0;
  for (const auto& kf : log.keyframes) before += kf->frame_index < kSweepFrames - 5 ? 1 : 0;
  ASSERT_GT(before, 5u) << "the premise: an established map";
  EXPECT_EQ(log.states[kSweepFrames - 6], TrackingState::ok);
  EXPECT_EQ(log.states[kSweepFrames - 5], TrackingState::lost);
}

TEST(OrbSystemSynthetic, SequentialRunsAreDeterministic) {
  auto dataset = sweep_slice(30, true);
  TestHost host_a, host_b;
  auto a = make_frontend(host_a, {});
  auto b = make_frontend(host_b, {});
  ASSERT_TRUE(a && b);
  const RunLog la = run_sequential(*a, *dataset, dataset->size());
  const RunLog lb = run_sequential(*b, *dataset, dataset->size());
  ASSERT_EQ(la.trajectory.size(), lb.trajectory.size());
  for (std::size_t i = 0; i < la.trajectory.size(); ++i) {
    EXPECT_EQ(la.trajectory[i].T_world_cam.translation(), lb.trajectory[i].T_world_cam.translation());
    EXPECT_EQ(la.trajectory[i].T_world_cam.rotation().coeffs(), lb.trajectory[i].T_world_cam.rotation().coeffs());
  }
  ASSERT_EQ(la.points.size(), lb.points.size());
  for (std::size_t i = 0; i < la.points.size(); ++i) {
    EXPECT_EQ(la.points[i].landmark_id, lb.points[i].landmark_id);
    EXPECT_EQ(la.points[i].position_world, lb.points[i].position_world);
  }
  EXPECT_EQ(la.corrections.size(), lb.corrections.size());
}

TEST(OrbSystemSynthetic, MapsBusyWithholdsKeyframes) {
  auto dataset = sweep_slice(40, true);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  int dropped = 0, keyframes = 0;
  for (std::size_t i = 0; i < dataset->size(); ++i) {
    const LoadedFrame frame = dataset->load(i);
    sdk::TrackContext context;
    context.maps_busy = i > 0;  // the maps are full after the first keyframe
    sdk::TrackingResult result;
    ASSERT_TRUE(fe->track(frame.as_frame(dataset->camera()), context, result).is_ok());
    EXPECT_EQ(result.state, TrackingState::ok);
    dropped += result.keyframe_dropped ? 1 : 0;
    keyframes += static_cast<int>(result.output.keyframes.size());
    sdk::FrontendOutput out;
    bool did_work = true;
    while (did_work) ASSERT_TRUE(fe->background_step(out, did_work).is_ok());
  }
  EXPECT_EQ(keyframes, 1) << "only the initial keyframe: every later one was withheld";
  EXPECT_GT(dropped, 0);
}

// ---------------------------------------------------------------- bad input

sdk::Status track_once(sdk::Frontend& fe, const sdk::Frame& frame) {
  sdk::TrackingResult result;
  return fe.track(frame, sdk::TrackContext{}, result);
}

TEST(OrbSystemBadInput, InvalidFramesAreClearErrors) {
  auto dataset = open_synthetic(sdk::SensorType::rgbd, 3, "sweep", 320, 240);
  const LoadedFrame good = dataset->load(0);
  TestHost host;
  {
    auto fe = make_frontend(host, {});
    sdk::Camera nan_camera = dataset->camera();
    nan_camera.fx = std::nan("");
    const sdk::Status s = track_once(*fe, good.as_frame(nan_camera));
    EXPECT_EQ(s.code(), sdk::StatusCode::invalid_argument);
    EXPECT_NE(s.message().find("intrinsics"), std::string::npos) << s.message();
  }
  {
    auto fe = make_frontend(host, {});
    sdk::Camera zero = dataset->camera();
    zero.fy = 0;
    EXPECT_EQ(track_once(*fe, good.as_frame(zero)).code(), sdk::StatusCode::invalid_argument);
  }
  {
    auto fe = make_frontend(host, {});
    sdk::Camera wrong_size = dataset->camera();
    wrong_size.width = 640;
    const sdk::Status s = track_once(*fe, good.as_frame(wrong_size));
    EXPECT_EQ(s.code(), sdk::StatusCode::invalid_argument);
    EXPECT_NE(s.message().find("320x240"), std::string::npos) << s.message();
  }
  {
    auto fe = make_frontend(host, {});
    sdk::Frame empty = good.as_frame(dataset->camera());
    empty.color = sdk::ColorView{};
    EXPECT_EQ(track_once(*fe, empty).code(), sdk::StatusCode::invalid_argument);
  }
  {
    auto fe = make_frontend(host, {{"sensor", "rgbd"}});
    sdk::Frame no_depth = good.as_frame(dataset->camera());
    no_depth.depth = sdk::DepthView{};
    const sdk::Status s = track_once(*fe, no_depth);
    EXPECT_EQ(s.code(), sdk::StatusCode::invalid_argument);
    EXPECT_NE(s.message().find("depth"), std::string::npos) << s.message();
  }
  {
    auto fe = make_frontend(host, {});
    ASSERT_TRUE(track_once(*fe, good.as_frame(dataset->camera())).is_ok());
    EXPECT_EQ(track_once(*fe, good.as_frame(dataset->camera())).code(), sdk::StatusCode::invalid_argument)
        << "the same index twice";
    const LoadedFrame next = dataset->load(1);
    sdk::Camera other = dataset->camera();
    other.fx *= 2;
    EXPECT_EQ(track_once(*fe, next.as_frame(other)).code(), sdk::StatusCode::invalid_argument)
        << "camera changed mid-run";
  }
}

TEST(OrbSystemBadInput, BlankImagesAreTrackedAsLostOrInitializingNotErrors) {
  auto dataset = open_synthetic(sdk::SensorType::rgbd, 3, "sweep", 320, 240);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  // A blank (featureless) frame first: nothing to initialize from.
  LoadedFrame blank = dataset->load(0);
  std::fill(blank.color.data(), blank.color.data() + blank.color.size(), std::uint8_t{90});
  sdk::TrackingResult r0;
  ASSERT_TRUE(fe->track(blank.as_frame(dataset->camera()), sdk::TrackContext{}, r0).is_ok());
  EXPECT_EQ(r0.state, TrackingState::initializing);
  EXPECT_FALSE(r0.has_pose);
  // Then real frames initialize, and a blank one in the middle is lost, not an error.
  const LoadedFrame f1 = dataset->load(1);
  sdk::TrackingResult r1;
  ASSERT_TRUE(fe->track(f1.as_frame(dataset->camera()), sdk::TrackContext{}, r1).is_ok());
  EXPECT_EQ(r1.state, TrackingState::ok);
  LoadedFrame blank2 = dataset->load(2);
  std::fill(blank2.color.data(), blank2.color.data() + blank2.color.size(), std::uint8_t{90});
  sdk::TrackingResult r2;
  ASSERT_TRUE(fe->track(blank2.as_frame(dataset->camera()), sdk::TrackContext{}, r2).is_ok());
  EXPECT_EQ(r2.state, TrackingState::lost);
}

TEST(OrbSystemBadInput, InvalidParametersAreRejectedAtConfigure) {
  TestHost host;
  sdk::Status s;
  EXPECT_FALSE(make_frontend(host, {{"fast_threshold", "5"}, {"fast_threshold_min", "9"}}, &s));
  EXPECT_EQ(s.code(), sdk::StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("fast_threshold_min"), std::string::npos) << s.message();
  EXPECT_FALSE(make_frontend(host, {{"depth_alignment_weight", "0"}}, &s));
  EXPECT_NE(s.message().find("depth_alignment_weight"), std::string::npos) << s.message();
}

}  // namespace
}  // namespace orbeez::orb::test
