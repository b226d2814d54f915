// initialize_two_view (H/F model selection, decomposition, triangulation checks) on synthetic
// two-view scenes with exact ground truth.
#include <gtest/gtest.h>

#include <algorithm>
#include <vector>

#include "geometry_scene.h"
#include "orb_geometry.h"

namespace orbeez::orb {
namespace {

using test::kDegToRad;

struct TwoViewScene {
  sdk::SE3 T_cam2_cam1;
  std::vector<Eigen::Vector3d> points_cam1;
  std::vector<Eigen::Vector2d> pixels1, pixels2;
  std::vector<bool> outlier;
};

// Keeps the points seen by both cameras, adds pixel noise and replaces `outlier_fraction` of the
// second-view pixels by uniformly random ones.
TwoViewScene observe(test::SceneRng& rng, const sdk::SE3& T_cam2_cam1,
                     const std::vector<Eigen::Vector3d>& points, double noise_px, double outlier_fraction) {
  const PinholeK K = test::test_camera();
  TwoViewScene scene;
  scene.T_cam2_cam1 = T_cam2_cam1;
  for (const Eigen::Vector3d& X : points) {
    const Eigen::Vector3d X2 = T_cam2_cam1 * X;
    if (X.z() <= 0.1 || X2.z() <= 0.1) continue;
    const Eigen::Vector2d u1 = K.project(X), u2 = K.project(X2);
    if (!test::in_image(u1) || !test::in_image(u2)) continue;
    scene.points_cam1.push_back(X);
    scene.pixels1.push_back(u1 + rng.pixel_noise(noise_px));
    const bool bad = rng.uniform(0, 1) < outlier_fraction;
    scene.pixels2.push_back(bad ? Eigen::Vector2d(rng.uniform(0, 640), rng.uniform(0, 480))
                                : Eigen::Vector2d(u2 + rng.pixel_noise(noise_px)));
    scene.outlier.push_back(bad);
  }
  return scene;
}

TwoViewScene general_scene(unsigned seed, double outlier_fraction) {
  test::SceneRng rng(seed);
  const PinholeK K = test::test_camera();
  // Sideways step of 30 cm with a 4 degree turn, points at 2-8 m: ~2-8 degrees of parallax.
  const sdk::SE3 T_cam2_cam1(test::SceneRng(seed + 100).rotation(4 * kDegToRad),
                             Eigen::Vector3d(-0.3, 0.05, 0.05));
  const auto points = test::points_in_view(rng, K, sdk::SE3::identity(), 500, 2.0, 8.0);
  return observe(rng, T_cam2_cam1, points, 0.7, outlier_fraction);
}

// Checks the recovered motion and structure against the ground truth up to the monocular scale.
void expect_matches_ground_truth(const TwoViewScene& scene, const TwoViewResult& result) {
  EXPECT_LT(test::rotation_error_deg(result.T_cam2_cam1, scene.T_cam2_cam1), 0.5);
  EXPECT_LT(test::angle_between_deg(result.T_cam2_cam1.translation(), scene.T_cam2_cam1.translation()), 2.0);
  EXPECT_NEAR(result.T_cam2_cam1.translation().norm(), 1.0, 1e-9);
  ASSERT_EQ(result.points_cam1.size(), scene.points_cam1.size());
  ASSERT_EQ(result.triangulated.size(), scene.points_cam1.size());
  // Structure up to the monocular scale: the median depth ratio aligns it (|t| = 1 would tie the
  // scale to the baseline estimate alone).
  std::vector<double> ratios;
  for (std::size_t i = 0; i < scene.points_cam1.size(); ++i) {
    if (result.triangulated[i] && !scene.outlier[i])
      ratios.push_back(scene.points_cam1[i].z() / result.points_cam1[i].z());
  }
  ASSERT_FALSE(ratios.empty());
  std::nth_element(ratios.begin(), ratios.begin() + ratios.size() / 2, ratios.end());
  const double scale = ratios[ratios.size() / 2];
  EXPECT_NEAR(scale, scene.T_cam2_cam1.translation().norm(), 0.1 * scene.T_cam2_cam1.translation().norm());
  std::vector<double> relative_errors;
  int triangulated_outliers = 0;
  for (std::size_t i = 0; i < scene.points_cam1.size(); ++i) {
    if (!result.triangulated[i]) continue;
    if (scene.outlier[i]) {
      ++triangulated_outliers;
      continue;
    }
    relative_errors.push_back((result.points_cam1[i] * scale - scene.points_cam1[i]).norm() /
                              scene.points_cam1[i].norm());
  }
  ASSERT_GT(relative_errors.size(), scene.points_cam1.size() / 2);
  std::nth_element(relative_errors.begin(), relative_errors.begin() + relative_errors.size() / 2,
                   relative_errors.end());
  EXPECT_LT(relative_errors[relative_errors.size() / 2], 0.05);
  // A random second pixel can fall near its epipolar line by chance; a few may pass.
  EXPECT_LE(triangulated_outliers, static_cast<int>(scene.points_cam1.size() / 50));
}

TEST(GeometryTwoView, GeneralSceneSelectsFundamentalAndRecoversMotion) {
  const TwoViewScene scene = general_scene(21, 0.0);
  ASSERT_GT(scene.pixels1.size(), 200u);
  const TwoViewResult result = initialize_two_view(test::test_camera(), scene.pixels1, scene.pixels2, {});
  ASSERT_TRUE(result.success) << result.failure;
  EXPECT_TRUE(result.failure.empty());
  EXPECT_FALSE(result.used_homography);
  EXPECT_GT(result.parallax_deg, 1.0);
  expect_matches_ground_truth(scene, result);
}

// Wide baselines, as in image pairs taken far apart (SuperGlue's ScanNet pairs turn 32-172
// degrees): the second camera 1.2-2.7 m to the side, turned back towards the points by 20-50
// degrees.
TEST(GeometryTwoView, WideBaselineRecoversMotion) {
  for (const double yaw_deg : {20.0, 35.0, 50.0}) {
    SCOPED_TRACE(yaw_deg);
    test::SceneRng rng(7);
    const PinholeK K = test::test_camera();
    const double a = yaw_deg * kDegToRad;
    // Camera 2's centre in camera 1's frame on a circle of 3.5 m around (0, 0, 3.5), looking at it.
    const Eigen::Vector3d centre2(3.5 * std::sin(a), 0.1, 3.5 - 3.5 * std::cos(a));
    const sdk::SE3 T_cam1_cam2(Eigen::Matrix3d(Eigen::AngleAxisd(-a, Eigen::Vector3d::UnitY())), centre2);
    const auto points = test::points_in_view(rng, K, sdk::SE3::identity(), 800, 2.5, 4.5);
    const TwoViewScene scene = observe(rng, T_cam1_cam2.inverse(), points, 0.7, 0.0);
    ASSERT_GT(scene.pixels1.size(), 100u);
    const TwoViewResult result = initialize_two_view(K, scene.pixels1, scene.pixels2, {});
    ASSERT_TRUE(result.success) << result.failure;
    expect_matches_ground_truth(scene, result);
  }
}

TEST(GeometryTwoView, TwentyPercentOutliersTolerated) {
  const TwoViewScene scene = general_scene(22, 0.2);
  ASSERT_GT(std::count(scene.outlier.begin(), scene.outlier.end(), true), 50);
  const TwoViewResult result = initialize_two_view(test::test_camera(), scene.pixels1, scene.pixels2, {});
  ASSERT_TRUE(result.success) << result.failure;
  EXPECT_FALSE(result.used_homography);
  expect_matches_ground_truth(scene, result);
}

TEST(GeometryTwoView, PlanarSceneSelectsHomographyAndRecoversMotion) {
  test::SceneRng rng(23);
  const PinholeK K = test::test_camera();
  // A floor-like plane tilted 40 degrees from the image plane, 2.5-6 m away.
  std::vector<Eigen::Vector3d> points;
  const Eigen::Vector3d normal = Eigen::Vector3d(0, -std::sin(40 * kDegToRad), std::cos(40 * kDegToRad));
  for (int i = 0; i < 600; ++i) {
    const Eigen::Vector3d ray((rng.uniform(0, 640) - K.cx) / K.fx, (rng.uniform(0, 480) - K.cy) / K.fy, 1.0);
    const double depth = 4.0 / normal.dot(ray);  // plane normal . X = 4
    if (depth > 2.5 && depth < 6.0) points.push_back(depth * ray);
  }
  const sdk::SE3 T_cam2_cam1(rng.rotation(3 * kDegToRad), Eigen::Vector3d(-0.4, 0.1, 0.1));
  const TwoViewScene scene = observe(rng, T_cam2_cam1, points, 0.7, 0.1);
  ASSERT_GT(scene.pixels1.size(), 200u);
  const TwoViewResult result = initialize_two_view(K, scene.pixels1, scene.pixels2, {});
  ASSERT_TRUE(result.success) << result.failure;
  EXPECT_TRUE(result.used_homography);
  expect_matches_ground_truth(scene, result);
}

TEST(GeometryTwoView, StaticCameraRefused) {
  test::SceneRng rng(24);
  const PinholeK K = test::test_camera();
  const auto points = test::points_in_view(rng, K, sdk::SE3::identity(), 400, 1.0, 8.0);
  for (double noise : {0.0, 0.5, 1.0}) {
    const TwoViewScene scene = observe(rng, sdk::SE3::identity(), points, noise, 0.0);
    // Both views get independent noise: identical pixels up to noise.
    const TwoViewResult result = initialize_two_view(K, scene.pixels1, scene.pixels2, {});
    EXPECT_FALSE(result.success) << "noise " << noise;
    EXPECT_FALSE(result.failure.empty());
    EXPECT_TRUE(result.points_cam1.empty());
  }
}

TEST(GeometryTwoView, PureRotationAndTinyBaselineRefused) {
  test::SceneRng rng(25);
  const PinholeK K = test::test_camera();
  const auto points = test::points_in_view(rng, K, sdk::SE3::identity(), 500, 2.0, 8.0);
  const Eigen::Quaterniond turn = rng.rotation(5 * kDegToRad);
  // Pure rotation, then a 5 mm step with the same turn: parallax <= 0.15 degrees.
  for (const Eigen::Vector3d& t : {Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(0.005, 0, 0)}) {
    const TwoViewScene scene = observe(rng, sdk::SE3(turn, t), points, 0.7, 0.0);
    ASSERT_GT(scene.pixels1.size(), 200u);
    const TwoViewResult result = initialize_two_view(K, scene.pixels1, scene.pixels2, {});
    EXPECT_FALSE(result.success) << "baseline " << t.norm() << " m";
    EXPECT_FALSE(result.failure.empty());
  }
}

TEST(GeometryTwoView, DeterministicForAFixedSeed) {
  const TwoViewScene scene = general_scene(26, 0.2);
  const TwoViewResult a = initialize_two_view(test::test_camera(), scene.pixels1, scene.pixels2, {});
  const TwoViewResult b = initialize_two_view(test::test_camera(), scene.pixels1, scene.pixels2, {});
  ASSERT_TRUE(a.success);
  ASSERT_TRUE(b.success);
  EXPECT_EQ(a.T_cam2_cam1.matrix(), b.T_cam2_cam1.matrix());
  EXPECT_EQ(a.triangulated, b.triangulated);
}

TEST(GeometryTwoView, BadInputRefusedWithReason) {
  const PinholeK K = test::test_camera();
  const TwoViewScene scene = general_scene(27, 0.0);
  std::vector<Eigen::Vector2d> shorter(scene.pixels2.begin(), scene.pixels2.end() - 1);
  TwoViewResult result = initialize_two_view(K, scene.pixels1, shorter, {});
  EXPECT_FALSE(result.success);
  EXPECT_NE(result.failure.find("size"), std::string::npos) << result.failure;

  const std::vector<Eigen::Vector2d> few1(scene.pixels1.begin(), scene.pixels1.begin() + 20);
  const std::vector<Eigen::Vector2d> few2(scene.pixels2.begin(), scene.pixels2.begin() + 20);
  result = initialize_two_view(K, few1, few2, {});
  EXPECT_FALSE(result.success);
  EXPECT_NE(result.failure.find("too few"), std::string::npos) << result.failure;

  std::vector<Eigen::Vector2d> with_nan = scene.pixels1;
  with_nan[3].x() = std::numeric_limits<double>::quiet_NaN();
  result = initialize_two_view(K, with_nan, scene.pixels2, {});
  EXPECT_FALSE(result.success);
  EXPECT_NE(result.failure.find("non-finite"), std::string::npos) << result.failure;

  PinholeK bad = K;
  bad.fy = -1;
  EXPECT_FALSE(initialize_two_view(bad, scene.pixels1, scene.pixels2, {}).success);
}

}  // namespace
}  // namespace orbeez::orb
