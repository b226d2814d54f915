// A bounded, closable multi-producer multi-consumer queue with an explicit policy when full
// (DESIGN.md "Threads"): realtime runs drop keyframes the mapper has no room for, as the paper's
// second keyframe condition does, sequential runs block. Condition variables, no polling.
#pragma once

#include <condition_variable>
#include <cstddef>
#include <deque>
#include <mutex>
#include <optional>

namespace orbeez {

enum class PushResult { pushed, dropped, closed };

template <typename T>
class BoundedQueue {
 public:
  explicit BoundedQueue(std::size_t capacity) : capacity_(capacity ? capacity : 1) {}

  // block = true waits for room; block = false drops the item when the queue is full.
  PushResult push(T item, bool block) {
    std::unique_lock<std::mutex> lock(mutex_);
    if (block) not_full_.wait(lock, [&] { return closed_ || items_.size() < capacity_; });
    if (closed_) return PushResult::closed;
    if (items_.size() >= capacity_) return PushResult::dropped;
    items_.push_back(std::move(item));
    not_empty_.notify_one();
    return PushResult::pushed;
  }

  // Waits for an item; nullopt once the queue is closed and drained (end of stream).
  std::optional<T> pop() {
    std::unique_lock<std::mutex> lock(mutex_);
    not_empty_.wait(lock, [&] { return closed_ || !items_.empty(); });
    return take(lock);
  }

  std::optional<T> try_pop() {
    std::unique_lock<std::mutex> lock(mutex_);
    return take(lock);
  }

  // Producers get `closed`; consumers drain what is left, then get nullopt.
  void close() {
    std::lock_guard<std::mutex> lock(mutex_);
    closed_ = true;
    not_empty_.notify_all();
    not_full_.notify_all();
  }

  bool closed() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return closed_;
  }
  std::size_t size() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return items_.size();
  }
  bool full() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return items_.size() >= capacity_;
  }
  std::size_t capacity() const { return capacity_; }

 private:
  std::optional<T> take(std::unique_lock<std::mutex>&) {
    if (items_.empty()) return std::nullopt;
    T item = std::move(items_.front());
    items_.pop_front();
    not_full_.notify_one();
    return item;
  }

  const std::size_t capacity_;
  mutable std::mutex mutex_;
  std::condition_variable not_empty_;
  std::condition_variable not_full_;
  std::deque<T> items_;
  bool closed_ = false;
};

}  // namespace orbeez
