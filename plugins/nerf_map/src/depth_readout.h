// Depth read-outs of one composited ray (host side, from the per-sample weights of Eq. 5).
//
// The compositing kernels give the expected termination distance sum_i w_i t_i (Eq. 3 with t in
// place of c). Divided by the opacity it is the mean depth "given a hit", which semi-transparent
// floaters in front of a surface and a tail of weight behind it both pull off the surface (a ray
// with 30 % of its weight spread through a 2 m fog is off by ~0.6 m). A depth map of a surface
// means the distance where the ray is stopped: the median, where the accumulated opacity
// sum_{j<=i} w_j first reaches 1/2, insensitive to how the rest of the weight is spread.
#pragma once

#include <cstdint>

namespace orbeez::nerf {

enum class DepthReadout { mean, median };

// Distance along the ray where the accumulated opacity first reaches `level` (in (0, 1)), given
// the samples of one ray in marching order: t_i (sample position), dt_i (its step), w_i (Eq. 5
// weight). Inside the crossing sample's step [t_i - dt_i/2, t_i + dt_i/2] the opacity grows as
// 1 - T_i exp(-sigma_i s) (a homogeneous segment, alpha_i = w_i / T_i), so the crossing is placed
// exactly there rather than at the sample. Returns false (depth untouched) when the ray's opacity
// never reaches `level`. Units: those of t and dt.
bool depth_at_opacity(const float* t, const float* dt, const float* w, std::uint32_t count, float level,
                      float& depth);

}  // namespace orbeez::nerf
