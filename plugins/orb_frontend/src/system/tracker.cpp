#include "tracker.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace orbeez::orb {
namespace {

constexpr int kMinTrackMatches = 20;     // motion-model search (ORB-SLAM2)
constexpr int kMinPoseInliers = 10;      // after pose optimization
constexpr int kMinLocalMapInliers = 30;  // after local-map tracking
constexpr int kMinInitFeatures = 100;

Eigen::Vector3d unproject_undistorted(const Calibration& c, const Keypoint& kp, double depth) {
  return {(kp.undistorted.x() - c.K.cx) / c.K.fx * depth, (kp.undistorted.y() - c.K.cy) / c.K.fy * depth, depth};
}

std::array<std::uint8_t, 3> sample_color(const sdk::ColorView& color, const Eigen::Vector2f& pixel) {
  if (color.empty()) return {{128, 128, 128}};
  const int u = std::clamp(static_cast<int>(std::lround(pixel.x())), 0, color.width - 1);
  const int v = std::clamp(static_cast<int>(std::lround(pixel.y())), 0, color.height - 1);
  if (color.channels >= 3) return {{color.at(u, v, 0), color.at(u, v, 1), color.at(u, v, 2)}};
  const std::uint8_t g = color.at(u, v, 0);
  return {{g, g, g}};
}

}  // namespace

int optimize_frame_pose(const SparseMap& map, const Calibration& calibration, const SystemOptions& options,
                        TrackFrame& frame) {
  std::vector<PoseObservation> observations;
  std::vector<std::size_t> feature_of;
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (frame.map_points[i] == kNoPoint) continue;
    const int pid = map.resolve(frame.map_points[i]);
    if (pid == kNoPoint) {
      frame.map_points[i] = kNoPoint;
      continue;
    }
    frame.map_points[i] = pid;
    const Keypoint& kp = frame.features.keypoints[i];
    PoseObservation o;
    o.pixel = kp.undistorted.cast<double>();
    o.point_world = map.point(pid).position;
    o.inv_sigma2 = calibration.inv_sigma2[static_cast<std::size_t>(kp.level)];
    o.depth = calibration.rgbd ? frame.depth[i] : 0.0;
    observations.push_back(o);
    feature_of.push_back(i);
  }
  if (observations.size() < 3) {
    for (std::size_t i = 0; i < frame.size(); ++i) frame.outlier[i] = frame.map_points[i] != kNoPoint;
    return 0;
  }
  PoseOptimizationOptions po;
  po.chi2_mono = options.chi2_mono;
  po.chi2_depth = options.chi2_depth;
  const int inliers = optimize_pose(calibration.K, observations, frame.T_cam_world, po);
  for (std::size_t k = 0; k < observations.size(); ++k) frame.outlier[feature_of[k]] = observations[k].outlier;
  return inliers;
}

Tracker::Tracker(const SystemOptions& options, const Calibration& calibration, SparseMap& map)
    : options_(options), calibration_(calibration), map_(map) {
  max_frames_ = options.keyframe_max_frames > 0 ? options.keyframe_max_frames : 30;
}

void Tracker::track(TrackFrame& frame, const sdk::Frame& images, bool maps_busy, std::size_t mapping_queue,
                    TrackerOutput& out) {
  out = TrackerOutput{};
  if (options_.keyframe_max_frames <= 0 && !frame_rate_known_) {
    // Max keyframe interval = one second of frames (ORB-SLAM2: fps), from the first timestamps.
    if (!have_first_timestamp_) {
      have_first_timestamp_ = true;
      first_timestamp_ = frame.timestamp;
      first_index_ = frame.index;
    } else if (frame.timestamp > first_timestamp_ && frame.index > first_index_) {
      const double dt = (frame.timestamp - first_timestamp_) / static_cast<double>(frame.index - first_index_);
      max_frames_ = std::clamp(static_cast<int>(std::lround(1.0 / dt)), 1, 100);
      frame_rate_known_ = true;
    }
  }

  if (!initialized_) {
    const bool done = calibration_.rgbd ? initialize_rgbd(frame, images, out) : initialize_monocular(frame, images, out);
    if (!done) {
      out.state = sdk::TrackingState::initializing;
      return;
    }
    initialized_ = true;
    out.state = sdk::TrackingState::ok;
    out.has_pose = true;
    out.T_world_cam = frame.T_cam_world.inverse();
    out.tracked_points = frame.matched_inliers();
    last_frame_ = frame;
    have_last_frame_ = true;
    T_last_reference_ = frame.T_cam_world * map_.keyframe(reference_keyframe_).T_cam_world.inverse();
    last_keyframe_frame_ = frame.index;
    have_velocity_ = false;
    remember_anchor(frame);
    return;
  }

  bool ok = false;
  if (!lost_) {
    update_last_frame();
    if (!have_velocity_ || frame.index < last_relocalization_frame_ + 2) {
      ok = track_reference_keyframe(frame);
    } else {
      ok = track_motion_model(frame);
      if (!ok) ok = track_reference_keyframe(frame);
    }
    relocalized_ = false;
  } else {
    ok = relocalize(frame);
    relocalized_ = ok;
    if (ok) {
      last_relocalization_frame_ = frame.index;
      log("frame " + std::to_string(frame.index) + ": relocalized");
    }
  }
  frame.reference_keyframe = reference_keyframe_;
  if (ok) ok = track_local_map(frame);

  if (!ok && !calibration_.rgbd && map_.live_keyframes() <= options_.reset_max_keyframes) {
    // Lost right after a monocular initialization: the young map is more likely wrong (or too
    // small to relocalize in) than worth waiting for, so start over (ORB-SLAM2 resets too).
    log("frame " + std::to_string(frame.index) + ": tracking lost with " + std::to_string(map_.live_keyframes()) +
        " keyframes in the map: reset, initializing again");
    reset_map(frame, images);
    out.state = sdk::TrackingState::initializing;
    out.has_pose = false;
    return;
  }
  if (!ok) {
    if (!lost_) log("frame " + std::to_string(frame.index) + ": tracking lost");
    lost_ = true;
    have_velocity_ = false;
    out.state = sdk::TrackingState::lost;
    out.has_pose = false;
    last_frame_ = frame;
    return;
  }
  lost_ = false;
  if (have_last_frame_) {
    velocity_ = frame.T_cam_world * last_frame_.T_cam_world.inverse();
    have_velocity_ = !relocalized_;
  }
  out.state = sdk::TrackingState::ok;
  out.has_pose = true;
  out.T_world_cam = frame.T_cam_world.inverse();
  out.tracked_points = last_inliers_;
  remember_anchor(frame);
  if (keyframe_awaiting_first_frame_ >= 0) {
    // The first frame tracked after a keyframe sees it as well as any frame will (the keyframe's
    // own depth points included once they are established): the yardstick of the ratio rule.
    remember_reference_inliers(keyframe_awaiting_first_frame_, established_inliers(frame, ratio_min_weight()));
    keyframe_awaiting_first_frame_ = -1;
  }

  if (need_new_keyframe(frame, mapping_queue)) {
    if (maps_busy) {
      out.keyframe_dropped = true;  // the paper's second condition: the mapping side is full
    } else {
      create_keyframe(frame, images, out);
    }
  }
  discard_outliers(frame);
  last_frame_ = frame;
  have_last_frame_ = true;
  reference_keyframe_ = frame.reference_keyframe;
  T_last_reference_ = frame.T_cam_world * map_.keyframe(reference_keyframe_).T_cam_world.inverse();
}

