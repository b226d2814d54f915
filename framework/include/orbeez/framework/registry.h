// Plugin registry: finds plugin libraries (orbeez_<name>.so) on a search path, reads and checks
// their descriptors, and creates instances whose deleter keeps the library loaded while the
// instance lives (boost::dll::shared_library held by the deleter), so no library is unloaded
// under a live object and every object is destroyed by the library that made it.
#pragma once

#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "orbeez/sdk/compute_backend.h"
#include "orbeez/sdk/descriptor.h"
#include "orbeez/sdk/frontend.h"
#include "orbeez/sdk/map.h"

namespace boost::dll {
class shared_library;
}

namespace orbeez {

struct RegistryError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Owned copy of a ParamSpec (the plugin's strings die with the library).
struct ParamInfo {
  std::string name;
  sdk::ParamType type = sdk::ParamType::string;
  std::string default_value;
  std::string doc;
  double min = 1.0, max = 0.0;
  std::string choices;
  sdk::ParamSpec spec() const;  // view valid while this ParamInfo lives
};

struct PluginInfo {
  std::string name;
  sdk::PluginKind kind = sdk::PluginKind::map;
  std::string version;
  std::string description;
  std::string path;      // absolute path of the library
  std::string compiler;
  std::string stdlib_abi;
  std::uint32_t sdk_major = 0, sdk_minor = 0;
  std::uint32_t eigen_max_align_bytes = 0;
  std::uint32_t cuda_runtime_version = 0;
  std::vector<ParamInfo> params;
  std::vector<sdk::ParamSpec> param_specs() const;  // views into `params`
};

// A library that was found but not accepted, with the one-line reason.
struct RejectedPlugin {
  std::string path;
  std::string reason;
};

class PluginDeleter {
 public:
  PluginDeleter() = default;
  PluginDeleter(std::shared_ptr<boost::dll::shared_library> library, sdk::DestroyFunction* destroy)
      : library_(std::move(library)), destroy_(destroy) {}
  // Destroys the object in its own library, then lets go of the library (which unloads once
  // no other object or registry holds it).
  void operator()(sdk::Plugin* plugin) const noexcept;
  // Shares ownership of the library (keeps it loaded while the returned pointer lives), e.g.
  // for objects a plugin hands out whose deleter is the plugin's code (keyframes made with
  // make_shared inside a front end).
  std::shared_ptr<const void> library_guard() const { return library_; }

 private:
  // mutable: unique_ptr::reset keeps the deleter alive, but the library must be released as
  // soon as the object is gone.
  mutable std::shared_ptr<boost::dll::shared_library> library_;
  sdk::DestroyFunction* destroy_ = nullptr;
};

template <typename T>
using PluginPtr = std::unique_ptr<T, PluginDeleter>;

// Re-owns a shared object a plugin created (its control block, and so its deleter, is plugin
// code) by a host-side holder that also keeps the plugin's library loaded until the last copy is
// gone. The host applies it to every keyframe before maps see it: maps may outlive the front end.
template <typename T>
std::shared_ptr<T> share_with_library(std::shared_ptr<T> object, std::shared_ptr<const void> library) {
  struct Holder {
    std::shared_ptr<const void> library;  // declared first, so released after the object
    std::shared_ptr<T> object;
  };
  auto holder = std::make_shared<Holder>(Holder{std::move(library), std::move(object)});
  return std::shared_ptr<T>(holder, holder->object.get());
}

// Checks a descriptor against this host; returns "" when compatible, else the reason naming
// both sides ("built for SDK 2.0, this host is SDK 1.0; rebuild it against orbeez_sdk 1").
std::string check_descriptor(const sdk::PluginDescriptor& descriptor);
// The same with the installed driver's CUDA version given (cuDriverGetVersion's encoding, 0 = no
// driver): a plugin that carries a CUDA runtime (descriptor.cuda_runtime_version > 0) is refused
// when the driver's CUDA major is older than the runtime's (minor versions are compatible). With
// no driver it is accepted; its configure reports the missing device, and compute.fallback applies.
std::string check_descriptor(const sdk::PluginDescriptor& descriptor, int driver_cuda_version);
// "13.0" for a CUDA version in CUDART_VERSION / cuDriverGetVersion's encoding (13000).
std::string cuda_version_text(int version);
// The installed NVIDIA driver's CUDA version (libcuda's cuDriverGetVersion, loaded with dlopen,
// so the host needs no CUDA), 0 when there is no driver. Queried once.
int cuda_driver_version();

class Registry {
 public:
  // Search order: ORBEEZ_PLUGIN_PATH (':'-separated), the build tree's plugin folder (only for
  // executables inside that build tree), ../lib/orbeez/plugins from the executable, and the
  // configured install prefix's lib/orbeez/plugins.
  static std::vector<std::string> default_search_paths();

  explicit Registry(std::vector<std::string> search_paths = default_search_paths());
  ~Registry();
  Registry(const Registry&) = delete;
  Registry& operator=(const Registry&) = delete;

  const std::vector<std::string>& search_paths() const { return search_paths_; }
  const std::vector<PluginInfo>& plugins() const { return plugins_; }
  const std::vector<RejectedPlugin>& rejected() const { return rejected_; }
  // nullptr when unknown.
  const PluginInfo* find(const std::string& name) const;

  // The plugin `name` of `kind`, or RegistryError as create_* would throw it (nothing is created).
  const PluginInfo& require(const std::string& name, sdk::PluginKind kind) const;

  // Create instances. Throw RegistryError with one line for an unknown name (with the nearest
  // name and the list of available plugins of that kind), a plugin of another kind, a rejected
  // library (its reason) or a create function that failed.
  PluginPtr<sdk::Frontend> create_frontend(const std::string& name) const;
  PluginPtr<sdk::Map> create_map(const std::string& name) const;
  PluginPtr<sdk::ComputeBackend> create_compute(const std::string& name) const;

 private:
  struct Entry;
  void scan();
  void load_library(const std::string& path);
  sdk::Plugin* create_raw(const std::string& name, sdk::PluginKind kind, PluginDeleter& deleter) const;

  std::vector<std::string> search_paths_;
  std::vector<PluginInfo> plugins_;
  std::vector<std::unique_ptr<Entry>> entries_;  // parallel to plugins_
  std::vector<RejectedPlugin> rejected_;
};

}  // namespace orbeez
