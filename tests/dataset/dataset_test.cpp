#include "orbeez/framework/dataset.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <utility>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "orbeez/framework/synthetic.h"
#include "test_support.h"

namespace orbeez {
namespace {

DatasetOptions options_for(const std::string& format, const std::string& path,
                           sdk::SensorType sensor = sdk::SensorType::monocular) {
  DatasetOptions options;
  options.format = format;
  options.path = path;
  options.sensor = sensor;
  return options;
}

std::string error_of(const DatasetOptions& options) {
  try {
    open_dataset(options);
  } catch (const DatasetError& e) {
    return e.what();
  }
  return "";
}

void write_text(const std::string& path, const std::string& text) {
  std::ofstream out(path);
  out << text;
}

Eigen::Matrix4d read_matrix(const std::string& path) {
  std::ifstream in(path);
  Eigen::Matrix4d T;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) in >> T(r, c);
  return T;
}

double pose_difference(const sdk::SE3& a, const sdk::SE3& b) {
  return (a.matrix() - b.matrix()).cwiseAbs().maxCoeff();
}

TEST(SevenScenes, LoadsFramesDepthAndPoses) {
  ORBEEZ_REQUIRE_DATASET(path, "7scenes_redkitchen_a");
  const auto dataset = open_dataset(options_for("7scenes", path, sdk::SensorType::rgbd));
  ASSERT_EQ(dataset->size(), 500u);
  EXPECT_TRUE(dataset->has_depth());
  EXPECT_EQ(dataset->name(), "7scenes:7scenes_redkitchen_a");
  const sdk::Camera& camera = dataset->camera();
  EXPECT_DOUBLE_EQ(camera.fx, 585.0);
  EXPECT_DOUBLE_EQ(camera.fy, 585.0);
  EXPECT_DOUBLE_EQ(camera.cx, 320.0);
  EXPECT_DOUBLE_EQ(camera.cy, 240.0);
  EXPECT_EQ(camera.width, 640);
  EXPECT_EQ(camera.height, 480);
  EXPECT_NEAR(dataset->frame_rate(), 30.0, 1e-9);
  EXPECT_NEAR(dataset->timestamp(30), 1.0, 1e-12);
  ASSERT_EQ(dataset->ground_truth().size(), 500u);

  const LoadedFrame frame = dataset->load(123);
  EXPECT_EQ(frame.index, 123u);
  EXPECT_EQ(frame.color.channels(), 3);
  EXPECT_EQ(frame.color.width(), 640);
  ASSERT_EQ(frame.depth.width(), 640);
  ASSERT_TRUE(frame.T_world_cam_gt);
  const Eigen::Matrix4d expected = read_matrix(path + "/frame-000123.pose.txt");
  // The stored rotations are orthonormal only to ~1e-4; the pose keeps the nearest rotation.
  EXPECT_LT((frame.T_world_cam_gt->matrix() - expected).cwiseAbs().maxCoeff(), 2e-4);
  EXPECT_LT((frame.T_world_cam_gt->translation() - expected.topRightCorner<3, 1>()).norm(), 1e-12);
  EXPECT_LT(pose_difference(dataset->ground_truth()[123].T_world_cam, *frame.T_world_cam_gt), 1e-12);

  // Depth in metres: a kitchen seen from 0.5-5 m, and 65535/0 become invalid (0).
  std::size_t valid = 0;
  double sum = 0.0;
  float max_depth = 0.0f;
  for (std::size_t k = 0; k < frame.depth.size(); ++k) {
    const float d = frame.depth.data()[k];
    if (d > 0.0f) {
      ++valid;
      sum += d;
      max_depth = std::max(max_depth, d);
    }
  }
  ASSERT_GT(valid, frame.depth.size() / 2);
  EXPECT_GT(sum / valid, 0.5);
  EXPECT_LT(sum / valid, 5.0);
  EXPECT_LT(max_depth, 10.0f);  // 65535 mm would be 65.5 m

  const sdk::Frame view = frame.as_frame(camera);
  EXPECT_EQ(view.index, 123u);
  EXPECT_EQ(view.color.data, frame.color.data());
  EXPECT_EQ(view.depth.data, frame.depth.data());
  EXPECT_EQ(view.camera.fx, 585.0);
}

TEST(SevenScenes, AppliesSelectionMaxDepthAndCameraOverride) {
  ORBEEZ_REQUIRE_DATASET(path, "7scenes_redkitchen_a");
  DatasetOptions options = options_for("auto", path, sdk::SensorType::rgbd);
  options.start = 10;
  options.stride = 3;
  options.max_frames = 7;
  options.max_depth = 1.5;
  sdk::Camera camera;
  camera.width = 640, camera.height = 480, camera.fx = 500, camera.fy = 501, camera.cx = 319.5,
  camera.cy = 239.5;
  options.camera = camera;
  const auto dataset = open_dataset(options);
  ASSERT_EQ(dataset->size(), 7u);
  EXPECT_DOUBLE_EQ(dataset->camera().fy, 501.0);
  EXPECT_NEAR(dataset->timestamp(0), 10.0 / 30.0, 1e-12);
  EXPECT_NEAR(dataset->timestamp(6), 28.0 / 30.0, 1e-12);
  EXPECT_NEAR(dataset->frame_rate(), 10.0, 1e-9);
  EXPECT_EQ(dataset->ground_truth().size(), 7u);
  const LoadedFrame frame = dataset->load(6);
  EXPECT_EQ(frame.index, 28u);
  for (std::size_t k = 0; k < frame.depth.size(); ++k) ASSERT_LE(frame.depth.data()[k], 1.5f);

  // Monocular does not load depth.
  options.sensor = sdk::SensorType::monocular;
  const auto mono = open_dataset(options);
  EXPECT_FALSE(mono->has_depth());
  EXPECT_TRUE(mono->load(0).depth.empty());
  EXPECT_TRUE(mono->load(0).as_frame(mono->camera()).depth.empty());

  options.start = 500;
  EXPECT_NE(error_of(options).find("dataset.start"), std::string::npos);
}

TEST(Tum, MonocularFolderAssociatesGroundTruth) {
  ORBEEZ_REQUIRE_DATASET(path, "tum_fr3_long_office_17");
  const auto dataset = open_dataset(options_for("tum", path));
  ASSERT_EQ(dataset->size(), 17u);
  EXPECT_FALSE(dataset->has_depth());
  // fr3 intrinsics, detected from the folder name / file headers.
  EXPECT_DOUBLE_EQ(dataset->camera().fx, 535.4);
  EXPECT_DOUBLE_EQ(dataset->camera().fy, 539.2);
  EXPECT_DOUBLE_EQ(dataset->camera().cx, 320.1);
  EXPECT_DOUBLE_EQ(dataset->camera().cy, 247.6);
  EXPECT_FALSE(dataset->camera().has_distortion());
  EXPECT_NEAR(dataset->timestamp(0), 1341847980.722988, 1e-6);
  EXPECT_NEAR(dataset->frame_rate(), 1.0, 0.05);

  // Frame 0 is 67 ms before the first ground-truth pose: 16 of 17 frames match at 20 ms.
  const Trajectory& gt = dataset->ground_truth();
  ASSERT_EQ(gt.size(), 16u);
  EXPECT_FALSE(dataset->load(0).T_world_cam_gt);
  EXPECT_NEAR(gt.front().timestamp, dataset->timestamp(1), 1e-9);

  // Every matched pose is the nearest groundtruth.txt line (within 20 ms).
  const Trajectory lines = read_trajectory(path + "/groundtruth.txt");
  for (std::size_t i = 1; i < dataset->size(); ++i) {
    const LoadedFrame frame = dataset->load(i);
    ASSERT_TRUE(frame.T_world_cam_gt) << i;
    std::size_t nearest = 0;
    for (std::size_t k = 1; k < lines.size(); ++k)
      if (std::abs(lines[k].timestamp - frame.timestamp) <
          std::abs(lines[nearest].timestamp - frame.timestamp))
        nearest = k;
    EXPECT_LE(std::abs(lines[nearest].timestamp - frame.timestamp), 0.02);
    EXPECT_LT(pose_difference(*frame.T_world_cam_gt, lines[nearest].T_world_cam), 1e-12) << i;
  }
  const LoadedFrame frame = dataset->load(3);
  EXPECT_EQ(frame.color.channels(), 3);
  EXPECT_EQ(frame.color.width(), 640);
  EXPECT_EQ(frame.color.height(), 480);

  // Monocular folder: asking for depth says what to do.
  EXPECT_NE(error_of(options_for("tum", path, sdk::SensorType::rgbd)).find("sensor: monocular"),
            std::string::npos);
}

TEST(Tum, ColourIsRgbOrder) {
  const std::string dir = test::make_temp_dir("tum_rgb");
  cv::Mat bgr(4, 4, CV_8UC3, cv::Scalar(10, 20, 200));  // OpenCV order: blue 10, red 200
  cv::imwrite(dir + "/a.png", bgr);
  cv::Mat depth(4, 4, CV_16UC1, cv::Scalar(10000));
  cv::imwrite(dir + "/d.png", depth);
  write_text(dir + "/rgb.txt", "# rgb\n1.0 a.png\n2.0 a.png\n");
  write_text(dir + "/depth.txt", "1.01 d.png\n1.5 d.png\n");
  write_text(dir + "/camera.yaml",
             "camera: {model: pinhole, width: 4, height: 4, fx: 3, fy: 3, cx: 1.5, cy: 1.5, "
             "distortion: [0, 0, 0, 0, 0]}\ndepth_scale: 5000\n");
  const auto mono = open_dataset(options_for("auto", dir));
  ASSERT_EQ(mono->size(), 2u);
  EXPECT_DOUBLE_EQ(mono->camera().fx, 3.0);
  const LoadedFrame frame = mono->load(0);
  EXPECT_EQ(frame.color.at(0, 0, 0), 200);
  EXPECT_EQ(frame.color.at(0, 0, 2), 10);

  // RGB-D keeps only frames with a depth image within 20 ms; 10000 / 5000 = 2 m.
  const auto rgbd = open_dataset(options_for("tum", dir, sdk::SensorType::rgbd));
  ASSERT_EQ(rgbd->size(), 1u);
  EXPECT_FLOAT_EQ(rgbd->load(0).depth.at(2, 2), 2.0f);
  DatasetOptions scaled = options_for("tum", dir, sdk::SensorType::rgbd);
  scaled.depth_scale = 1000.0;
  EXPECT_FLOAT_EQ(open_dataset(scaled)->load(0).depth.at(2, 2), 10.0f);
}

TEST(Euroc, ReadsCameraDistortionAndTimestamps) {
  ORBEEZ_REQUIRE_DATASET(path, "euroc_v101_head");
  const auto dataset = open_dataset(options_for("auto", path));
  ASSERT_EQ(dataset->size(), 40u);
  const sdk::Camera& camera = dataset->camera();
  EXPECT_EQ(camera.model, sdk::CameraModel::pinhole_radtan);
  EXPECT_EQ(camera.width, 752);
  EXPECT_EQ(camera.height, 480);
  EXPECT_DOUBLE_EQ(camera.fx, 458.654);
  EXPECT_DOUBLE_EQ(camera.cy, 248.375);
  EXPECT_DOUBLE_EQ(camera.distortion[0], -0.28340811);
  EXPECT_DOUBLE_EQ(camera.distortion[3], 1.76187114e-05);
  EXPECT_DOUBLE_EQ(camera.distortion[4], 0.0);
  EXPECT_NEAR(dataset->timestamp(0), 1403715273.262142976, 1e-6);
  EXPECT_NEAR(dataset->frame_rate(), 20.0, 0.1);

  const LoadedFrame frame = dataset->load(0);
  EXPECT_EQ(frame.color.channels(), 1);
  EXPECT_EQ(frame.color.width(), 752);

  // Undistortion inverts distortion across the image, corners included.
  for (const Eigen::Vector2d& uv : {Eigen::Vector2d(0, 0), Eigen::Vector2d(751, 479),
                                    Eigen::Vector2d(100, 400), Eigen::Vector2d(367, 248)}) {
    const Eigen::Vector2d xy = camera.pixel_to_normalized(uv);
    const Eigen::Vector2d back = camera.project(Eigen::Vector3d(xy.x(), xy.y(), 1.0));
    EXPECT_LT((back - uv).norm(), 1e-6) << uv.transpose();
  }
  // Strong barrel distortion: the undistorted corner lies further out than the distorted one.
  EXPECT_LT(camera.pixel_to_normalized({0, 0}).x(), (0 - camera.cx) / camera.fx);

  // Ground truth (cam0_groundtruth.txt) starts at the 22nd image (index 21); the camera sits
  // still on the ground.
  const Trajectory& gt = dataset->ground_truth();
  ASSERT_EQ(gt.size(), 19u);
  EXPECT_FALSE(dataset->load(20).T_world_cam_gt);
  ASSERT_TRUE(dataset->load(21).T_world_cam_gt);
  EXPECT_NEAR(gt.front().timestamp, dataset->timestamp(21), 1e-6);
  EXPECT_LT((gt.front().T_world_cam.translation() - gt.back().T_world_cam.translation()).norm(), 0.01);
  EXPECT_NEAR(gt.front().T_world_cam.translation().x(), 0.8687393558, 1e-9);
  // Orientation sanity (the file's quaternion is inverted on load): the camera's y axis (down in
  // the image) points along gravity, world -z in the Vicon frame.
  const Eigen::Vector3d down = gt.front().T_world_cam.rotation_matrix().col(1);
  EXPECT_LT(down.z(), -0.8);
}

TEST(Kitti, ReadsCalibPosesAndRate) {
  ORBEEZ_REQUIRE_DATASET(path, "kitti_odom_snippet_a");
  const auto dataset = open_dataset(options_for("auto", path));
  ASSERT_EQ(dataset->size(), 51u);
  EXPECT_EQ(dataset->name(), "kitti:kitti_odom_snippet_a");
  EXPECT_DOUBLE_EQ(dataset->camera().fx, 707.0912);
  EXPECT_DOUBLE_EQ(dataset->camera().fy, 707.0912);
  EXPECT_DOUBLE_EQ(dataset->camera().cx, 601.8873);
  EXPECT_DOUBLE_EQ(dataset->camera().cy, 183.1104);
  EXPECT_EQ(dataset->camera().width, 1226);
  EXPECT_EQ(dataset->camera().height, 370);
  EXPECT_NEAR(dataset->timestamp(10), 1.0, 1e-12);
  EXPECT_NEAR(dataset->frame_rate(), 10.0, 1e-9);
  ASSERT_EQ(dataset->ground_truth().size(), 51u);
  EXPECT_LT(pose_difference(dataset->ground_truth().front().T_world_cam, sdk::SE3::identity()), 1e-9);
  // The car drives forward (camera z) about 1.2 m per frame at the start.
  EXPECT_NEAR(dataset->ground_truth()[1].T_world_cam.translation().z(), 1.198998, 1e-9);
  const LoadedFrame frame = dataset->load(50);
  EXPECT_EQ(frame.color.channels(), 1);
  EXPECT_EQ(frame.color.width(), 1226);
}

TEST(Nerf, ConvertsBlenderCamerasToOpenCv) {
  ORBEEZ_REQUIRE_DATASET(path, "nerf_synthetic_lego");
  const auto dataset = open_dataset(options_for("auto", path));
  ASSERT_EQ(dataset->size(), 80u);
  const sdk::Camera& camera = dataset->camera();
  EXPECT_EQ(camera.width, 800);
  EXPECT_EQ(camera.height, 800);
  // fx = 0.5 w / tan(camera_angle_x / 2), the published lego focal length.
  EXPECT_NEAR(camera.fx, 1111.111, 1e-3);
  EXPECT_NEAR(camera.cx, 399.5, 1e-12);
  ASSERT_EQ(dataset->ground_truth().size(), 80u);
  for (const StampedPose& pose : dataset->ground_truth()) {
    // Every view looks at the object at the origin, along our +z.
    const Eigen::Vector3d axis = pose.T_world_cam.rotation_matrix() * Eigen::Vector3d::UnitZ();
    const Eigen::Vector3d to_centre = -pose.T_world_cam.translation().normalized();
    EXPECT_GT(axis.dot(to_centre), 0.9);
    // Image "up" (-y in our convention) has a positive world z component: the scene is upright.
    EXPECT_GT((pose.T_world_cam.rotation_matrix() * -Eigen::Vector3d::UnitY()).z(), 0.0);
  }
  // RGBA on white: a corner pixel of a render is background.
  const LoadedFrame frame = dataset->load(0);
  EXPECT_EQ(frame.color.channels(), 3);
  EXPECT_EQ(frame.color.at(0, 0, 0), 255);
  EXPECT_EQ(frame.color.at(0, 0, 1), 255);
}

TEST(Nerf, ReadsInstantNgpIntrinsics) {
  const std::string dir = test::make_temp_dir("nerf_ngp");
  cv::imwrite(dir + "/img0.png", cv::Mat(6, 8, CV_8UC3, cv::Scalar(1, 2, 3)));
  write_text(dir + "/transforms.json",
             R"({"fl_x": 10, "fl_y": 11, "cx": 4, "cy": 3, "w": 8, "h": 6, "k1": 0.1,
                 "frames": [{"file_path": "img0.png",
                             "transform_matrix": [[1,0,0,1],[0,1,0,2],[0,0,1,3],[0,0,0,1]]}]})");
  const auto dataset = open_dataset(options_for("nerf", dir));
  ASSERT_EQ(dataset->size(), 1u);
  EXPECT_DOUBLE_EQ(dataset->camera().fy, 11.0);
  EXPECT_DOUBLE_EQ(dataset->camera().cx, 3.5);
  EXPECT_EQ(dataset->camera().model, sdk::CameraModel::pinhole_radtan);
  const sdk::SE3& pose = dataset->ground_truth().front().T_world_cam;
  EXPECT_LT((pose.translation() - Eigen::Vector3d(1, 2, 3)).norm(), 1e-12);
  // An identity OpenGL camera looks down world -z: ours then has z = -z_world, y = -y_world.
  EXPECT_LT((pose.rotation_matrix() - Eigen::Vector3d(1, -1, -1).asDiagonal().toDenseMatrix()).norm(), 1e-12);
}

