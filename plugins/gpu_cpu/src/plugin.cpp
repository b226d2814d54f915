// gpu_cpu: the CPU implementation of orbeez::sdk::ComputeBackend. Buffers are 64-byte aligned
// host memory, every call runs to completion before it returns (so each stream trivially
// executes in issue order and synchronize has nothing to wait for), and kernels split their
// work statically over a fixed pool of threads: results repeat bitwise for a seed and thread
// count. Every call checks its handles and buffer sizes first and reports what is wrong as a
// Status naming the argument and the size it needs.
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <memory>
#include <set>
#include <sstream>
#include <thread>
#include <type_traits>

#include "aligned.h"
#include "field.h"
#include "kernels.h"
#include "orbeez/sdk/compute_checks.h"
#include "orbeez/sdk/orbeez_sdk.h"
#include "render.h"
#include "simd_kernels.h"

namespace {
using namespace orbeez::sdk;
using orbeez::gpu_cpu::AlignedBytes;
using orbeez::gpu_cpu::FieldModel;
using orbeez::gpu_cpu::FieldWorkspace;
using orbeez::gpu_cpu::ThreadPool;
namespace core = orbeez::gpu_cpu;

std::string bytes_text(std::uint64_t b) {
  std::ostringstream s;
  s << b << " bytes";
  return s.str();
}

class CpuBackend : public ComputeBackend {
 public:
  Status configure(const ParamSet& params, HostContext& host) override {
    const std::int64_t threads = params.get_int("threads");
    const std::int64_t limit_mb = params.get_int("memory_limit_mb");
    if (threads < 0)
      return Status::invalid_argument("gpu_cpu: parameter 'threads' must be >= 0 (0 = host budget)");
    if (limit_mb < 0)
      return Status::invalid_argument("gpu_cpu: parameter 'memory_limit_mb' must be >= 0 (0 = no cap)");
    const int budget = std::max(1, host.thread_budget());
    threads_ = threads > 0 ? static_cast<int>(std::min<std::int64_t>(threads, budget)) : budget;
    limit_bytes_ = static_cast<std::uint64_t>(limit_mb) << 20;
    pool_ = std::make_unique<ThreadPool>(threads_);
    return Status::ok();
  }

  Status stop() override {
    buffers_.clear();
    workspaces_.clear();
    streams_.clear();
    march_scratch_ = core::MarchScratch{};
    render_scratch_ = core::RenderScratch{};
    used_bytes_ = 0;
    pool_.reset();
    return Status::ok();
  }

  Status info(BackendInfo& info) const override {
    info.device_name = "CPU (" + std::to_string(threads_) + " threads, " + core::simd::active_isa() + ")";
    info.is_gpu = false;
    const long pages = sysconf(_SC_PHYS_PAGES), page = sysconf(_SC_PAGESIZE);
    info.device_memory_bytes = pages > 0 && page > 0 ? static_cast<std::uint64_t>(pages) * page : 0;
    info.threads = threads_;
    info.half_precision_tables = false;
    return Status::ok();
  }

  // used/peak: buffers, workspace activations and the kernel scratch kept between calls (march
  // lists, render_rays' ray state and round samples); the cap applies to buffers and workspaces.
  Status memory_usage(MemoryUsage& usage) const override {
    usage.used_bytes = used_bytes_ + scratch_bytes();
    usage.peak_bytes = std::max(peak_bytes_, usage.used_bytes);
    usage.limit_bytes = limit_bytes_;
    return Status::ok();
  }

  // ---- memory ----
  Status alloc(std::size_t bytes, BufferHandle& buffer) override {
    ORBEEZ_RETURN_IF_ERROR(configured("alloc"));
    if (bytes == 0) return Status::invalid_argument("gpu_cpu: alloc of 0 bytes; ask for at least one byte");
    ORBEEZ_RETURN_IF_ERROR(reserve(bytes, "alloc"));
    AlignedBytes storage(bytes);
    commit(bytes);
    buffer.id = next_id_++;
    buffers_.emplace(buffer.id, std::move(storage));
    return Status::ok();
  }
  Status release(BufferHandle buffer) override {
    auto it = buffers_.find(buffer.id);
    if (it == buffers_.end()) return unknown_buffer(buffer, "release");
    used_bytes_ -= it->second.size();
    buffers_.erase(it);
    return Status::ok();
  }
  Status upload(BufferHandle dst, std::size_t offset, const void* src, std::size_t bytes,
                StreamHandle stream) override {
    ORBEEZ_RETURN_IF_ERROR(check_stream(stream, "upload"));
    AlignedBytes* b = nullptr;
    ORBEEZ_RETURN_IF_ERROR(range(dst, offset, bytes, "upload", b));
    if (bytes && !src) return Status::invalid_argument("gpu_cpu: upload from a null host pointer");
    if (bytes) std::memcpy(b->data() + offset, src, bytes);
    return Status::ok();
  }
  Status download(BufferHandle src, std::size_t offset, void* dst, std::size_t bytes,
                  StreamHandle stream) override {
    ORBEEZ_RETURN_IF_ERROR(check_stream(stream, "download"));
    AlignedBytes* b = nullptr;
    ORBEEZ_RETURN_IF_ERROR(range(src, offset, bytes, "download", b));
    if (bytes && !dst) return Status::invalid_argument("gpu_cpu: download into a null host pointer");
    if (bytes) std::memcpy(dst, b->data() + offset, bytes);
    return Status::ok();
  }
  Status fill_zero(BufferHandle buffer, std::size_t offset, std::size_t bytes, StreamHandle stream) override {
    ORBEEZ_RETURN_IF_ERROR(check_stream(stream, "fill_zero"));
    AlignedBytes* b = nullptr;
    ORBEEZ_RETURN_IF_ERROR(range(buffer, offset, bytes, "fill_zero", b));
    if (bytes) std::memset(b->data() + offset, 0, bytes);
    return Status::ok();
  }
  Status create_stream(StreamHandle& stream) override {
    stream.id = next_id_++;
    streams_.insert(stream.id);
    return Status::ok();
  }
  Status destroy_stream(StreamHandle stream) override {
    if (stream.id == 0)
      return Status::invalid_argument("gpu_cpu: the default stream (id 0) cannot be destroyed");
    if (!streams_.erase(stream.id))
      return Status::invalid_argument("gpu_cpu: destroy_stream: stream " + std::to_string(stream.id) +
                                      " was not created by this backend (or is already destroyed)");
    return Status::ok();
  }
  Status synchronize(StreamHandle stream) override { return check_stream(stream, "synchronize"); }
  Status create_workspace(WorkspaceHandle& workspace) override {
    workspace.id = next_id_++;
    workspaces_[workspace.id] = std::make_unique<FieldWorkspace>();
    return Status::ok();
  }
  Status release_workspace(WorkspaceHandle workspace) override {
    auto it = workspaces_.find(workspace.id);
    if (it == workspaces_.end())
      return Status::invalid_argument("gpu_cpu: release_workspace: workspace " +
                                      std::to_string(workspace.id) +
                                      " was not created by this backend (or is already released)");
    used_bytes_ -= it->second->bytes();
    workspaces_.erase(it);
    return Status::ok();
  }

