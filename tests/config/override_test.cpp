#include <gtest/gtest.h>

#include "config_test_support.h"
#include "orbeez/framework/config.h"

namespace orbeez {
namespace {

using test::config_error;
using test::kMinimalConfig;

const std::string kWithMaps = std::string(kMinimalConfig) +
                              "maps:\n"
                              "  - plugin: points_map\n"
                              "    params: {voxel_size: 0.02}\n"
                              "  - plugin: nerf_map\n";

RunConfig parse(const std::string& text, const std::vector<std::string>& overrides) {
  return parse_config(text, "x.yaml", overrides, "/data/configs");
}

TEST(ConfigOverride, SetsAScalar) {
  const RunConfig c = parse(kMinimalConfig, {"pipeline.mode=realtime", "log.level=warn"});
  EXPECT_EQ(c.pipeline.mode, PipelineMode::realtime);
  EXPECT_EQ(c.log.level, LogLevel::warn);
}

TEST(ConfigOverride, ReplacesAValueFromTheFile) {
  const RunConfig c = parse(std::string(kMinimalConfig) + "pipeline: {keyframe_queue: 3}\n",
                            {"pipeline.keyframe_queue=5", "output.dir=runs/other"});
  EXPECT_EQ(c.pipeline.keyframe_queue, 5u);
  EXPECT_EQ(c.output.dir, "runs/other");
}

TEST(ConfigOverride, LaterOverridesWin) {
  const RunConfig c = parse(kMinimalConfig, {"pipeline.seed=1", "pipeline.seed=2"});
  EXPECT_EQ(c.pipeline.seed, 2u);
}

TEST(ConfigOverride, SetsNestedKeysAndCreatesSections) {
  const RunConfig c =
      parse(kMinimalConfig, {"dataset.synthetic.frames=12", "frontend.params.keyframe_every=5"});
  EXPECT_EQ(c.dataset.synthetic.frames, 12u);
  ASSERT_EQ(c.frontend.params.size(), 1u);
  EXPECT_EQ(c.frontend.params[0].first, "keyframe_every");
  EXPECT_EQ(c.frontend.params[0].second, RawParam::scalar("5"));
  EXPECT_EQ(c.frontend.params[0].second.line, 0);
  EXPECT_EQ(c.frontend.params[0].second.override_text, "frontend.params.keyframe_every=5");
}

TEST(ConfigOverride, ValueIsYamlSoListsAndMapsWork) {
  const RunConfig c =
      parse(kMinimalConfig, {"frontend.params.weights=[1, 2.5]",
                             "dataset.camera={width: 4, height: 3, fx: 2, fy: 2, cx: 1, cy: 1}",
                             "dataset.camera.distortion=[0.1,0,0,0,0]"});
  ASSERT_EQ(c.frontend.params.size(), 1u);
  EXPECT_EQ(c.frontend.params[0].second, RawParam::list({"1", "2.5"}));
  ASSERT_TRUE(c.dataset.camera.has_value());
  EXPECT_EQ(c.dataset.camera->width, 4);
  EXPECT_DOUBLE_EQ(c.dataset.camera->distortion[0], 0.1);
}

TEST(ConfigOverride, IndexesMapsWithDotsOrBrackets) {
  const RunConfig c = parse(
      kWithMaps, {"maps.0.params.voxel_size=0.05", "maps[1].params.lr=0.01", "maps[1].compute=gpu_cpu"});
  ASSERT_EQ(c.maps.size(), 2u);
  EXPECT_EQ(c.maps[0].params[0].second.text, "0.05");
  ASSERT_EQ(c.maps[1].params.size(), 1u);
  EXPECT_EQ(c.maps[1].params[0].first, "lr");
  EXPECT_EQ(c.maps[1].compute.plugin, "gpu_cpu");
}

TEST(ConfigOverride, IndexOneBeyondTheEndAddsAMap) {
  RunConfig c = parse(kWithMaps, {"maps.2.plugin=mesh_map"});
  ASSERT_EQ(c.maps.size(), 3u);
  EXPECT_EQ(c.maps[2].plugin, "mesh_map");
  c = parse(kMinimalConfig, {"maps=[{plugin: points_map}]"});
  ASSERT_EQ(c.maps.size(), 1u);
  EXPECT_EQ(c.maps[0].name, "points_map");
  c = parse(kMinimalConfig, {"maps.0.plugin=points_map"});  // no maps: key yet
  ASSERT_EQ(c.maps.size(), 1u);
}

TEST(ConfigOverride, NewKeysAreValidatedStrictly) {
  std::string e = config_error(kMinimalConfig, {"pipeline.mdoe=realtime"});
  EXPECT_EQ(e,
            "config 'x.yaml' (--set pipeline.mdoe=realtime): unknown key 'pipeline.mdoe' (did you mean "
            "'pipeline.mode'?)");
  e = config_error(kMinimalConfig, {"pipline.mode=realtime"});
  EXPECT_NE(e.find("(--set pipline.mode=realtime): unknown key 'pipline' (did you mean 'pipeline'?)"),
            std::string::npos)
      << e;
  e = config_error(kMinimalConfig, {"pipeline.keyframe_queue=abc"});
  EXPECT_EQ(
      e,
      "config 'x.yaml' (--set pipeline.keyframe_queue=abc): 'pipeline.keyframe_queue' must be an integer "
      ">= 1 (got 'abc')");
  e = config_error(kMinimalConfig, {"pipeline={mdoe: x}"});
  EXPECT_NE(e.find("(--set pipeline={mdoe: x}): unknown key 'pipeline.mdoe'"), std::string::npos) << e;
}

TEST(ConfigOverride, MalformedOverridesNameThemselves) {
  for (const char* bad : {"pipeline.mode", "=x", "pipeline..mode=x", ".mode=x", "mode.=x", "maps[0=x",
                          "maps[a].plugin=x", "maps]0[=x"}) {
    const std::string e = config_error(kMinimalConfig, {bad});
    EXPECT_NE(e.find("--set '" + std::string(bad) + "' is malformed"), std::string::npos) << e;
  }
  std::string e = config_error(kMinimalConfig, {"frontend.params.x=[1, 2"});
  EXPECT_NE(e.find("--set 'frontend.params.x=[1, 2': the value is not valid YAML"), std::string::npos) << e;
  e = config_error(kWithMaps, {"maps.5.plugin=x"});
  EXPECT_NE(e.find("'maps' has 2 entries; use an index from 0 to 2"), std::string::npos) << e;
  e = config_error(kWithMaps, {"maps.first.plugin=x"});
  EXPECT_NE(e.find("'maps' is a list, so the next part of the key must be an index"), std::string::npos) << e;
  e = config_error(kMinimalConfig, {"output.dir.sub=x"});
  EXPECT_NE(e.find("'output.dir' holds a single value, so it has no key 'sub'"), std::string::npos) << e;
}

TEST(ConfigOverride, OverridesApplyToAnEmptyFile) {
  const RunConfig c = parse("", {"dataset.format=synthetic", "frontend.plugin=f", "output.dir=o"});
  EXPECT_EQ(c.dataset.format, "synthetic");
  EXPECT_EQ(c.frontend.plugin, "f");
}

TEST(ConfigOverride, RelativeDatasetPathFromOverrideResolvesAgainstTheConfigFolder) {
  const RunConfig c = parse(kMinimalConfig, {"dataset.format=tum", "dataset.path=../tum/fr1"});
  EXPECT_EQ(c.dataset.path, "/data/tum/fr1");
}

TEST(ConfigOverride, EmptyValueIsReportedAsMissingValue) {
  const std::string e = config_error(kMinimalConfig, {"output.dir="});
  EXPECT_NE(e.find("(--set output.dir=): 'output.dir' has no value"), std::string::npos) << e;
}

}  // namespace
}  // namespace orbeez
