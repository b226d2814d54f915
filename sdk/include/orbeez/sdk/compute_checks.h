// Validity rules of the compute value types (compute_backend.h), in one place for every backend.
//
// The rules below do not depend on how a backend runs the kernels: they are the contract of the
// value types themselves (a MarchConfig with max_step < min_step means nothing on any device).
// Each function returns an empty string when the value is valid, else one sentence naming what
// is wrong, which a backend prefixes with its name and the call ("gpu_cuda: march_rays: ...")
// and returns as Status::invalid_argument. A backend may accept less than these rules allow (its
// own limits, e.g. a device's shared memory), never more: the parity tests run gpu_cpu and
// gpu_cuda on identical inputs and expect the same answer.
//
// Kept out of compute_backend.h on purpose: only backends need it, and a map that validates its
// own configuration before calling a backend may include it too. Header-only, no state; safe
// from any thread.
#pragma once

#include <cmath>
#include <cstdint>
#include <sstream>
#include <string>

#include "orbeez/sdk/compute_backend.h"
#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

// Cells of the grid over all cascades (cascades x R^3). Density buffers hold that many f32, the
// bitfield that many bits.
inline std::uint64_t occupancy_cells(const OccupancyGrid& grid) {
  const std::uint64_t r = grid.resolution > 0 ? static_cast<std::uint64_t>(grid.resolution) : 0;
  const std::uint64_t c = grid.cascades > 0 ? static_cast<std::uint64_t>(grid.cascades) : 0;
  return c * r * r * r;
}

// FieldConfig: the shapes every backend's kernels are written for. The widths are multiples of
// 16 so that the MLP kernels can tile them (AVX-512 lanes on the CPU, 16x16 tensor-core
// fragments on CUDA); the finest level stays below 2^20 cells so grid coordinates fit the hash
// arithmetic in 32 bits.
inline std::string field_config_problem(const FieldConfig& c) {
  std::ostringstream e;
  const HashGridConfig& g = c.grid;
  if (g.levels < 1 || g.levels > 32) e << "grid.levels must be in 1..32 (got " << g.levels << "); ";
  if (g.features_per_level != 1 && g.features_per_level != 2 && g.features_per_level != 4 &&
      g.features_per_level != 8)
    e << "grid.features_per_level must be 1, 2, 4 or 8 (got " << g.features_per_level << "); ";
  if (g.log2_table_size < 14 || g.log2_table_size > 24)
    e << "grid.log2_table_size must be in 14..24 (got " << g.log2_table_size << "); ";
  if (g.base_resolution < 2 || g.base_resolution > 1 << 16)
    e << "grid.base_resolution must be in 2..65536 (got " << g.base_resolution << "); ";
  if (!(g.per_level_scale >= 1.0 && g.per_level_scale <= 4.0))
    e << "grid.per_level_scale must be in [1, 4] (got " << g.per_level_scale << "); ";
  // In double: hash_level_resolution's u32 cast would overflow for the configs this rejects.
  if (e.str().empty() && g.base_resolution * std::pow(g.per_level_scale, g.levels - 1) > double(1u << 20))
    e << "the finest level's resolution exceeds 2^20 cells; lower per_level_scale or levels; ";
  const auto multiple_of_16 = [&](const char* name, int v) {
    if (v < 16 || v % 16 != 0 || v > 1024)
      e << name << " must be a multiple of 16 in 16..1024 (got " << v << ") for the tiled MLP kernels; ";
  };
  multiple_of_16("levels * features_per_level", g.levels * g.features_per_level);
  multiple_of_16("density_hidden", c.density_hidden);
  multiple_of_16("color_hidden", c.color_hidden);
  if (c.geo_features < 1 || c.geo_features > 1024) e << "geo_features must be in 1..1024; ";
  if (c.sh_degree < 1 || c.sh_degree > 4)
    e << "sh_degree must be 1..4 (got " << c.sh_degree << "); ";
  else
    multiple_of_16("geo_features + sh_degree^2", c.geo_features + c.sh_degree * c.sh_degree);
  if (c.color_hidden_layers < 1 || c.color_hidden_layers > 8)
    e << "color_hidden_layers must be in 1..8 (got " << c.color_hidden_layers << "); ";
  std::string s = e.str();
  if (!s.empty()) s.resize(s.size() - 2);  // the trailing "; "
  return s;
}

// OccupancyGrid: an even resolution (cascade c's cube is the middle half of cascade c+1's, which
// lands on cell boundaries only when R is even), at most 16 cascades, and cell indices that fit
// u32.
inline std::string occupancy_grid_problem(const OccupancyGrid& g) {
  if (g.resolution < 8 || g.resolution > 1024 || g.resolution % 2 != 0 || g.cascades < 1 || g.cascades > 16 ||
      occupancy_cells(g) > (1ull << 32))
    return "OccupancyGrid needs an even resolution in 8..1024 and 1..16 cascades (got " +
           std::to_string(g.resolution) + ", " + std::to_string(g.cascades) + ")";
  return {};
}

