// gpu_cuda tests. Two groups:
//  - run everywhere (here: no GPU): the plugin loads through the registry, reports the missing
//    device as Status::unavailable before any other call works, and the host falls back to
//    gpu_cpu with one log line (`orbeez run` on a tiny synthetic config);
//  - label gpu, skipped with a message without a device: every kernel against gpu_cpu on identical
//    inputs and seeds (element by element), and a short training run on a synthetic sphere that
//    must reach gpu_cpu's PSNR bound.
// Tolerances: ray geometry, marching, Adam, the occupancy grid and the counters use the same fp32
// operations without contraction (kernels.cu is built with --fmad=false), so they must agree to
// the last bit or within 1 ulp-scale bounds; the field and compositing differ by CUDA's expf (2 ulp)
// and, in the gradients, by the order of fp32 atomic sums (a hash row's gradient sums up to
// thousands of terms in arbitrary order), so they are compared relative to the largest magnitude
// in the block: |cuda - cpu| <= 1e-4 * max|cpu| (fp32 sums of n terms err ~ n * 6e-8 relative).
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "orbeez/framework/registry.h"
#include "orbeez/sdk/orbeez_sdk.h"
#include "expect_close.h"
#include "test_host.h"
#include "test_support.h"

namespace {
using namespace orbeez;
using namespace orbeez::sdk;

#define EXPECT_OK(expr)                          \
  do {                                           \
    const ::orbeez::sdk::Status s_ = (expr);     \
    EXPECT_TRUE(s_.is_ok()) << s_.to_string();   \
  } while (0)

Registry& registry() {
  static Registry r({ORBEEZ_BUILD_PLUGIN_DIR});
  return r;
}

// A configured backend with typed buffer helpers.
struct Backend {
  PluginPtr<ComputeBackend> backend;
  test::TestHost host;
  Status configure_status;
  explicit Backend(const std::string& name, int memory_limit_mb = 0, bool tensor_cores = false, bool fused_mlp = false) {
    backend = registry().create_compute(name);
    ParamSet params;
    params.set("memory_limit_mb", std::int64_t{memory_limit_mb});
    if (name == "gpu_cpu")
      params.set("threads", std::int64_t{2});
    else {
      params.set("device", std::int64_t{0});
      params.set("tensor_cores", tensor_cores);
      params.set("fused_mlp", fused_mlp);
    }
    configure_status = backend->configure(params, host);
  }
  ~Backend() {
    if (backend) (void)backend->stop();
  }
  ComputeBackend* operator->() { return backend.get(); }
  template <typename T>
  BufferHandle upload(const std::vector<T>& v) {
    BufferHandle b;
    EXPECT_OK(backend->alloc(std::max<std::size_t>(1, v.size() * sizeof(T)), b));
    if (!v.empty()) EXPECT_OK(backend->upload(b, 0, v.data(), v.size() * sizeof(T)));
    return b;
  }
  template <typename T>
  BufferHandle zeros(std::size_t n) {
    return upload(std::vector<T>(n, T{}));
  }
  template <typename T>
  std::vector<T> download(BufferHandle b, std::size_t n) {
    std::vector<T> v(n);
    if (n) EXPECT_OK(backend->download(b, 0, v.data(), n * sizeof(T)));
    return v;
  }
};

// Both backends, or a skip where no CUDA device is present.
#define REQUIRE_DEVICE(cuda) REQUIRE_DEVICE_WITH(cuda, false)
#define REQUIRE_DEVICE_WITH(cuda, tensor_cores) REQUIRE_DEVICE_FUSED(cuda, tensor_cores, false)
#define REQUIRE_DEVICE_FUSED(cuda, tensor_cores, fused_mlp)                                           \
  Backend cuda("gpu_cuda", 0, tensor_cores, fused_mlp);                                               \
  if (cuda.configure_status.code() == StatusCode::unavailable)                                        \
    GTEST_SKIP() << "no CUDA device: " << cuda.configure_status.message();                            \
  ASSERT_TRUE(cuda.configure_status.is_ok()) << cuda.configure_status.to_string();                    \
  Backend cpu("gpu_cpu");                                                                             \
  ASSERT_TRUE(cpu.configure_status.is_ok()) << cpu.configure_status.to_string()

// |a - b| <= tol * max(max|b|, floor) element by element; reports the worst element.
void expect_close(const std::vector<float>& a, const std::vector<float>& b, double relative, double floor,
                  const std::string& what) {
  ASSERT_EQ(a.size(), b.size()) << what;
  gpu_cuda_test::expect_close_range(a, b, 0, a.size(), relative, floor, what, "cuda", "cpu");
}

FieldConfig small_config() {
  FieldConfig c;
  c.grid.levels = 8;
  c.grid.base_resolution = 8;
  c.grid.log2_table_size = 14;
  c.grid.per_level_scale = 1.6;
  return c;
}

std::vector<float> random_floats(std::size_t n, float lo, float hi, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(n);
  for (float& x : v) x = u(rng);
  return v;
}

std::vector<float> random_directions(std::size_t n, unsigned seed) {
  std::vector<float> v = random_floats(3 * n, -1, 1, seed);
  for (std::size_t i = 0; i < n; ++i) {
    float norm = 0;
    for (int k = 0; k < 3; ++k) norm += v[3 * i + k] * v[3 * i + k];
    norm = std::sqrt(std::max(norm, 1e-12f));
    for (int k = 0; k < 3; ++k) v[3 * i + k] /= norm;
  }
  return v;
}

// Occupancy grid with a sphere of radius 0.3 at the centre occupied (and its density row).
constexpr float kCentre[3] = {0.5f, 0.5f, 0.5f};
constexpr float kRadius = 0.3f;
std::vector<std::uint8_t> sphere_bits(int R, int cascades) {
  const std::uint64_t cells = static_cast<std::uint64_t>(cascades) * R * R * R;
  std::vector<std::uint8_t> bits(cells / 8, 0);
  for (int c = 0; c < cascades; ++c)
    for (int z = 0; z < R; ++z)
      for (int y = 0; y < R; ++y)
        for (int x = 0; x < R; ++x) {
          const float size = std::ldexp(1.0f, c) / R, lo = 0.5f - std::ldexp(0.5f, c);
          const float p[3] = {lo + (x + 0.5f) * size, lo + (y + 0.5f) * size, lo + (z + 0.5f) * size};
          float d2 = 0;
          for (int k = 0; k < 3; ++k) d2 += (p[k] - kCentre[k]) * (p[k] - kCentre[k]);
          if (std::sqrt(d2) < kRadius + size) {
            const std::uint64_t i = x + R * (y + static_cast<std::uint64_t>(R) * z) + c * static_cast<std::uint64_t>(R) * R * R;
            bits[i / 8] |= static_cast<std::uint8_t>(1u << (i % 8));
          }
        }
  return bits;
}

RayFrame test_frame(std::uint32_t w, std::uint32_t h, float angle, bool distorted) {
  RayFrame f{};
  const float c = std::cos(angle), s = std::sin(angle);
  // Camera on a circle of radius 1.4 around the centre, looking at it (camera z towards centre).
  const float centre[3] = {0.5f + 1.4f * s, 0.45f, 0.5f - 1.4f * c};
  const float z[3] = {-s, 0.0f, c};
  const float y[3] = {0.0f, 1.0f, 0.0f};
  const float x[3] = {y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0]};
  for (int r = 0; r < 3; ++r) {
    f.R_field_cam[3 * r] = x[r];
    f.R_field_cam[3 * r + 1] = y[r];
    f.R_field_cam[3 * r + 2] = z[r];
    f.t_field_cam[r] = centre[r];
  }
  f.fx = f.fy = 0.9f * w;
  f.cx = 0.5f * (w - 1);
  f.cy = 0.5f * (h - 1);
  if (distorted) {
    f.distortion[0] = -0.12f;
    f.distortion[1] = 0.03f;
    f.distortion[2] = 0.001f;
    f.distortion[3] = -0.0005f;
  }
  f.depth_to_field = 0.5f;
  f.width = w;
  f.height = h;
  f.pixel_offset = 0;
  f.depth_offset = ~0ull;
  return f;
}

// ------------------------------------------------------------------------------------------
// Tests that run without a device.

TEST(GpuCudaPlugin, LoadsThroughTheRegistry) {
  const PluginInfo* info = registry().find("gpu_cuda");
  ASSERT_NE(info, nullptr) << "orbeez_gpu_cuda.so not found in " << ORBEEZ_BUILD_PLUGIN_DIR;
  EXPECT_EQ(info->kind, PluginKind::compute);
  bool has_limit = false, has_device = false, fused_off = false;
  for (const auto& p : info->params) {
    has_limit = has_limit || p.name == "memory_limit_mb";
    has_device = has_device || p.name == "device";
    // The fused MLP is opt-in until it has run on a device.
    fused_off = fused_off || (p.name == "fused_mlp" && p.type == ParamType::boolean && p.default_value == "false");
  }
  EXPECT_TRUE(has_limit);
  EXPECT_TRUE(has_device);
  EXPECT_TRUE(fused_off) << "gpu_cuda must declare fused_mlp (boolean, default false)";
  auto backend = registry().create_compute("gpu_cuda");
  ASSERT_TRUE(backend);
}

