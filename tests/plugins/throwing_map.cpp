// A map plugin for the conformance tests: it works (keeps keyframe ids, renders a constant
// image) but throws from the entry point named by its `throw_in` parameter, so tests can check
// that every exception comes back to the host as a Status and nothing crashes. Renders at a time
// (SDK 1.4) append the time to render_times.txt in the map's folder, so tests see what the host
// passed. `keyframe_ms` makes add_keyframe take that long, a map too slow for the keyframe rate.
#include <chrono>
#include <fstream>
#include <iomanip>
#include <stdexcept>
#include <thread>

#include "orbeez/sdk/orbeez_sdk.h"

namespace {
using namespace orbeez::sdk;

class ThrowingMap : public Map {
 public:
  Status configure(const ParamSet& params, HostContext& host) override {
    throw_in_ = params.get_string("throw_in");
    // Optional: the conformance tests configure it with throw_in alone.
    keyframe_ms_ = params.has("keyframe_ms") ? params.get_real("keyframe_ms") : 0.0;
    deterministic_ = host.deterministic();  // reported in stats: the host's SDK 1.2 promise, tested
    dir_ = host.output_dir();
    maybe_throw("configure");
    return Status::ok();
  }
  Status add_keyframe(const KeyframePtr& keyframe) override {
    maybe_throw("add_keyframe");
    if (keyframe_ms_ > 0) std::this_thread::sleep_for(std::chrono::duration<double, std::milli>(keyframe_ms_));
    ids_.push_back(keyframe->id);
    return Status::ok();
  }
  Status apply_corrections(const std::vector<PoseCorrection>&) override {
    maybe_throw("apply_corrections");
    return Status::ok();
  }
  Status step(const StepBudget&, StepResult& result) override {
    maybe_throw("step");
    if (throw_in_ == "step_bad_alloc") throw std::bad_alloc();
    result.idle = true;
    return Status::ok();
  }
  Status render(const RenderRequest& request, RenderResult& result) override {
    maybe_throw("render");
    result.color = FloatImage(request.camera.width, request.camera.height, 3, 0.5f);
    return Status::ok();
  }
  Status render_at_time(const RenderRequest& request, double timestamp, RenderResult& result) override {
    maybe_throw("render_at_time");
    std::ofstream(dir_ + "/render_times.txt", std::ios::app) << std::setprecision(17) << timestamp << "\n";
    return render(request, result);
  }
  Status export_points(PointCloud&) override {
    maybe_throw("export_points");
    return Status::ok();
  }
  Status save(const std::string&) override {
    maybe_throw("save");
    return Status::ok();
  }
  Status stats(MapStats& stats) const override {
    if (throw_in_ == "stats") throw 42;  // not even a std::exception
    stats.keyframes = ids_.size();
    stats.extra.emplace_back("host_deterministic", deterministic_ ? 1.0 : 0.0);
    return Status::ok();
  }

 private:
  void maybe_throw(const char* where) const {
    if (throw_in_ == where) throw std::runtime_error(std::string("fixture threw in ") + where);
  }
  std::string throw_in_;
  double keyframe_ms_ = 0;
  std::string dir_;
  bool deterministic_ = false;
  std::vector<std::uint64_t> ids_;
};

const ParamSpec kParams[] = {
    {"throw_in", ParamType::string, "", "entry point that throws (configure, step, step_bad_alloc, render, ...)"},
    {"keyframe_ms", ParamType::real, "0", "milliseconds each add_keyframe takes", 0.0, 10000.0},
};

}  // namespace

ORBEEZ_PLUGIN(map, ThrowingMap, "throwing_map", "0.0.1", "test fixture: throws from a chosen entry point", kParams)
