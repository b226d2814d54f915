// The host's implementation of sdk::HostContext, one per plugin instance.
#pragma once

#include <atomic>
#include <functional>
#include <string>

#include <spdlog/spdlog.h>

#include "orbeez/sdk/host_context.h"

namespace orbeez {

class HostContextImpl final : public sdk::HostContext {
 public:
  using RenderFunction =
      std::function<sdk::Status(const std::string&, const sdk::RenderRequest&, sdk::RenderResult&)>;

  // `deterministic`: the run is sequential (HostContext::deterministic()).
  HostContextImpl(std::string plugin_label, std::string output_dir, int thread_budget, std::uint64_t seed,
                  bool deterministic, const std::atomic<bool>* stop_flag)
      : label_(std::move(plugin_label)), output_dir_(std::move(output_dir)), threads_(thread_budget),
        seed_(seed), deterministic_(deterministic), stop_flag_(stop_flag) {}

  void set_compute_backend(sdk::ComputeBackend* backend) { backend_ = backend; }
  void set_render_function(RenderFunction render) { render_ = std::move(render); }

  void log(sdk::LogLevel level, const std::string& message) noexcept override {
    try {
      spdlog::log(to_spdlog(level), "[{}] {}", label_, message);
    } catch (...) {
      // Logging must never throw into a plugin.
    }
  }
  bool log_enabled(sdk::LogLevel level) const noexcept override {
    return spdlog::default_logger_raw()->should_log(to_spdlog(level));
  }
  int thread_budget() const noexcept override { return threads_; }
  std::string output_dir() const override { return output_dir_; }
  std::uint64_t seed() const noexcept override { return seed_; }
  sdk::ComputeBackend* compute_backend() noexcept override { return backend_; }
  sdk::Status render_map(const std::string& map_name, const sdk::RenderRequest& request,
                         sdk::RenderResult& result) override {
    if (!render_) return sdk::Status::not_found("no maps to render in this run");
    // Nothing thrown on the host side may reach the plugin that asked.
    return sdk::guard("render_map", [&] { return render_(map_name, request, result); });
  }
  bool stop_requested() const noexcept override { return stop_flag_ && stop_flag_->load(); }
  bool deterministic() const noexcept override { return deterministic_; }

 private:
  static spdlog::level::level_enum to_spdlog(sdk::LogLevel level) {
    switch (level) {
      case sdk::LogLevel::trace: return spdlog::level::trace;
      case sdk::LogLevel::debug: return spdlog::level::debug;
      case sdk::LogLevel::info: return spdlog::level::info;
      case sdk::LogLevel::warn: return spdlog::level::warn;
      case sdk::LogLevel::error: return spdlog::level::err;
    }
    return spdlog::level::info;
  }

  std::string label_;
  std::string output_dir_;
  int threads_;
  std::uint64_t seed_;
  bool deterministic_;
  const std::atomic<bool>* stop_flag_;
  sdk::ComputeBackend* backend_ = nullptr;
  RenderFunction render_;
};

}  // namespace orbeez
