// The field of instant-ngp (Mueller et al. 2022, Sec. 3-4) as used by Orbeez-SLAM (Sec. III-B):
// a multiresolution hash encoding of the position, a density MLP whose first output is the
// log-density, and a colour MLP on [density-net outputs, SH_4(direction)]. Forward and backward
// run on blocks of simd::kBlock samples stored structure-of-arrays, so every layer is one
// vectorised matrix product (simd::gemm).
//
// Conventions (the contract in compute_backend.h, plus what it leaves open):
//  - Positions are clamped to cascade 0's unit cube before encoding: the hash grid covers
//    [0,1]^3, samples in outer cascades see the values on its boundary (with their own view
//    direction in the colour net).
//  - sigma = exp(min(out0, kMaxLogDensity)); the backward pass uses d sigma / d out0 =
//    exp(min(out0, kMaxLogDensity)) everywhere (instant-ngp's truncated exp: the clamp bounds
//    sigma, and the gradient never vanishes, so a saturated sample can still be pulled back).
//  - rgb = sigmoid(colour-net output).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "aligned.h"
#include "orbeez/sdk/compute_backend.h"
#include "thread_pool.h"

namespace orbeez::gpu_cpu {

// exp(15) = 3.3e6 per field unit: opaque within 1e-5 field units, far below any step, and
// still finite in fp32 through the compositing products.
constexpr float kMaxLogDensity = 15.0f;

// Shapes derived once from a FieldConfig.
struct FieldModel {
  sdk::FieldConfig config;
  sdk::FieldLayout layout;
  int levels = 0, features = 0;
  int encoding_width = 0;                 // E = L * F
  int density_hidden = 0;                 // Hd
  int geo = 0;                            // G
  int sh_coefficients = 0;                // S = sh_degree^2
  int color_input = 0;                    // G + S
  int color_hidden = 0;                   // Hc
  int color_layers = 0;                   // hidden layers of the colour net
  std::vector<std::uint32_t> resolution;  // per level
  std::vector<bool> dense;                // per level: dense indexing
  std::uint32_t hash_mask = 0;            // T - 1

  // Floats of one block of activations in a workspace.
  std::size_t block_floats() const;
  // Multiply-adds per sample of the MLPs (forward, or forward + backward as field_backward runs
  // them), for the benchmark's GFLOP/s.
  double mlp_macs_forward() const;
  double mlp_macs_backward() const;
};

// Expects a config that passed sdk::field_config_problem (compute_checks.h); the plugin checks.
FieldModel make_field_model(const sdk::FieldConfig& config);

// What field_forward keeps for field_backward.
struct FieldWorkspace {
  AlignedBytes storage;
  std::uint32_t count = 0;
  bool density_only = false;
  bool valid = false;
  std::string config_key;  // the model the activations belong to
  // Backward scratch kept between steps (fresh large allocations fault in zeroed pages on
  // every call): per-thread MLP gradient accumulators and gradient blocks.
  AlignedBytes mlp_gradients;
  std::vector<AlignedBytes> thread_scratch;
  std::size_t bytes() const { return storage.size(); }
};
std::string field_config_key(const sdk::FieldConfig& config);

// Initialisation of compute_backend.h: hash entries uniform in [-1e-4, 1e-4], MLP weights
// uniform in +-sqrt(6 / (fan_in + fan_out)); element i uses random_unit(seed, i).
void field_init(const FieldModel& model, float* params, std::uint64_t seed, ThreadPool& pool);

// positions/directions: N x 3; density N; rgb N x 3 (unless density_only; directions may be
// null then). workspace may be null (inference).
void field_forward(const FieldModel& model, const float* params, const float* positions,
                   const float* directions, std::uint32_t count, bool density_only, float* density,
                   float* rgb, FieldWorkspace* workspace, ThreadPool& pool);

// Adds dL/dparams to gradients for the forward kept in `workspace`. d_rgb may be null when the
// forward was density_only. Input gradients (compute_backend.h's FieldInputGradients), from the
// same pass: d_positions (N x 3) and d_directions (N x 3, needs `directions`, the forward's
// query directions) are written when non-null; gradients may be null (inputs only).
void field_backward(const FieldModel& model, const float* params, const float* positions,
                    const float* d_density, const float* d_rgb, FieldWorkspace& workspace, float* gradients,
                    ThreadPool& pool, float* d_positions = nullptr, float* d_directions = nullptr,
                    const float* directions = nullptr);

// Building blocks, exposed for the tests and the benchmark's naive baseline.
// The encoding of one level at one position: features [F], written to out.
void hash_encode_point(const FieldModel& model, const float* params, int level, const float* position,
                       float* out);
// Real spherical harmonics up to degree 4 (tiny-cuda-nn's ordering and constants) of a unit
// direction; writes `coefficients` (1, 4, 9 or 16) values.
void spherical_harmonics(const float* direction, int coefficients, float* out);

}  // namespace orbeez::gpu_cpu
