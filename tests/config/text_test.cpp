#include <gtest/gtest.h>

#include "orbeez/framework/text.h"

namespace orbeez {
namespace {

TEST(EditDistance, CountsInsertionsDeletionsAndSubstitutions) {
  EXPECT_EQ(edit_distance("", ""), 0u);
  EXPECT_EQ(edit_distance("abc", ""), 3u);
  EXPECT_EQ(edit_distance("", "abc"), 3u);
  EXPECT_EQ(edit_distance("kitten", "sitting"), 3u);
  EXPECT_EQ(edit_distance("pipline", "pipeline"), 1u);
  EXPECT_EQ(edit_distance("nerf_mapp", "nerf_map"), 1u);
  EXPECT_EQ(edit_distance("voxle_size", "voxel_size"), 2u);
  EXPECT_EQ(edit_distance("flaw", "lawn"), 2u);
  EXPECT_EQ(edit_distance("same", "same"), 0u);
}

TEST(EditDistance, IsSymmetric) {
  EXPECT_EQ(edit_distance("sequential", "realtime"), edit_distance("realtime", "sequential"));
}

TEST(NearestName, SuggestsTheClosestValidName) {
  const std::vector<std::string> plugins = {"points_map", "nerf_map", "replay_frontend"};
  EXPECT_EQ(nearest_name("nerf_mapp", plugins), "nerf_map");
  EXPECT_EQ(nearest_name("point_map", plugins), "points_map");
  EXPECT_EQ(nearest_name("nerf_map", plugins), "nerf_map");
}

TEST(NearestName, ReturnsEmptyWhenNothingIsClose) {
  EXPECT_EQ(nearest_name("completely_different", {"points_map", "nerf_map"}), "");
  EXPECT_EQ(nearest_name("abc", {}), "");
  // Short names allow a distance of 2 at most.
  EXPECT_EQ(nearest_name("xyz", {"abc"}), "");
  EXPECT_EQ(nearest_name("ab", {"xy"}), "xy");
}

TEST(NearestName, TiesGoToTheFirstCandidate) {
  EXPECT_EQ(nearest_name("cat", {"bat", "hat"}), "bat");
  EXPECT_EQ(nearest_name("cat", {"hat", "bat"}), "hat");
}

TEST(Join, SeparatesParts) {
  EXPECT_EQ(join({}, ", "), "");
  EXPECT_EQ(join({"a"}, ", "), "a");
  EXPECT_EQ(join({"a", "b", "c"}, ", "), "a, b, c");
  EXPECT_EQ(join({"x", "y"}, "|"), "x|y");
}

}  // namespace
}  // namespace orbeez
