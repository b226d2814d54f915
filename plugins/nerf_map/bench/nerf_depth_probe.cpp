// Why is the rendered depth off? Loads a nerf_map snapshot, renders every `stride`-th ground-
// truth pose of a dataset at a reduced resolution through NerfEngine::probe_rays (every pixel's
// samples and weights) and compares the depth read-outs with the ground-truth depth, pixel by
// pixel: the opacity-normalised mean sum w_i t_i / sum w_i, the median (opacity 1/2), where the
// weight of each ray lies relative to the true surface (in front of it: floaters / fog; behind
// it: a surface too far or see-through), opacity and samples per ray. Optionally writes PGM maps
// of the median's absolute error (0..1 m -> 0..255) and of the opacity.
//
// Where the fog is: the weight in front of the surface (more than --band before the ground-truth
// depth along the ray) is histogrammed
//   (a) by the sample's distance from the rendering camera (near-camera floaters: mass < 0.5 m),
//   (b) by how far in front of the true surface it lies (haze just in front: 10-25 cm),
//   (c) by how many training keyframes see the sample's point as free space: the point projects
//       inside that keyframe's depth image and lies more than --band in front of its ground-truth
//       depth there (fog in space few views constrain: 0-2). The keyframes are every
//       --keyframe_every-th dataset frame at its ground-truth pose (replay_frontend's keyframes);
//       the rendered frame itself is left out of its own count;
//   (d) by the distance to the nearest keyframe centre (what near-camera gradient scaling, Philip
//       & Deschaintre 2023, acts on),
// with the cross tables (a) x (b) and (c) x (b).
//   (e) the median read-out's error by the texture the pixel sees: the mean Sobel gradient of the
//       ground-truth colour image (grey levels per pixel, 9x9 box at full resolution) where the
//       depth camera's pixel lands in the colour camera (--color_intrinsics). Colour alone cannot
//       place a surface of uniform colour (any depth gives the same images), so depth error
//       that concentrates in the flat bins is an ambiguity of the colour loss, not a defect of
//       the sampling or of the field. Also split by depth edges: pixels whose 3x3 neighbourhood
//       (at the probe's resolution) spans more than 10 cm of ground-truth depth, where a
//       misregistration of colour and depth of a pixel costs the depth step.
//
// --refined POSES (a run's refined_keyframes.txt, TUM lines): also renders every frame at its
// ground-truth pose corrected by the pose correction of the keyframe nearest in time,
// T_world_cam_gt(f) * (T_world_cam_gt(k)^-1 T_world_cam_refined(k)) (test-time pose alignment as
// BARF / NeRF-- evaluate; a measurement only, the map's render() and orbeez eval are unchanged),
// and prints every number for both. --eval 1: PSNR and Depth L1 of engine.render() as orbeez eval
// computes them (colour INTER_AREA-downscaled, ground-truth depth INTER_NEAREST, per-frame means);
// with --stride 25 --scale 0.5 --cone_angle 0.0078125 --color_intrinsics 530,530,320,240,640,480
// these are the 7-Scenes replay config's metrics.json numbers.
//
//   nerf_depth_probe SNAPSHOT_DIR DATASET_DIR [--format 7scenes] [--stride 50] [--scale 0.25]
//       [--band 0.1] [--maps OUT_DIR] [--threads 2] [--plugins build/plugins] [--log2_table_size 19]
//       [--keyframe_every 10] [--refined POSES] [--eval 0] [--cone_angle 0.00390625]
//       [--color_intrinsics fx,fy,cx,cy,w,h]
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "depth_readout.h"
#include "nerf_engine.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/evaluation.h"
#include "orbeez/framework/io.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/trajectory.h"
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

// Histogram bins of the in-front weight.
constexpr int kDistanceBins = 5;  // (a), (d): 0-0.25, 0.25-0.5, 0.5-1, 1-2, > 2 m
constexpr int kGapBins = 4;       // (b): band-0.25, 0.25-0.5, 0.5-1, > 1 m in front
constexpr int kFreeBins = 4;      // (c): 0, 1-2, 3-5, > 5 keyframes
constexpr int kTextureBins = 5;   // (e): < 1, 1-2, 2-4, 4-8, > 8 grey levels per pixel
const char* const kDistanceNames[kDistanceBins] = {"0-0.25 m", "0.25-0.5 m", "0.5-1 m", "1-2 m", "> 2 m"};
const char* const kGapNames[kGapBins] = {"band-25cm", "25-50cm", "50-100cm", "> 1m"};
const char* const kFreeNames[kFreeBins] = {"0", "1-2", "3-5", "> 5"};
const char* const kTextureNames[kTextureBins] = {"< 1", "1-2", "2-4", "4-8", "> 8"};

