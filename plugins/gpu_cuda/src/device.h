// The CUDA side of gpu_cuda behind a plain C++ interface: plugin.cpp (compiled by the host
// compiler with the project's warnings) sees no CUDA type; device pointers are void*/float*,
// streams are void* (a cudaStream_t inside the .cu files). Every function returns an empty
// string on success, else the CUDA error text with the operation that failed.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "orbeez/sdk/compute_backend.h"

namespace orbeez::gpu_cuda {

using Stream = void*;

// ---- device, memory, streams (device.cu) ----
struct DeviceProperties {
  std::string name;
  std::uint64_t memory_bytes = 0;
  int multiprocessors = 0;
  int major = 0, minor = 0;
};
// Number of CUDA devices; a missing driver or no device gives count 0 and the runtime's reason.
// The runtime loads libcuda lazily here, so the plugin itself loads on a machine without one.
std::string device_count(int& count);
std::string use_device(int ordinal, DeviceProperties& properties);
// Makes `ordinal` the calling thread's current device. The runtime keeps the current device per
// host thread, and the SDK lets any one thread at a time call the backend (the map's worker
// after the host's configure), so every entry point selects it again (cheap when unchanged).
std::string set_device(int ordinal);
// Rounds the allocation up to a multiple of 16 bytes (kernels may touch a byte buffer's last
// partial 32-bit word with atomics); `bytes` stays the buffer's size for every check.
std::string device_alloc(std::size_t bytes, void** pointer);
void device_free(void* pointer);
std::string stream_create(Stream* stream);
void stream_destroy(Stream stream);
std::string stream_sync(Stream stream);
std::string copy_to_device(void* dst, const void* src, std::size_t bytes, Stream stream);
// Waits for the stream's earlier work and the copy.
std::string copy_to_host(void* dst, const void* src, std::size_t bytes, Stream stream);
std::string fill_zero(void* dst, std::size_t bytes, Stream stream);

// ---- the field (field.cu) ----
// Shapes of a FieldConfig as plain numbers the kernels take by value.
struct FieldShape {
  int levels = 0, features = 0, encoding_width = 0, density_hidden = 0, geo = 0, sh_coefficients = 0,
      color_input = 0, color_hidden = 0, color_layers = 0;
  std::uint32_t resolution[32] = {};
  std::uint32_t dense_levels = 0;  // bit l set: level l is densely indexed
  std::uint32_t hash_mask = 0;
  std::uint64_t level_offset[32] = {};
  std::uint64_t hash_count = 0, density_w0 = 0, density_w1 = 0, total = 0;
  std::uint64_t color_w[9] = {};
  // Forward products of the 16-row-multiple layers on TF32 tensor cores (sm_80+, WMMA 16x16x8,
  // fp32 accumulate); false: the fp32 tiled kernel everywhere. Not part of the config key.
  bool tensor_cores = false;
  // The fused MLP (field.cu: one kernel per tile of 128 samples through encoding, both nets,
  // SH, sigma and sigmoid, activations in shared memory; fp32, or TF32 WMMA with tensor_cores)
  // instead of one launch per layer. Applies where fused_mlp_active says so. Not in the config key.
  bool fused_mlp = false;
};
FieldShape make_field_shape(const sdk::FieldConfig& config);
// Floats per sample of the activations field_forward keeps (forward_only: without the
// backward's gradient rows, for inference scratch).
std::size_t field_floats_per_sample(const FieldShape& shape, bool forward_only);
std::string field_init(const FieldShape& shape, float* params, std::uint64_t seed, Stream stream);
// fused_mlp set and the shape one the fused kernel is built for (64-wide hidden layers, 16 density
// outputs, encoding width and colour input multiples of 8 up to 64); other shapes run per layer.
bool fused_mlp_active(const FieldShape& shape);
// Whether this build's TF32 kernels were compiled for compute_80 or newer on the current device
// (CMAKE_CUDA_ARCHITECTURES below 80 leaves them a trap, for a device JIT-compiling that PTX).
std::string tensor_core_kernels_built(bool& built);
// act: field_floats_per_sample(shape, false) * count floats (or forward_only for inference).
// With fused_mlp_active, act may be null: nothing is kept (inference); non-null, the rows
// field_backward reads are written (the per-layer backward then runs on them unchanged).
std::string field_forward(const FieldShape& shape, const float* params, const float* positions,
                          const float* directions, std::uint32_t count, bool density_only, float* density,
                          float* rgb, float* act, Stream stream);
// gradients may be null (input gradients only). d_positions / d_directions (N x 3, written when
// non-null: compute_backend.h's FieldInputGradients; d_directions reads `directions`, the
// forward's query directions).
std::string field_backward(const FieldShape& shape, const float* params, const float* positions,
                           const float* d_density, const float* d_rgb, bool density_only, std::uint32_t count,
                           float* act, float* gradients, Stream stream, float* d_positions = nullptr,
                           float* d_directions = nullptr, const float* directions = nullptr);

// ---- rays, marching, rendering, optimiser, occupancy (kernels.cu) ----
struct SampleArrays {
  float* positions;
  float* directions;
  float* t;
  float* dt;
  std::uint32_t* ray_ranges;
  std::uint32_t capacity;
};

std::string camera_rays(const sdk::RayFrame& camera, std::uint32_t first_pixel, std::uint32_t count,
                        float* origins, float* directions, Stream stream);
// frames: device RayFrame array; first_pixel: device u64 [frame_count + 1] prefix of pixel counts.
std::string sample_training_rays(const sdk::RayFrame* frames, const std::uint64_t* first_pixel,
                                 std::uint32_t frame_count, const std::uint8_t* images, std::uint32_t count,
                                 std::uint64_t seed, float* origins, float* directions, float* target_rgba,
                                 float* target_depth, std::uint32_t* ray_frame, Stream stream);
std::size_t march_scratch_bytes(std::uint32_t ray_count);
std::string march_rays(const std::uint8_t* bitfield, int resolution, int cascades, const sdk::MarchConfig& config,
                       const float* origins, const float* directions, std::uint32_t ray_count,
                       const SampleArrays& out, void* scratch, std::size_t scratch_bytes, sdk::MarchResult& result,
                       Stream stream);
// max over rays of first + count of ray_ranges (waits); scratch: 8 bytes.
std::string ranges_end(const std::uint32_t* ray_ranges, std::uint32_t ray_count, void* scratch,
                       std::uint64_t& end, Stream stream);
std::string composite_forward(const sdk::CompositeConfig& config, const float* t, const float* dt,
                              const std::uint32_t* ray_ranges, std::uint32_t ray_count, const float* density,
                              const float* rgb, float* ray_rgb, float* ray_depth, float* ray_opacity,
                              float* weights, Stream stream);
// compute_backend.h's ray_gradients: one thread per ray, its samples summed in order.
std::string ray_gradients(const float* t, const std::uint32_t* ray_ranges, std::uint32_t ray_count,
                          const float* d_sample_positions, const float* d_sample_directions, float* d_origins,
                          float* d_directions, Stream stream);
std::string composite_backward(const sdk::CompositeConfig& config, const float* t, const float* dt,
                               const std::uint32_t* ray_ranges, std::uint32_t ray_count, const float* density,
                               const float* rgb, const float* ray_rgb, const float* ray_depth,
                               const float* d_ray_rgb, const float* d_ray_depth, float* d_density, float* d_rgb,
                               Stream stream);
// scratch: 16 bytes. Both wait for the stream (they return the loss).
std::string color_loss(const sdk::LossConfig& config, const float* predicted, const float* target_rgba,
                       std::uint32_t ray_count, float* d_predicted, void* scratch, double& loss, Stream stream);
std::string depth_loss(const sdk::LossConfig& config, float weight, const float* predicted, const float* target,
                       std::uint32_t ray_count, float* d_predicted, void* scratch, double& loss, Stream stream);
std::string adam_step(const sdk::AdamConfig& config, float* params, const float* gradients, float* m, float* v,
                      std::uint64_t count, std::uint64_t step, Stream stream);
std::size_t occupancy_scratch_bytes(std::uint64_t cells);
std::string occupancy_sample_cells(const std::uint8_t* bitfield, int resolution, int cascades,
                                   std::uint32_t uniform_count, std::uint32_t occupied_count, std::uint64_t seed,
                                   float* positions, std::uint32_t* cells, void* scratch, std::size_t scratch_bytes,
                                   std::uint32_t& count, Stream stream);
// First index i < count with cells[i] >= total (or ~0u when all are inside); scratch: 4 bytes.
std::string first_bad_cell(const std::uint32_t* cells, std::uint32_t count, std::uint64_t total, void* scratch,
                           std::uint32_t& first_bad, Stream stream);
std::string occupancy_update(float* density, std::uint8_t* bitfield, int resolution, int cascades,
                             const sdk::OccupancyUpdateConfig& config, const std::uint32_t* cells,
                             const float* sample_density, std::uint32_t count, Stream stream);
std::string triangulation_accumulate(std::uint32_t* counters, int resolution, int cascades, const float* positions,
                                     const float* weights, std::uint32_t sample_count, float weight_threshold,
                                     Stream stream);
std::string triangulation_boost(std::uint32_t* counters, int resolution, int cascades, const float* points,
                                std::uint32_t point_count, std::uint32_t boost, Stream stream);

// ---- inference rendering in rounds (kernels.cu; compute_backend.h render_rays) ----
// Scratch for render_rays of ray_count rays: ray state, alive lists, the largest round's samples
// with their field outputs and activations, and cub's compaction storage.
std::size_t render_scratch_bytes(const FieldShape& shape, const sdk::RenderConfig& config, std::uint32_t ray_count);
// rgb ray_count x 3; depth, opacity ray_count or null. Waits for the stream (stats). readout
// (render_rays_readout, SDK 1.6; null: render_rays): its level's crossing into depth_at_level
// (ray_count, or null), density_only (rgb then unused, may be null), stop_opacity.
std::string render_rays(const FieldShape& shape, const float* params, const std::uint8_t* bitfield, int resolution,
                        int cascades, const sdk::RenderConfig& config, const float* origins, const float* directions,
                        std::uint32_t ray_count, float* rgb, float* depth, float* opacity, void* scratch,
                        std::size_t scratch_bytes, sdk::RenderStats& stats, Stream stream,
                        const sdk::RenderReadout* readout = nullptr, float* depth_at_level = nullptr);

// ---- training-step helpers (kernels.cu; compute_backend.h, SDK 1.5) ----
// scratch: occupancy_finalize_scratch_bytes(cells) (the sums, then one slot per block of the
// density sum, which is added in a fixed order: the threshold is the same run to run). Waits for
// the stream (result).
std::size_t occupancy_finalize_scratch_bytes(std::uint64_t cells);
std::string occupancy_finalize(const float* density, std::uint8_t* bitfield, std::uint64_t cells,
                               const sdk::OccupancyFinalizeConfig& config, const std::uint8_t* keep_empty,
                               const std::uint8_t* mean_excluded, void* scratch, sdk::OccupancyFinalizeResult& result,
                               Stream stream);
// cells already checked against the grid; the bitfield's allocation is padded to whole words
// (device_alloc), as the kernel sets bits with 32-bit atomics.
std::string occupancy_mark_cells(float* density, std::uint8_t* bitfield, const std::uint32_t* cells,
                                 std::uint32_t count, float density_floor, Stream stream);
std::size_t color_affine_scratch_bytes(std::uint32_t frame_count);
std::string color_affine_forward(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                                 const float* frame_affine, std::uint32_t frame_count, float* corrected, Stream stream);
// scratch: color_affine_scratch_bytes(frame_count) (the double sums). frame_rays may be null.
std::string color_affine_backward(const float* rgb, const std::uint32_t* ray_frame, std::uint32_t ray_count,
                                  const float* frame_affine, std::uint32_t frame_count, float* d_rgb,
                                  float* d_frame_affine, std::uint32_t* frame_rays, void* scratch, Stream stream);
// scratch: 8 bytes; d_rgb and mean_factor may be null. Does not wait.
std::string scale_near_gradients(const float* t, std::uint32_t count, float t0, float* d_density, float* d_rgb,
                                 float* mean_factor, void* scratch, Stream stream);

}  // namespace orbeez::gpu_cuda
