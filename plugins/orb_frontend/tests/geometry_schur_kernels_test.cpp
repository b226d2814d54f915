// The native BA solver's vectorised kernels (src/geometry/schur_kernels.h) against Eigen's
// plain formulas: the packed Schur reduction and the blocked Cholesky solve, in every build (the
// dispatched clone and each instruction set's on its own).
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "schur_kernels.h"

// The per-instruction-set builds (cmake/geometry.cmake: schur_kernels.cpp with
// ORBEEZ_SCHUR_VARIANT_LEVEL), declared here as schur_kernels.h declares the dispatched ones.
#define ORBEEZ_DECLARE_SCHUR_VARIANT(ns)                                                                    \
  namespace orbeez::orb::schur::ns {                                                                        \
  void accumulate_point(double* packed, int count, const int* slots, const double* Y, const double* const* W); \
  void subtract_packed(const double* packed, int n, double* dense, std::ptrdiff_t ld);                      \
  bool cholesky_solve(double* A, int n, std::ptrdiff_t ld, const double* b, double* x);                     \
  }
ORBEEZ_DECLARE_SCHUR_VARIANT(v1)
ORBEEZ_DECLARE_SCHUR_VARIANT(v3)
ORBEEZ_DECLARE_SCHUR_VARIANT(v4)

