// The hot loop of the native bundle-adjustment solver (bundle_adjustment.cpp): eliminating the
// points from the normal equations,
//   S = U - sum_p sum_{i,j in p} W_i V_p^-1 W_j^T,
// costs O(m^2) 6x6 block products for a point seen by m keyframes (7-Scenes monocular local BA:
// ~18 observations a point, ~100 free poses). The products are accumulated in a packed,
// block-major upper triangle (each 6x6 block 36 contiguous doubles, so one block is 4.5 cache
// lines where a column-major dense S spreads it over six columns) by a kernel compiled for
// AVX-512 (x86-64-v4), AVX2+FMA (x86-64-v3) and baseline x86-64, picked at load time (GCC
// target_clones): -march=native stays off. Then subtract_packed folds them into the dense S.
#pragma once

#include <cstddef>

namespace orbeez::orb::schur {

constexpr int kBlock = 36;  // doubles in a 6x6 block

// Offset (in doubles) of block (i, j), i <= j, in the packed upper triangle: column j holds
// blocks (0, j) .. (j, j). Blocks are 6x6 row-major.
inline std::size_t packed_offset(int i, int j) {
  return (static_cast<std::size_t>(j) * static_cast<std::size_t>(j + 1) / 2 + static_cast<std::size_t>(i)) * kBlock;
}

// Doubles the packed upper triangle of n x n blocks takes.
inline std::size_t packed_size(int n) { return packed_offset(0, n); }

// One point's contribution: packed(k_u, k_w) += Y_u W_w^T for every ordered pair (u, w) of its
// `count` observations with k_u <= k_w (so a keyframe that sees the point twice gets both cross
// terms in its diagonal block, and every block on or above the diagonal gets what the full sum
// puts there). `slots[u]` is observation u's pose slot (>= 0: fixed poses are left out by the
// caller); `Y` holds count 6x3 column-major blocks Y_u = W_u V^-1 back to back (18 doubles each);
// `W[u]` points to observation u's 6x3 column-major W_u (Eigen's layout).
void accumulate_point(double* packed, int count, const int* slots, const double* Y, const double* const* W);

// dense(6i.., 6j..) -= packed(i, j) for i <= j < n, and the transposed block below the diagonal
// (dense column-major, leading dimension ld >= 6 n; a diagonal block takes its upper triangle for
// both): the reduced camera system, exactly symmetric when the dense one was.
void subtract_packed(const double* packed, int n, double* dense, std::ptrdiff_t ld);

// Solves A x = b for symmetric positive definite A (n x n, column-major, leading dimension ld),
// reading its lower triangle: a blocked right-looking Cholesky A = L L^T (32-column panels; the
// trailing update, n^3 / 3 of the flops, runs on the clones' FMA registers), then the two
// triangular solves. A's lower triangle is overwritten by L and its strict upper triangle is left
// unspecified. Returns false, with x untouched, when a pivot is not positive and finite (A not
// positive definite to working precision), as Eigen's LLT reports NumericalIssue.
bool cholesky_solve(double* A, int n, std::ptrdiff_t ld, const double* b, double* x);

}  // namespace orbeez::orb::schur
