// bench_gpu_cpu: throughput of the CPU backend's kernels on this machine, printed as a table.
//   field fwd+bwd      fused hash encoding + both MLPs, forward and backward (samples/s)
//   MLP part           the same per-block matrix products alone, GFLOP/s and % of FMA peak
//   naive baseline     straightforward per-sample loops (matrix-vector, scalar), same threads
//   training step      sample rays, march, field fwd, composite, loss, backward, Adam
//   render             one 320x240 frame (camera rays, march, field fwd, composite)
// The FMA peak is measured: 16 independent vector FMA chains per thread on all threads.
// Usage: bench_gpu_cpu [--threads N] [--samples N] [--rays N] [--repeats N]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "field.h"
#include "kernels.h"
#include "render.h"
#include "simd_kernels.h"

namespace {
using namespace orbeez;
namespace core = orbeez::gpu_cpu;
using core::simd::kBlock;
using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// Best of `repeats` timings of fn().
template <typename Fn>
double best_time(int repeats, Fn&& fn) {
  double best = 1e30;
  for (int i = 0; i < repeats; ++i) {
    const auto t0 = Clock::now();
    fn();
    best = std::min(best, seconds_since(t0));
  }
  return best;
}

double measure_peak_gflops(core::ThreadPool& pool) {
  std::vector<float> sink(pool.size() * 16, 0.0f);
  const long iterations = 20000000;
  std::vector<double> flops(pool.size());
  const double t = best_time(3, [&] {
    pool.run([&](int thread, int) {
      flops[thread] = core::simd::fma_peak_kernel(iterations, &sink[16 * thread]);
    });
  });
  double total = 0;
  for (double f : flops) total += f;
  return total / t * 1e-9;
}

// The MLP matrix products of field_forward + field_backward on random blocks (no encoding).
double mlp_part_seconds(const core::FieldModel& m, const std::vector<float>& params, std::size_t blocks,
                        core::ThreadPool& pool, int repeats) {
  const int E = m.encoding_width, Hd = m.density_hidden, G = m.geo, Cin = m.color_input, Hc = m.color_hidden;
  const sdk::FieldLayout& L = m.layout;
  return best_time(repeats, [&] {
    pool.run([&](int thread, int threads) {
      std::vector<float> x(static_cast<std::size_t>(E) * kBlock, 0.1f), hd(Hd * kBlock),
          cin(Cin * kBlock, 0.2f), h0(Hc * kBlock), h1(Hc * kBlock), out(3 * kBlock), d(Hc * kBlock, 0.01f),
          d2(Hc * kBlock), xt(kBlock * 64), dW(L.mlp_count, 0.0f), wt(64 * 64, 0.01f);
      const std::size_t first = core::ThreadPool::range_begin(blocks, thread, threads);
      const std::size_t last = core::ThreadPool::range_begin(blocks, thread + 1, threads);
      auto gemm = core::simd::gemm;
      for (std::size_t k = first; k < last; ++k) {
        gemm(Hd, kBlock, E, &params[L.density_w0], E, x.data(), kBlock, hd.data(), kBlock, false);
        gemm(G, kBlock, Hd, &params[L.density_w1], Hd, hd.data(), kBlock, cin.data(), kBlock, false);
        gemm(Hc, kBlock, Cin, &params[L.color_w[0]], Cin, cin.data(), kBlock, h0.data(), kBlock, false);
        gemm(Hc, kBlock, Hc, &params[L.color_w[1]], Hc, h0.data(), kBlock, h1.data(), kBlock, false);
        gemm(3, kBlock, Hc, &params[L.color_w[2]], Hc, h1.data(), kBlock, out.data(), kBlock, false);
        // Backward: weight gradients (transposed activations) and input gradients.
        auto wgrad = [&](const float* dY, int outputs, const float* X, int inputs, float* dst) {
          core::simd::transpose(X, inputs, kBlock, kBlock, xt.data(), inputs);
          gemm(outputs, inputs, kBlock, dY, kBlock, xt.data(), inputs, dst, inputs, true);
        };
        wgrad(d.data(), 3, h1.data(), Hc, dW.data());
        gemm(Hc, kBlock, 3, wt.data(), 3, d.data(), kBlock, d2.data(), kBlock, false);
        wgrad(d2.data(), Hc, h0.data(), Hc, dW.data());
        gemm(Hc, kBlock, Hc, wt.data(), Hc, d2.data(), kBlock, d.data(), kBlock, false);
        wgrad(d.data(), Hc, cin.data(), Cin, dW.data());
        gemm(G, kBlock, Hc, wt.data(), Hc, d.data(), kBlock, d2.data(), kBlock, false);
        wgrad(d2.data(), G, hd.data(), Hd, dW.data());
        gemm(Hd, kBlock, G, wt.data(), G, d2.data(), kBlock, d.data(), kBlock, false);
        wgrad(d.data(), Hd, x.data(), E, dW.data());
        gemm(E, kBlock, Hd, wt.data(), Hd, d.data(), kBlock, d2.data(), kBlock, false);
      }
    });
  });
}

// Naive baseline: per sample, the encoding, matrix-vector products and their transposes in plain
// loops (what a first CPU port looks like), MLP gradients in per-thread buffers, table gradients
// scattered per thread into private copies of the touched level ranges... kept simple: one
// shared table-gradient array written by thread 0 after the parallel MLP part.
double naive_seconds(const core::FieldModel& m, const std::vector<float>& params,
                     const std::vector<float>& pos, const std::vector<float>& dir, std::uint32_t n,
                     core::ThreadPool& pool, int repeats) {
  const sdk::FieldLayout& L = m.layout;
  std::vector<float> grads(L.total, 0.0f);
  std::vector<float> d_enc_all(static_cast<std::size_t>(n) * m.encoding_width);
  return best_time(repeats, [&] {
    pool.run([&](int thread, int threads) {
      const int E = m.encoding_width, Hd = m.density_hidden, G = m.geo, Cin = m.color_input,
                Hc = m.color_hidden;
      std::vector<float> enc(E), hd(Hd), cin(Cin), h0(Hc), h1(Hc), o(3), dh1(Hc), dh0(Hc), dcin(G), dhd(Hd);
      std::vector<float> dW(L.mlp_count, 0.0f);
      auto W = [&](std::uint64_t off) { return &params[off]; };
      auto G_ = [&](std::uint64_t off) { return &dW[off - L.hash_count]; };
      auto matvec = [](const float* w, int outs, int ins, const float* x, float* y, bool relu) {
        for (int i = 0; i < outs; ++i) {
          float a = 0;
          for (int k = 0; k < ins; ++k) a += w[i * ins + k] * x[k];
          y[i] = relu ? std::max(a, 0.0f) : a;
        }
      };
      auto backward = [](const float* w, int outs, int ins, const float* dy, const float* x, float* dx,
                         float* gw) {
        for (int i = 0; i < outs; ++i)
          for (int k = 0; k < ins; ++k) gw[i * ins + k] += dy[i] * x[k];
        if (!dx) return;
        for (int k = 0; k < ins; ++k) {
          float a = 0;
          for (int i = 0; i < outs; ++i) a += w[i * ins + k] * dy[i];
          dx[k] = a;
        }
      };
      const std::uint64_t first = core::ThreadPool::range_begin(n, thread, threads);
      const std::uint64_t last = core::ThreadPool::range_begin(n, thread + 1, threads);
      for (std::uint64_t s = first; s < last; ++s) {
        for (int l = 0; l < m.levels; ++l)
          core::hash_encode_point(m, params.data(), l, &pos[3 * s], &enc[2 * l]);
        matvec(W(L.density_w0), Hd, E, enc.data(), hd.data(), true);
        matvec(W(L.density_w1), G, Hd, hd.data(), cin.data(), false);
        core::spherical_harmonics(&dir[3 * s], m.sh_coefficients, &cin[G]);
        matvec(W(L.color_w[0]), Hc, Cin, cin.data(), h0.data(), true);
        matvec(W(L.color_w[1]), Hc, Hc, h0.data(), h1.data(), true);
        matvec(W(L.color_w[2]), 3, Hc, h1.data(), o.data(), false);
        float dout[3];
        for (int c = 0; c < 3; ++c) {
          const float sg = 1.0f / (1.0f + std::exp(-o[c]));
          dout[c] = 0.01f * sg * (1 - sg);
        }
        backward(W(L.color_w[2]), 3, Hc, dout, h1.data(), dh1.data(), G_(L.color_w[2]));
        for (int i = 0; i < Hc; ++i) dh1[i] = h1[i] > 0 ? dh1[i] : 0;
        backward(W(L.color_w[1]), Hc, Hc, dh1.data(), h0.data(), dh0.data(), G_(L.color_w[1]));
        for (int i = 0; i < Hc; ++i) dh0[i] = h0[i] > 0 ? dh0[i] : 0;
        std::vector<float> dfull(Cin);
        backward(W(L.color_w[0]), Hc, Cin, dh0.data(), cin.data(), dfull.data(), G_(L.color_w[0]));
        for (int i = 0; i < G; ++i) dcin[i] = dfull[i];
        dcin[0] += 0.01f * std::exp(std::min(cin[0], 15.0f));
        backward(W(L.density_w1), G, Hd, dcin.data(), hd.data(), dhd.data(), G_(L.density_w1));
        for (int i = 0; i < Hd; ++i) dhd[i] = hd[i] > 0 ? dhd[i] : 0;
        backward(W(L.density_w0), Hd, E, dhd.data(), enc.data(), &d_enc_all[s * E], G_(L.density_w0));
      }
    });
    // Table gradients: plain trilinear scatter, one thread.
    for (std::uint32_t s = 0; s < n; ++s) {
      for (int l = 0; l < m.levels; ++l) {
        const float R = static_cast<float>(m.resolution[l]);
        std::uint32_t i[3];
        float f[3];
        for (int a = 0; a < 3; ++a) {
          const float x = std::min(std::max(pos[3 * s + a], 0.0f), 1.0f) * R;
          i[a] = std::min(static_cast<std::uint32_t>(x), m.resolution[l] - 1);
          f[a] = x - static_cast<float>(i[a]);
        }
        for (int c = 0; c < 8; ++c) {
          const std::uint32_t x = i[0] + (c & 1), y = i[1] + ((c >> 1) & 1), z = i[2] + ((c >> 2) & 1);
          const float w =
              ((c & 1) ? f[0] : 1 - f[0]) * ((c & 2) ? f[1] : 1 - f[1]) * ((c & 4) ? f[2] : 1 - f[2]);
          const std::uint32_t V = m.resolution[l] + 1;
          const std::uint64_t row =
              m.dense[l] ? x + V * (y + V * z) : ((x ^ (y * 2654435761u) ^ (z * 805459861u)) & m.hash_mask);
          for (int k = 0; k < 2; ++k)
            grads[L.level_offset[l] + 2 * row + k] += w * d_enc_all[s * m.encoding_width + 2 * l + k];
        }
      }
    }
  });
}

// Occupancy bitfield with the cells a sphere (centre 0.5, radius 0.3) overlaps.
std::vector<std::uint8_t> sphere_bitfield(int R) {
  std::vector<std::uint8_t> bits(static_cast<std::size_t>(R) * R * R / 8, 0);
  for (int z = 0; z < R; ++z)
    for (int y = 0; y < R; ++y)
      for (int x = 0; x < R; ++x) {
        const float c[3] = {(x + 0.5f) / R - 0.5f, (y + 0.5f) / R - 0.5f, (z + 0.5f) / R - 0.5f};
        const float d = std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) - 0.3f;
        if (std::fabs(d) < 1.5f / R || d < 0) {
          const std::size_t i = x + R * (y + static_cast<std::size_t>(R) * z);
          bits[i / 8] |= static_cast<std::uint8_t>(1u << (i % 8));
        }
      }
  return bits;
}

