// The value-type rules every backend applies (compute_checks.h): the SDK's defaults are valid,
// each rule rejects exactly the values on its wrong side (boundaries included), and the message
// names the field to fix.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>

#include "orbeez/sdk/compute_checks.h"

namespace orbeez {
namespace {

using namespace sdk;

bool names(const std::string& problem, const std::string& field) {
  return !problem.empty() && problem.find(field) != std::string::npos;
}

TEST(ComputeChecks, DefaultsAreValid) {
  EXPECT_EQ(field_config_problem(FieldConfig{}), "");
  EXPECT_EQ(occupancy_grid_problem(OccupancyGrid{}), "");
  EXPECT_EQ(march_config_problem(MarchConfig{}), "");
  EXPECT_EQ(composite_config_problem(CompositeConfig{}), "");
  EXPECT_EQ(render_config_problem(RenderConfig{}), "");
  EXPECT_EQ(loss_config_problem(LossConfig{}), "");
  EXPECT_EQ(adam_problem(AdamConfig{}, 1), "");
  EXPECT_EQ(occupancy_update_problem(OccupancyUpdateConfig{}), "");
}

TEST(ComputeChecks, FieldConfigRules) {
  FieldConfig c;
  c.grid.levels = 0;
  EXPECT_TRUE(names(field_config_problem(c), "grid.levels"));
  c = FieldConfig{};
  c.grid.features_per_level = 3;
  EXPECT_TRUE(names(field_config_problem(c), "features_per_level"));
  c = FieldConfig{};
  c.grid.log2_table_size = 13;
  EXPECT_TRUE(names(field_config_problem(c), "log2_table_size"));
  c.grid.log2_table_size = 24;
  EXPECT_EQ(field_config_problem(c), "");
  c = FieldConfig{};
  c.density_hidden = 48 + 8;  // not a multiple of 16
  EXPECT_TRUE(names(field_config_problem(c), "density_hidden"));
  c = FieldConfig{};
  c.geo_features = 15;  // 15 + 16 SH coefficients = 31
  EXPECT_TRUE(names(field_config_problem(c), "geo_features + sh_degree^2"));
  c = FieldConfig{};
  c.sh_degree = 5;
  EXPECT_TRUE(names(field_config_problem(c), "sh_degree"));
  // 16 levels growing by 4x from 16 cells: the finest level would have 16 * 4^15 cells.
  c = FieldConfig{};
  c.grid.per_level_scale = 4.0;
  EXPECT_TRUE(names(field_config_problem(c), "finest level"));
  // Several problems are reported together, without a trailing separator.
  c = FieldConfig{};
  c.color_hidden = 0;
  c.color_hidden_layers = 9;
  const std::string both = field_config_problem(c);
  EXPECT_TRUE(names(both, "color_hidden ") && names(both, "color_hidden_layers")) << both;
  EXPECT_NE(both.substr(both.size() - 1), " ");
}

TEST(ComputeChecks, OccupancyGridRules) {
  OccupancyGrid g;
  g.resolution = 127;
  EXPECT_TRUE(names(occupancy_grid_problem(g), "even resolution"));
  g.resolution = 6;
  EXPECT_FALSE(occupancy_grid_problem(g).empty());
  g.resolution = 8;
  g.cascades = 16;
  EXPECT_EQ(occupancy_grid_problem(g), "");
  g.cascades = 17;
  EXPECT_FALSE(occupancy_grid_problem(g).empty());
  g.cascades = 0;
  EXPECT_FALSE(occupancy_grid_problem(g).empty());
  // 1024^3 x 4 cascades = 2^32 cells: indices 0..2^32-1 fit u32; 8 cascades do not.
  g.resolution = 1024;
  g.cascades = 4;
  EXPECT_EQ(occupancy_grid_problem(g), "");
  EXPECT_EQ(occupancy_cells(g), 1ull << 32);
  g.cascades = 8;
  EXPECT_FALSE(occupancy_grid_problem(g).empty());
  g.resolution = -2;
  EXPECT_EQ(occupancy_cells(g), 0u);
}

TEST(ComputeChecks, RayFrameRules) {
  RayFrame f{};
  f.width = 320;
  f.height = 240;
  f.fx = f.fy = 290.0f;
  f.cx = 160.0f;
  f.cy = 120.0f;
  EXPECT_EQ(ray_frame_problem(f), "");
  RayFrame bad = f;
  bad.fx = std::numeric_limits<float>::quiet_NaN();
  EXPECT_TRUE(names(ray_frame_problem(bad), "fx, fy > 0"));
  bad = f;
  bad.cy = std::numeric_limits<float>::infinity();
  EXPECT_FALSE(ray_frame_problem(bad).empty());
  bad = f;
  bad.height = 0;
  EXPECT_FALSE(ray_frame_problem(bad).empty());
  bad = f;
  bad.width = bad.height = 70000;  // 4.9e9 pixels
  EXPECT_TRUE(names(ray_frame_problem(bad), "2^32"));
}

TEST(ComputeChecks, MarchAndRenderRules) {
  MarchConfig m;
  m.max_step = m.min_step;  // equal steps are fine (no growth)
  EXPECT_EQ(march_config_problem(m), "");
  m.max_step = m.min_step * 0.5f;
  EXPECT_FALSE(march_config_problem(m).empty());
  m = MarchConfig{};
  m.max_step = std::numeric_limits<float>::infinity();
  EXPECT_FALSE(march_config_problem(m).empty());
  m = MarchConfig{};
  m.t_far = m.t_near;
  EXPECT_FALSE(march_config_problem(m).empty());
  m = MarchConfig{};
  m.cone_angle = -1e-3f;
  EXPECT_FALSE(march_config_problem(m).empty());

  RenderConfig r;
  r.march.min_step = 0.0f;
  EXPECT_TRUE(names(render_config_problem(r), "RenderConfig.march"));
  r = RenderConfig{};
  r.min_steps_per_round = 4;
  r.max_steps_per_round = 3;
  EXPECT_TRUE(names(render_config_problem(r), "min_steps_per_round"));
  r = RenderConfig{};
  r.round_samples = 0;
  EXPECT_FALSE(render_config_problem(r).empty());
  r = RenderConfig{};
  r.composite.min_transmittance = 1.0f;
  EXPECT_TRUE(names(render_config_problem(r), "RenderConfig.composite.min_transmittance"));
  r.composite.min_transmittance = 0.0f;  // never terminate early: allowed
  EXPECT_EQ(render_config_problem(r), "");
}

TEST(ComputeChecks, LossAdamAndUpdateRules) {
  LossConfig l;
  l.kind = LossKind::huber;
  l.huber_delta = 0.0f;
  EXPECT_TRUE(names(loss_config_problem(l), "huber_delta"));
  l.kind = LossKind::l2;  // delta is ignored for L2
  EXPECT_EQ(loss_config_problem(l), "");
  l.kind = static_cast<LossKind>(7);
  EXPECT_TRUE(names(loss_config_problem(l), "LossKind"));

  AdamConfig a;
  EXPECT_TRUE(names(adam_problem(a, 0), "1-based"));
  a.beta2 = 1.0f;
  EXPECT_FALSE(adam_problem(a, 1).empty());
  a = AdamConfig{};
  a.learning_rate = -1e-3f;
  EXPECT_FALSE(adam_problem(a, 1).empty());

  OccupancyUpdateConfig u;
  u.decay = 1.0f;  // no decay: allowed
  EXPECT_EQ(occupancy_update_problem(u), "");
  u.decay = 1.01f;
  EXPECT_FALSE(occupancy_update_problem(u).empty());
  u = OccupancyUpdateConfig{};
  u.min_step = 0.0f;
  EXPECT_FALSE(occupancy_update_problem(u).empty());
}

}  // namespace
}  // namespace orbeez
