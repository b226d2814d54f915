// OrbExtractor against known image warps: repeatability, orientation and descriptor matches after
// a similarity warp, exact behaviour under a lossless 90-degree rotation, distribution over the
// image and over the pyramid, the pattern's statistics, determinism and bad input.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "features_test_images.h"
#include "orb_features.h"
#include "orb_pattern.h"

namespace orbeez::orb {
namespace {

float angle_difference_deg(float a, float b) {  // signed a - b in (-180, 180]
  float d = std::fmod(a - b, 360.0f);
  if (d > 180.0f) d -= 360.0f;
  if (d <= -180.0f) d += 360.0f;
  return d;
}

Eigen::Vector2f apply(const cv::Mat& A, const Eigen::Vector2f& p) {
  return {static_cast<float>(A.at<double>(0, 0) * p.x() + A.at<double>(0, 1) * p.y() + A.at<double>(0, 2)),
          static_cast<float>(A.at<double>(1, 0) * p.x() + A.at<double>(1, 1) * p.y() + A.at<double>(1, 2))};
}

bool inside(const Eigen::Vector2f& p, const cv::Size& size, float margin) {
  return p.x() >= margin && p.y() >= margin && p.x() < size.width - margin && p.y() < size.height - margin;
}

// A known similarity: rotation by `angle_deg` (OpenCV's sense: counter-clockwise on screen) and
// `scale` about the image centre, then a shift.
struct Warp {
  cv::Mat A;  // 2x3, original pixel -> warped pixel (pixel-centre convention, as warpAffine)
  cv::Mat warped;
};
Warp make_warp(const cv::Mat& image, double angle_deg, double scale, double tx, double ty) {
  Warp w;
  w.A = cv::getRotationMatrix2D(cv::Point2f(image.cols * 0.5f, image.rows * 0.5f), angle_deg, scale);
  w.A.at<double>(0, 2) += tx;
  w.A.at<double>(1, 2) += ty;
  cv::warpAffine(image, w.warped, w.A, image.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT, cv::Scalar(0));
  return w;
}

TEST(OrbExtractor, FindsExactlyTheTargetCountWithTheGeometricSplitPerLevel) {
  const OrbExtractor extractor{OrbOptions{}};
  const auto& per_level = extractor.features_per_level();
  ASSERT_EQ(per_level.size(), 8u);
  EXPECT_EQ(std::accumulate(per_level.begin(), per_level.end(), 0), 1000);
  // n_l = n_0 / 1.2^l, n_0 = N (1 - 1/1.2) / (1 - 1.2^-8) = 217.2 (rounding aside; the last level
  // takes the remainder).
  EXPECT_EQ(per_level[0], 217);
  for (std::size_t l = 1; l + 1 < per_level.size(); ++l)
    EXPECT_NEAR(per_level[l], per_level[0] / std::pow(1.2, static_cast<double>(l)), 1.0) << "level " << l;

  FeatureSet set;
  extractor.extract(test::textured_image(), set);
  ASSERT_EQ(set.size(), 1000u);
  ASSERT_EQ(set.descriptors.size(), set.size());
  std::vector<int> counts(8, 0);
  for (const auto& kp : set.keypoints) ++counts[static_cast<std::size_t>(kp.level)];
  for (std::size_t l = 0; l < 8; ++l) EXPECT_EQ(counts[l], per_level[l]) << "level " << l;
  // Keypoints come grouped by level.
  EXPECT_TRUE(std::is_sorted(set.keypoints.begin(), set.keypoints.end(),
                             [](const Keypoint& a, const Keypoint& b) { return a.level < b.level; }));
}

TEST(OrbExtractor, SpreadsFeaturesOverTheImage) {
  const OrbExtractor extractor{OrbOptions{}};
  const cv::Mat image = test::textured_image();
  FeatureSet set;
  extractor.extract(image, set);
  // 8 x 6 cells of the image: the quadtree must put features in nearly all of them (plain
  // strongest-N selection clusters on the highest-contrast shapes).
  std::vector<int> cells(48, 0);
  for (const auto& kp : set.keypoints) {
    const int cx = std::clamp(static_cast<int>(kp.pixel.x() / 80.0f), 0, 7);
    const int cy = std::clamp(static_cast<int>(kp.pixel.y() / 80.0f), 0, 5);
    ++cells[static_cast<std::size_t>(cy * 8 + cx)];
  }
  const int occupied =
      static_cast<int>(std::count_if(cells.begin(), cells.end(), [](int c) { return c > 0; }));
  EXPECT_GE(occupied, 46);
  // No cell hoards features: an even spread puts ~21 in each; allow 3x.
  EXPECT_LE(*std::max_element(cells.begin(), cells.end()), 63);

  // The edge margin: every keypoint is 16 level pixels inside its level, so the 31x31 patch fits.
  for (const auto& kp : set.keypoints) {
    const float margin = 16.0f * extractor.scale_factors()[static_cast<std::size_t>(kp.level)] - 1.5f;
    EXPECT_TRUE(inside(kp.pixel, image.size(), margin)) << kp.pixel.transpose() << " level " << kp.level;
    EXPECT_GE(kp.angle_deg, 0.0f);
    EXPECT_LT(kp.angle_deg, 360.0f);
    EXPECT_EQ(kp.undistorted, kp.pixel);
  }
}

TEST(OrbExtractor, FallbackThresholdFillsLowContrastCells) {
  // Left half: strong texture; right half: the same texture at 1/6 contrast, where FAST at 20
  // finds (almost) nothing and the cell retry at 7 must.
  cv::Mat image = test::textured_image();
  cv::Mat right = image(cv::Rect(320, 0, 320, 480));
  right.convertTo(right, CV_8U, 1.0 / 6.0, 110.0);
  OrbOptions strict;
  strict.fast_threshold_min = strict.fast_threshold;  // no fallback
  FeatureSet with_fallback, without_fallback;
  OrbExtractor{OrbOptions{}}.extract(image, with_fallback);
  OrbExtractor{strict}.extract(image, without_fallback);
  const auto right_level0 = [](const FeatureSet& s) {
    return std::count_if(s.keypoints.begin(), s.keypoints.end(),
                         [](const Keypoint& k) { return k.level == 0 && k.pixel.x() > 340; });
  };
  // (Measured: 1 without, 49 with; the faint half has fewer corners even at 7.)
  EXPECT_LE(right_level0(without_fallback), 5);
  EXPECT_GE(right_level0(with_fallback), 40);
}

TEST(OrbExtractor, RepeatableOrientedAndMatchableUnderASimilarityWarp) {
  const cv::Mat image = test::textured_image();
  constexpr double kRotationDeg = 30.0, kScale = 0.9;
  const Warp warp = make_warp(image, kRotationDeg, kScale, 12.0, -7.0);
  const OrbExtractor extractor{OrbOptions{}};
  FeatureSet original, warped;
  extractor.extract(image, original);
  extractor.extract(warp.warped, warped);
  ASSERT_EQ(original.size(), 1000u);
  ASSERT_GT(warped.size(), 900u);

  // Repeatability: original keypoints whose warped position is well inside the warped content,
  // re-detected within 2 level pixels (2 px at level 0, 2 * 1.2^l px at level l).
  int considered = 0, repeated = 0;
  std::vector<float> angle_errors;
  for (const auto& kp : original.keypoints) {
    const Eigen::Vector2f mapped = apply(warp.A, kp.pixel);
    if (!inside(mapped, image.size(), 40.0f)) continue;
    ++considered;
    const float tolerance = 2.0f * extractor.scale_factors()[static_cast<std::size_t>(kp.level)];
    float best = tolerance;
    const Keypoint* found = nullptr;
    for (const auto& w : warped.keypoints) {
      const float d = (w.pixel - mapped).norm();
      if (d <= best && std::abs(w.level - kp.level) <= 1) best = d, found = &w;
    }
    if (!found) continue;
    ++repeated;
    // Warping rotates image content by -angle in image coordinates (y down): the centroid
    // direction of the warped patch is the original one minus the rotation.
    angle_errors.push_back(std::abs(angle_difference_deg(kp.angle_deg - found->angle_deg, kRotationDeg)));
  }
  ASSERT_GT(considered, 400);
  const double repeatability = static_cast<double>(repeated) / considered;
  RecordProperty("repeatability", std::to_string(repeatability));
  EXPECT_GT(repeatability, 0.5) << repeated << " of " << considered;
  std::sort(angle_errors.begin(), angle_errors.end());
  // The disc has a fixed radius in level pixels, so under a 0.9 scale change it covers 11% more
  // content in one image than in the other: the angle error is mostly that (see the pure
  // rotation test for the angle alone).
  EXPECT_LT(angle_errors[angle_errors.size() / 2], 8.0f);  // median error, degrees
  EXPECT_LT(angle_errors[angle_errors.size() * 8 / 10], 20.0f);

  // Descriptor matches by brute force with the ratio test: the steered descriptor must find the
  // right point despite the 30-degree rotation.
  int matches = 0, correct = 0;
  for (std::size_t i = 0; i < original.size(); ++i) {
    int best = 257, second = 257;
    std::size_t best_j = 0;
    for (std::size_t j = 0; j < warped.size(); ++j) {
      const int d = hamming(original.descriptors[i], warped.descriptors[j]);
      if (d < best)
        second = best, best = d, best_j = j;
      else if (d < second)
        second = d;
    }
    if (best > 64 || best >= 0.8 * second) continue;
    ++matches;
    const float error = (apply(warp.A, original.keypoints[i].pixel) - warped.keypoints[best_j].pixel).norm();
    if (error <= 3.0f) ++correct;
  }
  RecordProperty("brute_force_matches", matches);
  EXPECT_GT(matches, 250);
  EXPECT_GT(static_cast<double>(correct) / matches, 0.9) << correct << " of " << matches;
}

TEST(OrbExtractor, OrientationFollowsAnImageRotation) {
  const cv::Mat image = test::textured_image();
  const OrbExtractor extractor{OrbOptions{}};
  FeatureSet original;
  extractor.extract(image, original);
  for (double rotation_deg : {-45.0, 30.0, 150.0}) {
    const Warp warp = make_warp(image, rotation_deg, 1.0, 0.0, 0.0);
    FeatureSet warped;
    extractor.extract(warp.warped, warped);
    std::vector<float> errors;
    for (const auto& kp : original.keypoints) {
      const Eigen::Vector2f mapped = apply(warp.A, kp.pixel);
      if (!inside(mapped, image.size(), 40.0f)) continue;
      const float tolerance = 1.5f * extractor.scale_factors()[static_cast<std::size_t>(kp.level)];
      for (const auto& w : warped.keypoints)
        if (w.level == kp.level && (w.pixel - mapped).norm() <= tolerance) {
          errors.push_back(
              std::abs(angle_difference_deg(kp.angle_deg - w.angle_deg, static_cast<float>(rotation_deg))));
          break;
        }
    }
    ASSERT_GT(errors.size(), 200u) << rotation_deg;
    std::sort(errors.begin(), errors.end());
    EXPECT_LT(errors[errors.size() / 2], 2.5f) << rotation_deg;  // bilinear resampling noise only
    EXPECT_LT(errors[errors.size() * 8 / 10], 6.0f) << rotation_deg;
  }
}

TEST(OrbExtractor, NinetyDegreeRotationGivesTheSameCornersAnglesAndDescriptors) {
  // cv::rotate is lossless and bilinear downscaling commutes with it, so the same corners exist
  // in both images: positions map exactly, angles differ by exactly 90 degrees up to the
  // discrete disc, and descriptors of the same corner agree up to rounding of rotated points.
  const cv::Mat image = test::textured_image();
  cv::Mat rotated;
  cv::rotate(image, rotated, cv::ROTATE_90_CLOCKWISE);  // (x, y) -> (H - 1 - y, x)
  const OrbExtractor extractor{OrbOptions{}};
  FeatureSet a, b;
  extractor.extract(image, a);
  extractor.extract(rotated, b);
  int pairs = 0;
  std::vector<int> distances;
  std::vector<float> angle_errors;
  for (std::size_t i = 0; i < a.size(); ++i) {
    if (a.keypoints[i].level != 0) continue;  // coarser levels round their sizes differently
    const Eigen::Vector2f mapped(static_cast<float>(image.rows - 1) - a.keypoints[i].pixel.y(),
                                 a.keypoints[i].pixel.x());
    for (std::size_t j = 0; j < b.size(); ++j) {
      if (b.keypoints[j].level != 0 || (b.keypoints[j].pixel - mapped).norm() > 1e-3f) continue;
      ++pairs;
      // Clockwise on screen is +90 degrees in y-down image angles.
      angle_errors.push_back(
          std::abs(angle_difference_deg(b.keypoints[j].angle_deg - a.keypoints[i].angle_deg, 90.0f)));
      distances.push_back(hamming(a.descriptors[i], b.descriptors[j]));
    }
  }
  ASSERT_GT(pairs, 100);
  std::sort(angle_errors.begin(), angle_errors.end());
  std::sort(distances.begin(), distances.end());
  EXPECT_LT(angle_errors.back(), 0.01f);  // the disc and the moments are exactly rotation symmetric
  EXPECT_LE(distances[distances.size() / 2], 12);
  EXPECT_LE(distances[distances.size() * 9 / 10], 30);
}

TEST(OrbExtractor, DeterministicAndIndependentOfThreads) {
  const cv::Mat image = test::textured_image();
  OrbOptions one, two;
  one.threads = 1;
  two.threads = 2;
  FeatureSet a, b, c;
  OrbExtractor{one}.extract(image, a);
  OrbExtractor{two}.extract(image, b);
  OrbExtractor{two}.extract(image, c);
  ASSERT_EQ(a.size(), b.size());
  ASSERT_EQ(b.size(), c.size());
  for (std::size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a.keypoints[i].pixel, b.keypoints[i].pixel);
    EXPECT_EQ(a.keypoints[i].angle_deg, b.keypoints[i].angle_deg);
    EXPECT_EQ(a.descriptors[i], b.descriptors[i]);
    EXPECT_EQ(b.descriptors[i], c.descriptors[i]);
  }
}

TEST(OrbExtractor, NonContinuousRoiEqualsItsCopy) {
  const cv::Mat big = test::textured_image(700, 520);
  const cv::Mat roi = big(cv::Rect(30, 20, 640, 480));
  ASSERT_FALSE(roi.isContinuous());
  FeatureSet a, b;
  const OrbExtractor extractor{OrbOptions{}};
  extractor.extract(roi, a);
  extractor.extract(roi.clone(), b);
  ASSERT_EQ(a.size(), b.size());
  for (std::size_t i = 0; i < a.size(); ++i) EXPECT_EQ(a.descriptors[i], b.descriptors[i]);
}

TEST(OrbExtractor, OtherOptionsAreHonoured) {
  OrbOptions options;
  options.features = 2000;
  options.levels = 4;
  options.scale_factor = 1.5f;
  const OrbExtractor extractor(options);
  ASSERT_EQ(extractor.scale_factors().size(), 4u);
  EXPECT_FLOAT_EQ(extractor.scale_factors()[3], 1.5f * 1.5f * 1.5f);
  EXPECT_FLOAT_EQ(extractor.inv_level_sigma2()[2], 1.0f / (2.25f * 2.25f));
  FeatureSet set;
  extractor.extract(test::textured_image(), set);
  EXPECT_EQ(set.size(), 2000u);
  for (const auto& kp : set.keypoints) EXPECT_LT(kp.level, 4);
}

TEST(OrbExtractor, BadInputIsAClearError) {
  OrbOptions bad;
  bad.scale_factor = 1.0f;
  EXPECT_NE(bad.check().message().find("scale_factor"), std::string::npos);
  EXPECT_THROW(OrbExtractor{bad}, std::invalid_argument);
  bad = OrbOptions{};
  bad.fast_threshold_min = 30;
  EXPECT_NE(bad.check().message().find("fast_threshold_min"), std::string::npos);
  bad = OrbOptions{};
  bad.features = 0;
  EXPECT_FALSE(bad.check().is_ok());

  const OrbExtractor extractor{OrbOptions{}};
  FeatureSet set;
  sdk::Status status = extractor.extract_checked(cv::Mat(), set);
  EXPECT_EQ(status.code(), sdk::StatusCode::invalid_argument);
  EXPECT_NE(status.message().find("empty"), std::string::npos);
  status = extractor.extract_checked(cv::Mat(480, 640, CV_8UC3, cv::Scalar::all(0)), set);
  EXPECT_NE(status.message().find("CV_8UC1"), std::string::npos) << status.message();
  status = extractor.extract_checked(cv::Mat(20, 640, CV_8UC1, cv::Scalar::all(0)), set);
  EXPECT_NE(status.message().find("at least 33"), std::string::npos) << status.message();
  EXPECT_THROW(extractor.extract(cv::Mat(480, 640, CV_16UC1), set), std::invalid_argument);
  // A flat image is valid input with nothing to find; a tiny one only has level 0.
  EXPECT_TRUE(extractor.extract_checked(cv::Mat(480, 640, CV_8UC1, cv::Scalar::all(128)), set).is_ok());
  EXPECT_EQ(set.size(), 0u);
  EXPECT_TRUE(extractor.extract_checked(test::textured_image(36, 36), set).is_ok());
  for (const auto& kp : set.keypoints) EXPECT_EQ(kp.level, 0);
}

TEST(RbriefPattern, GaussianGeneratorFollowsGII) {
  const auto pattern = generate_gaussian_pattern(kPatternSeed);
  double sum = 0, sum2 = 0;
  int coincident = 0;
  for (const auto& p : pattern) {
    for (float v : {p.x1, p.y1, p.x2, p.y2}) {
      EXPECT_EQ(v, std::round(v));
      sum += v;
      sum2 += static_cast<double>(v) * v;
    }
    EXPECT_LE(p.x1 * p.x1 + p.y1 * p.y1, 225.0f);
    EXPECT_LE(p.x2 * p.x2 + p.y2 * p.y2, 225.0f);
    if (p.x1 == p.x2 && p.y1 == p.y2) ++coincident;
  }
  EXPECT_EQ(coincident, 0);
  const double n = 4.0 * kPatternBits, mean = sum / n, sigma = std::sqrt(sum2 / n - mean * mean);
  EXPECT_NEAR(mean, 0.0, 0.6);
  // G II: sigma = 31 / 5 = 6.2 before truncation to the disc (2.4 sigma), which shrinks it ~5%.
  EXPECT_NEAR(sigma, 5.9, 0.5);
  const auto again = generate_gaussian_pattern(kPatternSeed);
  EXPECT_EQ(std::memcmp(again.data(), pattern.data(), sizeof(again)), 0);
  const auto other = generate_gaussian_pattern(1);
  EXPECT_NE(std::memcmp(other.data(), pattern.data(), sizeof(other)), 0);
}

TEST(RbriefPattern, LearnedTableIsAValidPattern) {
  const auto& pattern = rbrief_pattern();
  for (std::size_t i = 0; i < pattern.size(); ++i) {
    const auto& p = pattern[i];
    EXPECT_LE(p.x1 * p.x1 + p.y1 * p.y1, 225.0f) << i;
    EXPECT_LE(p.x2 * p.x2 + p.y2 * p.y2, 225.0f) << i;
    EXPECT_FALSE(p.x1 == p.x2 && p.y1 == p.y2) << i;
    for (std::size_t j = 0; j < i; ++j) {  // no test twice, in either sense
      const auto& q = pattern[j];
      const bool same = p.x1 == q.x1 && p.y1 == q.y1 && p.x2 == q.x2 && p.y2 == q.y2;
      const bool swapped = p.x1 == q.x2 && p.y1 == q.y2 && p.x2 == q.x1 && p.y2 == q.y1;
      EXPECT_FALSE(same || swapped) << i << " repeats " << j;
    }
  }
}

// Synthetic training data with a known answer: lattice point values built so that some tests are
// constant (useless), some are duplicates of each other (perfectly correlated) and the rest are
// independent fair coins. The search must pick only fair, mutually independent tests.
TEST(LearnPattern, PicksFairUncorrelatedTestsAndRejectsDuplicates) {
  const std::vector<cv::Point> lattice = {{0, 0}, {1, 0}, {2, 0}, {3, 0}, {4, 0}, {5, 0}, {6, 0}, {7, 0}};
  constexpr int kRows = 4000;
  cv::Mat patches(kRows, 8, CV_8UC1);
  cv::RNG rng(11);
  for (int k = 0; k < kRows; ++k) {
    auto* row = patches.ptr<std::uint8_t>(k);
    // Points 0-3: independent uniform values (pairs among them are fair, weakly correlated).
    for (int i = 0; i < 4; ++i) row[i] = static_cast<std::uint8_t>(rng.uniform(10, 240));
    row[4] = row[0];                                 // a copy: (0,1) and (4,1) are the same test
    row[5] = static_cast<std::uint8_t>(row[1] / 2);  // below point 1 always... unless 0: near constant
    row[6] = 255;                                    // brighter than everything: constant tests
    row[7] = 0;                                      // darker than everything: constant tests
  }
  PatternLearningOptions options;
  options.candidates = 28;  // all pairs of 8 points
  options.initial_correlation = 0.5;
  const auto tests = learn_pattern(patches, lattice, 4, options);
  ASSERT_EQ(tests.size(), 4u);
  for (const auto& t : tests) {
    const int a = static_cast<int>(t.x1), b = static_cast<int>(t.x2);
    EXPECT_TRUE(a != 6 && a != 7 && b != 6 && b != 7) << a << "," << b << " is constant";
    EXPECT_FALSE((a == 0 && b == 4) || (a == 4 && b == 0)) << "identical points";
    EXPECT_FALSE((a == 1 && b == 5) || (a == 5 && b == 1)) << "near-constant test";
  }
  // Never both a test and its copy through point 4 (correlation 1 with the original).
  for (const auto& s : tests)
    for (const auto& t : tests) {
      if (&s == &t) continue;
      const auto canonical = [](int p) { return p == 4 ? 0 : p; };
      const bool same = canonical(static_cast<int>(s.x1)) == canonical(static_cast<int>(t.x1)) &&
                        canonical(static_cast<int>(s.x2)) == canonical(static_cast<int>(t.x2));
      const bool swapped = canonical(static_cast<int>(s.x1)) == canonical(static_cast<int>(t.x2)) &&
                           canonical(static_cast<int>(s.x2)) == canonical(static_cast<int>(t.x1));
      EXPECT_FALSE(same || swapped) << "duplicate test picked";
    }
  EXPECT_THROW(learn_pattern(cv::Mat(10, 3, CV_8UC1), lattice, 4), std::invalid_argument);
}

// The learned table on real, held-out frames: its bits are closer to fair coins than G II's
// (the reason it replaced G II; numbers in the README's Features section).
TEST(RbriefPattern, LearnedBitsAreLessPredictableThanGIIOnSynthetic) {
  const OrbExtractor extractor{OrbOptions{}};
  const std::vector<cv::Point> lattice = pattern_lattice();
  ASSERT_EQ(lattice.size(), 709u);  // pixels of the radius-15 disc
  const cv::Mat patches = sample_oriented_patches(extractor, test::textured_image(), lattice);
  ASSERT_EQ(patches.rows, 1000);
  const auto bias = [&](const PatternPair* pattern) {
    const auto index = [&](float x, float y) {
      return static_cast<int>(
          std::find(lattice.begin(), lattice.end(), cv::Point(static_cast<int>(x), static_cast<int>(y))) -
          lattice.begin());
    };
    double total = 0;
    for (int t = 0; t < kPatternBits; ++t) {
      const int i1 = index(pattern[t].x1, pattern[t].y1), i2 = index(pattern[t].x2, pattern[t].y2);
      int ones = 0;
      for (int k = 0; k < patches.rows; ++k)
        ones += patches.at<std::uint8_t>(k, i1) < patches.at<std::uint8_t>(k, i2);
      total += std::abs(static_cast<double>(ones) / patches.rows - 0.5);
    }
    return total / kPatternBits;
  };
  const auto gauss = generate_gaussian_pattern(kPatternSeed);
  const double learned_bias = bias(rbrief_pattern().data()), gauss_bias = bias(gauss.data());
  RecordProperty("learned_bias", std::to_string(learned_bias));
  RecordProperty("gauss_bias", std::to_string(gauss_bias));
  EXPECT_LT(learned_bias, 0.75 * gauss_bias) << learned_bias << " vs " << gauss_bias;

  // The sampled patches are what the descriptor reads: rebuilding bits from them gives the
  // extractor's descriptors exactly.
  FeatureSet set;
  extractor.extract(test::textured_image(), set);
  const auto& pattern = rbrief_pattern();
  for (int k = 0; k < 50; ++k) {
    Descriptor d{0, 0, 0, 0};
    for (int t = 0; t < kPatternBits; ++t) {
      const auto idx = [&](float x, float y) {
        return static_cast<int>(
            std::find(lattice.begin(), lattice.end(), cv::Point(static_cast<int>(x), static_cast<int>(y))) -
            lattice.begin());
      };
      const auto& p = pattern[static_cast<std::size_t>(t)];
      if (patches.at<std::uint8_t>(k, idx(p.x1, p.y1)) < patches.at<std::uint8_t>(k, idx(p.x2, p.y2)))
        d[static_cast<std::size_t>(t / 64)] |= std::uint64_t{1} << (t % 64);
    }
    EXPECT_EQ(d, set.descriptors[static_cast<std::size_t>(k)]) << k;
  }
}

}  // namespace
}  // namespace orbeez::orb
