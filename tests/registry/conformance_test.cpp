// Conformance suite run over every plugin the registry finds in the build tree (ours, the
// examples, and any added later): descriptor sane, defaults valid, bad parameters give a Status
// or a ConfigError instead of a crash, 100 create/destroy cycles, clean unload; plus the
// exception-to-Status guarantee checked with the throwing_map fixture.
#include <dlfcn.h>
#include <gtest/gtest.h>

#include <filesystem>
#include <regex>
#include <set>

#include "orbeez/framework/config.h"
#include "orbeez/framework/registry.h"
#include "test_host.h"
#include "test_support.h"

namespace orbeez {
namespace {

PluginPtr<sdk::Plugin> create_any(const Registry& registry, const PluginInfo& info) {
  switch (info.kind) {
    case sdk::PluginKind::frontend: {
      auto p = registry.create_frontend(info.name);
      return PluginPtr<sdk::Plugin>(p.release(), p.get_deleter());
    }
    case sdk::PluginKind::map: {
      auto p = registry.create_map(info.name);
      return PluginPtr<sdk::Plugin>(p.release(), p.get_deleter());
    }
    case sdk::PluginKind::compute: {
      auto p = registry.create_compute(info.name);
      return PluginPtr<sdk::Plugin>(p.release(), p.get_deleter());
    }
  }
  return {};
}

TEST(Conformance, EveryPluginInTheBuildTree) {
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  ASSERT_FALSE(registry.plugins().empty()) << "no plugins in " << ORBEEZ_BUILD_PLUGIN_DIR;
  EXPECT_TRUE(registry.rejected().empty()) << registry.rejected().front().path << ": "
                                           << registry.rejected().front().reason;
  for (const PluginInfo& info : registry.plugins()) {
    SCOPED_TRACE("plugin " + info.name);
    // Descriptor.
    EXPECT_TRUE(std::regex_match(info.name, std::regex("[a-z0-9_]+")));
    EXPECT_EQ(std::filesystem::path(info.path).filename().string(), "orbeez_" + info.name + ".so");
    EXPECT_FALSE(info.version.empty());
    EXPECT_FALSE(info.description.empty());
    EXPECT_EQ(info.sdk_major, ORBEEZ_SDK_VERSION_MAJOR);
    std::set<std::string> names;
    for (const auto& p : info.params) {
      EXPECT_TRUE(names.insert(p.name).second) << "duplicate parameter " << p.name;
      EXPECT_FALSE(p.doc.empty()) << "parameter " << p.name << " has no doc";
    }
    // Defaults satisfy the plugin's own rules.
    const auto specs = info.param_specs();
    sdk::ParamSet defaults;
    ASSERT_NO_THROW(defaults = validate_params(info.name, specs.data(), specs.size(), {}, "conformance"));
    // A wrong type is refused by validation, before the plugin sees it.
    if (!specs.empty()) {
      RawParams bad{{specs[0].name, specs[0].type == sdk::ParamType::string ? RawParam::list({"1", "2"})
                                                                            : RawParam::scalar("not-a-value")}};
      EXPECT_THROW(validate_params(info.name, specs.data(), specs.size(), bad, "conformance"), ConfigError);
      RawParams unknown{{"no_such_parameter_xyz", RawParam::scalar("1")}};
      EXPECT_THROW(validate_params(info.name, specs.data(), specs.size(), unknown, "conformance"), ConfigError);
    }
    // 100 create/destroy cycles, configured with defaults every other time. Maps get the CPU
    // compute backend, configured as the host would, when it is built (a NeRF map needs one).
    const std::string dir = test::make_temp_dir("conformance");
    test::TestHost host(dir);
    test::TestHost backend_host(dir);  // outlives the backend, which may keep it
    PluginPtr<sdk::ComputeBackend> backend;
    if (info.kind == sdk::PluginKind::map && registry.find("gpu_cpu")) {
      const PluginInfo* cpu = registry.find("gpu_cpu");
      const auto cpu_specs = cpu->param_specs();
      backend = registry.create_compute("gpu_cpu");
      ASSERT_TRUE(backend
                      ->configure(validate_params("gpu_cpu", cpu_specs.data(), cpu_specs.size(), {}, "conformance"),
                                  backend_host)
                      .is_ok());
      ASSERT_TRUE(backend->start().is_ok());
      host.compute = backend.get();
    }
    for (int i = 0; i < 100; ++i) {
      auto plugin = create_any(registry, info);
      ASSERT_TRUE(plugin);
      if (i % 2 == 0 && info.kind != sdk::PluginKind::compute) {
        EXPECT_TRUE(plugin->configure(defaults, host).is_ok());
        EXPECT_TRUE(plugin->start().is_ok());
        EXPECT_TRUE(plugin->stop().is_ok());
      }
    }
    // Parameters missing from the ParamSet (a host bug) come back as a Status, not a crash.
    if (!specs.empty()) {
      auto plugin = create_any(registry, info);
      const sdk::Status s = plugin->configure(sdk::ParamSet{}, host);
      EXPECT_FALSE(s.is_ok());
      EXPECT_EQ(s.code(), sdk::StatusCode::internal) << s.to_string();
    }
    if (backend) (void)backend->stop();
  }
}

TEST(Conformance, UnloadsCleanlyAfterTheLastObject) {
  std::vector<std::string> paths;
  {
    Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
    for (const auto& info : registry.plugins()) {
      paths.push_back(info.path);
      auto plugin = create_any(registry, info);
    }
  }
  for (const auto& path : paths) {
    void* handle = dlopen(path.c_str(), RTLD_NOW | RTLD_NOLOAD);
    EXPECT_EQ(handle, nullptr) << path << " is still loaded";
    if (handle) dlclose(handle);
  }
}

class ThrowingMapTest : public ::testing::TestWithParam<const char*> {};

TEST_P(ThrowingMapTest, ExceptionArrivesAsStatus) {
  Registry registry({ORBEEZ_TEST_PLUGIN_DIR});
  auto map = registry.create_map("throwing_map");
  test::TestHost host;
  const std::string where = GetParam();
  sdk::ParamSet params;
  params.set("throw_in", where);
  sdk::Status s = map->configure(params, host);
  if (where == "configure") {
    EXPECT_EQ(s.code(), sdk::StatusCode::internal);
    EXPECT_NE(s.message().find("fixture threw in configure"), std::string::npos) << s.message();
    return;
  }
  ASSERT_TRUE(s.is_ok()) << s.to_string();
  auto keyframe = std::make_shared<sdk::Keyframe>();
  sdk::StepResult step;
  sdk::RenderRequest request;
  request.camera.width = 4;
  request.camera.height = 3;
  sdk::RenderResult render;
  sdk::PointCloud cloud;
  sdk::MapStats stats;
  if (where == "add_keyframe") s = map->add_keyframe(keyframe);
  if (where == "apply_corrections") s = map->apply_corrections({});
  if (where == "step" || where == "step_bad_alloc") s = map->step({0.0, 1}, step);
  if (where == "render") s = map->render(request, render);
  if (where == "render_at_time") s = map->render_at_time(request, 1.0, render);
  if (where == "export_points") s = map->export_points(cloud);
  if (where == "save") s = map->save("/tmp");
  if (where == "stats") s = map->stats(stats);
  ASSERT_FALSE(s.is_ok());
  if (where == "step_bad_alloc") {
    EXPECT_EQ(s.code(), sdk::StatusCode::out_of_memory);
  } else if (where == "stats") {
    EXPECT_EQ(s.code(), sdk::StatusCode::internal);
    EXPECT_NE(s.message().find("unknown exception"), std::string::npos);
  } else {
    EXPECT_EQ(s.code(), sdk::StatusCode::internal);
    EXPECT_NE(s.message().find(where), std::string::npos) << s.message();
  }
  // The plugin is still usable afterwards.
  EXPECT_TRUE(map->render(request, render).is_ok() || where == "render");
}

INSTANTIATE_TEST_SUITE_P(EntryPoints, ThrowingMapTest,
                         ::testing::Values("configure", "add_keyframe", "apply_corrections", "step", "step_bad_alloc",
                                           "render", "render_at_time", "export_points", "save", "stats"));

}  // namespace
}  // namespace orbeez
