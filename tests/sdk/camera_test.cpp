// Camera model against ground truth: distortion round trips over whole images of real
// calibrations, a hand-derived OpenCV-model value, projection round trips, and the pixel-centre
// convention of scaled().
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <string>

#include "orbeez/sdk/camera.h"

namespace orbeez {
namespace {

using sdk::Camera;
using sdk::CameraModel;

Camera make_camera(int w, int h, double fx, double fy, double cx, double cy, std::array<double, 5> d) {
  Camera c;
  c.model = CameraModel::pinhole_radtan;
  c.width = w;
  c.height = h;
  c.fx = fx;
  c.fy = fy;
  c.cx = cx;
  c.cy = cy;
  c.distortion = d;
  return c;
}

// TUM RGB-D fr1 (freiburg1) colour camera and EuRoC MAV cam0, as published with the datasets.
Camera tum_fr1() {
  return make_camera(640, 480, 517.3, 516.5, 318.6, 255.3, {0.2624, -0.9531, -0.0054, 0.0026, 1.1633});
}
Camera euroc_cam0() {
  return make_camera(752, 480, 458.654, 457.296, 367.215, 248.375,
                     {-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0});
}

class CameraRoundTrip : public ::testing::TestWithParam<const char*> {
 protected:
  Camera camera() const { return std::string(GetParam()) == "tum_fr1" ? tum_fr1() : euroc_cam0(); }
};

// Every 4th pixel plus the last row and column, so the corners (strongest distortion) are in.
template <typename F>
void for_each_grid_pixel(const Camera& c, F&& f) {
  for (int v = 0;; v = std::min(v + 4, c.height - 1)) {
    for (int u = 0;; u = std::min(u + 4, c.width - 1)) {
      f(Eigen::Vector2d(u, v));
      if (u == c.width - 1) break;
    }
    if (v == c.height - 1) break;
  }
}

TEST_P(CameraRoundTrip, UndistortThenDistortReturnsThePixel) {
  const Camera c = camera();
  double worst = 0.0;
  for_each_grid_pixel(c, [&](const Eigen::Vector2d& uv) {
    const Eigen::Vector2d distorted((uv.x() - c.cx) / c.fx, (uv.y() - c.cy) / c.fy);
    const Eigen::Vector2d back = c.distort(c.undistort(distorted));
    const double err_px = std::hypot((back.x() - distorted.x()) * c.fx, (back.y() - distorted.y()) * c.fy);
    worst = std::max(worst, err_px);
  });
  EXPECT_LT(worst, 1e-6) << "worst round-trip error in pixels";
}

TEST_P(CameraRoundTrip, DistortThenUndistortReturnsTheNormalisedPoint) {
  // Undistorted points that land inside the image: take them from the pixel grid.
  const Camera c = camera();
  double worst = 0.0;
  for_each_grid_pixel(c, [&](const Eigen::Vector2d& uv) {
    const Eigen::Vector2d xy = c.pixel_to_normalized(uv);
    const Eigen::Vector2d again = c.undistort(c.distort(xy));
    worst = std::max(worst, (again - xy).norm() * c.fx);
  });
  EXPECT_LT(worst, 1e-6);
}

TEST_P(CameraRoundTrip, ProjectInvertsUnproject) {
  const Camera c = camera();
  double worst = 0.0;
  for (double depth : {0.1, 1.0, 7.5}) {
    for_each_grid_pixel(c, [&](const Eigen::Vector2d& uv) {
      const Eigen::Vector3d p = c.unproject(uv, depth);
      ASSERT_DOUBLE_EQ(p.z(), depth);  // depth is z, not distance along the ray
      worst = std::max(worst, (c.project(p) - uv).norm());
      // The viewing ray is the same line, unit length.
      const Eigen::Vector3d ray = c.ray_direction(uv);
      ASSERT_NEAR(ray.norm(), 1.0, 1e-12);
      ASSERT_LT((ray - p.normalized()).norm(), 1e-12);
    });
  }
  EXPECT_LT(worst, 1e-6);
}

INSTANTIATE_TEST_SUITE_P(RealCalibrations, CameraRoundTrip, ::testing::Values("tum_fr1", "euroc_cam0"),
                         [](const auto& info) { return std::string(info.param); });

TEST(Camera, DistortMatchesTheOpenCvModelByHand) {
  // OpenCV's radial-tangential model (what cv::projectPoints computes; calib3d is not linked
  // here) for TUM fr1 at normalised (x, y) = (0.3, -0.2), worked out exactly:
  //   r^2    = 0.09 + 0.04 = 0.13
  //   radial = 1 + 0.2624*0.13 - 0.9531*0.13^2 + 1.1633*0.13^3
  //          = 1 + 0.034112 - 0.01610739 + 0.0025557701 = 1.0205603801
  //   x_d = x*radial + 2*p1*x*y + p2*(r^2 + 2x^2) = 0.30616811403 + 0.000648 + 0.000806 = 0.30762211403
  //   y_d = y*radial + p1*(r^2 + 2y^2) + 2*p2*x*y = -0.20411207602 - 0.001134 - 0.000312 = -0.20555807602
  //   u = 517.3 * x_d + 318.6 = 477.732919587719,  v = 516.5 * y_d + 255.3 = 149.129253735670
  const Camera c = tum_fr1();
  const Eigen::Vector2d d = c.distort(Eigen::Vector2d(0.3, -0.2));
  EXPECT_NEAR(d.x(), 0.30762211403, 1e-14);
  EXPECT_NEAR(d.y(), -0.20555807602, 1e-14);
  const Eigen::Vector2d uv = c.project(Eigen::Vector3d(0.3 * 2.0, -0.2 * 2.0, 2.0));
  EXPECT_NEAR(uv.x(), 477.732919587719, 1e-9);
  EXPECT_NEAR(uv.y(), 149.129253735670, 1e-9);
}

TEST(Camera, PinholeModelIgnoresCoefficients) {
  Camera c = tum_fr1();
  c.model = CameraModel::pinhole;
  EXPECT_FALSE(c.has_distortion());
  EXPECT_EQ(c.distort(Eigen::Vector2d(0.3, -0.2)), Eigen::Vector2d(0.3, -0.2));
  const Eigen::Vector2d uv = c.project(Eigen::Vector3d(1.0, 0.5, 2.0));
  EXPECT_NEAR(uv.x(), 517.3 * 0.5 + 318.6, 1e-12);
  EXPECT_NEAR(uv.y(), 516.5 * 0.25 + 255.3, 1e-12);
  Camera zero = tum_fr1();
  zero.distortion = {0, 0, 0, 0, 0};
  EXPECT_FALSE(zero.has_distortion());
  EXPECT_TRUE(tum_fr1().has_distortion());
  EXPECT_TRUE(tum_fr1().valid());
  EXPECT_FALSE(Camera().valid());
}

TEST(Camera, ScaledKeepsPixelCentres) {
  // Pixel (u, v) covers [u - 0.5, u + 0.5): at scale s the same scene point falls on
  // (u + 0.5) s - 0.5, for distorted and undistorted cameras alike.
  for (const Camera& c : {tum_fr1(), euroc_cam0()}) {
    for (double s : {0.5, 0.25, 2.0}) {
      const Camera cs = c.scaled(s);
      EXPECT_EQ(cs.width, static_cast<int>(std::lround(c.width * s)));
      EXPECT_EQ(cs.height, static_cast<int>(std::lround(c.height * s)));
      EXPECT_EQ(cs.distortion, c.distortion);
      for (const Eigen::Vector3d& p : {Eigen::Vector3d(0.1, -0.2, 1.0), Eigen::Vector3d(-0.9, 0.6, 3.0),
                                       Eigen::Vector3d(0, 0, 1)}) {
        const Eigen::Vector2d uv = c.project(p);
        const Eigen::Vector2d expected = (uv.array() + 0.5) * s - 0.5;
        EXPECT_LT((cs.project(p) - expected).norm(), 1e-9) << "scale " << s;
      }
    }
  }
  // The top-left pixel's outer corner (-0.5, -0.5) stays the image corner.
  const Camera half = tum_fr1().scaled(0.5);
  const Eigen::Vector3d p = tum_fr1().unproject(Eigen::Vector2d(-0.5, -0.5), 1.0);
  EXPECT_LT((half.project(p) - Eigen::Vector2d(-0.5, -0.5)).norm(), 1e-9);
}

}  // namespace
}  // namespace orbeez