TEST(GpuCudaPlugin, NoDeviceIsAnUnavailableStatusAndCallsRefuseCleanly) {
  Backend cuda("gpu_cuda");
  if (cuda.configure_status.is_ok()) {
    BackendInfo info;
    EXPECT_OK(cuda->info(info));
    EXPECT_TRUE(info.is_gpu);
    EXPECT_GT(info.device_memory_bytes, 0u);
    GTEST_SKIP() << "a CUDA device is present (" << info.device_name << "): the no-device path is not reachable";
  }
  EXPECT_EQ(cuda.configure_status.code(), StatusCode::unavailable) << cuda.configure_status.to_string();
  EXPECT_NE(cuda.configure_status.message().find("no CUDA device"), std::string::npos)
      << cuda.configure_status.message();
  // Nothing works on an unconfigured backend, and nothing crashes.
  BufferHandle b;
  const Status s = cuda->alloc(64, b);
  EXPECT_EQ(s.code(), StatusCode::failed_precondition) << s.to_string();
  EXPECT_EQ(cuda->release(BufferHandle{42}).code(), StatusCode::invalid_argument);
  StreamHandle stream;
  EXPECT_FALSE(cuda->create_stream(stream).is_ok());
  EXPECT_FALSE(cuda->field_init(FieldConfig{}, BufferHandle{1}, 1).is_ok());
  MemoryUsage usage;
  EXPECT_OK(cuda->memory_usage(usage));
  EXPECT_EQ(usage.used_bytes, 0u);
  EXPECT_OK(cuda->stop());
}

TEST(GpuCudaPlugin, HostFallsBackToGpuCpuWithOneLogLine) {
  Backend probe("gpu_cuda");
  const bool have_device = probe.configure_status.is_ok();
  const std::string dir = test::make_temp_dir("gpu_cuda_fallback");
  const std::string config = dir + "/fallback.yaml";
  {
    std::ofstream f(config);
    f << "dataset:\n  format: synthetic\n  sensor: rgbd\n"
         "  synthetic: {seed: 3, frames: 6, width: 64, height: 48, path: orbit}\n"
         "frontend:\n  plugin: replay_frontend\n"
         "maps:\n  - plugin: points_map\n    name: points\n"
         "    compute: {plugin: gpu_cuda, fallback: gpu_cpu}\n"
         "pipeline:\n  mode: sequential\n"
         "evaluation:\n  render_stride: 100\n  save_renders: 0\n"
         "output:\n  dir: "
      << dir << "/run\n";
  }
  const std::string log = dir + "/run.log";
  const std::string command = std::string(ORBEEZ_CLI) + " run " + config + " > " + log + " 2>&1";
  const int rc = std::system(command.c_str());
  std::ifstream in(log);
  std::stringstream text;
  text << in.rdbuf();
  ASSERT_EQ(rc, 0) << command << "\n" << text.str();
  const std::string out = text.str();
  const std::string line = "compute backend 'gpu_cuda' is unavailable";
  if (have_device) {
    EXPECT_EQ(out.find(line), std::string::npos) << out;
  } else {
    const std::size_t at = out.find(line);
    ASSERT_NE(at, std::string::npos) << out;
    EXPECT_NE(out.find("falling back to 'gpu_cpu'"), std::string::npos) << out;
    EXPECT_NE(out.find("no CUDA device"), std::string::npos) << out;
    EXPECT_EQ(out.find(line, at + 1), std::string::npos) << "more than one fallback line:\n" << out;
  }
}

// ------------------------------------------------------------------------------------------
// Parity with gpu_cpu (device only).

TEST(GpuCudaParity, FieldInitIsIdentical) {
  REQUIRE_DEVICE(cuda);
  const FieldConfig config = small_config();
  const std::size_t n = field_layout(config).total;
  BufferHandle a = cuda.zeros<float>(n), b = cpu.zeros<float>(n);
  EXPECT_OK(cuda->field_init(config, a, 17));
  EXPECT_OK(cpu->field_init(config, b, 17));
  const auto x = cuda.download<float>(a, n), y = cpu.download<float>(b, n);
  std::size_t differ = 0;
  for (std::size_t i = 0; i < n; ++i) differ += x[i] != y[i];
  EXPECT_EQ(differ, 0u) << "field_init elements differ (both use compute_random_unit)";
}

struct FieldRun {
  std::vector<float> density, rgb, gradients;
};

FieldRun run_field(Backend& be, const FieldConfig& config, const std::vector<float>& params,
                   const std::vector<float>& positions, const std::vector<float>& directions,
                   const std::vector<float>& d_density, const std::vector<float>& d_rgb, bool density_only) {
  const std::uint32_t n = static_cast<std::uint32_t>(positions.size() / 3);
  const std::size_t total = field_layout(config).total;
  BufferHandle p = be.upload(params), pos = be.upload(positions), dir = be.upload(directions);
  BufferHandle sigma = be.zeros<float>(n), rgb = be.zeros<float>(3 * n), g = be.zeros<float>(total);
  BufferHandle dd = be.upload(d_density), dr = be.upload(d_rgb);
  WorkspaceHandle ws;
  EXPECT_OK(be->create_workspace(ws));
  FieldQuery q{pos, dir, n, density_only};
  EXPECT_OK(be->field_forward(config, p, q, FieldOutput{sigma, rgb}, ws));
  EXPECT_OK(be->field_backward(config, p, q, dd, density_only ? BufferHandle{} : dr, ws, g));
  FieldRun r;
  r.density = be.download<float>(sigma, n);
  if (!density_only) r.rgb = be.download<float>(rgb, 3 * n);
  r.gradients = be.download<float>(g, total);
  EXPECT_OK(be->release_workspace(ws));
  return r;
}

// fp32 kernels: sigma/rgb within 1e-5, gradients within 1e-4 of each block's largest magnitude.
// TF32 tensor cores (forward products only): inputs rounded to a 10-bit mantissa (relative 4.9e-4
// per operand) through four layers, so 1e-2 for outputs and gradients.
//
// fused_mlp: the fused kernels (field.cu) instead of one launch per layer, the same bounds: the
// fp32 fused kernel performs the per-layer path's operations (fused multiply-adds over k in
// ascending order, the same expf) and differs from gpu_cpu only in summation order and in the
// atomic order of the weight gradients (one partial sum per 128-sample tile instead of per
// 1024-sample chunk), which the 1e-4-of-the-largest-magnitude gradient bound already covers;
// the TF32 variant rounds the same operands as the per-layer TF32 path. `config` defaults to the
// small test field (8 levels x 2 = 16 encoding inputs); `n` covers tails (5000 = 39 x 128 + 8),
// a single sample, one past a tile, and zero samples (nothing written, gradients stay zero).
void field_parity(bool density_only, bool tensor_cores, bool fused = false, std::uint32_t n = 5000,
                  FieldConfig config = small_config()) {
  REQUIRE_DEVICE_FUSED(cuda, tensor_cores, fused);
  const double out_tol = tensor_cores ? 1e-2 : 1e-5, grad_tol = tensor_cores ? 1e-2 : 1e-4;
  const FieldLayout L = field_layout(config);
  // Larger hash values than the init's 1e-4, so the MLPs see a varied encoding.
  std::vector<float> params = random_floats(L.total, -0.5f, 0.5f, 3);
  for (std::uint64_t i = L.hash_count; i < L.total; ++i) params[i] *= 0.6f;
  std::vector<float> positions = random_floats(3 * n, -0.05f, 1.05f, 4);  // some outside [0,1]^3
  const std::vector<float> directions = random_directions(n, 5);
  const std::vector<float> d_density = random_floats(n, -1, 1, 6), d_rgb = random_floats(3 * n, -1, 1, 7);
  const FieldRun a = run_field(cuda, config, params, positions, directions, d_density, d_rgb, density_only);
  const FieldRun b = run_field(cpu, config, params, positions, directions, d_density, d_rgb, density_only);
  if (n == 0) {
    // No samples: no output, and field_backward adds nothing to the (zeroed) gradients.
    EXPECT_EQ(std::count(a.gradients.begin(), a.gradients.end(), 0.0f), static_cast<std::ptrdiff_t>(L.total));
    EXPECT_EQ(a.gradients, b.gradients);
    return;
  }
  expect_close(a.density, b.density, out_tol, 1e-6, "density");
  if (!density_only) expect_close(a.rgb, b.rgb, out_tol, 1e-6, "rgb");
  auto slice = [](const std::vector<float>& v, std::uint64_t begin, std::uint64_t end) {
    return std::vector<float>(v.begin() + begin, v.begin() + end);
  };
  for (int l = 0; l < config.grid.levels; ++l) {
    const std::uint64_t end = l + 1 < config.grid.levels ? L.level_offset[l + 1] : L.hash_count;
    expect_close(slice(a.gradients, L.level_offset[l], end), slice(b.gradients, L.level_offset[l], end), grad_tol,
                 1e-9, "hash gradients level " + std::to_string(l));
  }
  expect_close(slice(a.gradients, L.density_w0, L.density_w1), slice(b.gradients, L.density_w0, L.density_w1), grad_tol,
               1e-9, "density_w0 gradients");
  expect_close(slice(a.gradients, L.density_w1, L.color_w[0]), slice(b.gradients, L.density_w1, L.color_w[0]), grad_tol,
               1e-9, "density_w1 gradients");
  if (!density_only)
    for (std::size_t k = 0; k < L.color_w.size(); ++k) {
      const std::uint64_t end = k + 1 < L.color_w.size() ? L.color_w[k + 1] : L.total;
      expect_close(slice(a.gradients, L.color_w[k], end), slice(b.gradients, L.color_w[k], end), grad_tol, 1e-9,
                   "color_w[" + std::to_string(k) + "] gradients");
    }
}

