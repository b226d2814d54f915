// nerf_map tests. Host-side pieces (field space, RayFrame packing, snapshots) are checked
// against exact answers; the training loop, rendering, triangulation and bad input run on the
// gpu_cpu backend loaded through the host's registry (skipped with a message while it is not
// built), on a textured plane whose exact colour and depth the test renders itself, and briefly
// on 7-Scenes (skipped without the data).
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <iostream>
#include <sstream>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <numeric>
#include <random>

#include "depth_readout.h"
#include "distortion_loss.h"
#include "field_space.h"
#include "mesh.h"
#include "near_gradient_scale.h"
#include "nerf_engine.h"
#include "opacity_prior.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/versioned_compute.h"
#include "orbeez/sdk/orbeez_sdk.h"
#include "test_support.h"
#include "ray_frames.h"
#include "snapshot.h"

namespace orbeez_plugin_exports {
const ::orbeez::sdk::PluginDescriptor* descriptor();
::orbeez::sdk::Plugin* create();
void destroy(::orbeez::sdk::Plugin* plugin);
}  // namespace orbeez_plugin_exports

namespace {
namespace fs = std::filesystem;
using namespace orbeez::sdk;
using namespace orbeez::nerf;

// |rendered - true| depth of every pixel the render hit (depth > 0), sorted ascending.
std::vector<double> sorted_hit_depth_errors(const DepthImage& rendered, const DepthImage& truth) {
  std::vector<double> errors;
  for (std::size_t i = 0; i < rendered.size(); ++i)
    if (rendered.data()[i] > 0) errors.push_back(std::abs(rendered.data()[i] - truth.data()[i]));
  std::sort(errors.begin(), errors.end());
  return errors;
}

// A fresh folder, removed when the test process exits (ORBEEZ_KEEP_TEST_FILES=1 keeps it).
std::string temp_dir(const std::string& name) { return ::orbeez::test::make_temp_dir("nerf_map_test_" + name); }

std::string data_dir() {
  const char* env = std::getenv("ORBEEZ_DATA_DIR");
  return env && *env ? env : ORBEEZ_DEFAULT_DATA_DIR;
}

// Vertices and triangles of a binary little-endian PLY as sdk::write_mesh_ply writes it
// (float x y z, optional uchar rgb, uchar-counted int faces).
bool read_mesh_ply(const std::string& path, TriangleMesh& mesh) {
  std::ifstream in(path, std::ios::binary);
  std::string line;
  std::size_t vertices = 0, faces = 0;
  bool colors = false;
  while (std::getline(in, line) && line != "end_header") {
    std::istringstream words(line);
    std::string a, b, c;
    words >> a >> b >> c;
    if (a == "element" && b == "vertex") vertices = std::stoul(c);
    if (a == "element" && b == "face") faces = std::stoul(c);
    if (a == "property" && c == "red") colors = true;
  }
  if (!in) return false;
  mesh = TriangleMesh{};
  for (std::size_t i = 0; i < vertices; ++i) {
    Eigen::Vector3f v;
    in.read(reinterpret_cast<char*>(v.data()), 12);
    mesh.vertices.push_back(v);
    if (colors) {
      std::array<std::uint8_t, 3> rgb{};
      in.read(reinterpret_cast<char*>(rgb.data()), 3);
      mesh.colors.push_back(rgb);
    }
  }
  for (std::size_t i = 0; i < faces; ++i) {
    std::uint8_t count = 0;
    std::int32_t index[3] = {0, 0, 0};
    in.read(reinterpret_cast<char*>(&count), 1);
    if (count != 3) return false;
    in.read(reinterpret_cast<char*>(index), 12);
    mesh.triangles.push_back({static_cast<std::uint32_t>(index[0]), static_cast<std::uint32_t>(index[1]),
                              static_cast<std::uint32_t>(index[2])});
  }
  return static_cast<bool>(in);
}

// ---------------------------------------------------------------------------------------------
// Iso-surface (mesh.h)

// A sphere as a density that grows linearly inward (sigma = k (r - |p - c|)): the iso-surface
// at 0 is the sphere, and linear interpolation along an edge of length L misses it by at most
// L^2 / (8 r).
struct SphereDensity {
  Eigen::Vector3f centre{0.5f, 0.45f, 0.52f};
  float radius = 0.3f;
  int calls = 0;
  Status operator()(const std::vector<float>& positions, std::vector<float>& density) {
    ++calls;
    density.resize(positions.size() / 3);
    for (std::size_t i = 0; i < density.size(); ++i)
      density[i] =
          1000.0f * (radius - (Eigen::Vector3f(positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]) - centre).norm());
    return Status::ok();
  }
};

TEST(IsoSurface, SphereIsClosedOrientedOutwardAndOnTheSurface) {
  SphereDensity sphere;
  IsoSurfaceLattice lattice;
  lattice.grid_resolution = 16;
  lattice.cells_per_axis = 64;
  lattice.threshold = 0.0f;
  lattice.query_chunk = 5000;  // many chunks
  // The cells the sphere passes through, as an occupancy bitfield, grown by one.
  const int R = lattice.grid_resolution;
  std::vector<std::uint8_t> bits(R * R * R / 8, 0);
  for (int i = 0; i < R * R * R; ++i) {
    const Eigen::Vector3f centre((i % R + 0.5f) / R, ((i / R) % R + 0.5f) / R, (i / R / R + 0.5f) / R);
    if (std::abs((centre - sphere.centre).norm() - sphere.radius) < 0.5f * std::sqrt(3.0f) / R)
      bits[i / 8] |= static_cast<std::uint8_t>(1u << (i % 8));
  }
  const std::vector<std::uint32_t> cells = cells_grown(bits, R, 1);
  ASSERT_TRUE(std::is_sorted(cells.begin(), cells.end()));
  TriangleMesh mesh;
  std::vector<Eigen::Vector3f> normals;
  IsoSurfaceStats stats;
  const DensityQuery query = [&](const std::vector<float>& p, std::vector<float>& d) { return sphere(p, d); };
  ASSERT_TRUE(extract_iso_surface(cells, lattice, query, mesh, normals, &stats).is_ok());
  EXPECT_EQ(stats.cells, cells.size());
  EXPECT_EQ(stats.density_queries, cells.size() * 125u);  // (64 / 16 + 1)^3 per cell
  EXPECT_EQ(sphere.calls, static_cast<int>((stats.density_queries + 4999) / 5000));
  ASSERT_GT(mesh.triangles.size(), 1000u);
  ASSERT_EQ(normals.size(), mesh.vertices.size());

  // On the sphere: the longest tetrahedron edge is the cube diagonal sqrt(3) / 64.
  const float h = 1.0f / 64.0f, bound = 3.0f * h * h / (8.0f * sphere.radius);
  float worst = 0.0f;
  for (const auto& v : mesh.vertices) worst = std::max(worst, std::abs((v - sphere.centre).norm() - sphere.radius));
  EXPECT_LT(worst, bound) << "worst radial error " << worst;
  // Oriented outward: every triangle's normal and every vertex normal point away from the centre.
  std::size_t inward_triangles = 0, bad_normals = 0;
  for (const auto& t : mesh.triangles) {
    const Eigen::Vector3f n = (mesh.vertices[t[1]] - mesh.vertices[t[0]]).cross(mesh.vertices[t[2]] - mesh.vertices[t[0]]);
    const Eigen::Vector3f mid = (mesh.vertices[t[0]] + mesh.vertices[t[1]] + mesh.vertices[t[2]]) / 3.0f;
    inward_triangles += n.dot(mid - sphere.centre) <= 0.0f;
  }
  for (std::size_t i = 0; i < normals.size(); ++i)
    bad_normals += !(normals[i].dot((mesh.vertices[i] - sphere.centre).normalized()) > 0.99f);
  EXPECT_EQ(inward_triangles, 0u);
  EXPECT_EQ(bad_normals, 0u);
  // Closed, consistently wound 2-manifold: every directed edge once and its reverse once, no
  // vertex unused, Euler characteristic V - E + F = 2 (a sphere).
  std::map<std::pair<std::uint32_t, std::uint32_t>, int> directed;
  std::vector<int> used(mesh.vertices.size(), 0);
  for (const auto& t : mesh.triangles)
    for (int k = 0; k < 3; ++k) {
      ++directed[{t[k], t[(k + 1) % 3]}];
      used[t[k]] = 1;
    }
  std::size_t unmatched = 0;
  for (const auto& [edge, count] : directed) {
    const auto reverse = directed.find({edge.second, edge.first});
    unmatched += count != 1 || reverse == directed.end() || reverse->second != 1;
  }
  EXPECT_EQ(unmatched, 0u);
  EXPECT_EQ(std::count(used.begin(), used.end(), 0), 0);
  const long euler = static_cast<long>(mesh.vertices.size()) - static_cast<long>(directed.size() / 2) +
                     static_cast<long>(mesh.triangles.size());
  EXPECT_EQ(euler, 2);

  // The cell order does not matter (repeats neither); every cell gives the same mesh.
  std::vector<std::uint32_t> shuffled(cells);
  shuffled.insert(shuffled.end(), cells.begin(), cells.begin() + 10);
  std::shuffle(shuffled.begin(), shuffled.end(), std::mt19937(3));
  TriangleMesh again;
  std::vector<Eigen::Vector3f> again_normals;
  ASSERT_TRUE(extract_iso_surface(shuffled, lattice, query, again, again_normals).is_ok());
  ASSERT_EQ(again.vertices.size(), mesh.vertices.size());
  EXPECT_EQ(0, std::memcmp(again.vertices.data(), mesh.vertices.data(), mesh.vertices.size() * sizeof(Eigen::Vector3f)));
  EXPECT_EQ(again.triangles, mesh.triangles);
  std::vector<std::uint32_t> all(R * R * R);
  std::iota(all.begin(), all.end(), 0u);
  TriangleMesh full;
  ASSERT_TRUE(extract_iso_surface(all, lattice, query, full, again_normals).is_ok());
  EXPECT_EQ(full.vertices.size(), mesh.vertices.size());
  EXPECT_EQ(full.triangles.size(), mesh.triangles.size());

  // One lattice, two occupancy grids, several batches of cells each (4 Mi values a batch: 116
  // cells of 33^3 points on the 8-cell grid, 853 of 17^3 on the 16-cell one): the same surface.
  IsoSurfaceLattice coarse = lattice, fine = lattice;
  coarse.grid_resolution = 8;
  coarse.cells_per_axis = 256;
  fine.cells_per_axis = 256;
  coarse.query_chunk = fine.query_chunk = 1u << 18;
  std::vector<std::uint32_t> coarse_cells(8 * 8 * 8);
  std::iota(coarse_cells.begin(), coarse_cells.end(), 0u);
  TriangleMesh coarse_mesh, fine_mesh;
  IsoSurfaceStats coarse_stats;
  ASSERT_TRUE(extract_iso_surface(coarse_cells, coarse, query, coarse_mesh, again_normals, &coarse_stats).is_ok());
  ASSERT_TRUE(extract_iso_surface(all, fine, query, fine_mesh, again_normals).is_ok());
  EXPECT_EQ(coarse_stats.density_queries, 512u * 33 * 33 * 33);
  EXPECT_EQ(coarse_mesh.vertices.size(), fine_mesh.vertices.size());
  EXPECT_EQ(coarse_mesh.triangles.size(), fine_mesh.triangles.size());
  auto sorted_vertices = [](const TriangleMesh& m) {
    std::vector<std::array<float, 3>> v;
    for (const auto& p : m.vertices) v.push_back({p.x(), p.y(), p.z()});
    std::sort(v.begin(), v.end());
    return v;
  };
  EXPECT_TRUE(sorted_vertices(coarse_mesh) == sorted_vertices(fine_mesh));

  // Written and read back through the SDK's PLY writer.
  const std::string dir = temp_dir("iso_sphere");
  mesh.colors.assign(mesh.vertices.size(), {200, 100, 50});
  ASSERT_TRUE(write_mesh_ply(dir + "/mesh.ply", mesh, "test sphere").is_ok());
  TriangleMesh read;
  ASSERT_TRUE(read_mesh_ply(dir + "/mesh.ply", read));
  EXPECT_EQ(read.triangles, mesh.triangles);
  ASSERT_EQ(read.colors.size(), mesh.vertices.size());
  EXPECT_EQ(read.colors[7][1], 100);
  fs::remove_all(dir);
}

// keep_triangles_near: exactly the triangles whose centroid is within the radius of a point
// (brute force over random triangles and points, grid cells of the radius straddled), with the
// unused vertices dropped and the indices, colours and normals following.
TEST(IsoSurface, KeepTrianglesNearPointsIsExactAndCompacts) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  TriangleMesh mesh;
  std::vector<Eigen::Vector3f> normals;
  for (int t = 0; t < 400; ++t) {
    const Eigen::Vector3f c(u(rng), u(rng), u(rng));
    for (int k = 0; k < 3; ++k) {
      mesh.vertices.push_back(c + 0.02f * Eigen::Vector3f(u(rng), u(rng), u(rng)));
      mesh.colors.push_back({static_cast<std::uint8_t>(t % 256), static_cast<std::uint8_t>(k), 7});
      normals.push_back(Eigen::Vector3f(static_cast<float>(t), static_cast<float>(k), 0.0f));
    }
    const std::uint32_t v = static_cast<std::uint32_t>(3 * t);
    mesh.triangles.push_back({v, v + 1, v + 2});
  }
  std::vector<Eigen::Vector3f> points;
  for (int i = 0; i < 150; ++i) points.emplace_back(u(rng), u(rng), u(rng));
  const float radius = 0.15f;
  std::vector<int> expected;  // triangle indices that must stay, in order
  for (int t = 0; t < 400; ++t) {
    const auto& tri = mesh.triangles[static_cast<std::size_t>(t)];
    const Eigen::Vector3f c = (mesh.vertices[tri[0]] + mesh.vertices[tri[1]] + mesh.vertices[tri[2]]) / 3.0f;
    bool near = false;
    for (const auto& p : points) near = near || (p - c).squaredNorm() <= radius * radius;
    if (near) expected.push_back(t);
  }
  ASSERT_GT(expected.size(), 20u);
  ASSERT_LT(expected.size(), 380u);
  TriangleMesh kept = mesh;
  std::vector<Eigen::Vector3f> kept_normals = normals;
  EXPECT_EQ(keep_triangles_near(points, radius, kept, kept_normals), 400 - expected.size());
  ASSERT_EQ(kept.triangles.size(), expected.size());
  ASSERT_EQ(kept.vertices.size(), 3 * expected.size());  // no vertex is shared here
  ASSERT_EQ(kept.colors.size(), kept.vertices.size());
  ASSERT_EQ(kept_normals.size(), kept.vertices.size());
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const auto& before = mesh.triangles[static_cast<std::size_t>(expected[i])];
    for (int k = 0; k < 3; ++k) {
      const std::uint32_t v = kept.triangles[i][static_cast<std::size_t>(k)];
      ASSERT_LT(v, kept.vertices.size());
      EXPECT_EQ(kept.vertices[v], mesh.vertices[before[static_cast<std::size_t>(k)]]);
      EXPECT_EQ(kept.colors[v], mesh.colors[before[static_cast<std::size_t>(k)]]);
      EXPECT_EQ(kept_normals[v], normals[before[static_cast<std::size_t>(k)]]);
    }
  }
  // A shared vertex survives while one triangle uses it.
  TriangleMesh fan;
  fan.vertices = {Eigen::Vector3f(0, 0, 0), Eigen::Vector3f(1, 0, 0), Eigen::Vector3f(0, 1, 0),
                  Eigen::Vector3f(10, 0, 0), Eigen::Vector3f(10, 1, 0)};
  fan.triangles = {{0, 1, 2}, {0, 3, 4}};
  std::vector<Eigen::Vector3f> no_normals;
  EXPECT_EQ(keep_triangles_near({Eigen::Vector3f(0.3f, 0.3f, 0.0f)}, 0.1f, fan, no_normals), 1u);
  ASSERT_EQ(fan.triangles.size(), 1u);
  EXPECT_EQ(fan.vertices.size(), 3u);
  EXPECT_TRUE(no_normals.empty());
  // No points, or no radius: nothing stays.
  TriangleMesh a = mesh, b = mesh;
  std::vector<Eigen::Vector3f> na = normals, nb = normals;
  EXPECT_EQ(keep_triangles_near({}, radius, a, na), 400u);
  EXPECT_TRUE(a.vertices.empty() && a.triangles.empty() && na.empty());
  EXPECT_EQ(keep_triangles_near(points, 0.0f, b, nb), 400u);
}

