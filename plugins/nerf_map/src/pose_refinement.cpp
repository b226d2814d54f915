#include "pose_refinement.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>

#include <Eigen/Geometry>

#include "atomic_file.h"
#include "nerf_engine.h"

namespace orbeez::nerf {
namespace {

Eigen::Matrix3d hat(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

}  // namespace

Eigen::Matrix3d so3_exp(const Eigen::Vector3d& phi) {
  const double theta = phi.norm();
  if (theta < 1e-12) return Eigen::Matrix3d::Identity() + hat(phi);
  return Eigen::AngleAxisd(theta, phi / theta).toRotationMatrix();
}

Eigen::Matrix3d so3_left_jacobian(const Eigen::Vector3d& phi) {
  const double theta = phi.norm();
  const Eigen::Matrix3d K = hat(phi);
  if (theta < 1e-6) return Eigen::Matrix3d::Identity() + 0.5 * K + K * K / 6.0;  // series to O(theta^2)
  const double t2 = theta * theta;
  return Eigen::Matrix3d::Identity() + (1.0 - std::cos(theta)) / t2 * K + (theta - std::sin(theta)) / (t2 * theta) * K * K;
}

sdk::SE3 apply_pose_delta(const sdk::SE3& base, const Eigen::Vector3d& tau, const Eigen::Vector3d& phi) {
  return sdk::SE3(Eigen::Matrix3d(so3_exp(phi) * base.rotation_matrix()), Eigen::Vector3d(base.translation() + tau));
}

sdk::SE3 PoseRefiner::refined(std::size_t record, const sdk::SE3& base) const {
  if (record >= deltas_.size() || deltas_[record].zero()) return base;
  return apply_pose_delta(base, deltas_[record].tau, deltas_[record].phi);
}

Eigen::Matrix<double, 6, 1> PoseRefiner::ray_pose_gradient(const Eigen::Vector3d& direction, const Eigen::Vector3d& d_origin,
                                                           const Eigen::Vector3d& d_direction, double scale,
                                                           const Eigen::Vector3d& phi) {
  Eigen::Matrix<double, 6, 1> g;
  // o = s (t_base + tau) + offset: dL/dtau = s dL/do.
  g.head<3>() = scale * d_origin;
  // d = Exp(phi) R_base d_cam; at phi + delta, d' = Exp(J_l delta) d ~ d + (J_l delta) x d, so
  // dL = (J_l delta) . (d x dL/dd).
  g.tail<3>() = so3_left_jacobian(phi).transpose() * direction.cross(d_direction);
  return g;
}

void PoseRefiner::accumulate(const std::vector<std::uint32_t>& ray_record, const std::vector<float>& directions,
                             const std::vector<float>& d_origins, const std::vector<float>& d_directions, double scale,
                             const std::vector<Eigen::Vector3d>& levers) {
  for_each_ray_gradient(ray_record, deltas_.size(), directions, d_origins, d_directions,
                        [&](std::uint32_t k, const Eigen::Vector3d& d, const Eigen::Vector3d& go,
                            const Eigen::Vector3d& gd) {
                          deltas_[k].gradient += ray_pose_gradient(d, go, gd, scale, deltas_[k].phi);
                          if (k < levers.size() && !levers[k].isZero(0.0)) {
                            deltas_[k].gradient.tail<3>() +=
                                so3_left_jacobian(deltas_[k].phi).transpose() * levers[k].cross(scale * go);
                          }
                        });
  const PoseRefinementOptions& o = options_;
  if (!(o.prior_translation_weight > 0 || o.prior_rotation_weight > 0) || ray_record.empty()) return;
  // d/dtau_k of mean_r 1/2 (w_t |tau_k(r)|^2 + w_r |phi_k(r)|^2) = (n_k / N) w_t tau_k (and alike for phi).
  std::vector<std::uint32_t> rays_on(deltas_.size(), 0);
  for (const std::uint32_t k : ray_record)
    if (k < deltas_.size()) ++rays_on[k];
  const double N = static_cast<double>(ray_record.size());
  for (std::size_t k = 0; k < deltas_.size(); ++k) {
    if (rays_on[k] == 0) continue;
    const double share = rays_on[k] / N;
    deltas_[k].gradient.head<3>() += share * o.prior_translation_weight * deltas_[k].tau;
    deltas_[k].gradient.tail<3>() += share * o.prior_rotation_weight * deltas_[k].phi;
  }
}

std::size_t PoseRefiner::step() {
  std::size_t moved = 0;
  const PoseRefinementOptions& o = options_;
  for (std::size_t k = 0; k < deltas_.size(); ++k) {
    PoseDelta& p = deltas_[k];
    const Eigen::Matrix<double, 6, 1> g = p.gradient;
    p.gradient.setZero();
    if (k < o.fixed_keyframes || g.isZero(0.0)) continue;  // no rays this step: moments kept (as the field's Adam)
    ++p.steps;
    p.m = o.beta1 * p.m + (1.0 - o.beta1) * g;
    p.v = o.beta2 * p.v + (1.0 - o.beta2) * g.cwiseProduct(g);
    const double c1 = 1.0 - std::pow(o.beta1, static_cast<double>(p.steps));
    const double c2 = 1.0 - std::pow(o.beta2, static_cast<double>(p.steps));
    Eigen::Matrix<double, 6, 1> update;
    for (int i = 0; i < 6; ++i) update[i] = (p.m[i] / c1) / (std::sqrt(p.v[i] / c2) + o.epsilon);
    p.tau -= o.translation_lr * update.head<3>();
    p.phi -= o.rotation_lr * update.tail<3>();
    ++moved;
  }
  return moved;
}

}  // namespace orbeez::nerf

// ---------------------------------------------------------------------------------------------
// The engine's side: the backward pass with input gradients and the pose update.

namespace orbeez::nerf {

sdk::Status NerfEngine::refine_poses_backward(const sdk::SampleBatch& samples, std::uint32_t rays,
                                              const sdk::FieldQuery& query) {
  const std::size_t S = query.count;
  ORBEEZ_RETURN_IF_ERROR(ensure(d_sample_positions_, S * 12));
  ORBEEZ_RETURN_IF_ERROR(ensure(d_sample_directions_, S * 12));
  ORBEEZ_RETURN_IF_ERROR(ensure(d_ray_origins_, rays * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(d_ray_directions_, rays * 12ull));
  // One backward pass: the field's parameter gradients (as field_backward) and dL/d(sample
  // position, direction), then along x_i = o + t_i d to each ray.
  ORBEEZ_RETURN_IF_ERROR(backend_.field_backward_inputs(
      options_.field, params_.handle, query, d_density_.handle, d_rgb_.handle, workspace_, gradients_.handle,
      sdk::FieldInputGradients{d_sample_positions_.handle, d_sample_directions_.handle}));
  ORBEEZ_RETURN_IF_ERROR(backend_.ray_gradients(samples, rays, d_sample_positions_.handle, d_sample_directions_.handle,
                                                sdk::RayGradients{d_ray_origins_.handle, d_ray_directions_.handle}));
  std::vector<float> go(3ull * rays), gd(3ull * rays), dirs(3ull * rays);
  std::vector<std::uint32_t> frame(rays);
  ORBEEZ_RETURN_IF_ERROR(backend_.download(d_ray_origins_.handle, 0, go.data(), go.size() * 4));
  ORBEEZ_RETURN_IF_ERROR(backend_.download(d_ray_directions_.handle, 0, gd.data(), gd.size() * 4));
  ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_directions_.handle, 0, dirs.data(), dirs.size() * 4));
  ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_frame_index_.handle, 0, frame.data(), frame.size() * 4));
  // Buffer frames -> keyframe records (the training order repeats the newest keyframes).
  for (auto& f : frame) f = f < frame_record_.size() ? frame_record_[f] : ~0u;
  // Both corrections are taken from this step's gradients at this step's poses, then both move.
  const bool keyframes = refiner_.active(steps_), rig = extrinsic_.active(steps_);
  std::vector<Eigen::Matrix3d> R_world_depth;
  std::vector<Eigen::Vector3d> levers;  // colour centre - depth centre, world (color_extrinsic.h)
  if (rig || !extrinsic_.zero()) {
    R_world_depth.resize(records_.size());
    levers.resize(records_.size());
    for (std::size_t i = 0; i < records_.size(); ++i) {
      R_world_depth[i] = refiner_.refined(i, records_[i].T_world_cam).rotation_matrix();
      levers[i] = R_world_depth[i] * extrinsic_.tau();
    }
  }
  if (rig) extrinsic_.accumulate(frame, R_world_depth, dirs, go, gd, world_to_field_.scale);
  bool moved = false;
  if (keyframes) {
    refiner_.accumulate(frame, dirs, go, gd, world_to_field_.scale, levers);
    moved = refiner_.step() > 0;
    ++pose_steps_;
  }
  if (rig && extrinsic_.step()) moved = true;
  if (moved) {
    frames_dirty_ = true;
    ORBEEZ_RETURN_IF_ERROR(upload_frames());  // the next step's rays start from the refined poses
  }
  return sdk::Status::ok();
}