TEST(GpuCudaParity, FieldForwardAndBackward) { field_parity(false, false); }
TEST(GpuCudaParity, FieldForwardAndBackwardDensityOnly) { field_parity(true, false); }
TEST(GpuCudaParity, FieldForwardAndBackwardOnTensorCores) { field_parity(false, true); }

// The fused MLP (fused_mlp: true), fp32 and TF32, on the inputs above; then the tails.
TEST(GpuCudaParity, FusedFieldForwardAndBackward) { field_parity(false, false, true); }
TEST(GpuCudaParity, FusedFieldForwardAndBackwardDensityOnly) { field_parity(true, false, true); }
TEST(GpuCudaParity, FusedFieldForwardAndBackwardOnTensorCores) { field_parity(false, true, true); }
TEST(GpuCudaParity, FusedFieldTailsAndZeroSamples) {
  for (const std::uint32_t n : {1u, 127u, 129u, 0u}) {
    SCOPED_TRACE("n = " + std::to_string(n));
    field_parity(false, false, true, n);
    field_parity(false, true, true, n);
    if (HasFatalFailure() || IsSkipped()) return;
  }
}
// The default encoding width (16 levels x 2 = 32 inputs) with a small table.
TEST(GpuCudaParity, FusedFieldWithThirtyTwoEncodingInputs) {
  FieldConfig config = small_config();
  config.grid.levels = 16;
  config.grid.per_level_scale = 1.25;
  field_parity(false, false, true, 3000, config);
  if (IsSkipped()) return;
  field_parity(false, true, true, 3000, config);
}

// Input gradients for photometric pose refinement (compute_backend.h's field_backward_inputs and
// ray_gradients): dL/d(position, direction) and their per-ray chain as gpu_cpu (fp32 sums in
// another order: 1e-4 of the largest magnitude), and the parameter gradients unchanged.
void input_gradient_parity(bool fused) {
  REQUIRE_DEVICE_FUSED(cuda, false, fused);
  const FieldConfig config = small_config();
  const FieldLayout L = field_layout(config);
  std::vector<float> params = random_floats(L.total, -0.5f, 0.5f, 13);
  for (std::uint64_t i = L.hash_count; i < L.total; ++i) params[i] *= 0.6f;
  const std::uint32_t rays = 300, per_ray = 10, n = rays * per_ray;
  const std::vector<float> positions = random_floats(3 * n, -0.05f, 1.05f, 14), directions = random_directions(n, 15);
  const std::vector<float> d_density = random_floats(n, -1, 1, 16), d_rgb = random_floats(3 * n, -1, 1, 17);
  const std::vector<float> t = random_floats(n, 0.1f, 2.0f, 18);
  std::vector<std::uint32_t> ranges(2 * rays);
  for (std::uint32_t r = 0; r < rays; ++r) {
    ranges[2 * r] = r * per_ray;
    ranges[2 * r + 1] = r % 7 == 3 ? 0 : per_ray;
  }
  std::vector<float> out[2][5];
  Backend* backends[2] = {&cuda, &cpu};
  for (int k = 0; k < 2; ++k) {
    Backend& be = *backends[k];
    BufferHandle p = be.upload(params), pos = be.upload(positions), dir = be.upload(directions);
    BufferHandle sigma = be.zeros<float>(n), rgb = be.zeros<float>(3 * n), g = be.zeros<float>(L.total);
    BufferHandle gp = be.zeros<float>(3 * n), gd = be.zeros<float>(3 * n);
    WorkspaceHandle ws;
    EXPECT_OK(be->create_workspace(ws));
    const FieldQuery q{pos, dir, n, false};
    EXPECT_OK(be->field_forward(config, p, q, FieldOutput{sigma, rgb}, ws));
    EXPECT_OK(be->field_backward_inputs(config, p, q, be.upload(d_density), be.upload(d_rgb), ws, g,
                                        FieldInputGradients{gp, gd}));
    SampleBatch samples{pos, dir, be.upload(t), be.upload(t), be.upload(ranges), n};
    RayGradients rg{be.zeros<float>(3 * rays), be.zeros<float>(3 * rays)};
    EXPECT_OK(be->ray_gradients(samples, rays, gp, gd, rg));
    out[k][0] = be.download<float>(gp, 3 * n);
    out[k][1] = be.download<float>(gd, 3 * n);
    out[k][2] = be.download<float>(g, L.total);
    out[k][3] = be.download<float>(rg.d_origins, 3 * rays);
    out[k][4] = be.download<float>(rg.d_directions, 3 * rays);
    EXPECT_OK(be->release_workspace(ws));
  }
  const char* names[5] = {"d_positions", "d_directions", "parameter gradients", "ray d_origins", "ray d_directions"};
  for (int i = 0; i < 5; ++i) expect_close(out[0][i], out[1][i], 1e-4, 1e-9, names[i]);
}

TEST(GpuCudaParity, InputGradientsAndRayGradients) { input_gradient_parity(false); }
TEST(GpuCudaParity, FusedInputGradientsAndRayGradients) { input_gradient_parity(true); }

TEST(GpuCudaParity, CameraAndTrainingRays) {
  REQUIRE_DEVICE(cuda);
  const std::uint32_t w = 64, h = 48;
  std::vector<RayFrame> frames = {test_frame(w, h, 0.2f, false), test_frame(w, h, 1.4f, true)};
  std::vector<std::uint8_t> images;
  for (int f = 0; f < 2; ++f) {
    frames[f].pixel_offset = images.size();
    for (std::uint32_t i = 0; i < 4 * w * h; ++i) images.push_back(static_cast<std::uint8_t>((i * 7 + f * 13) & 255));
  }
  // Depth for frame 1 (some zero pixels).
  frames[1].depth_offset = images.size();
  for (std::uint32_t i = 0; i < w * h; ++i) {
    const float z = (i % 5 == 0) ? 0.0f : 0.5f + 0.001f * i;
    const auto* bytes = reinterpret_cast<const std::uint8_t*>(&z);
    images.insert(images.end(), bytes, bytes + 4);
  }
  auto run = [&](Backend& be, std::vector<float>& out) {
    std::vector<std::uint8_t> fb(frames.size() * sizeof(RayFrame));
    std::memcpy(fb.data(), frames.data(), fb.size());
    BufferHandle frames_buffer = be.upload(fb), image_buffer = be.upload(images);
    const std::uint32_t n = 3000;
    TrainingRays tr{{be.zeros<float>(3 * n), be.zeros<float>(3 * n), n}, be.zeros<float>(4 * n), be.zeros<float>(n),
                    be.zeros<std::uint32_t>(n)};
    EXPECT_OK(be->sample_training_rays(frames_buffer, 2, image_buffer, n, 99, tr));
    const std::uint32_t m = w * h - 10;
    RayBatch cam{be.zeros<float>(3 * m), be.zeros<float>(3 * m), m};
    EXPECT_OK(be->camera_rays(frames[1], 10, m, cam));
    out.clear();
    for (BufferHandle b : {tr.rays.origins, tr.rays.directions}) {
      auto v = be.download<float>(b, 3 * n);
      out.insert(out.end(), v.begin(), v.end());
    }
    auto rgba = be.download<float>(tr.target_rgba, 4 * n);
    auto depth = be.download<float>(tr.target_depth, n);
    auto index = be.download<std::uint32_t>(tr.ray_frame, n);
    out.insert(out.end(), rgba.begin(), rgba.end());
    out.insert(out.end(), depth.begin(), depth.end());
    for (std::uint32_t i : index) out.push_back(static_cast<float>(i));
    for (BufferHandle b : {cam.origins, cam.directions}) {
      auto v = be.download<float>(b, 3 * m);
      out.insert(out.end(), v.begin(), v.end());
    }
  };
  std::vector<float> a, b;
  run(cuda, a);
  run(cpu, b);
  // Same fp32 operations without contraction: identical up to 1e-6 (sqrt and division are
  // correctly rounded on both).
  expect_close(a, b, 1e-6, 1.0, "rays");
}

struct MarchOut {
  MarchResult result;
  std::vector<float> positions, t, dt;
  std::vector<std::uint32_t> ranges;
};

