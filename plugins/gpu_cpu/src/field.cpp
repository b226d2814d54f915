#include "field.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <iomanip>
#include <sstream>

#include "random.h"
#include "simd_kernels.h"

#define ORBEEZ_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))

namespace orbeez::gpu_cpu {
namespace {

using simd::kBlock;

// Spatial hash of instant-ngp (Eq. 4): the first prime is 1.
constexpr std::uint32_t kPrimeY = 2654435761u;
constexpr std::uint32_t kPrimeZ = 805459861u;

struct Level {
  std::uint32_t resolution;  // cells per axis; vertices are resolution + 1
  std::uint32_t vertices;
  std::uint32_t mask;  // T - 1 for hashed levels
  bool dense;
  const float* table;  // rows x F
};

// Trilinear corners of one position on one level (instant-ngp Sec. 3: the position scaled by
// the level's resolution, its voxel's 8 corners, weights from the fractional part). Positions
// are clamped to [0,1]^3 and the voxel index to resolution - 1, so the corners stay inside the
// vertex grid (a position on the upper face uses the last voxel with weight 1 on that face).
inline __attribute__((always_inline)) void level_corners(const Level& level, float x, float y, float z,
                                                         std::uint32_t index[8], float weight[8]) {
  const float r = static_cast<float>(level.resolution);
  const float sx = std::min(std::max(x, 0.0f), 1.0f) * r;
  const float sy = std::min(std::max(y, 0.0f), 1.0f) * r;
  const float sz = std::min(std::max(z, 0.0f), 1.0f) * r;
  const std::uint32_t last = level.resolution - 1;
  const std::uint32_t ix = std::min(static_cast<std::uint32_t>(sx), last);
  const std::uint32_t iy = std::min(static_cast<std::uint32_t>(sy), last);
  const std::uint32_t iz = std::min(static_cast<std::uint32_t>(sz), last);
  const float fx = sx - static_cast<float>(ix), fy = sy - static_cast<float>(iy),
              fz = sz - static_cast<float>(iz);
  for (int c = 0; c < 8; ++c) {
    const std::uint32_t cx = ix + (c & 1), cy = iy + ((c >> 1) & 1), cz = iz + ((c >> 2) & 1);
    weight[c] =
        ((c & 1) ? fx : 1.0f - fx) * (((c >> 1) & 1) ? fy : 1.0f - fy) * (((c >> 2) & 1) ? fz : 1.0f - fz);
    index[c] = level.dense ? cx + level.vertices * (cy + level.vertices * cz)
                           : (cx ^ (cy * kPrimeY) ^ (cz * kPrimeZ)) & level.mask;
  }
}

Level make_level(const FieldModel& model, const float* params, int l) {
  Level level;
  level.resolution = model.resolution[l];
  level.vertices = level.resolution + 1;
  level.mask = model.hash_mask;
  level.dense = model.dense[l];
  level.table = params + model.layout.level_offset[l];
  return level;
}

// Encoding of one level for a block, in two passes: corner indices and trilinear weights for all
// kBlock samples first (arithmetic only, vectorised by the compiler in each clone), then the
// gathers, prefetching the rows of a sample kPrefetchAhead samples on so the fine levels' cache
// misses (tables of megabytes, hit at random) overlap instead of queueing one by one. 32 samples
// ahead (256 rows in flight) measured best here (bench_gpu_cpu, Zen 5, 2 threads: field forward
// 4.90 / 4.52 / 5.23 / 5.35 / 5.23 / 4.85 M samples/s at 8 / 4 / 16 / 32 / 64 / 128): the gathers
// are bound by how many misses are in flight, not by their instructions (loading both features
// of a row in one 8-byte load changed nothing).
constexpr int kPrefetchAhead = 32;

struct CornerBlock {
  alignas(64) std::uint32_t index[8][kBlock];
  alignas(64) float weight[8][kBlock];
};

// Index of corner c from the voxel's lower corner (ix, iy, iz): dense or hashed.
template <bool kDense>
inline __attribute__((always_inline)) void corner_indices(const Level& level, const std::uint32_t* ix,
                                                          const std::uint32_t* iy, const std::uint32_t* iz,
                                                          CornerBlock& cb) {
  const std::uint32_t V = level.vertices, mask = level.mask;
  for (int j = 0; j < kBlock; ++j) {
    if (kDense) {
      const std::uint32_t base = ix[j] + V * (iy[j] + V * iz[j]);
      cb.index[0][j] = base;
      cb.index[1][j] = base + 1;
      cb.index[2][j] = base + V;
      cb.index[3][j] = base + V + 1;
      cb.index[4][j] = base + V * V;
      cb.index[5][j] = base + V * V + 1;
      cb.index[6][j] = base + V * V + V;
      cb.index[7][j] = base + V * V + V + 1;
    } else {
      const std::uint32_t x0 = ix[j], x1 = ix[j] + 1;
      const std::uint32_t hy0 = iy[j] * kPrimeY, hy1 = (iy[j] + 1) * kPrimeY;
      const std::uint32_t hz0 = iz[j] * kPrimeZ, hz1 = (iz[j] + 1) * kPrimeZ;
      cb.index[0][j] = (x0 ^ hy0 ^ hz0) & mask;
      cb.index[1][j] = (x1 ^ hy0 ^ hz0) & mask;
      cb.index[2][j] = (x0 ^ hy1 ^ hz0) & mask;
      cb.index[3][j] = (x1 ^ hy1 ^ hz0) & mask;
      cb.index[4][j] = (x0 ^ hy0 ^ hz1) & mask;
      cb.index[5][j] = (x1 ^ hy0 ^ hz1) & mask;
      cb.index[6][j] = (x0 ^ hy1 ^ hz1) & mask;
      cb.index[7][j] = (x1 ^ hy1 ^ hz1) & mask;
    }
  }
}

// Same arithmetic as level_corners (bit for bit), for a whole block and branch-free so it
// vectorises.
inline __attribute__((always_inline)) void block_corners(const Level& level, const float* px, const float* py,
                                                         const float* pz, CornerBlock& cb) {
  const float r = static_cast<float>(level.resolution);
  const std::uint32_t last = level.resolution - 1;
  alignas(64) std::uint32_t ix[kBlock], iy[kBlock], iz[kBlock];
  for (int j = 0; j < kBlock; ++j) {
    const float sx = std::min(std::max(px[j], 0.0f), 1.0f) * r;
    const float sy = std::min(std::max(py[j], 0.0f), 1.0f) * r;
    const float sz = std::min(std::max(pz[j], 0.0f), 1.0f) * r;
    ix[j] = std::min(static_cast<std::uint32_t>(static_cast<int>(sx)), last);
    iy[j] = std::min(static_cast<std::uint32_t>(static_cast<int>(sy)), last);
    iz[j] = std::min(static_cast<std::uint32_t>(static_cast<int>(sz)), last);
    const float fx = sx - static_cast<float>(static_cast<int>(ix[j]));
    const float fy = sy - static_cast<float>(static_cast<int>(iy[j]));
    const float fz = sz - static_cast<float>(static_cast<int>(iz[j]));
    const float gx = 1.0f - fx, gy = 1.0f - fy, gz = 1.0f - fz;
    cb.weight[0][j] = gx * gy * gz;
    cb.weight[1][j] = fx * gy * gz;
    cb.weight[2][j] = gx * fy * gz;
    cb.weight[3][j] = fx * fy * gz;
    cb.weight[4][j] = gx * gy * fz;
    cb.weight[5][j] = fx * gy * fz;
    cb.weight[6][j] = gx * fy * fz;
    cb.weight[7][j] = fx * fy * fz;
  }
  if (level.dense)
    corner_indices<true>(level, ix, iy, iz, cb);
  else
    corner_indices<false>(level, ix, iy, iz, cb);
}

template <int F>
inline __attribute__((always_inline)) void encode_level_block(const Level& level, const float* px,
                                                              const float* py, const float* pz,
                                                              CornerBlock& cb, float* out) {
  block_corners(level, px, py, pz, cb);
  const float* table = level.table;
  for (int j = 0; j < kPrefetchAhead; ++j)
    for (int c = 0; c < 8; ++c) __builtin_prefetch(table + static_cast<std::size_t>(cb.index[c][j]) * F);
  for (int j = 0; j < kBlock; ++j) {
    if (j + kPrefetchAhead < kBlock) {
      for (int c = 0; c < 8; ++c)
        __builtin_prefetch(table + static_cast<std::size_t>(cb.index[c][j + kPrefetchAhead]) * F);
    }
    float acc[F] = {};
    for (int c = 0; c < 8; ++c) {
      const float w = cb.weight[c][j];
      const float* row = table + static_cast<std::size_t>(cb.index[c][j]) * F;
      for (int f = 0; f < F; ++f) acc[f] += w * row[f];
    }
    for (int f = 0; f < F; ++f) out[f * kBlock + j] = acc[f];
  }
}

ORBEEZ_CLONES
void encode_block(const Level* levels, int level_count, int features, const float* px, const float* py,
                  const float* pz, float* enc) {
  CornerBlock cb;
  for (int l = 0; l < level_count; ++l) {
    float* out = enc + static_cast<std::size_t>(l) * features * kBlock;
    switch (features) {
      case 1:
        encode_level_block<1>(levels[l], px, py, pz, cb, out);
        break;
      case 2:
        encode_level_block<2>(levels[l], px, py, pz, cb, out);
        break;
      case 4:
        encode_level_block<4>(levels[l], px, py, pz, cb, out);
        break;
      default:
        encode_level_block<8>(levels[l], px, py, pz, cb, out);
        break;
    }
  }
}

// Scatter of dL/d(encoding) of one level into its table's gradient (the transpose of the
// trilinear gather), block by block with the same corner pass and prefetching as the forward.
// Run for one level by one thread, so the adds need no atomics and happen in sample order:
// bitwise repeatable.
template <int F>
inline __attribute__((always_inline)) void encode_level_backward_t(const Level& level, const float* positions,
                                                                   std::uint32_t count, const float* d_enc,
                                                                   std::size_t block_stride, int row,
                                                                   float* grad_table) {
  CornerBlock cb;
  alignas(64) float px[kBlock], py[kBlock], pz[kBlock];
  for (std::uint32_t s0 = 0; s0 < count; s0 += kBlock) {
    const std::uint32_t n = std::min<std::uint32_t>(kBlock, count - s0);
    for (std::uint32_t j = 0; j < kBlock; ++j) {
      const bool real = j < n;
      px[j] = real ? positions[3 * (s0 + j)] : 0.5f;
      py[j] = real ? positions[3 * (s0 + j) + 1] : 0.5f;
      pz[j] = real ? positions[3 * (s0 + j) + 2] : 0.5f;
    }
    block_corners(level, px, py, pz, cb);
    const float* d = d_enc + (s0 / kBlock) * block_stride + static_cast<std::size_t>(row) * kBlock;
    for (std::uint32_t j = 0; j < n; ++j) {
      if (j + kPrefetchAhead < n) {
        for (int c = 0; c < 8; ++c)
          __builtin_prefetch(grad_table + static_cast<std::size_t>(cb.index[c][j + kPrefetchAhead]) * F, 1);
      }
      float g[F];
      for (int f = 0; f < F; ++f) g[f] = d[f * kBlock + j];
      for (int c = 0; c < 8; ++c) {
        const float w = cb.weight[c][j];
        float* dst = grad_table + static_cast<std::size_t>(cb.index[c][j]) * F;
        for (int f = 0; f < F; ++f) dst[f] += w * g[f];
      }
    }
  }
}

ORBEEZ_CLONES
void encode_level_backward(const Level& level, int features, const float* positions, std::uint32_t count,
                           const float* d_enc, std::size_t block_stride, int row, float* grad_table) {
  switch (features) {
    case 1:
      encode_level_backward_t<1>(level, positions, count, d_enc, block_stride, row, grad_table);
      break;
    case 2:
      encode_level_backward_t<2>(level, positions, count, d_enc, block_stride, row, grad_table);
      break;
    case 4:
      encode_level_backward_t<4>(level, positions, count, d_enc, block_stride, row, grad_table);
      break;
    default:
      encode_level_backward_t<8>(level, positions, count, d_enc, block_stride, row, grad_table);
      break;
  }
}

// Offsets (floats) of the activations inside one workspace block.
struct BlockLayout {
  std::size_t enc, hd, cin, hidden0, out, d_enc, total;
};
BlockLayout block_layout(const FieldModel& m) {
  BlockLayout b;
  std::size_t o = 0;
  b.enc = o;
  o += static_cast<std::size_t>(m.encoding_width) * kBlock;
  b.hd = o;
  o += static_cast<std::size_t>(m.density_hidden) * kBlock;
  b.cin = o;
  o += static_cast<std::size_t>(m.color_input) * kBlock;
  b.hidden0 = o;
  o += static_cast<std::size_t>(m.color_layers) * m.color_hidden * kBlock;
  b.out = o;
  o += 3ull * kBlock;
  b.d_enc = o;
  o += static_cast<std::size_t>(m.encoding_width) * kBlock;
  b.total = o;
  return b;
}

inline float sigmoid(float x) { return 1.0f / (1.0f + std::exp(-x)); }
inline float truncated_exp(float x) { return std::exp(std::min(x, kMaxLogDensity)); }

// Forward of one block into `act` (block layout). n <= kBlock real samples; the rest are padding
// (the unit cube's centre, direction +z) whose outputs are never read.
void forward_block(const FieldModel& m, const std::vector<Level>& levels, const float* params,
                   const float* positions, const float* directions, std::uint32_t n, bool density_only,
                   float* act) {
  const BlockLayout b = block_layout(m);
  alignas(64) float px[kBlock], py[kBlock], pz[kBlock];
  for (std::uint32_t j = 0; j < kBlock; ++j) {
    const bool real = j < n;
    px[j] = real ? positions[3 * j] : 0.5f;
    py[j] = real ? positions[3 * j + 1] : 0.5f;
    pz[j] = real ? positions[3 * j + 2] : 0.5f;
  }
  encode_block(levels.data(), m.levels, m.features, px, py, pz, act + b.enc);
  const sdk::FieldLayout& L = m.layout;
  // Density net: E -> Hd (ReLU) -> G, no biases.
  simd::gemm(m.density_hidden, kBlock, m.encoding_width, params + L.density_w0, m.encoding_width, act + b.enc,
             kBlock, act + b.hd, kBlock, false);
  simd::relu_inplace(act + b.hd, static_cast<std::size_t>(m.density_hidden) * kBlock);
  simd::gemm(m.geo, kBlock, m.density_hidden, params + L.density_w1, m.density_hidden, act + b.hd, kBlock,
             act + b.cin, kBlock, false);
  if (density_only) return;
  // Colour net input: the G density outputs (rows 0..G-1 of cin, written above), then SH(dir).
  float* sh = act + b.cin + static_cast<std::size_t>(m.geo) * kBlock;
  for (std::uint32_t j = 0; j < kBlock; ++j) {
    float coefficients[16];
    const float pad[3] = {0.0f, 0.0f, 1.0f};
    spherical_harmonics(j < n ? directions + 3 * j : pad, m.sh_coefficients, coefficients);
    for (int k = 0; k < m.sh_coefficients; ++k)
      sh[static_cast<std::size_t>(k) * kBlock + j] = coefficients[k];
  }
  const float* in = act + b.cin;
  int in_width = m.color_input;
  for (int layer = 0; layer < m.color_layers; ++layer) {
    float* h = act + b.hidden0 + static_cast<std::size_t>(layer) * m.color_hidden * kBlock;
    simd::gemm(m.color_hidden, kBlock, in_width, params + L.color_w[layer], in_width, in, kBlock, h, kBlock,
               false);
    simd::relu_inplace(h, static_cast<std::size_t>(m.color_hidden) * kBlock);
    in = h;
    in_width = m.color_hidden;
  }
  float* out = act + b.out;
  simd::gemm(3, kBlock, in_width, params + L.color_w[m.color_layers], in_width, in, kBlock, out, kBlock,
             false);
  for (std::size_t i = 0; i < 3ull * kBlock; ++i) out[i] = sigmoid(out[i]);
}

std::size_t block_count(std::uint32_t count) {
  return (static_cast<std::size_t>(count) + kBlock - 1) / kBlock;
}

// ---- Input gradients (photometric pose refinement: compute_backend.h, FieldInputGradients) ----

// dL/d(position) of one level for a block, added to gx/gy/gz. With s = clamp(p, 0, 1) R and f =
// s - floor(s) per axis, the trilinear weight of corner c is w_c = prod_a (b_a ? f_a : 1 - f_a),
// so dw_c / dp_x = R (b_x ? 1 : -1) w_y w_z inside (0, 1), and 0 where the clamp holds (a
// position outside the hash grid sees its boundary values). The level's encoding is sum_c w_c
// row_c, hence dL/dp_x = sum_c (d_enc . row_c) dw_c/dp_x. The corner pass (fractions, indices) is
// block_corners' arithmetic, vectorised by the clone; the row gathers prefetch as the forward does.
template <int F>
inline __attribute__((always_inline)) void position_gradient_level(const Level& level, const float* px,
                                                                   const float* py, const float* pz,
                                                                   const float* d_enc, std::uint32_t n,
                                                                   CornerBlock& cb, float* gx, float* gy,
                                                                   float* gz) {
  const float r = static_cast<float>(level.resolution);
  const std::uint32_t last = level.resolution - 1;
  alignas(64) std::uint32_t ix[kBlock], iy[kBlock], iz[kBlock];
  alignas(64) float fx[kBlock], fy[kBlock], fz[kBlock], rx[kBlock], ry[kBlock], rz[kBlock];
  for (int j = 0; j < kBlock; ++j) {
    const float sx = std::min(std::max(px[j], 0.0f), 1.0f) * r;
    const float sy = std::min(std::max(py[j], 0.0f), 1.0f) * r;
    const float sz = std::min(std::max(pz[j], 0.0f), 1.0f) * r;
    ix[j] = std::min(static_cast<std::uint32_t>(static_cast<int>(sx)), last);
    iy[j] = std::min(static_cast<std::uint32_t>(static_cast<int>(sy)), last);
    iz[j] = std::min(static_cast<std::uint32_t>(static_cast<int>(sz)), last);
    fx[j] = sx - static_cast<float>(static_cast<int>(ix[j]));
    fy[j] = sy - static_cast<float>(static_cast<int>(iy[j]));
    fz[j] = sz - static_cast<float>(static_cast<int>(iz[j]));
    rx[j] = (px[j] > 0.0f && px[j] < 1.0f) ? r : 0.0f;
    ry[j] = (py[j] > 0.0f && py[j] < 1.0f) ? r : 0.0f;
    rz[j] = (pz[j] > 0.0f && pz[j] < 1.0f) ? r : 0.0f;
  }
  if (level.dense)
    corner_indices<true>(level, ix, iy, iz, cb);
  else
    corner_indices<false>(level, ix, iy, iz, cb);
  const float* table = level.table;
  for (std::uint32_t j = 0; j < n; ++j) {
    if (j + kPrefetchAhead < n) {
      for (int c = 0; c < 8; ++c)
        __builtin_prefetch(table + static_cast<std::size_t>(cb.index[c][j + kPrefetchAhead]) * F);
    }
    float g[F];
    for (int f = 0; f < F; ++f) g[f] = d_enc[f * kBlock + j];
    const float w1[3] = {fx[j], fy[j], fz[j]};
    const float w0[3] = {1.0f - fx[j], 1.0f - fy[j], 1.0f - fz[j]};
    float ax = 0.0f, ay = 0.0f, az = 0.0f;
    for (int c = 0; c < 8; ++c) {
      const float* row = table + static_cast<std::size_t>(cb.index[c][j]) * F;
      float dot = 0.0f;
      for (int f = 0; f < F; ++f) dot += g[f] * row[f];
      const int bx = c & 1, by = (c >> 1) & 1, bz = (c >> 2) & 1;
      const float wx = bx ? w1[0] : w0[0], wy = by ? w1[1] : w0[1], wz = bz ? w1[2] : w0[2];
      ax += (bx ? dot : -dot) * wy * wz;
      ay += (by ? dot : -dot) * wx * wz;
      az += (bz ? dot : -dot) * wx * wy;
    }
    gx[j] += ax * rx[j];
    gy[j] += ay * ry[j];
    gz[j] += az * rz[j];
  }
}

// dL/d(position) of a block over every level (d_enc: the block's E x kBlock encoding gradient).
ORBEEZ_CLONES
void position_gradient_block(const Level* levels, int level_count, int features, const float* px, const float* py,
                             const float* pz, const float* d_enc, std::uint32_t n, float* gx, float* gy, float* gz) {
  CornerBlock cb;
  for (int j = 0; j < kBlock; ++j) gx[j] = gy[j] = gz[j] = 0.0f;
  for (int l = 0; l < level_count; ++l) {
    const float* d = d_enc + static_cast<std::size_t>(l) * features * kBlock;
    switch (features) {
      case 1:
        position_gradient_level<1>(levels[l], px, py, pz, d, n, cb, gx, gy, gz);
        break;
      case 2:
        position_gradient_level<2>(levels[l], px, py, pz, d, n, cb, gx, gy, gz);
        break;
      case 4:
        position_gradient_level<4>(levels[l], px, py, pz, d, n, cb, gx, gy, gz);
        break;
      default:
        position_gradient_level<8>(levels[l], px, py, pz, d, n, cb, gx, gy, gz);
        break;
    }
  }
}

// dL/d(direction) of a block through SH (spherical_harmonics' polynomials differentiated term by
// term): g = sum_k d_sh[k] dY_k/d(x, y, z), d_sh [coefficients x kBlock]. Branch-free over the
// block, so each clone vectorises it.
ORBEEZ_CLONES
void sh_backward_block(int coefficients, const float* dx, const float* dy, const float* dz, const float* d_sh,
                       float* gx, float* gy, float* gz) {
  constexpr float C1 = 0.48860251190291987f, C4 = 1.0925484305920792f, C6 = 0.94617469575755997f,
                  C8 = 0.54627421529603959f, C9 = 0.59004358992664352f, C10 = 2.8906114426405538f,
                  C11 = 0.45704579946446572f, C12 = 0.3731763325901154f, C14 = 1.4453057213202769f;
  for (int j = 0; j < kBlock; ++j) {
    const float x = dx[j], y = dy[j], z = dz[j];
    const float xx = x * x, yy = y * y, zz = z * z;
    auto s = [&](int k) { return d_sh[static_cast<std::size_t>(k) * kBlock + j]; };
    float ax = 0.0f, ay = 0.0f, az = 0.0f;
    if (coefficients > 1) {
      ay -= C1 * s(1);
      az += C1 * s(2);
      ax -= C1 * s(3);
    }
    if (coefficients > 4) {
      ax += C4 * y * s(4);
      ay += C4 * x * s(4);
      ay -= C4 * z * s(5);
      az -= C4 * y * s(5);
      az += 2.0f * C6 * z * s(6);
      ax -= C4 * z * s(7);
      az -= C4 * x * s(7);
      ax += 2.0f * C8 * x * s(8);
      ay -= 2.0f * C8 * y * s(8);
    }
    if (coefficients > 9) {
      ax -= 6.0f * C9 * x * y * s(9);
      ay += 3.0f * C9 * (yy - xx) * s(9);
      ax += C10 * y * z * s(10);
      ay += C10 * x * z * s(10);
      az += C10 * x * y * s(10);
      ay += C11 * (1.0f - 5.0f * zz) * s(11);
      az -= 10.0f * C11 * y * z * s(11);
      az += C12 * (15.0f * zz - 3.0f) * s(12);
      ax += C11 * (1.0f - 5.0f * zz) * s(13);
      az -= 10.0f * C11 * x * z * s(13);
      ax += 2.0f * C14 * x * z * s(14);
      ay -= 2.0f * C14 * y * z * s(14);
      az += C14 * (xx - yy) * s(14);
      ax += 3.0f * C9 * (yy - xx) * s(15);
      ay += 6.0f * C9 * x * y * s(15);
    }
    gx[j] = ax;
    gy[j] = ay;
    gz[j] = az;
  }
}

}  // namespace

std::size_t FieldModel::block_floats() const { return block_layout(*this).total; }

double FieldModel::mlp_macs_forward() const {
  double macs =
      static_cast<double>(encoding_width) * density_hidden + static_cast<double>(density_hidden) * geo;
  macs += static_cast<double>(color_input) * color_hidden;
  macs += static_cast<double>(color_layers - 1) * color_hidden * color_hidden + 3.0 * color_hidden;
  return macs;
}

double FieldModel::mlp_macs_backward() const {
  // Weight gradients: as many MACs as the forward. Input gradients: every layer but the colour
  // net's SH inputs, which need none.
  double input =
      static_cast<double>(encoding_width) * density_hidden + static_cast<double>(density_hidden) * geo;
  input += static_cast<double>(geo) * color_hidden;
  input += static_cast<double>(color_layers - 1) * color_hidden * color_hidden + 3.0 * color_hidden;
  return mlp_macs_forward() + input;
}

FieldModel make_field_model(const sdk::FieldConfig& c) {
  FieldModel m;
  m.config = c;
  m.layout = sdk::field_layout(c);
  m.levels = c.grid.levels;
  m.features = c.grid.features_per_level;
  m.encoding_width = m.levels * m.features;
  m.density_hidden = c.density_hidden;
  m.geo = c.geo_features;
  m.sh_coefficients = c.sh_degree * c.sh_degree;
  m.color_input = m.geo + m.sh_coefficients;
  m.color_hidden = c.color_hidden;
  m.color_layers = c.color_hidden_layers;
  m.hash_mask = (1u << c.grid.log2_table_size) - 1u;
  const std::uint64_t table = 1ull << c.grid.log2_table_size;
  for (int l = 0; l < m.levels; ++l) {
    const std::uint32_t r = hash_level_resolution(c.grid, l);
    m.resolution.push_back(r);
    const std::uint64_t v = r + 1ull;
    m.dense.push_back(v * v * v <= table);
  }
  return m;
}

// Every field that changes the model, per_level_scale to all 17 digits: configs that agree to the
// stream's default 6 can floor to other level resolutions and must not share a cached model.
std::string field_config_key(const sdk::FieldConfig& c) {
  std::ostringstream s;
  s << c.grid.levels << ',' << c.grid.features_per_level << ',' << c.grid.log2_table_size << ','
    << c.grid.base_resolution << ',' << std::setprecision(17) << c.grid.per_level_scale << ',' << c.density_hidden << ','
    << c.geo_features << ',' << c.color_hidden << ',' << c.color_hidden_layers << ',' << c.sh_degree;
  return s.str();
}

void spherical_harmonics(const float* d, int coefficients, float* out) {
  const float x = d[0], y = d[1], z = d[2];
  const float xx = x * x, yy = y * y, zz = z * z;
  out[0] = 0.28209479177387814f;
  if (coefficients <= 1) return;
  out[1] = -0.48860251190291987f * y;
  out[2] = 0.48860251190291987f * z;
  out[3] = -0.48860251190291987f * x;
  if (coefficients <= 4) return;
  out[4] = 1.0925484305920792f * x * y;
  out[5] = -1.0925484305920792f * y * z;
  out[6] = 0.94617469575755997f * zz - 0.31539156525251999f;
  out[7] = -1.0925484305920792f * x * z;
  out[8] = 0.54627421529603959f * (xx - yy);
  if (coefficients <= 9) return;
  out[9] = 0.59004358992664352f * y * (-3.0f * xx + yy);
  out[10] = 2.8906114426405538f * x * y * z;
  out[11] = 0.45704579946446572f * y * (1.0f - 5.0f * zz);
  out[12] = 0.3731763325901154f * z * (5.0f * zz - 3.0f);
  out[13] = 0.45704579946446572f * x * (1.0f - 5.0f * zz);
  out[14] = 1.4453057213202769f * z * (xx - yy);
  out[15] = 0.59004358992664352f * x * (-xx + 3.0f * yy);
}

void hash_encode_point(const FieldModel& model, const float* params, int l, const float* position,
                       float* out) {
  const Level level = make_level(model, params, l);
  std::uint32_t index[8];
  float weight[8];
  level_corners(level, position[0], position[1], position[2], index, weight);
  for (int f = 0; f < model.features; ++f) {
    float acc = 0.0f;
    for (int c = 0; c < 8; ++c)
      acc += weight[c] * level.table[static_cast<std::size_t>(index[c]) * model.features + f];
    out[f] = acc;
  }
}

void field_init(const FieldModel& model, float* params, std::uint64_t seed, ThreadPool& pool) {
  const sdk::FieldLayout& L = model.layout;
  // Per-parameter half-width of the uniform distribution: one range per matrix.
  struct Range {
    std::uint64_t begin, end;
    float half_width;
  };
  std::vector<Range> ranges;
  ranges.push_back({0, L.hash_count, 1e-4f});
  auto matrix = [&](std::uint64_t offset, int outputs, int inputs) {
    ranges.push_back({offset, offset + static_cast<std::uint64_t>(outputs) * inputs,
                      static_cast<float>(std::sqrt(6.0 / (inputs + outputs)))});
  };
  matrix(L.density_w0, model.density_hidden, model.encoding_width);
  matrix(L.density_w1, model.geo, model.density_hidden);
  int inputs = model.color_input;
  for (int i = 0; i < model.color_layers; ++i) {
    matrix(L.color_w[i], model.color_hidden, inputs);
    inputs = model.color_hidden;
  }
  matrix(L.color_w[model.color_layers], 3, inputs);
  pool.run([&](int thread, int threads) {
    const std::uint64_t begin = ThreadPool::range_begin(L.total, thread, threads);
    const std::uint64_t end = ThreadPool::range_begin(L.total, thread + 1, threads);
    for (const Range& r : ranges) {
      for (std::uint64_t i = std::max(begin, r.begin); i < std::min(end, r.end); ++i)
        params[i] = (2.0f * random_unit(seed, i) - 1.0f) * r.half_width;
    }
  });
}

void field_forward(const FieldModel& m, const float* params, const float* positions, const float* directions,
                   std::uint32_t count, bool density_only, float* density, float* rgb,
                   FieldWorkspace* workspace, ThreadPool& pool) {
  const std::size_t blocks = block_count(count);
  const std::size_t stride = m.block_floats();
  const BlockLayout b = block_layout(m);
  if (workspace) {
    workspace->storage.reserve(blocks * stride * sizeof(float));
    workspace->count = count;
    workspace->density_only = density_only;
    workspace->config_key = field_config_key(m.config);
    workspace->valid = true;
  }
  std::vector<Level> levels;
  for (int l = 0; l < m.levels; ++l) levels.push_back(make_level(m, params, l));
  pool.run([&](int thread, int threads) {
    AlignedBytes scratch;
    if (!workspace) scratch.resize(stride * sizeof(float));
    const std::size_t first = ThreadPool::range_begin(blocks, thread, threads);
    const std::size_t last = ThreadPool::range_begin(blocks, thread + 1, threads);
    for (std::size_t k = first; k < last; ++k) {
      float* act = workspace ? workspace->storage.as<float>() + k * stride : scratch.as<float>();
      const std::size_t s0 = k * kBlock;
      const std::uint32_t n = static_cast<std::uint32_t>(std::min<std::size_t>(kBlock, count - s0));
      forward_block(m, levels, params, positions + 3 * s0, directions ? directions + 3 * s0 : nullptr, n,
                    density_only, act);
      const float* log_density = act + b.cin;
      for (std::uint32_t j = 0; j < n; ++j) density[s0 + j] = truncated_exp(log_density[j]);
      if (!density_only) {
        const float* out = act + b.out;
        for (std::uint32_t j = 0; j < n; ++j)
          for (int c = 0; c < 3; ++c) rgb[3 * (s0 + j) + c] = out[c * kBlock + j];
      }
    }
  });
}

void field_backward(const FieldModel& m, const float* params, const float* positions, const float* d_density,
                    const float* d_rgb, FieldWorkspace& ws, float* gradients, ThreadPool& pool,
                    float* d_positions, float* d_directions, const float* directions) {
  const std::uint32_t count = ws.count;
  const bool density_only = ws.density_only || d_rgb == nullptr;
  const std::size_t blocks = block_count(count);
  const std::size_t stride = m.block_floats();
  const BlockLayout b = block_layout(m);
  const sdk::FieldLayout& L = m.layout;
  const int threads = pool.size();

  // Transposed weights for the input gradients (dX = W^T dY is a product with W^T on the left).
  const int Hc = m.color_hidden, Hd = m.density_hidden, E = m.encoding_width, G = m.geo, Cin = m.color_input;
  std::vector<std::vector<float>> Wt(m.color_layers + 3);
  auto transpose_weights = [&](std::vector<float>& dst, std::uint64_t offset, int outputs, int inputs) {
    dst.resize(static_cast<std::size_t>(outputs) * inputs);
    simd::transpose(params + offset, outputs, inputs, inputs, dst.data(), outputs);
  };
  transpose_weights(Wt[0], L.density_w0, Hd, E);
  transpose_weights(Wt[1], L.density_w1, G, Hd);
  int in_width = Cin;
  for (int i = 0; i <= m.color_layers; ++i) {
    const int outputs = i < m.color_layers ? Hc : 3;
    transpose_weights(Wt[2 + i], L.color_w[i], outputs, in_width);
    in_width = Hc;
  }

  // MLP weight gradients: one accumulator per thread, summed in thread order below.
  const std::size_t mlp = L.mlp_count;
  AlignedBytes& mlp_grads = ws.mlp_gradients;
  mlp_grads.reserve(static_cast<std::size_t>(threads) * mlp * sizeof(float));
  const int widest = std::max({E, Hd, Cin, Hc});
  // Input gradients (pose refinement): the SH rows of the colour input's gradient, and the
  // per-sample position / direction gradients of a block (SoA), in the same scratch.
  const int S = m.sh_coefficients;
  const bool want_directions = d_directions != nullptr && !density_only;
  std::vector<Level> levels;
  if (d_positions)
    for (int l = 0; l < m.levels; ++l) levels.push_back(make_level(m, params, l));
  if (ws.thread_scratch.size() < static_cast<std::size_t>(threads)) ws.thread_scratch.resize(threads);
  pool.run([&](int thread, int nthreads) {
    float* dW = mlp_grads.as<float>() + thread * mlp;
    std::fill(dW, dW + mlp, 0.0f);
    auto grad_at = [&](std::uint64_t offset) { return dW + (offset - L.hash_count); };
    AlignedBytes& scratch = ws.thread_scratch[thread];
    scratch.reserve(
        sizeof(float) * kBlock *
        (3 + 2 * static_cast<std::size_t>(std::max(Hc, Hd)) + static_cast<std::size_t>(G) + widest + S + 9));
    float* d_out = scratch.as<float>();
    float* d_a = d_out + 3 * kBlock;                                         // gradient wrt a hidden layer
    float* d_b = d_a + static_cast<std::size_t>(std::max(Hc, Hd)) * kBlock;  // the layer below it
    float* d_geo = d_b + static_cast<std::size_t>(std::max(Hc, Hd)) * kBlock;
    float* xt = d_geo + static_cast<std::size_t>(G) * kBlock;  // activation^T [kBlock x width]
    float* d_sh = xt + static_cast<std::size_t>(widest) * kBlock;   // S x kBlock
    float* soa = d_sh + static_cast<std::size_t>(S) * kBlock;       // px py pz gx gy gz (+3 spare)
    // dW[outputs x inputs] += dY[outputs x kBlock] X[inputs x kBlock]^T (none for an inputs-only pass).
    auto weight_grad = [&](const float* dY, int outputs, const float* X, int inputs, float* dWm) {
      if (!gradients) return;
      simd::transpose(X, inputs, kBlock, kBlock, xt, inputs);
      simd::gemm(outputs, inputs, kBlock, dY, kBlock, xt, inputs, dWm, inputs, true);
    };
    // Writes the block's dL/d(position) and dL/d(direction) (real samples only).
    auto input_gradients_block = [&](std::size_t s0, std::uint32_t n, const float* d_enc, const float* dsh,
                                     float* tmp) {
      float *px = tmp, *py = tmp + kBlock, *pz = tmp + 2 * kBlock;
      float *gx = tmp + 3 * kBlock, *gy = tmp + 4 * kBlock, *gz = tmp + 5 * kBlock;
      if (d_positions) {
        for (std::uint32_t j = 0; j < static_cast<std::uint32_t>(kBlock); ++j) {
          const bool real = j < n;
          px[j] = real ? positions[3 * (s0 + j)] : 0.5f;
          py[j] = real ? positions[3 * (s0 + j) + 1] : 0.5f;
          pz[j] = real ? positions[3 * (s0 + j) + 2] : 0.5f;
        }
        position_gradient_block(levels.data(), m.levels, m.features, px, py, pz, d_enc, n, gx, gy, gz);
        for (std::uint32_t j = 0; j < n; ++j) {
          d_positions[3 * (s0 + j)] = gx[j];
          d_positions[3 * (s0 + j) + 1] = gy[j];
          d_positions[3 * (s0 + j) + 2] = gz[j];
        }
      }
      if (d_directions) {
        if (!want_directions) {
          std::fill(d_directions + 3 * s0, d_directions + 3 * (s0 + n), 0.0f);
          return;
        }
        for (std::uint32_t j = 0; j < static_cast<std::uint32_t>(kBlock); ++j) {
          const bool real = j < n;
          px[j] = real ? directions[3 * (s0 + j)] : 0.0f;
          py[j] = real ? directions[3 * (s0 + j) + 1] : 0.0f;
          pz[j] = real ? directions[3 * (s0 + j) + 2] : 1.0f;
        }
        sh_backward_block(S, px, py, pz, dsh, gx, gy, gz);
        for (std::uint32_t j = 0; j < n; ++j) {
          d_directions[3 * (s0 + j)] = gx[j];
          d_directions[3 * (s0 + j) + 1] = gy[j];
          d_directions[3 * (s0 + j) + 2] = gz[j];
        }
      }
    };
    const std::size_t first = ThreadPool::range_begin(blocks, thread, nthreads);
    const std::size_t last = ThreadPool::range_begin(blocks, thread + 1, nthreads);
    for (std::size_t k = first; k < last; ++k) {
      float* act = ws.storage.as<float>() + k * stride;
      const std::size_t s0 = k * kBlock;
      const std::uint32_t n = static_cast<std::uint32_t>(std::min<std::size_t>(kBlock, count - s0));
      std::fill(d_geo, d_geo + static_cast<std::size_t>(G) * kBlock, 0.0f);
      if (!density_only) {
        // Sigmoid: d pre = d rgb * s (1 - s). Padding rows get 0, so they add nothing below.
        const float* out = act + b.out;
        for (int c = 0; c < 3; ++c)
          for (int j = 0; j < kBlock; ++j) {
            const float s = out[c * kBlock + j];
            d_out[c * kBlock + j] = j < static_cast<int>(n) ? d_rgb[3 * (s0 + j) + c] * s * (1.0f - s) : 0.0f;
          }
        // Colour net, top layer down.
        const float* dY = d_out;
        int outputs = 3;
        float* d_cur = d_a;
        float* d_next = d_b;
        for (int layer = m.color_layers; layer >= 0; --layer) {
          const float* X = layer == 0 ? act + b.cin
                                      : act + b.hidden0 + (layer - 1) * static_cast<std::size_t>(Hc) * kBlock;
          const int inputs = layer == 0 ? Cin : Hc;
          weight_grad(dY, outputs, X, inputs, grad_at(L.color_w[layer]));
          if (layer > 0) {
            simd::gemm(Hc, kBlock, outputs, Wt[2 + layer].data(), outputs, dY, kBlock, d_cur, kBlock, false);
            simd::relu_mask(d_cur, X, static_cast<std::size_t>(Hc) * kBlock);
            dY = d_cur;
            std::swap(d_cur, d_next);
          } else {
            // Only the density outputs (rows 0..G-1 of the input) carry a gradient on.
            simd::gemm(G, kBlock, outputs, Wt[2].data(), outputs, dY, kBlock, d_geo, kBlock, false);
            // ... unless the direction's gradient is wanted: rows G..G+S-1 are SH(dir)'s.
            if (want_directions)
              simd::gemm(S, kBlock, outputs, Wt[2].data() + static_cast<std::size_t>(G) * outputs, outputs, dY,
                         kBlock, d_sh, kBlock, false);
          }
          outputs = Hc;
        }
      }
      // sigma = exp(min(out0, kMaxLogDensity)): d out0 += d sigma * exp(min(out0, kMax)).
      const float* log_density = act + b.cin;
      for (std::uint32_t j = 0; j < n; ++j) d_geo[j] += d_density[s0 + j] * truncated_exp(log_density[j]);
      // Density net.
      weight_grad(d_geo, G, act + b.hd, Hd, grad_at(L.density_w1));
      simd::gemm(Hd, kBlock, G, Wt[1].data(), G, d_geo, kBlock, d_a, kBlock, false);
      simd::relu_mask(d_a, act + b.hd, static_cast<std::size_t>(Hd) * kBlock);
      weight_grad(d_a, Hd, act + b.enc, E, grad_at(L.density_w0));
      simd::gemm(E, kBlock, Hd, Wt[0].data(), Hd, d_a, kBlock, act + b.d_enc, kBlock, false);
      if (d_positions || want_directions) input_gradients_block(s0, n, act + b.d_enc, d_sh, soa);
    }
  });
  if (!gradients) return;
  // Hash tables: each thread owns whole levels (disjoint parameter ranges), so no two threads
  // write one entry and each entry's sum runs in sample order.
  pool.run([&](int thread, int nthreads) {
    // MLP reduction, split by parameter range, threads summed in index order.
    const std::size_t begin = ThreadPool::range_begin(mlp, thread, nthreads);
    const std::size_t end = ThreadPool::range_begin(mlp, thread + 1, nthreads);
    float* g = gradients + L.hash_count;
    for (int t = 0; t < threads; ++t) {
      const float* src = mlp_grads.as<float>() + t * mlp;
      for (std::size_t i = begin; i < end; ++i) g[i] += src[i];
    }
    // Levels dealt round-robin: the coarse dense levels (small, cached) and the fine hashed ones
    // (cache misses) spread evenly over the threads.
    for (int l = thread; l < m.levels; l += nthreads) {
      const Level level = make_level(m, params, l);
      float* grad_table = gradients + L.level_offset[l];
      const float* d_enc = ws.storage.as<float>() + b.d_enc;
      const int row = l * m.features;
      encode_level_backward(level, m.features, positions, count, d_enc, stride, row, grad_table);
    }
  });
}

}  // namespace orbeez::gpu_cpu
