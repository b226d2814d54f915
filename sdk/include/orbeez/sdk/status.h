// Status: how every fallible SDK call reports failure. No exception crosses the plugin
// boundary: a plugin's exceptions are turned into a Status by the wrappers that
// ORBEEZ_PLUGIN generates (see plugin.h), and host code never throws into a plugin.
#pragma once

#include <exception>
#include <new>
#include <string>
#include <utility>

#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

enum class StatusCode : int {
  ok = 0,
  invalid_argument = 1,     // the caller passed something malformed (bad parameter, bad size)
  not_found = 2,            // a named thing (file, plugin, keyframe id) does not exist
  failed_precondition = 3,  // called in the wrong lifecycle state (step before configure)
  unavailable = 4,          // a resource is missing at run time (no CUDA device, no depth)
  io_error = 5,             // reading or writing a file failed
  out_of_memory = 6,        // an allocation failed or a configured memory cap was reached
  internal = 7,             // a bug or an unexpected exception inside a component
  unimplemented = 8,        // an optional capability this component does not offer
  cancelled = 9,            // the host asked the component to stop
};

const char* to_string(StatusCode code) noexcept;

// A code plus one human-readable line. Messages name the problem and, where possible, the fix:
// "parameter 'voxel_size' must be > 0 (got -1); set maps[0].params.voxel_size". A value type
// that crosses the boundary by value (its std::string is why the descriptor checks the standard
// library ABI).
class [[nodiscard]] Status {
 public:
  Status() = default;  // ok
  Status(StatusCode code, std::string message) : code_(code), message_(std::move(message)) {}

  static Status ok() { return {}; }
  static Status invalid_argument(std::string m) { return {StatusCode::invalid_argument, std::move(m)}; }
  static Status not_found(std::string m) { return {StatusCode::not_found, std::move(m)}; }
  static Status failed_precondition(std::string m) {
    return {StatusCode::failed_precondition, std::move(m)};
  }
  static Status unavailable(std::string m) { return {StatusCode::unavailable, std::move(m)}; }
  static Status io_error(std::string m) { return {StatusCode::io_error, std::move(m)}; }
  static Status out_of_memory(std::string m) { return {StatusCode::out_of_memory, std::move(m)}; }
  static Status internal(std::string m) { return {StatusCode::internal, std::move(m)}; }
  static Status unimplemented(std::string m) { return {StatusCode::unimplemented, std::move(m)}; }
  static Status cancelled(std::string m) { return {StatusCode::cancelled, std::move(m)}; }

  bool is_ok() const noexcept { return code_ == StatusCode::ok; }
  StatusCode code() const noexcept { return code_; }
  const std::string& message() const noexcept { return message_; }
  // "invalid_argument: parameter 'x' ..." (just "ok" when ok).
  std::string to_string() const;

 private:
  StatusCode code_ = StatusCode::ok;
  std::string message_;
};

inline const char* to_string(StatusCode code) noexcept {
  switch (code) {
    case StatusCode::ok: return "ok";
    case StatusCode::invalid_argument: return "invalid_argument";
    case StatusCode::not_found: return "not_found";
    case StatusCode::failed_precondition: return "failed_precondition";
    case StatusCode::unavailable: return "unavailable";
    case StatusCode::io_error: return "io_error";
    case StatusCode::out_of_memory: return "out_of_memory";
    case StatusCode::internal: return "internal";
    case StatusCode::unimplemented: return "unimplemented";
    case StatusCode::cancelled: return "cancelled";
  }
  return "unknown";
}

inline std::string Status::to_string() const {
  if (is_ok()) return "ok";
  return std::string(sdk::to_string(code_)) + ": " + message_;
}

// Runs `body` (a callable returning Status) and turns any exception into a Status, so nothing
// thrown inside a component escapes it. `where` names the entry point for the message:
// std::bad_alloc -> out_of_memory, other std::exception -> internal "<where>: exception: <what>",
// anything else -> internal "<where>: unknown exception". A returned Status passes unchanged.
template <typename Body>
Status guard(const char* where, Body&& body) noexcept {
  try {
    return body();
  } catch (const std::bad_alloc&) {
    return Status::out_of_memory(std::string(where) + ": out of memory");
  } catch (const std::exception& e) {
    return Status::internal(std::string(where) + ": exception: " + e.what());
  } catch (...) {
    return Status::internal(std::string(where) + ": unknown exception");
  }
}

// Early return on failure inside functions that return Status.
#define ORBEEZ_RETURN_IF_ERROR(expr)                       \
  do {                                                     \
    ::orbeez::sdk::Status orbeez_status_ = (expr);         \
    if (!orbeez_status_.is_ok()) return orbeez_status_;    \
  } while (false)

// Wraps a block of statements that must `return` a Status: `ORBEEZ_GUARD("step", { ... });`
#define ORBEEZ_GUARD(where, ...) return ::orbeez::sdk::guard(where, [&]() -> ::orbeez::sdk::Status __VA_ARGS__)

ORBEEZ_SDK_NAMESPACE_END
