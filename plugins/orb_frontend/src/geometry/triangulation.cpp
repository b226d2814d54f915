// Linear two-view triangulation (Hartley & Zisserman Sec. 12.2), as ORB-SLAM2's Triangulate.
#include <Eigen/SVD>
#include <cmath>

#include "orb_geometry.h"

namespace orbeez::orb {

Eigen::Matrix<double, 3, 4> projection_matrix(const PinholeK& K, const sdk::SE3& T_cam_world) {
  Eigen::Matrix3d K_matrix;
  K_matrix << K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1;
  Eigen::Matrix<double, 3, 4> Rt;
  Rt.leftCols<3>() = T_cam_world.rotation_matrix();
  Rt.col(3) = T_cam_world.translation();
  return K_matrix * Rt;
}

bool triangulate_dlt(const Eigen::Matrix<double, 3, 4>& P1, const Eigen::Matrix<double, 3, 4>& P2,
                     const Eigen::Vector2d& pixel1, const Eigen::Vector2d& pixel2,
                     Eigen::Vector3d& point_world) {
  // x ~ P X gives two independent rows of x cross (P X) = 0 per view; the homogeneous X is the
  // right singular vector of the smallest singular value of the stacked 4x4 system.
  Eigen::Matrix4d A;
  A.row(0) = pixel1.x() * P1.row(2) - P1.row(0);
  A.row(1) = pixel1.y() * P1.row(2) - P1.row(1);
  A.row(2) = pixel2.x() * P2.row(2) - P2.row(0);
  A.row(3) = pixel2.y() * P2.row(2) - P2.row(1);
  if (!A.allFinite()) return false;
  // Row scaling does not change the solution but balances the pixel-sized rows.
  for (int r = 0; r < 4; ++r) {
    const double n = A.row(r).norm();
    if (n > 0) A.row(r) /= n;
  }
  const Eigen::JacobiSVD<Eigen::Matrix4d> svd(A, Eigen::ComputeFullV);
  const Eigen::Vector4d X = svd.matrixV().col(3);
  // |X| = 1, so w ~ 1 / distance: a point beyond ~1e10 units (a ray pair that does not meet in
  // front of anything finite) is refused rather than divided into infinity.
  if (!(std::abs(X(3)) > 1e-10)) return false;
  point_world = X.head<3>() / X(3);
  return point_world.allFinite();
}

}  // namespace orbeez::orb
