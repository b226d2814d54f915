#include "orbeez/framework/trajectory.h"

#include <fstream>
#include <stdexcept>
#include <string>

#include <gtest/gtest.h>

#include "test_support.h"

namespace orbeez {
namespace {

void write_text(const std::string& path, const std::string& text) {
  std::ofstream out(path);
  out << text;
}

std::string error_of(const std::string& path) {
  try {
    read_trajectory(path);
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "";
}

TEST(Trajectory, TumRoundTrip) {
  const std::string dir = test::make_temp_dir("trajectory");
  Trajectory original;
  for (int i = 0; i < 5; ++i) {
    const Eigen::Quaterniond q(Eigen::AngleAxisd(0.3 * i, Eigen::Vector3d(1, 2, 3).normalized()));
    original.push_back({1305031098.6659 + 0.033 * i, sdk::SE3(q, Eigen::Vector3d(0.1 * i, -2.0, 3.5 + i))});
  }
  const std::string path = dir + "/traj.txt";
  write_trajectory_tum(path, original);
  const Trajectory loaded = read_trajectory(path);
  ASSERT_EQ(loaded.size(), original.size());
  for (std::size_t i = 0; i < loaded.size(); ++i) {
    EXPECT_NEAR(loaded[i].timestamp, original[i].timestamp, 1e-6);
    EXPECT_LT((loaded[i].T_world_cam.translation() - original[i].T_world_cam.translation()).norm(), 1e-8);
    EXPECT_LT(loaded[i].T_world_cam.rotation().angularDistance(original[i].T_world_cam.rotation()), 1e-7);
  }
  // Explicit format gives the same result as detection.
  EXPECT_EQ(read_trajectory(path, TrajectoryFormat::tum).size(), original.size());
}

TEST(Trajectory, ReadsEurocCsvWithNanosecondsAndWxyz) {
  const std::string dir = test::make_temp_dir("trajectory");
  const std::string path = dir + "/gt.csv";
  write_text(
      path,
      "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []\n"
      "1403715524907143168,0.5,2.0,0.9,0.0,1.0,0.0,0.0,9,9,9\n"
      "1403715524912143104,0.6,2.1,1.0,1.0,0.0,0.0,0.0,9,9,9\n");
  const Trajectory t = read_trajectory(path);
  ASSERT_EQ(t.size(), 2u);
  EXPECT_NEAR(t[0].timestamp, 1403715524.907143168, 1e-6);
  EXPECT_NEAR(t[1].timestamp - t[0].timestamp, 0.005, 1e-6);
  EXPECT_NEAR(t[0].T_world_cam.translation().z(), 0.9, 1e-12);
  // w x y z = 0 1 0 0: 180 degrees about x.
  EXPECT_NEAR(std::abs(t[0].T_world_cam.rotation().x()), 1.0, 1e-12);
  EXPECT_NEAR(t[1].T_world_cam.rotation().w(), 1.0, 1e-12);
}

TEST(Trajectory, ReadsKittiWithRateOrTimes) {
  const std::string dir = test::make_temp_dir("trajectory");
  const std::string path = dir + "/poses.txt";
  write_text(path,
             "1 0 0 0 0 1 0 0 0 0 1 0\n"
             "0 -1 0 1.5 1 0 0 2.5 0 0 1 3.5\n");
  const Trajectory t = read_trajectory(path);
  ASSERT_EQ(t.size(), 2u);
  EXPECT_DOUBLE_EQ(t[1].timestamp, 0.1);
  EXPECT_LT((t[1].T_world_cam.translation() - Eigen::Vector3d(1.5, 2.5, 3.5)).norm(), 1e-12);
  EXPECT_NEAR(t[1].T_world_cam.rotation_matrix()(1, 0), 1.0, 1e-12);
  const std::vector<double> times{4.0, 4.25};
  EXPECT_DOUBLE_EQ(read_trajectory(path, TrajectoryFormat::kitti, &times)[1].timestamp, 4.25);
  const std::vector<double> too_few{4.0};
  EXPECT_THROW(read_trajectory(path, TrajectoryFormat::kitti, &too_few), std::runtime_error);
}

TEST(Trajectory, MalformedLineNamesFileAndLine) {
  const std::string dir = test::make_temp_dir("trajectory");
  const std::string path = dir + "/bad.txt";
  write_text(path, "# header\n1.0 0 0 0 0 0 0 1\n2.0 0 0 zero 0 0 0 1\n");
  std::string message = error_of(path);
  EXPECT_NE(message.find(path), std::string::npos) << message;
  EXPECT_NE(message.find("line 3"), std::string::npos) << message;

  write_text(path, "1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n");
  message = error_of(path);
  EXPECT_NE(message.find("line 2"), std::string::npos) << message;

  write_text(path, "1 2 3\n");
  EXPECT_NE(error_of(path).find("cannot detect"), std::string::npos);

  EXPECT_NE(error_of(dir + "/missing.txt").find("missing.txt"), std::string::npos);
}

TEST(Trajectory, ReadsPublishedFiles) {
  ORBEEZ_REQUIRE_DATASET(dir, "trajectories");
  const Trajectory fr1 = read_trajectory(dir + "/freiburg1_xyz-groundtruth.txt");
  ASSERT_FALSE(fr1.empty());
  EXPECT_NEAR(fr1.front().timestamp, 1305031098.6659, 1e-6);
  EXPECT_NEAR(fr1.front().T_world_cam.translation().x(), 1.3563, 1e-9);
  EXPECT_NEAR(fr1.front().T_world_cam.rotation().w(), -0.3986, 1e-3);  // normalised on load

  const Trajectory v102 = read_trajectory(dir + "/V102_groundtruth.csv");
  EXPECT_EQ(v102.size(), 16702u);
  EXPECT_NEAR(v102.front().timestamp, 1403715524.907143168, 1e-6);
  EXPECT_NEAR(v102.front().T_world_cam.translation().y(), 1.996773, 1e-9);

  std::vector<double> times;
  {
    std::ifstream in(dir + "/KITTI_00_gt_times.txt");
    double t;
    while (in >> t) times.push_back(t);
  }
  const Trajectory kitti = read_trajectory(dir + "/KITTI_00_gt.txt", std::nullopt, &times);
  ASSERT_EQ(kitti.size(), 4541u);
  EXPECT_LT(kitti.front().T_world_cam.translation().norm(), 1e-9);
  EXPECT_NEAR(kitti[1].timestamp, 0.1037359, 1e-9);
  EXPECT_NEAR(kitti[1].T_world_cam.translation().z(), 0.8586941, 1e-9);

  // Estimates with a "TF Coordinate Frame" comment header.
  EXPECT_EQ(read_trajectory(dir + "/freiburg1_xyz-rgbdslam.txt").size(), 788u);
  EXPECT_EQ(read_trajectory(dir + "/KITTI_00_SPTAM.txt").size(), 4541u);
}

}  // namespace
}  // namespace orbeez
