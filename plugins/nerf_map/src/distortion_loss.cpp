// mip-NeRF 360's distortion loss (Eq. 15) in O(n) per ray; the derivation is in the header.
#include "distortion_loss.h"

#include <cmath>
#include <vector>

namespace orbeez::nerf {

double distortion_loss_ray(const float* t, const float* dt, const float* density, std::uint32_t n,
                           float min_transmittance, double scale, float* d_density, std::uint32_t* counted,
                           double normalize_epsilon) {
  // Weights and the transmittance after each sample, as composite_forward: a sample counts while
  // the transmittance in front of it is at least min_transmittance.
  thread_local std::vector<double> w, T_after, mid, dL_dw;
  w.assign(n, 0.0);
  T_after.assign(n, 0.0);
  mid.resize(n);
  std::uint32_t alive = 0;
  double T = 1.0;
  for (std::uint32_t i = 0; i < n; ++i) {
    if (T < min_transmittance) break;
    const double transmit = std::exp(-static_cast<double>(density[i]) * dt[i]);
    w[i] = T * (1.0 - transmit);
    T *= transmit;
    T_after[i] = T;
    mid[i] = static_cast<double>(t[i]) + 0.5 * static_cast<double>(dt[i]);
    alive = i + 1;
  }
  if (counted) *counted = alive;
  if (alive == 0) return 0.0;

  // Cross term 2 sum_{j<i} w_i w_j (m_i - m_j) with prefix sums, and the intervals' self term.
  double W_before = 0.0, S_before = 0.0, loss = 0.0;
  for (std::uint32_t i = 0; i < alive; ++i) {
    loss += 2.0 * w[i] * (mid[i] * W_before - S_before) + w[i] * w[i] * dt[i] / 3.0;
    W_before += w[i];
    S_before += w[i] * mid[i];
  }
  const double W_total = W_before, S_total = S_before;
  // Opacity-normalised variant: L / (W + eps)^2, W = sum w. Its value depends on where the weight
  // lies along the ray, not on how much of it there is, so a ray cannot lower it by turning
  // transparent; dL_n/dw_k = (dL/dw_k) / (W + eps)^2 - 2 L / (W + eps)^3 (dW/dw_k = 1).
  const bool normalized = normalize_epsilon > 0;
  const double denominator = W_total + normalize_epsilon;
  const double value = normalized ? loss / (denominator * denominator) : loss;
  if (!d_density) return value;

  // dL/dw_k from the prefix (before k) and suffix (after k) sums.
  dL_dw.resize(alive);
  W_before = 0.0;
  S_before = 0.0;
  for (std::uint32_t k = 0; k < alive; ++k) {
    const double W_after = W_total - W_before - w[k], S_after = S_total - S_before - w[k] * mid[k];
    dL_dw[k] = 2.0 * (mid[k] * W_before - S_before + S_after - mid[k] * W_after) + 2.0 / 3.0 * w[k] * dt[k];
    W_before += w[k];
    S_before += w[k] * mid[k];
  }
  if (normalized) {
    const double inv2 = 1.0 / (denominator * denominator), shift = 2.0 * loss * inv2 / denominator;
    for (std::uint32_t k = 0; k < alive; ++k) dL_dw[k] = dL_dw[k] * inv2 - shift;
  }
  // dL/dsigma_k = dt_k (dL/dw_k T_{k+1} - sum_{i>k} dL/dw_i w_i), the sum taken back to front.
  double behind = 0.0;
  for (std::uint32_t k = alive; k-- > 0;) {
    const double g = static_cast<double>(dt[k]) * (dL_dw[k] * T_after[k] - behind);
    d_density[k] += static_cast<float>(scale * g);
    behind += dL_dw[k] * w[k];
  }
  return value;
}

double distortion_loss_batch(const float* t, const float* dt, const float* density, const std::uint32_t* ray_ranges,
                             std::uint32_t ray_count, float min_transmittance, double weight, float* d_density,
                             std::uint64_t* counted, double normalize_epsilon) {
  if (counted) *counted = 0;
  if (ray_count == 0) return 0.0;
  const double scale = weight / static_cast<double>(ray_count);
  double sum = 0.0;
  for (std::uint32_t r = 0; r < ray_count; ++r) {
    const std::uint32_t first = ray_ranges[2 * r], n = ray_ranges[2 * r + 1];
    if (n == 0) continue;
    std::uint32_t ray_counted = 0;
    sum += distortion_loss_ray(t + first, dt + first, density + first, n, min_transmittance, scale,
                               d_density ? d_density + first : nullptr, &ray_counted, normalize_epsilon);
    if (counted) *counted += ray_counted;
  }
  return sum * scale;
}

}  // namespace orbeez::nerf