void NerfEngine::release_pose_refinement() {
  for (Buffer* b : {&d_sample_positions_, &d_sample_directions_, &d_ray_origins_, &d_ray_directions_}) free_buffer(*b);
}

std::vector<sdk::PoseCorrection> NerfEngine::refined_poses() const {
  std::vector<sdk::PoseCorrection> out;
  for (std::size_t i = 0; i < records_.size() && i < refiner_.size(); ++i) {
    if (refiner_.delta(i).zero()) continue;
    out.push_back(sdk::PoseCorrection{records_[i].id, refiner_.refined(i, records_[i].T_world_cam)});
  }
  return out;
}

sdk::Status NerfEngine::set_pose_delta(std::uint64_t keyframe_id, const Eigen::Vector3d& tau, const Eigen::Vector3d& phi) {
  auto it = record_index_.find(keyframe_id);
  if (it == record_index_.end())
    return sdk::Status::not_found("nerf_map: no keyframe " + std::to_string(keyframe_id) + " for a pose delta");
  refiner_.set_delta(it->second, tau, phi);
  frames_dirty_ = true;
  invalidate_dense_cloud();
  return sdk::Status::ok();
}

sdk::Status NerfEngine::write_refined_poses(const std::string& dir) const {
  if (!options_.pose_refinement.enabled) return sdk::Status::ok();
  // The SDK's Map has no channel for poses a map changed itself, so they travel as a file in the
  // map's own folder: keyframe timestamps (the id where the time is unknown: a snapshot before
  // version 3) and the pose trained on.
  std::ostringstream out;
  out << "# timestamp tx ty tz qx qy qz qw (T_world_cam of every keyframe as trained on, photometric pose refinement)\n";
  char line[256];
  for (std::size_t i = 0; i < records_.size(); ++i) {
    const sdk::SE3 T = refiner_.refined(i, records_[i].T_world_cam);
    const double stamp =
        std::isfinite(records_[i].timestamp) ? records_[i].timestamp : static_cast<double>(records_[i].id);
    const Eigen::Quaterniond& q = T.rotation();
    std::snprintf(line, sizeof(line), "%.6f %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", stamp, T.translation().x(),
                  T.translation().y(), T.translation().z(), q.x(), q.y(), q.z(), q.w());
    out << line;
  }
  return write_file_atomic(dir + "/refined_keyframes.txt", {out.str()});
}

void NerfEngine::append_pose_refinement_stats(sdk::MapStats& stats) const {
  if (!options_.pose_refinement.enabled) return;
  double translation = 0, rotation = 0, max_translation = 0, max_rotation = 0;
  std::size_t n = 0;
  for (std::size_t i = 0; i < refiner_.size(); ++i) {
    const PoseDelta& d = refiner_.delta(i);
    translation += d.tau.norm();
    rotation += d.phi.norm();
    max_translation = std::max(max_translation, d.tau.norm());
    max_rotation = std::max(max_rotation, d.phi.norm());
    ++n;
  }
  constexpr double kDeg = 180.0 / 3.14159265358979323846;
  stats.extra.emplace_back("pose_refinement_steps", static_cast<double>(pose_steps_));
  stats.extra.emplace_back("pose_correction_mean_m", n ? translation / n : 0.0);
  stats.extra.emplace_back("pose_correction_max_m", max_translation);
  stats.extra.emplace_back("pose_correction_mean_deg", n ? kDeg * rotation / n : 0.0);
  stats.extra.emplace_back("pose_correction_max_deg", kDeg * max_rotation);
}

}  // namespace orbeez::nerf
