// Internal to orb_geometry: the reprojection residual of Eq. 6/8 with its analytic Jacobians, the
// SE3 manifold and the Ceres cost/loss terms shared by optimize_pose and bundle_adjust.
//
// A pose parameter block holds T_cam_world as 7 doubles: the quaternion in Eigen's coefficient
// order (x, y, z, w) then the translation. Its tangent is the left increment xi = (rho, phi) of
// sdk::SE3::exp (T <- exp(xi) T). The cost functions write their Jacobian w.r.t. that tangent
// directly into the first 6 columns of the 7-wide ambient Jacobian (column 6 zero) and the
// manifold's PlusJacobian is [I6; 0]: Ceres only ever uses the product J_ambient * PlusJacobian,
// which is then exactly the tangent Jacobian, without differentiating through the quaternion.
#pragma once

#include <ceres/ceres.h>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cmath>
#include <limits>

#include "orb_geometry.h"

namespace orbeez::orb::detail {

// A point closer than this to the camera plane (metres) is "behind": no residual is defined.
inline constexpr double kMinDepth = 1e-6;

inline void pack_pose(const sdk::SE3& T, double* x) {
  Eigen::Map<Eigen::Quaterniond>{x} = T.rotation();
  Eigen::Map<Eigen::Vector3d>{x + 4} = T.translation();
}

inline sdk::SE3 unpack_pose(const double* x) {
  return sdk::SE3(Eigen::Quaterniond(Eigen::Map<const Eigen::Quaterniond>(x)),
                  Eigen::Vector3d(Eigen::Map<const Eigen::Vector3d>(x + 4)));
}

// Measurement vector of an observation: (u, v) or, with depth, (u, v, u_r = u - bf / d), the
// virtual right coordinate of ORB-SLAM2's RGB-D mode that puts depth in pixel units.
template <int kRows>
Eigen::Matrix<double, kRows, 1> measurement(const PinholeK& K, const Eigen::Vector2d& pixel, double depth) {
  Eigen::Matrix<double, kRows, 1> z;
  z(0) = pixel.x();
  z(1) = pixel.y();
  if constexpr (kRows == 3) z(2) = pixel.x() - K.bf / depth;
  return z;
}

// Whether an observation uses the 3-row RGB-D residual.
inline bool uses_depth(const PinholeK& K, double depth) { return depth > 0 && K.bf > 0; }

// residual = sqrt_info * (measured - predicted) with predicted = pi(T_cam_world * X) (and its
// virtual right coordinate). J_pose (kRows x 7, row-major; may be null) is w.r.t. the left
// tangent in columns 0-5: d p_cam / d xi = [I | -[p_cam]x]. J_point (kRows x 3, row-major; may be
// null) is w.r.t. X: d p_cam / d X = R. Returns whether the point is in front of the camera;
// the outputs are only written when it is.
template <int kRows>
bool evaluate_observation(const PinholeK& K, const double* pose, const double* point,
                          const Eigen::Matrix<double, kRows, 1>& measured, double sqrt_info, double* residual,
                          double* J_pose, double* J_point) {
  const Eigen::Map<const Eigen::Quaterniond> q(pose);
  const Eigen::Map<const Eigen::Vector3d> t(pose + 4);
  const Eigen::Map<const Eigen::Vector3d> X(point);
  const Eigen::Vector3d p = q * X + t;
  if (!(p.z() > kMinDepth)) return false;
  const double iz = 1.0 / p.z();
  Eigen::Matrix<double, kRows, 1> predicted;
  predicted(0) = K.fx * p.x() * iz + K.cx;
  predicted(1) = K.fy * p.y() * iz + K.cy;
  if constexpr (kRows == 3) predicted(2) = predicted(0) - K.bf * iz;
  Eigen::Map<Eigen::Matrix<double, kRows, 1>>{residual} = sqrt_info * (measured - predicted);
  if (J_pose == nullptr && J_point == nullptr) return true;

  // d residual / d p_cam = -sqrt_info * d predicted / d p_cam.
  Eigen::Matrix<double, kRows, 3> J_p;
  const double iz2 = iz * iz;
  J_p.row(0) << K.fx * iz, 0.0, -K.fx * p.x() * iz2;
  J_p.row(1) << 0.0, K.fy * iz, -K.fy * p.y() * iz2;
  if constexpr (kRows == 3) J_p.row(2) << K.fx * iz, 0.0, -K.fx * p.x() * iz2 + K.bf * iz2;
  J_p *= -sqrt_info;
  if (J_pose != nullptr) {
    Eigen::Map<Eigen::Matrix<double, kRows, 7, Eigen::RowMajor>> J(J_pose);
    J.template leftCols<3>() = J_p;
    J.template middleCols<3>(3) = -J_p * hat(p);
    J.col(6).setZero();
  }
  if (J_point != nullptr) {
    Eigen::Map<Eigen::Matrix<double, kRows, 3, Eigen::RowMajor>>{J_point} = J_p * q.toRotationMatrix();
  }
  return true;
}

// Left-multiplied SE3 increment on the 7-double pose block (see the file comment).
class LeftSe3Manifold final : public ceres::Manifold {
 public:
  int AmbientSize() const override { return 7; }
  int TangentSize() const override { return 6; }
  bool Plus(const double* x, const double* delta, double* x_plus) const override {
    const Eigen::Matrix<double, 6, 1> xi = Eigen::Map<const Eigen::Matrix<double, 6, 1>>(delta);
    pack_pose(sdk::SE3::exp(xi) * unpack_pose(x), x_plus);
    return true;
  }
  bool PlusJacobian(const double* /*x*/, double* jacobian) const override {
    Eigen::Map<Eigen::Matrix<double, 7, 6, Eigen::RowMajor>> J(jacobian);
    J.setZero();
    J.topRows<6>().setIdentity();
    return true;
  }
  bool Minus(const double* y, const double* x, double* y_minus_x) const override {
    Eigen::Map<Eigen::Matrix<double, 6, 1>>{y_minus_x} = (unpack_pose(y) * unpack_pose(x).inverse()).log();
    return true;
  }
  bool MinusJacobian(const double* /*x*/, double* jacobian) const override {
    Eigen::Map<Eigen::Matrix<double, 6, 7, Eigen::RowMajor>> J(jacobian);
    J.setZero();
    J.leftCols<6>().setIdentity();
    return true;
  }
};

// Huber kernel that can be switched to the plain quadratic between solves (ORB-SLAM2 drops the
// robust kernel in the last rounds). ceres::HuberLoss(a) is rho(s) = s for s <= a^2, else
// 2 a sqrt(s) - a^2 on the squared whitened residual s = chi2, so a = sqrt(chi2 threshold)
// matches g2o's Huber delta.
class SwitchableHuberLoss final : public ceres::LossFunction {
 public:
  explicit SwitchableHuberLoss(double delta) : huber_(delta) {}
  void Evaluate(double s, double rho[3]) const override {
    if (enabled) {
      huber_.Evaluate(s, rho);
    } else {
      rho[0] = s;
      rho[1] = 1.0;
      rho[2] = 0.0;
    }
  }
  bool enabled = true;

