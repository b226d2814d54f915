// The distortion loss of mip-NeRF 360 (Barron et al., CVPR 2022, Eq. 15) on the compositing
// weights of the training rays, and its gradient with respect to the sample densities.
//
// A ray's weights w_i (Eq. 5 of Orbeez-SLAM: w_i = T_i (1 - exp(-sigma_i dt_i))) define a step
// function w(s) = w_i / dt_i on the sample intervals [t_i, t_i + dt_i); the loss
//   L_dist = integral integral w(u) w(v) |u - v| du dv
//          = sum_{i,j} w_i w_j |m_i - m_j| + 1/3 sum_i w_i^2 dt_i      (m_i = t_i + dt_i / 2)
// is small only when the weight sits in one short stretch of the ray: it pulls fog in front of
// and behind a surface into the surface (what the median depth read-out needs). The closed form
// is exact for disjoint intervals, so the gaps the skip-voxel march leaves between occupied
// cells change nothing. Distances are field units (the scene's longest side is 1), which plays the
// role of mip-NeRF 360's normalised ray distance s.
//
// Cost: O(n) per ray with prefix sums (Eq. 15 is O(n^2) as written):
//   sum_j w_j |m_k - m_j| = m_k W_<k - S_<k + S_>k - m_k W_>k,  W = sum w_j, S = sum w_j m_j,
//   dL/dw_k = 2 sum_j w_j |m_k - m_j| + 2/3 w_k dt_k,
// and through compositing (w_i depends on sigma_k for k <= i):
//   dw_k/dsigma_k = dt_k T_{k+1},  dw_i/dsigma_k = -dt_k w_i (i > k),
//   dL/dsigma_k = dt_k (dL/dw_k T_{k+1} - sum_{i>k} dL/dw_i w_i).
// Samples seen through less than min_transmittance weigh 0 and get no gradient, as
// composite_forward / composite_backward treat them.
#pragma once

#include <cstdint>

namespace orbeez::nerf {

// One ray's loss from its samples (t, dt, density: n values in marching order, t increasing).
// When d_density is not null, adds scale * dL/dsigma_i to d_density[i]. Double precision inside.
// counted (optional) gets the samples in front of the early-termination cut (the others weigh 0).
// normalize_epsilon > 0: the opacity-normalised loss L_dist / (W + eps)^2 (W = sum w_i, the ray's
// opacity) and its gradient, which only concentrating the weight lowers (Eq. 15 itself, quadratic
// in the weights, also falls when a ray turns transparent); 0 = Eq. 15 as is.
double distortion_loss_ray(const float* t, const float* dt, const float* density, std::uint32_t n,
                           float min_transmittance, double scale, float* d_density,
                           std::uint32_t* counted = nullptr, double normalize_epsilon = 0.0);

// Every ray of a batch (ray_ranges: first sample, count per ray): returns weight * the mean of
// L_dist over the rays and adds its gradient, weight / ray_count * dL_ray/dsigma, into d_density.
// counted (optional) gets the samples of all rays in front of their early-termination cut.
double distortion_loss_batch(const float* t, const float* dt, const float* density, const std::uint32_t* ray_ranges,
                             std::uint32_t ray_count, float min_transmittance, double weight, float* d_density,
                             std::uint64_t* counted = nullptr, double normalize_epsilon = 0.0);

}  // namespace orbeez::nerf
