// Near-camera gradient scaling (Philip & Deschaintre, "Floaters No More: Radiance Field Gradient
// Scaling for Improved Near-Camera Training", EGSR 2023). A training camera's rays pack their
// samples densest right in front of it: the volume a ray crosses between t and t + dt grows as
// t^2, so a point at distance t from a camera receives ~1/t^2 times more gradient per unit volume
// from that camera's rays than the surfaces far away, and the field learns view-specific colour
// there first - floaters in front of the training cameras that other views never see. The paper
// multiplies the gradient each sample's outputs receive by
//   s(t) = min(1, (t / t0)^2),
// t the sample's distance along the ray from the ray's origin (the training camera's centre) and
// t0 the distance from which on gradients are left as they are (the paper: a scene-scale
// constant, 1 for its normalised scenes). The forward pass (the loss, the render) is unchanged:
// only dL/dsigma and dL/dcolour of the samples closer than t0 shrink, so the near-camera volume
// learns at the rate the far volume does per unit volume.
#pragma once

#include <cstdint>

namespace orbeez::nerf {

// s(t) = min(1, (t / t0)^2) for t, t0 in the same unit; t0 <= 0 gives 1 (off).
float near_gradient_factor(float t, float t0);

// Multiplies every sample's dL/dsigma (d_density, count floats) and dL/dcolour (d_rgb, 3 x count
// floats; may be null) by near_gradient_factor(t[i], t0) with t in field units along unit
// field-space rays, t0 = t0_m * field_units_per_metre. Returns the mean factor over the samples
// (1 for none).
double scale_near_gradients(const float* t, std::uint32_t count, double t0_m, double field_units_per_metre,
                            float* d_density, float* d_rgb);

}  // namespace orbeez::nerf
