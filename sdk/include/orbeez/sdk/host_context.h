// What the host offers a plugin. Implemented by the host; a plugin receives a reference in
// configure() and may keep it: the host guarantees the HostContext outlives the plugin instance.
// Every member may be called from any of the plugin's threads (the host synchronises them),
// except render_map as documented.
#pragma once

#include <cstdint>
#include <sstream>
#include <string>

#include "orbeez/sdk/data.h"
#include "orbeez/sdk/status.h"
#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

class ComputeBackend;

enum class LogLevel : int { trace = 0, debug = 1, info = 2, warn = 3, error = 4 };

class HostContext {
 public:
  virtual ~HostContext() = default;

  // Logs one line under the plugin's name. Thread-safe; cheap to call when the level is
  // disabled (check log_enabled first for expensive messages). Plugins never use spdlog's
  // default logger or print to stdout.
  virtual void log(LogLevel level, const std::string& message) noexcept = 0;
  virtual bool log_enabled(LogLevel level) const noexcept = 0;

  // Number of threads this plugin may keep busy (>= 1). The host divides the machine between
  // tracking, the front end's mapping thread and the maps' workers; plugins size their own
  // thread pools from this and never create more.
  virtual int thread_budget() const noexcept = 0;

  // Folder this plugin may write into (exists, writable, unique to this instance); absolute.
  virtual std::string output_dir() const = 0;

  // Seed for every random choice of the plugin (a run is deterministic for a seed and thread
  // count in sequential mode; see deterministic()).
  virtual std::uint64_t seed() const noexcept = 0;

  // The compute backend configured for this map (`maps[i].compute`), or nullptr when none was
  // configured or this plugin is not a map. Owned by the host; valid until the plugin is
  // destroyed. Calls into it follow ComputeBackend's threading contract.
  virtual ComputeBackend* compute_backend() noexcept = 0;

  // Renders another map of the same run, named by its config name (`maps[i].name`), e.g. a
  // TSDF map integrating depth rendered by the NeRF in monocular runs. Blocks until the other
  // map's worker has rendered; must not be called from inside that map's own calls.
  // Returns not_found for an unknown name. Maps must not render each other in a cycle (A
  // rendering B while B renders A deadlocks); a map may render itself.
  virtual Status render_map(const std::string& map_name, const RenderRequest& request, RenderResult& result) = 0;

  // True once the host asked the run to stop (an error elsewhere in the run): long loops inside a
  // plugin call should return early (with Status::cancelled or a partial result).
  virtual bool stop_requested() const noexcept = 0;

  // SDK 1.2. True in `pipeline.mode: sequential`, where a run must be reproducible for a seed and
  // thread count (DESIGN.md "Threads"): the plugin then bounds its work by counts (iterations,
  // steps) and never by wall-clock time, since time caps cut solves at load-dependent points.
  // False in realtime mode, where wall-clock caps keep threads responsive. The default answers
  // false, for hosts written before 1.2; a plugin built against 1.2 is refused by older hosts, so
  // it may always call this.
  virtual bool deterministic() const noexcept { return false; }
};

// printf-free helpers for plugins: ORBEEZ_LOG(host, info, "loaded " << n << " keyframes")
#define ORBEEZ_LOG(host, level, stream_expr)                                       \
  do {                                                                             \
    if ((host).log_enabled(::orbeez::sdk::LogLevel::level)) {                      \
      std::ostringstream orbeez_log_stream_;                                       \
      orbeez_log_stream_ << stream_expr;                                           \
      (host).log(::orbeez::sdk::LogLevel::level, orbeez_log_stream_.str());        \
    }                                                                              \
  } while (false)

ORBEEZ_SDK_NAMESPACE_END
