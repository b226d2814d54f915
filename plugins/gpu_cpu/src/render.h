// Inference rendering in rounds with early ray termination (compute_backend.h, render_rays):
// march a few samples per alive ray, run the field on them, composite, retire rays whose
// transmittance fell below min_transmittance or whose march ended, compact, repeat.
#pragma once

#include <cstdint>
#include <vector>

#include "field.h"
#include "orbeez/sdk/compute_backend.h"
#include "thread_pool.h"

namespace orbeez::gpu_cpu {

// Running state of one ray between rounds.
struct RenderRayState {
  float t = 0.0f, t1 = 0.0f;  // march position and exit
  float T = 1.0f;             // transmittance so far
  float rgb[3] = {0.0f, 0.0f, 0.0f};
  float depth = 0.0f, opacity = 0.0f;
  std::uint32_t n = 0;  // samples marched so far (max_samples_per_ray counts these)
  // RenderReadout's crossing: the double sum of the clean weights before it, and where it lies.
  double level_opacity = 0.0;
  float crossing = 0.0f;
  bool crossed = false;
};

// Scratch kept between calls (grow-only, so a sequence of renders allocates once); its size is
// part of the backend's memory_usage.
struct RenderScratch {
  std::vector<RenderRayState> state;          // per ray
  std::vector<std::uint32_t> alive, next;     // ray indices, in ray order
  std::vector<std::uint64_t> first;           // per alive slot: its first sample this round
  std::vector<std::uint32_t> count;           // and how many
  std::vector<float> positions, directions;   // round samples, N x 3
  std::vector<float> t, dt, density, rgb;     // N, N, N, N x 3
  std::vector<std::uint64_t> thread_samples;  // per thread this round
  std::size_t bytes() const;
};

// origins/directions: ray_count x 3; rgb ray_count x 3; depth, opacity ray_count or null.
// readout (render_rays_readout, SDK 1.6; null: render_rays): the crossing of readout->level
// into depth_at_level (ray_count, or null), readout->density_only (rgb then unused, may be null)
// and readout->stop_opacity.
sdk::RenderStats render_rays(const FieldModel& model, const float* params, const std::uint8_t* bitfield,
                             int resolution, int cascades, const sdk::RenderConfig& config, const float* origins,
                             const float* directions, std::uint32_t ray_count, float* rgb, float* depth,
                             float* opacity, RenderScratch& scratch, ThreadPool& pool,
                             const sdk::RenderReadout* readout = nullptr, float* depth_at_level = nullptr);

}  // namespace orbeez::gpu_cpu
