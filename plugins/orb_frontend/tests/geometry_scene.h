// Synthetic scenes with exact ground truth for the geometry tests: a pinhole camera, random
// points in front of it, poses near the origin, Gaussian pixel noise, gross outliers.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>
#include <random>
#include <vector>

#include "orb_geometry.h"

namespace orbeez::orb::test {

inline constexpr double kDegToRad = 3.14159265358979323846 / 180.0;

// 640x480 TUM-like camera; bf = fx * 7.7 cm virtual baseline (ORB-SLAM2's TUM RGB-D setting 40).
inline PinholeK test_camera() {
  PinholeK K;
  K.fx = 520;
  K.fy = 515;
  K.cx = 320;
  K.cy = 240;
  K.bf = 40;
  return K;
}

inline bool in_image(const Eigen::Vector2d& uv) {
  return uv.x() >= 0 && uv.x() < 640 && uv.y() >= 0 && uv.y() < 480;
}

class SceneRng {
 public:
  explicit SceneRng(unsigned seed) : engine_(seed) {}
  double uniform(double lo, double hi) { return std::uniform_real_distribution<double>(lo, hi)(engine_); }
  double normal(double sigma) { return std::normal_distribution<double>(0.0, sigma)(engine_); }
  Eigen::Vector2d pixel_noise(double sigma) { return {normal(sigma), normal(sigma)}; }
  Eigen::Vector3d unit_vector() {
    Eigen::Vector3d v(normal(1), normal(1), normal(1));
    return v.normalized();
  }
  // A rotation of exactly `angle_rad` about a random axis.
  Eigen::Quaterniond rotation(double angle_rad) {
    return Eigen::Quaterniond(Eigen::AngleAxisd(angle_rad, unit_vector()));
  }
  // Perturbs T by exactly `translation` metres and `angle_rad` radians in random directions.
  sdk::SE3 perturb(const sdk::SE3& T, double translation, double angle_rad) {
    return sdk::SE3(rotation(angle_rad) * T.rotation(), T.translation() + translation * unit_vector());
  }
  std::mt19937& engine() { return engine_; }

 private:
  std::mt19937 engine_;
};

// Points in the frustum of a camera at T_world_cam: depth in [near, far] along its axis, pixel
// uniform over the image.
inline std::vector<Eigen::Vector3d> points_in_view(SceneRng& rng, const PinholeK& K,
                                                   const sdk::SE3& T_world_cam, int count, double near,
                                                   double far) {
  std::vector<Eigen::Vector3d> points;
  points.reserve(count);
  for (int i = 0; i < count; ++i) {
    const double z = rng.uniform(near, far);
    const double u = rng.uniform(10, 630), v = rng.uniform(10, 470);
    const Eigen::Vector3d p_cam((u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z);
    points.push_back(T_world_cam * p_cam);
  }
  return points;
}

inline double rotation_error_deg(const sdk::SE3& a, const sdk::SE3& b) {
  return sdk::rotation_angle(a.rotation() * b.rotation().conjugate()) / kDegToRad;
}

inline double angle_between_deg(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return std::atan2(a.cross(b).norm(), a.dot(b)) / kDegToRad;
}

}  // namespace orbeez::orb::test
