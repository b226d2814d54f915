// Camera intrinsics. Pixel coordinates: (0,0) is the centre of the top-left pixel, u to the
// right, v down (OpenCV convention). A ray through pixel centre (u, v) of a W x H image uses
// (u, v) directly; samplers that want pixel centres of integer pixels pass u = x, v = y.
#pragma once

#include <array>
#include <cmath>
#include <string>

#include <Eigen/Core>
#include <Eigen/LU>  // Matrix2d::inverse / determinant

#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

enum class CameraModel : int {
  pinhole = 0,            // no distortion (distortion coefficients ignored)
  pinhole_radtan = 1,     // OpenCV's k1 k2 p1 p2 k3 (TUM fr1/fr2, EuRoC "radial-tangential")
};

// Value type. Intrinsics are in pixels of an image of width x height; distortion acts on
// normalised coordinates (OpenCV's model, so OpenCV calibrations can be copied verbatim).
struct Camera {
  CameraModel model = CameraModel::pinhole;
  int width = 0;
  int height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0;
  // k1, k2, p1, p2, k3 in OpenCV order; zero for an undistorted camera.
  std::array<double, 5> distortion{{0, 0, 0, 0, 0}};

  bool valid() const { return width > 0 && height > 0 && fx > 0 && fy > 0; }
  bool has_distortion() const {
    if (model == CameraModel::pinhole) return false;
    for (double d : distortion)
      if (d != 0.0) return true;
    return false;
  }

  // Distortion of normalised image coordinates (x, y) = (X/Z, Y/Z).
  Eigen::Vector2d distort(const Eigen::Vector2d& xy) const {
    if (!has_distortion()) return xy;
    const double k1 = distortion[0], k2 = distortion[1], p1 = distortion[2], p2 = distortion[3],
                 k3 = distortion[4];
    const double x = xy.x(), y = xy.y();
    const double r2 = x * x + y * y;
    const double radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    return {x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y};
  }

  // Inverse of distort by Newton's method on the analytic Jacobian. (Plain fixed-point iteration
  // contracts by only ~0.6 per step at EuRoC's corners and stopped 3e-5 px short after 20 steps.)
  // Converges to < 1e-9 px inside the image for TUM fr1 and EuRoC in a handful of steps; the
  // inverse is defined where the distortion is monotonic (inside the calibrated field of view).
  Eigen::Vector2d undistort(const Eigen::Vector2d& distorted) const {
    if (!has_distortion()) return distorted;
    const double k1 = distortion[0], k2 = distortion[1], p1 = distortion[2], p2 = distortion[3],
                 k3 = distortion[4];
    Eigen::Vector2d xy = distorted;
    for (int i = 0; i < 20; ++i) {
      const Eigen::Vector2d error = distort(xy) - distorted;
      if (error.squaredNorm() < 1e-28) break;
      const double x = xy.x(), y = xy.y();
      const double r2 = x * x + y * y;
      const double radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
      const double dradial = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3);  // d radial / d r^2
      Eigen::Matrix2d J;
      J(0, 0) = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x;
      J(0, 1) = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
      J(1, 0) = J(0, 1);
      J(1, 1) = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x;
      const double det = J.determinant();
      // Past the fold of the distortion the Jacobian degenerates: fall back to a fixed-point step.
      if (!(std::abs(det) > 1e-12)) {
        xy -= error;
        continue;
      }
      xy -= J.inverse() * error;
    }
    return xy;
  }

  // Camera-frame point (metres, z > 0; not checked - callers cull z <= 0) -> pixel, distortion
  // applied. The pixel may lie outside the image; callers test the bounds.
  Eigen::Vector2d project(const Eigen::Vector3d& p_cam) const {
    const Eigen::Vector2d xy = distort(Eigen::Vector2d(p_cam.x() / p_cam.z(), p_cam.y() / p_cam.z()));
    return {fx * xy.x() + cx, fy * xy.y() + cy};
  }

  // Pixel -> normalised, undistorted coordinates (x, y) with the point (x, y, 1) on the ray.
  Eigen::Vector2d pixel_to_normalized(const Eigen::Vector2d& uv) const {
    return undistort(Eigen::Vector2d((uv.x() - cx) / fx, (uv.y() - cy) / fy));
  }

  // Pixel + depth (metres along z) -> camera-frame point.
  Eigen::Vector3d unproject(const Eigen::Vector2d& uv, double depth) const {
    const Eigen::Vector2d xy = pixel_to_normalized(uv);
    return {xy.x() * depth, xy.y() * depth, depth};
  }

  // Unit-length viewing ray direction in the camera frame through pixel (u, v).
  Eigen::Vector3d ray_direction(const Eigen::Vector2d& uv) const {
    const Eigen::Vector2d xy = pixel_to_normalized(uv);
    return Eigen::Vector3d(xy.x(), xy.y(), 1.0).normalized();
  }

  // Same camera for an image scaled by `s` (s = 0.5 halves the resolution).
  Camera scaled(double s) const {
    Camera c = *this;
    c.width = static_cast<int>(std::lround(width * s));
    c.height = static_cast<int>(std::lround(height * s));
    // Pixel centres: u' + 0.5 = s (u + 0.5).
    c.fx = fx * s;
    c.fy = fy * s;
    c.cx = (cx + 0.5) * s - 0.5;
    c.cy = (cy + 0.5) * s - 0.5;
    return c;
  }
};

ORBEEZ_SDK_NAMESPACE_END
