// The field of instant-ngp (Mueller et al. 2022, Sec. 3) on the device, in the conventions of
// gpu_cpu (compute_backend.h + field.h there): positions clamped to [0,1]^3, trilinear corners
// with the voxel index clamped to resolution - 1, sigma = exp(min(out0, 15)), rgb = sigmoid.
//
// Layout: activations are feature-major [width x count] (row k of a layer holds feature k of
// every sample), so each MLP layer is one matrix product out[o x N] = W[o x i] X[i x N] and the
// weight gradients are dW += dY X^T (split over sample chunks, atomically added). The tables are
// fp32 (no half-precision copy). Encoding forward/backward run one thread per (sample, level);
// the backward scatters with fp32 atomicAdd, so sums reorder against gpu_cpu's sample order.
#include <cuda_runtime.h>
#include <mma.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "common.cuh"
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
Rows rows_of(const FieldShape& s) {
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

template <int F>
__global__ void encode_forward_kernel(LevelArgs levels, int level_count, const float* __restrict__ params,
                                      const float* __restrict__ positions, std::uint32_t count,
                                      float* __restrict__ enc) {
  const std::uint64_t i = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= static_cast<std::uint64_t>(count) * level_count) return;
  const int l = static_cast<int>(i / count);
  const std::uint32_t s = static_cast<std::uint32_t>(i % count);
  std::uint32_t index[8];
  float weight[8];
  level_corners(levels.resolution[l], (levels.dense_levels >> l) & 1u, levels.hash_mask, positions[3 * s],
                positions[3 * s + 1], positions[3 * s + 2], index, weight);
  const float* table = params + levels.offset[l];
  float acc[F];
  for (int f = 0; f < F; ++f) acc[f] = 0.0f;
  for (int c = 0; c < 8; ++c) {
    const float* row = table + static_cast<std::size_t>(index[c]) * F;
    for (int f = 0; f < F; ++f) acc[f] += weight[c] * __ldg(row + f);
  }
  for (int f = 0; f < F; ++f) enc[static_cast<std::size_t>(l * F + f) * count + s] = acc[f];
}

template <int F>
__global__ void encode_backward_kernel(LevelArgs levels, int level_count, const float* __restrict__ positions,
                                       std::uint32_t count, const float* __restrict__ d_enc,
                                       float* __restrict__ gradients) {
  const std::uint64_t i = static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= static_cast<std::uint64_t>(count) * level_count) return;
  const int l = static_cast<int>(i / count);
  const std::uint32_t s = static_cast<std::uint32_t>(i % count);
  float g[F];
  bool any = false;
  for (int f = 0; f < F; ++f) {
    g[f] = d_enc[static_cast<std::size_t>(l * F + f) * count + s];
    any = any || g[f] != 0.0f;
  }
  if (!any) return;  // adds of zero change nothing; skipping saves the atomics
  std::uint32_t index[8];
  float weight[8];
  level_corners(levels.resolution[l], (levels.dense_levels >> l) & 1u, levels.hash_mask, positions[3 * s],
                positions[3 * s + 1], positions[3 * s + 2], index, weight);
  float* table = gradients + levels.offset[l];
  for (int c = 0; c < 8; ++c)
    for (int f = 0; f < F; ++f) atomicAdd(table + static_cast<std::size_t>(index[c]) * F + f, weight[c] * g[f]);
}

// ---- input gradients (photometric pose refinement; gpu_cpu's position_gradient_level) ----
// One thread per sample over every level (no atomics: each sample's sum runs in level order).
// dw_c/dp_x = R (b_x ? 1 : -1) w_y w_z inside (0, 1), 0 where the clamp to [0,1] holds.
template <int F>
__global__ void position_gradient_kernel(LevelArgs levels, int level_count, const float* __restrict__ params,
                                         const float* __restrict__ positions, std::uint32_t count,
                                         const float* __restrict__ d_enc, float* __restrict__ d_positions) {
  const std::uint32_t s = blockIdx.x * blockDim.x + threadIdx.x;
  if (s >= count) return;
  const float p[3] = {positions[3 * s], positions[3 * s + 1], positions[3 * s + 2]};
  float acc[3] = {0.0f, 0.0f, 0.0f};
  for (int l = 0; l < level_count; ++l) {
    const std::uint32_t resolution = levels.resolution[l];
    const float r = static_cast<float>(resolution);
    const std::uint32_t last = resolution - 1;
    std::uint32_t i[3];
    float f[3];
    for (int a = 0; a < 3; ++a) {
      const float sa = smin(smax(p[a], 0.0f), 1.0f) * r;
      i[a] = min(static_cast<std::uint32_t>(static_cast<int>(sa)), last);
      f[a] = __fsub_rn(sa, static_cast<float>(static_cast<int>(i[a])));
    }
    float g[F];
    for (int q = 0; q < F; ++q) g[q] = d_enc[static_cast<std::size_t>(l * F + q) * count + s];
    const bool dense = (levels.dense_levels >> l) & 1u;
    const std::uint32_t V = resolution + 1;
    const float* table = params + levels.offset[l];
    float level_acc[3] = {0.0f, 0.0f, 0.0f};
    for (int c = 0; c < 8; ++c) {
      const int bx = c & 1, by = (c >> 1) & 1, bz = (c >> 2) & 1;
      const std::uint32_t cx = i[0] + bx, cy = i[1] + by, cz = i[2] + bz;
      const std::uint32_t index = dense ? cx + V * (cy + V * cz) : (cx ^ (cy * kPrimeY) ^ (cz * kPrimeZ)) & levels.hash_mask;
      const float* row = table + static_cast<std::size_t>(index) * F;
      float dot = 0.0f;
      for (int q = 0; q < F; ++q) dot += g[q] * __ldg(row + q);
      const float wx = bx ? f[0] : 1.0f - f[0], wy = by ? f[1] : 1.0f - f[1], wz = bz ? f[2] : 1.0f - f[2];
      level_acc[0] += (bx ? dot : -dot) * wy * wz;
      level_acc[1] += (by ? dot : -dot) * wx * wz;
      level_acc[2] += (bz ? dot : -dot) * wx * wy;
    }
    for (int a = 0; a < 3; ++a) acc[a] += level_acc[a] * ((p[a] > 0.0f && p[a] < 1.0f) ? r : 0.0f);
  }
  for (int a = 0; a < 3; ++a) d_positions[3 * s + a] = acc[a];
}

// dL/d(direction) through SH_4 (sh_kernel's polynomials differentiated term by term); d_sh holds
// rows [coefficients x count] of the colour input's gradient.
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

__global__ void sh_backward_kernel(const float* __restrict__ directions, const float* __restrict__ d_sh,
                                   std::uint32_t count, int coefficients, float* __restrict__ d_directions) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  float sv[16];
  for (int k = 0; k < 16; ++k) sv[k] = k < coefficients ? d_sh[static_cast<std::size_t>(k) * count + i] : 0.0f;
  float ax, ay, az;
  sh_backward_values(directions[3 * i], directions[3 * i + 1], directions[3 * i + 2], sv, ax, ay, az);
  d_directions[3 * i] = ax;
  d_directions[3 * i + 1] = ay;
  d_directions[3 * i + 2] = az;
}

// ---- matrix products: C[M x N] (op) = op(A)[M x K] op(B)[K x N] ----
// op(A)[m][k] = TA ? A[k lda + m] : A[m lda + k]; op(B)[k][n] = TB ? B[n ldb + k] : B[k ldb + n].
// Modes: store, store ReLU(x), store x masked where mask[m ldc + n] <= 0 (ReLU backward), or
// atomically add (weight gradients: blockIdx.z takes one chunk of K, the chunks' partial sums
// are added into C).
enum GemmMode : int { kStore = 0, kStoreRelu = 1, kStoreMasked = 2, kAtomicAdd = 3 };
constexpr int kTile = 32;  // 32 x 32 outputs per block, 2 x 2 per thread (16 x 16 threads)
constexpr int kTileK = 16;

