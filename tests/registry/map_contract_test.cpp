// The Map contract's "stepped or not" clause (map.h, step): a keyframe and a correction that no
// step() has seen yet already show in render, export_points and stats. A realtime run hands its
// last keyframes to the maps after their last step (RunPipeline.RealtimeRunUsesThreadsAndCompletes
// counted one keyframe short under load before points_map caught up). Checked on the maps that
// integrate depth in step(): the points_map example (the template third parties copy) and
// tsdf_map.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "orbeez/framework/config.h"
#include "orbeez/framework/registry.h"
#include "test_host.h"
#include "test_support.h"

namespace orbeez {
namespace {

sdk::Camera small_camera() {
  sdk::Camera camera;
  camera.width = 64;
  camera.height = 48;
  camera.fx = camera.fy = 50;
  camera.cx = 31.5;
  camera.cy = 23.5;
  return camera;
}

// A grey wall 1 m in front of the camera, filling the view.
sdk::KeyframePtr wall_keyframe(std::uint64_t id) {
  auto keyframe = std::make_shared<sdk::Keyframe>();
  keyframe->id = id;
  keyframe->camera = small_camera();
  keyframe->color = sdk::ColorImage(64, 48, 3, 128);
  keyframe->depth = sdk::DepthImage(64, 48, 1, 1.0f);
  return keyframe;
}

double median_valid_depth(const sdk::DepthImage& depth) {
  std::vector<float> values;
  for (int v = 0; v < depth.height(); ++v)
    for (int u = 0; u < depth.width(); ++u)
      if (depth.at(u, v) > 0) values.push_back(depth.at(u, v));
  if (values.empty()) return 0;
  std::nth_element(values.begin(), values.begin() + values.size() / 2, values.end());
  return values[values.size() / 2];
}

class UnsteppedInput : public ::testing::TestWithParam<const char*> {};

TEST_P(UnsteppedInput, ShowsInRenderExportAndStats) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  const PluginInfo* info = registry.find(GetParam());
  if (!info) GTEST_SKIP() << GetParam() << " is not built in " << ORBEEZ_BUILD_PLUGIN_DIR;
  auto map = registry.create_map(info->name);
  test::TestHost host(test::make_temp_dir("map-contract"));
  const auto specs = info->param_specs();
  ASSERT_TRUE(map->configure(validate_params(info->name, specs.data(), specs.size(), {}, "test"), host).is_ok());
  ASSERT_TRUE(map->start().is_ok());

  // Received, never stepped: the wall, then a correction that moves its keyframe 0.3 m back,
  // which puts the wall at world z 0.7 m.
  ASSERT_TRUE(map->add_keyframe(wall_keyframe(7)).is_ok());
  sdk::PoseCorrection correction;
  correction.keyframe_id = 7;
  correction.T_world_cam = sdk::SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(0, 0, -0.3));
  ASSERT_TRUE(map->apply_corrections({correction}).is_ok());

  sdk::MapStats stats;
  ASSERT_TRUE(map->stats(stats).is_ok());
  EXPECT_EQ(stats.keyframes, 1u);

  // From the uncorrected pose the wall now stands 0.7 m away (at 1.0 m, the correction was lost;
  // no depth at all, the keyframe was).
  sdk::RenderRequest request;
  request.camera = small_camera();
  sdk::RenderResult rendered;
  ASSERT_TRUE(map->render(request, rendered).is_ok());
  EXPECT_NEAR(median_valid_depth(rendered.depth), 0.7, 0.05);

  sdk::PointCloud cloud;
  ASSERT_TRUE(map->export_points(cloud).is_ok());
  ASSERT_FALSE(cloud.positions.empty());
  double z = 0;
  for (const auto& p : cloud.positions) z += p.z();
  EXPECT_NEAR(z / cloud.positions.size(), 0.7, 0.05);
  (void)map->stop();
}

INSTANTIATE_TEST_SUITE_P(DepthMaps, UnsteppedInput, ::testing::Values("points_map", "tsdf_map"));

}  // namespace
}  // namespace orbeez