 private:
  ceres::HuberLoss huber_;
};

// Pose-only term (Eq. 6): the map point is a constant. `active == false` contributes nothing
// (zero residual and Jacobian), so one Ceres problem serves every re-classification round.
template <int kRows>
class PoseOnlyCost final : public ceres::SizedCostFunction<kRows, 7> {
 public:
  PoseOnlyCost(const PinholeK& K, const Eigen::Vector3d& point_world,
               const Eigen::Matrix<double, kRows, 1>& measured, double sqrt_info)
      : K_(K), point_(point_world), measured_(measured), sqrt_info_(sqrt_info) {}

  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    double* J = jacobians != nullptr ? jacobians[0] : nullptr;
    if (!active) {
      Eigen::Map<Eigen::Matrix<double, kRows, 1>>(residuals).setZero();
      if (J != nullptr) Eigen::Map<Eigen::Matrix<double, kRows, 7, Eigen::RowMajor>>(J).setZero();
      return true;
    }
    // A point pushed behind the camera by a trial step makes Ceres reject that step.
    return evaluate_observation<kRows>(K_, parameters[0], point_.data(), measured_, sqrt_info_, residuals, J,
                                       nullptr);
  }

  // chi2 = e^T Omega e at a pose; +inf when the point is behind the camera.
  double chi2(const double* pose) const {
    Eigen::Matrix<double, kRows, 1> r;
    if (!evaluate_observation<kRows>(K_, pose, point_.data(), measured_, sqrt_info_, r.data(), nullptr,
                                     nullptr)) {
      return std::numeric_limits<double>::infinity();
    }
    return r.squaredNorm();
  }

  bool active = true;

 private:
  PinholeK K_;
  Eigen::Vector3d point_;
  Eigen::Matrix<double, kRows, 1> measured_;
  double sqrt_info_;
};

// Bundle-adjustment term (Eq. 8): pose and point both free (either may be held constant).
template <int kRows>
class PosePointCost final : public ceres::SizedCostFunction<kRows, 7, 3> {
 public:
  PosePointCost(const PinholeK& K, const Eigen::Matrix<double, kRows, 1>& measured, double sqrt_info)
      : K_(K), measured_(measured), sqrt_info_(sqrt_info) {}

  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    double* J_pose = jacobians != nullptr ? jacobians[0] : nullptr;
    double* J_point = jacobians != nullptr ? jacobians[1] : nullptr;
    return evaluate_observation<kRows>(K_, parameters[0], parameters[1], measured_, sqrt_info_, residuals,
                                       J_pose, J_point);
  }

  double chi2(const double* pose, const double* point) const {
    Eigen::Matrix<double, kRows, 1> r;
    if (!evaluate_observation<kRows>(K_, pose, point, measured_, sqrt_info_, r.data(), nullptr, nullptr)) {
      return std::numeric_limits<double>::infinity();
    }
    return r.squaredNorm();
  }

 private:
  PinholeK K_;
  Eigen::Matrix<double, kRows, 1> measured_;
  double sqrt_info_;
};

// True when K can project (finite, positive focal lengths).
inline bool valid_intrinsics(const PinholeK& K) {
  return std::isfinite(K.fx) && std::isfinite(K.fy) && std::isfinite(K.cx) && std::isfinite(K.cy) &&
         K.fx > 0 && K.fy > 0 && std::isfinite(K.bf) && K.bf >= 0;
}

}  // namespace orbeez::orb::detail