MarchOut run_march(Backend& be, const MarchConfig& mc, std::uint32_t capacity, int R, int cascades) {
  const std::vector<std::uint8_t> bits = sphere_bits(R, cascades);
  OccupancyGrid grid;
  grid.resolution = R;
  grid.cascades = cascades;
  grid.bitfield = be.upload(bits);
  grid.density = be.zeros<float>(static_cast<std::size_t>(cascades) * R * R * R);
  const RayFrame frame = test_frame(48, 40, 0.7f, false);
  const std::uint32_t n = 48 * 40;
  RayBatch rays{be.zeros<float>(3 * n), be.zeros<float>(3 * n), n};
  EXPECT_OK(be->camera_rays(frame, 0, n, rays));
  SampleBatch s{be.zeros<float>(3 * capacity), be.zeros<float>(3 * capacity), be.zeros<float>(capacity),
                be.zeros<float>(capacity), be.zeros<std::uint32_t>(2 * n), capacity};
  MarchOut out;
  EXPECT_OK(be->march_rays(grid, mc, rays, s, out.result));
  out.positions = be.download<float>(s.positions, 3ull * out.result.sample_count);
  out.t = be.download<float>(s.t, out.result.sample_count);
  out.dt = be.download<float>(s.dt, out.result.sample_count);
  out.ranges = be.download<std::uint32_t>(s.ray_ranges, 2 * n);
  return out;
}

TEST(GpuCudaParity, MarchingWithSkipVoxelsJitterCascadesAndCapacity) {
  REQUIRE_DEVICE(cuda);
  struct Case {
    std::uint32_t capacity;
    int cascades;
    bool jitter;
  };
  for (const Case& c : {Case{1 << 20, 1, false}, Case{1 << 20, 3, true}, Case{20000, 2, true}}) {
    SCOPED_TRACE("capacity " + std::to_string(c.capacity) + " cascades " + std::to_string(c.cascades));
    MarchConfig mc;
    mc.jitter = c.jitter;
    mc.seed = 5;
    const MarchOut a = run_march(cuda, mc, c.capacity, 32, c.cascades);
    const MarchOut b = run_march(cpu, mc, c.capacity, 32, c.cascades);
    EXPECT_GT(b.result.sample_count, 0u);
    EXPECT_EQ(a.result.sample_count, b.result.sample_count);
    EXPECT_EQ(a.result.capacity_reached, b.result.capacity_reached);
    EXPECT_EQ(a.ranges, b.ranges);
    if (a.result.sample_count == b.result.sample_count) {
      expect_close(a.positions, b.positions, 0.0, 1.0, "sample positions");
      expect_close(a.t, b.t, 0.0, 1.0, "sample t");
      expect_close(a.dt, b.dt, 0.0, 1.0, "sample dt");
    }
  }
}

TEST(GpuCudaParity, CompositeForwardBackwardAndLosses) {
  REQUIRE_DEVICE(cuda);
  const std::uint32_t rays = 700;
  std::vector<std::uint32_t> ranges;
  std::uint32_t total = 0;
  std::mt19937 rng(8);
  for (std::uint32_t r = 0; r < rays; ++r) {
    const std::uint32_t n = rng() % 40;
    ranges.push_back(total);
    ranges.push_back(n);
    total += n;
  }
  std::vector<float> t(total), dt = random_floats(total, 0.001f, 0.05f, 9);
  for (std::uint32_t r = 0; r < rays; ++r) {
    float at = 0.2f;
    for (std::uint32_t i = ranges[2 * r]; i < ranges[2 * r] + ranges[2 * r + 1]; ++i) {
      t[i] = at;
      at += dt[i];
    }
  }
  const std::vector<float> density = random_floats(total, 0.0f, 80.0f, 10), rgb = random_floats(3 * total, 0, 1, 11);
  const std::vector<float> target = random_floats(4 * rays, 0, 1, 12);
  std::vector<float> target_depth = random_floats(rays, 0.1f, 1.5f, 13);
  for (std::uint32_t r = 0; r < rays; r += 7) target_depth[r] = 0.0f;
  struct Out {
    std::vector<float> rgb, depth, opacity, weights, d_density, d_rgb, d_pred, d_depth;
    double loss[3];
  };
  auto run = [&](Backend& be, Out& o) {
    SampleBatch s{be.zeros<float>(3 * total), be.zeros<float>(3 * total), be.upload(t), be.upload(dt), be.upload(ranges),
                  total};
    BufferHandle sigma = be.upload(density), colour = be.upload(rgb);
    CompositeConfig cc;
    cc.background[0] = 1.0f;
    cc.background[2] = 0.5f;
    CompositeOutput co{be.zeros<float>(3 * rays), be.zeros<float>(rays), be.zeros<float>(rays), be.zeros<float>(total)};
    EXPECT_OK(be->composite_forward(cc, s, rays, sigma, colour, co));
    BufferHandle tgt = be.upload(target), tgt_depth = be.upload(target_depth);
    BufferHandle d_pred = be.zeros<float>(3 * rays), d_depth = be.zeros<float>(rays);
    EXPECT_OK(be->color_loss(LossConfig{}, co.rgb, tgt, rays, d_pred, o.loss[0]));
    LossConfig huber;
    huber.kind = LossKind::huber;
    huber.huber_delta = 0.05f;
    EXPECT_OK(be->depth_loss(huber, 0.3f, co.depth, tgt_depth, rays, d_depth, o.loss[1]));
    BufferHandle scratch = be.zeros<float>(3 * rays);
    EXPECT_OK(be->color_loss(huber, co.rgb, tgt, rays, scratch, o.loss[2]));
    BufferHandle g_sigma = be.zeros<float>(total), g_rgb = be.zeros<float>(3 * total);
    EXPECT_OK(be->composite_backward(cc, s, rays, sigma, colour, co, d_pred, d_depth, g_sigma, g_rgb));
    o.rgb = be.download<float>(co.rgb, 3 * rays);
    o.depth = be.download<float>(co.depth, rays);
    o.opacity = be.download<float>(co.opacity, rays);
    o.weights = be.download<float>(co.weights, total);
    o.d_density = be.download<float>(g_sigma, total);
    o.d_rgb = be.download<float>(g_rgb, 3 * total);
    o.d_pred = be.download<float>(d_pred, 3 * rays);
    o.d_depth = be.download<float>(d_depth, rays);
  };
  Out a, b;
  run(cuda, a);
  run(cpu, b);
  // expf differs by up to 2 ulp; products along a ray carry it to ~1e-6 relative.
  expect_close(a.rgb, b.rgb, 1e-5, 1.0, "ray rgb");
  expect_close(a.depth, b.depth, 1e-5, 1.0, "ray depth");
  expect_close(a.opacity, b.opacity, 1e-5, 1.0, "opacity");
  expect_close(a.weights, b.weights, 1e-5, 1.0, "weights");
  expect_close(a.d_pred, b.d_pred, 1e-4, 1e-6, "d color loss");
  expect_close(a.d_depth, b.d_depth, 1e-4, 1e-6, "d depth loss");
  expect_close(a.d_density, b.d_density, 1e-4, 1e-9, "d sigma");
  expect_close(a.d_rgb, b.d_rgb, 1e-4, 1e-9, "d sample rgb");
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(a.loss[k], b.loss[k], 1e-5 * std::fabs(b.loss[k]) + 1e-12) << "loss " << k;
}

// render_rays (rounds with early ray termination) on gpu_cuda against gpu_cpu's march ->
// field -> composite on the same contrasty field (tables scaled up, log-density row scaled so
// some rays turn opaque within a few samples): the same image within the field's 1e-5 and
// expf's few ulp, and fewer samples than marched.
// The contrasty field of the render tests: gpu_cpu's initialisation (seed 5), hash tables x 2e4,
// the log-density row of the density net's output layer x 12.
std::vector<float> contrasty_params(Backend& cpu, const FieldConfig& config) {
  const FieldLayout L = field_layout(config);
  BufferHandle init = cpu.zeros<float>(L.total);
  EXPECT_OK(cpu->field_init(config, init, 5));
  std::vector<float> params = cpu.download<float>(init, L.total);
  for (std::uint64_t i = 0; i < L.hash_count; ++i) params[i] *= 2e4f;
  for (int k = 0; k < config.density_hidden; ++k) params[L.density_w1 + k] *= 12.0f;
  return params;
}

