// End to end in sequential mode with the replay front end: the synthetic sequence (exact ground
// truth) and 7-Scenes redkitchen (real data, 100 frames), through the CLI, checking the output
// folder and the metrics against what ground-truth poses must give.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <iterator>
#include <sstream>

#include <nlohmann/json.hpp>

#include "orbeez/framework/config.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/io.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/run.h"
#include "orbeez/framework/trajectory.h"
#include "orbeez/sdk/file_io.h"
#include "dataset_options.h"
#include "test_support.h"

namespace orbeez {
namespace {
namespace fs = std::filesystem;

struct CommandResult {
  int exit_code;
  std::string output;
};

// Runs the orbeez CLI with stdout and stderr captured together.
CommandResult orbeez(const std::string& args) {
  CommandResult r;
  r.exit_code = test::run_orbeez(args, &r.output);
  return r;
}

nlohmann::json read_json(const std::string& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

std::size_t count_lines(const std::string& path) {
  std::ifstream in(path);
  std::size_t n = 0;
  std::string line;
  while (std::getline(in, line))
    if (!line.empty() && line[0] != '#') ++n;
  return n;
}

// Every pose moved by -dx, +dx, -dx, ... along the world x axis: an error of RMSE dx whose mean
// an alignment cannot absorb.
Trajectory alternate_along_x(Trajectory trajectory, double dx) {
  for (std::size_t i = 0; i < trajectory.size(); ++i) {
    const sdk::SE3& T = trajectory[i].T_world_cam;
    trajectory[i].T_world_cam =
        sdk::SE3(T.rotation_matrix(), T.translation() + Eigen::Vector3d(i % 2 ? dx : -dx, 0, 0));
  }
  return trajectory;
}

// The first of `plugins` not built into the build tree's plugin folder, or "" when all are.
std::string first_missing_plugin(std::initializer_list<const char*> plugins) {
  for (const char* plugin : plugins) {
    if (!fs::exists(std::string(ORBEEZ_BUILD_PLUGIN_DIR) + "/orbeez_" + plugin + ".so")) return plugin;
  }
  return "";
}

std::string write_config(const std::string& dir, const std::string& yaml) {
  const std::string path = dir + "/config.yaml";
  std::ofstream(path) << yaml;
  return path;
}

TEST(EndToEnd, SyntheticReplayIntoPointsMap) {
  const std::string dir = test::make_temp_dir("e2e-synth");
  const std::string config = write_config(dir, R"(
dataset:
  format: synthetic
  sensor: rgbd
  synthetic: {seed: 7, frames: 60, width: 160, height: 120}
frontend: {plugin: replay_frontend, params: {keyframe_every: 6}}
maps: [{plugin: points_map, name: points, params: {voxel_size: 0.02, pixel_stride: 1}}]
evaluation: {render_stride: 6, save_renders: 2}
output: {dir: )" + dir + "/run}\n");
  const CommandResult r = orbeez("run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("results: " + dir + "/run"), std::string::npos) << r.output;
  const std::string run = dir + "/run";
  for (const char* f : {"config.resolved.yaml", "trajectory.txt", "keyframes.txt", "metrics.json", "trajectory.png",
                        "sparse.ply", "dense.ply", "maps/points/points.ply", "maps/points/dense.ply",
                        "geometry/points_cloud.png", "geometry/sparse_cloud.png", "report.html"}) {
    EXPECT_TRUE(fs::exists(run + "/" + f)) << f;
  }
  EXPECT_EQ(count_lines(run + "/trajectory.txt"), 60u);
  EXPECT_GE(count_lines(run + "/keyframes.txt"), 10u);
  {
    // The geometry plot is in the report (inlined).
    std::ifstream in(run + "/report.html");
    const std::string html((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    EXPECT_NE(html.find("<h2>Geometry</h2>"), std::string::npos);
    EXPECT_NE(html.find("alt='points cloud: distances to the ground-truth surface' src='data:image/jpeg;base64,"),
              std::string::npos);
    EXPECT_NE(html.find("alt='sparse cloud: distances to the ground-truth surface' src='data:image/jpeg;base64,"),
              std::string::npos);
  }
  int renders = 0;
  for (const auto& e : fs::directory_iterator(run + "/renders")) renders += e.path().extension() == ".png";
  EXPECT_EQ(renders, 2);

  const nlohmann::json m = read_json(run + "/metrics.json");
  // Ground-truth poses: no trajectory error, every frame tracked.
  EXPECT_LT(m["ate_rmse_m"].get<double>(), 1e-9);
  ASSERT_TRUE(m["rpe_rot_ratio"].is_number()) << "the orbit turns more than 1 degree per RPE pair";
  EXPECT_NEAR(m["rpe_rot_ratio"].get<double>(), 1.0, 1e-6);
  EXPECT_EQ(m["tracked_fraction"].get<double>(), 1.0);
  EXPECT_EQ(m["rendered_frames"].get<int>(), 10);
  // A point map of exact depth re-renders the geometry closely; colour is limited by splatting.
  EXPECT_LT(m["depth_l1_m"].get<double>(), 0.05);
  EXPECT_GT(m["depth_hit_fraction"].get<double>(), 0.9);  // 1 px stride, 2 cm voxels: few holes
  EXPECT_GT(m["psnr_db"].get<double>(), 15.0);
  EXPECT_GT(m["ssim"].get<double>(), 0.3);
  for (const char* key : {"tracking_fps", "track_ms_mean", "keyframes_dropped", "wall_time_s", "peak_rss_bytes"}) {
    EXPECT_TRUE(m.contains(key)) << key;
  }
  // The resolved config is the run's config with each plugin's defaults written out.
  const Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  const RunConfig original = with_plugin_defaults(load_config(config), registry);
  const RunConfig resolved = load_config(run + "/config.resolved.yaml");
  EXPECT_TRUE(original == resolved);
  EXPECT_GT(resolved.frontend.params.size(), load_config(config).frontend.params.size());

  // `orbeez eval RUN_DIR` recomputes the same numbers from the saved map.
  const CommandResult e = orbeez("eval " + run);
  ASSERT_EQ(e.exit_code, 0) << e.output;
  const nlohmann::json m2 = read_json(run + "/metrics.json");
  EXPECT_NEAR(m2["psnr_db"].get<double>(), m["psnr_db"].get<double>(), 0.5);
  EXPECT_NEAR(m2["depth_l1_m"].get<double>(), m["depth_l1_m"].get<double>(), 0.01);
  EXPECT_LT(m2["ate_rmse_m"].get<double>(), 1e-6);  // re-read from trajectory.txt (9 decimals)
  // Geometry: voxel means of exact depth lie on the surface (accuracy a few mm, well inside the
  // 2 cm voxels), and cover what the ground-truth depth saw. `orbeez eval` gives the same.
  EXPECT_EQ(m["geometry_reference_frames"].get<int>(), 60);
  EXPECT_GT(m["cloud_precision"].get<double>(), 0.99);
  EXPECT_GT(m["cloud_recall"].get<double>(), 0.95);
  EXPECT_LT(m["cloud_accuracy_m"].get<double>(), 0.01);
  EXPECT_EQ(m["cloud_points"], m["map_points_cloud_points"]);
  // The front end's sparse cloud is scored too: replay's points are back-projected exact depth.
  EXPECT_EQ(m["sparse_cloud_points"].get<std::size_t>(), read_ply_geometry(run + "/sparse.ply").positions.size());
  EXPECT_GT(m["sparse_cloud_points"].get<int>(), 100);
  // sparse_points is the run's own count of points handed to the map (each depth point once).
  EXPECT_EQ(m["sparse_points"], m["sparse_cloud_points"]);
  EXPECT_GT(m["sparse_cloud_precision"].get<double>(), 0.99);
  EXPECT_LT(m["sparse_cloud_accuracy_m"].get<double>(), 0.01);
  EXPECT_LT(m["sparse_cloud_recall"].get<double>(), m["cloud_recall"].get<double>());  // sparse is sparse
  for (const char* key : {"cloud_accuracy_m", "cloud_completion_m", "cloud_precision", "cloud_recall", "cloud_fscore",
                          "sparse_cloud_accuracy_m", "sparse_cloud_precision", "sparse_cloud_recall"}) {
    EXPECT_NEAR(m2[key].get<double>(), m[key].get<double>(), 1e-4) << key;  // alignment from 9-decimal poses
  }
  // evaluation.geometry_max_frames caps the reference's frames: 20 of the 60 (every 3rd), the
  // same surface to within its sampling.
  {
    const std::string resolved = run + "/config.resolved.yaml";
    std::ifstream in(resolved);
    std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    in.close();
    const std::string key = "geometry_max_frames: 1000";
    ASSERT_NE(text.find(key), std::string::npos) << text;
    text.replace(text.find(key), key.size(), "geometry_max_frames: 20");
    std::ofstream(resolved) << text;
    const CommandResult capped = orbeez("eval " + run);
    ASSERT_EQ(capped.exit_code, 0) << capped.output;
    const nlohmann::json m3 = read_json(run + "/metrics.json");
    EXPECT_EQ(m3["geometry_reference_frames"].get<int>(), 20);
    EXPECT_GT(m3["cloud_precision"].get<double>(), 0.99);
  }
}

// The geometry metrics score a map in the estimate's frame: a run whose trajectory and dense
// cloud are both moved by one similarity (as a monocular SLAM's frame is arbitrary) scores the
// same as the original, through the Sim3 alignment of the trajectory. A monocular run is scored
// against the dataset's depth all the same, and evaluation.geometry: false turns it off.
TEST(EndToEnd, GeometryMetricsFollowTheTrajectoryAlignment) {
  const std::string dir = test::make_temp_dir("e2e-geometry");
  const auto config_text = [&](const std::string& sensor, const std::string& extra, const std::string& out) {
    return R"(
dataset: {format: synthetic, sensor: )" + sensor + R"(, synthetic: {seed: 3, frames: 24, width: 96, height: 72}}
frontend: {plugin: replay_frontend, params: {keyframe_every: 4}}
maps: [{plugin: points_map, name: pts, params: {voxel_size: 0.03}}]
evaluation: {render_stride: 12, save_renders: 0, align: sim3)" + extra + R"(}
output: {dir: )" + out + "}\n";
  };
  const std::string run = dir + "/run";
  std::ofstream(dir + "/a.yaml") << config_text("rgbd", "", run);
  CommandResult r = orbeez("-q run " + dir + "/a.yaml");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(run + "/metrics.json");
  ASSERT_TRUE(m["cloud_precision"].is_number()) << m.dump();
  EXPECT_GT(m["cloud_precision"].get<double>(), 0.99);
  // The metrics do not depend on the thread budget (pipeline.threads bounds their loops too).
  r = orbeez("-q run " + dir + "/a.yaml --set pipeline.threads=1 --set output.dir=" + dir + "/one_thread");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json one = read_json(dir + "/one_thread/metrics.json");
  for (const char* key : {"cloud_accuracy_m", "cloud_completion_m", "cloud_precision", "cloud_recall",
                          "geometry_reference_points"}) {
    EXPECT_EQ(one[key], m[key]) << key;
  }

  // Move the estimate's frame: p' = s R p + t, on the trajectory and on the map's cloud.
  const std::string moved = dir + "/moved";
  fs::copy(run, moved, fs::copy_options::recursive);
  const double s = 0.5;
  const Eigen::Matrix3d R = Eigen::AngleAxisd(0.6, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  const Eigen::Vector3d t(1.0, -2.0, 0.5);
  Trajectory trajectory = read_trajectory(run + "/trajectory.txt");
  for (StampedPose& p : trajectory) {
    p.T_world_cam = sdk::SE3(Eigen::Matrix3d(R * p.T_world_cam.rotation_matrix()), s * (R * p.T_world_cam.translation()) + t);
  }
  write_trajectory_tum(moved + "/trajectory.txt", trajectory);
  sdk::PointCloud cloud;
  for (const Eigen::Vector3f& p : read_ply_geometry(run + "/maps/pts/dense.ply").positions) {
    cloud.positions.push_back((s * (R * p.cast<double>()) + t).cast<float>());
  }
  ASSERT_GT(cloud.positions.size(), 100u);
  ASSERT_TRUE(sdk::write_point_cloud_ply(moved + "/maps/pts/dense.ply", cloud).is_ok());
  sdk::PointCloud sparse;
  for (const Eigen::Vector3f& p : read_ply_geometry(run + "/sparse.ply").positions) {
    sparse.positions.push_back((s * (R * p.cast<double>()) + t).cast<float>());
  }
  ASSERT_TRUE(sdk::write_point_cloud_ply(moved + "/sparse.ply", sparse).is_ok());
  r = orbeez("-q eval " + moved);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json mm = read_json(moved + "/metrics.json");
  for (const char* key : {"cloud_accuracy_m", "cloud_completion_m", "cloud_precision", "cloud_recall",
                          "sparse_cloud_accuracy_m", "sparse_cloud_precision"}) {
    EXPECT_NEAR(mm[key].get<double>(), m[key].get<double>(), 2e-4) << key;  // poses stored to 9 decimals
  }
  EXPECT_NEAR(mm["ate_scale"].get<double>(), 1 / s, 1e-6);

  // `orbeez render --sequence` of the moved map (its snapshot moved too) writes metres: the map
  // frame scaled by the alignment's 1 / s, so the depth matches the scene's true depth.
  {
    const PlyGeometry snapshot = read_ply_geometry(run + "/maps/pts/points.ply");
    std::ofstream ply(moved + "/maps/pts/points.ply", std::ios::trunc);
    ply << "ply\nformat ascii 1.0\nelement vertex " << snapshot.positions.size()
        << "\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
           "property uchar blue\nend_header\n";
    for (const Eigen::Vector3f& p : snapshot.positions) {
      const Eigen::Vector3d q = s * (R * p.cast<double>()) + t;
      ply << q.x() << ' ' << q.y() << ' ' << q.z() << " 128 128 128\n";
    }
  }
  r = orbeez("-q render " + moved + " --stride 6 --sequence --no-video --out " + dir + "/moved_render");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const auto rendered = open_dataset(test::rgbd_folder(dir + "/moved_render/pts_sequence", "tum"));
  const auto truth = open_dataset(test::synthetic_rgbd(3, 24, 96, 72));  // the config's sequence
  ASSERT_EQ(rendered->size(), 4u);
  for (std::size_t i = 0; i < rendered->size(); ++i) {
    const LoadedFrame a = rendered->load(i), b = truth->load(6 * i);
    std::vector<float> errors;
    for (int y = 0; y < b.depth.height(); ++y)
      for (int x = 0; x < b.depth.width(); ++x)
        if (a.depth.at(x, y) > 0 && b.depth.at(x, y) > 0) errors.push_back(std::abs(a.depth.at(x, y) - b.depth.at(x, y)));
    ASSERT_GT(errors.size(), b.depth.size() / 3) << "frame " << i;
    std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
    EXPECT_LT(errors[errors.size() / 2], 0.06f) << "frame " << i << ": median depth error (m); in map units it is ~50 %";
  }

  // A map whose cloud is gone loses its metrics and its plot at the next `orbeez eval`.
  ASSERT_TRUE(fs::exists(moved + "/geometry/pts_cloud.png"));
  ASSERT_TRUE(fs::exists(moved + "/geometry/sparse_cloud.png"));
  fs::remove(moved + "/maps/pts/dense.ply");
  fs::remove(moved + "/sparse.ply");
  r = orbeez("-q eval " + moved);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_FALSE(read_json(moved + "/metrics.json").contains("cloud_precision"));
  EXPECT_FALSE(read_json(moved + "/metrics.json").contains("sparse_cloud_precision"));
  EXPECT_TRUE(read_json(moved + "/metrics.json").contains("sparse_points"));  // the run's count stays
  EXPECT_FALSE(fs::exists(moved + "/geometry/pts_cloud.png"));
  EXPECT_FALSE(fs::exists(moved + "/geometry/sparse_cloud.png"));

  // Monocular: the run loads no depth, the evaluation reopens the dataset with it.
  std::ofstream(dir + "/mono.yaml") << config_text("monocular", "", dir + "/mono");
  r = orbeez("-q run " + dir + "/mono.yaml");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json mono = read_json(dir + "/mono/metrics.json");
  EXPECT_GT(mono.value("geometry_reference_points", 0), 1000) << mono.dump();
  EXPECT_EQ(mono.value("geometry_reference_frames", 0), 24);

  std::ofstream(dir + "/off.yaml") << config_text("rgbd", ", geometry: false", dir + "/off");
  r = orbeez("-q run " + dir + "/off.yaml");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json off = read_json(dir + "/off/metrics.json");
  EXPECT_FALSE(off.contains("cloud_precision"));
  EXPECT_FALSE(off.contains("geometry_reference_points"));
  EXPECT_FALSE(fs::exists(dir + "/off/geometry"));
}

// evaluation.render_at_estimate: the maps are also rendered at the front end's own poses. With
// replay (exact poses) those renders are the ground-truth ones; after `orbeez eval` on a
// trajectory whose frames alternate +-8 cm along x (the SE3 alignment stays near identity, so
// the ground-truth renders do not move), only the renders at the estimate get worse.
TEST(EndToEnd, RendersAtTheEstimatedPosesAreScoredApart) {
  const std::string dir = test::make_temp_dir("e2e-at-estimate");
  const std::string config = write_config(dir, R"(
dataset:
  format: synthetic
  sensor: rgbd
  synthetic: {seed: 4, frames: 40, width: 160, height: 120}
frontend: {plugin: replay_frontend, params: {keyframe_every: 4}}
maps: [{plugin: points_map, name: pts, params: {voxel_size: 0.02}}]
evaluation: {render_stride: 5, save_renders: 2, render_at_estimate: true}
output: {dir: )" + dir + "/run}\n");
  const CommandResult r = orbeez("run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string run = dir + "/run";
  nlohmann::json m = read_json(run + "/metrics.json");
  for (const char* key : {"psnr_db", "depth_l1_m", "est_psnr_db", "est_depth_l1_m", "map_pts_est_psnr_db"}) {
    ASSERT_TRUE(m.contains(key)) << key << "\n" << m.dump(1);
  }
  EXPECT_NEAR(m["est_psnr_db"].get<double>(), m["psnr_db"].get<double>(), 1e-6);
  EXPECT_NEAR(m["est_depth_l1_m"].get<double>(), m["depth_l1_m"].get<double>(), 1e-9);
  EXPECT_EQ(m["est_rendered_frames"].get<int>(), m["rendered_frames"].get<int>());
  EXPECT_TRUE(fs::exists(run + "/renders/pts_frames.csv")) << "the ground-truth renders are saved as before";
  const double psnr_before = m["psnr_db"].get<double>();

  write_trajectory_tum(run + "/trajectory.txt",
                       alternate_along_x(read_trajectory(run + "/trajectory.txt", TrajectoryFormat::tum), 0.08));
  const CommandResult e = orbeez("eval " + run);
  ASSERT_EQ(e.exit_code, 0) << e.output;
  m = read_json(run + "/metrics.json");
  std::printf("psnr %.3f -> %.3f dB, at the estimate %.3f dB\n", psnr_before, m["psnr_db"].get<double>(),
              m["est_psnr_db"].get<double>());
  EXPECT_NEAR(m["psnr_db"].get<double>(), psnr_before, 0.5) << "ground-truth renders barely move";
  EXPECT_LT(m["est_psnr_db"].get<double>(), m["psnr_db"].get<double>() - 1.0) << "renders at the shifted poses";
}

// The real system in `mode: realtime` at CI size: the synthetic RGB-D orbit paced as fast as
// tracking goes, orb_frontend on the tracking and mapping threads, nerf_map (gpu_cpu, small
// tables) and tsdf_map each on its worker, training between keyframes and for 2 s after.
// Checks the threads deliver: every frame tracked, keyframes reach both maps (none lost to a
// busy map in this size), the NeRF trained, both maps render the ground-truth views, and the
// outputs of a realtime run (report, per-frame log, keyframe counts) are complete.
TEST(EndToEnd, RealtimeOrbIntoNerfAndTsdf) {
  const std::string missing = first_missing_plugin({"orb_frontend", "nerf_map", "gpu_cpu", "tsdf_map"});
  if (!missing.empty()) {
    GTEST_SKIP() << "plugin " << missing << " is not built";
  }
  const std::string dir = test::make_temp_dir("e2e-realtime");
  const std::string config = write_config(dir, R"(
dataset:
  format: synthetic
  sensor: rgbd
  synthetic: {seed: 7, frames: 60, width: 640, height: 480, fps: 30, path: orbit}
frontend: {plugin: orb_frontend, params: {sensor: rgbd}}
maps:
  - {plugin: nerf_map, name: nerf, compute: {plugin: gpu_cpu}, params: {log2_table_size: 15, samples_per_step: 8192}}
  - {plugin: tsdf_map, name: tsdf, params: {voxel_size: 0.04}}
pipeline: {mode: realtime, pace: max, keyframe_queue: 32, on_full: drop, train_after_s: 2}
evaluation: {render_stride: 20, render_scale: 0.25, save_renders: 1, progress_at_s: [1e-6], progress_frames: 1}
output: {dir: )" + dir + "/run}\n");
  const CommandResult r = orbeez("run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string run = dir + "/run";
  EXPECT_NE(r.output.find("report: " + run + "/report.html"), std::string::npos) << r.output;
  EXPECT_TRUE(fs::exists(run + "/maps/nerf/progress.csv")) << "the progress checkpoint ran (its renders download)";
  for (const char* f : {"report.html", "frames.csv", "trajectory.txt", "keyframes.txt", "metrics.json",
                        "maps/nerf/nerf.snapshot", "maps/tsdf/mesh.ply"}) {
    EXPECT_TRUE(fs::exists(run + "/" + f)) << f;
  }
  const nlohmann::json m = read_json(run + "/metrics.json");
  EXPECT_EQ(m["mode"].get<std::string>(), "realtime");
  EXPECT_EQ(m["frames"].get<int>(), 60);
  EXPECT_GE(m["tracked_fraction"].get<double>(), 0.95);
  EXPECT_FALSE(m["interrupted"].get<bool>());
  const int keyframes = m["keyframes"].get<int>();
  EXPECT_GE(keyframes, 3);
  // A 32-deep queue holds every keyframe of 60 frames: nothing withheld or dropped.
  EXPECT_EQ(m["keyframes_dropped"].get<int>(), 0);
  EXPECT_EQ(m["map_nerf_keyframes"].get<int>(), keyframes);
  EXPECT_EQ(m["map_tsdf_keyframes"].get<int>(), keyframes);
  EXPECT_GT(m["map_nerf_iterations"].get<double>(), 0.0);
  // Map <-> backend traffic while tracking and training (versioned_compute.h): images, frames and
  // seeded cells went up; with gpu_cpu (SDK 1.5) running the step helpers, no buffer came back at
  // all - only the step's small results (sample count, loss), each a host wait. The progress
  // checkpoint's renders (which do download) are evaluation and are not counted.
  EXPECT_GT(m["map_nerf_compute_upload_bytes"].get<double>(), 0.0);
  EXPECT_EQ(m["map_nerf_compute_download_bytes"].get<double>(), 0.0);
  EXPECT_GE(m["map_nerf_compute_host_waits"].get<double>(), m["map_nerf_iterations"].get<double>());
  EXPECT_EQ(m["map_nerf_training_helpers_on_host"].get<double>(), 0.0);
  EXPECT_GE(m["map_nerf_compute_host_waits_per_iteration"].get<double>(), 1.0);  // at least the loss
  EXPECT_EQ(m["map_nerf_compute_download_bytes_per_iteration"].get<double>(), 0.0);
  EXPECT_GT(m["pose_corrections"].get<int>(), 0) << "local BA corrections reached the maps";
  // Bounds at about 2.5x what this run measures at f167900 (ATE 3.3 cm, TSDF Depth L1 5.0 cm,
  // hits 0.985; identical in two runs at load 13): realtime keyframe decisions vary with the
  // machine, so this checks the system, not the front end's accuracy (its own tests do). Before
  // f167900 the same run measured 10 cm (the 12be517 regression): this bound would catch it.
  EXPECT_LT(m["ate_rmse_m"].get<double>(), 0.08);
  EXPECT_GT(m["map_tsdf_depth_hit_fraction"].get<double>(), 0.9);
  EXPECT_LT(m["map_tsdf_depth_l1_m"].get<double>(), 0.12);
  EXPECT_EQ(count_lines(run + "/frames.csv"), 61u);  // header + one row per frame
  // Frames follow their keyframes' corrections (AnchoredTrajectory): trajectory.txt moved away
  // from the poses as tracked, which trajectory_online.txt keeps, one line per tracked frame each.
  ASSERT_TRUE(fs::exists(run + "/trajectory_online.txt"));
  EXPECT_EQ(count_lines(run + "/trajectory_online.txt"), count_lines(run + "/trajectory.txt"));
  const Trajectory corrected = read_trajectory(run + "/trajectory.txt", TrajectoryFormat::tum);
  const Trajectory online = read_trajectory(run + "/trajectory_online.txt", TrajectoryFormat::tum);
  ASSERT_EQ(corrected.size(), online.size());
  double moved_m = 0.0;
  for (std::size_t i = 0; i < corrected.size(); ++i) {
    EXPECT_EQ(corrected[i].timestamp, online[i].timestamp);
    moved_m = std::max(moved_m, (corrected[i].T_world_cam.translation() - online[i].T_world_cam.translation()).norm());
  }
  EXPECT_GT(moved_m, 1e-5) << "local BA corrections must move the frames anchored to the corrected keyframes";
  ASSERT_TRUE(m.contains("ate_online_rmse_m"));
  EXPECT_LT(m["ate_online_rmse_m"].get<double>(), 0.08);
}

// The L_rpj vs L_rpj + L_pht ablation's metric: a map that refines the poses it trains on writes
// maps/<name>/refined_keyframes.txt; the evaluation scores it beside the front end's keyframes.
// Here the "refined" poses are the exact keyframes with a known +-1 cm alternating offset along
// x (its SE3-aligned RMSE is 1 cm up to the alignment absorbing the mean), and the front end
// (replay) is exact.
TEST(EndToEnd, RefinedKeyframesOfAMapAreScored) {
  const std::string dir = test::make_temp_dir("e2e-refined");
  const std::string config = write_config(dir, R"(
dataset:
  format: synthetic
  sensor: rgbd
  synthetic: {seed: 5, frames: 40, width: 120, height: 90}
frontend: {plugin: replay_frontend, params: {keyframe_every: 4}}
maps: [{plugin: points_map, name: pts, params: {voxel_size: 0.03}}]
evaluation: {render_stride: 20, save_renders: 0}
output: {dir: )" + dir + "/run}\n");
  const CommandResult r = orbeez("run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const std::string run = dir + "/run";
  nlohmann::json m = read_json(run + "/metrics.json");
  EXPECT_FALSE(m.contains("keyframe_ate_rmse_m")) << "no map refined anything";
  const Trajectory refined = alternate_along_x(read_trajectory(run + "/keyframes.txt", TrajectoryFormat::tum), 0.01);
  ASSERT_GE(refined.size(), 8u);
  write_trajectory_tum(run + "/maps/pts/refined_keyframes.txt", refined);
  const CommandResult e = orbeez("eval " + run);
  ASSERT_EQ(e.exit_code, 0) << e.output;
  m = read_json(run + "/metrics.json");
  ASSERT_TRUE(m.contains("keyframe_ate_rmse_m")) << m.dump(1);
  EXPECT_LT(m["keyframe_ate_rmse_m"].get<double>(), 1e-6);
  ASSERT_TRUE(m.contains("map_pts_refined_keyframe_ate_rmse_m")) << m.dump(1);
  EXPECT_NEAR(m["map_pts_refined_keyframe_ate_rmse_m"].get<double>(), 0.01, 0.002);
}

// evaluation.holdout_every: the front end never sees the held-out frames; renders are judged on
// exactly those.
TEST(EndToEnd, HoldOutFramesAreEvaluatedOnly) {
  const std::string dir = test::make_temp_dir("e2e-holdout");
  const std::string config = write_config(dir, R"(
dataset:
  format: synthetic
  sensor: rgbd
  synthetic: {seed: 7, frames: 40, width: 120, height: 90}
frontend: {plugin: replay_frontend, params: {keyframe_every: 2}}
maps: [{plugin: points_map, name: points, params: {voxel_size: 0.02}}]
evaluation: {holdout_every: 4, save_renders: 0}
output: {dir: )" + dir + "/run}\n");
  const CommandResult r = orbeez("run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(dir + "/run/metrics.json");
  EXPECT_EQ(m["frames"].get<int>(), 30);
  EXPECT_EQ(m["holdout_frames"].get<int>(), 10);
  EXPECT_EQ(m["tracked_fraction"].get<double>(), 1.0);
  EXPECT_FALSE(m["interrupted"].get<bool>());
  EXPECT_EQ(m["rendered_frames"].get<int>(), 10);
  EXPECT_EQ(count_lines(dir + "/run/trajectory.txt"), 30u);
  // The rendered frames are the held-out ones (index % 4 == 3), and none of them was tracked.
  std::ifstream csv(dir + "/run/renders/points_frames.csv");
  std::string line;
  std::getline(csv, line);
  int rows = 0;
  while (std::getline(csv, line)) {
    EXPECT_EQ(std::stoi(line.substr(0, line.find(','))) % 4, 3) << line;
    ++rows;
  }
  EXPECT_EQ(rows, 10);
  std::ifstream frames(dir + "/run/frames.csv");
  std::getline(frames, line);
  while (std::getline(frames, line)) EXPECT_NE(std::stoi(line.substr(0, line.find(','))) % 4, 3) << line;
}

TEST(EndToEnd, SynthWritesATumSequenceThatRunsAsTum) {
  const std::string dir = test::make_temp_dir("e2e-tum");
  const CommandResult s = orbeez("synth --out " + dir + "/seq --frames 20 --width 80 --height 60 --seed 2");
  ASSERT_EQ(s.exit_code, 0) << s.output;
  EXPECT_EQ(count_lines(dir + "/seq/rgb.txt"), 20u);
  const std::string config = write_config(dir, R"(
dataset: {format: tum, path: seq, sensor: rgbd}
frontend: {plugin: replay_frontend}
maps: [{plugin: points_map}]
output: {dir: )" + dir + "/run}\n");
  const CommandResult r = orbeez("-q run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(dir + "/run/metrics.json");
  EXPECT_EQ(m["frames"].get<int>(), 20);
  EXPECT_LT(m["ate_rmse_m"].get<double>(), 1e-5);  // TUM files store poses to 9 decimals
}

TEST(EndToEnd, SevenScenesHundredFramesWithReplay) {
  ORBEEZ_REQUIRE_DATASET(data, "7scenes_redkitchen_a");
  const std::string dir = test::make_temp_dir("e2e-7scenes");
  const std::string config = write_config(dir, R"(
dataset: {format: 7scenes, path: )" + data + R"(, sensor: rgbd, max_frames: 100}
frontend: {plugin: replay_frontend, params: {keyframe_every: 10, keyframe_distance: 0, keyframe_angle_deg: 0}}
maps: [{plugin: points_map, params: {voxel_size: 0.02}}]
evaluation: {render_stride: 10, render_scale: 0.5}
output: {dir: )" + dir + "/run}\n");
  const CommandResult r = orbeez("-q run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(dir + "/run/metrics.json");
  EXPECT_EQ(m["frames"].get<int>(), 100);
  EXPECT_EQ(m["tracked_fraction"].get<double>(), 1.0);
  EXPECT_LT(m["ate_rmse_m"].get<double>(), 1e-9);
  EXPECT_EQ(m["keyframes"].get<int>(), 10);
  EXPECT_EQ(m["rendered_frames"].get<int>(), 10);
  // Measured 16.7 dB / 0.085 m with these settings (Kinect colour is not registered to depth,
  // and 2 cm splats leave holes); the bounds catch a broken pose convention, which gives < 10 dB.
  EXPECT_GT(m["psnr_db"].get<double>(), 14.0);
  EXPECT_LT(m["depth_l1_m"].get<double>(), 0.15);
  // The map is the keyframes' ground-truth depth voxelised: measured precision 1.000, recall 0.988
  // (the other 90 frames see a little more), accuracy 4.8 mm; a wrong depth camera or pose
  // convention puts most points off the surface.
  EXPECT_EQ(m["geometry_reference_frames"].get<int>(), 100);
  EXPECT_GT(m["cloud_precision"].get<double>(), 0.99);
  EXPECT_GT(m["cloud_recall"].get<double>(), 0.95);
  EXPECT_LT(m["cloud_accuracy_m"].get<double>(), 0.01);
}

// The real system through the host on real data (DESIGN.md, Tests): 7-Scenes RGB-D, 150 frames,
// orb_frontend into tsdf_map, sequential (deterministic). Bounds on ATE and on the TSDF's depth
// at the run's own poses, from the measured values with room for a few mm of BA-cap jitter.
TEST(EndToEnd, SevenScenesOrbRgbdIntoTsdfSequential) {
  ORBEEZ_REQUIRE_DATASET(data, "7scenes_redkitchen_a");
  if (const std::string missing = first_missing_plugin({"orb_frontend", "tsdf_map"}); !missing.empty()) {
    GTEST_SKIP() << "plugin " << missing << " is not built";
  }
  const std::string dir = test::make_temp_dir("e2e-7scenes-orb");
  const std::string config = write_config(dir, R"(
dataset: {format: 7scenes, path: )" + data + R"(, sensor: rgbd, max_frames: 150}
frontend: {plugin: orb_frontend, params: {sensor: rgbd, features: 1000}}
maps: [{plugin: tsdf_map, params: {voxel_size: 0.02, truncation: 0.08}}]
pipeline: {mode: sequential, map_steps_per_keyframe: 1000}
evaluation: {render_stride: 15, render_scale: 0.5, render_at_estimate: true}
output: {dir: )" + dir + "/run}\n");
  const CommandResult r = orbeez("-q run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(dir + "/run/metrics.json");
  EXPECT_EQ(m["frames"].get<int>(), 150);
  EXPECT_GE(m["tracked_fraction"].get<double>(), 0.99);
  EXPECT_GE(m["keyframes"].get<int>(), 10);
  // Measured 1.66 cm and 6.0 cm (2026-12-24); a wrong pose convention or scale gives decimetres.
  EXPECT_LT(m["ate_rmse_m"].get<double>(), 0.03);
  EXPECT_LT(m["est_depth_l1_m"].get<double>(), 0.09);
  EXPECT_EQ(m["rendered_frames"].get<int>(), 10);
  // The TSDF built at the run's own poses against the ground-truth depth, through the SE3
  // alignment: measured precision 0.46 (cloud) / 0.48 (mesh), recall 0.35 / 0.31 at 5 cm, as blurred
  // as its renders at the estimate (6 cm); an alignment applied the wrong way gives ~0.
  EXPECT_GT(m["cloud_precision"].get<double>(), 0.3);
  EXPECT_GT(m["mesh_precision"].get<double>(), 0.3);
  EXPECT_GT(m["mesh_recall"].get<double>(), 0.25);
}

// 7-Scenes, 200 frames at their ground-truth poses (replay, a keyframe every 10th), into nerf_map
// on gpu_cpu: 800 colour-only steps, renders every 50th pose, geometry against every 4th depth
// map. `frontend_params` / `map_params` are appended (", key: value, ...").
std::string seven_scenes_nerf_config(const std::string& data, const std::string& out, const std::string& frontend_params,
                                     const std::string& map_params) {
  return R"(
dataset: {format: 7scenes, path: )" + data + R"(, sensor: rgbd, max_frames: 200}
frontend: {plugin: replay_frontend, params: {keyframe_every: 10, keyframe_distance: 0, keyframe_angle_deg: 0)" +
         frontend_params + R"(}}
maps:
  - plugin: nerf_map
    compute: gpu_cpu
    params: {bounds_margin: 0.5, log2_table_size: 16, samples_per_step: 16384, depth_weight: 0,
             color_intrinsics: [530, 530, 320, 240, 640, 480], clip_to_content: true,
             cone_angle: 0.0078125, near_gradient_scale_m: 0.5, seed: 1)" +
         map_params + R"(}
pipeline: {mode: sequential, map_steps_per_keyframe: 10, train_after_steps: 600}
evaluation: {render_stride: 50, render_scale: 0.25, geometry_stride: 4}
output: {dir: )" + out + "}\n";
}

// nerf_map's geometry on real data: 7-Scenes, 200 frames at their ground-truth poses (replay),
// 20 keyframes, colour-only training for 800 steps, then the dense cloud (ray-casting
// triangulation, Sec. IV-C, in 4^3 sub-cells) and the density's iso-surface mesh scored by the
// geometry metrics against every 4th ground-truth depth map. Issue 3's bar is 80 % of the cloud
// within 5 cm. Measured (2026-12-25, 2 threads, 16 s): cloud precision 0.9997 / recall 0.928,
// mesh 0.982 / 0.684 (0.818 / 0.735 without mesh_cloud_subcells), PSNR 23.8 dB. One point per cell (export_subdivisions 1) gives recall 0.655;
// no sparse-point boost gives 61 points (the young field's weights rarely pass 0.1); a cloud or
// mesh in the wrong frame scores ~0.
TEST(EndToEnd, SevenScenesReplayIntoNerfScoresItsCloudAndMesh) {
  ORBEEZ_REQUIRE_DATASET(data, "7scenes_redkitchen_a");
  if (const std::string missing = first_missing_plugin({"nerf_map", "gpu_cpu"}); !missing.empty()) {
    GTEST_SKIP() << "plugin " << missing << " is not built";
  }
  const std::string dir = test::make_temp_dir("e2e-7scenes-nerf");
  const std::string config = write_config(dir, seven_scenes_nerf_config(data, dir + "/run", "", ""));
  const CommandResult r = orbeez("-q run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(dir + "/run/metrics.json");
  EXPECT_EQ(m["keyframes"].get<int>(), 20);
  EXPECT_EQ(m["map_nerf_map_steps"].get<int>(), 800);
  EXPECT_EQ(m["geometry_reference_frames"].get<int>(), 50);
  EXPECT_GT(m["psnr_db"].get<double>(), 20.0);
  ASSERT_TRUE(m["cloud_precision"].is_number()) << m.dump();
  EXPECT_GT(m["cloud_points"].get<int>(), 50000);
  EXPECT_GT(m["cloud_precision"].get<double>(), 0.95);
  EXPECT_GT(m["cloud_recall"].get<double>(), 0.85);
  EXPECT_LT(m["cloud_accuracy_m"].get<double>(), 0.02);
  ASSERT_TRUE(m["mesh_precision"].is_number()) << m.dump();
  EXPECT_GT(m["mesh_precision"].get<double>(), 0.9);
  EXPECT_GT(m["mesh_recall"].get<double>(), 0.6);
  EXPECT_GT(m["mesh_fscore"].get<double>(), 0.75);
  // The same numbers under the map's own prefix, and the files the metrics read.
  EXPECT_EQ(m["map_nerf_map_cloud_recall"], m["cloud_recall"]);
  EXPECT_TRUE(fs::is_regular_file(dir + "/run/maps/nerf_map/dense.ply"));
  EXPECT_TRUE(fs::is_regular_file(dir + "/run/maps/nerf_map/mesh.ply"));
}

// The same map with nothing of the depth sensor in it: replay_frontend's sparse points triangulated
// from colour at the ground-truth poses (sparse_points: triangulated) give the bounds, the seeds
// and the boost. They appear from the third keyframe on, nearer than the depth grid's, so the
// box is taken from the cameras' view sphere (bounds_view_sphere). Measured: PSNR 23.2 dB (23.8
// with the depth grid), Depth L1 0.28 m (0.23), dense cloud precision 0.68 / recall 0.17 (1.0 /
// 0.93): the depth grid's points carry most of the cloud's quality, the field's geometry little
// (nerf_map README, "Colour only, end to end").
TEST(EndToEnd, SevenScenesColourOnlyReplayIntoNerf) {
  ORBEEZ_REQUIRE_DATASET(data, "7scenes_redkitchen_a");
  if (const std::string missing = first_missing_plugin({"nerf_map", "gpu_cpu"}); !missing.empty()) {
    GTEST_SKIP() << "plugin " << missing << " is not built";
  }
  const std::string dir = test::make_temp_dir("e2e-7scenes-colour-nerf");
  const std::string config = write_config(
      dir, seven_scenes_nerf_config(data, dir + "/run",
                                    ", sparse_points: triangulated, triangulation_intrinsics: [530, 530, 320, 240, 640, 480]",
                                    ", bounds_view_sphere: true"));
  const CommandResult r = orbeez("-q run " + config);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(dir + "/run/metrics.json");
  EXPECT_EQ(m["map_nerf_map_steps"].get<int>(), 800);
  ASSERT_TRUE(m["sparse_cloud_precision"].is_number()) << m.dump();
  EXPECT_GT(m["sparse_cloud_points"].get<int>(), 1000);
  EXPECT_GT(m["psnr_db"].get<double>(), 22.0);
  EXPECT_LT(m["depth_l1_m"].get<double>(), 0.4);
  ASSERT_TRUE(m["cloud_precision"].is_number()) << m.dump();
  EXPECT_GT(m["cloud_precision"].get<double>(), 0.6);
  EXPECT_GT(m["cloud_recall"].get<double>(), 0.1);
}

// replay_frontend's colour-only sparse points (sparse_points: triangulated) on real Kinect data,
// scored by the evaluation's sparse_* metrics against the ground-truth depth. 7-Scenes' given
// camera (585 px) is the depth sensor's; at the colour camera's ~530 px (as nerf_map's
// color_intrinsics) 71 % of 6 575 points lie within 5 cm (mean 7.5 cm), at 585 px 41 % (mean
// 23 cm): the test holds both, so the points follow the colour images' geometry. The depth grid's
// points score ~1.0 (sensor depth at the ground-truth poses).
TEST(EndToEnd, SevenScenesReplayTriangulatesSparsePointsFromColour) {
  ORBEEZ_REQUIRE_DATASET(data, "7scenes_redkitchen_a");
  const std::string dir = test::make_temp_dir("e2e-7scenes-triangulated");
  const auto run = [&](const std::string& name, const std::string& params) {
    const std::string config = write_config(dir, R"(
dataset: {format: 7scenes, path: )" + data + R"(, sensor: rgbd}
frontend: {plugin: replay_frontend, params: {keyframe_every: 10, keyframe_distance: 0, keyframe_angle_deg: 0, )" +
                                                     params + R"(}}
maps: []
pipeline: {mode: sequential}
evaluation: {render_stride: 50, geometry_stride: 4}
output: {dir: )" + dir + "/" + name + "}\n");
    const CommandResult r = orbeez("-q run " + config);
    EXPECT_EQ(r.exit_code, 0) << r.output;
    return r.exit_code == 0 ? read_json(dir + "/" + name + "/metrics.json") : nlohmann::json::object();
  };
  const nlohmann::json colour = run("colour", "sparse_points: triangulated, triangulation_intrinsics: [530, 530, 320, 240, 640, 480]");
  ASSERT_TRUE(colour["sparse_cloud_precision"].is_number()) << colour.dump();
  EXPECT_GT(colour["sparse_cloud_points"].get<int>(), 4000);
  EXPECT_GT(colour["sparse_cloud_precision"].get<double>(), 0.65);
  EXPECT_LT(colour["sparse_cloud_accuracy_m"].get<double>(), 0.1);
  EXPECT_EQ(colour["frontend_points"], colour["sparse_cloud_points"]);
  // Points moved by a further view were handed to the maps again (same id): more than are kept.
  EXPECT_GT(colour["sparse_points"].get<int>(), colour["sparse_cloud_points"].get<int>());
  const nlohmann::json depth_camera = run("depth_camera", "sparse_points: triangulated");
  ASSERT_TRUE(depth_camera["sparse_cloud_precision"].is_number()) << depth_camera.dump();
  EXPECT_LT(depth_camera["sparse_cloud_precision"].get<double>(), colour["sparse_cloud_precision"].get<double>() - 0.15);
  const nlohmann::json sensor = run("sensor", "sparse_points: depth");
  ASSERT_TRUE(sensor["sparse_cloud_precision"].is_number()) << sensor.dump();
  EXPECT_GT(sensor["sparse_cloud_precision"].get<double>(), 0.99);
}

TEST(EndToEnd, EvalScoresAnyTumTrajectory) {
  ORBEEZ_REQUIRE_DATASET(data, "trajectories");
  const std::string estimate = data + "/freiburg1_xyz-rgbdslam.txt";
  const std::string groundtruth = data + "/freiburg1_xyz-groundtruth.txt";
  const std::string dir = test::make_temp_dir("e2e-eval");
  const CommandResult r = orbeez("eval --estimate " + estimate + " --groundtruth " + groundtruth + " --align se3 --json " +
                                 dir + "/m.json --plot " + dir + "/p.png");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  const nlohmann::json m = read_json(dir + "/m.json");
  EXPECT_GT(m["ate_rmse_m"].get<double>(), 0.005);
  EXPECT_LT(m["ate_rmse_m"].get<double>(), 0.03);  // RGBD-SLAM on fr1/xyz: 1.4 cm published
  EXPECT_TRUE(fs::exists(dir + "/p.png"));
}

TEST(EndToEnd, PluginsListsTheExamplesWithParameters) {
  const CommandResult r = orbeez("plugins");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("replay_frontend"), std::string::npos);
  EXPECT_NE(r.output.find("points_map"), std::string::npos);
  EXPECT_NE(r.output.find("voxel_size=0.02"), std::string::npos) << r.output;
  const CommandResult p = orbeez("plugins --params replay_frontend");
  ASSERT_EQ(p.exit_code, 0) << p.output;
  EXPECT_NE(p.output.find("keyframe_every"), std::string::npos);
  EXPECT_NE(p.output.find("range [1,"), std::string::npos) << p.output;
}

TEST(EndToEnd, CompareTabulatesTwoConfigs) {
  const std::string dir = test::make_temp_dir("e2e-compare");
  const std::string base = R"(
dataset: {format: synthetic, sensor: rgbd, synthetic: {frames: 12, width: 64, height: 48}}
frontend: {plugin: replay_frontend, params: {keyframe_every: 4}}
evaluation: {render_stride: 6}
output: {dir: unused}
)";
  std::ofstream(dir + "/coarse.yaml") << base << "maps: [{plugin: points_map, params: {voxel_size: 0.1}}]\n";
  std::ofstream(dir + "/fine.yaml") << base << "maps: [{plugin: points_map, params: {voxel_size: 0.01}}]\n";
  const CommandResult r = orbeez("compare " + dir + "/coarse.yaml " + dir + "/fine.yaml --repeat 2 --out " + dir + "/cmp");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::ifstream md(dir + "/cmp/compare.md");
  std::stringstream ss;
  ss << md.rdbuf();
  const std::string table = ss.str();
  EXPECT_NE(table.find("| coarse |"), std::string::npos) << table;
  EXPECT_NE(table.find("| fine |"), std::string::npos) << table;
  EXPECT_NE(table.find("PSNR (dB)"), std::string::npos);
  EXPECT_NE(table.find("rotation ratio"), std::string::npos);
  EXPECT_NE(table.find("map waits/it"), std::string::npos);  // backend traffic (maps with compute)
  EXPECT_NE(table.find("sparse precision %"), std::string::npos);
  EXPECT_NE(table.find("cloud precision %"), std::string::npos);
  EXPECT_NE(table.find("mesh F-score"), std::string::npos);
  EXPECT_EQ(count_lines(dir + "/cmp/compare.csv"), 3u);
  EXPECT_NE(table.find("| map_points_map_dense_points |"), std::string::npos) << "every metric is tabulated";
  EXPECT_TRUE(fs::exists(dir + "/cmp/fine_r1/metrics.json"));
}

// An ablation from one config: each --variant's overrides reach its run (the coarser voxel grid
// keeps fewer points), rows are named config/variant, and the table lists what each variant set.
TEST(EndToEnd, CompareRunsVariantsOfOneConfig) {
  const std::string dir = test::make_temp_dir("e2e-compare-variants");
  std::ofstream(dir + "/base.yaml") << R"(
dataset: {format: synthetic, sensor: rgbd, synthetic: {frames: 12, width: 64, height: 48}}
frontend: {plugin: replay_frontend, params: {keyframe_every: 4}}
maps: [{plugin: points_map, params: {voxel_size: 0.02}}]
evaluation: {render_stride: 6}
output: {dir: unused}
)";
  const CommandResult r = orbeez("compare " + dir + "/base.yaml --variant 'default:' --variant " +
                                 "'coarse: maps.0.params.voxel_size=0.2; evaluation.render_stride=12' --out " + dir + "/cmp");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::stringstream md;
  md << std::ifstream(dir + "/cmp/compare.md").rdbuf();
  const std::string table = md.str();
  EXPECT_NE(table.find("| base/default |"), std::string::npos) << table;
  EXPECT_NE(table.find("| base/coarse |"), std::string::npos) << table;
  EXPECT_NE(table.find("`default`: none (baseline)"), std::string::npos) << table;
  EXPECT_NE(table.find("`coarse`: `maps.0.params.voxel_size=0.2` `evaluation.render_stride=12`"), std::string::npos)
      << table;
  // The dense-point counts of the two runs, read from their own metrics.
  const auto points = [&](const std::string& run) {
    const nlohmann::json m = read_json(dir + "/cmp/" + run + "/metrics.json");
    return m.value("map_points_map_dense_points", -1.0);
  };
  const double fine = points("base-default"), coarse = points("base-coarse");
  ASSERT_GT(coarse, 0.0);
  EXPECT_GT(fine, 2.0 * coarse) << "the variant's voxel_size did not reach its run";
  // Each row ran the config as resolved when the compare started (OUT/configs/<row>.yaml), so an
  // edit of base.yaml during a long compare cannot reach later rows: the snapshot holds the
  // variant's overrides, and each run's resolved config is that snapshot (but for output.dir).
  for (const char* row : {"base-default", "base-coarse"}) {
    const std::string snapshot = dir + "/cmp/configs/" + row + ".yaml";
    ASSERT_TRUE(fs::exists(snapshot)) << snapshot;
    const RunConfig ran = load_config(dir + "/cmp/" + row + "/config.resolved.yaml");
    RunConfig expected = with_plugin_defaults(load_config(snapshot), Registry({ORBEEZ_BUILD_PLUGIN_DIR}));
    expected.output = ran.output;
    EXPECT_EQ(ran, expected) << row;
  }
  EXPECT_EQ(load_config(dir + "/cmp/configs/base-coarse.yaml").evaluation.render_stride, 12u);

  // A malformed variant is refused before anything runs or any folder is made.
  const std::string out = dir + "/refused";
  const CommandResult bad = orbeez("compare " + dir + "/base.yaml --variant 'no colon here' --out " + out);
  EXPECT_NE(bad.exit_code, 0);
  EXPECT_NE(bad.output.find("--variant"), std::string::npos) << bad.output;
  EXPECT_FALSE(fs::exists(out));
  // So is a variant whose overrides make the config invalid (checked with the config's loader).
  const CommandResult bad_value = orbeez("compare " + dir + "/base.yaml --variant 'x: pipeline.mode=warp' --out " + out);
  EXPECT_NE(bad_value.exit_code, 0);
  EXPECT_NE(bad_value.output.find("warp"), std::string::npos) << bad_value.output;
  EXPECT_FALSE(fs::exists(out));
  // A plugin parameter is only known to the plugin: that run fails, and compare names the row.
  const CommandResult bad_param =
      orbeez("compare " + dir + "/base.yaml --variant 'x: maps.0.params.nope=1' --out " + out);
  EXPECT_NE(bad_param.exit_code, 0);
  EXPECT_NE(bad_param.output.find("nope"), std::string::npos) << bad_param.output;
  EXPECT_NE(bad_param.output.find("base/x"), std::string::npos) << bad_param.output;
}

}  // namespace
}  // namespace orbeez
