#include <dlfcn.h>
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>

#include "orbeez/framework/registry.h"
#include "test_host.h"

namespace orbeez {
namespace {

Registry fixtures_registry() { return Registry({ORBEEZ_TEST_PLUGIN_DIR, ORBEEZ_BUILD_PLUGIN_DIR}); }

const RejectedPlugin* rejected(const Registry& r, const std::string& stem) {
  for (const auto& x : r.rejected())
    if (std::filesystem::path(x.path).stem() == "orbeez_" + stem) return &x;
  return nullptr;
}

bool library_loaded(const std::string& path) {
  void* handle = dlopen(path.c_str(), RTLD_NOW | RTLD_NOLOAD);
  if (!handle) return false;
  dlclose(handle);
  return true;
}

TEST(Registry, FindsTheExamplePluginsInTheBuildTree) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  const PluginInfo* replay = registry.find("replay_frontend");
  const PluginInfo* points = registry.find("points_map");
  ASSERT_NE(replay, nullptr);
  ASSERT_NE(points, nullptr);
  EXPECT_EQ(replay->kind, sdk::PluginKind::frontend);
  EXPECT_EQ(points->kind, sdk::PluginKind::map);
  EXPECT_FALSE(points->params.empty());
  EXPECT_EQ(points->sdk_major, ORBEEZ_SDK_VERSION_MAJOR);
  EXPECT_TRUE(std::filesystem::path(points->path).is_absolute());
}

TEST(Registry, RefusesAnotherSdkMajorNamingBothVersions) {
  Registry registry = fixtures_registry();
  EXPECT_EQ(registry.find("bad_sdk_major"), nullptr);
  const RejectedPlugin* r = rejected(registry, "bad_sdk_major");
  ASSERT_NE(r, nullptr);
  EXPECT_NE(r->reason.find("SDK " + std::to_string(ORBEEZ_SDK_VERSION_MAJOR + 1) + ".0"), std::string::npos) << r->reason;
  EXPECT_NE(r->reason.find("this host is SDK " + std::to_string(ORBEEZ_SDK_VERSION_MAJOR)), std::string::npos)
      << r->reason;
  // Creating it names the refusal instead of "unknown plugin".
  try {
    registry.create_map("bad_sdk_major");
    FAIL() << "expected a RegistryError";
  } catch (const RegistryError& e) {
    EXPECT_NE(std::string(e.what()).find("refused"), std::string::npos) << e.what();
  }
}

TEST(Registry, RefusesEigenAlignmentAndStdlibMismatches) {
  Registry registry = fixtures_registry();
  const RejectedPlugin* align = rejected(registry, "bad_alignment");
  ASSERT_NE(align, nullptr);
  EXPECT_NE(align->reason.find("EIGEN_MAX_ALIGN_BYTES=" + std::to_string(EIGEN_MAX_ALIGN_BYTES * 2)), std::string::npos)
      << align->reason;
  EXPECT_NE(align->reason.find("host uses " + std::to_string(EIGEN_MAX_ALIGN_BYTES)), std::string::npos);
  const RejectedPlugin* stdlib = rejected(registry, "bad_stdlib");
  ASSERT_NE(stdlib, nullptr);
  EXPECT_NE(stdlib->reason.find("libc++"), std::string::npos) << stdlib->reason;
  EXPECT_NE(stdlib->reason.find(ORBEEZ_SDK_STDLIB), std::string::npos) << stdlib->reason;
}

// A plugin that carries a CUDA runtime is refused, naming both versions, on a driver of an older
// CUDA major; minor versions are compatible, and with no driver it loads (its configure reports
// the missing device and compute.fallback applies).
TEST(Registry, RefusesACudaRuntimeNewerThanTheDriverByMajorVersion) {
  sdk::PluginDescriptor d{};
  d.struct_size = sizeof(sdk::PluginDescriptor);
  d.sdk_major = ORBEEZ_SDK_VERSION_MAJOR;
  d.sdk_minor = ORBEEZ_SDK_VERSION_MINOR;
  d.kind = sdk::PluginKind::compute;
  d.name = "cuda_backend";
  d.stdlib_abi = ORBEEZ_SDK_STDLIB;
  d.eigen_max_align_bytes = EIGEN_MAX_ALIGN_BYTES;
  d.cuda_runtime_version = 13000;
  const std::string old_driver = check_descriptor(d, 12040);
  EXPECT_NE(old_driver.find("CUDA 13.0 runtime"), std::string::npos) << old_driver;
  EXPECT_NE(old_driver.find("driver supports CUDA 12.4"), std::string::npos) << old_driver;
  EXPECT_NE(old_driver.find("compute.fallback"), std::string::npos) << old_driver;
  EXPECT_EQ(check_descriptor(d, 13000), "");
  EXPECT_EQ(check_descriptor(d, 13020), "");  // a newer minor driver
  d.cuda_runtime_version = 13020;
  EXPECT_EQ(check_descriptor(d, 13000), "");  // minor version compatibility
  EXPECT_EQ(check_descriptor(d, 0), "");      // no driver: accepted
  d.cuda_runtime_version = 0;
  EXPECT_EQ(check_descriptor(d, 11000), "");  // no CUDA in the plugin: the driver does not matter
}

// gpu_cuda says which runtime it carries (CMake writes the toolkit's version into the descriptor).
TEST(Registry, GpuCudaDescriptorCarriesItsCudaRuntimeVersion) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  const PluginInfo* cuda = registry.find("gpu_cuda");
  if (!cuda) {
    const RejectedPlugin* refused = rejected(registry, "gpu_cuda");
    if (refused) GTEST_SKIP() << "gpu_cuda refused here: " << refused->reason;
    GTEST_SKIP() << "gpu_cuda is not built (no CUDA toolkit)";
  }
  EXPECT_GE(cuda->cuda_runtime_version, 11000u);
  const PluginInfo* cpu = registry.find("gpu_cpu");
  if (cpu) {
    EXPECT_EQ(cpu->cuda_runtime_version, 0u);
  }
}