bool Tracker::initialize_rgbd(TrackFrame& frame, const sdk::Frame& images, TrackerOutput& out) {
  int with_depth = 0;
  for (float d : frame.depth) with_depth += d > 0 ? 1 : 0;
  if (frame.size() < 500 || with_depth < 50) return false;  // ORB-SLAM2 StereoInitialization: N > 500
  frame.T_cam_world = sdk::SE3();
  KeyframeData& kf = map_.add_keyframe();
  kf.frame_index = frame.index;
  kf.timestamp = frame.timestamp;
  kf.T_cam_world = frame.T_cam_world;
  kf.features = frame.features;
  kf.depth = frame.depth;
  kf.map_points.assign(frame.size(), kNoPoint);
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (!(frame.depth[i] > 0)) continue;
    const Eigen::Vector3d p = unproject_undistorted(calibration_, frame.features.keypoints[i], frame.depth[i]);
    MapPoint& point = map_.add_point(p, frame.features.descriptors[i], kf.id);
    point.color = sample_color(images.color, frame.features.keypoints[i].pixel);
    map_.add_observation(point.id, kf.id, static_cast<int>(i));
    map_.update_normal_and_depth(point.id, calibration_);
    frame.map_points[i] = point.id;
    out.new_points.push_back(point.id);
  }
  publish_keyframe(kf, images.color, images.depth, images.camera);
  reference_keyframe_ = kf.id;
  frame.reference_keyframe = kf.id;
  last_inliers_ = static_cast<int>(out.new_points.size());
  remember_reference_inliers(kf.id, established_inliers(frame, ratio_min_weight()));
  keyframe_awaiting_first_frame_ = kf.id;
  out.new_keyframes.push_back(kf.id);
  return true;
}

