// Umeyama alignment and ATE on synthetic trajectories with known answers.
#include <cmath>
#include <random>
#include <stdexcept>

#include <gtest/gtest.h>

#include "orbeez/framework/evaluation.h"

namespace orbeez {
namespace {

Eigen::Matrix3d random_rotation(std::mt19937& rng) {
  std::normal_distribution<double> normal(0.0, 1.0);
  Eigen::Quaterniond q(normal(rng), normal(rng), normal(rng), normal(rng));
  return q.normalized().toRotationMatrix();
}

std::vector<Eigen::Vector3d> random_points(std::mt19937& rng, int n, double spread) {
  std::uniform_real_distribution<double> uniform(-spread, spread);
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < n; ++i) points.emplace_back(uniform(rng), uniform(rng), uniform(rng));
  return points;
}

// A wavy 3-D ground truth sampled at 30 Hz, camera looking along the path.
Trajectory make_groundtruth(int n) {
  Trajectory gt;
  for (int i = 0; i < n; ++i) {
    const double t = i / 30.0;
    const Eigen::Vector3d p(1.5 * std::cos(0.4 * t), 1.0 * std::sin(0.4 * t), 0.3 * std::sin(1.3 * t));
    const Eigen::Quaterniond q(Eigen::AngleAxisd(0.4 * t, Eigen::Vector3d::UnitZ()));
    gt.push_back({1000.0 + t, sdk::SE3(q, p)});
  }
  return gt;
}

TEST(Umeyama, RecoversKnownSim3OnNoiseFreePoints) {
  std::mt19937 rng(7);
  Sim3 truth;
  truth.R = random_rotation(rng);
  truth.scale = 2.5;
  truth.t = Eigen::Vector3d(0.3, -4.0, 12.5);
  const std::vector<Eigen::Vector3d> src = random_points(rng, 50, 3.0);
  std::vector<Eigen::Vector3d> dst;
  for (const auto& p : src) dst.push_back(truth.apply(p));

  const Sim3 found = umeyama_alignment(src, dst, /*with_scale=*/true);
  EXPECT_NEAR(found.scale, 2.5, 1e-12);
  EXPECT_LT((found.R - truth.R).norm(), 1e-12);
  EXPECT_LT((found.t - truth.t).norm(), 1e-10);
  EXPECT_NEAR(found.R.determinant(), 1.0, 1e-12);
}

TEST(Umeyama, Se3ModeReturnsScaleOneAndRecoversRigidMotion) {
  std::mt19937 rng(11);
  Sim3 truth;
  truth.R = random_rotation(rng);
  truth.t = Eigen::Vector3d(-1.0, 2.0, 0.5);
  const std::vector<Eigen::Vector3d> src = random_points(rng, 20, 1.0);
  std::vector<Eigen::Vector3d> dst;
  for (const auto& p : src) dst.push_back(truth.apply(p));
  const Sim3 found = umeyama_alignment(src, dst, /*with_scale=*/false);
  EXPECT_EQ(found.scale, 1.0);
  EXPECT_LT((found.R - truth.R).norm(), 1e-12);
  EXPECT_LT((found.t - truth.t).norm(), 1e-12);

  // Scaled destination: SE3 mode still reports scale 1 (and a proper rotation).
  for (auto& p : dst) p *= 3.0;
  const Sim3 rigid = umeyama_alignment(src, dst, false);
  EXPECT_EQ(rigid.scale, 1.0);
  EXPECT_NEAR(rigid.R.determinant(), 1.0, 1e-12);
}

TEST(Umeyama, MirroredPointsGiveARotationNotAReflection) {
  // dst is src mirrored in the x = 0 plane: the least-squares orthogonal matrix would be the
  // reflection, Umeyama's S = diag(1, 1, -1) (Eq. 39) must keep det(R) = +1.
  std::mt19937 rng(3);
  const std::vector<Eigen::Vector3d> src = random_points(rng, 30, 1.0);
  std::vector<Eigen::Vector3d> dst;
  for (const auto& p : src) dst.emplace_back(-p.x(), p.y(), p.z());
  for (bool with_scale : {false, true}) {
    const Sim3 found = umeyama_alignment(src, dst, with_scale);
    EXPECT_NEAR(found.R.determinant(), 1.0, 1e-12);
    EXPECT_GT(found.scale, 0.0);
  }
}

TEST(Umeyama, PlanarPointsAreEnough) {
  // Three non-collinear points (a plane) determine the transform (Eq. 43 case, rank 2).
  std::mt19937 rng(5);
  Sim3 truth;
  truth.R = random_rotation(rng);
  truth.scale = 0.7;
  truth.t = Eigen::Vector3d(1, 2, 3);
  const std::vector<Eigen::Vector3d> src = {{0, 0, 0}, {1, 0, 0}, {0, 2, 0}, {1, 1, 0}};
  std::vector<Eigen::Vector3d> dst;
  for (const auto& p : src) dst.push_back(truth.apply(p));
  const Sim3 found = umeyama_alignment(src, dst, true);
  EXPECT_NEAR(found.scale, 0.7, 1e-12);
  EXPECT_LT((found.R - truth.R).norm(), 1e-10);
}

TEST(Umeyama, RejectsTooFewCollinearOrMismatchedPoints) {
  const std::vector<Eigen::Vector3d> two = {{0, 0, 0}, {1, 0, 0}};
  EXPECT_THROW(umeyama_alignment(two, two, true), std::invalid_argument);
  const std::vector<Eigen::Vector3d> line = {{0, 0, 0}, {1, 1, 1}, {2, 2, 2}, {5, 5, 5}};
  EXPECT_THROW(umeyama_alignment(line, line, true), std::invalid_argument);
  const std::vector<Eigen::Vector3d> three = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
  EXPECT_THROW(umeyama_alignment(three, two, false), std::invalid_argument);
}

TEST(TransformTrajectory, AppliesSimilarityToPositionsAndRotationToOrientations) {
  Sim3 s;
  s.R = Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  s.scale = 2.0;
  s.t = Eigen::Vector3d(0, 0, 1);
  const Trajectory in = {{5.0, sdk::SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(1, 0, 0))}};
  const Trajectory out = transform_trajectory(in, s);
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0].timestamp, 5.0);
  EXPECT_LT((out[0].T_world_cam.translation() - Eigen::Vector3d(0, 2, 1)).norm(), 1e-12);
  EXPECT_LT((out[0].T_world_cam.rotation_matrix() - s.R).norm(), 1e-12);
}

