// Loop verification and correction geometry against exact ground truth: Horn/Umeyama alignment,
// Sim3 / SE3 RANSAC with outliers and its refinement, and the Sim3 pose graph closing a drifted
// circle of keyframes.
#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "pose_graph.h"
#include "sim3.h"

namespace orbeez::orb::loop {
namespace {

constexpr double kPi = 3.14159265358979323846;

Eigen::Quaterniond rotation(double rx, double ry, double rz) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(rx, Eigen::Vector3d::UnitX()) * Eigen::AngleAxisd(ry, Eigen::Vector3d::UnitY()) *
                            Eigen::AngleAxisd(rz, Eigen::Vector3d::UnitZ()));
}

double angle_between(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) { return a.angularDistance(b); }

TEST(OrbLoopSim3, HornAlignmentRecoversSimilarityAndRigidTransforms) {
  std::mt19937_64 rng(1);
  std::normal_distribution<double> n(0, 1);
  const Sim3 truth(rotation(0.3, -0.5, 0.9), Eigen::Vector3d(0.4, -1.2, 2.0), 1.7);
  std::vector<Eigen::Vector3d> x, y;
  for (int i = 0; i < 20; ++i) {
    x.emplace_back(n(rng), n(rng), n(rng) + 4);
    y.push_back(truth * x.back());
  }
  Sim3 S;
  ASSERT_TRUE(align_points(x, y, true, S));
  EXPECT_NEAR(S.s, 1.7, 1e-9);
  EXPECT_LT(angle_between(S.q, truth.q), 1e-9);
  EXPECT_LT((S.t - truth.t).norm(), 1e-9);
  // Without scale on a rigid motion: exact too.
  const Sim3 rigid(rotation(-0.2, 0.1, 0.4), Eigen::Vector3d(1, 2, 3), 1.0);
  for (std::size_t i = 0; i < x.size(); ++i) y[i] = rigid * x[i];
  ASSERT_TRUE(align_points(x, y, false, S));
  EXPECT_DOUBLE_EQ(S.s, 1.0);
  EXPECT_LT(angle_between(S.q, rigid.q), 1e-9);
  EXPECT_LT((S.t - rigid.t).norm(), 1e-9);
  // Degenerate input: collinear points, too few points.
  std::vector<Eigen::Vector3d> line{{0, 0, 1}, {0, 0, 2}, {0, 0, 3}, {0, 0, 4}};
  EXPECT_FALSE(align_points(line, line, true, S));
  EXPECT_FALSE(align_points({x[0], x[1]}, {y[0], y[1]}, true, S));
}

struct TwoViewScene {
  PinholeK K{500, 500, 320, 240, 0};
  std::vector<Sim3Match> matches;
  Sim3 S_12;  // truth
};

// Points in front of camera 1; camera 2 sees them through S_12^-1 with a scale change (the two
// keyframes' maps differ by scale drift, as a monocular loop does). `outliers` matches get the
// point of another match in camera 2.
TwoViewScene make_scene(double scale, int count, int outliers, double pixel_noise, std::uint64_t seed) {
  TwoViewScene s;
  s.S_12 = Sim3(rotation(0.05, 0.3, -0.02), Eigen::Vector3d(0.3, 0.05, -0.1), scale);
  const Sim3 S_21 = s.S_12.inverse();
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  std::normal_distribution<double> noise(0, pixel_noise);
  while (static_cast<int>(s.matches.size()) < count) {
    Sim3Match m;
    m.p1 = Eigen::Vector3d(1.5 * u(rng), 1.0 * u(rng), 3 + u(rng));
    m.p2 = S_21 * m.p1;
    if (m.p2.z() < 0.5) continue;
    m.pixel1 = s.K.project(m.p1) + Eigen::Vector2d(noise(rng), noise(rng));
    m.pixel2 = s.K.project(m.p2) + Eigen::Vector2d(noise(rng), noise(rng));
    if (m.pixel1.x() < 0 || m.pixel1.x() > 640 || m.pixel2.x() < 0 || m.pixel2.x() > 640) continue;
    s.matches.push_back(m);
  }
  for (int i = 0; i < outliers; ++i) {
    Sim3Match& m = s.matches[static_cast<std::size_t>(i)];
    m.p2 = s.matches[static_cast<std::size_t>(count - 1 - i)].p2 + Eigen::Vector3d(0.3, -0.2, 0.1);
    m.pixel2 = s.K.project(m.p2);
  }
  return s;
}

