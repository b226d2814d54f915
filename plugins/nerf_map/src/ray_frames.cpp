#include "ray_frames.h"

#include <algorithm>
#include <cmath>

namespace orbeez::nerf {

sdk::RayFrame make_ray_frame(const sdk::Camera& camera, const sdk::SE3& T_world_cam, const WorldToField& world_to_field,
                             std::uint64_t pixel_offset, std::uint64_t depth_offset) {
  sdk::RayFrame f{};
  const Eigen::Matrix3d R = T_world_cam.rotation_matrix();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) f.R_field_cam[3 * r + c] = static_cast<float>(R(r, c));
  const Eigen::Vector3d t = world_to_field.to_field(T_world_cam.translation());
  for (int i = 0; i < 3; ++i) f.t_field_cam[i] = static_cast<float>(t[i]);
  f.fx = static_cast<float>(camera.fx);
  f.fy = static_cast<float>(camera.fy);
  f.cx = static_cast<float>(camera.cx);
  f.cy = static_cast<float>(camera.cy);
  const bool distorted = camera.has_distortion();
  for (int i = 0; i < 5; ++i) f.distortion[i] = distorted ? static_cast<float>(camera.distortion[i]) : 0.0f;
  f.depth_to_field = static_cast<float>(world_to_field.scale);
  f.width = static_cast<std::uint32_t>(camera.width);
  f.height = static_cast<std::uint32_t>(camera.height);
  f.pixel_offset = pixel_offset;
  f.depth_offset = depth_offset;
  return f;
}

void ray_frame_ray(const sdk::RayFrame& frame, double u, double v, Eigen::Vector3d& origin, Eigen::Vector3d& direction) {
  sdk::Camera camera;
  camera.model = sdk::CameraModel::pinhole_radtan;
  camera.width = static_cast<int>(frame.width);
  camera.height = static_cast<int>(frame.height);
  camera.fx = frame.fx;
  camera.fy = frame.fy;
  camera.cx = frame.cx;
  camera.cy = frame.cy;
  for (int i = 0; i < 5; ++i) camera.distortion[i] = frame.distortion[i];
  const Eigen::Vector3d d_cam = camera.ray_direction(Eigen::Vector2d(u, v));
  Eigen::Matrix3d R;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) R(r, c) = frame.R_field_cam[3 * r + c];
  origin = Eigen::Vector3d(frame.t_field_cam[0], frame.t_field_cam[1], frame.t_field_cam[2]);
  direction = (R * d_cam).normalized();
}

std::vector<std::uint8_t> to_rgba8(const sdk::ColorImage& color) {
  const std::size_t n = static_cast<std::size_t>(color.width()) * color.height();
  std::vector<std::uint8_t> rgba(4 * n, 255);
  const int ch = color.channels();
  const std::uint8_t* src = color.data();
  for (std::size_t i = 0; i < n; ++i) {
    if (ch >= 3) {
      rgba[4 * i + 0] = src[ch * i + 0];
      rgba[4 * i + 1] = src[ch * i + 1];
      rgba[4 * i + 2] = src[ch * i + 2];
      if (ch == 4) rgba[4 * i + 3] = src[4 * i + 3];
    } else {
      rgba[4 * i + 0] = rgba[4 * i + 1] = rgba[4 * i + 2] = src[ch * i];
    }
  }
  return rgba;
}

std::vector<std::uint32_t> training_frame_order(std::uint32_t frame_count, std::uint32_t recent, double recent_fraction) {
  std::vector<std::uint32_t> order(frame_count);
  for (std::uint32_t i = 0; i < frame_count; ++i) order[i] = i;
  recent = std::min(recent, frame_count);
  if (recent == 0 || recent == frame_count || recent_fraction <= 0.0) return order;
  // With N frames and the K newest repeated r extra times, their share of the draws is
  // K (1 + r) / (N + K r); solve for r and round.
  const double n = frame_count, k = recent, f = std::min(recent_fraction, 0.95);
  const double natural = k / n;
  if (f <= natural) return order;
  const double r = (f * n - k) / (k * (1.0 - f));
  const auto repeats = static_cast<std::uint32_t>(std::lround(r));
  for (std::uint32_t rep = 0; rep < repeats; ++rep)
    for (std::uint32_t i = frame_count - recent; i < frame_count; ++i) order.push_back(i);
  return order;
}

}  // namespace orbeez::nerf
