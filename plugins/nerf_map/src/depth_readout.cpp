#include "depth_readout.h"

#include <algorithm>
#include <cmath>

namespace orbeez::nerf {

bool depth_at_opacity(const float* t, const float* dt, const float* w, std::uint32_t count, float level,
                      float& depth) {
  if (!(level > 0.0f && level < 1.0f)) return false;
  double opacity = 0.0;  // sum of the weights before sample i = 1 - T_i
  for (std::uint32_t i = 0; i < count; ++i) {
    const double wi = w[i] > 0.0f && std::isfinite(w[i]) ? w[i] : 0.0;
    if (opacity + wi < level) {
      opacity += wi;
      continue;
    }
    // Crossing inside this step: T_i alpha(f) = level - opacity with alpha(f) = 1 - (1 - alpha_i)^f.
    const double T = std::max(1.0 - opacity, 1e-12);
    const double alpha = std::min(wi / T, 1.0 - 1e-12);
    const double need = std::clamp((level - opacity) / T, 0.0, alpha);
    const double f = alpha > 0.0 ? std::log1p(-need) / std::log1p(-alpha) : 0.0;
    depth = static_cast<float>(t[i] - 0.5 * dt[i] + std::clamp(f, 0.0, 1.0) * dt[i]);
    return true;
  }
  return false;
}

}  // namespace orbeez::nerf
