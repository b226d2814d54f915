// An opacity prior on the training rays: indoors every ray ends on a surface, so a composite that
// stays half transparent (fog whose opacity is spread along the ray) is never the right answer.
// With a ray's opacity O = sum_i w_i = 1 - T_N (Eq. 5 of Orbeez-SLAM, T_N the transmittance behind
// its last counted sample) the loss per ray is one of
//   entropy:   H(O) = -(O ln O + (1 - O) ln(1 - O))   (Plenoxels / DVGO-style binary entropy: O
//              goes to 0 or 1, so a ray either passes or stops)
//   log:       -ln O                                  (O goes to 1 only: every ray hits)
// with O clamped to [eps, 1 - eps] (eps = 1e-4) so both stay finite. Through compositing,
// T_N = exp(-sum_k sigma_k dt_k) over the counted samples, so
//   dO/dsigma_k = dt_k T_N,   dL/dsigma_k = dL/dO dt_k T_N
// for every sample in front of the early-termination cut (T < min_transmittance; the others weigh
// 0, as composite_forward / composite_backward treat them). The batch loss is weight times the mean
// over the step's rays (an empty ray has O = 0 and no sample to take a gradient on).
#pragma once

#include <cstdint>
#include <string>

namespace orbeez::nerf {

enum class OpacityPrior : int { entropy = 0, log = 1 };

bool parse_opacity_prior(const std::string& text, OpacityPrior& prior);

// One ray (dt, density: n samples in marching order): returns L(O) and, when d_density is not
// null, adds scale * dL/dsigma_k to d_density[k]. opacity (optional) gets O.
double opacity_prior_ray(OpacityPrior prior, const float* dt, const float* density, std::uint32_t n,
                         float min_transmittance, double scale, float* d_density, double* opacity = nullptr);

// Every ray of a batch (ray_ranges: first sample, count): returns weight * the mean of L over the
// rays and adds weight / ray_count * dL_ray/dsigma into d_density. mean_opacity (optional) gets
// the rays' mean O.
double opacity_prior_batch(OpacityPrior prior, const float* dt, const float* density, const std::uint32_t* ray_ranges,
                           std::uint32_t ray_count, float min_transmittance, double weight, float* d_density,
                           double* mean_opacity = nullptr);

}  // namespace orbeez::nerf
