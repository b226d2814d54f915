// Photometric pose refinement (the L_rpj + L_pht variant of Orbeez-SLAM's ablation, Tab. IV): the
// keyframe poses the NeRF trains on get small se(3) corrections optimised by the photometric loss
// L_pht (Eq. 10) through Eq. 9's ray r = o + t d, next to the field. Off by default: the paper
// keeps the poses of L_rpj (bundle adjustment) alone, since L_pht converges slowly online.
//
// Parametrisation, per keyframe, around the pose the front end gave (its "base"):
//   R = Exp(phi) R_base,  t = t_base + tau      (T_world_cam, world frame, metres / radians)
// so the correction rotates the camera about its own centre (the ray origins stay) and moves the
// centre independently. The field space is p_field = s p_world + offset (field_space.h) with
// R_field_cam = R_world_cam, so a ray is o = s t + offset, d = R d_cam, and from the backend's
// dL/do, dL/dd (field units; compute_backend.h's ray_gradients):
//   dL/dtau = s dL/do,   dL/dphi = J_l(phi)^T (d x dL/dd)
// (d' = Exp(J_l(phi) delta) d for phi + delta: the rotation's first-order change is a cross
// product, J_l is SO(3)'s left Jacobian). Each keyframe's gradient is the sum over the step's rays
// drawn from it; Adam (bias-corrected) updates tau and phi with separate step sizes, since one
// Adam step moves a parameter by about its learning rate.
//
// Threads: used by the engine's thread only (the host serialises a Map's calls).
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "orbeez/sdk/geometry.h"

namespace orbeez::nerf {

struct PoseRefinementOptions {
  bool enabled = false;
  double rotation_lr = 1e-3;     // radians per Adam step (about)
  double translation_lr = 1e-3;  // metres per Adam step (about)
  std::uint64_t start_step = 200;  // training steps of the field alone before poses move
  // The first keyframes (in arrival order) keep their poses: at least the first one fixes the
  // gauge as bundle adjustment does; more anchor the map (e.g. keyframes outside a local window).
  std::uint32_t fixed_keyframes = 1;
  // A Gaussian prior pulling each correction towards the front end's pose, so refinement moves a
  // keyframe only as far as the photometric loss insists. Per training ray r of keyframe k(r) the
  // loss gains 1/2 (prior_translation_weight |tau_k|^2 + prior_rotation_weight |phi_k|^2) (MSE
  // units per m^2 / rad^2), averaged over the step's rays like the colour loss (a mean over rays),
  // so keyframe k's gradient gains (n_k / N) (w_t tau_k, w_r phi_k) with n_k of the step's N rays
  // on it: the balance with the data term does not depend on the ray count or the number of
  // keyframes. 0 = off (the update is then exactly as without it).
  double prior_translation_weight = 0.0;
  double prior_rotation_weight = 0.0;
  double beta1 = 0.9, beta2 = 0.999, epsilon = 1e-12;
};

// SO(3) exponential and left Jacobian (Barfoot, State Estimation for Robotics, Sec. 7.1).
Eigen::Matrix3d so3_exp(const Eigen::Vector3d& phi);
Eigen::Matrix3d so3_left_jacobian(const Eigen::Vector3d& phi);

// Walks the training rays' input gradients (ComputeBackend::ray_gradients: per ray xyz of
// dL/d origin and dL/d direction, with the ray's world direction) and calls
// visit(keyframe, direction, d_origin, d_direction) for each ray whose keyframe index is below
// `keyframes` and whose gradients are finite (a diverged sample must not poison a pose).
template <typename Visit>
void for_each_ray_gradient(const std::vector<std::uint32_t>& ray_record, std::size_t keyframes,
                           const std::vector<float>& directions, const std::vector<float>& d_origins,
                           const std::vector<float>& d_directions, Visit&& visit) {
  for (std::size_t i = 0; i < ray_record.size(); ++i) {
    const std::uint32_t k = ray_record[i];
    if (k >= keyframes) continue;
    const Eigen::Vector3d d(directions[3 * i], directions[3 * i + 1], directions[3 * i + 2]);
    const Eigen::Vector3d go(d_origins[3 * i], d_origins[3 * i + 1], d_origins[3 * i + 2]);
    const Eigen::Vector3d gd(d_directions[3 * i], d_directions[3 * i + 1], d_directions[3 * i + 2]);
    if (!go.allFinite() || !gd.allFinite()) continue;
    visit(k, d, go, gd);
  }
}

// The refined pose of a keyframe: R = Exp(phi) R_base, t = t_base + tau.
sdk::SE3 apply_pose_delta(const sdk::SE3& base, const Eigen::Vector3d& tau, const Eigen::Vector3d& phi);

// One keyframe's correction and its optimiser state.
struct PoseDelta {
  Eigen::Vector3d tau = Eigen::Vector3d::Zero();
  Eigen::Vector3d phi = Eigen::Vector3d::Zero();
  Eigen::Matrix<double, 6, 1> m = Eigen::Matrix<double, 6, 1>::Zero();  // Adam moments (tau, phi)
  Eigen::Matrix<double, 6, 1> v = Eigen::Matrix<double, 6, 1>::Zero();
  Eigen::Matrix<double, 6, 1> gradient = Eigen::Matrix<double, 6, 1>::Zero();  // this step's dL/d(tau, phi)
  std::uint64_t steps = 0;
  bool zero() const { return tau.isZero(0.0) && phi.isZero(0.0); }
};

class PoseRefiner {
 public:
  explicit PoseRefiner(const PoseRefinementOptions& options = {}) : options_(options) {}
  const PoseRefinementOptions& options() const { return options_; }
  bool active(std::uint64_t step) const { return options_.enabled && step >= options_.start_step; }

