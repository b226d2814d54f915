#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>

#include <gtest/gtest.h>

#include <atomic>
#include <condition_variable>
#include <limits>
#include <mutex>
#include <set>
#include <thread>

#include "orbeez/framework/map_worker.h"

namespace orbeez {
namespace {

// A map that records the order of calls and can be held inside add_keyframe.
class RecordingMap : public sdk::Map {
 public:
  sdk::Status configure(const sdk::ParamSet&, sdk::HostContext&) override { return sdk::Status::ok(); }
  sdk::Status add_keyframe(const sdk::KeyframePtr& keyframe) override {
    std::unique_lock<std::mutex> lock(mutex);
    ++entered;
    held_cv.notify_all();
    held_cv.wait(lock, [&] { return !hold; });
    events.push_back("kf" + std::to_string(keyframe->id));
    threads.insert(std::this_thread::get_id());
    return sdk::Status::ok();
  }
  sdk::Status apply_corrections(const std::vector<sdk::PoseCorrection>& c) override {
    std::lock_guard<std::mutex> lock(mutex);
    events.push_back("corr" + std::to_string(c.front().keyframe_id));
    return sdk::Status::ok();
  }
  sdk::Status step(const sdk::StepBudget& budget, sdk::StepResult& result) override {
    std::lock_guard<std::mutex> lock(mutex);
    ++steps;
    result.iterations = 1;
    result.loss = 1.0 / steps;
    result.idle = steps >= idle_after;
    if (fail_step) return sdk::Status::internal("step failed on purpose");
    return sdk::Status::ok();
  }
  sdk::Status render(const sdk::RenderRequest& request, sdk::RenderResult& result) override {
    std::lock_guard<std::mutex> lock(mutex);
    threads.insert(std::this_thread::get_id());
    result.color = sdk::FloatImage(request.camera.width, request.camera.height, 3, 0.25f);
    return sdk::Status::ok();
  }
  // SDK 1.4: records the time and renders a different grey.
  sdk::Status render_at_time(const sdk::RenderRequest& request, double timestamp,
                             sdk::RenderResult& result) override {
    std::lock_guard<std::mutex> lock(mutex);
    render_times.push_back(timestamp);
    result.color = sdk::FloatImage(request.camera.width, request.camera.height, 3, 0.75f);
    return sdk::Status::ok();
  }
  sdk::Status export_points(sdk::PointCloud&) override { return sdk::Status::ok(); }
  sdk::Status save(const std::string&) override { return sdk::Status::ok(); }
  sdk::Status stats(sdk::MapStats&) const override { return sdk::Status::ok(); }

  void wait_entered(int n) {
    std::unique_lock<std::mutex> lock(mutex);
    held_cv.wait(lock, [&] { return entered >= n; });
  }
  void release() {
    std::lock_guard<std::mutex> lock(mutex);
    hold = false;
    held_cv.notify_all();
  }

