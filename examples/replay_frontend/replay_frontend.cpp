// replay_frontend: a front end that does no vision at all. It replays known poses (the
// dataset's ground truth, or a TUM trajectory file from another system) and emits keyframes on a
// schedule, so maps can be evaluated without tracking error ("oracle" poses), or on the
// trajectory of any SLAM system.
//
// Keyframes: every `keyframe_every` frames, or earlier when the camera moved more than
// `keyframe_distance` metres or `keyframe_angle_deg` degrees since the last keyframe.
//
// Sparse points (`sparse_points`): `depth` back-projects a regular pixel grid of each keyframe's
// depth image (none without depth); `triangulated` matches ORB features between keyframes at the
// replayed poses and triangulates them (point_triangulator.h), from colour alone, so that maps
// that seed or boost from sparse points see what a feature-based front end would give them and
// not the depth sensor; `none` gives none.
#include <cmath>
#include <cstdint>
#include <fstream>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>

#include <opencv2/core.hpp>

#include "orbeez/sdk/orbeez_sdk.h"
#include "point_triangulator.h"

namespace {
using namespace orbeez::sdk;

class ReplayFrontend : public Frontend {
 public:
  Status configure(const ParamSet& params, HostContext& host) override {
    host_ = &host;
    keyframe_every_ = params.get_int("keyframe_every");
    keyframe_distance_ = params.get_real("keyframe_distance");
    keyframe_angle_rad_ = params.get_real("keyframe_angle_deg") * M_PI / 180.0;
    point_grid_px_ = static_cast<int>(params.get_int("point_grid_px"));
    max_time_offset_ = params.get_real("max_time_offset");
    const std::string& file = params.get_string("trajectory");
    if (!file.empty()) ORBEEZ_RETURN_IF_ERROR(read_tum(file));
    const std::string& source = params.get_string("sparse_points");
    depth_points_ = source == "depth";
    if (source == "triangulated") {
      replay::TriangulatorOptions o;
      o.features = static_cast<int>(params.get_int("triangulation_features"));
      o.window = static_cast<int>(params.get_int("triangulation_window"));
      o.min_views = static_cast<int>(params.get_int("triangulation_min_views"));
      o.max_error_px = params.get_real("triangulation_max_error_px");
      o.max_epipolar_px = o.max_error_px;
      o.min_parallax_deg = params.get_real("triangulation_min_parallax_deg");
      triangulator_ = std::make_unique<replay::PointTriangulator>(o);
      triangulation_intrinsics_ = params.get_real_list("triangulation_intrinsics");
      const auto& c = triangulation_intrinsics_;
      if (!c.empty() && c.size() != 6) {
        return Status::invalid_argument("replay_frontend: triangulation_intrinsics needs 6 values [fx, fy, cx, cy, "
                                        "width, height], got " + std::to_string(c.size()));
      }
      for (double v : c) {
        if (!(std::isfinite(v) && v > 0)) {
          return Status::invalid_argument("replay_frontend: triangulation_intrinsics must be finite and > 0");
        }
      }
    }
    return Status::ok();
  }

