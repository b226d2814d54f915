// Dense depth alignment (point-to-plane ICP) on depth maps ray-cast from a synthetic room with
// exact poses, and the relative-pose term it feeds into bundle adjustment.
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include <Eigen/Eigenvalues>
#include <gtest/gtest.h>

#include "geometry_scene.h"
#include "orb_geometry.h"

namespace orbeez::orb::test {
namespace {

constexpr int kWidth = 640, kHeight = 480;

// Inside of a 4 x 3 x 6 m box (walls x = +-2, floor/ceiling y = +-1.5, back wall z = 4.5,
// front z = -1.5) with a sphere and a block standing in it: enough relief that every direction
// of motion changes some point-to-plane distance. `flat_wall_only`: a single wall at z = 2.
struct Room {
  bool flat_wall_only = false;

  // Depth (camera z) of the first surface along the ray through pixel (u, v) of a camera at
  // T_world_cam, or 0.
  double depth(const PinholeK& K, const sdk::SE3& T_world_cam, double u, double v) const {
    const Eigen::Vector3d d_cam((u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0);  // z = 1: t is the depth
    const Eigen::Vector3d o = T_world_cam.translation();
    const Eigen::Vector3d d = T_world_cam.rotation() * d_cam;
    double best = std::numeric_limits<double>::infinity();
    auto plane = [&](int axis, double at) {
      if (std::abs(d(axis)) < 1e-12) return;
      const double t = (at - o(axis)) / d(axis);
      if (t > 1e-6 && t < best) best = t;
    };
    if (flat_wall_only) {
      plane(2, 2.0);
      return std::isfinite(best) ? best : 0.0;
    }
    plane(0, -2.0);
    plane(0, 2.0);
    plane(1, -1.5);
    plane(1, 1.5);
    plane(2, 4.5);
    plane(2, -1.5);
    // Sphere, centre (0.6, 0.4, 3), radius 0.5.
    const Eigen::Vector3d c(0.6, 0.4, 3.0);
    const double a = d.squaredNorm(), b = 2 * d.dot(o - c), cc = (o - c).squaredNorm() - 0.25;
    const double disc = b * b - 4 * a * cc;
    if (disc > 0) {
      const double t = (-b - std::sqrt(disc)) / (2 * a);
      if (t > 1e-6 && t < best) best = t;
    }
    // Axis-aligned block [-1.2, -0.4] x [0.5, 1.5] x [2.2, 3.0] (slab test).
    double t0 = 0, t1 = std::numeric_limits<double>::infinity();
    const Eigen::Vector3d lo(-1.2, 0.5, 2.2), hi(-0.4, 1.5, 3.0);
    bool hit = true;
    for (int k = 0; k < 3 && hit; ++k) {
      if (std::abs(d(k)) < 1e-12) {
        hit = o(k) >= lo(k) && o(k) <= hi(k);
        continue;
      }
      double ta = (lo(k) - o(k)) / d(k), tb = (hi(k) - o(k)) / d(k);
      if (ta > tb) std::swap(ta, tb);
      t0 = std::max(t0, ta);
      t1 = std::min(t1, tb);
      hit = t0 <= t1;
    }
    if (hit && t0 > 1e-6 && t0 < best) best = t0;
    return std::isfinite(best) ? best : 0.0;
  }

  // Depth image; with noise_per_m2 > 0, Gaussian noise of that many metres per square metre of
  // depth (a Kinect v1 is ~1.5-3 mm at 1 m: Khoshelham & Elberink 2012).
  std::vector<float> render(const PinholeK& K, const sdk::SE3& T_world_cam, double noise_per_m2 = 0,
                            unsigned seed = 1) const {
    SceneRng rng(seed);
    std::vector<float> out(static_cast<std::size_t>(kWidth) * kHeight, 0.f);
    for (int v = 0; v < kHeight; ++v) {
      for (int u = 0; u < kWidth; ++u) {
        double d = depth(K, T_world_cam, u, v);
        if (d > 0 && noise_per_m2 > 0) d += rng.normal(noise_per_m2 * d * d);
        out[static_cast<std::size_t>(v) * kWidth + u] = static_cast<float>(d);
      }
    }
    return out;
  }
};

PinholeK depth_camera() {
  PinholeK K;
  K.fx = K.fy = 525;
  K.cx = 319.5;
  K.cy = 239.5;
  return K;
}

double angle_deg(const Eigen::Quaterniond& q) { return Eigen::AngleAxisd(q).angle() / kDegToRad; }

TEST(GeometryDenseAlignment, RecoversAKnownRelativePoseFromAPerturbedStart) {
  const Room room;
  const PinholeK K = depth_camera();
  const sdk::SE3 T_world_ref(Eigen::Quaterniond(Eigen::AngleAxisd(5 * kDegToRad, Eigen::Vector3d::UnitY())),
                             Eigen::Vector3d(0.1, 0.0, 0.0));
  SceneRng rng(7);
  const sdk::SE3 T_world_cur = rng.perturb(T_world_ref, 0.06, 4 * kDegToRad);
  const AlignmentDepth ref = make_alignment_depth(room.render(K, T_world_ref).data(), kWidth, kHeight, kWidth, K, 4);
  const AlignmentDepth cur = make_alignment_depth(room.render(K, T_world_cur).data(), kWidth, kHeight, kWidth, K, 4);
  ASSERT_EQ(ref.width, 160);
  ASSERT_EQ(ref.height, 120);
  ASSERT_GT(ref.valid, 15000);  // 19 200 pixels, minus borders and depth edges
  const sdk::SE3 truth = T_world_ref.inverse() * T_world_cur;
  // The start is 2 cm and 1.5 deg from the truth, as a tracked pose might be.
  const sdk::SE3 start = rng.perturb(truth, 0.02, 1.5 * kDegToRad);
  const DepthAlignmentResult r = align_depth(ref, cur, start);
  ASSERT_TRUE(r.ok) << r.failure;
  const sdk::SE3 error = r.T_ref_cur * truth.inverse();
  EXPECT_LT(error.translation().norm(), 1e-3) << "translation error (m)";
  EXPECT_LT(angle_deg(error.rotation()), 0.05) << "rotation error (deg)";
  EXPECT_GT(r.overlap, 0.8);
  EXPECT_LT(r.rms, 2e-3) << "exact surfaces leave only the 160x120 sampling";
  // The information is symmetric positive definite: every direction is constrained.
  EXPECT_LT((r.information - r.information.transpose()).norm(), 1e-9 * r.information.norm());
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 6, 6>> eig(r.information);
  EXPECT_GT(eig.eigenvalues()(0), 0.0);
  // Starting at the truth, it stays there.
  const DepthAlignmentResult at_truth = align_depth(ref, cur, truth);
  ASSERT_TRUE(at_truth.ok);
  EXPECT_LT((at_truth.T_ref_cur * truth.inverse()).translation().norm(), 1e-3);
}

TEST(GeometryDenseAlignment, NoisyDepthStillGivesThePoseAndOneStepUndoesASmallOffset) {
  const Room room;
  const PinholeK K = depth_camera();
  const sdk::SE3 T_world_ref;
  SceneRng rng(5);
  const sdk::SE3 T_world_cur = rng.perturb(T_world_ref, 0.05, 3 * kDegToRad);
  const sdk::SE3 truth = T_world_ref.inverse() * T_world_cur;
  // Kinect-like noise, 1.5 mm at 1 m (3 cm at the back wall).
  const AlignmentDepth ref = make_alignment_depth(room.render(K, T_world_ref, 0.0015, 1).data(), kWidth, kHeight, kWidth, K, 4);
  const AlignmentDepth cur = make_alignment_depth(room.render(K, T_world_cur, 0.0015, 2).data(), kWidth, kHeight, kWidth, K, 4);
  const DepthAlignmentResult r = align_depth(ref, cur, rng.perturb(truth, 0.02, 1.5 * kDegToRad));
  ASSERT_TRUE(r.ok) << r.failure;
  const sdk::SE3 error = r.T_ref_cur * truth.inverse();
  EXPECT_LT(error.translation().norm(), 5e-3);
  EXPECT_LT(angle_deg(error.rotation()), 0.3);
  // One Gauss-Newton step from an offset exp(xi0) * truth removes most of it: the Jacobian points
  // along the left tangent the information is given in (a sign slip moves away; the step leaves
  // ~40 % here because the projective association changes with the pose). Exact depth, so the
  // truth is the minimum.
  const AlignmentDepth ref0 = make_alignment_depth(room.render(K, T_world_ref).data(), kWidth, kHeight, kWidth, K, 4);
  const AlignmentDepth cur0 = make_alignment_depth(room.render(K, T_world_cur).data(), kWidth, kHeight, kWidth, K, 4);
  Eigen::Matrix<double, 6, 1> xi0;
  xi0 << 0.004, -0.003, 0.002, 0.003, -0.002, 0.004;
  DepthAlignmentOptions one;
  one.iterations = 1;
  const DepthAlignmentResult step = align_depth(ref0, cur0, sdk::SE3::exp(xi0) * truth, one);
  const Eigen::Matrix<double, 6, 1> left = (step.T_ref_cur * truth.inverse()).log();
  EXPECT_LT(left.norm(), 0.5 * xi0.norm()) << "offset left after one step: " << left.transpose();
}

TEST(GeometryDenseAlignment, AFlatWallConstrainsOnlyItsDistanceAndTilt) {
  // A wall at z = 2 fixes the distance along its normal and the two tilts; the in-plane shifts
  // and the turn about the normal are free. With exact depth the alignment keeps the three
  // constrained directions and carries no information in the other three; with Kinect-like
  // noise the constrained ones stay right.
  Room wall;
  wall.flat_wall_only = true;
  const PinholeK K = depth_camera();
  const sdk::SE3 truth(Eigen::Quaterniond(Eigen::AngleAxisd(2 * kDegToRad, Eigen::Vector3d::UnitX())),
                       Eigen::Vector3d(0.05, 0.0, 0.03));
  for (double noise : {0.0, 0.0015}) {
    const AlignmentDepth ref =
        make_alignment_depth(wall.render(K, sdk::SE3(), noise, 1).data(), kWidth, kHeight, kWidth, K, 4);
    const AlignmentDepth cur =
        make_alignment_depth(wall.render(K, truth, noise, 2).data(), kWidth, kHeight, kWidth, K, 4);
    ASSERT_FALSE(ref.empty());
    // Start 1 cm off along the normal and 1 cm in the plane.
    const sdk::SE3 start = sdk::SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(0.01, 0.0, 0.01)) * truth;
    const DepthAlignmentResult r = align_depth(ref, cur, start);
    ASSERT_TRUE(r.ok) << "noise " << noise << ": " << r.failure;
    if (noise == 0.0) {
      EXPECT_EQ(r.weak_directions, 3);
      // The free directions carry nothing: x and y shifts, rotation about z.
      for (int k : {0, 1, 5}) EXPECT_LT(r.information.col(k).norm(), 1e-6 * r.information.norm()) << "direction " << k;
    } else {
      // Normals from 6 mm of noise on 1.5 cm pixels scatter by ~3 deg: the free directions get
      // ~4e-3 of the strongest one's information, above the 2e-3 cut, so only the rotation
      // about the normal goes (a limit: README "Dense depth terms in local BA").
      EXPECT_GE(r.weak_directions, 1);
    }
    // The constrained ones are right: the normal distance within 2 mm, the tilts within 0.1 deg.
    const Eigen::Matrix<double, 6, 1> error = (r.T_ref_cur * truth.inverse()).log();
    EXPECT_LT(std::abs(error(2)), 2e-3) << "noise " << noise;
    EXPECT_LT(std::abs(error(3)), 0.1 * kDegToRad);
    EXPECT_LT(std::abs(error(4)), 0.1 * kDegToRad);
    // The damped steps leave the free in-plane shift about where it started (1 cm off).
    EXPECT_LT(std::abs(error(0)), 0.02);
  }
}

TEST(GeometryDenseAlignment, EmptyDepthTooLittleOverlapAndBadStartsAreRefused) {
  const Room room;
  const PinholeK K = depth_camera();
  const AlignmentDepth full = make_alignment_depth(room.render(K, sdk::SE3()).data(), kWidth, kHeight, kWidth, K, 4);
  const std::vector<float> zeros(static_cast<std::size_t>(kWidth) * kHeight, 0.f);
  const AlignmentDepth none = make_alignment_depth(zeros.data(), kWidth, kHeight, kWidth, K, 4);
  EXPECT_TRUE(none.empty());
  EXPECT_FALSE(align_depth(full, none, sdk::SE3()).ok);
  EXPECT_FALSE(align_depth(none, full, sdk::SE3()).ok);
  EXPECT_TRUE(make_alignment_depth(nullptr, kWidth, kHeight, kWidth, K, 4).empty());
  const sdk::SE3 nan_pose(Eigen::Quaterniond::Identity(), Eigen::Vector3d(std::nan(""), 0, 0));
  const DepthAlignmentResult bad = align_depth(full, full, nan_pose);
  EXPECT_FALSE(bad.ok);
  EXPECT_NE(bad.failure.find("non-finite"), std::string::npos);
  // Looking the other way (180 deg about y): the views share nothing.
  const sdk::SE3 away(Eigen::Quaterniond(Eigen::AngleAxisd(3.14159265358979, Eigen::Vector3d::UnitY())),
                      Eigen::Vector3d::Zero());
  const AlignmentDepth back = make_alignment_depth(room.render(K, away).data(), kWidth, kHeight, kWidth, K, 4);
  EXPECT_FALSE(align_depth(full, back, away).ok);
}

TEST(GeometryDenseAlignment, ReducedDepthBackProjectsOntoTheSameSurface) {
  const Room room;
  const PinholeK K = depth_camera();
  const sdk::SE3 T_world_cam(Eigen::Quaterniond(Eigen::AngleAxisd(10 * kDegToRad, Eigen::Vector3d::UnitX())),
                             Eigen::Vector3d(0.2, -0.1, 0.3));
  const std::vector<float> depth = room.render(K, T_world_cam);
  for (int factor : {1, 2, 4, 8}) {
    const AlignmentDepth a = make_alignment_depth(depth.data(), kWidth, kHeight, kWidth, K, factor);
    ASSERT_EQ(a.width, kWidth / factor);
    // Every kept pixel's point lies on the room's surface: the ray through it (reduced
    // intrinsics) hits the surface at that depth, within the block's spread over a plane.
    int checked = 0;
    for (int v = 2; v < a.height - 2; v += 3) {
      for (int u = 2; u < a.width - 2; u += 3) {
        const std::size_t i = static_cast<std::size_t>(v) * a.width + u;
        if (a.normals[i].isZero()) continue;
        // The truth through the block's centre at full resolution (u f + (f - 1) / 2), not through
        // the reduced intrinsics: a slip of the pixel-centre convention shifts the ray by
        // 0.375 px at factor 4, centimetres on the room's oblique walls. The block mean of a
        // plane's depth differs from its centre's by second-order terms only (up to 0.2 % on the grazing walls).
        const double centre = 0.5 * (factor - 1);
        const double truth = room.depth(K, T_world_cam, u * factor + centre, v * factor + centre);
        EXPECT_NEAR(a.depth[i], truth, 0.003 * truth) << "factor " << factor << " pixel " << u << "," << v;
        // The point lies on the full-resolution ray through the block's centre (the reduced
        // intrinsics' convention, exactly).
        const Eigen::Vector3d ray((u * factor + centre - K.cx) / K.fx, (v * factor + centre - K.cy) / K.fy, 1.0);
        EXPECT_LT((a.points[i].cast<double>() - a.depth[i] * ray).norm(), 1e-5) << "point on its block's ray";
        EXPECT_NEAR(a.normals[i].norm(), 1.0, 1e-5);
        EXPECT_LT(a.normals[i].dot(a.points[i]), 0.f) << "normals face the camera";
        ++checked;
      }
    }
    EXPECT_GT(checked, 50) << "factor " << factor;
  }
  // Depth beyond max_depth is dropped.
  const AlignmentDepth near_only = make_alignment_depth(depth.data(), kWidth, kHeight, kWidth, K, 4, 2.5);
  for (float d : near_only.depth) EXPECT_LE(d, 2.5f);
}

// Views around a target pose, for the frame-to-model tests: the target at the origin of the room
// looking down +z, partners up to 15 cm and 6 deg away.
std::vector<sdk::SE3> partner_poses(unsigned seed, int count) {
  SceneRng rng(seed);
  std::vector<sdk::SE3> out;
  for (int k = 0; k < count; ++k) out.push_back(rng.perturb(sdk::SE3(), 0.15, 6 * kDegToRad));
  return out;
}

TEST(GeometryDepthModel, RayCastModelLiesOnTheSurfaceTheViewsSaw) {
  const Room room;
  const PinholeK K = depth_camera();
  const std::vector<sdk::SE3> T_world_views = partner_poses(31, 4);
  std::vector<AlignmentDepth> depths;
  for (const sdk::SE3& T : T_world_views)
    depths.push_back(make_alignment_depth(room.render(K, T).data(), kWidth, kHeight, kWidth, K, 4));
  const sdk::SE3 T_world_target(Eigen::Quaterniond(Eigen::AngleAxisd(2 * kDegToRad, Eigen::Vector3d::UnitX())),
                                Eigen::Vector3d(0.03, -0.02, 0.05));
  std::vector<DepthModelView> views;
  for (std::size_t k = 0; k < depths.size(); ++k) views.push_back({&depths[k], T_world_target.inverse() * T_world_views[k]});
  const AlignmentDepth model = render_depth_model(views, depths[0].K, depths[0].width, depths[0].height);
  ASSERT_EQ(model.width, 160);
  // Every model pixel against the true depth along the same ray (the reduced pixel's centre ray).
  std::vector<double> errors;
  int hits = 0, seen = 0;
  for (int y = 0; y < model.height; ++y) {
    for (int x = 0; x < model.width; ++x) {
      const double truth = room.depth(model.K, T_world_target, x, y);
      if (truth > 0) ++seen;
      const double d = model.depth[static_cast<std::size_t>(y) * model.width + x];
      if (!(d > 0)) continue;
      ++hits;
      errors.push_back(std::abs(d - truth));
    }
  }
  ASSERT_GT(hits, 0);
  EXPECT_GT(hits, 0.9 * seen) << "the views overlap the target almost everywhere";
  std::sort(errors.begin(), errors.end());
  const double median = errors[errors.size() / 2], p95 = errors[errors.size() * 95 / 100];
  // 2 cm voxels: the interpolated crossing lands within a fraction of one. The tail is the floor
  // and ceiling at grazing angles, where one voxel up or down changes the projective SDF by most
  // of the band, so the trilinear SDF is not linear across the crossing (1-1.3 cm there).
  EXPECT_LT(median, 2e-3) << "median |model - truth| (m)";
  EXPECT_LT(p95, 1.5e-2) << "95th percentile (m)";
  EXPECT_GT(model.valid, 0.8 * hits) << "the model has normals";
  // A view placed 10 cm off (a wrong pose) moves the surface it fuses: the check above can fail.
  std::vector<DepthModelView> shifted = views;
  for (DepthModelView& v : shifted) v.T_target_view = sdk::SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(0, 0, 0.1)) * v.T_target_view;
  const AlignmentDepth wrong = render_depth_model(shifted, model.K, model.width, model.height);
  int moved = 0, compared = 0;
  for (std::size_t i = 0; i < wrong.depth.size(); ++i) {
    if (!(wrong.depth[i] > 0) || !(model.depth[i] > 0)) continue;
    ++compared;
    moved += std::abs(wrong.depth[i] - model.depth[i]) > 0.05;
  }
  EXPECT_GT(moved, compared / 2);
  // No views, or no usable ones: an empty model.
  EXPECT_TRUE(render_depth_model({}, model.K, model.width, model.height).empty());
  const AlignmentDepth none;
  EXPECT_TRUE(render_depth_model({{&none, sdk::SE3()}}, model.K, model.width, model.height).empty());
}

TEST(GeometryDepthModel, AligningToTheFusedModelBeatsAligningToOneNoisyView) {
  // Kinect-like noise (1.5 mm at 1 m) in every depth map: the model averages it over the views.
  const Room room;
  const PinholeK K = depth_camera();
  const std::vector<sdk::SE3> T_world_views = partner_poses(41, 6);
  std::vector<AlignmentDepth> depths;
  unsigned seed = 100;
  for (const sdk::SE3& T : T_world_views)
    depths.push_back(make_alignment_depth(room.render(K, T, 0.0015, ++seed).data(), kWidth, kHeight, kWidth, K, 4));
  SceneRng rng(43);
  double model_t = 0, model_r = 0, pair_t = 0, pair_r = 0;
  const int trials = 4;
  for (int trial = 0; trial < trials; ++trial) {
    const sdk::SE3 T_world_cur = rng.perturb(sdk::SE3(), 0.1, 4 * kDegToRad);
    const AlignmentDepth cur =
        make_alignment_depth(room.render(K, T_world_cur, 0.0015, 200 + trial).data(), kWidth, kHeight, kWidth, K, 4);
    // The model is fused in the frame of the predicted pose (the truth 2 cm / 1.5 deg off).
    const sdk::SE3 T_world_pred = rng.perturb(T_world_cur, 0.02, 1.5 * kDegToRad);
    std::vector<DepthModelView> views;
    for (std::size_t k = 0; k < depths.size(); ++k) views.push_back({&depths[k], T_world_pred.inverse() * T_world_views[k]});
    const AlignmentDepth model = render_depth_model(views, cur.K, cur.width, cur.height);
    const DepthAlignmentResult r = align_depth(model, cur, sdk::SE3());
    ASSERT_TRUE(r.ok) << r.failure;
    const sdk::SE3 error = (T_world_pred * r.T_ref_cur) * T_world_cur.inverse();
    model_t += error.translation().norm() / trials;
    model_r += angle_deg(error.rotation()) / trials;
    const DepthAlignmentResult p = align_depth(depths[0], cur, T_world_views[0].inverse() * T_world_pred);
    ASSERT_TRUE(p.ok) << p.failure;
    const sdk::SE3 pair_error = (T_world_views[0] * p.T_ref_cur) * T_world_cur.inverse();
    pair_t += pair_error.translation().norm() / trials;
    pair_r += angle_deg(pair_error.rotation()) / trials;
  }
  EXPECT_LT(model_t, 3e-3);
  EXPECT_LT(model_r, 0.15);
  EXPECT_LT(model_t, pair_t) << "mean translation error, model vs one view";
  EXPECT_LT(model_r, pair_r) << "mean rotation error (deg), model vs one view";
}

TEST(GeometryDepthModel, SharedTermsVanishAtTheFusionPosesAndAddUpToTheAlignment) {
  SceneRng rng(51);
  const sdk::SE3 T_world_model = rng.perturb(sdk::SE3(), 1.0, 30 * kDegToRad);
  const sdk::SE3 T_model_cur = rng.perturb(sdk::SE3(), 0.02, 1 * kDegToRad);
  std::vector<sdk::SE3> T_world_views, T_view_model;
  for (int k = 0; k < 3; ++k) {
    T_world_views.push_back(rng.perturb(T_world_model, 0.3, 10 * kDegToRad));
    T_view_model.push_back(T_world_views.back().inverse() * T_world_model);
  }
  Eigen::Matrix<double, 6, 6> A = Eigen::Matrix<double, 6, 6>::Random();
  Eigen::Matrix<double, 6, 6> information = A * A.transpose() + Eigen::Matrix<double, 6, 6>::Identity();
  information.row(5).setZero();  // semi-definite, as a wall's alignment
  information.col(5).setZero();
  const std::vector<BaRelativePose> terms = share_model_alignment(T_model_cur, information, T_view_model);
  ASSERT_EQ(terms.size(), 3u);
  const sdk::SE3 T_world_cur = T_world_model * T_model_cur;
  Eigen::Matrix<double, 6, 1> r;
  Eigen::Matrix<double, 6, 1> d;
  d << 2e-3, -1e-3, 3e-3, 1e-3, 2e-3, -2e-3;
  // The current keyframe moved by exp(d) in the model frame: together the terms cost d^T I d.
  const sdk::SE3 T_world_moved = T_world_model * sdk::SE3::exp(d) * T_model_cur;
  double sum = 0;
  for (std::size_t k = 0; k < terms.size(); ++k) {
    relative_pose_residual(T_world_views[k].inverse(), T_world_cur.inverse(), terms[k], r, nullptr, nullptr);
    EXPECT_LT(r.norm(), 1e-9) << "term " << k << " at the fusion poses";
    relative_pose_residual(T_world_views[k].inverse(), T_world_moved.inverse(), terms[k], r, nullptr, nullptr);
    sum += r.squaredNorm();
  }
  const double expected = d.dot(information * d);
  EXPECT_NEAR(sum, expected, 1e-6 * expected);
  // A sign slip in the adjoint (the information left in the model's frame) fails it.
  double slipped = 0;
  for (std::size_t k = 0; k < terms.size(); ++k) {
    BaRelativePose wrong = terms[k];
    wrong.sqrt_information = terms[k].sqrt_information * se3_adjoint(T_view_model[k]);
    relative_pose_residual(T_world_views[k].inverse(), T_world_moved.inverse(), wrong, r, nullptr, nullptr);
    slipped += r.squaredNorm();
  }
  EXPECT_GT(std::abs(slipped - expected), 1e-3 * expected);
  EXPECT_TRUE(share_model_alignment(T_model_cur, information, {}).empty());
}

TEST(GeometryBundleAdjustment, AdjointConjugatesTheExponential) {
  // exp(Ad(T) xi) = T exp(xi) T^-1, checked on the group for a few random T and xi.
  SceneRng rng(21);
  for (int k = 0; k < 5; ++k) {
    const sdk::SE3 T = rng.perturb(sdk::SE3(), 1.0, 60 * kDegToRad);
    Eigen::Matrix<double, 6, 1> xi;
    xi << rng.normal(0.1), rng.normal(0.1), rng.normal(0.1), rng.normal(0.1), rng.normal(0.1), rng.normal(0.1);
    const sdk::SE3 lhs = sdk::SE3::exp(se3_adjoint(T) * xi);
    const sdk::SE3 rhs = T * sdk::SE3::exp(xi) * T.inverse();
    EXPECT_LT((lhs.translation() - rhs.translation()).norm(), 1e-9);
    EXPECT_LT(Eigen::AngleAxisd(lhs.rotation() * rhs.rotation().inverse()).angle(), 1e-9);
  }
}

TEST(GeometryBundleAdjustment, RelativePoseJacobiansMatchTheAnalyticFormAtTheMeasurement) {
  // At zero error e = log(T_a T_b^-1 T_ab^-1): de/dxi_a = S, de/dxi_b = -S Ad(T_a T_b^-1).
  SceneRng rng(3);
  const sdk::SE3 T_a = rng.perturb(sdk::SE3(), 0.5, 20 * kDegToRad);
  const sdk::SE3 T_b = rng.perturb(sdk::SE3(), 0.5, 20 * kDegToRad);
  BaRelativePose term;
  term.T_a_b = T_a * T_b.inverse();
  Eigen::Matrix<double, 6, 6> S = Eigen::Matrix<double, 6, 6>::Random();
  S = S.triangularView<Eigen::Upper>();
  S.diagonal().array() = S.diagonal().array().abs() + 1.0;
  term.sqrt_information = S;
  Eigen::Matrix<double, 6, 1> r;
  Eigen::Matrix<double, 6, 6> J_a, J_b;
  relative_pose_residual(T_a, T_b, term, r, &J_a, &J_b);
  EXPECT_LT(r.norm(), 1e-12);
  EXPECT_LT((J_a - S).norm(), 1e-6 * S.norm());
  EXPECT_LT((J_b + S * se3_adjoint(term.T_a_b)).norm(), 1e-6 * S.norm());
  // Away from the measurement the Jacobians predict the residual's change to first order.
  const sdk::SE3 T_a2 = rng.perturb(T_a, 0.02, 1 * kDegToRad);
  relative_pose_residual(T_a2, T_b, term, r, &J_a, &J_b);
  Eigen::Matrix<double, 6, 1> step;
  step << 1e-4, -2e-4, 1e-4, 2e-4, 1e-4, -1e-4;
  Eigen::Matrix<double, 6, 1> r_a, r_b;
  relative_pose_residual(sdk::SE3::exp(step) * T_a2, T_b, term, r_a, nullptr, nullptr);
  relative_pose_residual(T_a2, sdk::SE3::exp(step) * T_b, term, r_b, nullptr, nullptr);
  EXPECT_LT((r_a - r - J_a * step).norm(), 1e-3 * (J_a * step).norm());
  EXPECT_LT((r_b - r - J_b * step).norm(), 1e-3 * (J_b * step).norm());
}

TEST(GeometryBundleAdjustment, Se3LeftJacobianInverseMatchesCentralDifferencesOfTheLog) {
  // log(exp(d) exp(xi)) = xi + J_l^-1(xi) d to first order, on both sides of the series switch
  // (theta = 1e-2) and up to 170 degrees; columns by central differences of sdk::SE3::log.
  using Vector6d = Eigen::Matrix<double, 6, 1>;
  SceneRng rng(17);
  for (const double theta : {0.0, 1e-7, 5e-3, 0.0099999, 0.0100001, 0.3, 1.5, 2.97}) {
    for (int trial = 0; trial < 3; ++trial) {
      const sdk::SE3 random = rng.perturb(sdk::SE3(), 1.0, 0.5);
      Vector6d xi = random.log();
      const double norm = xi.tail<3>().norm();
      xi.tail<3>() *= norm > 0 ? theta / norm : 0.0;
      const sdk::SE3 T = sdk::SE3::exp(xi);
      const Eigen::Matrix<double, 6, 6> analytic = se3_left_jacobian_inverse(xi);
      Eigen::Matrix<double, 6, 6> numeric;
      constexpr double h = 1e-6;
      for (int k = 0; k < 6; ++k) {
        Vector6d d = Vector6d::Zero();
        d(k) = h;
        numeric.col(k) = ((sdk::SE3::exp(d) * T).log() - (sdk::SE3::exp(-d) * T).log()) / (2 * h);
      }
      EXPECT_LT((analytic - numeric).norm(), 1e-6 * numeric.norm()) << "theta " << theta << "\n" << analytic << "\n\n" << numeric;
    }
  }
}

TEST(GeometryBundleAdjustment, RelativePoseJacobiansMatchCentralDifferencesFarFromTheMeasurement) {
  // Closed-form Jacobians against central differences where the error is large (up to ~40
  // degrees and 0.8 m), so J_l^-1 is far from the identity and a slip in Q or in the adjoint shows.
  using Vector6d = Eigen::Matrix<double, 6, 1>;
  SceneRng rng(29);
  for (int trial = 0; trial < 5; ++trial) {
    const sdk::SE3 T_a = rng.perturb(sdk::SE3(), 1.0, 40 * kDegToRad);
    const sdk::SE3 T_b = rng.perturb(sdk::SE3(), 1.0, 40 * kDegToRad);
    BaRelativePose term;
    term.T_a_b = rng.perturb(sdk::SE3(), 0.5, 20 * kDegToRad);
    Eigen::Matrix<double, 6, 6> S = Eigen::Matrix<double, 6, 6>::Random();
    S.diagonal().array() = S.diagonal().array().abs() + 1.0;
    term.sqrt_information = S;
    Vector6d r;
    Eigen::Matrix<double, 6, 6> J_a, J_b;
    relative_pose_residual(T_a, T_b, term, r, &J_a, &J_b);
    EXPECT_GT(r.norm(), 0.1);
    Eigen::Matrix<double, 6, 6> N_a, N_b;
    constexpr double h = 1e-6;
    for (int k = 0; k < 6; ++k) {
      Vector6d d = Vector6d::Zero();
      d(k) = h;
      Vector6d plus, minus;
      relative_pose_residual(sdk::SE3::exp(d) * T_a, T_b, term, plus, nullptr, nullptr);
      relative_pose_residual(sdk::SE3::exp(-d) * T_a, T_b, term, minus, nullptr, nullptr);
      N_a.col(k) = (plus - minus) / (2 * h);
      relative_pose_residual(T_a, sdk::SE3::exp(d) * T_b, term, plus, nullptr, nullptr);
      relative_pose_residual(T_a, sdk::SE3::exp(-d) * T_b, term, minus, nullptr, nullptr);
      N_b.col(k) = (plus - minus) / (2 * h);
    }
    EXPECT_LT((J_a - N_a).norm(), 1e-6 * N_a.norm()) << J_a << "\n\n" << N_a;
    EXPECT_LT((J_b - N_b).norm(), 1e-6 * N_b.norm()) << J_b << "\n\n" << N_b;
    // The residual alone (no Jacobians asked) is the same number.
    Vector6d r_only;
    relative_pose_residual(T_a, T_b, term, r_only, nullptr, nullptr);
    EXPECT_EQ(r_only, r);
  }
}

// Two keyframes, 0 fixed at the origin, 1 free; points observed (RGB-D) by both at the truth.
struct TwoKeyframes {
  PinholeK K = test_camera();
  sdk::SE3 T1_truth;  // T_cam_world of keyframe 1
  std::vector<BaKeyframe> keyframes;
  std::vector<Eigen::Vector3d> points;
  std::vector<BaObservation> observations;