TEST(IsoSurface, EmptyInputAndBadLatticesAreNamed) {
  SphereDensity sphere;
  const DensityQuery query = [&](const std::vector<float>& p, std::vector<float>& d) { return sphere(p, d); };
  IsoSurfaceLattice lattice;
  lattice.grid_resolution = 16;
  lattice.cells_per_axis = 32;
  TriangleMesh mesh;
  std::vector<Eigen::Vector3f> normals;
  ASSERT_TRUE(extract_iso_surface({}, lattice, query, mesh, normals).is_ok());
  EXPECT_TRUE(mesh.vertices.empty());
  EXPECT_EQ(sphere.calls, 0);
  // A cell wholly inside or outside the sphere has no surface.
  ASSERT_TRUE(extract_iso_surface({8 + 16 * (8 + 16 * 8)}, lattice, query, mesh, normals).is_ok());
  EXPECT_TRUE(mesh.triangles.empty());
  lattice.cells_per_axis = 40;
  Status s = extract_iso_surface({0}, lattice, query, mesh, normals);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("multiple of the occupancy grid"), std::string::npos) << s.message();
  lattice.cells_per_axis = 32;
  s = extract_iso_surface({16 * 16 * 16}, lattice, query, mesh, normals);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("outside cascade 0"), std::string::npos) << s.message();
  const DensityQuery short_query = [](const std::vector<float>&, std::vector<float>& d) {
    d.assign(3, 0.0f);
    return Status::ok();
  };
  s = extract_iso_surface({0}, lattice, short_query, mesh, normals);
  EXPECT_EQ(s.code(), StatusCode::internal);
  const DensityQuery failing = [](const std::vector<float>&, std::vector<float>&) {
    return Status::unavailable("backend gone");
  };
  EXPECT_EQ(extract_iso_surface({0}, lattice, failing, mesh, normals).code(), StatusCode::unavailable);
  // A mesh the PLY writer cannot write is refused before anything is written.
  TriangleMesh broken;
  broken.vertices = {Eigen::Vector3f(0, 0, 0), Eigen::Vector3f(1, 0, 0)};
  broken.triangles = {{0, 1, 2}};
  const std::string dir = temp_dir("iso_bad");
  EXPECT_EQ(write_mesh_ply(dir + "/m.ply", broken).code(), StatusCode::invalid_argument);
  broken.vertices.push_back(Eigen::Vector3f(0, std::nanf(""), 0));
  EXPECT_EQ(write_mesh_ply(dir + "/m.ply", broken).code(), StatusCode::invalid_argument);
  EXPECT_FALSE(fs::exists(dir + "/m.ply"));
  fs::remove_all(dir);
}

// ---------------------------------------------------------------------------------------------
// Field space

TEST(FieldSpace, AabbMapsToUnitCube) {
  BoundsOptions o;
  o.aabb = {-1, -2, -3, 1, 2, 3};
  o.cascades = 0;
  SceneBounds b;
  ASSERT_TRUE(compute_scene_bounds(o, {}, {}, b).is_ok());
  EXPECT_EQ(b.source, BoundsSource::aabb);
  const WorldToField w = make_world_to_field(o, b, {Eigen::Vector3d(0, 0, 0)});
  EXPECT_NEAR(w.scale, 1.0 / 6.0, 1e-12);
  EXPECT_LT((w.to_field(Eigen::Vector3d(0, 0, 0)) - Eigen::Vector3d::Constant(0.5)).norm(), 1e-12);
  // The longest axis spans exactly [0, 1]; the others sit centred inside it.
  EXPECT_NEAR(w.to_field(Eigen::Vector3d(0, 0, -3)).z(), 0.0, 1e-12);
  EXPECT_NEAR(w.to_field(Eigen::Vector3d(0, 0, 3)).z(), 1.0, 1e-12);
  EXPECT_NEAR(w.to_field(Eigen::Vector3d(1, 0, 0)).x(), 0.5 + 1.0 / 6.0, 1e-12);
  const Eigen::Vector3d p(0.3, -1.7, 2.2);
  EXPECT_LT((w.to_world(w.to_field(p)) - p).norm(), 1e-12);
  // The camera at the centre needs no extra cascade; one spare is added.
  EXPECT_EQ(w.cascades, 2);
}

TEST(FieldSpace, SparsePointsGiveRobustBoxIncludingCameras) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < 2000; ++i) points.emplace_back(4 * u(rng) - 2, 2 * u(rng) - 1, 1 + 3 * u(rng));  // [-2,2]x[-1,1]x[1,4]
  points.emplace_back(500, 0, 0);  // stray triangulations
  points.emplace_back(0, -300, 0);
  points.emplace_back(std::nan(""), 0, 0);
  BoundsOptions o;
  o.margin = 0.0;
  o.point_quantile = 0.01;
  SceneBounds b;
  const std::vector<Eigen::Vector3d> cams{Eigen::Vector3d(0, 0, -1)};
  ASSERT_TRUE(compute_scene_bounds(o, points, cams, b).is_ok());
  EXPECT_EQ(b.source, BoundsSource::sparse_points);
  EXPECT_NEAR(b.content.min.x(), -2, 0.1);
  EXPECT_NEAR(b.content.max.x(), 2, 0.1);
  EXPECT_NEAR(b.content.max.y(), 1, 0.1);
  EXPECT_NEAR(b.content.min.z(), -1, 1e-12);  // the camera extends the box
  EXPECT_NEAR(b.content.max.z(), 4, 0.1);
  const WorldToField w = make_world_to_field(o, b, cams);
  EXPECT_NEAR(w.scale, 1.0 / 5.0, 0.01);  // longest side: z from -1 to 4
  // Margin 0: only the 1% tails per axis and side fall outside cascade 0.
  int inside = 0;
  for (int i = 0; i < 2000; ++i) inside += w.inside_cascade(w.to_field(points[i]), 0);
  EXPECT_GT(inside, 1900);
  EXPECT_LT(inside, 2000);
}

// A room 6 x 3 x 5 m scanned from inside: the first views (cameras near the centre, looking at
// +x) see only the wall at x = 3. The points' box leaves out the rest of the room, which the later
// views see; the view sphere (the first views' 98 % distance around each camera) holds it.
TEST(FieldSpace, ViewSphereHoldsARoomSeenFromInside) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<Eigen::Vector3d> wall;
  for (int i = 0; i < 3000; ++i) wall.emplace_back(3.0, 1.6 * u(rng) - 0.8, 2.4 * u(rng) - 1.2);
  const std::vector<Eigen::Vector3d> cams{Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(0.2, 0.05, 0.1)};
  BoundsOptions o;
  o.margin = 0.0;
  SceneBounds points_only, sphere;
  ASSERT_TRUE(compute_scene_bounds(o, wall, cams, points_only).is_ok());
  o.view_sphere = true;
  ASSERT_TRUE(compute_scene_bounds(o, wall, cams, sphere).is_ok());
  EXPECT_EQ(sphere.source, BoundsSource::sparse_points);
  const Aabb room{Eigen::Vector3d(-3, -1.5, -2.5), Eigen::Vector3d(3, 1.5, 2.5)};
  // Without the option the box ends at the cameras (x >= 0): half the room is outside.
  EXPECT_NEAR(points_only.content.min.x(), 0.0, 1e-12);
  // The radius is the 98 % quantile of the wall's distances to the nearest camera: between the
  // wall's nearest distance (2.8 m, from the second camera) and its farthest corner (3.4 m).
  const double radius = sphere.content.max.x() - 0.2;
  EXPECT_GT(radius, 3.0);
  EXPECT_LT(radius, 3.4);
  EXPECT_NEAR(sphere.content.min.x(), -radius, 1e-12);
  EXPECT_NEAR(sphere.content.min.y(), -radius, 1e-12);
  EXPECT_NEAR(sphere.content.max.z(), 0.1 + radius, 1e-12);
  for (int axis = 0; axis < 3; ++axis) {
    EXPECT_LE(sphere.content.min[axis], room.min[axis]) << axis;
    EXPECT_GE(sphere.content.max[axis], room.max[axis]) << axis;
  }
  // The field cube holds the whole room in cascade 0.
  const WorldToField w = make_world_to_field(o, sphere, cams);
  const WorldToField points_field = make_world_to_field(o, points_only, cams);
  for (int corner = 0; corner < 8; ++corner) {
    const Eigen::Vector3d p(corner & 1 ? room.max.x() : room.min.x(), corner & 2 ? room.max.y() : room.min.y(),
                            corner & 4 ? room.max.z() : room.min.z());
    EXPECT_TRUE(w.inside_cascade(w.to_field(p), 0)) << corner;
    // Without it, the far wall (x = -3) lies outside the field.
    if (!(corner & 1)) {
      EXPECT_FALSE(points_field.inside_cascade(points_field.to_field(p), 0)) << corner;
    }
  }
}

TEST(FieldSpace, CameraCentreFallbackWithoutPoints) {
  BoundsOptions o;
  o.fallback_margin_m = 1.5;
  const std::vector<Eigen::Vector3d> cams{Eigen::Vector3d(0, 0, 0), Eigen::Vector3d(1, 0.5, 0)};
  SceneBounds b;
  // Fewer than min_points sparse points count as none.
  ASSERT_TRUE(compute_scene_bounds(o, {Eigen::Vector3d(9, 9, 9)}, cams, b).is_ok());
  EXPECT_EQ(b.source, BoundsSource::camera_centres);
  EXPECT_LT((b.content.min - Eigen::Vector3d(-1.5, -1.5, -1.5)).norm(), 1e-12);
  EXPECT_LT((b.content.max - Eigen::Vector3d(2.5, 2.0, 1.5)).norm(), 1e-12);
  const WorldToField w = make_world_to_field(o, b, cams);
  EXPECT_NEAR(w.scale, 0.25, 1e-12);
  for (const auto& c : cams) {
    EXPECT_TRUE(w.inside_cascade(w.to_field(c), 0));
  }
  // Nothing at all: a clear error, not a box at the origin.
  EXPECT_EQ(compute_scene_bounds(o, {}, {}, b).code(), StatusCode::failed_precondition);
}

TEST(FieldSpace, CascadesGrowUntilTheCamerasAreInside) {
  BoundsOptions o;
  o.aabb = {-0.5, -0.5, -0.5, 0.5, 0.5, 0.5};
  o.cascades = 0;
  SceneBounds b;
  ASSERT_TRUE(compute_scene_bounds(o, {}, {}, b).is_ok());
  // A camera 3 m away: field distance 3 from the centre needs half side >= 3 -> cascade 3 (side 8).
  const WorldToField w = make_world_to_field(o, b, {Eigen::Vector3d(3, 0, 0)});
  EXPECT_EQ(w.cascades, 5);
  EXPECT_TRUE(w.inside_cascade(w.to_field(Eigen::Vector3d(3, 0, 0)), 3));
  EXPECT_FALSE(w.inside_cascade(w.to_field(Eigen::Vector3d(3, 0, 0)), 2));
  o.cascades = 1;
  EXPECT_EQ(make_world_to_field(o, b, {Eigen::Vector3d(3, 0, 0)}).cascades, 1);
}

