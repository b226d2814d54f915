// Reconstruction metrics (evaluation.h: compare_point_sets, sample_mesh_surface, voxel_downsample).
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <numeric>
#include <random>
#include <stdexcept>
#include <unordered_map>

#include <Eigen/Geometry>

#include "orbeez/framework/evaluation.h"
#include "orbeez/framework/parallel.h"

namespace orbeez {
namespace {

// Static 3-d tree over a point set for exact nearest-neighbour queries: ranges of a permuted
// copy of the points, split at their median along the axis of largest extent; ranges of at most
// kLeaf points are searched by brute force.
class KdTree {
 public:
  explicit KdTree(const std::vector<Eigen::Vector3f>& points) : points_(points), axis_(points.size(), 0) {
    build(0, points_.size());
  }

  // Squared distance from q to its nearest point (+inf for an empty tree).
  float nearest_squared(const Eigen::Vector3f& q) const {
    float best = std::numeric_limits<float>::infinity();
    search(0, points_.size(), q, best);
    return best;
  }

 private:
  static constexpr std::size_t kLeaf = 8;

  void build(std::size_t lo, std::size_t hi) {
    if (hi - lo <= kLeaf) return;
    Eigen::Vector3f low = points_[lo], high = points_[lo];
    for (std::size_t i = lo + 1; i < hi; ++i) {
      low = low.cwiseMin(points_[i]);
      high = high.cwiseMax(points_[i]);
    }
    int axis = 0;
    (high - low).maxCoeff(&axis);
    const std::size_t mid = lo + (hi - lo) / 2;
    std::nth_element(points_.begin() + static_cast<std::ptrdiff_t>(lo), points_.begin() + static_cast<std::ptrdiff_t>(mid),
                     points_.begin() + static_cast<std::ptrdiff_t>(hi),
                     [axis](const Eigen::Vector3f& a, const Eigen::Vector3f& b) { return a[axis] < b[axis]; });
    axis_[mid] = static_cast<std::uint8_t>(axis);
    build(lo, mid);
    build(mid + 1, hi);
  }

  void search(std::size_t lo, std::size_t hi, const Eigen::Vector3f& q, float& best) const {
    if (hi - lo <= kLeaf) {
      for (std::size_t i = lo; i < hi; ++i) best = std::min(best, (points_[i] - q).squaredNorm());
      return;
    }
    const std::size_t mid = lo + (hi - lo) / 2;
    const int axis = axis_[mid];
    best = std::min(best, (points_[mid] - q).squaredNorm());
    const float gap = q[axis] - points_[mid][axis];
    // Everything in [lo, mid) is <= the median along `axis`, everything in (mid, hi) >= it.
    if (gap < 0) {
      search(lo, mid, q, best);
      if (gap * gap < best) search(mid + 1, hi, q, best);
    } else {
      search(mid + 1, hi, q, best);
      if (gap * gap < best) search(lo, mid, q, best);
    }
  }

