#include "orbeez/framework/map_worker.h"

#include <cmath>
#include <future>

namespace orbeez {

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
  if (threaded_) thread_ = std::thread([this] { loop(); });
}

void MapWorker::execute(Task& task) {
  const sdk::Status status = task.run();
  std::lock_guard<std::mutex> lock(mutex_);
  if (!status.is_ok() && error_.is_ok()) {
    error_ = sdk::Status(status.code(), "map '" + name_ + "' " + task.what + ": " + status.message());
  }
  // New input means the map has work again.
  if (task.is_keyframe || std::string(task.what) == "apply_corrections") idle_ = false;
}

void MapWorker::post(Task task) {
  if (!threaded_) {
    execute(task);
    return;
  }
  std::lock_guard<std::mutex> lock(mutex_);
  if (task.is_keyframe) ++queued_keyframes_;
  tasks_.push_back(std::move(task));
  work_cv_.notify_one();
}

PushResult MapWorker::offer_keyframe(sdk::KeyframePtr keyframe, bool block) {
  if (threaded_) {
    std::unique_lock<std::mutex> lock(mutex_);
    if (stopping_) return PushResult::closed;
    if (queued_keyframes_ >= keyframe_capacity_) {
      if (!block) {
        ++counters_.keyframes_dropped;
        return PushResult::dropped;
      }
      drained_cv_.wait(lock, [&] { return stopping_ || queued_keyframes_ < keyframe_capacity_; });
      if (stopping_) return PushResult::closed;
    }
    ++counters_.keyframes_received;
  } else {
    std::lock_guard<std::mutex> lock(mutex_);
    ++counters_.keyframes_received;
  }
  post(Task{[this, keyframe] { return map_.add_keyframe(keyframe); }, "add_keyframe", true});
  return PushResult::pushed;
}

void MapWorker::post_corrections(std::vector<sdk::PoseCorrection> corrections) {
  if (corrections.empty()) return;
  post(Task{[this, c = std::move(corrections)] { return map_.apply_corrections(c); }, "apply_corrections", false});
}

void MapWorker::post_sparse_points(std::vector<sdk::SparsePoint> points) {
  if (points.empty()) return;
  post(Task{[this, p = std::move(points)] { return map_.add_sparse_points(p); }, "add_sparse_points", false});
}

bool MapWorker::keyframes_full() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return threaded_ && queued_keyframes_ >= keyframe_capacity_;
}

sdk::Status MapWorker::render(const sdk::RenderRequest& request, sdk::RenderResult& result) {
  bool run_here;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    run_here = !threaded_ || !thread_.joinable() || std::this_thread::get_id() == thread_.get_id();
  }
  if (run_here) return map_.render(request, result);
  auto promise = std::make_shared<std::promise<sdk::Status>>();
  std::future<sdk::Status> done = promise->get_future();
  post(Task{[this, &request, &result, promise] {
              const sdk::Status s = map_.render(request, result);
              promise->set_value(s);
              return sdk::Status::ok();  // a failed render is reported to the caller, not the run
            },
            "render", false});
  return done.get();
}

void MapWorker::set_training(bool on) {
  std::lock_guard<std::mutex> lock(mutex_);
  training_ = on;
  if (on) idle_ = false;
  work_cv_.notify_one();
}

void MapWorker::do_step(double seconds, std::uint64_t iterations) {
  sdk::StepResult result;
  const auto t0 = std::chrono::steady_clock::now();
  const sdk::Status status = map_.step(sdk::StepBudget{seconds, iterations}, result);
  const auto t1 = std::chrono::steady_clock::now();
  std::lock_guard<std::mutex> lock(mutex_);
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
  }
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

void MapWorker::loop() {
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
    lock.unlock();
    do_step(step_seconds_, 0);
    lock.lock();
  }
}

void MapWorker::drain() {
  if (!threaded_) return;
  std::unique_lock<std::mutex> lock(mutex_);
  if (!thread_.joinable()) return;
  drained_cv_.wait(lock, [&] { return tasks_.empty() && !busy_; });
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
  // Tasks posted after the thread ended (none in a well-ordered run) still run, in order.
  std::deque<Task> rest;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    rest.swap(tasks_);
    queued_keyframes_ = 0;
  }
  for (auto& t : rest) execute(t);
}

sdk::Status MapWorker::error() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return error_;
}

MapWorkerCounters MapWorker::counters() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return counters_;
}

}  // namespace orbeez
