// The extractor and window matching on two consecutive real frames (7-Scenes redkitchen, Kinect
// v1, 640x480): the full count, spread over the image, and matches consistent with one epipolar
// geometry (fundamental matrix by RANSAC).
#include <gtest/gtest.h>

#include <algorithm>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <vector>

#include "orb_features.h"
#include "test_support.h"

namespace orbeez::orb {
namespace {

TEST(OrbRealData, ConsecutiveRedkitchenFramesMatchUnderOneFundamentalMatrix) {
  ORBEEZ_REQUIRE_DATASET(root, "7scenes_redkitchen_a");
  const cv::Mat first = cv::imread(root + "/frame-000000.color.jpg", cv::IMREAD_GRAYSCALE);
  const cv::Mat second = cv::imread(root + "/frame-000001.color.jpg", cv::IMREAD_GRAYSCALE);
  ASSERT_FALSE(first.empty());
  ASSERT_FALSE(second.empty());
  ASSERT_EQ(first.size(), cv::Size(640, 480));

  sdk::Camera camera;  // camera-intrinsics.txt; 7-Scenes images are undistorted
  camera.width = 640, camera.height = 480, camera.fx = camera.fy = 585, camera.cx = 320, camera.cy = 240;
  const OrbExtractor extractor{OrbOptions{}};
  FeatureSet a, b;
  extractor.extract(first, a);
  extractor.extract(second, b);
  undistort_keypoints(camera, a);
  undistort_keypoints(camera, b);
  EXPECT_EQ(a.size(), 1000u);
  EXPECT_EQ(b.size(), 1000u);

  std::vector<int> cells(48, 0);
  for (const auto& kp : a.keypoints)
    ++cells[static_cast<std::size_t>(std::clamp(static_cast<int>(kp.pixel.y() / 80), 0, 5) * 8 +
                                     std::clamp(static_cast<int>(kp.pixel.x() / 80), 0, 7))];
  const auto occupied = std::count_if(cells.begin(), cells.end(), [](int c) { return c > 0; });
  RecordProperty("occupied_cells_of_48", static_cast<int>(occupied));
  EXPECT_GE(occupied, 36);  // 75%: the kitchen has a few blank cupboard doors

  // ORB-SLAM2's initialization search: level-0 features, 100 px window.
  const auto matches = match_in_window(a, b, 100.0f);
  RecordProperty("window_matches", static_cast<int>(matches.size()));
  // Measured 112 matches, 90% inliers at 1 px (cv::ORB's clustered strongest corners: 153, 98%;
  // the even spread trades some repeatability for coverage, as in ORB-SLAM2).
  ASSERT_GT(matches.size(), 100u);
  std::vector<cv::Point2f> p1, p2;
  for (const auto& m : matches) {
    const auto& u1 = a.keypoints[static_cast<std::size_t>(m.query)].undistorted;
    const auto& u2 = b.keypoints[static_cast<std::size_t>(m.train)].undistorted;
    p1.emplace_back(u1.x(), u1.y());
    p2.emplace_back(u2.x(), u2.y());
  }
  std::vector<unsigned char> inlier;
  const cv::Mat F = cv::findFundamentalMat(p1, p2, cv::FM_RANSAC, 1.0, 0.999, inlier);
  ASSERT_FALSE(F.empty());
  const double ratio =
      static_cast<double>(std::count(inlier.begin(), inlier.end(), 1)) / static_cast<double>(inlier.size());
  RecordProperty("fundamental_inlier_ratio", std::to_string(ratio));
  EXPECT_GT(ratio, 0.85);
}

}  // namespace
}  // namespace orbeez::orb
