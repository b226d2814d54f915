// The fused MLP's fp32 kernels (src/fused_mlp.cuh) run on the host under an emulation of the CUDA
// subset they use, against gpu_cpu on the inputs of test_gpu_cuda's field parity tests. This runs
// without a GPU and checks the kernels' indexing, tails, row layout, weight-gradient ownership and
// barrier placement; it says nothing about the TF32 (WMMA) variant, device rounding, or speed,
// which only scripts/gpu_check.sh on a device covers.
//
// Emulation: one block at a time, 256 OS threads (threadIdx.x = 0..255) that run strictly one
// after another between barriers, in a fixed order: every case runs twice, thread 0 first and
// thread 255 first. A read of a shared value another thread writes in the same barrier interval
// (a missing or misplaced __syncthreads) then sees the stale value in one of the two orders, and
// shared memory is refilled with NaN before every block, so such a read, like a read of anything
// the block never wrote, reaches the outputs. __syncwarp is a no-op (the fp32 kernels never rely
// on warp lockstep), atomicAdd a plain add (threads never overlap), __ldg a plain load. Checked
// when written: deleting any one of the kernels' barriers makes this test fail except the first
// one of fused_stage and the one after the density-only zero fill, which are redundant (a
// trailing barrier of the previous step, resp. same-thread ownership, already orders them).
// Tolerances as the fp32 parity tests: outputs 1e-5 and gradients 1e-4 of the largest magnitude.
#include <gtest/gtest.h>
#include <pthread.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <condition_variable>
#include <limits>
#include <mutex>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "orbeez/framework/registry.h"
#include "orbeez/sdk/orbeez_sdk.h"
#include "expect_close.h"
#include "test_host.h"

// ---- the emulated CUDA subset ----
struct EmuIndex {
  unsigned x = 0;
};
thread_local EmuIndex threadIdx, blockIdx;
#define __global__
#define __device__
#define __forceinline__ inline
#define __restrict__
#define __launch_bounds__(...)
#define __align__(n)  // the one use is an extern declaration; the definition below is aligned
#define __shared__
namespace emu {
constexpr unsigned kThreads = 256;
pthread_barrier_t barrier;
std::mutex mutex;
std::condition_variable wake[kThreads];
unsigned order[kThreads];  // order[k]: the thread that runs k-th in each barrier interval
unsigned turn = 0;         // index into order of the thread running now
void wait_turn() {
  std::unique_lock<std::mutex> lock(mutex);
  wake[threadIdx.x].wait(lock, [] { return order[turn] == threadIdx.x; });
}
void pass_turn() {
  unsigned next;
  {
    std::lock_guard<std::mutex> lock(mutex);
    turn = (turn + 1) % kThreads;
    next = order[turn];
  }
  wake[next].notify_one();  // lost if `next` is still before the barrier: its predicate sees it
}
}  // namespace emu
// The running thread hands over to the next; after the last one, everyone meets at the barrier
// and the interval restarts with order[0].
inline void __syncthreads() {
  emu::pass_turn();
  pthread_barrier_wait(&emu::barrier);
  emu::wait_turn();
}
inline void __syncwarp() {}
template <class T>
inline T __ldg(const T* p) {
  return *p;
}
inline float __fsub_rn(float a, float b) { return a - b; }
inline float __fmul_rn(float a, float b) { return a * b; }
inline std::uint32_t min(std::uint32_t a, std::uint32_t b) { return a < b ? a : b; }
inline float atomicAdd(float* p, float v) {
  const float old = *p;
  *p = old + v;
  return old;
}
struct float4 {
  float x, y, z, w;
};
namespace orbeez::gpu_cuda::detail {
inline float smin(float a, float b) { return b < a ? b : a; }  // common.cuh's std::min semantics
inline float smax(float a, float b) { return a < b ? b : a; }
}  // namespace orbeez::gpu_cuda::detail

#include "field_device.cuh"
#include "fused_mlp.cuh"

