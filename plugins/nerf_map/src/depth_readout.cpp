#include "depth_readout.h"

#include "orbeez/sdk/compute_backend.h"

namespace orbeez::nerf {

bool depth_at_opacity(const float* t, const float* dt, const float* w, std::uint32_t count, float level,
                      float& depth) {
  if (!(level > 0.0f && level < 1.0f)) return false;
  double opacity = 0.0;  // sum of the weights before sample i = 1 - T_i
  for (std::uint32_t i = 0; i < count; ++i)
    if (sdk::opacity_crossing_step(opacity, w[i], t[i], dt[i], level, depth)) return true;
  return false;
}

}  // namespace orbeez::nerf