  // Keeps one delta per keyframe record (new records start at zero).
  void resize(std::size_t records) { deltas_.resize(records); }
  std::size_t size() const { return deltas_.size(); }
  const PoseDelta& delta(std::size_t record) const { return deltas_[record]; }
  // A pose correction from bundle adjustment / loop closing replaces the base: the delta (relative
  // to the old base) and its moments start over.
  void reset(std::size_t record) { deltas_[record] = PoseDelta{}; }
  void set_delta(std::size_t record, const Eigen::Vector3d& tau, const Eigen::Vector3d& phi) {
    deltas_[record].tau = tau;
    deltas_[record].phi = phi;
  }
  // Exactly `base` while the delta is zero (so a map with refinement off reproduces bit for bit).
  sdk::SE3 refined(std::size_t record, const sdk::SE3& base) const;

  // dL/d(tau, phi) of one ray, from its field-space direction and dL/do, dL/dd; `scale` is the
  // world -> field scale (field units per metre).
  static Eigen::Matrix<double, 6, 1> ray_pose_gradient(const Eigen::Vector3d& direction, const Eigen::Vector3d& d_origin,
                                                       const Eigen::Vector3d& d_direction, double scale,
                                                       const Eigen::Vector3d& phi);
  // Sums the rays' gradients into their keyframes: ray_record[i] is the record of ray i (or
  // ~0u for none); directions, d_origins, d_directions are rays x 3 (field space).
  // `levers` (empty, or one per record): where the rays start relative to the refined camera's
  // centre, world frame (a colour camera rigidly offset from the keyframe's depth camera,
  // color_extrinsic.h). Rotating the keyframe by J_l delta then also moves the ray origin by
  // (J_l delta) x lever, which adds J_l^T (lever x s dL/do) to dL/dphi. With a prior weight > 0
  // (options) each keyframe with rays also gains its prior gradient (n_k / N) (w_t tau, w_r phi),
  // N = ray_record.size().
  void accumulate(const std::vector<std::uint32_t>& ray_record, const std::vector<float>& directions,
                  const std::vector<float>& d_origins, const std::vector<float>& d_directions, double scale,
                  const std::vector<Eigen::Vector3d>& levers = {});
  // One Adam step on every keyframe with a gradient (the first fixed_keyframes stay), then
  // clears the gradients. Returns the number of keyframes moved.
  std::size_t step();

 private:
  PoseRefinementOptions options_;
  std::vector<PoseDelta> deltas_;
};

}  // namespace orbeez::nerf