  explicit TwoKeyframes(int count) {
    SceneRng rng(11);
    T1_truth = sdk::SE3(Eigen::Quaterniond(Eigen::AngleAxisd(3 * kDegToRad, Eigen::Vector3d::UnitY())),
                        Eigen::Vector3d(-0.1, 0.02, 0.01));
    keyframes = {{sdk::SE3(), true}, {T1_truth, false}};
    for (const Eigen::Vector3d& X : points_in_view(rng, K, sdk::SE3(), count, 1.0, 4.0)) {
      const Eigen::Vector3d p1 = T1_truth * X;
      if (!(p1.z() > 0.1) || !in_image(K.project(p1))) continue;
      const int index = static_cast<int>(points.size());
      points.push_back(X);
      for (int k = 0; k < 2; ++k) {
        const Eigen::Vector3d p = keyframes[static_cast<std::size_t>(k)].T_cam_world * X;
        BaObservation o;
        o.keyframe = k;
        o.point = index;
        o.pixel = K.project(p);
        o.depth = p.z();
        observations.push_back(o);
      }
    }
  }
};

TEST(GeometryBundleAdjustment, RelativePoseTermsPullAFreeKeyframeByTheirWeight) {
  // The dense term says keyframe 1 is 3 cm and 0.5 deg away from where the points put it.
  const TwoKeyframes base(60);
  ASSERT_GE(base.points.size(), 40u);
  const sdk::SE3 T1_dense = sdk::SE3(Eigen::Quaterniond(Eigen::AngleAxisd(0.5 * kDegToRad, Eigen::Vector3d::UnitX())),
                                     Eigen::Vector3d(0.03, 0, 0)) *
                            base.T1_truth;
  BaRelativePose term;
  term.keyframe_a = 1;
  term.keyframe_b = 0;
  term.T_a_b = T1_dense * base.keyframes[0].T_cam_world.inverse();
  BundleAdjustmentOptions options;
  options.iterations = 20;
  auto solve = [&](double sqrt_weight, const std::vector<BaObservation>& observations) {
    TwoKeyframes s = base;
    s.keyframes[1].T_cam_world = base.T1_truth;
    BaRelativePose t = term;
    t.sqrt_information *= sqrt_weight;
    const BundleAdjustmentResult r = bundle_adjust(s.K, s.keyframes, s.points, observations, options, {t});
    EXPECT_TRUE(r.ok) << r.failure;
    return s.keyframes[1].T_cam_world;
  };
  auto distance_to = [](const sdk::SE3& a, const sdk::SE3& b) { return (a * b.inverse()).translation().norm(); };
  // Relative terms alone: the free keyframe lands on the measurement.
  const sdk::SE3 only = solve(1.0, {});
  EXPECT_LT(distance_to(only, T1_dense), 1e-6);
  EXPECT_LT(angle_deg((only * T1_dense.inverse()).rotation()), 1e-5);
  // A negligible term leaves the points' answer; a dominant one gives the measurement.
  EXPECT_LT(distance_to(solve(1e-6, base.observations), base.T1_truth), 1e-4);
  EXPECT_LT(distance_to(solve(1e6, base.observations), T1_dense), 1e-4);
  // In between, in between.
  const sdk::SE3 mid = solve(1500.0, base.observations);
  EXPECT_GT(distance_to(mid, base.T1_truth), 1e-3);
  EXPECT_GT(distance_to(mid, T1_dense), 1e-3);
  // A term on a keyframe out of range is refused.
  TwoKeyframes s = base;
  BaRelativePose bad = term;
  bad.keyframe_b = 5;
  const BundleAdjustmentResult refused = bundle_adjust(s.K, s.keyframes, s.points, s.observations, options, {bad});
  EXPECT_FALSE(refused.ok);
  EXPECT_NE(refused.failure.find("relative pose term 0"), std::string::npos) << refused.failure;
}

}  // namespace
}  // namespace orbeez::orb::test