bool Tracker::initialize_monocular(TrackFrame& frame, const sdk::Frame& images, TrackerOutput& out) {
  auto set_reference = [&] {
    if (frame.size() <= static_cast<std::size_t>(kMinInitFeatures)) {
      have_init_frame_ = false;
      return;
    }
    init_frame_ = frame;
    init_color_ = sdk::ColorImage::from_view(images.color);
    init_timestamp_ = frame.timestamp;
    have_init_frame_ = true;
  };
  if (!have_init_frame_) {
    set_reference();
    return false;
  }
  if (frame.size() <= static_cast<std::size_t>(kMinInitFeatures)) {
    have_init_frame_ = false;
    return false;
  }
  const std::vector<DescriptorMatch> matches = match_in_window(init_frame_.features, frame.features, 100.f, 50, 0.9f, true,
                                                                  calibration_.levels - 1);
  const bool too_old = frame.index >= init_frame_.index + static_cast<std::uint64_t>(options_.init_reset_frames);
  if (static_cast<int>(matches.size()) < options_.init_min_matches) {
    log("frame " + std::to_string(frame.index) + ": " + std::to_string(matches.size()) +
        " matches with the initialization reference (frame " + std::to_string(init_frame_.index) + "), new reference");
    set_reference();
    return false;
  }
  std::vector<Eigen::Vector2d> pixels1, pixels2;
  for (const auto& m : matches) {
    pixels1.push_back(init_frame_.features.keypoints[static_cast<std::size_t>(m.query)].undistorted.cast<double>());
    pixels2.push_back(frame.features.keypoints[static_cast<std::size_t>(m.train)].undistorted.cast<double>());
  }
  TwoViewOptions two_view;
  two_view.seed = options_.seed + frame.index;
  const TwoViewResult init = initialize_two_view(calibration_.K, pixels1, pixels2, two_view);
  if (!init.success) {
    log("frame " + std::to_string(frame.index) + ": two-view init with frame " + std::to_string(init_frame_.index) +
        " refused (" + std::to_string(matches.size()) + " matches): " + init.failure);
    if (too_old) set_reference();
    return false;
  }

  // Initial map: the reference frame is the world, the current frame at T_cam2_cam1 (after a
  // reset both move to the anchor below).
  const std::size_t points_before = map_.points.size();
  KeyframeData& kf0 = map_.add_keyframe();
  kf0.frame_index = init_frame_.index;
  kf0.timestamp = init_frame_.timestamp;
  kf0.T_cam_world = sdk::SE3();
  kf0.features = init_frame_.features;
  kf0.depth.assign(init_frame_.size(), 0.0f);
  kf0.map_points.assign(init_frame_.size(), kNoPoint);
  KeyframeData& kf1 = map_.add_keyframe();
  kf1.frame_index = frame.index;
  kf1.timestamp = frame.timestamp;
  kf1.T_cam_world = init.T_cam2_cam1;
  kf1.features = frame.features;
  kf1.depth.assign(frame.size(), 0.0f);
  kf1.map_points.assign(frame.size(), kNoPoint);
  const sdk::ColorView init_view = init_color_.view();
  for (std::size_t k = 0; k < matches.size(); ++k) {
    if (!init.triangulated[k]) continue;
    const int f0 = matches[k].query, f1 = matches[k].train;
    MapPoint& p = map_.add_point(init.points_cam1[k], kf0.features.descriptors[static_cast<std::size_t>(f0)], kf0.id);
    p.color = sample_color(init_view, kf0.features.keypoints[static_cast<std::size_t>(f0)].pixel);
    map_.add_observation(p.id, kf0.id, f0);
    map_.add_observation(p.id, kf1.id, f1);
    map_.update_descriptor(p.id);
    map_.update_normal_and_depth(p.id, calibration_);
  }
  map_.update_connections(kf0.id);
  map_.update_connections(kf1.id);

  // Global BA of the two views (first fixed), then the scale: median scene depth 1.
  {
    std::vector<BaKeyframe> kfs{{kf0.T_cam_world, true}, {kf1.T_cam_world, false}};
    std::vector<int> point_ids;
    std::vector<Eigen::Vector3d> points;
    std::vector<BaObservation> obs;
    for (std::size_t i = points_before; i < map_.points.size(); ++i) {
      const MapPoint& p = map_.points[i];
      if (p.bad) continue;
      const int index = static_cast<int>(points.size());
      point_ids.push_back(p.id);
      points.push_back(p.position);
      for (const auto& [kf_id, feature] : p.observations) {
        const Keypoint& kp = map_.keyframe(kf_id).features.keypoints[static_cast<std::size_t>(feature)];
        obs.push_back({kf_id - kf0.id, index, kp.undistorted.cast<double>(),
                       calibration_.inv_sigma2[static_cast<std::size_t>(kp.level)], 0.0});
      }
    }
    BundleAdjustmentOptions ba;
    ba.solver = options_.ba_solver;
    ba.iterations = 20;
    ba.chi2_mono = options_.chi2_mono;
    ba.max_seconds = 2.0;
    ba.threads = options_.threads;
    const BundleAdjustmentResult r = bundle_adjust(calibration_.K, kfs, points, obs, ba);
    if (r.ok) {
      kf1.T_cam_world = kfs[1].T_cam_world;
      for (std::size_t i = 0; i < point_ids.size(); ++i) map_.point(point_ids[i]).position = points[i];
      for (std::size_t k = 0; k < obs.size(); ++k)
        if (k < r.outlier.size() && r.outlier[k])
          map_.erase_observation(point_ids[static_cast<std::size_t>(obs[k].point)], obs[k].keyframe + kf0.id);
    }
  }
  std::vector<double> depths;
  for (int pid : kf0.map_points)
    if (pid != kNoPoint && !map_.point(pid).bad) depths.push_back((kf0.T_cam_world * map_.point(pid).position).z());
  const int tracked = map_.tracked_points(kf1.id, 1);
  double median = 0;
  if (!depths.empty()) {
    std::nth_element(depths.begin(), depths.begin() + static_cast<long>(depths.size() / 2), depths.end());
    median = depths[depths.size() / 2];
  }
  if (!(median > 0) || tracked < kMinInitFeatures) {
    log("frame " + std::to_string(frame.index) + ": initial map rejected (median depth " + std::to_string(median) +
        ", " + std::to_string(tracked) + " points)");
    // Bad initialization (ORB-SLAM2 resets): nothing of it was published yet, so drop it (a
    // retired map before it stays).
    map_.points.resize(points_before);
    map_.keyframes.resize(static_cast<std::size_t>(map_.origin_keyframe));
    set_reference();
    return false;
  }
  // Median depth 1, or after a reset the median depth seen from the anchor pose; the world is
  // the first camera, or after a reset the anchor.
  double scale = 1.0 / median;
  sdk::SE3 T_world_cam0;
  if (have_anchor_) {
    if (anchor_median_depth_ > 0) scale *= anchor_median_depth_;
    T_world_cam0 = T_world_anchor_;
    have_anchor_ = false;
  }
  kf1.T_cam_world = sdk::SE3(kf1.T_cam_world.rotation(), kf1.T_cam_world.translation() * scale) * T_world_cam0.inverse();
  kf0.T_cam_world = T_world_cam0.inverse();
  for (std::size_t i = points_before; i < map_.points.size(); ++i) {
    MapPoint& p = map_.points[i];
    if (p.bad) continue;
    p.position = T_world_cam0 * (p.position * scale);
    map_.update_normal_and_depth(p.id, calibration_);
    out.new_points.push_back(p.id);
  }
  publish_keyframe(kf0, init_view, sdk::DepthView{}, images.camera);
  publish_keyframe(kf1, images.color, sdk::DepthView{}, images.camera);
  out.new_keyframes = {kf0.id, kf1.id};

  frame.T_cam_world = kf1.T_cam_world;
  frame.map_points = kf1.map_points;
  frame.outlier.assign(frame.size(), false);
  frame.reference_keyframe = kf1.id;
  reference_keyframe_ = kf1.id;
  last_inliers_ = tracked;
  remember_reference_inliers(kf0.id, established_inliers(frame, ratio_min_weight()));
  remember_reference_inliers(kf1.id, established_inliers(frame, ratio_min_weight()));
  keyframe_awaiting_first_frame_ = kf1.id;
  have_init_frame_ = false;
  init_color_ = sdk::ColorImage();
  return true;
}

void Tracker::update_last_frame() {
  // The reference keyframe may have moved in local BA: follow it (ORB-SLAM2 UpdateLastFrame).
  if (reference_keyframe_ >= 0) last_frame_.T_cam_world = T_last_reference_ * map_.keyframe(reference_keyframe_).T_cam_world;
  for (std::size_t i = 0; i < last_frame_.size(); ++i)
    if (last_frame_.map_points[i] != kNoPoint) last_frame_.map_points[i] = map_.resolve(last_frame_.map_points[i]);
}

void Tracker::remember_anchor(const TrackFrame& frame) {
  if (calibration_.rgbd || map_.live_keyframes() > options_.reset_max_keyframes) return;
  std::vector<double> depths;
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (frame.map_points[i] == kNoPoint || frame.outlier[i]) continue;
    const double z = (frame.T_cam_world * map_.point(frame.map_points[i]).position).z();
    if (z > 0) depths.push_back(z);
  }
  if (depths.empty()) return;
  std::nth_element(depths.begin(), depths.begin() + static_cast<long>(depths.size() / 2), depths.end());
  last_ok_median_depth_ = depths[depths.size() / 2];
  T_world_last_ok_ = frame.T_cam_world.inverse();
  have_last_ok_ = true;
}