  Status track(const Frame& frame, const TrackContext& context, TrackingResult& result) override {
    result = TrackingResult{};
    ++frames_seen_;
    std::optional<SE3> pose = pose_for(frame);
    if (pose) ++frames_with_pose_;
    if (!pose) {
      // No known pose for this frame: report it as lost, as a real front end would.
      result.state = TrackingState::lost;
      return Status::ok();
    }
    result.state = TrackingState::ok;
    result.has_pose = true;
    result.T_world_cam = *pose;
    if (!keyframe_due(frame.index, *pose)) return Status::ok();
    if (context.maps_busy) {
      result.keyframe_dropped = true;
      return Status::ok();
    }
    auto keyframe = std::make_shared<Keyframe>();
    keyframe->id = next_keyframe_id_++;
    keyframe->frame_index = frame.index;
    keyframe->timestamp = frame.timestamp;
    keyframe->T_world_cam = *pose;
    keyframe->camera = frame.camera;
    keyframe->color = ColorImage::from_view(frame.color);
    if (!frame.depth.empty()) {
      keyframe->depth = DepthImage::from_view(frame.depth);
      if (depth_points_) add_depth_points(frame, *keyframe, result.output.sparse_points);
    }
    if (triangulator_) ORBEEZ_RETURN_IF_ERROR(add_triangulated_points(frame, *keyframe, result.output.sparse_points));
    result.tracked_points = static_cast<std::uint32_t>(keyframe->observations.size());
    last_keyframe_frame_ = frame.index;
    last_keyframe_pose_ = *pose;
    has_keyframe_ = true;
    result.output.keyframes.push_back(std::move(keyframe));
    return Status::ok();
  }

  // A whole sequence without one pose to replay is a configuration mistake, not a tracking
  // failure: said once, at the end (a sequence's ground truth may start late: EuRoC's after 22
  // frames), instead of a run that reports 0 % tracked.
  Status finish(FrontendOutput&) override {
    if (frames_seen_ == 0 || frames_with_pose_ > 0) return Status::ok();
    return Status::invalid_argument(
        "replay_frontend had no pose for any of the " + std::to_string(frames_seen_) + " frames: " +
        (trajectory_.empty() ? std::string("the dataset has no ground truth and frontend.params.trajectory is not set")
                             : "no pose of the trajectory file lies within max_time_offset of a frame") +
        "; give a TUM file of poses in frontend.params.trajectory, or use a tracking front end (orb_frontend)");
  }

  Status sparse_points(std::vector<SparsePoint>& points) const override {
    points = all_points_;
    return Status::ok();
  }

  // It keeps no keyframes (the maps hold the images it published); what it holds is the
  // trajectory it replays and the sparse points.
  Status stats(FrontendStats& stats) const override {
    stats = FrontendStats{};
    stats.points = all_points_.size();
    stats.memory_bytes = all_points_.capacity() * sizeof(SparsePoint) +
                         trajectory_.size() * (sizeof(std::pair<const double, SE3>) + 4 * sizeof(void*)) +
                         (triangulator_ ? triangulator_->memory_bytes() : 0);
    if (triangulator_) {
      stats.extra.emplace_back("triangulation_live_landmarks", static_cast<double>(triangulator_->landmarks()));
    }
    stats.extra.emplace_back("keyframes_published", static_cast<double>(next_keyframe_id_));
    return Status::ok();
  }

 private:
  Status read_tum(const std::string& path) {
    std::ifstream in(path);
    if (!in) return Status::not_found("replay_frontend: trajectory file '" + path + "' not found");
    std::string line;
    int line_number = 0;
    while (std::getline(in, line)) {
      ++line_number;
      if (line.empty() || line[0] == '#') continue;
      std::istringstream ss(line);
      double t, x, y, z, qx, qy, qz, qw;
      if (!(ss >> t >> x >> y >> z >> qx >> qy >> qz >> qw)) {
        return Status::invalid_argument("replay_frontend: '" + path + "' line " + std::to_string(line_number) +
                                        " is not 'timestamp tx ty tz qx qy qz qw'");
      }
      trajectory_[t] = SE3(Eigen::Quaterniond(qw, qx, qy, qz), Eigen::Vector3d(x, y, z));
    }
    if (trajectory_.empty()) return Status::invalid_argument("replay_frontend: '" + path + "' holds no poses");
    return Status::ok();
  }