int distance_bin(double d) { return d < 0.25 ? 0 : d < 0.5 ? 1 : d < 1.0 ? 2 : d < 2.0 ? 3 : 4; }
int gap_bin(double g) { return g < 0.25 ? 0 : g < 0.5 ? 1 : g < 1.0 ? 2 : 3; }
int free_bin(int n) { return n == 0 ? 0 : n <= 2 ? 1 : n <= 5 ? 2 : 3; }
int texture_bin(double g) { return g < 1 ? 0 : g < 2 ? 1 : g < 4 ? 2 : g < 8 ? 3 : 4; }

// (e): mean gradient magnitude of the grey image (grey levels per pixel) over a 9x9 box.
cv::Mat texture_map(const cv::Mat& bgr) {
  cv::Mat grey, gx, gy, magnitude, box;
  cv::cvtColor(bgr, grey, cv::COLOR_BGR2GRAY);
  grey.convertTo(grey, CV_32F);
  // The 3x3 Sobel kernel is 8x the derivative.
  cv::Sobel(grey, gx, CV_32F, 1, 0, 3, 1.0 / 8.0);
  cv::Sobel(grey, gy, CV_32F, 0, 1, 3, 1.0 / 8.0);
  cv::magnitude(gx, gy, magnitude);
  cv::blur(magnitude, box, cv::Size(9, 9));
  return box;
}

struct Sums {
  double valid = 0, hit = 0, mean_err = 0, median_err = 0, median_signed = 0, median_hits = 0;
  double w_front = 0, w_at = 0, w_behind = 0, opacity = 0, samples = 0, rays = 0;
  double within[4] = {0, 0, 0, 0};  // median error < 5, 10, 25, 50 cm
  double frame_mean_l1 = 0, frame_median_l1 = 0, frames = 0;
  double mode_err = 0, mode_signed = 0, frame_mode_l1 = 0;  // the largest-weight sample's depth (hit rays)
  double by_camera[kDistanceBins][kGapBins] = {};   // (a) x (b)
  double by_free[kFreeBins][kGapBins] = {};         // (c) x (b)
  double by_keyframe[kDistanceBins] = {};           // (d)
  double texture_valid[kTextureBins] = {}, texture_front[kTextureBins] = {};  // (e), per valid pixel
  double texture_hits[kTextureBins] = {}, texture_err[kTextureBins] = {}, texture_signed[kTextureBins] = {};
  double edge_valid[2] = {}, edge_hits[2] = {}, edge_err[2] = {}, edge_signed[2] = {};  // (e) no edge / edge
  double eval_psnr = 0, eval_l1 = 0, eval_color_frames = 0, eval_depth_frames = 0;

  void add(const Sums& f) {
    valid += f.valid, hit += f.hit, mean_err += f.mean_err, median_err += f.median_err;
    median_signed += f.median_signed, median_hits += f.median_hits;
    mode_err += f.mode_err, mode_signed += f.mode_signed;
    w_front += f.w_front, w_at += f.w_at, w_behind += f.w_behind, opacity += f.opacity;
    samples += f.samples, rays += f.rays;
    for (int q = 0; q < 4; ++q) within[q] += f.within[q];
    for (int i = 0; i < kDistanceBins; ++i) {
      by_keyframe[i] += f.by_keyframe[i];
      for (int j = 0; j < kGapBins; ++j) by_camera[i][j] += f.by_camera[i][j];
    }
    for (int i = 0; i < kFreeBins; ++i)
      for (int j = 0; j < kGapBins; ++j) by_free[i][j] += f.by_free[i][j];
    for (int i = 0; i < kTextureBins; ++i) {
      texture_valid[i] += f.texture_valid[i], texture_front[i] += f.texture_front[i];
      texture_hits[i] += f.texture_hits[i], texture_err[i] += f.texture_err[i];
      texture_signed[i] += f.texture_signed[i];
    }
    for (int i = 0; i < 2; ++i) {
      edge_valid[i] += f.edge_valid[i], edge_hits[i] += f.edge_hits[i];
      edge_err[i] += f.edge_err[i], edge_signed[i] += f.edge_signed[i];
    }
    if (f.hit > 0) {
      frame_mean_l1 += f.mean_err / f.hit;
      frame_median_l1 += f.median_err / std::max(1.0, f.median_hits);
      frame_mode_l1 += f.mode_err / f.hit;
      frames += 1;
    }
    eval_psnr += f.eval_psnr, eval_l1 += f.eval_l1;
    eval_color_frames += f.eval_color_frames, eval_depth_frames += f.eval_depth_frames;
  }
};

