// Photometric pose refinement on a real dataset (the paper's ablation, L_rpj vs L_rpj + L_pht):
// the training views get their ground-truth poses perturbed by a fixed translation and rotation
// in random directions (the first keyframe stays exact: the gauge), the NeRF trains for a wall-
// clock budget with pose refinement off or on, then prints the held-out PSNR (renders at the
// ground-truth poses) and the training views' mean pose error before and after.
//
//   nerf_pose_refinement DATASET_DIR [--format nerf] [--refine 0|1] [--seconds 120]
//       [--translation 0.02] [--degrees 1] [--scale 0.5] [--holdout 8] [--lr 1e-3] [--start 200]
//       [--threads 2] [--background 1]
// nerf_synthetic lego as examples/configs/nerf_lego_replay.yaml: every 8th view held out.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <map>
#include <random>
#include <string>

#include "nerf_engine.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/registry.h"
#include "bench_backend.h"
#include "test_host.h"

namespace {
using namespace orbeez::sdk;
using orbeez::nerf::NerfEngine;
using orbeez::nerf::NerfOptions;
constexpr double kPi = 3.14159265358979323846;


ColorImage downscale(const ColorImage& in, int factor) {
  if (factor <= 1) return in;
  ColorImage out(in.width() / factor, in.height() / factor, in.channels());
  for (int v = 0; v < out.height(); ++v)
    for (int u = 0; u < out.width(); ++u)
      for (int c = 0; c < in.channels(); ++c) {
        int sum = 0;
        for (int dy = 0; dy < factor; ++dy)
          for (int dx = 0; dx < factor; ++dx) sum += in.at(factor * u + dx, factor * v + dy, c);
        out.at(u, v, c) = static_cast<std::uint8_t>(sum / (factor * factor));
      }
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: nerf_pose_refinement DATASET_DIR [--refine 0|1] [--seconds S] ...\n");
    return 2;
  }
  std::map<std::string, std::string> a = {{"--format", "nerf"}, {"--refine", "0"},      {"--seconds", "120"},
                                          {"--translation", "0.02"}, {"--degrees", "1"}, {"--scale", "0.5"},
                                          {"--holdout", "8"},    {"--lr", "1e-3"},         {"--start", "200"},
                                          {"--threads", "2"},    {"--background", "1"},    {"--plugins", "build/plugins"}};
  if (!orbeez::nerf::bench::parse_options(argc, argv, 2, a, "nerf_pose_refinement")) return 2;
  try {
    orbeez::DatasetOptions options;
    options.format = a["--format"];
    options.path = argv[1];
    const auto dataset = orbeez::open_dataset(options);
    const int factor = static_cast<int>(std::lround(1.0 / std::stod(a["--scale"])));
    const Camera camera = dataset->camera().scaled(1.0 / factor);
    const std::size_t holdout = std::stoul(a["--holdout"]);

    orbeez::Registry registry({a["--plugins"]});
    orbeez::test::TestHost host;
    auto backend = orbeez::nerf::bench::start_cpu_backend(registry, host, std::stoi(a["--threads"]), a["--plugins"],
                                                          "nerf_pose_refinement");
    if (!backend) return 1;
    Status s;
    // nerf_map's defaults (plugin.cpp) and the lego config's aabb / background / samples.
    NerfOptions o;
    o.field.grid.per_level_scale = std::exp(std::log(2048.0 / 16.0) / 15.0);
    o.bounds.aabb = {-1.5, -1.5, -1.5, 1.5, 1.5, 1.5};
    const float bg = std::stof(a["--background"]);
    o.background = {bg, bg, bg};
    o.target_samples = 65536;
    o.max_rays = 65536;
    o.seed = 1;
    o.pose_refinement.enabled = a["--refine"] == "1";
    o.pose_refinement.rotation_lr = o.pose_refinement.translation_lr = std::stod(a["--lr"]);
    o.pose_refinement.start_step = std::stoull(a["--start"]);
    NerfEngine engine(o, *backend, nullptr);

    std::mt19937 rng(3);
    std::normal_distribution<double> g(0.0, 1.0);
    const double dt = std::stod(a["--translation"]), dr = std::stod(a["--degrees"]) * kPi / 180.0;
    std::vector<SE3> truth, given;
    std::vector<std::size_t> held;
    std::vector<ColorImage> held_color;
    for (std::size_t i = 0; i < dataset->size(); ++i) {
      orbeez::LoadedFrame f = dataset->load(i);
      if (!f.T_world_cam_gt) continue;
      ColorImage small = downscale(f.color, factor);
      if (holdout > 0 && i % holdout == 0) {
        held.push_back(truth.size());  // index of this frame in truth
        held_color.push_back(small);
        truth.push_back(*f.T_world_cam_gt);
        given.push_back(*f.T_world_cam_gt);
        continue;
      }
      SE3 pose = *f.T_world_cam_gt;
      const bool first_kf = given.size() == held.size();  // no training view yet: the gauge stays exact
      if (!first_kf) {
        const Eigen::Vector3d t = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized() * dt;
        const Eigen::Vector3d axis = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
        pose = SE3(Eigen::Matrix3d(Eigen::AngleAxisd(dr, axis).toRotationMatrix() * pose.rotation_matrix()),
                   Eigen::Vector3d(pose.translation() + t));
      }
      truth.push_back(*f.T_world_cam_gt);
      given.push_back(pose);
      auto k = std::make_shared<Keyframe>();
      k->id = i;
      k->frame_index = i;
      k->timestamp = f.timestamp;
      k->T_world_cam = pose;
      k->camera = camera;
      k->color = std::move(small);
      if (!(s = engine.add_keyframe(k)).is_ok()) throw std::runtime_error(s.to_string());
    }
    StepResult r;
    const auto t0 = std::chrono::steady_clock::now();
    double seconds = 0;
    while (seconds < std::stod(a["--seconds"])) {
      if (!(s = engine.step(StepBudget{0, 50}, r)).is_ok()) throw std::runtime_error(s.to_string());
      seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    }
    // Pose error of the training views (by dataset index = keyframe id).
    std::vector<SE3> now = given;
    for (const auto& c : engine.refined_poses()) now[c.keyframe_id] = c.T_world_cam;
    double bt = 0, br = 0, at = 0, ar = 0;
    std::size_t n = 0;
    for (std::size_t i = 0; i < truth.size(); ++i) {
      if (holdout > 0 && i % holdout == 0) continue;
      bt += (given[i].translation() - truth[i].translation()).norm();
      br += given[i].rotation().angularDistance(truth[i].rotation());
      at += (now[i].translation() - truth[i].translation()).norm();
      ar += now[i].rotation().angularDistance(truth[i].rotation());
      ++n;
    }
    double psnr_sum = 0;
    for (std::size_t h = 0; h < held.size(); ++h) {
      RenderRequest req;
      req.camera = camera;
      req.T_world_cam = truth[held[h]];
      req.want_depth = false;
      RenderResult out;
      if (!(s = engine.render(req, out)).is_ok()) throw std::runtime_error(s.to_string());
      double se = 0;
      const ColorImage& c = held_color[h];
      for (int v = 0; v < c.height(); ++v)
        for (int u = 0; u < c.width(); ++u)
          for (int k = 0; k < 3; ++k) {
            // RGBA (nerf_synthetic): composite the ground truth on the background, as the host does.
            double truth_value = c.at(u, v, k) / 255.0;
            if (c.channels() == 4) {
              const double alpha = c.at(u, v, 3) / 255.0;
              truth_value = alpha * truth_value + (1 - alpha) * bg;
            }
            const double d = out.color.at(u, v, k) - truth_value;
            se += d * d;
          }
      psnr_sum += -10.0 * std::log10(se / (3.0 * c.width() * c.height()));
    }
    std::printf("refine %s | %zu train views, %zu held out at %dx%d | %.0f s, %llu steps | held-out PSNR %.2f dB | "
                "pose error %.2f cm / %.3f deg -> %.2f cm / %.3f deg\n",
                o.pose_refinement.enabled ? "on " : "off", n, held.size(), camera.width, camera.height, seconds,
                static_cast<unsigned long long>(engine.training_steps()), held.empty() ? 0.0 : psnr_sum / held.size(),
                100 * bt / n, br / n * 180 / kPi, 100 * at / n, ar / n * 180 / kPi);
    engine.release_all();
    (void)backend->stop();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nerf_pose_refinement: %s\n", e.what());
    return 1;
  }
  return 0;
}
