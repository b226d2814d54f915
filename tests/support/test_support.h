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

#ifdef ORBEEZ_CLI
// Runs the built `orbeez` CLI with the build tree's plugins (ORBEEZ_PLUGIN_PATH), stdout and
// stderr captured together into *output when given; returns the exit code (-1 if it did not exit).
int run_orbeez(const std::string& args, std::string* output = nullptr);
#endif

}  // namespace orbeez::test

// Skips the current test with a clear message when a real dataset is absent.
#define ORBEEZ_REQUIRE_DATASET(var, name)                      \
  const std::string var = ::orbeez::test::dataset_path(name);  \
  if (var.empty()) GTEST_SKIP() << ::orbeez::test::skip_message(name)
