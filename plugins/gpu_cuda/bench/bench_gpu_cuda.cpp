// bench_gpu_cuda: throughput of gpu_cuda beside gpu_cpu, both loaded through the registry.
//   field fwd+bwd   samples/s of field_forward + field_backward on random points (default
//                   FieldConfig: 16 levels x 2, T = 2^19, 64-wide MLPs)
//   field fwd       samples/s of field_forward alone without a workspace (inference, as
//                   render_rays' rounds: the fused MLP writes no activations there)
//   training step   samples/s of a full step (rays, marching, field, compositing, loss, Adam)
//                   on a synthetic sphere
// gpu_cuda rows: per-layer fp32, per-layer TF32 (tensor_cores), fused fp32 and fused TF32
// (fused_mlp), then gpu_cpu.
// Time to a PSNR on lego runs through the pipeline instead (scripts/gpu_check.sh: orbeez run on
// the lego config with compute gpu_cuda, progress_at_s checkpoints), not in this binary.
// Rows of a backend that cannot start (gpu_cuda without a device) are skipped with a note.
// Usage: bench_gpu_cuda [--samples N] [--rays N] [--cpu 0|1]
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "orbeez/framework/registry.h"
#include "orbeez/sdk/orbeez_sdk.h"

namespace {
using namespace orbeez;
using namespace orbeez::sdk;
using Clock = std::chrono::steady_clock;

class BenchHost final : public HostContext {
 public:
  void log(LogLevel, const std::string& message) noexcept override { std::fprintf(stderr, "  [%s]\n", message.c_str()); }
  bool log_enabled(LogLevel) const noexcept override { return true; }
  int thread_budget() const noexcept override { return static_cast<int>(std::thread::hardware_concurrency()); }
  std::string output_dir() const override { return "/tmp"; }
  std::uint64_t seed() const noexcept override { return 1; }
  ComputeBackend* compute_backend() noexcept override { return nullptr; }
  Status render_map(const std::string& name, const RenderRequest&, RenderResult&) override {
    return Status::not_found(name);
  }
  bool stop_requested() const noexcept override { return false; }
};

#define CHECK(expr)                                                              \
  do {                                                                           \
    const Status s_ = (expr);                                                    \
    if (!s_.is_ok()) {                                                           \
      std::fprintf(stderr, "%s failed: %s\n", #expr, s_.to_string().c_str());   \
      std::exit(1);                                                              \
    }                                                                            \
  } while (0)

template <typename T>
BufferHandle upload(ComputeBackend& be, const std::vector<T>& v) {
  BufferHandle b;
  CHECK(be.alloc(std::max<std::size_t>(1, v.size() * sizeof(T)), b));
  if (!v.empty()) CHECK(be.upload(b, 0, v.data(), v.size() * sizeof(T)));
  return b;
}
BufferHandle zeros(ComputeBackend& be, std::size_t bytes) {
  BufferHandle b;
  CHECK(be.alloc(std::max<std::size_t>(1, bytes), b));
  CHECK(be.fill_zero(b, 0, bytes));
  return b;
}
double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

double bench_field(ComputeBackend& be, std::uint32_t n) {
  const FieldConfig config;
  const FieldLayout L = field_layout(config);
  BufferHandle params = zeros(be, 4 * L.total), grads = zeros(be, 4 * L.total);
  CHECK(be.field_init(config, params, 1));
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> u(0, 1);
  std::vector<float> pos(3 * n), dir(3 * n);
  for (auto& x : pos) x = u(rng);
  for (std::uint32_t i = 0; i < n; ++i) {
    dir[3 * i] = 0.0f;
    dir[3 * i + 1] = 0.6f;
    dir[3 * i + 2] = 0.8f;
  }
  std::vector<float> dd(n, 0.01f), dr(3 * n, 0.01f);
  BufferHandle bp = upload(be, pos), bd = upload(be, dir), sigma = zeros(be, 4ull * n), rgb = zeros(be, 12ull * n);
  BufferHandle bdd = upload(be, dd), bdr = upload(be, dr);
  WorkspaceHandle ws;
  CHECK(be.create_workspace(ws));
  const FieldQuery q{bp, bd, n, false};
  int reps = 0;
  CHECK(be.field_forward(config, params, q, FieldOutput{sigma, rgb}, ws));  // warm-up
  CHECK(be.field_backward(config, params, q, bdd, bdr, ws, grads));
  CHECK(be.synchronize());
  const auto t0 = Clock::now();
  while (reps < 3 || seconds_since(t0) < 1.0) {
    CHECK(be.field_forward(config, params, q, FieldOutput{sigma, rgb}, ws));
    CHECK(be.field_backward(config, params, q, bdd, bdr, ws, grads));
    CHECK(be.synchronize());
    ++reps;
  }
  return reps * static_cast<double>(n) / seconds_since(t0);
}

// field_forward without a workspace (inference).
double bench_field_forward(ComputeBackend& be, std::uint32_t n) {
  const FieldConfig config;
  const FieldLayout L = field_layout(config);
  BufferHandle params = zeros(be, 4 * L.total);
  CHECK(be.field_init(config, params, 1));
  std::mt19937 rng(2);
  std::uniform_real_distribution<float> u(0, 1);
  std::vector<float> pos(3 * n), dir(3 * n);
  for (auto& x : pos) x = u(rng);
  for (std::uint32_t i = 0; i < n; ++i) {
    dir[3 * i] = 0.6f;
    dir[3 * i + 1] = 0.0f;
    dir[3 * i + 2] = 0.8f;
  }
  BufferHandle bp = upload(be, pos), bd = upload(be, dir), sigma = zeros(be, 4ull * n), rgb = zeros(be, 12ull * n);
  const FieldQuery q{bp, bd, n, false};
  CHECK(be.field_forward(config, params, q, FieldOutput{sigma, rgb}, {}));  // warm-up
  CHECK(be.synchronize());
  int reps = 0;
  const auto t0 = Clock::now();
  while (reps < 3 || seconds_since(t0) < 1.0) {
    CHECK(be.field_forward(config, params, q, FieldOutput{sigma, rgb}, {}));
    CHECK(be.synchronize());
    ++reps;
  }
  return reps * static_cast<double>(n) / seconds_since(t0);
}

// One training step of the pipeline on a sphere grid with rays from a ring of cameras.
struct Trainer {
  ComputeBackend& be;
  FieldConfig config;
  FieldLayout L;
  BufferHandle params, grads, m1, m2, frames, images, sigma, rgb, d_sigma, d_rgb, d_ray;
  TrainingRays tr;
  SampleBatch s;
  CompositeOutput co;
  WorkspaceHandle ws;
  OccupancyGrid grid;
  std::uint32_t rays, frame_count;
  std::uint64_t samples_done = 0;
  CompositeConfig composite;

  Trainer(ComputeBackend& backend, const std::vector<RayFrame>& f, const std::vector<std::uint8_t>& img,
          std::uint32_t ray_count, const std::vector<std::uint8_t>& bits, int R, float background)
      : be(backend), L(field_layout(config)), rays(ray_count), frame_count(static_cast<std::uint32_t>(f.size())) {
    params = zeros(be, 4 * L.total);
    grads = zeros(be, 4 * L.total);
    m1 = zeros(be, 4 * L.total);
    m2 = zeros(be, 4 * L.total);
    CHECK(be.field_init(config, params, 1));
    std::vector<std::uint8_t> fb(f.size() * sizeof(RayFrame));
    std::memcpy(fb.data(), f.data(), fb.size());
    frames = upload(be, fb);
    images = upload(be, img);
    const std::uint32_t cap = rays * 64;
    tr = TrainingRays{{zeros(be, 12ull * rays), zeros(be, 12ull * rays), rays}, zeros(be, 16ull * rays), {}, {}};
    s = SampleBatch{zeros(be, 12ull * cap), zeros(be, 12ull * cap), zeros(be, 4ull * cap), zeros(be, 4ull * cap),
                    zeros(be, 8ull * rays), cap};
    sigma = zeros(be, 4ull * cap);
    rgb = zeros(be, 12ull * cap);
    d_sigma = zeros(be, 4ull * cap);
    d_rgb = zeros(be, 12ull * cap);
    d_ray = zeros(be, 12ull * rays);
    co = CompositeOutput{zeros(be, 12ull * rays), {}, {}, {}};
    CHECK(be.create_workspace(ws));
    grid.resolution = R;
    grid.cascades = 1;
    grid.bitfield = upload(be, bits);
    grid.density = zeros(be, 4ull * R * R * R);
    for (int k = 0; k < 3; ++k) composite.background[k] = background;
  }
  double step(int index) {
    CHECK(be.sample_training_rays(frames, frame_count, images, rays, index, tr));
    MarchConfig mc;
    mc.jitter = true;
    mc.seed = index;
    mc.max_samples_per_ray = 64;
    MarchResult mr;
    CHECK(be.march_rays(grid, mc, tr.rays, s, mr));
    const FieldQuery q{s.positions, s.directions, mr.sample_count, false};
    CHECK(be.field_forward(config, params, q, FieldOutput{sigma, rgb}, ws));
    CHECK(be.composite_forward(composite, s, rays, sigma, rgb, co));
    double loss = 0;
    CHECK(be.color_loss(LossConfig{}, co.rgb, tr.target_rgba, rays, d_ray, loss));
    CHECK(be.composite_backward(composite, s, rays, sigma, rgb, co, d_ray, {}, d_sigma, d_rgb));
    CHECK(be.fill_zero(grads, 0, 4 * L.total));
    CHECK(be.field_backward(config, params, q, d_sigma, d_rgb, ws, grads));
    AdamConfig adam;
    CHECK(be.adam_step(adam, params, grads, m1, m2, 0, L.total, index));
    samples_done += mr.sample_count;
    return loss;
  }
};

RayFrame ring_frame(std::uint32_t w, std::uint32_t h, float angle) {
  RayFrame f{};
  const float c = std::cos(angle), s = std::sin(angle);
  const float z[3] = {-s, 0.0f, c}, y[3] = {0.0f, 1.0f, 0.0f};
  const float x[3] = {y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0]};
  const float centre[3] = {0.5f + 1.4f * s, 0.5f, 0.5f - 1.4f * c};
  for (int r = 0; r < 3; ++r) {
    f.R_field_cam[3 * r] = x[r];
    f.R_field_cam[3 * r + 1] = y[r];
    f.R_field_cam[3 * r + 2] = z[r];
    f.t_field_cam[r] = centre[r];
  }
  f.fx = f.fy = 0.9f * w;
  f.cx = 0.5f * (w - 1);
  f.cy = 0.5f * (h - 1);
  f.depth_to_field = 1.0f;
  f.width = w;
  f.height = h;
  f.depth_offset = ~0ull;
  return f;
}

double bench_training(ComputeBackend& be, std::uint32_t rays) {
  const std::uint32_t w = 64, h = 64;
  std::vector<RayFrame> frames;
  std::vector<std::uint8_t> images;
  for (int v = 0; v < 8; ++v) {
    RayFrame f = ring_frame(w, h, v * 0.785f);
    f.pixel_offset = images.size();
    for (std::uint32_t i = 0; i < w * h; ++i)
      for (int k = 0; k < 4; ++k) images.push_back(static_cast<std::uint8_t>((i * (k + 3) + v * 17) & 255));
    frames.push_back(f);
  }
  const int R = 64;
  std::vector<std::uint8_t> bits(R * R * R / 8, 0);
  for (int z = 0; z < R; ++z)
    for (int y = 0; y < R; ++y)
      for (int x = 0; x < R; ++x) {
        const float dx = (x + 0.5f) / R - 0.5f, dy = (y + 0.5f) / R - 0.5f, dz = (z + 0.5f) / R - 0.5f;
        if (std::sqrt(dx * dx + dy * dy + dz * dz) < 0.35f) {
          const int i = x + R * (y + R * z);
          bits[i / 8] |= static_cast<std::uint8_t>(1 << (i % 8));
        }
      }
  Trainer t(be, frames, images, rays, bits, R, 0.0f);
  t.step(1);
  CHECK(be.synchronize());
  t.samples_done = 0;
  const auto t0 = Clock::now();
  int steps = 0;
  while (steps < 3 || seconds_since(t0) < 2.0) t.step(2 + steps++);
  CHECK(be.synchronize());
  const double seconds = seconds_since(t0);
  std::printf("    (%d steps, %.1f ms/step, %.0f samples/step)\n", steps, 1e3 * seconds / steps,
              static_cast<double>(t.samples_done) / steps);
  return t.samples_done / seconds;
}

}  // namespace