sdk::RayFrame look_at_frame(float angle, std::uint32_t w, std::uint32_t h) {
  sdk::RayFrame f{};
  const float cx = 0.5f + 1.2f * std::sin(angle), cz = 0.5f - 1.2f * std::cos(angle);
  const float z[3] = {-std::sin(angle), 0.0f, std::cos(angle)}, y[3] = {0, 1, 0};
  const float x[3] = {y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0]};
  for (int r = 0; r < 3; ++r) {
    f.R_field_cam[3 * r] = x[r];
    f.R_field_cam[3 * r + 1] = y[r];
    f.R_field_cam[3 * r + 2] = z[r];
  }
  f.t_field_cam[0] = cx;
  f.t_field_cam[1] = 0.5f;
  f.t_field_cam[2] = cz;
  f.fx = f.fy = 0.9f * w;
  f.cx = 0.5f * w - 0.5f;
  f.cy = 0.5f * h - 0.5f;
  f.width = w;
  f.height = h;
  f.depth_to_field = 1.0f;
  f.depth_offset = ~0ull;
  return f;
}

}  // namespace

int main(int argc, char** argv) {
  int threads = 2, repeats = 5, log2_table = 19;
  std::uint32_t samples = 1 << 17, rays = 4096;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--threads")
      threads = std::atoi(argv[i + 1]);
    else if (a == "--samples")
      samples = static_cast<std::uint32_t>(std::atol(argv[i + 1]));
    else if (a == "--rays")
      rays = static_cast<std::uint32_t>(std::atol(argv[i + 1]));
    else if (a == "--repeats")
      repeats = std::atoi(argv[i + 1]);
    else if (a == "--log2-table")
      log2_table = std::atoi(argv[i + 1]);
    else {
      std::fprintf(
          stderr,
          "unknown option %s\nusage: bench_gpu_cpu [--threads N] [--samples N] [--rays N] [--repeats N] "
          "[--log2-table N]\n",
          argv[i]);
      return 2;
    }
  }
  core::ThreadPool pool(threads);
  sdk::FieldConfig config;  // 16 levels x 2 features, T = 2^19 unless --log2-table, 64-wide MLPs
  config.grid.log2_table_size = log2_table;
  const core::FieldModel model = core::make_field_model(config);
  std::vector<float> params(model.layout.total), grads(model.layout.total, 0.0f);
  core::field_init(model, params.data(), 1, pool);
  for (std::uint64_t i = 0; i < model.layout.hash_count; ++i) params[i] *= 1000.0f;  // non-trivial features
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::vector<float> pos(3ull * samples), dir(3ull * samples), dd(samples, 0.01f),
      drgb(3ull * samples, 0.01f);
  for (std::uint32_t i = 0; i < samples; ++i) {
    float d[3] = {u(rng) - 0.5f, u(rng) - 0.5f, u(rng) - 0.5f};
    const float n = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) + 1e-6f;
    for (int a = 0; a < 3; ++a) {
      pos[3 * i + a] = u(rng);
      dir[3 * i + a] = d[a] / n;
    }
  }
  std::vector<float> density(samples), rgb(3ull * samples);
  core::FieldWorkspace ws;

  const double peak = measure_peak_gflops(pool);
  const double mlp_flops = 2.0 * (model.mlp_macs_forward() + model.mlp_macs_backward());  // per sample

  const double t_fwd = best_time(repeats, [&] {
    core::field_forward(model, params.data(), pos.data(), dir.data(), samples, false, density.data(),
                        rgb.data(), &ws, pool);
  });
  const double t_bwd = best_time(repeats, [&] {
    core::field_backward(model, params.data(), pos.data(), dd.data(), drgb.data(), ws, grads.data(), pool);
  });
  const double t_field = t_fwd + t_bwd;
  const std::size_t blocks = (samples + kBlock - 1) / kBlock;
  const double t_mlp = mlp_part_seconds(model, params, blocks, pool, repeats);
  const double t_naive = naive_seconds(model, params, pos, dir, samples, pool, std::max(1, repeats / 2));

  // Training step and render on a sphere-occupied 128^3 grid, four 320x240 frames.
  const int R = 128;
  const std::vector<std::uint8_t> bits = sphere_bitfield(R);
  const std::uint32_t W = 320, H = 240;
  std::vector<sdk::RayFrame> frames;
  std::vector<std::uint8_t> images;
  for (int v = 0; v < 4; ++v) {
    sdk::RayFrame f = look_at_frame(1.5708f * v, W, H);
    f.pixel_offset = images.size();
    for (std::uint32_t p = 0; p < W * H; ++p)
      for (int c = 0; c < 4; ++c) images.push_back(static_cast<std::uint8_t>((p * (c + 3) + v) & 255));
    frames.push_back(f);
  }
  const std::uint32_t cap = rays * 256;
  std::vector<float> o(3ull * rays), d(3ull * rays), target(4ull * rays);
  std::vector<float> sp(3ull * cap), sd(3ull * cap), st(cap), sdt(cap), sig(cap), col(3ull * cap), dsig(cap),
      dcol(3ull * cap);
  std::vector<std::uint32_t> ranges(2ull * rays);
  std::vector<float> ray_rgb(3ull * rays), d_ray(3ull * rays), m1(model.layout.total, 0.0f),
      m2(model.layout.total, 0.0f);
  core::MarchScratch scratch;
  std::uint64_t step_samples = 0;
  int step = 0;
  const double t_step = best_time(repeats, [&] {
    ++step;
    core::sample_training_rays(frames.data(), 4, images.data(), rays, step, o.data(), d.data(), target.data(),
                               nullptr, nullptr, pool);
    sdk::MarchConfig mc;
    mc.jitter = true;
    mc.seed = step;
    const core::SampleArrays out{sp.data(), sd.data(), st.data(), sdt.data(), ranges.data(), cap};
    const sdk::MarchResult mr =
        core::march_rays(bits.data(), R, 1, mc, o.data(), d.data(), rays, out, scratch, pool);
    step_samples = mr.sample_count;
    core::field_forward(model, params.data(), sp.data(), sd.data(), mr.sample_count, false, sig.data(),
                        col.data(), &ws, pool);
    core::composite_forward(sdk::CompositeConfig{}, st.data(), sdt.data(), ranges.data(), rays, sig.data(),
                            col.data(), ray_rgb.data(), nullptr, nullptr, nullptr, pool);
    core::color_loss(sdk::LossConfig{}, ray_rgb.data(), target.data(), rays, d_ray.data());
    core::composite_backward(sdk::CompositeConfig{}, st.data(), sdt.data(), ranges.data(), rays, sig.data(),
                             col.data(), ray_rgb.data(), nullptr, d_ray.data(), nullptr, dsig.data(),
                             dcol.data(), pool);
    std::fill(grads.begin(), grads.end(), 0.0f);
    core::field_backward(model, params.data(), sp.data(), dsig.data(), dcol.data(), ws, grads.data(), pool);
    core::adam_step(sdk::AdamConfig{}, params.data(), grads.data(), m1.data(), m2.data(), model.layout.total,
                    step, pool);
  });

  // The field on the step's own samples: consecutive samples walk along rays, as in training.
  const std::uint32_t ray_samples = static_cast<std::uint32_t>(step_samples);
  const double t_ray_field = best_time(repeats, [&] {
    core::field_forward(model, params.data(), sp.data(), sd.data(), ray_samples, false, sig.data(),
                        col.data(), &ws, pool);
    core::field_backward(model, params.data(), sp.data(), dsig.data(), dcol.data(), ws, grads.data(), pool);
  });

  // Render one 320x240 frame (all rays at once, no jitter, no workspace).
  const std::uint32_t pixels = W * H;
  std::vector<float> ro(3ull * pixels), rd(3ull * pixels), image(3ull * pixels), depth(pixels);
  std::vector<std::uint32_t> rranges(2ull * pixels);
  const std::uint32_t rcap = pixels * 64;
  std::vector<float> rp(3ull * rcap), rdir(3ull * rcap), rt(rcap), rdt(rcap), rsig(rcap), rcol(3ull * rcap);
  std::uint64_t render_samples = 0;
  const double t_render = best_time(repeats, [&] {
    core::camera_rays(frames[0], 0, pixels, ro.data(), rd.data(), pool);
    const core::SampleArrays out{rp.data(), rdir.data(), rt.data(), rdt.data(), rranges.data(), rcap};
    const sdk::MarchResult mr = core::march_rays(bits.data(), R, 1, sdk::MarchConfig{}, ro.data(), rd.data(),
                                                 pixels, out, scratch, pool);
    render_samples = mr.sample_count;
    core::field_forward(model, params.data(), rp.data(), rdir.data(), mr.sample_count, false, rsig.data(),
                        rcol.data(), nullptr, pool);
    core::composite_forward(sdk::CompositeConfig{}, rt.data(), rdt.data(), rranges.data(), pixels,
                            rsig.data(), rcol.data(), image.data(), depth.data(), nullptr, nullptr, pool);
  });

  // The same frame through render_rays (rounds with early ray termination), on this translucent
  // untrained field and on an opaque one (density-net output 0 made positive and large, sigma ~ 1e3
  // per field unit: rays stop a few samples into the sphere's shell, as on a trained surface).
  core::RenderScratch render_scratch;
  auto render_in_rounds = [&](const std::vector<float>& field_params, sdk::RenderStats& stats) {
    return best_time(repeats, [&] {
      core::camera_rays(frames[0], 0, pixels, ro.data(), rd.data(), pool);
      sdk::RenderConfig rc;
      rc.round_samples = 4 * pixels;
      stats = core::render_rays(model, field_params.data(), bits.data(), R, 1, rc, ro.data(), rd.data(), pixels,
                                image.data(), depth.data(), nullptr, render_scratch, pool);
    });
  };
  auto render_reference = [&](const std::vector<float>& field_params, std::uint64_t& count) {
    return best_time(repeats, [&] {
      core::camera_rays(frames[0], 0, pixels, ro.data(), rd.data(), pool);
      const core::SampleArrays out{rp.data(), rdir.data(), rt.data(), rdt.data(), rranges.data(), rcap};
      const sdk::MarchResult mr = core::march_rays(bits.data(), R, 1, sdk::MarchConfig{}, ro.data(), rd.data(),
                                                   pixels, out, scratch, pool);
      count = mr.sample_count;
      core::field_forward(model, field_params.data(), rp.data(), rdir.data(), mr.sample_count, false, rsig.data(),
                          rcol.data(), nullptr, pool);
      core::composite_forward(sdk::CompositeConfig{}, rt.data(), rdt.data(), rranges.data(), pixels, rsig.data(),
                              rcol.data(), image.data(), depth.data(), nullptr, nullptr, pool);
    });
  };
  sdk::RenderStats translucent_stats, opaque_stats;
  const double t_rounds = render_in_rounds(params, translucent_stats);
  std::vector<float> opaque = params;
  {
    // sigma = exp(out0) with out0 = w0 . h, h >= 0 after the ReLU: with w0 = k |w0| the
    // log-density is k times its value at k = 1, so k puts the median log-density at 7
    // (sigma ~ 1e3 per field unit: alpha ~ 0.85 per minimal step, opaque after a few samples).
    for (int k = 0; k < model.density_hidden; ++k)
      opaque[model.layout.density_w1 + k] = std::fabs(opaque[model.layout.density_w1 + k]);
    const std::uint32_t probe = 4096;
    std::vector<float> sigma(probe);
    core::field_forward(model, opaque.data(), pos.data(), nullptr, probe, true, sigma.data(), nullptr, nullptr, pool);
    for (float& x : sigma) x = std::log(std::max(x, 1e-30f));
    std::nth_element(sigma.begin(), sigma.begin() + probe / 2, sigma.end());
    const float scale = 7.0f / std::max(sigma[probe / 2], 1e-6f);
    for (int k = 0; k < model.density_hidden; ++k) opaque[model.layout.density_w1 + k] *= scale;
  }
  std::uint64_t opaque_reference_samples = 0;
  const double t_opaque_reference = render_reference(opaque, opaque_reference_samples);
  const double t_opaque_rounds = render_in_rounds(opaque, opaque_stats);

  std::printf("bench_gpu_cpu: %d threads, ISA %s, %u samples, field 16x2^%d + 64-wide MLPs, best of %d\n",
              threads, core::simd::active_isa(), samples, log2_table, repeats);
  std::printf("| measurement | value |\n|---|---|\n");
  std::printf("| FMA peak (measured, %d threads) | %.1f GFLOP/s |\n", threads, peak);
  std::printf("| MLP FLOPs per sample, fwd+bwd | %.1f k |\n", mlp_flops * 1e-3);
  std::printf("| field forward | %.2f M samples/s |\n", samples / t_fwd * 1e-6);
  std::printf("| field backward | %.2f M samples/s |\n", samples / t_bwd * 1e-6);
  std::printf(
      "| field fwd+bwd, uniform random positions (fused, encoding + MLPs) | %.2f M samples/s, %.1f GFLOP/s "
      "MLP-equivalent (%.0f%% of peak) |\n",
      samples / t_field * 1e-6, mlp_flops * samples / t_field * 1e-9,
      100.0 * mlp_flops * samples / t_field * 1e-9 / peak);
  std::printf(
      "| field fwd+bwd on marched ray samples (%u) | %.2f M samples/s, %.1f GFLOP/s MLP-equivalent (%.0f%% "
      "of peak) |\n",
      ray_samples, ray_samples / t_ray_field * 1e-6, mlp_flops * ray_samples / t_ray_field * 1e-9,
      100.0 * mlp_flops * ray_samples / t_ray_field * 1e-9 / peak);
  std::printf("| MLP part alone (same products, no encoding) | %.1f GFLOP/s (%.0f%% of peak) |\n",
              mlp_flops * samples / t_mlp * 1e-9, 100.0 * mlp_flops * samples / t_mlp * 1e-9 / peak);
  std::printf("| naive per-sample loops fwd+bwd | %.3f M samples/s (fused is %.1fx faster) |\n",
              samples / t_naive * 1e-6, t_naive / t_field);
  std::printf("| training step (%u rays, %llu samples) | %.1f ms, %.2f M samples/s |\n", rays,
              static_cast<unsigned long long>(step_samples), t_step * 1e3, step_samples / t_step * 1e-6);
  std::printf("| render 320x240, untrained (translucent) field: march -> field -> composite (%llu samples) | %.1f ms |\n",
              static_cast<unsigned long long>(render_samples), t_render * 1e3);
  std::printf("| same, render_rays in rounds (%llu samples, %u rounds) | %.1f ms (%.2fx) |\n",
              static_cast<unsigned long long>(translucent_stats.samples), translucent_stats.rounds, t_rounds * 1e3,
              t_render / t_rounds);
  std::printf("| render 320x240, opaque sphere: march -> field -> composite (%llu samples) | %.1f ms |\n",
              static_cast<unsigned long long>(opaque_reference_samples), t_opaque_reference * 1e3);
  std::printf("| same, render_rays in rounds (%llu samples, %u rounds) | %.1f ms (%.2fx faster) |\n",
              static_cast<unsigned long long>(opaque_stats.samples), opaque_stats.rounds, t_opaque_rounds * 1e3,
              t_opaque_reference / t_opaque_rounds);
  return 0;
}