template <bool TA, bool TB>
__global__ void __launch_bounds__(256) gemm_kernel(int M, int N, int K, const float* __restrict__ A, std::size_t lda,
                                                   const float* __restrict__ B, std::size_t ldb, float* C,
                                                   std::size_t ldc, int mode, const float* __restrict__ mask,
                                                   int k_chunk) {
  __shared__ float As[kTileK][kTile + 1];  // As[k][m]
  __shared__ float Bs[kTileK][kTile + 1];  // Bs[k][n]
  const int tx = threadIdx.x % 16, ty = threadIdx.x / 16;
  const int m0 = blockIdx.y * kTile, n0 = blockIdx.x * kTile;
  const int k_begin = blockIdx.z * k_chunk;
  const int k_end = min(K, k_begin + k_chunk);
  float acc[2][2] = {{0.0f, 0.0f}, {0.0f, 0.0f}};
  for (int k0 = k_begin; k0 < k_end; k0 += kTileK) {
    // 512 elements of each tile, 2 per thread.
    for (int e = threadIdx.x; e < kTile * kTileK; e += 256) {
      int m, k;
      if (TA) {  // consecutive threads along m: A[k lda + m] is contiguous in m
        m = e % kTile;
        k = e / kTile;
      } else {  // along k: A[m lda + k] contiguous in k
        k = e % kTileK;
        m = e / kTileK;
      }
      const int gm = m0 + m, gk = k0 + k;
      float a = 0.0f;
      if (gm < M && gk < k_end) a = TA ? A[static_cast<std::size_t>(gk) * lda + gm] : A[static_cast<std::size_t>(gm) * lda + gk];
      As[k][m] = a;
      int n;
      if (TB) {
        k = e % kTileK;
        n = e / kTileK;
      } else {
        n = e % kTile;
        k = e / kTile;
      }
      const int gn = n0 + n, gk2 = k0 + k;
      float b = 0.0f;
      if (gn < N && gk2 < k_end)
        b = TB ? B[static_cast<std::size_t>(gn) * ldb + gk2] : B[static_cast<std::size_t>(gk2) * ldb + gn];
      Bs[k][n] = b;
    }
    __syncthreads();
#pragma unroll
    for (int k = 0; k < kTileK; ++k) {
      const float a0 = As[k][ty], a1 = As[k][ty + 16];
      const float b0 = Bs[k][tx], b1 = Bs[k][tx + 16];
      acc[0][0] += a0 * b0;
      acc[0][1] += a0 * b1;
      acc[1][0] += a1 * b0;
      acc[1][1] += a1 * b1;
    }
    __syncthreads();
  }
  for (int i = 0; i < 2; ++i)
    for (int j = 0; j < 2; ++j) {
      const int gm = m0 + ty + 16 * i, gn = n0 + tx + 16 * j;
      if (gm >= M || gn >= N) continue;
      float* c = C + static_cast<std::size_t>(gm) * ldc + gn;
      const float v = acc[i][j];
      switch (mode) {
        case kStore:
          *c = v;
          break;
        case kStoreRelu:
          *c = v > 0.0f ? v : 0.0f;
          break;
        case kStoreMasked:
          *c = mask[static_cast<std::size_t>(gm) * ldc + gn] > 0.0f ? v : 0.0f;
          break;
        default:
          if (v != 0.0f) atomicAdd(c, v);
          break;
      }
    }
}

std::string gemm(bool ta, bool tb, int M, int N, int K, const float* A, std::size_t lda, const float* B,
                 std::size_t ldb, float* C, std::size_t ldc, int mode, const float* mask, cudaStream_t stream) {
  int k_chunk = K;
  unsigned chunks = 1;
  if (mode == kAtomicAdd && K > 2048) {
    // Weight gradients reduce over every sample: chunks of 1024 samples in parallel.
    k_chunk = std::max(1024, (K + 65534) / 65535 + kTileK);  // gridDim.z <= 65535
    chunks = static_cast<unsigned>((K + k_chunk - 1) / k_chunk);
  }
  const dim3 grid((N + kTile - 1) / kTile, (M + kTile - 1) / kTile, chunks);
  if (ta && tb)
    gemm_kernel<true, true><<<grid, 256, 0, stream>>>(M, N, K, A, lda, B, ldb, C, ldc, mode, mask, k_chunk);
  else if (ta)
    gemm_kernel<true, false><<<grid, 256, 0, stream>>>(M, N, K, A, lda, B, ldb, C, ldc, mode, mask, k_chunk);
  else if (tb)
    gemm_kernel<false, true><<<grid, 256, 0, stream>>>(M, N, K, A, lda, B, ldb, C, ldc, mode, mask, k_chunk);
  else
    gemm_kernel<false, false><<<grid, 256, 0, stream>>>(M, N, K, A, lda, B, ldb, C, ldc, mode, mask, k_chunk);
  return launch_error("gemm_kernel");
}

// ---- forward products on TF32 tensor cores ----
// C[M x N] = W[M x K] X[K x N] (ReLU optional), M a multiple of 16, any K and N. A block of 4
// warps computes 16 rows x 64 columns; W and X tiles are staged through shared memory (zero
// padded at the edges, rows 32-byte aligned as WMMA needs), rounded to TF32 (10-bit mantissa,
// fp32 range) and multiplied with fp32 accumulation (wmma 16x16x8).
constexpr int kWmmaColumns = 64;
constexpr int kWmmaLd = kWmmaColumns + 8;  // 72 floats = 288 bytes per row: 32-byte aligned rows

__global__ void __launch_bounds__(128) wmma_forward_kernel(int M, int N, int K, const float* __restrict__ W,
                                                           const float* __restrict__ X, std::size_t ldx,
                                                           float* __restrict__ C, std::size_t ldc, bool relu) {
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 800
  using namespace nvcuda;
  __shared__ __align__(32) float As[16][16];  // 16 x 8 used, ld 16
  __shared__ __align__(32) float Bs[8][kWmmaLd];
  __shared__ __align__(32) float Cs[16][kWmmaLd];
  const int warp = threadIdx.x / 32;
  const int m0 = blockIdx.y * 16, n0 = blockIdx.x * kWmmaColumns;
  wmma::fragment<wmma::accumulator, 16, 16, 8, float> acc;
  wmma::fill_fragment(acc, 0.0f);
  for (int k0 = 0; k0 < K; k0 += 8) {
    {
      const int r = threadIdx.x / 8, c = threadIdx.x % 8;
      As[r][c] = k0 + c < K ? W[static_cast<std::size_t>(m0 + r) * K + k0 + c] : 0.0f;
    }
    for (int e = threadIdx.x; e < 8 * kWmmaColumns; e += 128) {
      const int r = e / kWmmaColumns, c = e % kWmmaColumns;
      const int gk = k0 + r, gn = n0 + c;
      Bs[r][c] = gk < K && gn < N ? X[static_cast<std::size_t>(gk) * ldx + gn] : 0.0f;
    }
    __syncthreads();
    wmma::fragment<wmma::matrix_a, 16, 16, 8, wmma::precision::tf32, wmma::row_major> a;
    wmma::fragment<wmma::matrix_b, 16, 16, 8, wmma::precision::tf32, wmma::row_major> b;
    wmma::load_matrix_sync(a, &As[0][0], 16);
    wmma::load_matrix_sync(b, &Bs[0][warp * 16], kWmmaLd);
    for (int i = 0; i < a.num_elements; ++i) a.x[i] = wmma::__float_to_tf32(a.x[i]);
    for (int i = 0; i < b.num_elements; ++i) b.x[i] = wmma::__float_to_tf32(b.x[i]);
    wmma::mma_sync(acc, a, b, acc);
    __syncthreads();
  }
  wmma::store_matrix_sync(&Cs[0][warp * 16], acc, kWmmaLd, wmma::mem_row_major);
  __syncthreads();
  for (int e = threadIdx.x; e < 16 * kWmmaColumns; e += 128) {
    const int r = e / kWmmaColumns, c = e % kWmmaColumns, gn = n0 + c;
    if (gn >= N) continue;
    const float v = Cs[r][c];
    C[static_cast<std::size_t>(m0 + r) * ldc + gn] = relu ? (v > 0.0f ? v : 0.0f) : v;
  }
#endif
}

