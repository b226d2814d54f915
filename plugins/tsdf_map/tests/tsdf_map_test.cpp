// tsdf_map tests against ground truth: analytic scenes (a plane, a plane and a sphere) with exact
// depth, the plugin's entry points (compiled into this executable), bad input, and 7-Scenes.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <random>

#include "orbeez/framework/dataset.h"
#include "orbeez/framework/synthetic.h"
#include "orbeez/sdk/orbeez_sdk.h"
#include "test_support.h"
#include "tsdf_volume.h"

// The plugin's exports (plugin.cpp is compiled into this test).
namespace orbeez_plugin_exports {
const orbeez::sdk::PluginDescriptor* descriptor();
orbeez::sdk::Plugin* create();
void destroy(orbeez::sdk::Plugin* plugin);
}  // namespace orbeez_plugin_exports

namespace {
using namespace orbeez;
using namespace orbeez::sdk;
using tsdf::Mode;
using tsdf::TsdfVolume;
using tsdf::VolumeOptions;
namespace fs = std::filesystem;

// ---------------------------------------------------------------------------------------------
// Analytic scene: the plane z = kPlaneZ (world) and a sphere in front of it.
constexpr double kPlaneZ = 2.0;
const Eigen::Vector3d kSphereCentre(0.05, -0.02, 1.55);
constexpr double kSphereRadius = 0.25;

Camera test_camera() {
  Camera c;
  c.width = 160;
  c.height = 120;
  c.fx = c.fy = 140.0;
  c.cx = 79.5;
  c.cy = 59.5;
  return c;
}

// Camera at `centre` looking at `target`, OpenCV axes (y down in the world as well).
SE3 look_at(const Eigen::Vector3d& centre, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - centre).normalized();
  const Eigen::Vector3d x = Eigen::Vector3d(0, 1, 0).cross(z).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d R;
  R.col(0) = x;
  R.col(1) = y;
  R.col(2) = z;
  return SE3(R, centre);
}

// Exact z-depth of the scene (plane only, or plane and sphere) for every pixel.
DepthImage analytic_depth(const Camera& cam, const SE3& T_world_cam, bool sphere) {
  DepthImage depth(cam.width, cam.height, 1, 0.0f);
  const Eigen::Matrix3d R = T_world_cam.rotation_matrix();
  const Eigen::Vector3d c = T_world_cam.translation();
  for (int v = 0; v < cam.height; ++v) {
    for (int u = 0; u < cam.width; ++u) {
      const Eigen::Vector2d xy = cam.pixel_to_normalized(Eigen::Vector2d(u, v));
      const Eigen::Vector3d d = R * Eigen::Vector3d(xy.x(), xy.y(), 1.0);  // one metre of z per unit s
      double s = d.z() > 1e-9 ? (kPlaneZ - c.z()) / d.z() : -1.0;
      if (sphere) {
        const Eigen::Vector3d oc = c - kSphereCentre;
        const double a = d.dot(d), b = 2 * oc.dot(d), cc = oc.dot(oc) - kSphereRadius * kSphereRadius;
        const double disc = b * b - 4 * a * cc;
        if (disc >= 0) {
          const double s0 = (-b - std::sqrt(disc)) / (2 * a);
          if (s0 > 0 && (s < 0 || s0 < s)) s = s0;
        }
      }
      if (s > 0) depth.at(u, v) = static_cast<float>(s);
    }
  }
  return depth;
}

// Distance of a world point to the nearest true surface.
double surface_distance(const Eigen::Vector3d& p, bool sphere) {
  double d = std::abs(p.z() - kPlaneZ);
  if (sphere) d = std::min(d, std::abs((p - kSphereCentre).norm() - kSphereRadius));
  return d;
}

std::vector<SE3> scene_poses() {
  std::vector<SE3> poses;
  for (int i = 0; i < 8; ++i) {
    const double a = 2.0 * 3.14159265358979 * i / 8.0;
    poses.push_back(look_at(Eigen::Vector3d(0.35 * std::cos(a), 0.25 * std::sin(a), 0.1 * std::sin(2 * a)),
                            Eigen::Vector3d(0, 0, kPlaneZ)));
  }
  return poses;
}

ColorImage flat_color(const Camera& cam, std::uint8_t r, std::uint8_t g, std::uint8_t b) {
  ColorImage img(cam.width, cam.height, 3);
  for (int v = 0; v < cam.height; ++v)
    for (int u = 0; u < cam.width; ++u) {
      img.at(u, v, 0) = r;
      img.at(u, v, 1) = g;
      img.at(u, v, 2) = b;
    }
  return img;
}

// A fresh folder, removed when the test process exits (ORBEEZ_KEEP_TEST_FILES=1 keeps it).
std::string temp_dir(const std::string& name) { return ::orbeez::test::make_temp_dir("tsdf_map_test_" + name); }

// ---------------------------------------------------------------------------------------------
// A host for the plugin: records log lines, renders "other maps" through a callback.
class TestHost : public HostContext {
 public:
  explicit TestHost(std::string dir) : dir_(std::move(dir)) {}
  void log(LogLevel level, const std::string& message) noexcept override {
    lines.push_back({level, message});
  }
  bool log_enabled(LogLevel) const noexcept override { return true; }
  int thread_budget() const noexcept override { return 2; }
  std::string output_dir() const override { return dir_; }
  std::uint64_t seed() const noexcept override { return 0; }
  ComputeBackend* compute_backend() noexcept override { return nullptr; }
  Status render_map(const std::string& name, const RenderRequest& request, RenderResult& result) override {
    if (!other_map || name != other_name) return Status::not_found("no map '" + name + "'");
    return other_map(request, result);
  }
  bool stop_requested() const noexcept override { return false; }