namespace orbeez::gpu_cuda {
namespace {
alignas(32) float fused_smem[2 * kFusedWidth * kBwdLd];
static_assert(sizeof(fused_smem) >= kFusedSmemF32 && sizeof(fused_smem) >= kFusedSmemBwd, "emulated shared memory");

static_assert(kFusedThreads == static_cast<int>(emu::kThreads), "emulated block size");

// Runs kernel() as the blocks of `count` samples, threads in ascending or descending order.
template <class Kernel>
void launch(std::uint32_t count, bool descending, const Kernel& kernel) {
  const unsigned blocks = (count + kFusedTile - 1) / kFusedTile;
  for (unsigned k = 0; k < emu::kThreads; ++k) emu::order[k] = descending ? emu::kThreads - 1 - k : k;
  emu::turn = 0;
  pthread_barrier_init(&emu::barrier, nullptr, emu::kThreads);
  std::vector<std::thread> threads;
  for (unsigned t = 0; t < emu::kThreads; ++t)
    threads.emplace_back([&, t] {
      threadIdx.x = t;
      emu::wait_turn();
      for (unsigned b = 0; b < blocks; ++b) {
        blockIdx.x = b;
        if (t == emu::order[0])
          std::fill(std::begin(fused_smem), std::end(fused_smem), std::numeric_limits<float>::quiet_NaN());
        __syncthreads();
        kernel();
        __syncthreads();  // density-only forwards return early (block-uniform); all meet here
      }
      emu::pass_turn();
    });
  for (auto& th : threads) th.join();
  pthread_barrier_destroy(&emu::barrier);
}
}  // namespace
}  // namespace orbeez::gpu_cuda

