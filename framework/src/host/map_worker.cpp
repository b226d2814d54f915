#include "orbeez/framework/map_worker.h"

#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <future>

#include <spdlog/spdlog.h>

namespace orbeez {

sdk::Status render_map_at_time(sdk::Map& map, std::uint32_t map_sdk_minor, const sdk::RenderRequest& request,
                               double timestamp, sdk::RenderResult& result) {
  if (map_sdk_minor >= 4 && std::isfinite(timestamp)) return map.render_at_time(request, timestamp, result);
  return map.render(request, result);
}

MapWorker::MapWorker(std::string name, sdk::Map& map, std::size_t keyframe_capacity, bool threaded,
                     double step_seconds)
    : name_(std::move(name)), map_(map), keyframe_capacity_(keyframe_capacity ? keyframe_capacity : 1),
      threaded_(threaded), step_seconds_(step_seconds), start_time_(std::chrono::steady_clock::now()) {}

MapWorker::~MapWorker() { stop(); }

void MapWorker::start() {
  std::lock_guard<std::mutex> lock(mutex_);
  if (started_) return;
  started_ = true;
  start_time_ = std::chrono::steady_clock::now();
  if (threaded_) {
    thread_ = std::thread([this] { loop(); });
    worker_id_ = thread_.get_id();
  }
}

void MapWorker::execute(Task& task) {
  sdk::Status status;
  {
    std::lock_guard<std::recursive_mutex> call(call_mutex_);
    status = task.run();
  }
  std::lock_guard<std::mutex> lock(mutex_);
  if (!status.is_ok() && error_.is_ok()) {
    error_ = sdk::Status(status.code(), "map '" + name_ + "' " + task.what + ": " + status.message());
    if (on_error_) on_error_();
  }
  if (task.is_input) idle_ = false;  // new input means the map has work again
}

void MapWorker::post_locked(Task task, std::unique_lock<std::mutex>& lock) {
  // Inline when there is no worker (sequential mode) or it is gone (after stop): in order, now.
  if (!threaded_ || exited_ || !started_) {
    lock.unlock();
    execute(task);
    lock.lock();
    return;
  }
  if (task.is_keyframe) ++queued_keyframes_;
  tasks_.push_back(std::move(task));
  work_cv_.notify_one();
}

void MapWorker::post(Task task) {
  std::unique_lock<std::mutex> lock(mutex_);
  post_locked(std::move(task), lock);
}

PushResult MapWorker::offer_keyframe(sdk::KeyframePtr keyframe, bool block) {
  std::unique_lock<std::mutex> lock(mutex_);
  if (threaded_ && !exited_) {
    if (stopping_) return PushResult::closed;
    // While a checkpoint evaluation holds the map, keyframes queue beyond the capacity: the
    // measurement must not change what the front end does (withhold keyframes, lose track).
    if (queued_keyframes_ >= keyframe_capacity_ && !evaluating_) {
      if (!block) {
        ++counters_.keyframes_dropped;
        return PushResult::dropped;
      }
      drained_cv_.wait(lock, [&] { return stopping_ || evaluating_ || queued_keyframes_ < keyframe_capacity_; });
      if (stopping_) return PushResult::closed;
    }
  }
  // Checked and queued under one lock, so concurrent producers cannot exceed the capacity.
  ++counters_.keyframes_received;
  post_locked(Task{[this, keyframe] { return map_.add_keyframe(keyframe); }, "add_keyframe", true, true}, lock);
  return PushResult::pushed;
}

void MapWorker::post_corrections(std::vector<sdk::PoseCorrection> corrections) {
  if (corrections.empty()) return;
  post(Task{[this, c = std::move(corrections)] { return map_.apply_corrections(c); }, "apply_corrections", false,
            true});
}

void MapWorker::post_sparse_points(std::vector<sdk::SparsePoint> points) {
  if (points.empty()) return;
  post(Task{[this, p = std::move(points)] { return map_.add_sparse_points(p); }, "add_sparse_points", false, true});
}

bool MapWorker::keyframes_full() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return threaded_ && !exited_ && !evaluating_ && queued_keyframes_ >= keyframe_capacity_;
}

sdk::Status MapWorker::render(const sdk::RenderRequest& request, sdk::RenderResult& result) {
  std::unique_lock<std::mutex> lock(mutex_);
  // On the worker itself (a map rendering itself), with no worker, or once it has exited: run
  // here, serialised with every other call by call_mutex_. Otherwise queue it; the decision and
  // the enqueue happen under one lock, and the worker only exits with an empty queue, so a
  // queued render always runs.
  if (!threaded_ || !started_ || exited_ || std::this_thread::get_id() == worker_id_) {
    lock.unlock();
    std::lock_guard<std::recursive_mutex> call(call_mutex_);
    return map_.render(request, result);
  }
  auto promise = std::make_shared<std::promise<sdk::Status>>();
  std::future<sdk::Status> done = promise->get_future();
  tasks_.push_back(Task{[this, &request, &result, promise] {
                          promise->set_value(map_.render(request, result));
                          return sdk::Status::ok();  // a failed render is the caller's to report
                        },
                        "render", false, false});
  work_cv_.notify_one();
  lock.unlock();
  return done.get();
}

void MapWorker::set_training(bool on) {
  std::lock_guard<std::mutex> lock(mutex_);
  training_ = on;
  if (on) idle_ = false;
  work_cv_.notify_one();
}

void MapWorker::set_checkpoints(std::vector<double> at_training_seconds, CheckpointFunction on_checkpoint) {
  std::lock_guard<std::mutex> lock(mutex_);
  checkpoints_ = std::move(at_training_seconds);
  next_checkpoint_ = 0;
  on_checkpoint_ = std::move(on_checkpoint);
}

