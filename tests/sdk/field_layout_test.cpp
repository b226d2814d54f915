// field_layout() against numbers worked out independently: the instant-ngp configuration with
// 16 levels from N_min = 16 to N_max = 2048, T = 2^19, F = 2, and the two small MLPs.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <vector>

#include "orbeez/sdk/compute_backend.h"

namespace orbeez {
namespace {

sdk::FieldConfig paper_config() {
  sdk::FieldConfig config;  // defaults: L = 16, F = 2, T = 2^19, N_min = 16
  config.grid.per_level_scale = std::exp(std::log(2048.0 / 16.0) / 15.0);
  return config;
}

// floor(16 * 2^(7 l / 15)), evaluated with 50-digit decimal arithmetic outside this code base.
// The last level is exactly 2048 in exact arithmetic, though pow() in double lands just below.
const std::vector<std::uint32_t> kResolutions = {16,  22,  30,  42,  58,  80,   111,  153,
                                                 212, 294, 406, 561, 776, 1072, 1482, 2048};

TEST(FieldLayout, LevelResolutionsGrowGeometricallyToNMax) {
  const sdk::FieldConfig config = paper_config();
  ASSERT_EQ(config.grid.levels, 16);
  for (int l = 0; l < 16; ++l) EXPECT_EQ(sdk::hash_level_resolution(config.grid, l), kResolutions[l]) << l;
}

TEST(FieldLayout, CoarseLevelsAreDenseFineLevelsHashed) {
  // A level is dense while its (R+1)^3 vertices fit T = 524288 rows: 80^3 = 512000 fits,
  // 81^3 = 531441 does not, so levels with R <= 79 (levels 0..4) are dense.
  const sdk::FieldConfig config = paper_config();
  const std::uint64_t table = 1ull << 19;
  for (int l = 0; l < 16; ++l) {
    const std::uint64_t v = kResolutions[l] + 1ull;
    const std::uint64_t rows = sdk::hash_level_rows(config.grid, l);
    if (l <= 4) {
      EXPECT_LT(v * v * v, table) << l;
      EXPECT_EQ(rows, (v * v * v + 7) / 8 * 8) << "dense level " << l;
      EXPECT_LT(rows, table);
    } else {
      EXPECT_GE(v * v * v, table) << l;
      EXPECT_EQ(rows, table) << "hashed level " << l;
    }
  }
}

TEST(FieldLayout, ParameterCountsAndOffsets) {
  const sdk::FieldConfig config = paper_config();
  const sdk::FieldLayout layout = sdk::field_layout(config);

  // Hash tables, counted by hand: dense levels (R+1)^3 rounded up to 8 rows, 11 hashed levels of
  // 2^19 rows, 2 features per row.
  //   17^3 = 4913 -> 4920, 23^3 = 12167 -> 12168, 31^3 = 29791 -> 29792,
  //   43^3 = 79507 -> 79512, 59^3 = 205379 -> 205384
  const std::uint64_t dense_rows = 4920 + 12168 + 29792 + 79512 + 205384;  // 331776
  const std::uint64_t hash_count = 2 * (dense_rows + 11 * 524288ull);
  EXPECT_EQ(hash_count, 12197888u);
  EXPECT_EQ(layout.hash_count, hash_count);

  ASSERT_EQ(layout.level_offset.size(), 16u);
  std::uint64_t expected_offset = 0;
  for (int l = 0; l < 16; ++l) {
    EXPECT_EQ(layout.level_offset[l], expected_offset) << l;
    // Every level starts on an 8-row boundary (rows are F = 2 floats).
    EXPECT_EQ(layout.level_offset[l] % (8 * 2), 0u) << l;
    expected_offset += 2 * sdk::hash_level_rows(config.grid, l);
  }

  EXPECT_EQ(layout.encoding_width, 32);
  EXPECT_EQ(layout.color_input_width, 16 + 16);
  // Density net 32 -> 64 -> 16, colour net 32 -> 64 -> 64 -> 3, no biases.
  const std::uint64_t mlp = 64 * 32 + 16 * 64 + 64 * 32 + 64 * 64 + 3 * 64;
  EXPECT_EQ(mlp, 9408u);
  EXPECT_EQ(layout.mlp_count, mlp);
  EXPECT_EQ(layout.density_w0, hash_count);
  EXPECT_EQ(layout.density_w1, hash_count + 64 * 32);
  ASSERT_EQ(layout.color_w.size(), 3u);
  EXPECT_EQ(layout.color_w[0], hash_count + 64 * 32 + 16 * 64);
  EXPECT_EQ(layout.color_w[1], layout.color_w[0] + 64 * 32);
  EXPECT_EQ(layout.color_w[2], layout.color_w[1] + 64 * 64);
  EXPECT_EQ(layout.total, hash_count + mlp);
}

TEST(FieldLayout, SmallestTableKeepsOnlyTheFirstTwoLevelsDense) {
  // T = 2^14 = 16384: 17^3 = 4913 and 23^3 = 12167 fit, 31^3 = 29791 does not.
  sdk::FieldConfig config = paper_config();
  config.grid.log2_table_size = 14;
  const sdk::FieldLayout layout = sdk::field_layout(config);
  EXPECT_EQ(layout.hash_count, 2u * (4920u + 12168u + 14u * 16384u));
}

}  // namespace
}  // namespace orbeez