// A forward layer: tensor cores where enabled and the layer has a multiple of 16 outputs, else the
// fp32 tiled kernel.
std::string forward_layer(bool tensor_cores, int M, int N, int K, const float* W, const float* X, std::size_t ldx,
                          float* C, std::size_t ldc, bool relu, cudaStream_t stream) {
  if (tensor_cores && M % 16 == 0) {
    const dim3 grid((N + kWmmaColumns - 1) / kWmmaColumns, M / 16);
    wmma_forward_kernel<<<grid, 128, 0, stream>>>(M, N, K, W, X, ldx, C, ldc, relu);
    return launch_error("wmma_forward_kernel");
  }
  return gemm(false, false, M, N, K, W, K, X, ldx, C, ldc, relu ? kStoreRelu : kStore, nullptr, stream);
}

// ---- element-wise stages ----

__device__ __forceinline__ float truncated_exp(float x) { return expf(smin(x, kMaxLogDensity)); }

__global__ void density_kernel(const float* __restrict__ log_density, std::uint32_t count, float* __restrict__ density) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i < count) density[i] = truncated_exp(log_density[i]);
}

// Real spherical harmonics up to degree 4 (tiny-cuda-nn's ordering and constants, as gpu_cpu) of
// a unit direction; shared by sh_kernel and the fused MLP.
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

// The SH values written as rows geo .. geo + S - 1 of the colour input.
__global__ void sh_kernel(const float* __restrict__ directions, std::uint32_t count, int coefficients,
                          float* __restrict__ out) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  float v[16];
  sh_values(directions[3 * i], directions[3 * i + 1], directions[3 * i + 2], v);
  for (int k = 0; k < coefficients; ++k) out[static_cast<std::size_t>(k) * count + i] = v[k];
}

// Sigmoid of the colour net's 3 output rows, in place, and the AoS rgb output.
__global__ void sigmoid_kernel(float* __restrict__ out, std::uint32_t count, float* __restrict__ rgb) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  for (int c = 0; c < 3; ++c) {
    float& o = out[static_cast<std::size_t>(c) * count + i];
    o = 1.0f / (1.0f + expf(-o));
    rgb[3 * i + c] = o;
  }
}

// d pre-sigmoid = d rgb * s (1 - s).
__global__ void sigmoid_backward_kernel(const float* __restrict__ out, const float* __restrict__ d_rgb,
                                        std::uint32_t count, float* __restrict__ d_out) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= count) return;
  for (int c = 0; c < 3; ++c) {
    const float s = out[static_cast<std::size_t>(c) * count + i];
    d_out[static_cast<std::size_t>(c) * count + i] = d_rgb[3 * i + c] * s * (1.0f - s);
  }
}

// d out0 += d sigma * exp(min(out0, 15)) (the truncated exp's gradient never vanishes).
__global__ void density_backward_kernel(const float* __restrict__ log_density, const float* __restrict__ d_density,
                                        std::uint32_t count, float* __restrict__ d_geo0) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i < count) d_geo0[i] += d_density[i] * truncated_exp(log_density[i]);
}

__global__ void init_kernel(float* params, std::uint64_t begin, std::uint64_t end, float half_width,
                            std::uint64_t seed) {
  const std::uint64_t i = begin + static_cast<std::uint64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i < end) params[i] = __fmul_rn(__fsub_rn(2.0f * random_unit(seed, i), 1.0f), half_width);
}

LevelArgs level_args(const FieldShape& s) {
  LevelArgs a{};
  for (int l = 0; l < s.levels; ++l) {
    a.resolution[l] = s.resolution[l];
    a.offset[l] = s.level_offset[l];
  }
  a.dense_levels = s.dense_levels;
  a.hash_mask = s.hash_mask;
  return a;
}

#define ORBEEZ_TRY(expr)                  \
  do {                                    \
    std::string error_ = (expr);          \
    if (!error_.empty()) return error_;   \
  } while (0)

// ---- the fused MLP (parameter fused_mlp) ----
// One block of kFusedThreads threads takes a tile of kFusedTile samples through the whole field:
// encoding -> density net -> sigma, SH -> colour net -> sigmoid, with the tile's activations in
// shared memory across layers ([64 rows x tile] feature-major, the global layout's orientation)
// and each layer's weights staged in shared memory before it runs. Only the outputs reach global
// memory, plus, for training (act != null), the activations field_backward reads (rows enc, hd,
// cin, hidden, out of the workspace), so the per-layer backward runs unchanged on them.
//
// Two variants of the 64- and 16-output layers:
//  - fp32 (tensor_cores false): thread t computes sample t % 128 for half t / 128 of the outputs,
//    accumulating in registers over k in gpu_cpu's order (k ascending, fused multiply-add);
//    weights are read as float4 broadcasts (every lane of a warp reads the same address);
//  - TF32 (tensor_cores true, sm_80+): warp w owns the 16-sample column strip [16w, 16w + 16) and
//    computes all M outputs of it with WMMA 16x16x8 (operands rounded to TF32, fp32 accumulate),
//    M/16 accumulator fragments held across the K loop. A warp reads and writes only its own
//    strip, so the in-place store needs only __syncwarp; the 3-output colour layer stays fp32
//    (as in the per-layer path).
// Samples of the last tile beyond `count` run on zero inputs and are never written (tails).
//
// Shared memory per block (dynamic): activations 64 x ld floats + one layer's weights M x ldw.
//  fp32: ld 128 (thread-per-sample columns: consecutive lanes, consecutive banks), ldw = K:
//        32768 + 16384 = 49152 B (the 48 KB that needs no opt-in).
//  TF32: ld 132, ldw = K + 4 (rows 16 B apart in banks, and every WMMA tile start 32-byte
//        aligned: 16 * 132 * 4 and 8 * 132 * 4 are multiples of 32, as are 16 * 68 * 4 and 16 * 36 * 4):
//        33792 + 17408 = 51200 B (opt-in through cudaFuncAttributeMaxDynamicSharedMemorySize).
// Needs the default shapes' widths: 64-wide hidden layers, 16 density outputs, encoding width and
// colour input <= 64 and multiples of 8 (compute_checks.h makes them multiples of 16).
constexpr int kFusedTile = 128;
constexpr int kFusedThreads = 256;
constexpr int kFusedWidth = 64;
constexpr int kFusedGeo = 16;
constexpr int kFusedLdF32 = kFusedTile;
constexpr int kFusedLdTc = kFusedTile + 4;
constexpr std::size_t kFusedSmemF32 = sizeof(float) * (kFusedWidth * kFusedLdF32 + kFusedWidth * kFusedWidth);
constexpr std::size_t kFusedSmemTc = sizeof(float) * (kFusedWidth * kFusedLdTc + kFusedWidth * (kFusedWidth + 4));
static_assert(kFusedSmemF32 <= 48 * 1024, "fp32 fused MLP must fit the default 48 KB");
static_assert(kFusedSmemTc <= 99 * 1024, "TF32 fused MLP must fit sm_86/sm_89's 99 KB opt-in");
static_assert(kFusedThreads == 2 * kFusedTile && kFusedTile == 16 * (kFusedThreads / 32),
              "thread <-> sample mapping of the fused kernels");