TEST(FieldSpace, MalformedAabbIsRejected) {
  BoundsOptions o;
  SceneBounds b;
  o.aabb = {0, 0, 0, 1, 1};
  EXPECT_EQ(compute_scene_bounds(o, {}, {}, b).code(), StatusCode::invalid_argument);
  o.aabb = {0, 0, 0, 1, -1, 1};
  EXPECT_EQ(compute_scene_bounds(o, {}, {}, b).code(), StatusCode::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// RayFrame packing

Camera tum_camera() {
  Camera c;
  c.model = CameraModel::pinhole_radtan;
  c.width = 64;
  c.height = 48;
  c.fx = 52.0;
  c.fy = 51.5;
  c.cx = 31.7;
  c.cy = 24.4;
  c.distortion = {0.2624, -0.9531, -0.0054, 0.0026, 1.1633};
  return c;
}

TEST(RayFrames, RaysReprojectToTheirPixelThroughCameraH) {
  const Camera cam = tum_camera();
  const SE3 pose(Eigen::Quaterniond(Eigen::AngleAxisd(0.7, Eigen::Vector3d(0.3, -1, 0.2).normalized())),
                 Eigen::Vector3d(1.0, -0.5, 2.0));
  WorldToField w;
  w.scale = 0.37;
  w.offset = Eigen::Vector3d(0.1, 0.6, 0.4);
  const RayFrame f = make_ray_frame(cam, pose, w, 4096, kNoDepth);
  EXPECT_EQ(f.width, 64u);
  EXPECT_EQ(f.height, 48u);
  EXPECT_EQ(f.pixel_offset, 4096u);
  EXPECT_EQ(f.depth_offset, kNoDepth);
  EXPECT_FLOAT_EQ(f.depth_to_field, 0.37f);
  EXPECT_FLOAT_EQ(f.distortion[0], 0.2624f);
  const Eigen::Vector3d origin_expected = w.to_field(pose.translation());
  for (double v : {0.0, 10.0, 23.5, 47.0}) {
    for (double u : {0.0, 17.0, 31.7, 63.0}) {
      Eigen::Vector3d o, d;
      ray_frame_ray(f, u, v, o, d);
      EXPECT_LT((o - origin_expected).norm(), 1e-6);
      EXPECT_NEAR(d.norm(), 1.0, 1e-9);
      // A point 2.5 field units along the ray, back in the world and in the camera, projects
      // (with distortion) onto the pixel the ray came from.
      const Eigen::Vector3d p_world = w.to_world(o + 2.5 * d);
      const Eigen::Vector2d uv = cam.project(pose.inverse() * p_world);
      EXPECT_NEAR(uv.x(), u, 2e-3);
      EXPECT_NEAR(uv.y(), v, 2e-3);
    }
  }
  // A pinhole camera's distortion is not packed even when coefficients are set.
  Camera pin = cam;
  pin.model = CameraModel::pinhole;
  const RayFrame g = make_ray_frame(pin, pose, w);
  for (float k : g.distortion) {
    EXPECT_EQ(k, 0.0f);
  }
}

TEST(RayFrames, TrainingOrderWeightsTheNewestUp) {
  // 20 frames, the 4 newest should get ~40% of uniform draws.
  const auto order = training_frame_order(20, 4, 0.4);
  std::size_t recent = 0;
  for (auto i : order) {
    ASSERT_LT(i, 20u);
    if (i >= 16) ++recent;
  }
  for (std::uint32_t i = 0; i < 20; ++i) EXPECT_NE(std::find(order.begin(), order.end(), i), order.end());
  EXPECT_NEAR(static_cast<double>(recent) / order.size(), 0.4, 0.05);
  // Already above the share, or everything is recent: no repeats.
  EXPECT_EQ(training_frame_order(4, 4, 0.5).size(), 4u);
  EXPECT_EQ(training_frame_order(10, 5, 0.3).size(), 10u);
  EXPECT_EQ(training_frame_order(10, 0, 0.9).size(), 10u);
}

TEST(RayFrames, Rgba8FromRgbAndGrey) {
  ColorImage rgb(2, 1, 3);
  rgb.at(0, 0, 0) = 10;
  rgb.at(0, 0, 1) = 20;
  rgb.at(0, 0, 2) = 30;
  rgb.at(1, 0, 2) = 200;
  const auto a = to_rgba8(rgb);
  EXPECT_EQ(a, (std::vector<std::uint8_t>{10, 20, 30, 255, 0, 0, 200, 255}));
  ColorImage grey(1, 1, 1, 77);
  EXPECT_EQ(to_rgba8(grey), (std::vector<std::uint8_t>{77, 77, 77, 255}));
}

// ---------------------------------------------------------------------------------------------
// Snapshots

Snapshot sample_snapshot() {
  Snapshot s;
  s.field.grid.log2_table_size = 14;
  s.field.grid.per_level_scale = 1.3819128799677;
  s.grid_resolution = 16;
  s.config_text = "levels: 16\n";
  s.world_to_field.scale = 0.123456789;
  s.world_to_field.offset = Eigen::Vector3d(0.1, 0.2, 0.3);
  s.world_to_field.cascades = 2;
  s.steps = 77;
  s.adam_steps = 76;
  s.rays_per_step = 1234.5;
  s.loss = 0.0125;
  for (int i = 0; i < 1000; ++i) s.params.push_back(std::sin(i * 0.37f));
  s.adam_m = s.params;
  s.adam_v.assign(1000, 1e-7f);
  s.grid_density.assign(2 * 16 * 16 * 16, 0.5f);
  s.grid_density[17] = 123.0f;
  s.grid_bitfield.assign(2 * 16 * 16 * 16 / 8, 0x5A);
  s.counters.assign(2 * 16 * 16 * 16, 3);
  SnapshotKeyframe k;
  k.id = 42;
  k.T_world_cam = SE3(Eigen::Quaterniond(0.5, 0.5, -0.5, 0.5), Eigen::Vector3d(1, 2, 3));
  k.camera = tum_camera();
  k.timestamp = 1305031102.175304;  // a TUM-style epoch stamp: all its digits must survive
  s.keyframes.push_back(k);
  // A second keyframe with pixels (RGB and depth), as a map that can resume training saves.
  SnapshotKeyframe k2 = k;
  k2.id = 43;
  k2.timestamp = std::numeric_limits<double>::quiet_NaN();  // unknown stays unknown
  k2.camera.width = 5;
  k2.camera.height = 4;
  s.keyframes.push_back(k2);
  s.pixels.resize(2);  // none for keyframe 42
  SnapshotPixels& p = s.pixels[1];
  p.color = ColorImage(5, 4, 3);
  for (std::size_t i = 0; i < p.color.size(); ++i) p.color.data()[i] = static_cast<std::uint8_t>(7 * i + 1);
  p.depth = DepthImage(5, 4, 1);
  for (std::size_t i = 0; i < p.depth.size(); ++i) p.depth.data()[i] = 0.25f * static_cast<float>(i);
  return s;
}

TEST(Snapshot, RoundTripsExactly) {
  const std::string dir = temp_dir("snapshot");
  const Snapshot s = sample_snapshot();
  ASSERT_TRUE(write_snapshot(dir + "/a.snapshot", s).is_ok());
  EXPECT_FALSE(fs::exists(dir + "/a.snapshot.tmp"));
  Snapshot r;
  ASSERT_TRUE(read_snapshot(dir + "/a.snapshot", r).is_ok());
  EXPECT_TRUE(same_shape(r.field, s.field));
  EXPECT_EQ(r.grid_resolution, 16);
  EXPECT_EQ(r.config_text, s.config_text);
  EXPECT_EQ(r.world_to_field.scale, s.world_to_field.scale);
  EXPECT_EQ(r.world_to_field.offset, s.world_to_field.offset);
  EXPECT_EQ(r.world_to_field.cascades, 2);
  EXPECT_EQ(r.steps, 77u);
  EXPECT_EQ(r.adam_steps, 76u);
  EXPECT_EQ(r.rays_per_step, 1234.5);
  EXPECT_EQ(r.loss, 0.0125);
  EXPECT_EQ(r.params, s.params);
  EXPECT_EQ(r.adam_m, s.adam_m);
  EXPECT_EQ(r.adam_v, s.adam_v);
  EXPECT_EQ(r.grid_density, s.grid_density);
  EXPECT_EQ(r.grid_bitfield, s.grid_bitfield);
  EXPECT_EQ(r.counters, s.counters);
  ASSERT_EQ(r.keyframes.size(), 2u);
  EXPECT_EQ(r.keyframes[0].id, 42u);
  ASSERT_EQ(r.pixels.size(), 2u);
  EXPECT_TRUE(r.pixels[0].color.empty());
  EXPECT_TRUE(r.pixels[0].depth.empty());
  const Snapshot original = sample_snapshot();
  EXPECT_EQ(r.keyframes[1].id, 43u);
  ASSERT_EQ(r.pixels[1].color.size(), 60u);
  EXPECT_EQ(r.pixels[1].color.channels(), 3);
  EXPECT_EQ(0, std::memcmp(r.pixels[1].color.data(), original.pixels[1].color.data(), 60));
  ASSERT_EQ(r.pixels[1].depth.size(), 20u);
  EXPECT_EQ(0, std::memcmp(r.pixels[1].depth.data(), original.pixels[1].depth.data(), 20 * sizeof(float)));
  EXPECT_LT((r.keyframes[0].T_world_cam.matrix() - s.keyframes[0].T_world_cam.matrix()).norm(), 1e-15);
  EXPECT_EQ(r.keyframes[0].camera.distortion, s.keyframes[0].camera.distortion);
  EXPECT_EQ(r.keyframes[0].camera.model, CameraModel::pinhole_radtan);
  EXPECT_EQ(r.keyframes[0].timestamp, 1305031102.175304);  // version 3
  EXPECT_TRUE(std::isnan(r.keyframes[1].timestamp));
  fs::remove_all(dir);
}

std::string read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}
void write_bytes(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

TEST(Snapshot, TruncatedCorruptForeignAndOtherVersionAreRefused) {
  const std::string dir = temp_dir("snapshot_bad");
  const std::string path = dir + "/a.snapshot";
  ASSERT_TRUE(write_snapshot(path, sample_snapshot()).is_ok());
  const std::string good = read_bytes(path);
  Snapshot r;
  r.steps = 5;  // must stay untouched by every failed read

  write_bytes(path, good.substr(0, good.size() - 100));
  Status s = read_snapshot(path, r);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("truncated"), std::string::npos) << s.message();

  std::string corrupt = good;
  corrupt[corrupt.size() / 2] ^= 0x01;
  write_bytes(path, corrupt);
  s = read_snapshot(path, r);
  EXPECT_NE(s.message().find("checksum"), std::string::npos) << s.message();

  std::string other = good;
  other[8] = 4;  // version 4 (little-endian u32 after the magic): newer than this plugin
  write_bytes(path, other);
  s = read_snapshot(path, r);
  EXPECT_NE(s.message().find("version 4"), std::string::npos) << s.message();

  // Versions 1 (before keyframe pixels) and 2 (before keyframe timestamps) still read. Each
  // keyframe of a pixel-less snapshot ends with its timestamp (f64) and two empty pixel markers
  // (i32 0, i32 0): version 2 drops the timestamp, version 1 all 16 bytes; then re-signed.
  for (const std::uint32_t version : {1u, 2u}) {
    SCOPED_TRACE("version " + std::to_string(version));
    Snapshot old = sample_snapshot();
    old.pixels.clear();
    ASSERT_TRUE(write_snapshot(path, old).is_ok());
    std::string bytes = read_bytes(path);
    const std::size_t header = 8 + 4 + 8;
    std::string payload = bytes.substr(header, bytes.size() - header - 8);
    const std::size_t tail = 8 + 8;  // timestamp, pixel markers
    const std::size_t drop = version == 1 ? tail : 8;
    const std::size_t second_end = payload.size();
    const std::size_t keyframe_bytes = 8 + 7 * 8 + 3 * 4 + 4 * 8 + 5 * 8 + tail;
    const std::size_t first_end = second_end - keyframe_bytes;
    payload.erase(second_end - tail, drop);
    payload.erase(first_end - tail, drop);
    std::uint64_t size = payload.size(), hash = 1469598103934665603ull;
    for (unsigned char c : payload) hash = (hash ^ c) * 1099511628211ull;
    std::string old_bytes = bytes.substr(0, 8);
    old_bytes.append(reinterpret_cast<const char*>(&version), 4);
    old_bytes.append(reinterpret_cast<const char*>(&size), 8);
    old_bytes += payload;
    old_bytes.append(reinterpret_cast<const char*>(&hash), 8);
    write_bytes(path, old_bytes);
    Snapshot read_old;
    const Status ok = read_snapshot(path, read_old);
    EXPECT_TRUE(ok.is_ok()) << ok.to_string();
    ASSERT_EQ(read_old.keyframes.size(), 2u);
    EXPECT_EQ(read_old.keyframes[1].id, 43u);
    EXPECT_TRUE(read_old.pixels.empty() || read_old.pixels[1].color.empty());
    EXPECT_TRUE(std::isnan(read_old.keyframes[0].timestamp)) << "no timestamps before version 3";
    EXPECT_EQ(read_old.keyframes[0].camera.distortion, old.keyframes[0].camera.distortion);
  }

  write_bytes(path, "tsdf.vdb is something else entirely");
  s = read_snapshot(path, r);
  EXPECT_NE(s.message().find("magic"), std::string::npos) << s.message();

  EXPECT_EQ(read_snapshot(dir + "/missing.snapshot", r).code(), StatusCode::not_found);
  EXPECT_EQ(r.steps, 5u);
  fs::remove_all(dir);
}

// ---------------------------------------------------------------------------------------------
// The plugin with a host

// ---- Distortion loss (mip-NeRF 360 Eq. 15, distortion_loss.h) ----

// Eq. 15 as written, O(n^2), in double: the reference for the O(n) prefix-sum form.
double distortion_by_definition(const std::vector<float>& t, const std::vector<float>& dt,
                                const std::vector<float>& density, float min_transmittance) {
  std::vector<double> w, mid;
  double T = 1.0;
  for (std::size_t i = 0; i < t.size() && T >= min_transmittance; ++i) {
    const double transmit = std::exp(-static_cast<double>(density[i]) * dt[i]);
    w.push_back(T * (1.0 - transmit));
    mid.push_back(t[i] + 0.5 * dt[i]);
    T *= transmit;
  }
  double loss = 0.0;
  for (std::size_t i = 0; i < w.size(); ++i) {
    for (std::size_t j = 0; j < w.size(); ++j) loss += w[i] * w[j] * std::abs(mid[i] - mid[j]);
    loss += w[i] * w[i] * dt[i] / 3.0;
  }
  return loss;
}

// A ray as the skip-voxel march makes it: runs of contiguous steps with gaps between them,
// densities from fog (0.5) to a surface (200 per field unit).
struct DistortionRay {
  std::vector<float> t, dt, density;
  explicit DistortionRay(unsigned seed, std::size_t n = 48) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(0.0f, 1.0f);
    float x = 0.05f;
    for (std::size_t i = 0; i < n; ++i) {
      const float step = 0.004f + 0.004f * u(rng);
      if (u(rng) < 0.15f) x += 0.05f * u(rng);  // a skipped empty cell
      t.push_back(x);
      dt.push_back(step);
      density.push_back(u(rng) < 0.1f ? 200.0f * u(rng) : 0.5f + 20.0f * u(rng));
      x += step;
    }
  }
};

TEST(DistortionLoss, PrefixSumFormEqualsEquationFifteen) {
  // One sample: only the interval's own term, w^2 dt / 3.
  const float t1 = 0.3f, dt1 = 0.01f, s1 = 50.0f;
  const double w1 = 1.0 - std::exp(-static_cast<double>(s1) * dt1);
  EXPECT_NEAR(distortion_loss_ray(&t1, &dt1, &s1, 1, 1e-4f, 1.0, nullptr), w1 * w1 * dt1 / 3.0, 1e-15);
  // Two opaque-ish samples 0.5 apart: 2 w1 w2 |m1 - m2| + the self terms.
  const float t2[2] = {0.1f, 0.6f}, dt2[2] = {0.01f, 0.01f}, s2[2] = {30.0f, 80.0f};
  const double tau0 = static_cast<double>(s2[0]) * dt2[0], tau1 = static_cast<double>(s2[1]) * dt2[1];  // ~0.3, 0.8
  const double a = 1.0 - std::exp(-tau0), b = std::exp(-tau0) * (1.0 - std::exp(-tau1));
  const double expected = 2.0 * a * b * (static_cast<double>(t2[1]) - t2[0]) + (a * a + b * b) * dt2[0] / 3.0;
  EXPECT_NEAR(distortion_loss_ray(t2, dt2, s2, 2, 1e-4f, 1.0, nullptr), expected, 1e-9);
  for (unsigned seed = 1; seed <= 20; ++seed) {
    const DistortionRay ray(seed);
    const double reference = distortion_by_definition(ray.t, ray.dt, ray.density, 1e-4f);
    const double fast = distortion_loss_ray(ray.t.data(), ray.dt.data(), ray.density.data(),
                                            static_cast<std::uint32_t>(ray.t.size()), 1e-4f, 1.0, nullptr);
    EXPECT_NEAR(fast, reference, 1e-12 + 1e-10 * reference) << "seed " << seed;
  }
}

// Central difference of loss(density) in density[k], the step relative to sigma_k (float steps,
// so the taken step is measured back in double).
template <typename Loss>
double density_central_difference(const std::vector<float>& density, std::uint32_t k, const Loss& loss) {
  const float h = 1e-3f * std::max(1.0f, density[k]);
  std::vector<float> plus = density, minus = density;
  plus[k] += h;
  minus[k] -= h;
  const double hp = static_cast<double>(plus[k]) - density[k], hm = static_cast<double>(density[k]) - minus[k];
  return (loss(plus) - loss(minus)) / (hp + hm);
}

TEST(DistortionLoss, DensityGradientMatchesCentralDifferences) {
  for (unsigned seed = 1; seed <= 10; ++seed) {
    DistortionRay ray(seed);
    const auto n = static_cast<std::uint32_t>(ray.t.size());
    std::vector<float> grad(n, 0.25f);  // the gradient is added to what is there
    distortion_loss_ray(ray.t.data(), ray.dt.data(), ray.density.data(), n, 1e-4f, 1.0, grad.data());
    double norm = 0.0, dot = 0.0, numeric_norm = 0.0, worst = 0.0;
    std::vector<double> numeric(n);
    for (std::uint32_t k = 0; k < n; ++k) {
      // Central differences of Eq. 15 by definition (double).
      numeric[k] = density_central_difference(ray.density, k, [&](const std::vector<float>& density) {
        return distortion_by_definition(ray.t, ray.dt, density, 1e-4f);
      });
      const double analytic = grad[k] - 0.25;
      norm += analytic * analytic;
      numeric_norm += numeric[k] * numeric[k];
      dot += analytic * numeric[k];
    }
    for (std::uint32_t k = 0; k < n; ++k)
      worst = std::max(worst, std::abs((grad[k] - 0.25) - numeric[k]));
    EXPECT_LT(worst, 1e-3 * std::sqrt(numeric_norm)) << "seed " << seed;
    EXPECT_GT(dot / std::sqrt(norm * numeric_norm), 0.99999) << "seed " << seed;
  }
}

// ---- Opacity prior (opacity_prior.h) ----

// The prior by definition (double): the ray's opacity from its weights, then H(O) or -ln O.
double opacity_prior_by_definition(OpacityPrior prior, const std::vector<float>& dt, const std::vector<float>& density) {
  double W = 0.0, T = 1.0;
  for (std::size_t i = 0; i < dt.size() && T >= 1e-4f; ++i) {
    const double transmit = std::exp(-static_cast<double>(density[i]) * dt[i]);
    W += T * (1.0 - transmit);
    T *= transmit;
  }
  return prior == OpacityPrior::entropy ? -(W * std::log(W) + (1.0 - W) * std::log(1.0 - W)) : -std::log(W);
}

// dL/dsigma of both priors against central differences of the definition on 10 rays of 12 samples
// whose opacity is between 0.1 and 0.95 (where the priors act), the gradient added to what the
// buffer holds; the batch is weight x the mean over rays; an opaque ray (O = 1 - 1e-9) and an
// empty one get no gradient; the entropy pushes a ray that is mostly opaque to more opacity and a
// mostly transparent one to less, -ln O pushes both to more.
TEST(OpacityPrior, DensityGradientMatchesCentralDifferences) {
  for (OpacityPrior prior : {OpacityPrior::entropy, OpacityPrior::log}) {
    for (unsigned seed = 1; seed <= 10; ++seed) {
      DistortionRay ray(seed, 12);
      for (auto& d : ray.density) d *= 0.05f + 0.3f * seed / 10.0f;  // opacities from ~0.1 to ~0.95
      const auto n = static_cast<std::uint32_t>(ray.dt.size());
      std::vector<float> grad(n, 0.25f);
      double O = 0;
      const double value = opacity_prior_ray(prior, ray.dt.data(), ray.density.data(), n, 1e-4f, 1.0, grad.data(), &O);
      ASSERT_GT(O, 0.05) << "seed " << seed;
      ASSERT_LT(O, 0.99) << "seed " << seed;
      EXPECT_NEAR(value, opacity_prior_by_definition(prior, ray.dt, ray.density), 1e-9);
      double worst = 0.0, numeric_norm = 0.0;
      for (std::uint32_t k = 0; k < n; ++k) {
        const double numeric = density_central_difference(ray.density, k, [&](const std::vector<float>& density) {
          return opacity_prior_by_definition(prior, ray.dt, density);
        });
        numeric_norm += numeric * numeric;
        worst = std::max(worst, std::abs((grad[k] - 0.25) - numeric));
      }
      EXPECT_LT(worst, 1e-3 * std::sqrt(numeric_norm)) << "seed " << seed;
      // The direction: dL/dsigma < 0 raises the opacity under gradient descent.
      const bool raises = grad[0] - 0.25f < 0.0f;
      EXPECT_EQ(raises, prior == OpacityPrior::log || O > 0.5) << "seed " << seed << ", opacity " << O;
    }
  }
  // Batch: weight x the mean over rays, gradient scaled alike; an empty and an opaque ray.
  DistortionRay a(3, 12), opaque(4, 12);
  for (auto& d : a.density) d *= 0.1f;
  for (auto& d : opaque.density) d = 1e4f;
  std::vector<float> dt = a.dt, density = a.density;
  dt.insert(dt.end(), opaque.dt.begin(), opaque.dt.end());
  density.insert(density.end(), opaque.density.begin(), opaque.density.end());
  const std::uint32_t ranges[6] = {0, 12, 12, 12, 24, 0};
  std::vector<float> grad(24, 0.0f), single(12, 0.0f);
  double mean_opacity = 0;
  const double batch = opacity_prior_batch(OpacityPrior::log, dt.data(), density.data(), ranges, 3, 1e-4f, 0.6,
                                           grad.data(), &mean_opacity);
  double O_a = 0;
  const double la = opacity_prior_ray(OpacityPrior::log, a.dt.data(), a.density.data(), 12, 1e-4f, 1.0, single.data(), &O_a);
  EXPECT_NEAR(batch, 0.6 * (la - std::log(1.0 - 1e-4) - std::log(1e-4)) / 3.0, 1e-9);
  EXPECT_NEAR(mean_opacity, (O_a + 1.0 + 0.0) / 3.0, 1e-6);
  for (int k = 0; k < 12; ++k) EXPECT_NEAR(grad[k], 0.6 / 3.0 * single[k], 1e-7);
  for (int k = 12; k < 24; ++k) EXPECT_EQ(grad[k], 0.0f);  // opaque: flat (clamped), and cut after sample 0
}

