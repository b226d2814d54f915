// Host-side packing of keyframes for the backend's ray generators: RayFrame records (pose in
// field space, intrinsics, distortion), RGBA8 pixels and the order of frames in the training
// buffer that weights the newest keyframes up.
#pragma once

#include <cstdint>
#include <vector>

#include "field_space.h"
#include "orbeez/sdk/compute_backend.h"
#include "orbeez/sdk/data.h"

namespace orbeez::nerf {

constexpr std::uint64_t kNoDepth = ~0ull;

// RayFrame of a camera at T_world_cam. The rotation stays a rotation (R_field_cam = R_world_cam);
// the similarity's scale goes into the translation and depth_to_field, so ray directions stay
// unit vectors and distances t come out in field units.
sdk::RayFrame make_ray_frame(const sdk::Camera& camera, const sdk::SE3& T_world_cam, const WorldToField& world_to_field,
                             std::uint64_t pixel_offset = 0, std::uint64_t depth_offset = kNoDepth);

// The field-space ray through pixel (u, v) of a RayFrame, as the backend must generate it
// (camera.h conventions: pixel centres at integer coordinates, radtan undistortion).
void ray_frame_ray(const sdk::RayFrame& frame, double u, double v, Eigen::Vector3d& origin, Eigen::Vector3d& direction);

// RGB(A) or grey 8-bit -> RGBA8 rows (alpha 255).
std::vector<std::uint8_t> to_rgba8(const sdk::ColorImage& color);

// Frames to put in the training buffer: every keyframe once, then the `recent` newest repeated
// so that about `recent_fraction` of uniformly drawn rays land on them (instant-ngp samples all
// training images uniformly; an online map must also learn the newest views quickly).
// Returns indices into [0, frame_count).
std::vector<std::uint32_t> training_frame_order(std::uint32_t frame_count, std::uint32_t recent, double recent_fraction);

}  // namespace orbeez::nerf
