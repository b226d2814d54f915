// Rays, skip-voxel marching (paper Fig. 2), volume rendering (Eq. 3-5) and its gradient, the
// losses, Adam, the occupancy grid and the triangulation counters (Sec. IV-C) on the device.
// Each kernel runs gpu_cpu's per-element arithmetic in the same order; this file is compiled
// with --fmad=false so no multiply-add is contracted where gpu_cpu (baseline x86-64, no FMA)
// rounds twice: ray geometry, marching decisions, Adam and the grid match bit for bit, and only
// expf (CUDA: 2 ulp) and summation order differ elsewhere.
#include <cub/device/device_scan.cuh>
#include <cub/device/device_select.cuh>
#include <cuda_runtime.h>

#include <cmath>
#include <utility>

#include "common.cuh"
#include "device.h"

namespace orbeez::gpu_cuda {
namespace {
using namespace detail;

// gpu_cpu's random streams per purpose (rays.cpp, occupancy.cpp).
constexpr std::uint64_t kSaltPixel = 0x70697865ull;
constexpr std::uint64_t kSaltJitter = 0x6a697474ull;
constexpr std::uint64_t kSaltUniformCell = 0x756e69ull;
constexpr std::uint64_t kSaltOccupiedCell = 0x6f6363ull;
constexpr std::uint64_t kSaltCellJitter = 0x6a6974ull;

cudaStream_t as_stream(Stream s) { return static_cast<cudaStream_t>(s); }

#define ORBEEZ_TRY(expr)                \
  do {                                  \
    std::string error_ = (expr);        \
    if (!error_.empty()) return error_; \
  } while (0)

// ---- grid geometry (compute_backend.h: cascade c is the cube of side 2^c centred at 0.5) ----

__device__ int cascade_of(const float p[3]) {
  if (p[0] >= 0.0f && p[0] < 1.0f && p[1] >= 0.0f && p[1] < 1.0f && p[2] >= 0.0f && p[2] < 1.0f) return 0;
  const float m = smax(smax(fabsf(p[0] - 0.5f), fabsf(p[1] - 0.5f)), fabsf(p[2] - 0.5f));
  int e = 0;
  frexpf(2.0f * m, &e);
  int c = e > 0 ? e : 0;
  if (c > 0) {
    // Half-open cubes: a point on the lower face of the smaller cube belongs to it.
    const float lo = 0.5f - ldexpf(0.5f, c - 1), hi = 0.5f + ldexpf(0.5f, c - 1);
    bool inside = true;
    for (int a = 0; a < 3; ++a) inside = inside && p[a] >= lo && p[a] < hi;
    if (inside) --c;
  }
  return c;
}

__device__ std::uint32_t cell_in_cascade(const float p[3], int c, int resolution) {
  const float lo = c == 0 ? 0.0f : 0.5f - ldexpf(0.5f, c);
  const float scale = c == 0 ? static_cast<float>(resolution) : ldexpf(static_cast<float>(resolution), -c);
  std::uint32_t xyz[3];
  for (int a = 0; a < 3; ++a) {
    const float x = floorf((p[a] - lo) * scale);
    xyz[a] = static_cast<std::uint32_t>(smin(smax(x, 0.0f), static_cast<float>(resolution - 1)));
  }
  const std::uint32_t R = static_cast<std::uint32_t>(resolution);
  return xyz[0] + R * (xyz[1] + R * xyz[2]) + static_cast<std::uint32_t>(c) * R * R * R;
}

// Finite (not NaN, not +-inf), as std::isfinite.
__device__ __forceinline__ bool is_finite(float x) { return fabsf(x) <= 3.402823466e38f; }

__device__ bool cell_of(const float p[3], int resolution, int cascades, std::uint32_t& cell) {
  if (!(is_finite(p[0]) && is_finite(p[1]) && is_finite(p[2]))) return false;
  const int c = cascade_of(p);
  if (c >= cascades) return false;
  cell = cell_in_cascade(p, c, resolution);
  return true;
}

__device__ __forceinline__ bool cell_occupied(const std::uint8_t* bitfield, std::uint32_t cell) {
  return (bitfield[cell >> 3] >> (cell & 7)) & 1u;
}

// ---- rays ----

// Ray through pixel (u, v) with radtan distortion removed by 8 fixed Newton steps (gpu_cpu's
// pixel_ray): origin, unit field-space direction, cosine to the optical axis.
__device__ void pixel_ray(const sdk::RayFrame& f, float u, float v, float* origin, float* direction, float& cos_axis) {
  const float xd = (u - f.cx) / f.fx, yd = (v - f.cy) / f.fy;
  float x = xd, y = yd;
  const float k1 = f.distortion[0], k2 = f.distortion[1], p1 = f.distortion[2], p2 = f.distortion[3],
              k3 = f.distortion[4];
  if (k1 != 0.0f || k2 != 0.0f || p1 != 0.0f || p2 != 0.0f || k3 != 0.0f) {
    for (int i = 0; i < 8; ++i) {
      const float r2 = x * x + y * y;
      const float radial = 1.0f + r2 * (k1 + r2 * (k2 + r2 * k3));
      const float ex = x * radial + 2.0f * p1 * x * y + p2 * (r2 + 2.0f * x * x) - xd;
      const float ey = y * radial + p1 * (r2 + 2.0f * y * y) + 2.0f * p2 * x * y - yd;
      const float dradial = k1 + r2 * (2.0f * k2 + 3.0f * r2 * k3);
      const float j00 = radial + 2.0f * x * x * dradial + 2.0f * p1 * y + 6.0f * p2 * x;
      const float j01 = 2.0f * x * y * dradial + 2.0f * p1 * x + 2.0f * p2 * y;
      const float j11 = radial + 2.0f * y * y * dradial + 6.0f * p1 * y + 2.0f * p2 * x;
      const float det = j00 * j11 - j01 * j01;
      if (!(fabsf(det) > 1e-12f)) {
        x -= ex;
        y -= ey;
        continue;
      }
      x -= (j11 * ex - j01 * ey) / det;
      y -= (j00 * ey - j01 * ex) / det;
    }
  }
  const float inv = 1.0f / sqrtf(x * x + y * y + 1.0f);
  const float d_cam[3] = {x * inv, y * inv, inv};
  const float* R = f.R_field_cam;
  for (int r = 0; r < 3; ++r) {
    direction[r] = R[3 * r] * d_cam[0] + R[3 * r + 1] * d_cam[1] + R[3 * r + 2] * d_cam[2];
    origin[r] = f.t_field_cam[r];
  }
  cos_axis = inv;
}

__global__ void camera_rays_kernel(sdk::RayFrame camera, std::uint32_t first_pixel, std::uint32_t count,
                                   float* origins, float* directions) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  const std::uint64_t pixel = static_cast<std::uint64_t>(first_pixel) + i;
  float cos_axis;
  pixel_ray(camera, static_cast<float>(pixel % camera.width), static_cast<float>(pixel / camera.width),
            origins + 3ull * i, directions + 3ull * i, cos_axis);
}

__global__ void training_rays_kernel(const sdk::RayFrame* frames, const std::uint64_t* first, std::uint32_t frame_count,
                                     const std::uint8_t* images, std::uint32_t count, std::uint64_t seed,
                                     float* origins, float* directions, float* target_rgba, float* target_depth,
                                     std::uint32_t* ray_frame) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  // Uniform over every pixel of every frame: a global index, its frame by bisection
  // (upper_bound over the prefix, minus one).
  const std::uint64_t global = random_below(seed ^ kSaltPixel, i, first[frame_count]);
  std::uint32_t lo = 0, hi = frame_count + 1;  // first index with first[idx] > global
  while (lo < hi) {
    const std::uint32_t mid = (lo + hi) / 2;
    if (first[mid] > global)
      hi = mid;
    else
      lo = mid + 1;
  }
  const std::uint32_t f = lo - 1;
  const sdk::RayFrame frame = frames[f];
  const std::uint64_t pixel = global - first[f];
  float cos_axis;
  pixel_ray(frame, static_cast<float>(pixel % frame.width), static_cast<float>(pixel / frame.width),
            origins + 3ull * i, directions + 3ull * i, cos_axis);
  if (target_rgba) {
    const std::uint8_t* px = images + frame.pixel_offset + 4 * pixel;
    for (int c = 0; c < 4; ++c) target_rgba[4ull * i + c] = static_cast<float>(px[c]) * (1.0f / 255.0f);
  }
  if (target_depth) {
    float z = 0.0f;
    if (frame.depth_offset != ~0ull) {
      z = *reinterpret_cast<const float*>(images + frame.depth_offset + 4 * pixel);
      if (!(is_finite(z) && z > 0.0f)) z = 0.0f;
    }
    target_depth[i] = z > 0.0f ? z * frame.depth_to_field / cos_axis : 0.0f;
  }
  if (ray_frame) ray_frame[i] = f;
}

// ---- marching ----

struct MarchArgs {
  sdk::MarchConfig config;
  int resolution, cascades;
  float half_extent;
  float cell_size[16], cascade_lo[16];
};

__device__ __forceinline__ float march_step(const sdk::MarchConfig& c, float t) {
  return smin(smax(t * c.cone_angle, c.min_step), c.max_step);
}

