#include "mesh.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <string>
#include <unordered_map>

namespace orbeez::nerf {
namespace {

using sdk::Status;

// Corners c = x + 2y + 4z of a lattice cube. The six tetrahedra around the diagonal 0 -> 7 are
// the chains 0 < a < b < 7 of corner subsets (a's bits inside b's), so every tetrahedron edge
// runs from a corner to a superset of it: its lattice offset is a 0/1 vector, which with the lower
// end names the edge uniquely across all cubes.
constexpr int kTetrahedra[6][4] = {{0, 1, 3, 7}, {0, 3, 2, 7}, {0, 2, 6, 7}, {0, 6, 4, 7}, {0, 4, 5, 7}, {0, 5, 1, 7}};

Eigen::Vector3f corner_offset(int c) {
  return Eigen::Vector3f(static_cast<float>(c & 1), static_cast<float>((c >> 1) & 1), static_cast<float>((c >> 2) & 1));
}

class Marcher {
 public:
  Marcher(int cells_per_axis, float threshold, sdk::TriangleMesh& mesh)
      : stride_(static_cast<std::uint64_t>(cells_per_axis) + 1), scale_(1.0f / static_cast<float>(cells_per_axis)),
        threshold_(threshold), mesh_(mesh) {}

  // One lattice cube with lower corner (x, y, z) and corner densities v[c].
  void cube(std::uint32_t x, std::uint32_t y, std::uint32_t z, const float v[8]) {
    int inside = 0;
    for (int c = 0; c < 8; ++c) inside += v[c] > threshold_;
    if (inside == 0 || inside == 8) return;
    for (const auto& t : kTetrahedra) tetrahedron(x, y, z, t, v);
  }

 private:
  // The vertex where the surface crosses the edge between cube corners lo (a subset of hi) and hi.
  std::uint32_t vertex(std::uint32_t x, std::uint32_t y, std::uint32_t z, int lo, int hi, const float v[8]) {
    const std::uint32_t lx = x + (lo & 1), ly = y + ((lo >> 1) & 1), lz = z + ((lo >> 2) & 1);
    const std::uint64_t key = (lx + stride_ * (ly + stride_ * static_cast<std::uint64_t>(lz))) * 8 + (lo ^ hi);
    const auto found = edges_.find(key);
    if (found != edges_.end()) return found->second;
    // The two ends lie on either side of the threshold, so the fraction is in [0, 1].
    const float f = (threshold_ - v[lo]) / (v[hi] - v[lo]);
    const Eigen::Vector3f p = Eigen::Vector3f(static_cast<float>(lx), static_cast<float>(ly), static_cast<float>(lz)) +
                              f * corner_offset(lo ^ hi);
    const std::uint32_t index = static_cast<std::uint32_t>(mesh_.vertices.size());
    mesh_.vertices.push_back(p * scale_);
    edges_.emplace(key, index);
    return index;
  }

  // Appends triangle (a, b, c), wound so that its normal points along `outward`.
  void triangle(std::uint32_t a, std::uint32_t b, std::uint32_t c, const Eigen::Vector3f& outward) {
    const Eigen::Vector3f& pa = mesh_.vertices[a];
    const Eigen::Vector3f n = (mesh_.vertices[b] - pa).cross(mesh_.vertices[c] - pa);
    if (n.dot(outward) < 0.0f) std::swap(b, c);
    mesh_.triangles.push_back({a, b, c});
  }

  void tetrahedron(std::uint32_t x, std::uint32_t y, std::uint32_t z, const int t[4], const float v[8]) {
    int in[4], out[4], ni = 0, no = 0;
    for (int k = 0; k < 4; ++k) (v[t[k]] > threshold_ ? in[ni++] : out[no++]) = t[k];
    if (ni == 0 || ni == 4) return;
    // Outward: from the inside corners' centroid towards the outside corners'.
    Eigen::Vector3f ci = Eigen::Vector3f::Zero(), co = Eigen::Vector3f::Zero();
    for (int k = 0; k < ni; ++k) ci += corner_offset(in[k]);
    for (int k = 0; k < no; ++k) co += corner_offset(out[k]);
    const Eigen::Vector3f outward = co / static_cast<float>(no) - ci / static_cast<float>(ni);
    auto edge = [&](int a, int b) { return a < b ? vertex(x, y, z, a, b, v) : vertex(x, y, z, b, a, v); };
    if (ni == 1 || ni == 3) {
      // One corner on its own side: the three edges leaving it.
      const int lone = ni == 1 ? in[0] : out[0];
      const int* others = ni == 1 ? out : in;
      triangle(edge(lone, others[0]), edge(lone, others[1]), edge(lone, others[2]), outward);
      return;
    }
    // Two and two: the four crossing edges form the quad (a c, a d, b d, b c), split along a c - b d.
    const int a = in[0], b = in[1], c = out[0], d = out[1];
    const std::uint32_t ac = edge(a, c), ad = edge(a, d), bd = edge(b, d), bc = edge(b, c);
    triangle(ac, ad, bd, outward);
    triangle(ac, bd, bc, outward);
  }

