#include "orb_system.h"

#include <chrono>
#include <stdexcept>

#include "track_frame.h"

namespace orbeez::orb {
namespace {

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

OrbSystem::OrbSystem(const SystemOptions& options) : options_(options) {
  const std::string problem = options_.check();
  if (!problem.empty()) throw std::invalid_argument(problem);
  extractor_ = std::make_unique<OrbExtractor>(options_.orb);
  map_.keep_recent_descriptor = options_.point_recent_descriptor;
}

sdk::Status OrbSystem::track(const sdk::Frame& frame, const sdk::TrackContext& context, sdk::TrackingResult& result) {
  if (!started_) {
    rgbd_ = options_.sensor == SensorMode::rgbd || (options_.sensor == SensorMode::from_frame && !frame.depth.empty());
  }
  const std::string problem = check_frame(frame, started_ ? calibration_.camera : sdk::Camera{}, rgbd_);
  if (!problem.empty()) return sdk::Status::invalid_argument("orb_frontend: " + problem);
  if (have_index_ && frame.index <= last_index_)
    return sdk::Status::invalid_argument("orb_frontend: frame index " + std::to_string(frame.index) +
                                         " does not increase (previous " + std::to_string(last_index_) + ")");
  have_index_ = true;
  last_index_ = frame.index;
  if (!started_) {
    calibration_ = make_calibration(frame.camera, *extractor_, rgbd_, options_);
    std::lock_guard<std::mutex> lock(mutex_);
    tracker_ = std::make_unique<Tracker>(options_, calibration_, map_);
    tracker_->set_log(log_);
    mapper_ = std::make_unique<LocalMapper>(options_, calibration_, map_);
    loop_closer_ = std::make_unique<LoopCloser>(options_, calibration_, map_);
    loop_closer_->set_log(loop_log_);
    // Relocalization asks the place index (tracking thread, map mutex held by track()).
    LoopCloser* closer = loop_closer_.get();
    tracker_->set_relocalization_candidates([closer](const std::vector<Descriptor>& descriptors, int n) {
      return closer->relocalization_candidates(descriptors, n);
    });
    started_ = true;
  }

  // Extraction needs no map: outside the lock.
  const auto t0 = std::chrono::steady_clock::now();
  TrackFrame current;
  build_track_frame(frame, to_gray(frame.color), *extractor_, calibration_, rgbd_, options_, current);
  const double extraction_ms = ms_since(t0);

  std::lock_guard<std::mutex> lock(mutex_);
  last_extraction_ms_ = extraction_ms;
  TrackerOutput out;
  tracker_->track(current, frame, context.maps_busy, mapping_queue_.size(), out);
  result.state = out.state;
  result.has_pose = out.has_pose;
  result.T_world_cam = out.T_world_cam;
  result.tracked_points = static_cast<std::uint32_t>(std::max(0, out.tracked_points));
  result.keyframe_dropped = out.keyframe_dropped;
  for (int id : out.new_keyframes) {
    result.output.keyframes.push_back(map_.keyframe(id).published);
    mapping_queue_.push_back(id);
    keyframe_waiting_.store(true, std::memory_order_relaxed);
  }
  emit_points(out.new_points, result.output.sparse_points);
  return sdk::Status::ok();
}

void OrbSystem::emit_points(const std::vector<int>& ids, std::vector<sdk::SparsePoint>& out) {
  for (int id : ids) {
    MapPoint& p = map_.point(id);
    if (p.bad) continue;
    sdk::SparsePoint s;
    s.landmark_id = static_cast<std::uint64_t>(p.id);
    s.position_world = p.position;
    s.color = p.color;
    s.observation_count = static_cast<std::uint32_t>(p.observations.size());
    out.push_back(s);
    p.dirty = false;
  }
}

void OrbSystem::emit_dirty_points(std::vector<sdk::SparsePoint>& out) {
  std::vector<int> dirty;
  for (const MapPoint& p : map_.points)
    if (p.dirty && !p.bad) dirty.push_back(p.id);
  emit_points(dirty, out);
}

void OrbSystem::emit_corrections(const std::vector<int>& keyframes, std::vector<sdk::PoseCorrection>& out) {
  map_.publish_corrections(keyframes, out);
}

void OrbSystem::run_local_ba(int keyframe_id, double max_seconds, sdk::FrontendOutput& output,
                             std::unique_lock<std::mutex>& lock) {
  LocalBaProblem problem = mapper_->prepare_bundle_adjustment(keyframe_id);
  if (!problem.empty()) ba_relative_terms_ += problem.relative.size();
  // Only a local BA over a new keyframe's window yields to the next keyframe; the final BA
  // (keyframe_id < 0) runs when tracking is over.
  std::function<bool()> interrupt;
  if (keyframe_id >= 0 && options_.ba_interrupt_on_keyframe) {
    keyframe_waiting_.store(!mapping_queue_.empty(), std::memory_order_relaxed);
    interrupt = [this] { return keyframe_waiting_.load(std::memory_order_relaxed); };
  }
  lock.unlock();  // tracking goes on while the window is optimized
  const auto t0 = std::chrono::steady_clock::now();
  // Cancelled on shutdown: apply() then changes nothing. Interrupted: applied as far as it got.
  mapper_->solve(problem, max_seconds, stop_, interrupt);
  const double solve_ms = ms_since(t0);
  lock.lock();
  last_local_ba_ms_ = solve_ms;
  if (keyframe_id >= 0 && !problem.empty()) {
    ++local_bas_;
    local_ba_ms_ += last_local_ba_ms_;
    if (problem.result.interrupted) ++local_bas_interrupted_;
    if (problem.result.ok) {  // (an interrupted BA is ok too) a refused or cancelled one has no sizes
      ++local_bas_solved_;
      local_ba_free_poses_ += problem.result.free_poses;
      local_ba_points_ += problem.result.stage_points;
      local_ba_observations_ += problem.result.stage_observations;
      local_ba_iterations_ += problem.result.iterations;
    }
  }
  const std::vector<int> moved = mapper_->apply(problem);
  emit_corrections(moved, output.corrections);
}

sdk::Status OrbSystem::background_step(sdk::FrontendOutput& output, bool& did_work) {
  std::unique_lock<std::mutex> lock(mutex_);
  did_work = false;
  if (!mapper_ || mapping_queue_.empty()) return sdk::Status::ok();
  const int keyframe_id = mapping_queue_.front();
  mapping_queue_.pop_front();
  did_work = true;
  std::vector<int> new_points;
  const auto t0 = std::chrono::steady_clock::now();
  mapper_->process_keyframe(keyframe_id, new_points);
  ++keyframes_mapped_;
  keyframe_mapping_ms_ += ms_since(t0);
  DepthEdgeJob depth_job = mapper_->prepare_depth_edges(keyframe_id);
  if (!depth_job.empty()) {
    lock.unlock();  // tracking goes on while the depth maps are aligned (a few ms each)
    mapper_->compute_depth_edges(depth_job, stop_);
    lock.lock();
    mapper_->apply_depth_edges(depth_job);
  }
  // ORB-SLAM2 skips the BA while more keyframes wait; the last of a burst optimizes the window.
  if (mapping_queue_.empty()) run_local_ba(keyframe_id, options_.solve_seconds(options_.ba_max_seconds), output, lock);
  run_loop_closing(keyframe_id, output, lock);
  emit_dirty_points(output.sparse_points);
  return sdk::Status::ok();
}

void OrbSystem::run_loop_closing(int keyframe_id, sdk::FrontendOutput& output, std::unique_lock<std::mutex>& lock) {
  LoopCorrection correction;
  if (!loop_closer_->process_keyframe(keyframe_id, correction)) return;
  loop_closer_->prepare_correction(correction);
  lock.unlock();  // tracking goes on while the essential graph is optimized
  loop_closer_->solve_correction(correction, stop_);
  lock.lock();
  const std::vector<int> moved = loop_closer_->apply_correction(correction);
  if (moved.empty()) return;  // not converged or cancelled: nothing changed (logged)
  emit_corrections(moved, output.corrections);
  // Global BA over the corrected map (ORB-SLAM2 runs it in a thread of its own; here it is the
  // mapping thread's, capped, and outside the lock like the local BA).
  if (options_.loop_global_ba_seconds > 0 && !(stop_ && stop_())) run_global_ba(output, lock);
}

void OrbSystem::run_global_ba(sdk::FrontendOutput& output, std::unique_lock<std::mutex>& lock) {
  // Snapshot (locked): every live keyframe's pose and every live point, with their observations,
  // the origin and the keyframe count (LocalBaProblem). Solve (unlocked): on the copy only; the
  // tracker meanwhile adds keyframes (already in the map, queued for the mapper), their points and
  // observations, against the poses of the snapshot. Apply (locked): the snapshot's keyframes and
  // points take the solution; the rest follows the spanning tree (LocalMapper::
  // propagate_global_correction), so the tracker's reference keyframe, from which its last frame
  // is re-derived (Tracker::update_last_frame), is corrected whether or not it was in the problem.
  LocalBaProblem problem = mapper_->prepare_bundle_adjustment(-1);
  lock.unlock();  // tracking goes on while the whole map is optimized
  if (loop_log_)
    loop_log_(1, "global BA after the loop: " + std::to_string(problem.keyframe_ids.size()) + " keyframes, " +
                     std::to_string(problem.points.size()) + " points (map unlocked)");
  const auto t0 = std::chrono::steady_clock::now();
  mapper_->solve(problem, options_.solve_seconds(options_.loop_global_ba_seconds), stop_);
  const double ms = ms_since(t0);
  lock.lock();
  if (problem.result.cancelled) {
    if (loop_log_)
      loop_log_(1, "global BA cancelled after " + std::to_string(ms) +
                       " ms (stop requested); map left as the pose graph corrected it");
    return;
  }
  const std::vector<int> moved = mapper_->apply(problem);
  if (loop_log_ && problem.result.ok) {
    const std::size_t made = map_.keyframes.size() - problem.map_keyframes;
    loop_log_(1, "global BA applied after " + std::to_string(ms) + " ms; " + std::to_string(made) +
                     " keyframes made during it followed their spanning-tree parent");
  }
  emit_corrections(moved, output.corrections);
}

sdk::FrontendStats OrbSystem::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  sdk::FrontendStats s;
  s.keyframes = map_.keyframes.size();
  for (const MapPoint& p : map_.points) s.points += p.bad ? 0 : 1;
  s.memory_bytes = map_.memory_bytes() + (loop_closer_ ? loop_closer_->index().memory_bytes() : 0);
  // Threads feature extraction splits the pyramid over (at most the host's budget; plugin.cpp).
  s.extra.emplace_back("feature_threads", static_cast<double>(options_.orb.threads));
  // Where local mapping's time goes (realtime runs: whether it keeps up with tracking).
  s.extra.emplace_back("keyframe_mapping_ms_mean",
                       keyframes_mapped_ > 0 ? keyframe_mapping_ms_ / static_cast<double>(keyframes_mapped_) : 0.0);
  s.extra.emplace_back("local_ba_count", static_cast<double>(local_bas_));
  s.extra.emplace_back("local_ba_ms_mean", local_bas_ > 0 ? local_ba_ms_ / static_cast<double>(local_bas_) : 0.0);
  s.extra.emplace_back("local_ba_interrupted", static_cast<double>(local_bas_interrupted_));
  const double bas = std::max<double>(1.0, static_cast<double>(local_bas_solved_));
  s.extra.emplace_back("local_ba_free_poses_mean", local_ba_free_poses_ / bas);
  s.extra.emplace_back("local_ba_points_mean", local_ba_points_ / bas);
  s.extra.emplace_back("local_ba_observations_mean", local_ba_observations_ / bas);
  s.extra.emplace_back("local_ba_iterations_mean", local_ba_iterations_ / bas);
  if (tracker_) {
    s.extra.emplace_back("keyframe_candidates_redundant", tracker_->redundant_candidates());
    if (options_.depth_alignment_neighbors > 0 && mapper_) {
      const LocalMapper::DepthAlignmentStats d = mapper_->depth_alignment_stats();
      s.extra.emplace_back("depth_alignment_edges", static_cast<double>(map_.depth_edges.size()));
      s.extra.emplace_back("depth_alignment_tried", static_cast<double>(d.tried));
      s.extra.emplace_back("depth_alignment_refused", static_cast<double>(d.refused));
      s.extra.emplace_back("depth_alignment_weak_directions", static_cast<double>(d.weak_directions));
      s.extra.emplace_back("depth_alignment_ba_terms", static_cast<double>(ba_relative_terms_));
      s.extra.emplace_back("depth_alignment_ms_mean", d.tried > 0 ? d.milliseconds / static_cast<double>(d.tried) : 0.0);
    }
    if (rgbd_) {
      const Tracker::FreshPointStats& f = tracker_->fresh_point_stats();
      s.extra.emplace_back("keyframe_depth_point_candidates", static_cast<double>(f.candidates));
      s.extra.emplace_back("keyframe_depth_points_made", static_cast<double>(f.created));
      s.extra.emplace_back("keyframe_depth_points_duplicating", static_cast<double>(f.duplicating));
      s.extra.emplace_back("keyframe_depth_points_duplicating_not_local", static_cast<double>(f.duplicating_not_local));
      s.extra.emplace_back("keyframe_depth_points_duplicating_far_descriptor",
                           static_cast<double>(f.duplicating_far_descriptor));
      s.extra.emplace_back("keyframe_depth_points_duplicating_close_descriptor",
                           static_cast<double>(f.duplicating_close_descriptor));
    }
  }
  return s;
}

LoopStats OrbSystem::loop_stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return loop_closer_ ? loop_closer_->stats() : LoopStats{};
}