  // ---- field ----
  Status field_init(const FieldConfig& config, BufferHandle params, std::uint64_t seed,
                    StreamHandle stream) override {
    ORBEEZ_RETURN_IF_ERROR(ready(stream, "field_init"));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, "field_init"));
    const FieldModel& m = model(config);
    float* p = nullptr;
    ORBEEZ_RETURN_IF_ERROR(
        get(params, m.layout.total, "field_init", "params (field_layout(config).total f32)", p));
    core::field_init(m, p, seed, *pool_);
    return Status::ok();
  }

  Status field_forward(const FieldConfig& config, BufferHandle params, const FieldQuery& query,
                       const FieldOutput& output, WorkspaceHandle workspace, StreamHandle stream) override {
    const char* where = "field_forward";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, where));
    const FieldModel& m = model(config);
    const float *p = nullptr, *positions = nullptr, *directions = nullptr;
    float *density = nullptr, *rgb = nullptr;
    const std::uint64_t n = query.count;
    ORBEEZ_RETURN_IF_ERROR(get(params, m.layout.total, where, "params (field_layout(config).total f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(query.positions, 3 * n, where, "query.positions (N x 3 f32)", positions));
    ORBEEZ_RETURN_IF_ERROR(get(output.density, n, where, "output.density (N f32)", density));
    if (!query.density_only) {
      ORBEEZ_RETURN_IF_ERROR(get(query.directions, 3 * n, where, "query.directions (N x 3 f32)", directions));
      ORBEEZ_RETURN_IF_ERROR(get(output.rgb, 3 * n, where, "output.rgb (N x 3 f32)", rgb));
    }
    FieldWorkspace* ws = nullptr;
    if (workspace.valid()) {
      ORBEEZ_RETURN_IF_ERROR(find_workspace(workspace, where, ws));
      const std::size_t blocks = (n + core::simd::kBlock - 1) / core::simd::kBlock;
      const std::size_t need = blocks * m.block_floats() * sizeof(float);
      if (need > ws->bytes()) {
        ORBEEZ_RETURN_IF_ERROR(reserve(need - ws->bytes(), "field_forward (workspace activations)"));
        const std::size_t before = ws->bytes();
        ws->storage.reserve(need);
        commit(ws->bytes() - before);
      }
    }
    core::field_forward(m, p, positions, directions, query.count, query.density_only, density, rgb, ws,
                        *pool_);
    return Status::ok();
  }

  Status field_backward(const FieldConfig& config, BufferHandle params, const FieldQuery& query,
                        BufferHandle d_density, BufferHandle d_rgb, WorkspaceHandle workspace,
                        BufferHandle gradients, StreamHandle stream) override {
    const char* where = "field_backward";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, where));
    const FieldModel& m = model(config);
    FieldWorkspace* ws = nullptr;
    if (!workspace.valid())
      return Status::invalid_argument("gpu_cpu: field_backward needs the workspace its field_forward filled");
    ORBEEZ_RETURN_IF_ERROR(find_workspace(workspace, where, ws));
    if (!ws->valid || ws->config_key != core::field_config_key(config))
      return Status::failed_precondition(
          "gpu_cpu: field_backward: the workspace holds no field_forward of this FieldConfig; run "
          "field_forward "
          "with this workspace first");
    if (ws->count != query.count)
      return Status::invalid_argument("gpu_cpu: field_backward: query.count " + std::to_string(query.count) +
                                      " differs from the forward's " + std::to_string(ws->count));
    const std::uint64_t n = query.count;
    const float *p = nullptr, *positions = nullptr, *dd = nullptr, *dr = nullptr;
    float* g = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(params, m.layout.total, where, "params (field_layout(config).total f32)", p));
    ORBEEZ_RETURN_IF_ERROR(
        get(gradients, m.layout.total, where, "gradients (field_layout(config).total f32)", g));
    ORBEEZ_RETURN_IF_ERROR(get(query.positions, 3 * n, where, "query.positions (N x 3 f32)", positions));
    ORBEEZ_RETURN_IF_ERROR(get(d_density, n, where, "d_density (N f32)", dd));
    if (!ws->density_only) ORBEEZ_RETURN_IF_ERROR(get(d_rgb, 3 * n, where, "d_rgb (N x 3 f32)", dr));
    core::field_backward(m, p, positions, dd, dr, *ws, g, *pool_);
    return Status::ok();
  }

  // Input gradients for photometric pose refinement (compute_backend.h): the same backward pass
  // with dL/d(position, direction) written, and the parameter gradient optional.
  Status field_backward_inputs(const FieldConfig& config, BufferHandle params, const FieldQuery& query,
                               BufferHandle d_density, BufferHandle d_rgb, WorkspaceHandle workspace,
                               BufferHandle gradients, const FieldInputGradients& inputs,
                               StreamHandle stream) override {
    const char* where = "field_backward_inputs";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, where));
    const FieldModel& m = model(config);
    FieldWorkspace* ws = nullptr;
    if (!workspace.valid())
      return Status::invalid_argument("gpu_cpu: field_backward_inputs needs the workspace its field_forward filled");
    ORBEEZ_RETURN_IF_ERROR(find_workspace(workspace, where, ws));
    if (!ws->valid || ws->config_key != core::field_config_key(config))
      return Status::failed_precondition(
          "gpu_cpu: field_backward_inputs: the workspace holds no field_forward of this FieldConfig; run "
          "field_forward with this workspace first");
    if (ws->count != query.count)
      return Status::invalid_argument("gpu_cpu: field_backward_inputs: query.count " + std::to_string(query.count) +
                                      " differs from the forward's " + std::to_string(ws->count));
    const std::uint64_t n = query.count;
    const float *p = nullptr, *positions = nullptr, *directions = nullptr, *dd = nullptr, *dr = nullptr;
    float *g = nullptr, *d_pos = nullptr, *d_dir = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(params, m.layout.total, where, "params (field_layout(config).total f32)", p));
    if (gradients.valid())
      ORBEEZ_RETURN_IF_ERROR(
          get(gradients, m.layout.total, where, "gradients (field_layout(config).total f32)", g));
    ORBEEZ_RETURN_IF_ERROR(get(query.positions, 3 * n, where, "query.positions (N x 3 f32)", positions));
    ORBEEZ_RETURN_IF_ERROR(get(d_density, n, where, "d_density (N f32)", dd));
    if (!ws->density_only) ORBEEZ_RETURN_IF_ERROR(get(d_rgb, 3 * n, where, "d_rgb (N x 3 f32)", dr));
    if (inputs.d_positions.valid())
      ORBEEZ_RETURN_IF_ERROR(get(inputs.d_positions, 3 * n, where, "inputs.d_positions (N x 3 f32)", d_pos));
    if (inputs.d_directions.valid()) {
      ORBEEZ_RETURN_IF_ERROR(get(inputs.d_directions, 3 * n, where, "inputs.d_directions (N x 3 f32)", d_dir));
      if (!ws->density_only)
        ORBEEZ_RETURN_IF_ERROR(get(query.directions, 3 * n, where, "query.directions (N x 3 f32)", directions));
    }
    core::field_backward(m, p, positions, dd, dr, *ws, g, *pool_, d_pos, d_dir, directions);
    return Status::ok();
  }

  // ---- rays ----
  Status sample_training_rays(BufferHandle frames, std::uint32_t frame_count, BufferHandle images,
                              std::uint32_t count, std::uint64_t seed, const TrainingRays& output,
                              StreamHandle stream) override {
    const char* where = "sample_training_rays";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    if (frame_count == 0) return Status::invalid_argument("gpu_cpu: sample_training_rays with frame_count 0");
    const RayFrame* f = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(frames, frame_count, where, "frames (frame_count RayFrame of 112 bytes)", f));
    AlignedBytes* image_buffer = nullptr;
    ORBEEZ_RETURN_IF_ERROR(range(images, 0, 0, where, image_buffer));
    for (std::uint32_t i = 0; i < frame_count; ++i) {
      ORBEEZ_RETURN_IF_ERROR(check_frame(f[i], "frames[" + std::to_string(i) + "]"));
      const std::uint64_t pixels = static_cast<std::uint64_t>(f[i].width) * f[i].height;
      if (f[i].pixel_offset > image_buffer->size() || 4 * pixels > image_buffer->size() - f[i].pixel_offset)
        return Status::invalid_argument("gpu_cpu: sample_training_rays: frames[" + std::to_string(i) +
                                        "] RGBA8 pixels at offset " + std::to_string(f[i].pixel_offset) +
                                        " overrun the images buffer (" + bytes_text(image_buffer->size()) +
                                        ")");
      if (f[i].depth_offset != ~0ull &&
          (f[i].depth_offset > image_buffer->size() ||
           4 * pixels > image_buffer->size() - f[i].depth_offset || f[i].depth_offset % 4 != 0))
        return Status::invalid_argument("gpu_cpu: sample_training_rays: frames[" + std::to_string(i) +
                                        "] f32 depth at offset " + std::to_string(f[i].depth_offset) +
                                        " overruns the images buffer or is not 4-byte aligned");
    }
    float *o = nullptr, *d = nullptr, *rgba = nullptr, *depth = nullptr;
    std::uint32_t* frame_index = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(output.rays.origins, 3ull * count, where, "rays.origins (N x 3 f32)", o));
    ORBEEZ_RETURN_IF_ERROR(
        get(output.rays.directions, 3ull * count, where, "rays.directions (N x 3 f32)", d));
    ORBEEZ_RETURN_IF_ERROR(get(output.target_rgba, 4ull * count, where, "target_rgba (N x 4 f32)", rgba));
    if (output.target_depth.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.target_depth, count, where, "target_depth (N f32)", depth));
    if (output.ray_frame.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.ray_frame, count, where, "ray_frame (N u32)", frame_index));
    core::sample_training_rays(f, frame_count, image_buffer->data(), count, seed, o, d, rgba, depth,
                               frame_index, *pool_);
    return Status::ok();
  }

  Status camera_rays(const RayFrame& camera, std::uint32_t first_pixel, std::uint32_t count,
                     const RayBatch& output, StreamHandle stream) override {
    const char* where = "camera_rays";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_frame(camera, "camera"));
    const std::uint64_t pixels = static_cast<std::uint64_t>(camera.width) * camera.height;
    if (static_cast<std::uint64_t>(first_pixel) + count > pixels)
      return Status::invalid_argument("gpu_cpu: camera_rays: pixels " + std::to_string(first_pixel) + " + " +
                                      std::to_string(count) + " run past the image's " +
                                      std::to_string(pixels));
    float *o = nullptr, *d = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(output.origins, 3ull * count, where, "output.origins (N x 3 f32)", o));
    ORBEEZ_RETURN_IF_ERROR(get(output.directions, 3ull * count, where, "output.directions (N x 3 f32)", d));
    core::camera_rays(camera, first_pixel, count, o, d, *pool_);
    return Status::ok();
  }

  Status march_rays(const OccupancyGrid& grid, const MarchConfig& config, const RayBatch& rays,
                    const SampleBatch& samples, MarchResult& result, StreamHandle stream) override {
    const char* where = "march_rays";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, march_config_problem(config)));
    const std::uint8_t* bits = nullptr;
    ORBEEZ_RETURN_IF_ERROR(
        get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    const float *o = nullptr, *d = nullptr;
    const std::uint64_t n = rays.count, cap = samples.capacity;
    ORBEEZ_RETURN_IF_ERROR(get(rays.origins, 3 * n, where, "rays.origins (N x 3 f32)", o));
    ORBEEZ_RETURN_IF_ERROR(get(rays.directions, 3 * n, where, "rays.directions (N x 3 f32)", d));
    core::SampleArrays out{};
    out.capacity = samples.capacity;
    ORBEEZ_RETURN_IF_ERROR(
        get(samples.positions, 3 * cap, where, "samples.positions (capacity x 3 f32)", out.positions));
    ORBEEZ_RETURN_IF_ERROR(
        get(samples.directions, 3 * cap, where, "samples.directions (capacity x 3 f32)", out.directions));
    ORBEEZ_RETURN_IF_ERROR(get(samples.t, cap, where, "samples.t (capacity f32)", out.t));
    ORBEEZ_RETURN_IF_ERROR(get(samples.dt, cap, where, "samples.dt (capacity f32)", out.dt));
    ORBEEZ_RETURN_IF_ERROR(
        get(samples.ray_ranges, 2 * n, where, "samples.ray_ranges (rays x 2 u32)", out.ray_ranges));
    result = core::march_rays(bits, grid.resolution, grid.cascades, config, o, d, rays.count, out,
                              march_scratch_, *pool_);
    note_scratch();
    return Status::ok();
  }

  // ---- compositing and loss ----
  Status composite_forward(const CompositeConfig& config, const SampleBatch& samples, std::uint32_t ray_count,
                           BufferHandle density, BufferHandle rgb, const CompositeOutput& output,
                           StreamHandle stream) override {
    const char* where = "composite_forward";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    SampleInputs in;
    ORBEEZ_RETURN_IF_ERROR(sample_inputs(samples, ray_count, density, rgb, where, in));
    float *c = nullptr, *depth = nullptr, *opacity = nullptr, *w = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(output.rgb, 3ull * ray_count, where, "output.rgb (rays x 3 f32)", c));
    if (output.depth.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.depth, ray_count, where, "output.depth (rays f32)", depth));
    if (output.opacity.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.opacity, ray_count, where, "output.opacity (rays f32)", opacity));
    if (output.weights.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.weights, in.samples, where, "output.weights (S f32)", w));
    core::composite_forward(config, in.t, in.dt, in.ranges, ray_count, in.density, in.rgb, c, depth, opacity,
                            w, *pool_);
    return Status::ok();
  }

  Status composite_backward(const CompositeConfig& config, const SampleBatch& samples,
                            std::uint32_t ray_count, BufferHandle density, BufferHandle rgb,
                            const CompositeOutput& forward, BufferHandle d_ray_rgb, BufferHandle d_ray_depth,
                            BufferHandle d_density, BufferHandle d_rgb, StreamHandle stream) override {
    const char* where = "composite_backward";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    SampleInputs in;
    ORBEEZ_RETURN_IF_ERROR(sample_inputs(samples, ray_count, density, rgb, where, in));
    const float *c = nullptr, *depth = nullptr, *dc = nullptr, *dd = nullptr;
    float *g_density = nullptr, *g_rgb = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(forward.rgb, 3ull * ray_count, where, "forward.rgb (rays x 3 f32)", c));
    ORBEEZ_RETURN_IF_ERROR(get(d_ray_rgb, 3ull * ray_count, where, "d_ray_rgb (rays x 3 f32)", dc));
    if (d_ray_depth.valid()) {
      ORBEEZ_RETURN_IF_ERROR(get(d_ray_depth, ray_count, where, "d_ray_depth (rays f32)", dd));
      ORBEEZ_RETURN_IF_ERROR(
          get(forward.depth, ray_count, where, "forward.depth (rays f32, needed with d_ray_depth)", depth));
    }
    ORBEEZ_RETURN_IF_ERROR(get(d_density, in.samples, where, "d_density (S f32)", g_density));
    ORBEEZ_RETURN_IF_ERROR(get(d_rgb, 3 * in.samples, where, "d_rgb (S x 3 f32)", g_rgb));
    core::composite_backward(config, in.t, in.dt, in.ranges, ray_count, in.density, in.rgb, c, depth, dc, dd,
                             g_density, g_rgb, *pool_);
    return Status::ok();
  }

  // Per-sample input gradients chained to the rays (compute_backend.h's ray_gradients).
  Status ray_gradients(const SampleBatch& samples, std::uint32_t ray_count, BufferHandle d_sample_positions,
                       BufferHandle d_sample_directions, const RayGradients& output, StreamHandle stream) override {
    const char* where = "ray_gradients";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    const std::uint32_t* ranges = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(samples.ray_ranges, 2ull * ray_count, where, "samples.ray_ranges (rays x 2 u32)", ranges));
    std::uint64_t count = 0;
    for (std::uint32_t r = 0; r < ray_count; ++r)
      count = std::max<std::uint64_t>(count, static_cast<std::uint64_t>(ranges[2 * r]) + ranges[2 * r + 1]);
    const float *t = nullptr, *dp = nullptr, *dd = nullptr;
    float *go = nullptr, *gd = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(samples.t, count, where, "samples.t (S f32)", t));
    ORBEEZ_RETURN_IF_ERROR(get(d_sample_positions, 3 * count, where, "d_sample_positions (S x 3 f32)", dp));
    if (d_sample_directions.valid())
      ORBEEZ_RETURN_IF_ERROR(get(d_sample_directions, 3 * count, where, "d_sample_directions (S x 3 f32)", dd));
    ORBEEZ_RETURN_IF_ERROR(get(output.d_origins, 3ull * ray_count, where, "output.d_origins (rays x 3 f32)", go));
    ORBEEZ_RETURN_IF_ERROR(
        get(output.d_directions, 3ull * ray_count, where, "output.d_directions (rays x 3 f32)", gd));
    core::ray_gradients(t, ranges, ray_count, dp, dd, go, gd, *pool_);
    return Status::ok();
  }

  Status color_loss(const LossConfig& config, BufferHandle predicted, BufferHandle target_rgba,
                    std::uint32_t ray_count, BufferHandle d_predicted, double& loss,
                    StreamHandle stream) override {
    const char* where = "color_loss";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_loss(config, where));
    const float *p = nullptr, *t = nullptr;
    float* d = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(predicted, 3ull * ray_count, where, "predicted (rays x 3 f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(target_rgba, 4ull * ray_count, where, "target_rgba (rays x 4 f32)", t));
    ORBEEZ_RETURN_IF_ERROR(get(d_predicted, 3ull * ray_count, where, "d_predicted (rays x 3 f32)", d));
    loss = core::color_loss(config, p, t, ray_count, d);
    return Status::ok();
  }

  Status depth_loss(const LossConfig& config, float weight, BufferHandle predicted, BufferHandle target,
                    std::uint32_t ray_count, BufferHandle d_predicted, double& loss,
                    StreamHandle stream) override {
    const char* where = "depth_loss";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_loss(config, where));
    if (!(weight >= 0.0f && std::isfinite(weight)))
      return Status::invalid_argument("gpu_cpu: depth_loss weight must be finite and >= 0");
    const float *p = nullptr, *t = nullptr;
    float* d = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(predicted, ray_count, where, "predicted (rays f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(target, ray_count, where, "target (rays f32)", t));
    ORBEEZ_RETURN_IF_ERROR(get(d_predicted, ray_count, where, "d_predicted (rays f32)", d));
    loss = core::depth_loss(config, weight, p, t, ray_count, d);
    return Status::ok();
  }

  Status adam_step(const AdamConfig& config, BufferHandle params, BufferHandle gradients,
                   BufferHandle first_moment, BufferHandle second_moment, std::uint64_t offset,
                   std::uint64_t count, std::uint64_t step, StreamHandle stream) override {
    const char* where = "adam_step";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, adam_problem(config, step)));
    float *p = nullptr, *m = nullptr, *v = nullptr;
    const float* g = nullptr;
    const std::uint64_t end = offset + count;
    ORBEEZ_RETURN_IF_ERROR(get(params, end, where, "params (offset + count f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(gradients, end, where, "gradients (offset + count f32)", g));
    ORBEEZ_RETURN_IF_ERROR(get(first_moment, end, where, "first_moment (offset + count f32)", m));
    ORBEEZ_RETURN_IF_ERROR(get(second_moment, end, where, "second_moment (offset + count f32)", v));
    core::adam_step(config, p + offset, g + offset, m + offset, v + offset, count, step, *pool_);
    return Status::ok();
  }

  // ---- occupancy grid ----
  Status occupancy_sample_cells(const OccupancyGrid& grid, std::uint32_t uniform_count,
                                std::uint32_t occupied_count, std::uint64_t seed, BufferHandle positions,
                                BufferHandle cell_buffer, std::uint32_t& count,
                                StreamHandle stream) override {
    const char* where = "occupancy_sample_cells";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    const std::uint8_t* bits = nullptr;
    float* p = nullptr;
    std::uint32_t* c = nullptr;
    const std::uint64_t n = static_cast<std::uint64_t>(uniform_count) + occupied_count;
    ORBEEZ_RETURN_IF_ERROR(
        get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    ORBEEZ_RETURN_IF_ERROR(get(positions, 3 * n, where, "positions ((uniform + occupied) x 3 f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(cell_buffer, n, where, "cells (uniform + occupied u32)", c));
    count = core::occupancy_sample_cells(bits, grid.resolution, grid.cascades, uniform_count, occupied_count,
                                         seed, p, c);
    return Status::ok();
  }

  Status occupancy_update(const OccupancyGrid& grid, const OccupancyUpdateConfig& config,
                          BufferHandle cell_buffer, BufferHandle sample_density, std::uint32_t count,
                          StreamHandle stream) override {
    const char* where = "occupancy_update";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, occupancy_update_problem(config)));
    float* density = nullptr;
    std::uint8_t* bits = nullptr;
    const std::uint32_t* c = nullptr;
    const float* d = nullptr;
    ORBEEZ_RETURN_IF_ERROR(
        get(grid.density, cells(grid), where, "grid.density (cascades x R^3 f32)", density));
    ORBEEZ_RETURN_IF_ERROR(
        get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    ORBEEZ_RETURN_IF_ERROR(get(cell_buffer, count, where, "cells (count u32)", c));
    ORBEEZ_RETURN_IF_ERROR(get(sample_density, count, where, "sample_density (count f32)", d));
    ORBEEZ_RETURN_IF_ERROR(check_cells(grid, c, count, where));
    core::occupancy_update(density, bits, grid.resolution, grid.cascades, config, c, d, count, *pool_);
    return Status::ok();
  }

  // ---- triangulation ----
  Status triangulation_accumulate(const OccupancyGrid& grid, BufferHandle counters,
                                  const SampleBatch& samples, BufferHandle weights,
                                  std::uint32_t sample_count, float weight_threshold,
                                  StreamHandle stream) override {
    const char* where = "triangulation_accumulate";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    std::uint32_t* c = nullptr;
    const float *p = nullptr, *w = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(counters, cells(grid), where, "counters (cascades x R^3 u32)", c));
    ORBEEZ_RETURN_IF_ERROR(
        get(samples.positions, 3ull * sample_count, where, "samples.positions (S x 3 f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(weights, sample_count, where, "weights (S f32)", w));
    core::triangulation_accumulate(c, grid.resolution, grid.cascades, p, w, sample_count, weight_threshold);
    return Status::ok();
  }

  Status triangulation_boost(const OccupancyGrid& grid, BufferHandle counters, BufferHandle points,
                             std::uint32_t point_count, std::uint32_t boost, StreamHandle stream) override {
    const char* where = "triangulation_boost";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    std::uint32_t* c = nullptr;
    const float* p = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(counters, cells(grid), where, "counters (cascades x R^3 u32)", c));
    ORBEEZ_RETURN_IF_ERROR(get(points, 3ull * point_count, where, "points (M x 3 f32)", p));
    core::triangulation_boost(c, grid.resolution, grid.cascades, p, point_count, boost);
    return Status::ok();
  }

  // ---- inference rendering (render.cpp) ----
  Status render_rays(const FieldConfig& config, BufferHandle params, const OccupancyGrid& grid,
                     const RenderConfig& render, const RayBatch& rays, const RenderOutput& output,
                     RenderStats& stats, StreamHandle stream) override {
    return render_in_rounds("render_rays", config, params, grid, render, rays, output, nullptr, stats, stream);
  }
  // SDK 1.6: render_rays with the readout (render.cpp).
  Status render_rays_readout(const FieldConfig& config, BufferHandle params, const OccupancyGrid& grid,
                             const RenderConfig& render, const RayBatch& rays, const RenderOutput& output,
                             const RenderReadout& readout, RenderStats& stats, StreamHandle stream) override {
    return render_in_rounds("render_rays_readout", config, params, grid, render, rays, output, &readout, stats,
                            stream);
  }
  Status render_in_rounds(const char* where, const FieldConfig& config, BufferHandle params, const OccupancyGrid& grid,
                          const RenderConfig& render, const RayBatch& rays, const RenderOutput& output,
                          const RenderReadout* readout, RenderStats& stats, StreamHandle stream) {
    stats = RenderStats{};
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, where));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, render_config_problem(render)));
    if (readout) ORBEEZ_RETURN_IF_ERROR(checked(where, render_readout_problem(*readout)));
    const FieldModel& m = model(config);
    const float* p = nullptr;
    const std::uint8_t* bits = nullptr;
    const float *o = nullptr, *d = nullptr;
    float *rgb = nullptr, *depth = nullptr, *opacity = nullptr, *depth_at_level = nullptr;
    const std::uint64_t n = rays.count;
    ORBEEZ_RETURN_IF_ERROR(get(params, m.layout.total, where, "params (field_layout(config).total f32)", p));
    ORBEEZ_RETURN_IF_ERROR(
        get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    ORBEEZ_RETURN_IF_ERROR(get(rays.origins, 3 * n, where, "rays.origins (N x 3 f32)", o));
    ORBEEZ_RETURN_IF_ERROR(get(rays.directions, 3 * n, where, "rays.directions (N x 3 f32)", d));
    if (!(readout && readout->density_only) || output.rgb.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.rgb, 3 * n, where, "output.rgb (rays x 3 f32)", rgb));
    if (output.depth.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.depth, n, where, "output.depth (rays f32)", depth));
    if (output.opacity.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.opacity, n, where, "output.opacity (rays f32)", opacity));
    if (readout && readout->depth_at_level.valid())
      ORBEEZ_RETURN_IF_ERROR(
          get(readout->depth_at_level, n, where, "readout.depth_at_level (rays f32)", depth_at_level));
    stats = core::render_rays(m, p, bits, grid.resolution, grid.cascades, render, o, d, rays.count, rgb, depth,
                              opacity, render_scratch_, *pool_, readout, depth_at_level);
    note_scratch();
    return Status::ok();
  }

  // ---- training-step helpers (SDK 1.5; training_helpers.cpp) ----
  Status occupancy_finalize(const OccupancyGrid& grid, const OccupancyFinalizeConfig& config,
                            BufferHandle keep_empty, BufferHandle mean_excluded, OccupancyFinalizeResult& result,
                            StreamHandle stream) override {
    const char* where = "occupancy_finalize";
    result = OccupancyFinalizeResult{};
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, occupancy_finalize_problem(config)));
    const float* density = nullptr;
    std::uint8_t* bits = nullptr;
    const std::uint8_t *keep = nullptr, *excluded = nullptr;
    ORBEEZ_RETURN_IF_ERROR(
        get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    if (config.adaptive)
      ORBEEZ_RETURN_IF_ERROR(get(grid.density, cells(grid), where, "grid.density (cascades x R^3 f32)", density));
    if (keep_empty.valid())
      ORBEEZ_RETURN_IF_ERROR(get(keep_empty, cells(grid) / 8, where, "keep_empty (cascades x R^3 / 8 u8)", keep));
    if (mean_excluded.valid() && config.adaptive)
      ORBEEZ_RETURN_IF_ERROR(
          get(mean_excluded, cells(grid) / 8, where, "mean_excluded (cascades x R^3 / 8 u8)", excluded));
    result = core::occupancy_finalize(density, bits, cells(grid), config, keep, excluded, *pool_);
    return Status::ok();
  }

  Status occupancy_mark_cells(const OccupancyGrid& grid, BufferHandle cell_buffer, std::uint32_t count,
                              float density_floor, StreamHandle stream) override {
    const char* where = "occupancy_mark_cells";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    if (count == 0) return Status::ok();  // nothing to mark (other handles may be unset then)
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, mark_cells_problem(density_floor)));
    float* density = nullptr;
    std::uint8_t* bits = nullptr;
    const std::uint32_t* c = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(grid.density, cells(grid), where, "grid.density (cascades x R^3 f32)", density));
    ORBEEZ_RETURN_IF_ERROR(
        get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    ORBEEZ_RETURN_IF_ERROR(get(cell_buffer, count, where, "cells (count u32)", c));
    ORBEEZ_RETURN_IF_ERROR(check_cells(grid, c, count, where));
    core::occupancy_mark_cells(density, bits, c, count, density_floor);
    return Status::ok();
  }

  Status color_affine_forward(const ColorAffine& affine, BufferHandle corrected, StreamHandle stream) override {
    const char* where = "color_affine_forward";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    AffineInputs in;
    ORBEEZ_RETURN_IF_ERROR(affine_inputs(affine, where, in));
    float* out = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(corrected, 3ull * affine.ray_count, where, "corrected (rays x 3 f32)", out));
    core::color_affine_forward(in.rgb, in.ray_frame, affine.ray_count, in.frame_affine, affine.frame_count, out);
    return Status::ok();
  }

  Status color_affine_backward(const ColorAffine& affine, BufferHandle d_rgb, const ColorAffineGradients& gradients,
                               StreamHandle stream) override {
    const char* where = "color_affine_backward";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    AffineInputs in;
    ORBEEZ_RETURN_IF_ERROR(affine_inputs(affine, where, in));
    float *d = nullptr, *d_affine = nullptr;
    std::uint32_t* rays = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(d_rgb, 3ull * affine.ray_count, where, "d_rgb (rays x 3 f32)", d));
    if (affine.frame_count > 0)
      ORBEEZ_RETURN_IF_ERROR(get(gradients.d_frame_affine, 6ull * affine.frame_count, where,
                                 "gradients.d_frame_affine (frames x 6 f32)", d_affine));
    if (gradients.frame_rays.valid() && affine.frame_count > 0)
      ORBEEZ_RETURN_IF_ERROR(
          get(gradients.frame_rays, affine.frame_count, where, "gradients.frame_rays (frames u32)", rays));
    core::color_affine_backward(in.rgb, in.ray_frame, affine.ray_count, in.frame_affine, affine.frame_count, d,
                                d_affine, rays);
    return Status::ok();
  }

  Status scale_near_gradients(const SampleBatch& samples, std::uint32_t sample_count, float t0,
                              BufferHandle d_density, BufferHandle d_rgb, BufferHandle mean_factor,
                              StreamHandle stream) override {
    const char* where = "scale_near_gradients";
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, near_gradient_problem(t0)));
    const float* t = nullptr;
    float *dd = nullptr, *dr = nullptr, *mean = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(samples.t, sample_count, where, "samples.t (S f32)", t));
    ORBEEZ_RETURN_IF_ERROR(get(d_density, sample_count, where, "d_density (S f32)", dd));
    if (d_rgb.valid()) ORBEEZ_RETURN_IF_ERROR(get(d_rgb, 3ull * sample_count, where, "d_rgb (S x 3 f32)", dr));
    if (mean_factor.valid()) ORBEEZ_RETURN_IF_ERROR(get(mean_factor, 1, where, "mean_factor (1 f32)", mean));
    const double m = core::scale_near_gradients(t, sample_count, t0, dd, dr, *pool_);
    if (mean) *mean = static_cast<float>(m);
    return Status::ok();
  }

 private:
  static Status check_cells(const OccupancyGrid& grid, const std::uint32_t* c, std::uint32_t count, const char* where) {
    for (std::uint32_t i = 0; i < count; ++i)
      if (c[i] >= cells(grid))
        return Status::invalid_argument(std::string("gpu_cpu: ") + where + ": cells[" + std::to_string(i) + "] = " +
                                        std::to_string(c[i]) + " is outside the grid's " +
                                        std::to_string(cells(grid)) + " cells");
    return Status::ok();
  }
  struct AffineInputs {
    const float *rgb = nullptr, *frame_affine = nullptr;
    const std::uint32_t* ray_frame = nullptr;
  };
  Status affine_inputs(const ColorAffine& a, const char* where, AffineInputs& in) {
    ORBEEZ_RETURN_IF_ERROR(get(a.rgb, 3ull * a.ray_count, where, "rgb (rays x 3 f32)", in.rgb));
    ORBEEZ_RETURN_IF_ERROR(get(a.ray_frame, a.ray_count, where, "ray_frame (rays u32)", in.ray_frame));
    if (a.frame_count > 0)
      ORBEEZ_RETURN_IF_ERROR(
          get(a.frame_affine, 6ull * a.frame_count, where, "frame_affine (frames x 6 f32)", in.frame_affine));
    return Status::ok();
  }

  struct SampleInputs {
    const float *t = nullptr, *dt = nullptr, *density = nullptr, *rgb = nullptr;
    const std::uint32_t* ranges = nullptr;
    std::uint64_t samples = 0;  // end of the last ray's range
  };

  Status configured(const char* where) const {
    if (!pool_)
      return Status::failed_precondition(std::string("gpu_cpu: ") + where +
                                         " before configure (or after stop)");
    return Status::ok();
  }
  Status check_stream(StreamHandle stream, const char* where) const {
    if (stream.id != 0 && !streams_.count(stream.id))
      return Status::invalid_argument(std::string("gpu_cpu: ") + where + ": stream " +
                                      std::to_string(stream.id) + " was not created by this backend");
    return Status::ok();
  }
  Status ready(StreamHandle stream, const char* where) const {
    ORBEEZ_RETURN_IF_ERROR(configured(where));
    return check_stream(stream, where);
  }
  Status reserve(std::uint64_t bytes, const char* where) const {
    if (limit_bytes_ && used_bytes_ + bytes > limit_bytes_)
      return Status::out_of_memory(std::string("gpu_cpu: ") + where + " of " + bytes_text(bytes) +
                                   " exceeds the cap: " + bytes_text(used_bytes_) +
                                   " in use of memory_limit_mb = " + std::to_string(limit_bytes_ >> 20) +
                                   "; raise memory_limit_mb or release buffers");
    return Status::ok();
  }
  std::uint64_t scratch_bytes() const {
    std::uint64_t bytes = march_scratch_.counts.capacity() * sizeof(std::uint32_t) + render_scratch_.bytes();
    for (const auto& list : march_scratch_.samples) bytes += list.capacity() * sizeof(float);
    return bytes;
  }
  // Scratch grows inside kernels: fold it into the peak after each call that may grow it.
  void note_scratch() { peak_bytes_ = std::max(peak_bytes_, used_bytes_ + scratch_bytes()); }
  void commit(std::uint64_t bytes) {
    used_bytes_ += bytes;
    peak_bytes_ = std::max(peak_bytes_, used_bytes_);
  }
  static Status unknown_buffer(BufferHandle b, const std::string& where) {
    return Status::invalid_argument("gpu_cpu: " + where + ": buffer " + std::to_string(b.id) +
                                    " is not a live buffer of this backend (never allocated, released, or "
                                    "from another backend)");
  }
  Status range(BufferHandle b, std::size_t offset, std::size_t bytes, const char* where, AlignedBytes*& out) {
    auto it = buffers_.find(b.id);
    if (it == buffers_.end()) return unknown_buffer(b, where);
    if (offset > it->second.size() || bytes > it->second.size() - offset)
      return Status::invalid_argument(std::string("gpu_cpu: ") + where + ": bytes [" +
                                      std::to_string(offset) + ", " + std::to_string(offset + bytes) +
                                      ") run past the buffer's " + bytes_text(it->second.size()));
    out = &it->second;
    return Status::ok();
  }
  // A typed view of a whole buffer holding at least `elements` T.
  template <typename T>
  Status get(BufferHandle b, std::uint64_t elements, const char* where, const char* what, T*& out) {
    using Plain = std::remove_const_t<T>;
    auto it = buffers_.find(b.id);
    if (it == buffers_.end()) return unknown_buffer(b, std::string(where) + " " + what);
    const std::uint64_t need = elements * sizeof(Plain);
    if (it->second.size() < need)
      return Status::invalid_argument(std::string("gpu_cpu: ") + where + ": " + what + " holds " +
                                      bytes_text(it->second.size()) + ", needs " + bytes_text(need));
    out = reinterpret_cast<T*>(it->second.data());
    return Status::ok();
  }
  Status find_workspace(WorkspaceHandle w, const char* where, FieldWorkspace*& out) {
    auto it = workspaces_.find(w.id);
    if (it == workspaces_.end())
      return Status::invalid_argument(std::string("gpu_cpu: ") + where + ": workspace " +
                                      std::to_string(w.id) + " was not created by this backend");
    out = it->second.get();
    return Status::ok();
  }
  // The value types' own rules live in the SDK (compute_checks.h), shared with gpu_cuda.
  static Status checked(const std::string& where, const std::string& problem) {
    if (problem.empty()) return Status::ok();
    return Status::invalid_argument("gpu_cpu: " + where + ": " + problem);
  }
  static Status check_config(const FieldConfig& config, const char* where) {
    const std::string problem = field_config_problem(config);
    return checked(where, problem.empty() ? problem : "FieldConfig: " + problem);
  }
  const FieldModel& model(const FieldConfig& config) {
    const std::string key = core::field_config_key(config);
    if (!model_ || model_key_ != key) {
      model_ = std::make_unique<FieldModel>(core::make_field_model(config));
      model_key_ = key;
    }
    return *model_;
  }
  static std::uint64_t cells(const OccupancyGrid& g) { return occupancy_cells(g); }
  static Status check_grid(const OccupancyGrid& g, const char* where) {
    return checked(where, occupancy_grid_problem(g));
  }
  static Status check_frame(const RayFrame& f, const std::string& name) {
    return checked(name, ray_frame_problem(f));
  }
  static Status check_loss(const LossConfig& c, const char* where) {
    return checked(where, loss_config_problem(c));
  }
  Status sample_inputs(const SampleBatch& s, std::uint32_t ray_count, BufferHandle density, BufferHandle rgb,
                       const char* where, SampleInputs& in) {
    ORBEEZ_RETURN_IF_ERROR(
        get(s.ray_ranges, 2ull * ray_count, where, "samples.ray_ranges (rays x 2 u32)", in.ranges));
    for (std::uint32_t r = 0; r < ray_count; ++r)
      in.samples = std::max<std::uint64_t>(
          in.samples, static_cast<std::uint64_t>(in.ranges[2 * r]) + in.ranges[2 * r + 1]);
    ORBEEZ_RETURN_IF_ERROR(get(s.t, in.samples, where, "samples.t (S f32)", in.t));
    ORBEEZ_RETURN_IF_ERROR(get(s.dt, in.samples, where, "samples.dt (S f32)", in.dt));
    ORBEEZ_RETURN_IF_ERROR(get(density, in.samples, where, "density (S f32)", in.density));
    ORBEEZ_RETURN_IF_ERROR(get(rgb, 3 * in.samples, where, "rgb (S x 3 f32)", in.rgb));
    return Status::ok();
  }

  int threads_ = 1;
  std::unique_ptr<ThreadPool> pool_;
  std::map<std::uint64_t, AlignedBytes> buffers_;
  std::map<std::uint64_t, std::unique_ptr<FieldWorkspace>> workspaces_;
  std::set<std::uint64_t> streams_;
  std::uint64_t next_id_ = 1;
  std::uint64_t used_bytes_ = 0, peak_bytes_ = 0, limit_bytes_ = 0;
  std::unique_ptr<FieldModel> model_;
  std::string model_key_;
  core::MarchScratch march_scratch_;
  core::RenderScratch render_scratch_;
};

const ParamSpec kGpuCpuParams[] = {
    {"threads", ParamType::integer, "0", "worker threads (0 = the host's thread budget; capped by it)", 0,
     1024},
    {"memory_limit_mb", ParamType::integer, "0",
     "cap on buffer + workspace memory in MiB; alloc beyond it fails with out_of_memory (0 = no cap)", 0,
     1 << 24},
};

}  // namespace

ORBEEZ_PLUGIN(compute, CpuBackend, "gpu_cpu", "0.1.0",
              "CPU NeRF kernels (hash grid, fused MLPs, occupancy marching, compositing, Adam) with "
              "AVX-512/AVX2 dispatch",
              kGpuCpuParams)