  std::optional<SE3> pose_for(const Frame& frame) const {
    if (trajectory_.empty()) {
      if (frame.T_world_cam_groundtruth) return *frame.T_world_cam_groundtruth;
      return std::nullopt;
    }
    // Nearest timestamp within max_time_offset.
    auto after = trajectory_.lower_bound(frame.timestamp);
    std::optional<SE3> best;
    double best_dt = max_time_offset_;
    if (after != trajectory_.end() && after->first - frame.timestamp <= best_dt) {
      best_dt = after->first - frame.timestamp;
      best = after->second;
    }
    if (after != trajectory_.begin()) {
      auto before = std::prev(after);
      if (frame.timestamp - before->first <= best_dt) best = before->second;
    }
    return best;
  }

  bool keyframe_due(std::uint64_t index, const SE3& pose) const {
    if (!has_keyframe_) return true;
    if (index - last_keyframe_frame_ >= static_cast<std::uint64_t>(keyframe_every_)) return true;
    const SE3 delta = last_keyframe_pose_.inverse() * pose;
    if (keyframe_distance_ > 0 && delta.translation().norm() > keyframe_distance_) return true;
    if (keyframe_angle_rad_ > 0 && rotation_angle(delta.rotation()) > keyframe_angle_rad_) return true;
    return false;
  }

  void add_depth_points(const Frame& frame, Keyframe& keyframe, std::vector<SparsePoint>& new_points) {
    const int step = std::max(1, point_grid_px_);
    for (int v = step / 2; v < frame.depth.height; v += step) {
      for (int u = step / 2; u < frame.depth.width; u += step) {
        const float z = frame.depth.at(u, v);
        if (!(z > 0.0f) || !std::isfinite(z)) continue;
        const Eigen::Vector3d p_world = keyframe.T_world_cam * frame.camera.unproject(Eigen::Vector2d(u, v), z);
        SparsePoint point;
        point.landmark_id = next_landmark_id_++;
        point.position_world = p_world;
        if (frame.color.channels == 3) {
          point.color = {frame.color.at(u, v, 0), frame.color.at(u, v, 1), frame.color.at(u, v, 2)};
        } else {
          const std::uint8_t g = frame.color.at(u, v, 0);
          point.color = {g, g, g};
        }
        point.observation_count = 1;
        keyframe.observations.push_back(
            Observation{point.landmark_id, Eigen::Vector2f(static_cast<float>(u), static_cast<float>(v)), p_world});
        new_points.push_back(point);
        all_points_.push_back(point);
      }
    }
  }

  // Landmarks triangulated at the replayed poses; a moved one (a further view) replaces its entry.
  Status add_triangulated_points(const Frame& frame, Keyframe& keyframe, std::vector<SparsePoint>& new_points) {
    Camera camera = frame.camera;
    if (!triangulation_intrinsics_.empty()) {
      const auto& c = triangulation_intrinsics_;
      if (static_cast<int>(c[4]) != frame.color.width || static_cast<int>(c[5]) != frame.color.height) {
        return Status::invalid_argument(
            "replay_frontend: triangulation_intrinsics are for " + std::to_string(static_cast<int>(c[4])) + "x" +
            std::to_string(static_cast<int>(c[5])) + " images but the frames are " + std::to_string(frame.color.width) +
            "x" + std::to_string(frame.color.height) + "; give the intrinsics of the colour images as they are read");
      }
      camera = Camera{};
      camera.width = frame.color.width;
      camera.height = frame.color.height;
      camera.fx = c[0];
      camera.fy = c[1];
      camera.cx = c[2];
      camera.cy = c[3];
    }
    std::vector<replay::TriangulatedPoint> points;
    std::vector<replay::KeyframeObservation> observations;
    try {
      triangulator_->add_keyframe(keyframe.T_world_cam, camera, frame.color, next_landmark_id_, points, observations);
    } catch (const cv::Exception& e) {
      // Anything else (std::bad_alloc) reaches the host's guard, which names it.
      return Status::internal(std::string("replay_frontend: ORB features of frame ") + std::to_string(frame.index) +
                              " failed: " + e.what());
    }
    for (const replay::TriangulatedPoint& p : points) {
      SparsePoint point;
      point.landmark_id = p.id;
      point.position_world = p.position_world;
      point.color = p.color;
      point.observation_count = p.views;
      new_points.push_back(point);
      // Triangulated ids are handed out in publication order from next_landmark_id_ (no depth
      // points in this mode), so a landmark's entry is its id's offset from the first.
      if (p.first_publication) {
        if (all_points_.empty()) first_triangulated_id_ = p.id;
        all_points_.push_back(point);
      } else if (p.id >= first_triangulated_id_ && p.id - first_triangulated_id_ < all_points_.size()) {
        all_points_[p.id - first_triangulated_id_] = point;
      }
    }
    for (const replay::KeyframeObservation& o : observations) {
      keyframe.observations.push_back(Observation{o.id, o.pixel, o.position_world});
    }
    return Status::ok();
  }