TEST(Replica, ReadsNiceSlamLayout) {
  const std::string dir = test::make_temp_dir("replica");
  std::filesystem::create_directories(dir + "/room0/results");
  const std::string scene = dir + "/room0";
  for (int i = 0; i < 3; ++i) {
    char name[64];
    std::snprintf(name, sizeof(name), "/results/frame%06d.jpg", i);
    cv::imwrite(scene + name, cv::Mat(4, 6, CV_8UC3, cv::Scalar(50, 60, 70)));
    std::snprintf(name, sizeof(name), "/results/depth%06d.png", i);
    cv::imwrite(scene + name, cv::Mat(4, 6, CV_16UC1, cv::Scalar(13107)));  // 2 m
  }
  write_text(scene + "/traj.txt",
             "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n1 0 0 0.5 0 1 0 0 0 0 1 0 0 0 0 1\n1 0 0 1 0 1 0 0 0 0 1 0 0 "
             "0 0 1\n");
  write_text(dir + "/cam_params.json",
             R"({"camera": {"w": 6, "h": 4, "fx": 3.0, "fy": 3.0, "cx": 2.5, "cy": 1.5, "scale": 6553.5}})");
  const auto dataset = open_dataset(options_for("auto", scene, sdk::SensorType::rgbd));
  ASSERT_EQ(dataset->size(), 3u);
  EXPECT_EQ(dataset->name(), "replica:room0");
  EXPECT_DOUBLE_EQ(dataset->camera().cx, 2.5);
  EXPECT_NEAR(dataset->load(2).depth.at(1, 1), 2.0f, 1e-6);
  EXPECT_NEAR(dataset->ground_truth()[2].T_world_cam.translation().x(), 1.0, 1e-12);
}