TEST(OrbLoopSim3, RansacRejectsOutliersAndRefinementRecoversTheScale) {
  const TwoViewScene scene = make_scene(0.8, 120, 40, 0.5, 3);
  Sim3Options o;
  o.seed = 5;
  const Sim3Result r = estimate_sim3_ransac(scene.K, scene.matches, o);
  ASSERT_TRUE(r.success) << r.failure;
  // Every planted outlier is rejected, nearly every true match kept.
  for (int i : r.inliers) EXPECT_GE(i, 40) << "outlier " << i << " accepted";
  EXPECT_GE(r.inliers.size(), 75u);
  Sim3 S = r.S_12;
  std::vector<bool> inlier(scene.matches.size(), false);
  for (int i : r.inliers) inlier[static_cast<std::size_t>(i)] = true;
  const int kept = refine_sim3(scene.K, scene.matches, S, inlier, false);
  EXPECT_GE(kept, 75);
  EXPECT_NEAR(S.s, 0.8, 0.01);
  EXPECT_LT(angle_between(S.q, scene.S_12.q), 0.2 * kPi / 180);
  EXPECT_LT((S.t - scene.S_12.t).norm(), 0.02);
  // RGB-D: the same scene without scale change, scale fixed.
  const TwoViewScene rigid = make_scene(1.0, 80, 20, 0.5, 4);
  o.fix_scale = true;
  const Sim3Result rr = estimate_sim3_ransac(rigid.K, rigid.matches, o);
  ASSERT_TRUE(rr.success) << rr.failure;
  EXPECT_DOUBLE_EQ(rr.S_12.s, 1.0);
  EXPECT_LT((rr.S_12.t - rigid.S_12.t).norm(), 0.03);
}

TEST(OrbLoopSim3, RandomMatchesFailVerification) {
  // All matches wrong (a false loop candidate): RANSAC must not find a consensus.
  TwoViewScene scene = make_scene(1.0, 100, 0, 0.5, 8);
  std::mt19937_64 rng(2);
  std::shuffle(scene.matches.begin(), scene.matches.end(), rng);
  std::vector<Eigen::Vector3d> p2;
  std::vector<Eigen::Vector2d> px2;
  for (const Sim3Match& m : scene.matches) {
    p2.push_back(m.p2);
    px2.push_back(m.pixel2);
  }
  std::rotate(p2.begin(), p2.begin() + 37, p2.end());
  std::rotate(px2.begin(), px2.begin() + 37, px2.end());
  for (std::size_t i = 0; i < scene.matches.size(); ++i) {
    scene.matches[i].p2 = p2[i];
    scene.matches[i].pixel2 = px2[i];
  }
  const Sim3Result r = estimate_sim3_ransac(scene.K, scene.matches, Sim3Options{});
  EXPECT_FALSE(r.success);
  EXPECT_FALSE(r.failure.empty());
}

