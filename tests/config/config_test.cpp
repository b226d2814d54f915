#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <thread>

#include "config_test_support.h"
#include "orbeez/framework/config.h"
#include "test_support.h"

namespace orbeez {
namespace {

namespace fs = std::filesystem;
using test::config_error;
using test::kMinimalConfig;

RunConfig parse(const std::string& text, const std::vector<std::string>& overrides = {}) {
  return parse_config(text, "x.yaml", overrides, "/data/configs");
}

TEST(Config, MinimalConfigGetsEveryDefault) {
  const RunConfig c = parse(kMinimalConfig);
  EXPECT_EQ(c.source, "x.yaml");
  EXPECT_EQ(c.dataset.format, "synthetic");
  EXPECT_EQ(c.dataset.path, "");
  EXPECT_EQ(c.dataset.sensor, sdk::SensorType::monocular);
  EXPECT_EQ(c.dataset.stride, 1u);
  EXPECT_DOUBLE_EQ(c.dataset.association_max_dt, 0.02);
  EXPECT_FALSE(c.dataset.camera.has_value());
  EXPECT_EQ(c.dataset.synthetic.seed, 7u);
  EXPECT_EQ(c.dataset.synthetic.frames, 300u);
  EXPECT_EQ(c.dataset.synthetic.path, "orbit");
  EXPECT_EQ(c.frontend.plugin, "replay_frontend");
  EXPECT_TRUE(c.frontend.params.empty());
  EXPECT_TRUE(c.maps.empty());
  EXPECT_EQ(c.pipeline.mode, PipelineMode::sequential);
  EXPECT_EQ(c.pipeline.pace, Pace::dataset);
  EXPECT_EQ(c.pipeline.keyframe_queue, 8u);
  EXPECT_EQ(c.pipeline.on_full, QueueFullPolicy::drop);
  EXPECT_DOUBLE_EQ(c.pipeline.map_step_ms, 20.0);
  EXPECT_EQ(c.pipeline.map_nice, 10);
  EXPECT_EQ(c.pipeline.map_steps_per_keyframe, 10u);
  EXPECT_TRUE(c.evaluation.enabled);
  EXPECT_EQ(c.evaluation.align, AlignMode::automatic);
  EXPECT_EQ(c.evaluation.save_renders, 4u);
  EXPECT_EQ(c.output.dir, "runs/demo");
  EXPECT_TRUE(c.output.overwrite);
  EXPECT_EQ(c.log.level, LogLevel::info);
}

TEST(Config, FullConfigIsReadIntoEveryField) {
  const RunConfig c = parse(R"(
dataset:
  format: tum
  path: ../data/fr1_desk
  sensor: rgbd
  start: 5
  stride: 2
  max_frames: 100
  depth_scale: 5000
  max_depth: 4.5
  association_max_dt: 0.03
  camera: {model: pinhole_radtan, width: 640, height: 480, fx: 517.3, fy: 516.5, cx: 318.6, cy: 255.3,
           distortion: [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]}
  synthetic: {seed: 3, frames: 50, width: 160, height: 120, fps: 15, fov_x_deg: 60, path: sweep, noise_px: 2}
frontend:
  plugin: orb_frontend
  params: {features: 1000, scale: 1.2, use_gpu: false, weights: [1, 2.5]}
maps:
  - plugin: points_map
    params: {voxel_size: 0.02}
  - plugin: nerf_map
    name: nerf
    compute: {plugin: gpu_cuda, fallback: gpu_cpu, params: {batch: 4096}}
  - plugin: nerf_map
    name: nerf_cpu
    compute: gpu_cpu
pipeline:
  mode: realtime
  pace: max
  keyframe_queue: 4
  on_full: block
  map_step_ms: 12.5
  map_nice: 3
  map_steps_per_keyframe: 3
  train_after_s: 2.5
  train_after_steps: 100
  threads: 6
  seed: 42
evaluation:
  enabled: false
  render_stride: 5
  max_render_frames: 20
  render_scale: 0.5
  align: sim3
  rpe_delta_s: 0.5
  association_max_dt: 0.01
  save_renders: 0
  holdout_every: 8
output:
  dir: runs/full
  overwrite: false
log:
  level: debug
)");
  EXPECT_EQ(c.dataset.format, "tum");
  EXPECT_EQ(c.dataset.path, "/data/data/fr1_desk");
  EXPECT_EQ(c.dataset.sensor, sdk::SensorType::rgbd);
  EXPECT_EQ(c.dataset.start, 5u);
  EXPECT_EQ(c.dataset.stride, 2u);
  EXPECT_EQ(c.dataset.max_frames, 100u);
  EXPECT_DOUBLE_EQ(c.dataset.depth_scale, 5000);
  EXPECT_DOUBLE_EQ(c.dataset.max_depth, 4.5);
  EXPECT_DOUBLE_EQ(c.dataset.association_max_dt, 0.03);
  ASSERT_TRUE(c.dataset.camera.has_value());
  EXPECT_EQ(c.dataset.camera->model, sdk::CameraModel::pinhole_radtan);
  EXPECT_EQ(c.dataset.camera->width, 640);
  EXPECT_DOUBLE_EQ(c.dataset.camera->fx, 517.3);
  EXPECT_DOUBLE_EQ(c.dataset.camera->distortion[4], 1.1633);
  EXPECT_EQ(c.dataset.synthetic.seed, 3u);
  EXPECT_EQ(c.dataset.synthetic.path, "sweep");
  EXPECT_DOUBLE_EQ(c.dataset.synthetic.noise_px, 2);

  EXPECT_EQ(c.frontend.plugin, "orb_frontend");
  ASSERT_EQ(c.frontend.params.size(), 4u);
  EXPECT_EQ(c.frontend.params[0].first, "features");  // insertion order is kept
  EXPECT_EQ(c.frontend.params[0].second, RawParam::scalar("1000"));
  EXPECT_EQ(c.frontend.params[0].second.line, 17);
  EXPECT_EQ(c.frontend.params[3].first, "weights");
  EXPECT_EQ(c.frontend.params[3].second, RawParam::list({"1", "2.5"}));

  ASSERT_EQ(c.maps.size(), 3u);
  EXPECT_EQ(c.maps[0].plugin, "points_map");
  EXPECT_EQ(c.maps[0].name, "points_map");
  EXPECT_FALSE(c.maps[0].compute.requested());
  EXPECT_EQ(c.maps[1].name, "nerf");
  EXPECT_EQ(c.maps[1].compute.plugin, "gpu_cuda");
  EXPECT_EQ(c.maps[1].compute.fallback, "gpu_cpu");
  ASSERT_EQ(c.maps[1].compute.params.size(), 1u);
  EXPECT_EQ(c.maps[1].compute.params[0].second.text, "4096");
  EXPECT_EQ(c.maps[2].compute.plugin, "gpu_cpu");
  EXPECT_EQ(c.maps[2].compute.fallback, "");

  EXPECT_EQ(c.pipeline.mode, PipelineMode::realtime);
  EXPECT_EQ(c.pipeline.pace, Pace::max);
  EXPECT_EQ(c.pipeline.keyframe_queue, 4u);
  EXPECT_EQ(c.pipeline.on_full, QueueFullPolicy::block);
  EXPECT_DOUBLE_EQ(c.pipeline.map_step_ms, 12.5);
  EXPECT_EQ(c.pipeline.map_nice, 3);
  EXPECT_EQ(c.pipeline.map_steps_per_keyframe, 3u);
  EXPECT_DOUBLE_EQ(c.pipeline.train_after_s, 2.5);
  EXPECT_EQ(c.pipeline.train_after_steps, 100u);
  EXPECT_EQ(c.pipeline.threads, 6u);
  EXPECT_EQ(c.pipeline.seed, 42u);
  EXPECT_FALSE(c.evaluation.enabled);
  EXPECT_EQ(c.evaluation.render_stride, 5u);
  EXPECT_EQ(c.evaluation.max_render_frames, 20u);
  EXPECT_DOUBLE_EQ(c.evaluation.render_scale, 0.5);
  EXPECT_EQ(c.evaluation.align, AlignMode::sim3);
  EXPECT_DOUBLE_EQ(c.evaluation.rpe_delta_s, 0.5);
  EXPECT_DOUBLE_EQ(c.evaluation.association_max_dt, 0.01);
  EXPECT_EQ(c.evaluation.save_renders, 0u);
  EXPECT_EQ(c.evaluation.holdout_every, 8u);
  EXPECT_TRUE(is_held_out(c.evaluation, 7));
  EXPECT_TRUE(is_held_out(c.evaluation, 15));
  EXPECT_FALSE(is_held_out(c.evaluation, 8));
  EXPECT_EQ(c.output.dir, "runs/full");
  EXPECT_FALSE(c.output.overwrite);
  EXPECT_EQ(c.log.level, LogLevel::debug);
}

TEST(Config, UnknownTopLevelKeyNamesLineAndSuggestion) {
  const std::string e = config_error(std::string(kMinimalConfig) + "pipline:\n  mode: realtime\n");
  EXPECT_EQ(e, "config 'x.yaml' line 8: unknown key 'pipline' (did you mean 'pipeline'?)");
}

TEST(Config, UnknownNestedKeyNamesItsPath) {
  const std::string e =
      config_error(std::string(kMinimalConfig) + "pipeline:\n  mode: realtime\n  keyframe_qeue: 3\n");
  EXPECT_EQ(e,
            "config 'x.yaml' line 10: unknown key 'pipeline.keyframe_qeue' (did you mean "
            "'pipeline.keyframe_queue'?)");
}

TEST(Config, UnknownKeyWithoutCloseMatchListsValidKeys) {
  const std::string e = config_error(std::string(kMinimalConfig) + "log:\n  colour: true\n");
  EXPECT_NE(e.find("unknown key 'log.colour'"), std::string::npos) << e;
  EXPECT_NE(e.find("valid keys in 'log': level"), std::string::npos) << e;
}

TEST(Config, UnknownKeyInsideMapsAndCamera) {
  std::string e =
      config_error(std::string(kMinimalConfig) + "maps:\n  - plugin: points_map\n    parms: {}\n");
  EXPECT_NE(e.find("line 10: unknown key 'maps[0].parms' (did you mean 'maps[0].params'?)"),
            std::string::npos)
      << e;
  e = config_error(R"(
dataset:
  format: synthetic
  camera: {width: 1, height: 1, fx: 1, fy: 1, cx: 0, cy: 0, k1: 0.1}
frontend: {plugin: f}
output: {dir: o}
)");
  EXPECT_NE(e.find("unknown key 'dataset.camera.k1'"), std::string::npos) << e;
}

TEST(Config, DuplicateKeyIsRejected) {
  const std::string e = config_error(std::string(kMinimalConfig) + "log:\n  level: info\n  level: debug\n");
  EXPECT_NE(e.find("line 10: duplicate key 'log.level'"), std::string::npos) << e;
}

TEST(Config, MissingRequiredKeys) {
  EXPECT_EQ(config_error("frontend: {plugin: f}\noutput: {dir: o}\n"),
            "config 'x.yaml': missing required key 'dataset'");
  std::string e = config_error("dataset: {path: x}\nfrontend: {plugin: f}\noutput: {dir: o}\n");
  EXPECT_EQ(e.rfind("config 'x.yaml': missing required key 'dataset.format'", 0), 0u) << e;
  EXPECT_NE(e.find("tum"), std::string::npos) << e;  // lists the formats
  e = config_error("dataset: {format: tum}\nfrontend: {plugin: f}\noutput: {dir: o}\n");
  EXPECT_NE(e.find("missing required key 'dataset.path'"), std::string::npos) << e;
  e = config_error("dataset: {format: synthetic}\nfrontend: {params: {}}\noutput: {dir: o}\n");
  EXPECT_NE(e.find("missing required key 'frontend.plugin'"), std::string::npos) << e;
  e = config_error("dataset: {format: synthetic}\nfrontend: {plugin: f}\noutput: {overwrite: true}\n");
  EXPECT_NE(e.find("missing required key 'output.dir'"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "maps:\n  - name: m\n");
  EXPECT_NE(e.find("missing required key 'maps[0].plugin'"), std::string::npos) << e;
  e = config_error(R"(
dataset:
  format: synthetic
  camera: {width: 1, height: 1, fx: 1, cx: 0, cy: 0}
frontend: {plugin: f}
output: {dir: o}
)");
  EXPECT_NE(e.find("missing required key 'dataset.camera.fy'"), std::string::npos) << e;
}

TEST(Config, WrongTypesNameValueAndExpectation) {
  EXPECT_EQ(config_error(std::string(kMinimalConfig) + "pipeline:\n  keyframe_queue: abc\n"),
            "config 'x.yaml' line 9: 'pipeline.keyframe_queue' must be an integer >= 1 (got 'abc')");
  EXPECT_EQ(config_error(std::string(kMinimalConfig) + "pipeline:\n  keyframe_queue: 0\n"),
            "config 'x.yaml' line 9: 'pipeline.keyframe_queue' must be an integer >= 1 (got '0')");
  std::string e = config_error(std::string(kMinimalConfig) + "pipeline:\n  map_steps_per_keyframe: 2.5\n");
  EXPECT_NE(e.find("'pipeline.map_steps_per_keyframe' must be an integer >= 0 (got '2.5')"),
            std::string::npos);
  e = config_error(std::string(kMinimalConfig) + "evaluation:\n  render_scale: 1.5\n");
  EXPECT_NE(e.find("'evaluation.render_scale' must be a number in (0, 1] (got '1.5')"), std::string::npos)
      << e;
  e = config_error(std::string(kMinimalConfig) + "evaluation:\n  enabled: yes\n");
  EXPECT_NE(e.find("'evaluation.enabled' must be true or false (got 'yes')"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "pipeline:\n  map_step_ms: nan\n");
  EXPECT_NE(e.find("'pipeline.map_step_ms' must be a number > 0 (got 'nan')"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "pipeline:\n  map_nice: 20\n");
  EXPECT_NE(e.find("'pipeline.map_nice' must be an integer"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "pipeline:\n  mode: [a, b]\n");
  EXPECT_NE(e.find("'pipeline.mode' must be a single value, not a list"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "pipeline: fast\n");
  EXPECT_NE(e.find("line 8: 'pipeline' must be a section of keys"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "pipeline:\n  seed: -1\n");
  EXPECT_NE(e.find("'pipeline.seed' must be an integer >= 0 (got '-1')"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "log:\n  level:\n");
  EXPECT_NE(e.find("line 9: 'log.level' has no value"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "frontend:\n  plugin: f\n  params:\n    x:\n");
  EXPECT_NE(e.find("duplicate key 'frontend'"), std::string::npos) << e;
  e = config_error(
      "dataset: {format: synthetic}\nfrontend:\n  plugin: f\n  params:\n    x:\noutput: {dir: o}\n");
  EXPECT_NE(e.find("line 5: 'frontend.params.x' has no value"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "maps: points_map\n");
  EXPECT_NE(e.find("'maps' must be a list"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "maps:\n  - points_map\n");
  EXPECT_NE(e.find("write \"- plugin: points_map\""), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "evaluation:\n  progress_at_s: [10, 5]\n");
  EXPECT_NE(e.find("'evaluation.progress_at_s' must be a list of increasing training times"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "evaluation:\n  progress_at_s: 10\n");
  EXPECT_NE(e.find("'evaluation.progress_at_s' must be a list"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "evaluation:\n  holdout_every: 1\n");
  EXPECT_NE(e.find("'evaluation.holdout_every' is 1, which would hold out every frame"), std::string::npos) << e;
  e = config_error("- a\n- b\n");
  EXPECT_NE(e.find("the file must be a map of sections"), std::string::npos) << e;
}

TEST(Config, BadEnumValueListsTheAllowedValues) {
  EXPECT_EQ(
      config_error(std::string(kMinimalConfig) + "pipeline:\n  mode: realtim\n"),
      "config 'x.yaml' line 9: 'pipeline.mode' must be one of sequential, realtime (got 'realtim'; did you "
      "mean 'realtime'?)");
  std::string e = config_error(std::string(kMinimalConfig) + "evaluation:\n  align: affine\n");
  EXPECT_NE(e.find("'evaluation.align' must be one of auto, se3, sim3, none (got 'affine')"),
            std::string::npos)
      << e;
  e = config_error("dataset: {format: tumm, path: x}\nfrontend: {plugin: f}\noutput: {dir: o}\n");
  EXPECT_NE(e.find("'dataset.format' must be one of tum, 7scenes, euroc, kitti, nerf, synthetic"),
            std::string::npos)
      << e;
  EXPECT_NE(e.find("did you mean 'tum'?"), std::string::npos) << e;
  e = config_error("dataset: {format: synthetic, sensor: stereo}\nfrontend: {plugin: f}\noutput: {dir: o}\n");
  EXPECT_NE(e.find("'dataset.sensor' must be one of monocular, rgbd (got 'stereo')"), std::string::npos) << e;
  e = config_error(std::string(kMinimalConfig) + "log:\n  level: verbose\n");
  EXPECT_NE(e.find("trace, debug, info, warn, error"), std::string::npos) << e;
}

TEST(Config, AcceptsEveryListedDatasetFormat) {
  for (const std::string& format : config_dataset_formats()) {
    const RunConfig c =
        parse("dataset: {format: " + format + ", path: d}\nfrontend: {plugin: f}\noutput: {dir: o}\n");
    EXPECT_EQ(c.dataset.format, format);
  }
  const std::vector<std::string> formats = config_dataset_formats();
  EXPECT_EQ(formats.back(), "auto");
  for (const std::string& format : dataset_formats()) {
    EXPECT_NE(std::find(formats.begin(), formats.end(), format), formats.end()) << format;
  }
}

TEST(Config, MapNamesDefaultToThePluginAndMustBeUnique) {
  std::string e =
      config_error(std::string(kMinimalConfig) + "maps:\n  - plugin: points_map\n  - plugin: points_map\n");
  EXPECT_NE(e.find("'maps[1]' is named 'points_map' like maps[0]"), std::string::npos) << e;
  const RunConfig c = parse(std::string(kMinimalConfig) +
                            "maps:\n  - plugin: points_map\n  - {plugin: points_map, name: fine}\n");
  EXPECT_EQ(c.maps[1].name, "fine");
  e = config_error(std::string(kMinimalConfig) + "maps:\n  - {plugin: points_map, name: a/b}\n");
  EXPECT_NE(e.find("'maps[0].name' must be letters, digits"), std::string::npos) << e;
}

TEST(Config, EmptyOptionalSectionsMeanDefaults) {
  const RunConfig c = parse(std::string(kMinimalConfig) + "maps: []\npipeline:\nevaluation: {}\nlog:\n");
  EXPECT_TRUE(c.maps.empty());
  EXPECT_EQ(c.pipeline, PipelineConfig{});
  EXPECT_EQ(c.evaluation, EvaluationConfig{});
}

TEST(Config, ThreadBudgetIsTheSettingOrTheHardware) {
  PipelineConfig p;
  p.threads = 3;
  EXPECT_EQ(thread_budget(p), 3);
  p.threads = 0;
  const unsigned hardware = std::thread::hardware_concurrency();
  EXPECT_EQ(thread_budget(p), hardware ? static_cast<int>(hardware) : 1);
}

TEST(Config, CameraDistortionAcceptsFourOrFiveCoefficients) {
  const std::string head =
      "dataset:\n  format: synthetic\n  camera: {width: 4, height: 3, fx: 2, fy: 2, cx: 1, cy: 1";
  const std::string tail = "}\nfrontend: {plugin: f}\noutput: {dir: o}\n";
  RunConfig c = parse(head + ", distortion: [0.1, 0.2, 0.3, 0.4]" + tail);
  EXPECT_DOUBLE_EQ(c.dataset.camera->distortion[3], 0.4);
  EXPECT_DOUBLE_EQ(c.dataset.camera->distortion[4], 0.0);
  EXPECT_EQ(c.dataset.camera->model, sdk::CameraModel::pinhole);
  std::string e = config_error(head + ", distortion: [0.1, 0.2]" + tail);
  EXPECT_NE(e.find("must be a list of 4 or 5 numbers"), std::string::npos) << e;
  e = config_error(head + ", distortion: [0.1, x, 0, 0]" + tail);
  EXPECT_NE(e.find("entry 1 is not a number"), std::string::npos) << e;
  e = config_error(head + ", model: fisheye" + tail);
  EXPECT_NE(e.find("must be one of pinhole, pinhole_radtan"), std::string::npos) << e;
}

TEST(Config, DepthCameraAndExtrinsicForDepthRegistration) {
  const std::string head =
      "dataset:\n  format: 7scenes\n  path: d\n  camera: {width: 4, height: 3, fx: 2, fy: 2, cx: 1, cy: 1}\n";
  const std::string depth_camera = "  depth_camera: {width: 4, height: 3, fx: 3, fy: 3, cx: 1.5, cy: 1}\n";
  const std::string tail = "frontend: {plugin: f}\noutput: {dir: o}\n";
  RunConfig c = parse(head + depth_camera + "  T_color_depth: [0.025, 0, 0, 0, 0, 0.7071068, 0.7071068]\n" + tail);
  ASSERT_TRUE(c.dataset.depth_camera.has_value());
  EXPECT_DOUBLE_EQ(c.dataset.depth_camera->fx, 3.0);
  EXPECT_DOUBLE_EQ(c.dataset.T_color_depth.translation().x(), 0.025);
  // 90 degrees about z: depth x maps to colour y.
  EXPECT_NEAR((c.dataset.T_color_depth.rotation() * Eigen::Vector3d::UnitX()).y(), 1.0, 1e-6);
  // Without an extrinsic the cameras share their centre.
  c = parse(head + depth_camera + tail);
  EXPECT_EQ(c.dataset.T_color_depth.translation(), Eigen::Vector3d::Zero());
  std::string e = config_error(head + depth_camera + "  T_color_depth: [0, 0, 0, 0, 0, 1]\n" + tail);
  EXPECT_NE(e.find("must be a list of 7 numbers"), std::string::npos) << e;
  e = config_error(head + depth_camera + "  T_color_depth: [0, 0, 0, 0, 0, 0, 2]\n" + tail);
  EXPECT_NE(e.find("unit norm"), std::string::npos) << e;
  e = config_error(head + "  T_color_depth: [0, 0, 0, 0, 0, 0, 1]\n" + tail);
  EXPECT_NE(e.find("needs 'dataset.depth_camera'"), std::string::npos) << e;
  e = config_error(head + "  depth_camera: {width: 4, fx: 3, fy: 3, cx: 1.5, cy: 1}\n" + tail);
  EXPECT_NE(e.find("dataset.depth_camera.height"), std::string::npos) << e;
}

TEST(Config, RelativeDatasetPathResolvesAgainstTheConfigFolder) {
  const std::string text =
      "dataset: {format: tum, path: ../shared/data/x/}\nfrontend: {plugin: f}\noutput: {dir: o}\n";
  EXPECT_EQ(parse_config(text, "c.yaml", {}, "/work/main/configs").dataset.path, "/work/main/shared/data/x");
  const std::string absolute =
      "dataset: {format: tum, path: /abs/x}\nfrontend: {plugin: f}\noutput: {dir: o}\n";
  EXPECT_EQ(parse_config(absolute, "c.yaml", {}, "/elsewhere").dataset.path, "/abs/x");
  // No base folder: the working directory.
  const std::string here = "dataset: {format: tum, path: d}\nfrontend: {plugin: f}\noutput: {dir: o}\n";
  EXPECT_EQ(parse_config(here, "c.yaml").dataset.path,
            (fs::current_path() / "d").lexically_normal().string());

  const std::string dir = test::make_temp_dir("config");
  fs::create_directories(dir + "/configs");
  {
    std::ofstream out(dir + "/configs/run.yaml");
    out << "dataset: {format: tum, path: ../datasets/fr1}\nfrontend: {plugin: f}\noutput: {dir: runs/x}\n";
  }
  const RunConfig c = load_config(dir + "/configs/run.yaml");
  EXPECT_EQ(c.dataset.path, (fs::path(dir) / "datasets/fr1").lexically_normal().string());
  EXPECT_EQ(c.output.dir, "runs/x");  // kept relative to the working directory
  EXPECT_EQ(c.source, dir + "/configs/run.yaml");
}

TEST(Config, MissingFileSaysWhatToPass) {
  try {
    load_config("no/such/x.yaml");
    FAIL() << "expected ConfigError";
  } catch (const ConfigError& e) {
    EXPECT_EQ(std::string(e.what()),
              "config file 'no/such/x.yaml' not found; pass the path of a run config such as "
              "examples/configs/demo.yaml");
  }
  const std::string dir = test::make_temp_dir("config");
  EXPECT_THROW(load_config(dir), ConfigError);
}

TEST(Config, SyntaxErrorNamesTheLine) {
  const std::string e =
      config_error("dataset:\n  format: synthetic\nfrontend: {plugin: [a, b}\noutput: {dir: o}\n");
  EXPECT_EQ(e.rfind("config 'x.yaml' line 3", 0), 0u) << e;
  EXPECT_NE(e.find("invalid YAML"), std::string::npos) << e;

  const std::string dir = test::make_temp_dir("config");
  {
    std::ofstream out(dir + "/bad.yaml");
    out << "dataset:\n  format: tum\n   path: x\n";
  }
  try {
    load_config(dir + "/bad.yaml");
    FAIL() << "expected ConfigError";
  } catch (const ConfigError& err) {
    const std::string what = err.what();
    EXPECT_EQ(what.rfind("config '" + dir + "/bad.yaml' line 3", 0), 0u) << what;
  }
}

TEST(Config, SeveralYamlDocumentsAreRejected) {
  const std::string e = config_error(std::string(kMinimalConfig) + "---\nlog: {level: debug}\n");
  EXPECT_NE(e.find("holds 2 YAML documents"), std::string::npos) << e;
}

TEST(Config, EmptyFileReportsTheFirstMissingSection) {
  EXPECT_EQ(config_error(""), "config 'x.yaml': missing required key 'dataset'");
}

TEST(Config, EffectiveAlignFollowsTheSensor) {
  EXPECT_EQ(effective_align(AlignMode::automatic, sdk::SensorType::rgbd), AlignMode::se3);
  EXPECT_EQ(effective_align(AlignMode::automatic, sdk::SensorType::monocular), AlignMode::sim3);
  EXPECT_EQ(effective_align(AlignMode::none, sdk::SensorType::rgbd), AlignMode::none);
}

}  // namespace
}  // namespace orbeez
