#include "test_support.h"

#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <filesystem>

namespace orbeez::test {
namespace fs = std::filesystem;

std::string data_dir() {
  if (const char* env = std::getenv("ORBEEZ_DATA_DIR"); env && *env) return env;
  return ORBEEZ_DEFAULT_DATA_DIR;
}

std::string dataset_path(const std::string& name) {
  const fs::path p = fs::path(data_dir()) / name;
  return fs::exists(p) ? p.string() : std::string();
}

std::string skip_message(const std::string& name) {
  return "dataset '" + name + "' not found under '" + data_dir() +
         "'; set ORBEEZ_DATA_DIR to the folder holding the shared datasets to run this test";
}

std::string make_temp_dir(const std::string& prefix) {
  static std::atomic<int> counter{0};
  const fs::path p = fs::temp_directory_path() /
                     ("orbeez-" + prefix + "-" + std::to_string(::getpid()) + "-" + std::to_string(counter++));
  fs::remove_all(p);
  fs::create_directories(p);
  return p.string();
}

}  // namespace orbeez::test
