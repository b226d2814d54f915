// The SDK-minor gate between maps and compute backends: a backend whose descriptor says SDK 1.0
// has no vtable slots for the methods 1.1 appended, so the host's proxy must answer those itself
// (unimplemented, naming the backend and the fix) and forward everything else; a 1.1 backend gets
// every call. Uses the real gpu_cpu plugin.
#include <gtest/gtest.h>

#include <vector>

#include "orbeez/framework/config.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/versioned_compute.h"
#include "test_host.h"
#include "test_support.h"

namespace orbeez {
namespace {

class VersionedComputeTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const PluginInfo* cpu = registry_.find("gpu_cpu");
    if (!cpu) GTEST_SKIP() << "gpu_cpu is not built";
    EXPECT_EQ(cpu->sdk_minor, static_cast<std::uint32_t>(ORBEEZ_SDK_VERSION_MINOR)) << "in-tree plugins are current";
    const auto specs = cpu->param_specs();
    backend_ = registry_.create_compute("gpu_cpu");
    ASSERT_TRUE(backend_->configure(validate_params("gpu_cpu", specs.data(), specs.size(), {}, "test"), host_).is_ok());
    ASSERT_TRUE(backend_->start().is_ok());
  }
  void TearDown() override {
    if (backend_) (void)backend_->stop();
  }

  Registry registry_{{ORBEEZ_BUILD_PLUGIN_DIR}};
  test::TestHost host_{test::make_temp_dir("versioned-compute")};
  PluginPtr<sdk::ComputeBackend> backend_;
};

TEST_F(VersionedComputeTest, OlderBackendsGetNoCallToMethodsTheyLack) {
  VersionedCompute gate(*backend_, "gpu_cpu", 0);
  sdk::ComputeBackend& old_view = gate;  // as a map sees it (the SDK's default arguments)
  sdk::RenderStats stats;
  stats.samples = 7;
  const sdk::Status render = old_view.render_rays({}, {}, {}, {}, {}, {}, stats);
  EXPECT_EQ(render.code(), sdk::StatusCode::unimplemented);
  EXPECT_NE(render.message().find("'gpu_cpu' was built for SDK 1.0"), std::string::npos) << render.message();
  EXPECT_NE(render.message().find("rebuild it"), std::string::npos) << render.message();
  EXPECT_EQ(stats.samples, 0u);
  EXPECT_EQ(old_view.field_backward_inputs({}, {}, {}, {}, {}, {}, {}, {}).code(), sdk::StatusCode::unimplemented);
  EXPECT_EQ(old_view.ray_gradients({}, 0, {}, {}, {}).code(), sdk::StatusCode::unimplemented);
  // SDK 1.5's training-step helpers: a 1.4 backend has no slots for them either.
  VersionedCompute gate14(*backend_, "gpu_cpu", 4);
  sdk::ComputeBackend& view14 = gate14;
  sdk::OccupancyFinalizeResult finalized;
  finalized.occupied_cells = 9;
  const sdk::Status finalize = view14.occupancy_finalize({}, {}, {}, {}, finalized);
  EXPECT_EQ(finalize.code(), sdk::StatusCode::unimplemented);
  EXPECT_NE(finalize.message().find("SDK 1.4, which has no occupancy_finalize (SDK 1.5)"), std::string::npos)
      << finalize.message();
  EXPECT_EQ(finalized.occupied_cells, 0u);
  EXPECT_EQ(view14.occupancy_mark_cells({}, {}, 0, 0.0f).code(), sdk::StatusCode::unimplemented);
  EXPECT_EQ(view14.color_affine_forward({}, {}).code(), sdk::StatusCode::unimplemented);
  EXPECT_EQ(view14.color_affine_backward({}, {}, {}).code(), sdk::StatusCode::unimplemented);
  EXPECT_EQ(view14.scale_near_gradients({}, 0, 0.0f, {}, {}, {}).code(), sdk::StatusCode::unimplemented);
  // SDK 1.6's render_rays_readout: a 1.5 backend lacks it.
  VersionedCompute gate15(*backend_, "gpu_cpu", 5);
  sdk::ComputeBackend& view15 = gate15;
  sdk::RenderStats readout_stats;
  readout_stats.rounds = 3;
  const sdk::Status readout = view15.render_rays_readout({}, {}, {}, {}, {}, {}, {}, readout_stats);
  EXPECT_EQ(readout.code(), sdk::StatusCode::unimplemented);
  EXPECT_NE(readout.message().find("SDK 1.5, which has no render_rays_readout (SDK 1.6)"), std::string::npos)
      << readout.message();
  EXPECT_EQ(readout_stats.rounds, 0u);

  // 1.0 methods still reach the backend: a round trip through a buffer.
  sdk::BufferHandle buffer;
  ASSERT_TRUE(old_view.alloc(16, buffer).is_ok());
  const std::vector<float> in{1.f, 2.f, 3.f, 4.f};
  std::vector<float> out(4, 0.f);
  ASSERT_TRUE(old_view.upload(buffer, 0, in.data(), 16).is_ok());
  ASSERT_TRUE(old_view.download(buffer, 0, out.data(), 16).is_ok());
  EXPECT_EQ(out, in);
  // What crossed: 16 bytes each way, one wait (the download); a failed call counts nothing.
  EXPECT_FALSE(old_view.download(buffer, 8, out.data(), 16).is_ok());
  EXPECT_TRUE(old_view.synchronize().is_ok());
  const VersionedCompute::Traffic traffic = gate.traffic();
  EXPECT_EQ(traffic.upload_bytes, 16u);
  EXPECT_EQ(traffic.download_bytes, 16u);
  EXPECT_EQ(traffic.host_waits, 2u);  // the download and the synchronize
  EXPECT_TRUE(old_view.release(buffer).is_ok());
  sdk::BackendInfo info;
  EXPECT_TRUE(old_view.info(info).is_ok());
}