// distortion_normalization: L_dist / (W + eps)^2 (W = the ray's opacity). Its gradient against
// central differences of that quotient by definition, and against the closed form of a
// homogeneous medium filling [a, a + len): for a faint medium the weight is uniform and L / W^2 is
// the uniform distribution's mean |u - v| = len / 3, the largest any weight along that stretch can
// have. Eq. 15 itself falls quadratically as the medium fades (a ray lowers it by turning
// transparent); the normalised loss rises (it only falls when the weight concentrates).
TEST(DistortionLoss, NormalisedLossIgnoresOpacityAndItsGradientMatchesCentralDifferences) {
  const double eps = 0.05;
  const auto normalised_by_definition = [&](const DistortionRay& ray, const std::vector<float>& density) {
    double W = 0.0, T = 1.0;
    for (std::size_t i = 0; i < ray.t.size() && T >= 1e-4f; ++i) {
      const double transmit = std::exp(-static_cast<double>(density[i]) * ray.dt[i]);
      W += T * (1.0 - transmit);
      T *= transmit;
    }
    return distortion_by_definition(ray.t, ray.dt, density, 1e-4f) / ((W + eps) * (W + eps));
  };
  for (unsigned seed = 1; seed <= 10; ++seed) {
    DistortionRay ray(seed);
    const auto n = static_cast<std::uint32_t>(ray.t.size());
    std::vector<float> grad(n, 0.0f);
    const double value = distortion_loss_ray(ray.t.data(), ray.dt.data(), ray.density.data(), n, 1e-4f, 1.0, grad.data(),
                                             nullptr, eps);
    EXPECT_NEAR(value, normalised_by_definition(ray, ray.density), 1e-10 * (1.0 + value)) << "seed " << seed;
    double dot = 0.0, norm = 0.0, numeric_norm = 0.0, worst = 0.0;
    std::vector<double> numeric(n);
    for (std::uint32_t k = 0; k < n; ++k) {
      numeric[k] = density_central_difference(
          ray.density, k, [&](const std::vector<float>& density) { return normalised_by_definition(ray, density); });
      norm += static_cast<double>(grad[k]) * grad[k];
      numeric_norm += numeric[k] * numeric[k];
      dot += grad[k] * numeric[k];
    }
    for (std::uint32_t k = 0; k < n; ++k) worst = std::max(worst, std::abs(grad[k] - numeric[k]));
    EXPECT_LT(worst, 1e-3 * std::sqrt(numeric_norm)) << "seed " << seed;
    EXPECT_GT(dot / std::sqrt(norm * numeric_norm), 0.99999) << "seed " << seed;
  }
  // Homogeneous medium: 200 contiguous steps of 0.005 over [0.1, 1.1).
  const std::uint32_t n = 200;
  std::vector<float> t(n), dt(n, 0.005f);
  for (std::uint32_t i = 0; i < n; ++i) t[i] = 0.1f + 0.005f * static_cast<float>(i);
  const double len = 1.0;
  const auto losses = [&](float sigma, double normalize, double& opacity) {
    const std::vector<float> density(n, sigma);
    opacity = 1.0 - std::exp(-static_cast<double>(sigma) * len);
    return distortion_loss_ray(t.data(), dt.data(), density.data(), n, 1e-4f, 1.0, nullptr, nullptr, normalize);
  };
  double W_faint = 0, W_fog = 0;
  const double plain_faint = losses(0.01f, 0.0, W_faint), plain_fog = losses(1.0f, 0.0, W_fog);
  const double norm_faint = losses(0.01f, 1e-9, W_faint), norm_fog = losses(1.0f, 1e-9, W_fog);
  EXPECT_NEAR(norm_faint, len / 3.0, 0.01 * len / 3.0);  // uniform weight: mean |u - v| = len / 3
  EXPECT_LT(plain_faint, 0.01 * plain_fog);               // Eq. 15: fading the fog lowers it 100x+
  EXPECT_GT(norm_faint, norm_fog);                        // normalised: fading it raises it
  EXPECT_NEAR(norm_fog, plain_fog / (W_fog * W_fog), 1e-6 * norm_fog);
}

TEST(DistortionLoss, OpaqueRaysStopAndBatchesAverageOverRays) {
  // Behind an opaque sample (T < 1e-4 after it) nothing counts and nothing gets a gradient.
  DistortionRay ray(3, 20);
  ray.density[9] = 1e4f;
  const auto n = static_cast<std::uint32_t>(ray.t.size());
  std::vector<float> grad(n, 0.0f);
  const double full = distortion_loss_ray(ray.t.data(), ray.dt.data(), ray.density.data(), n, 1e-4f, 1.0, grad.data());
  const double front = distortion_loss_ray(ray.t.data(), ray.dt.data(), ray.density.data(), 10, 1e-4f, 1.0, nullptr);
  EXPECT_DOUBLE_EQ(full, front);
  for (std::uint32_t k = 10; k < n; ++k) EXPECT_EQ(grad[k], 0.0f) << k;
  // A batch: weight times the mean over its rays (empty rays count), gradient scaled alike.
  const DistortionRay a(4, 16), b(5, 24);
  std::vector<float> t = a.t, dt = a.dt, density = a.density;
  t.insert(t.end(), b.t.begin(), b.t.end());
  dt.insert(dt.end(), b.dt.begin(), b.dt.end());
  density.insert(density.end(), b.density.begin(), b.density.end());
  const std::uint32_t ranges[6] = {0, 16, 16, 0, 16, 24};
  std::vector<float> batch_grad(t.size(), 0.0f), grad_b(24, 0.0f);
  const double weight = 0.02;
  const double batch = distortion_loss_batch(t.data(), dt.data(), density.data(), ranges, 3, 1e-4f, weight, batch_grad.data());
  const double la = distortion_by_definition(a.t, a.dt, a.density, 1e-4f);
  const double lb = distortion_loss_ray(b.t.data(), b.dt.data(), b.density.data(), 24, 1e-4f, weight / 3.0, grad_b.data());
  EXPECT_NEAR(batch, weight * (la + lb) / 3.0, 1e-12);
  for (std::uint32_t k = 0; k < 24; ++k) EXPECT_EQ(batch_grad[16 + k], grad_b[k]) << k;
}

class TestHost : public HostContext {
 public:
  explicit TestHost(ComputeBackend* backend, std::string dir = "/tmp") : backend_(backend), dir_(std::move(dir)) {}
  void log(LogLevel, const std::string& message) noexcept override { lines.push_back(message); }
  bool log_enabled(LogLevel) const noexcept override { return true; }
  int thread_budget() const noexcept override { return 2; }
  std::string output_dir() const override { return dir_; }
  std::uint64_t seed() const noexcept override { return 11; }
  ComputeBackend* compute_backend() noexcept override { return backend_; }
  Status render_map(const std::string& name, const RenderRequest&, RenderResult&) override {
    return Status::not_found(name);
  }
  bool stop_requested() const noexcept override { return false; }
  std::vector<std::string> lines;

 private:
  ComputeBackend* backend_;
  std::string dir_;
};

ParamValue parse_value(ParamType type, const std::string& text) {
  switch (type) {
    case ParamType::boolean: return text == "true";
    case ParamType::integer: return static_cast<std::int64_t>(std::stoll(text));
    case ParamType::real: return std::stod(text);
    case ParamType::string: return text;
    case ParamType::real_list: {
      std::vector<double> v;
      std::string t = text;
      for (char& c : t)
        if (c == '[' || c == ']' || c == ',') c = ' ';
      std::istringstream in(t);
      double x;
      while (in >> x) v.push_back(x);
      return v;
    }
  }
  return text;
}

struct PluginDeleter {
  void operator()(Map* m) const { orbeez_plugin_exports::destroy(m); }
};
using MapPtr = std::unique_ptr<Map, PluginDeleter>;

ParamSet map_params(const std::map<std::string, std::string>& overrides = {}) {
  const PluginDescriptor* d = orbeez_plugin_exports::descriptor();
  ParamSet set;
  for (std::size_t i = 0; i < d->param_count; ++i) {
    const ParamSpec& s = d->params[i];
    auto it = overrides.find(s.name);
    set.set(s.name, parse_value(s.type, it != overrides.end() ? it->second : s.default_value));
  }
  for (const auto& kv : overrides) EXPECT_TRUE(set.has(kv.first)) << "unknown parameter " << kv.first;
  return set;
}

TEST(NerfMapPlugin, WithoutComputeBackendConfigureNamesTheFix) {
  TestHost host(nullptr);
  MapPtr map(static_cast<Map*>(orbeez_plugin_exports::create()));
  const Status s = map->configure(map_params(), host);
  EXPECT_EQ(s.code(), StatusCode::failed_precondition);
  EXPECT_NE(s.message().find("compute: {plugin: gpu_cpu}"), std::string::npos) << s.message();
  EXPECT_TRUE(map->stop().is_ok());
}

// ---------------------------------------------------------------------------------------------
// Depth read-outs (depth_readout.h)

// Samples of one ray through piecewise-constant density, weights by Eq. 5 (double, then f32).
struct SyntheticRay {
  std::vector<float> t, dt, w;
  double opacity = 0, mean = 0;
  template <typename Sigma>
  SyntheticRay(double t_end, double step, Sigma sigma) {
    double T = 1.0;
    for (double x = 0.5 * step; x < t_end; x += step) {
      const double alpha = 1.0 - std::exp(-sigma(x) * step);
      const double wi = T * alpha;
      T *= 1.0 - alpha;
      t.push_back(static_cast<float>(x));
      dt.push_back(static_cast<float>(step));
      w.push_back(static_cast<float>(wi));
      opacity += wi;
      mean += wi * x;
    }
    mean /= opacity;
  }
};

TEST(DepthReadout, MedianFindsTheSurfaceBehindFogWhereTheMeanDoesNot) {
  // A 2.2 m fog of 0.25 / m (opacity 0.42) in front of an opaque wall at 2.5 m, 1 cm steps, as
  // the young 7-Scenes field looks: the opacity-normalised mean lands ~0.5 m in front of the
  // wall, the median on it.
  const SyntheticRay fog_wall(4.0, 0.01, [](double x) { return x < 2.5 ? (x > 0.3 ? 0.25 : 0.0) : 200.0; });
  float median = 0;
  ASSERT_TRUE(depth_at_opacity(fog_wall.t.data(), fog_wall.dt.data(), fog_wall.w.data(),
                               static_cast<std::uint32_t>(fog_wall.t.size()), 0.5f, median));
  EXPECT_NEAR(median, 2.5, 0.01);
  EXPECT_LT(fog_wall.mean, 2.5 - 0.4);  // the read-out the median replaces
  // A homogeneous medium from 0: the opacity reaches 1/2 at exactly ln 2 / sigma, between
  // samples, whatever the step (the exponential inside the crossing step is exact).
  for (double step : {0.01, 0.1, 0.37}) {
    const SyntheticRay uniform(10.0, step, [](double) { return 0.8; });
    float d = 0;
    ASSERT_TRUE(depth_at_opacity(uniform.t.data(), uniform.dt.data(), uniform.w.data(),
                                 static_cast<std::uint32_t>(uniform.t.size()), 0.5f, d));
    EXPECT_NEAR(d, std::log(2.0) / 0.8, 1e-5) << "step " << step;
    ASSERT_TRUE(depth_at_opacity(uniform.t.data(), uniform.dt.data(), uniform.w.data(),
                                 static_cast<std::uint32_t>(uniform.t.size()), 0.9f, d));
    EXPECT_NEAR(d, std::log(10.0) / 0.8, 1e-5) << "step " << step;
  }
  // A ray that never reaches the level, an empty ray, a level outside (0, 1): no depth.
  const SyntheticRay thin(3.0, 0.05, [](double) { return 0.1; });  // opacity 0.26
  float untouched = -7.0f;
  EXPECT_FALSE(depth_at_opacity(thin.t.data(), thin.dt.data(), thin.w.data(),
                                static_cast<std::uint32_t>(thin.t.size()), 0.5f, untouched));
  EXPECT_FALSE(depth_at_opacity(nullptr, nullptr, nullptr, 0, 0.5f, untouched));
  EXPECT_FALSE(depth_at_opacity(fog_wall.t.data(), fog_wall.dt.data(), fog_wall.w.data(),
                                static_cast<std::uint32_t>(fog_wall.t.size()), 1.0f, untouched));
  EXPECT_EQ(untouched, -7.0f);
}

// ---------------------------------------------------------------------------------------------
// With the gpu_cpu backend

struct LoadedBackend {
  std::unique_ptr<orbeez::Registry> registry;
  std::unique_ptr<TestHost> host;
  orbeez::PluginPtr<ComputeBackend> backend;
  std::string why;
};

LoadedBackend load_gpu_cpu() {
  LoadedBackend b;
  try {
    b.registry = std::make_unique<orbeez::Registry>(std::vector<std::string>{NERF_TEST_PLUGIN_DIR});
    const orbeez::PluginInfo* info = b.registry->find("gpu_cpu");
    if (!info) {
      b.why = "the gpu_cpu plugin is not built (" NERF_TEST_PLUGIN_DIR "/orbeez_gpu_cpu.so); build target gpu_cpu";
      return b;
    }
    ParamSet params;
    for (const auto& p : info->params) params.set(p.name, parse_value(p.type, p.default_value));
    b.host = std::make_unique<TestHost>(nullptr);
    b.backend = b.registry->create_compute("gpu_cpu");
    const Status s = b.backend->configure(params, *b.host);
    if (!s.is_ok()) {
      b.why = "gpu_cpu configure: " + s.to_string();
      b.backend.reset();
      return b;
    }
    if (!b.backend->start().is_ok()) b.backend.reset();
  } catch (const std::exception& e) {
    b.why = std::string("gpu_cpu could not be loaded: ") + e.what();
    b.backend.reset();
  }
  return b;
}

#define REQUIRE_GPU_CPU(var)              \
  LoadedBackend var = load_gpu_cpu();     \
  if (!var.backend) GTEST_SKIP() << var.why

// A textured plane z = 2 m seen by cameras near the origin looking along +z: the test renders
// its exact colour and depth, so PSNR, Depth L1 and the dense cloud have known answers.
struct PlaneScene {
  Camera camera;
  double plane_z = 2.0;
  PlaneScene() {
    camera.width = 40;
    camera.height = 30;
    camera.fx = camera.fy = 34.0;
    camera.cx = 19.5;
    camera.cy = 14.5;
  }
  static Eigen::Vector3d texture(double x, double y) {
    const bool check = (static_cast<int>(std::floor(x / 0.25)) + static_cast<int>(std::floor(y / 0.25))) % 2 == 0;
    return Eigen::Vector3d(0.5 + 0.3 * std::sin(2.0 * x), 0.5 + 0.3 * std::cos(1.5 * y), check ? 0.8 : 0.2);
  }
  SE3 pose(int i, int n) const {
    const double a = 2.0 * 3.14159265358979 * i / n;
    const Eigen::Vector3d c(0.8 * std::cos(a), 0.8 * std::sin(a), 0.1 * std::sin(2 * a));
    // Look at a point on the plane near the centre, so views overlap but differ.
    const Eigen::Vector3d target(0.1 * std::cos(a + 1), 0.1 * std::sin(a + 1), plane_z);
    const Eigen::Vector3d z = (target - c).normalized();
    const Eigen::Vector3d x = Eigen::Vector3d(0, 1, 0).cross(z).normalized() * -1.0;
    const Eigen::Vector3d y = z.cross(x);
    Eigen::Matrix3d R;
    R << x, y, z;
    return SE3(R, c);
  }
  void image(const SE3& T_world_cam, ColorImage& color, DepthImage& depth) const {
    color = ColorImage(camera.width, camera.height, 3);
    depth = DepthImage(camera.width, camera.height, 1);
    for (int v = 0; v < camera.height; ++v) {
      for (int u = 0; u < camera.width; ++u) {
        const Eigen::Vector3d d_cam = camera.ray_direction(Eigen::Vector2d(u, v));
        const Eigen::Vector3d d = T_world_cam.rotation() * d_cam;
        const double t = (plane_z - T_world_cam.translation().z()) / d.z();
        const Eigen::Vector3d hit = T_world_cam.translation() + t * d;
        const Eigen::Vector3d c = texture(hit.x(), hit.y());
        for (int k = 0; k < 3; ++k) color.at(u, v, k) = static_cast<std::uint8_t>(std::lround(255 * c[k]));
        depth.at(u, v) = static_cast<float>(t * d_cam.z());
      }
    }
  }
  KeyframePtr keyframe(std::uint64_t id, const SE3& pose) const {
    auto k = std::make_shared<Keyframe>();
    k->id = id;
    k->frame_index = id;
    k->T_world_cam = pose;
    k->camera = camera;
    image(pose, k->color, k->depth);
    return k;
  }
  std::vector<SparsePoint> sparse_points() const {
    std::vector<SparsePoint> pts;
    std::uint64_t id = 0;
    for (double x = -1.3; x <= 1.31; x += 0.2)
      for (double y = -1.3; y <= 1.31; y += 0.2) pts.push_back(SparsePoint{id++, Eigen::Vector3d(x, y, plane_z), {{0, 0, 0}}, 2});
    return pts;
  }
};

double psnr(const FloatImage& render, const ColorImage& truth) {
  double se = 0;
  for (std::size_t i = 0; i < render.size(); ++i) {
    const double d = render.data()[i] - truth.data()[i] / 255.0;
    se += d * d;
  }
  return 10.0 * std::log10(1.0 / (se / render.size()));
}

// Small enough to train in seconds on two cores.
std::map<std::string, std::string> tiny_params() {
  return {{"log2_table_size", "15"}, {"levels", "8"},          {"base_resolution", "8"},
          {"finest_resolution", "256"}, {"hidden_width", "32"}, {"grid_resolution", "32"},
          {"samples_per_step", "16384"}, {"rays_per_step", "512"}, {"occupancy_warmup", "64"},
          {"seed", "5"}};
}

MapPtr make_map(TestHost& host, std::map<std::string, std::string> overrides = tiny_params()) {
  MapPtr map(static_cast<Map*>(orbeez_plugin_exports::create()));
  const Status s = map->configure(map_params(overrides), host);
  EXPECT_TRUE(s.is_ok()) << s.to_string();
  EXPECT_TRUE(map->start().is_ok());
  return map;
}

RenderRequest request_for(const Camera& camera, const SE3& pose) {
  RenderRequest r;
  r.camera = camera;
  r.T_world_cam = pose;
  return r;
}

