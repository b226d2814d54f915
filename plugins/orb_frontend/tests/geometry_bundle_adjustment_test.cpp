// bundle_adjust (Eq. 7-8) on a synthetic keyframe window with exact ground truth.
#include <gtest/gtest.h>

#include <algorithm>
#include <vector>

#include "geometry_scene.h"
#include "orb_geometry.h"

namespace orbeez::orb {
namespace {

using test::kDegToRad;

struct BaScene {
  std::vector<sdk::SE3> T_cam_world_gt;
  std::vector<Eigen::Vector3d> points_gt;
  std::vector<BaObservation> observations;
  std::vector<bool> injected_outlier;
};

// `keyframes` cameras along a 1.5 m sideways path looking at points 3-7 m ahead, every point
// observed by every camera that sees it, 0.7 px noise, `outlier_fraction` gross outliers.
BaScene make_scene(test::SceneRng& rng, int keyframes, int point_count, double outlier_fraction, bool depth) {
  const PinholeK K = test::test_camera();
  BaScene scene;
  for (int k = 0; k < keyframes; ++k) {
    const sdk::SE3 T_world_cam(rng.rotation(2 * kDegToRad),
                               Eigen::Vector3d(1.5 * k / keyframes, 0.1 * std::sin(k), 0.05 * k));
    scene.T_cam_world_gt.push_back(T_world_cam.inverse());
  }
  scene.points_gt =
      test::points_in_view(rng, K, scene.T_cam_world_gt[keyframes / 2].inverse(), point_count, 3, 7);
  for (int p = 0; p < point_count; ++p) {
    for (int k = 0; k < keyframes; ++k) {
      const Eigen::Vector3d p_cam = scene.T_cam_world_gt[k] * scene.points_gt[p];
      const Eigen::Vector2d uv = K.project(p_cam);
      if (p_cam.z() < 0.5 || !test::in_image(uv)) continue;
      BaObservation o;
      o.keyframe = k;
      o.point = p;
      o.pixel = uv + rng.pixel_noise(0.7);
      o.depth = depth ? p_cam.z() * (1 + rng.normal(0.002)) : 0.0;
      const bool bad = rng.uniform(0, 1) < outlier_fraction;
      if (bad) o.pixel += Eigen::Vector2d(rng.uniform(15, 40), rng.uniform(-40, -15));
      scene.observations.push_back(o);
      scene.injected_outlier.push_back(bad);
    }
  }
  return scene;
}

double mean_translation_error(const std::vector<BaKeyframe>& keyframes, const BaScene& scene) {
  double sum = 0;
  for (std::size_t k = 0; k < keyframes.size(); ++k) {
    sum +=
        (keyframes[k].T_cam_world.inverse().translation() - scene.T_cam_world_gt[k].inverse().translation())
            .norm();
  }
  return sum / keyframes.size();
}

double mean_rotation_error_deg(const std::vector<BaKeyframe>& keyframes, const BaScene& scene) {
  double sum = 0;
  for (std::size_t k = 0; k < keyframes.size(); ++k) {
    sum += test::rotation_error_deg(keyframes[k].T_cam_world, scene.T_cam_world_gt[k]);
  }
  return sum / keyframes.size();
}

// The scene's window as a local BA gets it: two keyframes fixed at the ground truth (they fix the
// gauge, scale included; ORB-SLAM2 fixes the outer keyframes), the others 5 cm / 2 degrees off,
// every point 5 cm off.
void perturbed_window(test::SceneRng& rng, const BaScene& scene, std::vector<BaKeyframe>& keyframes,
                      std::vector<Eigen::Vector3d>& points) {
  keyframes.clear();
  for (std::size_t k = 0; k < scene.T_cam_world_gt.size(); ++k) {
    BaKeyframe kf;
    kf.fixed = k < 2;
    kf.T_cam_world =
        kf.fixed ? scene.T_cam_world_gt[k] : rng.perturb(scene.T_cam_world_gt[k], 0.05, 2 * kDegToRad);
    keyframes.push_back(kf);
  }
  points = scene.points_gt;
  for (Eigen::Vector3d& X : points) X += 0.05 * rng.unit_vector();
}

void run_convergence(bool depth, BaSolver solver) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(depth ? 32 : 31);
  const BaScene scene = make_scene(rng, 10, 300, 0.05, depth);
  std::vector<BaKeyframe> keyframes;
  std::vector<Eigen::Vector3d> points;
  perturbed_window(rng, scene, keyframes, points);
  const double translation_before = mean_translation_error(keyframes, scene);
  const double rotation_before = mean_rotation_error_deg(keyframes, scene);