TEST(Ate, Sim3AlignedRmseEqualsInjectedNoise) {
  const Trajectory gt = make_groundtruth(3000);
  std::mt19937 rng(42);
  Sim3 world_from_estimate;  // the estimate lives in an arbitrary similarity frame
  world_from_estimate.R = random_rotation(rng);
  world_from_estimate.scale = 0.37;
  world_from_estimate.t = Eigen::Vector3d(4, -2, 7);
  // Isotropic Gaussian noise of sigma per axis (in ground-truth metres): the expected error norm
  // squared is 3 sigma^2, so the ATE RMSE should be sqrt(3) sigma.
  const double sigma = 0.01;
  std::normal_distribution<double> noise(0.0, sigma);
  Trajectory estimate;
  const Sim3 estimate_from_world = [&] {
    Sim3 inv;
    inv.R = world_from_estimate.R.transpose();
    inv.scale = 1.0 / world_from_estimate.scale;
    inv.t = -inv.scale * (inv.R * world_from_estimate.t);
    return inv;
  }();
  double injected_sq = 0.0;
  for (const StampedPose& p : gt) {
    const Eigen::Vector3d n(noise(rng), noise(rng), noise(rng));
    injected_sq += n.squaredNorm();
    const Eigen::Vector3d noisy = p.T_world_cam.translation() + n;
    estimate.push_back({p.timestamp, sdk::SE3(p.T_world_cam.rotation(), estimate_from_world.apply(noisy))});
  }
  const double injected_rms = std::sqrt(injected_sq / gt.size());
  ASSERT_NEAR(injected_rms, std::sqrt(3.0) * sigma, 0.05 * sigma);

  const AteResult ate = compute_ate(estimate, gt, Alignment::sim3);
  EXPECT_EQ(ate.matched, gt.size());
  EXPECT_EQ(ate.errors.size(), gt.size());
  // The fit absorbs 7 of 9000 degrees of freedom, so the RMSE is within a fraction of a percent.
  EXPECT_NEAR(ate.translation.rmse, injected_rms, 0.02 * injected_rms);
  EXPECT_NEAR(ate.alignment.scale, world_from_estimate.scale, 1e-3);
  EXPECT_LE(ate.translation.min, ate.translation.median);
  EXPECT_LE(ate.translation.median, ate.translation.max);
}

