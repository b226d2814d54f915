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
#include "field_device.cuh"
#include "fused_mlp.cuh"

namespace orbeez::gpu_cuda {
namespace {
using namespace detail;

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
#elif defined(__CUDA_ARCH__)
  // Built for an architecture below sm_80 (CMAKE_CUDA_ARCHITECTURES) and JIT-compiled for a newer
  // device, configure would enable tensor_cores and this kernel would write nothing: fail loudly.
  __trap();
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

__global__ void density_kernel(const float* __restrict__ log_density, std::uint32_t count, float* __restrict__ density) {
  const std::uint32_t i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i < count) density[i] = truncated_exp(log_density[i]);
}

// Real spherical harmonics up to degree 4 (tiny-cuda-nn's ordering and constants, as gpu_cpu) of
// a unit direction; shared by sh_kernel and the fused MLP.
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

#define ORBEEZ_TRY(expr)                  \
  do {                                    \
    std::string error_ = (expr);          \
    if (!error_.empty()) return error_;   \
  } while (0)

std::string fused_forward(const FieldShape& s, const float* params, const float* positions, const float* directions,
                          std::uint32_t count, bool density_only, float* density, float* rgb, float* act,
                          cudaStream_t stream) {
  const FusedArgs a = fused_args(s, params, positions, directions, count, density_only, density, rgb, act);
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

std::string fused_backward(const FieldShape& s, const float* params, const float* d_density, const float* d_rgb,
                           bool density_only, std::uint32_t count, float* act, float* gradients, float* d_directions,
                           const float* directions, cudaStream_t stream) {
  const FusedBackwardArgs a =
      fused_backward_args(s, params, d_density, d_rgb, density_only, count, act, gradients, d_directions, directions);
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

std::string tensor_core_kernels_built(bool& built) {
  built = false;
  cudaFuncAttributes attributes{};
  ORBEEZ_TRY(call_error(cudaFuncGetAttributes(&attributes, wmma_forward_kernel),
                        "cudaFuncGetAttributes (wmma_forward_kernel)"));
  // The virtual architecture the kernel was compiled from: below compute_80 its body is the trap.
  built = attributes.ptxVersion >= 80;
  return {};
}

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