void render_parity(bool fused) {
  REQUIRE_DEVICE_FUSED(cuda, false, fused);
  const FieldConfig config = small_config();
  const std::vector<float> params = contrasty_params(cpu, config);
  const int R = 32, cascades = 2;
  const std::vector<std::uint8_t> bits = sphere_bits(R, cascades);
  const RayFrame frame = test_frame(64, 48, 0.4f, true);
  const std::uint32_t n = 64 * 48;
  RenderConfig rc;
  rc.march.jitter = true;
  rc.march.seed = 9;
  rc.composite.background[1] = 0.7f;
  rc.round_samples = 4 * n;
  struct Out {
    std::vector<float> rgb, depth, opacity;
    std::uint64_t samples = 0;
  };
  auto grid_on = [&](Backend& be) {
    OccupancyGrid g;
    g.resolution = R;
    g.cascades = cascades;
    g.bitfield = be.upload(bits);
    g.density = be.zeros<float>(static_cast<std::size_t>(cascades) * R * R * R);
    return g;
  };
  auto rounds = [&](Backend& be, Out& o) {
    const OccupancyGrid g = grid_on(be);
    RayBatch rays{be.zeros<float>(3 * n), be.zeros<float>(3 * n), n};
    EXPECT_OK(be->camera_rays(frame, 0, n, rays));
    RenderOutput out{be.zeros<float>(3 * n), be.zeros<float>(n), be.zeros<float>(n)};
    RenderStats stats;
    EXPECT_OK(be->render_rays(config, be.upload(params), g, rc, rays, out, stats));
    o.rgb = be.download<float>(out.rgb, 3 * n);
    o.depth = be.download<float>(out.depth, n);
    o.opacity = be.download<float>(out.opacity, n);
    o.samples = stats.samples;
  };
  Out a, b, ref;
  rounds(cuda, a);
  rounds(cpu, b);
  {
    const OccupancyGrid g = grid_on(cpu);
    const std::uint32_t cap = 1u << 21;
    RayBatch rays{cpu.zeros<float>(3 * n), cpu.zeros<float>(3 * n), n};
    EXPECT_OK(cpu->camera_rays(frame, 0, n, rays));
    SampleBatch s{cpu.zeros<float>(3 * cap), cpu.zeros<float>(3 * cap),  cpu.zeros<float>(cap),
                  cpu.zeros<float>(cap),     cpu.zeros<std::uint32_t>(2 * n), cap};
    MarchResult mr;
    EXPECT_OK(cpu->march_rays(g, rc.march, rays, s, mr));
    BufferHandle sigma = cpu.zeros<float>(cap), rgb = cpu.zeros<float>(3 * cap);
    EXPECT_OK(cpu->field_forward(config, cpu.upload(params), FieldQuery{s.positions, s.directions, mr.sample_count, false},
                                 FieldOutput{sigma, rgb}, {}));
    CompositeOutput co{cpu.zeros<float>(3 * n), cpu.zeros<float>(n), cpu.zeros<float>(n), {}};
    EXPECT_OK(cpu->composite_forward(rc.composite, s, n, sigma, rgb, co));
    ref.rgb = cpu.download<float>(co.rgb, 3 * n);
    ref.depth = cpu.download<float>(co.depth, n);
    ref.opacity = cpu.download<float>(co.opacity, n);
    ref.samples = mr.sample_count;
  }
  EXPECT_EQ(b.rgb, ref.rgb);  // gpu_cpu's rounds are bitwise its reference (test_gpu_cpu)
  expect_close(a.rgb, ref.rgb, 1e-4, 1.0, "render rgb");
  expect_close(a.depth, ref.depth, 1e-4, 1.0, "render depth");
  expect_close(a.opacity, ref.opacity, 1e-4, 1.0, "render opacity");
  EXPECT_LT(a.samples, ref.samples);
  // Same march, same termination rule: the sample counts agree up to rays whose termination
  // flips on a last-ulp transmittance (each worth at most one round of steps).
  EXPECT_NEAR(static_cast<double>(a.samples), static_cast<double>(b.samples), 0.01 * b.samples);
}

TEST(GpuCudaParity, RenderRaysMatchesMarchFieldComposite) { render_parity(false); }
// render_rays' rounds on the fused forward (nothing kept: no activations are written).
TEST(GpuCudaParity, FusedRenderRaysMatchesMarchFieldComposite) { render_parity(true); }

// SDK 1.6's render_rays_readout: gpu_cpu's crossings (checked against the reference path's
// weights in test_gpu_cpu), density-only and with the opacity stop.
TEST(GpuCudaParity, RenderRaysReadoutMatchesGpuCpu) {
  REQUIRE_DEVICE(cuda);
  const FieldConfig config = small_config();
  const std::vector<float> params = contrasty_params(cpu, config);
  const int R = 32, cascades = 2;
  const std::vector<std::uint8_t> bits = sphere_bits(R, cascades);
  const RayFrame frame = test_frame(64, 48, 0.4f, true);
  const std::uint32_t n = 64 * 48;
  RenderConfig rc;
  rc.round_samples = 4 * n;
  struct Out {
    std::vector<float> rgb, depth, opacity, crossing;
  };
  auto run = [&](Backend& be, const RenderReadout& readout_in) {
    OccupancyGrid g;
    g.resolution = R;
    g.cascades = cascades;
    g.bitfield = be.upload(bits);
    g.density = be.zeros<float>(static_cast<std::size_t>(cascades) * R * R * R);
    RayBatch rays{be.zeros<float>(3 * n), be.zeros<float>(3 * n), n};
    EXPECT_OK(be->camera_rays(frame, 0, n, rays));
    // Filled with -1 / 7: a miss must be written as 0, and density-only must leave rgb alone.
    RenderOutput out{be.upload(std::vector<float>(3 * n, 7.0f)), be.zeros<float>(n), be.zeros<float>(n)};
    RenderReadout readout = readout_in;
    readout.depth_at_level = be.upload(std::vector<float>(n, -1.0f));
    RenderStats stats;
    EXPECT_OK(be->render_rays_readout(config, be.upload(params), g, rc, rays, out, readout, stats));
    Out o;
    o.rgb = be.download<float>(out.rgb, 3 * n);
    o.depth = be.download<float>(out.depth, n);
    o.opacity = be.download<float>(out.opacity, n);
    o.crossing = be.download<float>(readout.depth_at_level, n);
    return o;
  };
  for (int mode = 0; mode < 3; ++mode) {  // full, density-only, density-only with a stop at 0.6
    SCOPED_TRACE("mode " + std::to_string(mode));
    RenderReadout readout;
    readout.density_only = mode > 0;
    if (mode == 2) readout.stop_opacity = 0.6f;
    const Out a = run(cuda, readout), b = run(cpu, readout);
    if (mode == 0) {
      expect_close(a.rgb, b.rgb, 1e-4, 1.0, "readout rgb");
    } else {
      EXPECT_EQ(a.rgb, std::vector<float>(3 * n, 7.0f));  // density-only: not written
    }
    EXPECT_EQ(std::count(a.crossing.begin(), a.crossing.end(), -1.0f), 0);  // every ray written
    expect_close(a.depth, b.depth, 1e-4, 1.0, "readout depth");
    expect_close(a.opacity, b.opacity, 1e-4, 1.0, "readout opacity");
    // A ray whose running opacity meets the level within an ulp may cross one sample later on
    // one side: allow a few.
    std::size_t crossed = 0, apart = 0;
    for (std::uint32_t r = 0; r < n; ++r) {
      crossed += b.crossing[r] > 0;
      apart += std::abs(a.crossing[r] - b.crossing[r]) > 1e-4f * std::max(1.0f, std::abs(b.crossing[r]));
    }
    EXPECT_GT(crossed, n / 10);
    EXPECT_LE(apart, n / 100 + 1) << apart << " of " << n << " crossings differ";
  }
}

TEST(GpuCudaParity, AdamStepIsIdentical) {
  REQUIRE_DEVICE(cuda);
  const std::size_t n = 10000;
  std::vector<float> p = random_floats(n, -1, 1, 20), g = random_floats(n, -0.1f, 0.1f, 21);
  for (std::size_t i = 0; i < n; i += 3) g[i] = 0.0f;  // untouched entries must stay untouched
  const std::vector<float> m = random_floats(n, -0.01f, 0.01f, 22), v = random_floats(n, 0, 0.001f, 23);
  auto run = [&](Backend& be) {
    BufferHandle bp = be.upload(p), bg = be.upload(g), bm = be.upload(m), bv = be.upload(v);
    AdamConfig c;
    c.l2 = 1e-4f;
    EXPECT_OK(be->adam_step(c, bp, bg, bm, bv, 100, n - 200, 7));
    std::vector<float> out = be.download<float>(bp, n), mm = be.download<float>(bm, n), vv = be.download<float>(bv, n);
    out.insert(out.end(), mm.begin(), mm.end());
    out.insert(out.end(), vv.begin(), vv.end());
    return out;
  };
  expect_close(run(cuda), run(cpu), 1e-6, 1.0, "adam params and moments");
}

TEST(GpuCudaParity, OccupancyGridAndTriangulationCounters) {
  REQUIRE_DEVICE(cuda);
  const int R = 32, cascades = 2;
  const std::size_t cells = static_cast<std::size_t>(cascades) * R * R * R;
  const std::vector<std::uint8_t> bits = sphere_bits(R, cascades);
  const std::vector<float> grid_density = random_floats(cells, 0, 20, 30);
  const std::vector<float> points = random_floats(3 * 3000, -0.4f, 1.4f, 31);
  const std::vector<float> weights = random_floats(3000, 0, 0.2f, 32);
  struct Out {
    std::uint32_t count = 0;
    std::vector<float> positions, density;
    std::vector<std::uint32_t> cells, counters;
    std::vector<std::uint8_t> bits;
  };
  auto run = [&](Backend& be, Out& o) {
    OccupancyGrid grid;
    grid.resolution = R;
    grid.cascades = cascades;
    grid.bitfield = be.upload(bits);
    grid.density = be.upload(grid_density);
    const std::uint32_t uniform = 4000, occupied = 3000;
    BufferHandle pos = be.zeros<float>(3 * (uniform + occupied)), cell = be.zeros<std::uint32_t>(uniform + occupied);
    EXPECT_OK(be->occupancy_sample_cells(grid, uniform, occupied, 77, pos, cell, o.count));
    o.positions = be.download<float>(pos, 3ull * o.count);
    o.cells = be.download<std::uint32_t>(cell, o.count);
    // Densities of the sampled cells (with one NaN, ignored by both).
    std::vector<float> sampled = random_floats(o.count, 0, 40, 33);
    if (!sampled.empty()) sampled[5] = std::nanf("");
    BufferHandle sd = be.upload(sampled);
    OccupancyUpdateConfig uc;
    EXPECT_OK(be->occupancy_update(grid, uc, cell, sd, o.count));
    o.density = be.download<float>(grid.density, cells);
    o.bits = be.download<std::uint8_t>(grid.bitfield, cells / 8);
    BufferHandle counters = be.zeros<std::uint32_t>(cells), pts = be.upload(points), w = be.upload(weights);
    SampleBatch s{pts, {}, {}, {}, {}, 3000};
    EXPECT_OK(be->triangulation_accumulate(grid, counters, s, w, 3000, 0.1f));
    EXPECT_OK(be->triangulation_boost(grid, counters, pts, 500, 1000));
    o.counters = be.download<std::uint32_t>(counters, cells);
  };
  Out a, b;
  run(cuda, a);
  run(cpu, b);
  EXPECT_EQ(a.count, b.count);
  EXPECT_EQ(a.cells, b.cells);
  expect_close(a.positions, b.positions, 0.0, 1.0, "cell positions");
  expect_close(a.density, b.density, 0.0, 1.0, "grid density");
  EXPECT_EQ(a.bits, b.bits);
  EXPECT_EQ(a.counters, b.counters);
}

