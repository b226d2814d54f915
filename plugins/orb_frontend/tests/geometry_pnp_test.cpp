// solve_pnp_ransac (OpenGV P3P in RANSAC + optimize_pose) against synthetic ground truth.
#include <gtest/gtest.h>

#include <algorithm>
#include <vector>

#include "geometry_scene.h"
#include "orb_geometry.h"

namespace orbeez::orb {
namespace {

using test::kDegToRad;

struct PnpScene {
  sdk::SE3 T_cam_world;
  std::vector<Eigen::Vector2d> pixels;
  std::vector<Eigen::Vector3d> points_world;
  std::vector<float> sigma2;
  std::vector<bool> outlier;
};

PnpScene make_scene(unsigned seed, int count, double outlier_fraction, double turn_rad) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(seed);
  PnpScene scene;
  scene.T_cam_world = sdk::SE3(rng.rotation(turn_rad), Eigen::Vector3d(1.0, -0.5, 2.0));
  scene.points_world = test::points_in_view(rng, K, scene.T_cam_world.inverse(), count, 1.0, 8.0);
  for (const Eigen::Vector3d& X : scene.points_world) {
    const int level = static_cast<int>(rng.uniform(0, 4));
    const double sigma = std::pow(1.2, level);
    scene.sigma2.push_back(static_cast<float>(sigma * sigma));
    const bool bad = rng.uniform(0, 1) < outlier_fraction;
    scene.outlier.push_back(bad);
    scene.pixels.push_back(
        bad ? Eigen::Vector2d(rng.uniform(0, 640), rng.uniform(0, 480))
            : Eigen::Vector2d(K.project(scene.T_cam_world * X) + rng.pixel_noise(0.7 * sigma)));
  }
  return scene;
}

TEST(GeometryPnp, RecoversPoseWithThirtyPercentOutliers) {
  const PinholeK K = test::test_camera();
  for (unsigned seed : {41u, 42u, 43u}) {
    // Large rotations too: OpenGV's camera-to-world convention must be inverted correctly.
    const PnpScene scene = make_scene(seed, 200, 0.3, (seed - 40) * 40 * kDegToRad);
    const PnpResult result = solve_pnp_ransac(K, scene.pixels, scene.points_world, scene.sigma2, {});
    ASSERT_TRUE(result.success) << result.failure;
    EXPECT_LT((result.T_cam_world.inverse().translation() - scene.T_cam_world.inverse().translation()).norm(),
              0.01);
    EXPECT_LT(test::rotation_error_deg(result.T_cam_world, scene.T_cam_world), 0.2);
    int true_inliers = 0, wrong = 0;
    for (bool bad : scene.outlier) true_inliers += bad ? 0 : 1;
    for (int i : result.inliers) wrong += scene.outlier[i] ? 1 : 0;
    // A random pixel lands within 3 px of its true projection with probability ~1e-4.
    EXPECT_EQ(wrong, 0);
    EXPECT_GE(static_cast<int>(result.inliers.size()), true_inliers * 95 / 100);
    EXPECT_TRUE(std::is_sorted(result.inliers.begin(), result.inliers.end()));
  }
}

TEST(GeometryPnp, DeterministicForAFixedSeed) {
  const PinholeK K = test::test_camera();
  const PnpScene scene = make_scene(44, 150, 0.3, 0.3);
  PnpOptions options;
  options.seed = 7;
  const PnpResult a = solve_pnp_ransac(K, scene.pixels, scene.points_world, scene.sigma2, options);
  const PnpResult b = solve_pnp_ransac(K, scene.pixels, scene.points_world, scene.sigma2, options);
  ASSERT_TRUE(a.success);
  EXPECT_EQ(a.inliers, b.inliers);
  EXPECT_EQ(a.T_cam_world.matrix(), b.T_cam_world.matrix());
}

TEST(GeometryPnp, RefusesTooFewOrInconsistentCorrespondences) {
  const PinholeK K = test::test_camera();
  PnpScene scene = make_scene(45, 10, 0.0, 0.2);
  PnpResult result = solve_pnp_ransac(K, scene.pixels, scene.points_world, scene.sigma2, {});
  EXPECT_FALSE(result.success);
  EXPECT_NE(result.failure.find("too few"), std::string::npos) << result.failure;

  // Only outliers: no pose gathers 15 consistent correspondences.
  scene = make_scene(46, 100, 1.0, 0.2);
  result = solve_pnp_ransac(K, scene.pixels, scene.points_world, scene.sigma2, {});
  EXPECT_FALSE(result.success);
  EXPECT_FALSE(result.failure.empty());

  scene = make_scene(47, 50, 0.0, 0.2);
  std::vector<float> wrong_size(3, 1.0f);
  EXPECT_FALSE(solve_pnp_ransac(K, scene.pixels, scene.points_world, wrong_size, {}).success);
  scene.points_world.pop_back();
  result = solve_pnp_ransac(K, scene.pixels, scene.points_world, {}, {});
  EXPECT_FALSE(result.success);
  EXPECT_NE(result.failure.find("size"), std::string::npos) << result.failure;
}

TEST(GeometryPnp, EmptySigmaMeansUnitVariance) {
  const PinholeK K = test::test_camera();
  PnpScene scene = make_scene(48, 120, 0.2, 0.5);
  const PnpResult result = solve_pnp_ransac(K, scene.pixels, scene.points_world, {}, {});
  ASSERT_TRUE(result.success) << result.failure;
  EXPECT_LT((result.T_cam_world.inverse().translation() - scene.T_cam_world.inverse().translation()).norm(),
            0.02);
}

}  // namespace
}  // namespace orbeez::orb
