// bench_tsdf_map: integrates a 7-Scenes sequence with ground-truth poses and prints a table of
// integration time per frame, mesh extraction and render time, memory, Depth L1 / hit fraction of
// renders along the ground truth, and mesh accuracy, beside the Open3D 0.16 bars of issue 8.
//
//   bench_tsdf_map [--data DIR] [--frames N] [--voxel M] [--trunc M] [--threads N]
//                  [--render-stride N] [--mesh PLY] [--variants "STEP,MIN_WEIGHT;..."]
//                  [--poses TUM.txt] [--load-vdb FILE] [--dump DIR] (see the flags below)
#include <sys/resource.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "orbeez/framework/dataset.h"
#include "tsdf_volume.h"

namespace {
using namespace orbeez;
using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t0) {
  return 1000.0 * std::chrono::duration<double>(Clock::now() - t0).count();
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(q * v.size()))];
}

double peak_rss_mb() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line))
    if (line.rfind("VmHWM:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  return 0;
}

// Points of the ground-truth depth maps bucketed in cells of `radius`, to test whether a mesh
// vertex lies within `radius` of a surface the sensor saw.
class SurfaceSet {
 public:
  explicit SurfaceSet(double radius) : r_(radius) {}
  void add(const Eigen::Vector3f& p) { cells_[key(cell(p))].push_back(p); }
  bool near(const Eigen::Vector3f& p) const {
    const auto c = cell(p);
    const float r2 = static_cast<float>(r_ * r_);
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz) {
          auto it = cells_.find(key({c[0] + dx, c[1] + dy, c[2] + dz}));
          if (it == cells_.end()) continue;
          for (const auto& q : it->second)
            if ((q - p).squaredNorm() <= r2) return true;
        }
    return false;
  }

 private:
  std::array<long, 3> cell(const Eigen::Vector3f& p) const {
    return {static_cast<long>(std::floor(p.x() / r_)), static_cast<long>(std::floor(p.y() / r_)),
            static_cast<long>(std::floor(p.z() / r_))};
  }
  static long key(const std::array<long, 3>& c) {
    return ((c[0] + (1 << 20)) & 0x1fffff) | (((c[1] + (1 << 20)) & 0x1fffff) << 21) |
           (((c[2] + (1 << 20)) & 0x1fffff) << 42);
  }
  double r_;
  std::unordered_map<long, std::vector<Eigen::Vector3f>> cells_;
};

}  // namespace