struct FusedArgs {
  LevelArgs levels;
  int level_count, features, E, S, Cin, color_layers;
  const float* params;
  std::uint64_t density_w0, density_w1, color_w[9];
  const float* positions;
  const float* directions;
  std::uint32_t count;
  bool density_only;
  float* density;
  float* rgb;
  float* act;  // workspace rows (feature-major [rows x count]) or null: inference, nothing kept
  std::uint64_t row_enc, row_hd, row_cin, row_hidden0, row_out;
};

extern __shared__ __align__(32) float fused_smem[];

// Weights of one layer, W row-major [M x K] in global memory, into w[o * ldw + k]. The first
// barrier lets every thread finish with the previous layer's weights (and activations) first.
__device__ __forceinline__ void fused_stage(float* w, const float* __restrict__ W, int M, int K, int ldw) {
  __syncthreads();
  for (int e = threadIdx.x; e < M * K; e += kFusedThreads) {
    const int o = e / K, k = e - o * K;
    w[o * ldw + k] = __ldg(W + e);
  }
  __syncthreads();
}

// out[o][s] = sum_k W[o][k] act[k][s] (ReLU optional) in place, fp32, 2 threads per sample.
template <int M>
__device__ __forceinline__ void fused_dense_f32(float* act, int ld, const float* w, int ldw, int K, bool relu) {
  constexpr int H = (M + 1) / 2;
  const int s = threadIdx.x % kFusedTile, o0 = (threadIdx.x / kFusedTile) * H;
  float acc[H];
#pragma unroll
  for (int j = 0; j < H; ++j) acc[j] = 0.0f;
  for (int k = 0; k < K; k += 4) {
    const float x0 = act[k * ld + s], x1 = act[(k + 1) * ld + s], x2 = act[(k + 2) * ld + s],
                x3 = act[(k + 3) * ld + s];
#pragma unroll
    for (int j = 0; j < H; ++j) {
      if (M % 2 == 0 || o0 + j < M) {
        const float4 v = *reinterpret_cast<const float4*>(w + (o0 + j) * ldw + k);
        acc[j] = fmaf(v.x, x0, acc[j]);
        acc[j] = fmaf(v.y, x1, acc[j]);
        acc[j] = fmaf(v.z, x2, acc[j]);
        acc[j] = fmaf(v.w, x3, acc[j]);
      }
    }
  }
  __syncthreads();  // both halves have read the sample's inputs before either overwrites them
#pragma unroll
  for (int j = 0; j < H; ++j)
    if (M % 2 == 0 || o0 + j < M) act[(o0 + j) * ld + s] = relu ? (acc[j] > 0.0f ? acc[j] : 0.0f) : acc[j];
  __syncthreads();
}

// The same product on TF32 tensor cores (M a multiple of 16, K a multiple of 8, ld = kFusedLdTc).
template <int M>
__device__ __forceinline__ void fused_dense_tc(float* act, const float* w, int ldw, int K, bool relu) {
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 800
  using namespace nvcuda;
  constexpr int kFragments = M / 16;
  const int col = (threadIdx.x / 32) * 16;
  wmma::fragment<wmma::accumulator, 16, 16, 8, float> acc[kFragments];
#pragma unroll
  for (int f = 0; f < kFragments; ++f) wmma::fill_fragment(acc[f], 0.0f);
  for (int k = 0; k < K; k += 8) {
    wmma::fragment<wmma::matrix_b, 16, 16, 8, wmma::precision::tf32, wmma::row_major> b;
    wmma::load_matrix_sync(b, act + k * kFusedLdTc + col, kFusedLdTc);
#pragma unroll
    for (int i = 0; i < b.num_elements; ++i) b.x[i] = wmma::__float_to_tf32(b.x[i]);
#pragma unroll
    for (int f = 0; f < kFragments; ++f) {
      wmma::fragment<wmma::matrix_a, 16, 16, 8, wmma::precision::tf32, wmma::row_major> a;
      wmma::load_matrix_sync(a, w + f * 16 * ldw + k, ldw);
#pragma unroll
      for (int i = 0; i < a.num_elements; ++i) a.x[i] = wmma::__float_to_tf32(a.x[i]);
      wmma::mma_sync(acc[f], a, b, acc[f]);
    }
  }
  __syncwarp();  // the warp's strip is fully read before it is overwritten (other warps never touch it)
#pragma unroll
  for (int f = 0; f < kFragments; ++f) {
    if (relu) {
#pragma unroll
      for (int i = 0; i < acc[f].num_elements; ++i) acc[f].x[i] = acc[f].x[i] > 0.0f ? acc[f].x[i] : 0.0f;
    }
    wmma::store_matrix_sync(act + f * 16 * kFusedLdTc + col, acc[f], kFusedLdTc, wmma::mem_row_major);
  }
  __syncthreads();  // the next stage reads across strips (density row 0, SH, stores)
#endif
}

// A layer: stage W [M x K], then the product into rows 0..M-1 of act.
template <bool TC, int M>
__device__ __forceinline__ void fused_layer(float* act, int ld, float* w, const float* W, int K, bool relu) {
  constexpr bool tensor = TC && M % 16 == 0;
  const int ldw = tensor ? K + 4 : K;
  fused_stage(w, W, M, K, ldw);
  if constexpr (tensor)
    fused_dense_tc<M>(act, w, ldw, K, relu);
  else
    fused_dense_f32<M>(act, ld, w, ldw, K, relu);
}

// Rows 0..rows-1 of act into the workspace rows starting at dst (row stride count), valid samples
// only. Callers have passed a barrier since the rows were written; the next layer's staging
// barrier comes before anything overwrites them.
__device__ __forceinline__ void fused_keep(const float* act, int ld, int rows, float* dst, std::size_t count,
                                           std::uint32_t base, int valid) {
  for (int e = threadIdx.x; e < rows * kFusedTile; e += kFusedThreads) {
    const int r = e / kFusedTile, s = e - r * kFusedTile;
    if (s < valid) dst[static_cast<std::size_t>(r) * count + base + s] = act[r * ld + s];
  }
}

