// Renders the framework's synthetic room along the 7-Scenes redkitchen ground-truth motion
// (relative to its first pose), as a TUM RGB-D sequence, emulating a Kinect v1: colour camera of
// focal fc, depth from a separate depth camera of focal fd offset by `baseline` metres along x
// (unregistered, as 7-Scenes), ground truth = the depth camera's poses (as KinectFusion's).
// fc = fd and baseline 0 give an exact, registered sequence with 7-Scenes' motion.
//
// Not a CMake target: it uses the framework's private synthetic_scene.h (the room and its ray
// caster), which `orbeez synth` does not expose for a given trajectory. Built by hand:
//   g++ -O2 -std=c++17 -Iframework/src/dataset -Iframework/include -Isdk/include
//     -isystem /usr/include/eigen3 -isystem /usr/include/opencv4
//     plugins/orb_frontend/bench/rotation/render_along_trajectory.cpp
//     framework/src/dataset/synthetic_scene.cpp -o /tmp/render_along_trajectory
//     -lopencv_imgcodecs -lopencv_imgproc -lopencv_core -lpthread
//   /tmp/render_along_trajectory OUT ../shared/data/7scenes_redkitchen_a 520 585 0.025 500
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>
#include <Eigen/Dense>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <algorithm>
#include <cmath>
#include "synthetic_scene.h"

using namespace orbeez;
int main(int argc, char** argv) {
  if (argc < 7) { std::fprintf(stderr, "render_traj OUT 7SCENES_DIR fc fd baseline frames\n"); return 2; }
  const std::string out = argv[1], src = argv[2];
  const double fc = std::stod(argv[3]), fd = std::stod(argv[4]), baseline = std::stod(argv[5]);
  const int frames = std::stoi(argv[6]);
  namespace fs = std::filesystem;
  fs::create_directories(out + "/rgb"); fs::create_directories(out + "/depth");
  sdk::Camera cc; cc.model = sdk::CameraModel::pinhole; cc.width = 640; cc.height = 480;
  cc.fx = cc.fy = fc; cc.cx = 319.5; cc.cy = 239.5;
  sdk::Camera cd = cc; cd.fx = cd.fy = fd;
  synthetic::Scene scene(7);
  synthetic::Renderer rc(scene, cc), rd(scene, cd);
  // Start of the path in the room.
  Eigen::Matrix4d T_start = Eigen::Matrix4d::Identity();
  T_start.block<3, 1>(0, 3) = Eigen::Vector3d(-0.6, 0.1, 0.2);
  // Turned 45 degrees about y, so the start view looks into the (+x, +z) corner (depth variety).
  T_start.block<3, 3>(0, 0) = Eigen::AngleAxisd(0.25 * M_PI, Eigen::Vector3d::UnitY()).toRotationMatrix();
  Eigen::Matrix4d T0inv;
  std::ofstream rgb(out + "/rgb.txt"), dep(out + "/depth.txt"), gt(out + "/groundtruth.txt");
  // depth camera -> colour camera: colour sits `baseline` to the +x of the depth camera.
  Eigen::Matrix4d T_depth_color = Eigen::Matrix4d::Identity();
  T_depth_color(0, 3) = baseline;
  for (int i = 0; i < frames; ++i) {
    char name[64];
    std::snprintf(name, sizeof name, "%s/frame-%06d.pose.txt", src.c_str(), i);
    std::ifstream f(name);
    Eigen::Matrix4d T;
    for (int r = 0; r < 4; ++r) for (int c = 0; c < 4; ++c) f >> T(r, c);
    Eigen::JacobiSVD<Eigen::Matrix3d> svd(T.block<3, 3>(0, 0), Eigen::ComputeFullU | Eigen::ComputeFullV);
    T.block<3, 3>(0, 0) = svd.matrixU() * svd.matrixV().transpose();
    if (i == 0) T0inv = T.inverse();
    const Eigen::Matrix4d T_world_depth = T_start * T0inv * T;
    const Eigen::Matrix4d T_world_color = T_world_depth * T_depth_color;
    const sdk::SE3 Sd = sdk::SE3::from_matrix(T_world_depth), Sc = sdk::SE3::from_matrix(T_world_color);
    sdk::ColorImage color; sdk::DepthImage depth;
    rc.render(Sc, &color, nullptr);
    rd.render(Sd, nullptr, &depth);
    cv::Mat c8(color.height(), color.width(), CV_8UC3, color.data());
    cv::Mat bgr; cv::cvtColor(c8, bgr, cv::COLOR_RGB2BGR);
    cv::Mat d16(depth.height(), depth.width(), CV_16UC1);
    for (int y = 0; y < d16.rows; ++y) for (int x = 0; x < d16.cols; ++x)
      d16.at<std::uint16_t>(y, x) = static_cast<std::uint16_t>(std::clamp(std::round(depth.at(x, y) * 5000.0), 0.0, 65535.0));
    char stamp[32]; std::snprintf(stamp, sizeof stamp, "%.6f", 1000.0 + i / 30.0);
    cv::imwrite(out + "/rgb/" + stamp + ".png", bgr);
    cv::imwrite(out + "/depth/" + stamp + ".png", d16);
    rgb << stamp << " rgb/" << stamp << ".png\n";
    dep << stamp << " depth/" << stamp << ".png\n";
    const Eigen::Quaterniond q = Sd.rotation(); const Eigen::Vector3d t = Sd.translation();
    char line[256];
    std::snprintf(line, sizeof line, "%s %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", stamp, t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w());
    gt << line;
  }
  std::ofstream cam(out + "/camera.yaml");
  cam << "camera: {model: pinhole, width: 640, height: 480, fx: " << fc << ", fy: " << fc << ", cx: 319.5, cy: 239.5, distortion: [0, 0, 0, 0, 0]}\ndepth_scale: 5000\n";
  return 0;
}
