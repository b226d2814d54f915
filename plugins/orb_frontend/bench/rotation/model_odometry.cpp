// Depth-only odometry on a 7-Scenes folder with the front end's own dense-alignment code:
// make_alignment_depth, align_depth and render_depth_model (orb_geometry.h), as
// tsdf_odometry.py does in numpy (README "Frame-to-model depth terms"). Every `step`th frame is
// aligned, from the previous motion repeated, either to the previous frame (frame to frame) or
// to a TSDF fused from the last `last` frames at their estimated poses (frame to model). Prints
// the SE3-aligned ATE against the ground truth; the poses go to OUT (TUM, camera to world).
//
// Not a CMake target (a measurement tool, like render_along_trajectory.cpp). Built by hand:
//   g++ -O2 -std=c++17 -Iplugins/orb_frontend/src/geometry -Isdk/include -isystem /usr/include/eigen3
//     -isystem /usr/include/opencv4 plugins/orb_frontend/bench/rotation/model_odometry.cpp
//     plugins/orb_frontend/src/geometry/dense_alignment.cpp plugins/orb_frontend/src/geometry/depth_model.cpp
//     -o /tmp/model_odometry -lopencv_imgcodecs -lopencv_core
//   /tmp/model_odometry ../shared/data/7scenes_redkitchen_a LAST(0 = frame to frame) [STEP 3] [FRAMES 500] [OUT]
// Environment: ICP_HUBER, ICP_NORMAL_COS, ICP_ITERATIONS (DepthAlignmentOptions), MODEL_VOXEL (m),
// MAX_DEPTH (m, default 6).
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <fstream>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <opencv2/imgcodecs.hpp>

#include "orb_geometry.h"

using namespace orbeez;
using orbeez::orb::AlignmentDepth;

