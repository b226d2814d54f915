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

sdk::SE3 twist(double x, double y, double z, double rx, double ry, double rz) {
  Eigen::Matrix<double, 6, 1> xi;
  xi << x, y, z, rx, ry, rz;
  return sdk::SE3::exp(xi);
}

// Frames follow the keyframe they were tracked against: a correction of keyframe k moves the
// frames tracked after k (and before the next keyframe) rigidly with it, leaves the others
// untouched bit for bit, and the online poses stay as tracked.
TEST(AnchoredTrajectory, FramesFollowTheirKeyframesCorrections) {
  AnchoredTrajectory t;
  const sdk::SE3 before_any = twist(0.01, 0, 0, 0, 0, 0);
  t.add_frame(0.0, before_any);  // no keyframe yet: never moves
  const sdk::SE3 kf1 = twist(0.1, 0.2, 0.3, 0.01, 0.02, 0.03);
  t.add_keyframe(7, kf1);
  t.add_frame(1.0, kf1);  // the keyframe's own frame
  const sdk::SE3 f2 = twist(0.15, 0.22, 0.31, 0.012, 0.018, 0.035);
  t.add_frame(2.0, f2);
  const sdk::SE3 kf2 = twist(0.3, 0.2, 0.3, 0.0, 0.05, 0.03);
  t.add_keyframe(9, kf2);
  const sdk::SE3 f3 = twist(0.35, 0.21, 0.29, 0.0, 0.06, 0.02);
  t.add_frame(3.0, f3);

  // Nothing corrected: the corrected trajectory is the online one, bit for bit.
  const Trajectory same = t.corrected();
  ASSERT_EQ(same.size(), 4u);
  for (std::size_t i = 0; i < same.size(); ++i) {
    EXPECT_EQ(same[i].T_world_cam.translation(), t.online()[i].T_world_cam.translation());
    EXPECT_EQ(same[i].T_world_cam.rotation().coeffs(), t.online()[i].T_world_cam.rotation().coeffs());
  }

  // Keyframe 7 moves by delta (a world-frame rigid motion): frames 1 and 2 move with it.
  const sdk::SE3 delta = twist(0.02, -0.01, 0.03, 0.01, -0.02, 0.015);
  EXPECT_TRUE(t.correct_keyframe(7, delta * kf1));
  EXPECT_FALSE(t.correct_keyframe(8, delta)) << "unknown keyframe";
  const Trajectory c = t.corrected();
  EXPECT_EQ(c[0].T_world_cam.translation(), before_any.translation());
  for (std::size_t i : {1u, 2u}) {
    const sdk::SE3 expected = delta * t.online()[i].T_world_cam;
    EXPECT_LT((c[i].T_world_cam.translation() - expected.translation()).norm(), 1e-12) << i;
    EXPECT_LT(c[i].T_world_cam.rotation().angularDistance(expected.rotation()), 1e-12) << i;
  }
  EXPECT_EQ(c[3].T_world_cam.translation(), f3.translation()) << "anchored to keyframe 9, which did not move";
  // The relative pose to the keyframe is what is kept: frame 2 seen from keyframe 7.
  const sdk::SE3 rel_before = kf1.inverse() * f2;
  const sdk::SE3 rel_after = (delta * kf1).inverse() * c[2].T_world_cam;
  EXPECT_LT((rel_before.translation() - rel_after.translation()).norm(), 1e-12);
  // The online poses are untouched.
  EXPECT_EQ(t.online()[2].T_world_cam.translation(), f2.translation());
}

}  // namespace
}  // namespace orbeez