TEST(Scannet, ReadsExportAndResizesColourToDepth) {
  const std::string dir = test::make_temp_dir("scannet");
  for (const char* sub : {"color", "depth", "pose", "intrinsic"})
    std::filesystem::create_directories(dir + "/" + sub);
  for (int i : {0, 1, 10}) {
    cv::imwrite(dir + "/color/" + std::to_string(i) + ".jpg", cv::Mat(8, 12, CV_8UC3, cv::Scalar(9, 9, 9)));
    cv::imwrite(dir + "/depth/" + std::to_string(i) + ".png", cv::Mat(4, 6, CV_16UC1, cv::Scalar(1500)));
  }
  write_text(dir + "/pose/0.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n");
  write_text(dir + "/pose/1.txt",
             "-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf\n-inf -inf -inf -inf\n");
  write_text(dir + "/pose/10.txt", "1 0 0 2\n0 1 0 0\n0 0 1 0\n0 0 0 1\n");
  write_text(dir + "/intrinsic/intrinsic_color.txt", "10 0 5.5 0\n0 10 3.5 0\n0 0 1 0\n0 0 0 1\n");
  write_text(dir + "/intrinsic/intrinsic_depth.txt", "5 0 2.5 0\n0 5 1.5 0\n0 0 1 0\n0 0 0 1\n");

  const auto rgbd = open_dataset(options_for("auto", dir, sdk::SensorType::rgbd));
  ASSERT_EQ(rgbd->size(), 3u);
  EXPECT_EQ(rgbd->camera().width, 6);
  EXPECT_DOUBLE_EQ(rgbd->camera().fx, 5.0);
  EXPECT_EQ(rgbd->ground_truth().size(), 2u);  // the lost (inf) pose is left out
  const LoadedFrame frame = rgbd->load(2);
  EXPECT_EQ(frame.index, 2u);
  EXPECT_NEAR(frame.timestamp, 10.0 / 30.0, 1e-12);
  EXPECT_EQ(frame.color.width(), 6);
  EXPECT_FLOAT_EQ(frame.depth.at(0, 0), 1.5f);

  const auto mono = open_dataset(options_for("scannet", dir));
  EXPECT_EQ(mono->camera().width, 12);
  EXPECT_DOUBLE_EQ(mono->camera().fx, 10.0);
}

