// replay_frontend's colour-only sparse points (examples/replay_frontend/point_triangulator.h) on
// the synthetic room, whose depth and poses are exact: the points must lie on the surface the
// ground-truth depth shows, within what pixel-level matching allows, and the landmark ids must
// follow the SDK's "same id = update" contract.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <vector>

#include "dataset_options.h"
#include "orbeez/framework/dataset.h"
#include "point_triangulator.h"

namespace orbeez {
namespace {

struct Errors {
  std::vector<double> relative_depth;  // |z - z_gt| / z_gt of every observation of a published point
  std::size_t published = 0;
};

double quantile(std::vector<double> v, double q) {
  if (v.empty()) return NAN;
  const std::size_t k = std::min(v.size() - 1, static_cast<std::size_t>(q * static_cast<double>(v.size())));
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

// Feeds every 3rd frame of the synthetic orbit as a keyframe and checks each returned
// observation against the ground-truth depth at its pixel. `focal_scale` != 1 gives the
// triangulator a wrong camera (the test's own control: it must then see larger errors).
Errors run_sequence(double focal_scale, replay::TriangulatorOptions options = {}) {
  const auto dataset = open_dataset(test::synthetic_rgbd(7, 120, 320, 240));
  sdk::Camera camera = dataset->camera();
  camera.fx *= focal_scale;
  camera.fy *= focal_scale;
  replay::PointTriangulator triangulator(options);
  std::uint64_t next_id = 0;
  std::map<std::uint64_t, std::uint32_t> views_of;  // id -> views at its last publication
  Errors errors;
  for (std::size_t i = 0; i < dataset->size(); i += 3) {
    const LoadedFrame frame = dataset->load(i);
    std::vector<replay::TriangulatedPoint> points;
    std::vector<replay::KeyframeObservation> observations;
    triangulator.add_keyframe(*frame.T_world_cam_gt, camera, frame.color.view(), next_id, points, observations);
    for (const replay::TriangulatedPoint& p : points) {
      EXPECT_GE(p.views, static_cast<std::uint32_t>(options.min_views));
      // A first publication takes a fresh id; an update names one published before, with more views.
      const auto known = views_of.find(p.id);
      EXPECT_EQ(p.first_publication, known == views_of.end()) << p.id;
      if (known != views_of.end()) {
        EXPECT_GT(p.views, known->second);
      }
      EXPECT_LT(p.id, next_id);
      views_of[p.id] = p.views;
    }
    const sdk::SE3 T_cam_world = frame.T_world_cam_gt->inverse();
    for (const replay::KeyframeObservation& o : observations) {
      EXPECT_TRUE(views_of.count(o.id)) << "an observation of an unpublished landmark";
      const int u = static_cast<int>(std::lround(o.pixel.x())), v = static_cast<int>(std::lround(o.pixel.y()));
      const float z_gt = frame.depth.at(u, v);
      if (!(z_gt > 0)) continue;
      const double z = (T_cam_world * o.position_world).z();
      errors.relative_depth.push_back(std::abs(z - z_gt) / z_gt);
    }
  }
  errors.published = views_of.size();
  EXPECT_EQ(errors.published, triangulator.published());
  EXPECT_EQ(next_id, triangulator.published());
  return errors;
}

TEST(PointTriangulator, PointsLieOnTheSurfaceOfExactData) {
  const Errors e = run_sequence(1.0);
  ASSERT_GT(e.published, 3000u);
  ASSERT_GT(e.relative_depth.size(), 5000u);
  // At 320 px (f 228 px) FAST corners sit on whole pixels: ~0.4 px of disparity error over two
  // views. At the smallest parallax allowed (1 deg) that is 10 % of the depth, at 3 deg 3 %:
  // measured median 3.6 %, 90th percentile 12.3 % (at 640 px and keyframes 6 frames apart:
  // 1.5 % / 4.5 %).
  const double median = quantile(e.relative_depth, 0.5), p90 = quantile(e.relative_depth, 0.9);
  EXPECT_LT(median, 0.05);
  EXPECT_LT(p90, 0.16);
  RecordProperty("median_relative_depth_error", std::to_string(median));
  RecordProperty("p90_relative_depth_error", std::to_string(p90));
}

TEST(PointTriangulator, AWrongFocalLengthShowsInTheDepths) {
  const Errors right = run_sequence(1.0), wrong = run_sequence(0.85);
  ASSERT_GT(wrong.relative_depth.size(), 100u);
  EXPECT_GT(quantile(wrong.relative_depth, 0.5), 2.0 * quantile(right.relative_depth, 0.5));
}

TEST(PointTriangulator, MoreViewsAndParallaxGiveFewerBetterPoints) {
  replay::TriangulatorOptions strict;
  strict.min_views = 4;
  strict.min_parallax_deg = 2;
  const Errors loose = run_sequence(1.0), tight = run_sequence(1.0, strict);
  ASSERT_GT(tight.published, 50u);
  EXPECT_LT(tight.published, loose.published);
  EXPECT_LT(quantile(tight.relative_depth, 0.9), quantile(loose.relative_depth, 0.9));
}

// No translation, no depth: a camera that only turns (or stands still) publishes nothing and
// keeps no landmark.
TEST(PointTriangulator, NoBaselineNoPoints) {
  const auto dataset = open_dataset(test::synthetic_rgbd(7, 2, 320, 240));
  const LoadedFrame frame = dataset->load(0);
  replay::TriangulatorOptions options;
  options.min_views = 2;
  replay::PointTriangulator triangulator(options);
  std::uint64_t next_id = 0;
  for (int k = 0; k < 3; ++k) {
    const sdk::SE3 turned = *frame.T_world_cam_gt *
                            sdk::SE3(Eigen::Quaterniond(Eigen::AngleAxisd(0.01 * k, Eigen::Vector3d::UnitY())),
                                     Eigen::Vector3d::Zero());
    std::vector<replay::TriangulatedPoint> points;
    std::vector<replay::KeyframeObservation> observations;
    triangulator.add_keyframe(turned, dataset->camera(), frame.color.view(), next_id, points, observations);
    EXPECT_TRUE(points.empty());
    EXPECT_TRUE(observations.empty());
  }
  EXPECT_EQ(triangulator.landmarks(), 0u);
}

}  // namespace
}  // namespace orbeez