void Tracker::reset_map(const TrackFrame& frame, const sdk::Frame& images) {
  ++resets_;
  for (MapPoint& p : map_.points)
    if (!p.bad) map_.set_bad(p.id);
  for (std::size_t k = static_cast<std::size_t>(map_.origin_keyframe); k < map_.keyframes.size(); ++k) {
    KeyframeData& kf = map_.keyframes[k];
    kf.retired = true;
    kf.covisibility.clear();
    kf.ordered_covisible.clear();
  }
  map_.origin_keyframe = static_cast<int>(map_.keyframes.size());
  have_anchor_ = have_last_ok_;
  T_world_anchor_ = T_world_last_ok_;
  anchor_median_depth_ = last_ok_median_depth_;
  have_last_ok_ = false;

  initialized_ = false;
  lost_ = false;
  have_last_frame_ = false;
  have_velocity_ = false;
  reference_keyframe_ = -1;
  last_relocalization_frame_ = 0;
  relocalized_ = false;
  last_inliers_ = 0;
  local_keyframes_.clear();
  local_points_.clear();

  // This frame is the new initialization reference (as set_reference in initialize_monocular).
  have_init_frame_ = false;
  if (frame.size() <= static_cast<std::size_t>(kMinInitFeatures)) return;
  init_frame_ = frame;
  std::fill(init_frame_.map_points.begin(), init_frame_.map_points.end(), kNoPoint);
  std::fill(init_frame_.outlier.begin(), init_frame_.outlier.end(), false);
  init_color_ = sdk::ColorImage::from_view(images.color);
  init_timestamp_ = frame.timestamp;
  have_init_frame_ = true;
}

void Tracker::discard_outliers(TrackFrame& frame) const {
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (frame.outlier[i]) {
      frame.map_points[i] = kNoPoint;
      frame.outlier[i] = false;
    }
  }
}

bool Tracker::track_reference_keyframe(TrackFrame& frame) {
  std::fill(frame.map_points.begin(), frame.map_points.end(), kNoPoint);
  std::fill(frame.outlier.begin(), frame.outlier.end(), false);
  const KeyframeData& ref = map_.keyframe(reference_keyframe_);
  const float radius = 0.15f * static_cast<float>(std::max(calibration_.camera.width, calibration_.camera.height));
  const int matches = search_keyframe_window(map_, calibration_, ref, frame, radius);
  if (matches < 15) return false;
  frame.T_cam_world = last_frame_.T_cam_world;
  optimize_frame_pose(map_, calibration_, options_, frame);
  discard_outliers(frame);
  return frame.matched_inliers() >= kMinPoseInliers;
}

bool Tracker::track_motion_model(TrackFrame& frame) {
  frame.T_cam_world = velocity_ * last_frame_.T_cam_world;
  std::fill(frame.map_points.begin(), frame.map_points.end(), kNoPoint);
  std::fill(frame.outlier.begin(), frame.outlier.end(), false);
  // Window th * 1.2^level around the predicted pixel. ORB-SLAM2 TrackWithMotionModel narrows it
  // to 7 only for a rectified stereo rig (mSensor == STEREO); RGB-D keeps 15 like monocular
  // (7-Scenes RGB-D: 7 gave ATE 4.09 cm, 15 gives 3.82 cm; README).
  const float th = static_cast<float>(options_.motion_window);
  int matches = search_by_projection_last_frame(map_, calibration_, frame, last_frame_, th);
  if (matches < kMinTrackMatches) {
    std::fill(frame.map_points.begin(), frame.map_points.end(), kNoPoint);
    matches = search_by_projection_last_frame(map_, calibration_, frame, last_frame_, 2 * th);
  }
  if (matches < kMinTrackMatches) return false;
  optimize_frame_pose(map_, calibration_, options_, frame);
  discard_outliers(frame);
  return frame.matched_inliers() >= kMinPoseInliers;
}

void Tracker::update_local_map(const TrackFrame& frame) {
  // Local keyframes: those observing the frame's points, then their best neighbours, children
  // and parents (ORB-SLAM2 UpdateLocalKeyFrames, at most 80). Counts and membership are flat
  // arrays indexed by id (ids are dense) instead of ordered std::map / std::set: the selection
  // visits ~100 local keyframes x ~1000 features per frame (same result, same order).
  std::vector<int> counts(map_.keyframes.size(), 0);
  std::vector<int> observed;  // keyframe ids with a count, in first-seen order
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (frame.map_points[i] == kNoPoint) continue;
    const MapPoint& p = map_.point(frame.map_points[i]);
    if (p.bad) continue;
    for (const auto& [kf_id, feature] : p.observations) {
      if (counts[static_cast<std::size_t>(kf_id)]++ == 0) observed.push_back(kf_id);
    }
  }
  std::vector<std::pair<int, int>> ranked;  // (count, id)
  ranked.reserve(observed.size());
  for (int id : observed) ranked.emplace_back(counts[static_cast<std::size_t>(id)], id);
  std::sort(ranked.begin(), ranked.end(),
            [](const auto& a, const auto& b) { return a.first != b.first ? a.first > b.first : a.second > b.second; });
  local_keyframes_.clear();
  std::vector<char> in_local(map_.keyframes.size(), 0);
  for (const auto& [count, id] : ranked) {
    local_keyframes_.push_back(id);
    in_local[static_cast<std::size_t>(id)] = 1;
  }
  if (!ranked.empty()) reference_keyframe_ = ranked.front().second;
  constexpr std::size_t kMaxLocalKeyframes = 80;
  const std::size_t direct = local_keyframes_.size();
  for (std::size_t k = 0; k < direct && local_keyframes_.size() < kMaxLocalKeyframes; ++k) {
    const KeyframeData& kf = map_.keyframe(local_keyframes_[k]);
    auto add = [&](int id) {
      if (id < 0 || in_local[static_cast<std::size_t>(id)]) return;
      in_local[static_cast<std::size_t>(id)] = 1;
      local_keyframes_.push_back(id);
    };
    for (int n : kf.best_covisible(10)) add(n);
    for (int c : kf.children) add(c);
    add(kf.parent);
  }
  // Local points: every live point of the local keyframes, each once, in keyframe order.
  local_points_.clear();
  std::vector<char> seen(map_.points.size(), 0);
  for (int kf_id : local_keyframes_) {
    for (int pid : map_.keyframe(kf_id).map_points) {
      if (pid == kNoPoint || seen[static_cast<std::size_t>(pid)] || map_.point(pid).bad) continue;
      seen[static_cast<std::size_t>(pid)] = 1;
      local_points_.push_back(pid);
    }
  }
}

