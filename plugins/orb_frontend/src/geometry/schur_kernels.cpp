#include "schur_kernels.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

// Compiled with -ffp-contract=fast (plugins/orb_frontend/CMakeLists.txt): the AVX2 and AVX-512
// clones' products are FMAs, the baseline clone's are not, so the last bits of a BA differ between
// hosts with and without AVX2 (one host repeats itself exactly). GCC on x86-64 only; elsewhere
// one plain build.
// ORBEEZ_SCHUR_VARIANT_LEVEL (1, 3 or 4; the kernel tests only) builds one instruction set's
// variant instead, in namespace schur::v1 / v3 / v4, so the tests run every clone's code, not only
// the one this CPU picks (target attributes, not -march: the header's inline functions stay
// baseline in every object).
#if defined(ORBEEZ_SCHUR_VARIANT_LEVEL)
#if ORBEEZ_SCHUR_VARIANT_LEVEL == 4
#define ORBEEZ_SCHUR_CLONES __attribute__((target("arch=x86-64-v4")))
#define ORBEEZ_SCHUR_NAMESPACE schur::v4
#elif ORBEEZ_SCHUR_VARIANT_LEVEL == 3
#define ORBEEZ_SCHUR_CLONES __attribute__((target("arch=x86-64-v3")))
#define ORBEEZ_SCHUR_NAMESPACE schur::v3
#else
#define ORBEEZ_SCHUR_CLONES
#define ORBEEZ_SCHUR_NAMESPACE schur::v1
#endif
#elif defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define ORBEEZ_SCHUR_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#define ORBEEZ_SCHUR_NAMESPACE schur
#else
#define ORBEEZ_SCHUR_CLONES
#define ORBEEZ_SCHUR_NAMESPACE schur
#endif

namespace orbeez::orb::ORBEEZ_SCHUR_NAMESPACE {
namespace {

// GCC vector types: each clone lowers them to its own registers (a zmm / ymm half, two xmm).
// Kept out of function signatures (their ABI differs between the clones).
typedef double Double8 __attribute__((vector_size(64)));
typedef double Double4 __attribute__((vector_size(32)));
typedef double Double2 __attribute__((vector_size(16)));

}  // namespace

// R(r, c) += sum_k Y(r, k) W(c, k) for each pair: R 6x6 row-major, Y and W 6x3 column-major, so
// W's column k is a row of six consecutive doubles and each row of R is a 4 + 2 vector update.
ORBEEZ_SCHUR_CLONES void accumulate_point(double* packed, int count, const int* slots, const double* Y,
                                          const double* const* W) {
  for (int w = 0; w < count; ++w) {
    const int kw = slots[w];
    const double* Ww = W[w];
    Double4 w0, w1, w2;
    Double2 v0, v1, v2;
    std::memcpy(&w0, Ww, sizeof w0);
    std::memcpy(&w1, Ww + 6, sizeof w1);
    std::memcpy(&w2, Ww + 12, sizeof w2);
    std::memcpy(&v0, Ww + 4, sizeof v0);
    std::memcpy(&v1, Ww + 10, sizeof v1);
    std::memcpy(&v2, Ww + 16, sizeof v2);
    for (int u = 0; u < count; ++u) {
      const int ku = slots[u];
      if (kw < ku) continue;
      const double* Yu = Y + static_cast<std::ptrdiff_t>(u) * 18;
      double* R = packed + packed_offset(ku, kw);
      for (int r = 0; r < 6; ++r, R += 6) {
        const double y0 = Yu[r], y1 = Yu[6 + r], y2 = Yu[12 + r];
        Double4 head;
        Double2 tail;
        std::memcpy(&head, R, sizeof head);
        std::memcpy(&tail, R + 4, sizeof tail);
        head += y0 * w0 + y1 * w1 + y2 * w2;
        tail += y0 * v0 + y1 * v1 + y2 * v2;
        std::memcpy(R, &head, sizeof head);
        std::memcpy(R + 4, &tail, sizeof tail);
      }
    }
  }
}

ORBEEZ_SCHUR_CLONES void subtract_packed(const double* packed, int n, double* dense, std::ptrdiff_t ld) {
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i <= j; ++i) {
      const double* R = packed + packed_offset(i, j);
      double* upper = dense + static_cast<std::ptrdiff_t>(6 * j) * ld + 6 * i;  // column 6j, row 6i
      if (i == j) {
        // A diagonal block is symmetric up to rounding: both triangles take its upper one, so
        // the dense S is exactly symmetric (the LLT reads the lower triangle).
        for (int c = 0; c < 6; ++c)
          for (int r = 0; r < 6; ++r) upper[c * ld + r] -= r <= c ? R[r * 6 + c] : R[c * 6 + r];
        continue;
      }
      for (int c = 0; c < 6; ++c)
        for (int r = 0; r < 6; ++r) upper[c * ld + r] -= R[r * 6 + c];
      double* lower = dense + static_cast<std::ptrdiff_t>(6 * i) * ld + 6 * j;  // column 6i, row 6j
      for (int c = 0; c < 6; ++c)
        for (int r = 0; r < 6; ++r) lower[c * ld + r] -= R[c * 6 + r];
    }
  }
}

