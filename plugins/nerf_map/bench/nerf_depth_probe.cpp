// Why is the rendered depth off? Loads a nerf_map snapshot, renders every `stride`-th ground-
// truth pose of a dataset at a reduced resolution through NerfEngine::probe_rays (every pixel's
// samples and weights) and compares the depth read-outs with the ground-truth depth, pixel by
// pixel: the opacity-normalised mean sum w_i t_i / sum w_i, the median (opacity 1/2), where the
// weight of each ray lies relative to the true surface (in front of it: floaters / fog; behind
// it: a surface too far or see-through), opacity and samples per ray. Optionally writes PGM maps
// of the median's absolute error (0..1 m -> 0..255) and of the opacity.
//
//   nerf_depth_probe SNAPSHOT_DIR DATASET_DIR [--format 7scenes] [--stride 50] [--scale 0.25]
//       [--band 0.1] [--maps OUT_DIR] [--threads 2] [--plugins build/plugins] [--log2_table_size 19]
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include "depth_readout.h"
#include "nerf_engine.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/registry.h"
#include "bench_backend.h"
#include "test_host.h"

namespace {
using namespace orbeez::sdk;
using orbeez::nerf::NerfEngine;
using orbeez::nerf::NerfOptions;

void write_pgm(const std::string& path, int w, int h, const std::vector<std::uint8_t>& v) {
  std::ofstream o(path, std::ios::binary);
  o << "P5\n" << w << " " << h << "\n255\n";
  o.write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(v.size()));
}