// SDK 1.5's training-step helpers: gpu_cpu's results (checked against hand-worked values in
// test_gpu_cpu) up to summation order.
TEST(GpuCudaParity, TrainingStepHelpers) {
  REQUIRE_DEVICE(cuda);
  const int R = 32, cascades = 2;
  const std::size_t cells = static_cast<std::size_t>(cascades) * R * R * R;
  const std::vector<float> grid_density = random_floats(cells, 0, 20, 40);
  std::vector<std::uint8_t> keep(cells / 8), excluded(cells / 8);
  {
    std::mt19937 rng(41);
    for (auto& k : keep) k = static_cast<std::uint8_t>(rng() & rng());  // about a quarter of the bits
    for (auto& e : excluded) e = static_cast<std::uint8_t>(rng());
  }
  const std::uint32_t rays = 3000, frames = 7, samples = 20000;
  std::vector<std::uint32_t> ray_frame(rays);
  for (std::uint32_t r = 0; r < rays; ++r) ray_frame[r] = (r * 2654435761u) % (frames + 2);  // some beyond
  const std::vector<float> rgb = random_floats(3 * rays, 0, 1, 42), d_corrected = random_floats(3 * rays, -1, 1, 43);
  std::vector<float> affine = random_floats(6 * frames, -0.05f, 0.05f, 44);
  for (std::uint32_t f = 0; f < frames; ++f)
    for (int c = 0; c < 3; ++c) affine[6 * f + c] += 1.0f;
  const std::vector<float> t = random_floats(samples, 0, 1.5f, 45), dd = random_floats(samples, -1, 1, 46),
                           dr = random_floats(3 * samples, -1, 1, 47);
  struct Out {
    std::vector<OccupancyFinalizeResult> finalized;
    std::vector<std::uint8_t> bits;
    std::vector<float> corrected, d_rgb, d_affine, d_density, d_sample_rgb, mean, density;
    std::vector<std::uint32_t> frame_rays;
  };
  auto run = [&](Backend& be, Out& o) {
    OccupancyGrid grid;
    grid.resolution = R;
    grid.cascades = cascades;
    grid.density = be.upload(grid_density);
    grid.bitfield = be.zeros<std::uint8_t>(cells / 8);
    const BufferHandle keep_b = be.upload(keep), excluded_b = be.upload(excluded);
    OccupancyFinalizeConfig c;
    c.sigma_threshold = 15.0f;
    for (const bool adaptive : {true, false}) {
      c.adaptive = adaptive;
      OccupancyFinalizeResult r;
      EXPECT_OK(be->occupancy_finalize(grid, c, keep_b, excluded_b, r));
      o.finalized.push_back(r);
    }
    c.adaptive = true;
    c.sigma_threshold = 5.0f;  // below the mean (about 10)
    c.sigma_floor = 6.0f;
    OccupancyFinalizeResult r;
    EXPECT_OK(be->occupancy_finalize(grid, c, {}, {}, r));
    o.finalized.push_back(r);
    std::vector<std::uint32_t> marks;
    for (std::uint32_t i = 0; i < 5000; ++i) marks.push_back((i * 2654435761u) % static_cast<std::uint32_t>(cells));
    EXPECT_OK(be->occupancy_mark_cells(grid, be.upload(marks), 5000, 12.5f));
    o.bits = be.download<std::uint8_t>(grid.bitfield, cells / 8);
    o.density = be.download<float>(grid.density, cells);

    const ColorAffine a{be.upload(rgb), be.upload(ray_frame), be.upload(affine), rays, frames};
    const BufferHandle corrected = be.zeros<float>(3 * rays), d = be.upload(d_corrected);
    EXPECT_OK(be->color_affine_forward(a, corrected));
    const ColorAffineGradients g{be.zeros<float>(6 * frames), be.zeros<std::uint32_t>(frames)};
    EXPECT_OK(be->color_affine_backward(a, d, g));
    o.corrected = be.download<float>(corrected, 3 * rays);
    o.d_rgb = be.download<float>(d, 3 * rays);
    o.d_affine = be.download<float>(g.d_frame_affine, 6 * frames);
    o.frame_rays = be.download<std::uint32_t>(g.frame_rays, frames);

    SampleBatch batch;
    batch.t = be.upload(t);
    const BufferHandle bdd = be.upload(dd), bdr = be.upload(dr), mean = be.zeros<float>(1);
    EXPECT_OK(be->scale_near_gradients(batch, samples, 0.6f, bdd, bdr, mean));
    o.d_density = be.download<float>(bdd, samples);
    o.d_sample_rgb = be.download<float>(bdr, 3 * samples);
    o.mean = be.download<float>(mean, 1);
  };
  Out a, b;
  run(cuda, a);
  run(cpu, b);
  ASSERT_EQ(a.finalized.size(), b.finalized.size());
  for (std::size_t i = 0; i < a.finalized.size(); ++i) {
    EXPECT_EQ(a.finalized[i].occupied_cells, b.finalized[i].occupied_cells) << "finalize " << i;
    EXPECT_NEAR(a.finalized[i].mean_density, b.finalized[i].mean_density, 1e-9 * b.finalized[i].mean_density + 1e-12)
        << "finalize " << i;
    EXPECT_EQ(a.finalized[i].threshold, b.finalized[i].threshold) << "finalize " << i;
  }
  EXPECT_EQ(a.bits, b.bits);
  expect_close(a.density, b.density, 0.0, 1.0, "grid density after marking cells");
  expect_close(a.corrected, b.corrected, 0.0, 1.0, "affine-corrected colours");
  expect_close(a.d_rgb, b.d_rgb, 0.0, 1.0, "dL/dC");
  expect_close(a.d_affine, b.d_affine, 1e-5, 1.0, "per-frame dL/d(s, b)");
  EXPECT_EQ(a.frame_rays, b.frame_rays);
  expect_close(a.d_density, b.d_density, 0.0, 1.0, "near-scaled dL/dsigma");
  expect_close(a.d_sample_rgb, b.d_sample_rgb, 0.0, 1.0, "near-scaled dL/drgb");
  expect_close(a.mean, b.mean, 1e-6, 1.0, "mean near factor");
}

// Inference without a workspace runs in chunks of 2^18 samples with one chunk's scratch: a query
// of 3 x 2^18 + 77 samples gives what a workspace forward gives (bitwise: each sample's outputs
// depend on that sample only) and leaves exactly the scratch a 2^18 query leaves (the whole
// query at once took ~1 KB a sample, 11-17 GB for nerf_map's first occupancy updates).
TEST(GpuCudaMemory, InferenceWithoutAWorkspaceRunsInChunksOfBoundedScratch) {
  for (const bool density_only : {true, false}) {
    SCOPED_TRACE(density_only ? "density only" : "density and colour");
    Backend cuda("gpu_cuda");
    if (cuda.configure_status.code() == StatusCode::unavailable)
      GTEST_SKIP() << "no CUDA device: " << cuda.configure_status.message();
    ASSERT_TRUE(cuda.configure_status.is_ok()) << cuda.configure_status.to_string();
    const FieldConfig config = small_config();
    const std::uint64_t total = field_layout(config).total;
    BufferHandle params = cuda.zeros<float>(total);
    EXPECT_OK(cuda->field_init(config, params, 3));
    auto used_after = [&](std::uint32_t n, std::vector<float>& sigma_out, std::vector<float>& rgb_out) {
      BufferHandle pos = cuda.upload(random_floats(3 * std::size_t{n}, 0, 1, 5));
      BufferHandle dir = cuda.upload(random_directions(n, 6));
      BufferHandle sigma = cuda.zeros<float>(n), rgb = cuda.zeros<float>(3 * std::size_t{n});
      EXPECT_OK(cuda->field_forward(config, params, FieldQuery{pos, dir, n, density_only}, FieldOutput{sigma, rgb}, {}));
      sigma_out = cuda.download<float>(sigma, n);
      rgb_out = cuda.download<float>(rgb, 3 * std::size_t{n});
      // Against a forward that keeps its activations in a workspace (one call, no chunks).
      WorkspaceHandle ws;
      EXPECT_OK(cuda->create_workspace(ws));
      BufferHandle sigma_ws = cuda.zeros<float>(n), rgb_ws = cuda.zeros<float>(3 * std::size_t{n});
      EXPECT_OK(cuda->field_forward(config, params, FieldQuery{pos, dir, n, density_only}, FieldOutput{sigma_ws, rgb_ws}, ws));
      EXPECT_EQ(cuda.download<float>(sigma_ws, n), sigma_out);
      if (!density_only) {
        EXPECT_EQ(cuda.download<float>(rgb_ws, 3 * std::size_t{n}), rgb_out);
      }
      EXPECT_OK(cuda->release_workspace(ws));
      for (BufferHandle b : {pos, dir, sigma, rgb, sigma_ws, rgb_ws}) EXPECT_OK(cuda->release(b));
      MemoryUsage after;
      EXPECT_OK(cuda->memory_usage(after));
      return after.used_bytes;  // the parameters and the stream scratch left allocated
    };
    std::vector<float> sigma, rgb;
    const std::uint64_t one_chunk = used_after(1u << 18, sigma, rgb);
    const std::uint64_t three_chunks = used_after((3u << 18) + 77, sigma, rgb);
    EXPECT_GT(one_chunk, total * sizeof(float));  // a chunk's scratch stays for the next query
    EXPECT_EQ(three_chunks, one_chunk);           // and does not grow with the query
  }
}

