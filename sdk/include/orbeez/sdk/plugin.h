// The plugin base class and its lifecycle. Every plugin is one of three kinds (front end, map,
// compute backend) and derives from the matching interface in frontend.h, map.h or
// compute_backend.h, which all derive from Plugin.
//
// Lifecycle, driven by the host:  create -> configure -> start -> ...work... -> stop -> destroy.
//  - configure() is called exactly once, before anything else; the ParamSet has been validated
//    against the plugin's ParamSpecs (every declared parameter present, typed, in range).
//  - start()/stop() bracket the work; stop() is called even after a failed call in between,
//    and may be called without start() when configure() failed.
//  - destroy (the host's deleter) happens in the library that created the object.
// No exception leaves a plugin: ORBEEZ_PLUGIN wraps the class so that anything thrown by an
// entry point becomes a Status (see export.h).
#pragma once

#include "orbeez/sdk/host_context.h"
#include "orbeez/sdk/params.h"
#include "orbeez/sdk/status.h"
#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

enum class PluginKind : std::uint32_t { frontend = 1, map = 2, compute = 3 };

inline const char* to_string(PluginKind kind) noexcept {
  switch (kind) {
    case PluginKind::frontend: return "frontend";
    case PluginKind::map: return "map";
    case PluginKind::compute: return "compute";
  }
  return "unknown";
}

class Plugin {
 public:
  virtual ~Plugin() = default;
  // `host` outlives this object. Called once, on the host's main thread.
  virtual Status configure(const ParamSet& params, HostContext& host) = 0;
  // Called once after a successful configure, on the thread that will drive the plugin.
  virtual Status start() { return Status::ok(); }
  // Releases threads and device resources; the object is destroyed right after.
  virtual Status stop() { return Status::ok(); }
};

ORBEEZ_SDK_NAMESPACE_END
