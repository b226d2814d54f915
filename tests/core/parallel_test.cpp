// run_in_parallel (orbeez/framework/parallel.h): every share once, share 0 on the calling thread,
// exceptions rethrown only after every share has finished.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <stdexcept>
#include <thread>
#include <vector>

#include "orbeez/framework/parallel.h"

namespace orbeez {
namespace {

TEST(RunInParallel, EveryShareOnceAndShareZeroOnTheCaller) {
  for (const std::size_t threads : {0, 1, 3, 8}) {
    SCOPED_TRACE("threads " + std::to_string(threads));
    const std::size_t n = threads == 0 ? 1 : threads;
    std::vector<std::atomic<int>> runs(n);
    std::thread::id zero;
    run_in_parallel(threads, [&](std::size_t t) {
      ++runs[t];
      if (t == 0) zero = std::this_thread::get_id();
    });
    for (std::size_t t = 0; t < n; ++t) EXPECT_EQ(runs[t].load(), 1) << "share " << t;
    EXPECT_EQ(zero, std::this_thread::get_id());
  }
}

// A run_in_parallel inside a share runs its shares on that share's thread, in order, so nested
// loops stay within the outer thread count; after it, a top-level call starts threads again.
TEST(RunInParallel, NestedCallsRunOnTheShareThread) {
  std::vector<std::vector<std::size_t>> order(3);
  std::vector<int> foreign(3, 0);
  run_in_parallel(3, [&](std::size_t outer) {
    const std::thread::id me = std::this_thread::get_id();
    run_in_parallel(4, [&](std::size_t inner) {
      foreign[outer] += std::this_thread::get_id() != me;
      order[outer].push_back(inner);
    });
  });
  for (std::size_t t = 0; t < 3; ++t) {
    EXPECT_EQ(foreign[t], 0) << "share " << t;
    EXPECT_EQ(order[t], (std::vector<std::size_t>{0, 1, 2, 3})) << "share " << t;
  }
  std::atomic<int> other_threads{0};
  const std::thread::id caller = std::this_thread::get_id();
  run_in_parallel(3, [&](std::size_t) { other_threads += std::this_thread::get_id() != caller; });
  EXPECT_EQ(other_threads.load(), 2);
}

TEST(RunInParallel, TheFirstShareThatThrowsIsRethrownAfterAllFinished) {
  std::atomic<int> finished{0};
  try {
    run_in_parallel(4, [&](std::size_t t) {
      if (t == 3) {
        std::this_thread::sleep_for(std::chrono::milliseconds(20));  // still running when share 1 throws
        ++finished;
        return;
      }
      if (t == 1) throw std::runtime_error("share 1");
      if (t == 2) throw std::logic_error("share 2");
      ++finished;
    });
    FAIL() << "expected an exception";
  } catch (const std::runtime_error& e) {
    EXPECT_STREQ(e.what(), "share 1");  // share order, not the order they threw in
  }
  EXPECT_EQ(finished.load(), 2);  // shares 0 and 3 both ran to the end
}

}  // namespace
}  // namespace orbeez