struct Sums {
  double valid = 0, hit = 0, mean_err = 0, median_err = 0, median_signed = 0, median_hits = 0;
  double w_front = 0, w_at = 0, w_behind = 0, opacity = 0, samples = 0, rays = 0;
  double within[4] = {0, 0, 0, 0};  // median error < 5, 10, 25, 50 cm
  double frame_mean_l1 = 0, frame_median_l1 = 0, frames = 0;
};

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: nerf_depth_probe SNAPSHOT_DIR DATASET_DIR [--stride N] [--scale S] ...\n");
    return 2;
  }
  std::map<std::string, std::string> a = {{"--format", "7scenes"}, {"--stride", "50"},  {"--scale", "0.25"},
                                          {"--band", "0.1"},       {"--maps", ""},      {"--threads", "2"},
                                          {"--plugins", "build/plugins"}, {"--log2_table_size", "19"}};
  if (!orbeez::nerf::bench::parse_options(argc, argv, 3, a, "nerf_depth_probe")) return 2;
  try {
    orbeez::DatasetOptions options;
    options.format = a["--format"];
    options.path = argv[2];
    options.sensor = SensorType::rgbd;
    const auto dataset = orbeez::open_dataset(options);
    const double scale = std::stod(a["--scale"]);
    const Camera camera = dataset->camera().scaled(scale);
    const std::size_t stride = std::max<std::size_t>(1, std::stoul(a["--stride"]));
    const double band = std::stod(a["--band"]);

    orbeez::Registry registry({a["--plugins"]});
    orbeez::test::TestHost host;
    auto backend = orbeez::nerf::bench::start_cpu_backend(registry, host, std::stoi(a["--threads"]), a["--plugins"],
                                                          "nerf_depth_probe");
    if (!backend) return 1;
    Status s;
    NerfOptions o;  // nerf_map's default field shape (plugin.cpp), but for the table size
    o.field.grid.per_level_scale = std::exp(std::log(2048.0 / 16.0) / 15.0);
    o.field.grid.log2_table_size = std::stoi(a["--log2_table_size"]);
    NerfEngine engine(o, *backend, nullptr);
    if (!(s = engine.load(argv[1])).is_ok()) {
      std::fprintf(stderr, "nerf_depth_probe: %s\n", s.to_string().c_str());
      return 1;
    }
    std::printf("frame  valid  hit(op>=.5)  meanL1  medianL1  median_signed  w_front  w_at  w_behind  opacity  samples/ray\n");
    Sums total;
    for (std::size_t i = 0; i < dataset->size(); i += stride) {
      const orbeez::LoadedFrame f = dataset->load(i);
      if (!f.T_world_cam_gt || f.depth.empty()) continue;
      RenderRequest req;
      req.camera = camera;
      req.T_world_cam = *f.T_world_cam_gt;
      std::vector<NerfEngine::RayProbe> rays;
      if (!(s = engine.probe_rays(req, rays)).is_ok()) {
        std::fprintf(stderr, "nerf_depth_probe: %s\n", s.to_string().c_str());
        return 1;
      }
      Sums fr;
      const int W = camera.width, H = camera.height;
      std::vector<std::uint8_t> err_map(static_cast<std::size_t>(W) * H, 0), op_map(err_map.size(), 0);
      for (int v = 0; v < H; ++v)
        for (int u = 0; u < W; ++u) {
          const std::size_t p = static_cast<std::size_t>(v) * W + u;
          const NerfEngine::RayProbe& r = rays[p];
          op_map[p] = static_cast<std::uint8_t>(std::lround(255.0 * std::clamp(r.opacity, 0.0f, 1.0f)));
          fr.rays += 1;
          fr.samples += static_cast<double>(r.t.size());
          const int su = std::min(f.depth.width() - 1, static_cast<int>(u / scale));
          const int sv = std::min(f.depth.height() - 1, static_cast<int>(v / scale));
          const double gt = f.depth.at(su, sv);
          if (!(gt > 0) || !std::isfinite(gt)) continue;
          const double cos_axis = camera.ray_direction(Eigen::Vector2d(u, v)).z();
          const double t_gt = gt / cos_axis;  // distance along the ray
          fr.valid += 1;
          fr.opacity += r.opacity;
          double front = 0, at = 0, behind = 0, wt = 0;
          for (std::size_t k = 0; k < r.t.size(); ++k) {
            const double d = r.t[k] - t_gt;
            (d < -band ? front : d > band ? behind : at) += r.w[k];
            wt += r.w[k] * r.t[k];
          }
          fr.w_front += front;
          fr.w_at += at;
          fr.w_behind += behind;
          if (r.opacity < 0.5f) continue;
          fr.hit += 1;
          const double mean_z = wt / r.opacity * cos_axis;
          fr.mean_err += std::abs(mean_z - gt);
          float med = 0;
          if (orbeez::nerf::depth_at_opacity(r.t.data(), r.dt.data(), r.w.data(), static_cast<std::uint32_t>(r.t.size()),
                                             0.5f, med)) {
            const double e = med * cos_axis - gt;
            fr.median_err += std::abs(e);
            fr.median_signed += e;
            fr.median_hits += 1;
            const double lim[4] = {0.05, 0.10, 0.25, 0.50};
            for (int q = 0; q < 4; ++q) fr.within[q] += std::abs(e) < lim[q];
            err_map[p] = static_cast<std::uint8_t>(std::lround(255.0 * std::min(1.0, std::abs(e))));
          }
        }
      std::printf("%5zu  %5.0f  %6.3f  %7.3f  %7.3f  %+7.3f  %6.3f  %6.3f  %6.3f  %6.3f  %7.1f\n", i, fr.valid,
                  fr.hit / std::max(1.0, fr.valid), fr.mean_err / std::max(1.0, fr.hit),
                  fr.median_err / std::max(1.0, fr.median_hits), fr.median_signed / std::max(1.0, fr.median_hits),
                  fr.w_front / std::max(1.0, fr.valid), fr.w_at / std::max(1.0, fr.valid),
                  fr.w_behind / std::max(1.0, fr.valid), fr.opacity / std::max(1.0, fr.valid),
                  fr.samples / std::max(1.0, fr.rays));
      if (!a["--maps"].empty()) {
        char name[64];
        std::snprintf(name, sizeof(name), "/median_err_%06zu.pgm", i);
        write_pgm(a["--maps"] + name, W, H, err_map);
        std::snprintf(name, sizeof(name), "/opacity_%06zu.pgm", i);
        write_pgm(a["--maps"] + name, W, H, op_map);
      }
      total.valid += fr.valid;
      total.hit += fr.hit;
      total.mean_err += fr.mean_err;
      total.median_err += fr.median_err;
      total.median_signed += fr.median_signed;
      total.median_hits += fr.median_hits;
      total.w_front += fr.w_front;
      total.w_at += fr.w_at;
      total.w_behind += fr.w_behind;
      total.opacity += fr.opacity;
      total.samples += fr.samples;
      total.rays += fr.rays;
      for (int q = 0; q < 4; ++q) total.within[q] += fr.within[q];
      if (fr.hit > 0) {
        total.frame_mean_l1 += fr.mean_err / fr.hit;
        total.frame_median_l1 += fr.median_err / std::max(1.0, fr.median_hits);
        total.frames += 1;
      }
    }
    const double F = std::max(1.0, total.frames), V = std::max(1.0, total.valid), M = std::max(1.0, total.median_hits);
    std::printf("\nframes %.0f, %.0f valid GT pixels; hit fraction (opacity >= 0.5) %.3f\n", total.frames, total.valid,
                total.hit / V);
    std::printf("Depth L1 (per-frame mean, as orbeez eval): mean read-out %.3f m, median read-out %.3f m\n",
                total.frame_mean_l1 / F, total.frame_median_l1 / F);
    std::printf("median signed error %+.3f m; within 5/10/25/50 cm: %.3f %.3f %.3f %.3f\n", total.median_signed / M,
                total.within[0] / M, total.within[1] / M, total.within[2] / M, total.within[3] / M);
    std::printf("weight per valid pixel: in front of GT-%.2f m %.3f, within +-%.2f m %.3f, behind %.3f; opacity %.3f\n",
                band, total.w_front / V, band, total.w_at / V, total.w_behind / V, total.opacity / V);
    std::printf("samples per ray %.1f\n", total.samples / std::max(1.0, total.rays));
    (void)backend->stop();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nerf_depth_probe: %s\n", e.what());
    return 1;
  }
  return 0;
}
