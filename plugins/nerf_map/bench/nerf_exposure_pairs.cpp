// Does the exposure / white balance of a dataset's colour images change between keyframes? An
// independent check of what keyframe_exposure learns: for neighbouring keyframes i, j (every
// `--every` frames) each depth pixel of i with depth is lifted to 3-D with i's depth camera and
// ground-truth pose, seen in j (its depth there must agree within `--tolerance` metres: not
// occluded), and its colour is read in both colour images through the colour camera
// (--color_intrinsics, at the depth camera's pose, as the 7-Scenes config trains). Per channel the
// ratio of the summed colours sum c_j / sum c_i (pixels away from 0 and saturation in both) is j's
// gain relative to i; chained from the first keyframe it gives every keyframe's gain. Prints one
// line per keyframe: frame, matched pixels, pair ratio R G B, chained gain R G B.
//
//   nerf_exposure_pairs DATASET_DIR [--format 7scenes] [--every 10] [--frames 500] [--step 2]
//       [--tolerance 0.03] [--color_intrinsics 530,530,320,240,640,480]
#include <cmath>
#include <cstdio>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "orbeez/framework/dataset.h"
#include "bench_backend.h"

namespace {
using namespace orbeez::sdk;

// Bilinear colour (0..1) of an RGB8 image at a pixel position; false outside.
bool sample(const ColorImage& image, const Eigen::Vector2d& uv, Eigen::Vector3d& rgb) {
  const double x = uv.x(), y = uv.y();
  if (!(x >= 0 && y >= 0 && x < image.width() - 1 && y < image.height() - 1)) return false;
  const int x0 = static_cast<int>(x), y0 = static_cast<int>(y);
  const double fx = x - x0, fy = y - y0;
  for (int c = 0; c < 3; ++c) {
    const double top = (1 - fx) * image.at(x0, y0, c) + fx * image.at(x0 + 1, y0, c);
    const double bottom = (1 - fx) * image.at(x0, y0 + 1, c) + fx * image.at(x0 + 1, y0 + 1, c);
    rgb[c] = ((1 - fy) * top + fy * bottom) / 255.0;
  }
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: nerf_exposure_pairs DATASET_DIR [--every 10] [--frames 500] ...\n");
    return 2;
  }
  std::map<std::string, std::string> a = {{"--format", "7scenes"},      {"--every", "10"},
                                          {"--frames", "500"},          {"--step", "2"},
                                          {"--tolerance", "0.03"},      {"--color_intrinsics", "530,530,320,240,640,480"}};
  if (!orbeez::nerf::bench::parse_options(argc, argv, 2, a, "nerf_exposure_pairs")) return 2;
  try {
    orbeez::DatasetOptions options;
    options.format = a["--format"];
    options.path = argv[1];
    options.sensor = SensorType::rgbd;
    const auto dataset = orbeez::open_dataset(options);
    const Camera depth_camera = dataset->camera();
    Camera color_camera = depth_camera;
    {
      std::istringstream ci(a["--color_intrinsics"]);
      std::vector<double> v;
      std::string x;
      while (std::getline(ci, x, ',')) v.push_back(std::stod(x));
      if (v.size() == 6) {
        color_camera = Camera{};
        color_camera.fx = v[0], color_camera.fy = v[1], color_camera.cx = v[2], color_camera.cy = v[3];
        color_camera.width = static_cast<int>(v[4]), color_camera.height = static_cast<int>(v[5]);
      }
    }
    const std::size_t every = std::stoul(a["--every"]);
    const std::size_t frames = std::min<std::size_t>(dataset->size(), std::stoul(a["--frames"]));
    const int step = std::max(1, std::stoi(a["--step"]));
    const double tolerance = std::stod(a["--tolerance"]);
    std::printf("keyframe  frame  pixels  ratio_r  ratio_g  ratio_b  gain_r  gain_g  gain_b\n");
    Eigen::Vector3d gain = Eigen::Vector3d::Ones();
    orbeez::LoadedFrame previous = dataset->load(0);
    std::printf("%8d  %5d  %6d  %7.4f  %7.4f  %7.4f  %6.4f  %6.4f  %6.4f\n", 0, 0, 0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0);
    for (std::size_t j = every, k = 1; j < frames; j += every, ++k) {
      const orbeez::LoadedFrame next = dataset->load(j);
      if (!previous.T_world_cam_gt || !next.T_world_cam_gt || previous.depth.empty() || next.depth.empty()) {
        previous = next;
        continue;
      }
      const SE3 T_next_prev = next.T_world_cam_gt->inverse() * *previous.T_world_cam_gt;
      Eigen::Vector3d sum_prev = Eigen::Vector3d::Zero(), sum_next = Eigen::Vector3d::Zero();
      int pixels = 0;
      for (int v = 0; v < depth_camera.height; v += step)
        for (int u = 0; u < depth_camera.width; u += step) {
          const double z = previous.depth.at(u, v);
          if (!(z > 0.1)) continue;
          const Eigen::Vector3d p_prev = depth_camera.unproject(Eigen::Vector2d(u, v), z);
          const Eigen::Vector3d p_next = T_next_prev * p_prev;
          if (!(p_next.z() > 0.1)) continue;
          // Visible in the next frame: its own depth at the projection agrees.
          const Eigen::Vector2d d_uv = depth_camera.project(p_next);
          const int du = static_cast<int>(std::lround(d_uv.x())), dv = static_cast<int>(std::lround(d_uv.y()));
          if (du < 0 || dv < 0 || du >= depth_camera.width || dv >= depth_camera.height) continue;
          const double z_next = next.depth.at(du, dv);
          if (!(z_next > 0.1) || std::abs(z_next - p_next.z()) > tolerance) continue;
          Eigen::Vector3d c_prev, c_next;
          if (!sample(previous.color, color_camera.project(p_prev), c_prev)) continue;
          if (!sample(next.color, color_camera.project(p_next), c_next)) continue;
          if ((c_prev.array() < 0.04).any() || (c_prev.array() > 0.96).any() || (c_next.array() < 0.04).any() ||
              (c_next.array() > 0.96).any())
            continue;
          sum_prev += c_prev;
          sum_next += c_next;
          ++pixels;
        }
      const Eigen::Vector3d ratio = pixels > 0 ? Eigen::Vector3d(sum_next.cwiseQuotient(sum_prev)) : Eigen::Vector3d::Ones();
      gain = gain.cwiseProduct(ratio);
      std::printf("%8zu  %5zu  %6d  %7.4f  %7.4f  %7.4f  %6.4f  %6.4f  %6.4f\n", k, j, pixels, ratio[0], ratio[1],
                  ratio[2], gain[0], gain[1], gain[2]);
      std::fflush(stdout);
      previous = next;
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "nerf_exposure_pairs: %s\n", e.what());
    return 1;
  }
  return 0;
}
