// Umeyama least-squares alignment of point sets and application of a Sim3 to trajectories.
#include <stdexcept>
#include <string>

#include <Eigen/Dense>

#include "orbeez/framework/evaluation.h"

namespace orbeez {

Sim3 umeyama_alignment(const std::vector<Eigen::Vector3d>& src, const std::vector<Eigen::Vector3d>& dst,
                       bool with_scale) {
  if (src.size() != dst.size()) {
    throw std::invalid_argument("umeyama_alignment: " + std::to_string(src.size()) + " source points but " +
                                std::to_string(dst.size()) + " destination points; they must correspond");
  }
  const std::size_t n = src.size();
  if (n < 3) {
    throw std::invalid_argument("umeyama_alignment: needs at least 3 corresponding points, got " +
                                std::to_string(n));
  }

  // Means (Umeyama Eq. 34, 35).
  Eigen::Vector3d mean_src = Eigen::Vector3d::Zero();
  Eigen::Vector3d mean_dst = Eigen::Vector3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    mean_src += src[i];
    mean_dst += dst[i];
  }
  mean_src /= static_cast<double>(n);
  mean_dst /= static_cast<double>(n);

  // Variance of the source (Eq. 36) and cross-covariance Sigma_xy = 1/n sum (y - mu_y)(x - mu_x)^T
  // (Eq. 38), with x = src and y = dst so that dst ~ c R src + t.
  double var_src = 0.0;
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
  Eigen::Matrix3d src_scatter = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < n; ++i) {
    const Eigen::Vector3d a = src[i] - mean_src;
    const Eigen::Vector3d b = dst[i] - mean_dst;
    var_src += a.squaredNorm();
    covariance += b * a.transpose();
    src_scatter += a * a.transpose();
  }
  var_src /= static_cast<double>(n);
  covariance /= static_cast<double>(n);

  // The rotation is only determined when the source spans at least a plane: with collinear (or
  // coincident) points any rotation about the line fits equally well.
  const Eigen::Vector3d spread =
      Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(src_scatter / static_cast<double>(n)).eigenvalues();
  const double largest = spread(2);
  if (!(largest > 0.0) || spread(1) <= 1e-12 * largest) {
    throw std::invalid_argument(
        "umeyama_alignment: the " + std::to_string(n) +
        " source points are collinear or coincident, so the rotation is undetermined");
  }

  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(covariance, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Matrix3d& U = svd.matrixU();
  const Eigen::Matrix3d& V = svd.matrixV();
  const Eigen::Vector3d D = svd.singularValues();

  // S = diag(1, 1, -1) when the best orthogonal matrix would be a reflection (Eq. 39, and Eq. 43
  // for rank-deficient Sigma_xy, where det(U) det(V) decides instead of det(Sigma_xy)).
  Eigen::Vector3d S = Eigen::Vector3d::Ones();
  if (U.determinant() * V.determinant() < 0.0) S(2) = -1.0;

  Sim3 result;
  result.R = U * S.asDiagonal() * V.transpose();               // Eq. 40
  result.scale = with_scale ? D.dot(S) / var_src : 1.0;        // Eq. 42: c = tr(DS) / sigma_x^2
  result.t = mean_dst - result.scale * (result.R * mean_src);  // Eq. 41
  return result;
}

Trajectory transform_trajectory(const Trajectory& trajectory, const Sim3& s) {
  // T_newworld_cam = S * T_world_cam: the camera centre moves with the full similarity, the
  // orientation only with R (a camera's rotation has no scale).
  const Eigen::Quaterniond q_align(s.R);
  Trajectory out;
  out.reserve(trajectory.size());
  for (const StampedPose& pose : trajectory) {
    StampedPose moved;
    moved.timestamp = pose.timestamp;
    moved.T_world_cam =
        sdk::SE3(q_align * pose.T_world_cam.rotation(), s.apply(pose.T_world_cam.translation()));
    out.push_back(moved);
  }
  return out;
}

}  // namespace orbeez