template <bool TC>
__global__ void __launch_bounds__(kFusedThreads) fused_forward_kernel(FusedArgs a) {
  constexpr int ld = TC ? kFusedLdTc : kFusedLdF32;
  float* act = fused_smem;
  float* w = fused_smem + kFusedWidth * ld;
  const std::uint32_t base = blockIdx.x * kFusedTile;
  const int valid = static_cast<int>(min(static_cast<std::uint32_t>(kFusedTile), a.count - base));
  const std::size_t N = a.count;
  const int t = threadIdx.x;
  // Encoding: (sample, level) pairs, consecutive threads on consecutive samples of one level
  // (conflict-free stores); the operations of encode_forward_kernel. Tail samples get zeros.
  for (int p = t; p < kFusedTile * a.level_count; p += kFusedThreads) {
    const int s = p % kFusedTile, l = p / kFusedTile;
    float acc[8];
#pragma unroll
    for (int f = 0; f < 8; ++f) acc[f] = 0.0f;
    if (s < valid) {
      const std::uint32_t i = base + s;
      std::uint32_t index[8];
      float weight[8];
      level_corners(a.levels.resolution[l], (a.levels.dense_levels >> l) & 1u, a.levels.hash_mask, a.positions[3 * i],
                    a.positions[3 * i + 1], a.positions[3 * i + 2], index, weight);
      const float* table = a.params + a.levels.offset[l];
      for (int c = 0; c < 8; ++c) {
        const float* row = table + static_cast<std::size_t>(index[c]) * a.features;
#pragma unroll
        for (int f = 0; f < 8; ++f)
          if (f < a.features) acc[f] += weight[c] * __ldg(row + f);
      }
    }
#pragma unroll
    for (int f = 0; f < 8; ++f)
      if (f < a.features) act[(l * a.features + f) * ld + s] = acc[f];
  }
  __syncthreads();
  if (a.act) fused_keep(act, ld, a.E, a.act + a.row_enc * N, N, base, valid);
  // Density net: E -> 64 (ReLU) -> 16; sigma = exp(min(out0, 15)).
  fused_layer<TC, kFusedWidth>(act, ld, w, a.params + a.density_w0, a.E, true);
  if (a.act) fused_keep(act, ld, kFusedWidth, a.act + a.row_hd * N, N, base, valid);
  fused_layer<TC, kFusedGeo>(act, ld, w, a.params + a.density_w1, kFusedWidth, false);
  if (t < valid) a.density[base + t] = truncated_exp(act[t]);
  if (a.density_only) {
    if (a.act) fused_keep(act, ld, kFusedGeo, a.act + a.row_cin * N, N, base, valid);
    return;  // block-uniform: no barrier follows
  }
  // Colour input: rows 0..15 are the density outputs, rows 16.. the SH of the direction.
  if (t < kFusedTile) {
    float v[16];
    if (t < valid)
      sh_values(a.directions[3 * (base + t)], a.directions[3 * (base + t) + 1], a.directions[3 * (base + t) + 2], v);
    else
      for (int k = 0; k < 16; ++k) v[k] = 0.0f;
    for (int k = 0; k < a.S; ++k) act[(kFusedGeo + k) * ld + t] = v[k];
  }
  __syncthreads();
  if (a.act) fused_keep(act, ld, a.Cin, a.act + a.row_cin * N, N, base, valid);
  int K = a.Cin;
  for (int layer = 0; layer < a.color_layers; ++layer) {
    fused_layer<TC, kFusedWidth>(act, ld, w, a.params + a.color_w[layer], K, true);
    if (a.act)
      fused_keep(act, ld, kFusedWidth, a.act + (a.row_hidden0 + static_cast<std::uint64_t>(layer) * kFusedWidth) * N,
                 N, base, valid);
    K = kFusedWidth;
  }
  fused_layer<false, 3>(act, ld, w, a.params + a.color_w[a.color_layers], K, false);
  if (t < valid)
    for (int c = 0; c < 3; ++c) {
      const float o = 1.0f / (1.0f + expf(-act[c * ld + t]));
      a.rgb[3 * (static_cast<std::size_t>(base) + t) + c] = o;
      if (a.act) a.act[(a.row_out + c) * N + base + t] = o;
    }
}

// float4 reads of the weights need every matrix to start on a multiple of 4 floats (field_layout
// puts them after tables of 8-row multiples, and their sizes are multiples of 16: always true for
// valid configs; checked so a layout change falls back instead of faulting).
bool aligned_matrices(const FieldShape& s) {
  bool ok = s.density_w0 % 4 == 0 && s.density_w1 % 4 == 0;
  for (int i = 0; i <= s.color_layers && i < 9; ++i) ok = ok && s.color_w[i] % 4 == 0;
  return ok;
}

bool fused_shape_ok(const FieldShape& s) {
  return s.density_hidden == kFusedWidth && s.color_hidden == kFusedWidth && s.geo == kFusedGeo &&
         s.encoding_width % 8 == 0 && s.encoding_width <= kFusedWidth && s.features <= 8 &&
         s.color_input % 8 == 0 && s.color_input <= kFusedWidth && s.sh_coefficients <= 16 && s.color_layers >= 0 &&
         s.color_layers <= 8 && aligned_matrices(s);
}

std::string fused_forward(const FieldShape& s, const float* params, const float* positions, const float* directions,
                          std::uint32_t count, bool density_only, float* density, float* rgb, float* act,
                          cudaStream_t stream) {
  FusedArgs a{};
  a.levels = level_args(s);
  a.level_count = s.levels;
  a.features = s.features;
  a.E = s.encoding_width;
  a.S = s.sh_coefficients;
  a.Cin = s.color_input;
  a.color_layers = s.color_layers;
  a.params = params;
  a.density_w0 = s.density_w0;
  a.density_w1 = s.density_w1;
  for (int i = 0; i < 9; ++i) a.color_w[i] = s.color_w[i];
  a.positions = positions;
  a.directions = directions;
  a.count = count;
  a.density_only = density_only;
  a.density = density;
  a.rgb = rgb;
  a.act = act;
  const Rows r = rows_of(s);
  a.row_enc = r.enc;
  a.row_hd = r.hd;
  a.row_cin = r.cin;
  a.row_hidden0 = r.hidden0;
  a.row_out = r.out;
  const unsigned blocks = static_cast<unsigned>((static_cast<std::uint64_t>(count) + kFusedTile - 1) / kFusedTile);
  if (s.tensor_cores) {
    // Above 48 KB of dynamic shared memory needs the per-kernel opt-in (cheap; idempotent).
    ORBEEZ_TRY(call_error(cudaFuncSetAttribute(fused_forward_kernel<true>, cudaFuncAttributeMaxDynamicSharedMemorySize,
                                               static_cast<int>(kFusedSmemTc)),
                          "cudaFuncSetAttribute (fused MLP shared memory)"));
    fused_forward_kernel<true><<<blocks, kFusedThreads, kFusedSmemTc, stream>>>(a);
    return launch_error("fused_forward_kernel<tf32>");
  }
  fused_forward_kernel<false><<<blocks, kFusedThreads, kFusedSmemF32, stream>>>(a);
  return launch_error("fused_forward_kernel<fp32>");
}

// ---- the fused backward (fused_mlp) ----
// Reads the workspace rows any field_forward wrote (fused or per layer: the same layout) and runs
// the colour net's and density net's backward for a tile of 128 samples in one block, fp32:
//   D [64 x 129]: the current layer's output gradient dY (rows 0..M-1), replaced in place by the
//                 input gradient dX = W^T dY (ReLU mask: the layer input X > 0, as the per-layer
//                 path's kStoreMasked);
//   X [64 x 129]: the layer's input activations, staged from the workspace (tail columns 0).
// Weight gradients dW[o][k] = sum_s dY[o][s] X[k][s] over the tile: thread b of the block owns a
// 4 x 4 register block o = ob + (M/4) i, k = kb + (K/4) j (strided so that, with the row stride
// 129 = 1 mod 32, a warp's 16 or 8 distinct k rows fall in distinct banks and its distinct o rows
// too; equal addresses broadcast), then one atomicAdd per weight and tile (skipped for exact
// zeros, as the per-layer path). Each weight has exactly one owner per block and blocks combine
// only through atomics, so there is no race; the sum order differs from gpu_cpu (fp32 reordering).
// dX: thread t takes sample t % 128 and half t / 128 of the K outputs; W is read from global
// memory as float4 (the same address across the warp: one L1 transaction, the 37 KB of weights
// stay L1/L2 resident) rather than staged, to keep the block at 2 x 33 KB of shared memory.
// d_enc (the density net's input gradient) goes to the workspace row d_enc; the position gradient
// and the hash-table scatter then run as in the per-layer path. TF32 is not used here (the
// per-layer backward is fp32 too).
constexpr int kBwdLd = kFusedTile + 1;
constexpr std::size_t kFusedSmemBwd = sizeof(float) * 2 * kFusedWidth * kBwdLd;
static_assert(kFusedSmemBwd <= 99 * 1024, "fused backward must fit sm_86/sm_89's 99 KB opt-in");