bool Tracker::track_local_map(TrackFrame& frame) {
  update_local_map(frame);
  if (frame.reference_keyframe < 0 || !local_keyframes_.empty()) frame.reference_keyframe = reference_keyframe_;
  std::vector<char> matched(map_.points.size(), 0);
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (frame.map_points[i] == kNoPoint) continue;
    MapPoint& p = map_.point(frame.map_points[i]);
    ++p.visible;
    matched[static_cast<std::size_t>(p.id)] = 1;
  }
  const Eigen::Vector3d center = frame.camera_center();
  std::vector<ProjectedPoint> candidates;
  for (int pid : local_points_) {
    if (matched[static_cast<std::size_t>(pid)]) continue;
    MapPoint& p = map_.point(pid);
    ProjectedPoint proj;
    if (!project_if_visible(p, calibration_, frame.T_cam_world, center, 0.5f, proj)) continue;
    ++p.visible;
    candidates.push_back(proj);
  }
  float th = calibration_.rgbd ? 3.f : 1.f;
  if (relocalized_ || frame.index < last_relocalization_frame_ + 2) th = 5.f;
  search_by_projection_points(map_, calibration_, frame, candidates, th);
  optimize_frame_pose(map_, calibration_, options_, frame);
  int inliers = 0;
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (frame.map_points[i] == kNoPoint || frame.outlier[i]) continue;
    MapPoint& p = map_.point(frame.map_points[i]);
    ++p.found;
    if (!p.observations.empty()) ++inliers;
  }
  last_inliers_ = inliers;
  if (frame.index < last_relocalization_frame_ + static_cast<std::uint64_t>(max_frames_) &&
      last_relocalization_frame_ > 0 && inliers < options_.relocalization_min_inliers)
    return false;
  return inliers >= kMinLocalMapInliers;
}

bool Tracker::need_new_keyframe(const TrackFrame& frame, std::size_t mapping_queue) {
  const int keyframes = map_.live_keyframes();
  if (last_relocalization_frame_ > 0 && frame.index < last_relocalization_frame_ + static_cast<std::uint64_t>(max_frames_) &&
      keyframes > max_frames_)
    return false;
  // ORB-SLAM2's ratio rule (Tracking::NeedNewKeyFrame: fewer than thRefRatio of the points the
  // reference keyframe tracks), with both sides counted the same way: inliers on established
  // points (observation weight >= 3, 2 while the map has two keyframes) of this frame against
  // those of the first frame tracked after the reference was made. ORB-SLAM2 counts the
  // reference's side on the map as it is now (KeyFrame::TrackedMapPoints), which keeps growing
  // as local mapping attaches points triangulated with later keyframes and fused duplicates; a
  // frame re-finds about half of them, so without keyframe culling (the paper keeps every
  // keyframe) nearly every frame of a revisit fell under the ratio (synthetic orbit, 30 fps:
  // 33-44 keyframes per 75 frames). Counting only established points on the frame's side is
  // what tells a revisit from exploration: where the map already holds the scene, the points
  // in view are established and the count holds as the view moves; into new space the points
  // in view are the last keyframe's own depth points, seen once, and the count falls.
  // RGB-D only: a monocular keyframe brings no points of its own (they come from triangulation
  // with its neighbours, so the keyframe rate is the map's point supply), and the rule above
  // starved it (the loop-closing test's monocular orbit at 10 fps: 60 keyframes, lost at frame
  // 159 of 165; the sweep 28 keyframes where >= 30 are needed). Monocular keeps ORB-SLAM2's
  // counts: all the frame's inliers against the reference's points on the current map.
  const int min_observations = ratio_min_weight();
  const int reference_matches =
      calibration_.rgbd ? reference_inliers(min_observations) : map_.tracked_points(reference_keyframe_, min_observations);
  const int frame_inliers = calibration_.rgbd ? established_inliers(frame, min_observations) : last_inliers_;
  const bool mapper_idle = mapping_queue == 0;
  int tracked_close = 0, untracked_close = 0;
  if (calibration_.rgbd) {
    for (std::size_t i = 0; i < frame.size(); ++i) {
      if (!(frame.depth[i] > 0) || frame.depth[i] > calibration_.close_depth) continue;
      if (frame.map_points[i] != kNoPoint && !frame.outlier[i]) {
        ++tracked_close;
      } else {
        ++untracked_close;
      }
    }
  }
  const bool need_close = calibration_.rgbd && tracked_close < 100 && untracked_close > 70;
  double ratio = calibration_.rgbd ? options_.keyframe_ratio_rgbd : options_.keyframe_ratio_mono;
  if (keyframes < 2) ratio = 0.4;
  const bool interval = frame.index >= last_keyframe_frame_ + static_cast<std::uint64_t>(max_frames_);
  const bool weak = calibration_.rgbd && (frame_inliers < reference_matches * 0.25 || need_close);
  const bool c1 = interval || mapper_idle || weak;
  const bool c2 = (frame_inliers < reference_matches * ratio || need_close) && last_inliers_ > 15;
  if (!(c1 && c2)) return false;
  if (!(mapper_idle || (calibration_.rgbd && mapping_queue < 3))) return false;
  // Redundancy (RGB-D, keyframe_redundancy_rgbd > 0): ORB-SLAM2 bounds its map on revisits by
  // culling keyframes whose points are >= 90 % seen by three other keyframes; the maps here keep
  // every keyframe they are given (the NeRF trains on all of them), so the same test is applied
  // before a keyframe exists. On a revisit the ratio rule still fires whenever the view is a few
  // centimetres / degrees from every keyframe (the hand-held wobble brings new combinations for
  // ever, and the 0.9 ratio is crossed by frame-to-frame noise), but the points in view are old
  // and well observed: such a keyframe adds a view, not scene, and memory grows without bound
  // (20-minute soak: 452 keyframes, +602 MB). Exploring, the frame tracks the last keyframe's
  // own depth points (seen once or twice) and the test passes. Monocular is exempt: its keyframe
  // brings no points until it is triangulated with its neighbours, so while exploring every
  // tracked point is an old, well-observed one and the test starved the map (7-Scenes mono:
  // 39 % tracked). Never when tracking weakens (`weak`): that keyframe is needed to go on.
  // Measured once per RGB-D candidate: the gate and the decision's log line both use it.
  const double redundant = calibration_.rgbd ? redundant_fraction(frame) : 0.0;
  if (calibration_.rgbd && options_.keyframe_redundancy_rgbd > 0 && !weak && keyframes >= 2 &&
      redundant >= options_.keyframe_redundancy_rgbd) {
    ++redundant_candidates_;
    log("keyframe turned down as redundant at frame " + std::to_string(frame.index));
    return false;
  }
  log("keyframe at frame " + std::to_string(frame.index) + ": " + std::to_string(frame_inliers) +
      " established inliers vs " + std::to_string(reference_matches) + " of reference keyframe " +
      std::to_string(reference_keyframe_) + (need_close ? ", close points needed" : "") +
      (interval ? ", interval" : "") + (weak ? ", weak" : "") +
      (calibration_.rgbd ? ", redundant fraction " + std::to_string(redundant) : std::string()));
  return true;
}