sdk::Status OrbSystem::finish(sdk::FrontendOutput& output) {
  const double final_ba_seconds = options_.final_ba_seconds;
  bool did_work = true;
  while (did_work) ORBEEZ_RETURN_IF_ERROR(background_step(output, did_work));
  std::unique_lock<std::mutex> lock(mutex_);
  if (loop_closer_ && options_.loop_closing && loop_log_) loop_log_(1, loop_closer_->summary());
  if (!mapper_ || map_.keyframes.size() < 2 || final_ba_seconds <= 0) return sdk::Status::ok();
  run_local_ba(-1, options_.solve_seconds(final_ba_seconds), output, lock);
  emit_dirty_points(output.sparse_points);
  return sdk::Status::ok();
}

std::vector<sdk::SparsePoint> OrbSystem::sparse_points() const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<sdk::SparsePoint> points;
  for (const MapPoint& p : map_.points) {
    if (p.bad) continue;
    points.push_back({static_cast<std::uint64_t>(p.id), p.position, p.color,
                      static_cast<std::uint32_t>(p.observations.size())});
  }
  return points;
}

std::size_t OrbSystem::keyframe_count() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return map_.keyframes.size();
}

std::size_t OrbSystem::queued_keyframes() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return mapping_queue_.size();
}

}  // namespace orbeez::orb
