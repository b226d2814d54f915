// Descriptor distance, the FeatureSet grid, the rotation-consistency filter, window matching and
// keypoint undistortion, each against a brute-force or analytic answer.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>
#include <random>
#include <set>
#include <vector>

#include "features_test_images.h"
#include "orb_features.h"

namespace orbeez::orb {
namespace {

int naive_hamming(const Descriptor& a, const Descriptor& b) {
  int d = 0;
  for (int bit = 0; bit < 256; ++bit) {
    const std::uint64_t mask = std::uint64_t{1} << (bit % 64);
    d += ((a[static_cast<std::size_t>(bit / 64)] & mask) != 0) !=
         ((b[static_cast<std::size_t>(bit / 64)] & mask) != 0);
  }
  return d;
}

TEST(Hamming, EqualsTheNaiveBitLoop) {
  std::mt19937_64 rng(3);
  for (int i = 0; i < 2000; ++i) {
    Descriptor a{rng(), rng(), rng(), rng()}, b{rng(), rng(), rng(), rng()};
    if (i % 7 == 0) b = a;                        // distance 0
    if (i % 11 == 0) b[2] = a[2] ^ (1ull << 63);  // a single high bit
    ASSERT_EQ(hamming(a, b), naive_hamming(a, b));
  }
  const Descriptor zero{0, 0, 0, 0}, ones{~0ull, ~0ull, ~0ull, ~0ull};
  EXPECT_EQ(hamming(zero, ones), 256);
  EXPECT_EQ(hamming(ones, ones), 0);
}

FeatureSet random_set(std::mt19937& rng, int n, float width, float height) {
  std::uniform_real_distribution<float> ux(-20.0f, width + 20.0f), uy(-20.0f, height + 20.0f);
  std::uniform_int_distribution<int> level(0, 7);
  FeatureSet set;
  for (int i = 0; i < n; ++i) {
    Keypoint kp;
    kp.pixel = kp.undistorted = {ux(rng), uy(rng)};
    kp.level = level(rng);
    set.keypoints.push_back(kp);
  }
  set.descriptors.resize(set.keypoints.size());
  return set;
}

std::vector<int> brute_force_area(const FeatureSet& set, float x, float y, float r, int min_level,
                                  int max_level) {
  std::vector<int> found;
  for (std::size_t i = 0; i < set.size(); ++i) {
    const Keypoint& kp = set.keypoints[i];
    if (min_level >= 0 && kp.level < min_level) continue;
    if (max_level >= 0 && kp.level > max_level) continue;
    if (std::abs(kp.undistorted.x() - x) < r && std::abs(kp.undistorted.y() - y) < r)
      found.push_back(static_cast<int>(i));
  }
  return found;
}

TEST(FeatureSetGrid, AreaQueriesEqualBruteForce) {
  std::mt19937 rng(5);
  // Points also lie outside the grid bounds (as undistorted corners can): they must still be found.
  FeatureSet set = random_set(rng, 3000, 640, 480);
  FeatureSet no_grid = set;
  set.build_grid({0, 0}, {640, 480});
  std::uniform_real_distribution<float> qx(-60, 700), qy(-60, 540), qr(0.5f, 120.0f);
  std::uniform_int_distribution<int> lv(-1, 7);
  for (int q = 0; q < 500; ++q) {
    const float x = qx(rng), y = qy(rng), r = qr(rng);
    int min_level = lv(rng), max_level = lv(rng);
    if (min_level >= 0 && max_level >= 0 && max_level < min_level) std::swap(min_level, max_level);
    const auto expected = brute_force_area(set, x, y, r, min_level, max_level);
    ASSERT_EQ(set.features_in_area(x, y, r, min_level, max_level), expected) << x << " " << y << " " << r;
    ASSERT_EQ(no_grid.features_in_area(x, y, r, min_level, max_level), expected);
  }
  EXPECT_TRUE(set.features_in_area(100, 100, -1).empty());
  EXPECT_TRUE(set.features_in_area(NAN, 100, 10).empty());
}

// Matches whose angle difference is `rotation` +- 3 degrees, plus uniformly random outliers.
struct RotationCase {
  std::vector<Keypoint> query, train;
  std::vector<DescriptorMatch> matches;
  std::set<int> inliers;  // match indices
};
RotationCase make_rotation_case(float rotation, int inliers, int outliers, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> any(0.0f, 360.0f), noise(-3.0f, 3.0f);
  RotationCase c;
  for (int i = 0; i < inliers + outliers; ++i) {
    Keypoint q, t;
    q.angle_deg = any(rng);
    float train_angle = i < inliers ? q.angle_deg - rotation - noise(rng) : any(rng);
    train_angle = std::fmod(train_angle + 720.0f, 360.0f);
    t.angle_deg = train_angle;
    c.query.push_back(q);
    c.train.push_back(t);
    c.matches.push_back({i, i, 10});
    if (i < inliers) c.inliers.insert(i);
  }
  return c;
}

TEST(FilterByRotation, KeepsTheConsistentSetAndDropsOutliers) {
  for (float rotation : {40.0f, 0.5f, 185.0f, 359.0f}) {
    const RotationCase c = make_rotation_case(rotation, 200, 60, 9);
    const auto kept = filter_by_rotation(c.matches, c.query, c.train);
    int kept_inliers = 0, kept_outliers = 0;
    for (const auto& m : kept) (c.inliers.count(m.query) ? kept_inliers : kept_outliers)++;
    EXPECT_EQ(kept_inliers, 200) << rotation;  // +-3 degrees spans at most two 12-degree bins
    // Outliers survive only inside the (at most three) kept bins: ~2 per bin of 60 spread over 30.
    EXPECT_LE(kept_outliers, 10) << rotation;
  }
  // Two equally strong rotations (an ambiguous set): both kept, a weak third below 10% dropped.
  RotationCase a = make_rotation_case(100.0f, 100, 0, 1), b = make_rotation_case(250.0f, 100, 0, 2),
               weak = make_rotation_case(10.0f, 8, 0, 3);
  RotationCase all;
  for (const RotationCase* part : {&a, &b, &weak})
    for (std::size_t i = 0; i < part->matches.size(); ++i) {
      const int index = static_cast<int>(all.query.size());
      all.query.push_back(part->query[i]);
      all.train.push_back(part->train[i]);
      all.matches.push_back({index, index, 10});
    }
  const auto kept = filter_by_rotation(all.matches, all.query, all.train);
  int from_weak = 0;
  for (const auto& m : kept) from_weak += m.query >= 200 ? 1 : 0;
  EXPECT_EQ(from_weak, 0);
  EXPECT_GE(kept.size(), 150u);  // each strong rotation keeps at least its fullest bin
  // Malformed indices are dropped, not dereferenced.
  EXPECT_TRUE(filter_by_rotation({{-1, 0, 1}, {0, 99999, 1}}, all.query, all.train).empty());
}

TEST(MatchInWindow, FindsTheShiftedCornersOneToOne) {
  const cv::Mat image = test::textured_image();
  const cv::Mat A = (cv::Mat_<double>(2, 3) << 1, 0, 6.5, 0, 1, -4.25);  // sub-pixel shift
  cv::Mat shifted;
  cv::warpAffine(image, shifted, A, image.size(), cv::INTER_LINEAR, cv::BORDER_REFLECT_101);
  const OrbExtractor extractor{OrbOptions{}};
  FeatureSet a, b;
  extractor.extract(image, a);
  extractor.extract(shifted, b);
  sdk::Camera camera;
  camera.width = 640, camera.height = 480, camera.fx = camera.fy = 500, camera.cx = 320, camera.cy = 240;
  undistort_keypoints(camera, a);
  undistort_keypoints(camera, b);

  const auto matches = match_in_window(a, b, 20.0f);
  int correct = 0;
  std::set<int> trains;
  for (const auto& m : matches) {
    const Keypoint& q = a.keypoints[static_cast<std::size_t>(m.query)];
    const Keypoint& t = b.keypoints[static_cast<std::size_t>(m.train)];
    EXPECT_EQ(q.level, 0);
    EXPECT_EQ(t.level, 0);
    EXPECT_LE(m.distance, 50);
    EXPECT_EQ(m.distance, hamming(a.descriptors[static_cast<std::size_t>(m.query)],
                                  b.descriptors[static_cast<std::size_t>(m.train)]));
    EXPECT_TRUE(trains.insert(m.train).second) << "train " << m.train << " matched twice";
    if ((t.undistorted - q.undistorted - Eigen::Vector2f(6.5f, -4.25f)).norm() < 1.5f) ++correct;
  }
  RecordProperty("matches", static_cast<int>(matches.size()));
  EXPECT_GT(matches.size(), 100u);  // of 217 level-0 features
  EXPECT_GT(static_cast<double>(correct) / static_cast<double>(matches.size()), 0.88) << correct;

  // Larger levels admitted with max_level; a zero window finds nothing; a tight distance less.
  EXPECT_GT(match_in_window(a, b, 20.0f, 50, 0.9f, true, 2).size(), matches.size());
  EXPECT_TRUE(match_in_window(a, b, 0.0f).empty());
  EXPECT_LT(match_in_window(a, b, 20.0f, 10).size(), matches.size());
}

sdk::Camera tum_fr1_camera() {
  sdk::Camera c;
  c.model = sdk::CameraModel::pinhole_radtan;
  c.width = 640, c.height = 480;
  c.fx = 517.3, c.fy = 516.5, c.cx = 318.6, c.cy = 255.3;
  c.distortion = {0.2624, -0.9531, -0.0054, 0.0026, 1.1633};
  return c;
}

TEST(Undistortion, RoundTripsThroughTheRadtanModel) {
  for (const sdk::Camera& camera :
       {tum_fr1_camera(), [] {
          sdk::Camera euroc;  // EuRoC cam0, strong barrel distortion
          euroc.model = sdk::CameraModel::pinhole_radtan;
          euroc.width = 752, euroc.height = 480;
          euroc.fx = 458.654, euroc.fy = 457.296, euroc.cx = 367.215, euroc.cy = 248.375;
          euroc.distortion = {-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0};
          return euroc;
        }()}) {
    FeatureSet set;
    for (int y = 0; y < camera.height; y += 16)
      for (int x = 0; x < camera.width; x += 16) {
        Keypoint kp;
        kp.pixel = {static_cast<float>(x), static_cast<float>(y)};
        set.keypoints.push_back(kp);
      }
    set.descriptors.resize(set.size());
    undistort_keypoints(camera, set);
    Eigen::Vector2f lo, hi;
    compute_undistorted_bounds(camera, lo, hi);
    float max_error = 0, max_shift = 0;
    for (const auto& kp : set.keypoints) {
      // Undistorted pixel -> normalised -> distort -> pixel must give the raw pixel back.
      const Eigen::Vector2d xy((kp.undistorted.x() - camera.cx) / camera.fx,
                               (kp.undistorted.y() - camera.cy) / camera.fy);
      const Eigen::Vector2d d = camera.distort(xy);
      const Eigen::Vector2f back(static_cast<float>(camera.fx * d.x() + camera.cx),
                                 static_cast<float>(camera.fy * d.y() + camera.cy));
      max_error = std::max(max_error, (back - kp.pixel).norm());
      max_shift = std::max(max_shift, (kp.undistorted - kp.pixel).norm());
      EXPECT_TRUE(kp.undistorted.x() >= lo.x() - 1e-3f && kp.undistorted.x() <= hi.x() + 1e-3f &&
                  kp.undistorted.y() >= lo.y() - 1e-3f && kp.undistorted.y() <= hi.y() + 1e-3f)
          << kp.pixel.transpose() << " -> " << kp.undistorted.transpose();
    }
    EXPECT_LT(max_error, 1e-3f);
    EXPECT_GT(max_shift, 5.0f);  // the distortion is real: corners move by several pixels
    // The grid was built over those bounds: an area query finds every keypoint near a corner.
    const Keypoint& corner = set.keypoints.front();
    const auto near = set.features_in_area(corner.undistorted.x(), corner.undistorted.y(), 1.0f);
    ASSERT_FALSE(near.empty());
    EXPECT_EQ(near.front(), 0);
  }
  // A pinhole camera leaves the pixels as they are; its bounds are the image extent.
  sdk::Camera pinhole = tum_fr1_camera();
  pinhole.model = sdk::CameraModel::pinhole;
  FeatureSet set;
  Keypoint kp;
  kp.pixel = {12.25f, 400.5f};
  kp.undistorted = {0, 0};
  set.keypoints.push_back(kp);
  undistort_keypoints(pinhole, set);
  EXPECT_EQ(set.keypoints[0].undistorted, kp.pixel);
  Eigen::Vector2f lo, hi;
  compute_undistorted_bounds(pinhole, lo, hi);
  EXPECT_EQ(lo, Eigen::Vector2f(-0.5f, -0.5f));
  EXPECT_EQ(hi, Eigen::Vector2f(639.5f, 479.5f));
}

}  // namespace
}  // namespace orbeez::orb