double Tracker::redundant_fraction(const TrackFrame& frame) const {
  constexpr int kObservers = 3;  // ORB-SLAM2 KeyFrameCulling: thObs
  int counted = 0, redundant = 0;
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (frame.map_points[i] == kNoPoint || frame.outlier[i]) continue;
    if (calibration_.rgbd && !(frame.depth[i] > 0 && frame.depth[i] <= calibration_.close_depth)) continue;
    const int pid = map_.resolve(frame.map_points[i]);
    if (pid == kNoPoint) continue;
    const MapPoint& p = map_.point(pid);
    if (p.bad) continue;
    ++counted;
    if (static_cast<int>(p.observations.size()) < kObservers) continue;
    const int level = frame.features.keypoints[i].level;
    int observers = 0;
    for (const auto& [kf_id, feature] : p.observations) {
      if (map_.keyframe(kf_id).features.keypoints[static_cast<std::size_t>(feature)].level <= level + 1) ++observers;
      if (observers >= kObservers) break;
    }
    if (observers >= kObservers) ++redundant;
  }
  return counted > 0 ? static_cast<double>(redundant) / counted : 0.0;
}

void Tracker::remember_reference_inliers(int keyframe_id, int inliers) {
  if (keyframe_id < 0) return;
  const std::size_t id = static_cast<std::size_t>(keyframe_id);
  if (reference_inliers_.size() <= id) reference_inliers_.resize(id + 1, -1);
  reference_inliers_[id] = inliers;
}

int Tracker::established_inliers(const TrackFrame& frame, int min_weight) const {
  int count = 0;
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (frame.map_points[i] == kNoPoint || frame.outlier[i]) continue;
    const int pid = map_.resolve(frame.map_points[i]);
    if (pid == kNoPoint) continue;
    const MapPoint& p = map_.point(pid);
    if (!p.bad && map_.observation_weight(p) >= min_weight) ++count;
  }
  return count;
}

int Tracker::reference_inliers(int min_weight) const {
  const std::size_t id = static_cast<std::size_t>(reference_keyframe_);
  if (reference_keyframe_ >= 0 && id < reference_inliers_.size() && reference_inliers_[id] >= 0)
    return reference_inliers_[id];
  // Every keyframe this tracker made has its count; a reference it did not make (none today)
  // falls back to ORB-SLAM2's count on the current map.
  return map_.tracked_points(reference_keyframe_, min_weight);
}

int Tracker::create_keyframe(TrackFrame& frame, const sdk::Frame& images, TrackerOutput& out) {
  KeyframeData& kf = map_.add_keyframe();
  kf.frame_index = frame.index;
  kf.timestamp = frame.timestamp;
  kf.T_cam_world = frame.T_cam_world;
  kf.features = frame.features;
  kf.depth = frame.depth;
  kf.map_points.assign(frame.size(), kNoPoint);
  // Associate the tracked points (ORB-SLAM2 ProcessNewKeyFrame does this on the mapping thread;
  // here it is cheap and keeps the covisibility graph current for the next frame). The matches
  // the pose optimization flagged as outliers go in too: ORB-SLAM2 hands them to the keyframe
  // ("points with high innovation ... so that bundle adjustment will finally decide") and only
  // drops them from the frame; the local BA removes the ones that stay outliers. Their features
  // then get no duplicate point from depth below. RGB-D takes only those whose image residual
  // alone is fine (flagged by depth): an image mismatch (a quarter of the matches on the
  // synthetic room at 320x240, almost all wrong at the true pose) would replace the exact point
  // the keyframe's own depth gives that feature, and rewrite the point's descriptor (README).
  // Mismatches hurt the orbit's ATE 9.9 -> 30 cm when all were taken.
  for (std::size_t i = 0; i < frame.size(); ++i) {
    if (frame.map_points[i] == kNoPoint) continue;
    if (frame.outlier[i] && !options_.keyframe_keeps_outliers) continue;
    const int pid = map_.resolve(frame.map_points[i]);
    if (pid == kNoPoint || map_.point(pid).observations.count(kf.id)) continue;
    if (frame.outlier[i] && calibration_.rgbd && !image_consistent(frame, i, pid)) continue;
    map_.add_observation(pid, kf.id, static_cast<int>(i));
    map_.update_normal_and_depth(pid, calibration_);
    map_.update_descriptor(pid);
  }
  if (calibration_.rgbd) {
    // New points from depth: all close ones, and at least the 100 nearest (ORB-SLAM2
    // CreateNewKeyFrame).
    std::vector<std::pair<float, int>> by_depth;
    for (std::size_t i = 0; i < frame.size(); ++i)
      if (frame.depth[i] > 0) by_depth.emplace_back(frame.depth[i], static_cast<int>(i));
    std::sort(by_depth.begin(), by_depth.end());
    const ProjectedIndex index = project_live_points(kf);
    std::vector<char> local(map_.points.size(), 0);
    for (int pid : local_points_) local[static_cast<std::size_t>(pid)] = 1;
    int created = 0;
    for (const auto& [depth, i] : by_depth) {
      const std::size_t fi = static_cast<std::size_t>(i);
      if (kf.map_points[fi] == kNoPoint) {
        ++fresh_points_.candidates;
        const int duplicate = find_duplicate(index, kf, fi, depth);
        const bool alike =
            duplicate != kNoPoint &&
            map_.descriptor_distance(map_.point(duplicate), frame.features.descriptors[fi]) <= kDescriptorHigh;
        if (duplicate != kNoPoint) {
          ++fresh_points_.duplicating;
          if (!local[static_cast<std::size_t>(duplicate)]) {
            ++fresh_points_.duplicating_not_local;
          } else if (!alike) {
            ++fresh_points_.duplicating_far_descriptor;
          } else {
            ++fresh_points_.duplicating_close_descriptor;
          }
        }
        if (duplicate != kNoPoint && options_.keyframe_point_dedup_rgbd) {
          // The point is there already: the feature joins it when it looks alike (the fusion
          // local mapping would do, had the point been among its neighbours' points), else it
          // stays without a point; a second point at the same place would split the matches
          // of the frames that follow between the two (README, "Redundant keyframes").
          if (alike && !map_.point(duplicate).observations.count(kf.id)) {
            map_.add_observation(duplicate, kf.id, i);
            map_.update_normal_and_depth(duplicate, calibration_);
            map_.update_descriptor(duplicate);
            frame.map_points[fi] = duplicate;
            frame.outlier[fi] = false;
          }
        } else {
          const Eigen::Vector3d p_cam = unproject_undistorted(calibration_, frame.features.keypoints[fi], depth);
          MapPoint& p = map_.add_point(kf.T_cam_world.inverse() * p_cam, frame.features.descriptors[fi], kf.id);
          ++fresh_points_.created;
          p.color = sample_color(images.color, frame.features.keypoints[fi].pixel);
          map_.add_observation(p.id, kf.id, i);
          map_.update_normal_and_depth(p.id, calibration_);
          frame.map_points[fi] = p.id;
          frame.outlier[fi] = false;
          out.new_points.push_back(p.id);
        }
      }
      ++created;
      if (depth > calibration_.close_depth && created > 100) break;
    }
  }
  map_.update_connections(kf.id);
  // Provisional (the next frame tracked replaces it): the keyframe's new depth points are
  // observed once, so they count only once a later keyframe or local mapping adds to them.
  remember_reference_inliers(kf.id, established_inliers(frame, ratio_min_weight()));
  keyframe_awaiting_first_frame_ = kf.id;
  publish_keyframe(kf, images.color, images.depth, images.camera, &frame.outlier);
  out.new_keyframes.push_back(kf.id);
  frame.reference_keyframe = kf.id;
  last_keyframe_frame_ = frame.index;
  return kf.id;
}

