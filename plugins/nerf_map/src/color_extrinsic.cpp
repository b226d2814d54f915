#include "color_extrinsic.h"

#include "atomic_file.h"

#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>

#include <Eigen/Geometry>

#include "pose_refinement.h"

namespace orbeez::nerf {

sdk::SE3 ColorExtrinsic::T_depth_color() const { return sdk::SE3(so3_exp(phi_), tau_); }

sdk::SE3 ColorExtrinsic::color_pose(const sdk::SE3& T_world_depth) const {
  if (zero()) return T_world_depth;
  // R_wc = R_wd Exp(phi), t_wc = t_wd + R_wd tau.
  const Eigen::Matrix3d R_wd = T_world_depth.rotation_matrix();
  return sdk::SE3(Eigen::Matrix3d(R_wd * so3_exp(phi_)), Eigen::Vector3d(T_world_depth.translation() + R_wd * tau_));
}

ColorExtrinsic::Vector6d ColorExtrinsic::ray_gradient(const Eigen::Matrix3d& R_world_depth, const Eigen::Vector3d& direction,
                                                      const Eigen::Vector3d& d_origin, const Eigen::Vector3d& d_direction,
                                                      double scale, const Eigen::Vector3d& phi) {
  Vector6d g;
  // o = s (t_wd + R_wd tau) + offset: dL/dtau = R_wd^T s dL/do.
  g.head<3>() = R_world_depth.transpose() * (scale * d_origin);
  // d' = Exp(R_wd J_l delta) d ~ d + (R_wd J_l delta) x d: dL = (R_wd J_l delta) . (d x dL/dd).
  g.tail<3>() = so3_left_jacobian(phi).transpose() * (R_world_depth.transpose() * direction.cross(d_direction));
  return g;
}

void ColorExtrinsic::accumulate(const std::vector<std::uint32_t>& ray_record, const std::vector<Eigen::Matrix3d>& R_world_depth,
                                const std::vector<float>& directions, const std::vector<float>& d_origins,
                                const std::vector<float>& d_directions, double scale) {
  for_each_ray_gradient(ray_record, R_world_depth.size(), directions, d_origins, d_directions,
                        [&](std::uint32_t k, const Eigen::Vector3d& d, const Eigen::Vector3d& go,
                            const Eigen::Vector3d& gd) {
                          gradient_ += ray_gradient(R_world_depth[k], d, go, gd, scale, phi_);
                        });
}

bool ColorExtrinsic::step() {
  const Vector6d g = gradient_;
  gradient_.setZero();
  if (g.isZero(0.0)) return false;
  const ColorExtrinsicOptions& o = options_;
  ++steps_;
  m_ = o.beta1 * m_ + (1.0 - o.beta1) * g;
  v_ = o.beta2 * v_ + (1.0 - o.beta2) * g.cwiseProduct(g);
  const double c1 = 1.0 - std::pow(o.beta1, static_cast<double>(steps_));
  const double c2 = 1.0 - std::pow(o.beta2, static_cast<double>(steps_));
  Vector6d update;
  for (int i = 0; i < 6; ++i) update[i] = (m_[i] / c1) / (std::sqrt(v_[i] / c2) + o.epsilon);
  tau_ -= o.translation_lr * update.head<3>();
  phi_ -= o.rotation_lr * update.tail<3>();
  return true;
}

sdk::Status ColorExtrinsic::write(const std::string& path) const {
  const Eigen::Quaterniond q = T_depth_color().rotation();
  char line[512];
  std::snprintf(line, sizeof(line),
                "# T_depth_color (colour camera in the depth camera's frame): tau (m), phi (rad); then its rotation "
                "qx qy qz qw\n%.17g %.17g %.17g %.17g %.17g %.17g\n%.12f %.12f %.12f %.12f\n",
                tau_.x(), tau_.y(), tau_.z(), phi_.x(), phi_.y(), phi_.z(), q.x(), q.y(), q.z(), q.w());
  return write_file_atomic(path, {line});
}

sdk::Status ColorExtrinsic::read(const std::string& path) {
  std::ifstream in(path);
  if (!in) return sdk::Status::not_found("nerf_map: no colour extrinsic file " + path);
  std::string comment, values;
  std::getline(in, comment);
  std::getline(in, values);
  std::istringstream row(values);
  Eigen::Vector3d tau, phi;
  if (!(row >> tau.x() >> tau.y() >> tau.z() >> phi.x() >> phi.y() >> phi.z()) || !tau.allFinite() || !phi.allFinite())
    return sdk::Status::invalid_argument("nerf_map: malformed colour extrinsic in " + path + ": '" + values + "'");
  set(tau, phi);
  return sdk::Status::ok();
}

}  // namespace orbeez::nerf