// A training keyframe as the fog test (c) sees it: ground-truth pose and depth.
struct ProbeKeyframe {
  std::size_t frame = 0;
  SE3 T_cam_world;
  Eigen::Vector3d centre;
  DepthImage depth;
};

// How many keyframes (other than `self_frame`) see world point X as free space: X projects inside
// the keyframe's depth image onto a valid ground-truth depth more than `band` behind it.
int count_free_views(const std::vector<ProbeKeyframe>& keyframes, const Camera& depth_camera,
                     const Eigen::Vector3d& X, double band, std::size_t self_frame) {
  int n = 0;
  for (const ProbeKeyframe& k : keyframes) {
    if (k.frame == self_frame) continue;
    const Eigen::Vector3d p = k.T_cam_world * X;
    if (!(p.z() > 1e-3)) continue;
    const Eigen::Vector2d uv = depth_camera.project(p);
    const long u = std::lround(uv.x()), v = std::lround(uv.y());
    if (u < 0 || v < 0 || u >= k.depth.width() || v >= k.depth.height()) continue;
    const double d = k.depth.at(static_cast<int>(u), static_cast<int>(v));
    if (d > 0 && std::isfinite(d) && p.z() < d - band) ++n;
  }
  return n;
}

void print_totals(const char* label, const Sums& total, double band, bool with_keyframes, bool with_eval) {
  const double F = std::max(1.0, total.frames), V = std::max(1.0, total.valid), M = std::max(1.0, total.median_hits);
  std::printf("\n== %s ==\n", label);
  std::printf("frames %.0f, %.0f valid GT pixels; hit fraction (opacity >= 0.5) %.3f\n", total.frames, total.valid,
              total.hit / V);
  std::printf("Depth L1 (per-frame mean, as orbeez eval): mean read-out %.3f m, median read-out %.3f m\n",
              total.frame_mean_l1 / F, total.frame_median_l1 / F);
  std::printf("largest-weight sample's depth: Depth L1 %.3f m (per-frame mean), signed %+.3f m\n",
              total.frame_mode_l1 / F, total.mode_signed / std::max(1.0, total.hit));
  std::printf("median signed error %+.3f m; within 5/10/25/50 cm: %.3f %.3f %.3f %.3f\n", total.median_signed / M,
              total.within[0] / M, total.within[1] / M, total.within[2] / M, total.within[3] / M);
  std::printf("weight per valid pixel: in front of GT-%.2f m %.3f, within +-%.2f m %.3f, behind %.3f; opacity %.3f\n",
              band, total.w_front / V, band, total.w_at / V, total.w_behind / V, total.opacity / V);
  std::printf("samples per ray %.1f\n", total.samples / std::max(1.0, total.rays));
  if (with_eval) {
    std::printf("render() as orbeez eval: PSNR %.4f dB (%.0f frames), Depth L1 %.4f m (%.0f frames)\n",
                total.eval_psnr / std::max(1.0, total.eval_color_frames), total.eval_color_frames,
                total.eval_l1 / std::max(1.0, total.eval_depth_frames), total.eval_depth_frames);
  }
  const double front = std::max(1e-12, total.w_front);
  std::printf("\nin-front weight per valid pixel (share of all in-front weight), rows (a) distance from the rendering "
              "camera, columns (b) distance in front of the true surface\n%-12s", "(a) \\ (b)");
  for (int j = 0; j < kGapBins; ++j) std::printf("  %16s", kGapNames[j]);
  std::printf("  %16s\n", "all");
  double column[kGapBins] = {};
  for (int i = 0; i < kDistanceBins; ++i) {
    std::printf("%-12s", kDistanceNames[i]);
    double row = 0;
    for (int j = 0; j < kGapBins; ++j) {
      std::printf("  %7.4f (%5.3f)", total.by_camera[i][j] / V, total.by_camera[i][j] / front);
      row += total.by_camera[i][j];
      column[j] += total.by_camera[i][j];
    }
    std::printf("  %7.4f (%5.3f)\n", row / V, row / front);
  }
  std::printf("%-12s", "all");
  for (int j = 0; j < kGapBins; ++j) std::printf("  %7.4f (%5.3f)", column[j] / V, column[j] / front);
  std::printf("  %7.4f (%5.3f)\n", total.w_front / V, 1.0);
  if (!with_keyframes) return;
  std::printf("\nrows (c) keyframes that see the point as free space (inside the image, > band in front of its GT "
              "depth; the rendered frame not counted), columns (b)\n%-12s", "(c) \\ (b)");
  for (int j = 0; j < kGapBins; ++j) std::printf("  %16s", kGapNames[j]);
  std::printf("  %16s\n", "all");
  for (int i = 0; i < kFreeBins; ++i) {
    std::printf("%-12s", kFreeNames[i]);
    double row = 0;
    for (int j = 0; j < kGapBins; ++j) {
      std::printf("  %7.4f (%5.3f)", total.by_free[i][j] / V, total.by_free[i][j] / front);
      row += total.by_free[i][j];
    }
    std::printf("  %7.4f (%5.3f)\n", row / V, row / front);
  }
  std::printf("\n(d) distance to the nearest keyframe centre:");
  for (int i = 0; i < kDistanceBins; ++i)
    std::printf("  %s %.4f (%.3f)", kDistanceNames[i], total.by_keyframe[i] / V, total.by_keyframe[i] / front);
  std::printf("\n");
}