Tracker::ProjectedIndex Tracker::project_live_points(const KeyframeData& kf) const {
  constexpr float kCell = ProjectedIndex::kCell;
  ProjectedIndex index;
  index.cols = static_cast<int>(std::ceil(calibration_.bounds_max.x() / kCell)) + 1;
  index.rows = static_cast<int>(std::ceil(calibration_.bounds_max.y() / kCell)) + 1;
  index.cells.assign(static_cast<std::size_t>(index.cols * index.rows), {});
  for (const MapPoint& p : map_.points) {
    if (p.bad || p.observations.count(kf.id)) continue;
    const Eigen::Vector3d pc = kf.T_cam_world * p.position;
    if (!(pc.z() > 0)) continue;
    const Eigen::Vector2d uv = calibration_.K.project(pc);
    if (!calibration_.in_image(uv.x(), uv.y())) continue;
    const int cx = static_cast<int>(uv.x() / kCell), cy = static_cast<int>(uv.y() / kCell);
    if (cx < 0 || cy < 0 || cx >= index.cols || cy >= index.rows) continue;
    index.cells[static_cast<std::size_t>(cy * index.cols + cx)].emplace_back(
        p.id, Eigen::Vector3f(static_cast<float>(uv.x()), static_cast<float>(uv.y()), static_cast<float>(pc.z())));
  }
  return index;
}

int Tracker::find_duplicate(const ProjectedIndex& index, const KeyframeData& kf, std::size_t feature, float depth) const {
  constexpr float kCell = ProjectedIndex::kCell;
  const Keypoint& kp = kf.features.keypoints[feature];
  const float radius = 2.f * calibration_.scale[static_cast<std::size_t>(kp.level)];
  const float depth_tolerance = 0.01f + 0.02f * depth;
  const int cx = static_cast<int>(kp.undistorted.x() / kCell), cy = static_cast<int>(kp.undistorted.y() / kCell);
  int best = kNoPoint;
  float best_d2 = radius * radius;
  for (int y = std::max(0, cy - 1); y <= std::min(index.rows - 1, cy + 1); ++y) {
    for (int x = std::max(0, cx - 1); x <= std::min(index.cols - 1, cx + 1); ++x) {
      for (const auto& [pid, uvz] : index.cells[static_cast<std::size_t>(y * index.cols + x)]) {
        if (std::abs(uvz.z() - depth) > depth_tolerance) continue;
        const float d2 = (uvz.head<2>() - kp.undistorted).squaredNorm();
        if (d2 <= best_d2) {
          best_d2 = d2;
          best = pid;
        }
      }
    }
  }
  return best;
}

bool Tracker::image_consistent(const TrackFrame& frame, std::size_t feature, int point_id) const {
  // Image part of Eq. 6 alone (2 DOF) at the frame's optimized pose.
  const Keypoint& kp = frame.features.keypoints[feature];
  const Eigen::Vector3d pc = frame.T_cam_world * map_.point(point_id).position;
  if (!(pc.z() > 0)) return false;
  const Eigen::Vector2d e = calibration_.K.project(pc) - kp.undistorted.cast<double>();
  return e.squaredNorm() * calibration_.inv_sigma2[static_cast<std::size_t>(kp.level)] <= options_.keyframe_outlier_chi2;
}

void Tracker::publish_keyframe(KeyframeData& kf, const sdk::ColorView& color, const sdk::DepthView& depth,
                               const sdk::Camera& camera, const std::vector<bool>* withheld) {
  auto published = std::make_shared<sdk::Keyframe>();
  published->id = static_cast<std::uint64_t>(kf.id);
  published->frame_index = kf.frame_index;
  published->timestamp = kf.timestamp;
  published->T_world_cam = kf.T_cam_world.inverse();
  published->camera = camera;
  published->color = sdk::ColorImage::from_view(color);
  if (calibration_.rgbd) {
    published->depth = sdk::DepthImage::from_view(depth);
    if (options_.depth_factor != 1.0)
      for (std::size_t i = 0; i < published->depth.size(); ++i)
        published->depth.data()[i] *= static_cast<float>(options_.depth_factor);
  }
  for (std::size_t i = 0; i < kf.map_points.size(); ++i) {
    const int pid = kf.map_points[i];
    if (pid == kNoPoint || map_.point(pid).bad) continue;
    if (withheld != nullptr && i < withheld->size() && (*withheld)[i]) continue;
    sdk::Observation o;
    o.landmark_id = static_cast<std::uint64_t>(pid);
    o.pixel = kf.features.keypoints[i].pixel;
    o.position_world = map_.point(pid).position;
    published->observations.push_back(o);
  }
  kf.published_T_world_cam = published->T_world_cam;
  kf.published = std::move(published);
}