// A workspace whose regrow failed (the cap) is invalid: the backward on it is refused with a
// status, not run on the storage grow had already freed.
TEST(GpuCudaMemory, AWorkspaceWhoseForwardFailedIsRefusedByTheBackward) {
  Backend cuda("gpu_cuda", 64);  // 64 MiB cap
  if (cuda.configure_status.code() == StatusCode::unavailable)
    GTEST_SKIP() << "no CUDA device: " << cuda.configure_status.message();
  ASSERT_TRUE(cuda.configure_status.is_ok()) << cuda.configure_status.to_string();
  const FieldConfig config = small_config();
  const std::uint64_t total = field_layout(config).total;
  BufferHandle params = cuda.zeros<float>(total), gradients = cuda.zeros<float>(total);
  EXPECT_OK(cuda->field_init(config, params, 3));
  const std::uint32_t small = 1024, large = 1u << 17;  // ~1 KB a sample: the large forward exceeds the cap
  BufferHandle pos = cuda.upload(random_floats(3 * std::size_t{large}, 0, 1, 5));
  BufferHandle dir = cuda.upload(random_directions(large, 6));
  BufferHandle sigma = cuda.zeros<float>(large), rgb = cuda.zeros<float>(3 * std::size_t{large});
  WorkspaceHandle ws;
  EXPECT_OK(cuda->create_workspace(ws));
  EXPECT_OK(cuda->field_forward(config, params, FieldQuery{pos, dir, small, false}, FieldOutput{sigma, rgb}, ws));
  EXPECT_OK(cuda->field_backward(config, params, FieldQuery{pos, dir, small, false}, sigma, rgb, ws, gradients));
  const Status grown = cuda->field_forward(config, params, FieldQuery{pos, dir, large, false}, FieldOutput{sigma, rgb}, ws);
  ASSERT_EQ(grown.code(), StatusCode::out_of_memory) << grown.to_string();
  const Status backward = cuda->field_backward(config, params, FieldQuery{pos, dir, small, false}, sigma, rgb, ws, gradients);
  EXPECT_FALSE(backward.is_ok());
  EXPECT_NE(backward.code(), StatusCode::internal) << backward.to_string();
  EXPECT_OK(cuda->synchronize({}));  // the device is still usable
}

// A device-level allocation failure is reported once, by the call that failed: the next kernel
// launch does not report it again as its own (the runtime keeps it as the thread's last error).
TEST(GpuCudaBadInput, AFailedDeviceAllocationIsNotReportedAgainByTheNextLaunch) {
  Backend cuda("gpu_cuda");
  if (cuda.configure_status.code() == StatusCode::unavailable)
    GTEST_SKIP() << "no CUDA device: " << cuda.configure_status.message();
  ASSERT_TRUE(cuda.configure_status.is_ok()) << cuda.configure_status.to_string();
  BufferHandle huge;
  const Status s = cuda->alloc(std::size_t{1} << 52, huge);  // 4 PiB: cudaMalloc fails
  EXPECT_EQ(s.code(), StatusCode::out_of_memory) << s.to_string();
  const FieldConfig config = small_config();
  BufferHandle params = cuda.zeros<float>(field_layout(config).total);
  EXPECT_OK(cuda->field_init(config, params, 3));
  EXPECT_OK(cuda->synchronize({}));
}

// The current device is per host thread: a backend configured on one thread and called from
// another (the host configures, the map's worker trains) must still run on its own device. With
// device 0 the runtime's default hides a slip, so this needs a second device.
TEST(GpuCudaPlugin, ASecondDeviceIsUsedFromAnyThread) {
  Backend probe("gpu_cuda");
  if (probe.configure_status.code() == StatusCode::unavailable)
    GTEST_SKIP() << "no CUDA device: " << probe.configure_status.message();
  PluginPtr<ComputeBackend> cuda = registry().create_compute("gpu_cuda");
  test::TestHost host;
  ParamSet params;
  params.set("device", std::int64_t{1});
  params.set("memory_limit_mb", std::int64_t{0});
  params.set("tensor_cores", false);
  params.set("fused_mlp", false);
  const Status configured = cuda->configure(params, host);
  if (configured.code() == StatusCode::unavailable) GTEST_SKIP() << "one CUDA device: " << configured.message();
  ASSERT_TRUE(configured.is_ok()) << configured.to_string();
  Backend cpu("gpu_cpu");
  const FieldConfig config = small_config();
  const std::uint64_t total = field_layout(config).total;
  const std::uint32_t n = 4096;
  std::vector<float> sigma_cuda, sigma_cpu;
  std::thread worker([&] {
    BufferHandle p, pos, dir, sigma, rgb;
    EXPECT_OK(cuda->alloc(total * sizeof(float), p));
    EXPECT_OK(cuda->field_init(config, p, 3));
    const std::vector<float> positions = random_floats(3 * n, 0, 1, 5), directions = random_directions(n, 6);
    EXPECT_OK(cuda->alloc(positions.size() * sizeof(float), pos));
    EXPECT_OK(cuda->alloc(directions.size() * sizeof(float), dir));
    EXPECT_OK(cuda->alloc(n * sizeof(float), sigma));
    EXPECT_OK(cuda->alloc(3 * n * sizeof(float), rgb));
    EXPECT_OK(cuda->upload(pos, 0, positions.data(), positions.size() * sizeof(float)));
    EXPECT_OK(cuda->upload(dir, 0, directions.data(), directions.size() * sizeof(float)));
    EXPECT_OK(cuda->field_forward(config, p, FieldQuery{pos, dir, n, false}, FieldOutput{sigma, rgb}, {}));
    sigma_cuda.resize(n);
    EXPECT_OK(cuda->download(sigma, 0, sigma_cuda.data(), n * sizeof(float)));
  });
  worker.join();
  BufferHandle p = cpu.zeros<float>(total);
  EXPECT_OK(cpu->field_init(config, p, 3));
  BufferHandle pos = cpu.upload(random_floats(3 * n, 0, 1, 5)), dir = cpu.upload(random_directions(n, 6));
  BufferHandle sigma = cpu.zeros<float>(n), rgb = cpu.zeros<float>(3 * n);
  EXPECT_OK(cpu->field_forward(config, p, FieldQuery{pos, dir, n, false}, FieldOutput{sigma, rgb}, {}));
  sigma_cpu = cpu.download<float>(sigma, n);
  expect_close(sigma_cuda, sigma_cpu, 1e-4, 1e-6, "sigma on device 1 from another thread");
  EXPECT_OK(cuda->stop());
}

TEST(GpuCudaMemory, UsagePeakAndCap) {
  Backend cuda("gpu_cuda", 1);  // 1 MiB cap
  if (cuda.configure_status.code() == StatusCode::unavailable)
    GTEST_SKIP() << "no CUDA device: " << cuda.configure_status.message();
  ASSERT_TRUE(cuda.configure_status.is_ok()) << cuda.configure_status.to_string();
  BufferHandle a, b, c;
  EXPECT_OK(cuda->alloc(600 << 10, a));
  MemoryUsage u;
  EXPECT_OK(cuda->memory_usage(u));
  EXPECT_EQ(u.used_bytes, 600u << 10);
  EXPECT_EQ(u.limit_bytes, 1u << 20);
  const Status s = cuda->alloc(600 << 10, b);
  EXPECT_EQ(s.code(), StatusCode::out_of_memory) << s.to_string();
  EXPECT_OK(cuda->release(a));
  EXPECT_OK(cuda->alloc(300 << 10, c));
  EXPECT_OK(cuda->memory_usage(u));
  EXPECT_EQ(u.used_bytes, 300u << 10);
  EXPECT_EQ(u.peak_bytes, 600u << 10);
}

