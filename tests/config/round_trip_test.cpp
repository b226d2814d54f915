#include <gtest/gtest.h>

#include "config_test_support.h"
#include "orbeez/framework/config.h"

namespace orbeez {
namespace {

RunConfig round_trip(const RunConfig& c) { return parse_config(to_yaml(c), "resolved.yaml", {}, "/unused"); }

TEST(ConfigRoundTrip, MinimalConfigWritesEveryDefault) {
  const RunConfig c = parse_config(test::kMinimalConfig, "x.yaml");
  const std::string yaml = to_yaml(c);
  for (const char* key :
       {"keyframe_queue: 8", "map_step_ms: 20", "render_scale: 1", "align: auto", "association_max_dt: 0.02",
        "path: orbit", "level: info", "maps: []", "params: {}"}) {
    EXPECT_NE(yaml.find(key), std::string::npos) << key << " missing in\n" << yaml;
  }
  EXPECT_EQ(round_trip(c), c) << yaml;
}

TEST(ConfigRoundTrip, FullConfigSurvivesExactly) {
  const RunConfig c = parse_config(R"(
dataset:
  format: tum
  path: rel/data
  sensor: rgbd
  start: 3
  stride: 2
  max_frames: 7
  depth_scale: 5000
  max_depth: 0.1
  association_max_dt: 0.015
  camera: {model: pinhole_radtan, width: 640, height: 480, fx: 517.3, fy: 516.5, cx: 318.6, cy: 255.3,
           distortion: [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]}
  depth_camera: {width: 640, height: 480, fx: 585, fy: 585, cx: 320, cy: 240}
  T_color_depth: [0.025, -0.001, 0.002, 0, 0, 0.6, 0.8]
  synthetic: {seed: 18446744073709551615, frames: 5, fps: 29.97, path: sweep, noise_px: 0.3}
frontend:
  plugin: orb_frontend
  params: {features: 1000, name: "true", empty: "", tilde: "~", colon: "a: b", weights: [1, 2.5], none: []}
maps:
  - plugin: points_map
    params: {voxel_size: 0.02}
  - plugin: nerf_map
    name: nerf
    compute: {plugin: gpu_cuda, fallback: gpu_cpu, params: {batch: 4096}}
  - plugin: nerf_map
    name: nerf.cpu
    compute: gpu_cpu
pipeline: {mode: realtime, pace: max, keyframe_queue: 2, on_full: block, map_step_ms: 0.1, seed: 9,
           train_after_s: 1e-7, threads: 3}
evaluation: {enabled: false, render_stride: 3, render_scale: 0.333333333333, align: none, save_renders: 1,
             holdout_every: 10, progress_at_s: [10, 30.5, 100], progress_frames: 3, geometry: false,
             geometry_radius: 0.025, geometry_stride: 7, geometry_max_frames: 40, geometry_voxel: 0.0125}
output: {dir: "runs/with space", overwrite: false}
log: {level: trace}
)",
                                   "x.yaml", {"frontend.params.extra=7"}, "/base/configs");
  EXPECT_EQ(c.dataset.path, "/base/configs/rel/data");
  EXPECT_FALSE(c.evaluation.geometry);
  EXPECT_EQ(c.evaluation.geometry_radius, 0.025);
  EXPECT_EQ(c.evaluation.geometry_stride, 7u);
  EXPECT_EQ(c.evaluation.geometry_max_frames, 40u);
  EXPECT_EQ(c.evaluation.geometry_voxel, 0.0125);
  const RunConfig again = round_trip(c);
  EXPECT_EQ(again, c) << to_yaml(c);
  EXPECT_EQ(to_yaml(again), to_yaml(c));
  // The parsed copy keeps the raw texts exactly, including ones YAML would read differently.
  EXPECT_EQ(again.frontend.params[1].second.text, "true");
  EXPECT_EQ(again.frontend.params[2].second.text, "");
  EXPECT_EQ(again.frontend.params[3].second.text, "~");
  EXPECT_EQ(again.frontend.params[4].second.text, "a: b");
  EXPECT_EQ(again.frontend.params[6].second, RawParam::list({}));
}

TEST(ConfigRoundTrip, EqualityNoticesEveryChange) {
  const RunConfig base = parse_config(test::kMinimalConfig, "x.yaml");
  RunConfig c = base;
  c.pipeline.map_step_ms += 1e-9;
  EXPECT_NE(c, base);
  c = base;
  c.dataset.synthetic.noise_px = 1;
  EXPECT_NE(c, base);
  c = base;
  c.evaluation.geometry_voxel *= 2;
  EXPECT_NE(c, base);
  c = base;
  c.evaluation.geometry = !c.evaluation.geometry;
  EXPECT_NE(c, base);
  c = base;
  c.dataset.camera = sdk::Camera{};
  EXPECT_NE(c, base);
  c = base;
  c.frontend.params.emplace_back("a", RawParam::scalar("1"));
  EXPECT_NE(c, base);
  c = base;
  c.source = "other.yaml";  // where it came from is not part of the value
  EXPECT_EQ(c, base);
}

}  // namespace
}  // namespace orbeez
