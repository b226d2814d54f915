// Ray generation and skip-voxel ray marching (paper Sec. III-B, Fig. 2; instant-ngp Sec. 4).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "kernels.h"
#include "march.h"
#include "random.h"

namespace orbeez::gpu_cpu {
namespace {

// Random streams of one seed, kept apart by a per-purpose salt.
constexpr std::uint64_t kSaltPixel = 0x70697865ull;

}  // namespace

bool cell_of(const float p[3], int resolution, int cascades, std::uint32_t& cell) {
  if (!(std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]))) return false;
  const int c = cascade_of(p);
  if (c >= cascades) return false;
  cell = cell_in_cascade(p, c, resolution);
  return true;
}

void pixel_ray(const sdk::RayFrame& f, float u, float v, float origin[3], float direction[3],
               float& cos_axis) {
  const float xd = (u - f.cx) / f.fx, yd = (v - f.cy) / f.fy;
  float x = xd, y = yd;
  const float k1 = f.distortion[0], k2 = f.distortion[1], p1 = f.distortion[2], p2 = f.distortion[3],
              k3 = f.distortion[4];
  if (k1 != 0.0f || k2 != 0.0f || p1 != 0.0f || p2 != 0.0f || k3 != 0.0f) {
    // Newton on the radtan model (camera.h's undistort, in fp32 with a fixed step count so a
    // GPU backend runs the same iterations): converges quadratically inside the image.
    for (int i = 0; i < 8; ++i) {
      const float r2 = x * x + y * y;
      const float radial = 1.0f + r2 * (k1 + r2 * (k2 + r2 * k3));
      const float ex = x * radial + 2.0f * p1 * x * y + p2 * (r2 + 2.0f * x * x) - xd;
      const float ey = y * radial + p1 * (r2 + 2.0f * y * y) + 2.0f * p2 * x * y - yd;
      const float dradial = k1 + r2 * (2.0f * k2 + 3.0f * r2 * k3);
      const float j00 = radial + 2.0f * x * x * dradial + 2.0f * p1 * y + 6.0f * p2 * x;
      const float j01 = 2.0f * x * y * dradial + 2.0f * p1 * x + 2.0f * p2 * y;
      const float j11 = radial + 2.0f * y * y * dradial + 6.0f * p1 * y + 2.0f * p2 * x;
      const float det = j00 * j11 - j01 * j01;
      if (!(std::fabs(det) > 1e-12f)) {
        x -= ex;
        y -= ey;
        continue;
      }
      x -= (j11 * ex - j01 * ey) / det;
      y -= (j00 * ey - j01 * ex) / det;
    }
  }
  const float inv = 1.0f / std::sqrt(x * x + y * y + 1.0f);
  const float d_cam[3] = {x * inv, y * inv, inv};
  const float* R = f.R_field_cam;
  for (int r = 0; r < 3; ++r) {
    direction[r] = R[3 * r] * d_cam[0] + R[3 * r + 1] * d_cam[1] + R[3 * r + 2] * d_cam[2];
    origin[r] = f.t_field_cam[r];
  }
  cos_axis = inv;
}

void camera_rays(const sdk::RayFrame& camera, std::uint32_t first_pixel, std::uint32_t count, float* origins,
                 float* directions, ThreadPool& pool) {
  pool.run([&](int thread, int threads) {
    const std::uint64_t begin = ThreadPool::range_begin(count, thread, threads);
    const std::uint64_t end = ThreadPool::range_begin(count, thread + 1, threads);
    for (std::uint64_t i = begin; i < end; ++i) {
      const std::uint64_t pixel = first_pixel + i;
      float cos_axis;
      pixel_ray(camera, static_cast<float>(pixel % camera.width), static_cast<float>(pixel / camera.width),
                origins + 3 * i, directions + 3 * i, cos_axis);
    }
  });
}

