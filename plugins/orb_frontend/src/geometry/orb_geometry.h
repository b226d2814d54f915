// Geometry solvers of the ORB front end, on plain Eigen data so each is tested alone against
// synthetic ground truth: two-view initialization, triangulation, PnP in RANSAC (OpenGV), the
// pose-only optimization of Eq. 6 and the local bundle adjustment of Eq. 7-8 (Ceres).
//
// Conventions: poses here are T_cam_world (world point -> camera point), the direction the
// reprojection error needs; the SDK's T_world_cam is its inverse. Pixels are undistorted pixel
// coordinates of a pinhole camera with intrinsics `PinholeK` (orb_features.h `undistorted`).
// Information of an observation at pyramid level l is 1/sigma_l^2 = 1/1.2^(2l) (inv_sigma2).
// Every function is thread-compatible (no shared state); Ceres runs with `threads` threads.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "orbeez/sdk/geometry.h"

namespace orbeez::orb {

struct PinholeK {
  double fx = 0, fy = 0, cx = 0, cy = 0;
  // RGB-D: fx times the virtual stereo baseline (ORB-SLAM2's "bf", metres * pixels) that turns
  // a depth measurement d into a virtual right-image coordinate u_r = u - bf / d, so depth
  // enters the same pixel-unit residual. 0 for monocular.
  double bf = 0;
  Eigen::Vector2d project(const Eigen::Vector3d& p_cam) const {
    return {fx * p_cam.x() / p_cam.z() + cx, fy * p_cam.y() / p_cam.z() + cy};
  }
  Eigen::Vector3d bearing(const Eigen::Vector2d& uv) const {  // unit ray in the camera frame
    return Eigen::Vector3d((uv.x() - cx) / fx, (uv.y() - cy) / fy, 1.0).normalized();
  }
};

// ---------------------------------------------------------------- two-view initialization

struct TwoViewOptions {
  int ransac_iterations = 200;
  double sigma = 1.0;             // pixel noise for the model scores (ORB-SLAM: 1)
  double min_parallax_deg = 1.0;  // median-free: at least this parallax for accepted points
  int min_triangulated = 50;      // points needed to accept the initialization
  // Ambiguity test: refused when the second-best decomposition explains at least this fraction
  // of the best one's points. ORB-SLAM2 uses 0.75 (H) / 0.7 (F), but a plane's two physically
  // valid decompositions typically differ by only 10-25% of the points (the wrong one puts the
  // points near the image border behind a camera), so 0.75 refuses nearly every planar scene.
  double min_model_ratio = 0.9;
  // The accepted motion must triangulate at least this fraction of the model's inliers
  // (ORB-SLAM2: 0.9).
  double min_triangulated_fraction = 0.9;
  double homography_ratio = 0.45;  // H chosen when R_H = S_H / (S_H + S_F) exceeds this
  std::uint64_t seed = 0;
};

struct TwoViewResult {
  bool success = false;
  bool used_homography = false;  // model selected: H (planar / low parallax) or F
  sdk::SE3 T_cam2_cam1;          // second camera from the first (first camera = world)
  std::vector<Eigen::Vector3d> points_cam1;  // one per match; valid where triangulated[i]
  std::vector<bool> triangulated;
  double parallax_deg = 0;       // parallax of the accepted points (ORB-SLAM's 50th-ish pct)
  std::string failure;           // why success is false (empty on success)
};

// Monocular initialization from matched undistorted pixels (ORB-SLAM2's Initializer): H and F
// estimated in parallel RANSAC with the same minimal sets, scored by symmetric transfer error
// with a chi-square cut, selected by R_H = S_H / (S_H + S_F) > 0.45, decomposed, the
// decomposition with most points in front of both cameras and enough parallax kept. Refuses
// (success = false) with too little parallax or an ambiguous decomposition: a static camera
// must not initialize. Translation has the arbitrary scale of the decomposition (|t| = 1);
// the caller rescales to median depth 1.
TwoViewResult initialize_two_view(const PinholeK& K, const std::vector<Eigen::Vector2d>& pixels1,
                                  const std::vector<Eigen::Vector2d>& pixels2,
                                  const TwoViewOptions& options);

// Linear triangulation (DLT) of one point seen in two cameras with projection matrices
// P = K [R | t] (T_cam_world). Returns false for a degenerate solution (w ~ 0).
bool triangulate_dlt(const Eigen::Matrix<double, 3, 4>& P1, const Eigen::Matrix<double, 3, 4>& P2,
                     const Eigen::Vector2d& pixel1, const Eigen::Vector2d& pixel2,
                     Eigen::Vector3d& point_world);

// Projection matrix K [R | t] of a pose T_cam_world.
Eigen::Matrix<double, 3, 4> projection_matrix(const PinholeK& K, const sdk::SE3& T_cam_world);

// ---------------------------------------------------------------- PnP (relocalization)

struct PnpOptions {
  int max_iterations = 300;
  double max_reprojection_px = 3.0;  // inlier threshold, scaled by the level's sigma
  int min_inliers = 15;
  std::uint64_t seed = 0;
};

struct PnpResult {
  bool success = false;
  sdk::SE3 T_cam_world;
  std::vector<int> inliers;  // indices into the correspondences
  std::string failure;       // why success is false (empty on success)
};

// Absolute pose from 2D-3D correspondences: OpenGV's P3P (Kneip) in RANSAC, then a nonlinear
// refinement on the inliers (EPnP/ optimization). `sigma2[i]` is the level variance of pixel i
// (empty = all 1). As implemented: hypotheses are scored by the squared pixel error over
// sigma2[i] against max_reprojection_px^2 (OpenGV's sampling, seeded from `seed`: deterministic),
// then optimize_pose runs on all correspondences from the RANSAC pose with chi2_mono =
// max_reprojection_px^2, and its inliers are the result (ascending indices).
PnpResult solve_pnp_ransac(const PinholeK& K, const std::vector<Eigen::Vector2d>& pixels,
                           const std::vector<Eigen::Vector3d>& points_world,
                           const std::vector<float>& sigma2, const PnpOptions& options);

// ---------------------------------------------------------------- pose optimization (Eq. 6)

struct PoseObservation {
  Eigen::Vector2d pixel{0, 0};       // undistorted
  Eigen::Vector3d point_world{0, 0, 0};
  double inv_sigma2 = 1.0;           // information of the pixel (level)
  double depth = 0.0;                // RGB-D measured depth in metres, 0 = monocular residual
                                     // (also monocular when K.bf == 0)
  bool outlier = false;              // in: ignored if set by the caller; out: chi-square result
};

struct PoseOptimizationOptions {
  int rounds = 4;                // re-classification rounds (ORB-SLAM2: 4 x 10 iterations)
  int iterations_per_round = 10;
  double chi2_mono = 5.991;      // 95% chi-square, 2 DOF
  double chi2_depth = 7.815;     // 95% chi-square, 3 DOF (u, v, u_r)
  bool robust = true;            // Huber with delta sqrt(chi2) in the first rounds
};

// Minimizes sum rho(e^T Omega e) over the observations, e = pixel - pi(T_cam_world * X) (and the
// virtual right coordinate for depth observations), analytic Jacobians on the SE3 tangent
// (left-multiplied increment). Marks outliers by chi-square after each round. Returns the
// number of inliers; `T_cam_world` is updated in place (untouched if fewer than 3 observations).
int optimize_pose(const PinholeK& K, std::vector<PoseObservation>& observations,
                  sdk::SE3& T_cam_world, const PoseOptimizationOptions& options = {});

// Residual and its 2x6 Jacobian w.r.t. a left increment xi = (rho, phi) of T_cam_world
// (T <- exp(xi) T), exposed for the analytic-vs-numeric test.
void reprojection_jacobian(const PinholeK& K, const sdk::SE3& T_cam_world,
                           const Eigen::Vector3d& point_world, const Eigen::Vector2d& pixel,
                           Eigen::Vector2d& residual, Eigen::Matrix<double, 2, 6>& J_pose,
                           Eigen::Matrix<double, 2, 3>& J_point);

// ---------------------------------------------------------------- local bundle adjustment (Eq. 7-8)

struct BaKeyframe {
  sdk::SE3 T_cam_world;
  bool fixed = false;  // outer keyframes observing local points are fixed
};

struct BaObservation {
  int keyframe = 0;  // index into the keyframe vector
  int point = 0;     // index into the point vector
  Eigen::Vector2d pixel{0, 0};
  double inv_sigma2 = 1.0;
  double depth = 0.0;  // RGB-D depth in metres, 0 = monocular
};

// A relative-pose measurement between two keyframes (dense depth alignment, below): T_a_b maps
// points of camera b into camera a. Its residual is e = S log(T_a_world T_b_world^-1 T_a_b^-1),
// the left-tangent error at a (sdk::SE3::log order: translation, then rotation), whitened by
// S with S^T S = the measurement's information (DepthAlignmentResult::information).
struct BaRelativePose {
  int keyframe_a = 0;  // index into the keyframe vector
  int keyframe_b = 0;
  sdk::SE3 T_a_b;
  Eigen::Matrix<double, 6, 6> sqrt_information = Eigen::Matrix<double, 6, 6>::Identity();
};

// Which solver runs a stage of bundle_adjust. `native`: Levenberg-Marquardt on the dense reduced
// camera system written for this problem (bundle_adjustment.cpp), up to dense_schur_max_poses
// free poses; `ceres`: Ceres' DENSE_SCHUR / SPARSE_SCHUR. Beyond the limit both take Ceres'
// sparse Schur path.
enum class BaSolver { native, ceres };

struct BundleAdjustmentOptions {
  int iterations = 10;          // ORB-SLAM2: 5 robust + 10 after outlier removal
  BaSolver solver = BaSolver::ceres;
  double chi2_mono = 5.991;
  double chi2_depth = 7.815;
  int threads = 1;
  double max_seconds = 0.5;     // wall-clock cap per solve; the mapper must keep up
  // Dense Schur complement up to this many free poses, sparse beyond. Measured on 7-Scenes,
  // sequential, `maps: []` (orb_frontend README "Local BA solver"): the limit at 40 (sparse for
  // the larger monocular windows) against dense throughout gave the same ATE (3.171 cm), local
  // BA 727 -> 465 ms a keyframe and the 302-pose final BA 3.34 -> 1.97 s.
  int dense_schur_max_poses = 320;
  // Polled after every Ceres iteration (thread-safe predicate, e.g. the host's stop_requested):
  // true aborts the BA, which then reports `cancelled` and leaves its inputs as they were.
  std::function<bool()> stop;
  // Polled likewise (thread-safe): true ends the solve early but keeps it, as ORB-SLAM2's local
  // mapping does when a new keyframe arrives: the iterate reached so far is the result (ok, with
  // `interrupted` set); interrupted in the robust stage, the second stage is skipped. Obeyed
  // only after a stage's first iteration, so an interrupted solve has moved at least once.
  std::function<bool()> interrupt;
};

struct BundleAdjustmentResult {
  bool ok = false;                 // Ceres reported a usable solution
  // 0.5 * sum e^T Omega e over the observations that are inliers at the end, at the input and at
  // the optimized estimate (an input point behind its camera counts as +inf).
  double initial_cost = 0, final_cost = 0;
  std::vector<bool> outlier;       // per observation after the final chi-square test
  std::string failure;             // why ok is false (bad input or Ceres failure)
  bool cancelled = false;          // BundleAdjustmentOptions::stop ended it (ok is false)
  bool interrupted = false;        // BundleAdjustmentOptions::interrupt ended it early (ok stays true)
  bool dense_schur = false;        // the last stage solved used the dense Schur complement
  // The robust (first) stage's size: free poses, points and observations it optimized; and the
  // iterations both stages made (the native solver counts them; Ceres' stages add theirs).
  int free_poses = 0, stage_points = 0, stage_observations = 0;
  int iterations = 0;
};

// Optimizes non-fixed keyframe poses and all points (Huber robust kernel, two stages: robust
// solve, drop chi-square outliers, solve again). Inputs are updated in place. Points must have
// at least one observation; a point whose observations all become outliers is left where it is.
// `relative` adds keyframe-to-keyframe terms (plain least squares, in both stages, never
// classified as outliers); their keyframes join the problem (fixed ones constant).
BundleAdjustmentResult bundle_adjust(const PinholeK& K, std::vector<BaKeyframe>& keyframes,
                                     std::vector<Eigen::Vector3d>& points,
                                     const std::vector<BaObservation>& observations,
                                     const BundleAdjustmentOptions& options = {},
                                     const std::vector<BaRelativePose>& relative = {});

// The residual S log(T_a_world T_b_world^-1 T_a_b^-1) of a BaRelativePose and its 6x6 Jacobians
// w.r.t. the left tangents of T_a_world and T_b_world (T <- exp(xi) T), in closed form through
// se3_left_jacobian_inverse and se3_adjoint (either Jacobian pointer may be null).
void relative_pose_residual(const sdk::SE3& T_a_world, const sdk::SE3& T_b_world, const BaRelativePose& term,
                            Eigen::Matrix<double, 6, 1>& residual, Eigen::Matrix<double, 6, 6>* J_a,
                            Eigen::Matrix<double, 6, 6>* J_b);

// ---------------------------------------------------------------- dense depth alignment (RGB-D)
//
// Point-to-plane ICP between two depth maps with projective data association (Chen & Medioni
// 1991; KinectFusion, Newcombe et al. 2011, Sec. 3.5). ORB-SLAM2's RGB-D mode uses depth only at
// its keypoints; where the colour camera's geometry disagrees with the depth sensor's (7-Scenes:
// depth not registered to colour, colour focal unknown; orb_frontend README, "The 7-Scenes rotation
// shortfall"), keyframe poses fitted to colour alone disagree with the depth they carry. The
// dense alignment of each keyframe's depth against its neighbours' enters local BA as a
// BaRelativePose term, so the poses the maps integrate at agree with the depth.

// A depth map reduced for alignment (block-averaged), in its own pinhole intrinsics, with the
// back-projected points and their normals (camera frame, metres; normal zero where undefined).
struct AlignmentDepth {
  int width = 0, height = 0;
  PinholeK K;
  std::vector<float> depth;              // 0 = no depth
  std::vector<Eigen::Vector3f> points;
  std::vector<Eigen::Vector3f> normals;  // unit, facing the camera, or zero
  int valid = 0;                         // pixels with a point and a normal
  bool empty() const { return valid == 0; }
};

// Reduces a full-resolution depth map (metres, 0 = none, `row_stride` floats per row) of a pinhole
// camera K by `factor` (each output pixel = the mean of a factor x factor block whose valid depths
// agree within 3 %, else none). Depth outside (0, max_depth] (max_depth 0 = no limit) is dropped.
AlignmentDepth make_alignment_depth(const float* depth, int width, int height, std::size_t row_stride,
                                    const PinholeK& K, int factor, double max_depth = 0.0);

// Fills `points` and `normals` (central differences; none across a depth jump over 5 %) and
// `valid` from `depth`, `width`, `height` and `K`.
void fill_points_and_normals(AlignmentDepth& depth);

// Frame-to-model reference (KinectFusion, Newcombe et al. 2011, Sec. 3.3-3.4): several depth
// maps fused into one truncated signed distance function (TSDF) and ray-cast into a target camera.
// Fusion averages each surface over every view, so the model is smoother than any one depth map.
// On 7-Scenes, depth-only odometry against a model of the last 8 frames gets better rotations than
// against the last frame alone, but about the same ATE (5.75 vs 5.87 cm; orb_frontend README,
// "Frame-to-model depth terms"). Each view's points are fused with its pose in the target camera's frame: the
// result is in the target's camera frame, as if `ref` of align_depth. The volume is sparse (8^3
// voxel blocks allocated around the fused points) and lives only for the call.
struct DepthModelOptions {
  double voxel = 0.02;       // m, voxel edge
  double truncation = 0.06;  // m, SDF band fused on either side of each surface point
  double max_depth = 8.0;    // m, depth beyond it is not fused; the ray-cast ends past the farthest fused voxel
  float max_weight = 64;     // running-average weight cap per voxel
};

struct DepthModelView {
  const AlignmentDepth* depth = nullptr;  // not owned; points in the view's camera frame
  sdk::SE3 T_target_view;                 // maps the view's camera points into the target camera
};

// Ray-casts the fused model into a camera with intrinsics K and size width x height at the
// target frame's origin: the depth of the first zero crossing from + (in front) to - along each
// pixel's ray, with points and normals (fill_points_and_normals). Pixels whose ray meets no fused
// surface have none. Options must be finite with truncation >= voxel (else an empty result).
// Deterministic; no shared state.
AlignmentDepth render_depth_model(const std::vector<DepthModelView>& views, const PinholeK& K, int width, int height,
                                  const DepthModelOptions& options = {});

// One alignment of cur to a model (T_model_cur, `information` on the left tangent at the model
// frame, as DepthAlignmentResult) shared out as one relative-pose measurement per view p the
// model was fused from (T_view_model[p]): T_p_cur = T_p_model T_model_cur, with S_p = S Ad(T_p_model)^-1
// and 1/N of the information each, so the N terms together weigh what the one alignment does and
// all vanish at the poses the model was fused at. `information` is positive semi-definite.
std::vector<BaRelativePose> share_model_alignment(const sdk::SE3& T_model_cur, const Eigen::Matrix<double, 6, 6>& information,
                                                  const std::vector<sdk::SE3>& T_view_model);

// [v]x: the matrix with hat(v) w = v x w.
inline Eigen::Matrix3d hat(const Eigen::Vector3d& v) {
  Eigen::Matrix3d m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

// A square root S of a positive semi-definite information (S^T S = information): Lambda^(1/2) V^T
// from its eigen-decomposition, as a Cholesky factor would not exist where a direction carries
// none (a wall's in-plane shifts; DepthAlignmentResult::information). Negative round-off
// eigenvalues count as zero.
Eigen::Matrix<double, 6, 6> sqrt_information(const Eigen::Matrix<double, 6, 6>& information);

// The adjoint of T on sdk::SE3's tangent (translation, then rotation): exp(Ad(T) xi) = T exp(xi) T^-1,
// Ad = [R, [t]x R; 0, R]. Moves a left-tangent information into another frame (DepthEdge).
Eigen::Matrix<double, 6, 6> se3_adjoint(const sdk::SE3& T);

// The inverse left Jacobian of SE(3) at a twist xi = (rho, phi), in closed form (Barfoot, "State
// Estimation for Robotics", Sec. 7.1): log(exp(d) exp(xi)) = xi + J_l^-1(xi) d + O(|d|^2).
Eigen::Matrix<double, 6, 6> se3_left_jacobian_inverse(const Eigen::Matrix<double, 6, 1>& xi);

struct DepthAlignmentOptions {
  int iterations = 15;          // Gauss-Newton iterations
  double max_distance = 0.05;   // m: a pair farther apart than this is not one surface (2x in the first third)
  double min_normal_cos = 0.7;  // the two normals of a pair must agree this well
  // Residuals are whitened by the depth noise model sigma(z) = sigma * z^2 (z in metres, at
  // least 0.3): `huber` and `sigma` are their values at 1 m.
  double huber = 0.01;          // m at 1 m, Huber width of the point-to-plane residual
  double sigma = 0.01;          // m at 1 m, one residual's noise: information = sum w J^T J / sigma(z)^2
  int min_inliers = 300;
  double min_overlap = 0.2;     // inlier pairs / valid pixels of `cur`
};

struct DepthAlignmentResult {
  bool ok = false;
  sdk::SE3 T_ref_cur;                       // maps cur's camera points into ref's camera
  // Left tangent of T_ref_cur (T <- exp(xi) T); positive semi-definite: directions the depth
  // does not constrain (weak_directions of them) carry none.
  Eigen::Matrix<double, 6, 6> information;
  int weak_directions = 0;
  int inliers = 0;
  double overlap = 0;  // inliers / cur.valid
  double rms = 0;      // m, point-to-plane residual of the inliers
  std::string failure; // why ok is false
};

// Aligns `cur` to `ref` from T_ref_cur_init. Deterministic; no shared state.
DepthAlignmentResult align_depth(const AlignmentDepth& ref, const AlignmentDepth& cur, const sdk::SE3& T_ref_cur_init,
                                 const DepthAlignmentOptions& options = {});

}  // namespace orbeez::orb