  std::size_t count(LogLevel level, const std::string& needle) const {
    return std::count_if(lines.begin(), lines.end(), [&](const auto& l) {
      return l.first == level && l.second.find(needle) != std::string::npos;
    });
  }

  std::vector<std::pair<LogLevel, std::string>> lines;
  std::string other_name;
  std::function<Status(const RenderRequest&, RenderResult&)> other_map;

 private:
  std::string dir_;
};

struct PluginDeleter {
  void operator()(Map* m) const { orbeez_plugin_exports::destroy(m); }
};
using MapPtr = std::unique_ptr<Map, PluginDeleter>;

// Defaults from the plugin's own ParamSpecs, with overrides (YAML-like text).
ParamSet params_with(const std::map<std::string, std::string>& overrides = {}) {
  const PluginDescriptor* d = orbeez_plugin_exports::descriptor();
  ParamSet set;
  for (std::size_t i = 0; i < d->param_count; ++i) {
    const ParamSpec& s = d->params[i];
    auto it = overrides.find(s.name);
    const std::string text = it != overrides.end() ? it->second : s.default_value;
    switch (s.type) {
      case ParamType::boolean:
        set.set(s.name, text == "true");
        break;
      case ParamType::integer:
        set.set(s.name, static_cast<std::int64_t>(std::stoll(text)));
        break;
      case ParamType::real:
        set.set(s.name, std::stod(text));
        break;
      case ParamType::string:
        set.set(s.name, text);
        break;
      case ParamType::real_list:
        set.set(s.name, std::vector<double>{});
        break;
    }
  }
  return set;
}

MapPtr make_map(TestHost& host, const std::map<std::string, std::string>& overrides = {}) {
  MapPtr map(static_cast<Map*>(orbeez_plugin_exports::create()));
  EXPECT_TRUE(map);
  const Status s = map->configure(params_with(overrides), host);
  EXPECT_TRUE(s.is_ok()) << s.to_string();
  EXPECT_TRUE(map->start().is_ok());
  return map;
}

KeyframePtr make_keyframe(std::uint64_t id, const Camera& cam, const SE3& pose, DepthImage depth,
                          ColorImage color = ColorImage()) {
  auto kf = std::make_shared<Keyframe>();
  kf->id = id;
  kf->frame_index = id;
  kf->T_world_cam = pose;
  kf->camera = cam;
  kf->depth = std::move(depth);
  kf->color = color.empty() ? flat_color(cam, 200, 100, 50) : std::move(color);
  return kf;
}

void run_steps(Map& map) {
  StepBudget budget;
  budget.iterations = 1000;
  StepResult r;
  ASSERT_TRUE(map.step(budget, r).is_ok());
  EXPECT_TRUE(r.idle);
}

RenderResult render(Map& map, const Camera& cam, const SE3& pose) {
  RenderRequest req;
  req.camera = cam;
  req.T_world_cam = pose;
  RenderResult res;
  const Status s = map.render(req, res);
  EXPECT_TRUE(s.is_ok()) << s.to_string();
  return res;
}

// Mean |rendered - truth| over pixels where both have depth, and the fraction of true pixels hit.
std::pair<double, double> depth_error(const DepthImage& rendered, const DepthImage& truth) {
  double sum = 0;
  std::size_t n = 0, valid = 0;
  for (int v = 0; v < truth.height(); ++v)
    for (int u = 0; u < truth.width(); ++u) {
      if (!(truth.at(u, v) > 0)) continue;
      ++valid;
      if (!(rendered.at(u, v) > 0)) continue;
      sum += std::abs(rendered.at(u, v) - truth.at(u, v));
      ++n;
    }
  return {n ? sum / n : std::numeric_limits<double>::infinity(), valid ? double(n) / valid : 0.0};
}

// ---------------------------------------------------------------------------------------------
TEST(TsdfVolume, PlaneIntegratesToTheSignedDistance) {
  VolumeOptions o;
  o.voxel_size = 0.02;
  o.truncation = 0.08;
  o.threads = 2;
  TsdfVolume volume(o);
  const Camera cam = test_camera();
  const SE3 pose = SE3::identity();
  const DepthImage depth = analytic_depth(cam, pose, false);
  tsdf::IntegrateStats st;
  ASSERT_TRUE(volume.integrate(depth.view(), ColorView{}, cam, pose, 1.0f, &st).is_ok());
  EXPECT_EQ(st.valid_pixels, static_cast<std::size_t>(cam.width * cam.height));
  // Along the optical axis the voxel at z has signed distance min(2 - z, truncation); voxels more
  // than the truncation behind the plane are unobserved.
  auto acc = volume.field().getConstAccessor();
  int checked = 0;
  for (int k = 80; k <= 110; ++k) {
    const double z = k * o.voxel_size;
    float value = 0;
    const bool on = acc.probeValue(openvdb::Coord(0, 0, k), value);
    if (kPlaneZ - z < -o.truncation - 1e-6) {
      EXPECT_FALSE(on) << "z " << z;
      continue;
    }
    if (kPlaneZ - z > o.truncation + 1e-6 && !on) continue;  // outside the visited blocks
    ASSERT_TRUE(on) << "z " << z;
    EXPECT_NEAR(value, std::min(kPlaneZ - z, o.truncation), 1e-5) << "z " << z;
    ++checked;
  }
  EXPECT_GE(checked, 9);
  // Every voxel anywhere matches the analytic projective distance of its own pixel.
  std::size_t n = 0;
  for (auto it = volume.field().tree().cbeginValueOn(); it; ++it) {
    const double z = it.getCoord().z() * o.voxel_size;
    ASSERT_NEAR(*it, std::min(kPlaneZ - z, o.truncation), 1e-5);
    ++n;
  }
  EXPECT_GT(n, 1000u);
  // Weight: (1 m / 2 m)^weight_exponent per observation (default exponent 1).
  float w = 0;
  ASSERT_TRUE(volume.weight().getConstAccessor().probeValue(openvdb::Coord(0, 0, 100), w));
  EXPECT_NEAR(w, 0.5, 1e-6);
}

