// Real-data integration tests of the system on short slices of the shared datasets (each skips
// with a message when the data is absent): 7-Scenes RGB-D tracking accuracy, 7-Scenes monocular
// initialization, EuRoC static-camera refusal and TUM fr3 relocalization by PnP.
#include <cmath>
#include <cstdio>

#include <gtest/gtest.h>

#include "local_mapper.h"
#include "orb_system.h"
#include "system_helpers.h"
#include "test_support.h"
#include "track_frame.h"
#include "tracker.h"

namespace orbeez::orb::test {
namespace {

std::unique_ptr<Dataset> open_real(const std::string& format, const std::string& path, sdk::SensorType sensor,
                                   std::size_t max_frames) {
  DatasetOptions o;
  o.format = format;
  o.path = path;
  o.sensor = sensor;
  o.max_frames = max_frames;
  return open_dataset(o);
}

TEST(OrbSystemRealData, SevenScenesRgbdFirst100FramesAllTracked) {
  ORBEEZ_REQUIRE_DATASET(path, "7scenes_redkitchen_a");
  auto dataset = open_real("7scenes", path, sdk::SensorType::rgbd, 100);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *dataset, dataset->size());
  EXPECT_EQ(log.ok_frames(), dataset->size()) << "every frame tracked";
  const AteResult ate = compute_ate(log.trajectory, dataset->ground_truth(), Alignment::se3, 0.02);
  EXPECT_LT(ate.translation.rmse, 0.03) << "ATE RMSE (SE3) " << ate.translation.rmse << " m";
  EXPECT_GE(log.keyframes.size(), 3u);
}

TEST(OrbSystemRealData, SevenScenesDenseDepthTermsMoveRotationsTowardTheGroundTruthsSize) {
  // 7-Scenes' colour geometry makes the ORB rotations ~15 % too small against the ground truth
  // (README "The 7-Scenes rotation shortfall"); the depth, from which KinectFusion made that
  // ground truth, does not. The dense depth terms must bring the relative rotations closer to
  // their true size (0.832 -> 0.923 measured on these frames).
  ORBEEZ_REQUIRE_DATASET(path, "7scenes_redkitchen_a");
  auto dataset = open_real("7scenes", path, sdk::SensorType::rgbd, 150);
  double ratio[2] = {0, 0};
  for (int dense = 0; dense < 2; ++dense) {
    TestHost host;
    std::map<std::string, std::string> params;
    if (dense) params = {{"depth_alignment_neighbors", "3"}, {"depth_alignment_weight", "100"}};
    auto fe = make_frontend(host, params);
    ASSERT_TRUE(fe);
    const RunLog log = run_sequential(*fe, *dataset, dataset->size());
    EXPECT_EQ(log.ok_frames(), dataset->size()) << "every frame tracked";
    ratio[dense] = median_rotation_ratio(log.trajectory, dataset->ground_truth(), 10);
    if (dense) {
      sdk::FrontendStats stats;
      ASSERT_TRUE(fe->stats(stats).is_ok());
      EXPECT_GE(stat_value(stats, "depth_alignment_edges"), static_cast<double>(log.keyframes.size()) / 2);
    }
  }
  std::printf("7-Scenes RGB-D, %zu frames: rotation ratio (10-frame gaps) %.3f without, %.3f with dense depth terms\n",
              dataset->size(), ratio[0], ratio[1]);
  EXPECT_GT(ratio[1], ratio[0] + 0.03);
  EXPECT_GT(ratio[1], 0.9);
}

TEST(OrbSystemRealData, SevenScenesMonocularInitializesByFrame30) {
  ORBEEZ_REQUIRE_DATASET(path, "7scenes_redkitchen_a");
  auto dataset = open_real("7scenes", path, sdk::SensorType::monocular, 60);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *dataset, dataset->size());
  ASSERT_GE(log.first_ok, 0) << "never initialized";
  EXPECT_LE(log.first_ok, 30);
  ASSERT_GE(log.keyframes.size(), 2u);
  const std::size_t after_init = dataset->size() - static_cast<std::size_t>(log.first_ok);
  EXPECT_GE(log.ok_frames(), 0.9 * after_init);
  if (log.ok_frames() >= 10) {
    const AteResult ate = compute_ate(log.trajectory, dataset->ground_truth(), Alignment::sim3, 0.02);
    EXPECT_LT(ate.translation.rmse, 0.05) << "Sim3 ATE " << ate.translation.rmse;
  }
}

