// bench_orb_tracking: per-stage timings of the ORB front end on real 640x480 7-Scenes frames,
// RGB-D and monocular, in the host's sequential order (track, then local mapping until idle).
// Prints medians: ORB extraction, tracking total per frame (what Frontend::track costs, the
// paper's tracking thread), local BA per keyframe, and the whole local-mapping step per keyframe.
//
//   bench_orb_tracking [--data DIR] [--frames N] [--features N] [--mode rgbd|mono|both]
//                      [--ba-seconds S]
//
// Timings on a shared machine move with its load. For a load-independent comparison run it under
// callgrind with instrumentation off (`valgrind --tool=callgrind --instr-atstart=no`): the bench
// switches instrumentation on only around Frontend::track (when built with valgrind's headers)
// from the frame after the first tracked one, so the reported Ir total over the printed number of
// instrumented calls is the steady-state tracking cost per frame (extraction included, all
// threads), and --ba-seconds 1000 keeps the wall-clock cap of local BA from cutting solves under
// the slowdown (the map then does not depend on the machine).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "orb_system.h"
#include "orbeez/framework/dataset.h"

#if defined(__has_include)
#if __has_include(<valgrind/callgrind.h>)
#include <valgrind/callgrind.h>
#endif
#endif
#ifndef CALLGRIND_START_INSTRUMENTATION
#define CALLGRIND_START_INSTRUMENTATION
#define CALLGRIND_STOP_INSTRUMENTATION
#endif

namespace {
using Clock = std::chrono::steady_clock;

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(q * (v.size() - 1) + 0.5))];
}

struct Stages {
  std::vector<double> extraction, track, local_ba, mapping;
  std::size_t tracked = 0, frames = 0, keyframes = 0;
  std::size_t instrumented = 0;  // track() calls inside the callgrind window
};

Stages run(const orbeez::Dataset& dataset, orbeez::sdk::SensorType sensor, int features, double ba_seconds) {
  orbeez::orb::SystemOptions options;
  options.sensor = sensor == orbeez::sdk::SensorType::rgbd ? orbeez::orb::SensorMode::rgbd
                                                          : orbeez::orb::SensorMode::monocular;
  options.orb.features = features;
  options.final_ba_seconds = 0;
  if (ba_seconds > 0) options.ba_max_seconds = ba_seconds;
  orbeez::orb::OrbSystem system(options);
  Stages s;
  // Frames are loaded (decoded) before timing: only the front end is measured.
  for (std::size_t i = 0; i < dataset.size(); ++i) {
    const orbeez::LoadedFrame frame = dataset.load(i);
    orbeez::sdk::TrackingResult result;
    const auto t0 = Clock::now();
    // Instrumented from the frame after the first tracked one: steady-state tracking, without the
    // initialization attempts (a monocular two-view search costs several tracked frames).
    const bool instrument = s.tracked > 0;
    if (instrument) {
      CALLGRIND_START_INSTRUMENTATION;
      ++s.instrumented;
    }
    const orbeez::sdk::Status status = system.track(frame.as_frame(dataset.camera()), {}, result);
    if (instrument) {
      CALLGRIND_STOP_INSTRUMENTATION;
    }
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    if (!status.is_ok()) {
      std::fprintf(stderr, "track failed: %s\n", status.to_string().c_str());
      std::exit(1);
    }
    ++s.frames;
    s.extraction.push_back(system.last_extraction_ms());
    if (result.state == orbeez::sdk::TrackingState::ok) {
      ++s.tracked;
      s.track.push_back(ms);
    }
    s.keyframes += result.output.keyframes.size();
    bool did_work = true;
    while (did_work) {
      orbeez::sdk::FrontendOutput out;
      const auto m0 = Clock::now();
      if (!system.background_step(out, did_work).is_ok()) std::exit(1);
      if (did_work) {
        s.mapping.push_back(std::chrono::duration<double, std::milli>(Clock::now() - m0).count());
        s.local_ba.push_back(system.last_local_ba_ms());
      }
    }
  }
  return s;
}

void print(const char* mode, const Stages& s) {
  std::printf("| %-6s | %4zu/%-4zu | %4zu | %8.2f | %8.2f | %8.2f | %8.1f | %8.1f |\n", mode, s.tracked, s.frames,
              s.keyframes, median(s.extraction), median(s.track), percentile(s.track, 0.95), median(s.local_ba),
              median(s.mapping));
#ifdef RUNNING_ON_VALGRIND
  if (RUNNING_ON_VALGRIND) std::fprintf(stderr, "%s: %zu instrumented track() calls\n", mode, s.instrumented);
#endif
}

}  // namespace

int main(int argc, char** argv) {
  std::string data = std::string(ORBEEZ_DEFAULT_DATA_DIR) + "/7scenes_redkitchen_a";
  if (const char* env = std::getenv("ORBEEZ_DATA_DIR")) data = std::string(env) + "/7scenes_redkitchen_a";
  std::size_t frames = 200;
  int features = 1000;
  std::string mode = "both";
  double ba_seconds = 0;  // 0: SystemOptions' default cap
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--data")) data = argv[i + 1];
    else if (!std::strcmp(argv[i], "--frames")) frames = std::strtoul(argv[i + 1], nullptr, 10);
    else if (!std::strcmp(argv[i], "--features")) features = std::atoi(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--mode")) mode = argv[i + 1];
    else if (!std::strcmp(argv[i], "--ba-seconds")) ba_seconds = std::atof(argv[i + 1]);
  }
  if (mode != "rgbd" && mode != "mono" && mode != "both") {
    std::fprintf(stderr, "bench_orb_tracking: --mode takes rgbd, mono or both, not '%s'\n", mode.c_str());
    return 2;
  }
  try {
    std::printf("bench_orb_tracking: %s, %zu frames, %d features (ms, medians unless noted)\n\n", data.c_str(),
                frames, features);
    std::printf("| mode   | tracked   | kfs  | extract  | track    | track p95| local BA | mapping  |\n");
    std::printf("|--------|-----------|------|----------|----------|----------|----------|----------|\n");
    for (auto sensor : {orbeez::sdk::SensorType::rgbd, orbeez::sdk::SensorType::monocular}) {
      if (mode != "both" && (mode == "rgbd") != (sensor == orbeez::sdk::SensorType::rgbd)) continue;
      orbeez::DatasetOptions o;
      o.format = "7scenes";
      o.path = data;
      o.sensor = sensor;
      o.max_frames = frames;
      const auto dataset = orbeez::open_dataset(o);
      print(sensor == orbeez::sdk::SensorType::rgbd ? "rgbd" : "mono", run(*dataset, sensor, features, ba_seconds));
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_orb_tracking: %s\n", e.what());
    return 2;
  }
  return 0;
}