TEST(TsdfVolume, SyntheticSceneMeshAndRenderMatchTheTrueSurface) {
  VolumeOptions o;
  o.voxel_size = 0.02;
  o.truncation = 0.08;
  o.threads = 2;
  TsdfVolume volume(o);
  const Camera cam = test_camera();
  for (const SE3& pose : scene_poses()) {
    const DepthImage depth = analytic_depth(cam, pose, true);
    const ColorImage color = flat_color(cam, 30, 140, 220);
    ASSERT_TRUE(volume.integrate(depth.view(), color.view(), cam, pose, 1.0f).is_ok());
  }
  const tsdf::Mesh mesh = volume.extract_mesh();
  ASSERT_GT(mesh.vertices.size(), 1000u);
  ASSERT_GT(mesh.triangles.size(), 1000u);
  std::vector<double> errors;
  for (const auto& v : mesh.vertices) errors.push_back(surface_distance(v.cast<double>(), true));
  std::sort(errors.begin(), errors.end());
  const double half_voxel = 0.5 * o.voxel_size;
  const double p99 = errors[errors.size() * 99 / 100];
  const double median = errors[errors.size() / 2];
  std::size_t within = std::count_if(errors.begin(), errors.end(), [&](double e) { return e <= half_voxel; });
  RecordProperty("mesh_median_error_m", std::to_string(median));
  EXPECT_LT(median, 0.1 * o.voxel_size);
  EXPECT_LT(p99, half_voxel) << "99th percentile " << p99;
  EXPECT_GE(double(within) / errors.size(), 0.995) << "max " << errors.back();
  // Vertex colours are the images' colour.
  EXPECT_NEAR(mesh.colors[mesh.colors.size() / 2][2], 220, 2);

  // Rendering a pose between the integrated ones recovers the exact depth.
  const SE3 novel = look_at(Eigen::Vector3d(0.1, 0.05, 0.05), Eigen::Vector3d(0, 0, kPlaneZ));
  RenderRequest req;
  req.camera = cam;
  req.T_world_cam = novel;
  RenderResult res;
  ASSERT_TRUE(volume.render(req, res).is_ok());
  const DepthImage truth = analytic_depth(cam, novel, true);
  const auto [l1, hits] = depth_error(res.depth, truth);
  EXPECT_LT(l1, 0.1 * o.voxel_size) << "Depth L1";
  EXPECT_GT(hits, 0.97);
  EXPECT_NEAR(res.color.at(cam.width / 2, cam.height / 2, 2), 220.0 / 255.0, 0.02);

  // Surface points lie within a voxel of the surface.
  PointCloud cloud;
  volume.surface_points(cloud);
  ASSERT_GT(cloud.positions.size(), 500u);
  std::size_t close = 0;
  for (const auto& p : cloud.positions) close += surface_distance(p.cast<double>(), true) <= o.voxel_size;
  EXPECT_GT(double(close) / cloud.positions.size(), 0.99);
}

// The foundation's synthetic room (exact depth, known poses): the fused surface must match the
// generator's own depth to within half a voxel, seen from the integrated views.
TEST(TsdfVolume, FoundationSyntheticRoomMatchesItsExactDepth) {
  DatasetOptions dataset_options;
  dataset_options.format = "synthetic";
  dataset_options.sensor = SensorType::rgbd;
  SyntheticOptions synth;
  synth.frames = 60;
  synth.width = 160;
  synth.height = 120;
  synth.seed = 11;
  std::unique_ptr<Dataset> dataset = make_synthetic_dataset(synth, dataset_options);
  const Camera cam = dataset->camera();
  VolumeOptions o;
  o.voxel_size = 0.02;
  o.truncation = 0.08;
  o.max_depth = 8.0;
  o.threads = 2;
  TsdfVolume volume(o);
  std::vector<LoadedFrame> frames;
  for (std::size_t i = 0; i < dataset->size(); i += 3) {
    frames.push_back(dataset->load(i));
    const LoadedFrame& f = frames.back();
    ASSERT_TRUE(f.T_world_cam_gt.has_value());
    ASSERT_TRUE(volume.integrate(f.depth.view(), f.color.view(), cam, *f.T_world_cam_gt, 1.0f).is_ok());
  }
  // Mesh: every vertex should sit on the surface some integrated view saw; its distance to that
  // surface along the view's axis is |z - depth| at its pixel, minimised over the views (the
  // others may see it occluded).
  const tsdf::Mesh mesh = volume.extract_mesh();
  ASSERT_GT(mesh.vertices.size(), 2000u);
  const double half_voxel = 0.5 * o.voxel_size;
  std::size_t within = 0, checked = 0;
  for (std::size_t k = 0; k < mesh.vertices.size(); k += 7) {
    const Eigen::Vector3d p = mesh.vertices[k].cast<double>();
    double best = std::numeric_limits<double>::infinity();
    for (const LoadedFrame& f : frames) {
      const Eigen::Vector3d p_cam = f.T_world_cam_gt->inverse() * p;
      if (p_cam.z() <= 0.1) continue;
      const Eigen::Vector2d uv = cam.project(p_cam);
      const int u = static_cast<int>(std::lround(uv.x())), v = static_cast<int>(std::lround(uv.y()));
      if (u < 0 || v < 0 || u >= cam.width || v >= cam.height) continue;
      const float d = f.depth.at(u, v);
      if (d > 0) best = std::min(best, std::abs(p_cam.z() - d));
    }
    if (!std::isfinite(best)) continue;
    ++checked;
    within += best <= half_voxel;
  }
  ASSERT_GT(checked, 200u);
  RecordProperty("mesh_fraction_within_half_voxel", std::to_string(double(within) / checked));
  EXPECT_GE(double(within) / checked, 0.95) << within << " of " << checked << " vertices within half a voxel";

  // Renders along integrated poses reproduce the generator's depth.
  for (std::size_t k = 0; k < frames.size(); k += 5) {
    RenderRequest req;
    req.camera = cam;
    req.T_world_cam = *frames[k].T_world_cam_gt;
    RenderResult res;
    ASSERT_TRUE(volume.render(req, res).is_ok());
    const auto [l1, hits] = depth_error(res.depth, frames[k].depth);
    RecordProperty("render_l1_m_frame_" + std::to_string(frames[k].index), std::to_string(l1));
    RecordProperty("render_hits_frame_" + std::to_string(frames[k].index), std::to_string(hits));
    EXPECT_LT(l1, half_voxel) << "frame " << frames[k].index;
    EXPECT_GT(hits, 0.97) << "frame " << frames[k].index;
  }
}