TEST(DatasetErrors, MissingFolderUnknownFormatAndUndetectable) {
  const std::string missing = test::make_temp_dir("missing") + "/nope";
  std::string message = error_of(options_for("tum", missing));
  EXPECT_NE(message.find(missing), std::string::npos) << message;
  EXPECT_NE(message.find("does not exist"), std::string::npos) << message;

  message = error_of(options_for("tumm", missing));
  EXPECT_NE(message.find("unknown dataset format 'tumm'"), std::string::npos) << message;
  EXPECT_NE(message.find("7scenes"), std::string::npos) << message;

  const std::string empty = test::make_temp_dir("empty");
  message = error_of(options_for("auto", empty));
  EXPECT_NE(message.find("cannot detect"), std::string::npos) << message;
}

TEST(DatasetErrors, EmptyRgbListAndUnknownTumCamera) {
  const std::string dir = test::make_temp_dir("tum_empty");
  write_text(dir + "/rgb.txt", "# color images\n# timestamp filename\n");
  std::string message = error_of(options_for("tum", dir));
  EXPECT_NE(message.find(dir + "/rgb.txt"), std::string::npos) << message;
  EXPECT_NE(message.find("no images"), std::string::npos) << message;

  write_text(dir + "/rgb.txt", "1.0 rgb/1.png\n");
  message = error_of(options_for("tum", dir));
  EXPECT_NE(message.find("dataset.camera"), std::string::npos) << message;

  write_text(dir + "/rgb.txt", "1.0 rgb/1.png\nbad line\n");
  message = error_of(options_for("tum", dir));
  EXPECT_NE(message.find("line 2"), std::string::npos) << message;
}

