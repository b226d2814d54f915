// Meshes a finished run's NeRF again at other iso-surface settings: loads a nerf_map snapshot
// folder (a run's maps/<name>/) and writes OUT_DIR/mesh_<threshold>.ply for each threshold
// (mesh_threshold: opacity per minimal step, as the map parameter) at --resolution lattice steps
// across the field cube, printing the vertex and triangle counts and the time. With
// nerf_cloud_accuracy MESH.ply DATASET_DIR each mesh's accuracy and completeness against the
// dataset's ground-truth depth follow.
//
//   nerf_mesh SNAPSHOT_DIR OUT_DIR [--thresholds 0.05,0.1,0.2] [--resolution 256]
//       [--log2_table_size 19] [--threads 2] [--plugins build/plugins]
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "bench_backend.h"
#include "nerf_engine.h"

int main(int argc, char** argv) {
  using namespace orbeez;
  if (argc < 3) {
    std::fprintf(stderr, "usage: nerf_mesh SNAPSHOT_DIR OUT_DIR [--thresholds 0.05,0.1,0.2] [--resolution 256] ...\n");
    return 2;
  }
  std::map<std::string, std::string> a = {{"--thresholds", "0.03"}, {"--resolution", "256"},
                                          {"--log2_table_size", "19"}, {"--threads", "2"},
                                          {"--plugins", "build/plugins"}};
  if (!nerf::bench::parse_options(argc, argv, 3, a, "nerf_mesh")) return 2;
  try {
    Registry registry({a["--plugins"]});
    test::TestHost host;
    auto backend = nerf::bench::start_cpu_backend(registry, host, std::stoi(a["--threads"]), a["--plugins"], "nerf_mesh");
    if (!backend) return 1;
    nerf::NerfOptions o;  // nerf_map's default field shape (plugin.cpp), but for the table size
    o.field.grid.per_level_scale = std::exp(std::log(2048.0 / 16.0) / 15.0);
    o.field.grid.log2_table_size = std::stoi(a["--log2_table_size"]);
    o.mesh_resolution = std::stoi(a["--resolution"]);
    std::filesystem::create_directories(argv[2]);
    sdk::Status s;
    std::printf("| mesh_threshold | sigma (1/field unit) | vertices | triangles | cells | seconds | file |\n"
                "|---|---|---|---|---|---|---|\n");
    std::istringstream list(a["--thresholds"]);
    std::string item;
    while (std::getline(list, item, ',')) {
      const double threshold = std::stod(item);
      nerf::NerfOptions per = o;
      per.mesh_threshold = static_cast<float>(threshold);
      // The threshold is an option of the engine: a second engine on the same snapshot per value.
      nerf::NerfEngine meshing(per, *backend, nullptr);
      if (!(s = meshing.load(argv[1])).is_ok()) {
        std::fprintf(stderr, "nerf_mesh: %s\n", s.to_string().c_str());
        return 1;
      }
      const auto t0 = std::chrono::steady_clock::now();
      sdk::TriangleMesh mesh;
      nerf::IsoSurfaceStats stats;
      if (!(s = meshing.export_mesh(mesh, &stats)).is_ok()) {
        std::fprintf(stderr, "nerf_mesh: %s\n", s.to_string().c_str());
        return 1;
      }
      const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      const std::string path = std::string(argv[2]) + "/mesh_" + item + ".ply";
      if (!(s = sdk::write_mesh_ply(path, mesh, "nerf_mesh threshold " + item)).is_ok()) {
        std::fprintf(stderr, "nerf_mesh: %s\n", s.to_string().c_str());
        return 1;
      }
      std::printf("| %s | %.1f | %zu | %zu | %llu | %.2f | %s |\n", item.c_str(),
                  threshold / sdk::MarchConfig{}.min_step, mesh.vertices.size(), mesh.triangles.size(),
                  static_cast<unsigned long long>(stats.cells), seconds, path.c_str());
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nerf_mesh: %s\n", e.what());
    return 2;
  }
  return 0;
}
