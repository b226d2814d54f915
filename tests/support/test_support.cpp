#include "test_support.h"

#include <unistd.h>

#include <sys/wait.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <mutex>
#include <string>
#include <vector>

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

namespace {
// Removes the folders tests made when the test process exits (set ORBEEZ_KEEP_TEST_FILES=1 to
// keep them for a look).
struct TempDirs {
  std::mutex mutex;
  std::vector<fs::path> paths;
  ~TempDirs() {
    if (const char* keep = std::getenv("ORBEEZ_KEEP_TEST_FILES"); keep && *keep && std::string(keep) != "0") return;
    std::error_code ec;
    for (const auto& p : paths) fs::remove_all(p, ec);
  }
};
TempDirs& temp_dirs() {
  static TempDirs dirs;
  return dirs;
}
}  // namespace

std::string make_temp_dir(const std::string& prefix) {
  static std::atomic<int> counter{0};
  const fs::path p = fs::temp_directory_path() /
                     ("orbeez-" + prefix + "-" + std::to_string(::getpid()) + "-" + std::to_string(counter++));
  fs::remove_all(p);
  fs::create_directories(p);
  {
    TempDirs& dirs = temp_dirs();
    std::lock_guard<std::mutex> lock(dirs.mutex);
    dirs.paths.push_back(p);
  }
  return p.string();
}

#ifdef ORBEEZ_CLI
int run_orbeez(const std::string& args, std::string* output) {
  const std::string cmd = std::string("ORBEEZ_PLUGIN_PATH=") + ORBEEZ_BUILD_PLUGIN_DIR + " " + ORBEEZ_CLI + " " +
                          args + " 2>&1";
  FILE* pipe = popen(cmd.c_str(), "r");
  std::string out;
  char buffer[4096];
  while (pipe && fgets(buffer, sizeof(buffer), pipe)) out += buffer;
  const int status = pipe ? pclose(pipe) : -1;
  if (output) *output = out;
  return status != -1 && WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}
#endif

}  // namespace orbeez::test
