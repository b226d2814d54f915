// Frame-to-model reference for dense depth alignment: a few depth maps fused into a sparse TSDF
// and ray-cast into a target camera (orb_geometry.h, render_depth_model).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <unordered_map>
#include <vector>

#include <Eigen/Eigenvalues>

#include "orb_geometry.h"

namespace orbeez::orb {

namespace {

constexpr int kBlock = 8;  // voxels per block edge
constexpr int kBlockVoxels = kBlock * kBlock * kBlock;

struct Voxel {
  float sdf = 0;     // normalized to [-1, 1] by the truncation, + in front of the surface
  float weight = 0;  // 0 = never observed
  int view = 0;      // the last view fused into it (1-based), so each view counts once
};

// Sparse voxel volume in the target frame, voxel (i, j, k) covering [i, i + 1) * voxel etc.
class SparseTsdf {
 public:
  explicit SparseTsdf(double voxel) : voxel_(voxel) {}

  Voxel* find(const Eigen::Vector3i& v) {
    const std::int64_t key = block_key(v);
    if (key != last_key_) {
      const auto it = index_.find(key);
      last_block_ = it == index_.end() ? nullptr : &blocks_[static_cast<std::size_t>(it->second)][0];
      last_key_ = key;
    }
    return last_block_ == nullptr ? nullptr : last_block_ + offset(v);
  }

  Voxel& get_or_add(const Eigen::Vector3i& v) {
    Voxel* found = find(v);
    if (found != nullptr) return *found;
    index_.emplace(block_key(v), static_cast<int>(blocks_.size()));
    blocks_.emplace_back(kBlockVoxels);
    last_key_ = kNoKey;  // blocks_ may have moved
    return *find(v);
  }

  Eigen::Vector3i voxel_of(const Eigen::Vector3d& x) const {
    return Eigen::Vector3i(static_cast<int>(std::floor(x.x() / voxel_)), static_cast<int>(std::floor(x.y() / voxel_)),
                           static_cast<int>(std::floor(x.z() / voxel_)));
  }
  Eigen::Vector3d centre(const Eigen::Vector3i& v) const { return (v.cast<double>().array() + 0.5).matrix() * voxel_; }

  // Trilinear SDF at x over the 8 voxel centres around it; false where one is unobserved.
  bool sample(const Eigen::Vector3d& x, double& sdf) {
    const Eigen::Vector3d g = x / voxel_ - Eigen::Vector3d::Constant(0.5);
    const Eigen::Vector3i base(static_cast<int>(std::floor(g.x())), static_cast<int>(std::floor(g.y())),
                               static_cast<int>(std::floor(g.z())));
    const Eigen::Vector3d f = g - base.cast<double>();
    double value = 0;
    for (int c = 0; c < 8; ++c) {
      const Eigen::Vector3i d(c & 1, (c >> 1) & 1, (c >> 2) & 1);
      const Voxel* v = find(base + d);
      if (v == nullptr || v->weight <= 0) return false;
      const double w = (d.x() ? f.x() : 1 - f.x()) * (d.y() ? f.y() : 1 - f.y()) * (d.z() ? f.z() : 1 - f.z());
      value += w * v->sdf;
    }
    sdf = value;
    return true;
  }

 private:
  static constexpr std::int64_t kNoKey = INT64_MIN;
  static int floor_div(int a) { return a >= 0 ? a / kBlock : -((-a + kBlock - 1) / kBlock); }
  static std::int64_t block_key(const Eigen::Vector3i& v) {
    // 21 bits per axis: +-2^20 blocks of 16 cm reach 160 km, far beyond any depth sensor.
    const std::int64_t mask = (std::int64_t{1} << 21) - 1;
    return ((static_cast<std::int64_t>(floor_div(v.x())) & mask) << 42) |
           ((static_cast<std::int64_t>(floor_div(v.y())) & mask) << 21) | (static_cast<std::int64_t>(floor_div(v.z())) & mask);
  }
  static int offset(const Eigen::Vector3i& v) {
    const int x = v.x() - floor_div(v.x()) * kBlock, y = v.y() - floor_div(v.y()) * kBlock,
              z = v.z() - floor_div(v.z()) * kBlock;
    return (z * kBlock + y) * kBlock + x;
  }