  HostContext* host_ = nullptr;
  std::int64_t keyframe_every_ = 10;
  double keyframe_distance_ = 0.0;
  double keyframe_angle_rad_ = 0.0;
  int point_grid_px_ = 32;
  double max_time_offset_ = 0.02;
  std::map<double, SE3> trajectory_;
  std::uint64_t frames_seen_ = 0;
  std::uint64_t frames_with_pose_ = 0;
  std::uint64_t next_keyframe_id_ = 0;
  std::uint64_t next_landmark_id_ = 0;
  std::uint64_t last_keyframe_frame_ = 0;
  SE3 last_keyframe_pose_;
  bool has_keyframe_ = false;
  std::vector<SparsePoint> all_points_;
  bool depth_points_ = true;
  std::unique_ptr<replay::PointTriangulator> triangulator_;
  std::vector<double> triangulation_intrinsics_;
  std::uint64_t first_triangulated_id_ = 0;  // id of all_points_[0] in triangulated mode
};

const ParamSpec kParams[] = {
    {"keyframe_every", ParamType::integer, "10", "emit a keyframe at least every N frames", 1, 1e9},
    {"keyframe_distance", ParamType::real, "0.1", "also emit one after moving this many metres (0 = off)", 0, 1e3},
    {"keyframe_angle_deg", ParamType::real, "10", "also emit one after turning this many degrees (0 = off)", 0, 180},
    {"sparse_points", ParamType::string, "depth",
     "depth: a pixel grid of each keyframe's depth (none without depth); triangulated: ORB features matched between "
     "keyframes and triangulated at the replayed poses, colour only; none", 1, 0, "depth|triangulated|none"},
    {"point_grid_px", ParamType::integer, "32", "pixel spacing of sparse points back-projected from depth", 1, 4096},
    {"triangulation_features", ParamType::integer, "2000", "ORB features per keyframe (sparse_points: triangulated)",
     100, 100000},
    {"triangulation_window", ParamType::integer, "4", "earlier keyframes each keyframe is matched against", 1, 100},
    {"triangulation_min_views", ParamType::integer, "3", "keyframes that must see a point before it is published", 2,
     100},
    {"triangulation_max_error_px", ParamType::real, "2",
     "largest reprojection (and epipolar) error at the finest pyramid level, pixels", 0.1, 100},
    {"triangulation_min_parallax_deg", ParamType::real, "1", "smallest angle between two views' rays of a new point",
     0, 90},
    {"triangulation_intrinsics", ParamType::real_list, "[]",
     "colour camera [fx, fy, cx, cy, width, height] for triangulation when the dataset camera is another sensor's "
     "(7-Scenes: the depth camera); empty = the dataset camera", 1, 0},
    {"trajectory", ParamType::string, "", "TUM file of poses to replay instead of the ground truth", 1, 0},
    {"max_time_offset", ParamType::real, "0.02", "seconds between a frame and its pose in `trajectory`", 0, 10},
};

}  // namespace

ORBEEZ_PLUGIN(frontend, ReplayFrontend, "replay_frontend", "0.2.0",
              "replays ground-truth (or given) poses; keyframes on a schedule (oracle front end)", kParams)
