// A shared colour-camera extrinsic learned from the photometric loss: one rig calibration
// T_depth_color for every keyframe, for RGB-D data whose keyframe poses are the depth camera's
// (7-Scenes: KinectFusion's poses) while the colour images come from a second camera a few
// centimetres and degrees away. The training rays of keyframe k start at the colour camera
//   T_world_color,k = T_world_depth,k * T_depth_color
// and colour renders go through T_world_cam * T_depth_color (depth / opacity renders stay at the
// requested pose, which is the depth camera's). Six parameters fitted by all keyframes' rays
// together, where per-keyframe pose refinement (pose_refinement.h) spends six per keyframe on
// what is one rigid offset.
//
// Parametrisation (depth camera frame): T_depth_color = (Exp(phi), tau), so tau is the colour
// camera's centre in the depth camera's frame and phi its rotation. With R_wd, t_wd the depth
// camera's pose of a keyframe: R_wc = R_wd Exp(phi), t_wc = t_wd + R_wd tau. The field space is
// p_field = s p_world + offset with R_field = R_world, so a training ray has o = s t_wc + offset
// and d = R_wc d_cam. From the backend's dL/do, dL/dd of a ray (field units):
//   dL/dtau = R_wd^T (s dL/do)
//   dL/dphi = J_l(phi)^T R_wd^T (d x dL/dd)
// (Exp(phi + delta) = Exp(J_l(phi) delta) Exp(phi), so d' = Exp(R_wd J_l delta) d, a rotation of
// the ray about the colour camera's centre by R_wd J_l delta in the world frame: the same cross
// product as pose_refinement.h's, turned into the depth frame). Summed over every ray of the
// step; one bias-corrected Adam step with separate rotation and translation step sizes.
//
// Threads: used by the engine's thread only.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "orbeez/sdk/geometry.h"
#include "orbeez/sdk/status.h"

namespace orbeez::nerf {

// Written by Map::save next to the snapshot when the extrinsic is learned.
constexpr const char* kColorExtrinsicFile = "color_extrinsic.txt";

struct ColorExtrinsicOptions {
  bool enabled = false;
  double rotation_lr = 1e-4;     // radians per Adam step (about)
  double translation_lr = 1e-4;  // metres per Adam step (about)
  std::uint64_t start_step = 200;  // training steps of the field alone before the extrinsic moves
  double beta1 = 0.9, beta2 = 0.999, epsilon = 1e-12;
};

class ColorExtrinsic {
 public:
  using Vector6d = Eigen::Matrix<double, 6, 1>;
  explicit ColorExtrinsic(const ColorExtrinsicOptions& options = {}) : options_(options) {}
  const ColorExtrinsicOptions& options() const { return options_; }
  bool active(std::uint64_t step) const { return options_.enabled && step >= options_.start_step; }

  const Eigen::Vector3d& tau() const { return tau_; }
  const Eigen::Vector3d& phi() const { return phi_; }
  void set(const Eigen::Vector3d& tau, const Eigen::Vector3d& phi) {
    tau_ = tau;
    phi_ = phi;
  }
  bool zero() const { return tau_.isZero(0.0) && phi_.isZero(0.0); }
  std::uint64_t steps() const { return steps_; }
  sdk::SE3 T_depth_color() const;
  // T_world_depth * T_depth_color; exactly T_world_depth while the extrinsic is zero (so a map
  // with the option off, or before its first step, trains and renders bit for bit as without it).
  sdk::SE3 color_pose(const sdk::SE3& T_world_depth) const;

  // dL/d(tau, phi) of one ray: its field-space direction, dL/do, dL/dd, the world -> field scale
  // and the rotation R_world_depth of its keyframe's (depth camera) pose.
  static Vector6d ray_gradient(const Eigen::Matrix3d& R_world_depth, const Eigen::Vector3d& direction,
                               const Eigen::Vector3d& d_origin, const Eigen::Vector3d& d_direction, double scale,
                               const Eigen::Vector3d& phi);
  // Sums every ray's gradient: ray_record[i] indexes R_world_depth (~0u or out of range: none);
  // directions, d_origins, d_directions are rays x 3 (field space).
  void accumulate(const std::vector<std::uint32_t>& ray_record, const std::vector<Eigen::Matrix3d>& R_world_depth,
                  const std::vector<float>& directions, const std::vector<float>& d_origins,
                  const std::vector<float>& d_directions, double scale);
  const Vector6d& gradient() const { return gradient_; }
  // One Adam step on the summed gradient, which it then clears; false (nothing moved) when the
  // gradient is zero.
  bool step();

  // The extrinsic as a text file in a map's folder (the snapshot format stays as it is): after a
  // comment line, "tau_x tau_y tau_z phi_x phi_y phi_z" (metres, radians; exact to the last bit)
  // and "qx qy qz qw" of T_depth_color's rotation for reading by eye.
  sdk::Status write(const std::string& path) const;
  sdk::Status read(const std::string& path);

 private:
  ColorExtrinsicOptions options_;
  Eigen::Vector3d tau_ = Eigen::Vector3d::Zero(), phi_ = Eigen::Vector3d::Zero();
  Vector6d m_ = Vector6d::Zero(), v_ = Vector6d::Zero(), gradient_ = Vector6d::Zero();
  std::uint64_t steps_ = 0;
};

}  // namespace orbeez::nerf