  double voxel_;
  std::unordered_map<std::int64_t, int> index_;
  std::vector<std::vector<Voxel>> blocks_;
  std::int64_t last_key_ = kNoKey;
  Voxel* last_block_ = nullptr;
};

}  // namespace

AlignmentDepth render_depth_model(const std::vector<DepthModelView>& views, const PinholeK& K, int width, int height,
                                  const DepthModelOptions& options) {
  AlignmentDepth out;
  if (width < 3 || height < 3 || !(K.fx > 0) || !(K.fy > 0) || !(options.voxel > 0) ||
      !(options.truncation >= options.voxel) || !std::isfinite(options.voxel) || !std::isfinite(options.truncation) ||
      !(options.max_depth > 0) || !std::isfinite(options.max_depth))
    return out;
  out.width = width;
  out.height = height;
  out.K = K;
  out.depth.assign(static_cast<std::size_t>(width) * static_cast<std::size_t>(height), 0.f);
  SparseTsdf tsdf(options.voxel);
  const double trunc = options.truncation;

  // Fusion as KinectFusion's (Sec. 3.3): a voxel gets the projective SDF of its centre,
  // depth(pixel the centre projects to) - z_centre, in each view that sees it. Only voxels within
  // the truncation band of a view's points can get a value, so those are the ones visited (along
  // each pixel's ray), once per view (`view`), rather than the whole volume.
  int view_index = 0;
  double far = 0;  // target-frame depth beyond every fused voxel: where the ray-cast may stop
  for (const DepthModelView& view : views) {
    ++view_index;
    if (view.depth == nullptr || view.depth->empty()) continue;
    const AlignmentDepth& d = *view.depth;
    if (!view.T_target_view.translation().allFinite() || !view.T_target_view.rotation().coeffs().allFinite()) continue;
    const Eigen::Matrix3d R = view.T_target_view.rotation().toRotationMatrix();
    const Eigen::Vector3d t = view.T_target_view.translation();
    const Eigen::Matrix3d Rt = R.transpose();
    for (std::size_t i = 0; i < d.points.size(); ++i) {
      const double z = d.points[i].z();
      if (!(z > 0) || z > options.max_depth) continue;
      // Far away the pixel rays spread wider than a voxel and would leave voxels of the band
      // between them unvisited (holes in the model): n x n rays per pixel keep them < 1 voxel apart.
      const int px = static_cast<int>(i % static_cast<std::size_t>(d.width));
      const int py = static_cast<int>(i / static_cast<std::size_t>(d.width));
      const int n = std::clamp(static_cast<int>(std::ceil((z + trunc) / (std::min(d.K.fx, d.K.fy) * options.voxel))), 1, 8);
      for (int sub = 0; sub < n * n; ++sub) {
      const Eigen::Vector3d ray((px + (sub % n + 0.5) / n - 0.5 - d.K.cx) / d.K.fx,
                                (py + (sub / n + 0.5) / n - 0.5 - d.K.cy) / d.K.fy, 1.0);  // z = 1
      for (double off = -trunc; off <= trunc + 1e-9; off += 0.5 * options.voxel) {
        const Eigen::Vector3i v = tsdf.voxel_of(R * (ray * (z + off)) + t);
        const Eigen::Vector3d c = Rt * (tsdf.centre(v) - t);
        if (!(c.z() > 1e-3)) continue;
        const long u = std::lround(d.K.fx * c.x() / c.z() + d.K.cx);
        const long w = std::lround(d.K.fy * c.y() / c.z() + d.K.cy);
        if (u < 0 || w < 0 || u >= d.width || w >= d.height) continue;
        const double observed = d.depth[static_cast<std::size_t>(w) * d.width + static_cast<std::size_t>(u)];
        if (!(observed > 0) || observed > options.max_depth) continue;
        const double sdf = observed - c.z();
        if (sdf < -trunc) continue;
        Voxel& voxel = tsdf.get_or_add(v);
        far = std::max(far, tsdf.centre(v).z() + options.voxel);
        if (voxel.view == view_index) continue;
        voxel.view = view_index;
        const float value = static_cast<float>(std::min(1.0, sdf / trunc));
        voxel.sdf = (voxel.sdf * voxel.weight + value) / (voxel.weight + 1);
        voxel.weight = std::min(voxel.weight + 1, options.max_weight);
      }
      }
    }
  }

  // Ray-cast: march each pixel ray from 0.1 m, in steps of about a voxel near surfaces, of most
  // of the truncation band through fused free space and block by block elsewhere, until the SDF crosses
  // from + to -; the crossing is placed by interpolating the trilinear SDF at both ends. A step
  // from empty space (no block) straight into - is the back of a surface seen from elsewhere: no
  // hit. The march ends past the farthest fused voxel.
  const double block = kBlock * options.voxel;
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      const Eigen::Vector3d ray((x - K.cx) / K.fx, (y - K.cy) / K.fy, 1.0);  // point = ray * depth
      const double ray_norm = ray.norm();
      double previous_t = 0, previous_sdf = 0;
      bool previous_in_front = false;
      for (double t = 0.1; t <= std::min(options.max_depth, far);) {
        const Eigen::Vector3d p = ray * t;
        const Voxel* v = tsdf.find(tsdf.voxel_of(p));
        double step = 0;
        if (v != nullptr && v->weight > 0) {
          // Inside the band the trilinear SDF places the crossing within a fraction of a voxel
          // (the nearest voxel's value is off by up to half a voxel on a slanted surface).
          double sdf = v->sdf;
          if (sdf < 1.0) tsdf.sample(p, sdf);
          if (sdf <= 0) {
            if (previous_in_front)
              out.depth[static_cast<std::size_t>(y) * width + x] =
                  static_cast<float>(previous_t + (t - previous_t) * previous_sdf / (previous_sdf - sdf));
            break;  // the surface, or the back of one first met from behind
          }
          previous_in_front = true;
          previous_sdf = sdf;
          // sdf * truncation is about the distance to the surface: step half of it (at least
          // half a voxel, at most 0.8 of the band, which a step must never cross).
          step = std::min(0.8 * trunc, std::max(0.5 * options.voxel, 0.5 * sdf * trunc));
        } else if (v != nullptr) {
          // An unobserved voxel inside a block (seen by no view): a crossing just beyond it is
          // interpolated from the last observed sample, so that one stays the previous one.
          t += options.voxel / ray_norm;
          continue;
        } else {
          // No block here: nothing was fused within the truncation of it. Jump to where the ray
          // leaves the block (a fixed jump could land behind the + half of the next band).
          previous_in_front = false;
          double exit_t = 1e30;
          for (int a = 0; a < 3; ++a) {
            if (std::abs(ray(a)) < 1e-12) continue;
            const double lo = std::floor(p(a) / block) * block;
            exit_t = std::min(exit_t, ((ray(a) > 0 ? lo + block : lo) - p(a)) / ray(a));
          }
          step = (std::max(exit_t, 0.0) + 1e-4) * ray_norm;
        }
        previous_t = t;
        t += step / ray_norm;
      }
    }
  }
  fill_points_and_normals(out);
  return out;
}