TEST(NerfMapBackend, BadInputGivesClearStatus) {
  REQUIRE_GPU_CPU(b);
  TestHost host(b.backend.get());
  {
    // A mesh lattice that is no multiple of the occupancy grid is refused at configure, by name.
    auto params = tiny_params();
    params["mesh_resolution"] = "100";
    MapPtr bad_mesh(static_cast<Map*>(orbeez_plugin_exports::create()));
    const Status s = bad_mesh->configure(map_params(params), host);
    EXPECT_EQ(s.code(), StatusCode::invalid_argument);
    EXPECT_NE(s.message().find("mesh_resolution"), std::string::npos) << s.message();
  }
  MapPtr map = make_map(host);
  const PlaneScene scene;
  // Render before any keyframe: background, opacity 0, no depth.
  RenderResult r;
  ASSERT_TRUE(map->render(request_for(scene.camera, scene.pose(0, 4)), r).is_ok());
  ASSERT_EQ(r.opacity.width(), scene.camera.width);
  for (std::size_t i = 0; i < r.opacity.size(); ++i) {
    ASSERT_EQ(r.opacity.data()[i], 0.0f);
    ASSERT_EQ(r.depth.data()[i], 0.0f);
  }
  StepResult step;
  ASSERT_TRUE(map->step(StepBudget{0, 5}, step).is_ok());
  EXPECT_TRUE(step.idle);
  EXPECT_EQ(step.iterations, 0u);
  PointCloud cloud;
  EXPECT_TRUE(map->export_points(cloud).is_ok());
  EXPECT_TRUE(cloud.positions.empty());

  auto zero = std::make_shared<Keyframe>(*scene.keyframe(1, scene.pose(0, 4)));
  zero->color = ColorImage();
  Status s = map->add_keyframe(zero);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("no colour"), std::string::npos) << s.message();

  auto mismatched = std::make_shared<Keyframe>(*scene.keyframe(2, scene.pose(0, 4)));
  mismatched->color = ColorImage(20, 15, 3);
  s = map->add_keyframe(mismatched);
  EXPECT_NE(s.message().find("20x15 but its camera is 40x30"), std::string::npos) << s.message();

  auto bad_depth = std::make_shared<Keyframe>(*scene.keyframe(3, scene.pose(0, 4)));
  bad_depth->depth = DepthImage(3, 3, 1);
  EXPECT_EQ(map->add_keyframe(bad_depth).code(), StatusCode::invalid_argument);

  auto nan_pose = std::make_shared<Keyframe>(*scene.keyframe(4, scene.pose(0, 4)));
  nan_pose->T_world_cam = SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(std::nan(""), 0, 0));
  s = map->add_keyframe(nan_pose);
  EXPECT_NE(s.message().find("non-finite pose"), std::string::npos) << s.message();
  EXPECT_EQ(map->add_keyframe(nullptr).code(), StatusCode::invalid_argument);

  ASSERT_TRUE(map->add_keyframe(scene.keyframe(5, scene.pose(0, 4))).is_ok());
  EXPECT_EQ(map->add_keyframe(scene.keyframe(5, scene.pose(1, 4))).code(), StatusCode::invalid_argument);
  const PoseCorrection nan_fix{5, SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(0, std::nan(""), 0))};
  EXPECT_EQ(map->apply_corrections({nan_fix}).code(), StatusCode::invalid_argument);
  RenderRequest bad_cam = request_for(scene.camera, scene.pose(0, 4));
  bad_cam.camera.fx = 0;
  EXPECT_EQ(map->render(bad_cam, r).code(), StatusCode::invalid_argument);

  // No sparse points: the map still trains, with bounds around the camera centres.
  ASSERT_TRUE(map->step(StepBudget{0, 3}, step).is_ok());
  EXPECT_EQ(step.iterations, 3u);
  EXPECT_TRUE(std::isfinite(step.loss));
  bool fallback_logged = false;
  for (const auto& line : host.lines) fallback_logged = fallback_logged || line.find("camera centres") != std::string::npos;
  EXPECT_TRUE(fallback_logged);
  EXPECT_TRUE(map->stop().is_ok());
}

// The engine directly, to look at its RayFrames.
NerfOptions tiny_options() {
  NerfOptions o;
  o.field.grid.levels = 8;
  o.field.grid.log2_table_size = 15;
  o.field.grid.base_resolution = 8;
  o.field.grid.per_level_scale = std::exp(std::log(256.0 / 8.0) / 7.0);
  o.field.density_hidden = o.field.color_hidden = 32;
  o.grid_resolution = 32;
  o.target_samples = 16384;
  o.initial_rays = 512;
  o.occupancy_warmup = 64;
  o.seed = 5;
  return o;
}

TEST(NerfMapBackend, PoseCorrectionsMoveTheTrainingRays) {
  REQUIRE_GPU_CPU(b);
  const PlaneScene scene;
  NerfEngine engine(tiny_options(), *b.backend);
  ASSERT_TRUE(engine.add_sparse_points(scene.sparse_points()).is_ok());
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(engine.add_keyframe(scene.keyframe(10 + i, scene.pose(i, 3))).is_ok());
  StepResult r;
  ASSERT_TRUE(engine.step(StepBudget{0, 2}, r).is_ok());
  ASSERT_EQ(engine.training_frames().size(), 3u);
  EXPECT_EQ(engine.bounds_source(), BoundsSource::sparse_points);
  const SE3 moved = SE3(Eigen::Quaterniond(Eigen::AngleAxisd(0.2, Eigen::Vector3d::UnitY())), Eigen::Vector3d(0.5, 0, 0.3));
  ASSERT_TRUE(engine.apply_corrections({PoseCorrection{11, moved}, PoseCorrection{999, moved}}).is_ok());
  ASSERT_TRUE(engine.step(StepBudget{0, 1}, r).is_ok());
  const RayFrame expected = make_ray_frame(scene.camera, moved, engine.world_to_field());
  const RayFrame& got = engine.training_frames()[1];
  for (int i = 0; i < 9; ++i) EXPECT_FLOAT_EQ(got.R_field_cam[i], expected.R_field_cam[i]);
  for (int i = 0; i < 3; ++i) EXPECT_FLOAT_EQ(got.t_field_cam[i], expected.t_field_cam[i]);
  // The others did not move, and every frame points at its own pixels.
  const RayFrame first = make_ray_frame(scene.camera, scene.pose(0, 3), engine.world_to_field());
  for (int i = 0; i < 3; ++i) EXPECT_FLOAT_EQ(engine.training_frames()[0].t_field_cam[i], first.t_field_cam[i]);
  EXPECT_NE(engine.training_frames()[0].pixel_offset, engine.training_frames()[1].pixel_offset);
  EXPECT_EQ(engine.training_frames()[1].pixel_offset, 40u * 30u * 4u);
}

// The host exports a map's dense cloud and then saves it; save's mesh is culled to the same
// cloud. One field pass serves both while nothing changed, and every change makes a new one.
TEST(NerfMapBackend, DenseCloudIsComputedOncePerStateAndRecomputedAfterAnyChange) {
  REQUIRE_GPU_CPU(b);
  const PlaneScene scene;
  NerfOptions o = tiny_options();
  o.save_mesh = true;
  NerfEngine engine(o, *b.backend);
  ASSERT_TRUE(engine.add_sparse_points(scene.sparse_points()).is_ok());
  const int n = 6;
  for (int i = 0; i < n; ++i) ASSERT_TRUE(engine.add_keyframe(scene.keyframe(i, scene.pose(i, n))).is_ok());
  StepResult r;
  ASSERT_TRUE(engine.step(StepBudget{0, 120}, r).is_ok());
  EXPECT_EQ(engine.dense_cloud_passes(), 0u);

  // The kept cloud counts in the map's memory: before the first export none, then at least its
  // positions (world and field) and colours; memory_bytes is the keyframes' pixels, the cloud and
  // the backend's buffers.
  const auto stat = [&](const char* name) {
    MapStats st;
    EXPECT_TRUE(engine.stats(st).is_ok());
    if (std::string(name) == "memory_bytes") return static_cast<double>(st.memory_bytes);
    for (const auto& [key, value] : st.extra)
      if (key == name) return value;
    ADD_FAILURE() << "no stat " << name;
    return 0.0;
  };
  EXPECT_EQ(stat("dense_cloud_bytes"), 0.0);
  const double pixels = stat("memory_bytes") - stat("backend_memory_bytes");
  PointCloud first, second;
  ASSERT_TRUE(engine.export_points(first).is_ok());
  ASSERT_GT(first.positions.size(), 20u);
  ASSERT_EQ(first.colors.size(), first.positions.size());
  EXPECT_EQ(engine.dense_cloud_passes(), 1u);
  const double cloud_bytes = stat("dense_cloud_bytes");
  EXPECT_GE(cloud_bytes, static_cast<double>(first.positions.size() * (2 * sizeof(Eigen::Vector3f) + 3)));
  EXPECT_EQ(stat("memory_bytes") - stat("backend_memory_bytes"), pixels + cloud_bytes);
  ASSERT_TRUE(engine.export_points(second).is_ok());
  EXPECT_EQ(engine.dense_cloud_passes(), 1u);
  EXPECT_EQ(second.positions, first.positions);
  EXPECT_EQ(second.colors, first.colors);

  // save() after export_points: the mesh's culling takes the kept cloud.
  const std::string dir_a = temp_dir("cloud_cache_a");
  ASSERT_TRUE(engine.save(dir_a).is_ok());
  EXPECT_EQ(engine.dense_cloud_passes(), 1u);

  // Each change below makes the next export evaluate the field again.
  const auto changed = [&](const char* what) {
    const std::uint64_t before = engine.dense_cloud_passes();
    PointCloud c;
    ASSERT_TRUE(engine.export_points(c).is_ok()) << what;
    EXPECT_EQ(engine.dense_cloud_passes(), before + 1) << what;
  };
  ASSERT_TRUE(engine.step(StepBudget{0, 1}, r).is_ok());
  changed("a training step");
  ASSERT_TRUE(engine.apply_corrections({PoseCorrection{2, scene.pose(2, n)}}).is_ok());
  changed("a pose correction");
  ASSERT_TRUE(engine.add_keyframe(scene.keyframe(50, scene.pose(1, 2 * n))).is_ok());
  changed("a keyframe");
  ASSERT_TRUE(engine.add_sparse_points({SparsePoint{999, Eigen::Vector3d(0.05, 0.05, scene.plane_z), {{0, 0, 0}}, 2}}).is_ok());
  changed("a sparse point");
  ASSERT_TRUE(engine.set_pose_delta(3, Eigen::Vector3d(0.01, 0, 0), Eigen::Vector3d::Zero()).is_ok());
  changed("a photometric pose delta");
  engine.set_color_extrinsic(Eigen::Vector3d(0.01, 0, 0), Eigen::Vector3d::Zero());
  changed("the colour extrinsic");
  ASSERT_TRUE(engine.load(dir_a).is_ok());
  changed("a load");

  // save() alone takes a density-only pass (no colours); the export after it then needs the
  // colours and evaluates again; a save after that reuses the coloured cloud. Both saves write the
  // same mesh, byte for byte: the culling sees the same points either way.
  ASSERT_TRUE(engine.step(StepBudget{0, 1}, r).is_ok());
  const std::string dir_b = temp_dir("cloud_cache_b"), dir_c = temp_dir("cloud_cache_c");
  const std::uint64_t before_save = engine.dense_cloud_passes();
  ASSERT_TRUE(engine.save(dir_b).is_ok());
  EXPECT_EQ(engine.dense_cloud_passes(), before_save + 1);
  PointCloud coloured;
  ASSERT_TRUE(engine.export_points(coloured).is_ok());
  EXPECT_EQ(engine.dense_cloud_passes(), before_save + 2);
  ASSERT_TRUE(engine.save(dir_c).is_ok());
  EXPECT_EQ(engine.dense_cloud_passes(), before_save + 2);
  const std::string mesh_b = read_bytes(dir_b + "/mesh.ply"), mesh_c = read_bytes(dir_c + "/mesh.ply");
  EXPECT_GT(mesh_b.size(), 1000u);
  EXPECT_EQ(mesh_b, mesh_c);
  for (const std::string& d : {dir_a, dir_b, dir_c}) fs::remove_all(d);
}