struct FusedBackwardArgs {
  int E, S, Cin, color_layers;
  const float* params;
  std::uint64_t density_w0, density_w1, color_w[9];
  const float* d_density;
  const float* d_rgb;
  const float* directions;
  std::uint32_t count;
  bool density_only;
  float* act;
  float* gradients;     // null: input gradients only
  float* d_directions;  // null: not wanted (always null when density_only)
  std::uint64_t row_enc, row_hd, row_cin, row_hidden0, row_out, row_d_enc;
};

// X rows 0..K-1 <- workspace rows at src (row stride count); tail columns zero. Callers place a
// barrier after it (before reading X) and have one before it (after the last reads of X).
__device__ __forceinline__ void bwd_load(float* X, const float* __restrict__ src, int K, std::size_t count,
                                         std::uint32_t base, int valid) {
  for (int e = threadIdx.x; e < K * kFusedTile; e += kFusedThreads) {
    const int r = e / kFusedTile, s = e - r * kFusedTile;
    X[r * kBwdLd + s] = s < valid ? src[static_cast<std::size_t>(r) * count + base + s] : 0.0f;
  }
}

// dW (global, row-major [M x K]) += D[0..M) X[0..K)^T over the tile. Reads shared memory only.
__device__ __forceinline__ void bwd_weight_gradient(const float* D, const float* X, int M, int K, float* dW) {
  const int Mb = (M + 3) / 4, Kb = K / 4;  // rows o >= M (M = 3) are computed from stale D and never stored
  for (int b = threadIdx.x; b < Mb * Kb; b += kFusedThreads) {
    const int ob = b / Kb, kb = b - ob * Kb;
    float acc[4][4];
#pragma unroll
    for (int i = 0; i < 4; ++i)
#pragma unroll
      for (int j = 0; j < 4; ++j) acc[i][j] = 0.0f;
    for (int s = 0; s < kFusedTile; ++s) {
      float d[4], x[4];
#pragma unroll
      for (int i = 0; i < 4; ++i) d[i] = D[(ob + Mb * i) * kBwdLd + s];
#pragma unroll
      for (int j = 0; j < 4; ++j) x[j] = X[(kb + Kb * j) * kBwdLd + s];
#pragma unroll
      for (int i = 0; i < 4; ++i)
#pragma unroll
        for (int j = 0; j < 4; ++j) acc[i][j] = fmaf(d[i], x[j], acc[i][j]);
    }
#pragma unroll
    for (int i = 0; i < 4; ++i)
#pragma unroll
      for (int j = 0; j < 4; ++j) {
        const int o = ob + Mb * i, k = kb + Kb * j;
        if (o < M && acc[i][j] != 0.0f) atomicAdd(dW + static_cast<std::size_t>(o) * K + k, acc[i][j]);
      }
  }
}

// dX[k][s] = sum_{o<M} W[o][k] D[o][s] (k < K, K a multiple of 8, at most 64), ReLU-masked by
// X[k][s] > 0 when mask; into D rows 0..K-1 in place, or, with dst, into the workspace rows at dst
// (valid samples) leaving D alone.
__device__ __forceinline__ void bwd_input_gradient(float* D, const float* X, const float* __restrict__ W, int M,
                                                   int K, bool mask, float* dst, std::size_t count,
                                                   std::uint32_t base, int valid) {
  constexpr int kHalf = kFusedWidth / 2;
  const int s = threadIdx.x % kFusedTile, half = K / 2, k0 = (threadIdx.x / kFusedTile) * half;
  float acc[kHalf];
#pragma unroll
  for (int j = 0; j < kHalf; ++j) acc[j] = 0.0f;
  for (int o = 0; o < M; ++o) {
    const float d = D[o * kBwdLd + s];
    const float* w = W + static_cast<std::size_t>(o) * K + k0;
#pragma unroll
    for (int j = 0; j < kHalf; j += 4)
      if (j < half) {
        const float4 v = __ldg(reinterpret_cast<const float4*>(w + j));
        acc[j] = fmaf(v.x, d, acc[j]);
        acc[j + 1] = fmaf(v.y, d, acc[j + 1]);
        acc[j + 2] = fmaf(v.z, d, acc[j + 2]);
        acc[j + 3] = fmaf(v.w, d, acc[j + 3]);
      }
  }
  __syncthreads();  // every thread has read D before anyone overwrites it
#pragma unroll
  for (int j = 0; j < kHalf; ++j)
    if (j < half) {
      const int k = k0 + j;
      float v = acc[j];
      if (mask && !(X[k * kBwdLd + s] > 0.0f)) v = 0.0f;
      if (dst) {
        if (s < valid) dst[static_cast<std::size_t>(k) * count + base + s] = v;
      } else {
        D[k * kBwdLd + s] = v;
      }
    }
  __syncthreads();
}

__global__ void __launch_bounds__(kFusedThreads) fused_backward_kernel(FusedBackwardArgs a) {
  float* D = fused_smem;
  float* X = fused_smem + kFusedWidth * kBwdLd;
  const std::uint32_t base = blockIdx.x * kFusedTile;
  const int valid = static_cast<int>(min(static_cast<std::uint32_t>(kFusedTile), a.count - base));
  const std::size_t N = a.count;
  const int t = threadIdx.x;
  const bool params_wanted = a.gradients != nullptr;
  if (!a.density_only) {
    // d pre-sigmoid = d rgb * s (1 - s) (sigmoid_backward_kernel's expression); tails 0.
    if (t < kFusedTile)
      for (int c = 0; c < 3; ++c) {
        float v = 0.0f;
        if (t < valid) {
          const float sg = a.act[(a.row_out + c) * N + base + t];
          v = a.d_rgb[3 * (static_cast<std::size_t>(base) + t) + c] * sg * (1.0f - sg);
        }
        D[c * kBwdLd + t] = v;
      }
    int M = 3;
    for (int layer = a.color_layers; layer >= 0; --layer) {
      const int K = layer == 0 ? a.Cin : kFusedWidth;
      const float* src = a.act + (layer == 0 ? a.row_cin : a.row_hidden0 + static_cast<std::uint64_t>(layer - 1) * kFusedWidth) * N;
      bwd_load(X, src, K, N, base, valid);
      __syncthreads();
      if (params_wanted) bwd_weight_gradient(D, X, M, K, a.gradients + a.color_w[layer]);
      bwd_input_gradient(D, X, a.params + a.color_w[layer], M, K, layer > 0, nullptr, N, base, valid);
      M = K;
    }
    // D rows 0..15: d geo; rows 16..16+S-1: d SH(direction).
    if (a.d_directions && t < valid) {
      float sv[16];
      for (int k = 0; k < 16; ++k) sv[k] = k < a.S ? D[(kFusedGeo + k) * kBwdLd + t] : 0.0f;
      const std::size_t i = static_cast<std::size_t>(base) + t;
      float ax, ay, az;
      sh_backward_values(a.directions[3 * i], a.directions[3 * i + 1], a.directions[3 * i + 2], sv, ax, ay, az);
      a.d_directions[3 * i] = ax;
      a.d_directions[3 * i + 1] = ay;
      a.d_directions[3 * i + 2] = az;
    }
  } else {
    for (int e = t; e < kFusedGeo * kFusedTile; e += kFusedThreads)
      D[(e / kFusedTile) * kBwdLd + e % kFusedTile] = 0.0f;
    __syncthreads();
  }
  // d out0 += d sigma * exp(min(out0, 15)) (density_backward_kernel); out0 is row cin 0. Thread t
  // owns column t of row 0 here and read only rows 16.. above: no barrier needed before it.
  if (t < valid) D[t] += a.d_density[base + t] * truncated_exp(a.act[a.row_cin * N + base + t]);
  bwd_load(X, a.act + a.row_hd * N, kFusedWidth, N, base, valid);
  __syncthreads();
  if (params_wanted) bwd_weight_gradient(D, X, kFusedGeo, kFusedWidth, a.gradients + a.density_w1);
  bwd_input_gradient(D, X, a.params + a.density_w1, kFusedGeo, kFusedWidth, true, nullptr, N, base, valid);
  bwd_load(X, a.act + a.row_enc * N, a.E, N, base, valid);
  __syncthreads();
  if (params_wanted) bwd_weight_gradient(D, X, kFusedWidth, a.E, a.gradients + a.density_w0);
  bwd_input_gradient(D, X, a.params + a.density_w0, kFusedWidth, a.E, false, a.act + a.row_d_enc * N, N, base, valid);
}