// One ray, gpu_cpu's loop step for step. Counts its samples (write == false), or writes the
// first `keep` of them from `first` on.
__device__ std::uint32_t march_one(const MarchArgs& a, const std::uint8_t* bitfield, const float* o, const float* d,
                                   std::uint32_t ray, bool write, std::uint64_t first, std::uint32_t keep,
                                   const SampleArrays& out) {
  const sdk::MarchConfig& config = a.config;
  float t0 = config.t_near, t1 = config.t_far;
  bool miss = false;
  for (int ax = 0; ax < 3; ++ax) {
    const float lo = 0.5f - a.half_extent, hi = 0.5f + a.half_extent;
    if (fabsf(d[ax]) < 1e-20f) {
      if (o[ax] < lo || o[ax] >= hi) miss = true;
      continue;
    }
    const float inv = 1.0f / d[ax];
    const float ta = (lo - o[ax]) * inv, tb = (hi - o[ax]) * inv;
    t0 = smax(t0, smin(ta, tb));
    t1 = smin(t1, smax(ta, tb));
  }
  if (miss || !(t0 < t1)) return 0;
  float t = t0;
  if (config.jitter) t += march_step(config, t) * random_unit(config.seed ^ kSaltJitter, ray);
  const float R = static_cast<float>(a.resolution);
  const std::uint32_t Ru = static_cast<std::uint32_t>(a.resolution);
  std::uint32_t n = 0;
  while (t < t1 && n < config.max_samples_per_ray) {
    if (write && n >= keep) break;
    const float p[3] = {o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]};
    const float dt = march_step(config, t);
    const int c_pos = min(cascade_of(p), a.cascades - 1);
    int c_dt = 0;  // the cascade whose cells are at least a step long (instant-ngp's mip_from_dt)
    if (dt * R >= 1.0f) frexpf(dt * R, &c_dt);
    const int c = min(max(c_pos, c_dt), a.cascades - 1);
    const std::uint32_t cell = cell_in_cascade(p, c, a.resolution);
    if (cell_occupied(bitfield, cell)) {
      if (write) {
        const std::uint64_t j = first + n;
        for (int ax = 0; ax < 3; ++ax) {
          out.positions[3 * j + ax] = p[ax];
          out.directions[3 * j + ax] = d[ax];
        }
        out.t[j] = t;
        out.dt[j] = dt;
      }
      ++n;
      t += dt;
      continue;
    }
    // Skip voxel: leave the empty cell (DDA exit) on the ray's own step lattice.
    const float size = a.cell_size[c];
    const float lo = a.cascade_lo[c];
    const std::uint32_t local_cell = cell - static_cast<std::uint32_t>(c) * Ru * Ru * Ru;
    const std::uint32_t xyz[3] = {local_cell % Ru, (local_cell / Ru) % Ru, local_cell / (Ru * Ru)};
    float t_exit = INFINITY;
    for (int ax = 0; ax < 3; ++ax) {
      if (fabsf(d[ax]) < 1e-20f) continue;
      const float face = lo + (static_cast<float>(xyz[ax]) + (d[ax] > 0.0f ? 1.0f : 0.0f)) * size;
      t_exit = smin(t_exit, (face - o[ax]) / d[ax]);
    }
    t_exit = smin(t_exit, t1);
    do {
      const float step = march_step(config, t);
      const bool constant = (t_exit * config.cone_angle <= config.min_step) || (t * config.cone_angle >= config.max_step);
      if (constant && t_exit - t > 2.0f * step) {
        t += ceilf((t_exit - t) / step) * step;
        break;
      }
      t += step;
    } while (t < t_exit);
  }
  return n;
}

__global__ void march_count_kernel(MarchArgs a, const std::uint8_t* bitfield, const float* origins,
                                   const float* directions, std::uint32_t ray_count, std::uint64_t* counts) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  if (r >= ray_count) return;
  const SampleArrays none{};
  counts[r] = march_one(a, bitfield, origins + 3ull * r, directions + 3ull * r, r, false, 0, 0, none);
}

// Sample compaction: ray r's samples go to [offset_r, offset_r + kept) in ray order, cut at the
// capacity (gpu_cpu's prefix rule).
__global__ void march_write_kernel(MarchArgs a, const std::uint8_t* bitfield, const float* origins,
                                   const float* directions, std::uint32_t ray_count, const std::uint64_t* counts,
                                   const std::uint64_t* offsets, SampleArrays out) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  if (r >= ray_count) return;
  const std::uint64_t first = offsets[r] < out.capacity ? offsets[r] : out.capacity;
  const std::uint64_t room = out.capacity - first;
  const std::uint32_t kept = static_cast<std::uint32_t>(counts[r] < room ? counts[r] : room);
  out.ray_ranges[2 * r] = static_cast<std::uint32_t>(first);
  out.ray_ranges[2 * r + 1] = kept;
  if (kept > 0) march_one(a, bitfield, origins + 3ull * r, directions + 3ull * r, r, true, first, kept, out);
}

__global__ void ranges_end_kernel(const std::uint32_t* ranges, std::uint32_t ray_count, unsigned long long* end) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  if (r >= ray_count) return;
  const unsigned long long e = static_cast<unsigned long long>(ranges[2 * r]) + ranges[2 * r + 1];
  if (e) atomicMax(end, e);
}

// ---- volume rendering ----

__global__ void composite_forward_kernel(sdk::CompositeConfig config, const float* t, const float* dt,
                                         const std::uint32_t* ray_ranges, std::uint32_t ray_count, const float* density,
                                         const float* rgb, float* ray_rgb, float* ray_depth, float* ray_opacity,
                                         float* weights) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  if (r >= ray_count) return;
  const std::uint32_t first = ray_ranges[2 * r], n = ray_ranges[2 * r + 1];
  float T = 1.0f, c[3] = {0, 0, 0}, depth = 0.0f, opacity = 0.0f;
  for (std::uint32_t i = first; i < first + n; ++i) {
    if (T < config.min_transmittance) {  // early ray termination
      if (weights) weights[i] = 0.0f;
      continue;
    }
    const float alpha = 1.0f - expf(-density[i] * dt[i]);  // Eq. 4
    const float w = T * alpha;                              // Eq. 5
    for (int k = 0; k < 3; ++k) c[k] += w * rgb[3ull * i + k];  // Eq. 3
    depth += w * t[i];
    opacity += w;
    if (weights) weights[i] = w;
    T *= 1.0f - alpha;
  }
  for (int k = 0; k < 3; ++k) ray_rgb[3ull * r + k] = c[k] + T * config.background[k];
  if (ray_depth) ray_depth[r] = depth;
  if (ray_opacity) ray_opacity[r] = opacity;
}

// dC/dsigma_i = dt_i (T_{i+1} c_i - (C - sum_{j<=i} w_j c_j)); depth alike with t_i; dC/dc_i = w_i.
__global__ void composite_backward_kernel(sdk::CompositeConfig config, const float* t, const float* dt,
                                          const std::uint32_t* ray_ranges, std::uint32_t ray_count,
                                          const float* density, const float* rgb, const float* ray_rgb,
                                          const float* ray_depth, const float* d_ray_rgb, const float* d_ray_depth,
                                          float* d_density, float* d_rgb) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  if (r >= ray_count) return;
  const std::uint32_t first = ray_ranges[2 * r], n = ray_ranges[2 * r + 1];
  const float* C = ray_rgb + 3ull * r;
  const float* dC = d_ray_rgb + 3ull * r;
  const float D = ray_depth ? ray_depth[r] : 0.0f;
  const float dD = d_ray_depth ? d_ray_depth[r] : 0.0f;
  float T = 1.0f, acc[3] = {0, 0, 0}, acc_depth = 0.0f;
  for (std::uint32_t i = first; i < first + n; ++i) {
    if (T < config.min_transmittance) {
      d_density[i] = 0.0f;
      for (int k = 0; k < 3; ++k) d_rgb[3ull * i + k] = 0.0f;
      continue;
    }
    const float transmit = expf(-density[i] * dt[i]);
    const float w = T * (1.0f - transmit);
    const float T_next = T * transmit;
    float g = 0.0f;
    for (int k = 0; k < 3; ++k) {
      acc[k] += w * rgb[3ull * i + k];
      d_rgb[3ull * i + k] = w * dC[k];
      g += dC[k] * (T_next * rgb[3ull * i + k] - (C[k] - acc[k]));
    }
    acc_depth += w * t[i];
    g += dD * (T_next * t[i] - (D - acc_depth));
    d_density[i] = dt[i] * g;
    T = T_next;
  }
}

// x_i = o + t_i d, dir_i = d (march_rays), t_i fixed: dL/do = sum dL/dx_i, dL/dd = sum t_i dL/dx_i + dL/d dir_i.
__global__ void ray_gradients_kernel(const float* t, const std::uint32_t* ray_ranges, std::uint32_t ray_count,
                                     const float* d_sample_positions, const float* d_sample_directions,
                                     float* d_origins, float* d_directions) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  if (r >= ray_count) return;
  const std::uint32_t first = ray_ranges[2 * r], n = ray_ranges[2 * r + 1];
  float go[3] = {0.0f, 0.0f, 0.0f}, gd[3] = {0.0f, 0.0f, 0.0f};
  for (std::uint32_t i = first; i < first + n; ++i) {
    for (int k = 0; k < 3; ++k) {
      const float g = d_sample_positions[3 * static_cast<std::size_t>(i) + k];
      go[k] += g;
      gd[k] += t[i] * g;
    }
    if (d_sample_directions)
      for (int k = 0; k < 3; ++k) gd[k] += d_sample_directions[3 * static_cast<std::size_t>(i) + k];
  }
  for (int k = 0; k < 3; ++k) {
    d_origins[3 * r + k] = go[k];
    d_directions[3 * r + k] = gd[k];
  }
}

