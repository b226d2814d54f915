// The plugin descriptor: a plain struct every plugin library exports (through ORBEEZ_PLUGIN in
// export.h) and the host reads before creating anything, to refuse libraries built against
// another SDK major version, another C++ standard library ABI or another Eigen alignment.
#pragma once

#include <cstddef>
#include <cstdint>

#include <Eigen/Core>

#include "orbeez/sdk/params.h"
#include "orbeez/sdk/plugin.h"
#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

// Identifies the C++ ABI the library was built with: standard library and its dual ABI. Objects
// (std::string, std::vector, Eigen types) only cross the boundary when these match.
#if defined(_LIBCPP_VERSION)
#define ORBEEZ_SDK_STDLIB "libc++"
#elif defined(__GLIBCXX__)
#if defined(_GLIBCXX_USE_CXX11_ABI) && _GLIBCXX_USE_CXX11_ABI
#define ORBEEZ_SDK_STDLIB "libstdc++/cxx11"
#else
#define ORBEEZ_SDK_STDLIB "libstdc++/old"
#endif
#else
#define ORBEEZ_SDK_STDLIB "unknown"
#endif

#if defined(__clang__)
#define ORBEEZ_SDK_COMPILER "clang " __clang_version__
#elif defined(__GNUC__)
#define ORBEEZ_SDK_COMPILER "gcc " __VERSION__
#else
#define ORBEEZ_SDK_COMPILER "unknown"
#endif

// Field order is frozen for the SDK major version: the host reads struct_size and sdk_major
// first, and only then the rest.
struct PluginDescriptor {
  std::uint32_t struct_size;       // sizeof(PluginDescriptor) in the plugin
  std::uint32_t sdk_major;         // ORBEEZ_SDK_VERSION_MAJOR the plugin was built with
  std::uint32_t sdk_minor;
  PluginKind kind;
  const char* name;                // registry name, [a-z0-9_]+, e.g. "nerf_map"
  const char* version;             // plugin's own version, e.g. "0.1.0"
  const char* description;         // one line for `orbeez plugins`
  const char* compiler;            // ORBEEZ_SDK_COMPILER (informational)
  const char* stdlib_abi;          // ORBEEZ_SDK_STDLIB (must match the host)
  std::uint32_t eigen_max_align_bytes;  // EIGEN_MAX_ALIGN_BYTES (must match the host)
  std::uint32_t cuda_runtime_version;   // CUDART_VERSION the plugin needs, 0 = none
  const ParamSpec* params;         // static array, valid while the library is loaded
  std::size_t param_count;
};

// The exported entry points (Boost.DLL aliases of these types).
using DescriptorFunction = const PluginDescriptor*();
using CreateFunction = Plugin*();        // nullptr on failure (never throws)
using DestroyFunction = void(Plugin*);   // deletes an object made by this library's create

ORBEEZ_SDK_NAMESPACE_END

// Alias names the host looks up.
#define ORBEEZ_SDK_DESCRIPTOR_SYMBOL "orbeez_plugin_descriptor_v1"
#define ORBEEZ_SDK_CREATE_SYMBOL "orbeez_plugin_create_v1"
#define ORBEEZ_SDK_DESTROY_SYMBOL "orbeez_plugin_destroy_v1"
