// Device helpers of the field shared by field.cu and the fused MLP (fused_mlp.cuh): the workspace
// row layout, the hash-grid corners of gpu_cpu, spherical harmonics and their derivative, the
// truncated exp. Header-only so that tests/fused_mlp_emulation_test.cpp can compile the fused
// kernels with the host compiler. Include common.cuh (or that test's emulation shim) first: it
// provides detail::smin/smax and the CUDA qualifiers.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>

#include "device.h"

namespace orbeez::gpu_cuda {
namespace {
using namespace detail;

constexpr float kMaxLogDensity = 15.0f;  // gpu_cpu's truncated exp: exp(15) = 3.3e6 per unit
constexpr std::uint32_t kPrimeY = 2654435761u;
constexpr std::uint32_t kPrimeZ = 805459861u;

// Row offsets (in rows of `count` floats) of the activations in a workspace.
struct Rows {
  std::size_t enc, hd, cin, hidden0, out, d_out, d_a, d_b, d_geo, d_enc, total, forward_total;
};
inline Rows rows_of(const FieldShape& s) {
  Rows r{};
  std::size_t o = 0;
  r.enc = o;
  o += s.encoding_width;
  r.hd = o;
  o += s.density_hidden;
  r.cin = o;
  o += s.color_input;
  r.hidden0 = o;
  o += static_cast<std::size_t>(s.color_layers) * s.color_hidden;
  r.out = o;
  o += 3;
  r.forward_total = o;
  const std::size_t widest = std::max(s.color_hidden, s.density_hidden);
  r.d_out = o;
  o += 3;
  r.d_a = o;
  o += widest;
  r.d_b = o;
  o += widest;
  r.d_geo = o;
  o += s.geo;
  r.d_enc = o;
  o += s.encoding_width;
  r.total = o;
  return r;
}

// ---- encoding ----

struct LevelArgs {
  std::uint32_t resolution[32];
  std::uint64_t offset[32];
  std::uint32_t dense_levels, hash_mask;
};

// Corners and trilinear weights of one position on one level: gpu_cpu's block_corners, the same
// operations in the same order.
__device__ __forceinline__ void level_corners(std::uint32_t resolution, bool dense, std::uint32_t mask, float x,
                                              float y, float z, std::uint32_t index[8], float weight[8]) {
  const float r = static_cast<float>(resolution);
  const float sx = smin(smax(x, 0.0f), 1.0f) * r;
  const float sy = smin(smax(y, 0.0f), 1.0f) * r;
  const float sz = smin(smax(z, 0.0f), 1.0f) * r;
  const std::uint32_t last = resolution - 1;
  const std::uint32_t ix = min(static_cast<std::uint32_t>(static_cast<int>(sx)), last);
  const std::uint32_t iy = min(static_cast<std::uint32_t>(static_cast<int>(sy)), last);
  const std::uint32_t iz = min(static_cast<std::uint32_t>(static_cast<int>(sz)), last);
  const float fx = __fsub_rn(sx, static_cast<float>(static_cast<int>(ix)));
  const float fy = __fsub_rn(sy, static_cast<float>(static_cast<int>(iy)));
  const float fz = __fsub_rn(sz, static_cast<float>(static_cast<int>(iz)));
  const float gx = 1.0f - fx, gy = 1.0f - fy, gz = 1.0f - fz;
  weight[0] = __fmul_rn(__fmul_rn(gx, gy), gz);
  weight[1] = __fmul_rn(__fmul_rn(fx, gy), gz);
  weight[2] = __fmul_rn(__fmul_rn(gx, fy), gz);
  weight[3] = __fmul_rn(__fmul_rn(fx, fy), gz);
  weight[4] = __fmul_rn(__fmul_rn(gx, gy), fz);
  weight[5] = __fmul_rn(__fmul_rn(fx, gy), fz);
  weight[6] = __fmul_rn(__fmul_rn(gx, fy), fz);
  weight[7] = __fmul_rn(__fmul_rn(fx, fy), fz);
  const std::uint32_t V = resolution + 1;
  for (int c = 0; c < 8; ++c) {
    const std::uint32_t cx = ix + (c & 1), cy = iy + ((c >> 1) & 1), cz = iz + ((c >> 2) & 1);
    index[c] = dense ? cx + V * (cy + V * cz) : (cx ^ (cy * kPrimeY) ^ (cz * kPrimeZ)) & mask;
  }
}

__device__ __forceinline__ void sh_backward_values(float x, float y, float z, const float sv[16], float& ax,
                                                   float& ay, float& az) {
  constexpr float C1 = 0.48860251190291987f, C4 = 1.0925484305920792f, C6 = 0.94617469575755997f,
                  C8 = 0.54627421529603959f, C9 = 0.59004358992664352f, C10 = 2.8906114426405538f,
                  C11 = 0.45704579946446572f, C12 = 0.3731763325901154f, C14 = 1.4453057213202769f;
  const float xx = x * x, yy = y * y, zz = z * z;
  ax = -C1 * sv[3];
  ay = -C1 * sv[1];
  az = C1 * sv[2];
  ax += C4 * y * sv[4] - C4 * z * sv[7] + 2.0f * C8 * x * sv[8];
  ay += C4 * x * sv[4] - C4 * z * sv[5] - 2.0f * C8 * y * sv[8];
  az += -C4 * y * sv[5] + 2.0f * C6 * z * sv[6] - C4 * x * sv[7];
  ax += -6.0f * C9 * x * y * sv[9] + C10 * y * z * sv[10] + C11 * (1.0f - 5.0f * zz) * sv[13] +
        2.0f * C14 * x * z * sv[14] + 3.0f * C9 * (yy - xx) * sv[15];
  ay += 3.0f * C9 * (yy - xx) * sv[9] + C10 * x * z * sv[10] + C11 * (1.0f - 5.0f * zz) * sv[11] -
        2.0f * C14 * y * z * sv[14] + 6.0f * C9 * x * y * sv[15];
  az += C10 * x * y * sv[10] - 10.0f * C11 * y * z * sv[11] + C12 * (15.0f * zz - 3.0f) * sv[12] -
        10.0f * C11 * x * z * sv[13] + C14 * (xx - yy) * sv[14];
}

__device__ __forceinline__ float truncated_exp(float x) { return expf(smin(x, kMaxLogDensity)); }

__device__ __forceinline__ void sh_values(float x, float y, float z, float v[16]) {
  const float xx = x * x, yy = y * y, zz = z * z;
  v[0] = 0.28209479177387814f;
  v[1] = -0.48860251190291987f * y;
  v[2] = 0.48860251190291987f * z;
  v[3] = -0.48860251190291987f * x;
  v[4] = 1.0925484305920792f * x * y;
  v[5] = -1.0925484305920792f * y * z;
  v[6] = 0.94617469575755997f * zz - 0.31539156525251999f;
  v[7] = -1.0925484305920792f * x * z;
  v[8] = 0.54627421529603959f * (xx - yy);
  v[9] = 0.59004358992664352f * y * (-3.0f * xx + yy);
  v[10] = 2.8906114426405538f * x * y * z;
  v[11] = 0.45704579946446572f * y * (1.0f - 5.0f * zz);
  v[12] = 0.3731763325901154f * z * (5.0f * zz - 3.0f);
  v[13] = 0.45704579946446572f * x * (1.0f - 5.0f * zz);
  v[14] = 1.4453057213202769f * z * (xx - yy);
  v[15] = 0.59004358992664352f * x * (-xx + 3.0f * yy);
}

inline LevelArgs level_args(const FieldShape& s) {
  LevelArgs a{};
  for (int l = 0; l < s.levels; ++l) {
    a.resolution[l] = s.resolution[l];
    a.offset[l] = s.level_offset[l];
  }
  a.dense_levels = s.dense_levels;
  a.hash_mask = s.hash_mask;
  return a;
}

}  // namespace
}  // namespace orbeez::gpu_cuda
