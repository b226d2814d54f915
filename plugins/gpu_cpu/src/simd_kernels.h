// The vectorised inner kernels of the field: one small dense matrix product (every MLP layer,
// forward, input gradient and weight gradient, is this product on a block of samples stored
// structure-of-arrays), ReLU helpers and transposes. Each is compiled for AVX-512 (x86-64-v4),
// AVX2+FMA (x86-64-v3) and baseline x86-64, and the loader picks the best the CPU runs
// (GCC target_clones, resolved once through an ifunc): -march=native stays off.
#pragma once

#include <cstddef>

namespace orbeez::gpu_cpu::simd {

// Samples per block: activations of one block are [features x kBlock] row-major, so a layer
// is a [out x in] x [in x kBlock] product with the sample index contiguous (16 per zmm).
constexpr int kBlock = 256;

// C[M x N] = (accumulate ? C : 0) + A * B with A[m][p] = A[m * lda + p] and B[p][n] =
// B[p * ldb + n]. N must be a multiple of 16; B and C rows are read with unaligned vector loads.
void gemm(int M, int N, int P, const float* A, int lda, const float* B, int ldb, float* C, int ldc,
          bool accumulate);

// x = max(x, 0) over n floats.
void relu_inplace(float* x, std::size_t n);
// grad *= (activation > 0) over n floats: the ReLU's derivative, from its output.
void relu_mask(float* grad, const float* activation, std::size_t n);
// dst[c * ldd + r] = src[r * lds + c] for r < rows, c < cols.
void transpose(const float* src, int rows, int cols, int lds, float* dst, int ldd);

// Peak of this core: `iterations` rounds of 16 independent vector FMAs (enough chains to cover
// the FMA latency on every pipe); returns the FLOPs done (2 per lane per FMA) so the caller
// can time it.
double fma_peak_kernel(long iterations, float* sink);

// Which clone the loader picked: "avx512", "avx2" or "baseline".
const char* active_isa();

}  // namespace orbeez::gpu_cpu::simd
