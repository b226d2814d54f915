// Shared by the orb_frontend system tests: the plugin created through its exported factory (as
// the host does), a minimal HostContext, the ParamSet of the plugin's defaults with overrides,
// and a sequential driver that feeds a dataset and collects everything the front end emits.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <gtest/gtest.h>

#include "orbeez/framework/dataset.h"
#include "orbeez/framework/evaluation.h"
#include "orbeez/sdk/orbeez_sdk.h"

namespace orbeez_plugin_exports {
const ::orbeez::sdk::PluginDescriptor* descriptor();
::orbeez::sdk::Plugin* create();
void destroy(::orbeez::sdk::Plugin* plugin);
}  // namespace orbeez_plugin_exports

namespace orbeez::orb::test {

class TestHost final : public sdk::HostContext {
 public:
  void log(sdk::LogLevel, const std::string& message) noexcept override { lines.push_back(message); }
  bool log_enabled(sdk::LogLevel level) const noexcept override { return level >= sdk::LogLevel::info; }
  int thread_budget() const noexcept override { return 1; }
  std::string output_dir() const override { return "/tmp"; }
  std::uint64_t seed() const noexcept override { return 0; }
  sdk::ComputeBackend* compute_backend() noexcept override { return nullptr; }
  sdk::Status render_map(const std::string&, const sdk::RenderRequest&, sdk::RenderResult&) override {
    return sdk::Status::not_found("no maps in this test");
  }
  bool stop_requested() const noexcept override { return false; }
  bool deterministic() const noexcept override { return deterministic_run; }
  std::vector<std::string> lines;
  // What a sequential host says (SDK 1.2): the tests drive the plugin as `mode: sequential` does,
  // so no solve is cut by a wall-clock cap and results do not depend on the machine's load (the
  // monocular loop test's ATE ranged 1.75-5.59 cm with the load while the caps applied).
  bool deterministic_run = true;
};

// Defaults from the plugin's ParamSpec table, then `overrides` (text as in YAML).
inline sdk::ParamSet make_params(const std::map<std::string, std::string>& overrides = {}) {
  const sdk::PluginDescriptor* d = orbeez_plugin_exports::descriptor();
  sdk::ParamSet params;
  for (std::size_t i = 0; i < d->param_count; ++i) {
    const sdk::ParamSpec& spec = d->params[i];
    auto it = overrides.find(spec.name);
    const std::string text = it != overrides.end() ? it->second : spec.default_value;
    switch (spec.type) {
      case sdk::ParamType::boolean: params.set(spec.name, text == "true"); break;
      case sdk::ParamType::integer: params.set(spec.name, static_cast<std::int64_t>(std::stoll(text))); break;
      case sdk::ParamType::real: params.set(spec.name, std::stod(text)); break;
      case sdk::ParamType::string: params.set(spec.name, text); break;
      case sdk::ParamType::real_list: params.set(spec.name, std::vector<double>{}); break;
    }
  }
  return params;
}

// Median over frame pairs (i, i + gap) of angle(R_est_rel) / angle(R_gt_rel), R_rel = R_i^T R_{i+gap}
// (T_world_cam rotations, so the rotation between the two camera frames), over the pairs whose
// ground-truth angle exceeds `min_deg`. Independent of the world frames and of the monocular
// scale. 1 when rotations are right; a focal length too long by x % (or a shrinking update)
// gives ~1 / (1 + x %) for a panning camera (README "Known limits": 7-Scenes).
inline double median_rotation_ratio(const Trajectory& estimate, const Trajectory& groundtruth, std::size_t gap,
                             double min_deg = 1.0) {
  std::vector<const sdk::SE3*> gt_of(estimate.size(), nullptr);
  for (std::size_t i = 0; i < estimate.size(); ++i) {
    for (const StampedPose& g : groundtruth) {
      if (std::abs(g.timestamp - estimate[i].timestamp) < 1e-3) gt_of[i] = &g.T_world_cam;
    }
  }
  const double frame_dt = groundtruth.size() > 1 ? groundtruth[1].timestamp - groundtruth[0].timestamp : 1.0;
  std::vector<double> ratios;
  for (std::size_t i = 0; i + gap < estimate.size(); ++i) {
    const std::size_t j = i + gap;
    // Pairs `gap` frames apart in time (frames missing from the estimate would shift the index).
    if (!gt_of[i] || !gt_of[j] ||
        std::abs(estimate[j].timestamp - estimate[i].timestamp - static_cast<double>(gap) * frame_dt) > 0.5 * frame_dt) {
      continue;
    }
    const double gt_angle = Eigen::AngleAxisd(gt_of[i]->rotation().conjugate() * gt_of[j]->rotation()).angle();
    if (gt_angle < min_deg * M_PI / 180.0) continue;
    const double est_angle =
        Eigen::AngleAxisd(estimate[i].T_world_cam.rotation().conjugate() * estimate[j].T_world_cam.rotation()).angle();
    ratios.push_back(est_angle / gt_angle);
  }
  if (ratios.empty()) return 0.0;
  std::nth_element(ratios.begin(), ratios.begin() + static_cast<std::ptrdiff_t>(ratios.size() / 2), ratios.end());
  return ratios[ratios.size() / 2];
}

struct PluginDeleter {
  void operator()(sdk::Frontend* f) const { orbeez_plugin_exports::destroy(f); }
};
using FrontendPtr = std::unique_ptr<sdk::Frontend, PluginDeleter>;

inline FrontendPtr make_frontend(TestHost& host, const std::map<std::string, std::string>& overrides,
                                 sdk::Status* status = nullptr) {
  FrontendPtr fe(static_cast<sdk::Frontend*>(orbeez_plugin_exports::create()));
  const sdk::Status s = fe->configure(make_params(overrides), host);
  if (status) *status = s;
  if (!s.is_ok()) return nullptr;
  EXPECT_TRUE(fe->start().is_ok());
  return fe;
}

// A front end's named statistic (FrontendStats::extra); a missing one is a test failure.
inline double stat_value(const sdk::FrontendStats& stats, const std::string& key) {
  for (const auto& [k, v] : stats.extra)
    if (k == key) return v;
  ADD_FAILURE() << "no stat " << key;
  return -1;
}

struct RunLog {
  std::vector<sdk::TrackingState> states;
  Trajectory trajectory;   // frames with an ok pose
  std::vector<sdk::KeyframePtr> keyframes;
  std::vector<sdk::PoseCorrection> corrections;
  std::vector<sdk::SparsePoint> points;  // every emission, in order
  std::vector<std::uint32_t> tracked_points;
  int first_ok = -1;
  std::size_t ok_frames() const { return trajectory.size(); }
};


// Feeds frames [0, count) sequentially like the host's `mode: sequential`: track, then
// background steps until idle; finish() at the end.
inline RunLog run_sequential(sdk::Frontend& fe, const Dataset& dataset, std::size_t count, bool finish = true) {
  RunLog log;
  auto take = [&log](sdk::FrontendOutput& out) {
    for (auto& k : out.keyframes) log.keyframes.push_back(k);
    for (auto& c : out.corrections) log.corrections.push_back(c);
    for (auto& p : out.sparse_points) log.points.push_back(p);
  };
  count = std::min(count, dataset.size());
  for (std::size_t i = 0; i < count; ++i) {
    const LoadedFrame frame = dataset.load(i);
    sdk::TrackingResult result;
    const sdk::Status s = fe.track(frame.as_frame(dataset.camera()), sdk::TrackContext{}, result);
    EXPECT_TRUE(s.is_ok()) << s.to_string();
    if (!s.is_ok()) return log;
    log.states.push_back(result.state);
    log.tracked_points.push_back(result.tracked_points);
    if (result.state == sdk::TrackingState::ok && result.has_pose) {
      if (log.first_ok < 0) log.first_ok = static_cast<int>(i);
      log.trajectory.push_back({frame.timestamp, result.T_world_cam});
    }
    take(result.output);
    for (int round = 0; round < 1000; ++round) {
      sdk::FrontendOutput out;
      bool did_work = false;
      EXPECT_TRUE(fe.background_step(out, did_work).is_ok());
      take(out);
      if (!did_work) break;
    }
  }
  if (finish) {
    sdk::FrontendOutput out;
    EXPECT_TRUE(fe.finish(out).is_ok());
    take(out);
  }
  return log;
}

// A dataset loaded once into memory (the synthetic renderer is the slow part of these tests), with
// the option to drop depth so one rendering serves the RGB-D and the monocular tests.
class CachedDataset final : public Dataset {
 public:
  CachedDataset(const Dataset& source, bool keep_depth)
      : name_(source.name()), camera_(source.camera()), has_depth_(keep_depth && source.has_depth()),
        rate_(source.frame_rate()), ground_truth_(source.ground_truth()) {
    for (std::size_t i = 0; i < source.size(); ++i) {
      frames_.push_back(source.load(i));
      if (!keep_depth) frames_.back().depth = sdk::DepthImage();
    }
  }
  CachedDataset(const CachedDataset& source, bool keep_depth, std::size_t count)
      : name_(source.name_), camera_(source.camera_), has_depth_(keep_depth && source.has_depth_),
        rate_(source.rate_), ground_truth_(source.ground_truth_) {
    for (std::size_t i = 0; i < std::min(count, source.size()); ++i) {
      frames_.push_back(source.frames_[i]);
      if (!keep_depth) frames_.back().depth = sdk::DepthImage();
    }
  }
  std::string name() const override { return name_; }
  const sdk::Camera& camera() const override { return camera_; }
  std::size_t size() const override { return frames_.size(); }
  bool has_depth() const override { return has_depth_; }
  double timestamp(std::size_t i) const override { return frames_.at(i).timestamp; }
  LoadedFrame load(std::size_t i) const override { return frames_.at(i); }
  const Trajectory& ground_truth() const override { return ground_truth_; }
  double frame_rate() const override { return rate_; }

 private:
  std::string name_;
  sdk::Camera camera_;
  bool has_depth_;
  double rate_;
  Trajectory ground_truth_;
  std::vector<LoadedFrame> frames_;
};

inline std::unique_ptr<Dataset> open_synthetic(sdk::SensorType sensor, std::size_t frames, const std::string& path,
                                               int width = 640, int height = 480, double noise = 0.0) {
  DatasetOptions o;
  o.format = "synthetic";
  o.sensor = sensor;
  o.synthetic.frames = frames;
  o.synthetic.width = width;
  o.synthetic.height = height;
  o.synthetic.path = path;
  o.synthetic.noise_px = noise;
  return open_dataset(o);
}

}  // namespace orbeez::orb::test
