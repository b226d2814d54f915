#include "simd_kernels.h"

#define ORBEEZ_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))

namespace orbeez::gpu_cpu::simd {
namespace {

// 16 floats: one zmm under AVX-512, two ymm under AVX2, four xmm on the baseline. The unaligned
// twin is what loads and stores go through.
typedef float vf __attribute__((vector_size(64)));
typedef float vfu __attribute__((vector_size(64), aligned(4)));

// One MR x (16 NV) tile of C over P terms. The accumulators stay in registers (4 x 4 zmm: 16 of
// the 32), each step loads NV vectors of B and broadcasts MR scalars of A for MR*NV FMAs, which
// keeps the two FMA pipes ahead of the loads. Inlined into each clone, so it is compiled for
// that clone's instruction set.
template <int MR, int NV>
inline __attribute__((always_inline)) void tile(int P, const float* A, int lda, const float* B, int ldb,
                                                float* C, int ldc, bool zero) {
  vf acc[MR][NV];
#pragma GCC unroll 4
  for (int r = 0; r < MR; ++r) {
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v)
      acc[r][v] = zero ? vf{} : *reinterpret_cast<const vfu*>(C + r * ldc + 16 * v);
  }
  for (int p = 0; p < P; ++p) {
    const float* b = B + static_cast<std::ptrdiff_t>(p) * ldb;
    vf bv[NV];
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) bv[v] = *reinterpret_cast<const vfu*>(b + 16 * v);
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) {
      const float a = A[r * lda + p];
#pragma GCC unroll 4
      for (int v = 0; v < NV; ++v) acc[r][v] += a * bv[v];
    }
  }
#pragma GCC unroll 4
  for (int r = 0; r < MR; ++r) {
#pragma GCC unroll 4
    for (int v = 0; v < NV; ++v) *reinterpret_cast<vfu*>(C + r * ldc + 16 * v) = acc[r][v];
  }
}

template <int NV>
inline __attribute__((always_inline)) void tile_rows(int M, int P, const float* A, int lda, const float* B,
                                                     int ldb, float* C, int ldc, bool zero) {
  int m = 0;
  for (; m + 4 <= M; m += 4) tile<4, NV>(P, A + m * lda, lda, B, ldb, C + m * ldc, ldc, zero);
  for (; m < M; ++m) tile<1, NV>(P, A + m * lda, lda, B, ldb, C + m * ldc, ldc, zero);
}

}  // namespace

ORBEEZ_CLONES
void gemm(int M, int N, int P, const float* A, int lda, const float* B, int ldb, float* C, int ldc,
          bool accumulate) {
  if (P == 0 && !accumulate) {
    for (int m = 0; m < M; ++m)
      for (int n = 0; n < N; ++n) C[m * ldc + n] = 0.0f;
    return;
  }
  // Chunks of 64 terms keep the B panel (64 rows x 64 columns, 16 KB) in L1 while every row
  // tile of A walks over it.
  constexpr int kChunk = 64;
  for (int p0 = 0; p0 < P; p0 += kChunk) {
    const int pc = P - p0 < kChunk ? P - p0 : kChunk;
    const bool zero = !accumulate && p0 == 0;
    const float* Ap = A + p0;
    const float* Bp = B + static_cast<std::ptrdiff_t>(p0) * ldb;
    int n = 0;
    for (; n + 64 <= N; n += 64) tile_rows<4>(M, pc, Ap, lda, Bp + n, ldb, C + n, ldc, zero);
    for (; n + 32 <= N; n += 32) tile_rows<2>(M, pc, Ap, lda, Bp + n, ldb, C + n, ldc, zero);
    for (; n + 16 <= N; n += 16) tile_rows<1>(M, pc, Ap, lda, Bp + n, ldb, C + n, ldc, zero);
  }
}

ORBEEZ_CLONES
void relu_inplace(float* x, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) x[i] = x[i] > 0.0f ? x[i] : 0.0f;
}

ORBEEZ_CLONES
void relu_mask(float* grad, const float* activation, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i) grad[i] = activation[i] > 0.0f ? grad[i] : 0.0f;
}

