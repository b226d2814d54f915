// TumSequenceWriter (orbeez/framework/tum_writer.h): what it writes must read back through the TUM
// reader as the same frames - colour, metric depth to the format's 0.2 mm, poses, camera - and the
// depth rule, the time order and the folder's completion marker are as documented.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <limits>
#include <stdexcept>

#include <opencv2/core.hpp>

#include "orbeez/framework/dataset.h"
#include "orbeez/framework/io.h"
#include "orbeez/framework/tum_writer.h"
#include "dataset_options.h"
#include "test_support.h"

namespace orbeez {
namespace {
namespace fs = std::filesystem;

TEST(TumSequenceWriter, DepthRuleZeroesWhatTheFormatCannotHold) {
  sdk::DepthImage depth(7, 1, 1);
  const float values[7] = {1.0f, 1.00012f, 0.0f, -0.5f, std::numeric_limits<float>::quiet_NaN(),
                           std::numeric_limits<float>::infinity(), 13.2f};
  for (int x = 0; x < 7; ++x) depth.at(x, 0) = values[x];
  const cv::Mat u16 = TumSequenceWriter::depth_to_u16(depth.view());
  ASSERT_EQ(u16.type(), CV_16UC1);
  EXPECT_EQ(u16.at<std::uint16_t>(0, 0), 5000);
  EXPECT_EQ(u16.at<std::uint16_t>(0, 1), 5001);  // 1.00012 m -> 5000.6 -> nearest unit
  for (int x = 2; x < 7; ++x) EXPECT_EQ(u16.at<std::uint16_t>(0, x), 0) << "pixel " << x;  // 13.2 m > 13.107 m
  sdk::DepthImage edge(1, 1, 1);
  edge.at(0, 0) = 65535.0f / 5000.0f;
  EXPECT_EQ(TumSequenceWriter::depth_to_u16(edge.view()).at<std::uint16_t>(0, 0), 65535);
}

TEST(TumSequenceWriter, WrittenFramesReadBackThroughTheTumReader) {
  const std::string dir = test::make_temp_dir("tum-writer") + "/seq";
  sdk::Camera camera;
  camera.model = sdk::CameraModel::pinhole_radtan;
  camera.width = 16;
  camera.height = 12;
  camera.fx = 20.5;
  camera.fy = 21.25;
  camera.cx = 7.5;
  camera.cy = 5.75;
  camera.distortion = {0.01, -0.002, 0.0003, 0.0, 0.0001};
  TumSequenceWriter writer(dir, "a test sequence", "choose another folder");
  std::vector<sdk::SE3> poses;
  for (int i = 0; i < 3; ++i) {
    cv::Mat bgr(camera.height, camera.width, CV_8UC3);
    sdk::DepthImage depth(camera.width, camera.height, 1);
    for (int y = 0; y < camera.height; ++y) {
      for (int x = 0; x < camera.width; ++x) {
        bgr.at<cv::Vec3b>(y, x) = cv::Vec3b(static_cast<uchar>(10 * x), static_cast<uchar>(20 * y),
                                            static_cast<uchar>(50 * i));
        depth.at(x, y) = (x + y) % 5 == 0 ? 0.0f : 0.5f + 0.137f * x + 0.05f * y + 0.3f * i;
      }
    }
    poses.emplace_back(Eigen::Quaterniond(Eigen::AngleAxisd(0.1 * i, Eigen::Vector3d(0.3, 1, 0.2).normalized())),
                       Eigen::Vector3d(0.1 * i, -0.2, 0.05 * i * i));
    writer.add(100.0 + i / 30.0, bgr, depth.view(), poses.back());
  }
  // Not a dataset until finish(): no rgb.txt yet.
  EXPECT_FALSE(fs::exists(dir + "/rgb.txt"));
  writer.finish(camera, "written by a test");
  EXPECT_EQ(writer.frames(), 3u);

  const std::unique_ptr<Dataset> dataset = open_dataset(test::rgbd_folder(dir));
  ASSERT_EQ(dataset->size(), 3u);
  const sdk::Camera& read = dataset->camera();
  EXPECT_EQ(read.model, sdk::CameraModel::pinhole_radtan);
  EXPECT_EQ(read.width, 16);
  EXPECT_EQ(read.height, 12);
  EXPECT_DOUBLE_EQ(read.fy, 21.25);
  EXPECT_DOUBLE_EQ(read.cy, 5.75);
  for (int k = 0; k < 5; ++k) EXPECT_DOUBLE_EQ(read.distortion[k], camera.distortion[k]);
  for (int i = 0; i < 3; ++i) {
    SCOPED_TRACE("frame " + std::to_string(i));
    const LoadedFrame frame = dataset->load(static_cast<std::size_t>(i));
    EXPECT_NEAR(frame.timestamp, 100.0 + i / 30.0, 1e-6);
    ASSERT_TRUE(frame.T_world_cam_gt.has_value());
    EXPECT_LT((frame.T_world_cam_gt->translation() - poses[i].translation()).norm(), 1e-8);
    EXPECT_LT(frame.T_world_cam_gt->rotation().angularDistance(poses[i].rotation()), 1e-7);
    ASSERT_EQ(frame.color.width(), 16);
    // RGB order in the SDK image: red = the Mat's third channel.
    EXPECT_EQ(frame.color.at(5, 3, 0), 50 * i);
    EXPECT_EQ(frame.color.at(5, 3, 1), 60);
    EXPECT_EQ(frame.color.at(5, 3, 2), 50);
    for (int y = 0; y < 12; ++y) {
      for (int x = 0; x < 16; ++x) {
        const float expected = (x + y) % 5 == 0 ? 0.0f : 0.5f + 0.137f * x + 0.05f * y + 0.3f * i;
        ASSERT_NEAR(frame.depth.at(x, y), expected, 1e-4f) << x << "," << y;  // 1 / 5000 m, rounded
      }
    }
  }
}

TEST(TumSequenceWriter, RefusesFramesOutOfOrderOrOfAnotherSize) {
  const std::string dir = test::make_temp_dir("tum-writer-bad") + "/seq";
  TumSequenceWriter writer(dir, "a test sequence", "choose another folder");
  const cv::Mat bgr = cv::Mat::zeros(4, 6, CV_8UC3);
  sdk::DepthImage depth(6, 4, 1, 1.0f);
  writer.add(1.0, bgr, depth.view(), sdk::SE3());
  const auto message_of = [&](double t, const sdk::DepthView& d) {
    try {
      writer.add(t, bgr, d, sdk::SE3());
    } catch (const std::invalid_argument& e) {
      return std::string(e.what());
    }
    return std::string("no exception");
  };
  EXPECT_NE(message_of(1.0, depth.view()).find("strictly increasing"), std::string::npos);
  EXPECT_NE(message_of(0.5, depth.view()).find("strictly increasing"), std::string::npos);
  EXPECT_NE(message_of(1.0000001, depth.view()).find("strictly increasing"), std::string::npos);  // same file name
  EXPECT_NE(message_of(std::numeric_limits<double>::quiet_NaN(), depth.view()).find("strictly increasing"),
            std::string::npos);
  sdk::DepthImage small(3, 2, 1, 1.0f);
  EXPECT_NE(message_of(2.0, small.view()).find("not the colour image's size"), std::string::npos);
  EXPECT_EQ(writer.frames(), 1u);
  // An empty depth is an all-zero map.
  writer.add(3.0, bgr, sdk::DepthView{}, sdk::SE3());
  EXPECT_EQ(writer.frames(), 2u);
  EXPECT_TRUE(fs::is_regular_file(dir + "/depth/3.000000.png"));
}

TEST(TumSequenceWriter, UnwritableFolderIsOneLineNamingItAndTheFix) {
  const std::string base = test::make_temp_dir("tum-writer-unwritable");
  write_text_atomic(base + "/file", "x");
  try {
    TumSequenceWriter writer(base + "/file/seq", "the renders", "choose another with --out");
    FAIL() << "expected an exception";
  } catch (const std::runtime_error& e) {
    const std::string message = e.what();
    EXPECT_NE(message.find("cannot write the renders to '" + base + "/file/seq'"), std::string::npos) << message;
    EXPECT_NE(message.find("choose another with --out"), std::string::npos) << message;
    EXPECT_EQ(message.find('\n'), std::string::npos) << message;
  }
}

}  // namespace
}  // namespace orbeez