  std::mutex mutex;
  std::condition_variable held_cv;
  bool hold = false;
  int entered = 0;
  bool fail_step = false;
  int steps = 0;
  int idle_after = 1000000;
  std::vector<std::string> events;
  std::set<std::thread::id> threads;
  std::vector<double> render_times;  // of render_at_time calls
};

sdk::KeyframePtr keyframe(std::uint64_t id) {
  auto k = std::make_shared<sdk::Keyframe>();
  k->id = id;
  return k;
}

TEST(MapWorker, InlineModeRunsCallsImmediatelyInOrder) {
  RecordingMap map;
  MapWorker worker("m", map, 2, false, 0.0);
  worker.start();
  EXPECT_EQ(worker.offer_keyframe(keyframe(0), true), PushResult::pushed);
  worker.post_corrections({{0, sdk::SE3()}});
  EXPECT_EQ(worker.offer_keyframe(keyframe(1), true), PushResult::pushed);
  EXPECT_EQ(map.events, (std::vector<std::string>{"kf0", "corr0", "kf1"}));
  EXPECT_EQ(map.threads.count(std::this_thread::get_id()), 1u);
  map.idle_after = 3;
  EXPECT_TRUE(worker.step_inline(10, 1).is_ok());
  EXPECT_EQ(map.steps, 3) << "step_inline stops once the map reports idle";
  EXPECT_EQ(worker.counters().keyframes_received, 2u);
}

TEST(MapWorker, ThreadedModeKeepsPostOrderAndRunsOnItsOwnThread) {
  RecordingMap map;
  map.idle_after = 0;  // never trains
  MapWorker worker("m", map, 8, true, 0.001);
  worker.start();
  for (std::uint64_t i = 0; i < 5; ++i) {
    worker.offer_keyframe(keyframe(i), true);
    worker.post_corrections({{i, sdk::SE3()}});
  }
  worker.drain();
  std::vector<std::string> expected;
  for (int i = 0; i < 5; ++i) {
    expected.push_back("kf" + std::to_string(i));
    expected.push_back("corr" + std::to_string(i));
  }
  EXPECT_EQ(map.events, expected);
  EXPECT_EQ(map.threads.count(std::this_thread::get_id()), 0u);
  worker.stop();
}

TEST(MapWorker, FullQueueDropsKeyframesUnderTheDropPolicy) {
  RecordingMap map;
  map.hold = true;  // the map is busy in its first add_keyframe
  map.idle_after = 0;
  MapWorker worker("m", map, 2, true, 0.001);
  worker.start();
  worker.offer_keyframe(keyframe(0), false);  // taken by the worker, which blocks in the map
  map.wait_entered(1);  // keyframe 0 has left the queue and the map is busy with it
  EXPECT_EQ(worker.offer_keyframe(keyframe(1), false), PushResult::pushed);
  EXPECT_EQ(worker.offer_keyframe(keyframe(2), false), PushResult::pushed);
  EXPECT_TRUE(worker.keyframes_full());
  EXPECT_EQ(worker.offer_keyframe(keyframe(3), false), PushResult::dropped);
  map.release();
  worker.drain();
  EXPECT_EQ(map.events, (std::vector<std::string>{"kf0", "kf1", "kf2"}));
  EXPECT_EQ(worker.counters().keyframes_dropped, 1u);
  EXPECT_EQ(worker.counters().keyframes_received, 3u);
  worker.stop();
}

TEST(MapWorker, TrainsBetweenTasksUntilIdleAndRendersOnTheWorker) {
  RecordingMap map;
  map.idle_after = 5;
  MapWorker worker("m", map, 4, true, 0.001);
  worker.start();
  worker.set_training(true);
  worker.offer_keyframe(keyframe(0), true);
  // Training runs until the map says idle; wait for that.
  for (int i = 0; i < 2000 && worker.counters().steps < 5; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  EXPECT_GE(worker.counters().steps, 5u);
  sdk::RenderRequest request;
  request.camera.width = 3;
  request.camera.height = 2;
  sdk::RenderResult result;
  ASSERT_TRUE(worker.render(request, result).is_ok());
  EXPECT_FLOAT_EQ(result.color.at(2, 1, 0), 0.25f);
  EXPECT_EQ(map.threads.count(std::this_thread::get_id()), 0u) << "render ran on the caller's thread";
  worker.stop();
}

TEST(MapWorker, RendersRacingStopNeitherHangNorOverlap) {
  // A render from another thread while the worker stops must still complete (it runs on the
  // worker if queued before it exits, else inline, serialised with the map's other calls).
  for (int round = 0; round < 300; ++round) {
    RecordingMap map;
    map.idle_after = 0;
    MapWorker worker("m", map, 4, true, 0.0);
    worker.start();
    worker.offer_keyframe(keyframe(0), true);
    std::thread renderer([&] {
      sdk::RenderRequest request;
      request.camera.width = 2;
      request.camera.height = 2;
      for (int i = 0; i < 3; ++i) {
        sdk::RenderResult result;
        EXPECT_TRUE(worker.render(request, result).is_ok());
      }
    });
    worker.stop();
    renderer.join();
  }
}

TEST(MapWorker, AFailedMapCallIsReportedWithTheMapName) {
  RecordingMap map;
  map.fail_step = true;
  MapWorker worker("nerf", map, 4, false, 0.0);
  worker.start();
  const sdk::Status s = worker.step_inline(3, 1);
  ASSERT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("map 'nerf' step: step failed on purpose"), std::string::npos) << s.message();
  EXPECT_EQ(map.steps, 1) << "the worker stops stepping a failed map";
}

}  // namespace
}  // namespace orbeez

