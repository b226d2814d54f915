// A map point's descriptors (SparseMap::update_descriptor, SparseMap::descriptor_distance): the
// distinctive descriptor is the observation with the least median distance to the others
// (ORB-SLAM2 ComputeDistinctiveDescriptors), so a new appearance (a revisit from another side, at
// another scale) does not become the point's face until it is the majority; with
// `point_recent_descriptor` the point also keeps its newest keyframe observation's descriptor and
// a projection search accepts a feature near either. Exact construction: four keyframes see one
// point, three with one appearance (A, and A with 8 and 12 bits flipped), the newest with an
// unrelated one (B); a frame shows B with 5 bits flipped where the point projects. When local BA
// drops the newest observation (an outlier), its descriptor stops standing for the point.
#include <random>

#include <gtest/gtest.h>

#include "matching.h"
#include "orb_features.h"
#include "sparse_map.h"
#include "system_options.h"
#include "track_frame.h"

namespace orbeez::orb {
namespace {

Descriptor random_descriptor(std::mt19937_64& rng) {
  Descriptor d;
  for (auto& w : d) w = rng();
  return d;
}

Descriptor flip_bits(Descriptor d, int bits) {
  for (int b = 0; b < bits; ++b) d[static_cast<std::size_t>(b % 4)] ^= std::uint64_t{1} << (7 * b % 64);
  return d;
}

sdk::SE3 camera_at(double x) { return sdk::SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(-x, 0, 0)); }

Keypoint keypoint_at(const Eigen::Vector2d& uv) {
  Keypoint kp;
  kp.pixel = kp.undistorted = uv.cast<float>();
  kp.level = 0;
  return kp;
}

struct Result {
  Descriptor distinctive{};
  int distinctive_to_first_look = 256;
  int distance_to_new_look = 256;
  int matches = 0;
  int matched_point = kNoPoint;
  int distance_after_erase = 256;
};

Result run(bool keep_recent) {
  SystemOptions options;
  options.sensor = SensorMode::monocular;
  const OrbExtractor extractor(options.orb);
  sdk::Camera cam;  // pinhole by default
  cam.width = 640, cam.height = 480, cam.fx = cam.fy = 500, cam.cx = 319.5, cam.cy = 239.5;
  const Calibration calibration = make_calibration(cam, extractor, false, options);

  std::mt19937_64 rng(5);
  const Descriptor a = random_descriptor(rng), b = random_descriptor(rng);
  const Descriptor looks[4] = {a, flip_bits(a, 8), flip_bits(a, 12), b};
  SparseMap map;
  map.keep_recent_descriptor = keep_recent;
  const Eigen::Vector3d x_world(0.1, -0.05, 3.0);
  MapPoint& point = map.add_point(x_world, looks[0], 0);
  const int pid = point.id;
  for (int k = 0; k < 4; ++k) {
    KeyframeData& kf = map.add_keyframe();
    kf.T_cam_world = camera_at(0.02 * k);
    kf.features.keypoints.push_back(keypoint_at(calibration.K.project(kf.T_cam_world * x_world)));
    kf.features.descriptors.push_back(looks[k]);
    kf.depth.assign(1, 0.f);
    kf.map_points.assign(1, kNoPoint);
    map.add_observation(pid, kf.id, 0);
    map.update_normal_and_depth(pid, calibration);
    map.update_descriptor(pid);
  }

  TrackFrame current;
  current.T_cam_world = camera_at(0.09);
  const Descriptor new_look = flip_bits(b, 5);
  current.features.keypoints.push_back(keypoint_at(calibration.K.project(current.T_cam_world * x_world)));
  current.features.descriptors.push_back(new_look);
  current.features.build_grid(calibration.bounds_min, calibration.bounds_max);
  current.depth.assign(1, 0.f);
  current.map_points.assign(1, kNoPoint);
  current.outlier.assign(1, false);

  Result r;
  r.distinctive = map.point(pid).descriptor;
  r.distinctive_to_first_look = hamming(r.distinctive, looks[0]);
  r.distance_to_new_look = map.descriptor_distance(map.point(pid), new_look);
  ProjectedPoint projected;
  const Eigen::Vector3d centre = current.camera_center();
  EXPECT_TRUE(project_if_visible(map.point(pid), calibration, current.T_cam_world, centre, 0.5f, projected));
  r.matches = search_by_projection_points(map, calibration, current, {projected}, 1.0f);
  r.matched_point = current.map_points[0];
  map.erase_observation(pid, 3);
  EXPECT_FALSE(map.point(pid).bad) << "three observations stay";
  r.distance_after_erase = map.descriptor_distance(map.point(pid), new_look);
  return r;
}

TEST(MapPointDescriptors, TheRecentDescriptorMatchesANewAppearanceTheDistinctiveOneRefuses) {
  const Result off = run(false);
  const Result on = run(true);
  // The distinctive descriptor is one of the three alike observations either way (median
  // distances: A's looks 4-12 to each other, ~128 to B; B ~128 to all).
  EXPECT_EQ(off.distinctive, on.distinctive);
  EXPECT_LE(off.distinctive_to_first_look, 12);
  // Without the recent descriptor the new look is a stranger (> TH_HIGH = 100) and is refused.
  EXPECT_GT(off.distance_to_new_look, kDescriptorHigh);
  EXPECT_EQ(off.matches, 0);
  EXPECT_EQ(off.matched_point, kNoPoint);
  // With it the new look is 5 bits from the newest observation and matches the point.
  EXPECT_EQ(on.distance_to_new_look, 5);
  EXPECT_EQ(on.matches, 1);
  EXPECT_EQ(on.matched_point, 0);
  // Without B's observation the point looks like A again.
  EXPECT_GT(on.distance_after_erase, kDescriptorHigh);
  EXPECT_EQ(on.distance_after_erase, off.distance_after_erase);
}

}  // namespace
}  // namespace orbeez::orb