bool Tracker::relocalize(TrackFrame& frame) {
  if (map_.keyframes.empty()) return false;
  std::vector<std::pair<int, int>> scores;  // (score, keyframe id)
  if (relocalization_candidates_) {
    // The loop closer's place index (tf-idf over the run's own vocabulary), best first; the rank
    // stands in for the score so the order survives the sort below.
    int rank = 0;
    for (int id : relocalization_candidates_(frame.features.descriptors, options_.relocalization_candidates))
      scores.emplace_back(1000000 - rank++, id);
  }
  // Without an index (a Tracker used alone): keyframes whose map-point descriptors agree best
  // with a subsample of the frame's, a brute-force place recognizer.
  const std::size_t stride = std::max<std::size_t>(1, frame.size() / 250);
  for (const KeyframeData& kf : map_.keyframes) {
    if (relocalization_candidates_) break;
    std::vector<int> with_points;
    for (std::size_t j = 0; j < kf.map_points.size(); ++j)
      if (kf.map_points[j] != kNoPoint && !map_.point(kf.map_points[j]).bad) with_points.push_back(static_cast<int>(j));
    if (with_points.size() < 15) continue;
    int score = 0;
    for (std::size_t i = 0; i < frame.size(); i += stride) {
      int best = 256, second = 256;
      for (int j : with_points) {
        const int d = hamming(frame.features.descriptors[i], kf.features.descriptors[static_cast<std::size_t>(j)]);
        if (d < best) {
          second = best;
          best = d;
        } else if (d < second) {
          second = d;
        }
      }
      if (best <= kDescriptorLow && best < 0.75f * second) ++score;
    }
    scores.emplace_back(score, kf.id);
  }
  std::sort(scores.begin(), scores.end(),
            [](const auto& a, const auto& b) { return a.first != b.first ? a.first > b.first : a.second > b.second; });
  const std::size_t candidates = std::min<std::size_t>(scores.size(), static_cast<std::size_t>(options_.relocalization_candidates));
  for (std::size_t c = 0; c < candidates; ++c) {
    if (scores[c].first < 5) break;
    const KeyframeData& kf = map_.keyframe(scores[c].second);
    // Full descriptor matching frame <-> keyframe points.
    std::vector<int> best_feature_for_point;
    std::vector<Eigen::Vector2d> pixels;
    std::vector<Eigen::Vector3d> points;
    std::vector<float> sigma2;
    std::vector<int> feature_of;
    std::vector<int> point_of;
    std::vector<int> claimed(frame.size(), -1);
    std::vector<int> claimed_distance(frame.size(), 257);
    for (std::size_t j = 0; j < kf.map_points.size(); ++j) {
      const int pid = kf.map_points[j] == kNoPoint ? kNoPoint : map_.resolve(kf.map_points[j]);
      if (pid == kNoPoint) continue;
      int best = 256, second = 256, best_i = -1;
      for (std::size_t i = 0; i < frame.size(); ++i) {
        const int d = hamming(kf.features.descriptors[j], frame.features.descriptors[i]);
        if (d < best) {
          second = best;
          best = d;
          best_i = static_cast<int>(i);
        } else if (d < second) {
          second = d;
        }
      }
      if (best_i < 0 || best > kDescriptorLow || best >= 0.75f * second) continue;
      if (best < claimed_distance[static_cast<std::size_t>(best_i)]) {
        claimed_distance[static_cast<std::size_t>(best_i)] = best;
        claimed[static_cast<std::size_t>(best_i)] = pid;
      }
    }
    for (std::size_t i = 0; i < frame.size(); ++i) {
      if (claimed[i] < 0) continue;
      const Keypoint& kp = frame.features.keypoints[i];
      pixels.push_back(kp.undistorted.cast<double>());
      points.push_back(map_.point(claimed[i]).position);
      sigma2.push_back(calibration_.sigma2[static_cast<std::size_t>(kp.level)]);
      feature_of.push_back(static_cast<int>(i));
      point_of.push_back(claimed[i]);
    }
    if (pixels.size() < 15) continue;
    PnpOptions pnp;
    pnp.seed = options_.seed + frame.index;
    pnp.min_inliers = 10;
    const PnpResult r = solve_pnp_ransac(calibration_.K, pixels, points, sigma2, pnp);
    if (!r.success) continue;
    std::fill(frame.map_points.begin(), frame.map_points.end(), kNoPoint);
    std::fill(frame.outlier.begin(), frame.outlier.end(), false);
    for (int k : r.inliers) frame.map_points[static_cast<std::size_t>(feature_of[static_cast<std::size_t>(k)])] = point_of[static_cast<std::size_t>(k)];
    frame.T_cam_world = r.T_cam_world;
    int inliers = optimize_frame_pose(map_, calibration_, options_, frame);
    if (inliers < 10) continue;
    discard_outliers(frame);
    if (inliers < options_.relocalization_min_inliers) {
      // More matches by projecting the candidate's neighbourhood with the PnP pose.
      std::vector<char> have(map_.points.size(), 0);
      for (int pid : frame.map_points)
        if (pid != kNoPoint) have[static_cast<std::size_t>(pid)] = 1;
      std::vector<int> neighbourhood = kf.best_covisible(10);
      neighbourhood.push_back(kf.id);
      std::vector<ProjectedPoint> projected;
      const Eigen::Vector3d center = frame.camera_center();
      for (int kf_id : neighbourhood) {
        for (int pid : map_.keyframe(kf_id).map_points) {
          if (pid == kNoPoint || map_.point(pid).bad || have[static_cast<std::size_t>(pid)]) continue;
          have[static_cast<std::size_t>(pid)] = 1;
          ProjectedPoint proj;
          if (project_if_visible(map_.point(pid), calibration_, frame.T_cam_world, center, 0.5f, proj))
            projected.push_back(proj);
        }
      }
      search_by_projection_points(map_, calibration_, frame, projected, 4.f);
      inliers = optimize_frame_pose(map_, calibration_, options_, frame);
      discard_outliers(frame);
    }
    if (inliers >= options_.relocalization_min_inliers) {
      reference_keyframe_ = kf.id;
      frame.reference_keyframe = kf.id;
      return true;
    }
  }
  return false;
}

}  // namespace orbeez::orb
