// Helpers shared by the config tests.
#pragma once

#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "orbeez/framework/config.h"

namespace orbeez::test {

// Seven lines, so a section appended to it starts on line 8.
inline constexpr const char* kMinimalConfig =
    "# minimal run config\n"
    "dataset:\n"
    "  format: synthetic\n"
    "frontend:\n"
    "  plugin: replay_frontend\n"
    "output:\n"
    "  dir: runs/demo\n";

// The message of the ConfigError that parsing `text` (as "x.yaml") throws, or a marker string
// that makes the caller's expectation fail when nothing is thrown.
inline std::string config_error(const std::string& text, const std::vector<std::string>& overrides = {}) {
  try {
    parse_config(text, "x.yaml", overrides, "/data/configs");
  } catch (const ConfigError& e) {
    return e.what();
  }
  ADD_FAILURE() << "expected a ConfigError for:\n" << text;
  return "<no error>";
}

}  // namespace orbeez::test