TEST(OrbSystemRealData, EurocStaticCameraNeverInitializesMonocular) {
  ORBEEZ_REQUIRE_DATASET(path, "euroc_v101_head");
  auto dataset = open_real("euroc", path, sdk::SensorType::monocular, 40);
  TestHost host;
  auto fe = make_frontend(host, {});
  ASSERT_TRUE(fe);
  const RunLog log = run_sequential(*fe, *dataset, dataset->size());
  ASSERT_EQ(log.states.size(), dataset->size());
  for (std::size_t i = 0; i < log.states.size(); ++i)
    EXPECT_EQ(log.states[i], sdk::TrackingState::initializing) << "frame " << i;
  EXPECT_TRUE(log.keyframes.empty());
}

// Relocalization as PnP against a map built from the neighbours: for frame i of the TUM fr3
// slice (frames ~1 s apart), triangulate a map from frames i-1 and i+1 at their ground-truth
// poses, then recover frame i's pose with Tracker::relocalize and compare with its ground truth.
TEST(OrbSystemRealData, TumRelocalizationRecoversPosesFromNeighbourMaps) {
  ORBEEZ_REQUIRE_DATASET(path, "tum_fr3_long_office_17");
  auto dataset = open_real("tum", path, sdk::SensorType::monocular, 0);
  SystemOptions options;
  options.relocalization_min_inliers = 30;
  options.relocalization_candidates = 2;
  const OrbExtractor extractor(options.orb);
  const Calibration calibration = make_calibration(dataset->camera(), extractor, false, options);

  std::vector<TrackFrame> frames(dataset->size());
  std::vector<bool> has_gt(dataset->size(), false);
  std::vector<sdk::SE3> gt(dataset->size());
  for (std::size_t i = 0; i < dataset->size(); ++i) {
    const LoadedFrame f = dataset->load(i);
    const sdk::Frame view = f.as_frame(dataset->camera());
    build_track_frame(view, to_gray(view.color), extractor, calibration, false, options, frames[i]);
    if (f.T_world_cam_gt) {
      has_gt[i] = true;
      gt[i] = *f.T_world_cam_gt;
    }
  }
  int tested = 0, accepted = 0, recovered = 0;
  for (std::size_t i = 1; i + 1 < dataset->size(); ++i) {
    if (!has_gt[i]) continue;
    // The neighbours on both sides (up to two each), consecutive pairs triangulated.
    std::vector<std::size_t> neighbours;
    for (std::size_t j = i >= 2 ? i - 2 : 0; j <= std::min(i + 2, dataset->size() - 1); ++j)
      if (j != i && has_gt[j]) neighbours.push_back(j);
    SparseMap map;
    for (std::size_t j : neighbours) {
      KeyframeData& kf = map.add_keyframe();
      kf.frame_index = j;
      kf.T_cam_world = gt[j].inverse();
      kf.features = frames[j].features;
      kf.depth.assign(kf.features.size(), 0.f);
      kf.map_points.assign(kf.features.size(), kNoPoint);
    }
    LocalMapper mapper(options, calibration, map);
    std::vector<int> created;
    for (std::size_t a = 0; a + 1 < neighbours.size(); ++a) mapper.triangulate_pair(static_cast<int>(a), static_cast<int>(a + 1), created);
    for (int pid : created) map.update_normal_and_depth(pid, calibration);
    for (const KeyframeData& kf : map.keyframes) map.update_connections(kf.id);
    if (created.size() < 60) continue;  // the neighbours barely overlap: nothing to localize against
    ++tested;
    // Ground truth of the map: its points lie in front of frame i where they overlap, so the
    // test is meaningful; the recovered pose must match the ground truth.
    Tracker tracker(options, calibration, map);
    TrackFrame frame = frames[i];
    if (!tracker.relocalize(frame)) {
      std::printf("frame %zu: not relocalized against %zu map points\n", i, created.size());
      continue;
    }
    const sdk::SE3 error = gt[i].inverse() * frame.T_cam_world.inverse();
    const double dt = error.translation().norm();
    const double dr = sdk::rotation_angle(error.rotation()) * 180.0 / M_PI;
    // A relocalization that is accepted must be right: never a wrong pose.
    EXPECT_LT(dt, 0.05) << "frame " << i;
    EXPECT_LT(dr, 2.0) << "frame " << i;
    ++accepted;
    if (dt < 0.05 && dr < 2.0) ++recovered;
  }
  EXPECT_GE(tested, 10) << "too few overlapping neighbour maps to test";
  EXPECT_EQ(recovered, accepted) << "every accepted pose within 5 cm / 2 deg";
  // Measured: 10 of the 15 frames; the others find too few PnP inliers (wide baseline, 1 s).
  EXPECT_GE(recovered, 0.6 * tested) << recovered << " of " << tested << " recovered";
}

}  // namespace
}  // namespace orbeez::orb::test
