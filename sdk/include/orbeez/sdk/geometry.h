// Rigid transforms. Naming convention used everywhere in Orbeez: T_a_b maps the coordinates of
// a point expressed in frame b into frame a (p_a = T_a_b * p_b), so T_world_cam is the camera's
// pose (camera-to-world) and T_a_c = T_a_b * T_b_c. Units are metres and radians.
//
// Camera frame convention (OpenCV / TUM / ORB-SLAM): x right, y down, z forward (optical axis).
// Dataset readers convert other conventions (OpenGL/Blender: y up, looking down -z) to this one.
#pragma once

#include <algorithm>
#include <cmath>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

// A rotation (unit quaternion) and a translation, double precision. Value type; the quaternion
// is normalised on construction, its sign is not canonical (q and -q are the same rotation).
class SE3 {
 public:
  EIGEN_MAKE_ALIGNED_OPERATOR_NEW

  SE3() : q_(Eigen::Quaterniond::Identity()), t_(Eigen::Vector3d::Zero()) {}
  SE3(const Eigen::Quaterniond& q, const Eigen::Vector3d& t) : q_(q.normalized()), t_(t) {}
  SE3(const Eigen::Matrix3d& R, const Eigen::Vector3d& t) : q_(Eigen::Quaterniond(R).normalized()), t_(t) {}
  // From a 4x4 homogeneous matrix whose top-left block is a rotation (re-orthonormalised).
  static SE3 from_matrix(const Eigen::Matrix4d& T) {
    Eigen::Matrix3d R = T.topLeftCorner<3, 3>();
    return SE3(Eigen::Quaterniond(R).normalized(), T.topRightCorner<3, 1>());
  }
  static SE3 identity() { return SE3(); }

  const Eigen::Quaterniond& rotation() const { return q_; }
  Eigen::Matrix3d rotation_matrix() const { return q_.toRotationMatrix(); }
  const Eigen::Vector3d& translation() const { return t_; }
  Eigen::Matrix4d matrix() const {
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    T.topLeftCorner<3, 3>() = rotation_matrix();
    T.topRightCorner<3, 1>() = t_;
    return T;
  }

  SE3 inverse() const {
    const Eigen::Quaterniond qi = q_.conjugate();
    return SE3(qi, -(qi * t_));
  }
  SE3 operator*(const SE3& other) const { return SE3(q_ * other.q_, q_ * other.t_ + t_); }
  Eigen::Vector3d operator*(const Eigen::Vector3d& p) const { return q_ * p + t_; }

  // Exponential map of a twist xi = (rho, phi) (translation first, then rotation vector), as
  // in Barfoot's "State Estimation for Robotics" (Eq. 7.85). Used for small pose updates:
  // exp(xi) * T perturbs in the left (world) frame, T * exp(xi) in the right (body) frame; a
  // component that exchanges Jacobians says which one it uses.
  static SE3 exp(const Eigen::Matrix<double, 6, 1>& xi) {
    const Eigen::Vector3d rho = xi.head<3>();
    const Eigen::Vector3d phi = xi.tail<3>();
    const double theta = phi.norm();
    Eigen::Matrix3d phi_hat;
    phi_hat << 0, -phi.z(), phi.y(), phi.z(), 0, -phi.x(), -phi.y(), phi.x(), 0;
    Eigen::Matrix3d V;
    Eigen::Quaterniond q;
    if (theta < 1e-9) {
      V = Eigen::Matrix3d::Identity() + 0.5 * phi_hat;
      q = Eigen::Quaterniond(1.0, 0.5 * phi.x(), 0.5 * phi.y(), 0.5 * phi.z()).normalized();
    } else {
      // (1 - cos t) / t^2 written as 2 sin^2(t/2) / t^2: the plain form cancels to 0 below
      // t ~ 1e-8 and would drop the first-order coupling of rotation into translation.
      const double s = std::sin(0.5 * theta) / theta;
      const double a = 2.0 * s * s;
      // (t - sin t) / t^3 cancels catastrophically for small t; use its Taylor series there.
      const double t2 = theta * theta;
      const double b = theta < 1e-3 ? (1.0 / 6.0) * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0))
                                     : (theta - std::sin(theta)) / (t2 * theta);
      V = Eigen::Matrix3d::Identity() + a * phi_hat + b * phi_hat * phi_hat;
      q = Eigen::Quaterniond(Eigen::AngleAxisd(theta, phi / theta));
    }
    return SE3(q, V * rho);
  }

  // Logarithm: the inverse of exp (rotation angle kept in [0, pi]).
  Eigen::Matrix<double, 6, 1> log() const {
    Eigen::AngleAxisd aa(q_);
    double theta = aa.angle();
    Eigen::Vector3d axis = aa.axis();
    constexpr double kPi = 3.14159265358979323846;  // M_PI is POSIX, not standard C++
    if (theta > kPi) {
      theta = 2.0 * kPi - theta;
      axis = -axis;
    }
    const Eigen::Vector3d phi = theta * axis;
    Eigen::Matrix3d phi_hat;
    phi_hat << 0, -phi.z(), phi.y(), phi.z(), 0, -phi.x(), -phi.y(), phi.x(), 0;
    Eigen::Matrix3d V_inv;
    if (theta < 1e-9) {
      V_inv = Eigen::Matrix3d::Identity() - 0.5 * phi_hat;
    } else {
      const double half = 0.5 * theta;
      const double c = (1.0 - half * std::cos(half) / std::sin(half)) / (theta * theta);
      V_inv = Eigen::Matrix3d::Identity() - 0.5 * phi_hat + c * phi_hat * phi_hat;
    }
    Eigen::Matrix<double, 6, 1> xi;
    xi.head<3>() = V_inv * t_;
    xi.tail<3>() = phi;
    return xi;
  }

 private:
  Eigen::Quaterniond q_;
  Eigen::Vector3d t_;
};

// Angle of a rotation in radians, in [0, pi]. atan2 rather than 2 acos(|w|): acos loses all
// precision near w = 1, i.e. for the small rotation errors that RPE measures.
inline double rotation_angle(const Eigen::Quaterniond& q) {
  return 2.0 * std::atan2(q.vec().norm(), std::abs(q.w()));
}

ORBEEZ_SDK_NAMESPACE_END
