// MapWorker: owns the thread that drives one Map (realtime mode) or runs its calls inline
// (sequential mode). It is the only caller of its map, which keeps the SDK's promise that calls
// into one map never overlap.
//
// Keyframes go through a bounded queue (capacity = pipeline.keyframe_queue) with the run's
// policy when full; corrections, sparse points and render requests are never dropped and are
// executed in the order they were posted, interleaved with keyframes. Between tasks, while
// training is on, the worker calls Map::step with a time budget until the map says it is idle.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "orbeez/framework/bounded_queue.h"
#include "orbeez/sdk/map.h"

namespace orbeez {

struct MapWorkerCounters {
  std::uint64_t keyframes_received = 0;   // accepted into the queue
  std::uint64_t keyframes_dropped = 0;    // refused because the queue was full (realtime, drop)
  std::uint64_t steps = 0;                // Map::step calls
  std::uint64_t iterations = 0;           // work units reported by the map
  double step_seconds = 0.0;              // wall time inside Map::step
  double checkpoint_seconds = 0.0;        // wall time of the checkpoint evaluations (not training)
  double last_loss = 0.0;
  std::vector<std::pair<double, double>> loss_history;  // (seconds since start, loss), sparse
};

// Called on the map's own thread (between two steps, holding the map) when its training time
// first reaches a checkpoint: `render` calls Map::render directly (never through the worker's
// queue, which would wait on itself). Time spent here is not counted as training time, and
// keyframes offered meanwhile are queued even past the capacity (never dropped, never blocking,
// keyframes_full() false), so evaluating a run does not change its tracking. Returns
// false when it cannot evaluate yet (e.g. too few tracked frames to align): it is called again
// after the next step, with the later time.
// A render at a pose and a time (seconds, the dataset's clock; NaN = none): what evaluation
// calls, so maps with a per-keyframe appearance can show the frame's (SDK 1.4).
using TimedRenderFunction =
    std::function<sdk::Status(const sdk::RenderRequest& request, double timestamp, sdk::RenderResult& result)>;
using CheckpointFunction =
    std::function<bool(double training_seconds, double wall_seconds, const TimedRenderFunction& render)>;

// Map::render_at_time where the map's plugin was built for SDK 1.4 or newer (`map_sdk_minor`, its
// descriptor's) and `timestamp` is finite; Map::render otherwise (older plugins have no such
// entry point: calling it would run past their vtable).
sdk::Status render_map_at_time(sdk::Map& map, std::uint32_t map_sdk_minor, const sdk::RenderRequest& request,
                               double timestamp, sdk::RenderResult& result);

// Lowers the calling thread's scheduling priority to `nice` (> 0; best effort, a failure is
// logged at debug). Threads it starts afterwards inherit it.
void lower_thread_priority(int nice, const std::string& who);

class MapWorker {
 public:
  // threaded = false runs every call inline on the caller's thread (sequential mode).
  MapWorker(std::string name, sdk::Map& map, std::size_t keyframe_capacity, bool threaded, double step_seconds);
  ~MapWorker();
  MapWorker(const MapWorker&) = delete;
  MapWorker& operator=(const MapWorker&) = delete;

  const std::string& name() const { return name_; }
  void start();
  // Before start(): the worker thread lowers its own priority to this nice value (Linux: nice is
  // per thread; raising it needs no privilege). 0 = leave it.
  void set_thread_nice(int nice) { thread_nice_ = nice; }
  // Before start(): the SDK minor of the map's plugin (its descriptor's), so checkpoint renders
  // reach Map::render_at_time on 1.4 maps. 0 (the default) = Map::render only.
  void set_map_sdk_minor(std::uint32_t minor) { map_sdk_minor_ = minor; }
  // Before start(): training-time checkpoints (seconds inside Map::step, increasing) and what to
  // do at each (evaluation.progress_at_s).
  void set_checkpoints(std::vector<double> at_training_seconds, CheckpointFunction on_checkpoint);
  // Before start(): called once, when the first failed map call is recorded (on the thread that
  // made it, with the worker's lock held: it must not call back into this worker). The run uses
  // it to raise its stop flag, so tracking and the other plugins end instead of running on.
  void set_on_error(std::function<void()> on_error) { on_error_ = std::move(on_error); }

  // Producers (any thread).
  PushResult offer_keyframe(sdk::KeyframePtr keyframe, bool block);
  void post_corrections(std::vector<sdk::PoseCorrection> corrections);
  void post_sparse_points(std::vector<sdk::SparsePoint> points);
  bool keyframes_full() const;
  // Renders on the worker (waits for the result).
  sdk::Status render(const sdk::RenderRequest& request, sdk::RenderResult& result);

  // Realtime: keep calling Map::step between tasks while training is on.
  void set_training(bool on);
  // Sequential: `count` Map::step calls bounded by `iterations` each (0 = one default unit).
  sdk::Status step_inline(std::size_t count, std::uint64_t iterations);
  // Waits until every posted task has run.
  void drain();
  // Runs what is left, then joins the thread. Idempotent.
  void stop();

  // First failed map call ("map 'nerf' add_keyframe: internal: ..."), or ok.
  sdk::Status error() const;
  MapWorkerCounters counters() const;
  sdk::Map& map() { return map_; }

 private:
  struct Task {
    std::function<sdk::Status()> run;
    const char* what;
    bool is_keyframe;
    bool is_input;  // new data for the map (keyframe, corrections, points): training resumes
  };
  void post(Task task);
  // Queues (threaded, worker running) or runs inline; the caller holds `lock` on mutex_.
  void post_locked(Task task, std::unique_lock<std::mutex>& lock);
  void execute(Task& task);
  void loop();
  void do_step(double seconds, std::uint64_t iterations);

  std::string name_;
  sdk::Map& map_;
  const std::size_t keyframe_capacity_;
  const bool threaded_;
  const double step_seconds_;
  int thread_nice_ = 0;
  std::uint32_t map_sdk_minor_ = 0;

  // Every call into map_ holds call_mutex_, so calls never overlap even when a render runs on the
  // caller's thread after the worker has exited. Recursive: a map may render itself (through
  // HostContext::render_map) from inside one of its own calls.
  std::recursive_mutex call_mutex_;
  std::vector<double> checkpoints_;   // still ahead, ascending
  std::size_t next_checkpoint_ = 0;
  CheckpointFunction on_checkpoint_;
  std::function<void()> on_error_;
  mutable std::mutex mutex_;
  std::condition_variable work_cv_;
  std::condition_variable drained_cv_;
  std::deque<Task> tasks_;
  std::size_t queued_keyframes_ = 0;
  bool busy_ = false;       // a task or a step is running on the worker
  bool evaluating_ = false; // a checkpoint evaluation holds the map: keyframes queue past capacity
  std::chrono::steady_clock::time_point evaluation_start_;  // of the running one, if evaluating_
  bool exited_ = false;     // the worker thread has left its loop (tasks now run inline)
  std::thread::id worker_id_;
  bool training_ = false;
  bool idle_ = true;
  bool stopping_ = false;
  bool started_ = false;
  sdk::Status error_;
  MapWorkerCounters counters_;
  std::chrono::steady_clock::time_point start_time_;
  std::thread thread_;
};

}  // namespace orbeez