  std::uint64_t stride_;
  float scale_, threshold_;
  sdk::TriangleMesh& mesh_;
  std::unordered_map<std::uint64_t, std::uint32_t> edges_;
};

}  // namespace

Status extract_iso_surface(const std::vector<std::uint32_t>& cells, const IsoSurfaceLattice& lattice,
                           const DensityQuery& density, sdk::TriangleMesh& mesh, std::vector<Eigen::Vector3f>& normals,
                           IsoSurfaceStats* stats) {
  mesh = sdk::TriangleMesh{};
  normals.clear();
  if (stats) *stats = IsoSurfaceStats{};
  const int R = lattice.grid_resolution, N = lattice.cells_per_axis;
  if (R <= 0 || N <= 0 || N % R != 0)
    return Status::invalid_argument("nerf_map mesh: the lattice (" + std::to_string(N) +
                                    " steps per axis) must be a positive multiple of the occupancy grid (" +
                                    std::to_string(R) + " cells per axis); set mesh_resolution accordingly");
  if (!std::isfinite(lattice.threshold) || lattice.query_chunk == 0)
    return Status::invalid_argument("nerf_map mesh: the density threshold must be finite and the query chunk > 0");
  std::vector<std::uint32_t> sorted(cells);
  std::sort(sorted.begin(), sorted.end());
  sorted.erase(std::unique(sorted.begin(), sorted.end()), sorted.end());
  const std::uint64_t grid_cells = static_cast<std::uint64_t>(R) * R * R;
  if (!sorted.empty() && sorted.back() >= grid_cells)
    return Status::invalid_argument("nerf_map mesh: cell " + std::to_string(sorted.back()) +
                                    " lies outside cascade 0's " + std::to_string(grid_cells) + " cells");
  const std::uint32_t s = static_cast<std::uint32_t>(N / R);  // lattice steps per cell
  const std::uint32_t P = s + 1;                              // lattice points per cell and axis
  const std::uint64_t per_cell = static_cast<std::uint64_t>(P) * P * P;
  const float inv_n = 1.0f / static_cast<float>(N);

  // Densities at every cell's (s + 1)^3 lattice points (points on shared faces are evaluated in
  // each cell: the same position gives the same density, so the shared vertices agree), a batch
  // of cells at a time so memory stays bounded at any lattice resolution.
  const std::size_t cells_per_batch = std::max<std::uint64_t>(1, (std::uint64_t{1} << 22) / per_cell);
  Marcher marcher(N, lattice.threshold, mesh);
  std::vector<float> values, positions, chunk_density;
  for (std::size_t first = 0; first < sorted.size(); first += cells_per_batch) {
    const std::size_t last = std::min(sorted.size(), first + cells_per_batch);
    values.assign((last - first) * per_cell, 0.0f);
    for (std::uint64_t begin = 0; begin < values.size(); begin += lattice.query_chunk) {
      const std::uint64_t end = std::min<std::uint64_t>(values.size(), begin + lattice.query_chunk);
      positions.resize(3 * (end - begin));
      for (std::uint64_t q = begin; q < end; ++q) {
        const std::uint32_t cell = sorted[first + q / per_cell];
        const std::uint64_t local = q % per_cell;
        const std::uint32_t i = static_cast<std::uint32_t>(local % P), j = static_cast<std::uint32_t>((local / P) % P),
                            k = static_cast<std::uint32_t>(local / P / P);
        const std::uint32_t cx = cell % R, cy = (cell / R) % R, cz = cell / R / R;
        float* p = &positions[3 * (q - begin)];
        p[0] = static_cast<float>(cx * s + i) * inv_n;
        p[1] = static_cast<float>(cy * s + j) * inv_n;
        p[2] = static_cast<float>(cz * s + k) * inv_n;
      }
      chunk_density.clear();
      ORBEEZ_RETURN_IF_ERROR(density(positions, chunk_density));
      if (chunk_density.size() != end - begin)
        return Status::internal("nerf_map mesh: the density query returned " + std::to_string(chunk_density.size()) +
                                " values for " + std::to_string(end - begin) + " positions");
      for (std::uint64_t q = begin; q < end; ++q) {
        const float d = chunk_density[q - begin];
        values[q] = std::isfinite(d) ? d : 0.0f;  // a non-finite density counts as empty space
      }
    }
    if (stats) stats->density_queries += values.size();
    for (std::size_t ci = first; ci < last; ++ci) {
      const std::uint32_t cell = sorted[ci];
      const std::uint32_t cx = cell % R, cy = (cell / R) % R, cz = cell / R / R;
      const float* v = &values[(ci - first) * per_cell];
      for (std::uint32_t k = 0; k < s; ++k)
        for (std::uint32_t j = 0; j < s; ++j)
          for (std::uint32_t i = 0; i < s; ++i) {
            float corner[8];
            for (int c = 0; c < 8; ++c)
              corner[c] = v[(i + (c & 1)) + P * ((j + ((c >> 1) & 1)) + P * (k + ((c >> 2) & 1)))];
            marcher.cube(cx * s + i, cy * s + j, cz * s + k, corner);
          }
    }
  }
  if (stats) stats->cells = sorted.size();

  normals.assign(mesh.vertices.size(), Eigen::Vector3f::Zero());
  for (const auto& t : mesh.triangles) {
    const Eigen::Vector3f n = (mesh.vertices[t[1]] - mesh.vertices[t[0]]).cross(mesh.vertices[t[2]] - mesh.vertices[t[0]]);
    for (const std::uint32_t i : t) normals[i] += n;  // area-weighted: |n| is twice the area
  }
  for (auto& n : normals) {
    const float length = n.norm();
    if (length > 0.0f) n /= length;
  }
  return Status::ok();
}

std::vector<std::uint32_t> cells_grown(const std::vector<std::uint8_t>& bitfield, int grid_resolution,
                                                int grow) {
  const int R = grid_resolution;
  const std::size_t cells = static_cast<std::size_t>(R) * R * R;
  std::vector<std::uint8_t> mark(cells, 0);
  const std::size_t available = std::min(cells, bitfield.size() * 8);
  for (std::size_t i = 0; i < available; ++i) {
    if (!((bitfield[i / 8] >> (i % 8)) & 1u)) continue;
    const int x = static_cast<int>(i % R), y = static_cast<int>((i / R) % R), z = static_cast<int>(i / R / R);
    for (int dz = -grow; dz <= grow; ++dz)
      for (int dy = -grow; dy <= grow; ++dy)
        for (int dx = -grow; dx <= grow; ++dx) {
          const int nx = x + dx, ny = y + dy, nz = z + dz;
          if (nx < 0 || ny < 0 || nz < 0 || nx >= R || ny >= R || nz >= R) continue;
          mark[static_cast<std::size_t>(nx) + R * (static_cast<std::size_t>(ny) + R * static_cast<std::size_t>(nz))] = 1;
        }
  }
  std::vector<std::uint32_t> out;
  for (std::size_t i = 0; i < cells; ++i)
    if (mark[i]) out.push_back(static_cast<std::uint32_t>(i));
  return out;
}

std::size_t keep_triangles_near(const std::vector<Eigen::Vector3f>& points, float radius, sdk::TriangleMesh& mesh,
                                std::vector<Eigen::Vector3f>& normals) {
  // Grid cell of a point: floor(p / radius) per axis, packed 21 bits each (offset so negative
  // coordinates pack too; the field cube and its cascades are far inside +-2^20 cells).
  const auto cell_of = [radius](const Eigen::Vector3f& p, int dx, int dy, int dz) -> std::uint64_t {
    const auto axis = [radius](float v, int d) {
      return static_cast<std::uint64_t>(static_cast<std::int64_t>(std::floor(v / radius)) + d + (1 << 20)) & 0x1FFFFF;
    };
    return axis(p.x(), dx) | (axis(p.y(), dy) << 21) | (axis(p.z(), dz) << 42);
  };
  std::unordered_map<std::uint64_t, std::vector<std::uint32_t>> grid;
  if (radius > 0) {
    for (std::size_t i = 0; i < points.size(); ++i) {
      if (points[i].allFinite()) grid[cell_of(points[i], 0, 0, 0)].push_back(static_cast<std::uint32_t>(i));
    }
  }
  const float r2 = radius * radius;
  const auto near_a_point = [&](const Eigen::Vector3f& c) {
    for (int dz = -1; dz <= 1; ++dz)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const auto it = grid.find(cell_of(c, dx, dy, dz));
          if (it == grid.end()) continue;
          for (const std::uint32_t i : it->second)
            if ((points[i] - c).squaredNorm() <= r2) return true;
        }
    return false;
  };
  std::vector<std::array<std::uint32_t, 3>> kept;
  kept.reserve(mesh.triangles.size());
  for (const auto& t : mesh.triangles) {
    const Eigen::Vector3f c = (mesh.vertices[t[0]] + mesh.vertices[t[1]] + mesh.vertices[t[2]]) / 3.0f;
    if (!grid.empty() && near_a_point(c)) kept.push_back(t);
  }
  const std::size_t removed = mesh.triangles.size() - kept.size();
  // Compact the vertices in their old order.
  constexpr std::uint32_t kUnused = 0xFFFFFFFFu;
  std::vector<std::uint32_t> remap(mesh.vertices.size(), kUnused);
  for (const auto& t : kept)
    for (const std::uint32_t v : t) remap[v] = 0;
  std::uint32_t next = 0;
  for (std::size_t v = 0; v < remap.size(); ++v) {
    if (remap[v] == kUnused) continue;
    remap[v] = next;
    mesh.vertices[next] = mesh.vertices[v];
    if (v < mesh.colors.size()) mesh.colors[next] = mesh.colors[v];
    if (v < normals.size()) normals[next] = normals[v];
    ++next;
  }
  mesh.vertices.resize(next);
  if (!mesh.colors.empty()) mesh.colors.resize(next);
  if (!normals.empty()) normals.resize(next);
  for (auto& t : kept)
    for (std::uint32_t& v : t) v = remap[v];
  mesh.triangles = std::move(kept);
  return removed;
}

}  // namespace orbeez::nerf