TEST_F(VersionedComputeTest, CurrentBackendsGetEveryCall) {
  VersionedCompute gate(*backend_, "gpu_cpu", ORBEEZ_SDK_VERSION_MINOR);
  sdk::ComputeBackend& view = gate;
  sdk::RenderStats stats;
  // Invalid arguments on purpose: the answer must be gpu_cpu's own validation, not the gate's.
  const sdk::Status render = view.render_rays({}, {}, {}, {}, {}, {}, stats);
  EXPECT_NE(render.code(), sdk::StatusCode::unimplemented) << render.message();
  EXPECT_EQ(render.message().find("was built for SDK"), std::string::npos) << render.message();
  const sdk::Status inputs = view.ray_gradients({}, 1, {}, {}, {});
  EXPECT_NE(inputs.code(), sdk::StatusCode::unimplemented) << inputs.message();
  sdk::OccupancyFinalizeResult finalized;
  const sdk::Status finalize = view.occupancy_finalize({}, {}, {}, {}, finalized);
  EXPECT_NE(finalize.code(), sdk::StatusCode::unimplemented) << finalize.message();
  EXPECT_NE(view.occupancy_mark_cells({}, {}, 0, 0.0f).code(), sdk::StatusCode::unimplemented);
  EXPECT_NE(view.color_affine_forward({}, {}).code(), sdk::StatusCode::unimplemented);
  EXPECT_NE(view.color_affine_backward({}, {}, {}).code(), sdk::StatusCode::unimplemented);
  EXPECT_NE(view.scale_near_gradients({}, 1, 1.0f, {}, {}, {}).code(), sdk::StatusCode::unimplemented);
  const sdk::Status readout = view.render_rays_readout({}, {}, {}, {}, {}, {}, {}, stats);
  EXPECT_NE(readout.code(), sdk::StatusCode::unimplemented) << readout.message();
  // A map cannot reconfigure the host's backend through its view.
  EXPECT_EQ(view.configure({}, host_).code(), sdk::StatusCode::failed_precondition);
}

}  // namespace
}  // namespace orbeez