int main(int argc, char** argv) {
  const char* env = std::getenv("ORBEEZ_DATA_DIR");
  std::string data = std::string(env && *env ? env : "../shared/data") + "/7scenes_redkitchen_a";
  std::size_t frames = 500, render_stride = 5;
  double voxel = 0.02, trunc = 0.0;
  int threads = 2;
  double max_depth = 6.0;
  double edge = 0.0, step = 0.8, min_weight = 0.0, wexp = 1.0, behind = 1.0;
  std::string mesh_path, variants_text, dump_dir, load_vdb, poses_path;
  std::size_t dump_every = 100;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "error: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--data")
      data = next();
    else if (a == "--frames")
      frames = std::stoul(next());
    else if (a == "--voxel")
      voxel = std::stod(next());
    else if (a == "--trunc")
      trunc = std::stod(next());
    else if (a == "--threads")
      threads = std::stoi(next());
    else if (a == "--render-stride")
      render_stride = std::max(1ul, std::stoul(next()));
    else if (a == "--mesh")
      mesh_path = next();
    else if (a == "--edge")
      edge = std::stod(next());
    else if (a == "--step")
      step = std::stod(next());
    else if (a == "--weight-exponent")
      wexp = std::stod(next());
    else if (a == "--behind-weight")
      behind = std::stod(next());
    else if (a == "--max-depth")
      max_depth = std::stod(next());
    else if (a == "--load-vdb")
      load_vdb = next();
    else if (a == "--poses")
      poses_path = next();
    else if (a == "--dump")
      dump_dir = next();
    else if (a == "--dump-every")
      dump_every = std::max(1ul, std::stoul(next()));
    else if (a == "--variants")
      variants_text = next();
    else if (a == "--min-weight")
      min_weight = std::stod(next());
    else {
      std::fprintf(
          stderr,
          "usage: bench_tsdf_map [--data DIR] [--frames N] [--voxel M] [--trunc M] [--threads N] "
          "[--render-stride N] [--mesh PLY] [--edge RATIO] [--step FRACTION] [--min-weight W] "
          "[--weight-exponent E] [--behind-weight F] [--max-depth M] [--variants \"STEP,MIN_WEIGHT;...\"] "
          "[--poses TUM.txt] [--load-vdb FILE] [--dump DIR] [--dump-every N]\n");
      return 2;
    }
  }
  DatasetOptions opt;
  opt.format = "7scenes";
  opt.path = data;
  opt.sensor = sdk::SensorType::rgbd;
  opt.max_frames = frames;
  std::unique_ptr<Dataset> dataset;
  try {
    dataset = open_dataset(opt);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 2;
  }
  // --poses: a TUM trajectory (timestamp tx ty tz qx qy qz qw) in the volume's frame, used instead
  // of the ground truth for integration and renders (e.g. a run's trajectory.txt with its saved
  // maps/tsdf_map/tsdf.vdb via --load-vdb: the map judged in its own frame, no alignment).
  std::vector<std::pair<double, sdk::SE3>> trajectory;
  if (!poses_path.empty()) {
    std::ifstream in(poses_path);
    if (!in) {
      std::fprintf(stderr, "error: cannot read %s\n", poses_path.c_str());
      return 2;
    }
    std::string line;
    while (std::getline(in, line)) {
      if (line.empty() || line[0] == '#') continue;
      double t, x, y, z, qx, qy, qz, qw;
      if (std::sscanf(line.c_str(), "%lf %lf %lf %lf %lf %lf %lf %lf", &t, &x, &y, &z, &qx, &qy, &qz, &qw) !=
          8)
        continue;
      trajectory.emplace_back(
          t, sdk::SE3(Eigen::Quaterniond(qw, qx, qy, qz).normalized(), Eigen::Vector3d(x, y, z)));
    }
  }
  auto pose_of = [&](std::size_t i, const LoadedFrame& f) -> std::optional<sdk::SE3> {
    if (trajectory.empty()) return f.T_world_cam_gt;
    const double t = dataset->timestamp(i);
    for (const auto& [ts, pose] : trajectory)
      if (std::abs(ts - t) <= 0.02) return pose;
    return std::nullopt;
  };
  tsdf::VolumeOptions o;
  o.voxel_size = voxel;
  o.truncation = trunc > 0 ? trunc : 4 * voxel;
  o.threads = threads;
  o.edge_jump_ratio = edge;
  o.render_step_fraction = step;
  o.min_weight = min_weight;
  o.weight_exponent = wexp;
  o.behind_weight = behind;
  o.max_depth = max_depth;
  tsdf::TsdfVolume volume(o);
  const sdk::Camera camera = dataset->camera();

  std::vector<double> integrate_ms;
  tsdf::IntegrateStats sum_stats;
  if (!load_vdb.empty()) {
    const sdk::Status s = volume.load_vdb(load_vdb);
    if (!s.is_ok()) {
      std::fprintf(stderr, "error: %s\n", s.to_string().c_str());
      return 2;
    }
    volume.set_surface_options(step, min_weight);
  }
  for (std::size_t i = 0; i < dataset->size() && load_vdb.empty(); ++i) {
    const LoadedFrame f = dataset->load(i);
    const std::optional<sdk::SE3> pose = pose_of(i, f);
    if (!pose) continue;
    const auto t0 = Clock::now();
    tsdf::IntegrateStats st;
    const sdk::Status s = volume.integrate(f.depth.view(), f.color.view(), camera, *pose, 1.0f, &st);
    integrate_ms.push_back(ms_since(t0));
    sum_stats.blocks += st.blocks;
    sum_stats.voxels_updated += st.voxels_updated;
    sum_stats.ms_find += st.ms_find;
    sum_stats.ms_allocate += st.ms_allocate;
    sum_stats.ms_update += st.ms_update;
    sum_stats.ms_prune += st.ms_prune;
    if (!s.is_ok()) {
      std::fprintf(stderr, "error: frame %zu: %s\n", i, s.to_string().c_str());
      return 1;
    }
  }
  const double rss_after_integration = peak_rss_mb();
  if (!integrate_ms.empty()) {
    const double n = static_cast<double>(integrate_ms.size());
    std::printf(
        "per frame: %.0f blocks, %.0f voxels updated; ms: find %.2f, allocate %.2f, update %.2f, prune "
        "%.2f\n",
        sum_stats.blocks / n, sum_stats.voxels_updated / n, sum_stats.ms_find / n, sum_stats.ms_allocate / n,
        sum_stats.ms_update / n, sum_stats.ms_prune / n);
  }
  const double volume_mb = volume.memory_bytes() / 1048576.0;

  auto t0 = Clock::now();
  const tsdf::Mesh mesh = volume.extract_mesh();
  const double mesh_ms = ms_since(t0);
  if (!mesh_path.empty()) {
    const sdk::Status s = sdk::write_mesh_ply(mesh_path, mesh, tsdf::kMeshComment);
    if (!s.is_ok()) std::fprintf(stderr, "warning: %s\n", s.to_string().c_str());
  }

  // Renders at 320x240 along the ground truth; Depth L1 over pixels valid in both (the host's
  // protocol: per-frame mean, then the mean over frames), hit fraction over valid real pixels.
  // Read-out variants (--variants "step,min_weight;..."): the same volume rendered with other
  // render-time settings; the first is the configured one.
  std::vector<std::array<double, 2>> variants{{step, min_weight}};
  for (std::size_t pos = 0; pos < variants_text.size();) {
    const std::size_t end = std::min(variants_text.find(';', pos), variants_text.size());
    std::array<double, 2> v{step, min_weight};
    if (std::sscanf(variants_text.substr(pos, end - pos).c_str(), "%lf,%lf", &v[0], &v[1]) >= 1)
      variants.push_back(v);
    pos = end + 1;
  }
  SurfaceSet surface(0.03);  // filled on the first pass
  for (std::size_t vi = 0; vi < variants.size(); ++vi) {
    volume.set_surface_options(variants[vi][0], variants[vi][1]);
    if (vi)
      std::printf("\n## render variant: step %.2f, min_weight %.2f\n", variants[vi][0], variants[vi][1]);
    const sdk::Camera half = camera.scaled(0.5);
    std::vector<double> render_ms;
    std::vector<std::pair<double, std::size_t>> frame_l1;  // (L1 m, frame index)
    double l1_sum = 0, signed_sum = 0;
    std::size_t l1_frames = 0, valid = 0, hit = 0, big = 0, big_near = 0, all_hits = 0;
    double big_sum = 0;
    // Where the error comes from: signed-error histogram (1 mm bins, +-30 cm, ends clamped) for the
    // median, and the hits split by whether the real pixel sits at a depth edge of the real image
    // (a valid pixel within 2 px differs by > 5 cm) or next to a hole (an invalid pixel within 2 px).
    constexpr int kBins = 601;
    std::vector<std::size_t> histogram(kBins, 0);
    struct Bucket {
      std::size_t n = 0, far_n = 0;
      double abs_sum = 0, signed_sum = 0;
    };
    // [inlier |e| <= 5 cm, outlier] x [interior, depth edge, next to a hole]
    Bucket buckets[2][3];
    for (std::size_t i = 0; i < dataset->size(); i += render_stride) {
      const LoadedFrame f = dataset->load(i);
      const std::optional<sdk::SE3> pose = pose_of(i, f);
      if (!pose) continue;
      sdk::RenderRequest req;
      req.camera = half;
      req.T_world_cam = *pose;
      sdk::RenderResult res;
      t0 = Clock::now();
      if (!volume.render(req, res).is_ok()) return 1;
      render_ms.push_back(ms_since(t0));
      if (!dump_dir.empty() && i % dump_every == 0) {
        // Error picture: grey = real depth where the render is within 5 cm, red = render too near,
        // blue = too far (by more than 5 cm), green = real depth but no hit, black = no real depth.
        std::ofstream out(dump_dir + "/err_v" + std::to_string(vi) + "_" + std::to_string(i) + ".ppm",
                          std::ios::binary);
        out << "P6\n" << half.width << " " << half.height << "\n255\n";
        for (int v = 0; v < half.height; ++v)
          for (int u = 0; u < half.width; ++u) {
            const float real = f.depth.at(2 * u, 2 * v), d = res.depth.at(u, v);
            unsigned char px[3] = {0, 0, 0};
            if (real > 0 && !(d > 0)) {
              px[1] = 255;
            } else if (real > 0) {
              const unsigned char g =
                  static_cast<unsigned char>(std::clamp(255.0f - real * 50.0f, 40.0f, 255.0f));
              px[0] = px[1] = px[2] = g;
              if (d - real < -0.05f) px[0] = 255, px[1] = px[2] = 0;
              if (d - real > 0.05f) px[2] = 255, px[0] = px[1] = 0;
            }
            out.write(reinterpret_cast<const char*>(px), 3);
          }
      }
      double sum = 0, ssum = 0;
      std::size_t n = 0;
      for (int v = 0; v < half.height; ++v)
        for (int u = 0; u < half.width; ++u) {
          const float real = f.depth.at(2 * u, 2 * v);  // nearest-neighbour downsampling, as the host
          if (!(real > 0)) continue;
          ++valid;
          const float d = res.depth.at(u, v);
          if (!(d > 0)) continue;
          ++hit;
          sum += std::abs(d - real);
          ssum += d - real;
          {
            const float e = d - real;
            histogram[std::clamp(static_cast<int>(std::lround(e * 1000.0f)) + kBins / 2, 0, kBins - 1)]++;
            int kind = 0;
            for (int dv = -2; dv <= 2 && kind != 1; ++dv)
              for (int du = -2; du <= 2; ++du) {
                const int x = 2 * u + du, y = 2 * v + dv;
                if (x < 0 || y < 0 || x >= camera.width || y >= camera.height) continue;
                const float q = f.depth.at(x, y);
                if (!(q > 0)) {
                  kind = 2;
                } else if (std::abs(q - real) > 0.05f) {
                  kind = 1;
                  break;
                }
              }
            Bucket& b = buckets[std::abs(e) > 0.05f][kind];
            ++b.n;
            b.far_n += e > 0;
            b.abs_sum += std::abs(e);
            b.signed_sum += e;
          }
          if (std::abs(d - real) > 0.05f) {
            ++big;
            big_sum += std::abs(d - real);
            big_near += d < real;
          }
          ++all_hits;
          ++n;
        }
      if (n) {
        frame_l1.emplace_back(sum / n, i);
        l1_sum += sum / n;
        signed_sum += ssum / n;
        ++l1_frames;
      }
      // The surface the sensor saw, for mesh accuracy (every 2nd pixel of these frames).
      const Eigen::Matrix3f R = pose->rotation_matrix().cast<float>();
      const Eigen::Vector3f t = pose->translation().cast<float>();
      for (int v = 0; v < camera.height && vi == 0; v += 2)
        for (int u = 0; u < camera.width; u += 2) {
          const float d = f.depth.at(u, v);
          if (!(d > 0)) continue;
          surface.add(R * camera.unproject(Eigen::Vector2d(u, v), d).cast<float>() + t);
        }
    }
    std::size_t accurate = 0;
    for (const auto& p : mesh.vertices) accurate += surface.near(p);

    const double l1_cm = 100.0 * l1_sum / std::max<std::size_t>(1, l1_frames);
    const double bias_cm = 100.0 * signed_sum / std::max<std::size_t>(1, l1_frames);
    const bool two_cm = std::abs(voxel - 0.02) < 1e-9;
    std::printf(
        "# tsdf_map on %s: %zu frames, voxel %.3f m, truncation %.3f m, %d thread(s), renders every %zu\n\n",
        dataset->name().c_str(), integrate_ms.size(), voxel, o.truncation, threads, render_stride);
    std::printf("| metric | tsdf_map | Open3D 0.16 bar |\n|---|---|---|\n");
    std::printf("| Depth L1 of renders (cm) | %.2f | %s |\n", l1_cm,
                two_cm ? "2.80 (mesh render), 5.28 (grid ray cast)" : "2.70 (1 cm)");
    std::printf("| signed depth error (cm, + = too far) | %+.2f | about +0.9 (grid ray cast) |\n", bias_cm);
    std::printf("| hit fraction | %.4f | 0.992 (mesh), 0.988 (grid) |\n", valid ? double(hit) / valid : 0.0);
    std::printf(
        "| mesh vertices within 3 cm of seen surface | %.1f%% of %zu | 94.4%% legacy, 95.2%% tensor |\n",
        mesh.vertices.empty() ? 0.0 : 100.0 * accurate / mesh.vertices.size(), mesh.vertices.size());
    std::printf(
        "| integration per 640x480 frame, median (ms) | %.2f (mean %.2f, p95 %.2f) | %s |\n",
        percentile(integrate_ms, 0.5),
        [&] {
          double s = 0;
          for (double x : integrate_ms) s += x;
          return integrate_ms.empty() ? 0.0 : s / integrate_ms.size();
        }(),
        percentile(integrate_ms, 0.95),
        two_cm ? (threads >= 2 ? "9.8 tensor, 13.5 legacy (2 cores)" : "15.8 tensor, 18.9 legacy (1 core)")
               : "42 (1 cm)");
    std::printf("| mesh extraction (ms) | %.0f (%zu triangles) | - |\n", mesh_ms, mesh.triangles.size());
    std::printf("| render 320x240, median (ms) | %.1f | - |\n", percentile(render_ms, 0.5));
    std::printf("| peak RSS after integration (MB) | %.0f (volume %.0f) | about 300 (process) |\n",
                rss_after_integration, volume_mb);
    std::printf("| hits off by > 5 cm | %.2f%% (%.0f%% of them too near), %.2f cm of the L1 | - |\n",
                100.0 * big / std::max<std::size_t>(1, all_hits),
                100.0 * big_near / std::max<std::size_t>(1, big),
                100.0 * big_sum / std::max<std::size_t>(1, all_hits));
    std::printf("| active voxels | %llu | - |\n", static_cast<unsigned long long>(volume.active_voxels()));
    {
      std::size_t acc = 0, median_bin = 0;
      for (int i = 0; i < kBins; ++i) {
        acc += histogram[i];
        if (2 * acc >= all_hits) {
          median_bin = i;
          break;
        }
      }
      std::sort(frame_l1.rbegin(), frame_l1.rend());
      std::printf("| worst frames (Depth L1 cm @ index) |");
      for (std::size_t k = 0; k < std::min<std::size_t>(8, frame_l1.size()); ++k)
        std::printf(" %.1f@%zu", 100.0 * frame_l1[k].first, frame_l1[k].second);
      std::printf(" | - |\n");
      std::printf("| median signed error of hits (cm) | %+.1f | - |\n",
                  0.1 * (static_cast<int>(median_bin) - kBins / 2));
      std::printf(
          "\nhits by kind (pooled over frames; share of hits, cm of L1 contributed, mean signed error cm, "
          "share too far)\n| kind | share | L1 part | mean signed | too far |\n|---|---|---|---|---|\n");
      const char* names[2][3] = {{"|e|<=5cm interior", "|e|<=5cm depth edge", "|e|<=5cm next to hole"},
                                 {"|e|>5cm interior", "|e|>5cm depth edge", "|e|>5cm next to hole"}};
      const double n_all = static_cast<double>(std::max<std::size_t>(1, all_hits));
      for (int o = 0; o < 2; ++o)
        for (int k = 0; k < 3; ++k) {
          const Bucket& b = buckets[o][k];
          const double n = static_cast<double>(std::max<std::size_t>(1, b.n));
          std::printf("| %s | %.2f%% | %.3f | %+.2f | %.0f%% |\n", names[o][k], 100.0 * b.n / n_all,
                      100.0 * b.abs_sum / n_all, 100.0 * b.signed_sum / n, 100.0 * b.far_n / n);
        }
    }
  }
  return 0;
}