  BundleAdjustmentOptions options;
  options.solver = solver;
  options.max_seconds = 10;  // the cap is not under test; a slow CI machine must still converge
  const BundleAdjustmentResult result = bundle_adjust(K, keyframes, points, scene.observations, options);
  ASSERT_TRUE(result.ok) << result.failure;
  EXPECT_LT(result.final_cost, 0.1 * result.initial_cost);
  EXPECT_EQ(keyframes[0].T_cam_world.matrix(), scene.T_cam_world_gt[0].matrix());
  EXPECT_EQ(keyframes[1].T_cam_world.matrix(), scene.T_cam_world_gt[1].matrix());
  const double translation_after = mean_translation_error(keyframes, scene);
  const double rotation_after = mean_rotation_error_deg(keyframes, scene);
  EXPECT_LT(translation_after, 0.01) << "before " << translation_before;
  EXPECT_LT(rotation_after, 0.1) << "before " << rotation_before;
  double point_error = 0;
  for (std::size_t p = 0; p < points.size(); ++p) point_error += (points[p] - scene.points_gt[p]).norm();
  EXPECT_LT(point_error / points.size(), 0.03);

  ASSERT_EQ(result.outlier.size(), scene.observations.size());
  int injected = 0, caught = 0, false_alarms = 0;
  for (std::size_t i = 0; i < scene.observations.size(); ++i) {
    injected += scene.injected_outlier[i] ? 1 : 0;
    caught += scene.injected_outlier[i] && result.outlier[i] ? 1 : 0;
    false_alarms += !scene.injected_outlier[i] && result.outlier[i] ? 1 : 0;
  }
  ASSERT_GT(injected, 20);
  EXPECT_EQ(caught, injected);
  // 0.7 px noise against a 2.45 px gate: ~0.5% of good observations exceed it by chance.
  EXPECT_LT(false_alarms, static_cast<int>(scene.observations.size() / 50));
}

// Every behaviour below holds for both stage solvers (BaSolver): the native Schur-complement
// Levenberg-Marquardt and Ceres.
class BundleAdjustmentSolver : public ::testing::TestWithParam<BaSolver> {
 protected:
  BundleAdjustmentOptions options_for_solver() const {
    BundleAdjustmentOptions options;
    options.solver = GetParam();
    return options;
  }
};

INSTANTIATE_TEST_SUITE_P(GeometryBundleAdjustment, BundleAdjustmentSolver,
                         ::testing::Values(BaSolver::native, BaSolver::ceres),
                         [](const ::testing::TestParamInfo<BaSolver>& info) {
                           return std::string(info.param == BaSolver::native ? "native" : "ceres");
                         });

TEST_P(BundleAdjustmentSolver, MonocularWindowConvergesToGroundTruthAndFlagsOutliers) {
  run_convergence(false, GetParam());
}

TEST_P(BundleAdjustmentSolver, RgbdWindowConvergesToGroundTruthAndFlagsOutliers) {
  run_convergence(true, GetParam());
}

// The interrupt (ORB-SLAM2's abort-BA flag, a new keyframe waiting) keeps the iterations done;
// the stop (shutdown) restores the inputs. Polls are counted: Ceres calls back after its
// initial evaluation and after every iteration.
TEST_P(BundleAdjustmentSolver, InterruptKeepsTheIterationsDoneAndStopRestoresTheInput) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(36);
  const BaScene scene = make_scene(rng, 10, 300, 0.05, false);
  std::vector<BaKeyframe> start_keyframes;
  std::vector<Eigen::Vector3d> start_points;
  perturbed_window(rng, scene, start_keyframes, start_points);
  const double translation_before = mean_translation_error(start_keyframes, scene);

