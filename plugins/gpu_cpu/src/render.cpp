// render_rays on the CPU: rounds of (march a few samples per alive ray -> field -> composite ->
// retire -> compact), instant-ngp's testbed renderer. Every ray's samples are exactly
// march_rays' (the same resumable march_advance, march.h) and are composited with
// composite_forward's operations in the same order, and the field's output for a sample does not
// depend on the block it lands in (blocks are padded, columns independent), so the image equals
// the reference path's bit for bit, whatever the round schedule or thread count.
//
// Threads: marching and compositing split the alive rays statically (contiguous ranges), the
// field splits the round's samples by blocks (field_forward); the alive list is compacted in ray
// order on the calling thread (a few 10k indices per round).
#include "render.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "kernels.h"
#include "march.h"

namespace orbeez::gpu_cpu {

std::size_t RenderScratch::bytes() const {
  return state.capacity() * sizeof(RenderRayState) +
         (alive.capacity() + next.capacity() + count.capacity()) * sizeof(std::uint32_t) +
         first.capacity() * sizeof(std::uint64_t) +
         (positions.capacity() + directions.capacity() + t.capacity() + dt.capacity() + density.capacity() +
          rgb.capacity()) *
             sizeof(float) +
         thread_samples.capacity() * sizeof(std::uint64_t);
}

namespace {

template <typename T>
void grow(std::vector<T>& v, std::size_t n) {
  if (v.size() < n) v.resize(n);
}

}  // namespace

sdk::RenderStats render_rays(const FieldModel& model, const float* params, const std::uint8_t* bitfield,
                             int resolution, int cascades, const sdk::RenderConfig& config, const float* origins,
                             const float* directions, std::uint32_t ray_count, float* out_rgb, float* out_depth,
                             float* out_opacity, RenderScratch& s, ThreadPool& pool, const sdk::RenderReadout* readout,
                             float* out_depth_at_level) {
  sdk::RenderStats stats;
  const bool density_only = readout && readout->density_only;
  const float level = readout ? readout->level : 0.5f;
  const float stop_opacity = readout ? readout->stop_opacity : 2.0f;
  // The opacity stop, once a level <= the stop has been crossed too: the float running opacity
  // can reach the stop a sample before the double sum of the crossing reaches an equal level.
  auto stopped = [&](const RenderRayState& st) {
    return st.opacity >= stop_opacity && (st.crossed || level > stop_opacity);
  };
  const MarchGrid grid{bitfield, resolution, cascades};
  const sdk::MarchConfig& march = config.march;
  const sdk::CompositeConfig& composite = config.composite;
  const float* background = composite.background;
  const int threads = pool.size();
  grow(s.state, ray_count);
  s.thread_samples.assign(threads, 0);

  // Writes a retired ray's result (composite_forward's final expressions).
  auto finish = [&](std::uint32_t r, const RenderRayState& st) {
    if (out_rgb && !density_only)
      for (int k = 0; k < 3; ++k) out_rgb[3 * r + k] = st.rgb[k] + st.T * background[k];
    if (out_depth) out_depth[r] = st.depth;
    if (out_opacity) out_opacity[r] = st.opacity;
    if (out_depth_at_level) out_depth_at_level[r] = st.crossed ? st.crossing : 0.0f;
  };

  // Entry: rays that miss the grid are background now; the others start alive.
  std::vector<char> enters(ray_count, 0);
  pool.run([&](int thread, int nthreads) {
    const std::uint64_t begin = ThreadPool::range_begin(ray_count, thread, nthreads);
    const std::uint64_t end = ThreadPool::range_begin(ray_count, thread + 1, nthreads);
    for (std::uint64_t r = begin; r < end; ++r) {
      RenderRayState& st = s.state[r];
      st = RenderRayState{};
      if (march_entry(grid, march, origins + 3 * r, directions + 3 * r, r, st.t, st.t1)) {
        enters[r] = 1;
      } else {
        finish(static_cast<std::uint32_t>(r), st);
      }
    }
  });
  s.alive.clear();
  for (std::uint32_t r = 0; r < ray_count; ++r)
    if (enters[r]) s.alive.push_back(r);

  const std::uint32_t min_steps = std::max<std::uint32_t>(1, config.min_steps_per_round);
  const std::uint32_t max_steps = std::max(min_steps, config.max_steps_per_round);
  while (!s.alive.empty()) {
    const auto alive = static_cast<std::uint32_t>(s.alive.size());
    const std::uint32_t steps =
        std::clamp<std::uint32_t>(std::max<std::uint32_t>(1, config.round_samples / alive), min_steps, max_steps);
    const std::size_t slots = static_cast<std::size_t>(alive) * steps;
    grow(s.positions, 3 * slots);
    grow(s.directions, 3 * slots);
    grow(s.t, slots);
    grow(s.dt, slots);
    grow(s.first, alive);
    grow(s.count, alive);

    // March: thread th owns alive slots [b, e) and writes their samples packed from b * steps.
    pool.run([&](int thread, int nthreads) {
      const std::uint64_t b = ThreadPool::range_begin(alive, thread, nthreads);
      const std::uint64_t e = ThreadPool::range_begin(alive, thread + 1, nthreads);
      std::uint64_t k = b * steps;
      for (std::uint64_t i = b; i < e; ++i) {
        const std::uint32_t r = s.alive[i];
        RenderRayState& st = s.state[r];
        const float* o = origins + 3 * r;
        const float* d = directions + 3 * r;
        s.first[i] = k;
        s.count[i] = march_advance(grid, march, o, d, st.t, st.t1, st.n, steps, [&](const float* p, float ts, float dt) {
          for (int a = 0; a < 3; ++a) {
            s.positions[3 * k + a] = p[a];
            s.directions[3 * k + a] = d[a];
          }
          s.t[k] = ts;
          s.dt[k] = dt;
          ++k;
        });
      }
      s.thread_samples[thread] = k - b * steps;
    });
    // Pack the threads' runs into one array for the field (ascending, so memmove never
    // overwrites a run before it moves).
    std::uint64_t total = 0;
    std::vector<std::uint64_t> shift(threads, 0);
    for (int th = 0; th < threads; ++th) {
      const std::uint64_t base = ThreadPool::range_begin(alive, th, threads) * steps;
      const std::uint64_t n = s.thread_samples[th];
      shift[th] = base - total;
      if (shift[th] > 0 && n > 0) {
        std::memmove(s.positions.data() + 3 * total, s.positions.data() + 3 * base, 3 * n * sizeof(float));
        std::memmove(s.directions.data() + 3 * total, s.directions.data() + 3 * base, 3 * n * sizeof(float));
        std::memmove(s.t.data() + total, s.t.data() + base, n * sizeof(float));
        std::memmove(s.dt.data() + total, s.dt.data() + base, n * sizeof(float));
      }
      total += n;
    }
    grow(s.density, total);
    grow(s.rgb, 3 * total);
    if (total > 0) {
      field_forward(model, params, s.positions.data(), s.directions.data(), static_cast<std::uint32_t>(total),
                    density_only, s.density.data(), s.rgb.data(), nullptr, pool);
    }
    stats.samples += total;
    ++stats.rounds;

    // Composite (Eq. 3-5, composite_forward's operations) and retire.
    std::vector<char> keep(alive, 0);
    pool.run([&](int thread, int nthreads) {
      const std::uint64_t b = ThreadPool::range_begin(alive, thread, nthreads);
      const std::uint64_t e = ThreadPool::range_begin(alive, thread + 1, nthreads);
      const std::uint64_t off = shift[thread];
      for (std::uint64_t i = b; i < e; ++i) {
        const std::uint32_t r = s.alive[i];
        RenderRayState& st = s.state[r];
        const std::uint64_t first = s.first[i] - off;
        for (std::uint64_t j = first; j < first + s.count[i]; ++j) {
          if (st.T < composite.min_transmittance) break;  // early ray termination
          const float alpha = 1.0f - std::exp(-s.density[j] * s.dt[j]);  // Eq. 4
          const float w = st.T * alpha;                                  // Eq. 5
          if (!density_only)
            for (int k = 0; k < 3; ++k) st.rgb[k] += w * s.rgb[3 * j + k];  // Eq. 3
          st.depth += w * s.t[j];
          st.opacity += w;
          st.T *= 1.0f - alpha;
          if (readout && !st.crossed)
            st.crossed = sdk::opacity_crossing_step(st.level_opacity, w, s.t[j], s.dt[j], level, st.crossing);
          if (stopped(st)) break;  // the readout's early exit
        }
        if (st.T < composite.min_transmittance || stopped(st) || march_done(march, st.t, st.t1, st.n)) {
          finish(r, st);
        } else {
          keep[i] = 1;
        }
      }
    });
    s.next.clear();
    for (std::uint32_t i = 0; i < alive; ++i)
      if (keep[i]) s.next.push_back(s.alive[i]);
    s.alive.swap(s.next);
  }
  return stats;
}

}  // namespace orbeez::gpu_cpu
