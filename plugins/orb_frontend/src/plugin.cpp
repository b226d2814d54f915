// orb_frontend: the ORB visual odometry front end of Orbeez-SLAM (paper Sec. IV-A/B after
// ORB-SLAM2) as an SDK Frontend plugin. Parameters map one to one onto SystemOptions; the work
// is OrbSystem's (src/system).
#include <algorithm>
#include <memory>

#include "orb_system.h"
#include "orbeez/sdk/export.h"

namespace {
using namespace orbeez::sdk;
using orbeez::orb::OrbSystem;
using orbeez::orb::SensorMode;
using orbeez::orb::SystemOptions;

class OrbFrontend : public Frontend {
 public:
  Status configure(const ParamSet& params, HostContext& host) override {
    host_ = &host;
    SystemOptions o;
    const std::string& sensor = params.get_string("sensor");
    o.sensor = sensor == "monocular" ? SensorMode::monocular : sensor == "rgbd" ? SensorMode::rgbd : SensorMode::from_frame;
    o.orb.features = static_cast<int>(params.get_int("features"));
    o.orb.levels = static_cast<int>(params.get_int("levels"));
    o.orb.scale_factor = static_cast<float>(params.get_real("scale_factor"));
    o.orb.fast_threshold = static_cast<int>(params.get_int("fast_threshold"));
    o.orb.fast_threshold_min = static_cast<int>(params.get_int("fast_threshold_min"));
    o.stereo_baseline = params.get_real("stereo_baseline");
    o.close_depth_factor = params.get_real("close_depth_factor");
    o.max_depth = params.get_real("max_depth");
    o.depth_factor = params.get_real("depth_factor");
    o.keyframe_ratio_mono = params.get_real("keyframe_ratio_mono");
    o.keyframe_ratio_rgbd = params.get_real("keyframe_ratio_rgbd");
    o.keyframe_max_frames = static_cast<int>(params.get_int("keyframe_max_frames"));
    o.keyframe_keeps_outliers = params.get_bool("keyframe_keeps_outliers");
    o.keyframe_outlier_chi2 = params.get_real("keyframe_outlier_chi2");
    o.keyframe_redundancy_rgbd = params.get_real("keyframe_redundancy_rgbd");
    o.keyframe_point_dedup_rgbd = params.get_bool("keyframe_point_dedup_rgbd");
    o.point_recent_descriptor = params.get_bool("point_recent_descriptor");
    o.motion_window = params.get_real("motion_window");
    o.reset_max_keyframes = static_cast<int>(params.get_int("reset_max_keyframes"));
    o.triangulation_neighbors_mono = static_cast<int>(params.get_int("triangulation_neighbors_mono"));
    o.triangulation_neighbors_rgbd = static_cast<int>(params.get_int("triangulation_neighbors_rgbd"));
    o.ba_iterations = static_cast<int>(params.get_int("ba_iterations"));
    o.ba_max_seconds = params.get_real("ba_max_seconds");
    o.ba_interrupt_on_keyframe = params.get_bool("ba_interrupt_on_keyframe");
    o.ba_solver = params.get_string("ba_solver") == "ceres" ? orbeez::orb::BaSolver::ceres : orbeez::orb::BaSolver::native;
    o.final_ba_seconds = params.get_real("final_ba_seconds");
    o.chi2_mono = params.get_real("chi2_mono");
    o.chi2_depth = params.get_real("chi2_depth");
    o.depth_alignment_neighbors = static_cast<int>(params.get_int("depth_alignment_neighbors"));
    o.depth_alignment_weight = params.get_real("depth_alignment_weight");
    o.depth_alignment_factor = static_cast<int>(params.get_int("depth_alignment_factor"));
    o.depth_alignment_model = params.get_bool("depth_alignment_model");
    o.depth_model_voxel = params.get_real("depth_model_voxel");
    o.init_reset_frames = static_cast<int>(params.get_int("init_reset_frames"));
    o.init_min_matches = static_cast<int>(params.get_int("init_min_matches"));
    o.relocalization_min_inliers = static_cast<int>(params.get_int("relocalization_min_inliers"));
    o.relocalization_candidates = static_cast<int>(params.get_int("relocalization_candidates"));
    o.loop_closing = params.get_bool("loop_closing");
    o.loop_min_score_ratio = params.get_real("loop_min_score_ratio");
    o.loop_consistency = static_cast<int>(params.get_int("loop_consistency"));
    o.loop_min_inliers = static_cast<int>(params.get_int("loop_min_inliers"));
    o.loop_min_matches = static_cast<int>(params.get_int("loop_min_matches"));
    o.loop_merge_distance = static_cast<int>(params.get_int("loop_merge_distance"));
    o.loop_pose_graph_seconds = params.get_real("loop_pose_graph_seconds");
    o.loop_global_ba_seconds = params.get_real("loop_global_ba_seconds");
    const std::int64_t seed = params.get_int("seed");
    o.seed = seed >= 0 ? static_cast<std::uint64_t>(seed) : host.seed();
    o.threads = 1;  // the mapping thread is one of the host's threads; Ceres stays on it
    // Feature extraction splits pyramid levels over up to two threads; no more than the host's
    // budget for this plugin (realtime on two cores gives the front end one: the maps have the other).
    o.orb.threads = std::max(1, std::min(o.orb.threads, host.thread_budget()));
    o.deterministic = host.deterministic();
    const std::string problem = o.check();
    if (!problem.empty()) return Status::invalid_argument("orb_frontend: " + problem);
    system_ = std::make_unique<OrbSystem>(o);
    HostContext* h = host_;
    system_->set_log([h](const std::string& line) { ORBEEZ_LOG(*h, debug, line); });
    system_->set_loop_log([h](int level, const std::string& line) {
      if (level >= 2) ORBEEZ_LOG(*h, warn, "orb_frontend: " << line);
      else if (level == 1) ORBEEZ_LOG(*h, info, "orb_frontend: " << line);
      else ORBEEZ_LOG(*h, debug, "orb_frontend: " << line);
    });
    system_->set_stop_check([h] { return h->stop_requested(); });
    return Status::ok();
  }