std::string fused_backward(const FieldShape& s, const float* params, const float* d_density, const float* d_rgb,
                           bool density_only, std::uint32_t count, float* act, float* gradients, float* d_directions,
                           const float* directions, cudaStream_t stream) {
  FusedBackwardArgs a{};
  a.E = s.encoding_width;
  a.S = s.sh_coefficients;
  a.Cin = s.color_input;
  a.color_layers = s.color_layers;
  a.params = params;
  a.density_w0 = s.density_w0;
  a.density_w1 = s.density_w1;
  for (int i = 0; i < 9; ++i) a.color_w[i] = s.color_w[i];
  a.d_density = d_density;
  a.d_rgb = d_rgb;
  a.directions = directions;
  a.count = count;
  a.density_only = density_only;
  a.act = act;
  a.gradients = gradients;
  a.d_directions = density_only ? nullptr : d_directions;
  const Rows r = rows_of(s);
  a.row_enc = r.enc;
  a.row_hd = r.hd;
  a.row_cin = r.cin;
  a.row_hidden0 = r.hidden0;
  a.row_out = r.out;
  a.row_d_enc = r.d_enc;
  ORBEEZ_TRY(call_error(cudaFuncSetAttribute(fused_backward_kernel, cudaFuncAttributeMaxDynamicSharedMemorySize,
                                             static_cast<int>(kFusedSmemBwd)),
                        "cudaFuncSetAttribute (fused MLP backward shared memory)"));
  const unsigned blocks = static_cast<unsigned>((static_cast<std::uint64_t>(count) + kFusedTile - 1) / kFusedTile);
  fused_backward_kernel<<<blocks, kFusedThreads, kFusedSmemBwd, stream>>>(a);
  return launch_error("fused_backward_kernel");
}

}  // namespace

FieldShape make_field_shape(const sdk::FieldConfig& c) {
  FieldShape s;
  const sdk::FieldLayout L = sdk::field_layout(c);
  s.levels = c.grid.levels;
  s.features = c.grid.features_per_level;
  s.encoding_width = L.encoding_width;
  s.density_hidden = c.density_hidden;
  s.geo = c.geo_features;
  s.sh_coefficients = c.sh_degree * c.sh_degree;
  s.color_input = L.color_input_width;
  s.color_hidden = c.color_hidden;
  s.color_layers = c.color_hidden_layers;
  s.hash_mask = (1u << c.grid.log2_table_size) - 1u;
  const std::uint64_t table = 1ull << c.grid.log2_table_size;
  for (int l = 0; l < s.levels && l < 32; ++l) {
    s.resolution[l] = sdk::hash_level_resolution(c.grid, l);
    const std::uint64_t v = s.resolution[l] + 1ull;
    if (v * v * v <= table) s.dense_levels |= 1u << l;
    s.level_offset[l] = L.level_offset[l];
  }
  s.hash_count = L.hash_count;
  s.density_w0 = L.density_w0;
  s.density_w1 = L.density_w1;
  for (std::size_t i = 0; i < L.color_w.size() && i < 9; ++i) s.color_w[i] = L.color_w[i];
  s.total = L.total;
  return s;
}

bool fused_mlp_active(const FieldShape& shape) { return shape.fused_mlp && fused_shape_ok(shape); }

std::size_t field_floats_per_sample(const FieldShape& shape, bool forward_only) {
  const Rows r = rows_of(shape);
  return forward_only ? r.forward_total : r.total;
}

std::string field_init(const FieldShape& s, float* params, std::uint64_t seed, Stream stream) {
  struct Range {
    std::uint64_t begin, end;
    float half_width;
  };
  std::vector<Range> ranges;
  ranges.push_back({0, s.hash_count, 1e-4f});
  auto matrix = [&](std::uint64_t offset, int outputs, int inputs) {
    ranges.push_back({offset, offset + static_cast<std::uint64_t>(outputs) * inputs,
                      static_cast<float>(std::sqrt(6.0 / (inputs + outputs)))});
  };
  matrix(s.density_w0, s.density_hidden, s.encoding_width);
  matrix(s.density_w1, s.geo, s.density_hidden);
  int inputs = s.color_input;
  for (int i = 0; i < s.color_layers; ++i) {
    matrix(s.color_w[i], s.color_hidden, inputs);
    inputs = s.color_hidden;
  }
  matrix(s.color_w[s.color_layers], 3, inputs);
  for (const Range& r : ranges) {
    if (r.end <= r.begin) continue;
    init_kernel<<<blocks_for(r.end - r.begin), kThreads, 0, static_cast<cudaStream_t>(stream)>>>(
        params, r.begin, r.end, r.half_width, seed);
    ORBEEZ_TRY(launch_error("init_kernel"));
  }
  return {};
}

std::string field_forward(const FieldShape& s, const float* params, const float* positions, const float* directions,
                          std::uint32_t count, bool density_only, float* density, float* rgb, float* act,
                          Stream stream_handle) {
  if (count == 0) return {};
  cudaStream_t stream = static_cast<cudaStream_t>(stream_handle);
  if (fused_mlp_active(s))
    return fused_forward(s, params, positions, directions, count, density_only, density, rgb, act, stream);
  const Rows r = rows_of(s);
  const std::size_t N = count;
  auto row = [&](std::size_t k) { return act + k * N; };
  const LevelArgs levels = level_args(s);
  const unsigned enc_blocks = blocks_for(N * s.levels);
  switch (s.features) {
    case 1:
      encode_forward_kernel<1><<<enc_blocks, kThreads, 0, stream>>>(levels, s.levels, params, positions, count, row(r.enc));
      break;
    case 2:
      encode_forward_kernel<2><<<enc_blocks, kThreads, 0, stream>>>(levels, s.levels, params, positions, count, row(r.enc));
      break;
    case 4:
      encode_forward_kernel<4><<<enc_blocks, kThreads, 0, stream>>>(levels, s.levels, params, positions, count, row(r.enc));
      break;
    default:
      encode_forward_kernel<8><<<enc_blocks, kThreads, 0, stream>>>(levels, s.levels, params, positions, count, row(r.enc));
      break;
  }
  ORBEEZ_TRY(launch_error("encode_forward_kernel"));
  // Density net: E -> Hd (ReLU) -> G, no biases.
  const bool tc = s.tensor_cores;
  ORBEEZ_TRY(forward_layer(tc, s.density_hidden, count, s.encoding_width, params + s.density_w0, row(r.enc), N,
                           row(r.hd), N, true, stream));
  ORBEEZ_TRY(forward_layer(tc, s.geo, count, s.density_hidden, params + s.density_w1, row(r.hd), N, row(r.cin), N,
                           false, stream));
  density_kernel<<<blocks_for(N), kThreads, 0, stream>>>(row(r.cin), count, density);
  ORBEEZ_TRY(launch_error("density_kernel"));
  if (density_only) return {};
  sh_kernel<<<blocks_for(N), kThreads, 0, stream>>>(directions, count, s.sh_coefficients, row(r.cin + s.geo));
  ORBEEZ_TRY(launch_error("sh_kernel"));
  const float* in = row(r.cin);
  int in_width = s.color_input;
  for (int layer = 0; layer < s.color_layers; ++layer) {
    float* h = row(r.hidden0 + static_cast<std::size_t>(layer) * s.color_hidden);
    ORBEEZ_TRY(forward_layer(tc, s.color_hidden, count, in_width, params + s.color_w[layer], in, N, h, N, true, stream));
    in = h;
    in_width = s.color_hidden;
  }
  ORBEEZ_TRY(gemm(false, false, 3, count, in_width, params + s.color_w[s.color_layers], in_width, in, N, row(r.out),
                  N, kStore, nullptr, stream));
  sigmoid_kernel<<<blocks_for(N), kThreads, 0, stream>>>(row(r.out), count, rgb);
  return launch_error("sigmoid_kernel");
}