// Trains the plane, then checks the render, the depth, the dense cloud and the snapshot.
TEST(NerfMapBackend, PlaneTrainsRendersTriangulatesAndRoundTrips) {
  REQUIRE_GPU_CPU(b);
  const std::string dir = temp_dir("plane");
  TestHost host(b.backend.get(), dir);
  auto params = tiny_params();
  params["grid_resolution"] = "64";
  // The mesh at the defaults (threshold 0.015, kept within 2 sub-cells of the dense cloud):
  // 90.8 % of its vertices within 5 cm of the plane, 55.4 % without the cloud's culling (below).
  // Before the culling this young field (800 steps, 8 levels) needed a threshold of 0.03 (69 %).
  MapPtr map = make_map(host, params);
  const PlaneScene scene;
  const int n = 12;
  ASSERT_TRUE(map->add_sparse_points(scene.sparse_points()).is_ok());
  for (int i = 0; i < n; ++i) ASSERT_TRUE(map->add_keyframe(scene.keyframe(i, scene.pose(i, n))).is_ok());

  // A held-out view between two keyframes.
  const SE3 held_out = scene.pose(1, 2 * n);
  ColorImage truth_color;
  DepthImage truth_depth;
  scene.image(held_out, truth_color, truth_depth);

  StepResult r;
  ASSERT_TRUE(map->step(StepBudget{0, 1}, r).is_ok());
  RenderResult before;
  ASSERT_TRUE(map->render(request_for(scene.camera, held_out), before).is_ok());
  const double psnr_before = psnr(before.color, truth_color);

  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_TRUE(map->step(StepBudget{0, 800}, r).is_ok());
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(r.iterations, 800u);
  RenderResult after;
  ASSERT_TRUE(map->render(request_for(scene.camera, held_out), after).is_ok());
  const double psnr_after = psnr(after.color, truth_color);
  const std::vector<double> errors = sorted_hit_depth_errors(after.depth, truth_depth);
  const double depth_err = std::accumulate(errors.begin(), errors.end(), 0.0);
  const std::size_t depth_n = errors.size();
  if (!errors.empty()) std::cout << "[ plane    ] depth error median " << errors[errors.size() / 2] << " m, p90 " << errors[errors.size() * 9 / 10] << " m\n";
  std::cout << "[ plane    ] PSNR " << psnr_before << " -> " << psnr_after << " dB, depth L1 "
            << depth_err / std::max<std::size_t>(1, depth_n) << " m over " << depth_n << " px, 800 steps in "
            << seconds << " s\n";
  EXPECT_GT(psnr_after, psnr_before + 10.0);
  EXPECT_GT(psnr_after, 20.0);
  EXPECT_GT(depth_n, after.depth.size() * 8 / 10);
  // Median: pixels near the image border see the plane outside the scene box (nothing to hit).
  ASSERT_FALSE(errors.empty());
  EXPECT_LT(errors[errors.size() / 2], 0.1);
  EXPECT_LT(depth_err / depth_n, 0.2);

  MapStats stats;
  ASSERT_TRUE(map->stats(stats).is_ok());
  EXPECT_EQ(stats.iterations, 801u);
  EXPECT_EQ(stats.keyframes, static_cast<std::uint64_t>(n));
  EXPECT_GT(stats.memory_bytes, 0u);

  // Ray-casting triangulation: the dense cloud lies on the plane (cells are 2.9 m / 64 = 4.5 cm).
  PointCloud cloud;
  ASSERT_TRUE(map->export_points(cloud).is_ok());
  ASSERT_GT(cloud.positions.size(), 50u);
  ASSERT_EQ(cloud.colors.size(), cloud.positions.size());
  std::size_t near = 0;
  for (const auto& p : cloud.positions) near += std::abs(p.z() - scene.plane_z) < 0.05;
  std::cout << "[ plane    ] dense cloud " << cloud.positions.size() << " points, " << 100.0 * near / cloud.positions.size()
            << "% within 5 cm of the plane\n";
  EXPECT_GT(static_cast<double>(near) / cloud.positions.size(), 0.8);

  // Snapshot: a fresh map loading it renders bit for bit the same.
  ASSERT_TRUE(map->save(dir).is_ok());
  // ... and save() wrote the field's surface as a mesh (mesh.h) in the triangulation's surface
  // cells (4.5 cm, grown by one) near the dense cloud: most of it on the plane. The rest is the
  // young field's fog near the plane (800 steps of a 8-level field), which the median depth
  // looks through.
  TriangleMesh mesh;
  ASSERT_TRUE(read_mesh_ply(dir + "/mesh.ply", mesh));
  ASSERT_GT(mesh.triangles.size(), 100u);
  ASSERT_EQ(mesh.colors.size(), mesh.vertices.size());
  std::size_t mesh_near = 0;
  for (const auto& v : mesh.vertices) mesh_near += std::abs(v.z() - scene.plane_z) < 0.05;
  std::cout << "[ plane    ] mesh " << mesh.vertices.size() << " vertices, " << mesh.triangles.size() << " triangles, "
            << 100.0 * mesh_near / mesh.vertices.size() << "% within 5 cm of the plane\n";
  EXPECT_GT(static_cast<double>(mesh_near) / mesh.vertices.size(), 0.8);
  {
    // The mesh is kept within mesh_cloud_subcells (2) sub-cells of the dense cloud; without that,
    // the grown ring's fog stays: more triangles, fewer of them on the plane.
    TestHost host_all(b.backend.get(), dir);
    auto all_params = params;
    all_params["mesh_cloud_subcells"] = "0";
    MapPtr all = make_map(host_all, all_params);
    ASSERT_TRUE(all->load(dir).is_ok());
    const std::string all_dir = temp_dir("plane_mesh_all");
    ASSERT_TRUE(all->save(all_dir).is_ok());
    TriangleMesh unculled;
    ASSERT_TRUE(read_mesh_ply(all_dir + "/mesh.ply", unculled));
    std::size_t unculled_near = 0;
    for (const auto& v : unculled.vertices) unculled_near += std::abs(v.z() - scene.plane_z) < 0.05;
    std::cout << "[ plane    ] mesh without the cloud's culling: " << unculled.triangles.size() << " triangles, "
              << 100.0 * unculled_near / unculled.vertices.size() << "% within 5 cm\n";
    EXPECT_GT(unculled.triangles.size(), mesh.triangles.size());
    EXPECT_LT(static_cast<double>(unculled_near) / unculled.vertices.size(),
              static_cast<double>(mesh_near) / mesh.vertices.size());
    fs::remove_all(all_dir);
  }
  TestHost host2(b.backend.get(), dir);
  MapPtr loaded = make_map(host2, params);
  ASSERT_TRUE(loaded->load(dir).is_ok());
  RenderResult again;
  ASSERT_TRUE(loaded->render(request_for(scene.camera, held_out), again).is_ok());
  ASSERT_EQ(again.color.size(), after.color.size());
  EXPECT_EQ(0, std::memcmp(again.color.data(), after.color.data(), after.color.size() * sizeof(float)));
  EXPECT_EQ(0, std::memcmp(again.depth.data(), after.depth.data(), after.depth.size() * sizeof(float)));
  MapStats loaded_stats;
  ASSERT_TRUE(loaded->stats(loaded_stats).is_ok());
  EXPECT_EQ(loaded_stats.iterations, 801u);
  EXPECT_EQ(loaded_stats.keyframes, static_cast<std::uint64_t>(n));
  // The dense cloud's sub-cells (export_subdivisions, default 4: 64 per surface cell) against one
  // point per cell: the same cells, many more points, as near the plane. The loaded map exports
  // the trained one's cloud exactly.
  PointCloud loaded_cloud;
  ASSERT_TRUE(loaded->export_points(loaded_cloud).is_ok());
  EXPECT_EQ(loaded_cloud.positions, cloud.positions);
  {
    TestHost host_coarse(b.backend.get(), dir);
    auto coarse_params = params;
    coarse_params["export_subdivisions"] = "1";
    MapPtr coarse = make_map(host_coarse, coarse_params);
    ASSERT_TRUE(coarse->load(dir).is_ok());
    PointCloud per_cell;
    ASSERT_TRUE(coarse->export_points(per_cell).is_ok());
    std::size_t per_cell_near = 0;
    for (const auto& p : per_cell.positions) per_cell_near += std::abs(p.z() - scene.plane_z) < 0.05;
    std::cout << "[ plane    ] one point per cell: " << per_cell.positions.size() << " points, "
              << 100.0 * per_cell_near / per_cell.positions.size() << "% within 5 cm\n";
    ASSERT_GT(per_cell.positions.size(), 20u);
    EXPECT_GT(cloud.positions.size(), 8 * per_cell.positions.size());
    EXPECT_GT(static_cast<double>(per_cell_near) / per_cell.positions.size(), 0.8);
  }

  // A truncated snapshot loads nothing: the map keeps rendering what it had.
  const std::string path = dir + "/nerf.snapshot";
  const std::string bytes = read_bytes(path);
  write_bytes(path, bytes.substr(0, bytes.size() / 2));
  const Status s = loaded->load(dir);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("truncated"), std::string::npos) << s.message();
  RenderResult still;
  ASSERT_TRUE(loaded->render(request_for(scene.camera, held_out), still).is_ok());
  EXPECT_EQ(0, std::memcmp(still.color.data(), after.color.data(), after.color.size() * sizeof(float)));
  // Another field shape is refused with the reason.
  write_bytes(path, bytes);
  TestHost host3(b.backend.get(), dir);
  auto other = params;
  other["levels"] = "6";
  MapPtr wrong = make_map(host3, other);
  EXPECT_NE(wrong->load(dir).message().find("another field shape"), std::string::npos);
  // The keyframes' pixels are in the snapshot: the loaded map resumes training exactly where the
  // saved one stands (same loss, bit-identical render after 10 more steps on both).
  StepResult saved_more, loaded_more;
  ASSERT_TRUE(map->step(StepBudget{0, 10}, saved_more).is_ok());
  ASSERT_TRUE(loaded->step(StepBudget{0, 10}, loaded_more).is_ok());
  EXPECT_FALSE(loaded_more.idle);
  EXPECT_EQ(loaded_more.iterations, 10u);
  EXPECT_EQ(loaded_more.loss, saved_more.loss);
  RenderResult saved_render, loaded_render;
  ASSERT_TRUE(map->render(request_for(scene.camera, held_out), saved_render).is_ok());
  ASSERT_TRUE(loaded->render(request_for(scene.camera, held_out), loaded_render).is_ok());
  EXPECT_EQ(0, std::memcmp(saved_render.color.data(), loaded_render.color.data(), after.color.size() * sizeof(float)));
  for (Map* m : {map.get(), loaded.get(), wrong.get()}) EXPECT_TRUE(m->stop().is_ok());
  fs::remove_all(dir);
}

// Colour images that are not registered to the keyframe camera (7-Scenes: the dataset camera is
// the depth sensor's, f 585 px; the colour camera's focal length is ~530 px): the plane's colour
// is rendered through a camera with 12 % shorter focal length than the keyframes' camera. With
// color_intrinsics the NeRF trains on the true colour rays and renders colour through them and
// depth through the requested (depth) camera: both match the truth; without, the views disagree
// on where every texel is and the render is compared against the colour camera's image.
TEST(NerfMapBackend, ColorIntrinsicsTrainAndRenderThroughTheColourCamera) {
  REQUIRE_GPU_CPU(b);
  PlaneScene depth_scene, color_scene;
  color_scene.camera.fx = color_scene.camera.fy = 30.0;
  const int n = 12;
  const SE3 held_out = depth_scene.pose(1, 2 * n);
  ColorImage truth_color, unused_color;
  DepthImage truth_depth, unused_depth;
  color_scene.image(held_out, truth_color, unused_depth);
  depth_scene.image(held_out, unused_color, truth_depth);
  double psnr_of[2] = {0, 0}, depth_of[2] = {0, 0};
  for (int with = 0; with < 2; ++with) {
    TestHost host(b.backend.get());
    auto params = tiny_params();
    params["grid_resolution"] = "64";
    if (with) params["color_intrinsics"] = "[30, 30, 19.5, 14.5, 40, 30]";
    MapPtr map = make_map(host, params);
    ASSERT_TRUE(map->add_sparse_points(depth_scene.sparse_points()).is_ok());
    for (int i = 0; i < n; ++i) {
      auto k = std::make_shared<Keyframe>(*depth_scene.keyframe(i, depth_scene.pose(i, n)));
      DepthImage d;
      color_scene.image(k->T_world_cam, k->color, d);  // colour through the colour camera
      ASSERT_TRUE(map->add_keyframe(k).is_ok());
    }
    StepResult r;
    ASSERT_TRUE(map->step(StepBudget{0, 800}, r).is_ok());
    RenderResult out;
    ASSERT_TRUE(map->render(request_for(depth_scene.camera, held_out), out).is_ok());
    ASSERT_EQ(out.color.width(), depth_scene.camera.width);
    psnr_of[with] = psnr(out.color, truth_color);
    const std::vector<double> errors = sorted_hit_depth_errors(out.depth, truth_depth);
    ASSERT_GT(errors.size(), out.depth.size() / 2);
    depth_of[with] = errors[errors.size() / 2];
    EXPECT_TRUE(map->stop().is_ok());
  }
  std::cout << "[ colour cam ] held-out PSNR " << psnr_of[0] << " dB without, " << psnr_of[1]
            << " dB with color_intrinsics; median depth error " << depth_of[0] << " / " << depth_of[1] << " m\n";
  // Measured (seed 5, 800 steps): 19.45 dB without, 20.73 dB with; depth 3.8 / 2.6 cm. A plane
  // is the mildest case (a focal error is nearly a change of its depth); a room's views disagree
  // far more (7-Scenes: README).
  EXPECT_GT(psnr_of[1], psnr_of[0] + 0.8);
  EXPECT_GT(psnr_of[1], 19.5);
  EXPECT_LT(depth_of[1], 0.05);
}

// Free-space carving: keyframes that observed points on the plane (observations, as a front end
// publishes them) clear the cells of their sight lines up to carve_margin before the points; the
// cells holding points stay occupied, the cells behind the plane are untouched, and occupancy
// updates keep the carved cells out of the bitfield.
TEST(NerfMapBackend, CarvingClearsSightLinesAndKeepsPointCells) {
  REQUIRE_GPU_CPU(b);
  const PlaneScene scene;
  NerfOptions o = tiny_options();
  o.carve_free_space = true;
  o.carve_margin = 0.2;
  o.occupancy_interval = 4;
  o.adaptive_occupancy_threshold = true;
  NerfEngine engine(o, *b.backend);
  ASSERT_TRUE(engine.add_sparse_points(scene.sparse_points()).is_ok());
  std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> lines;
  for (int i = 0; i < 4; ++i) {
    auto k = std::make_shared<Keyframe>(*scene.keyframe(i, scene.pose(i, 4)));
    for (int v = 2; v < scene.camera.height; v += 6)
      for (int u = 2; u < scene.camera.width; u += 6) {
        const Eigen::Vector3d d = k->T_world_cam.rotation() * scene.camera.ray_direction(Eigen::Vector2d(u, v));
        const Eigen::Vector3d c = k->T_world_cam.translation();
        const Eigen::Vector3d p = c + (scene.plane_z - c.z()) / d.z() * d;
        k->observations.push_back(Observation{0, Eigen::Vector2f(u, v), p});
        lines.emplace_back(c, p);
      }
    ASSERT_TRUE(engine.add_keyframe(k).is_ok());
  }
  StepResult r;
  ASSERT_TRUE(engine.step(StepBudget{0, 1}, r).is_ok());
  const WorldToField& w = engine.world_to_field();
  const int R = o.grid_resolution;
  const auto cell_of = [&](const Eigen::Vector3d& world) {
    const Eigen::Vector3d f = w.to_field(world);
    const auto c = [&](double x) { return std::clamp(static_cast<int>(x * R), 0, R - 1); };
    return static_cast<std::size_t>(c(f.x())) + static_cast<std::size_t>(R) * (c(f.y()) + static_cast<std::size_t>(R) * c(f.z()));
  };
  const auto occupied = [](const std::vector<std::uint8_t>& bits, std::size_t cell) {
    return (bits[cell / 8] >> (cell % 8)) & 1;
  };
  for (int pass = 0; pass < 2; ++pass) {
    std::vector<float> density;
    std::vector<std::uint8_t> bits;
    ASSERT_TRUE(engine.download_grid(density, bits).is_ok());
    std::size_t checked = 0, carved = 0, behind_occupied = 0, behind = 0;
    for (const auto& [c, p] : lines) {
      const double length = (p - c).norm();
      const Eigen::Vector3d d = (p - c) / length;
      // Sight line cells from 0.3 m out to 0.35 m before the point (margin 0.2 m + one cell).
      for (double t = 0.3; t < length - 0.35; t += 0.05) {
        const Eigen::Vector3d x = c + t * d;
        if (!w.inside_cascade(w.to_field(x), 0)) continue;
        const std::size_t cell = cell_of(x);
        bool point_cell = false;
        for (const auto& sp : scene.sparse_points()) point_cell = point_cell || cell_of(sp.position_world) == cell;
        if (point_cell) continue;
        ++checked;
        carved += !occupied(bits, cell);
      }
      const Eigen::Vector3d beyond = p + 0.3 * d;
      if (w.inside_cascade(w.to_field(beyond), 0)) {
        ++behind;
        behind_occupied += occupied(bits, cell_of(beyond));
      }
    }
    for (const auto& sp : scene.sparse_points()) {
      if (w.inside_cascade(w.to_field(sp.position_world), 0)) {
        EXPECT_TRUE(occupied(bits, cell_of(sp.position_world))) << "pass " << pass;
      }
    }
    ASSERT_GT(checked, 500u);
    EXPECT_EQ(carved, checked) << "pass " << pass;
    // Before any update every uncarved cell is still occupied (the grid starts full).
    if (pass == 0) {
      EXPECT_EQ(behind_occupied, behind);
    }
    // An occupancy update (every 4 steps here) must not bring the carved cells back.
    ASSERT_TRUE(engine.step(StepBudget{0, 8}, r).is_ok());
  }
}

double stat_of(const NerfEngine& engine, const std::string& key) {
  MapStats stats;
  EXPECT_TRUE(engine.stats(stats).is_ok());
  for (const auto& kv : stats.extra)
    if (kv.first == key) return kv.second;
  ADD_FAILURE() << "no stat " << key;
  return 0.0;
}

// The density pass (median depth, opacity) in rounds: with rays retired at T < 1e-4 it gives
// exactly the depth and opacity of one unlimited pass; with depth_early_stop (default) rays also
// retire once their opacity reaches 1/2 (render_min_opacity 0.5): the same depth from far fewer
// field samples, and an opacity that equals the full one below 1/2 and lies in [1/2, full] above.
TEST(NerfMapBackend, DensityPassInRoundsGivesTheSameDepthWithFewerSamples) {
  REQUIRE_GPU_CPU(b);
  const PlaneScene scene;
  const int n = 8;
  RenderResult out[3];
  double samples_per_ray[3] = {0, 0, 0};
  for (int mode = 0; mode < 3; ++mode) {  // one pass, rounds to T < 1e-4, rounds with early stop
    NerfOptions o = tiny_options();
    o.grid_resolution = 64;
    o.bounds.margin = 0.5;  // a field cube reaching ~1.5 m behind the plane, as a room's behind its walls
    o.render_in_rounds = mode > 0;
    o.depth_early_stop = mode == 2;
    NerfEngine engine(o, *b.backend);
    ASSERT_TRUE(engine.add_sparse_points(scene.sparse_points()).is_ok());
    for (int i = 0; i < n; ++i) ASSERT_TRUE(engine.add_keyframe(scene.keyframe(i, scene.pose(i, n))).is_ok());
    StepResult r;
    ASSERT_TRUE(engine.step(StepBudget{0, 400}, r).is_ok());
    RenderRequest request = request_for(scene.camera, scene.pose(1, 2 * n));
    request.want_color = false;  // the density pass alone
    ASSERT_TRUE(engine.render(request, out[mode]).is_ok());
    samples_per_ray[mode] = stat_of(engine, "render_samples_per_ray");
  }
  std::cout << "[ density pass ] field samples per ray: " << samples_per_ray[0] << " in one pass, "
            << samples_per_ray[1] << " in rounds to T < 1e-4, " << samples_per_ray[2] << " with the early stop\n";
  const std::size_t pixels = out[0].depth.size();
  std::size_t with_depth = 0, saturated = 0;
  for (std::size_t i = 0; i < pixels; ++i) with_depth += out[0].depth.data()[i] > 0;
  EXPECT_GT(with_depth, pixels * 8 / 10);
  for (int mode = 1; mode < 3; ++mode)
    EXPECT_EQ(0, std::memcmp(out[0].depth.data(), out[mode].depth.data(), pixels * sizeof(float))) << "mode " << mode;
  EXPECT_EQ(0, std::memcmp(out[0].opacity.data(), out[1].opacity.data(), pixels * sizeof(float)));
  for (std::size_t i = 0; i < pixels; ++i) {
    const float full = out[0].opacity.data()[i], stopped = out[2].opacity.data()[i];
    if (full < 0.5f) {
      EXPECT_EQ(stopped, full) << "pixel " << i;
    } else {
      EXPECT_GE(stopped, 0.5f) << "pixel " << i;
      EXPECT_LE(stopped, full) << "pixel " << i;
      saturated += stopped < full;
    }
  }
  EXPECT_GT(saturated, with_depth / 10);
  // Measured (seed 5): 193.4 field samples per ray in one pass, 193.4 in rounds to T < 1e-4 (this
  // young field is translucent), 126.9 with the early stop.
  EXPECT_LE(samples_per_ray[1], samples_per_ray[0]);
  EXPECT_LT(samples_per_ray[2], 0.75 * samples_per_ray[0]);
}

