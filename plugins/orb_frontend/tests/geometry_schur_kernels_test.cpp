// The native BA solver's vectorised kernels (src/geometry/schur_kernels.h) against Eigen's
// plain formulas: the packed Schur reduction and the blocked Cholesky solve.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "schur_kernels.h"

namespace orbeez::orb {
namespace {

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
TEST(GeometrySchurKernels, PackedReductionEqualsTheSumOverPairs) {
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
    schur::accumulate_point(packed.data(), static_cast<int>(slots.size()), slots.data(), Y_flat.data(), W_ptr.data());
  }
  // The definition's full matrix: the upper blocks as reduced, mirrored (a diagonal block by its
  // upper triangle, as subtract_packed documents).
  Eigen::MatrixXd full = expected;
  for (int j = 0; j < 6 * poses; ++j)
    for (int i = j + 1; i < 6 * poses; ++i) full(i, j) = expected(j, i);
  schur::subtract_packed(packed.data(), poses, dense.data(), ld);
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
TEST(GeometrySchurKernels, CholeskySolveEqualsEigensLlt) {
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
    ASSERT_TRUE(schur::cholesky_solve(storage.data(), n, ld, b.data(), x.data()));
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
TEST(GeometrySchurKernels, CholeskySolveRefusesIndefiniteAndNonFiniteMatrices) {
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
    EXPECT_FALSE(schur::cholesky_solve(work.data(), n, n, b.data(), x.data()));
    EXPECT_EQ(x, Eigen::VectorXd::Constant(n, 7.0));
  }
}

}  // namespace
}  // namespace orbeez::orb
