// A minimal sdk::HostContext for tests that drive plugins directly.
#pragma once

#include <mutex>
#include <string>
#include <vector>

#include "orbeez/sdk/host_context.h"

namespace orbeez::test {

class TestHost final : public sdk::HostContext {
 public:
  explicit TestHost(std::string dir = "/tmp") : dir_(std::move(dir)) {}
  void log(sdk::LogLevel level, const std::string& message) noexcept override {
    std::lock_guard<std::mutex> lock(mutex_);
    lines.push_back(message);
  }
  bool log_enabled(sdk::LogLevel) const noexcept override { return true; }
  int thread_budget() const noexcept override { return 2; }
  std::string output_dir() const override { return dir_; }
  std::uint64_t seed() const noexcept override { return 1; }
  sdk::ComputeBackend* compute_backend() noexcept override { return compute; }
  sdk::Status render_map(const std::string& name, const sdk::RenderRequest&, sdk::RenderResult&) override {
    return sdk::Status::not_found(name);
  }
  bool stop_requested() const noexcept override { return false; }

  std::vector<std::string> lines;
  sdk::ComputeBackend* compute = nullptr;  // what compute_backend() offers (not owned)

 private:
  std::mutex mutex_;
  std::string dir_;
};

}  // namespace orbeez::test