// A PNG or JPEG cut short (a copy that stopped half way) is refused by name: libjpeg would decode
// a cut JPEG into a partly grey frame with a warning only, and libpng prints its own line first.
TEST(DatasetErrors, TruncatedPngAndJpegAreRefusedAndWholeOnesLoad) {
  const std::string dir = test::make_temp_dir("tum_truncated");
  cv::Mat image(48, 64, CV_8UC3);
  cv::randu(image, cv::Scalar::all(0), cv::Scalar::all(255));
  const auto encoded = [&](const std::string& ext) {
    std::vector<unsigned char> bytes;
    EXPECT_TRUE(cv::imencode(ext, image, bytes));
    return std::string(bytes.begin(), bytes.end());
  };
  const std::string png = encoded(".png"), jpg = encoded(".jpg");
  write_text(dir + "/whole.png", png);
  write_text(dir + "/whole.jpg", jpg);
  write_text(dir + "/padded.jpg", jpg + std::string(16, '\0'));  // padding after the end marker
  write_text(dir + "/cut.png", png.substr(0, png.size() * 2 / 3));
  write_text(dir + "/cut.jpg", jpg.substr(0, jpg.size() * 2 / 3));
  write_text(dir + "/rgb.txt", "1.0 whole.png\n2.0 whole.jpg\n3.0 padded.jpg\n4.0 cut.png\n5.0 cut.jpg\n");
  DatasetOptions options = options_for("tum", dir);
  sdk::Camera camera;
  camera.width = 64, camera.height = 48, camera.fx = camera.fy = 50, camera.cx = 32, camera.cy = 24;
  options.camera = camera;
  const auto dataset = open_dataset(options);
  ASSERT_EQ(dataset->size(), 5u);
  for (std::size_t i = 0; i < 3; ++i) EXPECT_EQ(dataset->load(i).color.width(), 64) << i;
  for (const auto& [index, name] : {std::pair<std::size_t, std::string>{3, "cut.png"}, {4, "cut.jpg"}}) {
    try {
      dataset->load(index);
      ADD_FAILURE() << name << " loaded";
    } catch (const DatasetError& e) {
      EXPECT_NE(std::string(e.what()).find(dir + "/" + name + "' is truncated"), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("copy the file again"), std::string::npos) << e.what();
    }
  }
}

TEST(DatasetErrors, CorruptAndMissingImagesNameTheFile) {
  const std::string dir = test::make_temp_dir("tum_corrupt");
  write_text(dir + "/bad.png", "this is not a png at all");
  write_text(dir + "/rgb.txt", "1.0 bad.png\n2.0 gone.png\n");
  DatasetOptions options = options_for("tum", dir);
  sdk::Camera camera;
  camera.width = 4, camera.height = 4, camera.fx = camera.fy = 3, camera.cx = camera.cy = 1.5;
  options.camera = camera;
  const auto dataset = open_dataset(options);
  ASSERT_EQ(dataset->size(), 2u);
  try {
    dataset->load(0);
    ADD_FAILURE() << "corrupt image loaded";
  } catch (const DatasetError& e) {
    EXPECT_NE(std::string(e.what()).find(dir + "/bad.png"), std::string::npos) << e.what();
  }
  try {
    dataset->load(1);
    ADD_FAILURE() << "missing image loaded";
  } catch (const DatasetError& e) {
    EXPECT_NE(std::string(e.what()).find(dir + "/gone.png' does not exist"), std::string::npos) << e.what();
  }

  // A camera of the wrong size is reported with the fix.
  cv::imwrite(dir + "/good.png", cv::Mat(5, 7, CV_8UC3, cv::Scalar(0, 0, 0)));
  write_text(dir + "/rgb.txt", "1.0 good.png\n");
  try {
    open_dataset(options)->load(0);
    ADD_FAILURE() << "size mismatch not reported";
  } catch (const DatasetError& e) {
    EXPECT_NE(std::string(e.what()).find("7x5"), std::string::npos) << e.what();
  }
}

