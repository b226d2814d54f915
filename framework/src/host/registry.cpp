#include "orbeez/framework/registry.h"

#include <dlfcn.h>
#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <sstream>

#include <boost/dll/runtime_symbol_info.hpp>
#include <boost/dll/shared_library.hpp>
#include <spdlog/spdlog.h>

#include "orbeez/framework/text.h"

namespace orbeez {
namespace fs = std::filesystem;

struct Registry::Entry {
  std::shared_ptr<boost::dll::shared_library> library;
  sdk::CreateFunction* create = nullptr;
  sdk::DestroyFunction* destroy = nullptr;
};

sdk::ParamSpec ParamInfo::spec() const {
  return sdk::ParamSpec{name.c_str(), type, default_value.c_str(), doc.c_str(), min, max, choices.c_str()};
}

std::vector<sdk::ParamSpec> PluginInfo::param_specs() const {
  std::vector<sdk::ParamSpec> specs;
  for (const auto& p : params) specs.push_back(p.spec());
  return specs;
}

void PluginDeleter::operator()(sdk::Plugin* plugin) const noexcept {
  if (plugin && destroy_) destroy_(plugin);
  library_.reset();
}

int cuda_driver_version() {
  static const int version = [] {
    // RTLD_LOCAL: the driver library is asked one question and stays out of the symbol space.
    void* driver = ::dlopen("libcuda.so.1", RTLD_LAZY | RTLD_LOCAL);
    if (!driver) return 0;
    using GetVersion = int (*)(int*);  // CUresult cuDriverGetVersion(int*), CUDA_SUCCESS = 0
    const auto get = reinterpret_cast<GetVersion>(::dlsym(driver, "cuDriverGetVersion"));
    int v = 0;
    if (!get || get(&v) != 0) v = 0;
    // Not dlclose'd: a process that later runs CUDA keeps the driver loaded anyway.
    return v;
  }();
  return version;
}

std::string cuda_version_text(int version) {
  return std::to_string(version / 1000) + "." + std::to_string(version % 1000 / 10);
}

std::string check_descriptor(const sdk::PluginDescriptor& d) {
  // The driver is only asked about when a plugin carries a CUDA runtime.
  return check_descriptor(d, d.cuda_runtime_version > 0 ? cuda_driver_version() : 0);
}

std::string check_descriptor(const sdk::PluginDescriptor& d, int driver_cuda_version) {
  std::ostringstream why;
  if (d.sdk_major != ORBEEZ_SDK_VERSION_MAJOR) {
    why << "built for SDK " << d.sdk_major << "." << d.sdk_minor << ", but this host is SDK "
        << ORBEEZ_SDK_VERSION_MAJOR << "." << ORBEEZ_SDK_VERSION_MINOR
        << "; rebuild it against orbeez_sdk " << ORBEEZ_SDK_VERSION_MAJOR;
    return why.str();
  }
  if (d.struct_size < sdk::kPluginDescriptorSizeV1_0) {
    why << "descriptor is " << d.struct_size << " bytes, this host expects at least " << sdk::kPluginDescriptorSizeV1_0
        << "; rebuild it against the installed orbeez_sdk";
    return why.str();
  }
  if (d.sdk_minor > ORBEEZ_SDK_VERSION_MINOR) {
    why << "built for SDK " << d.sdk_major << "." << d.sdk_minor << ", newer than this host's SDK "
        << ORBEEZ_SDK_VERSION_MAJOR << "." << ORBEEZ_SDK_VERSION_MINOR << "; update Orbeez";
    return why.str();
  }
  if (std::string(d.stdlib_abi ? d.stdlib_abi : "") != ORBEEZ_SDK_STDLIB) {
    why << "built with C++ library ABI '" << (d.stdlib_abi ? d.stdlib_abi : "?") << "', but this host uses '"
        << ORBEEZ_SDK_STDLIB << "'; rebuild it with the same standard library";
    return why.str();
  }
  if (d.eigen_max_align_bytes != EIGEN_MAX_ALIGN_BYTES) {
    why << "built with EIGEN_MAX_ALIGN_BYTES=" << d.eigen_max_align_bytes << ", but this host uses "
        << EIGEN_MAX_ALIGN_BYTES << "; build it with orbeez_add_plugin and the host's -march flags";
    return why.str();
  }
  if (d.kind != sdk::PluginKind::frontend && d.kind != sdk::PluginKind::map && d.kind != sdk::PluginKind::compute) {
    why << "has unknown kind " << static_cast<std::uint32_t>(d.kind);
    return why.str();
  }
  if (d.cuda_runtime_version > 0 && driver_cuda_version > 0 &&
      driver_cuda_version / 1000 < static_cast<int>(d.cuda_runtime_version) / 1000) {
    why << "carries the CUDA " << cuda_version_text(static_cast<int>(d.cuda_runtime_version))
        << " runtime, but the NVIDIA driver supports CUDA " << cuda_version_text(driver_cuda_version)
        << "; update the driver to one for CUDA " << d.cuda_runtime_version / 1000
        << ", or use another backend (compute.fallback: gpu_cpu)";
    return why.str();
  }
  if (!d.name || !*d.name) return "has an empty name";
  for (const char* c = d.name; *c; ++c) {
    if (!((*c >= 'a' && *c <= 'z') || (*c >= '0' && *c <= '9') || *c == '_')) {
      return "has the name '" + std::string(d.name) + "'; plugin names use only a-z, 0-9 and _";
    }
  }
  return {};
}

namespace {

// Plugin folder relative to the install prefix. Must equal ORBEEZ_INSTALL_PLUGIN_DIR (top-level
// CMakeLists.txt) and orbeez_add_plugin's default destination, which install there.
constexpr const char* kInstallPluginSubdir = "lib/orbeez/plugins";

// True when `path` (absolute, canonical) lies inside folder `root`.
bool is_within(const fs::path& path, const fs::path& root) {
  std::error_code ec;
  const fs::path r = fs::weakly_canonical(root, ec);
  if (ec || r.empty()) return false;
  auto p = path.begin();
  for (auto it = r.begin(); it != r.end(); ++it, ++p)
    if (p == path.end() || *p != *it) return false;
  return true;
}

}  // namespace

std::vector<std::string> Registry::default_search_paths() {
  std::vector<std::string> paths;
  if (const char* env = std::getenv("ORBEEZ_PLUGIN_PATH"); env && *env) {
    std::stringstream ss(env);
    std::string item;
    while (std::getline(ss, item, ':'))
      if (!item.empty()) paths.push_back(item);
  }
  std::error_code ec;
  const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
  // The build tree's plugins only for executables of that build tree: an installed orbeez must
  // find its own plugins, not whatever the tree it was built from holds now.
  if (ec || is_within(exe, fs::path(ORBEEZ_BUILD_PLUGIN_DIR).parent_path()))
    paths.push_back(ORBEEZ_BUILD_PLUGIN_DIR);
  // Next to the executable before the configured prefix: the same folder in a normal install,
  // and the right one for an install relocated with `cmake --install --prefix`.
  if (!ec) paths.push_back((exe.parent_path().parent_path() / kInstallPluginSubdir).string());
  paths.push_back(ORBEEZ_INSTALL_PLUGIN_DIR);
  return paths;
}

Registry::Registry(std::vector<std::string> search_paths) : search_paths_(std::move(search_paths)) { scan(); }

Registry::~Registry() = default;

void Registry::scan() {
  std::vector<std::string> seen_dirs;
  for (const auto& dir : search_paths_) {
    std::error_code ec;
    const fs::path canonical = fs::weakly_canonical(dir, ec);
    if (ec || !fs::is_directory(canonical, ec)) continue;
    if (std::find(seen_dirs.begin(), seen_dirs.end(), canonical.string()) != seen_dirs.end()) continue;
    seen_dirs.push_back(canonical.string());
    std::vector<std::string> files;
    for (const auto& entry : fs::directory_iterator(canonical, ec)) {
      const std::string file = entry.path().filename().string();
      if (entry.is_regular_file() && file.rfind("orbeez_", 0) == 0 && entry.path().extension() == ".so") {
        files.push_back(entry.path().string());
      }
    }
    std::sort(files.begin(), files.end());  // deterministic order
    for (const auto& f : files) load_library(f);
  }
}

void Registry::load_library(const std::string& path) {
  auto library = std::make_shared<boost::dll::shared_library>();
  boost::dll::fs::error_code ec;
  // rtld_now: a plugin with an unresolved symbol (a missing or wrong dependency) is refused here
  // with the loader's message, not at its first call.
  library->load(path, ec, boost::dll::load_mode::rtld_now | boost::dll::load_mode::rtld_local);
  if (ec) {
    const char* err = dlerror();
    rejected_.push_back({path, std::string("cannot be loaded: ") + (err ? err : ec.message())});
    return;
  }
  if (!library->has(ORBEEZ_SDK_DESCRIPTOR_SYMBOL) || !library->has(ORBEEZ_SDK_CREATE_SYMBOL) ||
      !library->has(ORBEEZ_SDK_DESTROY_SYMBOL)) {
    rejected_.push_back({path, "is not an Orbeez SDK 1 plugin (no ORBEEZ_PLUGIN export); rebuild it with "
                               "orbeez_add_plugin and ORBEEZ_PLUGIN"});
    return;
  }
  auto& descriptor_fn = library->get_alias<sdk::DescriptorFunction>(ORBEEZ_SDK_DESCRIPTOR_SYMBOL);
  const sdk::PluginDescriptor* d = descriptor_fn();
  if (!d) {
    rejected_.push_back({path, "returned no descriptor"});
    return;
  }
  const std::string reason = check_descriptor(*d);
  const std::string name = (d->name && *d->name) ? d->name : fs::path(path).stem().string();
  if (!reason.empty()) {
    rejected_.push_back({path, "plugin '" + name + "' " + reason});
    return;
  }
  if (find(name)) {
    spdlog::debug("plugin '{}' at {} is shadowed by {}", name, path, find(name)->path);
    return;
  }
  PluginInfo info;
  info.name = name;
  info.kind = d->kind;
  info.version = d->version ? d->version : "";
  info.description = d->description ? d->description : "";
  info.path = fs::absolute(path).string();
  info.compiler = d->compiler ? d->compiler : "";
  info.stdlib_abi = d->stdlib_abi;
  info.sdk_major = d->sdk_major;
  info.sdk_minor = d->sdk_minor;
  info.eigen_max_align_bytes = d->eigen_max_align_bytes;
  info.cuda_runtime_version = d->cuda_runtime_version;
  for (std::size_t i = 0; i < d->param_count; ++i) {
    const sdk::ParamSpec& s = d->params[i];
    info.params.push_back(ParamInfo{s.name ? s.name : "", s.type, s.default_value ? s.default_value : "",
                                    s.doc ? s.doc : "", s.min, s.max, s.choices ? s.choices : ""});
  }
  auto entry = std::make_unique<Entry>();
  entry->library = library;
  entry->create = &library->get_alias<sdk::CreateFunction>(ORBEEZ_SDK_CREATE_SYMBOL);
  entry->destroy = &library->get_alias<sdk::DestroyFunction>(ORBEEZ_SDK_DESTROY_SYMBOL);
  plugins_.push_back(std::move(info));
  entries_.push_back(std::move(entry));
}

const PluginInfo* Registry::find(const std::string& name) const {
  for (const auto& p : plugins_)
    if (p.name == name) return &p;
  return nullptr;
}

const PluginInfo& Registry::require(const std::string& name, sdk::PluginKind kind) const {
  const PluginInfo* info = find(name);
  if (!info) {
    for (const auto& r : rejected_) {
      if (fs::path(r.path).stem().string() == "orbeez_" + name) {
        throw RegistryError("plugin '" + name + "' at " + r.path + " was refused: " + r.reason);
      }
    }
    std::vector<std::string> same_kind, all;
    for (const auto& p : plugins_) {
      all.push_back(p.name);
      if (p.kind == kind) same_kind.push_back(p.name);
    }
    std::string message = "unknown " + std::string(sdk::to_string(kind)) + " plugin '" + name + "'";
    const std::string guess = nearest_name(name, all);
    if (!guess.empty()) message += " (did you mean '" + guess + "'?)";
    message += same_kind.empty() ? "; no " + std::string(sdk::to_string(kind)) + " plugins found in " +
                                       join(search_paths_, ":") + " (set ORBEEZ_PLUGIN_PATH)"
                                 : "; available: " + join(same_kind, ", ") + " (see `orbeez plugins`)";
    throw RegistryError(message);
  }
  if (info->kind != kind) {
    throw RegistryError("plugin '" + name + "' is a " + sdk::to_string(info->kind) + " plugin, but a " +
                        sdk::to_string(kind) + " plugin is needed here");
  }
  return *info;
}

sdk::Plugin* Registry::create_raw(const std::string& name, sdk::PluginKind kind, PluginDeleter& deleter) const {
  const PluginInfo* info = &require(name, kind);
  const Entry& entry = *entries_[static_cast<std::size_t>(info - plugins_.data())];
  sdk::Plugin* plugin = entry.create();
  if (!plugin) throw RegistryError("plugin '" + name + "' failed to create an instance (its create function returned null); "
                                            "rebuild it, or report it to its author");
  deleter = PluginDeleter(entry.library, entry.destroy);
  return plugin;
}

// The create function returns the object upcast through its kind's interface (export.h), so a
// static_cast back to that interface is exact; no RTTI is needed across libraries.
PluginPtr<sdk::Frontend> Registry::create_frontend(const std::string& name) const {
  PluginDeleter deleter;
  sdk::Plugin* p = create_raw(name, sdk::PluginKind::frontend, deleter);
  return PluginPtr<sdk::Frontend>(static_cast<sdk::Frontend*>(p), deleter);
}

PluginPtr<sdk::Map> Registry::create_map(const std::string& name) const {
  PluginDeleter deleter;
  sdk::Plugin* p = create_raw(name, sdk::PluginKind::map, deleter);
  return PluginPtr<sdk::Map>(static_cast<sdk::Map*>(p), deleter);
}

PluginPtr<sdk::ComputeBackend> Registry::create_compute(const std::string& name) const {
  PluginDeleter deleter;
  sdk::Plugin* p = create_raw(name, sdk::PluginKind::compute, deleter);
  return PluginPtr<sdk::ComputeBackend>(static_cast<sdk::ComputeBackend*>(p), deleter);
}

}  // namespace orbeez
