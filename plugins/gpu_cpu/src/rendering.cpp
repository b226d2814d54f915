// Volume rendering (paper Eq. 3-5) and its gradient, the losses and Adam.
#include <algorithm>
#include <cmath>

#include "kernels.h"

namespace orbeez::gpu_cpu {

void composite_forward(const sdk::CompositeConfig& config, const float* t, const float* dt,
                       const std::uint32_t* ray_ranges, std::uint32_t ray_count, const float* density,
                       const float* rgb, float* ray_rgb, float* ray_depth, float* ray_opacity, float* weights,
                       ThreadPool& pool) {
  pool.run([&](int thread, int threads) {
    const std::uint64_t begin = ThreadPool::range_begin(ray_count, thread, threads);
    const std::uint64_t end = ThreadPool::range_begin(ray_count, thread + 1, threads);
    for (std::uint64_t r = begin; r < end; ++r) {
      const std::uint32_t first = ray_ranges[2 * r], n = ray_ranges[2 * r + 1];
      float T = 1.0f, c[3] = {0, 0, 0}, depth = 0.0f, opacity = 0.0f;
      for (std::uint32_t i = first; i < first + n; ++i) {
        // Early ray termination: samples seen through less than min_transmittance weigh 0.
        if (T < config.min_transmittance) {
          if (weights) weights[i] = 0.0f;
          continue;
        }
        const float alpha = 1.0f - std::exp(-density[i] * dt[i]);  // Eq. 4
        const float w = T * alpha;                                 // Eq. 5
        for (int k = 0; k < 3; ++k) c[k] += w * rgb[3 * i + k];    // Eq. 3
        depth += w * t[i];
        opacity += w;
        if (weights) weights[i] = w;
        T *= 1.0f - alpha;
      }
      for (int k = 0; k < 3; ++k) ray_rgb[3 * r + k] = c[k] + T * config.background[k];
      if (ray_depth) ray_depth[r] = depth;
      if (ray_opacity) ray_opacity[r] = opacity;
    }
  });
}

void composite_backward(const sdk::CompositeConfig& config, const float* t, const float* dt,
                        const std::uint32_t* ray_ranges, std::uint32_t ray_count, const float* density,
                        const float* rgb, const float* ray_rgb, const float* ray_depth,
                        const float* d_ray_rgb, const float* d_ray_depth, float* d_density, float* d_rgb,
                        ThreadPool& pool) {
  // With T_{i+1} = T_i exp(-sigma_i dt_i): d w_i / d sigma_i = dt_i T_{i+1}, and every later
  // weight and the background's T_N scale by exp(-sigma_i dt_i), so
  //   dC/dsigma_i = dt_i (T_{i+1} c_i - (C - sum_{j<=i} w_j c_j)),
  // the bracket's second term being everything behind sample i (background included); the same
  // holds for depth with t_i for c_i and no background. dC/dc_i = w_i.
  pool.run([&](int thread, int threads) {
    const std::uint64_t begin = ThreadPool::range_begin(ray_count, thread, threads);
    const std::uint64_t end = ThreadPool::range_begin(ray_count, thread + 1, threads);
    for (std::uint64_t r = begin; r < end; ++r) {
      const std::uint32_t first = ray_ranges[2 * r], n = ray_ranges[2 * r + 1];
      const float* C = ray_rgb + 3 * r;
      const float* dC = d_ray_rgb + 3 * r;
      const float D = ray_depth ? ray_depth[r] : 0.0f;
      const float dD = d_ray_depth ? d_ray_depth[r] : 0.0f;
      float T = 1.0f, acc[3] = {0, 0, 0}, acc_depth = 0.0f;
      for (std::uint32_t i = first; i < first + n; ++i) {
        if (T < config.min_transmittance) {
          d_density[i] = 0.0f;
          for (int k = 0; k < 3; ++k) d_rgb[3 * i + k] = 0.0f;
          continue;
        }
        const float transmit = std::exp(-density[i] * dt[i]);
        const float w = T * (1.0f - transmit);
        const float T_next = T * transmit;
        float g = 0.0f;
        for (int k = 0; k < 3; ++k) {
          acc[k] += w * rgb[3 * i + k];
          d_rgb[3 * i + k] = w * dC[k];
          g += dC[k] * (T_next * rgb[3 * i + k] - (C[k] - acc[k]));
        }
        acc_depth += w * t[i];
        g += dD * (T_next * t[i] - (D - acc_depth));
        d_density[i] = dt[i] * g;
        T = T_next;
      }
    }
  });
}

void ray_gradients(const float* t, const std::uint32_t* ray_ranges, std::uint32_t ray_count,
                   const float* d_sample_positions, const float* d_sample_directions, float* d_origins,
                   float* d_directions, ThreadPool& pool) {
  // x_i = o + t_i d and dir_i = d (march_rays), t_i held fixed: dx_i/do = I, dx_i/dd = t_i I.
  // One ray per thread iteration, its samples summed in order: bitwise repeatable.
  pool.run([&](int thread, int threads) {
    const std::uint64_t begin = ThreadPool::range_begin(ray_count, thread, threads);
    const std::uint64_t end = ThreadPool::range_begin(ray_count, thread + 1, threads);
    for (std::uint64_t r = begin; r < end; ++r) {
      const std::uint32_t first = ray_ranges[2 * r], n = ray_ranges[2 * r + 1];
      float go[3] = {0, 0, 0}, gd[3] = {0, 0, 0};
      for (std::uint32_t i = first; i < first + n; ++i) {
        const float* g = d_sample_positions + 3 * static_cast<std::size_t>(i);
        for (int k = 0; k < 3; ++k) {
          go[k] += g[k];
          gd[k] += t[i] * g[k];
        }
        if (d_sample_directions)
          for (int k = 0; k < 3; ++k) gd[k] += d_sample_directions[3 * static_cast<std::size_t>(i) + k];
      }
      for (int k = 0; k < 3; ++k) {
        d_origins[3 * r + k] = go[k];
        d_directions[3 * r + k] = gd[k];
      }
    }
  });
}

double loss_value(const sdk::LossConfig& config, float residual) {
  const double r = residual;
  if (config.kind == sdk::LossKind::huber) {
    const double a = std::fabs(r), delta = config.huber_delta;
    return a <= delta ? 0.5 * r * r : delta * (a - 0.5 * delta);
  }
  return r * r;
}

float loss_derivative(const sdk::LossConfig& config, float residual) {
  if (config.kind == sdk::LossKind::huber) {
    const float delta = config.huber_delta;
    return std::fabs(residual) <= delta ? residual : (residual > 0.0f ? delta : -delta);
  }
  return 2.0f * residual;
}

double color_loss(const sdk::LossConfig& config, const float* predicted, const float* target_rgba,
                  std::uint32_t ray_count, float* d_predicted) {
  if (ray_count == 0) return 0.0;
  const double elements = 3.0 * ray_count;
  const float scale = static_cast<float>(1.0 / elements);
  double sum = 0.0;
  for (std::uint32_t r = 0; r < ray_count; ++r) {
    for (int k = 0; k < 3; ++k) {
      const float residual = predicted[3 * r + k] - target_rgba[4 * r + k];
      sum += loss_value(config, residual);
      d_predicted[3 * r + k] = loss_derivative(config, residual) * scale;
    }
  }
  return sum / elements;
}

double depth_loss(const sdk::LossConfig& config, float weight, const float* predicted, const float* target,
                  std::uint32_t ray_count, float* d_predicted) {
  std::uint32_t valid = 0;
  for (std::uint32_t r = 0; r < ray_count; ++r) valid += target[r] > 0.0f ? 1u : 0u;
  if (valid == 0) {
    std::fill(d_predicted, d_predicted + ray_count, 0.0f);
    return 0.0;
  }
  const float scale = weight / static_cast<float>(valid);
  double sum = 0.0;
  for (std::uint32_t r = 0; r < ray_count; ++r) {
    if (!(target[r] > 0.0f)) {
      d_predicted[r] = 0.0f;
      continue;
    }
    const float residual = predicted[r] - target[r];
    sum += loss_value(config, residual);
    d_predicted[r] = loss_derivative(config, residual) * scale;
  }
  return weight * sum / valid;
}

namespace {

// One thread's range of adam_step. Branch-free, so the compiler vectorises it (the selects become
// blends / masked stores; a profile of 7-Scenes training had the scalar loop with its branch at
// 19 % of the step: 12.2 M parameters a step). An untouched entry (gradient exactly 0) keeps its
// value and moments (instant-ngp): its update is computed and discarded. The arithmetic is the
// scalar form's operation for operation and this file is compiled without FMA contraction and
// without errno for sqrt (CMakeLists.txt), so every clone gives the same bits as the others.
__attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
void adam_range(float learning_rate, float beta1, float beta2, float epsilon, float l2, float inv_c1, float inv_c2,
                float* __restrict params, const float* __restrict gradients, float* __restrict m,
                float* __restrict v, std::uint64_t begin, std::uint64_t end) {
  const float one_minus_beta1 = 1.0f - beta1, one_minus_beta2 = 1.0f - beta2;
  for (std::uint64_t i = begin; i < end; ++i) {
    const float raw = gradients[i];
    const float p = params[i];
    const float g = raw + l2 * p;
    const float mi = beta1 * m[i] + one_minus_beta1 * g;
    const float vi = beta2 * v[i] + one_minus_beta2 * g * g;
    const float m_hat = mi * inv_c1, v_hat = vi * inv_c2;
    const float updated = p - learning_rate * m_hat / (std::sqrt(v_hat) + epsilon);
    const bool touched = raw != 0.0f;
    m[i] = touched ? mi : m[i];
    v[i] = touched ? vi : v[i];
    params[i] = touched ? updated : p;
  }
}

}  // namespace

void adam_step(const sdk::AdamConfig& c, float* params, const float* gradients, float* m, float* v,
               std::uint64_t count, std::uint64_t step, ThreadPool& pool) {
  // Bias corrections of Kingma & Ba, Alg. 1, folded into the step size.
  const double correction1 = 1.0 - std::pow(static_cast<double>(c.beta1), static_cast<double>(step));
  const double correction2 = 1.0 - std::pow(static_cast<double>(c.beta2), static_cast<double>(step));
  const float inv_c1 = static_cast<float>(1.0 / correction1);
  const float inv_c2 = static_cast<float>(1.0 / correction2);
  pool.run([&](int thread, int threads) {
    const std::uint64_t begin = ThreadPool::range_begin(count, thread, threads);
    const std::uint64_t end = ThreadPool::range_begin(count, thread + 1, threads);
    adam_range(c.learning_rate, c.beta1, c.beta2, c.epsilon, c.l2, inv_c1, inv_c2, params, gradients, m, v, begin, end);
  });
}

}  // namespace orbeez::gpu_cpu