namespace {

constexpr int kPanel = 32;

// A(i, j) of a column-major matrix.
inline double& at(double* A, std::ptrdiff_t ld, int i, int j) { return A[static_cast<std::ptrdiff_t>(j) * ld + i]; }

// Unblocked Cholesky of the kb x kb diagonal block at D (left-looking, scalar: kb^3 / 3 flops).
bool factor_diagonal(double* D, std::ptrdiff_t ld, int kb) {
  for (int j = 0; j < kb; ++j) {
    double d = at(D, ld, j, j);
    for (int p = 0; p < j; ++p) d -= at(D, ld, j, p) * at(D, ld, j, p);
    if (!(d > 0.0) || !std::isfinite(d)) return false;
    const double l = std::sqrt(d);
    at(D, ld, j, j) = l;
    for (int i = j + 1; i < kb; ++i) {
      double v = at(D, ld, i, j);
      for (int p = 0; p < j; ++p) v -= at(D, ld, i, p) * at(D, ld, j, p);
      at(D, ld, i, j) = v / l;
    }
  }
  return true;
}

// The panel below a factored diagonal block: P = P L_kk^-T, column by column (rows contiguous).
ORBEEZ_SCHUR_CLONES void panel_solve(double* P, std::ptrdiff_t ld, int rows, const double* D, int kb) {
  for (int j = 0; j < kb; ++j) {
    double* pj = P + static_cast<std::ptrdiff_t>(j) * ld;
    for (int p = 0; p < j; ++p) {
      const double l = D[static_cast<std::ptrdiff_t>(p) * ld + j];  // L_kk(j, p)
      const double* pp = P + static_cast<std::ptrdiff_t>(p) * ld;
      for (int i = 0; i < rows; ++i) pj[i] -= l * pp[i];
    }
    const double inverse = 1.0 / D[static_cast<std::ptrdiff_t>(j) * ld + j];
    for (int i = 0; i < rows; ++i) pj[i] *= inverse;
  }
}

// Rows i .. i + lanes - 1 of the four columns at c0 (c0 + ld, ..): c -= P(rows, :) P(j .. j+3, :)^T.
// V is the vector type of `lanes` doubles; inlined into each clone, so V is that clone's registers.
template <typename V>
__attribute__((always_inline)) inline void update_four_columns(double* c0, std::ptrdiff_t ld, int i, int j,
                                                               const double* P, int kb) {
  V a[4];
  for (int c = 0; c < 4; ++c) std::memcpy(&a[c], c0 + c * ld + i, sizeof(V));
  for (int p = 0; p < kb; ++p) {
    const double* pp = P + static_cast<std::ptrdiff_t>(p) * ld;
    V v;
    std::memcpy(&v, pp + i, sizeof v);
    for (int c = 0; c < 4; ++c) a[c] -= v * pp[j + c];
  }
  for (int c = 0; c < 4; ++c) std::memcpy(c0 + c * ld + i, &a[c], sizeof(V));
}

// Trailing update T -= P P^T on and below the diagonal of the m x m block T (P: m x kb, both in
// A's storage). Four columns of T at a time; rows in vectors of 8 (one zmm in the AVX-512 clone,
// two ymm in the AVX2 one), then 4, from the block's first column (the few entries above the
// diagonal in a 4-column block are updated too: they are in the strict upper triangle, which the
// factorization never reads).
ORBEEZ_SCHUR_CLONES void trailing_update(double* T, std::ptrdiff_t ld, int m, const double* P, int kb) {
  int j = 0;
  for (; j + 4 <= m; j += 4) {
    double* c0 = T + static_cast<std::ptrdiff_t>(j) * ld;
    int i = j;
    for (; i + 8 <= m; i += 8) update_four_columns<Double8>(c0, ld, i, j, P, kb);
    for (; i + 4 <= m; i += 4) update_four_columns<Double4>(c0, ld, i, j, P, kb);
    for (; i < m; ++i) {
      for (int c = 0; c < 4; ++c) {
        double v = c0[static_cast<std::ptrdiff_t>(c) * ld + i];
        for (int p = 0; p < kb; ++p) {
          const double* pp = P + static_cast<std::ptrdiff_t>(p) * ld;
          v -= pp[i] * pp[j + c];
        }
        c0[static_cast<std::ptrdiff_t>(c) * ld + i] = v;
      }
    }
  }
  for (; j < m; ++j) {
    double* cj = T + static_cast<std::ptrdiff_t>(j) * ld;
    for (int p = 0; p < kb; ++p) {
      const double* pp = P + static_cast<std::ptrdiff_t>(p) * ld;
      const double l = pp[j];
      for (int i = j; i < m; ++i) cj[i] -= pp[i] * l;
    }
  }
}

}  // namespace