namespace {

std::string frame_path(const std::string& folder, int i, const char* suffix) {
  char name[64];
  std::snprintf(name, sizeof(name), "/frame-%06d.%s", i, suffix);
  return folder + name;
}

AlignmentDepth load(const std::string& folder, int i, const orb::PinholeK& K) {
  const cv::Mat raw = cv::imread(frame_path(folder, i, "depth.png"), cv::IMREAD_UNCHANGED);
  if (raw.empty() || raw.type() != CV_16U) return {};
  std::vector<float> depth(static_cast<std::size_t>(raw.total()));
  for (int y = 0; y < raw.rows; ++y)
    for (int x = 0; x < raw.cols; ++x) {
      const double d = raw.at<std::uint16_t>(y, x) / 1000.0;
      depth[static_cast<std::size_t>(y) * raw.cols + x] = d > 0.1 && d < 6.0 && raw.at<std::uint16_t>(y, x) != 65535 ? static_cast<float>(d) : 0.f;
    }
  const char* max_depth = std::getenv("MAX_DEPTH");
  return orb::make_alignment_depth(depth.data(), raw.cols, raw.rows, static_cast<std::size_t>(raw.cols), K, 4,
                                   max_depth ? std::atof(max_depth) : 6.0);
}

Eigen::Matrix4d ground_truth(const std::string& folder, int i) {
  std::ifstream in(frame_path(folder, i, "pose.txt"));
  Eigen::Matrix4d T;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) in >> T(r, c);
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(T.topLeftCorner<3, 3>(), Eigen::ComputeFullU | Eigen::ComputeFullV);
  T.topLeftCorner<3, 3>() = svd.matrixU() * svd.matrixV().transpose();
  return T;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: model_odometry 7SCENES_FOLDER LAST [STEP] [FRAMES] [OUT]\n");
    return 2;
  }
  const std::string folder = argv[1];
  const int last = std::atoi(argv[2]);
  const int step = argc > 3 ? std::atoi(argv[3]) : 3;
  const int frames = argc > 4 ? std::atoi(argv[4]) : 500;
  if (last < 0 || step < 1 || frames < 1) {
    std::fprintf(stderr, "model_odometry: LAST >= 0, STEP >= 1 and FRAMES >= 1 (got %s); usage: model_odometry "
                 "7SCENES_FOLDER LAST [STEP] [FRAMES] [OUT]\n", argc > 3 ? argv[3] : "-");
    return 2;
  }
  orb::PinholeK K;
  K.fx = K.fy = 585;
  K.cx = 320;
  K.cy = 240;
  std::vector<sdk::SE3> T_world_cam{sdk::SE3()};
  std::vector<int> index{0};
  std::deque<AlignmentDepth> recent{load(folder, 0, K)};
  if (recent.front().empty()) {
    std::fprintf(stderr, "model_odometry: no depth at %s\n", frame_path(folder, 0, "depth.png").c_str());
    return 1;
  }
  // Alignment options from the environment, to compare with the numpy tools' plainer ICP
  // (ICP_HUBER 1e9, ICP_NORMAL_COS -1, ICP_ITERATIONS 20: no Huber, no normal test).
  orb::DepthAlignmentOptions icp;
  if (const char* v = std::getenv("ICP_HUBER")) icp.huber = std::atof(v);
  if (const char* v = std::getenv("ICP_NORMAL_COS")) icp.min_normal_cos = std::atof(v);
  if (const char* v = std::getenv("ICP_ITERATIONS")) icp.iterations = std::atoi(v);
  orb::DepthModelOptions fusion;
  if (const char* v = std::getenv("MODEL_VOXEL")) fusion.voxel = std::atof(v), fusion.truncation = 3 * fusion.voxel;
  sdk::SE3 motion;
  int refused = 0;
  for (int j = step; j < frames; j += step) {
    const AlignmentDepth cur = load(folder, j, K);
    if (cur.empty()) break;
    const sdk::SE3 predicted = T_world_cam.back() * motion;
    sdk::SE3 T_world_new = predicted;
    if (last <= 0) {
      const orb::DepthAlignmentResult r = orb::align_depth(recent.back(), cur, motion, icp);
      if (r.ok) T_world_new = T_world_cam.back() * r.T_ref_cur; else ++refused;
    } else {
      std::vector<orb::DepthModelView> views;
      const std::size_t n = recent.size();
      for (std::size_t k = 0; k < n; ++k)
        views.push_back({&recent[k], predicted.inverse() * T_world_cam[T_world_cam.size() - n + k]});
      const AlignmentDepth model = orb::render_depth_model(views, cur.K, cur.width, cur.height, fusion);
      const orb::DepthAlignmentResult r = orb::align_depth(model, cur, sdk::SE3(), icp);
      if (r.ok) T_world_new = predicted * r.T_ref_cur; else ++refused;
    }
    motion = T_world_cam.back().inverse() * T_world_new;
    T_world_cam.push_back(T_world_new);
    index.push_back(j);
    recent.push_back(cur);
    while (static_cast<int>(recent.size()) > std::max(1, last)) recent.pop_front();
  }
  // SE3 alignment (Horn / Umeyama without scale) of the positions to the ground truth's,
  // relative to frame 0.
  const Eigen::Matrix4d G0 = ground_truth(folder, 0).inverse();
  const std::size_t n = T_world_cam.size();
  Eigen::Matrix3Xd E(3, n), G(3, n);
  for (std::size_t k = 0; k < n; ++k) {
    E.col(k) = T_world_cam[k].translation();
    G.col(k) = (G0 * ground_truth(folder, index[k])).topRightCorner<3, 1>();
  }
  const Eigen::Vector3d me = E.rowwise().mean(), mg = G.rowwise().mean();
  const Eigen::Matrix3d C = (E.colwise() - me) * (G.colwise() - mg).transpose();
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(C, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d D = Eigen::Matrix3d::Identity();
  D(2, 2) = (svd.matrixV() * svd.matrixU().transpose()).determinant() < 0 ? -1 : 1;
  const Eigen::Matrix3d R = svd.matrixV() * D * svd.matrixU().transpose();
  double sum = 0;
  std::printf("error along it (cm):");
  for (std::size_t k = 0; k < n; ++k) {
    const double e = (R * (E.col(k) - me) + mg - G.col(k)).norm();
    sum += e * e;
    if (k % std::max<std::size_t>(1, n / 10) == 0) std::printf(" %.1f", 100 * e);
  }
  std::printf("\n%s, every %dth frame, %zu poses, %d refused: SE3 ATE %.2f cm\n",
              last <= 0 ? "frame to frame" : ("frame to model (TSDF of the last " + std::to_string(last) + ")").c_str(), step,
              n, refused, 100 * std::sqrt(sum / static_cast<double>(n)));
  if (argc > 5) {
    std::ofstream out(argv[5]);
    for (std::size_t k = 0; k < n; ++k) {
      const Eigen::Quaterniond q = T_world_cam[k].rotation();
      const Eigen::Vector3d t = T_world_cam[k].translation();
      out << index[k] / 30.0 << ' ' << t.x() << ' ' << t.y() << ' ' << t.z() << ' ' << q.x() << ' ' << q.y() << ' '
          << q.z() << ' ' << q.w() << '\n';
    }
  }
  return 0;
}
