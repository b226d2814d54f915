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
//  - Calls on one instance never overlap, except Frontend::track with background_step
//    (frontend.h). Do not rely on which thread makes a call: start() runs on the host's main
//    thread, the work calls later on a worker, so per-thread state (a current CUDA device, a
//    thread-local RNG) is set up inside the call that needs it.
//  - References passed into a call (ParamSet, Frame, requests) are valid only during that call;
//    out-parameters arrive default-constructed and count only when the call returns ok.
// No exception leaves a plugin: ORBEEZ_PLUGIN wraps the class so that anything thrown by an
// entry point becomes a Status (see export.h).
#pragma once

#include <cstdint>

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
  // `host` outlives this object; `params` only lives during the call (copy what you keep).
  // Called once, on the host's main thread. A failure here aborts the run with its message, so
  // name the parameter and the fix.
  virtual Status configure(const ParamSet& params, HostContext& host) = 0;
  // Called once after a successful configure, before any work call (threads: see above).
  virtual Status start() { return Status::ok(); }
  // Joins the plugin's own threads and releases device resources; the object is destroyed right
  // after. No other call on this instance is in flight. Must tolerate a missing start().
  virtual Status stop() { return Status::ok(); }
};

ORBEEZ_SDK_NAMESPACE_END
