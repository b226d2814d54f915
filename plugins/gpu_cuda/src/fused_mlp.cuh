// The fused MLP kernels (fused_mlp; see the comments below and the README), header-only so that
// tests/fused_mlp_emulation_test.cpp can run the fp32 variants on the host under an emulation of
// the CUDA subset they use. field.cu includes it after common.cuh, <mma.h> and field_device.cuh
// and launches the kernels (fused_forward / fused_backward there).
#pragma once

#include <cstddef>
#include <cstdint>

#include "device.h"
#include "field_device.cuh"

namespace orbeez::gpu_cuda {
namespace {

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
#elif defined(__CUDA_ARCH__)
  // Built for an architecture below sm_80 (CMAKE_CUDA_ARCHITECTURES) and JIT-compiled for a newer
  // device, configure would enable tensor_cores and this kernel would write nothing: fail loudly.
  __trap();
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
inline bool aligned_matrices(const FieldShape& s) {
  bool ok = s.density_w0 % 4 == 0 && s.density_w1 % 4 == 0;
  for (int i = 0; i <= s.color_layers && i < 9; ++i) ok = ok && s.color_w[i] % 4 == 0;
  return ok;
}

inline bool fused_shape_ok(const FieldShape& s) {
  return s.density_hidden == kFusedWidth && s.color_hidden == kFusedWidth && s.geo == kFusedGeo &&
         s.encoding_width % 8 == 0 && s.encoding_width <= kFusedWidth && s.features <= 8 &&
         s.color_input % 8 == 0 && s.color_input <= kFusedWidth && s.sh_coefficients <= 16 && s.color_layers >= 0 &&
         s.color_layers <= 8 && aligned_matrices(s);
}

// The kernel arguments of a fused forward (shape offsets, workspace rows); act null: inference.
inline FusedArgs fused_args(const FieldShape& s, const float* params, const float* positions, const float* directions,
                            std::uint32_t count, bool density_only, float* density, float* rgb, float* act) {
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
  return a;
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

inline FusedBackwardArgs fused_backward_args(const FieldShape& s, const float* params, const float* d_density,
                                             const float* d_rgb, bool density_only, std::uint32_t count, float* act,
                                             float* gradients, float* d_directions, const float* directions) {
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
  return a;
}

}  // namespace
}  // namespace orbeez::gpu_cuda