namespace orbeez {
namespace {

// A map whose every step takes at least 2 ms of training time.
class SlowStepMap : public RecordingMap {
 public:
  sdk::Status step(const sdk::StepBudget& budget, sdk::StepResult& result) override {
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
    return RecordingMap::step(budget, result);
  }
};

// SDK 1.4: a render at a time reaches Map::render_at_time only where the map's plugin says 1.4 or
// newer and the time is finite; a 1.3 map (no such vtable slot in its build) and renders without
// a time get Map::render. The checkpoint's render function goes the same way.
TEST(MapWorker, RendersAtATimeReachRenderAtTimeOnlyOnSdk14Maps) {
  RecordingMap map;
  sdk::RenderRequest request;
  request.camera.width = 2;
  request.camera.height = 2;
  const double nan = std::numeric_limits<double>::quiet_NaN();
  struct Case {
    std::uint32_t minor;
    double timestamp;
    float grey;  // 0.75 from render_at_time, 0.25 from render
  };
  for (const Case& c : {Case{4, 2.5, 0.75f}, Case{5, 0.0, 0.75f}, Case{3, 2.5, 0.25f}, Case{4, nan, 0.25f},
                        Case{0, 1.0, 0.25f}}) {
    SCOPED_TRACE("minor " + std::to_string(c.minor) + ", t " + std::to_string(c.timestamp));
    sdk::RenderResult result;
    ASSERT_TRUE(render_map_at_time(map, c.minor, request, c.timestamp, result).is_ok());
    EXPECT_EQ(result.color.data()[0], c.grey);
  }
  EXPECT_EQ(map.render_times, (std::vector<double>{2.5, 0.0}));

  for (const std::uint32_t minor : {3u, 4u}) {
    RecordingMap m;
    m.idle_after = 1;
    MapWorker worker("m", m, 2, false, 0.0);
    worker.set_map_sdk_minor(minor);
    float grey = 0;
    worker.set_checkpoints({0.0}, [&](double, double, const TimedRenderFunction& render) {
      sdk::RenderResult result;
      EXPECT_TRUE(render(request, 7.25, result).is_ok());
      grey = result.color.data()[0];
      return true;
    });
    worker.start();
    ASSERT_TRUE(worker.step_inline(1, 1).is_ok());
    worker.stop();
    EXPECT_EQ(grey, minor >= 4 ? 0.75f : 0.25f) << "minor " << minor;
    EXPECT_EQ(m.render_times, minor >= 4 ? std::vector<double>{7.25} : std::vector<double>{});
  }
}

// evaluation.progress_at_s underneath: each checkpoint is evaluated once, after the step that
// reaches it, on the map's thread, with the training time so far; several passed by one step give
// one call; a callback that cannot evaluate yet is asked again after the next step.
TEST(MapWorker, CheckpointsFireOncePerTrainingTimeReached) {
  for (const bool threaded : {false, true}) {
    SlowStepMap map;
    map.idle_after = 150;  // >= 0.3 s of training
    MapWorker worker("m", map, 2, threaded, 0.0);
    std::mutex mutex;
    std::vector<double> times;
    std::set<std::thread::id> threads;
    int refusals = 1;  // the first call cannot evaluate yet
    worker.set_checkpoints({0.001, 0.0011, 0.2, 1000.0},
                           [&](double training_s, double, const TimedRenderFunction& render) {
                             std::lock_guard<std::mutex> lock(mutex);
                             threads.insert(std::this_thread::get_id());
                             if (refusals-- > 0) return false;
                             sdk::RenderRequest request;
                             request.camera.width = 4;
                             request.camera.height = 3;
                             sdk::RenderResult result;
                             // Directly, no queue to wait on.
                             EXPECT_TRUE(render(request, 1.5, result).is_ok());
                             EXPECT_EQ(result.color.width(), 4);
                             times.push_back(training_s);
                             return true;
                           });
    worker.start();
    if (threaded) {
      worker.set_training(true);
      for (int i = 0; i < 2000 && worker.counters().steps < 150; ++i) {
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
      }
      worker.set_training(false);
      worker.drain();
    } else {
      EXPECT_TRUE(worker.step_inline(150, 1).is_ok());
    }
    worker.stop();
    ASSERT_EQ(worker.counters().steps, 150u);
    std::lock_guard<std::mutex> lock(mutex);
    // Step 1 passes 1 ms and 1.1 ms (refused), step 2 evaluates them once; 0.2 s comes later;
    // 1000 s never.
    ASSERT_EQ(times.size(), 2u) << "threaded " << threaded;
    EXPECT_GE(times[0], 0.004);  // two steps of >= 2 ms
    EXPECT_LT(times[0], 0.2);
    EXPECT_GE(times[1], 0.2);
    EXPECT_EQ(threads.size(), 1u);
    EXPECT_EQ(threads.count(std::this_thread::get_id()), threaded ? 0u : 1u);
  }
}

// The host extends pipeline.train_after_s by the time maps spent in checkpoint evaluations, so
// the worker counts that time apart from training, including an evaluation still running.
TEST(MapWorker, CheckpointEvaluationTimeIsCountedApartFromTraining) {
  SlowStepMap map;
  map.idle_after = 20;
  MapWorker worker("m", map, 2, /*threaded=*/true, 0.0);
  std::atomic<bool> evaluating{false};
  worker.set_checkpoints({0.001}, [&](double, double, const auto&) {
    evaluating = true;
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    evaluating = false;
    return true;
  });
  worker.start();
  worker.set_training(true);
  for (int i = 0; i < 400 && !evaluating; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(2));
  ASSERT_TRUE(evaluating.load());
  std::this_thread::sleep_for(std::chrono::milliseconds(150));
  const MapWorkerCounters during = worker.counters();
  EXPECT_GT(during.checkpoint_seconds, 0.1) << "a running evaluation counts with its time so far";
  EXPECT_LT(during.checkpoint_seconds, 0.3);
  for (int i = 0; i < 2000 && worker.counters().steps < 20; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  worker.set_training(false);
  worker.drain();
  worker.stop();
  const MapWorkerCounters after = worker.counters();
  EXPECT_GE(after.checkpoint_seconds, 0.3);
  EXPECT_LT(after.checkpoint_seconds, 0.3 + 0.25);  // the evaluation only, not the steps
  EXPECT_LT(after.step_seconds, 0.3) << "20 steps of ~2 ms: the evaluation is not training time";
}

// A map that records the nice value of the thread its step runs on.
class PriorityProbeMap : public RecordingMap {
 public:
  sdk::Status step(const sdk::StepBudget& budget, sdk::StepResult& result) override {
    errno = 0;
    const int nice = ::getpriority(PRIO_PROCESS, static_cast<id_t>(::syscall(SYS_gettid)));
    {
      std::lock_guard<std::mutex> lock(mutex);
      if (errno == 0) step_nice = nice;
    }
    return RecordingMap::step(budget, result);
  }
  int step_nice = -100;
};

// pipeline.map_nice underneath: the worker lowers its own thread's priority, and only its own.
TEST(MapWorker, WorkerThreadRunsAtTheRequestedNiceValue) {
  errno = 0;
  const int caller_nice = ::getpriority(PRIO_PROCESS, static_cast<id_t>(::syscall(SYS_gettid)));
  ASSERT_EQ(errno, 0);
  if (caller_nice >= 7) GTEST_SKIP() << "the test itself runs at nice " << caller_nice;
  PriorityProbeMap map;
  map.idle_after = 3;
  MapWorker worker("m", map, 4, true, 0.001);
  worker.set_thread_nice(7);
  worker.start();
  worker.set_training(true);
  worker.offer_keyframe(keyframe(0), true);
  for (int i = 0; i < 2000 && worker.counters().steps < 3; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  worker.stop();
  {
    std::lock_guard<std::mutex> lock(map.mutex);
    EXPECT_EQ(map.step_nice, 7);
  }
  EXPECT_EQ(::getpriority(PRIO_PROCESS, static_cast<id_t>(::syscall(SYS_gettid))), caller_nice);
}

// While a checkpoint evaluation holds the map, keyframes are queued past the capacity instead of
// dropped, and keyframes_full() says the map can take them: measuring must not change tracking.
TEST(MapWorker, KeyframesQueuePastCapacityDuringACheckpoint) {
  RecordingMap map;
  MapWorker worker("m", map, 1, true, 0.0);
  std::mutex mutex;
  std::condition_variable cv;
  bool in_checkpoint = false, release = false;
  worker.set_checkpoints({0.0}, [&](double, double, const auto&) {
    std::unique_lock<std::mutex> lock(mutex);
    in_checkpoint = true;
    cv.notify_all();
    cv.wait(lock, [&] { return release; });
    return true;
  });
  worker.start();
  worker.set_training(true);
  {
    std::unique_lock<std::mutex> lock(mutex);
    ASSERT_TRUE(cv.wait_for(lock, std::chrono::seconds(10), [&] { return in_checkpoint; }));
  }
  for (std::uint64_t id = 0; id < 5; ++id) {
    EXPECT_FALSE(worker.keyframes_full());
    EXPECT_EQ(worker.offer_keyframe(keyframe(id), false), PushResult::pushed) << id;
  }
  {
    std::lock_guard<std::mutex> lock(mutex);
    release = true;
  }
  cv.notify_all();
  worker.set_training(false);
  worker.drain();
  worker.stop();
  EXPECT_EQ(worker.counters().keyframes_received, 5u);
  EXPECT_EQ(worker.counters().keyframes_dropped, 0u);
  std::lock_guard<std::mutex> lock(map.mutex);
  EXPECT_EQ(std::count_if(map.events.begin(), map.events.end(), [](const std::string& e) { return e.rfind("kf", 0) == 0; }), 5);
}

}  // namespace
}  // namespace orbeez