TEST(Tum, CameraFromListHeaderWhenFolderNameDoesNotSay) {
  const std::string dir = test::make_temp_dir("sequence");
  write_text(dir + "/rgb.txt", "# color images\n# file: 'rgbd_dataset_freiburg1_xyz.bag'\n1.0 a.png\n");
  const auto dataset = open_dataset(options_for("tum", dir));
  const sdk::Camera& camera = dataset->camera();
  EXPECT_DOUBLE_EQ(camera.fx, 517.3);
  EXPECT_DOUBLE_EQ(camera.cy, 255.3);
  EXPECT_EQ(camera.model, sdk::CameraModel::pinhole_radtan);
  EXPECT_DOUBLE_EQ(camera.distortion[4], 1.1633);
  EXPECT_TRUE(dataset->ground_truth().empty());

  write_text(dir + "/rgb.txt", "# file: 'rgbd_dataset_freiburg2_desk.bag'\n1.0 a.png\n");
  EXPECT_DOUBLE_EQ(open_dataset(options_for("tum", dir))->camera().fx, 520.9);
}

sdk::Camera pinhole(int width, int height, double f, double cx, double cy) {
  sdk::Camera c;
  c.width = width, c.height = height, c.fx = c.fy = f, c.cx = cx, c.cy = cy;
  return c;
}

// Depth of a scene (the plane z = plane_z of the depth camera, with a box at box_z in front of it
// over depth pixels x in [box_x0, box_x1)) as the depth camera sees it.
sdk::DepthImage plane_with_box(const sdk::Camera& camera, float plane_z, float box_z, int box_x0, int box_x1) {
  sdk::DepthImage depth(camera.width, camera.height, 1, plane_z);
  for (int y = 0; y < camera.height; ++y)
    for (int x = box_x0; x < box_x1; ++x) depth.at(x, y) = box_z;
  return depth;
}

TEST(RegisterDepth, PlaneLandsAtTheColourPixelsItProjectsTo) {
  // Kinect-like: depth f 585, colour f 530 (wider), colour camera 2.5 cm to the depth camera's
  // right (a depth point has x 2.5 cm smaller in the colour frame).
  const sdk::Camera depth_camera = pinhole(640, 480, 585, 320, 240);
  const sdk::Camera color_camera = pinhole(640, 480, 530, 320, 240);
  const sdk::SE3 T_color_depth(Eigen::Quaterniond::Identity(), Eigen::Vector3d(-0.025, 0, 0));
  const sdk::DepthImage out =
      register_depth(plane_with_box(depth_camera, 2.0f, 2.0f, 0, 0), depth_camera, T_color_depth, color_camera);
  ASSERT_EQ(out.width(), 640);
  ASSERT_EQ(out.height(), 480);
  int inside = 0, outside = 0;
  for (int v = 0; v < 480; ++v) {
    for (int u = 0; u < 640; ++u) {
      // The colour ray of (u, v) meets the plane at X_c; in the depth camera X_d = X_c + 2.5 cm x.
      const double x_c = 2.0 * (u - 320) / 530.0, y_c = 2.0 * (v - 240) / 530.0;
      const double u_d = 585.0 * (x_c + 0.025) / 2.0 + 320, v_d = 585.0 * y_c / 2.0 + 240;
      const float d = out.at(u, v);
      if (u_d > 0.5 && u_d < 638.5 && v_d > 0.5 && v_d < 478.5) {
        ASSERT_FLOAT_EQ(d, 2.0f) << "colour pixel " << u << "," << v << " should see the plane";
        ++inside;
      } else if (u_d < -1.0 || u_d > 640.0 || v_d < -1.0 || v_d > 480.0) {
        ASSERT_EQ(d, 0.0f) << "colour pixel " << u << "," << v << " is outside the depth camera's view";
        ++outside;
      }
    }
  }
  // The colour camera is wider: a border of its image has no depth.
  EXPECT_GT(inside, 640 * 480 * 3 / 4);
  EXPECT_GT(outside, 640 * 20);
}

