// SE3 against ground truth: exp/log inverse of each other over the whole angle range, group
// identities, and exp's derivative against the Lie algebra generators (finite differences).
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "orbeez/sdk/geometry.h"

namespace orbeez {
namespace {

using sdk::SE3;
using Twist = Eigen::Matrix<double, 6, 1>;
constexpr double kPi = 3.14159265358979323846;

Eigen::Matrix3d hat(const Eigen::Vector3d& w) {
  Eigen::Matrix3d m;
  m << 0, -w.z(), w.y(), w.z(), 0, -w.x(), -w.y(), w.x(), 0;
  return m;
}

// 4x4 matrix of a twist (rho, phi): [phi^ rho; 0 0].
Eigen::Matrix4d twist_hat(const Twist& xi) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Zero();
  m.topLeftCorner<3, 3>() = hat(xi.tail<3>());
  m.topRightCorner<3, 1>() = xi.head<3>();
  return m;
}

// Twists with rotation angles spread over [0, pi): generic, tiny (where the closed forms cancel)
// and just below pi (where the log's axis comes from a nearly zero quaternion w).
std::vector<Twist> sample_twists() {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> uni(-1.0, 1.0);
  auto random_axis = [&] {
    Eigen::Vector3d a(uni(rng), uni(rng), uni(rng));
    return Eigen::Vector3d(a.normalized());
  };
  std::vector<double> angles = {0.0, 1e-15, 1e-12, 1e-10, 3e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 0.1,
                                1.0, 2.0, 3.0, kPi - 1e-3, kPi - 1e-6, kPi - 1e-9};
  std::uniform_real_distribution<double> angle(0.0, kPi);
  for (int i = 0; i < 40; ++i) angles.push_back(angle(rng));
  std::vector<Twist> twists;
  for (double theta : angles) {
    Twist xi;
    xi.head<3>() = 2.0 * Eigen::Vector3d(uni(rng), uni(rng), uni(rng));
    xi.tail<3>() = theta * random_axis();
    twists.push_back(xi);
  }
  return twists;
}

SE3 random_pose(std::mt19937& rng) {
  std::uniform_real_distribution<double> uni(-1.0, 1.0);
  const Eigen::Quaterniond q(Eigen::Vector4d(uni(rng), uni(rng), uni(rng), uni(rng)).normalized());
  return SE3(q, Eigen::Vector3d(3 * uni(rng), 3 * uni(rng), 3 * uni(rng)));
}

TEST(SE3, LogInvertsExpOverTheWholeAngleRange) {
  for (const Twist& xi : sample_twists()) {
    const Twist back = SE3::exp(xi).log();
    EXPECT_LT((back - xi).norm(), 1e-9 * (1.0 + xi.norm()))
        << "angle " << xi.tail<3>().norm() << "\n xi   " << xi.transpose() << "\n back " << back.transpose();
  }
}

TEST(SE3, ExpMatchesTheMatrixExponentialSeries) {
  // Ground truth independent of the closed forms: the power series of the 4x4 twist matrix,
  // summed with scaling and squaring so it converges quickly for any angle.
  for (const Twist& xi : sample_twists()) {
    const int squarings = 8;
    const Eigen::Matrix4d A = twist_hat(xi) / std::pow(2.0, squarings);
    Eigen::Matrix4d term = Eigen::Matrix4d::Identity(), sum = Eigen::Matrix4d::Identity();
    for (int k = 1; k < 20; ++k) {
      term = term * A / k;
      sum += term;
    }
    for (int i = 0; i < squarings; ++i) sum = sum * sum;
    EXPECT_LT((SE3::exp(xi).matrix() - sum).norm(), 1e-11) << "angle " << xi.tail<3>().norm();
  }
}

TEST(SE3, SmallRotationKeepsFirstOrderTranslationCoupling) {
  // t = V rho with V = I + phi^/2 + O(phi^2). At |phi| = 1e-8 the half-angle term is 1e-8 * |rho|,
  // far above double precision, so it must survive (the naive (1 - cos t) / t^2 yields 0 here).
  const Eigen::Vector3d rho(1.0, 2.0, 3.0), phi(1e-8, -2e-8, 0.5e-8);
  Twist xi;
  xi << rho, phi;
  const Eigen::Vector3d expected = rho + 0.5 * phi.cross(rho) + phi.cross(phi.cross(rho)) / 6.0;
  EXPECT_LT((SE3::exp(xi).translation() - expected).norm(), 1e-15);
}

TEST(SE3, ExpInvertsLog) {
  std::mt19937 rng(11);
  for (int i = 0; i < 200; ++i) {
    const SE3 T = random_pose(rng);
    EXPECT_LT((SE3::exp(T.log()).matrix() - T.matrix()).norm(), 1e-12);
  }
  // Rotation by exactly pi: the log picks one of the two axes; either must map back to T.
  const SE3 half_turn(Eigen::Quaterniond(Eigen::AngleAxisd(kPi, Eigen::Vector3d(1, 2, 2) / 3.0)),
                      Eigen::Vector3d(0.3, -1, 2));
  const Twist xi = half_turn.log();
  EXPECT_NEAR(xi.tail<3>().norm(), kPi, 1e-12);
  EXPECT_LT((SE3::exp(xi).matrix() - half_turn.matrix()).norm(), 1e-12);
}

TEST(SE3, GroupIdentities) {
  std::mt19937 rng(3);
  const Eigen::Vector3d p(0.4, -1.5, 2.5);
  for (int i = 0; i < 100; ++i) {
    const SE3 A = random_pose(rng), B = random_pose(rng), C = random_pose(rng);
    EXPECT_LT(((A * B).matrix() - A.matrix() * B.matrix()).norm(), 1e-12);
    EXPECT_LT((((A * B) * C).matrix() - (A * (B * C)).matrix()).norm(), 1e-12);
    EXPECT_LT(((A * B) * p - A * (B * p)).norm(), 1e-12);
    EXPECT_LT((A.inverse().matrix() - A.matrix().inverse()).norm(), 1e-12);
    EXPECT_LT(((A * A.inverse()).matrix() - Eigen::Matrix4d::Identity()).norm(), 1e-12);
    EXPECT_LT(((A * B).inverse().matrix() - (B.inverse() * A.inverse()).matrix()).norm(), 1e-12);
    EXPECT_LT((A.inverse() * (A * p) - p).norm(), 1e-12);
    // The point map agrees with the homogeneous matrix.
    EXPECT_LT((A * p - (A.matrix() * p.homogeneous()).head<3>()).norm(), 1e-12);
  }
  EXPECT_EQ(SE3::identity().matrix(), Eigen::Matrix4d::Identity());
}

TEST(SE3, TransformNamingConvention) {
  // T_world_cam maps camera coordinates into the world: a camera at (1, 2, 3) looking along world
  // +x (its z axis) sees a point 5 m ahead at world (6, 2, 3).
  Eigen::Matrix3d R_world_cam;
  R_world_cam.col(0) = Eigen::Vector3d(0, -1, 0);  // camera x (right)
  R_world_cam.col(1) = Eigen::Vector3d(0, 0, -1);  // camera y (down)
  R_world_cam.col(2) = Eigen::Vector3d(1, 0, 0);   // camera z (forward)
  const SE3 T_world_cam(R_world_cam, Eigen::Vector3d(1, 2, 3));
  EXPECT_LT((T_world_cam * Eigen::Vector3d(0, 0, 5) - Eigen::Vector3d(6, 2, 3)).norm(), 1e-12);
  EXPECT_LT((T_world_cam.inverse() * Eigen::Vector3d(6, 2, 3) - Eigen::Vector3d(0, 0, 5)).norm(), 1e-12);
}

TEST(SE3, FromMatrixRoundTrip) {
  std::mt19937 rng(5);
  for (int i = 0; i < 50; ++i) {
    const SE3 T = random_pose(rng);
    EXPECT_LT((SE3::from_matrix(T.matrix()).matrix() - T.matrix()).norm(), 1e-12);
  }
  // A hand-written 90 degree turn about z plus a translation.
  Eigen::Matrix4d M;
  M << 0, -1, 0, 1,
       1, 0, 0, 2,
       0, 0, 1, 3,
       0, 0, 0, 1;
  const SE3 T = SE3::from_matrix(M);
  EXPECT_LT((T * Eigen::Vector3d(1, 0, 0) - Eigen::Vector3d(1, 3, 3)).norm(), 1e-12);
  EXPECT_NEAR(sdk::rotation_angle(T.rotation()), kPi / 2, 1e-12);
}

TEST(SE3, ExpDerivativeAtZeroIsTheGenerator) {
  // d/de exp(e * e_i) at e = 0 is the i-th generator: translation generators for i < 3 (rho
  // first), rotation generators hat(e_{i-3}) for i >= 3.
  const double h = 1e-6;
  for (int i = 0; i < 6; ++i) {
    const Twist e = Twist::Unit(i);
    const Eigen::Matrix4d numeric = (SE3::exp(h * e).matrix() - SE3::exp(-h * e).matrix()) / (2 * h);
    EXPECT_LT((numeric - twist_hat(e)).norm(), 1e-9) << "generator " << i << "\n" << numeric;
  }
}

TEST(SE3, ExpIsAOneParameterSubgroup) {
  // d/ds exp(s xi) = xi^ exp(s xi) everywhere, not only at 0; checks the closed forms at
  // generic angles, including the translation part (V).
  std::mt19937 rng(9);
  std::uniform_real_distribution<double> uni(-1.0, 1.0);
  const double h = 1e-6;
  for (int i = 0; i < 30; ++i) {
    Twist xi;
    for (int k = 0; k < 6; ++k) xi[k] = uni(rng);
    const double s = 1.5 * (uni(rng) + 1.0);
    const Eigen::Matrix4d numeric =
        (SE3::exp((s + h) * xi).matrix() - SE3::exp((s - h) * xi).matrix()) / (2 * h);
    EXPECT_LT((numeric - twist_hat(xi) * SE3::exp(s * xi).matrix()).norm(), 1e-8);
  }
}

TEST(SE3, RotationAngleIsPreciseForSmallAndLargeAngles) {
  for (double theta : {1e-9, 1e-7, 1e-4, 0.5, 3.0, kPi}) {
    const Eigen::Quaterniond q(Eigen::AngleAxisd(theta, Eigen::Vector3d(0, 0.6, 0.8)));
    EXPECT_NEAR(sdk::rotation_angle(q), theta, 1e-12 * (1 + theta)) << theta;
    // q and -q are the same rotation.
    EXPECT_NEAR(sdk::rotation_angle(Eigen::Quaterniond(-q.coeffs())), theta, 1e-12 * (1 + theta));
  }
}

}  // namespace
}  // namespace orbeez