void sample_training_rays(const sdk::RayFrame* frames, std::uint32_t frame_count, const std::uint8_t* images,
                          std::uint32_t count, std::uint64_t seed, float* origins, float* directions,
                          float* target_rgba, float* target_depth, std::uint32_t* ray_frame,
                          ThreadPool& pool) {
  // Uniform over all pixels of all frames: a global pixel index, then its frame by bisection.
  std::vector<std::uint64_t> first(frame_count + 1, 0);
  for (std::uint32_t f = 0; f < frame_count; ++f)
    first[f + 1] = first[f] + static_cast<std::uint64_t>(frames[f].width) * frames[f].height;
  const std::uint64_t total = first[frame_count];
  pool.run([&](int thread, int threads) {
    const std::uint64_t begin = ThreadPool::range_begin(count, thread, threads);
    const std::uint64_t end = ThreadPool::range_begin(count, thread + 1, threads);
    for (std::uint64_t i = begin; i < end; ++i) {
      const std::uint64_t global = random_below(seed ^ kSaltPixel, i, total);
      const std::uint32_t f = static_cast<std::uint32_t>(
          std::upper_bound(first.begin(), first.end(), global) - first.begin() - 1);
      const sdk::RayFrame& frame = frames[f];
      const std::uint64_t pixel = global - first[f];
      float cos_axis;
      pixel_ray(frame, static_cast<float>(pixel % frame.width), static_cast<float>(pixel / frame.width),
                origins + 3 * i, directions + 3 * i, cos_axis);
      if (target_rgba) {
        const std::uint8_t* px = images + frame.pixel_offset + 4 * pixel;
        for (int c = 0; c < 4; ++c) target_rgba[4 * i + c] = static_cast<float>(px[c]) * (1.0f / 255.0f);
      }
      if (target_depth) {
        float z = 0.0f;
        if (frame.depth_offset != ~0ull) {
          std::memcpy(&z, images + frame.depth_offset + 4 * pixel, sizeof(float));
          if (!(std::isfinite(z) && z > 0.0f)) z = 0.0f;
        }
        // z-depth -> field distance along the unit ray: z * scale / cos(ray, optical axis).
        target_depth[i] = z > 0.0f ? z * frame.depth_to_field / cos_axis : 0.0f;
      }
      if (ray_frame) ray_frame[i] = f;
    }
  });
}

sdk::MarchResult march_rays(const std::uint8_t* bitfield, int resolution, int cascades,
                            const sdk::MarchConfig& config, const float* origins, const float* directions,
                            std::uint32_t ray_count, const SampleArrays& out, MarchScratch& scratch,
                            ThreadPool& pool) {
  const int threads = pool.size();
  scratch.samples.resize(threads);
  scratch.counts.assign(ray_count, 0);
  std::vector<char> truncated(threads, 0);
  const MarchGrid grid{bitfield, resolution, cascades};
  pool.run([&](int thread, int nthreads) {
    std::vector<float>& local = scratch.samples[thread];
    local.clear();
    std::uint64_t stored = 0;
    const std::uint64_t begin = ThreadPool::range_begin(ray_count, thread, nthreads);
    const std::uint64_t end = ThreadPool::range_begin(ray_count, thread + 1, nthreads);
    for (std::uint64_t r = begin; r < end; ++r) {
      const float* o = origins + 3 * r;
      const float* d = directions + 3 * r;
      float t = 0.0f, t1 = 0.0f;
      if (!march_entry(grid, config, o, d, r, t, t1)) continue;
      std::uint32_t n = 0;
      // Stop collecting once this thread alone holds `capacity` samples: the caller drops
      // everything past the capacity in ray order anyway.
      stored += march_advance(grid, config, o, d, t, t1, n, out.capacity - stored,
                              [&](const float* p, float ts, float dt) {
                                local.insert(local.end(), {p[0], p[1], p[2], d[0], d[1], d[2], ts, dt});
                              });
      if (stored >= out.capacity && t < t1 && n < config.max_samples_per_ray) truncated[thread] = 1;
      scratch.counts[r] = n;
    }
  });
  // Ray order decides who keeps samples at the capacity: ranges from a prefix sum.
  std::uint64_t total = 0;
  for (std::uint32_t r = 0; r < ray_count; ++r) {
    const std::uint64_t first = std::min<std::uint64_t>(total, out.capacity);
    const std::uint64_t kept = std::min<std::uint64_t>(scratch.counts[r], out.capacity - first);
    out.ray_ranges[2 * r] = static_cast<std::uint32_t>(first);
    out.ray_ranges[2 * r + 1] = static_cast<std::uint32_t>(kept);
    total += scratch.counts[r];
  }
  pool.run([&](int thread, int nthreads) {
    const std::vector<float>& local = scratch.samples[thread];
    const std::uint64_t begin = ThreadPool::range_begin(ray_count, thread, nthreads);
    const std::uint64_t end = ThreadPool::range_begin(ray_count, thread + 1, nthreads);
    std::uint64_t k = 0;  // position in this thread's list
    for (std::uint64_t r = begin; r < end; ++r) {
      const std::uint32_t first = out.ray_ranges[2 * r], kept = out.ray_ranges[2 * r + 1];
      for (std::uint32_t i = 0; i < kept; ++i) {
        const float* s = local.data() + 8 * (k + i);
        const std::uint64_t j = first + i;
        for (int a = 0; a < 3; ++a) {
          out.positions[3 * j + a] = s[a];
          out.directions[3 * j + a] = s[3 + a];
        }
        out.t[j] = s[6];
        out.dt[j] = s[7];
      }
      k += scratch.counts[r];
    }
  });
  sdk::MarchResult result;
  result.sample_count = static_cast<std::uint32_t>(std::min<std::uint64_t>(total, out.capacity));
  result.capacity_reached = total > out.capacity;
  for (char t : truncated) result.capacity_reached = result.capacity_reached || t != 0;
  return result;
}

}  // namespace orbeez::gpu_cpu