TEST(Ate, ScaledTrajectoryNeedsSim3) {
  const Trajectory gt = make_groundtruth(900);
  Sim3 shrink;
  shrink.scale = 0.5;
  shrink.t = Eigen::Vector3d(0.2, 0.1, 0);
  const Trajectory estimate = transform_trajectory(gt, shrink);

  const AteResult sim3 = compute_ate(estimate, gt, Alignment::sim3);
  const AteResult se3 = compute_ate(estimate, gt, Alignment::se3);
  const AteResult none = compute_ate(estimate, gt, Alignment::none);
  EXPECT_LT(sim3.translation.rmse, 1e-9);
  EXPECT_NEAR(sim3.alignment.scale, 2.0, 1e-9);
  // The path is ~1.5 m in radius; halving it leaves errors of the order of half a metre.
  EXPECT_GT(se3.translation.rmse, 0.3);
  EXPECT_EQ(se3.alignment.scale, 1.0);
  EXPECT_GE(none.translation.rmse, se3.translation.rmse);
  EXPECT_EQ(none.alignment.scale, 1.0);
  EXPECT_TRUE(none.alignment.R.isIdentity());
}

TEST(Ate, NoAlignmentMeasuresRawOffsets) {
  const Trajectory gt = make_groundtruth(100);
  Sim3 shift;
  shift.t = Eigen::Vector3d(0.03, 0.04, 0);  // 5 cm everywhere
  const AteResult ate = compute_ate(transform_trajectory(gt, shift), gt, Alignment::none);
  EXPECT_NEAR(ate.translation.rmse, 0.05, 1e-12);
  EXPECT_NEAR(ate.translation.std, 0.0, 1e-12);
  EXPECT_LT(compute_ate(transform_trajectory(gt, shift), gt, Alignment::se3).translation.rmse, 1e-12);
}

TEST(Ate, TooFewMatchesIsAClearError) {
  const Trajectory gt = make_groundtruth(100);
  Trajectory late = gt;
  for (auto& p : late) p.timestamp += 1e6;
  try {
    compute_ate(late, gt, Alignment::sim3);
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("only 0 matched"), std::string::npos) << e.what();
  }
}

// A straight path (a 7-Scenes slice moves ~1 m mostly along one line): the camera centres do not
// fix the rotation about that line, so ATE's position-only fit cannot be used to render along the
// ground truth. pose_alignment also fits the orientations and recovers the full transform,
// scale included for sim3.
TEST(PoseAlignment, RecoversTheRollAboutAStraightPathThatPositionsLeaveFree) {
  Trajectory groundtruth;
  for (int i = 0; i < 30; ++i) {
    const double a = 0.02 * i;
    const Eigen::Matrix3d R = (Eigen::AngleAxisd(0.3 + a, Eigen::Vector3d::UnitY()) *
                               Eigen::AngleAxisd(0.1 * std::sin(a), Eigen::Vector3d::UnitX())).toRotationMatrix();
    groundtruth.push_back({100.0 + i / 30.0, sdk::SE3(R, Eigen::Vector3d(0.03 * i, 0.5, 2.0))});
  }
  for (const bool sim3 : {false, true}) {
    // estimate = S^-1 * groundtruth with S a similarity whose rotation is mostly about the path (x).
    const Eigen::Matrix3d R_true =
        (Eigen::AngleAxisd(0.7, Eigen::Vector3d::UnitX()) * Eigen::AngleAxisd(0.05, Eigen::Vector3d::UnitZ()))
            .toRotationMatrix();
    const Eigen::Vector3d t_true(0.2, -0.1, 0.4);
    const double s_true = sim3 ? 2.5 : 1.0;
    Trajectory estimate;
    for (const auto& g : groundtruth) {
      const Eigen::Vector3d p = R_true.transpose() * (g.T_world_cam.translation() - t_true) / s_true;
      estimate.push_back({g.timestamp, sdk::SE3(Eigen::Matrix3d(R_true.transpose() * g.T_world_cam.rotation_matrix()), p)});
    }
    const Alignment mode = sim3 ? Alignment::sim3 : Alignment::se3;
    const Sim3 S = pose_alignment(estimate, groundtruth, mode);
    EXPECT_LT((S.R - R_true).norm(), 1e-6) << "sim3 " << sim3;
    EXPECT_LT((S.t - t_true).norm(), 1e-6);
    EXPECT_NEAR(S.scale, s_true, 1e-6);
    // Positions alone cannot determine it: the position-only fit refuses collinear centres.
    EXPECT_THROW(compute_ate(estimate, groundtruth, mode), std::invalid_argument);
  }
  EXPECT_LT((pose_alignment(groundtruth, groundtruth, Alignment::none).R - Eigen::Matrix3d::Identity()).norm(), 1e-12);
}

}  // namespace
}  // namespace orbeez