TEST(GpuCudaBadInput, ClearStatusesInsteadOfCrashes) {
  Backend cuda("gpu_cuda");
  if (cuda.configure_status.code() == StatusCode::unavailable)
    GTEST_SKIP() << "no CUDA device: " << cuda.configure_status.message();
  BufferHandle small = cuda.zeros<float>(4);
  FieldQuery q{small, small, 100, false};
  EXPECT_EQ(cuda->field_forward(small_config(), small, q, FieldOutput{small, small}, {}).code(),
            StatusCode::invalid_argument);
  FieldConfig bad = small_config();
  bad.grid.features_per_level = 3;
  EXPECT_EQ(cuda->field_init(bad, small, 1).code(), StatusCode::invalid_argument);
  EXPECT_EQ(cuda->upload(BufferHandle{999}, 0, &q, 4).code(), StatusCode::invalid_argument);
  EXPECT_EQ(cuda->download(small, 8, &q, 16).code(), StatusCode::invalid_argument);
  EXPECT_EQ(cuda->adam_step(AdamConfig{}, small, small, small, small, 0, 4, 0).code(), StatusCode::invalid_argument);
  OccupancyGrid grid;
  grid.resolution = 8;
  grid.bitfield = cuda.zeros<std::uint8_t>(64);
  grid.density = cuda.zeros<float>(512);
  BufferHandle cells = cuda.upload(std::vector<std::uint32_t>{1, 2, 9999});
  BufferHandle d = cuda.zeros<float>(3);
  const Status s = cuda->occupancy_update(grid, OccupancyUpdateConfig{}, cells, d, 3);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("cells[2] = 9999"), std::string::npos) << s.message();
}

// A short training run on a coloured sphere seen from four views: both backends from the same
// init and seeds must reach gpu_cpu's end-to-end bound (PSNR > 20 dB, +8 dB over the start).
double train_sphere(Backend& be, double& psnr_first) {
  FieldConfig config = small_config();
  config.grid.log2_table_size = 15;
  config.grid.per_level_scale = 1.5;
  const FieldLayout L = field_layout(config);
  BufferHandle params = be.zeros<float>(L.total), grads = be.zeros<float>(L.total);
  BufferHandle m1 = be.zeros<float>(L.total), m2 = be.zeros<float>(L.total);
  EXPECT_OK(be->field_init(config, params, 1));
  const int R = 32;
  OccupancyGrid grid;
  grid.resolution = R;
  grid.cascades = 1;
  grid.bitfield = be.upload(sphere_bits(R, 1));
  grid.density = be.zeros<float>(R * R * R);
  const std::uint32_t w = 40, h = 40;
  std::vector<RayFrame> frames;
  std::vector<std::uint8_t> images;
  for (int v = 0; v < 4; ++v) {
    RayFrame f = test_frame(w, h, v * 1.5708f + 0.3f, false);
    f.pixel_offset = images.size();
    for (std::uint32_t py = 0; py < h; ++py)
      for (std::uint32_t px = 0; px < w; ++px) {
        // Analytic image: ray through the pixel, first hit on the sphere, colour from its normal.
        const float xd = (px - f.cx) / f.fx, yd = (py - f.cy) / f.fy;
        const float inv = 1.0f / std::sqrt(xd * xd + yd * yd + 1.0f);
        const float dc[3] = {xd * inv, yd * inv, inv};
        float d[3], oc[3], b = 0, c2 = 0;
        for (int r = 0; r < 3; ++r) {
          d[r] = f.R_field_cam[3 * r] * dc[0] + f.R_field_cam[3 * r + 1] * dc[1] + f.R_field_cam[3 * r + 2] * dc[2];
          oc[r] = f.t_field_cam[r] - kCentre[r];
        }
        for (int r = 0; r < 3; ++r) {
          b += oc[r] * d[r];
          c2 += oc[r] * oc[r];
        }
        const float disc = b * b - (c2 - kRadius * kRadius);
        float rgb[3] = {0, 0, 0};
        if (disc > 0) {
          const float th = -b - std::sqrt(disc);
          for (int k = 0; k < 3; ++k) rgb[k] = 0.5f + 0.5f * (oc[k] + th * d[k]) / kRadius;
        }
        for (int k = 0; k < 3; ++k)
          images.push_back(static_cast<std::uint8_t>(std::lround(255 * std::min(std::max(rgb[k], 0.0f), 1.0f))));
        images.push_back(255);
      }
    frames.push_back(f);
  }
  std::vector<std::uint8_t> fb(frames.size() * sizeof(RayFrame));
  std::memcpy(fb.data(), frames.data(), fb.size());
  BufferHandle frames_buffer = be.upload(fb), img = be.upload(images);
  const std::uint32_t n = 1024, cap = 1 << 17;
  TrainingRays tr{{be.zeros<float>(3 * n), be.zeros<float>(3 * n), n}, be.zeros<float>(4 * n), {}, {}};
  SampleBatch s{be.zeros<float>(3 * cap), be.zeros<float>(3 * cap), be.zeros<float>(cap), be.zeros<float>(cap),
                be.zeros<std::uint32_t>(2 * n), cap};
  WorkspaceHandle ws;
  EXPECT_OK(be->create_workspace(ws));
  BufferHandle sigma = be.zeros<float>(cap), rgb = be.zeros<float>(3 * cap);
  BufferHandle d_sigma = be.zeros<float>(cap), d_rgb = be.zeros<float>(3 * cap), d_ray = be.zeros<float>(3 * n);
  CompositeOutput co{be.zeros<float>(3 * n), {}, {}, {}};
  AdamConfig adam;
  adam.learning_rate = 2e-2f;
  double first_loss = 0, last_loss = 0;
  const int steps = 150;
  for (int step = 1; step <= steps; ++step) {
    EXPECT_OK(be->sample_training_rays(frames_buffer, 4, img, n, step, tr));
    MarchConfig mc;
    mc.min_step = 1.7320508f / 256.0f;
    mc.jitter = true;
    mc.seed = step;
    MarchResult mr;
    EXPECT_OK(be->march_rays(grid, mc, tr.rays, s, mr));
    FieldQuery q{s.positions, s.directions, mr.sample_count, false};
    EXPECT_OK(be->field_forward(config, params, q, FieldOutput{sigma, rgb}, ws));
    EXPECT_OK(be->composite_forward(CompositeConfig{}, s, n, sigma, rgb, co));
    double loss = 0;
    EXPECT_OK(be->color_loss(LossConfig{}, co.rgb, tr.target_rgba, n, d_ray, loss));
    EXPECT_OK(be->composite_backward(CompositeConfig{}, s, n, sigma, rgb, co, d_ray, {}, d_sigma, d_rgb));
    EXPECT_OK(be->fill_zero(grads, 0, L.total * sizeof(float)));
    EXPECT_OK(be->field_backward(config, params, q, d_sigma, d_rgb, ws, grads));
    EXPECT_OK(be->adam_step(adam, params, grads, m1, m2, 0, L.total, step));
    if (step <= 5) first_loss += loss / 5;
    if (step > steps - 10) last_loss += loss / 10;
  }
  psnr_first = -10 * std::log10(first_loss);
  return -10 * std::log10(last_loss);
}

TEST(GpuCudaEndToEnd, FitsAColouredSphereLikeGpuCpu) {
  REQUIRE_DEVICE(cuda);
  double first_cuda = 0, first_cpu = 0;
  const double last_cuda = train_sphere(cuda, first_cuda);
  const double last_cpu = train_sphere(cpu, first_cpu);
  std::printf("sphere fit PSNR: gpu_cuda %.1f -> %.1f dB, gpu_cpu %.1f -> %.1f dB\n", first_cuda, last_cuda,
              first_cpu, last_cpu);
  EXPECT_GT(last_cuda, 20.0);
  EXPECT_GT(last_cuda, first_cuda + 8.0);
  EXPECT_NEAR(last_cuda, last_cpu, 1.5);
}

TEST(GpuCudaEndToEnd, FitsAColouredSphereWithTheFusedMlp) {
  REQUIRE_DEVICE_FUSED(cuda, false, true);
  double first_cuda = 0, first_cpu = 0;
  const double last_cuda = train_sphere(cuda, first_cuda);
  const double last_cpu = train_sphere(cpu, first_cpu);
  std::printf("sphere fit PSNR with the fused MLP: gpu_cuda %.1f -> %.1f dB, gpu_cpu %.1f -> %.1f dB\n", first_cuda,
              last_cuda, first_cpu, last_cpu);
  EXPECT_GT(last_cuda, 20.0);
  EXPECT_GT(last_cuda, first_cuda + 8.0);
  EXPECT_NEAR(last_cuda, last_cpu, 1.5);
}

TEST(GpuCudaEndToEnd, FitsAColouredSphereOnTensorCores) {
  REQUIRE_DEVICE_WITH(cuda, true);
  double first = 0;
  const double last = train_sphere(cuda, first);
  std::printf("sphere fit PSNR on TF32 tensor cores: %.1f -> %.1f dB\n", first, last);
  EXPECT_GT(last, 20.0);
  EXPECT_GT(last, first + 8.0);
}

}  // namespace