namespace {

typedef float v8 __attribute__((vector_size(32)));
typedef float v8u __attribute__((vector_size(32), aligned(4)));

// One full 8 x 8 tile through registers: the unpack / shuffle / lane-swap network (24 shuffles)
// instead of 64 scalar strided stores. A transpose moves values only, so it is exact.
inline __attribute__((always_inline)) void transpose8x8(const float* src, int lds, float* dst, int ldd) {
  v8 r[8], t[8], u[8];
#pragma GCC unroll 8
  for (int i = 0; i < 8; ++i) r[i] = *reinterpret_cast<const v8u*>(src + static_cast<std::ptrdiff_t>(i) * lds);
#pragma GCC unroll 4
  for (int i = 0; i < 8; i += 2) {
    t[i] = __builtin_shufflevector(r[i], r[i + 1], 0, 8, 1, 9, 4, 12, 5, 13);
    t[i + 1] = __builtin_shufflevector(r[i], r[i + 1], 2, 10, 3, 11, 6, 14, 7, 15);
  }
#pragma GCC unroll 2
  for (int i = 0; i < 8; i += 4) {
    u[i] = __builtin_shufflevector(t[i], t[i + 2], 0, 1, 8, 9, 4, 5, 12, 13);
    u[i + 1] = __builtin_shufflevector(t[i], t[i + 2], 2, 3, 10, 11, 6, 7, 14, 15);
    u[i + 2] = __builtin_shufflevector(t[i + 1], t[i + 3], 0, 1, 8, 9, 4, 5, 12, 13);
    u[i + 3] = __builtin_shufflevector(t[i + 1], t[i + 3], 2, 3, 10, 11, 6, 7, 14, 15);
  }
  // u[k] (k < 4) holds columns k | k + 4 of rows 0-3, u[k + 4] the same of rows 4-7.
#pragma GCC unroll 4
  for (int k = 0; k < 4; ++k) {
    *reinterpret_cast<v8u*>(dst + static_cast<std::ptrdiff_t>(k) * ldd) =
        __builtin_shufflevector(u[k], u[k + 4], 0, 1, 2, 3, 8, 9, 10, 11);
    *reinterpret_cast<v8u*>(dst + static_cast<std::ptrdiff_t>(k + 4) * ldd) =
        __builtin_shufflevector(u[k], u[k + 4], 4, 5, 6, 7, 12, 13, 14, 15);
  }
}

}  // namespace

ORBEEZ_CLONES
void transpose(const float* src, int rows, int cols, int lds, float* dst, int ldd) {
  // 8 x 8 tiles keep both sides in cache lines; the sizes here are at most 256 x 64. Full tiles
  // go through registers (the weight gradients transpose ~16 M floats a 64 Ki-sample step: 11 %
  // of a 7-Scenes training step in a profile with the scalar loop); the edges stay scalar.
  for (int r0 = 0; r0 < rows; r0 += 8)
    for (int c0 = 0; c0 < cols; c0 += 8) {
      if (r0 + 8 <= rows && c0 + 8 <= cols) {
        transpose8x8(src + static_cast<std::ptrdiff_t>(r0) * lds + c0, lds, dst + static_cast<std::ptrdiff_t>(c0) * ldd + r0, ldd);
        continue;
      }
      for (int r = r0; r < r0 + 8 && r < rows; ++r)
        for (int c = c0; c < c0 + 8 && c < cols; ++c) dst[c * ldd + r] = src[r * lds + c];
    }
}

ORBEEZ_CLONES
double fma_peak_kernel(long iterations, float* sink) {
  constexpr int kChains = 16;
  vf acc[kChains];
  const vf a = vf{} + 0.999f, b = vf{} + 1e-7f;
#pragma GCC unroll 16
  for (int i = 0; i < kChains; ++i) acc[i] = vf{} + static_cast<float>(i);
  for (long it = 0; it < iterations; ++it) {
#pragma GCC unroll 16
    for (int i = 0; i < kChains; ++i) acc[i] = acc[i] * a + b;
  }
  vf total = vf{};
  for (int i = 0; i < kChains; ++i) total += acc[i];
  for (int l = 0; l < 16; ++l) sink[0] += total[l];
  return 2.0 * 16.0 * kChains * static_cast<double>(iterations);
}

const char* active_isa() {
  __builtin_cpu_init();
  if (__builtin_cpu_supports("x86-64-v4")) return "avx512";
  if (__builtin_cpu_supports("x86-64-v3")) return "avx2";
  return "baseline";
}

}  // namespace orbeez::gpu_cpu::simd