namespace orbeez::orb {
namespace {

// One build of the kernels: the dispatched one (the clone this CPU picks) or a single
// instruction set's, which runs only where the CPU has it.
struct Kernels {
  const char* name;
  bool runs;
  void (*accumulate_point)(double*, int, const int*, const double*, const double* const*);
  void (*subtract_packed)(const double*, int, double*, std::ptrdiff_t);
  bool (*cholesky_solve)(double*, int, std::ptrdiff_t, const double*, double*);
};

std::vector<Kernels> kernel_builds() {
  __builtin_cpu_init();
  return {{"dispatched", true, schur::accumulate_point, schur::subtract_packed, schur::cholesky_solve},
          {"x86-64 baseline", true, schur::v1::accumulate_point, schur::v1::subtract_packed, schur::v1::cholesky_solve},
          {"x86-64-v3 (AVX2, FMA)", __builtin_cpu_supports("x86-64-v3") != 0, schur::v3::accumulate_point,
           schur::v3::subtract_packed, schur::v3::cholesky_solve},
          {"x86-64-v4 (AVX-512)", __builtin_cpu_supports("x86-64-v4") != 0, schur::v4::accumulate_point,
           schur::v4::subtract_packed, schur::v4::cholesky_solve}};
}

class GeometrySchurKernels : public ::testing::TestWithParam<int> {
 protected:
  void SetUp() override {
    kernels = kernel_builds()[static_cast<std::size_t>(GetParam())];
    if (!kernels.runs) GTEST_SKIP() << "this CPU cannot run the " << kernels.name << " build";
  }
  Kernels kernels{};
};

Eigen::MatrixXd random_matrix(std::mt19937& rng, int rows, int cols) {
  std::normal_distribution<double> normal(0.0, 1.0);
  Eigen::MatrixXd m(rows, cols);
  for (int j = 0; j < cols; ++j)
    for (int i = 0; i < rows; ++i) m(i, j) = normal(rng);
  return m;
}

// S0 - sum over ordered pairs (u, w) of one point's observations of Y_u W_w^T, written as the
// definition (every pair, both triangles), against accumulate_point (only k_u <= k_w, packed)
// folded in by subtract_packed. Slots repeat (a keyframe seeing the point twice) and are unsorted.
TEST_P(GeometrySchurKernels, PackedReductionEqualsTheSumOverPairs) {
  std::mt19937 rng(11);
  const int poses = 7;
  const std::vector<std::vector<int>> points = {{3}, {0, 6}, {5, 2, 2, 4}, {6, 5, 4, 3, 2, 1, 0}, {1, 1}};
  Eigen::MatrixXd S0 = random_matrix(rng, 6 * poses, 6 * poses);
  S0 = (S0 + S0.transpose()).eval();
  Eigen::MatrixXd expected = S0;
  const std::ptrdiff_t ld = 6 * poses + 5;  // a leading dimension larger than the matrix
  std::vector<double> dense(static_cast<std::size_t>(ld * 6 * poses), std::nan(""));
  for (int j = 0; j < 6 * poses; ++j)
    for (int i = 0; i < 6 * poses; ++i) dense[static_cast<std::size_t>(j * ld + i)] = S0(i, j);
  std::vector<double> packed(schur::packed_size(poses), 0.0);
  for (const std::vector<int>& slots : points) {
    std::vector<Eigen::Matrix<double, 6, 3>> W(slots.size()), Y(slots.size());
    std::vector<double> Y_flat;
    std::vector<const double*> W_ptr;
    for (std::size_t u = 0; u < slots.size(); ++u) {
      W[u] = random_matrix(rng, 6, 3);
      Y[u] = random_matrix(rng, 6, 3);
      Y_flat.insert(Y_flat.end(), Y[u].data(), Y[u].data() + 18);
      W_ptr.push_back(W[u].data());
    }
    for (std::size_t u = 0; u < slots.size(); ++u)
      for (std::size_t w = 0; w < slots.size(); ++w)
        if (slots[u] <= slots[w]) expected.block<6, 6>(6 * slots[u], 6 * slots[w]) -= Y[u] * W[w].transpose();
    kernels.accumulate_point(packed.data(), static_cast<int>(slots.size()), slots.data(), Y_flat.data(), W_ptr.data());
  }
  // The definition's full matrix: the upper blocks as reduced, mirrored (a diagonal block by its
  // upper triangle, as subtract_packed documents).
  Eigen::MatrixXd full = expected;
  for (int j = 0; j < 6 * poses; ++j)
    for (int i = j + 1; i < 6 * poses; ++i) full(i, j) = expected(j, i);
  kernels.subtract_packed(packed.data(), poses, dense.data(), ld);
  double worst = 0;
  for (int j = 0; j < 6 * poses; ++j) {
    for (int i = 0; i < 6 * poses; ++i) worst = std::max(worst, std::abs(dense[static_cast<std::size_t>(j * ld + i)] - full(i, j)));
    for (std::ptrdiff_t i = 6 * poses; i < ld; ++i) EXPECT_TRUE(std::isnan(dense[static_cast<std::size_t>(j * ld + i)]));  // padding untouched
  }
  EXPECT_LT(worst, 1e-12 * full.cwiseAbs().maxCoeff());
  for (int j = 0; j < 6 * poses; ++j)
    for (int i = 0; i < 6 * poses; ++i) EXPECT_EQ(dense[static_cast<std::size_t>(j * ld + i)], dense[static_cast<std::size_t>(i * ld + j)]);
}

// The blocked Cholesky against Eigen's LLT: sizes around the 32-column panel and the 4-wide
// vectors, a leading dimension larger than n, L and x to rounding.
TEST_P(GeometrySchurKernels, CholeskySolveEqualsEigensLlt) {
  std::mt19937 rng(12);
  for (const int n : {1, 2, 3, 5, 31, 32, 33, 64, 67, 130, 257}) {
    SCOPED_TRACE(n);
    const Eigen::MatrixXd G = random_matrix(rng, n, n);
    const Eigen::MatrixXd A = G * G.transpose() + n * Eigen::MatrixXd::Identity(n, n);
    const Eigen::VectorXd b = random_matrix(rng, n, 1);
    const std::ptrdiff_t ld = n + 3;
    std::vector<double> storage(static_cast<std::size_t>(ld * n), std::nan(""));
    for (int j = 0; j < n; ++j)
      for (int i = j; i < n; ++i) storage[static_cast<std::size_t>(j * ld + i)] = A(i, j);  // the lower triangle only
    Eigen::VectorXd x(n);
    ASSERT_TRUE(kernels.cholesky_solve(storage.data(), n, ld, b.data(), x.data()));
    const Eigen::LLT<Eigen::MatrixXd> llt(A);
    const Eigen::MatrixXd L = llt.matrixL();
    double l_gap = 0;
    for (int j = 0; j < n; ++j)
      for (int i = j; i < n; ++i) l_gap = std::max(l_gap, std::abs(storage[static_cast<std::size_t>(j * ld + i)] - L(i, j)));
    EXPECT_LT(l_gap, 1e-12 * L.cwiseAbs().maxCoeff());
    const Eigen::VectorXd x_eigen = llt.solve(b);
    EXPECT_LT((x - x_eigen).norm(), 1e-12 * x_eigen.norm());
    EXPECT_LT((A * x - b).norm(), 1e-12 * b.norm() * A.norm());
  }
}

// Not positive definite (a negative eigenvalue past the first panel, or a NaN): refused, x kept.
TEST_P(GeometrySchurKernels, CholeskySolveRefusesIndefiniteAndNonFiniteMatrices) {
  std::mt19937 rng(13);
  const int n = 70;
  const Eigen::MatrixXd Q = random_matrix(rng, n, n).householderQr().householderQ();
  Eigen::VectorXd eigenvalues = Eigen::VectorXd::Constant(n, 2.0);
  eigenvalues(n - 1) = -1.0;
  const Eigen::MatrixXd indefinite = Q * eigenvalues.asDiagonal() * Q.transpose();
  Eigen::MatrixXd with_nan = Eigen::MatrixXd::Identity(n, n);
  with_nan(50, 40) = with_nan(40, 50) = std::numeric_limits<double>::quiet_NaN();
  const Eigen::VectorXd b = Eigen::VectorXd::Ones(n);
  for (const Eigen::MatrixXd& A : {indefinite, with_nan}) {
    Eigen::MatrixXd work = A;
    Eigen::VectorXd x = Eigen::VectorXd::Constant(n, 7.0);
    EXPECT_FALSE(kernels.cholesky_solve(work.data(), n, n, b.data(), x.data()));
    EXPECT_EQ(x, Eigen::VectorXd::Constant(n, 7.0));
  }
}

std::string build_name(const ::testing::TestParamInfo<int>& info) {
  static const char* const names[] = {"dispatched", "baseline", "x86_64_v3", "x86_64_v4"};
  return names[info.param];
}

INSTANTIATE_TEST_SUITE_P(Builds, GeometrySchurKernels, ::testing::Range(0, 4), build_name);

}  // namespace
}  // namespace orbeez::orb
