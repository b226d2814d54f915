// Accuracy of a dense cloud (a run's dense.ply) or of a mesh's vertices (mesh.ply) against the
// surface a dataset's ground-truth depth saw: the fraction of points within `radius` metres of a
// back-projected GT depth pixel of every `stride`-th frame (every 2nd pixel). The bar for
// the NeRF's ray-casting triangulation on 7-Scenes: >= 80 % within 5 cm. Also the completeness:
// the fraction of those GT pixels within `radius` of a point (a vertex, for a mesh).
//
//   nerf_cloud_accuracy DENSE_OR_MESH.ply DATASET_DIR [--format 7scenes] [--radius 0.05] [--stride 5]
#include <cmath>
#include <cstdio>
#include <iostream>
#include <string>
#include <unordered_map>
#include <vector>

#include "orbeez/framework/dataset.h"
#include "orbeez/framework/io.h"

namespace {

// Surface points hashed by cells of the query radius: a query looks at the 27 cells around it.
class SurfaceHash {
 public:
  explicit SurfaceHash(double radius) : radius_(radius) {}
  void insert(const Eigen::Vector3f& p) { buckets_[pack(cell_of(p))].push_back(p); }
  bool within(const Eigen::Vector3f& p) const {
    const Eigen::Vector3i c = cell_of(p);
    const float r2 = static_cast<float>(radius_ * radius_);
    for (int dz = -1; dz <= 1; ++dz)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const auto it = buckets_.find(pack(c + Eigen::Vector3i(dx, dy, dz)));
          if (it == buckets_.end()) continue;
          for (const auto& q : it->second)
            if ((q - p).squaredNorm() <= r2) return true;
        }
    return false;
  }
  std::size_t buckets() const { return buckets_.size(); }

 private:
  Eigen::Vector3i cell_of(const Eigen::Vector3f& p) const {
    return (p.cast<double>() / radius_).array().floor().cast<int>();
  }
  static std::uint64_t pack(const Eigen::Vector3i& c) {
    const auto u = [](int v) { return static_cast<std::uint64_t>(v + (1 << 20)) & 0x1FFFFF; };
    return u(c.x()) | (u(c.y()) << 21) | (u(c.z()) << 42);
  }
  double radius_;
  std::unordered_map<std::uint64_t, std::vector<Eigen::Vector3f>> buckets_;
};

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::cerr << "usage: nerf_cloud_accuracy DENSE.ply DATASET_DIR [--format 7scenes] [--radius 0.05] [--stride 5]\n";
    return 2;
  }
  orbeez::DatasetOptions options;
  options.path = argv[2];
  options.format = "7scenes";
  options.sensor = orbeez::sdk::SensorType::rgbd;
  double radius = 0.05;
  std::size_t stride = 5;
  for (int i = 3; i + 1 < argc; i += 2) {
    const std::string flag = argv[i];
    if (flag == "--format") options.format = argv[i + 1];
    else if (flag == "--radius") radius = std::stod(argv[i + 1]);
    else if (flag == "--stride") stride = std::stoul(argv[i + 1]);
    else {
      std::cerr << "unknown flag " << flag << "\n";
      return 2;
    }
  }
  try {
    // Any PLY (a dense cloud, or a mesh: its vertices), as orbeez eval reads them.
    const std::vector<Eigen::Vector3f> points = orbeez::read_ply_geometry(argv[1]).positions;
    options.stride = stride;
    const auto dataset = orbeez::open_dataset(options);
    SurfaceHash surface(radius), cloud(radius);
    for (const auto& p : points) cloud.insert(p);
    std::size_t frames = 0, truth_pixels = 0, truth_covered = 0;
    for (std::size_t i = 0; i < dataset->size(); ++i) {
      const orbeez::LoadedFrame f = dataset->load(i);
      if (!f.T_world_cam_gt || f.depth.empty()) continue;
      ++frames;
      for (int v = 0; v < f.depth.height(); v += 2)
        for (int u = 0; u < f.depth.width(); u += 2) {
          const float d = f.depth.at(u, v);
          if (d <= 0) continue;
          const Eigen::Vector3f p =
              (*f.T_world_cam_gt * dataset->camera().unproject(Eigen::Vector2d(u, v), d)).cast<float>();
          surface.insert(p);
          ++truth_pixels;
          truth_covered += cloud.within(p);
        }
    }
    std::size_t near = 0;
    for (const auto& p : points) near += surface.within(p);
    std::printf("%zu points, %zu within %.3f m of the GT-depth surface of %zu frames: %.1f %%\n", points.size(), near,
                radius, frames, points.empty() ? 0.0 : 100.0 * static_cast<double>(near) / points.size());
    std::printf("completeness: %zu of %zu GT-depth pixels within %.3f m of a point: %.1f %%\n", truth_covered,
                truth_pixels, radius, truth_pixels ? 100.0 * static_cast<double>(truth_covered) / truth_pixels : 0.0);
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 2;
  }
  return 0;
}