// ---- losses ----

__device__ double loss_value(const sdk::LossConfig& config, float residual) {
  const double r = residual;
  if (config.kind == sdk::LossKind::huber) {
    const double a = fabs(r), delta = config.huber_delta;
    return a <= delta ? 0.5 * r * r : delta * (a - 0.5 * delta);
  }
  return r * r;
}
__device__ float loss_derivative(const sdk::LossConfig& config, float residual) {
  if (config.kind == sdk::LossKind::huber) {
    const float delta = config.huber_delta;
    return fabsf(residual) <= delta ? residual : (residual > 0.0f ? delta : -delta);
  }
  return 2.0f * residual;
}

// Block sums of the per-element penalties (double), added once per block.
__device__ void block_add(double value, double* sum) {
  __shared__ double partial[kThreads];
  partial[threadIdx.x] = value;
  __syncthreads();
  for (unsigned s = blockDim.x / 2; s > 0; s >>= 1) {
    if (threadIdx.x < s) partial[threadIdx.x] += partial[threadIdx.x + s];
    __syncthreads();
  }
  if (threadIdx.x == 0 && partial[0] != 0.0) atomicAdd(sum, partial[0]);
}

__global__ void color_loss_kernel(sdk::LossConfig config, const float* predicted, const float* target_rgba,
                                  std::uint32_t ray_count, float scale, float* d_predicted, double* sum) {
  const std::uint64_t e = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  double value = 0.0;
  if (e < 3ull * ray_count) {
    const std::uint64_t r = e / 3, k = e % 3;
    const float residual = predicted[e] - target_rgba[4 * r + k];
    value = loss_value(config, residual);
    d_predicted[e] = loss_derivative(config, residual) * scale;
  }
  block_add(value, sum);
}

__global__ void count_valid_kernel(const float* target, std::uint32_t ray_count, unsigned int* valid) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  if (r < ray_count && target[r] > 0.0f) atomicAdd(valid, 1u);
}

__global__ void depth_loss_kernel(sdk::LossConfig config, float weight, const float* predicted, const float* target,
                                  std::uint32_t ray_count, const unsigned int* valid, float* d_predicted,
                                  double* sum) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  double value = 0.0;
  if (r < ray_count) {
    if (!(target[r] > 0.0f) || *valid == 0) {
      d_predicted[r] = 0.0f;
    } else {
      const float scale = weight / static_cast<float>(*valid);
      const float residual = predicted[r] - target[r];
      value = loss_value(config, residual);
      d_predicted[r] = loss_derivative(config, residual) * scale;
    }
  }
  block_add(value, sum);
}

// ---- Adam ----

__global__ void adam_kernel(sdk::AdamConfig c, float* params, const float* gradients, float* m, float* v,
                            std::uint64_t count, float inv_c1, float inv_c2) {
  const std::uint64_t i = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= count) return;
  float g = gradients[i];
  if (g == 0.0f) return;  // untouched entry: no update, moments kept (instant-ngp)
  g += c.l2 * params[i];
  const float mi = c.beta1 * m[i] + (1.0f - c.beta1) * g;
  const float vi = c.beta2 * v[i] + (1.0f - c.beta2) * g * g;
  m[i] = mi;
  v[i] = vi;
  const float m_hat = mi * inv_c1, v_hat = vi * inv_c2;
  params[i] -= c.learning_rate * m_hat / (sqrtf(v_hat) + c.epsilon);
}

// ---- occupancy grid ----

__device__ void position_in_cell(std::uint32_t cell, int resolution, std::uint64_t seed, std::uint64_t i, float* p) {
  const std::uint32_t R = static_cast<std::uint32_t>(resolution);
  const std::uint32_t R3 = R * R * R;
  const int c = static_cast<int>(cell / R3);
  const std::uint32_t local = cell % R3;
  const std::uint32_t xyz[3] = {local % R, (local / R) % R, local / (R * R)};
  const float size = ldexpf(1.0f, c) / static_cast<float>(R);
  const float lo = 0.5f - ldexpf(0.5f, c);
  for (int a = 0; a < 3; ++a)
    p[a] = lo + (static_cast<float>(xyz[a]) + random_unit(seed ^ kSaltCellJitter, 3 * i + a)) * size;
}

__global__ void uniform_cells_kernel(int resolution, std::uint64_t total, std::uint32_t count, std::uint64_t seed,
                                     float* positions, std::uint32_t* cells) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  cells[i] = static_cast<std::uint32_t>(random_below(seed ^ kSaltUniformCell, i, total));
  position_in_cell(cells[i], resolution, seed, i, positions + 3ull * i);
}

__global__ void popcount_kernel(const std::uint8_t* bitfield, std::uint64_t bytes, std::uint64_t* counts) {
  const std::uint64_t b = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (b < bytes) counts[b] = __popc(bitfield[b]);
}

// Occupied cells in index order (so the pick depends on the seed alone, as in gpu_cpu).
__global__ void occupied_list_kernel(const std::uint8_t* bitfield, std::uint64_t bytes, const std::uint64_t* offsets,
                                     std::uint32_t* list) {
  const std::uint64_t b = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (b >= bytes) return;
  std::uint8_t bits = bitfield[b];
  std::uint64_t o = offsets[b];
  while (bits) {
    const int bit = __ffs(bits) - 1;
    list[o++] = static_cast<std::uint32_t>(8 * b + bit);
    bits = static_cast<std::uint8_t>(bits & (bits - 1));
  }
}

__global__ void occupied_cells_kernel(int resolution, const std::uint32_t* list, std::uint64_t occupied,
                                      std::uint32_t first, std::uint32_t count, std::uint64_t seed, float* positions,
                                      std::uint32_t* cells) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  const std::uint32_t n = first + i;
  cells[n] = list[random_below(seed ^ kSaltOccupiedCell, i, occupied)];
  position_in_cell(cells[n], resolution, seed, n, positions + 3ull * n);
}

__global__ void bad_cell_kernel(const std::uint32_t* cells, std::uint32_t count, std::uint64_t total,
                                unsigned int* first_bad) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i < count && cells[i] >= total) atomicMin(first_bad, i);
}

__global__ void decay_kernel(float* density, std::uint64_t total, float decay) {
  const std::uint64_t i = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i < total) density[i] *= decay;
}

// *target = std::max(*target, value) by compare-and-swap: max is order-free, so the atomic form
// is exact.
__device__ void atomic_max_float(float* target, float value) {
  unsigned int* address = reinterpret_cast<unsigned int*>(target);
  unsigned int old = *address;
  while (true) {
    const float current = __uint_as_float(old);
    const float updated = current < value ? value : current;  // std::max(current, value)
    if (__float_as_uint(updated) == old) break;
    const unsigned int seen = atomicCAS(address, old, __float_as_uint(updated));
    if (seen == old) break;
    old = seen;
  }
}

// density[cell] = max(density[cell], d). NaN densities are ignored (gpu_cpu: d == d).
__global__ void max_kernel(float* density, const std::uint32_t* cells, const float* sample_density,
                           std::uint32_t count) {
  const std::uint32_t s = blockIdx.x * blockDim.x + threadIdx.x;
  if (s >= count) return;
  const float d = sample_density[s];
  if (!(d == d)) return;
  atomic_max_float(density + cells[s], d);
}

__global__ void bitfield_kernel(const float* density, std::uint64_t bytes, float sigma_threshold,
                                std::uint8_t* bitfield) {
  const std::uint64_t byte = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (byte >= bytes) return;
  std::uint8_t bits = 0;
  for (int b = 0; b < 8; ++b) bits |= static_cast<std::uint8_t>((density[8 * byte + b] > sigma_threshold) << b);
  bitfield[byte] = bits;
}

// ---- triangulation counters ----

__device__ void add_saturating(std::uint32_t* counter, std::uint32_t value) {
  unsigned int* address = reinterpret_cast<unsigned int*>(counter);
  unsigned int old = *address;
  while (true) {
    const unsigned int updated = old > ~0u - value ? ~0u : old + value;
    if (updated == old) break;
    const unsigned int seen = atomicCAS(address, old, updated);
    if (seen == old) break;
    old = seen;
  }
}

__global__ void accumulate_kernel(std::uint32_t* counters, int resolution, int cascades, const float* positions,
                                  const float* weights, std::uint32_t count, float threshold) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count || !(weights[i] > threshold)) return;
  std::uint32_t cell;
  if (cell_of(positions + 3ull * i, resolution, cascades, cell)) add_saturating(counters + cell, 1);
}

__global__ void boost_kernel(std::uint32_t* counters, int resolution, int cascades, const float* points,
                             std::uint32_t count, std::uint32_t boost) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  std::uint32_t cell;
  if (cell_of(points + 3ull * i, resolution, cascades, cell)) add_saturating(counters + cell, boost);
}

std::size_t align_up(std::size_t n) { return (n + 255) / 256 * 256; }

std::size_t scan_temp_bytes(std::uint64_t n) {
  std::size_t bytes = 0;
  cub::DeviceScan::ExclusiveSum(nullptr, bytes, static_cast<const std::uint64_t*>(nullptr),
                                static_cast<std::uint64_t*>(nullptr), static_cast<std::int64_t>(n));
  return bytes;
}

}  // namespace