  int polls = 0;  // of the last solve
  constexpr int kLateInterruptPolls = 7;  // obeyed at poll 8: the plain stage's first iteration
  auto solve = [&](int interrupt_after_polls, int stop_after_polls, std::vector<BaKeyframe>& keyframes,
                   std::vector<Eigen::Vector3d>& points) {
    keyframes = start_keyframes;
    points = start_points;
    polls = 0;
    BundleAdjustmentOptions options = options_for_solver();
    options.max_seconds = 10;
    if (stop_after_polls >= 0) options.stop = [&] { return polls >= stop_after_polls; };
    options.interrupt = [&] { return ++polls > interrupt_after_polls; };
    return bundle_adjust(K, keyframes, points, scene.observations, options);
  };

  std::vector<BaKeyframe> full_keyframes, early_keyframes, stopped_keyframes;
  std::vector<Eigen::Vector3d> full_points, early_points, stopped_points;
  const BundleAdjustmentResult full = solve(1000, -1, full_keyframes, full_points);
  ASSERT_TRUE(full.ok) << full.failure;
  EXPECT_FALSE(full.interrupted);
  const int full_polls = polls;
  // Seed 36: the robust stage polls 6 times (initial evaluation + 5 iterations), the plain one 3.
  ASSERT_GT(full_polls, kLateInterruptPolls + 1);

  // One iteration of the robust stage, then the interrupt: kept, second stage skipped.
  const BundleAdjustmentResult early = solve(1, -1, early_keyframes, early_points);
  ASSERT_TRUE(early.ok) << early.failure;
  EXPECT_TRUE(early.interrupted);
  EXPECT_FALSE(early.cancelled);
  ASSERT_EQ(early.outlier.size(), scene.observations.size());
  const double translation_early = mean_translation_error(early_keyframes, scene);
  const double translation_full = mean_translation_error(full_keyframes, scene);
  EXPECT_LT(translation_early, 0.5 * translation_before) << "full solve " << translation_full;
  // Not the whole solve: the full one goes on from there (it ends within noise of the truth).
  double pose_gap = 0;
  for (std::size_t k = 0; k < early_keyframes.size(); ++k)
    pose_gap = std::max(pose_gap, (early_keyframes[k].T_cam_world.translation() -
                                   full_keyframes[k].T_cam_world.translation()).norm());
  EXPECT_GT(pose_gap, 1e-3);
  // Seed 36: 4.7 cm before, 1.3 cm after one iteration, 0.42 cm after the whole solve.
  EXPECT_LT(translation_full, 0.5 * translation_early);
  EXPECT_LT(early.final_cost, early.initial_cost);
  EXPECT_EQ(early_keyframes[0].T_cam_world.matrix(), scene.T_cam_world_gt[0].matrix());

  // An interrupt already raised at the start is obeyed after the first iteration, not at the
  // initial evaluation (a stage ended there would classify outliers at the unoptimized state):
  // the same one-iteration result.
  std::vector<BaKeyframe> raised_keyframes;
  std::vector<Eigen::Vector3d> raised_points;
  const BundleAdjustmentResult raised = solve(0, -1, raised_keyframes, raised_points);
  ASSERT_TRUE(raised.ok && raised.interrupted) << raised.failure;
  for (std::size_t k = 0; k < raised_keyframes.size(); ++k)
    EXPECT_EQ(raised_keyframes[k].T_cam_world.matrix(), early_keyframes[k].T_cam_world.matrix()) << k;
  EXPECT_EQ(raised.outlier, early.outlier);

  // Interrupted in the second stage: kept too. Against the solve interrupted at the robust
  // stage's last iteration (poll 6), which skips the second stage, it has moved on.
  std::vector<BaKeyframe> late_keyframes, robust_keyframes;
  std::vector<Eigen::Vector3d> late_points, robust_points;
  const BundleAdjustmentResult late = solve(kLateInterruptPolls, -1, late_keyframes, late_points);
  const BundleAdjustmentResult robust = solve(5, -1, robust_keyframes, robust_points);
  ASSERT_TRUE(late.ok && late.interrupted) << late.failure;
  ASSERT_TRUE(robust.ok && robust.interrupted) << robust.failure;
  EXPECT_LT(mean_translation_error(late_keyframes, scene), translation_early);
  double stage_gap = 0;
  for (std::size_t k = 0; k < late_keyframes.size(); ++k)
    stage_gap = std::max(stage_gap, (late_keyframes[k].T_cam_world.translation() -
                                     robust_keyframes[k].T_cam_world.translation()).norm());
  EXPECT_GT(stage_gap, 1e-4);

