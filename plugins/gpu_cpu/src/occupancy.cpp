// The occupancy grid (instant-ngp Sec. 4: decayed running maximum of sampled densities, one bit
// per cell) and the ray-casting triangulation counters of Orbeez-SLAM (Sec. IV-C).
#include <algorithm>
#include <cmath>

#include "kernels.h"
#include "random.h"

namespace orbeez::gpu_cpu {
namespace {
constexpr std::uint64_t kSaltUniformCell = 0x756e69ull;
constexpr std::uint64_t kSaltOccupiedCell = 0x6f6363ull;
constexpr std::uint64_t kSaltCellJitter = 0x6a6974ull;

// A jittered position inside cell `cell` (grid indexing); sample i of the call.
void position_in_cell(std::uint32_t cell, int resolution, std::uint64_t seed, std::uint64_t i, float* p) {
  const std::uint32_t R = static_cast<std::uint32_t>(resolution);
  const std::uint32_t R3 = R * R * R;
  const int c = static_cast<int>(cell / R3);
  const std::uint32_t local = cell % R3;
  const std::uint32_t xyz[3] = {local % R, (local / R) % R, local / (R * R)};
  const float size = pow2f(c) / static_cast<float>(R);
  const float lo = 0.5f - pow2f(c - 1);
  for (int a = 0; a < 3; ++a)
    p[a] = lo + (static_cast<float>(xyz[a]) + random_unit(seed ^ kSaltCellJitter, 3 * i + a)) * size;
}
}  // namespace

std::uint32_t occupancy_sample_cells(const std::uint8_t* bitfield, int resolution, int cascades,
                                     std::uint32_t uniform_count, std::uint32_t occupied_count,
                                     std::uint64_t seed, float* positions, std::uint32_t* cells) {
  const std::uint64_t total = static_cast<std::uint64_t>(cascades) * resolution * resolution * resolution;
  std::uint32_t n = 0;
  for (std::uint32_t i = 0; i < uniform_count; ++i, ++n) {
    cells[n] = static_cast<std::uint32_t>(random_below(seed ^ kSaltUniformCell, i, total));
    position_in_cell(cells[n], resolution, seed, n, positions + 3 * n);
  }
  if (occupied_count == 0) return n;
  // Occupied cells in index order, so the pick depends on the seed alone.
  std::vector<std::uint32_t> occupied;
  for (std::uint64_t byte = 0; byte < total / 8; ++byte) {
    std::uint8_t bits = bitfield[byte];
    while (bits) {
      const int b = __builtin_ctz(bits);
      occupied.push_back(static_cast<std::uint32_t>(8 * byte + b));
      bits = static_cast<std::uint8_t>(bits & (bits - 1));
    }
  }
  if (occupied.empty()) return n;  // nothing occupied yet: only the uniform cells
  for (std::uint32_t i = 0; i < occupied_count; ++i, ++n) {
    cells[n] = occupied[random_below(seed ^ kSaltOccupiedCell, i, occupied.size())];
    position_in_cell(cells[n], resolution, seed, n, positions + 3 * n);
  }
  return n;
}

void occupancy_update(float* density, std::uint8_t* bitfield, int resolution, int cascades,
                      const sdk::OccupancyUpdateConfig& config, const std::uint32_t* cells,
                      const float* sample_density, std::uint32_t count, ThreadPool& pool) {
  const std::uint64_t total = static_cast<std::uint64_t>(cascades) * resolution * resolution * resolution;
  pool.run([&](int thread, int threads) {
    const std::uint64_t begin = ThreadPool::range_begin(total, thread, threads);
    const std::uint64_t end = ThreadPool::range_begin(total, thread + 1, threads);
    for (std::uint64_t i = begin; i < end; ++i) density[i] *= config.decay;
  });
  // max() is order-free, so one pass in sample order is exact. NaN densities (a diverged
  // sample) are ignored rather than poisoning the cell.
  for (std::uint32_t s = 0; s < count; ++s) {
    const float d = sample_density[s];
    if (d == d) density[cells[s]] = std::max(density[cells[s]], d);
  }
  // Occupied: sigma * min_step > threshold, i.e. more than `threshold` opacity per minimal step.
  const float sigma_threshold = config.opacity_threshold / config.min_step;
  pool.run([&](int thread, int threads) {
    const std::uint64_t bytes = total / 8;
    const std::uint64_t begin = ThreadPool::range_begin(bytes, thread, threads);
    const std::uint64_t end = ThreadPool::range_begin(bytes, thread + 1, threads);
    for (std::uint64_t byte = begin; byte < end; ++byte) {
      std::uint8_t bits = 0;
      for (int b = 0; b < 8; ++b)
        bits |= static_cast<std::uint8_t>((density[8 * byte + b] > sigma_threshold) << b);
      bitfield[byte] = bits;
    }
  });
}

namespace {
void add_saturating(std::uint32_t& counter, std::uint32_t value) {
  counter = counter > ~0u - value ? ~0u : counter + value;
}
}  // namespace

void triangulation_accumulate(std::uint32_t* counters, int resolution, int cascades, const float* positions,
                              const float* weights, std::uint32_t sample_count, float weight_threshold) {
  for (std::uint32_t i = 0; i < sample_count; ++i) {
    if (!(weights[i] > weight_threshold)) continue;
    std::uint32_t cell;
    if (cell_of(positions + 3 * i, resolution, cascades, cell)) add_saturating(counters[cell], 1);
  }
}

void triangulation_boost(std::uint32_t* counters, int resolution, int cascades, const float* points,
                         std::uint32_t point_count, std::uint32_t boost) {
  for (std::uint32_t i = 0; i < point_count; ++i) {
    std::uint32_t cell;
    if (cell_of(points + 3 * i, resolution, cascades, cell)) add_saturating(counters[cell], boost);
  }
}

}  // namespace orbeez::gpu_cpu