// A circle of 40 keyframes (world -> camera Sim3 poses) whose odometry drifted in yaw and scale:
// the pose graph with odometry edges and one loop edge (last -> first, from the ground truth)
// must remove most of the error at the far end of the loop.
TEST(OrbLoopPoseGraph, LoopEdgeRemovesAccumulatedYawAndScaleDrift) {
  const int n = 40;
  std::vector<Sim3> truth, drifted;
  Sim3 T_drift;  // accumulated drift of odometry
  for (int k = 0; k < n; ++k) {
    const double a = 2 * kPi * k / n;
    // Camera on a circle of radius 2 looking outward (T_world_cam), then world -> camera.
    const Eigen::Quaterniond R_wc(Eigen::AngleAxisd(-a, Eigen::Vector3d::UnitY()));
    const Eigen::Vector3d c(2 * std::sin(a), 0, 2 * std::cos(a));
    truth.push_back(Sim3(R_wc, c, 1.0).inverse());
  }
  // Odometry with drift: each relative motion rotated by 0.4 deg and scaled by 0.99.
  drifted.push_back(truth[0]);
  std::vector<Sim3> odometry;  // S_{k,k-1} measured
  for (int k = 1; k < n; ++k) {
    Sim3 rel = truth[static_cast<std::size_t>(k)] * truth[static_cast<std::size_t>(k - 1)].inverse();
    rel = Sim3(Eigen::Quaterniond(Eigen::AngleAxisd(0.4 * kPi / 180, Eigen::Vector3d::UnitY())), Eigen::Vector3d::Zero(), 1.0) * rel;
    rel.t *= 0.99;
    odometry.push_back(rel);
    drifted.push_back(rel * drifted.back());
  }
  (void)T_drift;
  auto position_error = [&](const std::vector<PoseGraphNode>& nodes) {
    double worst = 0;
    for (int k = 0; k < n; ++k) {
      const Eigen::Vector3d c = nodes[static_cast<std::size_t>(k)].S_cw.inverse().t;
      const Eigen::Vector3d c_true = truth[static_cast<std::size_t>(k)].inverse().t;
      worst = std::max(worst, (c - c_true).norm());
    }
    return worst;
  };
  std::vector<PoseGraphNode> nodes;
  for (const Sim3& S : drifted) nodes.push_back({S, false});
  nodes[0].fixed = true;
  std::vector<PoseGraphEdge> edges;
  for (int k = 1; k < n; ++k) edges.push_back({k, k - 1, odometry[static_cast<std::size_t>(k - 1)], 1.0});
  const double before = position_error(nodes);
  EXPECT_GT(before, 0.2) << "the drift is large enough to matter";
  // Loop edge: the true relative transform between the last and the first keyframe (what the
  // Sim3 verification measures at the revisit).
  edges.push_back({n - 1, 0, truth[static_cast<std::size_t>(n - 1)] * truth[0].inverse(), 1.0});
  PoseGraphOptions o;
  o.iterations = 50;
  const std::vector<PoseGraphNode> initial = nodes;
  PoseGraphResult r = optimize_pose_graph(nodes, edges, o);
  ASSERT_TRUE(r.converged) << r.failure;
  EXPECT_LT(r.final_cost, 0.01 * r.initial_cost);
  const double after = position_error(nodes);
  EXPECT_LT(after, 0.25 * before) << before << " -> " << after;
  // Scale fixed (RGB-D): still a large improvement of the yaw drift.
  std::vector<PoseGraphNode> rigid = initial;
  o.fix_scale = true;
  r = optimize_pose_graph(rigid, edges, o);
  ASSERT_TRUE(r.converged) << r.failure;
  for (const PoseGraphNode& node : rigid) EXPECT_DOUBLE_EQ(node.S_cw.s, 1.0);
  EXPECT_LT(position_error(rigid), 0.6 * before);
}

TEST(OrbLoopPoseGraph, FailureLeavesThePosesUnchanged) {
  std::vector<PoseGraphNode> nodes{{Sim3(), false}, {Sim3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(1, 0, 0), 1), false}};
  const std::vector<PoseGraphEdge> edges{{1, 0, Sim3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(2, 0, 0), 1), 1.0}};
  // No fixed node: refused, nodes untouched.
  PoseGraphResult r = optimize_pose_graph(nodes, edges);
  EXPECT_FALSE(r.converged);
  EXPECT_FALSE(r.failure.empty());
  EXPECT_EQ(nodes[1].S_cw.t, Eigen::Vector3d(1, 0, 0));
  // A non-finite initial pose: refused.
  nodes[0].fixed = true;
  nodes[1].S_cw.t.x() = std::nan("");
  r = optimize_pose_graph(nodes, edges);
  EXPECT_FALSE(r.converged);
  EXPECT_TRUE(std::isnan(nodes[1].S_cw.t.x()));
  // Valid: converges to the measurement.
  nodes[1].S_cw.t.x() = 1;
  r = optimize_pose_graph(nodes, edges);
  ASSERT_TRUE(r.converged) << r.failure;
  EXPECT_NEAR(nodes[1].S_cw.t.x(), 2.0, 1e-6);
}

}  // namespace
}  // namespace orbeez::orb::loop