std::string camera_rays(const sdk::RayFrame& camera, std::uint32_t first_pixel, std::uint32_t count, float* origins,
                        float* directions, Stream stream) {
  if (count == 0) return {};
  camera_rays_kernel<<<blocks_for(count), kThreads, 0, as_stream(stream)>>>(camera, first_pixel, count, origins,
                                                                            directions);
  return launch_error("camera_rays_kernel");
}

std::string sample_training_rays(const sdk::RayFrame* frames, const std::uint64_t* first_pixel,
                                 std::uint32_t frame_count, const std::uint8_t* images, std::uint32_t count,
                                 std::uint64_t seed, float* origins, float* directions, float* target_rgba,
                                 float* target_depth, std::uint32_t* ray_frame, Stream stream) {
  if (count == 0) return {};
  training_rays_kernel<<<blocks_for(count), kThreads, 0, as_stream(stream)>>>(
      frames, first_pixel, frame_count, images, count, seed, origins, directions, target_rgba, target_depth,
      ray_frame);
  return launch_error("training_rays_kernel");
}

std::size_t march_scratch_bytes(std::uint32_t ray_count) {
  const std::size_t n = ray_count ? ray_count : 1;
  return 2 * align_up(8 * n) + align_up(scan_temp_bytes(n));
}

std::string march_rays(const std::uint8_t* bitfield, int resolution, int cascades, const sdk::MarchConfig& config,
                       const float* origins, const float* directions, std::uint32_t ray_count, const SampleArrays& out,
                       void* scratch, std::size_t scratch_bytes, sdk::MarchResult& result, Stream stream_handle) {
  result = {};
  if (ray_count == 0) return {};
  cudaStream_t stream = as_stream(stream_handle);
  MarchArgs a{};
  a.config = config;
  a.resolution = resolution;
  a.cascades = cascades;
  a.half_extent = ldexpf(0.5f, cascades - 1);
  for (int c = 0; c < cascades && c < 16; ++c) {
    a.cell_size[c] = ldexpf(1.0f, c) / static_cast<float>(resolution);
    a.cascade_lo[c] = 0.5f - ldexpf(0.5f, c);
  }
  char* base = static_cast<char*>(scratch);
  auto* counts = reinterpret_cast<std::uint64_t*>(base);
  auto* offsets = reinterpret_cast<std::uint64_t*>(base + align_up(8ull * ray_count));
  void* temp = base + 2 * align_up(8ull * ray_count);
  std::size_t temp_bytes = scratch_bytes - 2 * align_up(8ull * ray_count);
  march_count_kernel<<<blocks_for(ray_count), kThreads, 0, stream>>>(a, bitfield, origins, directions, ray_count, counts);
  ORBEEZ_TRY(launch_error("march_count_kernel"));
  ORBEEZ_TRY(call_error(cub::DeviceScan::ExclusiveSum(temp, temp_bytes, counts, offsets, static_cast<std::int64_t>(ray_count), stream),
                        "cub::DeviceScan::ExclusiveSum"));
  march_write_kernel<<<blocks_for(ray_count), kThreads, 0, stream>>>(a, bitfield, origins, directions, ray_count,
                                                                     counts, offsets, out);
  ORBEEZ_TRY(launch_error("march_write_kernel"));
  std::uint64_t last[2] = {0, 0};
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&last[0], offsets + ray_count - 1, 8, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&last[1], counts + ray_count - 1, 8, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaStreamSynchronize(stream), "cudaStreamSynchronize"));
  const std::uint64_t total = last[0] + last[1];
  result.sample_count = static_cast<std::uint32_t>(total < out.capacity ? total : out.capacity);
  result.capacity_reached = total > out.capacity;
  return {};
}

std::string ranges_end(const std::uint32_t* ray_ranges, std::uint32_t ray_count, void* scratch, std::uint64_t& end,
                       Stream stream_handle) {
  end = 0;
  if (ray_count == 0) return {};
  cudaStream_t stream = as_stream(stream_handle);
  auto* device_end = static_cast<unsigned long long*>(scratch);
  ORBEEZ_TRY(call_error(cudaMemsetAsync(device_end, 0, 8, stream), "cudaMemsetAsync"));
  ranges_end_kernel<<<blocks_for(ray_count), kThreads, 0, stream>>>(ray_ranges, ray_count, device_end);
  ORBEEZ_TRY(launch_error("ranges_end_kernel"));
  unsigned long long host_end = 0;
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&host_end, device_end, 8, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaStreamSynchronize(stream), "cudaStreamSynchronize"));
  end = host_end;
  return {};
}

std::string composite_forward(const sdk::CompositeConfig& config, const float* t, const float* dt,
                              const std::uint32_t* ray_ranges, std::uint32_t ray_count, const float* density,
                              const float* rgb, float* ray_rgb, float* ray_depth, float* ray_opacity, float* weights,
                              Stream stream) {
  if (ray_count == 0) return {};
  composite_forward_kernel<<<blocks_for(ray_count, 128), 128, 0, as_stream(stream)>>>(
      config, t, dt, ray_ranges, ray_count, density, rgb, ray_rgb, ray_depth, ray_opacity, weights);
  return launch_error("composite_forward_kernel");
}

std::string composite_backward(const sdk::CompositeConfig& config, const float* t, const float* dt,
                               const std::uint32_t* ray_ranges, std::uint32_t ray_count, const float* density,
                               const float* rgb, const float* ray_rgb, const float* ray_depth, const float* d_ray_rgb,
                               const float* d_ray_depth, float* d_density, float* d_rgb, Stream stream) {
  if (ray_count == 0) return {};
  composite_backward_kernel<<<blocks_for(ray_count, 128), 128, 0, as_stream(stream)>>>(
      config, t, dt, ray_ranges, ray_count, density, rgb, ray_rgb, ray_depth, d_ray_rgb, d_ray_depth, d_density,
      d_rgb);
  return launch_error("composite_backward_kernel");
}

std::string ray_gradients(const float* t, const std::uint32_t* ray_ranges, std::uint32_t ray_count,
                          const float* d_sample_positions, const float* d_sample_directions, float* d_origins,
                          float* d_directions, Stream stream) {
  if (ray_count == 0) return {};
  ray_gradients_kernel<<<blocks_for(ray_count, 128), 128, 0, as_stream(stream)>>>(
      t, ray_ranges, ray_count, d_sample_positions, d_sample_directions, d_origins, d_directions);
  return launch_error("ray_gradients_kernel");
}

std::string color_loss(const sdk::LossConfig& config, const float* predicted, const float* target_rgba,
                       std::uint32_t ray_count, float* d_predicted, void* scratch, double& loss, Stream stream_handle) {
  loss = 0.0;
  if (ray_count == 0) return {};
  cudaStream_t stream = as_stream(stream_handle);
  auto* sum = static_cast<double*>(scratch);
  const double elements = 3.0 * ray_count;
  const float scale = static_cast<float>(1.0 / elements);
  ORBEEZ_TRY(call_error(cudaMemsetAsync(sum, 0, 8, stream), "cudaMemsetAsync"));
  color_loss_kernel<<<blocks_for(3ull * ray_count), kThreads, 0, stream>>>(config, predicted, target_rgba, ray_count,
                                                                           scale, d_predicted, sum);
  ORBEEZ_TRY(launch_error("color_loss_kernel"));
  double host_sum = 0.0;
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&host_sum, sum, 8, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaStreamSynchronize(stream), "cudaStreamSynchronize"));
  loss = host_sum / elements;
  return {};
}

std::string depth_loss(const sdk::LossConfig& config, float weight, const float* predicted, const float* target,
                       std::uint32_t ray_count, float* d_predicted, void* scratch, double& loss, Stream stream_handle) {
  loss = 0.0;
  if (ray_count == 0) return {};
  cudaStream_t stream = as_stream(stream_handle);
  auto* sum = static_cast<double*>(scratch);
  auto* valid = reinterpret_cast<unsigned int*>(static_cast<char*>(scratch) + 8);
  ORBEEZ_TRY(call_error(cudaMemsetAsync(scratch, 0, 16, stream), "cudaMemsetAsync"));
  count_valid_kernel<<<blocks_for(ray_count), kThreads, 0, stream>>>(target, ray_count, valid);
  ORBEEZ_TRY(launch_error("count_valid_kernel"));
  depth_loss_kernel<<<blocks_for(ray_count), kThreads, 0, stream>>>(config, weight, predicted, target, ray_count, valid,
                                                                    d_predicted, sum);
  ORBEEZ_TRY(launch_error("depth_loss_kernel"));
  struct {
    double sum;
    unsigned int valid;
    unsigned int pad;
  } host{};
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&host, scratch, 16, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaStreamSynchronize(stream), "cudaStreamSynchronize"));
  loss = host.valid ? weight * host.sum / host.valid : 0.0;
  return {};
}

std::string adam_step(const sdk::AdamConfig& c, float* params, const float* gradients, float* m, float* v,
                      std::uint64_t count, std::uint64_t step, Stream stream) {
  if (count == 0) return {};
  // Bias corrections of Kingma & Ba, Alg. 1, folded into the step (in double, as gpu_cpu).
  const double correction1 = 1.0 - std::pow(static_cast<double>(c.beta1), static_cast<double>(step));
  const double correction2 = 1.0 - std::pow(static_cast<double>(c.beta2), static_cast<double>(step));
  adam_kernel<<<blocks_for(count), kThreads, 0, as_stream(stream)>>>(c, params, gradients, m, v, count,
                                                                     static_cast<float>(1.0 / correction1),
                                                                     static_cast<float>(1.0 / correction2));
  return launch_error("adam_kernel");
}