// SDK 1.6: with render_rays_readout the median depth comes out of the renderer. One camera takes
// one pass (colour, depth, opacity); a separate colour camera takes the colour pass and a
// density-only readout pass. Against the density pass of an SDK 1.5 backend (the same gpu_cpu
// behind VersionedCompute(..., 5)): the same colour and depth bit for bit (the same samples,
// float weights and crossing arithmetic), the full opacity (the density pass stops at 1/2), and
// fewer field samples.
TEST(NerfMapBackend, MedianDepthFromTheRendererEqualsTheDensityPass) {
  REQUIRE_GPU_CPU(b);
  const PlaneScene scene;
  const int n = 8;
  orbeez::VersionedCompute sdk15(*b.backend, "gpu_cpu", 5);
  for (const bool separate_colour : {false, true}) {
    SCOPED_TRACE(separate_colour ? "colour camera of its own" : "one camera");
    struct Out {
      RenderResult both, colour_only;
      double samples = 0;
      std::uint64_t render_download_bytes = 0;
    } out[2];
    for (int path = 0; path < 2; ++path) {  // 0: readout (SDK 1.6), 1: density pass (SDK 1.5)
      NerfOptions o = tiny_options();
      o.grid_resolution = 64;
      o.bounds.margin = 0.5;
      if (separate_colour) {  // the same camera written as colour intrinsics: two cameras' passes
        o.color_intrinsics = {scene.camera.fx, scene.camera.fy, scene.camera.cx, scene.camera.cy,
                              static_cast<double>(scene.camera.width), static_cast<double>(scene.camera.height)};
      }
      // Both through a counting proxy: the readout path must download no per-sample data.
      orbeez::VersionedCompute sdk16(*b.backend, "gpu_cpu", ORBEEZ_SDK_VERSION_MINOR);
      orbeez::VersionedCompute& backend = path == 0 ? sdk16 : sdk15;
      NerfEngine engine(o, backend);
      ASSERT_TRUE(engine.add_sparse_points(scene.sparse_points()).is_ok());
      for (int i = 0; i < n; ++i) ASSERT_TRUE(engine.add_keyframe(scene.keyframe(i, scene.pose(i, n))).is_ok());
      StepResult r;
      ASSERT_TRUE(engine.step(StepBudget{0, 300}, r).is_ok());
      RenderRequest request = request_for(scene.camera, scene.pose(1, 2 * n));
      const std::uint64_t before = backend.traffic().download_bytes;
      ASSERT_TRUE(engine.render(request, out[path].both).is_ok());
      out[path].render_download_bytes = backend.traffic().download_bytes - before;
      out[path].samples = stat_of(engine, "render_samples_per_ray");
      request.want_depth = false;
      ASSERT_TRUE(engine.render(request, out[path].colour_only).is_ok());
    }
    const RenderResult &readout = out[0].both, &density = out[1].both;
    const std::size_t pixels = readout.depth.size();
    ASSERT_EQ(pixels, density.depth.size());
    EXPECT_EQ(0, std::memcmp(readout.color.data(), density.color.data(), 3 * pixels * sizeof(float)));
    EXPECT_EQ(0, std::memcmp(readout.depth.data(), density.depth.data(), pixels * sizeof(float)));
    std::size_t with_depth = 0, saturated = 0;
    for (std::size_t i = 0; i < pixels; ++i) {
      with_depth += readout.depth.data()[i] > 0;
      const float stopped = density.opacity.data()[i];
      if (separate_colour) {
        // The density-only readout pass stops at 1/2 too (depth_early_stop), at the sample that
        // reaches it rather than at the end of a round: the same opacity below 1/2, at most the
        // density pass's above.
        if (stopped < 0.5f) {
          EXPECT_EQ(readout.opacity.data()[i], stopped) << "pixel " << i;
        } else {
          EXPECT_GE(readout.opacity.data()[i], 0.5f) << "pixel " << i;
          EXPECT_LE(readout.opacity.data()[i], stopped) << "pixel " << i;
        }
      } else {
        // One pass: the colour pass's opacity, which the density pass cuts at 1/2.
        EXPECT_EQ(readout.opacity.data()[i], out[0].colour_only.opacity.data()[i]) << "pixel " << i;
        if (stopped < 0.5f) {
          EXPECT_EQ(readout.opacity.data()[i], stopped) << "pixel " << i;
        } else {
          EXPECT_GE(readout.opacity.data()[i], stopped) << "pixel " << i;
        }
        saturated += readout.opacity.data()[i] > stopped;
      }
    }
    EXPECT_GT(with_depth, pixels * 8 / 10);
    if (!separate_colour) {
      EXPECT_GT(saturated, with_depth / 10);
    }
    // The readout path brings back a few floats per pixel; the density pass every sample's t,
    // dt, position and density.
    EXPECT_LT(4 * out[0].render_download_bytes, out[1].render_download_bytes)
        << out[0].render_download_bytes << " vs " << out[1].render_download_bytes << " bytes";
    // render_samples_per_ray counts each pass's rays: the density path renders every pixel twice.
    std::cout << "[ readout  ] field samples per rendered ray: " << out[0].samples << " readout, " << out[1].samples
              << " colour + density passes\n";
  }
}

// The held-out plane setup the option tests share (clip_to_content, distortion loss, opacity prior,
// late occupancy threshold, near-camera gradient scaling): 12 keyframes of the PlaneScene on its
// circle with the sparse points, the field cube 0.5 m past the content (room for fog in front of
// and behind the plane, as a room's behind its walls), a 64^3 grid, and the view halfway between
// keyframes 0 and 1 held out with its exact colour and depth.
struct HeldOutPlane {
  PlaneScene scene;
  int n = 12;
  SE3 held_out;
  ColorImage truth_color;
  DepthImage truth_depth;
  HeldOutPlane() : held_out(scene.pose(1, 2 * n)) { scene.image(held_out, truth_color, truth_depth); }
  // tiny_options() with this setup's grid and margin; tests set their option on top.
  static NerfOptions options() {
    NerfOptions o = tiny_options();
    o.grid_resolution = 64;
    o.bounds.margin = 0.5;
    return o;
  }
  // The sparse points, then keyframes 0..n-1; `edit` (optional) may change keyframe i's copy
  // before it is added. Use under ASSERT_NO_FATAL_FAILURE.
  void add_scene(NerfEngine& engine, const std::function<void(int, Keyframe&)>& edit = nullptr) const {
    ASSERT_TRUE(engine.add_sparse_points(scene.sparse_points()).is_ok());
    for (int i = 0; i < n; ++i) {
      KeyframePtr k = scene.keyframe(i, scene.pose(i, n));
      if (edit) {
        auto edited = std::make_shared<Keyframe>(*k);  // KeyframePtr points to const
        edit(i, *edited);
        k = edited;
      }
      ASSERT_TRUE(engine.add_keyframe(k).is_ok());
    }
  }
  // Renders the held-out view: PSNR against its exact colour and the median of the depth errors
  // over the pixels with depth (more than half of them must have one). Use under ASSERT_NO_FATAL_FAILURE.
  void score(NerfEngine& engine, double& psnr_db, double& median_error_m) const {
    RenderResult out;
    ASSERT_TRUE(engine.render(request_for(scene.camera, held_out), out).is_ok());
    psnr_db = psnr(out.color, truth_color);
    const std::vector<double> errors = sorted_hit_depth_errors(out.depth, truth_depth);
    ASSERT_GT(errors.size(), out.depth.size() / 2);
    median_error_m = errors[errors.size() / 2];
  }
};

// clip_to_content: cells whose centre lies outside the box of the sparse points and cameras
// (grown by clip_margin) never enter the bitfield, so training rays stop sampling behind the
// plane where the field cube extends past the content; the plane is learnt as well as without.
TEST(NerfMapBackend, ClipToContentKeepsCellsOutsideTheContentBoxEmpty) {
  REQUIRE_GPU_CPU(b);
  const HeldOutPlane plane;  // its cube extends well past the plane (1.6 m behind it)
  const PlaneScene& scene = plane.scene;
  const int n = plane.n;
  double psnr_of[2] = {0, 0}, samples_of[2] = {0, 0}, median_error[2] = {0, 0};
  for (int clip = 0; clip < 2; ++clip) {
    NerfOptions o = HeldOutPlane::options();
    o.clip_to_content = clip == 1;
    o.clip_margin = 0.7;  // the views see the plane ~0.7 m past its outermost points
    o.clip_quantile = 0.0;
    NerfEngine engine(o, *b.backend);
    ASSERT_NO_FATAL_FAILURE(plane.add_scene(engine));
    StepResult r;
    double samples = 0, rays = 0;
    for (int k = 0; k < 40; ++k) {  // 400 steps; samples per ray over the last 200
      ASSERT_TRUE(engine.step(StepBudget{0, 10}, r).is_ok());
      if (k >= 20) {
        samples += engine.last_samples_per_step();
        rays += engine.rays_per_step();
      }
    }
    samples_of[clip] = samples / rays;
    ASSERT_NO_FATAL_FAILURE(plane.score(engine, psnr_of[clip], median_error[clip]));
    if (clip == 1) {
      // Every cell whose centre is outside [content box +- clip_margin] is empty.
      Aabb box{Eigen::Vector3d::Constant(1e300), Eigen::Vector3d::Constant(-1e300)};
      for (const auto& p : scene.sparse_points()) box.extend(p.position_world);
      for (int i = 0; i < n; ++i) box.extend(scene.pose(i, n).translation());
      box.min -= Eigen::Vector3d::Constant(o.clip_margin);
      box.max += Eigen::Vector3d::Constant(o.clip_margin);
      std::vector<float> density;
      std::vector<std::uint8_t> bits;
      ASSERT_TRUE(engine.download_grid(density, bits).is_ok());
      const int R = o.grid_resolution;
      std::size_t outside = 0, outside_occupied = 0;
      for (int z = 0; z < R; ++z)
        for (int y = 0; y < R; ++y)
          for (int x = 0; x < R; ++x) {
            const Eigen::Vector3d centre = engine.world_to_field().to_world(Eigen::Vector3d(x + 0.5, y + 0.5, z + 0.5) / R);
            const bool in = (centre.array() >= box.min.array()).all() && (centre.array() <= box.max.array()).all();
            if (in) continue;
            const std::size_t cell = static_cast<std::size_t>(x) + static_cast<std::size_t>(R) * (y + static_cast<std::size_t>(R) * z);
            ++outside;
            outside_occupied += (bits[cell / 8] >> (cell % 8)) & 1;
          }
      std::cout << "[ clip ] " << 100.0 * outside / (static_cast<double>(R) * R * R) << "% of the cells outside the clip box\n";
      EXPECT_GT(outside, static_cast<std::size_t>(R) * R * R / 10);
      EXPECT_EQ(outside_occupied, 0u);
    }
  }
  std::cout << "[ clip ] training samples per ray " << samples_of[0] << " -> " << samples_of[1] << ", held-out PSNR "
            << psnr_of[0] << " -> " << psnr_of[1] << " dB, median depth error " << median_error[0] << " -> "
            << median_error[1] << " m\n";
  // Measured (seed 5, 400 steps, 16 Ki samples a step): 206 -> 172 samples per ray (so 1.2x the
  // rays a step), PSNR 19.85 -> 19.55 dB, median depth error 3.7 -> 3.2 cm.
  EXPECT_LT(samples_of[1], 0.9 * samples_of[0]);
  EXPECT_GT(psnr_of[1], psnr_of[0] - 0.5);
  EXPECT_GT(psnr_of[1], 19.0);
  EXPECT_LT(median_error[1], 0.05);
}

// Spread of the weights along a ray (standard deviation of the termination distance given a
// hit, metres) and the share of the weight within 10 cm of the true surface, mean over the rays
// of a render that hit (opacity >= 0.5) where the truth has depth.
struct WeightSpread {
  double spread_m = 0, near_share = 0;
  std::size_t rays = 0;
};
WeightSpread weight_spread(const std::vector<NerfEngine::RayProbe>& probes, const Camera& camera,
                           const DepthImage& truth_depth) {
  WeightSpread out;
  for (int v = 0; v < camera.height; ++v)
    for (int u = 0; u < camera.width; ++u) {
      const NerfEngine::RayProbe& p = probes[static_cast<std::size_t>(v) * camera.width + u];
      const double z = truth_depth.at(u, v);
      if (p.opacity < 0.5f || !(z > 0)) continue;
      const Eigen::Vector3d d = camera.ray_direction(Eigen::Vector2d(u, v));
      const double t_true = z * d.norm() / d.z();  // distance along the unit ray
      double W = 0, mean = 0, near = 0;
      for (std::size_t i = 0; i < p.w.size(); ++i) {
        const double m = p.t[i] + 0.5 * p.dt[i];
        W += p.w[i];
        mean += p.w[i] * m;
        if (std::abs(m - t_true) < 0.1) near += p.w[i];
      }
      mean /= W;
      double var = 0;
      for (std::size_t i = 0; i < p.w.size(); ++i) {
        const double m = p.t[i] + 0.5 * p.dt[i];
        var += p.w[i] * (m - mean) * (m - mean);
      }
      out.spread_m += std::sqrt(var / W);
      out.near_share += near / W;
      ++out.rays;
    }
  if (out.rays > 0) {
    out.spread_m /= out.rays;
    out.near_share /= out.rays;
  }
  return out;
}

// The test's distortion weight. Measured (seed 5, 400 steps): 0.01 gives spread 0.62 -> 0.48 m,
// weight within 10 cm 0.41 -> 0.47, PSNR +0.3 dB; 0.1 gives 0.62 -> 0.14 m, 0.41 -> 0.59, PSNR
// 19.85 -> 19.36 dB, median depth error 3.7 -> 3.1 cm, 1200 / 1192 of 1200 rays hit.
constexpr float kTestDistortionWeight = 0.1f;

// The late occupancy threshold of its test (opacity per minimal step; the default threshold is 0.01).
constexpr float kTestLateOccupancyThreshold = 0.05f;

// distortion_weight > 0: the same training (seed, steps) with the loss pulls each ray's weight
// together at the plane - a smaller spread and more of the weight within 10 cm of the true
// surface at a held-out view - and the median depth stays on the plane.
TEST(NerfMapBackend, DistortionLossConcentratesTheWeightAtTheSurface) {
  REQUIRE_GPU_CPU(b);
  const HeldOutPlane plane;
  const float weights[2] = {0.0f, kTestDistortionWeight};
  WeightSpread spread[2];
  double psnr_of[2] = {0, 0}, median_error[2] = {0, 0}, distortion_stat = 0;
  for (int on = 0; on < 2; ++on) {
    NerfOptions o = HeldOutPlane::options();
    o.distortion_weight = weights[on];
    NerfEngine engine(o, *b.backend);
    ASSERT_NO_FATAL_FAILURE(plane.add_scene(engine));
    StepResult r;
    ASSERT_TRUE(engine.step(StepBudget{0, 400}, r).is_ok());
    std::vector<NerfEngine::RayProbe> probes;
    ASSERT_TRUE(engine.probe_rays(request_for(plane.scene.camera, plane.held_out), probes).is_ok());
    spread[on] = weight_spread(probes, plane.scene.camera, plane.truth_depth);
    ASSERT_NO_FATAL_FAILURE(plane.score(engine, psnr_of[on], median_error[on]));
    if (on) distortion_stat = stat_of(engine, "distortion_loss");
  }
  std::cout << "[ distortion ] weight " << weights[1] << ": spread " << spread[0].spread_m << " -> "
            << spread[1].spread_m << " m, weight within 10 cm " << spread[0].near_share << " -> "
            << spread[1].near_share << " (" << spread[0].rays << " / " << spread[1].rays << " hit rays), PSNR "
            << psnr_of[0] << " -> " << psnr_of[1] << " dB, median depth error " << median_error[0] << " -> "
            << median_error[1] << " m, last step's loss " << distortion_stat << "\n";
  EXPECT_GT(distortion_stat, 0.0);
  EXPECT_LT(spread[1].spread_m, 0.7 * spread[0].spread_m);
  EXPECT_GT(spread[1].near_share, spread[0].near_share + 0.1);
  EXPECT_GT(spread[1].rays, spread[0].rays / 2);
  EXPECT_LT(median_error[1], 0.05);
  EXPECT_GT(psnr_of[1], psnr_of[0] - 1.0);
}

// The test's opacity prior weight (both kinds).
constexpr float kTestOpacityPriorWeight = 0.01f;

// opacity_prior_weight > 0 (entropy and log): the same training with the prior on the plane with
// room for fog in front of and behind it (cube 0.5 m past it). Reports where the weight of a
// held-out view's rays lies (spread, share within 10 cm of the true plane) and its opacity, and
// checks that the median depth stays on the plane and the colour holds.
TEST(NerfMapBackend, OpacityPriorOnThePlane) {
  REQUIRE_GPU_CPU(b);
  const HeldOutPlane plane;
  WeightSpread spread[3];
  double psnr_of[3] = {0, 0, 0}, median_error[3] = {0, 0, 0}, opacity_of[3] = {0, 0, 0}, training_opacity[3] = {0, 0, 0};
  for (int mode = 0; mode < 3; ++mode) {
    NerfOptions o = HeldOutPlane::options();
    o.opacity_prior_weight = mode == 0 ? 0.0f : kTestOpacityPriorWeight;
    o.opacity_prior = mode == 2 ? OpacityPrior::log : OpacityPrior::entropy;
    NerfEngine engine(o, *b.backend);
    ASSERT_NO_FATAL_FAILURE(plane.add_scene(engine));
    StepResult r;
    ASSERT_TRUE(engine.step(StepBudget{0, 400}, r).is_ok());
    std::vector<NerfEngine::RayProbe> probes;
    ASSERT_TRUE(engine.probe_rays(request_for(plane.scene.camera, plane.held_out), probes).is_ok());
    spread[mode] = weight_spread(probes, plane.scene.camera, plane.truth_depth);
    for (const auto& p : probes) opacity_of[mode] += p.opacity / probes.size();
    ASSERT_NO_FATAL_FAILURE(plane.score(engine, psnr_of[mode], median_error[mode]));
    if (mode > 0) {
      training_opacity[mode] = stat_of(engine, "training_mean_opacity");
      EXPECT_GT(stat_of(engine, "opacity_prior_loss"), 0.0);
    }
    std::cout << "[ opacity ] " << (mode == 0 ? "off    " : mode == 1 ? "entropy" : "log    ") << ": spread "
              << spread[mode].spread_m << " m, weight within 10 cm " << spread[mode].near_share << " ("
              << spread[mode].rays << " hit rays), opacity " << opacity_of[mode] << " (training "
              << training_opacity[mode] << "), PSNR " << psnr_of[mode] << " dB, median depth error "
              << median_error[mode] << " m\n";
  }
  // Measured (seed 5, 400 steps, weight 0.01): off / entropy / log: weight within 10 cm 0.410 /
  // 0.531 / 0.421, spread 0.62 / 0.56 / 0.61 m, opacity 0.891 / 0.997 / 0.930, PSNR 19.85 / 19.92 /
  // 18.76 dB, median depth error 3.7 / 5.2 / 5.0 cm. The entropy moves weight from the fog onto
  // the plane; -ln O only makes the rays more opaque where they already are (at a PSNR cost).
  for (int mode = 1; mode < 3; ++mode) {
    EXPECT_GT(opacity_of[mode], opacity_of[0] + 0.02);
    EXPECT_GT(training_opacity[mode], 0.9);
    EXPECT_LT(median_error[mode], 0.07);
  }
  EXPECT_GT(spread[1].near_share, spread[0].near_share + 0.07);
  EXPECT_GT(psnr_of[1], psnr_of[0] - 0.5);
  EXPECT_GT(psnr_of[2], psnr_of[0] - 1.5);
}

