// The skip-voxel ray marcher (paper Fig. 2; instant-ngp Sec. 4) as a resumable per-ray loop:
// march_entry clips a ray to the grid and jitters its start, march_advance emits up to a budget
// of samples and returns with the ray's state (t, sample count) so it can be resumed later.
// march_rays (one go per ray, rays.cpp) and render_rays (a few samples per ray per round,
// render.cpp) both run exactly this code, so a resumed ray gives the same samples as one marched
// in one go - the parity render_rays promises. Inline in a header compiled with the same flags
// (baseline x86-64, no FMA contraction) in both translation units.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

#include "kernels.h"
#include "random.h"

namespace orbeez::gpu_cpu {

// Salt of the jitter stream (march_rays' seed ^ salt, value = ray index).
constexpr std::uint64_t kSaltJitter = 0x6a697474ull;

struct MarchGrid {
  const std::uint8_t* bitfield;
  int resolution;
  int cascades;
};

// Entry and exit of the last cascade's cube (slab test) within [t_near, t_far], the start
// jittered by a fraction of a step when config.jitter (stream seed ^ kSaltJitter, index `ray`).
// False when the ray misses the grid.
inline bool march_entry(const MarchGrid& g, const sdk::MarchConfig& config, const float* o, const float* d,
                        std::uint64_t ray, float& t, float& t1) {
  const float half_extent = pow2f(g.cascades - 2);  // half side of the last cascade
  float t0 = config.t_near;
  t1 = config.t_far;
  for (int a = 0; a < 3; ++a) {
    const float lo = 0.5f - half_extent, hi = 0.5f + half_extent;
    if (std::fabs(d[a]) < 1e-20f) {
      if (o[a] < lo || o[a] >= hi) return false;
      continue;
    }
    const float inv = 1.0f / d[a];
    const float ta = (lo - o[a]) * inv, tb = (hi - o[a]) * inv;
    t0 = std::max(t0, std::min(ta, tb));
    t1 = std::min(t1, std::max(ta, tb));
  }
  if (!(t0 < t1)) return false;
  t = t0;
  if (config.jitter) t += march_step(config, t) * random_unit(config.seed ^ kSaltJitter, ray);
  return true;
}

// Marches from t until `budget` samples were emitted, t reaches t1, or the ray holds
// config.max_samples_per_ray samples (n counts them across calls). emit(p, t, dt) receives each
// sample. Returns the samples emitted by this call; t and n are the state to resume from.
template <class Emit>
inline std::uint32_t march_advance(const MarchGrid& g, const sdk::MarchConfig& config, const float* o, const float* d,
                                   float& t, float t1, std::uint32_t& n, std::uint64_t budget, Emit&& emit) {
  const int resolution = g.resolution, cascades = g.cascades;
  const float R = static_cast<float>(resolution);
  std::uint32_t emitted = 0;
  while (t < t1 && n < config.max_samples_per_ray && emitted < budget) {
    const float p[3] = {o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]};
    const float dt = march_step(config, t);
    // One cascade (every shipped config): always cascade 0, without the two exponent reads.
    int c = 0;
    if (cascades > 1) {
      // Inside the last cascade's cube by the slab test (up to rounding at its faces).
      const int c_pos = std::min(cascade_of(p), cascades - 1);
      // The cascade whose cells are at least a step long (instant-ngp's mip_from_dt), so a long
      // step never jumps a whole occupied cell of a finer cascade unseen.
      const int c_dt = frexp_exponent_clamped(dt * R);  // max(c_pos, .) ignores values below 0
      c = std::min(std::max(c_pos, c_dt), cascades - 1);
    }
    std::uint32_t xyz[3];
    const std::uint32_t cell = cell_in_cascade(p, c, resolution, xyz);
    if (cell_occupied(g.bitfield, cell)) {
      emit(p, t, dt);
      ++n;
      ++emitted;
      t += dt;
      continue;
    }
    // Skip voxel (Fig. 2): find where the ray leaves this empty cell (DDA) and step over it on
    // the ray's own step lattice, so the jittered offset survives the skip (instant-ngp's
    // advance_to_next_voxel). Where the step is constant the lattice is jumped in one go.
    const float size = pow2f(c) / R;
    const float lo = 0.5f - pow2f(c - 1);
    float t_exit = std::numeric_limits<float>::infinity();
    for (int a = 0; a < 3; ++a) {
      if (std::fabs(d[a]) < 1e-20f) continue;
      const float face = lo + (static_cast<float>(xyz[a]) + (d[a] > 0.0f ? 1.0f : 0.0f)) * size;
      t_exit = std::min(t_exit, (face - o[a]) / d[a]);
    }
    t_exit = std::min(t_exit, t1);
    do {
      const float step = march_step(config, t);
      const bool constant =
          (t_exit * config.cone_angle <= config.min_step) || (t * config.cone_angle >= config.max_step);
      if (constant && t_exit - t > 2.0f * step) {
        t += std::ceil((t_exit - t) / step) * step;
        break;
      }
      t += step;
    } while (t < t_exit);
  }
  return emitted;
}

// True once march_advance has nothing more to give this ray.
inline bool march_done(const sdk::MarchConfig& config, float t, float t1, std::uint32_t n) {
  return !(t < t1) || n >= config.max_samples_per_ray;
}

}  // namespace orbeez::gpu_cpu
