// triangulate_dlt and projection_matrix against exact synthetic points.
#include <gtest/gtest.h>

#include <algorithm>
#include <vector>

#include "geometry_scene.h"
#include "orb_geometry.h"

namespace orbeez::orb {
namespace {

TEST(GeometryTriangulation, ProjectionMatrixMapsWorldPointsToPixels) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(1);
  const sdk::SE3 T_cam_world(rng.rotation(0.7), Eigen::Vector3d(0.3, -1.0, 2.0));
  const Eigen::Matrix<double, 3, 4> P = projection_matrix(K, T_cam_world);
  for (int i = 0; i < 10; ++i) {
    const Eigen::Vector3d X(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3));
    const Eigen::Vector3d x = P * X.homogeneous();
    const Eigen::Vector3d p_cam = T_cam_world * X;
    EXPECT_NEAR(x.z(), p_cam.z(), 1e-9);
    if (std::abs(p_cam.z()) > 0.1) {
      EXPECT_NEAR((x.hnormalized() - K.project(p_cam)).norm(), 0.0, 1e-8);
    }
  }
}

TEST(GeometryTriangulation, ExactPixelsGiveExactPoints) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(2);
  const sdk::SE3 T1 = sdk::SE3::identity();
  const sdk::SE3 T2(rng.rotation(0.1), Eigen::Vector3d(-0.4, 0.05, 0.02));
  const auto points = test::points_in_view(rng, K, T1.inverse(), 200, 1.0, 10.0);
  const auto P1 = projection_matrix(K, T1), P2 = projection_matrix(K, T2);
  for (const Eigen::Vector3d& X : points) {
    Eigen::Vector3d estimate;
    ASSERT_TRUE(triangulate_dlt(P1, P2, K.project(T1 * X), K.project(T2 * X), estimate));
    EXPECT_LT((estimate - X).norm(), 1e-7 * X.norm());
  }
}

// With 0.7 px noise the depth error follows the stereo law dZ ~ Z^2 / (f b) * sigma_disparity.
TEST(GeometryTriangulation, NoisyPixelsWithinStereoErrorBound) {
  const PinholeK K = test::test_camera();
  test::SceneRng rng(3);
  const double baseline = 0.5;
  const sdk::SE3 T1 = sdk::SE3::identity();
  const sdk::SE3 T2(Eigen::Quaterniond::Identity(), Eigen::Vector3d(-baseline, 0, 0));
  const auto P1 = projection_matrix(K, T1), P2 = projection_matrix(K, T2);
  std::vector<double> normalized_errors;
  for (int i = 0; i < 500; ++i) {
    const Eigen::Vector3d X = test::points_in_view(rng, K, T1, 1, 2.0, 5.0)[0];
    if (!test::in_image(K.project(T2 * X))) continue;
    Eigen::Vector3d estimate;
    ASSERT_TRUE(triangulate_dlt(P1, P2, K.project(T1 * X) + rng.pixel_noise(0.7),
                                K.project(T2 * X) + rng.pixel_noise(0.7), estimate));
    const double expected_sigma = X.z() * X.z() / (K.fx * baseline) * 0.7 * std::sqrt(2.0);
    normalized_errors.push_back(std::abs(estimate.z() - X.z()) / expected_sigma);
  }
  ASSERT_GT(normalized_errors.size(), 200u);
  std::nth_element(normalized_errors.begin(), normalized_errors.begin() + normalized_errors.size() / 2,
                   normalized_errors.end());
  // Median of |N(0,1)| is 0.674.
  EXPECT_NEAR(normalized_errors[normalized_errors.size() / 2], 0.674, 0.15);
}

TEST(GeometryTriangulation, ParallelRaysAreRefused) {
  const PinholeK K = test::test_camera();
  const sdk::SE3 T1 = sdk::SE3::identity();
  const sdk::SE3 T2(Eigen::Quaterniond::Identity(), Eigen::Vector3d(-0.5, 0.1, 0));
  // The same direction seen from two translated cameras: the rays meet only at infinity.
  const Eigen::Vector3d direction(0.1, -0.05, 1.0);
  const Eigen::Vector2d pixel = K.project(direction);
  Eigen::Vector3d estimate;
  EXPECT_FALSE(triangulate_dlt(projection_matrix(K, T1), projection_matrix(K, T2), pixel, pixel, estimate));
  const Eigen::Vector2d nan_pixel(std::numeric_limits<double>::quiet_NaN(), 1.0);
  EXPECT_FALSE(
      triangulate_dlt(projection_matrix(K, T1), projection_matrix(K, T2), nan_pixel, pixel, estimate));
}

}  // namespace
}  // namespace orbeez::orb
