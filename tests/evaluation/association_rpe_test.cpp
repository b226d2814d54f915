// Timestamp association, error statistics and RPE with analytically known answers.
#include <cmath>

#include <gtest/gtest.h>

#include "orbeez/framework/evaluation.h"

namespace orbeez {
namespace {

Trajectory stamps(const std::vector<double>& times) {
  Trajectory t;
  for (double s : times) t.push_back({s, sdk::SE3()});
  return t;
}

TEST(Associate, NearestWithinToleranceEachGroundTruthUsedOnce) {
  // Ground truth at 100 Hz, estimate at 30 Hz shifted by 3 ms: every estimate frame has a ground
  // truth pose 3 ms away (or 7 ms on the other side), so all pair up with their nearest.
  std::vector<double> gt_times, est_times;
  for (int i = 0; i < 300; ++i) gt_times.push_back(10.0 + 0.01 * i);
  for (int i = 0; i < 90; ++i) est_times.push_back(10.003 + i / 30.0);
  const Trajectory gt = stamps(gt_times), est = stamps(est_times);
  const auto pairs = associate(est, gt, 0.02);
  ASSERT_EQ(pairs.size(), 90u);
  for (const AssociatedPair& p : pairs) {
    const double dt = std::abs(est[p.estimate_index].timestamp - gt[p.groundtruth_index].timestamp);
    EXPECT_LE(dt, 0.005 + 1e-9) << "estimate " << p.estimate_index;
  }
  // A 4 ms tolerance keeps only the frames whose nearest ground truth is that close.
  for (const AssociatedPair& p : associate(est, gt, 0.004)) {
    EXPECT_LE(std::abs(est[p.estimate_index].timestamp - gt[p.groundtruth_index].timestamp), 0.004);
  }
}

TEST(Associate, OffsetBeyondToleranceMatchesNothing) {
  std::vector<double> times;
  for (int i = 0; i < 50; ++i) times.push_back(i * 0.1);
  const Trajectory gt = stamps(times);
  std::vector<double> shifted;
  for (double t : times) shifted.push_back(t + 0.03);
  EXPECT_TRUE(associate(stamps(shifted), gt, 0.02).empty());
  EXPECT_EQ(associate(stamps(shifted), gt, 0.04).size(), 50u);
}

TEST(Associate, GreedyByTimeDifferenceUsesEachPoseOnce) {
  // Two estimates compete for the ground truth at t = 1.0; the closer one (1.004) wins and the
  // other (0.990) takes the remaining ground truth at 0.985 instead.
  const Trajectory gt = stamps({0.985, 1.0});
  const Trajectory est = stamps({0.990, 1.004});
  const auto pairs = associate(est, gt, 0.02);
  ASSERT_EQ(pairs.size(), 2u);
  EXPECT_EQ(pairs[0].estimate_index, 0u);
  EXPECT_EQ(pairs[0].groundtruth_index, 0u);
  EXPECT_EQ(pairs[1].estimate_index, 1u);
  EXPECT_EQ(pairs[1].groundtruth_index, 1u);

  // With a single ground-truth pose only the closer estimate is paired.
  const auto single = associate(est, stamps({1.0}), 0.02);
  ASSERT_EQ(single.size(), 1u);
  EXPECT_EQ(single[0].estimate_index, 1u);
}

TEST(Associate, UnsortedInputAndEmptyTrajectories) {
  const Trajectory gt = stamps({3.0, 1.0, 2.0});
  const Trajectory est = stamps({2.001, 0.999, 3.002});
  const auto pairs = associate(est, gt, 0.01);
  ASSERT_EQ(pairs.size(), 3u);
  // Sorted by estimate time: 0.999 (index 1) first.
  EXPECT_EQ(pairs[0].estimate_index, 1u);
  EXPECT_EQ(pairs[0].groundtruth_index, 1u);
  EXPECT_EQ(pairs[1].estimate_index, 0u);
  EXPECT_EQ(pairs[1].groundtruth_index, 2u);
  EXPECT_EQ(pairs[2].groundtruth_index, 0u);
  EXPECT_TRUE(associate({}, gt, 0.02).empty());
  EXPECT_TRUE(associate(est, {}, 0.02).empty());
}

TEST(ErrorStats, KnownValues) {
  const ErrorStats s = error_stats({3.0, 1.0, 4.0, 2.0});
  EXPECT_EQ(s.count, 4u);
  EXPECT_DOUBLE_EQ(s.mean, 2.5);
  EXPECT_DOUBLE_EQ(s.median, 2.5);
  EXPECT_DOUBLE_EQ(s.rmse, std::sqrt(30.0 / 4.0));
  EXPECT_DOUBLE_EQ(s.std, std::sqrt(1.25));  // population std
  EXPECT_EQ(s.min, 1.0);
  EXPECT_EQ(s.max, 4.0);
  EXPECT_DOUBLE_EQ(error_stats({5.0, 1.0, 2.0}).median, 2.0);
  const ErrorStats empty = error_stats({});
  EXPECT_EQ(empty.count, 0u);
  EXPECT_TRUE(std::isnan(empty.rmse));
}

// Frames at `rate` Hz for `seconds`, position along x at `speed` m/s and yaw at `yaw_rate` rad/s.
Trajectory constant_motion(double rate, double seconds, double speed, double yaw_rate) {
  Trajectory t;
  const int n = static_cast<int>(std::lround(seconds * rate)) + 1;
  for (int i = 0; i < n; ++i) {
    const double s = i / rate;
    t.push_back(
        {100.0 + s, sdk::SE3(Eigen::Quaterniond(Eigen::AngleAxisd(yaw_rate * s, Eigen::Vector3d::UnitZ())),
                             Eigen::Vector3d(speed * s, 0, 0))});
  }
  return t;
}

TEST(Rpe, ConstantTranslationDriftIsSpeedErrorTimesDelta) {
  // Ground truth moves at 1 m/s, the estimate at 1.05 m/s (no rotation): every 1 s pair's relative
  // motion is off by exactly 5 cm, every 2 s pair's by 10 cm.
  const Trajectory gt = constant_motion(10, 20, 1.0, 0.0);
  const Trajectory est = constant_motion(10, 20, 1.05, 0.0);
  const RpeResult one = compute_rpe(est, gt, 1.0);
  EXPECT_EQ(one.delta_s, 1.0);
  EXPECT_EQ(one.translation.count, 191u);  // frames 0..190 have a partner 10 frames later
  EXPECT_NEAR(one.translation.rmse, 0.05, 1e-9);
  EXPECT_NEAR(one.translation.max, 0.05, 1e-9);
  EXPECT_NEAR(one.translation.min, 0.05, 1e-9);
  EXPECT_NEAR(one.rotation.rmse, 0.0, 1e-6);
  EXPECT_NEAR(compute_rpe(est, gt, 2.0).translation.rmse, 0.10, 1e-9);
}

TEST(Rpe, ConstantRotationDriftIsRateErrorTimesDelta) {
  // Both turn on the spot; the estimate turns 0.02 rad/s too fast.
  const Trajectory gt = constant_motion(30, 10, 0.0, 0.1);
  const Trajectory est = constant_motion(30, 10, 0.0, 0.12);
  const RpeResult rpe = compute_rpe(est, gt, 1.0);
  EXPECT_EQ(rpe.rotation.count, 271u);
  EXPECT_NEAR(rpe.rotation.rmse, 0.02, 1e-9);
  EXPECT_NEAR(rpe.rotation.std, 0.0, 1e-9);
  EXPECT_NEAR(rpe.translation.rmse, 0.0, 1e-12);
}

TEST(Rpe, ScaleUndoesAMonocularScaleFactor) {
  const Trajectory gt = constant_motion(10, 10, 0.8, 0.05);
  const Trajectory est = constant_motion(10, 10, 0.2, 0.05);  // a quarter of the true scale
  EXPECT_NEAR(compute_rpe(est, gt, 1.0).translation.rmse, 0.6, 1e-9);
  const RpeResult scaled = compute_rpe(est, gt, 1.0, 0.02, 4.0);
  EXPECT_NEAR(scaled.translation.rmse, 0.0, 1e-9);
  EXPECT_NEAR(scaled.rotation.rmse, 0.0, 1e-6);
}

TEST(Rpe, InvariantToAGlobalRigidMotionOfTheEstimate) {
  const Trajectory gt = constant_motion(10, 10, 0.5, 0.3);
  Sim3 moved;
  moved.R = Eigen::AngleAxisd(1.0, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  moved.t = Eigen::Vector3d(5, -3, 2);
  const RpeResult rpe = compute_rpe(transform_trajectory(gt, moved), gt, 1.0);
  EXPECT_GT(rpe.translation.count, 0u);
  EXPECT_NEAR(rpe.translation.rmse, 0.0, 1e-9);
  EXPECT_NEAR(rpe.rotation.rmse, 0.0, 1e-6);  // acos near 1 resolves ~1e-8 rad
}

TEST(Rpe, RotationRatioMeasuresUnderRotation) {
  // The estimate turns at 0.83 of the ground truth's rate, as a tracker with a 20 % too long focal
  // length would: every pair's rotation angle is 0.83 of the truth's, whatever the gap.
  const Trajectory gt = constant_motion(30, 10, 0.3, 0.2);
  const Trajectory est = constant_motion(30, 10, 0.3, 0.166);
  const RpeResult rpe = compute_rpe(est, gt, 1.0);
  EXPECT_EQ(rpe.rotation_ratio_pairs, 271u);  // 0.2 rad per 1 s pair > 1 degree
  EXPECT_NEAR(rpe.rotation_ratio, 0.83, 1e-9);
  EXPECT_NEAR(rpe.translation_ratio, 1.0, 1e-9);  // the camera centres move alike
  // A fixed camera-to-body rotation (conjugation) and a rigid motion of the whole estimate
  // change neither ratio.
  Trajectory offset = est;
  const sdk::SE3 T_body_cam(Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(1, -1, 2).normalized())),
                            Eigen::Vector3d::Zero());
  Sim3 moved;
  moved.R = Eigen::AngleAxisd(1.0, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  moved.t = Eigen::Vector3d(5, -3, 2);
  for (auto& pose : offset) pose.T_world_cam = pose.T_world_cam * T_body_cam;
  const RpeResult conjugated = compute_rpe(transform_trajectory(offset, moved), gt, 1.0);
  EXPECT_NEAR(conjugated.rotation_ratio, 0.83, 1e-9);
  EXPECT_NEAR(conjugated.translation_ratio, 1.0, 1e-9);
  // Over 2 s pairs too.
  EXPECT_NEAR(compute_rpe(est, gt, 2.0).rotation_ratio, 0.83, 1e-9);
}

// Constant rotation about a fixed axis: every relative rotation vector is (t_b - t_a) omega in
// the camera's axes, so the per-axis slopes are the ratios of the rates.
Trajectory spinning(double rate, double seconds, const Eigen::Vector3d& omega) {
  Trajectory t;
  const int n = static_cast<int>(std::lround(seconds * rate)) + 1;
  for (int i = 0; i < n; ++i) {
    const double s = i / rate;
    const Eigen::Vector3d phi = s * omega;
    t.push_back({100.0 + s, sdk::SE3(Eigen::Quaterniond(Eigen::AngleAxisd(phi.norm(), phi.normalized())),
                                     Eigen::Vector3d(0.2 * s, 0, 0))});
  }
  return t;
}

TEST(Rpe, PerAxisRotationRatiosSeparateTiltPanAndRoll) {
  // A focal-length-like error: tilt and pan at 0.8 and 0.9 of the truth, roll right.
  const Trajectory gt = spinning(30, 10, Eigen::Vector3d(0.10, 0.20, 0.15));
  const Trajectory est = spinning(30, 10, Eigen::Vector3d(0.08, 0.18, 0.15));
  const RpeResult rpe = compute_rpe(est, gt, 1.0);
  EXPECT_NEAR(rpe.rotation_axis_ratio.x(), 0.8, 1e-9);
  EXPECT_NEAR(rpe.rotation_axis_ratio.y(), 0.9, 1e-9);
  EXPECT_NEAR(rpe.rotation_axis_ratio.z(), 1.0, 1e-9);
  // A truth that never rolls has no roll slope (NaN), whatever the estimate does about z.
  const Trajectory flat = spinning(30, 10, Eigen::Vector3d(0.10, 0.20, 0.0));
  const RpeResult no_roll = compute_rpe(spinning(30, 10, Eigen::Vector3d(0.10, 0.20, 0.05)), flat, 1.0);
  EXPECT_NEAR(no_roll.rotation_axis_ratio.x(), 1.0, 1e-9);
  EXPECT_TRUE(std::isnan(no_roll.rotation_axis_ratio.z()));
}

TEST(Rpe, TranslationRatioUsesTheScaleAndSkipsTinyMotions) {
  // A quarter of the true scale: ratio 0.25, and 1 once the Sim3 scale (4) is passed.
  const Trajectory gt = constant_motion(10, 10, 0.8, 0.0);
  const Trajectory est = constant_motion(10, 10, 0.2, 0.0);
  EXPECT_NEAR(compute_rpe(est, gt, 1.0).translation_ratio, 0.25, 1e-9);
  const RpeResult scaled = compute_rpe(est, gt, 1.0, 0.02, 4.0);
  EXPECT_NEAR(scaled.translation_ratio, 1.0, 1e-9);
  EXPECT_EQ(scaled.translation_ratio_pairs, 91u);
  // No rotation above 1 degree: the rotation ratio has no pairs and is NaN, not 0/0 noise.
  EXPECT_EQ(scaled.rotation_ratio_pairs, 0u);
  EXPECT_TRUE(std::isnan(scaled.rotation_ratio));
  // A camera that creeps 5 mm per second never qualifies for the translation ratio either.
  const Trajectory creeping = constant_motion(10, 10, 0.005, 0.0);
  const RpeResult creep = compute_rpe(creeping, creeping, 1.0);
  EXPECT_EQ(creep.translation_ratio_pairs, 0u);
  EXPECT_TRUE(std::isnan(creep.translation_ratio));
}

TEST(Rpe, NoPairsGivesNanAndBadDeltaThrows) {
  const Trajectory gt = constant_motion(10, 0.5, 1.0, 0.0);
  const RpeResult rpe = compute_rpe(gt, gt, 2.0);  // the trajectory is shorter than delta
  EXPECT_EQ(rpe.translation.count, 0u);
  EXPECT_TRUE(std::isnan(rpe.translation.rmse));
  EXPECT_THROW(compute_rpe(gt, gt, 0.0), std::invalid_argument);
}

}  // namespace
}  // namespace orbeez