std::size_t occupancy_scratch_bytes(std::uint64_t cells) {
  const std::uint64_t bytes = cells / 8 ? cells / 8 : 1;
  return 2 * align_up(8 * bytes) + align_up(4 * cells) + align_up(scan_temp_bytes(bytes));
}

std::string occupancy_sample_cells(const std::uint8_t* bitfield, int resolution, int cascades,
                                   std::uint32_t uniform_count, std::uint32_t occupied_count, std::uint64_t seed,
                                   float* positions, std::uint32_t* cells, void* scratch, std::size_t scratch_bytes,
                                   std::uint32_t& count, Stream stream_handle) {
  cudaStream_t stream = as_stream(stream_handle);
  const std::uint64_t total = static_cast<std::uint64_t>(cascades) * resolution * resolution * resolution;
  count = 0;
  if (uniform_count > 0) {
    uniform_cells_kernel<<<blocks_for(uniform_count), kThreads, 0, stream>>>(resolution, total, uniform_count, seed,
                                                                             positions, cells);
    ORBEEZ_TRY(launch_error("uniform_cells_kernel"));
  }
  count = uniform_count;
  if (occupied_count == 0) return {};
  const std::uint64_t bytes = total / 8;
  char* base = static_cast<char*>(scratch);
  auto* popcounts = reinterpret_cast<std::uint64_t*>(base);
  auto* offsets = reinterpret_cast<std::uint64_t*>(base + align_up(8 * bytes));
  auto* list = reinterpret_cast<std::uint32_t*>(base + 2 * align_up(8 * bytes));
  void* temp = base + 2 * align_up(8 * bytes) + align_up(4 * total);
  std::size_t temp_bytes = scratch_bytes - (2 * align_up(8 * bytes) + align_up(4 * total));
  popcount_kernel<<<blocks_for(bytes), kThreads, 0, stream>>>(bitfield, bytes, popcounts);
  ORBEEZ_TRY(launch_error("popcount_kernel"));
  ORBEEZ_TRY(call_error(cub::DeviceScan::ExclusiveSum(temp, temp_bytes, popcounts, offsets, static_cast<std::int64_t>(bytes), stream),
                        "cub::DeviceScan::ExclusiveSum"));
  occupied_list_kernel<<<blocks_for(bytes), kThreads, 0, stream>>>(bitfield, bytes, offsets, list);
  ORBEEZ_TRY(launch_error("occupied_list_kernel"));
  std::uint64_t last[2] = {0, 0};
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&last[0], offsets + bytes - 1, 8, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&last[1], popcounts + bytes - 1, 8, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaStreamSynchronize(stream), "cudaStreamSynchronize"));
  const std::uint64_t occupied = last[0] + last[1];
  if (occupied == 0) return {};  // nothing occupied yet: only the uniform cells
  occupied_cells_kernel<<<blocks_for(occupied_count), kThreads, 0, stream>>>(resolution, list, occupied, uniform_count,
                                                                             occupied_count, seed, positions, cells);
  ORBEEZ_TRY(launch_error("occupied_cells_kernel"));
  count = uniform_count + occupied_count;
  return {};
}

std::string first_bad_cell(const std::uint32_t* cells, std::uint32_t count, std::uint64_t total, void* scratch,
                           std::uint32_t& first_bad, Stream stream_handle) {
  first_bad = ~0u;
  if (count == 0) return {};
  cudaStream_t stream = as_stream(stream_handle);
  auto* device_bad = static_cast<unsigned int*>(scratch);
  ORBEEZ_TRY(call_error(cudaMemsetAsync(device_bad, 0xff, 4, stream), "cudaMemsetAsync"));
  bad_cell_kernel<<<blocks_for(count), kThreads, 0, stream>>>(cells, count, total, device_bad);
  ORBEEZ_TRY(launch_error("bad_cell_kernel"));
  unsigned int host_bad = ~0u;
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&host_bad, device_bad, 4, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaStreamSynchronize(stream), "cudaStreamSynchronize"));
  first_bad = host_bad;
  return {};
}

std::string occupancy_update(float* density, std::uint8_t* bitfield, int resolution, int cascades,
                             const sdk::OccupancyUpdateConfig& config, const std::uint32_t* cells,
                             const float* sample_density, std::uint32_t count, Stream stream_handle) {
  cudaStream_t stream = as_stream(stream_handle);
  const std::uint64_t total = static_cast<std::uint64_t>(cascades) * resolution * resolution * resolution;
  decay_kernel<<<blocks_for(total), kThreads, 0, stream>>>(density, total, config.decay);
  ORBEEZ_TRY(launch_error("decay_kernel"));
  if (count > 0) {
    max_kernel<<<blocks_for(count), kThreads, 0, stream>>>(density, cells, sample_density, count);
    ORBEEZ_TRY(launch_error("max_kernel"));
  }
  // Occupied: sigma * min_step > threshold (opacity per minimal step).
  const float sigma_threshold = config.opacity_threshold / config.min_step;
  bitfield_kernel<<<blocks_for(total / 8), kThreads, 0, stream>>>(density, total / 8, sigma_threshold, bitfield);
  return launch_error("bitfield_kernel");
}

std::string triangulation_accumulate(std::uint32_t* counters, int resolution, int cascades, const float* positions,
                                     const float* weights, std::uint32_t sample_count, float weight_threshold,
                                     Stream stream) {
  if (sample_count == 0) return {};
  accumulate_kernel<<<blocks_for(sample_count), kThreads, 0, as_stream(stream)>>>(
      counters, resolution, cascades, positions, weights, sample_count, weight_threshold);
  return launch_error("accumulate_kernel");
}

std::string triangulation_boost(std::uint32_t* counters, int resolution, int cascades, const float* points,
                                std::uint32_t point_count, std::uint32_t boost, Stream stream) {
  if (point_count == 0) return {};
  boost_kernel<<<blocks_for(point_count), kThreads, 0, as_stream(stream)>>>(counters, resolution, cascades, points,
                                                                            point_count, boost);
  return launch_error("boost_kernel");
}

// ---- inference rendering in rounds (render_rays; gpu_cpu's render.cpp) ----
//
// Per round: one thread per alive ray resumes its march for up to `steps` samples into its own
// fixed slots (unused slots padded with a harmless point; the field evaluates them and nobody
// reads the result, as instant-ngp's testbed does), the field runs on alive * steps slots, one
// thread per alive ray composites its samples and retires or keeps the ray, and
// cub::DeviceSelect::Flagged compacts the alive list in ray order (stable, so every ray's result
// is independent of the schedule). The march is march_one's loop made resumable (the same
// operations in the same order), so a ray gets exactly march_rays' samples.
namespace {

struct RenderRay {
  float t, t1, T;
  float rgb[3];
  float depth, opacity;
  std::uint32_t n;
  // RenderReadout's crossing: the double sum of the clean weights before it, and where it lies.
  double level_opacity;
  float crossing;
  std::uint32_t crossed;
};

// What render_composite_kernel needs of a RenderReadout (off: a plain render_rays).
struct ReadoutArgs {
  bool on;
  bool density_only;
  float level;
  float stop_opacity;
  float* depth_at_level;
};

// gpu_cpu's stop rule (render.cpp): the opacity reached the stop and a level <= the stop was
// crossed too (the float running opacity can reach the stop a sample before the double sum).
__device__ bool readout_stopped(const RenderRay& st, const ReadoutArgs& ro) {
  return st.opacity >= ro.stop_opacity && (st.crossed || ro.level > ro.stop_opacity);
}

// The SDK's opacity_crossing_step (compute_backend.h; gpu_cpu and nerf_map call it), operation
// for operation in double: a device copy, since the SDK header is host code.
__device__ bool opacity_crossing(double& before, float w, float t, float dt, float level, float& crossing) {
  const double wi = w > 0.0f && isfinite(w) ? static_cast<double>(w) : 0.0;
  if (before + wi < level) {
    before += wi;
    return false;
  }
  const double T = fmax(1.0 - before, 1e-12);
  const double alpha = fmin(wi / T, 1.0 - 1e-12);
  const double need = fmin(fmax((level - before) / T, 0.0), alpha);
  const double f = alpha > 0.0 ? log1p(-need) / log1p(-alpha) : 0.0;
  crossing = static_cast<float>(t - 0.5 * dt + fmin(fmax(f, 0.0), 1.0) * dt);
  return true;
}

__device__ bool render_entry(const MarchArgs& a, const float* o, const float* d, std::uint32_t ray, float& t,
                             float& t1) {
  const sdk::MarchConfig& config = a.config;
  float t0 = config.t_near;
  t1 = config.t_far;
  for (int ax = 0; ax < 3; ++ax) {
    const float lo = 0.5f - a.half_extent, hi = 0.5f + a.half_extent;
    if (fabsf(d[ax]) < 1e-20f) {
      if (o[ax] < lo || o[ax] >= hi) return false;
      continue;
    }
    const float inv = 1.0f / d[ax];
    const float ta = (lo - o[ax]) * inv, tb = (hi - o[ax]) * inv;
    t0 = smax(t0, smin(ta, tb));
    t1 = smin(t1, smax(ta, tb));
  }
  if (!(t0 < t1)) return false;
  t = t0;
  if (config.jitter) t += march_step(config, t) * random_unit(config.seed ^ kSaltJitter, ray);
  return true;
}

// march_one's loop from (t, n) until `budget` samples were written at slot `first` on.
__device__ std::uint32_t render_march(const MarchArgs& a, const std::uint8_t* bitfield, const float* o, const float* d,
                                      float& t, float t1, std::uint32_t& n, std::uint32_t budget, std::uint64_t first,
                                      float* positions, float* directions, float* ts, float* dts) {
  const sdk::MarchConfig& config = a.config;
  const float R = static_cast<float>(a.resolution);
  const std::uint32_t Ru = static_cast<std::uint32_t>(a.resolution);
  std::uint32_t emitted = 0;
  while (t < t1 && n < config.max_samples_per_ray && emitted < budget) {
    const float p[3] = {o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]};
    const float dt = march_step(config, t);
    const int c_pos = min(cascade_of(p), a.cascades - 1);
    int c_dt = 0;
    if (dt * R >= 1.0f) frexpf(dt * R, &c_dt);
    const int c = min(max(c_pos, c_dt), a.cascades - 1);
    const std::uint32_t cell = cell_in_cascade(p, c, a.resolution);
    if (cell_occupied(bitfield, cell)) {
      const std::uint64_t j = first + emitted;
      for (int ax = 0; ax < 3; ++ax) {
        positions[3 * j + ax] = p[ax];
        directions[3 * j + ax] = d[ax];
      }
      ts[j] = t;
      dts[j] = dt;
      ++n;
      ++emitted;
      t += dt;
      continue;
    }
    const float size = a.cell_size[c];
    const float lo = a.cascade_lo[c];
    const std::uint32_t local_cell = cell - static_cast<std::uint32_t>(c) * Ru * Ru * Ru;
    const std::uint32_t xyz[3] = {local_cell % Ru, (local_cell / Ru) % Ru, local_cell / (Ru * Ru)};
    float t_exit = INFINITY;
    for (int ax = 0; ax < 3; ++ax) {
      if (fabsf(d[ax]) < 1e-20f) continue;
      const float face = lo + (static_cast<float>(xyz[ax]) + (d[ax] > 0.0f ? 1.0f : 0.0f)) * size;
      t_exit = smin(t_exit, (face - o[ax]) / d[ax]);
    }
    t_exit = smin(t_exit, t1);
    do {
      const float step = march_step(config, t);
      const bool constant = (t_exit * config.cone_angle <= config.min_step) || (t * config.cone_angle >= config.max_step);
      if (constant && t_exit - t > 2.0f * step) {
        t += ceilf((t_exit - t) / step) * step;
        break;
      }
      t += step;
    } while (t < t_exit);
  }
  return emitted;
}

