// The ORB front end as one object: the SDK-facing track / background_step / finish /
// sparse_points, on top of the tracker and the local mapper. Owns the sparse map and the one
// mutex that guards it between the tracking thread (track) and the mapping thread
// (background_step); the local BA solves outside the lock on a copy of its window.
#pragma once

#include <atomic>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <vector>

#include "local_mapper.h"
#include "loop_closing.h"
#include "orbeez/sdk/frontend.h"
#include "sparse_map.h"
#include "system_options.h"
#include "tracker.h"

namespace orbeez::orb {

class OrbSystem {
 public:
  explicit OrbSystem(const SystemOptions& options);

  // Tracking thread. Invalid input (bad intrinsics, wrong sizes, missing depth in RGB-D mode) is
  // an invalid_argument Status naming the problem; tracking failure is a `lost` state, not an
  // error.
  sdk::Status track(const sdk::Frame& frame, const sdk::TrackContext& context, sdk::TrackingResult& result);
  // Mapping thread: one queued keyframe through local mapping and local BA.
  sdk::Status background_step(sdk::FrontendOutput& output, bool& did_work);
  // The rest of the queue, then a global BA capped at options.final_ba_seconds.
  sdk::Status finish(sdk::FrontendOutput& output);
  std::vector<sdk::SparsePoint> sparse_points() const;
  // What the system holds (SDK FrontendStats): keyframes, live points, memory (sparse map with
  // the published keyframes' images, place index), keyframes skipped as redundant.
  sdk::FrontendStats stats() const;

  // Diagnostics of the tracker (see Tracker::set_log); call before the first frame.
  void set_log(std::function<void(const std::string&)> log) { log_ = std::move(log); }
  // Loop closing events by level (0 debug: rejected candidates, 1 info: loops closed, 2 warn:
  // pose graph not converged); call before the first frame.
  void set_loop_log(std::function<void(int, const std::string&)> log) { loop_log_ = std::move(log); }
  // Shutdown (the host's stop_requested; thread-safe, polled from the mapping thread): the pose
  // graph and the global BA after a loop, and the final BA, stop at their next iteration and change
  // nothing. Call before the first frame.
  void set_stop_check(std::function<bool()> stop) { stop_ = std::move(stop); }

  // For tests and the benchmark: counters and timings of the last calls.
  std::size_t keyframe_count() const;
  std::size_t queued_keyframes() const;
  double last_extraction_ms() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return last_extraction_ms_;
  }
  double last_local_ba_ms() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return last_local_ba_ms_;
  }
  LoopStats loop_stats() const;

 private:
  void emit_points(const std::vector<int>& ids, std::vector<sdk::SparsePoint>& out);
  void emit_corrections(const std::vector<int>& keyframes, std::vector<sdk::PoseCorrection>& out);
  void emit_dirty_points(std::vector<sdk::SparsePoint>& out);
  void run_local_ba(int keyframe_id, double max_seconds, sdk::FrontendOutput& output,
                    std::unique_lock<std::mutex>& lock);
  // Index the keyframe; detect, verify and correct a loop (pose graph outside the lock, then a
  // capped global BA outside the lock too).
  void run_loop_closing(int keyframe_id, sdk::FrontendOutput& output, std::unique_lock<std::mutex>& lock);
  // Global BA after a loop (ORB-SLAM2 RunGlobalBundleAdjustment; here on the mapping thread):
  // prepared under the lock, solved without it (tracking goes on), applied under it unless the
  // stop check cancelled it.
  void run_global_ba(sdk::FrontendOutput& output, std::unique_lock<std::mutex>& lock);

  SystemOptions options_;
  std::function<void(const std::string&)> log_;
  std::function<void(int, const std::string&)> loop_log_;
  std::function<bool()> stop_;
  std::unique_ptr<OrbExtractor> extractor_;
  bool started_ = false;
  bool rgbd_ = false;
  bool have_index_ = false;
  std::uint64_t last_index_ = 0;
  Calibration calibration_;

  // Set by track() when it queues a keyframe, cleared (under mutex_) as a local BA starts, read
  // by that BA's solve without the lock (ba_interrupt_on_keyframe).
  std::atomic<bool> keyframe_waiting_{false};

  mutable std::mutex mutex_;  // guards everything below
  SparseMap map_;
  std::deque<int> mapping_queue_;
  std::unique_ptr<Tracker> tracker_;
  std::unique_ptr<LocalMapper> mapper_;
  std::unique_ptr<LoopCloser> loop_closer_;
  double last_extraction_ms_ = 0;
  double last_local_ba_ms_ = 0;
  // Local mapping's time (stats): keyframes processed and their culling / triangulation / fusion
  // time, local BAs solved, their solve time, and how many a queued keyframe interrupted.
  std::uint64_t keyframes_mapped_ = 0, local_bas_ = 0, local_bas_interrupted_ = 0;
  double keyframe_mapping_ms_ = 0, local_ba_ms_ = 0;
  // Sums over the local BAs counted in local_bas_ that solved (ok or interrupted; local_bas_solved_
  // of them): the robust stage's free poses, points and observations, and the iterations of both
  // stages (stats: their means).
  std::uint64_t local_bas_solved_ = 0;
  double local_ba_free_poses_ = 0, local_ba_points_ = 0, local_ba_observations_ = 0, local_ba_iterations_ = 0;
  std::uint64_t ba_relative_terms_ = 0;  // dense depth terms handed to local BAs and the final BA (stat)
};

}  // namespace orbeez::orb