bool cholesky_solve(double* A, int n, std::ptrdiff_t ld, const double* b, double* x) {
  for (int k = 0; k < n; k += kPanel) {
    const int kb = std::min(kPanel, n - k), rest = n - k - kb;
    double* D = A + static_cast<std::ptrdiff_t>(k) * ld + k;
    if (!factor_diagonal(D, ld, kb)) return false;
    if (rest == 0) break;
    double* P = D + kb;  // rows k + kb .., columns k .. k + kb - 1
    panel_solve(P, ld, rest, D, kb);
    trailing_update(P + static_cast<std::ptrdiff_t>(kb) * ld, ld, rest, P, kb);
  }
  // L y = b, then L^T x = y.
  std::vector<double> y(b, b + n);
  for (int j = 0; j < n; ++j) {
    y[static_cast<std::size_t>(j)] /= at(A, ld, j, j);
    const double v = y[static_cast<std::size_t>(j)];
    const double* column = A + static_cast<std::ptrdiff_t>(j) * ld;
    for (int i = j + 1; i < n; ++i) y[static_cast<std::size_t>(i)] -= column[i] * v;
  }
  for (int j = n - 1; j >= 0; --j) {
    const double* column = A + static_cast<std::ptrdiff_t>(j) * ld;
    double v = y[static_cast<std::size_t>(j)];
    for (int i = j + 1; i < n; ++i) v -= column[i] * y[static_cast<std::size_t>(i)];
    y[static_cast<std::size_t>(j)] = v / column[j];
  }
  std::copy(y.begin(), y.end(), x);
  return true;
}

}  // namespace orbeez::orb::ORBEEZ_SCHUR_NAMESPACE