__device__ void render_finish(const RenderRay& st, const float* background, std::uint32_t r, float* rgb, float* depth,
                              float* opacity, const ReadoutArgs& ro) {
  if (rgb && !ro.density_only)
    for (int k = 0; k < 3; ++k) rgb[3ull * r + k] = st.rgb[k] + st.T * background[k];
  if (depth) depth[r] = st.depth;
  if (opacity) opacity[r] = st.opacity;
  if (ro.depth_at_level) ro.depth_at_level[r] = st.crossed ? st.crossing : 0.0f;
}

__global__ void render_init_kernel(MarchArgs a, sdk::CompositeConfig cc, const float* origins, const float* directions,
                                   std::uint32_t ray_count, RenderRay* state, std::uint32_t* ids, std::uint8_t* flags,
                                   float* rgb, float* depth, float* opacity, ReadoutArgs ro) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  if (r >= ray_count) return;
  RenderRay st{};
  st.T = 1.0f;
  const bool enters = render_entry(a, origins + 3ull * r, directions + 3ull * r, r, st.t, st.t1);
  state[r] = st;
  ids[r] = r;
  flags[r] = enters ? 1 : 0;
  if (!enters) render_finish(st, cc.background, r, rgb, depth, opacity, ro);
}

__global__ void render_march_kernel(MarchArgs a, const std::uint8_t* bitfield, const float* origins,
                                    const float* directions, const std::uint32_t* alive, std::uint32_t alive_count,
                                    std::uint32_t steps, RenderRay* state, std::uint32_t* counts, float* positions,
                                    float* dirs, float* ts, float* dts, unsigned long long* total) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= alive_count) return;
  const std::uint32_t r = alive[i];
  RenderRay st = state[r];
  const std::uint64_t first = static_cast<std::uint64_t>(i) * steps;
  const std::uint32_t n = render_march(a, bitfield, origins + 3ull * r, directions + 3ull * r, st.t, st.t1, st.n, steps,
                                       first, positions, dirs, ts, dts);
  for (std::uint32_t j = n; j < steps; ++j) {  // padding the field may evaluate freely
    const std::uint64_t k = first + j;
    for (int ax = 0; ax < 3; ++ax) {
      positions[3 * k + ax] = 0.5f;
      dirs[3 * k + ax] = ax == 2 ? 1.0f : 0.0f;
    }
    ts[k] = 0.0f;
    dts[k] = 0.0f;
  }
  state[r] = st;
  counts[i] = n;
  if (n) atomicAdd(total, static_cast<unsigned long long>(n));
}

__global__ void render_composite_kernel(sdk::CompositeConfig cc, sdk::MarchConfig mc, const std::uint32_t* alive,
                                        std::uint32_t alive_count, std::uint32_t steps, const std::uint32_t* counts,
                                        const float* ts, const float* dts, const float* density, const float* srgb,
                                        RenderRay* state, std::uint8_t* flags, float* rgb, float* depth,
                                        float* opacity, ReadoutArgs ro) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= alive_count) return;
  const std::uint32_t r = alive[i];
  RenderRay st = state[r];
  const std::uint64_t first = static_cast<std::uint64_t>(i) * steps;
  for (std::uint64_t j = first; j < first + counts[i]; ++j) {
    if (st.T < cc.min_transmittance) break;  // early ray termination
    const float alpha = 1.0f - expf(-density[j] * dts[j]);      // Eq. 4
    const float w = st.T * alpha;                                // Eq. 5
    if (!ro.density_only)
      for (int k = 0; k < 3; ++k) st.rgb[k] += w * srgb[3 * j + k];  // Eq. 3
    st.depth += w * ts[j];
    st.opacity += w;
    st.T *= 1.0f - alpha;
    if (ro.on && !st.crossed)
      st.crossed = opacity_crossing(st.level_opacity, w, ts[j], dts[j], ro.level, st.crossing) ? 1u : 0u;
    if (readout_stopped(st, ro)) break;  // the readout's early exit
  }
  state[r] = st;
  const bool done = st.T < cc.min_transmittance || readout_stopped(st, ro) || !(st.t < st.t1) ||
                    st.n >= mc.max_samples_per_ray;
  flags[i] = done ? 0 : 1;
  if (done) render_finish(st, cc.background, r, rgb, depth, opacity, ro);
}

struct RenderLayout {
  std::size_t state, ids_a, ids_b, flags, counts, selected, total, positions, dirs, ts, dts, density, rgb, act, temp,
      temp_bytes, end;
  std::uint64_t slots;
};

std::size_t select_temp_bytes(std::uint32_t n) {
  std::size_t bytes = 0;
  cub::DeviceSelect::Flagged(nullptr, bytes, static_cast<const std::uint32_t*>(nullptr),
                             static_cast<const std::uint8_t*>(nullptr), static_cast<std::uint32_t*>(nullptr),
                             static_cast<std::uint32_t*>(nullptr), static_cast<std::int64_t>(n));
  return bytes;
}

// Most slots a round can ask for: steps = clamp(round_samples / alive, min, max), so alive *
// steps <= max(round_samples, rays * min_steps) (and <= rays * max_steps).
std::uint64_t render_slots(const sdk::RenderConfig& c, std::uint32_t rays) {
  const std::uint64_t min_steps = c.min_steps_per_round ? c.min_steps_per_round : 1;
  const std::uint64_t max_steps = c.max_steps_per_round > min_steps ? c.max_steps_per_round : min_steps;
  std::uint64_t s = c.round_samples > rays * min_steps ? c.round_samples : rays * min_steps;
  if (s > rays * max_steps) s = rays * max_steps;
  return s ? s : 1;
}

RenderLayout render_layout(const FieldShape& shape, const sdk::RenderConfig& c, std::uint32_t rays) {
  RenderLayout l{};
  const std::uint64_t n = rays ? rays : 1;
  l.slots = render_slots(c, rays);
  std::size_t at = 0;
  auto take = [&](std::size_t bytes) {
    const std::size_t here = at;
    at += align_up(bytes);
    return here;
  };
  l.state = take(n * sizeof(RenderRay));
  l.ids_a = take(4 * n);
  l.ids_b = take(4 * n);
  l.flags = take(n);
  l.counts = take(4 * n);
  l.selected = take(8);
  l.total = take(8);
  l.positions = take(12 * l.slots);
  l.dirs = take(12 * l.slots);
  l.ts = take(4 * l.slots);
  l.dts = take(4 * l.slots);
  l.density = take(4 * l.slots);
  l.rgb = take(12 * l.slots);
  l.act = take(4 * l.slots * field_floats_per_sample(shape, true));
  l.temp_bytes = select_temp_bytes(static_cast<std::uint32_t>(n));
  l.temp = take(l.temp_bytes);
  l.end = at;
  return l;
}

}  // namespace

