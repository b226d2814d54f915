// LoopCloser (src/system/loop_closing.*) on a hand-built sparse map with exact ground truth: a
// camera passes a textured wall (keyframes "A", the first map) and later passes it again
// (keyframes "B") with its trajectory drifted by a known similarity D, so B holds a second copy of
// every wall point (x_B = D x) and shares none with A, as after a lap without loop closing. Each
// keyframe's features are the exact projections of the points it sees, with one random descriptor
// per wall point shared by both copies. The full chain runs: indexing, detection, Sim3 / SE3
// verification, pose graph, fusion. Checked against the ground truth:
//  - the drift is corrected (B keyframes back at their true poses, scale included for monocular);
//  - duplicated points across the loop are fused: each B copy resolves to its A twin, whose
//    observations are the sum of both (none lost, none doubled);
//  - after a monocular reset (keyframes 0, 1 retired, SparseMap::origin_keyframe = 2) the pose
//    graph holds the origin keyframe fixed (not keyframe 0, not the loop keyframe) and leaves the
//    retired keyframes alone;
//  - a solve that fails (non-finite loop transform) leaves poses and points exactly as they were
//    and logs one warning; a cancelled solve (stop requested) changes nothing and is not a warning;
//  - the global BA after the loop (LocalMapper prepare / solve / apply, as OrbSystem runs it with
//    the map unlocked during the solve) carries its correction to keyframes and points tracking
//    added while it solved: they end at their true poses / positions, and corrections are emitted.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "local_mapper.h"
#include "loop_closing.h"
#include "orb_features.h"
#include "sparse_map.h"
#include "system_options.h"

namespace orbeez::orb {
namespace {

constexpr int kPerPass = 7;       // keyframes per pass
constexpr int kWallPoints = 400;

struct LoggedLine {
  int level;
  std::string text;
};

// The scene and the map built from it.
struct Scene {
  SystemOptions options;
  std::unique_ptr<OrbExtractor> extractor;
  Calibration calibration;
  SparseMap map;
  std::vector<Eigen::Vector3d> wall;     // true positions
  std::vector<Descriptor> descriptors;   // per wall point (both copies share it)
  std::vector<sdk::SE3> true_T_cw;       // per keyframe (retired ones included)
  std::vector<int> point_a, point_b;     // wall point -> map point of each pass (-1: unseen)
  int retired = 0, first_a = 0, first_b = 0;
  loop::Sim3 drift;                      // B's world = drift * true world
  std::vector<LoggedLine> lines;