// Density mode: the mesh of the occupied threshold wraps the seen side of the surface. Occupied
// voxels are those within half a voxel diagonal (0.87 voxel) of a measured depth, free ones lie in
// front, so the level sits between the last free and the first hit voxel: within a voxel of the
// true surface, and on its camera side (the side behind it is unobserved and not meshed).
TEST(TsdfVolume, DensityModeMeshLiesOnTheSurface) {
  VolumeOptions o;
  o.mode = Mode::density;
  o.voxel_size = 0.02;
  o.threads = 2;
  TsdfVolume volume(o);
  const Camera cam = test_camera();
  for (const SE3& pose : scene_poses()) {
    const DepthImage depth = analytic_depth(cam, pose, true);
    const ColorImage color = flat_color(cam, 30, 140, 220);
    ASSERT_TRUE(volume.integrate(depth.view(), color.view(), cam, pose, 1.0f).is_ok());
  }
  const tsdf::Mesh mesh = volume.extract_mesh();
  ASSERT_GT(mesh.vertices.size(), 1000u);
  ASSERT_GT(mesh.triangles.size(), 1000u);
  std::vector<double> errors;
  std::size_t camera_side = 0;
  for (const auto& v : mesh.vertices) {
    const Eigen::Vector3d p = v.cast<double>();
    errors.push_back(surface_distance(p, true));
    // The cameras sit near z = 0: the camera side of the plane is z < 2, of the sphere outside it.
    const bool on_plane = std::abs(p.z() - kPlaneZ) < std::abs((p - kSphereCentre).norm() - kSphereRadius);
    camera_side += on_plane ? p.z() <= kPlaneZ : (p - kSphereCentre).norm() >= kSphereRadius;
  }
  std::sort(errors.begin(), errors.end());
  const double median = errors[errors.size() / 2];
  const std::size_t within =
      std::count_if(errors.begin(), errors.end(), [&](double e) { return e <= o.voxel_size; });
  RecordProperty("density_mesh_median_error_m", std::to_string(median));
  EXPECT_LT(median, 0.75 * o.voxel_size);
  EXPECT_GE(double(within) / errors.size(), 0.95) << "max " << errors.back();
  EXPECT_GE(double(camera_side) / errors.size(), 0.95);
  // Vertex colours are the images' colour (mean colour of the hits).
  EXPECT_NEAR(mesh.colors[mesh.colors.size() / 2][2], 220, 2);
  // No vertex floats in the free space in front of the surface.
  EXPECT_LT(errors.back(), 2 * o.voxel_size);
}

TEST(TsdfVolume, RemovingAnObservationRestoresTheVolume) {
  VolumeOptions o;
  o.threads = 2;
  TsdfVolume volume(o);
  const Camera cam = test_camera();
  const auto poses = scene_poses();
  const DepthImage d0 = analytic_depth(cam, poses[0], true), d1 = analytic_depth(cam, poses[3], true);
  ASSERT_TRUE(volume.integrate(d0.view(), ColorView{}, cam, poses[0], 1.0f).is_ok());
  const std::uint64_t voxels = volume.active_voxels();
  ASSERT_TRUE(volume.integrate(d1.view(), ColorView{}, cam, poses[3], 1.0f).is_ok());
  EXPECT_GT(volume.active_voxels(), voxels);
  ASSERT_TRUE(volume.integrate(d1.view(), ColorView{}, cam, poses[3], -1.0f).is_ok());
  EXPECT_EQ(volume.active_voxels(), voxels);
  TsdfVolume fresh(o);
  ASSERT_TRUE(fresh.integrate(d0.view(), ColorView{}, cam, poses[0], 1.0f).is_ok());
  auto acc = volume.field().getConstAccessor();
  for (auto it = fresh.field().tree().cbeginValueOn(); it; ++it) {
    float v = 0;
    ASSERT_TRUE(acc.probeValue(it.getCoord(), v));
    ASSERT_NEAR(v, *it, 1e-4);
  }
  ASSERT_TRUE(volume.integrate(d0.view(), ColorView{}, cam, poses[0], -1.0f).is_ok());
  EXPECT_EQ(volume.active_voxels(), 0u);
  EXPECT_TRUE(volume.empty());
}

