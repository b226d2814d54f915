// Dense depth alignment (point-to-plane ICP, projective association) and the relative-pose
// residual that carries its result into bundle adjustment (orb_geometry.h).
#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "orb_geometry.h"

namespace orbeez::orb {

void fill_points_and_normals(AlignmentDepth& out) {
  const std::size_t n = static_cast<std::size_t>(out.width) * static_cast<std::size_t>(out.height);
  out.valid = 0;
  out.points.assign(n, Eigen::Vector3f::Zero());
  out.normals.assign(n, Eigen::Vector3f::Zero());
  for (int y = 0; y < out.height; ++y) {
    for (int x = 0; x < out.width; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * out.width + x;
      const double d = out.depth[i];
      if (!(d > 0)) continue;
      out.points[i] = Eigen::Vector3f(static_cast<float>((x - out.K.cx) / out.K.fx * d),
                                      static_cast<float>((y - out.K.cy) / out.K.fy * d), static_cast<float>(d));
    }
  }
  // Normals from central differences; a neighbour across a depth jump (> 5 % of the depth) leaves
  // the pixel without one.
  for (int y = 1; y + 1 < out.height; ++y) {
    for (int x = 1; x + 1 < out.width; ++x) {
      const std::size_t i = static_cast<std::size_t>(y) * out.width + x;
      const float d = out.depth[i];
      if (!(d > 0)) continue;
      const std::size_t l = i - 1, r = i + 1, u = i - out.width, b = i + out.width;
      bool ok = true;
      for (std::size_t j : {l, r, u, b}) ok = ok && out.depth[j] > 0 && std::abs(out.depth[j] - d) < 0.05f * d;
      if (!ok) continue;
      Eigen::Vector3f normal = (out.points[r] - out.points[l]).cross(out.points[b] - out.points[u]);
      const float norm = normal.norm();
      if (!(norm > 1e-12f)) continue;
      normal /= norm;
      if (normal.dot(out.points[i]) > 0) normal = -normal;
      out.normals[i] = normal;
      ++out.valid;
    }
  }
}

AlignmentDepth make_alignment_depth(const float* depth, int width, int height, std::size_t row_stride,
                                    const PinholeK& K, int factor, double max_depth) {
  AlignmentDepth out;
  if (depth == nullptr || width <= 0 || height <= 0 || factor < 1 || !(K.fx > 0) || !(K.fy > 0)) return out;
  out.width = width / factor;
  out.height = height / factor;
  if (out.width < 3 || out.height < 3) return AlignmentDepth{};
  // Intrinsics of the reduced image in the pixel-centre convention: u' + 0.5 = (u + 0.5) / factor.
  const double f = static_cast<double>(factor);
  out.K.fx = K.fx / f;
  out.K.fy = K.fy / f;
  out.K.cx = (K.cx + 0.5) / f - 0.5;
  out.K.cy = (K.cy + 0.5) / f - 0.5;
  const std::size_t n = static_cast<std::size_t>(out.width) * static_cast<std::size_t>(out.height);
  out.depth.assign(n, 0.f);
  for (int y = 0; y < out.height; ++y) {
    for (int x = 0; x < out.width; ++x) {
      double sum = 0, lo = 1e30, hi = 0;
      int count = 0;
      for (int by = 0; by < factor; ++by) {
        const float* row = depth + static_cast<std::size_t>(y * factor + by) * row_stride;
        for (int bx = 0; bx < factor; ++bx) {
          const double d = row[x * factor + bx];
          if (!(d > 0) || !std::isfinite(d) || (max_depth > 0 && d > max_depth)) continue;
          sum += d;
          lo = std::min(lo, d);
          hi = std::max(hi, d);
          ++count;
        }
      }
      // A block across a depth edge has no single surface: its mean would float between the two.
      if (count * 2 < factor * factor || hi > lo * 1.03) continue;
      out.depth[static_cast<std::size_t>(y) * out.width + x] = static_cast<float>(sum / count);
    }
  }
  fill_points_and_normals(out);
  return out;
}

DepthAlignmentResult align_depth(const AlignmentDepth& ref, const AlignmentDepth& cur, const sdk::SE3& T_ref_cur_init,
                                 const DepthAlignmentOptions& options) {
  DepthAlignmentResult result;
  result.T_ref_cur = T_ref_cur_init;
  result.information.setZero();
  if (ref.empty() || cur.empty()) {
    result.failure = "empty depth map";
    return result;
  }
  if (!T_ref_cur_init.translation().allFinite() || !T_ref_cur_init.rotation().coeffs().allFinite()) {
    result.failure = "non-finite initial pose";
    return result;
  }
  using Vector6d = Eigen::Matrix<double, 6, 1>;
  using Matrix6d = Eigen::Matrix<double, 6, 6>;
  sdk::SE3 T = T_ref_cur_init;
  const int iterations = std::max(1, options.iterations);
  // Rotations are compared with translations as displacements at the scene: the rotation
  // columns scaled by the mean depth (used for the damping and the weak directions below).
  double mean_depth = 0;
  for (std::size_t i = 0; i < cur.points.size(); ++i)
    if (!cur.normals[i].isZero()) mean_depth += cur.points[i].z();
  mean_depth = std::max(0.1, mean_depth / cur.valid);
  Vector6d scale;
  scale << 1, 1, 1, 1 / mean_depth, 1 / mean_depth, 1 / mean_depth;
  // One pass: associate every valid pixel of cur with ref's pixel under its projection and
  // accumulate the normal equations of r = n_ref . (T p_cur - p_ref) (Huber-weighted).
  // d(T p)/d xi = [I | -[T p]x] for T <- exp(xi) T, so J = [n^T, ((T p) x n)^T].
  auto accumulate = [&](const sdk::SE3& pose, double gate, Matrix6d& H, Vector6d& g, int& inliers,
                        double& sum_r2) {
    H.setZero();
    g.setZero();
    inliers = 0;
    sum_r2 = 0;
    const Eigen::Matrix3d R = pose.rotation().toRotationMatrix();
    const Eigen::Vector3d t = pose.translation();
    for (std::size_t i = 0; i < cur.points.size(); ++i) {
      if (cur.normals[i].isZero()) continue;
      const Eigen::Vector3d q = R * cur.points[i].cast<double>() + t;
      if (!(q.z() > 1e-3)) continue;
      const long u = std::lround(ref.K.fx * q.x() / q.z() + ref.K.cx);
      const long v = std::lround(ref.K.fy * q.y() / q.z() + ref.K.cy);
      if (u < 0 || v < 0 || u >= ref.width || v >= ref.height) continue;
      const std::size_t j = static_cast<std::size_t>(v) * ref.width + static_cast<std::size_t>(u);
      if (ref.normals[j].isZero()) continue;
      const Eigen::Vector3d p = ref.points[j].cast<double>();
      const Eigen::Vector3d n = ref.normals[j].cast<double>();
      if ((q - p).norm() > gate) continue;
      if (n.dot(R * cur.normals[i].cast<double>()) < options.min_normal_cos) continue;
      // Structured-light depth noise grows with the square of the depth (Khoshelham & Elberink
      // 2012, Kinect v1: sigma_z ~ z^2), so each residual is whitened to its 1 m equivalent:
      // without it the far, noisy points dominate and the fit trades translation for rotation
      // (7-Scenes, pairs 10 frames apart against the ground truth: translations 0.92 of it
      // unweighted, 0.99 weighted; bench/rotation README section).
      const double noise_scale = 1.0 / std::max(q.z() * q.z(), 0.09);
      const double r = n.dot(q - p) * noise_scale;
      const double w = std::abs(r) <= options.huber ? 1.0 : options.huber / std::abs(r);
      Vector6d J;
      J.head<3>() = n * noise_scale;
      J.tail<3>() = q.cross(n) * noise_scale;
      H.noalias() += w * J * J.transpose();
      g.noalias() += w * r * J;
      ++inliers;
      sum_r2 += r * r / (noise_scale * noise_scale);  // rms in metres, unwhitened
    }
  };
  Matrix6d H;
  Vector6d g;
  int inliers = 0;
  double sum_r2 = 0;
  for (int it = 0; it < iterations; ++it) {
    const double gate = options.max_distance * (it < iterations / 3 ? 2.0 : 1.0);
    accumulate(T, gate, H, g, inliers, sum_r2);
    if (inliers < 6) break;
    // Levenberg damping (1e-3 of the mean scaled eigenvalue): a direction the depth barely
    // constrains (a wall's in-plane shift) takes no large step on noise.
    const Matrix6d H_scaled = scale.asDiagonal() * H * scale.asDiagonal();
    const double damping = 1e-3 * H_scaled.trace() / 6.0;
    const Vector6d xi =
        -(scale.asDiagonal() * (H_scaled + damping * Matrix6d::Identity()).ldlt().solve(scale.asDiagonal() * g));
    if (!xi.allFinite()) break;
    T = sdk::SE3::exp(xi) * T;
    if (xi.head<3>().norm() < 1e-6 && xi.tail<3>().norm() < 1e-7) break;
  }
  // The information and the statistics at the final pose, with the final gate.
  accumulate(T, options.max_distance, H, g, inliers, sum_r2);
  result.T_ref_cur = T;
  result.inliers = inliers;
  result.overlap = static_cast<double>(inliers) / static_cast<double>(cur.valid);
  result.rms = inliers > 0 ? std::sqrt(sum_r2 / inliers) : 0.0;
  result.information = H / (options.sigma * options.sigma);
  if (inliers < options.min_inliers) {
    result.failure = "too few point pairs (" + std::to_string(inliers) + " < " + std::to_string(options.min_inliers) + ")";
    return result;
  }
  if (result.overlap < options.min_overlap) {
    result.failure = "overlap " + std::to_string(result.overlap) + " below " + std::to_string(options.min_overlap);
    return result;
  }
  // A plane or a corridor leaves directions unconstrained (a plane: its in-plane shifts and the
  // turn about its normal have no term at all), and on real depth, whose normals scatter by a
  // degree or so, they get ~sin^2(1 deg) = 3e-4 of the strongest direction's information from
  // noise alone, information the result in those directions does not deserve. So directions
  // below 2e-3 of the strongest (in the scaled coordinates; 7-Scenes kitchen pairs: the weakest
  // is 3.6e-3 to 8e-2 of it) are taken out of the information: a wall still gives its distance
  // and tilt. All gone but one is a failure.
  const Matrix6d H_scaled = scale.asDiagonal() * H * scale.asDiagonal();
  const Eigen::SelfAdjointEigenSolver<Matrix6d> eig(H_scaled);
  const double strongest = eig.eigenvalues()(5);
  Matrix6d kept = Matrix6d::Zero();
  for (int k = 0; k < 6; ++k) {
    const double lambda = eig.eigenvalues()(k);
    if (!(lambda >= 2e-3 * strongest)) {
      ++result.weak_directions;
      continue;
    }
    kept += lambda * eig.eigenvectors().col(k) * eig.eigenvectors().col(k).transpose();
  }
  const Vector6d unscale = scale.cwiseInverse();
  result.information = unscale.asDiagonal() * kept * unscale.asDiagonal() / (options.sigma * options.sigma);
  if (result.weak_directions >= 5 || !(strongest > 0)) {
    result.failure = "degenerate geometry (the depth constrains at most one direction)";
    return result;
  }
  result.ok = true;
  return result;
}

Eigen::Matrix<double, 6, 6> se3_left_jacobian_inverse(const Eigen::Matrix<double, 6, 1>& xi) {
  // J_l(xi) = [[J, Q], [0, J]] with J the left Jacobian of SO(3) at phi and Q Barfoot's
  // coupling block (the series of J_l summed in closed form), so J_l^-1 = [[J^-1, -J^-1 Q J^-1], [0, J^-1]]. Each coefficient
  // switches to its Taylor series below theta = 1e-2, where the closed forms lose digits.
  const Eigen::Vector3d rho = xi.head<3>();
  const Eigen::Vector3d phi = xi.tail<3>();
  const double theta = phi.norm();
  const double t2 = theta * theta;
  const Eigen::Matrix3d P = hat(phi);
  const Eigen::Matrix3d Rh = hat(rho);
  const Eigen::Matrix3d PP = P * P;
  const bool small = theta < 1e-2;
  // J^-1 = I - P / 2 + c PP, c = (1 - (t/2) cot(t/2)) / t^2.
  const double c = small ? 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
                         : (1.0 - 0.5 * theta * std::cos(0.5 * theta) / std::sin(0.5 * theta)) / t2;
  const Eigen::Matrix3d J_inv = Eigen::Matrix3d::Identity() - 0.5 * P + c * PP;
  const double a = small ? 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0 : (theta - std::sin(theta)) / (t2 * theta);
  const double b = small ? 1.0 / 24.0 - t2 / 720.0 + t2 * t2 / 40320.0
                         : (t2 + 2.0 * std::cos(theta) - 2.0) / (2.0 * t2 * t2);
  const double d = small ? 1.0 / 120.0 - t2 / 2520.0 + t2 * t2 / 120960.0
                         : (2.0 * theta - 3.0 * std::sin(theta) + theta * std::cos(theta)) / (2.0 * t2 * t2 * theta);
  const Eigen::Matrix3d PRP = P * Rh * P;
  const Eigen::Matrix3d Q = 0.5 * Rh + a * (P * Rh + Rh * P + PRP) + b * (PP * Rh + Rh * PP - 3.0 * PRP) +
                            d * (PRP * P + P * PRP);
  Eigen::Matrix<double, 6, 6> out = Eigen::Matrix<double, 6, 6>::Zero();
  out.topLeftCorner<3, 3>() = J_inv;
  out.topRightCorner<3, 3>() = -J_inv * Q * J_inv;
  out.bottomRightCorner<3, 3>() = J_inv;
  return out;
}

void relative_pose_residual(const sdk::SE3& T_a_world, const sdk::SE3& T_b_world, const BaRelativePose& term,
                            Eigen::Matrix<double, 6, 1>& residual, Eigen::Matrix<double, 6, 6>* J_a,
                            Eigen::Matrix<double, 6, 6>* J_b) {
  // e = log(E), E = T_a T_b^-1 T_ab^-1. exp(xi) T_a gives E' = exp(xi) E, so de/dxi_a = J_l^-1(e);
  // exp(xi) T_b gives E' = exp(-Ad(T_a T_b^-1) xi) E, so de/dxi_b = -J_l^-1(e) Ad(T_a T_b^-1).
  const sdk::SE3 T_a_b = T_a_world * T_b_world.inverse();
  const Eigen::Matrix<double, 6, 1> e = (T_a_b * term.T_a_b.inverse()).log();
  residual = term.sqrt_information * e;
  if (J_a == nullptr && J_b == nullptr) return;
  const Eigen::Matrix<double, 6, 6> SJ = term.sqrt_information * se3_left_jacobian_inverse(e);
  if (J_a != nullptr) *J_a = SJ;
  if (J_b != nullptr) *J_b = -SJ * se3_adjoint(T_a_b);
}

}  // namespace orbeez::orb