  // The stop wins over the interrupt and changes nothing: at poll 2 both are raised.
  const BundleAdjustmentResult stopped = solve(1, 1, stopped_keyframes, stopped_points);
  EXPECT_FALSE(stopped.ok);
  EXPECT_TRUE(stopped.cancelled);
  EXPECT_FALSE(stopped.interrupted);
  for (std::size_t k = 0; k < stopped_keyframes.size(); ++k)
    EXPECT_EQ(stopped_keyframes[k].T_cam_world.matrix(), start_keyframes[k].T_cam_world.matrix());
  EXPECT_EQ(stopped_points, start_points);
}

// The linear solver is a speed choice only: the dense and the sparse Schur complement reach the
// same window.
TEST(GeometryBundleAdjustment, DenseAndSparseSchurGiveTheSameSolution) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(37);
  const BaScene scene = make_scene(rng, 10, 300, 0.05, false);
  std::vector<BaKeyframe> start_keyframes;
  std::vector<Eigen::Vector3d> start_points;
  perturbed_window(rng, scene, start_keyframes, start_points);
  std::vector<BaKeyframe> dense_keyframes = start_keyframes, sparse_keyframes = start_keyframes;
  std::vector<Eigen::Vector3d> dense_points = start_points, sparse_points = start_points;
  BundleAdjustmentOptions options;
  options.max_seconds = 10;
  const BundleAdjustmentResult dense = bundle_adjust(K, dense_keyframes, dense_points, scene.observations, options);
  options.dense_schur_max_poses = 0;
  const BundleAdjustmentResult sparse =
      bundle_adjust(K, sparse_keyframes, sparse_points, scene.observations, options);
  ASSERT_TRUE(dense.ok && sparse.ok) << dense.failure << sparse.failure;
  EXPECT_TRUE(dense.dense_schur);
  EXPECT_FALSE(sparse.dense_schur);
  EXPECT_LT(mean_translation_error(dense_keyframes, scene), 0.01);
  for (std::size_t k = 0; k < dense_keyframes.size(); ++k) {
    EXPECT_LT((dense_keyframes[k].T_cam_world.translation() - sparse_keyframes[k].T_cam_world.translation()).norm(),
              1e-6);
    EXPECT_LT(test::rotation_error_deg(dense_keyframes[k].T_cam_world, sparse_keyframes[k].T_cam_world), 1e-5);
  }
  EXPECT_EQ(dense.outlier, sparse.outlier);
}