// Moving keyframes (remove at the old pose, add at the new one), many times and interleaved, as
// loop closing and bundle adjustment do: the volume must equal one integrated at the final poses.
TEST(TsdfVolume, RepeatedMovesEqualAFreshIntegration) {
  VolumeOptions o;
  o.threads = 2;
  const Camera cam = test_camera();
  const auto poses = scene_poses();
  std::vector<DepthImage> depth;
  for (std::size_t k = 0; k < poses.size(); ++k) depth.push_back(analytic_depth(cam, poses[k], true));
  auto moved = [&](std::size_t k, int step) {
    const Eigen::Vector3d t(0.03 * std::sin(1.0 + step + k), -0.02 * std::cos(2.0 * step + k), 0.04 * std::sin(0.5 * step));
    const Eigen::Matrix3d R = Eigen::AngleAxisd(0.02 * std::sin(step + 2.0 * k), Eigen::Vector3d(0.3, 1, 0.2).normalized()).toRotationMatrix();
    return SE3(R, t) * poses[k];
  };
  TsdfVolume volume(o);
  std::vector<SE3> at = poses;
  for (std::size_t k = 0; k < poses.size(); ++k)
    ASSERT_TRUE(volume.integrate(depth[k].view(), ColorView{}, cam, at[k], 1.0f).is_ok());
  for (int step = 0; step < 6; ++step) {
    for (std::size_t k = 0; k < poses.size(); ++k) {
      const SE3 next = step == 5 ? moved(k, 100) : moved(k, step);
      ASSERT_TRUE(volume.integrate(depth[k].view(), ColorView{}, cam, at[k], -1.0f).is_ok());
      ASSERT_TRUE(volume.integrate(depth[k].view(), ColorView{}, cam, next, 1.0f).is_ok());
      at[k] = next;
    }
  }
  TsdfVolume fresh(o);
  for (std::size_t k = 0; k < poses.size(); ++k)
    ASSERT_TRUE(fresh.integrate(depth[k].view(), ColorView{}, cam, at[k], 1.0f).is_ok());
  EXPECT_EQ(volume.active_voxels(), fresh.active_voxels());
  auto acc = volume.field().getConstAccessor();
  double worst = 0;
  std::size_t missing = 0;
  for (auto it = fresh.field().tree().cbeginValueOn(); it; ++it) {
    float v = 0;
    if (!acc.probeValue(it.getCoord(), v)) { ++missing; continue; }
    worst = std::max(worst, static_cast<double>(std::abs(v - *it)));
  }
  EXPECT_EQ(missing, 0u);
  EXPECT_LT(worst, 1e-3) << "largest field difference (m)";
}

// ---------------------------------------------------------------------------------------------
TEST(TsdfMapPlugin, EmptyMapRendersNoHits) {
  TestHost host(temp_dir("empty"));
  MapPtr map = make_map(host);
  const RenderResult res = render(*map, test_camera(), SE3::identity());
  ASSERT_EQ(res.depth.width(), test_camera().width);
  ASSERT_EQ(res.depth.height(), test_camera().height);
  for (std::size_t i = 0; i < res.depth.size(); ++i) ASSERT_EQ(res.depth.data()[i], 0.0f);
  for (std::size_t i = 0; i < res.opacity.size(); ++i) ASSERT_EQ(res.opacity.data()[i], 0.0f);
  PointCloud cloud;
  EXPECT_TRUE(map->export_points(cloud).is_ok());
  EXPECT_TRUE(cloud.positions.empty());
}

TEST(TsdfMapPlugin, PoseCorrectionMovesTheSurface) {
  TestHost host(temp_dir("correction"));
  MapPtr map = make_map(host);
  const Camera cam = test_camera();
  const SE3 pose = SE3::identity();
  // The camera was really 10 cm further back than first published: the plane is at 2.1 m.
  ASSERT_TRUE(map->add_keyframe(make_keyframe(1, cam, pose, analytic_depth(cam, pose, false))).is_ok());
  run_steps(*map);
  auto [l1, hits] = depth_error(render(*map, cam, pose).depth, analytic_depth(cam, pose, false));
  EXPECT_LT(l1, 1e-3);
  const SE3 corrected(Eigen::Quaterniond::Identity(), Eigen::Vector3d(0, 0, 0.1));
  ASSERT_TRUE(map->apply_corrections({{1, corrected}, {99, corrected}}).is_ok());  // 99: unknown, ignored
  run_steps(*map);
  // From the corrected pose the plane is 2 m away again, as its depth said...
  std::tie(l1, hits) = depth_error(render(*map, cam, corrected).depth, analytic_depth(cam, SE3(), false));
  EXPECT_LT(l1, 1e-3);
  EXPECT_GT(hits, 0.95);  // one view: the outermost pixel ring lacks observed neighbours
  // ...so seen from the original pose it is 2.1 m away, and nothing is left at 2.0 m.
  // Where the old view reaches past what the corrected one saw, the rim of the observed band is
  // rendered from partly observed stencils: within a voxel there, exact inside.
  const RenderResult from_old = render(*map, cam, pose);
  std::size_t hit_pixels = 0;
  for (int v = 0; v < cam.height; ++v)
    for (int u = 0; u < cam.width; ++u) {
      const float d = from_old.depth.at(u, v);
      if (d == 0) continue;
      ++hit_pixels;
      // The old view reaches ~4 px (80 * (1 - 2.0 / 2.1)) past the corrected one's frustum.
      const bool rim = u < 6 || v < 6 || u >= cam.width - 6 || v >= cam.height - 6;
      ASSERT_NEAR(d, kPlaneZ + 0.1, rim ? 0.02 : 1e-3) << "pixel " << u << ", " << v;
    }
  EXPECT_GT(hit_pixels, from_old.depth.size() * 8 / 10);
  MapStats stats;
  ASSERT_TRUE(map->stats(stats).is_ok());
  double reintegrated = -1;
  for (const auto& [k, v] : stats.extra)
    if (k == "reintegrated_keyframes") reintegrated = v;
  EXPECT_EQ(reintegrated, 1.0);
}