void MapWorker::do_step(double seconds, std::uint64_t iterations) {
  sdk::StepResult result;
  sdk::Status status;
  const auto t0 = std::chrono::steady_clock::now();
  {
    std::lock_guard<std::recursive_mutex> call(call_mutex_);
    status = map_.step(sdk::StepBudget{seconds, iterations}, result);
  }
  const auto t1 = std::chrono::steady_clock::now();
  std::unique_lock<std::mutex> lock(mutex_);
  ++counters_.steps;
  counters_.iterations += result.iterations;
  counters_.step_seconds += std::chrono::duration<double>(t1 - t0).count();
  counters_.last_loss = result.loss;
  if (std::isfinite(result.loss)) {
    const double t = std::chrono::duration<double>(t1 - start_time_).count();
    // Keep the history sparse: at most ~10 points per second.
    if (counters_.loss_history.empty() || t - counters_.loss_history.back().first > 0.1) {
      counters_.loss_history.emplace_back(t, result.loss);
    }
  }
  idle_ = result.idle;
  if (!status.is_ok() && error_.is_ok()) {
    error_ = sdk::Status(status.code(), "map '" + name_ + "' step: " + status.message());
    if (on_error_) on_error_();
  }
  // Checkpoints this step passed: one evaluation even if a long step passed several (the map is
  // the same for all of them; the later ones are skipped rather than recorded at a wrong time).
  if (!on_checkpoint_ || next_checkpoint_ >= checkpoints_.size() || !error_.is_ok() ||
      counters_.step_seconds < checkpoints_[next_checkpoint_]) {
    return;
  }
  std::size_t passed = next_checkpoint_;
  while (passed < checkpoints_.size() && counters_.step_seconds >= checkpoints_[passed]) ++passed;
  const double training = counters_.step_seconds;
  const double wall = std::chrono::duration<double>(t1 - start_time_).count();
  evaluating_ = true;
  drained_cv_.notify_all();  // blocked producers may queue while the evaluation runs
  const auto t_evaluation = std::chrono::steady_clock::now();
  evaluation_start_ = t_evaluation;  // under the lock: counters() reads it
  lock.unlock();
  bool done = false;
  {
    std::lock_guard<std::recursive_mutex> call(call_mutex_);
    done = on_checkpoint_(
        training, wall, [this](const sdk::RenderRequest& request, double timestamp, sdk::RenderResult& out) {
          return render_map_at_time(map_, map_sdk_minor_, request, timestamp, out);
        });
  }
  lock.lock();
  counters_.checkpoint_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t_evaluation).count();
  evaluating_ = false;
  if (done) next_checkpoint_ = passed;
}

sdk::Status MapWorker::step_inline(std::size_t count, std::uint64_t iterations) {
  for (std::size_t i = 0; i < count; ++i) {
    do_step(0.0, iterations ? iterations : 1);
    std::lock_guard<std::mutex> lock(mutex_);
    if (!error_.is_ok()) return error_;
    if (idle_) break;  // nothing left to do until new input arrives
  }
  return error();
}

void lower_thread_priority(int nice, const std::string& who) {
  if (nice <= 0) return;
  // setpriority(PRIO_PROCESS, tid) changes only the calling thread on Linux; threads it starts
  // afterwards inherit the value.
  const auto tid = static_cast<id_t>(::syscall(SYS_gettid));
  if (::setpriority(PRIO_PROCESS, tid, nice) != 0) {
    spdlog::debug("{}: could not lower the thread priority to nice {}: {}", who, nice, std::strerror(errno));
  }
}

void MapWorker::loop() {
  lower_thread_priority(thread_nice_, "map '" + name_ + "'");
  std::unique_lock<std::mutex> lock(mutex_);
  for (;;) {
    work_cv_.wait(lock, [&] { return stopping_ || !tasks_.empty() || (training_ && !idle_ && error_.is_ok()); });
    if (!tasks_.empty()) {
      Task task = std::move(tasks_.front());
      tasks_.pop_front();
      if (task.is_keyframe) --queued_keyframes_;
      busy_ = true;
      lock.unlock();
      execute(task);
      lock.lock();
      busy_ = false;
      drained_cv_.notify_all();
      continue;
    }
    if (stopping_) break;
    busy_ = true;
    lock.unlock();
    do_step(step_seconds_, 0);
    lock.lock();
    busy_ = false;
    drained_cv_.notify_all();
  }
  exited_ = true;  // under the lock, with an empty queue
  drained_cv_.notify_all();
}

void MapWorker::drain() {
  std::unique_lock<std::mutex> lock(mutex_);
  if (!threaded_ || !started_ || exited_) return;
  // Waits for queued tasks and an in-flight step; call set_training(false) first to keep new
  // steps from starting.
  drained_cv_.wait(lock, [&] { return exited_ || (tasks_.empty() && !busy_); });
}

void MapWorker::stop() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stopping_ = true;
    training_ = false;
    work_cv_.notify_all();
    drained_cv_.notify_all();
  }
  if (thread_.joinable()) thread_.join();
  std::lock_guard<std::mutex> lock(mutex_);
  exited_ = true;
  queued_keyframes_ = 0;
}

sdk::Status MapWorker::error() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return error_;
}

MapWorkerCounters MapWorker::counters() const {
  std::lock_guard<std::mutex> lock(mutex_);
  MapWorkerCounters c = counters_;
  // An evaluation still running counts with its time so far (the host extends training by it).
  if (evaluating_)
    c.checkpoint_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - evaluation_start_).count();
  return c;
}

}  // namespace orbeez