TEST(RegisterDepth, NearestSurfaceWinsAndALongerColourFocalLeavesNoHoles) {
  const sdk::Camera depth_camera = pinhole(160, 120, 140, 80, 60);
  const sdk::Camera color_camera = pinhole(160, 120, 200, 80, 60);  // narrower: upsampling
  // The colour camera sits 5 cm to the depth camera's left (X_c = X_d + 5 cm x).
  const sdk::SE3 T_color_depth(Eigen::Quaterniond::Identity(), Eigen::Vector3d(0.05, 0, 0));
  // A wall at 3 m alone: every colour pixel inside the depth camera's view gets it, no holes.
  const sdk::DepthImage wall =
      register_depth(plane_with_box(depth_camera, 3.0f, 3.0f, 0, 0), depth_camera, T_color_depth, color_camera);
  for (int v = 2; v < 118; ++v)
    for (int u = 2; u < 158; ++u) ASSERT_EQ(wall.at(u, v), 3.0f) << "hole at " << u << "," << v;

  // A box at 1 m over depth columns [70, 90) (x_d in [x0, x1] at 1 m) in front of the wall.
  const double x0 = (69.5 - 80) / 140.0, x1 = (89.5 - 80) / 140.0, margin = 1.5 / 140.0;
  const sdk::DepthImage out = register_depth(plane_with_box(depth_camera, 3.0f, 1.0f, 70, 90), depth_camera,
                                             T_color_depth, color_camera);
  int box = 0, occluded_wall = 0, shadow = 0;
  for (int v = 2; v < 118; ++v) {
    for (int u = 2; u < 158; ++u) {
      const float d = out.at(u, v);
      const double x_c1 = (u - 80) / 200.0;  // the colour ray's x at z = 1 m (colour frame)
      const double box_x = x_c1 - 0.05;      // ... in the depth frame, where the box is
      if (box_x > x0 + margin && box_x < x1 - margin) {
        // The box, also where the depth camera saw the wall beside it that the colour camera
        // sees behind the box: the nearest surface wins.
        ASSERT_EQ(d, 1.0f) << u << "," << v;
        ++box;
        const double wall_x = 3.0 * x_c1 - 0.05;  // the wall point behind, depth frame
        if (wall_x / 3.0 > x1 + margin) ++occluded_wall;
      } else if (box_x < x0 - margin || box_x > x1 + margin) {
        // The colour ray passes the box and meets the wall at 3 x_c1 (depth frame x - 5 cm).
        const double wall_x = 3.0 * x_c1 - 0.05;
        const bool depth_sees_it = wall_x / 3.0 < x0 - margin || wall_x / 3.0 > x1 + margin;
        const bool depth_hidden = wall_x / 3.0 > x0 + margin && wall_x / 3.0 < x1 - margin;
        if (depth_sees_it) {
          ASSERT_EQ(d, 3.0f) << u << "," << v;
        }
        if (depth_hidden) {
          ASSERT_EQ(d, 0.0f) << "the box's shadow has no depth, at " << u << "," << v;
          ++shadow;
        }
      }
    }
  }
  EXPECT_GT(box, 116 * 20);
  EXPECT_GE(occluded_wall, 116 * 2);  // the z-buffer case was exercised (2 columns away from the margins)
  EXPECT_GE(shadow, 116 * 2);
  EXPECT_THROW(register_depth(sdk::DepthImage(10, 10, 1, 1.0f), depth_camera, T_color_depth, color_camera),
               std::invalid_argument);
}

// Files missing from a copy of a sequence: a depth map is an error for an RGB-D run (naming the
// file and the way out), not for a monocular one; a pose or a colour image missing only warns
// (the frame leaves the ground truth, or the sequence).
TEST(SevenScenes, MissingFilesOfACopiedSequenceAreNamed) {
  const std::string dir = test::make_temp_dir("7scenes_missing");
  for (int i : {0, 1, 2, 4}) {  // frame 3 has no colour image
    char number[16];
    std::snprintf(number, sizeof(number), "%06d", i);
    const std::string stem = dir + "/frame-" + number;
    cv::imwrite(stem + ".color.png", cv::Mat(48, 64, CV_8UC3, cv::Scalar(10, 20, 30)));
    if (i != 1) cv::imwrite(stem + ".depth.png", cv::Mat(48, 64, CV_16UC1, cv::Scalar(2000)));
    if (i != 2) write_text(stem + ".pose.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n");
  }
  try {
    open_dataset(options_for("7scenes", dir, sdk::SensorType::rgbd));
    ADD_FAILURE() << "an RGB-D sequence with a depth map missing opened";
  } catch (const DatasetError& e) {
    const std::string message = e.what();
    EXPECT_NE(message.find("frame-000001.depth.png' is missing"), std::string::npos) << message;
    EXPECT_NE(message.find("dataset.sensor: mono"), std::string::npos) << message;
  }
  const auto mono = open_dataset(options_for("7scenes", dir, sdk::SensorType::monocular));
  EXPECT_EQ(mono->size(), 4u);
  EXPECT_EQ(mono->ground_truth().size(), 3u);  // frame 2 has no pose
  // Timestamps keep the frame numbers across the gap.
  EXPECT_NEAR(mono->timestamp(3), 4.0 / 30.0, 1e-12);
}

TEST(SevenScenes, RegistersDepthIntoTheColourCameraAndMovesTheGroundTruth) {
  const std::string dir = test::make_temp_dir("7scenes_register");
  cv::imwrite(dir + "/frame-000000.color.png", cv::Mat(48, 64, CV_8UC3, cv::Scalar(10, 20, 30)));
  cv::imwrite(dir + "/frame-000000.depth.png", cv::Mat(48, 64, CV_16UC1, cv::Scalar(2000)));
  write_text(dir + "/frame-000000.pose.txt", "1 0 0 1\n0 1 0 2\n0 0 1 3\n0 0 0 1\n");
  DatasetOptions options = options_for("7scenes", dir, sdk::SensorType::rgbd);
  options.camera = pinhole(64, 48, 50, 32, 24);
  options.depth_camera = pinhole(64, 48, 60, 32, 24);
  options.T_color_depth = sdk::SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(-0.02, 0, 0));
  const auto dataset = open_dataset(options);
  EXPECT_DOUBLE_EQ(dataset->camera().fx, 50.0);
  const LoadedFrame frame = dataset->load(0);
  EXPECT_FLOAT_EQ(frame.depth.at(32, 24), 2.0f);  // the centre sees the 2 m plane
  EXPECT_EQ(frame.depth.at(0, 24), 0.0f);         // the wider colour view's border has no depth
  // The colour camera sits 2 cm along the depth camera's x: T_world_color = T_world_depth T_depth_color.
  ASSERT_EQ(dataset->ground_truth().size(), 1u);
  EXPECT_NEAR(dataset->ground_truth()[0].T_world_cam.translation().x(), 1.02, 1e-12);
  EXPECT_NEAR(frame.T_world_cam_gt->translation().x(), 1.02, 1e-12);

  // A depth camera of another size than the depth images: the load names the key to fix.
  options.depth_camera = pinhole(32, 24, 60, 16, 12);
  const auto mis_sized = open_dataset(options);
  std::string message;
  try {
    mis_sized->load(0);
  } catch (const DatasetError& e) {
    message = e.what();
  }
  EXPECT_NE(message.find("fix dataset.depth_camera"), std::string::npos) << message;
}