  Status track(const Frame& frame, const TrackContext& context, TrackingResult& result) override {
    if (!system_) return Status::failed_precondition("orb_frontend: track before configure");
    return system_->track(frame, context, result);
  }

  Status background_step(FrontendOutput& output, bool& did_work) override {
    did_work = false;
    if (!system_) return Status::ok();
    return system_->background_step(output, did_work);
  }

  Status finish(FrontendOutput& output) override {
    if (!system_) return Status::ok();
    return system_->finish(output);
  }

  Status sparse_points(std::vector<SparsePoint>& points) const override {
    points.clear();
    if (system_) points = system_->sparse_points();
    return Status::ok();
  }

  Status stats(FrontendStats& stats) const override {
    stats = system_ ? system_->stats() : FrontendStats{};
    return Status::ok();
  }

 private:
  HostContext* host_ = nullptr;
  std::unique_ptr<OrbSystem> system_;
};

const ParamSpec kParams[] = {
    {"sensor", ParamType::string, "auto", "monocular | rgbd | auto (RGB-D when the first frame has depth)", 1, 0,
     "auto|monocular|rgbd"},
    {"features", ParamType::integer, "1000", "ORB features per frame (ORB-SLAM2: 1000; KITTI 2000)", 50, 20000},
    {"levels", ParamType::integer, "8", "pyramid levels", 1, 16},
    {"scale_factor", ParamType::real, "1.2", "scale between pyramid levels", 1.01, 3.99},
    {"fast_threshold", ParamType::integer, "20", "initial FAST threshold", 1, 255},
    {"fast_threshold_min", ParamType::integer, "7", "FAST threshold for cells where the initial one finds nothing",
     1, 255},
    {"stereo_baseline", ParamType::real, "0.08", "RGB-D virtual stereo baseline in metres (bf = fx * baseline)",
     1e-4, 10},
    {"close_depth_factor", ParamType::real, "40", "close points: depth < factor * baseline (ORB-SLAM2 ThDepth)", 1,
     1e4},
    {"max_depth", ParamType::real, "0", "ignore depths beyond this many metres (0 = keep all)", 0, 1e4},
    {"depth_factor", ParamType::real, "1", "multiplies the host's metric depth (only for a mis-scaled dataset)",
     1e-6, 1e6},
    {"keyframe_ratio_mono", ParamType::real, "0.9", "keyframe when tracked < ratio * reference keyframe's (mono)",
     0.01, 1},
    {"keyframe_ratio_rgbd", ParamType::real, "0.9",
     "the same ratio for RGB-D (ORB-SLAM2: 0.75, with its count; here 0.9, README)", 0.01, 1},
    {"keyframe_max_frames", ParamType::integer, "0", "keyframe at least every N frames (0 = the frame rate)", 0,
     100000},
    {"keyframe_keeps_outliers", ParamType::boolean, "true",
     "a new keyframe keeps the pose-optimization outlier matches for local BA to judge (ORB-SLAM2)"},
    {"keyframe_outlier_chi2", ParamType::real, "5.991",
     "RGB-D: hand over only outliers whose image reprojection chi2 (2 DOF) is below this", 0, 1e9},
    {"keyframe_point_dedup_rgbd", ParamType::boolean, "false",
     "RGB-D: no fresh depth point for a keyframe feature where a live point already projects (2 px, depth 1 cm + 2 %); "
     "the feature joins it if the descriptors agree (<= 100)"},
    {"point_recent_descriptor", ParamType::boolean, "false",
     "map points also keep their newest keyframe observation's descriptor and match by the nearer one"},
    {"keyframe_redundancy_rgbd", ParamType::real, "0.9",
     "RGB-D: no keyframe when this fraction of its points is seen by 3 keyframes already (0 = off)", 0, 1},
    {"motion_window", ParamType::real, "15", "motion-model search window in px at level 0 (ORB-SLAM2: 15)", 1, 200},
    {"reset_max_keyframes", ParamType::integer, "5",
     "monocular: lost with at most N keyframes -> reset and initialize again (0 = never)", 0, 1000},
    {"triangulation_neighbors_mono", ParamType::integer, "20", "covisible keyframes to triangulate with (mono)", 1,
     200},
    {"triangulation_neighbors_rgbd", ParamType::integer, "10", "covisible keyframes to triangulate with (RGB-D)", 1,
     200},
    {"ba_iterations", ParamType::integer, "10", "local BA iterations per stage", 1, 1000},
    {"ba_max_seconds", ParamType::real, "0.5", "wall-clock cap of one local BA", 0.001, 600},
    {"ba_interrupt_on_keyframe", ParamType::boolean, "true",
     "a keyframe queued for local mapping ends the running local BA early, keeping it (ORB-SLAM2)"},
    {"ba_solver", ParamType::string, "native",
     "bundle adjustment solver: native (Levenberg-Marquardt on the dense reduced camera system) or ceres", 1, 0,
     "native|ceres"},
    {"final_ba_seconds", ParamType::real, "2", "global BA at the end of the run (0 = none)", 0, 3600},
    {"chi2_mono", ParamType::real, "5.991", "chi-square outlier gate, 2 DOF (Huber width is its square root)", 0.1,
     1000},
    {"chi2_depth", ParamType::real, "7.815", "chi-square outlier gate with depth, 3 DOF", 0.1, 1000},
    {"depth_alignment_neighbors", ParamType::integer, "0",
     "RGB-D: align each keyframe's depth (point-to-plane ICP) to the previous and best covisible keyframes, up to N, "
     "as relative-pose terms in BA (0 = off, ORB-SLAM2)", 0, 64},
    {"depth_alignment_weight", ParamType::real, "1", "scale of the dense alignment terms' information (sigma 1 cm)",
     1e-9, 1e9},
    {"depth_alignment_factor", ParamType::integer, "4", "depth reduction for the alignment (4: 640x480 -> 160x120)", 1,
     16},
    {"depth_alignment_model", ParamType::boolean, "false",
     "RGB-D dense terms: align each keyframe once to a TSDF fused from its partners (frame-to-model) instead of to "
     "each partner"},
    {"depth_model_voxel", ParamType::real, "0.02", "voxel edge of that TSDF, m (truncation 3 voxels)", 0.002, 0.5},
    {"init_reset_frames", ParamType::integer, "30", "monocular: new reference frame after N frames without init", 2,
     100000},
    {"init_min_matches", ParamType::integer, "100", "monocular: matches needed to attempt the two-view init", 8,
     100000},
    {"relocalization_min_inliers", ParamType::integer, "50", "inliers to accept a relocalized pose", 10, 100000},
    {"relocalization_candidates", ParamType::integer, "5", "keyframes tried by relocalization", 1, 1000},
    {"loop_closing", ParamType::boolean, "true", "detect and close loops (the place index is built either way)"},
    {"loop_min_score_ratio", ParamType::real, "0.5", "loop candidates score >= ratio * best covisible neighbour", 0,
     1},
    {"loop_consistency", ParamType::integer, "3", "consecutive consistent detections before verification", 1, 100},
    {"loop_min_inliers", ParamType::integer, "20", "Sim3/SE3 RANSAC inliers to accept a loop", 6, 10000},
    {"loop_min_matches", ParamType::integer, "40", "matches after the guided search to accept a loop", 6, 10000},
    {"loop_merge_distance", ParamType::integer, "50", "bits within which a descriptor is an instance of a word", 0,
     256},
    {"loop_pose_graph_seconds", ParamType::real, "2", "wall-clock cap of the essential-graph solve", 0.001, 600},
    {"loop_global_ba_seconds", ParamType::real, "1", "global BA after a loop (0 = none)", 0, 3600},
    {"seed", ParamType::integer, "-1", "RANSAC seed (-1 = the host's seed)", -1, 9.2e18},
};

}  // namespace

ORBEEZ_PLUGIN(frontend, OrbFrontend, "orb_frontend", "0.1.0",
              "ORB visual odometry (tracking + local mapping, ORB-SLAM2 style), monocular or RGB-D", kParams)
