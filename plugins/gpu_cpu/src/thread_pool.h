// A small fixed pool: run(fn) calls fn(thread, threads) once on every thread (the caller's
// thread is thread 0) and returns when all are done. Work is split statically by the callers, so
// which thread does what - and therefore every floating-point reduction order - depends only on
// the thread count, never on timing: results are bitwise repeatable for a seed and thread count.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace orbeez::gpu_cpu {

class ThreadPool {
 public:
  explicit ThreadPool(int threads);
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const { return threads_; }
  // fn(thread, threads) on every thread; exceptions from any thread are rethrown here.
  void run(const std::function<void(int thread, int threads)>& fn);

  // [begin, end) of `count` items owned by `thread` of `threads` (contiguous, balanced).
  static std::uint64_t range_begin(std::uint64_t count, int thread, int threads) {
    return count * static_cast<std::uint64_t>(thread) / static_cast<std::uint64_t>(threads);
  }

 private:
  void worker(int index);

  int threads_;
  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable start_cv_;
  std::condition_variable done_cv_;
  const std::function<void(int, int)>* job_ = nullptr;
  std::uint64_t generation_ = 0;
  int pending_ = 0;
  bool stopping_ = false;
  std::vector<std::exception_ptr> errors_;
};

}  // namespace orbeez::gpu_cpu