TEST(Euroc, BodyGroundTruthMovedToTheCameraWithTbs) {
  const std::string dir = test::make_temp_dir("euroc_body");
  const std::string mav0 = dir + "/mav0";
  std::filesystem::create_directories(mav0 + "/cam0/data");
  std::filesystem::create_directories(mav0 + "/state_groundtruth_estimate0");
  cv::imwrite(mav0 + "/cam0/data/1000000000.png", cv::Mat(4, 6, CV_8UC1, cv::Scalar(7)));
  cv::imwrite(mav0 + "/cam0/data/1050000000.png", cv::Mat(4, 6, CV_8UC1, cv::Scalar(7)));
  write_text(mav0 + "/cam0/data.csv",
             "#timestamp [ns],filename\n1000000000,1000000000.png\n1050000000,1050000000.png\n");
  // Camera 10 cm along body x, rotated 90 degrees about body z.
  write_text(mav0 + "/cam0/sensor.yaml",
             "%YAML:1.0\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n"
             "  data: [0, -1, 0, 0.1,\n         1, 0, 0, 0,\n         0, 0, 1, 0,\n         0, 0, 0, 1]\n"
             "rate_hz: 20\nresolution: [6, 4]\ncamera_model: pinhole\nintrinsics: [5, 5, 2.5, 1.5]\n"
             "distortion_model: radial-tangential\ndistortion_coefficients: [0.1, 0, 0, 0]\n");
  // Body at (1, 2, 3), rotated 90 degrees about world z (w x y z = c 0 0 s); 200 Hz like EuRoC.
  const double h = std::sqrt(0.5);
  std::string gt =
      "#timestamp,p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []\n";
  for (long t = 990000000; t <= 1060000000; t += 5000000)
    gt += std::to_string(t) + ",1,2,3," + std::to_string(h) + ",0,0," + std::to_string(h) + ",0,0,0\n";
  write_text(mav0 + "/state_groundtruth_estimate0/data.csv", gt);
  const auto dataset = open_dataset(options_for("euroc", dir));
  ASSERT_EQ(dataset->size(), 2u);
  EXPECT_DOUBLE_EQ(dataset->timestamp(1), 1.05);
  ASSERT_EQ(dataset->ground_truth().size(), 2u);
  const sdk::SE3& pose = dataset->ground_truth()[0].T_world_cam;
  // Camera centre = body position + R_world_body * (0.1, 0, 0) = (1, 2.1, 3).
  EXPECT_LT((pose.translation() - Eigen::Vector3d(1, 2.1, 3)).norm(), 1e-6);
  // Camera x = R_wb * R_bc * x = R_wb * body y = world -x.
  EXPECT_LT((pose.rotation_matrix().col(0) - Eigen::Vector3d(-1, 0, 0)).norm(), 1e-6);

  // Pointing at mav0 itself works too.
  EXPECT_EQ(open_dataset(options_for("euroc", mav0))->size(), 2u);
}

TEST(OpenDataset, SyntheticFormatDispatchesToTheGenerator) {
  DatasetOptions options = options_for("synthetic", "");
  options.synthetic.frames = 3;
  options.synthetic.width = 32;
  options.synthetic.height = 24;
  const auto dataset = open_dataset(options);
  ASSERT_EQ(dataset->size(), 3u);
  EXPECT_EQ(dataset->camera().width, 32);
}

TEST(OpenDataset, SyntheticSequenceWrittenAsTumReadsBackTheSame) {
  SyntheticOptions synthetic;
  synthetic.frames = 3;
  synthetic.width = 40;
  synthetic.height = 30;
  const std::string dir = test::make_temp_dir("synthetic_tum");
  write_synthetic_sequence(synthetic, dir);
  DatasetOptions generated = options_for("synthetic", "", sdk::SensorType::rgbd);
  generated.synthetic = synthetic;
  const auto original = open_dataset(generated);
  const auto reread = open_dataset(options_for("auto", dir, sdk::SensorType::rgbd));
  ASSERT_EQ(reread->size(), 3u);
  EXPECT_EQ(reread->camera().width, 40);
  EXPECT_NEAR(reread->camera().fx, original->camera().fx, 1e-6);
  ASSERT_EQ(reread->ground_truth().size(), 3u);
  for (std::size_t i = 0; i < 3; ++i) {
    EXPECT_NEAR(reread->timestamp(i), original->timestamp(i), 1e-6);
    const LoadedFrame a = original->load(i), b = reread->load(i);
    ASSERT_TRUE(a.T_world_cam_gt && b.T_world_cam_gt);
    EXPECT_LT(pose_difference(*a.T_world_cam_gt, *b.T_world_cam_gt), 1e-5);
    ASSERT_EQ(b.depth.size(), a.depth.size());
    for (std::size_t k = 0; k < a.depth.size(); ++k) ASSERT_NEAR(b.depth.data()[k], a.depth.data()[k], 1e-3);
    ASSERT_EQ(b.color.size(), a.color.size());
    EXPECT_EQ(b.color.at(5, 5, 0), a.color.at(5, 5, 0));
  }
}

TEST(DatasetFormats, ListsEverySupportedFormat) {
  const auto formats = dataset_formats();
  for (const char* f : {"tum", "7scenes", "euroc", "kitti", "nerf", "synthetic", "auto"}) {
    EXPECT_NE(std::find(formats.begin(), formats.end(), f), formats.end()) << f;
  }
}

}  // namespace
}  // namespace orbeez
