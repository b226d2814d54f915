#include "schur_kernels.h"

#include <cstring>

// Compiled with -ffp-contract=fast (cmake/geometry.cmake): the clones' products are FMAs.
#define ORBEEZ_SCHUR_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))

namespace orbeez::orb::schur {
namespace {

// GCC vector types: each clone lowers them to its own registers (a zmm / ymm half, two xmm).
// Kept out of function signatures (their ABI differs between the clones).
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

}  // namespace orbeez::orb::schur