  std::vector<Eigen::Vector3f> points_;
  std::vector<std::uint8_t> axis_;  // split axis of the range whose median sits at this index
};

// Nearest distance of every query point to the tree's points, in query order.
std::vector<float> nearest_distances(const KdTree& tree, const std::vector<Eigen::Vector3f>& queries, int threads) {
  std::vector<float> d(queries.size());
  const std::size_t n_threads =
      std::clamp<std::size_t>(static_cast<std::size_t>(std::max(threads, 1)), 1, std::max<std::size_t>(1, queries.size() / 4096));
  run_in_parallel(n_threads, [&](std::size_t t) {
    for (std::size_t i = t; i < queries.size(); i += n_threads) d[i] = std::sqrt(tree.nearest_squared(queries[i]));
  });
  return d;
}

// Mean and fraction within `radius`, summed in query order (independent of the thread count).
void summarize(const std::vector<float>& d, double radius, double& mean, double& within) {
  double sum = 0;
  std::size_t near = 0;
  for (const float v : d) {
    sum += v;
    near += v <= radius;
  }
  mean = sum / static_cast<double>(d.size());
  within = static_cast<double>(near) / static_cast<double>(d.size());
}

}  // namespace

namespace {
// Non-finite points (a PLY can hold NaN) have no distance and would break the tree's ordering.
std::vector<Eigen::Vector3f> finite_points(const std::vector<Eigen::Vector3f>& in) {
  std::vector<Eigen::Vector3f> out;
  out.reserve(in.size());
  for (const Eigen::Vector3f& p : in)
    if (p.allFinite()) out.push_back(p);
  return out;
}
}  // namespace

struct GeometryReference::Impl {
  explicit Impl(std::vector<Eigen::Vector3f> finite) : points(std::move(finite)), tree(points) {}
  std::vector<Eigen::Vector3f> points;
  KdTree tree;
};

GeometryReference::GeometryReference(const std::vector<Eigen::Vector3f>& points)
    : impl_(std::make_unique<const Impl>(finite_points(points))) {}
GeometryReference::~GeometryReference() = default;
GeometryReference::GeometryReference(GeometryReference&&) noexcept = default;
GeometryReference& GeometryReference::operator=(GeometryReference&&) noexcept = default;
std::size_t GeometryReference::size() const { return impl_ ? impl_->points.size() : 0; }

GeometryMetrics compare_point_sets(const std::vector<Eigen::Vector3f>& points_in,
                                   const std::vector<Eigen::Vector3f>& reference, double radius, int threads,
                                   GeometryDistances* distances) {
  if (distances) *distances = GeometryDistances{};
  // Checked before the tree is built for nothing.
  if (!(radius > 0)) throw std::invalid_argument("compare_point_sets: radius must be > 0");
  return compare_point_sets(points_in, GeometryReference(reference), radius, threads, distances);
}

GeometryMetrics compare_point_sets(const std::vector<Eigen::Vector3f>& points_in, const GeometryReference& ref,
                                   double radius, int threads, GeometryDistances* distances) {
  if (distances) *distances = GeometryDistances{};
  if (!(radius > 0)) throw std::invalid_argument("compare_point_sets: radius must be > 0");
  if (!ref.impl_) throw std::invalid_argument("compare_point_sets: the GeometryReference was moved from");
  std::vector<Eigen::Vector3f> points = finite_points(points_in);
  const std::vector<Eigen::Vector3f>& reference = ref.impl_->points;
  GeometryMetrics m;
  m.points = points.size();
  m.reference_points = reference.size();
  if (points.empty() || reference.empty()) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    m.accuracy_m = m.completion_m = m.precision = m.recall = m.fscore = nan;
    if (distances) {
      // The non-empty set is all unmatched: infinitely far from the other.
      const float inf = std::numeric_limits<float>::infinity();
      distances->point_distance.assign(points.size(), inf);
      distances->reference_distance.assign(reference.size(), inf);
      distances->points = std::move(points);
      distances->reference = reference;
    }
    return m;
  }
  std::vector<float> point_distance = nearest_distances(ref.impl_->tree, points, threads);
  std::vector<float> reference_distance = nearest_distances(KdTree(points), reference, threads);
  summarize(point_distance, radius, m.accuracy_m, m.precision);
  summarize(reference_distance, radius, m.completion_m, m.recall);
  m.fscore = m.precision + m.recall > 0 ? 2 * m.precision * m.recall / (m.precision + m.recall) : 0.0;
  if (distances) {
    distances->points = std::move(points);
    distances->reference = reference;
    distances->point_distance = std::move(point_distance);
    distances->reference_distance = std::move(reference_distance);
  }
  return m;
}

