// Helpers shared by the test executables.
#pragma once

#include <string>

namespace orbeez::test {

// ORBEEZ_DATA_DIR if set, else the project's ../shared/data.
std::string data_dir();
// data_dir()/name if it exists, else "" (callers GTEST_SKIP with skip_message(name)).
std::string dataset_path(const std::string& name);
std::string skip_message(const std::string& name);
// A fresh empty folder under the system temp dir, unique per call.
std::string make_temp_dir(const std::string& prefix);

}  // namespace orbeez::test

// Skips the current test with a clear message when a real dataset is absent.
#define ORBEEZ_REQUIRE_DATASET(var, name)                      \
  const std::string var = ::orbeez::test::dataset_path(name);  \
  if (var.empty()) GTEST_SKIP() << ::orbeez::test::skip_message(name)
