// World <-> field space for the NeRF (compute_backend.h's convention): a similarity
// p_field = scale * p_world + offset, chosen so that occupancy cascade 0 is the unit cube [0,1]^3
// around the scene's content and cascade c (side 2^c, centred at 0.5) covers everything the
// cameras can see (instant-ngp's aabb_scale for unbounded scenes).
#pragma once

#include <array>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "orbeez/sdk/status.h"

namespace orbeez::nerf {

struct Aabb {
  Eigen::Vector3d min{0, 0, 0};
  Eigen::Vector3d max{0, 0, 0};
  bool valid() const { return (max.array() > min.array()).all() && min.allFinite() && max.allFinite(); }
  Eigen::Vector3d center() const { return 0.5 * (min + max); }
  Eigen::Vector3d extent() const { return max - min; }
  void extend(const Eigen::Vector3d& p) {
    min = min.cwiseMin(p);
    max = max.cwiseMax(p);
  }
};

struct WorldToField {
  double scale = 1.0;                       // field units per metre
  Eigen::Vector3d offset{0.5, 0.5, 0.5};    // field position of the world origin
  int cascades = 1;

  Eigen::Vector3d to_field(const Eigen::Vector3d& p_world) const { return scale * p_world + offset; }
  Eigen::Vector3d to_world(const Eigen::Vector3d& p_field) const { return (p_field - offset) / scale; }
  // Field-space cube covered by cascade c.
  double cascade_half_side(int c) const { return 0.5 * static_cast<double>(1 << c); }
  bool inside_cascade(const Eigen::Vector3d& p_field, int c) const {
    return ((p_field.array() - 0.5).abs() <= cascade_half_side(c)).all();
  }
};

// How the scene box is found.
struct BoundsOptions {
  std::vector<double> aabb;        // empty, or xmin ymin zmin xmax ymax zmax (world, metres)
  double margin = 0.1;             // fraction of the content box added on each side
  double fallback_margin_m = 1.5;  // metres around the camera centres when no points are known
  double point_quantile = 0.02;    // robust box: drop this fraction of outliers per axis and side
  int min_points = 16;             // fewer sparse points -> camera-centre fallback
  // Inside-out captures (a room scanned from within): the box is fixed at the first training step,
  // when the first views have seen one side of the room only, and whatever lies outside it is
  // never mapped. With this on, the box also holds a sphere around every camera centre of radius
  // the (1 - point_quantile) quantile of the sparse points' distances to their nearest camera: a
  // camera that turns may see as far as the first views did.
  bool view_sphere = false;
  // 1 = the unit cube only (the backends' hash encoding covers [0,1]^3 and clamps beyond it);
  // 0 = enough to contain every camera centre, and then one more (instant-ngp's aabb_scale).
  int cascades = 1;
  int max_cascades = 8;
};

// Where the content box came from (for stats and tests).
enum class BoundsSource : int { aabb = 0, sparse_points = 1, camera_centres = 2 };

struct SceneBounds {
  Aabb content;  // cascade 0 is the cube around this box
  BoundsSource source = BoundsSource::camera_centres;
};

// Content box: the given aabb, else the robust box of the sparse points (grown to the cameras'
// view spheres with view_sphere, then the margin), else
// the camera centres' box grown by fallback_margin_m. Fails (invalid_argument) on a malformed
// aabb or when there is neither an aabb, nor points, nor a camera.
sdk::Status compute_scene_bounds(const BoundsOptions& options, const std::vector<Eigen::Vector3d>& sparse_points,
                                 const std::vector<Eigen::Vector3d>& camera_centres, SceneBounds& bounds);

// The similarity: the largest side of the content box maps to 1 field unit, its centre to
// (0.5, 0.5, 0.5); cascades (when automatic) grow until every camera centre lies inside the
// last cascade with one cascade to spare, since cameras look outward from where they are.
WorldToField make_world_to_field(const BoundsOptions& options, const SceneBounds& bounds,
                                 const std::vector<Eigen::Vector3d>& camera_centres);

}  // namespace orbeez::nerf