TEST(Registry, RefusesALibraryWithoutExports) {
  Registry registry = fixtures_registry();
  const RejectedPlugin* r = rejected(registry, "not_a_plugin");
  ASSERT_NE(r, nullptr);
  EXPECT_NE(r->reason.find("not an Orbeez"), std::string::npos) << r->reason;
}

TEST(Registry, UnknownPluginSuggestsTheNearestName) {
  Registry registry = fixtures_registry();
  try {
    registry.create_map("points_mapp");
    FAIL() << "expected a RegistryError";
  } catch (const RegistryError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("unknown map plugin 'points_mapp'"), std::string::npos) << m;
    EXPECT_NE(m.find("did you mean 'points_map'"), std::string::npos) << m;
    EXPECT_NE(m.find("available:"), std::string::npos) << m;
  }
}

TEST(Registry, KindMismatchIsRefused) {
  Registry registry = fixtures_registry();
  try {
    registry.create_frontend("points_map");
    FAIL() << "expected a RegistryError";
  } catch (const RegistryError& e) {
    EXPECT_NE(std::string(e.what()).find("is a map plugin, but a frontend plugin is needed"), std::string::npos)
        << e.what();
  }
}

TEST(Registry, LibraryStaysLoadedWhileAnInstanceLivesAndUnloadsAfter) {
  std::string path;
  PluginPtr<sdk::Map> map;
  {
    Registry registry = fixtures_registry();
    path = registry.find("throwing_map")->path;
    map = registry.create_map("throwing_map");
    ASSERT_TRUE(map);
  }  // the registry is gone, the instance keeps its library
  EXPECT_TRUE(library_loaded(path));
  test::TestHost host;
  sdk::ParamSet params;
  params.set("throw_in", std::string());
  EXPECT_TRUE(map->configure(params, host).is_ok());
  sdk::MapStats stats;
  EXPECT_TRUE(map->stats(stats).is_ok());
  map.reset();
  EXPECT_FALSE(library_loaded(path)) << "the last instance is gone, the library must be unloaded";
}

TEST(Registry, KeyframesFromAFrontEndOutliveItsLibraryWhenShared) {
  std::string path;
  sdk::KeyframePtr keyframe;
  {
    Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
    path = registry.find("replay_frontend")->path;
    auto frontend = registry.create_frontend("replay_frontend");
    test::TestHost host;
    sdk::ParamSet params;
    for (const auto& p : registry.find("replay_frontend")->params) {
      if (p.type == sdk::ParamType::integer) params.set(p.name, std::int64_t{std::stoll(p.default_value)});
      if (p.type == sdk::ParamType::real) params.set(p.name, std::stod(p.default_value));
      if (p.type == sdk::ParamType::string) params.set(p.name, p.default_value);
    }
    ASSERT_TRUE(frontend->configure(params, host).is_ok());
    sdk::ColorImage color(4, 3, 3, 7);
    const sdk::SE3 pose = sdk::SE3::exp((Eigen::Matrix<double, 6, 1>() << 1, 2, 3, 0.1, 0.2, 0.3).finished());
    sdk::Frame frame;
    frame.camera.width = 4;
    frame.camera.height = 3;
    frame.camera.fx = frame.camera.fy = 2;
    frame.color = color.view();
    frame.T_world_cam_groundtruth = &pose;
    sdk::TrackingResult result;
    ASSERT_TRUE(frontend->track(frame, {}, result).is_ok());
    ASSERT_EQ(result.output.keyframes.size(), 1u);
    keyframe = share_with_library(result.output.keyframes.front(), frontend.get_deleter().library_guard());
  }  // front end and registry destroyed; the keyframe's deleter lives in the library
  EXPECT_TRUE(library_loaded(path));
  EXPECT_EQ(keyframe->color.at(3, 2, 2), 7);
  keyframe.reset();
  EXPECT_FALSE(library_loaded(path));
}

TEST(Registry, PluginPathEnvironmentVariableComesFirst) {
  ::setenv("ORBEEZ_PLUGIN_PATH", "/opt/a:/opt/b", 1);
  const auto paths = Registry::default_search_paths();
  ::unsetenv("ORBEEZ_PLUGIN_PATH");
  ASSERT_GE(paths.size(), 3u);
  EXPECT_EQ(paths[0], "/opt/a");
  EXPECT_EQ(paths[1], "/opt/b");
  EXPECT_EQ(paths[2], ORBEEZ_BUILD_PLUGIN_DIR);
}

TEST(Registry, FirstPathWinsForDuplicateNames) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR, ORBEEZ_BUILD_PLUGIN_DIR, ORBEEZ_TEST_PLUGIN_DIR});
  int count = 0;
  for (const auto& p : registry.plugins()) count += p.name == "points_map";
  EXPECT_EQ(count, 1);
}

}  // namespace
}  // namespace orbeez