namespace {
using namespace orbeez;
using namespace orbeez::sdk;
namespace dev = orbeez::gpu_cuda;

std::vector<float> random_floats(std::size_t n, float lo, float hi, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> v(n);
  for (float& x : v) x = u(rng);
  return v;
}

// |a - b| <= tol * max(max|b|, floor) over [begin, end).
void expect_close(const std::vector<float>& a, const std::vector<float>& b, std::size_t begin, std::size_t end,
                  double tol, double floor, const std::string& what) {
  gpu_cuda_test::expect_close_range(a, b, begin, end, tol, floor, what, "fused", "gpu_cpu");
}

template <class T>
BufferHandle upload(ComputeBackend& be, const std::vector<T>& v) {
  BufferHandle b;
  EXPECT_TRUE(be.alloc(std::max<std::size_t>(1, v.size() * sizeof(T)), b).is_ok());
  if (!v.empty()) {
    EXPECT_TRUE(be.upload(b, 0, v.data(), v.size() * sizeof(T)).is_ok());
  }
  return b;
}
template <class T>
std::vector<T> download(ComputeBackend& be, BufferHandle b, std::size_t n) {
  std::vector<T> v(n);
  if (n) {
    EXPECT_TRUE(be.download(b, 0, v.data(), n * sizeof(T)).is_ok());
  }
  return v;
}

FieldConfig small_config() {
  FieldConfig c;
  c.grid.levels = 8;
  c.grid.base_resolution = 8;
  c.grid.log2_table_size = 14;
  c.grid.per_level_scale = 1.6;
  return c;
}

struct Cpu {
  Registry registry{{ORBEEZ_BUILD_PLUGIN_DIR}};
  test::TestHost host;
  PluginPtr<ComputeBackend> be;
  Cpu() {
    be = registry.create_compute("gpu_cpu");
    ParamSet params;
    params.set("threads", std::int64_t{2});
    params.set("memory_limit_mb", std::int64_t{0});
    const Status s = be->configure(params, host);
    EXPECT_TRUE(s.is_ok()) << s.to_string();
  }
  ~Cpu() { (void)be->stop(); }
};

// The fused forward (with a workspace and without), the fused backward with direction gradients,
// and the per-layer path's table scatter (encode_backward_kernel's sum) on its d_enc rows,
// against gpu_cpu's field_forward + field_backward_inputs.
void fused_matches_gpu_cpu(const FieldConfig& config, std::uint32_t n, bool density_only, bool descending) {
  SCOPED_TRACE("levels " + std::to_string(config.grid.levels) + ", colour layers " +
               std::to_string(config.color_hidden_layers) + ", n " + std::to_string(n) +
               (density_only ? ", density only" : "") + (descending ? ", threads 255 -> 0" : ", threads 0 -> 255"));
  Cpu cpu;
  ComputeBackend& be = *cpu.be;
  const FieldLayout L = field_layout(config);
  std::vector<float> params = random_floats(L.total, -0.5f, 0.5f, 3);
  for (std::uint64_t i = L.hash_count; i < L.total; ++i) params[i] *= 0.6f;
  const std::vector<float> pos = random_floats(3 * n, -0.05f, 1.05f, 4);  // some outside [0,1]^3
  std::vector<float> dir = random_floats(3 * n, -1, 1, 5);
  for (std::uint32_t i = 0; i < n; ++i) {
    float s = 0;
    for (int k = 0; k < 3; ++k) s += dir[3 * i + k] * dir[3 * i + k];
    s = std::sqrt(std::max(s, 1e-12f));
    for (int k = 0; k < 3; ++k) dir[3 * i + k] /= s;
  }
  const std::vector<float> dd = random_floats(n, -1, 1, 6), dr = random_floats(3 * n, -1, 1, 7);
  // gpu_cpu.
  BufferHandle p = upload(be, params), bp = upload(be, pos), bd = upload(be, dir);
  BufferHandle sigma = upload(be, std::vector<float>(n)), rgb = upload(be, std::vector<float>(3 * n));
  BufferHandle g = upload(be, std::vector<float>(L.total)), gp = upload(be, std::vector<float>(3 * n)),
               gd = upload(be, std::vector<float>(3 * n));
  WorkspaceHandle ws;
  ASSERT_TRUE(be.create_workspace(ws).is_ok());
  const FieldQuery q{bp, bd, n, density_only};
  ASSERT_TRUE(be.field_forward(config, p, q, FieldOutput{sigma, density_only ? BufferHandle{} : rgb}, ws).is_ok());
  ASSERT_TRUE(be.field_backward_inputs(config, p, q, upload(be, dd), density_only ? BufferHandle{} : upload(be, dr), ws,
                                       g, FieldInputGradients{gp, gd})
                  .is_ok());
  const std::vector<float> ref_sigma = download<float>(be, sigma, n), ref_rgb = download<float>(be, rgb, 3 * n),
                           ref_g = download<float>(be, g, L.total), ref_gd = download<float>(be, gd, 3 * n);
  // The fused kernels.
  dev::FieldShape s = dev::make_field_shape(config);
  s.fused_mlp = true;
  ASSERT_TRUE(dev::fused_shape_ok(s));
  std::vector<float> act(dev::field_floats_per_sample(s, false) * n, std::numeric_limits<float>::quiet_NaN());
  std::vector<float> out_sigma(n, -1), out_rgb(3 * n, -1), inf_sigma(n, -1), inf_rgb(3 * n, -1);
  std::vector<float> grads(L.total, 0.0f), d_dir(3 * n, 0.0f);
  const dev::FusedArgs train = dev::fused_args(s, params.data(), pos.data(), dir.data(), n, density_only,
                                               out_sigma.data(), out_rgb.data(), act.data());
  dev::launch(n, descending, [&] { dev::fused_forward_kernel<false>(train); });
  const dev::FusedArgs infer = dev::fused_args(s, params.data(), pos.data(), dir.data(), n, density_only,
                                               inf_sigma.data(), inf_rgb.data(), nullptr);
  dev::launch(n, descending, [&] { dev::fused_forward_kernel<false>(infer); });
  const dev::FusedBackwardArgs back = dev::fused_backward_args(s, params.data(), dd.data(), dr.data(), density_only, n,
                                                               act.data(), grads.data(), d_dir.data(), dir.data());
  dev::launch(n, descending, [&] { dev::fused_backward_kernel(back); });
  const dev::LevelArgs levels = dev::level_args(s);
  const std::size_t d_enc = dev::rows_of(s).d_enc;
  for (std::uint32_t i = 0; i < n; ++i)
    for (int l = 0; l < s.levels; ++l) {
      std::uint32_t index[8];
      float weight[8];
      dev::level_corners(levels.resolution[l], (levels.dense_levels >> l) & 1u, levels.hash_mask, pos[3 * i],
                         pos[3 * i + 1], pos[3 * i + 2], index, weight);
      for (int c = 0; c < 8; ++c)
        for (int f = 0; f < s.features; ++f)
          grads[levels.offset[l] + static_cast<std::size_t>(index[c]) * s.features + f] +=
              weight[c] * act[(d_enc + l * s.features + f) * n + i];
    }
  expect_close(out_sigma, ref_sigma, 0, n, 1e-5, 1e-6, "density");
  expect_close(inf_sigma, ref_sigma, 0, n, 1e-5, 1e-6, "density (inference, nothing kept)");
  if (!density_only) {
    expect_close(out_rgb, ref_rgb, 0, 3 * n, 1e-5, 1e-6, "rgb");
    expect_close(inf_rgb, ref_rgb, 0, 3 * n, 1e-5, 1e-6, "rgb (inference, nothing kept)");
    expect_close(d_dir, ref_gd, 0, 3 * n, 1e-4, 1e-9, "d_directions");
  } else {
    EXPECT_EQ(std::count(d_dir.begin(), d_dir.end(), 0.0f), static_cast<std::ptrdiff_t>(3 * n)) << "d_directions";
  }
  for (int l = 0; l < config.grid.levels; ++l) {
    const std::uint64_t end = l + 1 < config.grid.levels ? L.level_offset[l + 1] : L.hash_count;
    expect_close(grads, ref_g, L.level_offset[l], end, 1e-4, 1e-9, "hash gradients level " + std::to_string(l));
  }
  expect_close(grads, ref_g, L.density_w0, L.density_w1, 1e-4, 1e-9, "density_w0 gradients");
  expect_close(grads, ref_g, L.density_w1, L.color_w[0], 1e-4, 1e-9, "density_w1 gradients");
  for (std::size_t k = 0; k < L.color_w.size(); ++k) {
    const std::uint64_t end = k + 1 < L.color_w.size() ? L.color_w[k + 1] : L.total;
    expect_close(grads, ref_g, L.color_w[k], end, 1e-4, 1e-9, "color_w[" + std::to_string(k) + "] gradients");
  }
}

// Both thread orders for every case.
void both_orders(const FieldConfig& config, std::uint32_t n, bool density_only) {
  fused_matches_gpu_cpu(config, n, density_only, false);
  fused_matches_gpu_cpu(config, n, density_only, true);
}

TEST(GpuCudaFusedEmulation, Fp32ForwardAndBackwardMatchGpuCpu) {
  both_orders(small_config(), 700, false);  // 5 full tiles and a tail of 60
}
TEST(GpuCudaFusedEmulation, TailsOfOneAndOnePastATile) {
  both_orders(small_config(), 1, false);
  both_orders(small_config(), 129, false);
}
TEST(GpuCudaFusedEmulation, DensityOnly) { both_orders(small_config(), 300, true); }
TEST(GpuCudaFusedEmulation, ThirtyTwoEncodingInputsAndThreeColourLayers) {
  FieldConfig wide = small_config();
  wide.grid.levels = 16;
  wide.grid.per_level_scale = 1.25;
  both_orders(wide, 200, false);
  FieldConfig deep = small_config();
  deep.color_hidden_layers = 3;
  both_orders(deep, 150, false);
}

}  // namespace
