// The opacity prior on training rays; the derivation is in the header.
#include "opacity_prior.h"

#include <algorithm>
#include <cmath>

namespace orbeez::nerf {

bool parse_opacity_prior(const std::string& text, OpacityPrior& prior) {
  if (text == "entropy") {
    prior = OpacityPrior::entropy;
    return true;
  }
  if (text == "log") {
    prior = OpacityPrior::log;
    return true;
  }
  return false;
}

double opacity_prior_ray(OpacityPrior prior, const float* dt, const float* density, std::uint32_t n,
                         float min_transmittance, double scale, float* d_density, double* opacity) {
  // Transmittance behind the counted samples, as composite_forward: a sample counts while the
  // transmittance in front of it is at least min_transmittance.
  double T = 1.0;
  std::uint32_t alive = 0;
  for (std::uint32_t i = 0; i < n; ++i) {
    if (T < min_transmittance) break;
    T *= std::exp(-static_cast<double>(density[i]) * dt[i]);
    alive = i + 1;
  }
  const double O = 1.0 - T;
  if (opacity) *opacity = O;
  constexpr double kEps = 1e-4;
  const double o = std::clamp(O, kEps, 1.0 - kEps);
  double loss = 0.0, dL_dO = 0.0;
  switch (prior) {
    case OpacityPrior::entropy:
      loss = -(o * std::log(o) + (1.0 - o) * std::log(1.0 - o));
      dL_dO = std::log((1.0 - o) / o);
      break;
    case OpacityPrior::log:
      loss = -std::log(o);
      dL_dO = -1.0 / o;
      break;
  }
  // Inside the clamp the loss is flat in O: no gradient there.
  if (O < kEps || O > 1.0 - kEps) dL_dO = 0.0;
  if (d_density && dL_dO != 0.0) {
    for (std::uint32_t k = 0; k < alive; ++k) d_density[k] += static_cast<float>(scale * dL_dO * dt[k] * T);
  }
  return loss;
}

double opacity_prior_batch(OpacityPrior prior, const float* dt, const float* density, const std::uint32_t* ray_ranges,
                           std::uint32_t ray_count, float min_transmittance, double weight, float* d_density,
                           double* mean_opacity) {
  if (mean_opacity) *mean_opacity = 0.0;
  if (ray_count == 0) return 0.0;
  const double scale = weight / static_cast<double>(ray_count);
  double sum = 0.0, opacity_sum = 0.0;
  for (std::uint32_t r = 0; r < ray_count; ++r) {
    const std::uint32_t first = ray_ranges[2 * r], n = ray_ranges[2 * r + 1];
    double O = 0.0;
    sum += opacity_prior_ray(prior, dt + first, density + first, n, min_transmittance, scale,
                             d_density ? d_density + first : nullptr, &O);
    opacity_sum += O;
  }
  if (mean_opacity) *mean_opacity = opacity_sum / ray_count;
  return sum * scale;
}

}  // namespace orbeez::nerf