std::vector<Eigen::Vector3f> sample_mesh_surface(const std::vector<Eigen::Vector3f>& vertices,
                                                 const std::vector<Eigen::Vector3i>& triangles,
                                                 double samples_per_m2, std::size_t max_samples, std::uint64_t seed) {
  std::vector<double> areas(triangles.size());
  double total = 0;
  for (std::size_t k = 0; k < triangles.size(); ++k) {
    const Eigen::Vector3i& t = triangles[k];
    for (int c = 0; c < 3; ++c) {
      if (t[c] < 0 || static_cast<std::size_t>(t[c]) >= vertices.size()) {
        throw std::invalid_argument("sample_mesh_surface: triangle " + std::to_string(k) + " has vertex index " +
                                    std::to_string(t[c]) + " past the " + std::to_string(vertices.size()) +
                                    " vertices");
      }
    }
    const Eigen::Vector3d a = vertices[t[0]].cast<double>(), b = vertices[t[1]].cast<double>(),
                          c = vertices[t[2]].cast<double>();
    const double area = 0.5 * (b - a).cross(c - a).norm();
    areas[k] = std::isfinite(area) ? area : 0.0;
    total += areas[k];
  }
  double density = samples_per_m2;
  // Capped, the expected count is kept 5 % under the cap, so the last triangles are not the ones
  // the hard stop below leaves out.
  if (total > 0 && max_samples > 0) density = std::min(density, 0.95 * static_cast<double>(max_samples) / total);
  // Uniform doubles in [0, 1) from the engine's bits (std::uniform_real_distribution's algorithm is
  // the library's choice; this keeps samples the same on every platform).
  std::mt19937_64 rng(seed);
  const auto uniform = [&rng] { return static_cast<double>(rng() >> 11) * 0x1.0p-53; };
  std::vector<Eigen::Vector3f> samples;
  samples.reserve(static_cast<std::size_t>(std::min(total * density * 1.01 + 16.0, 1e8)));
  for (std::size_t k = 0; k < triangles.size(); ++k) {
    const double expected = areas[k] * density;
    if (!(expected > 0)) continue;
    std::size_t n = static_cast<std::size_t>(expected);
    if (uniform() < expected - static_cast<double>(n)) ++n;
    const Eigen::Vector3i& t = triangles[k];
    const Eigen::Vector3d a = vertices[t[0]].cast<double>(), e1 = vertices[t[1]].cast<double>() - a,
                          e2 = vertices[t[2]].cast<double>() - a;
    for (std::size_t s = 0; s < n; ++s) {
      double u = uniform(), v = uniform();
      if (u + v > 1) u = 1 - u, v = 1 - v;  // fold the parallelogram's far half onto the triangle
      samples.push_back((a + u * e1 + v * e2).cast<float>());
      if (max_samples > 0 && samples.size() >= max_samples) return samples;
    }
  }
  return samples;
}

VoxelMeans::VoxelMeans(double voxel) : voxel_(voxel) {
  if (!(voxel > 0)) throw std::invalid_argument("voxel_downsample: voxel must be > 0");
}

void VoxelMeans::add(const Eigen::Vector3f& p) {
  if (!p.allFinite()) return;
  const Eigen::Vector3d c = (p.cast<double>() / voxel_).array().floor();
  const auto bits = [](double v) {
    return static_cast<std::uint64_t>(static_cast<std::int64_t>(v) + (1 << 20)) & 0x1FFFFF;
  };
  const std::uint64_t key = bits(c.x()) | (bits(c.y()) << 21) | (bits(c.z()) << 42);
  const auto [it, inserted] = index_.emplace(key, sums_.size());
  if (inserted) {
    sums_.emplace_back(Eigen::Vector3d::Zero());
    counts_.push_back(0);
  }
  sums_[it->second] += p.cast<double>();
  ++counts_[it->second];
}

std::vector<Eigen::Vector3f> VoxelMeans::means() const {
  std::vector<Eigen::Vector3f> out;
  out.reserve(sums_.size());
  for (std::size_t i = 0; i < sums_.size(); ++i) out.push_back((sums_[i] / static_cast<double>(counts_[i])).cast<float>());
  return out;
}

std::vector<Eigen::Vector3f> voxel_downsample(const std::vector<Eigen::Vector3f>& points, double voxel) {
  VoxelMeans grid(voxel);
  for (const Eigen::Vector3f& p : points) grid.add(p);
  return grid.means();
}

}  // namespace orbeez