// near_gradient_scale_m: every sample's dL/dsigma and dL/dcolour times min(1, (t / t0)^2) (Philip &
// Deschaintre 2023), t0 in metres through the field scale, against a direct computation in double;
// t0 = 0 leaves the gradients exactly as they were.
TEST(NearGradientScale, ScalesEachSamplesGradientsByMinOneTOverT0Squared) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> t_of(0.0f, 3.0f), g_of(-1.0f, 1.0f);
  const std::uint32_t n = 257;
  const double field_per_m = 0.25, t0_m = 2.0;  // t0 = 0.5 field units
  std::vector<float> t(n), d_density(n), d_rgb(3 * n);
  for (auto& v : t) v = t_of(rng);
  for (auto& v : d_density) v = g_of(rng);
  for (auto& v : d_rgb) v = g_of(rng);
  std::vector<float> scaled_density = d_density, scaled_rgb = d_rgb;
  const double mean = scale_near_gradients(t.data(), n, t0_m, field_per_m, scaled_density.data(), scaled_rgb.data());
  double factor_sum = 0;
  int below = 0;
  for (std::uint32_t i = 0; i < n; ++i) {
    const double r = t[i] / (t0_m * field_per_m);
    const double factor = std::min(1.0, r * r);
    factor_sum += factor;
    below += factor < 1.0;
    EXPECT_NEAR(scaled_density[i], d_density[i] * factor, 1e-6) << i;
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(scaled_rgb[3 * i + c], d_rgb[3 * i + c] * factor, 1e-6) << i;
  }
  EXPECT_GT(below, 10);  // both sides of t0 are covered
  EXPECT_LT(below, static_cast<int>(n) - 10);
  EXPECT_NEAR(mean, factor_sum / n, 1e-6);
  EXPECT_EQ(near_gradient_factor(0.0f, 0.5f), 0.0f);
  EXPECT_EQ(near_gradient_factor(0.25f, 0.5f), 0.25f);
  EXPECT_EQ(near_gradient_factor(0.7f, 0.5f), 1.0f);
  // Off: bit for bit the same gradients.
  std::vector<float> off_density = d_density, off_rgb = d_rgb;
  EXPECT_EQ(scale_near_gradients(t.data(), n, 0.0, field_per_m, off_density.data(), off_rgb.data()), 1.0);
  EXPECT_EQ(off_density, d_density);
  EXPECT_EQ(off_rgb, d_rgb);
}

// The test's near-camera gradient scaling distance (the plane lies ~2 m from the cameras).
constexpr double kTestNearGradientScaleM = 1.0;

// A floater in front of one training camera: keyframe 0's image shows a red patch that no other
// view sees on the plane, which the field explains cheapest by density right in front of that
// camera. With near_gradient_scale_m the samples within t0 of the camera learn at (t / t0)^2 of
// the rate, so after the same training the weight keyframe 0's patch rays put within 1 m of
// its centre (the plane is ~2 m away) is smaller, while a held-out view keeps its colour.
TEST(NerfMapBackend, NearGradientScalingKeepsAOneViewFloaterAwayFromItsCamera) {
  REQUIRE_GPU_CPU(b);
  const HeldOutPlane plane;
  const int u0 = 14, u1 = 26, v0 = 10, v1 = 20;  // the patch in keyframe 0's image
  double near_weight[2] = {0, 0}, psnr_of[2] = {0, 0}, mean_factor = 0;
  for (int on = 0; on < 2; ++on) {
    NerfOptions o = HeldOutPlane::options();
    o.near_gradient_scale_m = on ? kTestNearGradientScaleM : 0.0;
    NerfEngine engine(o, *b.backend);
    ASSERT_NO_FATAL_FAILURE(plane.add_scene(engine, [&](int i, Keyframe& k) {
      if (i != 0) return;
      for (int v = v0; v < v1; ++v)
        for (int u = u0; u < u1; ++u) {
          k.color.at(u, v, 0) = 255;
          k.color.at(u, v, 1) = k.color.at(u, v, 2) = 0;
        }
    }));
    StepResult r;
    ASSERT_TRUE(engine.step(StepBudget{0, 400}, r).is_ok());
    std::vector<NerfEngine::RayProbe> probes;
    ASSERT_TRUE(engine.probe_rays(request_for(plane.scene.camera, plane.scene.pose(0, plane.n)), probes).is_ok());
    int rays = 0;  // probe_rays gives t in metres
    for (int v = v0; v < v1; ++v)
      for (int u = u0; u < u1; ++u) {
        const NerfEngine::RayProbe& p = probes[static_cast<std::size_t>(v) * plane.scene.camera.width + u];
        for (std::size_t i = 0; i < p.w.size(); ++i)
          if (p.t[i] < 1.0) near_weight[on] += p.w[i];
        ++rays;
      }
    near_weight[on] /= rays;
    RenderResult out;
    ASSERT_TRUE(engine.render(request_for(plane.scene.camera, plane.held_out), out).is_ok());
    psnr_of[on] = psnr(out.color, plane.truth_color);
    if (on) mean_factor = stat_of(engine, "near_gradient_mean_factor");
  }
  std::cout << "[ near gradient ] t0 " << kTestNearGradientScaleM << " m: keyframe 0's patch rays, weight within 1 m "
            << near_weight[0] << " -> " << near_weight[1] << "; held-out PSNR " << psnr_of[0] << " -> " << psnr_of[1]
            << " dB; last step's mean factor " << mean_factor << "\n";
  EXPECT_GT(mean_factor, 0.0);
  EXPECT_LT(mean_factor, 1.0);
  EXPECT_LT(near_weight[1], 0.5 * near_weight[0]);
  EXPECT_GT(psnr_of[1], psnr_of[0] - 1.0);
}

// occupancy_late_threshold: from occupancy_late_step on, cells below the late threshold leave the
// bitfield (no cap by the mean density), so fewer cells stay occupied and training rays take
// fewer samples, while the plane keeps its depth at a held-out view; before the step the grid is
// the plain one.
TEST(NerfMapBackend, LateOccupancyThresholdCullsLowDensityCells) {
  REQUIRE_GPU_CPU(b);
  const HeldOutPlane plane;
  double occupied_of[2] = {0, 0}, occupied_before[2] = {0, 0}, samples_of[2] = {0, 0}, psnr_of[2] = {0, 0},
         median_error[2] = {0, 0};
  for (int late = 0; late < 2; ++late) {
    NerfOptions o = HeldOutPlane::options();
    o.occupancy_late_threshold = late ? kTestLateOccupancyThreshold : 0.0f;
    o.occupancy_late_step = 200;
    NerfEngine engine(o, *b.backend);
    ASSERT_NO_FATAL_FAILURE(plane.add_scene(engine));
    StepResult r;
    double samples = 0, rays = 0;
    for (int k = 0; k < 40; ++k) {  // 400 steps; samples per ray over the last 150
      ASSERT_TRUE(engine.step(StepBudget{0, 10}, r).is_ok());
      if (k == 19) occupied_before[late] = stat_of(engine, "occupied_fraction");
      if (k >= 25) {
        samples += engine.last_samples_per_step();
        rays += engine.rays_per_step();
      }
    }
    samples_of[late] = samples / rays;
    occupied_of[late] = stat_of(engine, "occupied_fraction");
    ASSERT_NO_FATAL_FAILURE(plane.score(engine, psnr_of[late], median_error[late]));
  }
  std::cout << "[ late occ ] threshold " << kTestLateOccupancyThreshold << " from step 200: occupied at 200 "
            << occupied_before[0] << " / " << occupied_before[1] << ", at 400 " << occupied_of[0] << " -> "
            << occupied_of[1] << ", training samples per ray " << samples_of[0] << " -> " << samples_of[1]
            << ", PSNR " << psnr_of[0] << " -> " << psnr_of[1] << " dB, median depth error " << median_error[0]
            << " -> " << median_error[1] << " m\n";
  EXPECT_EQ(occupied_before[1], occupied_before[0]);
  EXPECT_LT(occupied_of[1], 0.8 * occupied_of[0]);
  EXPECT_LT(samples_of[1], 0.9 * samples_of[0]);
  EXPECT_GT(psnr_of[1], psnr_of[0] - 1.0);
  EXPECT_LT(median_error[1], 0.05);
}

// Realtime hosts can deliver a keyframe before its sparse points: the first steps then fix the
// field in the camera-centre box. Points that arrive within the first 256 steps restart the field
// in their box (training restarts); later ones do not.
TEST(NerfMapBackend, EarlySparsePointsRefitTheCameraCentreBox) {
  REQUIRE_GPU_CPU(b);
  const PlaneScene scene;
  for (int late = 0; late < 2; ++late) {
    NerfEngine engine(tiny_options(), *b.backend);
    for (int i = 0; i < 3; ++i) ASSERT_TRUE(engine.add_keyframe(scene.keyframe(i, scene.pose(i, 3))).is_ok());
    StepResult r;
    ASSERT_TRUE(engine.step(StepBudget{0, late ? 260u : 5u}, r).is_ok());
    ASSERT_EQ(engine.bounds_source(), BoundsSource::camera_centres);
    const double fallback_scale = engine.world_to_field().scale;
    ASSERT_TRUE(engine.add_sparse_points(scene.sparse_points()).is_ok());
    ASSERT_TRUE(engine.step(StepBudget{0, 2}, r).is_ok());
    if (late) {
      EXPECT_EQ(engine.bounds_source(), BoundsSource::camera_centres);
      EXPECT_EQ(engine.training_steps(), 262u);
      EXPECT_EQ(engine.world_to_field().scale, fallback_scale);
    } else {
      EXPECT_EQ(engine.bounds_source(), BoundsSource::sparse_points);
      EXPECT_EQ(engine.training_steps(), 2u);  // restarted
      // The points' box (2.6 m plane + cameras, 10 % margin): 1 / 2.86 m.
      EXPECT_NEAR(engine.world_to_field().scale, 1.0 / (2.6 * 1.2), 0.02);
      EXPECT_TRUE(std::isfinite(r.loss));
    }
  }
}

TEST(NerfMapBackend, SequentialTrainingIsDeterministic) {
  REQUIRE_GPU_CPU(b);
  const PlaneScene scene;
  std::vector<float> renders[2];
  for (int run = 0; run < 2; ++run) {
    NerfEngine engine(tiny_options(), *b.backend);
    for (int i = 0; i < 3; ++i) ASSERT_TRUE(engine.add_keyframe(scene.keyframe(i, scene.pose(i, 3))).is_ok());
    StepResult r;
    ASSERT_TRUE(engine.step(StepBudget{0, 20}, r).is_ok());
    RenderResult out;
    ASSERT_TRUE(engine.render(request_for(scene.camera, scene.pose(1, 6)), out).is_ok());
    renders[run].assign(out.color.data(), out.color.data() + out.color.size());
  }
  EXPECT_EQ(renders[0], renders[1]);
}

// With the fixed occupancy threshold (adaptive_occupancy_threshold: false) the occupied_fraction
// stat is the share of set bits of the grid, as with the adaptive one (it used to stay at 1.0).
TEST(NerfMapBackend, FixedOccupancyThresholdReportsTheOccupiedFraction) {
  REQUIRE_GPU_CPU(b);
  const PlaneScene scene;
  NerfOptions o = tiny_options();
  o.adaptive_occupancy_threshold = false;
  NerfEngine engine(o, *b.backend);
  ASSERT_TRUE(engine.add_sparse_points(scene.sparse_points()).is_ok());
  for (int i = 0; i < 6; ++i) ASSERT_TRUE(engine.add_keyframe(scene.keyframe(i, scene.pose(i, 6))).is_ok());
  StepResult r;
  ASSERT_TRUE(engine.step(StepBudget{0, 64}, r).is_ok());  // four occupancy updates
  std::vector<float> density;
  std::vector<std::uint8_t> bits;
  ASSERT_TRUE(engine.download_grid(density, bits).is_ok());
  std::size_t set = 0;
  for (std::size_t i = 0; i < density.size(); ++i) set += (bits[i / 8] >> (i % 8)) & 1u;
  const double fraction = static_cast<double>(set) / static_cast<double>(density.size());
  std::cout << "[ fixed thr] occupied " << fraction << " of " << density.size() << " cells\n";
  EXPECT_LT(fraction, 1.0);
  EXPECT_DOUBLE_EQ(stat_of(engine, "occupied_fraction"), fraction);
}

// 7-Scenes: a few keyframes at 80x60, trained briefly; the held-out render must improve.
TEST(NerfMapBackend, SevenScenesImprovesOverUntrained) {
  const std::string path = data_dir() + "/7scenes_redkitchen_a";
  if (!fs::exists(path)) GTEST_SKIP() << "7-Scenes data not found at " << path << " (set ORBEEZ_DATA_DIR)";
  REQUIRE_GPU_CPU(b);
  orbeez::DatasetOptions options;
  options.format = "7scenes";
  options.path = path;
  options.sensor = SensorType::rgbd;
  options.stride = 10;
  options.max_frames = 7;
  const auto dataset = orbeez::open_dataset(options);
  const Camera camera = dataset->camera().scaled(0.125);
  TestHost host(b.backend.get());
  MapPtr map = make_map(host, {{"log2_table_size", "16"}, {"levels", "16"}, {"finest_resolution", "512"},
                               {"grid_resolution", "32"}, {"samples_per_step", "16384"}, {"rays_per_step", "512"},
                               {"occupancy_warmup", "64"}, {"seed", "3"}});
  std::vector<SparsePoint> points;
  ColorImage held_color;
  SE3 held_pose;
  for (std::size_t i = 0; i < dataset->size(); ++i) {
    const orbeez::LoadedFrame f = dataset->load(i);
    ASSERT_TRUE(f.T_world_cam_gt.has_value());
    // Downsample by 8 (box filter) to the 80x60 camera.
    ColorImage small(camera.width, camera.height, 3);
    for (int v = 0; v < camera.height; ++v)
      for (int u = 0; u < camera.width; ++u)
        for (int c = 0; c < 3; ++c) {
          int sum = 0;
          for (int dy = 0; dy < 8; ++dy)
            for (int dx = 0; dx < 8; ++dx) sum += f.color.at(8 * u + dx, 8 * v + dy, c);
          small.at(u, v, c) = static_cast<std::uint8_t>(sum / 64);
        }
    if (i == 3) {  // held out
      held_color = small;
      held_pose = *f.T_world_cam_gt;
      continue;
    }
    // Sparse points from depth, as the replay front end makes them.
    for (int v = 16; v < f.depth.height(); v += 32)
      for (int u = 16; u < f.depth.width(); u += 32) {
        const float z = f.depth.at(u, v);
        if (z <= 0) continue;
        const Eigen::Vector3d p = *f.T_world_cam_gt * dataset->camera().unproject(Eigen::Vector2d(u, v), z);
        points.push_back(SparsePoint{points.size(), p, {{0, 0, 0}}, 1});
      }
    auto k = std::make_shared<Keyframe>();
    k->id = i;
    k->T_world_cam = *f.T_world_cam_gt;
    k->camera = camera;
    k->color = small;
    ASSERT_TRUE(map->add_sparse_points(points).is_ok());
    ASSERT_TRUE(map->add_keyframe(k).is_ok());
  }
  StepResult r;
  const Status first = map->step(StepBudget{0, 1}, r);
  ASSERT_TRUE(first.is_ok()) << first.to_string();
  RenderResult before, after;
  ASSERT_TRUE(map->render(request_for(camera, held_pose), before).is_ok());
  ASSERT_TRUE(map->step(StepBudget{0, 300}, r).is_ok());
  ASSERT_TRUE(map->render(request_for(camera, held_pose), after).is_ok());
  const double p0 = psnr(before.color, held_color), p1 = psnr(after.color, held_color);
  std::cout << "[ 7-Scenes ] held-out PSNR " << p0 << " -> " << p1 << " dB after 300 steps\n";
  EXPECT_GT(p1, p0 + 3.0);
  EXPECT_TRUE(map->stop().is_ok());
}

}  // namespace
