// Does photometric pose refinement cost PSNR because the field got worse, or because the
// evaluator renders along the ground-truth poses while the field was trained at the refined ones?
// Loads a nerf_map snapshot and renders every `stride`-th of its training keyframes twice, colour
// only, through the same camera as `orbeez eval` (dataset camera x scale; colour through
// --color_intrinsics and the learned colour extrinsic when --rig 1), against the keyframe's own
// colour image (INTER_AREA-downscaled, PSNR as orbeez::psnr):
//   - at the pose the map trained on (POSES: refined_keyframes.txt, or a run's keyframes.txt for
//     a run without refinement: then both columns are the same pose),
//   - at the dataset's ground-truth pose of the same frame (matched by timestamp).
// Also prints how far the two poses are apart.
//
//   nerf_train_views SNAPSHOT_DIR DATASET_DIR POSES [--stride 2] [--scale 0.5] [--rig 0]
//       [--color_intrinsics 530,530,320,240,640,480] [--cone_angle 0.0078125] [--log2_table_size 17]
//       [--threads 2] [--plugins build/plugins]
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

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

}  // namespace

int main(int argc, char** argv) {
  if (argc < 4) {
    std::fprintf(stderr, "usage: nerf_train_views SNAPSHOT_DIR DATASET_DIR POSES [--stride N] [--scale S] ...\n");
    return 2;
  }
  std::map<std::string, std::string> a = {{"--format", "7scenes"},
                                          {"--stride", "2"},
                                          {"--scale", "0.5"},
                                          {"--rig", "0"},
                                          {"--color_intrinsics", "530,530,320,240,640,480"},
                                          {"--cone_angle", "0.0078125"},
                                          {"--log2_table_size", "17"},
                                          {"--threads", "2"},
                                          {"--plugins", "build/plugins"}};
  if (!orbeez::nerf::bench::parse_options(argc, argv, 4, a, "nerf_train_views")) return 2;
  try {
    orbeez::DatasetOptions options;
    options.format = a["--format"];
    options.path = argv[2];
    options.sensor = SensorType::rgbd;
    const auto dataset = orbeez::open_dataset(options);
    const Camera camera = dataset->camera().scaled(std::stod(a["--scale"]));
    const std::size_t stride = std::max<std::size_t>(1, std::stoul(a["--stride"]));
    const orbeez::Trajectory trained = orbeez::read_trajectory(argv[3], orbeez::TrajectoryFormat::tum);

    orbeez::Registry registry({a["--plugins"]});
    orbeez::test::TestHost host;
    auto backend = orbeez::nerf::bench::start_cpu_backend(registry, host, std::stoi(a["--threads"]), a["--plugins"],
                                                          "nerf_train_views");
    if (!backend) return 1;
    Status s;
    NerfOptions o;  // nerf_map's default field shape (plugin.cpp), the 7-Scenes config's render settings
    o.field.grid.per_level_scale = std::exp(std::log(2048.0 / 16.0) / 15.0);
    o.field.grid.log2_table_size = std::stoi(a["--log2_table_size"]);
    o.cone_angle = static_cast<float>(std::stod(a["--cone_angle"]));
    {
      std::istringstream ci(a["--color_intrinsics"]);
      std::string v;
      while (std::getline(ci, v, ',')) o.color_intrinsics.push_back(std::stod(v));
      if (o.color_intrinsics.size() != 6) o.color_intrinsics.clear();
    }
    o.color_extrinsic.enabled = a["--rig"] == "1";  // load() then reads color_extrinsic.txt
    NerfEngine engine(o, *backend, nullptr);
    if (!(s = engine.load(argv[1])).is_ok()) {
      std::fprintf(stderr, "nerf_train_views: %s\n", s.to_string().c_str());
      return 1;
    }
    const auto render_psnr = [&](const SE3& pose, const cv::Mat& real) {
      RenderRequest req;
      req.camera = camera;
      req.T_world_cam = pose;
      req.want_depth = false;
      RenderResult result;
      const Status rs = engine.render(req, result);
      if (!rs.is_ok()) throw std::runtime_error(rs.to_string());
      return std::min(orbeez::psnr(orbeez::float_rgb_to_bgr_mat(result.color), real), 100.0);
    };
    std::printf("keyframe  frame  dt_cm  drot_deg  psnr_trained  psnr_gt\n");
    double sum_trained = 0, sum_gt = 0, sum_dt = 0, sum_dr = 0;
    std::size_t n = 0;
    for (std::size_t k = 0; k < trained.size(); k += stride) {
      std::size_t best = 0;
      double best_dt = 1e9;
      for (std::size_t i = 0; i < dataset->size(); ++i) {
        const double d = std::abs(dataset->timestamp(i) - trained[k].timestamp);
        if (d < best_dt) best_dt = d, best = i;
      }
      if (best_dt > 1e-3) continue;
      const orbeez::LoadedFrame f = dataset->load(best);
      if (!f.T_world_cam_gt) continue;
      cv::Mat bgr = orbeez::to_bgr_mat(f.color.view()), real;
      cv::resize(bgr, bgr, cv::Size(camera.width, camera.height), 0, 0, cv::INTER_AREA);
      bgr.convertTo(real, CV_32FC3, 1.0 / 255.0);
      const SE3 delta = f.T_world_cam_gt->inverse() * trained[k].T_world_cam;
      const double dt_cm = 100.0 * (trained[k].T_world_cam.translation() - f.T_world_cam_gt->translation()).norm();
      const double dr_deg = Eigen::AngleAxisd(delta.rotation()).angle() * 180.0 / M_PI;
      const double p_trained = render_psnr(trained[k].T_world_cam, real);
      const double p_gt = render_psnr(*f.T_world_cam_gt, real);
      std::printf("%8zu  %5zu  %5.2f  %8.3f  %12.2f  %7.2f\n", k, best, dt_cm, dr_deg, p_trained, p_gt);
      std::fflush(stdout);
      sum_trained += p_trained, sum_gt += p_gt, sum_dt += dt_cm, sum_dr += dr_deg;
      ++n;
    }
    const double N = std::max<std::size_t>(1, n);
    std::printf("\n%zu keyframes: pose difference mean %.2f cm / %.3f deg; PSNR at the trained poses %.2f dB, at the "
                "ground-truth poses %.2f dB\n",
                n, sum_dt / N, sum_dr / N, sum_trained / N, sum_gt / N);
    (void)backend->stop();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nerf_train_views: %s\n", e.what());
    return 1;
  }
  return 0;
}