// The native solver takes the same steps as Ceres' (Levenberg-Marquardt on the reduced camera
// system, Huber by IRLS, the same trust-region and stopping rules), so both land on the same
// window and the same outliers, to rounding: monocular and RGB-D observations, gross outliers,
// and relative-pose terms (one between two free keyframes, one to a fixed keyframe).
TEST(GeometryBundleAdjustment, NativeAndCeresSolversReachTheSameWindow) {
  const PinholeK K = test::test_camera();
  for (const bool depth : {false, true}) {
    SCOPED_TRACE(depth ? "RGB-D" : "monocular");
    test::SceneRng rng(depth ? 39 : 38);
    const BaScene scene = make_scene(rng, 8, 250, 0.05, depth);
    std::vector<BaKeyframe> start_keyframes;
    std::vector<Eigen::Vector3d> start_points;
    perturbed_window(rng, scene, start_keyframes, start_points);
    std::vector<BaRelativePose> relative(2);
    for (int t = 0; t < 2; ++t) {
      relative[t].keyframe_a = t == 0 ? 3 : 1;
      relative[t].keyframe_b = t == 0 ? 5 : 4;
      relative[t].T_a_b = scene.T_cam_world_gt[relative[t].keyframe_a] * scene.T_cam_world_gt[relative[t].keyframe_b].inverse();
      relative[t].sqrt_information = 30.0 * Eigen::Matrix<double, 6, 6>::Identity();
    }
    std::vector<BaKeyframe> keyframes[2] = {start_keyframes, start_keyframes};
    std::vector<Eigen::Vector3d> points[2] = {start_points, start_points};
    BundleAdjustmentResult result[2];
    for (int which = 0; which < 2; ++which) {
      BundleAdjustmentOptions options;
      options.solver = which == 0 ? BaSolver::native : BaSolver::ceres;
      options.iterations = 100;  // 50 robust + 100 plain: both run to convergence
      options.max_seconds = 30;
      result[which] = bundle_adjust(K, keyframes[which], points[which], scene.observations, options, relative);
      ASSERT_TRUE(result[which].ok) << result[which].failure;
      EXPECT_TRUE(result[which].dense_schur);
    }
    // Solved to convergence with the same stopping rule, the two take the same steps: seeds 38/39
    // agree to 1e-15 m on the poses and 1e-14 m on the points.
    EXPECT_LT(mean_translation_error(keyframes[0], scene), 0.01);
    for (std::size_t k = 0; k < keyframes[0].size(); ++k) {
      EXPECT_LT((keyframes[0][k].T_cam_world.inverse().translation() - keyframes[1][k].T_cam_world.inverse().translation()).norm(),
                1e-9) << k;
      EXPECT_LT(test::rotation_error_deg(keyframes[0][k].T_cam_world, keyframes[1][k].T_cam_world), 1e-7) << k;
    }
    double point_gap = 0;
    for (std::size_t p = 0; p < points[0].size(); ++p) point_gap = std::max(point_gap, (points[0][p] - points[1][p]).norm());
    EXPECT_LT(point_gap, 1e-8);
    EXPECT_EQ(result[0].outlier, result[1].outlier);
    EXPECT_NEAR(result[0].final_cost, result[1].final_cost, 1e-9 * result[1].final_cost);
    // Both report the robust stage's size (every point and observation of the window, the
    // keyframes not held fixed) and, taking the same steps, the same number of iterations.
    const int free_keyframes = static_cast<int>(std::count_if(start_keyframes.begin(), start_keyframes.end(),
                                                              [](const BaKeyframe& k) { return !k.fixed; }));
    for (int which = 0; which < 2; ++which) {
      EXPECT_EQ(result[which].free_poses, free_keyframes);
      EXPECT_EQ(result[which].stage_points, static_cast<int>(start_points.size()));
      EXPECT_EQ(result[which].stage_observations, static_cast<int>(scene.observations.size()));
    }
    EXPECT_GT(result[0].iterations, 2);
    EXPECT_EQ(result[0].iterations, result[1].iterations);

    // The steps themselves: one robust and two plain iterations of each solver give the same
    // window (the same damped reduced system, solved exactly either way; a slip in S or in the
    // damping gives another step).
    double short_cost[2] = {0, 0};
    std::vector<BaKeyframe> k_short[2];
    for (int which = 0; which < 2; ++which) {
      k_short[which] = start_keyframes;
      std::vector<Eigen::Vector3d> p_short = start_points;
      BundleAdjustmentOptions options;
      options.solver = which == 0 ? BaSolver::native : BaSolver::ceres;
      options.iterations = 2;
      options.max_seconds = 30;
      const BundleAdjustmentResult r = bundle_adjust(K, k_short[which], p_short, scene.observations, options, relative);
      ASSERT_TRUE(r.ok) << r.failure;
      short_cost[which] = r.final_cost;
    }
    double short_gap = 0;
    for (std::size_t k = 0; k < k_short[0].size(); ++k)
      short_gap = std::max(short_gap, (k_short[0][k].T_cam_world.inverse().translation() - k_short[1][k].T_cam_world.inverse().translation()).norm());
    // Seeds 38/39: equal to 1e-15 m and to the printed digits of the cost.
    EXPECT_LT(short_gap, 1e-9);
    EXPECT_NEAR(short_cost[0], short_cost[1], 1e-9 * short_cost[1]);
    EXPECT_LT(short_cost[0], 1.2 * result[0].final_cost) << "converged " << result[0].final_cost;
  }
}