  int keyframes() const { return static_cast<int>(map.keyframes.size()); }
};

sdk::SE3 camera_at(double x) {
  // Looking along +z at the wall, a slight turn so the passes are not pure translations.
  const Eigen::Quaterniond q(Eigen::AngleAxisd(0.02 * x, Eigen::Vector3d::UnitY()));
  const Eigen::Vector3d centre(x, 0.05 * x, 0);
  return sdk::SE3(q.conjugate(), -(q.conjugate() * centre));
}

// Builds retired keyframes (a map abandoned by a reset), then pass A at the true poses, then
// pass B with the drifted poses and its own copies of the points. `mono`: Sim3 drift with scale.
void build(Scene& s, bool mono, int retired) {
  s.options.loop_closing = true;
  s.options.loop_consistency = 1;  // one pass of each place: accept at the first detection
  s.options.seed = 3;
  s.options.sensor = mono ? SensorMode::monocular : SensorMode::rgbd;
  s.extractor = std::make_unique<OrbExtractor>(s.options.orb);
  sdk::Camera cam;
  cam.model = sdk::CameraModel::pinhole;
  cam.width = 640;
  cam.height = 480;
  cam.fx = cam.fy = 500;
  cam.cx = 319.5;
  cam.cy = 239.5;
  s.calibration = make_calibration(cam, *s.extractor, !mono, s.options);
  s.retired = retired;
  s.first_a = retired;
  s.first_b = retired + kPerPass;
  s.drift = loop::Sim3(Eigen::Quaterniond(Eigen::AngleAxisd(0.06, Eigen::Vector3d::UnitY())),
                       Eigen::Vector3d(0.25, -0.05, 0.15), mono ? 1.15 : 1.0);

  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> ux(-2.0, 2.6), uy(-1.3, 1.3), uz(3.0, 4.5);
  std::vector<Descriptor> desc(kWallPoints);
  for (int j = 0; j < kWallPoints; ++j) {
    s.wall.emplace_back(ux(rng), uy(rng), uz(rng));
    for (auto& w : desc[static_cast<std::size_t>(j)]) w = rng();
  }
  s.point_a.assign(kWallPoints, kNoPoint);
  s.point_b.assign(kWallPoints, kNoPoint);
  s.descriptors = desc;

  const int total = retired + 2 * kPerPass;
  for (int k = 0; k < total; ++k) {
    KeyframeData& kf = s.map.add_keyframe();
    const bool pass_b = k >= s.first_b;
    const double x = 0.1 * (k < s.first_a ? k : (k - s.first_a) % kPerPass);
    const sdk::SE3 T_true = camera_at(x);
    s.true_T_cw.push_back(T_true);
    kf.frame_index = static_cast<std::uint64_t>(10 * k);
    kf.timestamp = 0.1 * k;
    // B's estimate: T_est (D x) = sigma * T_true x for every x  =>  R_e = R R_d^T, t_e = sigma t - R_e t_d.
    if (pass_b) {
      const Eigen::Matrix3d Re = T_true.rotation().toRotationMatrix() * s.drift.q.toRotationMatrix().transpose();
      kf.T_cam_world = sdk::SE3(Eigen::Quaterniond(Re), s.drift.s * T_true.translation() - Re * s.drift.t);
    } else {
      kf.T_cam_world = T_true;
    }
    kf.published_T_world_cam = kf.T_cam_world.inverse();
    if (k < s.first_a) {
      kf.retired = true;  // the map a reset abandoned: no points, no edges
      continue;
    }
    std::vector<int> seen;
    for (int j = 0; j < kWallPoints; ++j) {
      const Eigen::Vector3d pc = T_true * s.wall[static_cast<std::size_t>(j)];
      const Eigen::Vector2d uv = s.calibration.K.project(pc);
      if (pc.z() <= 0 || uv.x() < 20 || uv.y() < 20 || uv.x() > cam.width - 20 || uv.y() > cam.height - 20) continue;
      Keypoint kp;
      kp.pixel = kp.undistorted = uv.cast<float>();
      kp.level = 0;
      kp.response = 1;
      kf.features.keypoints.push_back(kp);
      kf.features.descriptors.push_back(desc[static_cast<std::size_t>(j)]);
      kf.depth.push_back(mono ? 0.f : static_cast<float>(pc.z()));
      seen.push_back(j);
    }
    kf.features.build_grid(s.calibration.bounds_min, s.calibration.bounds_max);
    kf.map_points.assign(kf.features.size(), kNoPoint);
    std::vector<int>& owner = pass_b ? s.point_b : s.point_a;
    for (std::size_t f = 0; f < seen.size(); ++f) {
      const int j = seen[f];
      int& pid = owner[static_cast<std::size_t>(j)];
      if (pid == kNoPoint) {
        const Eigen::Vector3d x = pass_b ? s.drift * s.wall[static_cast<std::size_t>(j)] : s.wall[static_cast<std::size_t>(j)];
        pid = s.map.add_point(x, desc[static_cast<std::size_t>(j)], k).id;
      }
      s.map.add_observation(pid, k, static_cast<int>(f));
    }
  }
  s.map.origin_keyframe = s.first_a;
  for (MapPoint& p : s.map.points) {
    s.map.update_descriptor(p.id);
    s.map.update_normal_and_depth(p.id, s.calibration);
  }
  for (int k = s.first_a; k < total; ++k) s.map.update_connections(k);
  // The trajectory joins the passes (spanning tree A_last -> B_first), so the loop error has
  // somewhere else to go than the loop edges.
  KeyframeData& b0 = s.map.keyframe(s.first_b);
  if (b0.parent >= 0) {
    auto& siblings = s.map.keyframe(b0.parent).children;
    siblings.erase(std::remove(siblings.begin(), siblings.end(), s.first_b), siblings.end());
  }
  b0.parent = s.first_b - 1;
  s.map.keyframe(s.first_b - 1).children.push_back(s.first_b);
}

// Indexes every keyframe in order (as local mapping hands them over); the first verified loop.
bool find_loop(Scene& s, LoopCloser& closer, LoopCorrection& correction) {
  closer.set_log([&s](int level, const std::string& text) { s.lines.push_back({level, text}); });
  for (int k = 0; k < s.keyframes(); ++k)
    if (closer.process_keyframe(k, correction)) return true;
  return false;
}

int count_level(const Scene& s, int level) {
  int n = 0;
  for (const LoggedLine& l : s.lines) n += l.level == level;
  return n;
}

double centre_error(const Scene& s, int k) {
  return (s.map.keyframe(k).camera_center() - s.true_T_cw[static_cast<std::size_t>(k)].inverse().translation()).norm();
}

// Max centre error of pass B and of the whole map in a frame where the origin is at its truth.
double max_b_error(const Scene& s) {
  double e = 0;
  for (int k = s.first_b; k < s.keyframes(); ++k) e = std::max(e, centre_error(s, k));
  return e;
}

void expect_closes_and_fuses(bool mono, int retired) {
  Scene s;
  build(s, mono, retired);
  LoopCloser closer(s.options, s.calibration, s.map);
  LoopCorrection c;
  ASSERT_TRUE(find_loop(s, closer, c)) << "the revisit is detected and verified";
  EXPECT_GE(c.query, s.first_b);
  EXPECT_LT(c.loop, s.first_b);
  EXPECT_GE(c.loop, s.first_a) << "never a retired keyframe";
  // The verified transform is the drift between the two cameras' frames: scale sigma (mono).
  EXPECT_NEAR(c.S_query_loop.s, s.drift.s, 0.01);

  const double b_before = max_b_error(s);
  std::vector<sdk::SE3> before;
  for (const KeyframeData& kf : s.map.keyframes) before.push_back(kf.T_cam_world);
  std::vector<std::size_t> obs_a(kWallPoints, 0), obs_b(kWallPoints, 0);
  for (int j = 0; j < kWallPoints; ++j) {
    if (s.point_a[static_cast<std::size_t>(j)] != kNoPoint) obs_a[static_cast<std::size_t>(j)] = s.map.point(s.point_a[static_cast<std::size_t>(j)]).observations.size();
    if (s.point_b[static_cast<std::size_t>(j)] != kNoPoint) obs_b[static_cast<std::size_t>(j)] = s.map.point(s.point_b[static_cast<std::size_t>(j)]).observations.size();
  }

  closer.prepare_correction(c);
  closer.solve_correction(c);
  ASSERT_TRUE(c.result.converged) << c.result.failure;
  const std::vector<int> moved = closer.apply_correction(c);
  EXPECT_EQ(closer.stats().closed, 1);
  EXPECT_EQ(count_level(s, 2), 0) << "no warning";

  // Anchor: the current map's origin keyframe did not move at all; retired keyframes neither, and
  // they are not reported as moved.
  const sdk::SE3& origin = s.map.keyframe(s.first_a).T_cam_world;
  EXPECT_EQ((origin.translation() - before[static_cast<std::size_t>(s.first_a)].translation()).norm(), 0.0);
  EXPECT_EQ(sdk::rotation_angle(origin.rotation() * before[static_cast<std::size_t>(s.first_a)].rotation().conjugate()), 0.0);
  for (int k = 0; k < s.first_a; ++k) {
    EXPECT_EQ((s.map.keyframe(k).T_cam_world.translation() - before[static_cast<std::size_t>(k)].translation()).norm(), 0.0);
    EXPECT_EQ(std::count(moved.begin(), moved.end(), k), 0) << "retired keyframe " << k << " reported moved";
  }
  // The drift is corrected: pass B back near its true poses (pass A started there).
  const double b_after = max_b_error(s);
  double a_after = 0;
  for (int k = s.first_a; k < s.first_b; ++k) a_after = std::max(a_after, centre_error(s, k));
  std::printf("%s, %d retired: B centre error %.4f -> %.4f m, A %.4f m, %zu keyframes moved\n", mono ? "mono" : "rgbd",
              retired, b_before, b_after, a_after, moved.size());
  // One spanning-tree edge (A_last -> B_first) still holds the drifted relative pose against the
  // loop edges, so the solve is a compromise: measured B 0.30 -> 0.05 m (RGB-D), 0.36 -> 0.05 m
  // (mono), A moving 3-4 cm.
  EXPECT_GT(b_before, 0.2);
  EXPECT_LT(b_after, 0.25 * b_before);
  EXPECT_LT(a_after, 0.15 * b_before);

  // Fusion: each B copy of a wall point seen by both passes resolves to the A point, and the
  // survivor's observations are both passes' (keyframes of A and B are distinct, so none can be
  // dropped as a repeat).
  int both = 0, fused = 0, sum_ok = 0, wrong = 0;
  for (int j = 0; j < kWallPoints; ++j) {
    const int a = s.point_a[static_cast<std::size_t>(j)], b = s.point_b[static_cast<std::size_t>(j)];
    if (a == kNoPoint || b == kNoPoint) continue;
    ++both;
    const int ra = s.map.resolve(a), rb = s.map.resolve(b);
    if (rb != b && rb != ra) ++wrong;  // merged, but not into its own twin
    if (ra == kNoPoint || ra != rb) continue;
    ++fused;
    const std::size_t n = s.map.point(ra).observations.size();
    if (n == obs_a[static_cast<std::size_t>(j)] + obs_b[static_cast<std::size_t>(j)]) {
      ++sum_ok;
    } else {
      ADD_FAILURE() << "wall point " << j << ": " << n << " observations after fusion, " << obs_a[static_cast<std::size_t>(j)]
                       << " + " << obs_b[static_cast<std::size_t>(j)] << " before";
    }
  }
  std::printf("  %d of %d duplicated points fused, %d with the observations of both\n", fused, both, sum_ok);
  EXPECT_GT(both, 100);
  // Measured 367 of 398: fusion by projection after the correction gates on the reprojection
  // error, and the compromise poses above put some copies outside the gate.
  EXPECT_GE(fused, 0.85 * both);
  EXPECT_EQ(wrong, 0);
  EXPECT_EQ(sum_ok, fused);
  // Every keyframe's feature now points at a live point seen by both passes where fused.
  for (int k = s.first_b; k < s.keyframes(); ++k)
    for (int pid : s.map.keyframe(k).map_points)
      if (pid != kNoPoint) {
        EXPECT_FALSE(s.map.point(pid).bad) << "keyframe " << k << " kept a fused-away point";
      }
}

TEST(OrbLoopClosing, RgbdLoopCorrectsDriftAndFusesDuplicates) { expect_closes_and_fuses(false, 0); }
TEST(OrbLoopClosing, MonocularSim3LoopCorrectsScaleDriftAndFusesDuplicates) { expect_closes_and_fuses(true, 0); }
TEST(OrbLoopClosing, AfterAMonocularResetThePoseGraphHoldsTheOriginKeyframe) { expect_closes_and_fuses(true, 2); }

// Poses and points bit for bit.
struct Snapshot {
  std::vector<sdk::SE3> poses;
  std::vector<Eigen::Vector3d> points;
  std::vector<char> bad;
  explicit Snapshot(const SparseMap& map) {
    for (const KeyframeData& kf : map.keyframes) poses.push_back(kf.T_cam_world);
    for (const MapPoint& p : map.points) {
      points.push_back(p.position);
      bad.push_back(p.bad ? 1 : 0);
    }
  }
  void expect_same(const SparseMap& map) const {
    Snapshot now(map);
    ASSERT_EQ(now.poses.size(), poses.size());
    for (std::size_t k = 0; k < poses.size(); ++k) {
      EXPECT_EQ(now.poses[k].translation(), poses[k].translation()) << "keyframe " << k;
      EXPECT_EQ(now.poses[k].rotation().coeffs(), poses[k].rotation().coeffs()) << "keyframe " << k;
    }
    ASSERT_EQ(now.points.size(), points.size());
    for (std::size_t i = 0; i < points.size(); ++i) {
      EXPECT_EQ(now.points[i], points[i]) << "point " << i;
      EXPECT_EQ(now.bad[i], bad[i]) << "point " << i;
    }
  }
};

TEST(OrbLoopClosing, AFailedSolveLeavesTheTrajectoryAsItWasAndWarnsOnce) {
  Scene s;
  build(s, true, 2);
  LoopCloser closer(s.options, s.calibration, s.map);
  LoopCorrection c;
  ASSERT_TRUE(find_loop(s, closer, c));
  const Snapshot before(s.map);
  const std::size_t lines_before = s.lines.size();
  c.S_query_loop.t.x() = std::nan("");  // a broken loop transform: the graph has non-finite nodes
  closer.prepare_correction(c);
  closer.solve_correction(c);
  EXPECT_FALSE(c.result.converged);
  EXPECT_FALSE(c.result.cancelled);
  EXPECT_TRUE(closer.apply_correction(c).empty());
  before.expect_same(s.map);
  EXPECT_EQ(closer.stats().failed_solves, 1);
  EXPECT_EQ(closer.stats().closed, 0);
  ASSERT_EQ(s.lines.size(), lines_before + 1);
  EXPECT_EQ(s.lines.back().level, 2);
  EXPECT_NE(s.lines.back().text.find("did not converge"), std::string::npos) << s.lines.back().text;
  EXPECT_NE(s.lines.back().text.find("trajectory left unchanged"), std::string::npos);
}

TEST(OrbLoopClosing, ACancelledSolveChangesNothingAndIsNoWarning) {
  Scene s;
  build(s, false, 0);
  LoopCloser closer(s.options, s.calibration, s.map);
  LoopCorrection c;
  ASSERT_TRUE(find_loop(s, closer, c));
  const Snapshot before(s.map);
  closer.prepare_correction(c);
  int polls = 0;
  closer.solve_correction(c, [&polls] {
    ++polls;
    return true;  // shutdown already requested
  });
  EXPECT_TRUE(c.result.cancelled);
  EXPECT_FALSE(c.result.converged);
  EXPECT_EQ(polls, 1) << "stops at the first iteration";
  EXPECT_TRUE(closer.apply_correction(c).empty());
  before.expect_same(s.map);
  EXPECT_EQ(closer.stats().failed_solves, 0);
  EXPECT_EQ(count_level(s, 2), 0);
}

// Keyframes a reset retired after they were indexed are never loop or relocalization candidates.
TEST(OrbLoopClosing, RetiredKeyframesAreNoCandidates) {
  Scene s;
  build(s, true, 0);
  LoopCloser closer(s.options, s.calibration, s.map);
  for (int k = 0; k < s.first_b; ++k) {
    LoopCorrection c;
    EXPECT_FALSE(closer.process_keyframe(k, c));
  }
  const std::vector<Descriptor>& query = s.map.keyframe(s.first_a + 2).features.descriptors;
  std::vector<int> before = closer.relocalization_candidates(query, 3);
  ASSERT_FALSE(before.empty());
  EXPECT_EQ(before.front(), s.first_a + 2);
  for (int k = s.first_a; k < s.first_b; ++k) s.map.keyframe(k).retired = true;
  EXPECT_TRUE(closer.relocalization_candidates(query, 3).empty());
  // And no loop against them: pass B finds nothing to close.
  for (int k = s.first_b; k < s.keyframes(); ++k) {
    LoopCorrection c;
    EXPECT_FALSE(closer.process_keyframe(k, c));
  }
  EXPECT_EQ(closer.stats().detected, 0);
}

// What tracking does while the global BA solves with the map unlocked: a keyframe at the true pose
// `T_true`, placed against `parent` as the map holds it now (its pose relative to the parent is
// exact, T_est = T_true T_parent_true^-1 T_parent_est: tracked against the parent's
// neighbourhood), linked to the live map points of the wall points it sees, and (RGB-D) a new
// point from its depth for every third one (`made`: wall point -> point made so far by these
// keyframes, reused by the next one as tracking would match it). Spanning-tree parent: `parent`.
int track_keyframe_during_ba(Scene& s, int parent, const sdk::SE3& T_true, std::vector<int>& made) {
  const sdk::SE3 T_est = T_true * s.true_T_cw[static_cast<std::size_t>(parent)].inverse() * s.map.keyframe(parent).T_cam_world;
  KeyframeData& kf = s.map.add_keyframe();
  const int id = kf.id;
  s.true_T_cw.push_back(T_true);
  kf.frame_index = static_cast<std::uint64_t>(10 * id);
  kf.timestamp = 0.1 * id;
  kf.T_cam_world = T_est;
  kf.published_T_world_cam = T_est.inverse();  // published when created (Tracker::publish_keyframe)
  const bool rgbd = s.calibration.rgbd;
  std::vector<int> seen;
  for (int j = 0; j < kWallPoints; ++j) {
    const Eigen::Vector3d pc = T_true * s.wall[static_cast<std::size_t>(j)];
    const Eigen::Vector2d uv = s.calibration.K.project(pc);
    if (pc.z() <= 0 || uv.x() < 20 || uv.y() < 20 || uv.x() > 620 || uv.y() > 460) continue;
    Keypoint kp;
    kp.pixel = kp.undistorted = uv.cast<float>();
    kp.level = 0;
    kp.response = 1;
    kf.features.keypoints.push_back(kp);
    kf.features.descriptors.push_back(s.descriptors[static_cast<std::size_t>(j)]);
    kf.depth.push_back(rgbd ? static_cast<float>(pc.z()) : 0.f);
    seen.push_back(j);
  }
  kf.features.build_grid(s.calibration.bounds_min, s.calibration.bounds_max);
  kf.map_points.assign(kf.features.size(), kNoPoint);
  for (std::size_t f = 0; f < seen.size(); ++f) {
    const std::size_t j = static_cast<std::size_t>(seen[f]);
    int pid = made[j];
    if (pid == kNoPoint && rgbd && j % 3 == 0) {  // unmatched: a new point from depth, in the map's frame now
      const Eigen::Vector3d pc = T_true * s.wall[j];
      pid = made[j] = s.map.add_point(T_est.inverse() * pc, s.descriptors[j], id).id;
    }
    if (pid == kNoPoint) {
      const int b = s.point_b[j] != kNoPoint ? s.map.resolve(s.point_b[j]) : kNoPoint;
      pid = b != kNoPoint ? b : (s.point_a[j] != kNoPoint ? s.map.resolve(s.point_a[j]) : kNoPoint);
    }
    if (pid == kNoPoint) continue;
    s.map.add_observation(pid, id, static_cast<int>(f));
    s.map.update_normal_and_depth(pid, s.calibration);
  }
  s.map.update_connections(id);
  // The parent it was tracked against (update_connections picks the strongest covisible one).
  KeyframeData& k = s.map.keyframe(id);
  if (k.parent >= 0) {
    auto& siblings = s.map.keyframe(k.parent).children;
    siblings.erase(std::remove(siblings.begin(), siblings.end(), id), siblings.end());
  }
  k.parent = parent;
  s.map.keyframe(parent).children.push_back(id);
  return id;
}

double rotation_error(const Scene& s, int k) {
  const sdk::SE3& T = s.map.keyframe(k).T_cam_world;
  return sdk::rotation_angle(T.rotation() * s.true_T_cw[static_cast<std::size_t>(k)].rotation().conjugate());
}

// The global BA after a loop solves on a snapshot while tracking adds keyframes to the unlocked
// map (OrbSystem::run_global_ba). Two keyframes made during the solve, C (tracked against the last
// keyframe of pass B) and D (against C), continue pass B. The BA takes the snapshot to the exact
// truth (exact observations; the origin fixes the gauge, RGB-D depth the scale; monocular: the
// truth at the scale the BA ends at), so after apply C and D, whose poses relative to their
// parents are exact, and (RGB-D) their points from depth must be at their truth too, up to the
// BA's own convergence; where they were placed (against pass B as the pose graph left it) is
// centimetres off.
void expect_global_ba_reaches_keyframes_tracked_during_it(bool mono) {
  Scene s;
  build(s, mono, 0);
  LoopCloser closer(s.options, s.calibration, s.map);
  LoopCorrection c;
  ASSERT_TRUE(find_loop(s, closer, c));
  closer.prepare_correction(c);
  closer.solve_correction(c);
  ASSERT_TRUE(c.result.converged) << c.result.failure;
  ASSERT_FALSE(closer.apply_correction(c).empty());
  // Published as the maps hold them now (OrbSystem emits the pose graph's corrections first).
  std::vector<sdk::PoseCorrection> corrections;
  std::vector<int> all;
  for (int k = 0; k < s.keyframes(); ++k) all.push_back(k);
  s.map.publish_corrections(all, corrections);

  LocalMapper mapper(s.options, s.calibration, s.map);
  LocalBaProblem problem = mapper.prepare_bundle_adjustment(-1);  // locked: the snapshot
  ASSERT_FALSE(problem.empty());
  const int before_keyframes = s.keyframes();
  const std::size_t before_points = s.map.points.size();
  EXPECT_EQ(problem.map_keyframes, static_cast<std::size_t>(before_keyframes));
  // Unlocked: tracking makes C and D from the map as it is, the BA solves the snapshot.
  const int last_b = s.keyframes() - 1;
  std::vector<int> made(kWallPoints, kNoPoint);
  const int kc = track_keyframe_during_ba(s, last_b, camera_at(0.1 * kPerPass), made);
  const int kd = track_keyframe_during_ba(s, kc, camera_at(0.1 * (kPerPass + 1)), made);
  ASSERT_EQ(s.map.keyframe(kc).parent, last_b);
  mapper.solve(problem, 30.0);
  ASSERT_TRUE(problem.result.ok) << problem.result.failure;
  const std::vector<int> c_points = [&] {
    std::vector<int> ids;
    for (std::size_t i = before_points; i < s.map.points.size(); ++i) ids.push_back(static_cast<int>(i));
    return ids;
  }();
  if (!mono) {
    ASSERT_GT(c_points.size(), 20u);
  }
  auto point_error = [&](int pid) {
    for (int j = 0; j < kWallPoints; ++j)
      if (made[static_cast<std::size_t>(j)] == pid) return (s.map.point(pid).position - s.wall[static_cast<std::size_t>(j)]).norm();
    return 1e9;
  };
  auto max_point_error = [&] {
    double e = 0;
    for (int pid : c_points) e = std::max(e, point_error(pid));
    return e;
  };
  const Eigen::Vector3d c_centre = s.map.keyframe(kc).camera_center(), d_centre = s.map.keyframe(kd).camera_center();
  const double p_before = max_point_error();

  // Locked again: the solution, then the correction carried down the spanning tree.
  const std::vector<int> moved = mapper.apply(problem);
  // Monocular: nothing fixes the scale but the start, so the BA ends at the truth scaled by some
  // sigma about the origin camera (at the world origin here): T_cw = [R | sigma t]. Fitted on the
  // keyframes it held; the ones made during it must be at the same scaled truth.
  double sigma = 1;
  if (mono) {
    double num = 0, den = 0;
    for (int k = s.first_a; k < before_keyframes; ++k) {
      const Eigen::Vector3d t_true = s.true_T_cw[static_cast<std::size_t>(k)].translation();
      num += s.map.keyframe(k).T_cam_world.translation().dot(t_true);
      den += t_true.squaredNorm();
    }
    sigma = num / den;
  }
  auto true_centre = [&](int k) -> Eigen::Vector3d {
    return sigma * s.true_T_cw[static_cast<std::size_t>(k)].inverse().translation();
  };
  auto error = [&](int k) { return (s.map.keyframe(k).camera_center() - true_centre(k)).norm(); };
  const double c_before = (c_centre - true_centre(kc)).norm(), d_before = (d_centre - true_centre(kd)).norm();
  double b_after = 0, b_rot = 0;
  for (int k = s.first_a; k < before_keyframes; ++k) {
    b_after = std::max(b_after, error(k));
    b_rot = std::max(b_rot, rotation_error(s, k));
  }
  const double c_after = error(kc), d_after = error(kd), p_after = max_point_error();
  std::printf("%s global BA (scale %.5f): snapshot keyframes at truth within %.2e m / %.2e rad; made during the solve: C %.4f -> %.2e m, "
              "D %.4f -> %.2e m (%.2e / %.2e rad), C's %zu points %.4f -> %.2e m\n",
              mono ? "mono" : "rgbd", sigma, b_after, b_rot, c_before, c_after, d_before, d_after, rotation_error(s, kc), rotation_error(s, kd),
              c_points.size(), p_before, p_after);
  // Where tracking put them is off by pass B's residual error after the pose graph.
  EXPECT_GT(c_before, 0.01);
  EXPECT_GT(d_before, 0.01);
  if (!mono) {
    EXPECT_GT(p_before, 0.01);
  }
  EXPECT_LT(b_after, 1e-5) << "the BA itself converges to the truth";
  // Monocular: a keyframe keeps its metric offset from its parent (SE3 propagation, as ORB-SLAM2),
  // so the BA's scale change sigma - 1 remains on the path from the held keyframe: measured
  // sigma 1.00219, C 2.19e-4 m and D 4.38e-4 m off for 0.1 m steps (3.8 cm without propagation).
  auto bound = [&](int k) {
    double path = 0;
    for (int j = k; j > last_b; j = s.map.keyframe(j).parent)
      path += (true_centre(j) - true_centre(s.map.keyframe(j).parent)).norm() / sigma;
    return 1e-5 + 1.01 * std::abs(sigma - 1) * path;
  };
  EXPECT_LT(c_after, bound(kc));
  EXPECT_LT(d_after, bound(kd));
  EXPECT_LT(rotation_error(s, kc), 1e-6);
  EXPECT_LT(rotation_error(s, kd), 1e-6);
  EXPECT_LT(p_after, 1e-5);
  for (int pid : c_points) EXPECT_TRUE(s.map.point(pid).dirty) << "point " << pid << " is emitted again";

  // Both are reported moved, and their corrections (the SDK contract) carry the corrected pose.
  EXPECT_EQ(std::count(moved.begin(), moved.end(), kc), 1);
  EXPECT_EQ(std::count(moved.begin(), moved.end(), kd), 1);
  corrections.clear();
  s.map.publish_corrections(moved, corrections);
  for (int k : {kc, kd}) {
    auto it = std::find_if(corrections.begin(), corrections.end(),
                           [k](const sdk::PoseCorrection& pc) { return pc.keyframe_id == static_cast<std::uint64_t>(k); });
    ASSERT_NE(it, corrections.end()) << "no correction for keyframe " << k;
    EXPECT_LT((it->T_world_cam.translation() - true_centre(k)).norm(), bound(k));
  }
  // The origin (fixed) is not among them; nothing is published twice.
  for (const sdk::PoseCorrection& pc : corrections) EXPECT_NE(pc.keyframe_id, static_cast<std::uint64_t>(s.first_a));
  std::vector<sdk::PoseCorrection> again;
  s.map.publish_corrections(moved, again);
  EXPECT_TRUE(again.empty());
}

TEST(OrbLoopClosing, GlobalBaCorrectionReachesKeyframesTrackedDuringTheSolve) {
  expect_global_ba_reaches_keyframes_tracked_during_it(false);
}
TEST(OrbLoopClosing, MonocularGlobalBaCorrectionReachesKeyframesTrackedDuringTheSolve) {
  expect_global_ba_reaches_keyframes_tracked_during_it(true);
}

// A monocular reset during the solve retires the snapshot's map: apply leaves the retired keyframes
// and the new map (whose origin was never in the problem) as they are.
TEST(OrbLoopClosing, GlobalBaAfterAResetDuringTheSolveChangesNothing) {
  Scene s;
  build(s, true, 0);
  LocalMapper mapper(s.options, s.calibration, s.map);
  LocalBaProblem problem = mapper.prepare_bundle_adjustment(-1);
  ASSERT_FALSE(problem.empty());
  mapper.solve(problem, 30.0);
  ASSERT_TRUE(problem.result.ok) << problem.result.failure;
  // The reset (Tracker::reset_map): every point bad, every keyframe retired, a new origin, and a
  // first keyframe of the new map.
  for (MapPoint& p : s.map.points)
    if (!p.bad) s.map.set_bad(p.id);
  for (KeyframeData& kf : s.map.keyframes) {
    kf.retired = true;
    kf.covisibility.clear();
    kf.ordered_covisible.clear();
  }
  s.map.origin_keyframe = s.keyframes();
  KeyframeData& fresh = s.map.add_keyframe();
  fresh.T_cam_world = camera_at(0.3);
  const Snapshot before(s.map);
  EXPECT_TRUE(mapper.apply(problem).empty());
  before.expect_same(s.map);
}

}  // namespace
}  // namespace orbeez::orb
