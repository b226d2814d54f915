#include "near_gradient_scale.h"

#include <algorithm>

namespace orbeez::nerf {

float near_gradient_factor(float t, float t0) {
  if (!(t0 > 0.0f)) return 1.0f;
  const float r = t / t0;
  return std::min(1.0f, r * r);  // Philip & Deschaintre 2023
}

double scale_near_gradients(const float* t, std::uint32_t count, double t0_m, double field_units_per_metre,
                            float* d_density, float* d_rgb) {
  if (count == 0) return 1.0;
  const auto t0 = static_cast<float>(t0_m * field_units_per_metre);
  double sum = 0;
  for (std::uint32_t i = 0; i < count; ++i) {
    const float s = near_gradient_factor(t[i], t0);
    sum += s;
    if (s == 1.0f) continue;
    d_density[i] *= s;
    if (d_rgb)
      for (int c = 0; c < 3; ++c) d_rgb[3ull * i + c] *= s;
  }
  return sum / count;
}

}  // namespace orbeez::nerf