std::size_t render_scratch_bytes(const FieldShape& shape, const sdk::RenderConfig& config, std::uint32_t ray_count) {
  return render_layout(shape, config, ray_count).end;
}

std::string render_rays(const FieldShape& shape, const float* params, const std::uint8_t* bitfield, int resolution,
                        int cascades, const sdk::RenderConfig& config, const float* origins, const float* directions,
                        std::uint32_t ray_count, float* rgb, float* depth, float* opacity, void* scratch,
                        std::size_t scratch_bytes, sdk::RenderStats& stats, Stream stream_handle,
                        const sdk::RenderReadout* readout, float* depth_at_level) {
  stats = {};
  ReadoutArgs ro{};
  ro.on = readout != nullptr;
  ro.density_only = readout && readout->density_only;
  ro.level = readout ? readout->level : 0.5f;
  ro.stop_opacity = readout ? readout->stop_opacity : 2.0f;
  ro.depth_at_level = readout ? depth_at_level : nullptr;
  if (ray_count == 0) return {};
  cudaStream_t stream = as_stream(stream_handle);
  const RenderLayout l = render_layout(shape, config, ray_count);
  if (scratch_bytes < l.end) return "render_rays: scratch of " + std::to_string(scratch_bytes) + " bytes, needs " + std::to_string(l.end);
  char* base = static_cast<char*>(scratch);
  auto* state = reinterpret_cast<RenderRay*>(base + l.state);
  auto* ids_a = reinterpret_cast<std::uint32_t*>(base + l.ids_a);
  auto* ids_b = reinterpret_cast<std::uint32_t*>(base + l.ids_b);
  auto* flags = reinterpret_cast<std::uint8_t*>(base + l.flags);
  auto* counts = reinterpret_cast<std::uint32_t*>(base + l.counts);
  auto* selected = reinterpret_cast<std::uint32_t*>(base + l.selected);
  auto* total = reinterpret_cast<unsigned long long*>(base + l.total);
  auto* positions = reinterpret_cast<float*>(base + l.positions);
  auto* dirs = reinterpret_cast<float*>(base + l.dirs);
  auto* ts = reinterpret_cast<float*>(base + l.ts);
  auto* dts = reinterpret_cast<float*>(base + l.dts);
  auto* density = reinterpret_cast<float*>(base + l.density);
  auto* srgb = reinterpret_cast<float*>(base + l.rgb);
  auto* act = reinterpret_cast<float*>(base + l.act);
  void* temp = base + l.temp;

  MarchArgs a{};
  a.config = config.march;
  a.resolution = resolution;
  a.cascades = cascades;
  a.half_extent = ldexpf(0.5f, cascades - 1);
  for (int c = 0; c < cascades && c < 16; ++c) {
    a.cell_size[c] = ldexpf(1.0f, c) / static_cast<float>(resolution);
    a.cascade_lo[c] = 0.5f - ldexpf(0.5f, c);
  }
  ORBEEZ_TRY(call_error(cudaMemsetAsync(total, 0, 8, stream), "cudaMemsetAsync"));
  render_init_kernel<<<blocks_for(ray_count), kThreads, 0, stream>>>(a, config.composite, origins, directions,
                                                                     ray_count, state, ids_a, flags, rgb, depth, opacity,
                                                                     ro);
  ORBEEZ_TRY(launch_error("render_init_kernel"));
  // Compacts `from` (count entries) by flags into `to`; returns the survivors (waits).
  auto compact = [&](const std::uint32_t* from, std::uint32_t count, std::uint32_t* to, std::uint32_t& kept) -> std::string {
    std::size_t temp_bytes = l.temp_bytes;
    ORBEEZ_TRY(call_error(cub::DeviceSelect::Flagged(temp, temp_bytes, from, flags, to, selected,
                                                     static_cast<std::int64_t>(count), stream),
                          "cub::DeviceSelect::Flagged"));
    ORBEEZ_TRY(call_error(cudaMemcpyAsync(&kept, selected, 4, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
    return call_error(cudaStreamSynchronize(stream), "cudaStreamSynchronize");
  };
  std::uint32_t alive = 0;
  ORBEEZ_TRY(compact(ids_a, ray_count, ids_b, alive));
  std::uint32_t* cur = ids_b;
  std::uint32_t* other = ids_a;
  const std::uint32_t min_steps = config.min_steps_per_round ? config.min_steps_per_round : 1;
  const std::uint32_t max_steps = config.max_steps_per_round > min_steps ? config.max_steps_per_round : min_steps;
  while (alive > 0) {
    std::uint32_t steps = config.round_samples / alive;
    steps = steps < min_steps ? min_steps : (steps > max_steps ? max_steps : steps);
    const std::uint64_t slots = static_cast<std::uint64_t>(alive) * steps;
    if (slots > l.slots) return "render_rays: round of " + std::to_string(slots) + " slots exceeds the scratch's " + std::to_string(l.slots);
    render_march_kernel<<<blocks_for(alive), kThreads, 0, stream>>>(a, bitfield, origins, directions, cur, alive, steps,
                                                                    state, counts, positions, dirs, ts, dts, total);
    ORBEEZ_TRY(launch_error("render_march_kernel"));
    // The fused MLP keeps nothing for inference (act unused).
    ORBEEZ_TRY(field_forward(shape, params, positions, dirs, static_cast<std::uint32_t>(slots), ro.density_only, density,
                             srgb, fused_mlp_active(shape) ? nullptr : act, stream_handle));
    render_composite_kernel<<<blocks_for(alive), kThreads, 0, stream>>>(config.composite, config.march, cur, alive, steps,
                                                                        counts, ts, dts, density, srgb, state, flags,
                                                                        rgb, depth, opacity, ro);
    ORBEEZ_TRY(launch_error("render_composite_kernel"));
    std::uint32_t kept = 0;
    ORBEEZ_TRY(compact(cur, alive, other, kept));
    std::swap(cur, other);
    alive = kept;
    ++stats.rounds;
  }
  unsigned long long samples = 0;
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&samples, total, 8, cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaStreamSynchronize(stream), "cudaStreamSynchronize"));
  stats.samples = samples;
  return {};
}

// ---- training-step helpers (SDK 1.5; gpu_cpu's training_helpers.cpp) ----
namespace {

// Scratch layout of occupancy_finalize: sum of the counted densities, their count, the occupied
// cells (doubles: block_add sums them; counts stay exact below 2^53).
struct FinalizeSums {
  double density_sum, counted, occupied;
};

__device__ __forceinline__ bool bit_set(const std::uint8_t* bits, std::uint64_t i) { return (bits[i >> 3] >> (i & 7)) & 1u; }

// The densities' sum in a fixed order, so the threshold is the same run to run: each block's
// tree sum goes to its own slot of `block_sums` (not an atomic add in whatever order the blocks
// finish), and reduce_block_sums adds the slots in one block, in index order per thread, then by
// a tree. The count is of whole numbers (exact in double), so its atomic adds are exact.
__global__ void mean_density_kernel(const float* density, std::uint64_t cells, const std::uint8_t* mean_excluded,
                                    FinalizeSums* sums, double* block_sums) {
  const std::uint64_t i = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  const bool counted = i < cells && !(mean_excluded && bit_set(mean_excluded, i));
  __shared__ double partial[kThreads];
  partial[threadIdx.x] = counted ? static_cast<double>(density[i]) : 0.0;
  __syncthreads();
  for (unsigned s = blockDim.x / 2; s > 0; s >>= 1) {
    if (threadIdx.x < s) partial[threadIdx.x] += partial[threadIdx.x + s];
    __syncthreads();
  }
  if (threadIdx.x == 0) block_sums[blockIdx.x] = partial[0];
  __syncthreads();  // block_add reuses its own shared partials
  block_add(counted ? 1.0 : 0.0, &sums->counted);
}

__global__ void reduce_block_sums(const double* block_sums, std::uint64_t count, FinalizeSums* sums) {
  __shared__ double partial[kThreads];
  double v = 0.0;
  for (std::uint64_t k = threadIdx.x; k < count; k += blockDim.x) v += block_sums[k];
  partial[threadIdx.x] = v;
  __syncthreads();
  for (unsigned s = blockDim.x / 2; s > 0; s >>= 1) {
    if (threadIdx.x < s) partial[threadIdx.x] += partial[threadIdx.x + s];
    __syncthreads();
  }
  if (threadIdx.x == 0) sums->density_sum = partial[0];
}

// The threshold from the device's sums, computed by every thread alike (as the host does from the
// same two numbers), so no round trip sits between the mean and the bits.
__host__ __device__ __forceinline__ double finalize_mean(const FinalizeSums& sums) {
  return sums.density_sum / (sums.counted > 1.0 ? sums.counted : 1.0);
}
// max(min(threshold, mean), floor) with std::min / std::max's comparisons (smin / smax), on the
// device for the bits and on the host for the result.
__host__ __device__ __forceinline__ float finalize_threshold(const sdk::OccupancyFinalizeConfig& c,
                                                             const FinalizeSums& sums) {
  const float mean = static_cast<float>(finalize_mean(sums));
  const float lower = mean < c.sigma_threshold ? mean : c.sigma_threshold;
  return lower < c.sigma_floor ? c.sigma_floor : lower;
}

__global__ void finalize_bits_kernel(sdk::OccupancyFinalizeConfig config, const float* density, std::uint64_t bytes,
                                     const std::uint8_t* keep_empty, std::uint8_t* bitfield, FinalizeSums* sums) {
  const std::uint64_t byte = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  int occupied = 0;
  if (byte < bytes) {
    std::uint8_t b = bitfield[byte];
    if (config.adaptive) {
      const float threshold = finalize_threshold(config, *sums);
      b = 0;
      for (int j = 0; j < 8; ++j) b |= static_cast<std::uint8_t>((density[8 * byte + j] > threshold) << j);
    }
    if (keep_empty) b = static_cast<std::uint8_t>(b & ~keep_empty[byte]);
    bitfield[byte] = b;
    occupied = __popc(b);
  }
  block_add(static_cast<double>(occupied), &sums->occupied);
}

// density = max(density, floor), the bit by a word-wide atomicOr (little-endian: bit c & 31 of
// word c >> 5 is bit c & 7 of byte c >> 3).
__global__ void mark_cells_kernel(float* density, std::uint8_t* bitfield, const std::uint32_t* cells,
                                  std::uint32_t count, float floor_value) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  const std::uint32_t c = cells[i];
  atomic_max_float(density + c, floor_value);
  atomicOr(reinterpret_cast<unsigned int*>(bitfield) + (c >> 5), 1u << (c & 31));
}

__global__ void color_affine_forward_kernel(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                                            const float* frame_affine, std::uint32_t frame_count, float* corrected) {
  const std::uint64_t e = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (e >= 3ull * ray_count) return;
  const std::uint64_t r = e / 3, c = e % 3;
  const std::uint32_t f = ray_frame[r];
  const float x = rgb[e];
  corrected[e] = f < frame_count ? frame_affine[6ull * f + c] * x + frame_affine[6ull * f + 3 + c] : x;
}

// One thread per ray; frame sums in double atomics (frames x 6), ray counts in u32 atomics.
__global__ void color_affine_backward_kernel(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                                             const float* frame_affine, std::uint32_t frame_count, float* d_rgb,
                                             double* sums, std::uint32_t* frame_rays) {
  const std::uint32_t r = blockIdx.x * blockDim.x + threadIdx.x;
  if (r >= ray_count) return;
  const std::uint32_t f = ray_frame[r];
  if (f >= frame_count) return;
  if (frame_rays) atomicAdd(frame_rays + f, 1u);
  const float* gain = frame_affine + 6ull * f;
  float* d = d_rgb + 3ull * r;
  const float* x = rgb + 3ull * r;
  const bool finite = is_finite(d[0]) && is_finite(d[1]) && is_finite(d[2]) && is_finite(x[0]) && is_finite(x[1]) &&
                      is_finite(x[2]);
  for (int c = 0; c < 3; ++c) {
    if (finite) {
      atomicAdd(sums + 6ull * f + c, static_cast<double>(gain[c]) * x[c] * d[c]);
      atomicAdd(sums + 6ull * f + 3 + c, static_cast<double>(d[c]));
    }
    d[c] = gain[c] * d[c];
  }
}

__global__ void to_float_kernel(const double* in, std::uint64_t count, float* out) {
  const std::uint64_t i = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i < count) out[i] = static_cast<float>(in[i]);
}

