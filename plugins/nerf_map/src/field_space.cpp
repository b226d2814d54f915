#include "field_space.h"

#include <algorithm>
#include <cmath>

namespace orbeez::nerf {
namespace {

// Value at quantile q (0..1) of v, by partial sort (v is a copy).
double quantile(std::vector<double> v, double q) {
  const std::size_t k = std::min(v.size() - 1, static_cast<std::size_t>(q * static_cast<double>(v.size() - 1) + 0.5));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

}  // namespace

sdk::Status compute_scene_bounds(const BoundsOptions& options, const std::vector<Eigen::Vector3d>& sparse_points,
                                 const std::vector<Eigen::Vector3d>& camera_centres, SceneBounds& bounds) {
  if (!options.aabb.empty()) {
    if (options.aabb.size() != 6) {
      return sdk::Status::invalid_argument("nerf_map: parameter 'aabb' needs 6 values [xmin, ymin, zmin, xmax, ymax, zmax] (got " +
                                           std::to_string(options.aabb.size()) + "); set maps[i].params.aabb or leave it empty");
    }
    Aabb box;
    box.min = Eigen::Vector3d(options.aabb[0], options.aabb[1], options.aabb[2]);
    box.max = Eigen::Vector3d(options.aabb[3], options.aabb[4], options.aabb[5]);
    if (!box.valid()) {
      return sdk::Status::invalid_argument("nerf_map: parameter 'aabb' must have min < max on every axis (finite); set maps[i].params.aabb");
    }
    bounds.content = box;
    bounds.source = BoundsSource::aabb;
    return sdk::Status::ok();
  }
  std::vector<Eigen::Vector3d> points;
  for (const auto& p : sparse_points)
    if (p.allFinite()) points.push_back(p);
  if (static_cast<int>(points.size()) >= options.min_points) {
    // Robust box: a few stray triangulations far away must not blow up cascade 0 (whose cell
    // size sets the resolution of the occupancy grid).
    Aabb box;
    for (int axis = 0; axis < 3; ++axis) {
      std::vector<double> values;
      values.reserve(points.size());
      for (const auto& p : points) values.push_back(p[axis]);
      box.min[axis] = quantile(values, options.point_quantile);
      box.max[axis] = quantile(values, 1.0 - options.point_quantile);
    }
    // Include the cameras: the space between them and the surfaces is what rays cross.
    std::vector<Eigen::Vector3d> cameras;
    for (const auto& c : camera_centres)
      if (c.allFinite()) cameras.push_back(c);
    for (const auto& c : cameras) box.extend(c);
    if (options.view_sphere && !cameras.empty()) {
      // The view distance is robust like the box: the same quantile drops stray far points.
      std::vector<double> distances;
      distances.reserve(points.size());
      for (const auto& p : points) {
        double nearest = 1e300;
        for (const auto& c : cameras) nearest = std::min(nearest, (p - c).norm());
        distances.push_back(nearest);
      }
      const double radius = quantile(distances, 1.0 - options.point_quantile);
      for (const auto& c : cameras) {
        box.extend(c - Eigen::Vector3d::Constant(radius));
        box.extend(c + Eigen::Vector3d::Constant(radius));
      }
    }
    const Eigen::Vector3d grow = box.extent() * options.margin;
    box.min -= grow;
    box.max += grow;
    // A degenerate (flat) cloud still needs a volume: give every axis at least 5% of the largest.
    const double largest = std::max(box.extent().maxCoeff(), 1e-3);
    for (int axis = 0; axis < 3; ++axis) {
      if (box.extent()[axis] < 0.05 * largest) {
        box.min[axis] -= 0.025 * largest;
        box.max[axis] += 0.025 * largest;
      }
    }
    bounds.content = box;
    bounds.source = BoundsSource::sparse_points;
    return sdk::Status::ok();
  }
  bool any = false;
  Aabb box{Eigen::Vector3d::Constant(1e300), Eigen::Vector3d::Constant(-1e300)};
  for (const auto& c : camera_centres) {
    if (!c.allFinite()) continue;
    box.extend(c);
    any = true;
  }
  if (!any) {
    return sdk::Status::failed_precondition(
        "nerf_map: scene bounds need an 'aabb', sparse points or at least one keyframe pose");
  }
  box.min -= Eigen::Vector3d::Constant(options.fallback_margin_m);
  box.max += Eigen::Vector3d::Constant(options.fallback_margin_m);
  bounds.content = box;
  bounds.source = BoundsSource::camera_centres;
  return sdk::Status::ok();
}

WorldToField make_world_to_field(const BoundsOptions& options, const SceneBounds& bounds,
                                 const std::vector<Eigen::Vector3d>& camera_centres) {
  WorldToField w;
  const double side = std::max(bounds.content.extent().maxCoeff(), 1e-6);
  w.scale = 1.0 / side;
  w.offset = Eigen::Vector3d::Constant(0.5) - w.scale * bounds.content.center();
  if (options.cascades > 0) {
    w.cascades = std::min(options.cascades, options.max_cascades);
    return w;
  }
  int needed = 0;
  for (const auto& c : camera_centres) {
    if (!c.allFinite()) continue;
    const double reach = ((w.to_field(c).array() - 0.5).abs()).maxCoeff();  // half-side needed
    int k = 0;
    while (k < options.max_cascades - 1 && w.cascade_half_side(k) < reach) ++k;
    needed = std::max(needed, k);
  }
  // One cascade beyond the cameras: they see at least as far as they are from the content.
  w.cascades = std::min(needed + 2, options.max_cascades);
  return w;
}

}  // namespace orbeez::nerf
