// ATE / RPE on published trajectories (official TUM / EuRoC / KITTI ground truth and ORB-SLAM,
// RGBD-SLAM and S-PTAM estimates) from the shared data folder. The bounds come from the published
// accuracy of these systems; the tests skip with a message when the data folder is absent.
#include <cstdio>
#include <fstream>
#include <string>

#include <gtest/gtest.h>

#include "orbeez/framework/evaluation.h"
#include "test_support.h"

namespace orbeez {
namespace {

struct Ates {
  AteResult none, se3, sim3;
};

Ates all_alignments(const Trajectory& estimate, const Trajectory& gt, double max_dt = 0.02) {
  return {compute_ate(estimate, gt, Alignment::none, max_dt),
          compute_ate(estimate, gt, Alignment::se3, max_dt),
          compute_ate(estimate, gt, Alignment::sim3, max_dt)};
}

void print(const std::string& name, const Ates& a) {
  std::printf("  %-28s matched %5zu  ATE none %.4f  se3 %.4f  sim3 %.4f m (scale %.4f)\n", name.c_str(),
              a.sim3.matched, a.none.translation.rmse, a.se3.translation.rmse, a.sim3.translation.rmse,
              a.sim3.alignment.scale);
}

std::vector<double> read_times(const std::string& path) {
  std::ifstream in(path);
  std::vector<double> times;
  for (double t; in >> t;) times.push_back(t);
  return times;
}

TEST(RealTrajectories, OrbSlamRgbdOnFr2Desk) {
  ORBEEZ_REQUIRE_DATASET(dir, "trajectories");
  const Trajectory gt = read_trajectory(dir + "/fr2_desk_groundtruth.txt");
  const Trajectory est = read_trajectory(dir + "/fr2_desk_ORB.txt");
  const Ates a = all_alignments(est, gt);
  print("fr2/desk ORB-SLAM (RGB-D)", a);
  // ORB-SLAM2 RGB-D reports 0.9 cm ATE RMSE on fr2/desk (Mur-Artal & Tardos 2017, Table III).
  // The ground truth has 27 gaps (23.7 s in all), so only ~2220 of the 2893 frames have a pose
  // within 20 ms.
  EXPECT_GT(a.se3.matched, 2200u);
  EXPECT_LT(a.se3.matched, 2300u);
  EXPECT_LT(a.se3.translation.rmse, 0.02);
  EXPECT_GT(a.se3.translation.rmse, 0.002);  // a real estimate is not perfect
  EXPECT_LE(a.sim3.translation.rmse, a.se3.translation.rmse + 1e-12);
  // Metric (RGB-D) estimate: the best similarity barely changes the scale.
  EXPECT_NEAR(a.sim3.alignment.scale, 1.0, 0.05);
  // The estimate starts at the identity, the ground truth in the motion-capture frame: without
  // alignment the error is of the order of the ~2 m offset between them.
  EXPECT_GT(a.none.translation.rmse, 0.5);
  EXPECT_LE(a.se3.translation.rmse, a.none.translation.rmse);
  // Regression pin (this implementation, 2 decimals of a millimetre): 8.1 mm.
  EXPECT_NEAR(a.se3.translation.rmse, 0.0081, 0.0005);
  // On calibrated data a good tracker turns as much as the truth: 1.0009 over ~2000 1 s pairs
  // (against ~0.83 for ours on 7-Scenes' uncalibrated colour camera), and moves as far (1.0037).
  const RpeResult rpe = compute_rpe(est, gt, 1.0);
  EXPECT_GT(rpe.rotation_ratio_pairs, 1900u);
  EXPECT_NEAR(rpe.rotation_ratio, 1.0, 0.01);
  EXPECT_NEAR(rpe.translation_ratio, 1.0, 0.01);
  // Per axis too (tilt 0.984, pan 0.995, roll 1.019), where ours on 7-Scenes gives 0.76 / 0.80 /
  // 1.08: the focal-length signature (roll untouched).
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(rpe.rotation_axis_ratio[k], 1.0, 0.03) << "axis " << k;
}

TEST(RealTrajectories, RgbdSlamOnFr1Xyz) {
  ORBEEZ_REQUIRE_DATASET(dir, "trajectories");
  const Trajectory gt = read_trajectory(dir + "/freiburg1_xyz-groundtruth.txt");
  const Trajectory est = read_trajectory(dir + "/freiburg1_xyz-rgbdslam.txt");
  const Ates a = all_alignments(est, gt);
  print("fr1/xyz RGBD-SLAM", a);
  // RGBD-SLAM (Endres et al. 2014, Table I) reports 1.4 cm on fr1/xyz; the TUM benchmark's own
  // example result for this file is ~1.3 cm.
  EXPECT_GT(a.se3.matched, 700u);
  EXPECT_LT(a.se3.translation.rmse, 0.03);
  EXPECT_GT(a.se3.translation.rmse, 0.003);
  EXPECT_LE(a.sim3.translation.rmse, a.se3.translation.rmse + 1e-12);
  EXPECT_NEAR(a.sim3.alignment.scale, 1.0, 0.1);

  // RPE over 1 s: fr1/xyz moves slowly (~0.24 m/s), drift per second is of the order of a
  // centimetre and a degree or two.
  const RpeResult rpe = compute_rpe(est, gt, 1.0);
  std::printf("  fr1/xyz RGBD-SLAM RPE(1 s): %zu pairs, trans %.4f m, rot %.4f rad\n", rpe.translation.count,
              rpe.translation.rmse, rpe.rotation.rmse);
  EXPECT_GT(rpe.translation.count, 500u);
  EXPECT_LT(rpe.translation.rmse, 0.05);
  EXPECT_LT(rpe.rotation.rmse, 0.05);
}

TEST(RealTrajectories, Sim3AteIsInvariantToASimilarityOfTheEstimate) {
  ORBEEZ_REQUIRE_DATASET(dir, "trajectories");
  const Trajectory gt = read_trajectory(dir + "/freiburg1_xyz-groundtruth.txt");
  const Trajectory est = read_trajectory(dir + "/freiburg1_xyz-rgbdslam.txt");
  Sim3 s;
  s.R = Eigen::AngleAxisd(2.0, Eigen::Vector3d(0.3, -1, 0.5).normalized()).toRotationMatrix();
  s.scale = 4.0;
  s.t = Eigen::Vector3d(10, 20, -5);
  const AteResult before = compute_ate(est, gt, Alignment::sim3);
  const AteResult after = compute_ate(transform_trajectory(est, s), gt, Alignment::sim3);
  EXPECT_NEAR(after.translation.rmse, before.translation.rmse, 1e-9);
  EXPECT_NEAR(after.alignment.scale, before.alignment.scale / 4.0, 1e-9);
  // Applying the found alignment to the estimate leaves nothing for a second alignment to do.
  const AteResult aligned = compute_ate(transform_trajectory(est, before.alignment), gt, Alignment::none);
  EXPECT_NEAR(aligned.translation.rmse, before.translation.rmse, 1e-9);
}

TEST(RealTrajectories, MonocularKeyframesNeedSim3) {
  ORBEEZ_REQUIRE_DATASET(dir, "trajectories");
  struct Case {
    const char* name;
    const char* gt;
    const char* est;
  };
  for (const Case& c :
       {Case{"fr1/xyz ORB-SLAM mono KF", "freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-ORB_kf_mono.txt"},
        Case{"fr2/desk ORB-SLAM mono KF", "fr2_desk_groundtruth.txt", "fr2_desk_ORB_kf_mono.txt"}}) {
    SCOPED_TRACE(c.name);
    const Trajectory gt = read_trajectory(dir + "/" + c.gt);
    const Trajectory est = read_trajectory(dir + "/" + c.est);
    const Ates a = all_alignments(est, gt);
    print(c.name, a);
    EXPECT_GT(a.sim3.matched, 25u);
    // ORB-SLAM monocular keyframe trajectories: ~1 cm ATE after Sim3 alignment (Mur-Artal et al.
    // 2015, Table III: 0.90 cm on fr1/xyz, 0.88 cm on fr2/desk).
    EXPECT_LT(a.sim3.translation.rmse, 0.03);
    // Monocular scale is arbitrary, so a rigid alignment leaves a much larger error.
    EXPECT_LT(a.sim3.translation.rmse, 0.5 * a.se3.translation.rmse);
    EXPECT_GT(std::abs(a.sim3.alignment.scale - 1.0), 0.05);
  }
}

TEST(RealTrajectories, EurocV102AgainstCsvGroundTruth) {
  ORBEEZ_REQUIRE_DATASET(dir, "trajectories");
  const Trajectory gt = read_trajectory(dir + "/V102_groundtruth.csv");
  const Trajectory est = read_trajectory(dir + "/V102.txt");
  const Ates a = all_alignments(est, gt);
  print("EuRoC V1_02", a);
  EXPECT_GT(a.sim3.matched, 700u);
  EXPECT_LE(a.sim3.translation.rmse, a.se3.translation.rmse + 1e-12);
  // The ground truth is the body (IMU) frame and the estimate a camera: the ~7 cm lever arm
  // between them turns with the body and is not removed by one global alignment, so a few cm to
  // ~10 cm is expected for a good stereo/visual estimate.
  EXPECT_LT(a.sim3.translation.rmse, 0.15);
  EXPECT_GT(a.sim3.translation.rmse, 0.01);
}

TEST(RealTrajectories, KittiSequence00) {
  ORBEEZ_REQUIRE_DATASET(dir, "trajectories");
  const std::vector<double> times = read_times(dir + "/KITTI_00_gt_times.txt");
  ASSERT_EQ(times.size(), 4541u);
  const Trajectory gt = read_trajectory(dir + "/KITTI_00_gt.txt", TrajectoryFormat::kitti, &times);
  for (const char* name : {"KITTI_00_ORB.txt", "KITTI_00_SPTAM.txt"}) {
    SCOPED_TRACE(name);
    const Trajectory est = read_trajectory(dir + "/" + name, TrajectoryFormat::kitti, &times);
    const Ates a = all_alignments(est, gt, 0.001);
    print(name, a);
    EXPECT_EQ(a.se3.matched, 4541u);
    EXPECT_LE(a.sim3.translation.rmse, a.se3.translation.rmse + 1e-9);
    // 3.7 km of driving: metre-level ATE.
    EXPECT_LT(a.se3.translation.rmse, 6.0);
    EXPECT_GT(a.se3.translation.rmse, 0.3);
    // Stereo estimates are metric.
    EXPECT_NEAR(a.sim3.alignment.scale, 1.0, 0.02);
  }
  // ORB-SLAM2 stereo reports 1.3 m ATE RMSE on KITTI 00 (Mur-Artal & Tardos 2017, Table I).
  const Ates orb =
      all_alignments(read_trajectory(dir + "/KITTI_00_ORB.txt", TrajectoryFormat::kitti, &times), gt, 0.001);
  EXPECT_NEAR(orb.se3.translation.rmse, 1.3, 0.1);
}

}  // namespace
}  // namespace orbeez