int main(int argc, char** argv) {
  std::uint32_t samples = 1u << 18, rays = 1u << 14;
  bool run_cpu = true;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--samples") samples = static_cast<std::uint32_t>(std::atol(argv[i + 1]));
    if (a == "--rays") rays = static_cast<std::uint32_t>(std::atol(argv[i + 1]));
    if (a == "--cpu") run_cpu = std::atoi(argv[i + 1]) != 0;
  }
  Registry registry({ORBEEZ_BUILD_PLUGIN_DIR});
  BenchHost host;
  std::printf("bench_gpu_cuda: field fwd+bwd on %u samples, training steps of %u rays, default FieldConfig\n",
              samples, rays);
  // gpu_cuda with per-layer fp32 MLP kernels, per-layer TF32 tensor cores, the fused MLP (fp32,
  // TF32), then gpu_cpu.
  const struct {
    const char* name;
    bool tensor_cores, fused_mlp;
  } rows[] = {{"gpu_cuda", false, false},
              {"gpu_cuda", true, false},
              {"gpu_cuda", false, true},
              {"gpu_cuda", true, true},
              {"gpu_cpu", false, false}};
  for (const auto& row : rows) {
    const char* name = row.name;
    if (!run_cpu && std::string(name) == "gpu_cpu") continue;
    auto be = registry.create_compute(name);
    ParamSet params;
    params.set("memory_limit_mb", std::int64_t{0});
    if (std::string(name) == "gpu_cpu") {
      params.set("threads", std::int64_t{0});
    } else {
      params.set("device", std::int64_t{0});
      params.set("tensor_cores", row.tensor_cores);
      params.set("fused_mlp", row.fused_mlp);
    }
    const char* variant = row.fused_mlp ? (row.tensor_cores ? " (fused_mlp, TF32 forward)" : " (fused_mlp, fp32)")
                                        : (row.tensor_cores ? " (tensor_cores: TF32 forward)" : "");
    const Status s = be->configure(params, host);
    if (!s.is_ok()) {
      std::printf("%-9s%s skipped: %s\n", name, variant, s.to_string().c_str());
      continue;
    }
    BackendInfo info;
    CHECK(be->info(info));
    std::printf("%-9s %s%s\n", name, info.device_name.c_str(), variant);
    const std::uint32_t n = std::string(name) == "gpu_cpu" ? std::min(samples, 1u << 16) : samples;
    const double field = bench_field(*be, n);
    std::printf("  field fwd+bwd   %12.3e samples/s (%u samples per call)\n", field, n);
    const double forward = bench_field_forward(*be, n);
    std::printf("  field fwd       %12.3e samples/s (inference, no workspace)\n", forward);
    const std::uint32_t r = std::string(name) == "gpu_cpu" ? std::min(rays, 1u << 12) : rays;
    const double step = bench_training(*be, r);
    std::printf("  training step   %12.3e samples/s (%u rays per step)\n", step, r);
    MemoryUsage usage;
    CHECK(be->memory_usage(usage));
    std::printf("  memory          used %.1f MiB, peak %.1f MiB\n", usage.used_bytes / 1048576.0,
                usage.peak_bytes / 1048576.0);
    CHECK(be->stop());
  }
  return 0;
}