// A render (and an export or a snapshot) shows every keyframe and correction the map has been
// given, whether or not step() got to them: the host evaluates a sequential run right after its
// last frame, when loop closing's corrections may still be queued.
TEST(TsdfMapPlugin, RenderIncludesQueuedCorrections) {
  TestHost host(temp_dir("queued"));
  MapPtr map = make_map(host);
  const Camera cam = test_camera();
  const SE3 pose = SE3::identity();
  ASSERT_TRUE(map->add_keyframe(make_keyframe(1, cam, pose, analytic_depth(cam, pose, false))).is_ok());
  // Not stepped: the render integrates the queued keyframe first.
  auto [l1, hits] = depth_error(render(*map, cam, pose).depth, analytic_depth(cam, pose, false));
  EXPECT_LT(l1, 1e-3);
  EXPECT_GT(hits, 0.95);
  const SE3 corrected(Eigen::Quaterniond::Identity(), Eigen::Vector3d(0, 0, 0.1));
  ASSERT_TRUE(map->apply_corrections({{1, corrected}}).is_ok());
  // Not stepped either: seen from the corrected pose the plane is 2 m away, as its depth said.
  std::tie(l1, hits) = depth_error(render(*map, cam, corrected).depth, analytic_depth(cam, SE3(), false));
  EXPECT_LT(l1, 1e-3);
  EXPECT_GT(hits, 0.95);
  StepBudget budget;
  budget.iterations = 10;
  StepResult r;
  ASSERT_TRUE(map->step(budget, r).is_ok());
  EXPECT_TRUE(r.idle) << "the render did the queued work";
  EXPECT_EQ(r.iterations, 0u);
}

TEST(TsdfMapPlugin, SaveLoadRoundTrip) {
  const std::string dir = temp_dir("save");
  TestHost host(dir);
  MapPtr map = make_map(host);
  const Camera cam = test_camera();
  std::uint64_t id = 0;
  for (const SE3& pose : scene_poses())
    ASSERT_TRUE(map->add_keyframe(make_keyframe(++id, cam, pose, analytic_depth(cam, pose, true))).is_ok());
  run_steps(*map);
  ASSERT_TRUE(map->save(dir).is_ok());
  ASSERT_TRUE(fs::exists(dir + "/tsdf.vdb"));
  ASSERT_TRUE(fs::exists(dir + "/mesh.ply"));
  EXPECT_FALSE(fs::exists(dir + "/tsdf.vdb.tmp"));
  {
    std::ifstream ply(dir + "/mesh.ply", std::ios::binary);
    std::string line;
    std::getline(ply, line);
    EXPECT_EQ(line, "ply");
  }
  // Other VDB tools see the three named grids.
  {
    openvdb::io::File file(dir + "/tsdf.vdb");
    file.open();
    EXPECT_TRUE(file.hasGrid("tsdf"));
    EXPECT_TRUE(file.hasGrid("weight"));
    EXPECT_TRUE(file.hasGrid("color"));
  }
  TestHost host2(dir);
  MapPtr loaded = make_map(host2);
  const Status s = loaded->load(dir);
  ASSERT_TRUE(s.is_ok()) << s.to_string();
  const SE3 view = look_at(Eigen::Vector3d(0.1, 0.05, 0.05), Eigen::Vector3d(0, 0, kPlaneZ));
  const RenderResult a = render(*map, cam, view), b = render(*loaded, cam, view);
  std::size_t hits = 0;
  for (std::size_t i = 0; i < a.depth.size(); ++i) {
    ASSERT_EQ(a.depth.data()[i], b.depth.data()[i]);
    hits += a.depth.data()[i] > 0;
  }
  EXPECT_GT(hits, a.depth.size() * 9 / 10);
  for (std::size_t i = 0; i < a.color.size(); ++i) ASSERT_EQ(a.color.data()[i], b.color.data()[i]);
}

TEST(TsdfMapPlugin, DensityModeRendersTheFirstOccupiedVoxel) {
  TestHost host(temp_dir("density"));
  MapPtr map = make_map(host, {{"mode", "density"}});
  const Camera cam = test_camera();
  std::uint64_t id = 0;
  for (const SE3& pose : scene_poses())
    ASSERT_TRUE(map->add_keyframe(make_keyframe(++id, cam, pose, analytic_depth(cam, pose, true))).is_ok());
  run_steps(*map);
  const SE3 view = look_at(Eigen::Vector3d(0.1, 0.05, 0.05), Eigen::Vector3d(0, 0, kPlaneZ));
  const auto [l1, hits] = depth_error(render(*map, cam, view).depth, analytic_depth(cam, view, true));
  EXPECT_LT(l1, 0.02);  // within a voxel
  EXPECT_GT(hits, 0.95);
  // Occupied points lie on the surface; free space in front of it is not occupied.
  PointCloud cloud;
  ASSERT_TRUE(map->export_points(cloud).is_ok());
  ASSERT_GT(cloud.positions.size(), 500u);
  std::size_t close = 0;
  for (const auto& p : cloud.positions) close += surface_distance(p.cast<double>(), true) <= 0.03;
  EXPECT_GT(double(close) / cloud.positions.size(), 0.98);
  const std::string dir = temp_dir("density_save");
  ASSERT_TRUE(map->save(dir).is_ok());
  openvdb::io::File file(dir + "/tsdf.vdb");
  file.open();
  EXPECT_TRUE(file.hasGrid("density"));
}

