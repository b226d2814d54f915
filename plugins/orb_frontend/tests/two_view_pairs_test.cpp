// The pair scoring (two_view_pairs.h) against closed forms, and the monocular initializer on the
// real ScanNet pairs with ground-truth relative poses (../shared/data/scannet_pairs).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include "test_support.h"
#include "two_view_pairs.h"

namespace orbeez::orb::pairs {
namespace {

TEST(TwoViewPairs, PoseAucIsSuperGluesTrapezoid) {
  EXPECT_DOUBLE_EQ(pose_auc({0.0, 0.0}, 5.0), 1.0);
  // One error at half the threshold: (0,0) -> (2.5,1) -> (5,1): 0.25 + 0.5 of the area.
  EXPECT_DOUBLE_EQ(pose_auc({2.5}, 5.0), 0.75);
  // Two of four recalled, at 1 and 3 degrees, threshold 10: trapezoids 0.125 + 0.75 + 3.5 = 4.375.
  const double inf = std::numeric_limits<double>::infinity();
  EXPECT_DOUBLE_EQ(pose_auc({3.0, inf, 1.0, 12.0}, 10.0), 4.375 / 10.0);
  EXPECT_DOUBLE_EQ(pose_auc({inf, inf}, 20.0), 0.0);
  EXPECT_DOUBLE_EQ(pose_auc({}, 20.0), 0.0);
  EXPECT_DOUBLE_EQ(pose_auc({5.0}, 5.0), 0.0);  // an error at the threshold is not recalled
}

TEST(TwoViewPairs, ScoreMeasuresRotationAndTranslationDirection) {
  PosePair gt;
  gt.R_1_0 = Eigen::AngleAxisd(0.5, Eigen::Vector3d(0, 1, 0)).toRotationMatrix();
  gt.t_1_0 = Eigen::Vector3d(1, 0, 0);
  PairEstimate e;
  const Eigen::Matrix3d R = gt.R_1_0 * Eigen::AngleAxisd(3 / kRadToDeg, Eigen::Vector3d(1, 0, 0)).toRotationMatrix();
  score(R, Eigen::Vector3d(2, 2, 0), gt, e);  // 3 degrees off; 45 degrees off, scale ignored
  EXPECT_NEAR(e.rotation_error_deg, 3.0, 1e-9);
  EXPECT_NEAR(e.translation_error_deg, 45.0, 1e-9);
  EXPECT_NEAR(e.pose_error_deg(), 45.0, 1e-9);
  score(gt.R_1_0, Eigen::Vector3d(-1, 0.01, 0), gt, e);  // the opposite direction counts as ~0 (E's sign)
  EXPECT_NEAR(e.rotation_error_deg, 0.0, 1e-6);
  EXPECT_NEAR(e.translation_error_deg, 0.01 * kRadToDeg, 1e-3);
  score(gt.R_1_0, Eigen::Vector3d::Zero(), gt, e);  // no direction at all is no answer
  EXPECT_TRUE(std::isinf(e.translation_error_deg));
}

TEST(TwoViewPairs, PairFileErrorsNameTheLine) {
  const std::string dir = test::make_temp_dir("pairs");
  std::ofstream(dir + "/bad.txt") << "  \n# comment\na.jpg b.jpg 0 0 1 0 0\n";
  try {
    read_pairs(dir + "/bad.txt");
    FAIL() << "a short line was read";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("bad.txt:3: expected image0 image1"), std::string::npos) << e.what();
  }
  std::string long_line = "a.jpg b.jpg 0 0";
  for (int i = 0; i < 35; ++i) long_line += " 1";  // one number too many
  std::ofstream(dir + "/long.txt") << long_line << "\n";
  EXPECT_THROW(read_pairs(dir + "/long.txt"), std::runtime_error);
  EXPECT_THROW(read_pairs(dir + "/missing.txt"), std::runtime_error);
}

// The 15 ScanNet pairs (SuperGlue's sample; wide baselines: 32-172 degrees of rotation) at 640x480,
// 4000 ORB features, matches across the whole image at ratio 0.95. Measured (2026-12-25):
// 1-125 matches per pair agree with the ground-truth epipolar geometry (260 in all); OpenCV's
// five-point RANSAC on the same matches reaches pose AUC 5.2 / 10.5 / 15.2 % at 5 / 10 / 20
// degrees, close to SuperGlue's ORB rows; our initializer (ORB-SLAM2's H/F, built for
// consecutive video frames) refuses all 15, each for too few triangulated points. The test
// holds the harness to those numbers (a wrong pose convention, e.g. the rotation inverted in the
// score, puts the baseline at 0 %) and the initializer to never accepting a pose more than 20
// degrees off (vacuous while it refuses every pair; it guards later changes to the initializer).
TEST(TwoViewPairs, ScanNetPairsAgainstGroundTruth) {
  ORBEEZ_REQUIRE_DATASET(data, "scannet_pairs");
  const std::vector<PosePair> list = read_pairs(data + "/scannet_sample_pairs_with_gt.txt");
  ASSERT_EQ(list.size(), 15u);
  PairOptions options;
  options.orb.features = 4000;
  options.ratio = 0.95f;
  options.max_distance = 100;
  options.two_view.ransac_iterations = 2000;
  options.two_view.min_triangulated = 30;
  std::vector<double> ours, opencv;
  int consistent = 0, most_consistent = 0;
  for (const PosePair& pair : list) {
    const PairMatches m = match_pair(data + "/scannet_sample_images", pair, options);
    const int agree = consistent_with_ground_truth(m, pair);
    consistent += agree;
    most_consistent = std::max(most_consistent, agree);
    const PairEstimate e = estimate_with_initializer(m, pair, options.two_view);
    const PairEstimate b = estimate_with_opencv(m, pair);
    std::printf("[ pair ] %s: %d matches, %d consistent; ours %s R %.2f t %.2f deg (%s); OpenCV R %.2f t %.2f deg\n",
                pair.image0.c_str(), e.matches, agree, e.success ? (e.used_homography ? "H" : "F") : "refused",
                e.rotation_error_deg, e.translation_error_deg, e.failure.c_str(), b.rotation_error_deg,
                b.translation_error_deg);
    if (e.success) {
      EXPECT_LT(e.pose_error_deg(), 20.0) << pair.image0 << ": the initializer accepted a wrong pose";
    }
    ours.push_back(e.pose_error_deg());
    opencv.push_back(b.pose_error_deg());
  }
  std::printf("[ pairs ] pose AUC at 5 / 10 / 20 deg: ours %.1f / %.1f / %.1f %%, OpenCV %.1f / %.1f / %.1f %%\n",
              100 * pose_auc(ours, 5), 100 * pose_auc(ours, 10), 100 * pose_auc(ours, 20), 100 * pose_auc(opencv, 5),
              100 * pose_auc(opencv, 10), 100 * pose_auc(opencv, 20));
  EXPECT_GE(most_consistent, 100);
  EXPECT_GE(consistent, 200);
  EXPECT_GT(pose_auc(opencv, 20), 0.08);
}

}  // namespace
}  // namespace orbeez::orb::pairs
