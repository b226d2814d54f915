// The NeRF's surface as a triangle mesh: the iso-surface {sigma = threshold} of the field's
// density, extracted by marching tetrahedra on a lattice finer than the occupancy grid and only
// inside the occupancy cells asked for (nerf_map: the ray-casting triangulation's surface cells,
// grown by one cell), so empty space and the fog between surfaces cost nothing. instant-ngp exports its meshes the same way (marching cubes on the
// density, colours from the colour net); tetrahedra need no case table and cannot leave the
// ambiguous-face holes of plain marching cubes.
//
// Lattice: `cells_per_axis` steps across cascade 0 (the unit cube of field space,
// compute_backend.h), lattice point (i, j, k) at (i, j, k) / cells_per_axis; each lattice cube is
// split into the six tetrahedra around its main diagonal (Freudenthal / Kuhn), a split that
// neighbouring cubes share on their faces, so the surface is closed except where it leaves the
// cells given (where the density on their boundary is above the threshold). A vertex is the linear interpolation
// of the threshold crossing on a tetrahedron edge, shared by every triangle on that edge.
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include <Eigen/Core>

#include "orbeez/sdk/file_io.h"
#include "orbeez/sdk/status.h"

namespace orbeez::nerf {

// What nerf_map's save() writes (with save_mesh), next to the snapshot.
constexpr const char* kMeshFile = "mesh.ply";

// Density sigma (1 / field unit) at n positions (3n floats, field frame), into n floats.
using DensityQuery = std::function<sdk::Status(const std::vector<float>& positions, std::vector<float>& density)>;

struct IsoSurfaceLattice {
  int grid_resolution = 128;  // occupancy cells per axis of cascade 0 (the cells' indices use it)
  int cells_per_axis = 256;   // lattice steps per axis: a multiple of grid_resolution
  float threshold = 0.0f;     // sigma of the surface; inside is sigma > threshold
  // Density queries per call (the caller's buffer size).
  std::uint32_t query_chunk = 1u << 18;
};

struct IsoSurfaceStats {
  std::uint64_t cells = 0;           // occupancy cells meshed
  std::uint64_t density_queries = 0;  // lattice points evaluated ((step + 1)^3 per cell)
};

// The surface inside `cells` (cascade-0 occupancy cell indices x + R (y + R z), any order,
// repeats allowed) in field coordinates. Triangles are wound counter-clockwise seen from outside
// (low density); `normals` gets one unit outward normal per vertex (area-weighted over its
// triangles). Deterministic: the output depends only on the densities, not on the cell order.
// invalid_argument for a lattice that is not a multiple of the grid or cells out of range.
sdk::Status extract_iso_surface(const std::vector<std::uint32_t>& cells, const IsoSurfaceLattice& lattice,
                                const DensityQuery& density, sdk::TriangleMesh& mesh,
                                std::vector<Eigen::Vector3f>& normals, IsoSurfaceStats* stats = nullptr);

// Keeps the triangles whose centroid lies within `radius` (Euclidean, the mesh's units) of one of
// `points`, drops the vertices no kept triangle uses (indices and `normals` follow), and returns
// the triangles removed. Exact: a uniform grid of `radius` cells, the 27 around the centroid
// searched. radius <= 0 or no points: every triangle removed. Deterministic (order kept).
std::size_t keep_triangles_near(const std::vector<Eigen::Vector3f>& points, float radius, sdk::TriangleMesh& mesh,
                                std::vector<Eigen::Vector3f>& normals);

// The cells of cascade 0 set in a bitfield of grid bit order (bit i % 8 of byte i / 8, as the
// occupancy bitfield), grown by `grow` cells in each direction (26-neighbourhood, clipped to the
// grid), sorted.
std::vector<std::uint32_t> cells_grown(const std::vector<std::uint8_t>& bitfield, int grid_resolution,
                                                int grow);

}  // namespace orbeez::nerf