TEST(TsdfMapPlugin, DepthFromAnotherMapWhenKeyframesHaveNone) {
  TestHost host(temp_dir("from_map"));
  host.other_name = "nerf";
  int calls = 0;
  host.other_map = [&](const RenderRequest& req, RenderResult& res) {
    ++calls;
    res.depth = analytic_depth(req.camera, req.T_world_cam, true);
    return Status::ok();
  };
  MapPtr map = make_map(host, {{"depth_from_map", "nerf"}});
  const Camera cam = test_camera();
  std::uint64_t id = 0;
  for (const SE3& pose : scene_poses())
    ASSERT_TRUE(map->add_keyframe(make_keyframe(++id, cam, pose, {})).is_ok());
  run_steps(*map);
  EXPECT_EQ(calls, 8);
  const SE3 view = look_at(Eigen::Vector3d(0.1, 0.05, 0.05), Eigen::Vector3d(0, 0, kPlaneZ));
  const auto [l1, hits] = depth_error(render(*map, cam, view).depth, analytic_depth(cam, view, true));
  EXPECT_LT(l1, 0.002);
  EXPECT_GT(hits, 0.97);
  // A correction re-uses the stored render: no new render call.
  ASSERT_TRUE(
      map->apply_corrections({{1, look_at(Eigen::Vector3d(0, 0, 0.05), Eigen::Vector3d(0, 0, 2))}}).is_ok());
  run_steps(*map);
  EXPECT_EQ(calls, 8);
  // A name that is not a map of the run is an error naming it.
  TestHost host2(temp_dir("from_map2"));
  MapPtr bad = make_map(host2, {{"depth_from_map", "nope"}});
  ASSERT_TRUE(bad->add_keyframe(make_keyframe(1, cam, SE3(), {})).is_ok());
  StepBudget budget;
  budget.iterations = 10;
  StepResult r;
  const Status s = bad->step(budget, r);
  EXPECT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("nope"), std::string::npos) << s.message();
}

TEST(TsdfMapPlugin, NoDepthAnywhereSaysSoOnceAndStaysEmpty) {
  TestHost host(temp_dir("nodepth"));
  MapPtr map = make_map(host);
  const Camera cam = test_camera();
  for (std::uint64_t i = 1; i <= 3; ++i)
    ASSERT_TRUE(map->add_keyframe(make_keyframe(i, cam, SE3(), {})).is_ok());
  run_steps(*map);
  EXPECT_EQ(host.count(LogLevel::warn, "no depth"), 1u);
  MapStats stats;
  ASSERT_TRUE(map->stats(stats).is_ok());
  EXPECT_EQ(stats.keyframes, 0u);
}

TEST(TsdfMapPlugin, BadDepthIsSkippedOrIgnoredWithoutCrashing) {
  TestHost host(temp_dir("bad"));
  MapPtr map = make_map(host);
  const Camera cam = test_camera();
  // Zeros and NaNs in an otherwise good image: only the good pixels count.
  DepthImage holes = analytic_depth(cam, SE3(), false);
  for (int v = 0; v < cam.height; ++v)
    for (int u = 0; u < cam.width; ++u) {
      if (u < 40)
        holes.at(u, v) = 0.0f;
      else if (u < 60)
        holes.at(u, v) = std::numeric_limits<float>::quiet_NaN();
      else if (u < 70)
        holes.at(u, v) = std::numeric_limits<float>::infinity();
      else if (u < 75)
        holes.at(u, v) = -1.0f;
    }
  ASSERT_TRUE(map->add_keyframe(make_keyframe(1, cam, SE3(), holes)).is_ok());
  // Wrong size: skipped with a warning.
  ASSERT_TRUE(map->add_keyframe(make_keyframe(2, cam, SE3(), DepthImage(10, 10, 1, 2.0f))).is_ok());
  // Everything beyond range (depth in millimetres read as metres): warned once, nothing integrated.
  for (std::uint64_t i = 3; i <= 5; ++i)
    ASSERT_TRUE(map->add_keyframe(make_keyframe(i, cam, SE3(), DepthImage(cam.width, cam.height, 1, 2000.0f)))
                    .is_ok());
  run_steps(*map);
  EXPECT_EQ(host.count(LogLevel::warn, "skipped"), 1u);
  EXPECT_EQ(host.count(LogLevel::warn, "no depth inside"), 1u);
  const RenderResult res = render(*map, cam, SE3());
  std::size_t hits_left = 0, hits_right = 0;
  for (int v = 0; v < cam.height; ++v)
    for (int u = 0; u < cam.width; ++u) {
      const float d = res.depth.at(u, v);
      ASSERT_TRUE(std::isfinite(d));
      if (d > 0) (u < 70 ? hits_left : hits_right)++;
      if (u >= 80 && d > 0) {
        // One view: its outermost pixel ring is rendered from partly observed stencils.
        const bool rim = v < 3 || v >= cam.height - 3 || u >= cam.width - 3;
        ASSERT_NEAR(d, kPlaneZ, rim ? 0.02 : 1e-3) << "pixel " << u << ", " << v;
      }
    }
  EXPECT_GT(hits_right, static_cast<std::size_t>(cam.height * 80 * 0.95));
  MapStats stats;
  ASSERT_TRUE(map->stats(stats).is_ok());
  EXPECT_EQ(stats.keyframes, 1u);
  // No NaN reached the volume: every rendered depth was finite and the map still meshes.
  EXPECT_TRUE(map->save(temp_dir("bad_save")).is_ok());
}