__global__ void scale_near_kernel(const float* t, std::uint32_t count, float t0, float* d_density, float* d_rgb,
                                  double* sum) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  float s = 0.0f;
  if (i < count) {
    const float r = t[i] / t0;
    s = smin(1.0f, r * r);  // Philip & Deschaintre 2023
    if (s != 1.0f) {
      d_density[i] *= s;
      if (d_rgb)
        for (int c = 0; c < 3; ++c) d_rgb[3ull * i + c] *= s;
    }
  }
  block_add(static_cast<double>(s), sum);
}

__global__ void mean_kernel(const double* sum, std::uint32_t count, float* mean) {
  if (blockIdx.x == 0 && threadIdx.x == 0) *mean = static_cast<float>(*sum / count);
}

__global__ void fill_kernel(float* out, float value) {
  if (blockIdx.x == 0 && threadIdx.x == 0) *out = value;
}

}  // namespace

std::string occupancy_finalize(const float* density, std::uint8_t* bitfield, std::uint64_t cells,
                               const sdk::OccupancyFinalizeConfig& config, const std::uint8_t* keep_empty,
                               const std::uint8_t* mean_excluded, void* scratch, sdk::OccupancyFinalizeResult& result,
                               Stream stream_handle) {
  result = {};
  cudaStream_t stream = as_stream(stream_handle);
  auto* sums = static_cast<FinalizeSums*>(scratch);
  ORBEEZ_TRY(call_error(cudaMemsetAsync(sums, 0, sizeof(FinalizeSums), stream), "cudaMemsetAsync"));
  if (config.adaptive) {
    const unsigned blocks = blocks_for(cells);
    double* block_sums = reinterpret_cast<double*>(static_cast<char*>(scratch) + 32);
    mean_density_kernel<<<blocks, kThreads, 0, stream>>>(density, cells, mean_excluded, sums, block_sums);
    ORBEEZ_TRY(launch_error("mean_density_kernel"));
    reduce_block_sums<<<1, kThreads, 0, stream>>>(block_sums, blocks, sums);
    ORBEEZ_TRY(launch_error("reduce_block_sums"));
  }
  finalize_bits_kernel<<<blocks_for(cells / 8), kThreads, 0, stream>>>(config, density, cells / 8, keep_empty, bitfield,
                                                                       sums);
  ORBEEZ_TRY(launch_error("finalize_bits_kernel"));
  FinalizeSums host{};
  ORBEEZ_TRY(call_error(cudaMemcpyAsync(&host, sums, sizeof(host), cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync"));
  ORBEEZ_TRY(call_error(cudaStreamSynchronize(stream), "cudaStreamSynchronize"));
  result.occupied_cells = static_cast<std::uint64_t>(host.occupied);
  if (config.adaptive) {
    result.mean_density = finalize_mean(host);
    result.threshold = finalize_threshold(config, host);
  }
  return {};
}

std::size_t occupancy_finalize_scratch_bytes(std::uint64_t cells) {
  return 32 + static_cast<std::size_t>(blocks_for(cells)) * sizeof(double);
}

std::string occupancy_mark_cells(float* density, std::uint8_t* bitfield, const std::uint32_t* cells,
                                 std::uint32_t count, float density_floor, Stream stream) {
  if (count == 0) return {};
  mark_cells_kernel<<<blocks_for(count), kThreads, 0, as_stream(stream)>>>(density, bitfield, cells, count,
                                                                           density_floor);
  return launch_error("mark_cells_kernel");
}

std::size_t color_affine_scratch_bytes(std::uint32_t frame_count) { return 6ull * frame_count * sizeof(double) + 8; }

std::string color_affine_forward(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                                 const float* frame_affine, std::uint32_t frame_count, float* corrected, Stream stream) {
  if (ray_count == 0) return {};
  color_affine_forward_kernel<<<blocks_for(3ull * ray_count), kThreads, 0, as_stream(stream)>>>(
      rgb, ray_frame, ray_count, frame_affine, frame_count, corrected);
  return launch_error("color_affine_forward_kernel");
}

std::string color_affine_backward(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                                  const float* frame_affine, std::uint32_t frame_count, float* d_rgb,
                                  float* d_frame_affine, std::uint32_t* frame_rays, void* scratch,
                                  Stream stream_handle) {
  cudaStream_t stream = as_stream(stream_handle);
  auto* sums = static_cast<double*>(scratch);
  const std::uint64_t values = 6ull * frame_count;
  if (values > 0)
    ORBEEZ_TRY(call_error(cudaMemsetAsync(sums, 0, values * sizeof(double), stream), "cudaMemsetAsync"));
  if (frame_rays && frame_count > 0)
    ORBEEZ_TRY(call_error(cudaMemsetAsync(frame_rays, 0, 4ull * frame_count, stream), "cudaMemsetAsync"));
  if (ray_count > 0) {
    color_affine_backward_kernel<<<blocks_for(ray_count), kThreads, 0, stream>>>(
        rgb, ray_frame, ray_count, frame_affine, frame_count, d_rgb, sums, frame_rays);
    ORBEEZ_TRY(launch_error("color_affine_backward_kernel"));
  }
  if (values == 0) return {};
  to_float_kernel<<<blocks_for(values), kThreads, 0, stream>>>(sums, values, d_frame_affine);
  return launch_error("to_float_kernel");
}

std::string scale_near_gradients(const float* t, std::uint32_t count, float t0, float* d_density, float* d_rgb,
                                 float* mean_factor, void* scratch, Stream stream_handle) {
  cudaStream_t stream = as_stream(stream_handle);
  if (count == 0 || !(t0 > 0.0f)) {
    // Every factor is 1 (or there is none): nothing to scale.
    if (!mean_factor) return {};
    fill_kernel<<<1, 1, 0, stream>>>(mean_factor, 1.0f);
    return launch_error("fill_kernel");
  }
  auto* sum = static_cast<double*>(scratch);
  ORBEEZ_TRY(call_error(cudaMemsetAsync(sum, 0, 8, stream), "cudaMemsetAsync"));
  scale_near_kernel<<<blocks_for(count), kThreads, 0, stream>>>(t, count, t0, d_density, d_rgb, sum);
  ORBEEZ_TRY(launch_error("scale_near_kernel"));
  if (!mean_factor) return {};
  mean_kernel<<<1, 1, 0, stream>>>(sum, count, mean_factor);
  return launch_error("mean_kernel");
}

}  // namespace orbeez::gpu_cuda