void print_texture_table(const Sums& total) {
  double err = 0;
  for (int i = 0; i < kTextureBins; ++i) err += total.texture_err[i];
  std::printf(
      "\n(e) median read-out by the texture the pixel sees (mean Sobel gradient, grey levels / px)\n"
      "%-10s  %12s  %12s  %12s  %13s  %15s  %14s\n",
      "texture", "valid share", "hit share", "mean |err|", "mean signed", "share of error", "w in front");
  for (int i = 0; i < kTextureBins; ++i) {
    const double h = std::max(1.0, total.texture_hits[i]);
    std::printf("%-10s  %12.3f  %12.3f  %10.3f m  %+11.3f m  %15.3f  %14.3f\n", kTextureNames[i],
                total.texture_valid[i] / std::max(1.0, total.valid),
                total.texture_hits[i] / std::max(1.0, total.median_hits), total.texture_err[i] / h,
                total.texture_signed[i] / h, total.texture_err[i] / std::max(1e-12, err),
                total.texture_front[i] / std::max(1.0, total.texture_valid[i]));
  }
  const char* const edge_names[2] = {"no edge", "depth edge"};
  for (int i = 0; i < 2; ++i) {
    const double h = std::max(1.0, total.edge_hits[i]);
    std::printf("%-10s  %12.3f  %12.3f  %10.3f m  %+11.3f m  %15.3f\n", edge_names[i],
                total.edge_valid[i] / std::max(1.0, total.valid),
                total.edge_hits[i] / std::max(1.0, total.median_hits), total.edge_err[i] / h,
                total.edge_signed[i] / h, total.edge_err[i] / std::max(1e-12, err));
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: nerf_depth_probe SNAPSHOT_DIR DATASET_DIR [--stride N] [--scale S] ...\n");
    return 2;
  }
  std::map<std::string, std::string> a = {{"--format", "7scenes"}, {"--stride", "50"},  {"--scale", "0.25"},
                                          {"--band", "0.1"},       {"--maps", ""},      {"--threads", "2"},
                                          {"--plugins", "build/plugins"}, {"--log2_table_size", "19"},
                                          {"--keyframe_every", "10"}, {"--refined", ""}, {"--eval", "0"},
                                          {"--cone_angle", ""}, {"--color_intrinsics", ""}};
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
    const bool eval = a["--eval"] == "1";

    orbeez::Registry registry({a["--plugins"]});
    orbeez::test::TestHost host;
    auto backend = orbeez::nerf::bench::start_cpu_backend(registry, host, std::stoi(a["--threads"]), a["--plugins"],
                                                          "nerf_depth_probe");
    if (!backend) return 1;
    Status s;
    NerfOptions o;  // nerf_map's default field shape (plugin.cpp), but for the table size
    o.field.grid.per_level_scale = std::exp(std::log(2048.0 / 16.0) / 15.0);
    o.field.grid.log2_table_size = std::stoi(a["--log2_table_size"]);
    if (!a["--cone_angle"].empty()) o.cone_angle = static_cast<float>(std::stod(a["--cone_angle"]));
    if (!a["--color_intrinsics"].empty()) {
      std::istringstream ci(a["--color_intrinsics"]);
      std::string v;
      while (std::getline(ci, v, ',')) o.color_intrinsics.push_back(std::stod(v));
      if (o.color_intrinsics.size() != 6) throw std::runtime_error("--color_intrinsics needs 6 values");
    }
    // (e): the colour camera the texture is read in (the dataset camera where colour is registered).
    const Camera full_camera = dataset->camera();
    const bool colour_given = o.color_intrinsics.size() == 6;
    const double colour_fx = colour_given ? o.color_intrinsics[0] : full_camera.fx;
    const double colour_fy = colour_given ? o.color_intrinsics[1] : full_camera.fy;
    const double colour_cx = colour_given ? o.color_intrinsics[2] : full_camera.cx;
    const double colour_cy = colour_given ? o.color_intrinsics[3] : full_camera.cy;
    const double colour_width = colour_given ? o.color_intrinsics[4] : full_camera.width;
    const double colour_height = colour_given ? o.color_intrinsics[5] : full_camera.height;
    NerfEngine engine(o, *backend, nullptr);
    if (!(s = engine.load(argv[1])).is_ok()) {
      std::fprintf(stderr, "nerf_depth_probe: %s\n", s.to_string().c_str());
      return 1;
    }

    // (c), (d): the training keyframes at their ground-truth poses with their depth images.
    std::vector<ProbeKeyframe> keyframes;
    const std::size_t keyframe_every = std::stoul(a["--keyframe_every"]);
    if (keyframe_every > 0) {
      for (std::size_t i = 0; i < dataset->size(); i += keyframe_every) {
        orbeez::LoadedFrame f = dataset->load(i);
        if (!f.T_world_cam_gt || f.depth.empty()) continue;
        ProbeKeyframe k;
        k.frame = i;
        k.T_cam_world = f.T_world_cam_gt->inverse();
        k.centre = f.T_world_cam_gt->translation();
        k.depth = std::move(f.depth);
        keyframes.push_back(std::move(k));
      }
    }
    // --refined: each frame's correction from the keyframe nearest in time.
    const orbeez::Trajectory refined =
        a["--refined"].empty() ? orbeez::Trajectory{} : orbeez::read_trajectory(a["--refined"], orbeez::TrajectoryFormat::tum);
    std::vector<SE3> refined_corrections;  // T_world_cam_gt(k)^-1 T_world_cam_refined(k), per refined line
    std::vector<double> refined_times;
    for (const orbeez::StampedPose& r : refined) {
      std::size_t best = 0;
      double best_dt = 1e9;
      for (std::size_t i = 0; i < dataset->size(); ++i) {
        const double d = std::abs(dataset->timestamp(i) - r.timestamp);
        if (d < best_dt) best_dt = d, best = i;
      }
      if (best_dt > 1e-3) continue;
      const orbeez::LoadedFrame f = dataset->load(best);
      if (!f.T_world_cam_gt) continue;
      refined_corrections.push_back(f.T_world_cam_gt->inverse() * r.T_world_cam);
      refined_times.push_back(r.timestamp);
    }
    if (!a["--refined"].empty() && refined_corrections.empty())
      throw std::runtime_error("no line of " + a["--refined"] + " matches a dataset timestamp");
    const int variants = refined_corrections.empty() ? 1 : 2;

    std::printf("frame  pose  valid  hit(op>=.5)  meanL1  medianL1  median_signed  w_front  w_at  w_behind  opacity  "
                "samples/ray%s\n",
                eval ? "  psnr  evalL1" : "");
    Sums total[2];
    for (std::size_t i = 0; i < dataset->size(); i += stride) {
      const orbeez::LoadedFrame f = dataset->load(i);
      if (!f.T_world_cam_gt || f.depth.empty()) continue;
      const cv::Mat texture = texture_map(orbeez::to_bgr_mat(f.color.view()));  // (e), once per frame
      for (int variant = 0; variant < variants; ++variant) {
        SE3 pose = *f.T_world_cam_gt;
        if (variant == 1) {
          std::size_t nearest = 0;
          for (std::size_t k = 1; k < refined_times.size(); ++k)
            if (std::abs(refined_times[k] - f.timestamp) < std::abs(refined_times[nearest] - f.timestamp)) nearest = k;
          pose = pose * refined_corrections[nearest];
        }
        RenderRequest req;
        req.camera = camera;
        req.T_world_cam = pose;
        std::vector<NerfEngine::RayProbe> rays;
        if (!(s = engine.probe_rays(req, rays)).is_ok()) {
          std::fprintf(stderr, "nerf_depth_probe: %s\n", s.to_string().c_str());
          return 1;
        }
        Sums fr;
        const int W = camera.width, H = camera.height;
        const Eigen::Matrix3d R_world_cam = pose.rotation_matrix();
        const Eigen::Vector3d centre = pose.translation();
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
            const Eigen::Vector3d direction_cam = camera.ray_direction(Eigen::Vector2d(u, v));
            const Eigen::Vector3d direction_world = R_world_cam * direction_cam;
            const double cos_axis = direction_cam.z();
            const double t_gt = gt / cos_axis;  // distance along the ray
            fr.valid += 1;
            fr.opacity += r.opacity;
            double front = 0, at = 0, behind = 0, wt = 0;
            for (std::size_t k = 0; k < r.t.size(); ++k) {
              const double d = r.t[k] - t_gt;
              (d < -band ? front : d > band ? behind : at) += r.w[k];
              wt += r.w[k] * r.t[k];
              if (!(d < -band)) continue;
              const double w = r.w[k];
              const int gap = gap_bin(-d);
              fr.by_camera[distance_bin(r.t[k])][gap] += w;
              // Samples of negligible weight do not move the tables; skip their projections.
              if (keyframes.empty() || !(w > 1e-7)) continue;
              const Eigen::Vector3d X = centre + r.t[k] * direction_world;
              fr.by_free[free_bin(count_free_views(keyframes, dataset->camera(), X, band, i))][gap] += w;
              double nearest = 1e30;
              for (const ProbeKeyframe& kf : keyframes) nearest = std::min(nearest, (X - kf.centre).squaredNorm());
              fr.by_keyframe[distance_bin(std::sqrt(nearest))] += w;
            }
            fr.w_front += front;
            fr.w_at += at;
            fr.w_behind += behind;
            // (e): where the depth pixel lands in the colour image (same pose, colour intrinsics).
            const double u_full = (u + 0.5) / scale - 0.5, v_full = (v + 0.5) / scale - 0.5;
            const double u_colour = colour_cx + (u_full - full_camera.cx) * colour_fx / full_camera.fx;
            const double v_colour = colour_cy + (v_full - full_camera.cy) * colour_fy / full_camera.fy;
            // Pixel centres: the colour image may be stored at another size than the intrinsics'.
            const int tu = std::clamp(
                static_cast<int>(std::lround((u_colour + 0.5) * texture.cols / colour_width - 0.5)), 0,
                texture.cols - 1);
            const int tv = std::clamp(
                static_cast<int>(std::lround((v_colour + 0.5) * texture.rows / colour_height - 0.5)), 0,
                texture.rows - 1);
            const int tb = texture_bin(texture.at<float>(tv, tu));
            fr.texture_valid[tb] += 1;
            fr.texture_front[tb] += front;
            double gt_min = gt, gt_max = gt;
            for (int dv = -1; dv <= 1; ++dv)
              for (int du = -1; du <= 1; ++du) {
                const int nu = std::clamp(static_cast<int>((u + du) / scale), 0, f.depth.width() - 1);
                const int nv = std::clamp(static_cast<int>((v + dv) / scale), 0, f.depth.height() - 1);
                const double d = f.depth.at(nu, nv);
                if (!(d > 0) || !std::isfinite(d)) continue;
                gt_min = std::min(gt_min, d), gt_max = std::max(gt_max, d);
              }
            const int eb = gt_max - gt_min > 0.1 ? 1 : 0;
            fr.edge_valid[eb] += 1;
            if (r.opacity < 0.5f) continue;
            fr.hit += 1;
            const double mean_z = wt / r.opacity * cos_axis;
            fr.mean_err += std::abs(mean_z - gt);
            {
              // The peak of the weight per unit length (w_i / dt_i: steps grow with distance).
              std::size_t peak = 0;
              for (std::size_t j = 1; j < r.w.size(); ++j)
                if (r.w[j] * r.dt[peak] > r.w[peak] * r.dt[j]) peak = j;
              const double e = r.t[peak] * cos_axis - gt;
              fr.mode_err += std::abs(e);
              fr.mode_signed += e;
            }
            float med = 0;
            if (orbeez::nerf::depth_at_opacity(r.t.data(), r.dt.data(), r.w.data(),
                                               static_cast<std::uint32_t>(r.t.size()), 0.5f, med)) {
              const double e = med * cos_axis - gt;
              fr.median_err += std::abs(e);
              fr.median_signed += e;
              fr.median_hits += 1;
              const double lim[4] = {0.05, 0.10, 0.25, 0.50};
              for (int q = 0; q < 4; ++q) fr.within[q] += std::abs(e) < lim[q];
              fr.texture_hits[tb] += 1;
              fr.texture_err[tb] += std::abs(e);
              fr.texture_signed[tb] += e;
              fr.edge_hits[eb] += 1;
              fr.edge_err[eb] += std::abs(e);
              fr.edge_signed[eb] += e;
              err_map[p] = static_cast<std::uint8_t>(std::lround(255.0 * std::min(1.0, std::abs(e))));
            }
          }
        if (eval) {
          // As orbeez eval (framework run_components: render_map_frames) scores one frame.
          RenderResult result;
          if (!(s = engine.render(req, result)).is_ok()) throw std::runtime_error(s.to_string());
          const cv::Size size(W, H);
          cv::Mat bgr = orbeez::to_bgr_mat(f.color.view()), real;
          if (bgr.size() != size) cv::resize(bgr, bgr, size, 0, 0, cv::INTER_AREA);
          bgr.convertTo(real, CV_32FC3, 1.0 / 255.0);
          if (!result.color.empty()) {
            fr.eval_psnr = std::min(orbeez::psnr(orbeez::float_rgb_to_bgr_mat(result.color), real), 100.0);
            fr.eval_color_frames = 1;
          }
          if (!result.depth.empty()) {
            cv::Mat depth_real = orbeez::to_mat(f.depth.view()).clone();
            if (depth_real.size() != size) cv::resize(depth_real, depth_real, size, 0, 0, cv::INTER_NEAREST);
            const double l1 = orbeez::depth_l1(orbeez::to_mat(result.depth.view()), depth_real);
            if (std::isfinite(l1)) fr.eval_l1 = l1, fr.eval_depth_frames = 1;
          }
        }
        std::printf("%5zu  %4s  %5.0f  %6.3f  %7.3f  %7.3f  %+7.3f  %6.3f  %6.3f  %6.3f  %6.3f  %7.1f", i,
                    variant == 0 ? "gt" : "corr", fr.valid, fr.hit / std::max(1.0, fr.valid),
                    fr.mean_err / std::max(1.0, fr.hit), fr.median_err / std::max(1.0, fr.median_hits),
                    fr.median_signed / std::max(1.0, fr.median_hits), fr.w_front / std::max(1.0, fr.valid),
                    fr.w_at / std::max(1.0, fr.valid), fr.w_behind / std::max(1.0, fr.valid),
                    fr.opacity / std::max(1.0, fr.valid), fr.samples / std::max(1.0, fr.rays));
        if (eval) std::printf("  %6.3f  %6.4f", fr.eval_psnr, fr.eval_l1);
        std::printf("\n");
        std::fflush(stdout);
        if (!a["--maps"].empty() && variant == 0) {
          char name[64];
          std::snprintf(name, sizeof(name), "/median_err_%06zu.pgm", i);
          write_pgm(a["--maps"] + name, W, H, err_map);
          std::snprintf(name, sizeof(name), "/opacity_%06zu.pgm", i);
          write_pgm(a["--maps"] + name, W, H, op_map);
        }
        total[variant].add(fr);
      }
    }
    print_totals("at the ground-truth poses", total[0], band, !keyframes.empty(), eval);
    print_texture_table(total[0]);
    if (variants == 2)
      print_totals("at the ground-truth poses corrected by the nearest keyframe's refinement", total[1], band,
                   !keyframes.empty(), eval);
    (void)backend->stop();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nerf_depth_probe: %s\n", e.what());
    return 1;
  }
  return 0;
}