TEST(TsdfMapPlugin, LoadRefusesAVdbWithoutTheGrids) {
  const std::string dir = temp_dir("foreign");
  {
    openvdb::initialize();
    openvdb::FloatGrid::Ptr g = openvdb::FloatGrid::create(0.0f);
    g->setName("density_of_something_else");
    g->tree().setValue(openvdb::Coord(1, 2, 3), 1.0f);
    openvdb::io::File file(dir + "/tsdf.vdb");
    file.write({g});
  }
  TestHost host(dir);
  MapPtr map = make_map(host);
  Status s = map->load(dir);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument) << s.to_string();
  EXPECT_NE(s.message().find("density_of_something_else"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("'tsdf'"), std::string::npos) << s.message();
  // Not a VDB at all, and no file.
  { std::ofstream(dir + "/tsdf.vdb") << "not a vdb"; }
  s = map->load(dir);
  EXPECT_EQ(s.code(), StatusCode::io_error) << s.to_string();
  s = map->load(dir + "/missing");
  EXPECT_EQ(s.code(), StatusCode::io_error) << s.to_string();
  // Unwritable output: a clear io_error, no crash.
  s = map->save("/proc/definitely/not/writable");
  EXPECT_EQ(s.code(), StatusCode::io_error) << s.to_string();
}

TEST(TsdfMapPlugin, RejectsInconsistentParameters) {
  TestHost host(temp_dir("params"));
  MapPtr map(static_cast<Map*>(orbeez_plugin_exports::create()));
  Status s = map->configure(params_with({{"voxel_size", "0.05"}, {"truncation", "0.01"}}), host);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("truncation"), std::string::npos);
  MapPtr map2(static_cast<Map*>(orbeez_plugin_exports::create()));
  s = map2->configure(params_with({{"min_depth", "5"}, {"max_depth", "1"}}), host);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
}

// ---------------------------------------------------------------------------------------------
// Real data: 7-Scenes redkitchen, 100 frames with ground-truth poses, 2 cm voxels, 8 cm
// truncation; renders at 320x240 along every 10th ground-truth pose against the real depth.
std::string data_dir() {
  const char* env = std::getenv("ORBEEZ_DATA_DIR");
  return env && *env ? env : ORBEEZ_DEFAULT_DATA_DIR;
}

TEST(TsdfMapRealData, SevenScenesRedkitchenDepthL1) {
  const std::string path = data_dir() + "/7scenes_redkitchen_a";
  if (!fs::exists(path)) GTEST_SKIP() << "7-Scenes data not found at " << path << " (set ORBEEZ_DATA_DIR)";
  DatasetOptions opt;
  opt.format = "7scenes";
  opt.path = path;
  opt.sensor = SensorType::rgbd;
  opt.max_frames = 100;
  const auto dataset = open_dataset(opt);
  ASSERT_EQ(dataset->size(), 100u);
  VolumeOptions o;
  o.voxel_size = 0.02;
  o.truncation = 0.08;
  o.threads = 2;
  TsdfVolume volume(o);
  std::vector<LoadedFrame> eval;
  for (std::size_t i = 0; i < dataset->size(); ++i) {
    LoadedFrame f = dataset->load(i);
    ASSERT_TRUE(f.T_world_cam_gt.has_value());
    ASSERT_TRUE(
        volume.integrate(f.depth.view(), f.color.view(), dataset->camera(), *f.T_world_cam_gt, 1.0f).is_ok());
    if (i % 10 == 5) eval.push_back(std::move(f));
  }
  const Camera half = dataset->camera().scaled(0.5);
  double l1_sum = 0, hit_sum = 0;
  for (const LoadedFrame& f : eval) {
    RenderRequest req;
    req.camera = half;
    req.T_world_cam = *f.T_world_cam_gt;
    req.want_color = true;
    RenderResult res;
    ASSERT_TRUE(volume.render(req, res).is_ok());
    DepthImage truth(half.width, half.height, 1, 0.0f);  // nearest-neighbour downsampling, like the host
    for (int v = 0; v < half.height; ++v)
      for (int u = 0; u < half.width; ++u) truth.at(u, v) = f.depth.at(2 * u, 2 * v);
    const auto [l1, hits] = depth_error(res.depth, truth);
    l1_sum += l1;
    hit_sum += hits;
  }
  const double l1 = l1_sum / eval.size(), hits = hit_sum / eval.size();
  RecordProperty("depth_l1_m", std::to_string(l1));
  RecordProperty("hit_fraction", std::to_string(hits));
  std::printf("7-Scenes 100 frames: Depth L1 %.4f m, hit fraction %.4f, %zu active voxels\n", l1, hits,
              static_cast<std::size_t>(volume.active_voxels()));
  // Measured 1.72 cm and 1.000 (100 frames cover the kitchen less densely than all 500); before
  // the render stepped finely over partly observed stencils and weights went (1 m / d)^1:
  // 1.90 cm and 0.979.
  EXPECT_LT(l1, 0.021);
  EXPECT_GT(hits, 0.99);
}

}  // namespace