// RayFrame: a real pinhole (the distortion is optional) and a pixel count that fits u32.
inline std::string ray_frame_problem(const RayFrame& f) {
  if (f.width == 0 || f.height == 0 || !(f.fx > 0.0f) || !(f.fy > 0.0f) || !std::isfinite(f.cx) ||
      !std::isfinite(f.cy))
    return "RayFrame needs width, height > 0 and fx, fy > 0";
  if (static_cast<std::uint64_t>(f.width) * f.height > (1ull << 32)) return "more than 2^32 pixels";
  return {};
}

// MarchConfig: steps in field units, 0 < min_step <= max_step (finite; the step grows with t by
// cone_angle between the two), and a non-empty [t_near, t_far).
inline std::string march_config_problem(const MarchConfig& m) {
  if (!(m.min_step > 0.0f && m.max_step >= m.min_step && m.cone_angle >= 0.0f && m.t_near >= 0.0f &&
        m.t_far > m.t_near && std::isfinite(m.max_step)))
    return "MarchConfig needs 0 < min_step <= max_step (finite), cone_angle >= 0 and 0 <= t_near < t_far";
  return {};
}

// CompositeConfig: early termination below a transmittance in [0, 1) (1 would stop every ray
// before its first sample).
inline std::string composite_config_problem(const CompositeConfig& c) {
  if (!(c.min_transmittance >= 0.0f && c.min_transmittance < 1.0f))
    return "composite.min_transmittance must be in [0, 1)";
  return {};
}

// RenderConfig: its march and composite parts, and a round schedule that makes progress.
inline std::string render_config_problem(const RenderConfig& r) {
  std::string problem = march_config_problem(r.march);
  if (!problem.empty()) return "RenderConfig.march: " + problem;
  if (r.round_samples == 0 || r.min_steps_per_round == 0 || r.max_steps_per_round < r.min_steps_per_round)
    return "RenderConfig needs round_samples >= 1 and 1 <= min_steps_per_round <= max_steps_per_round";
  problem = composite_config_problem(r.composite);
  if (!problem.empty()) return "RenderConfig." + problem;
  return {};
}

inline std::string loss_config_problem(const LossConfig& c) {
  if (c.kind != LossKind::l2 && c.kind != LossKind::huber) return "unknown LossKind";
  if (c.kind == LossKind::huber && !(c.huber_delta > 0.0f)) return "huber_delta must be > 0";
  return {};
}

// Adam: moments' decay rates in [0, 1); step is 1-based (bias correction divides by 1 - beta^step).
inline std::string adam_problem(const AdamConfig& c, std::uint64_t step) {
  if (step == 0) return "step is 1-based (got 0)";
  if (!(c.beta1 >= 0.0f && c.beta1 < 1.0f && c.beta2 >= 0.0f && c.beta2 < 1.0f && c.learning_rate >= 0.0f &&
        c.epsilon >= 0.0f))
    return "need 0 <= beta1, beta2 < 1, learning_rate >= 0, epsilon >= 0";
  return {};
}

inline std::string occupancy_update_problem(const OccupancyUpdateConfig& c) {
  if (!(c.decay >= 0.0f && c.decay <= 1.0f && c.min_step > 0.0f && c.opacity_threshold >= 0.0f))
    return "OccupancyUpdateConfig needs decay in [0,1], min_step > 0, opacity_threshold >= 0";
  return {};
}

// occupancy_finalize: thresholds are densities (1/field unit), finite and >= 0.
inline std::string occupancy_finalize_problem(const OccupancyFinalizeConfig& c) {
  if (!(c.sigma_threshold >= 0.0f && std::isfinite(c.sigma_threshold) && c.sigma_floor >= 0.0f &&
        std::isfinite(c.sigma_floor)))
    return "OccupancyFinalizeConfig needs finite sigma_threshold >= 0 and sigma_floor >= 0";
  return {};
}

// occupancy_mark_cells: the floor is a density (1/field unit).
inline std::string mark_cells_problem(float density_floor) {
  if (!(density_floor >= 0.0f && std::isfinite(density_floor))) return "density_floor must be finite and >= 0";
  return {};
}

// scale_near_gradients: t0 is a distance; NaN or infinity would turn every gradient into NaN or 0.
inline std::string near_gradient_problem(float t0) {
  if (!std::isfinite(t0)) return "t0 must be finite (<= 0 turns the scaling off)";
  return {};
}

// render_rays_readout: the level is an opacity strictly inside (0, 1); the stop is a positive
// opacity (> 1 turns it off).
inline std::string render_readout_problem(const RenderReadout& r) {
  if (!(r.level > 0.0f && r.level < 1.0f)) return "RenderReadout.level must lie in (0, 1)";
  if (!(r.stop_opacity > 0.0f) || std::isnan(r.stop_opacity))
    return "RenderReadout.stop_opacity must be > 0 (> 1: never stop)";
  return {};
}

ORBEEZ_SDK_NAMESPACE_END
