// The non-field kernels of the backend on host memory: ray generation, skip-voxel marching,
// volume rendering (paper Eq. 3-5) and its gradient, losses, Adam, the occupancy grid and the
// triangulation counters. Buffers are validated by the plugin (plugin.cpp) before these run;
// here sizes are trusted. Work is split statically over the pool's threads, and every reduction
// runs in a fixed order, so results repeat bitwise for a seed and thread count.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "orbeez/sdk/compute_backend.h"
#include "thread_pool.h"

namespace orbeez::gpu_cpu {

// ---- grid geometry (compute_backend.h: cascade c is the cube of side 2^c centred at 0.5) ----

// 2^e exactly, for e in [-126, 127]: what std::ldexp(1.0f, e) gives, without the libm call the
// marcher used to make at every step (scalbnf, ~1 % of a training step in a profile).
inline float pow2f(int e) {
  const std::uint32_t bits = static_cast<std::uint32_t>(e + 127) << 23;
  float f;
  std::memcpy(&f, &bits, sizeof f);
  return f;
}
// max(e, 0) for the e of std::frexp(x, &e) (|x| = f 2^e, f in [0.5, 1)), read from the exponent
// bits: 0 for zero, subnormals, infinities and NaN (frexp stores 0 or e <= -125 for those, which
// max(e, 0) maps to 0 as well).
inline int frexp_exponent_clamped(float x) {
  std::uint32_t bits;
  std::memcpy(&bits, &x, sizeof bits);
  const int biased = static_cast<int>((bits >> 23) & 0xffu);
  if (biased == 0 || biased == 0xff) return 0;
  return std::max(biased - 126, 0);
}

// Smallest cascade whose cube contains p (half-open cells; may be >= the grid's cascades).
inline int cascade_of(const float p[3]) {
  const float m = std::max({std::fabs(p[0] - 0.5f), std::fabs(p[1] - 0.5f), std::fabs(p[2] - 0.5f)});
  // |p - 0.5| < 2^(c-1) holds from c = e on, with 2m = f 2^e, f in [0.5, 1). Cells are
  // half-open ([lo, lo + size)), so a point on a cube's lower face belongs to that cube: one less.
  int c = frexp_exponent_clamped(2.0f * m);
  if (c > 0) {
    const float half = pow2f(c - 2);  // half the side of cascade c - 1
    const float lo = 0.5f - half, hi = 0.5f + half;
    bool inside = true;
    for (int a = 0; a < 3; ++a) inside = inside && p[a] >= lo && p[a] < hi;
    if (inside) --c;
  }
  return c;
}
// Cell of p in cascade c (coordinates clamped into the cascade), grid indexing; xyz (optional)
// gets its coordinates inside the cascade.
inline std::uint32_t cell_in_cascade(const float p[3], int c, int resolution, std::uint32_t* xyz = nullptr) {
  const float size = pow2f(c);  // side of cascade c
  const float lo = 0.5f - 0.5f * size;
  const float scale = static_cast<float>(resolution) / size;
  std::uint32_t local[3];
  for (int a = 0; a < 3; ++a) {
    const float x = std::floor((p[a] - lo) * scale);
    local[a] = static_cast<std::uint32_t>(std::min(std::max(x, 0.0f), static_cast<float>(resolution - 1)));
  }
  if (xyz) std::copy(local, local + 3, xyz);
  const std::uint32_t R = static_cast<std::uint32_t>(resolution);
  return local[0] + R * (local[1] + R * local[2]) + static_cast<std::uint32_t>(c) * R * R * R;
}
// Cell of p in its smallest cascade; false when p lies outside the last cascade.
bool cell_of(const float p[3], int resolution, int cascades, std::uint32_t& cell);
inline bool cell_occupied(const std::uint8_t* bitfield, std::uint32_t cell) {
  return (bitfield[cell >> 3] >> (cell & 7)) & 1u;
}

// ---- rays ----

// Ray through pixel (u, v) (camera.h convention: (0,0) is the top-left pixel's centre), with
// the frame's radtan distortion removed: origin, unit direction in field space, and the cosine
// of the ray to the optical axis (z of the unit camera-frame direction).
void pixel_ray(const sdk::RayFrame& frame, float u, float v, float origin[3], float direction[3],
               float& cos_axis);
void camera_rays(const sdk::RayFrame& camera, std::uint32_t first_pixel, std::uint32_t count, float* origins,
                 float* directions, ThreadPool& pool);
// frames[0..frame_count); images: the images buffer. Outputs may be null where optional.
void sample_training_rays(const sdk::RayFrame* frames, std::uint32_t frame_count, const std::uint8_t* images,
                          std::uint32_t count, std::uint64_t seed, float* origins, float* directions,
                          float* target_rgba, float* target_depth, std::uint32_t* ray_frame,
                          ThreadPool& pool);

struct SampleArrays {
  float* positions;
  float* directions;
  float* t;
  float* dt;
  std::uint32_t* ray_ranges;
  std::uint32_t capacity;
};
// Thread-local sample lists reused between calls.
struct MarchScratch {
  std::vector<std::vector<float>> samples;  // per thread: 8 floats per sample
  std::vector<std::uint32_t> counts;        // per ray
};
// The step at distance t: clamp(t * cone_angle, min_step, max_step). Inline: the marcher takes
// it at every step.
inline float march_step(const sdk::MarchConfig& config, float t) {
  return std::min(std::max(t * config.cone_angle, config.min_step), config.max_step);
}
sdk::MarchResult march_rays(const std::uint8_t* bitfield, int resolution, int cascades,
                            const sdk::MarchConfig& config, const float* origins, const float* directions,
                            std::uint32_t ray_count, const SampleArrays& out, MarchScratch& scratch,
                            ThreadPool& pool);

// ---- volume rendering, losses, optimiser ----

void composite_forward(const sdk::CompositeConfig& config, const float* t, const float* dt,
                       const std::uint32_t* ray_ranges, std::uint32_t ray_count, const float* density,
                       const float* rgb, float* ray_rgb, float* ray_depth, float* ray_opacity, float* weights,
                       ThreadPool& pool);
// d_ray_depth may be null.
void composite_backward(const sdk::CompositeConfig& config, const float* t, const float* dt,
                        const std::uint32_t* ray_ranges, std::uint32_t ray_count, const float* density,
                        const float* rgb, const float* ray_rgb, const float* ray_depth,
                        const float* d_ray_rgb, const float* d_ray_depth, float* d_density, float* d_rgb,
                        ThreadPool& pool);

// Input gradients chained to the rays (compute_backend.h's ray_gradients): per ray, sums over its
// samples of dL/dx_i (-> d_origins) and t_i dL/dx_i + dL/d dir_i (-> d_directions), in sample
// order. d_sample_directions may be null.
void ray_gradients(const float* t, const std::uint32_t* ray_ranges, std::uint32_t ray_count,
                   const float* d_sample_positions, const float* d_sample_directions, float* d_origins,
                   float* d_directions, ThreadPool& pool);

// Per-element penalty and its derivative: l2 r^2; huber 0.5 r^2 for |r| <= delta, else
// delta (|r| - delta / 2).
double loss_value(const sdk::LossConfig& config, float residual);
float loss_derivative(const sdk::LossConfig& config, float residual);
// Mean over rays and the 3 channels (so an l2 loss is the MSE: PSNR = -10 log10(loss)).
double color_loss(const sdk::LossConfig& config, const float* predicted, const float* target_rgba,
                  std::uint32_t ray_count, float* d_predicted);
// weight * mean over rays with target > 0.
double depth_loss(const sdk::LossConfig& config, float weight, const float* predicted, const float* target,
                  std::uint32_t ray_count, float* d_predicted);
void adam_step(const sdk::AdamConfig& config, float* params, const float* gradients, float* m, float* v,
               std::uint64_t count, std::uint64_t step, ThreadPool& pool);

// ---- occupancy grid and triangulation counters ----

std::uint32_t occupancy_sample_cells(const std::uint8_t* bitfield, int resolution, int cascades,
                                     std::uint32_t uniform_count, std::uint32_t occupied_count,
                                     std::uint64_t seed, float* positions, std::uint32_t* cells);
void occupancy_update(float* density, std::uint8_t* bitfield, int resolution, int cascades,
                      const sdk::OccupancyUpdateConfig& config, const std::uint32_t* cells,
                      const float* sample_density, std::uint32_t count, ThreadPool& pool);
void triangulation_accumulate(std::uint32_t* counters, int resolution, int cascades, const float* positions,
                              const float* weights, std::uint32_t sample_count, float weight_threshold);
void triangulation_boost(std::uint32_t* counters, int resolution, int cascades, const float* points,
                         std::uint32_t point_count, std::uint32_t boost);

// ---- training-step helpers (compute_backend.h, SDK 1.5) ----

// Masks (keep_empty, may be null) and counts the bitfield; with config.adaptive first rebuilds it
// from density with threshold max(min(sigma_threshold, mean), sigma_floor), the mean over the
// cells whose mean_excluded bit is clear (null: all), summed in double per thread and combined
// in thread order.
sdk::OccupancyFinalizeResult occupancy_finalize(const float* density, std::uint8_t* bitfield, std::uint64_t cells,
                                                const sdk::OccupancyFinalizeConfig& config,
                                                const std::uint8_t* keep_empty, const std::uint8_t* mean_excluded,
                                                ThreadPool& pool);
// density[c] = max(density[c], floor) and bit c set for each of the (valid) cells.
void occupancy_mark_cells(float* density, std::uint8_t* bitfield, const std::uint32_t* cells, std::uint32_t count,
                          float density_floor);
// C' = g (.) C + b per ray (frame_affine: frames x 6); rays of frames >= frame_count are copied.
void color_affine_forward(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                          const float* frame_affine, std::uint32_t frame_count, float* corrected);
// d_rgb in: dL/dC', out: dL/dC. d_frame_affine (frames x 6) and frame_rays (frames, may be null)
// are overwritten; sums in double in ray order.
void color_affine_backward(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                           const float* frame_affine, std::uint32_t frame_count, float* d_rgb,
                           float* d_frame_affine, std::uint32_t* frame_rays);
// d_density[i] (and d_rgb[3i..3i+2] when non-null) *= min(1, (t[i] / t0)^2); returns the mean
// factor (1 for no samples; t0 <= 0: every factor 1).
double scale_near_gradients(const float* t, std::uint32_t count, float t0, float* d_density, float* d_rgb,
                            ThreadPool& pool);

}  // namespace orbeez::gpu_cpu