Eigen::Matrix<double, 6, 6> sqrt_information(const Eigen::Matrix<double, 6, 6>& information) {
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> eig(information);
  return eig.eigenvalues().cwiseMax(0.0).cwiseSqrt().asDiagonal() * eig.eigenvectors().transpose();
}

Eigen::Matrix<double, 6, 6> se3_adjoint(const sdk::SE3& T) {
  const Eigen::Matrix3d R = T.rotation().toRotationMatrix();
  Eigen::Matrix<double, 6, 6> Ad = Eigen::Matrix<double, 6, 6>::Zero();
  Ad.topLeftCorner<3, 3>() = R;
  Ad.topRightCorner<3, 3>() = hat(T.translation()) * R;
  Ad.bottomRightCorner<3, 3>() = R;
  return Ad;
}

std::vector<BaRelativePose> share_model_alignment(const sdk::SE3& T_model_cur, const Eigen::Matrix<double, 6, 6>& information,
                                                  const std::vector<sdk::SE3>& T_view_model) {
  std::vector<BaRelativePose> out;
  if (T_view_model.empty()) return out;
  // exp(d) T_model_cur moves T_p_cur to exp(Ad(T_p_model) d) T_p_cur: the error d at the model
  // is Ad(T_p_model) d at p, whitened by S_p = S Ad(T_p_model)^-1 = S Ad(T_model_p).
  const Eigen::Matrix<double, 6, 6> S =
      sqrt_information(information) / std::sqrt(static_cast<double>(T_view_model.size()));
  for (const sdk::SE3& T_p_model : T_view_model) {
    BaRelativePose term;
    term.T_a_b = T_p_model * T_model_cur;
    term.sqrt_information = S * se3_adjoint(T_p_model.inverse());
    out.push_back(term);
  }
  return out;
}

}  // namespace orbeez::orb