TEST_P(BundleAdjustmentSolver, PointWithOnlyOutliersIsLeftWhereItWas) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(33);
  BaScene scene = make_scene(rng, 5, 80, 0.0, false);
  std::vector<BaKeyframe> keyframes;
  for (const sdk::SE3& T : scene.T_cam_world_gt) keyframes.push_back({T, true});
  keyframes[4].fixed = false;
  std::vector<Eigen::Vector3d> points = scene.points_gt;
  // Point 0: its observations 50 px off in alternating directions, so no position explains them.
  double sign = 1;
  for (BaObservation& o : scene.observations) {
    if (o.point != 0) continue;
    o.pixel += sign * Eigen::Vector2d(50, -50);
    sign = -sign;
  }
  const BundleAdjustmentResult result = bundle_adjust(K, keyframes, points, scene.observations, options_for_solver());
  ASSERT_TRUE(result.ok) << result.failure;
  for (std::size_t i = 0; i < scene.observations.size(); ++i) {
    if (scene.observations[i].point == 0) {
      EXPECT_TRUE(result.outlier[i]);
    }
  }
  EXPECT_EQ(points[0], scene.points_gt[0]);
}

// Every keyframe fixed: a points-only adjustment (structure refinement) moves each point to its
// triangulation from the exact poses.
TEST_P(BundleAdjustmentSolver, AllKeyframesFixedRefinesPointsOnly) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(35);
  const BaScene scene = make_scene(rng, 6, 100, 0.0, false);
  std::vector<BaKeyframe> keyframes;
  for (const sdk::SE3& T : scene.T_cam_world_gt) keyframes.push_back({T, true});
  std::vector<Eigen::Vector3d> points = scene.points_gt;
  for (Eigen::Vector3d& X : points) X += 0.1 * rng.unit_vector();
  const BundleAdjustmentResult result = bundle_adjust(K, keyframes, points, scene.observations, options_for_solver());
  ASSERT_TRUE(result.ok) << result.failure;
  EXPECT_LT(result.final_cost, 0.01 * result.initial_cost);
  double error = 0;
  for (std::size_t p = 0; p < points.size(); ++p) error += (points[p] - scene.points_gt[p]).norm();
  // From 10 cm off to the triangulation precision of a 0.75 m baseline at 3-7 m (~3 cm).
  EXPECT_LT(error / points.size(), 0.05);
  for (std::size_t k = 0; k < keyframes.size(); ++k) {
    EXPECT_EQ(keyframes[k].T_cam_world.matrix(), scene.T_cam_world_gt[k].matrix());
  }
}

TEST_P(BundleAdjustmentSolver, BadInputRefusedWithReasonAndNothingChanged) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(34);
  BaScene scene = make_scene(rng, 3, 30, 0.0, false);
  std::vector<BaKeyframe> keyframes;
  for (const sdk::SE3& T : scene.T_cam_world_gt) keyframes.push_back({rng.perturb(T, 0.02, 0.01), false});
  std::vector<Eigen::Vector3d> points = scene.points_gt;
  const auto keyframes_before = keyframes;
  scene.observations[5].point = 30;  // one past the end
  BundleAdjustmentResult result = bundle_adjust(K, keyframes, points, scene.observations, options_for_solver());
  EXPECT_FALSE(result.ok);
  EXPECT_NE(result.failure.find("out of range"), std::string::npos) << result.failure;
  EXPECT_EQ(keyframes[2].T_cam_world.matrix(), keyframes_before[2].T_cam_world.matrix());
  scene.observations[5].point = 3;
  scene.observations[7].inv_sigma2 = 0;
  result = bundle_adjust(K, keyframes, points, scene.observations, options_for_solver());
  EXPECT_FALSE(result.ok);
  EXPECT_NE(result.failure.find("inv_sigma2"), std::string::npos) << result.failure;
}

}  // namespace
}  // namespace orbeez::orb