std::string field_backward(const FieldShape& s, const float* params, const float* positions, const float* d_density,
                           const float* d_rgb, bool density_only, std::uint32_t count, float* act, float* gradients,
                           Stream stream_handle, float* d_positions, float* d_directions, const float* directions) {
  if (count == 0) return {};
  // Without a parameter gradient buffer (an inputs-only pass) the weight-gradient products and
  // the table scatter are skipped.
  const bool params_wanted = gradients != nullptr;
  const bool want_directions = d_directions != nullptr && !density_only;
  cudaStream_t stream = static_cast<cudaStream_t>(stream_handle);
  const Rows r = rows_of(s);
  const std::size_t N = count;
  auto row = [&](std::size_t k) { return act + k * N; };
  const int Hc = s.color_hidden, Hd = s.density_hidden, E = s.encoding_width, G = s.geo, Cin = s.color_input;
  if (d_directions && !want_directions)
    ORBEEZ_TRY(call_error(cudaMemsetAsync(d_directions, 0, sizeof(float) * 3 * N, stream), "cudaMemsetAsync"));
  if (fused_mlp_active(s)) {
    // Both nets' backward in one kernel; it leaves d_enc in its workspace row, as below.
    ORBEEZ_TRY(fused_backward(s, params, d_density, d_rgb, density_only, count, act, gradients,
                              want_directions ? d_directions : nullptr, directions, stream));
  } else {
    ORBEEZ_TRY(call_error(cudaMemsetAsync(row(r.d_geo), 0, sizeof(float) * G * N, stream), "cudaMemsetAsync"));
    if (!density_only) {
      sigmoid_backward_kernel<<<blocks_for(N), kThreads, 0, stream>>>(row(r.out), d_rgb, count, row(r.d_out));
      ORBEEZ_TRY(launch_error("sigmoid_backward_kernel"));
      const float* dY = row(r.d_out);
      int outputs = 3;
      float* d_cur = row(r.d_a);
      float* d_next = row(r.d_b);
      for (int layer = s.color_layers; layer >= 0; --layer) {
        const float* X = layer == 0 ? row(r.cin) : row(r.hidden0 + static_cast<std::size_t>(layer - 1) * Hc);
        const int inputs = layer == 0 ? Cin : Hc;
        const float* W = params + s.color_w[layer];
        // dW[outputs x inputs] += dY X^T.
        if (params_wanted)
          ORBEEZ_TRY(gemm(false, true, outputs, inputs, count, dY, N, X, N, gradients + s.color_w[layer], inputs,
                          kAtomicAdd, nullptr, stream));
        if (layer > 0) {
          // dX = W^T dY, through the ReLU (its output X is the mask).
          ORBEEZ_TRY(gemm(true, false, Hc, count, outputs, W, inputs, dY, N, d_cur, N, kStoreMasked, X, stream));
          dY = d_cur;
          std::swap(d_cur, d_next);
        } else {
          // Only the density outputs (rows 0..G-1 of the colour input) pass a gradient on.
          ORBEEZ_TRY(gemm(true, false, G, count, outputs, W, inputs, dY, N, row(r.d_geo), N, kStore, nullptr, stream));
          if (want_directions) {
            // Rows G..G+S-1 of the input gradient belong to SH(dir); d_cur is free here (S <= widest).
            ORBEEZ_TRY(gemm(true, false, s.sh_coefficients, count, outputs, W + G, inputs, dY, N, d_cur, N, kStore,
                            nullptr, stream));
            sh_backward_kernel<<<blocks_for(N), kThreads, 0, stream>>>(directions, d_cur, count, s.sh_coefficients,
                                                                       d_directions);
            ORBEEZ_TRY(launch_error("sh_backward_kernel"));
          }
        }
        outputs = Hc;
      }
    }
    density_backward_kernel<<<blocks_for(N), kThreads, 0, stream>>>(row(r.cin), d_density, count, row(r.d_geo));
    ORBEEZ_TRY(launch_error("density_backward_kernel"));
    if (params_wanted)
      ORBEEZ_TRY(gemm(false, true, G, Hd, count, row(r.d_geo), N, row(r.hd), N, gradients + s.density_w1, Hd,
                      kAtomicAdd, nullptr, stream));
    ORBEEZ_TRY(gemm(true, false, Hd, count, G, params + s.density_w1, Hd, row(r.d_geo), N, row(r.d_a), N, kStoreMasked,
                    row(r.hd), stream));
    if (params_wanted)
      ORBEEZ_TRY(gemm(false, true, Hd, E, count, row(r.d_a), N, row(r.enc), N, gradients + s.density_w0, E,
                      kAtomicAdd, nullptr, stream));
    ORBEEZ_TRY(gemm(true, false, E, count, Hd, params + s.density_w0, E, row(r.d_a), N, row(r.d_enc), N, kStore,
                    nullptr, stream));
  }
  const LevelArgs levels = level_args(s);
  if (d_positions) {
    const unsigned sample_blocks = blocks_for(N);
    switch (s.features) {
      case 1:
        position_gradient_kernel<1><<<sample_blocks, kThreads, 0, stream>>>(levels, s.levels, params, positions, count,
                                                                             row(r.d_enc), d_positions);
        break;
      case 2:
        position_gradient_kernel<2><<<sample_blocks, kThreads, 0, stream>>>(levels, s.levels, params, positions, count,
                                                                             row(r.d_enc), d_positions);
        break;
      case 4:
        position_gradient_kernel<4><<<sample_blocks, kThreads, 0, stream>>>(levels, s.levels, params, positions, count,
                                                                             row(r.d_enc), d_positions);
        break;
      default:
        position_gradient_kernel<8><<<sample_blocks, kThreads, 0, stream>>>(levels, s.levels, params, positions, count,
                                                                             row(r.d_enc), d_positions);
        break;
    }
    ORBEEZ_TRY(launch_error("position_gradient_kernel"));
  }
  if (!params_wanted) return {};
  const unsigned enc_blocks = blocks_for(N * s.levels);
  switch (s.features) {
    case 1:
      encode_backward_kernel<1><<<enc_blocks, kThreads, 0, stream>>>(levels, s.levels, positions, count, row(r.d_enc), gradients);
      break;
    case 2:
      encode_backward_kernel<2><<<enc_blocks, kThreads, 0, stream>>>(levels, s.levels, positions, count, row(r.d_enc), gradients);
      break;
    case 4:
      encode_backward_kernel<4><<<enc_blocks, kThreads, 0, stream>>>(levels, s.levels, positions, count, row(r.d_enc), gradients);
      break;
    default:
      encode_backward_kernel<8><<<enc_blocks, kThreads, 0, stream>>>(levels, s.levels, positions, count, row(r.d_enc), gradients);
      break;
  }
  return launch_error("encode_backward_kernel");
}

}  // namespace orbeez::gpu_cuda
