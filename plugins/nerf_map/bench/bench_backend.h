// Shared by the nerf_map bench tools (nerf_depth_probe, nerf_pose_refinement, nerf_train_views):
// the gpu_cpu backend they drive the engine on, loaded from a plugin folder and configured with
// its own defaults, as the host would for a config that names it without params.
#pragma once

#include <cstdint>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include "orbeez/framework/registry.h"
#include "orbeez/sdk/orbeez_sdk.h"
#include "test_host.h"

namespace orbeez::nerf::bench {

// A ParamSpec default (text) as the typed value the plugin's ParamSet expects.
inline sdk::ParamValue default_value(sdk::ParamType type, const std::string& text) {
  switch (type) {
    case sdk::ParamType::boolean: return text == "true";
    case sdk::ParamType::integer: return static_cast<std::int64_t>(std::stoll(text));
    case sdk::ParamType::real: return std::stod(text);
    case sdk::ParamType::string: return text;
    case sdk::ParamType::real_list: return std::vector<double>{};
  }
  return text;
}

// "--name value" pairs from argv[first..] into `options`, which holds every accepted name with its
// default. An unknown name prints "<tool>: unknown option ..." and returns false.
inline bool parse_options(int argc, char** argv, int first, std::map<std::string, std::string>& options,
                          const char* tool) {
  for (int i = first; i + 1 < argc; i += 2) {
    if (!options.count(argv[i])) {
      std::fprintf(stderr, "%s: unknown option %s\n", tool, argv[i]);
      return false;
    }
    options[argv[i]] = argv[i + 1];
  }
  return true;
}

// gpu_cpu from `registry`, configured with its defaults and `threads`, started. On failure prints
// "<tool>: ..." to stderr and returns null. The backend talks to `host` (it must outlive it).
inline PluginPtr<sdk::ComputeBackend> start_cpu_backend(const Registry& registry, test::TestHost& host, int threads,
                                                        const std::string& plugin_dir, const char* tool) {
  const PluginInfo* info = registry.find("gpu_cpu");
  if (!info) {
    std::fprintf(stderr, "%s: gpu_cpu plugin not found in %s\n", tool, plugin_dir.c_str());
    return nullptr;
  }
  auto backend = registry.create_compute("gpu_cpu");
  sdk::ParamSet params;
  for (const auto& p : info->params) params.set(p.name, default_value(p.type, p.default_value));
  params.set("threads", std::int64_t{threads});
  sdk::Status s = backend->configure(params, host);
  if (!s.is_ok() || !(s = backend->start()).is_ok()) {
    std::fprintf(stderr, "%s: gpu_cpu: %s\n", tool, s.to_string().c_str());
    return nullptr;
  }
  return backend;
}

}  // namespace orbeez::nerf::bench
