// Every public SDK header must compile on its own (a plugin author includes just what they use).
// Each header has an include_<name>_test.cpp that includes it first in its own translation unit;
// this test fails when a header is added to the SDK without such a file.
#include <gtest/gtest.h>

#include <filesystem>
#include <string>
#include <vector>

namespace orbeez {
namespace {

namespace fs = std::filesystem;

TEST(HeaderSelfContained, EveryHeaderHasItsOwnTranslationUnit) {
  const fs::path headers = fs::path(ORBEEZ_SOURCE_DIR) / "sdk" / "include" / "orbeez" / "sdk";
  const fs::path tests = fs::path(ORBEEZ_SOURCE_DIR) / "tests" / "sdk";
  ASSERT_TRUE(fs::is_directory(headers)) << headers;
  std::vector<std::string> missing;
  int count = 0;
  for (const auto& entry : fs::directory_iterator(headers)) {
    if (entry.path().extension() != ".h") continue;
    ++count;
    const std::string stem = entry.path().stem().string();
    if (!fs::exists(tests / ("include_" + stem + "_test.cpp"))) missing.push_back(stem + ".h");
  }
  EXPECT_GE(count, 15);
  EXPECT_TRUE(missing.empty()) << "add tests/sdk/include_<name>_test.cpp for: "
                               << ::testing::PrintToString(missing);
}

}  // namespace
}  // namespace orbeez
