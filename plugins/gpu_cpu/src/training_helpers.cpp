// Training-step helpers of SDK 1.5 (compute_backend.h): the occupancy grid's adaptive threshold
// and masks, its seeding from sparse points, the per-frame affine colour correction and near-camera gradient scaling. nerf_map
// ran these on the host between kernels; here they are backend kernels so a GPU backend keeps
// the step on the device. The arithmetic matches nerf_map's host path (its tests compare them).
#include <algorithm>
#include <cmath>
#include <vector>

#include "kernels.h"

namespace orbeez::gpu_cpu {
namespace {
bool bit(const std::uint8_t* bits, std::uint64_t i) { return (bits[i >> 3] >> (i & 7)) & 1u; }
}  // namespace

sdk::OccupancyFinalizeResult occupancy_finalize(const float* density, std::uint8_t* bitfield, std::uint64_t cells,
                                                const sdk::OccupancyFinalizeConfig& config,
                                                const std::uint8_t* keep_empty, const std::uint8_t* mean_excluded,
                                                ThreadPool& pool) {
  sdk::OccupancyFinalizeResult result;
  const int threads = pool.size();
  if (config.adaptive) {
    std::vector<double> sums(static_cast<std::size_t>(threads), 0.0);
    std::vector<std::uint64_t> counted(static_cast<std::size_t>(threads), 0);
    pool.run([&](int thread, int n) {
      const std::uint64_t begin = ThreadPool::range_begin(cells, thread, n);
      const std::uint64_t end = ThreadPool::range_begin(cells, thread + 1, n);
      double sum = 0;
      std::uint64_t k = 0;
      for (std::uint64_t i = begin; i < end; ++i) {
        if (mean_excluded && bit(mean_excluded, i)) continue;
        sum += density[i];
        ++k;
      }
      sums[static_cast<std::size_t>(thread)] = sum;
      counted[static_cast<std::size_t>(thread)] = k;
    });
    double sum = 0;
    std::uint64_t k = 0;
    for (int t = 0; t < threads; ++t) {
      sum += sums[static_cast<std::size_t>(t)];
      k += counted[static_cast<std::size_t>(t)];
    }
    result.mean_density = sum / static_cast<double>(std::max<std::uint64_t>(1, k));
    result.threshold = std::max(std::min(config.sigma_threshold, static_cast<float>(result.mean_density)),
                                config.sigma_floor);
  }
  // Bytes hold whole groups of 8 cells (R^3 cells per cascade with R even).
  const std::uint64_t bytes = cells / 8;
  std::vector<std::uint64_t> occupied(static_cast<std::size_t>(threads), 0);
  pool.run([&](int thread, int n) {
    const std::uint64_t begin = ThreadPool::range_begin(bytes, thread, n);
    const std::uint64_t end = ThreadPool::range_begin(bytes, thread + 1, n);
    std::uint64_t k = 0;
    for (std::uint64_t byte = begin; byte < end; ++byte) {
      std::uint8_t b = bitfield[byte];
      if (config.adaptive) {
        b = 0;
        for (int j = 0; j < 8; ++j)
          b |= static_cast<std::uint8_t>((density[8 * byte + j] > result.threshold) << j);
      }
      if (keep_empty) b = static_cast<std::uint8_t>(b & ~keep_empty[byte]);
      bitfield[byte] = b;
      k += static_cast<std::uint64_t>(__builtin_popcount(b));
    }
    occupied[static_cast<std::size_t>(thread)] = k;
  });
  for (std::uint64_t k : occupied) result.occupied_cells += k;
  return result;
}

void occupancy_mark_cells(float* density, std::uint8_t* bitfield, const std::uint32_t* cells, std::uint32_t count,
                          float density_floor) {
  for (std::uint32_t i = 0; i < count; ++i) {
    const std::uint32_t c = cells[i];
    density[c] = std::max(density[c], density_floor);
    bitfield[c >> 3] |= static_cast<std::uint8_t>(1u << (c & 7));
  }
}

void color_affine_forward(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                          const float* frame_affine, std::uint32_t frame_count, float* corrected) {
  for (std::uint64_t r = 0; r < ray_count; ++r) {
    const std::uint32_t f = ray_frame[r];
    for (int c = 0; c < 3; ++c) {
      const float x = rgb[3 * r + c];
      corrected[3 * r + c] = f < frame_count ? frame_affine[6ull * f + c] * x + frame_affine[6ull * f + 3 + c] : x;
    }
  }
}

void color_affine_backward(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                           const float* frame_affine, std::uint32_t frame_count, float* d_rgb,
                           float* d_frame_affine, std::uint32_t* frame_rays) {
  std::vector<double> sums(6ull * frame_count, 0.0);
  std::vector<std::uint32_t> rays(frame_count, 0);
  for (std::uint64_t r = 0; r < ray_count; ++r) {
    const std::uint32_t f = ray_frame[r];
    if (f >= frame_count) continue;
    ++rays[f];
    const float* gain = frame_affine + 6ull * f;
    float* d = d_rgb + 3 * r;
    const float* x = rgb + 3 * r;
    const bool finite = std::isfinite(d[0]) && std::isfinite(d[1]) && std::isfinite(d[2]) && std::isfinite(x[0]) &&
                        std::isfinite(x[1]) && std::isfinite(x[2]);
    for (int c = 0; c < 3; ++c) {
      // C' = g C + b with g = exp(s): dC'/ds = g C, dC'/db = 1, dC'/dC = g.
      if (finite) {
        sums[6ull * f + c] += static_cast<double>(gain[c]) * x[c] * d[c];
        sums[6ull * f + 3 + c] += d[c];
      }
      d[c] = gain[c] * d[c];
    }
  }
  for (std::size_t i = 0; i < sums.size(); ++i) d_frame_affine[i] = static_cast<float>(sums[i]);
  if (frame_rays) std::copy(rays.begin(), rays.end(), frame_rays);
}

double scale_near_gradients(const float* t, std::uint32_t count, float t0, float* d_density, float* d_rgb,
                            ThreadPool& pool) {
  if (count == 0) return 1.0;
  if (!(t0 > 0.0f)) return 1.0;
  const int threads = pool.size();
  std::vector<double> sums(static_cast<std::size_t>(threads), 0.0);
  pool.run([&](int thread, int n) {
    const std::uint64_t begin = ThreadPool::range_begin(count, thread, n);
    const std::uint64_t end = ThreadPool::range_begin(count, thread + 1, n);
    double sum = 0;
    for (std::uint64_t i = begin; i < end; ++i) {
      const float r = t[i] / t0;
      const float s = std::min(1.0f, r * r);  // Philip & Deschaintre 2023
      sum += s;
      if (s == 1.0f) continue;
      d_density[i] *= s;
      if (d_rgb)
        for (int c = 0; c < 3; ++c) d_rgb[3 * i + c] *= s;
    }
    sums[static_cast<std::size_t>(thread)] = sum;
  });
  double sum = 0;
  for (double s : sums) sum += s;
  return sum / count;
}

}  // namespace orbeez::gpu_cpu
