// TsdfVolume: the algorithm behind the tsdf_map plugin, independent of the plugin machinery so
// tests and the benchmark drive it directly. Sees only the SDK value types, OpenVDB and Eigen.
//
// Frames and units: world frame, metres. A voxel (i, j, k) of every grid has its centre at
// world (i, j, k) * voxel_size (OpenVDB's cell-centred linear transform). Depth images are z in
// metres (0 = invalid), poses T_world_cam (sdk/geometry.h).
//
// Two modes share the same frustum-limited projective update:
//  - tsdf: grid "tsdf" holds the truncated signed distance in metres (positive in front of the
//    surface, clamped to +-truncation; background +truncation), "weight" the summed per-pixel
//    weights, "color" the weighted mean RGB in [0, 1].
//  - density: grid "density" holds summed log-odds of occupancy (hit where the voxel is within
//    half a voxel of the measured depth, miss in front of it); clamped to [min, max] only when
//    read, so removing an observation subtracts exactly what adding it added. "weight" counts
//    hits, "color" is the mean colour of hits.
// Integration with sign -1 removes an observation integrated earlier with the same inputs, which
// is how pose corrections move the surface (de-integrate at the old pose, integrate at the new).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "orbeez/sdk/camera.h"
#include "orbeez/sdk/data.h"
#include "orbeez/sdk/file_io.h"
#include "orbeez/sdk/image.h"
#include "orbeez/sdk/status.h"
#include "vdb.h"

namespace orbeez::tsdf {

enum class Mode { tsdf, density };

struct VolumeOptions {
  Mode mode = Mode::tsdf;
  double voxel_size = 0.02;  // metres
  double truncation = 0.08;  // metres (tsdf mode); default in the plugin: 4 voxels
  double min_depth = 0.1;    // metres; depth outside [min_depth, max_depth] is ignored
  double max_depth = 6.0;
  // Per-pixel weight (reference_depth / depth)^exponent: far pixels count less (a Kinect-like
  // sensor's depth noise grows with the square of the depth). The exponent also decides whose
  // silhouettes win: the band behind a surface seen from near fattens thin objects and closes
  // gaps when seen from farther away, while uniform weights let far views carve them. Measured on
  // 7-Scenes (README): exponent 2 renders silhouettes too near (mean signed error of the hits
  // -0.6 cm), 0 too far (+0.5 cm), 1 balances them (-0.1 cm) and gives the lowest Depth L1.
  double weight_reference_depth = 1.0;
  double weight_exponent = 1.0;  // 0 = every pixel counts 1
  // Behind the surface the weight falls linearly to this fraction at -truncation (1 = flat): a
  // measurement says little about how far a surface extends backwards, so views that see past a
  // thin object's edge should win over the band behind it.
  double behind_weight = 1.0;
  // Depth discontinuities: a pixel whose depth differs from a 4-neighbour's by more than this
  // fraction of its depth is not fused (sensors return "flying" mixed depths there, which would
  // put surfaces into free space). 0 disables the filter.
  double edge_jump_ratio = 0.0;
  int block_pixel_stride = 2;  // pixel stride when finding the 8^3 blocks a frame touches
  int threads = 1;             // TBB worker threads for integration, rendering and meshing
  // Surfaces (mesh, render, points) only where the weight of the voxels is at least this much.
  double min_weight = 0.0;
  // Ray casting steps by this fraction of the distance the field promises (at most the truncation),
  // never less than half a voxel. The projective distance can overstate the distance along a
  // ray from another view, so big steps may jump over thin objects.
  double render_step_fraction = 0.8;
  // density mode: log-odds added per hit / per miss, clamp range when read, occupied threshold.
  double log_odds_hit = 0.85;
  double log_odds_miss = -0.4;
  double log_odds_min = -2.0;
  double log_odds_max = 3.5;
  double occupied_log_odds = 0.0;
};

struct IntegrateStats {
  std::size_t valid_pixels = 0;  // depth pixels inside the depth range
  std::size_t blocks = 0;        // 8^3 leaf blocks visited
  std::size_t voxels_updated = 0;
  double ms_find = 0, ms_allocate = 0, ms_update = 0, ms_prune = 0;  // phase timings
};

// World frame, metres; one colour per vertex; written with sdk::write_mesh_ply.
using Mesh = sdk::TriangleMesh;
inline constexpr const char* kMeshComment = "orbeez tsdf_map mesh, world frame, metres";

class TsdfVolume {
 public:
  explicit TsdfVolume(const VolumeOptions& options);
  ~TsdfVolume();
  TsdfVolume(const TsdfVolume&) = delete;
  TsdfVolume& operator=(const TsdfVolume&) = delete;

  const VolumeOptions& options() const { return options_; }

  // Fuses one depth image (and colour of the same size, or empty) seen from T_world_cam.
  // sign = +1 adds the observation, -1 removes one added earlier with identical inputs.
  // Depth must have camera.width x camera.height pixels (checked; invalid_argument otherwise).
  sdk::Status integrate(const sdk::DepthView& depth, const sdk::ColorView& color, const sdk::Camera& camera,
                        const sdk::SE3& T_world_cam, float sign, IntegrateStats* stats = nullptr);

  // Ray casts the surface (tsdf: interpolated zero crossing; density: first occupied voxel).
  // Fills colour [0,1], depth (z, metres, 0 = no hit) and opacity (1 at hits).
  sdk::Status render(const sdk::RenderRequest& request, sdk::RenderResult& result) const;

  // Marching-cubes mesh (openvdb::tools::volumeToMesh) of the zero level with vertex colours,
  // keeping only polygons between observed voxels. Density mode meshes the occupied threshold.
  Mesh extract_mesh() const;

  // Surface voxel centres: tsdf mode, voxels with a sign change to a 6-neighbour that are the
  // closer of the pair; density mode, occupied voxels. With colours and normals.
  void surface_points(sdk::PointCloud& cloud) const;

  // Writes the grids (tsdf|density, weight, color) to one .vdb file, atomically.
  sdk::Status save_vdb(const std::string& path) const;
  // Replaces the grids with those of a .vdb written by save_vdb (or any tool that names them so).
  // The file's voxel size and mode win over the options; truncation is read from metadata.
  sdk::Status load_vdb(const std::string& path);

  void clear();
  // Changes the options that only shape read-out (render, mesh, points), not the grids: the
  // benchmark compares them on one integrated volume. Not thread-safe against readers.
  void set_surface_options(double render_step_fraction, double min_weight);
  std::uint64_t active_voxels() const;
  std::uint64_t memory_bytes() const;
  bool empty() const;
  // Read-only access for tests and tools.
  const openvdb::FloatGrid& field() const { return *field_; }
  const openvdb::FloatGrid& weight() const { return *weight_; }
  const openvdb::Vec3SGrid& color() const { return *color_; }

 private:
  template <typename Body>
  void parallel(Body&& body) const;
  float read_log_odds(float raw) const;

  VolumeOptions options_;
  openvdb::FloatGrid::Ptr field_;  // tsdf (metres) or density (log-odds)
  openvdb::FloatGrid::Ptr weight_;
  openvdb::Vec3SGrid::Ptr color_;
  struct Arena;
  std::unique_ptr<Arena> arena_;
  // Normalised ray coordinates per pixel, cached for the last camera (undistortion is costly).
  mutable std::vector<Eigen::Vector2f> rays_;
  mutable sdk::Camera rays_camera_;
  std::vector<float> filtered_;  // the depth actually fused (edges removed), reused per call
};

}  // namespace orbeez::tsdf
