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
