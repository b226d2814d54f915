// gpu_cuda: the CUDA implementation of orbeez::sdk::ComputeBackend. Buffers are device memory
// (cudaMalloc) addressed through the SDK's opaque handles; streams map to cudaStream_t (handle 0 is
// this instance's own non-blocking stream); kernels are queued asynchronously and only calls with
// a host result (download, synchronize, counts, losses) wait. Validation mirrors gpu_cpu: every
// call checks handles and sizes first and reports what is wrong as a Status naming the argument.
// Without a CUDA device (or driver) configure returns Status::unavailable, and the host's
// `compute.fallback` takes over.
#include <algorithm>
#include <cmath>
#include <iomanip>
#include <map>
#include <memory>
#include <set>
#include <sstream>
#include <string>
#include <type_traits>
#include <vector>

#include "device.h"
#include "orbeez/sdk/compute_checks.h"
#include "orbeez/sdk/orbeez_sdk.h"

namespace {
using namespace orbeez::sdk;
namespace dev = orbeez::gpu_cuda;

std::string bytes_text(std::uint64_t b) {
  std::ostringstream s;
  s << b << " bytes";
  return s.str();
}

Status cuda_failure(const std::string& where, const std::string& error) {
  return Status::internal("gpu_cuda: " + where + ": " + error);
}
#define ORBEEZ_CUDA_TRY(where, expr)                                 \
  do {                                                               \
    const std::string cuda_error_ = (expr);                          \
    if (!cuda_error_.empty()) return cuda_failure(where, cuda_error_); \
  } while (0)

// Every field that changes the model, per_level_scale to all 17 digits: configs that agree to the
// stream's default 6 can floor to other level resolutions and must not share a cached model.
std::string config_key(const FieldConfig& c) {
  std::ostringstream s;
  s << c.grid.levels << ',' << c.grid.features_per_level << ',' << c.grid.log2_table_size << ','
    << c.grid.base_resolution << ',' << std::setprecision(17) << c.grid.per_level_scale << ',' << c.density_hidden << ',' << c.geo_features
    << ',' << c.color_hidden << ',' << c.color_hidden_layers << ',' << c.sh_degree;
  return s.str();
}

struct DeviceBuffer {
  void* pointer = nullptr;
  std::size_t bytes = 0;
};

struct Workspace {
  DeviceBuffer storage;
  std::uint32_t count = 0;
  bool density_only = false;
  bool valid = false;
  std::string key;
};

class CudaBackend : public ComputeBackend {
 public:
  ~CudaBackend() override { release_all(); }

  Status configure(const ParamSet& params, HostContext& host) override {
    // Parameters first: a host that forgets one gets its error before any CUDA call.
    const std::int64_t device = params.get_int("device");
    const std::int64_t limit_mb = params.get_int("memory_limit_mb");
    const bool tensor_cores = params.get_bool("tensor_cores");
    const bool fused_mlp = params.get_bool("fused_mlp");
    if (device < 0) return Status::invalid_argument("gpu_cuda: parameter 'device' must be >= 0");
    if (limit_mb < 0)
      return Status::invalid_argument("gpu_cuda: parameter 'memory_limit_mb' must be >= 0 (0 = no cap)");
    release_all();
    int count = 0;
    const std::string probe = dev::device_count(count);
    if (count == 0)
      return Status::unavailable("gpu_cuda: no CUDA device found (" + (probe.empty() ? std::string("0 devices") : probe) +
                                 "); run on a machine with an NVIDIA GPU and driver, or set compute.fallback: gpu_cpu");
    if (device >= count)
      return Status::unavailable("gpu_cuda: parameter 'device' = " + std::to_string(device) + " but only " +
                                 std::to_string(count) + " CUDA device(s) are present");
    ORBEEZ_CUDA_TRY("configure", dev::use_device(static_cast<int>(device), properties_));
    device_ = static_cast<int>(device);
    ORBEEZ_CUDA_TRY("configure (default stream)", dev::stream_create(&default_stream_));
    limit_bytes_ = static_cast<std::uint64_t>(limit_mb) << 20;
    // TF32 WMMA needs sm_80; older devices keep the fp32 kernels.
    tensor_cores_ = tensor_cores && properties_.major >= 8;
    if (tensor_cores && !tensor_cores_)
      host.log(LogLevel::warn, "gpu_cuda: tensor_cores needs sm_80 or newer; using the fp32 MLP kernels");
    if (tensor_cores_) {
      bool built = false;
      ORBEEZ_CUDA_TRY("configure (tensor-core kernels)", dev::tensor_core_kernels_built(built));
      if (!built) {
        tensor_cores_ = false;
        host.log(LogLevel::warn, "gpu_cuda: this build's tensor-core kernels were compiled for an architecture below "
                                 "sm_80 (CMAKE_CUDA_ARCHITECTURES); using the fp32 MLP kernels");
      }
    }
    fused_mlp_ = fused_mlp;
    if (fused_mlp)
      host.log(LogLevel::info, std::string("gpu_cuda: fused MLP kernel (") + (tensor_cores_ ? "TF32 WMMA" : "fp32") +
                                   "); never validated on a device before this build, compare against gpu_cpu");
    configured_ = true;
    host.log(LogLevel::info, "gpu_cuda: " + properties_.name + " (sm_" + std::to_string(properties_.major) +
                                 std::to_string(properties_.minor) + ", " +
                                 std::to_string(properties_.memory_bytes >> 20) + " MiB)");
    return Status::ok();
  }

  Status stop() override {
    release_all();
    return Status::ok();
  }

  Status info(BackendInfo& info) const override {
    info.device_name = configured_ ? properties_.name : "CUDA (no device configured)";
    info.is_gpu = true;
    info.device_memory_bytes = properties_.memory_bytes;
    info.threads = properties_.multiprocessors;
    info.half_precision_tables = false;  // fp32 tables
    return Status::ok();
  }

  Status memory_usage(MemoryUsage& usage) const override {
    usage.used_bytes = used_bytes_;
    usage.peak_bytes = peak_bytes_;
    usage.limit_bytes = limit_bytes_;
    return Status::ok();
  }

  // ---- memory ----
  Status alloc(std::size_t bytes, BufferHandle& buffer) override {
    ORBEEZ_RETURN_IF_ERROR(configured("alloc"));
    if (bytes == 0) return Status::invalid_argument("gpu_cuda: alloc of 0 bytes; ask for at least one byte");
    DeviceBuffer b;
    ORBEEZ_RETURN_IF_ERROR(device_alloc(bytes, "alloc", b));
    buffer.id = next_id_++;
    buffers_.emplace(buffer.id, b);
    return Status::ok();
  }
  Status release(BufferHandle buffer) override {
    auto it = buffers_.find(buffer.id);
    if (it == buffers_.end()) return unknown_buffer(buffer, "release");
    select_device();
    device_free(it->second);
    buffers_.erase(it);
    return Status::ok();
  }
  Status upload(BufferHandle dst, std::size_t offset, const void* src, std::size_t bytes,
                StreamHandle stream) override {
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, "upload", s));
    DeviceBuffer* b = nullptr;
    ORBEEZ_RETURN_IF_ERROR(range(dst, offset, bytes, "upload", b));
    if (bytes && !src) return Status::invalid_argument("gpu_cuda: upload from a null host pointer");
    if (bytes) ORBEEZ_CUDA_TRY("upload", dev::copy_to_device(static_cast<char*>(b->pointer) + offset, src, bytes, s));
    return Status::ok();
  }
  Status download(BufferHandle src, std::size_t offset, void* dst, std::size_t bytes,
                  StreamHandle stream) override {
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, "download", s));
    DeviceBuffer* b = nullptr;
    ORBEEZ_RETURN_IF_ERROR(range(src, offset, bytes, "download", b));
    if (bytes && !dst) return Status::invalid_argument("gpu_cuda: download into a null host pointer");
    if (bytes) ORBEEZ_CUDA_TRY("download", dev::copy_to_host(dst, static_cast<char*>(b->pointer) + offset, bytes, s));
    return Status::ok();
  }
  Status fill_zero(BufferHandle buffer, std::size_t offset, std::size_t bytes, StreamHandle stream) override {
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, "fill_zero", s));
    DeviceBuffer* b = nullptr;
    ORBEEZ_RETURN_IF_ERROR(range(buffer, offset, bytes, "fill_zero", b));
    if (bytes) ORBEEZ_CUDA_TRY("fill_zero", dev::fill_zero(static_cast<char*>(b->pointer) + offset, bytes, s));
    return Status::ok();
  }
  Status create_stream(StreamHandle& stream) override {
    ORBEEZ_RETURN_IF_ERROR(configured("create_stream"));
    dev::Stream s = nullptr;
    ORBEEZ_CUDA_TRY("create_stream", dev::stream_create(&s));
    stream.id = next_id_++;
    streams_[stream.id] = s;
    return Status::ok();
  }
  Status destroy_stream(StreamHandle stream) override {
    if (stream.id == 0)
      return Status::invalid_argument("gpu_cuda: the default stream (id 0) cannot be destroyed");
    auto it = streams_.find(stream.id);
    if (it == streams_.end())
      return Status::invalid_argument("gpu_cuda: destroy_stream: stream " + std::to_string(stream.id) +
                                      " was not created by this backend (or is already destroyed)");
    select_device();
    (void)dev::stream_sync(it->second);
    dev::stream_destroy(it->second);
    streams_.erase(it);
    auto scratch = scratch_.find(stream.id);
    if (scratch != scratch_.end()) {
      device_free(scratch->second);
      scratch_.erase(scratch);
    }
    return Status::ok();
  }
  Status synchronize(StreamHandle stream) override {
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, "synchronize", s));
    ORBEEZ_CUDA_TRY("synchronize", dev::stream_sync(s));
    return Status::ok();
  }
  Status create_workspace(WorkspaceHandle& workspace) override {
    workspace.id = next_id_++;
    workspaces_[workspace.id] = std::make_unique<Workspace>();
    return Status::ok();
  }
  Status release_workspace(WorkspaceHandle workspace) override {
    auto it = workspaces_.find(workspace.id);
    if (it == workspaces_.end())
      return Status::invalid_argument("gpu_cuda: release_workspace: workspace " + std::to_string(workspace.id) +
                                      " was not created by this backend (or is already released)");
    // Kernels queued on the workspace may still run: wait before freeing (cudaFree would too).
    select_device();
    sync_all();
    device_free(it->second->storage);
    workspaces_.erase(it);
    return Status::ok();
  }

  // ---- field ----
  Status field_init(const FieldConfig& config, BufferHandle params, std::uint64_t seed,
                    StreamHandle stream) override {
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, "field_init", s));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, "field_init"));
    const dev::FieldShape& m = shape(config);
    float* p = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(params, m.total, "field_init", "params (field_layout(config).total f32)", p));
    ORBEEZ_CUDA_TRY("field_init", dev::field_init(m, p, seed, s));
    return Status::ok();
  }

  Status field_forward(const FieldConfig& config, BufferHandle params, const FieldQuery& query,
                       const FieldOutput& output, WorkspaceHandle workspace, StreamHandle stream) override {
    const char* where = "field_forward";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, where));
    const dev::FieldShape& m = shape(config);
    const float *p = nullptr, *positions = nullptr, *directions = nullptr;
    float *density = nullptr, *rgb = nullptr;
    const std::uint64_t n = query.count;
    ORBEEZ_RETURN_IF_ERROR(get(params, m.total, where, "params (field_layout(config).total f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(query.positions, 3 * n, where, "query.positions (N x 3 f32)", positions));
    ORBEEZ_RETURN_IF_ERROR(get(output.density, n, where, "output.density (N f32)", density));
    if (!query.density_only) {
      ORBEEZ_RETURN_IF_ERROR(get(query.directions, 3 * n, where, "query.directions (N x 3 f32)", directions));
      ORBEEZ_RETURN_IF_ERROR(get(output.rgb, 3 * n, where, "output.rgb (N x 3 f32)", rgb));
    }
    if (workspace.valid()) {
      Workspace* ws = nullptr;
      ORBEEZ_RETURN_IF_ERROR(find_workspace(workspace, where, ws));
      // Invalid until this forward has filled it: a failed regrow (grow frees the old storage
      // first) or launch must not leave a backward pass reading storage that is gone.
      ws->valid = false;
      const std::size_t need = std::max<std::size_t>(1, n * dev::field_floats_per_sample(m, false) * sizeof(float));
      ORBEEZ_RETURN_IF_ERROR(grow(ws->storage, need, "field_forward (workspace activations)"));
      ORBEEZ_CUDA_TRY(where, dev::field_forward(m, p, positions, directions, query.count, query.density_only, density,
                                                 rgb, static_cast<float*>(ws->storage.pointer), s));
      ws->count = query.count;
      ws->density_only = query.density_only;
      ws->key = config_key(config);
      ws->valid = true;
      return Status::ok();
    }
    if (dev::fused_mlp_active(m)) {  // the fused MLP keeps nothing without a workspace
      ORBEEZ_CUDA_TRY(where, dev::field_forward(m, p, positions, directions, query.count, query.density_only, density,
                                                 rgb, nullptr, s));
      return Status::ok();
    }
    // Without a workspace nothing is kept, so the activations are scratch for one chunk at a
    // time (each sample's outputs depend on that sample only: the same numbers as one call). A
    // whole query at once took ~1 KB a sample: nerf_map's first occupancy updates query every
    // grid cell (128^3 x cascades, 10-17 M samples), which asked for 11-17 GB of scratch that
    // then stayed allocated for the run. 2^18 samples: ~270 MB at the default widths.
    constexpr std::uint64_t kChunk = 1ull << 18;
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(
        stream, std::min(n, kChunk) * dev::field_floats_per_sample(m, true) * sizeof(float), where, scratch));
    for (std::uint64_t first = 0; first < n; first += kChunk) {
      const std::uint64_t count = std::min(kChunk, n - first);
      ORBEEZ_CUDA_TRY(where, dev::field_forward(m, p, positions + 3 * first, directions ? directions + 3 * first : nullptr,
                                                 count, query.density_only, density + first,
                                                 rgb ? rgb + 3 * first : nullptr, static_cast<float*>(scratch), s));
    }
    return Status::ok();
  }

  Status field_backward(const FieldConfig& config, BufferHandle params, const FieldQuery& query,
                        BufferHandle d_density, BufferHandle d_rgb, WorkspaceHandle workspace, BufferHandle gradients,
                        StreamHandle stream) override {
    const char* where = "field_backward";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, where));
    const dev::FieldShape& m = shape(config);
    if (!workspace.valid())
      return Status::invalid_argument("gpu_cuda: field_backward needs the workspace its field_forward filled");
    Workspace* ws = nullptr;
    ORBEEZ_RETURN_IF_ERROR(find_workspace(workspace, where, ws));
    if (!ws->valid || ws->key != config_key(config))
      return Status::failed_precondition(
          "gpu_cuda: field_backward: the workspace holds no field_forward of this FieldConfig; run field_forward "
          "with this workspace first");
    if (ws->count != query.count)
      return Status::invalid_argument("gpu_cuda: field_backward: query.count " + std::to_string(query.count) +
                                      " differs from the forward's " + std::to_string(ws->count));
    const std::uint64_t n = query.count;
    const float *p = nullptr, *positions = nullptr, *dd = nullptr, *dr = nullptr;
    float* g = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(params, m.total, where, "params (field_layout(config).total f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(gradients, m.total, where, "gradients (field_layout(config).total f32)", g));
    ORBEEZ_RETURN_IF_ERROR(get(query.positions, 3 * n, where, "query.positions (N x 3 f32)", positions));
    ORBEEZ_RETURN_IF_ERROR(get(d_density, n, where, "d_density (N f32)", dd));
    // As gpu_cpu: d_rgb is required unless the forward was density-only.
    const bool density_only = ws->density_only;
    if (!density_only) ORBEEZ_RETURN_IF_ERROR(get(d_rgb, 3 * n, where, "d_rgb (N x 3 f32)", dr));
    ORBEEZ_CUDA_TRY(where, dev::field_backward(m, p, positions, dd, dr, density_only, query.count,
                                                static_cast<float*>(ws->storage.pointer), g, s));
    return Status::ok();
  }

  // Input gradients for photometric pose refinement (compute_backend.h), gpu_cpu's semantics: the
  // same backward with dL/d(position, direction) written and the parameter gradient optional.
  Status field_backward_inputs(const FieldConfig& config, BufferHandle params, const FieldQuery& query,
                               BufferHandle d_density, BufferHandle d_rgb, WorkspaceHandle workspace,
                               BufferHandle gradients, const FieldInputGradients& inputs,
                               StreamHandle stream) override {
    const char* where = "field_backward_inputs";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, where));
    const dev::FieldShape& m = shape(config);
    if (!workspace.valid())
      return Status::invalid_argument("gpu_cuda: field_backward_inputs needs the workspace its field_forward filled");
    Workspace* ws = nullptr;
    ORBEEZ_RETURN_IF_ERROR(find_workspace(workspace, where, ws));
    if (!ws->valid || ws->key != config_key(config))
      return Status::failed_precondition(
          "gpu_cuda: field_backward_inputs: the workspace holds no field_forward of this FieldConfig; run "
          "field_forward with this workspace first");
    if (ws->count != query.count)
      return Status::invalid_argument("gpu_cuda: field_backward_inputs: query.count " + std::to_string(query.count) +
                                      " differs from the forward's " + std::to_string(ws->count));
    const std::uint64_t n = query.count;
    const float *p = nullptr, *positions = nullptr, *directions = nullptr, *dd = nullptr, *dr = nullptr;
    float *g = nullptr, *d_pos = nullptr, *d_dir = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(params, m.total, where, "params (field_layout(config).total f32)", p));
    if (gradients.valid())
      ORBEEZ_RETURN_IF_ERROR(get(gradients, m.total, where, "gradients (field_layout(config).total f32)", g));
    ORBEEZ_RETURN_IF_ERROR(get(query.positions, 3 * n, where, "query.positions (N x 3 f32)", positions));
    ORBEEZ_RETURN_IF_ERROR(get(d_density, n, where, "d_density (N f32)", dd));
    const bool density_only = ws->density_only;
    if (!density_only) ORBEEZ_RETURN_IF_ERROR(get(d_rgb, 3 * n, where, "d_rgb (N x 3 f32)", dr));
    if (inputs.d_positions.valid())
      ORBEEZ_RETURN_IF_ERROR(get(inputs.d_positions, 3 * n, where, "inputs.d_positions (N x 3 f32)", d_pos));
    if (inputs.d_directions.valid()) {
      ORBEEZ_RETURN_IF_ERROR(get(inputs.d_directions, 3 * n, where, "inputs.d_directions (N x 3 f32)", d_dir));
      if (!density_only)
        ORBEEZ_RETURN_IF_ERROR(get(query.directions, 3 * n, where, "query.directions (N x 3 f32)", directions));
    }
    ORBEEZ_CUDA_TRY(where, dev::field_backward(m, p, positions, dd, dr, density_only, query.count,
                                                static_cast<float*>(ws->storage.pointer), g, s, d_pos, d_dir,
                                                directions));
    return Status::ok();
  }

  // ---- rays ----
  Status sample_training_rays(BufferHandle frames, std::uint32_t frame_count, BufferHandle images,
                              std::uint32_t count, std::uint64_t seed, const TrainingRays& output,
                              StreamHandle stream) override {
    const char* where = "sample_training_rays";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    if (frame_count == 0) return Status::invalid_argument("gpu_cuda: sample_training_rays with frame_count 0");
    const RayFrame* f = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(frames, frame_count, where, "frames (frame_count RayFrame of 112 bytes)", f));
    DeviceBuffer* image_buffer = nullptr;
    ORBEEZ_RETURN_IF_ERROR(range(images, 0, 0, where, image_buffer));
    // The frames live on the device: read them back to check them and build the pixel prefix.
    std::vector<RayFrame> host_frames(frame_count);
    ORBEEZ_CUDA_TRY(where, dev::copy_to_host(host_frames.data(), f, sizeof(RayFrame) * frame_count, s));
    std::vector<std::uint64_t> first(frame_count + 1, 0);
    const std::uint64_t size = image_buffer->bytes;
    for (std::uint32_t i = 0; i < frame_count; ++i) {
      const RayFrame& fr = host_frames[i];
      ORBEEZ_RETURN_IF_ERROR(check_frame(fr, "frames[" + std::to_string(i) + "]"));
      const std::uint64_t pixels = static_cast<std::uint64_t>(fr.width) * fr.height;
      if (fr.pixel_offset > size || 4 * pixels > size - fr.pixel_offset)
        return Status::invalid_argument("gpu_cuda: sample_training_rays: frames[" + std::to_string(i) +
                                        "] RGBA8 pixels at offset " + std::to_string(fr.pixel_offset) +
                                        " overrun the images buffer (" + bytes_text(size) + ")");
      if (fr.depth_offset != ~0ull &&
          (fr.depth_offset > size || 4 * pixels > size - fr.depth_offset || fr.depth_offset % 4 != 0))
        return Status::invalid_argument("gpu_cuda: sample_training_rays: frames[" + std::to_string(i) +
                                        "] f32 depth at offset " + std::to_string(fr.depth_offset) +
                                        " overruns the images buffer or is not 4-byte aligned");
      first[i + 1] = first[i] + pixels;
    }
    float *o = nullptr, *d = nullptr, *rgba = nullptr, *depth = nullptr;
    std::uint32_t* frame_index = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(output.rays.origins, 3ull * count, where, "rays.origins (N x 3 f32)", o));
    ORBEEZ_RETURN_IF_ERROR(get(output.rays.directions, 3ull * count, where, "rays.directions (N x 3 f32)", d));
    ORBEEZ_RETURN_IF_ERROR(get(output.target_rgba, 4ull * count, where, "target_rgba (N x 4 f32)", rgba));
    if (output.target_depth.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.target_depth, count, where, "target_depth (N f32)", depth));
    if (output.ray_frame.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.ray_frame, count, where, "ray_frame (N u32)", frame_index));
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, first.size() * sizeof(std::uint64_t), where, scratch));
    ORBEEZ_CUDA_TRY(where, dev::copy_to_device(scratch, first.data(), first.size() * sizeof(std::uint64_t), s));
    ORBEEZ_CUDA_TRY(where, dev::sample_training_rays(f, static_cast<const std::uint64_t*>(scratch), frame_count,
                                                      static_cast<const std::uint8_t*>(image_buffer->pointer), count,
                                                      seed, o, d, rgba, depth, frame_index, s));
    return Status::ok();
  }

  Status camera_rays(const RayFrame& camera, std::uint32_t first_pixel, std::uint32_t count, const RayBatch& output,
                     StreamHandle stream) override {
    const char* where = "camera_rays";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_frame(camera, "camera"));
    const std::uint64_t pixels = static_cast<std::uint64_t>(camera.width) * camera.height;
    if (static_cast<std::uint64_t>(first_pixel) + count > pixels)
      return Status::invalid_argument("gpu_cuda: camera_rays: pixels " + std::to_string(first_pixel) + " + " +
                                      std::to_string(count) + " run past the image's " + std::to_string(pixels));
    float *o = nullptr, *d = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(output.origins, 3ull * count, where, "output.origins (N x 3 f32)", o));
    ORBEEZ_RETURN_IF_ERROR(get(output.directions, 3ull * count, where, "output.directions (N x 3 f32)", d));
    ORBEEZ_CUDA_TRY(where, dev::camera_rays(camera, first_pixel, count, o, d, s));
    return Status::ok();
  }

  Status march_rays(const OccupancyGrid& grid, const MarchConfig& config, const RayBatch& rays,
                    const SampleBatch& samples, MarchResult& result, StreamHandle stream) override {
    const char* where = "march_rays";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, march_config_problem(config)));
    const std::uint8_t* bits = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    const float *o = nullptr, *d = nullptr;
    const std::uint64_t n = rays.count, cap = samples.capacity;
    ORBEEZ_RETURN_IF_ERROR(get(rays.origins, 3 * n, where, "rays.origins (N x 3 f32)", o));
    ORBEEZ_RETURN_IF_ERROR(get(rays.directions, 3 * n, where, "rays.directions (N x 3 f32)", d));
    dev::SampleArrays out{};
    out.capacity = samples.capacity;
    ORBEEZ_RETURN_IF_ERROR(get(samples.positions, 3 * cap, where, "samples.positions (capacity x 3 f32)", out.positions));
    ORBEEZ_RETURN_IF_ERROR(
        get(samples.directions, 3 * cap, where, "samples.directions (capacity x 3 f32)", out.directions));
    ORBEEZ_RETURN_IF_ERROR(get(samples.t, cap, where, "samples.t (capacity f32)", out.t));
    ORBEEZ_RETURN_IF_ERROR(get(samples.dt, cap, where, "samples.dt (capacity f32)", out.dt));
    ORBEEZ_RETURN_IF_ERROR(get(samples.ray_ranges, 2 * n, where, "samples.ray_ranges (rays x 2 u32)", out.ray_ranges));
    const std::size_t scratch_bytes = dev::march_scratch_bytes(rays.count);
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, scratch_bytes, where, scratch));
    ORBEEZ_CUDA_TRY(where, dev::march_rays(bits, grid.resolution, grid.cascades, config, o, d, rays.count, out, scratch,
                                            scratch_bytes, result, s));
    return Status::ok();
  }

  // ---- compositing and loss ----
  Status composite_forward(const CompositeConfig& config, const SampleBatch& samples, std::uint32_t ray_count,
                           BufferHandle density, BufferHandle rgb, const CompositeOutput& output,
                           StreamHandle stream) override {
    const char* where = "composite_forward";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    SampleInputs in;
    ORBEEZ_RETURN_IF_ERROR(sample_inputs(samples, ray_count, density, rgb, where, stream, s, in));
    float *c = nullptr, *depth = nullptr, *opacity = nullptr, *w = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(output.rgb, 3ull * ray_count, where, "output.rgb (rays x 3 f32)", c));
    if (output.depth.valid()) ORBEEZ_RETURN_IF_ERROR(get(output.depth, ray_count, where, "output.depth (rays f32)", depth));
    if (output.opacity.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.opacity, ray_count, where, "output.opacity (rays f32)", opacity));
    if (output.weights.valid()) ORBEEZ_RETURN_IF_ERROR(get(output.weights, in.samples, where, "output.weights (S f32)", w));
    ORBEEZ_CUDA_TRY(where, dev::composite_forward(config, in.t, in.dt, in.ranges, ray_count, in.density, in.rgb, c,
                                                   depth, opacity, w, s));
    return Status::ok();
  }

  Status composite_backward(const CompositeConfig& config, const SampleBatch& samples, std::uint32_t ray_count,
                            BufferHandle density, BufferHandle rgb, const CompositeOutput& forward,
                            BufferHandle d_ray_rgb, BufferHandle d_ray_depth, BufferHandle d_density, BufferHandle d_rgb,
                            StreamHandle stream) override {
    const char* where = "composite_backward";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    SampleInputs in;
    ORBEEZ_RETURN_IF_ERROR(sample_inputs(samples, ray_count, density, rgb, where, stream, s, in));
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
    ORBEEZ_CUDA_TRY(where, dev::composite_backward(config, in.t, in.dt, in.ranges, ray_count, in.density, in.rgb, c,
                                                    depth, dc, dd, g_density, g_rgb, s));
    return Status::ok();
  }

  // Per-sample input gradients chained to the rays (compute_backend.h's ray_gradients).
  Status ray_gradients(const SampleBatch& samples, std::uint32_t ray_count, BufferHandle d_sample_positions,
                       BufferHandle d_sample_directions, const RayGradients& output, StreamHandle stream) override {
    const char* where = "ray_gradients";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    const std::uint32_t* ranges = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(samples.ray_ranges, 2ull * ray_count, where, "samples.ray_ranges (rays x 2 u32)", ranges));
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, 16, where, scratch));
    std::uint64_t count = 0;
    ORBEEZ_CUDA_TRY(where, dev::ranges_end(ranges, ray_count, scratch, count, s));
    const float *t = nullptr, *dp = nullptr, *dd = nullptr;
    float *go = nullptr, *gd = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(samples.t, count, where, "samples.t (S f32)", t));
    ORBEEZ_RETURN_IF_ERROR(get(d_sample_positions, 3 * count, where, "d_sample_positions (S x 3 f32)", dp));
    if (d_sample_directions.valid())
      ORBEEZ_RETURN_IF_ERROR(get(d_sample_directions, 3 * count, where, "d_sample_directions (S x 3 f32)", dd));
    ORBEEZ_RETURN_IF_ERROR(get(output.d_origins, 3ull * ray_count, where, "output.d_origins (rays x 3 f32)", go));
    ORBEEZ_RETURN_IF_ERROR(
        get(output.d_directions, 3ull * ray_count, where, "output.d_directions (rays x 3 f32)", gd));
    ORBEEZ_CUDA_TRY(where, dev::ray_gradients(t, ranges, ray_count, dp, dd, go, gd, s));
    return Status::ok();
  }

  Status color_loss(const LossConfig& config, BufferHandle predicted, BufferHandle target_rgba, std::uint32_t ray_count,
                    BufferHandle d_predicted, double& loss, StreamHandle stream) override {
    const char* where = "color_loss";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_loss(config, where));
    const float *p = nullptr, *t = nullptr;
    float* d = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(predicted, 3ull * ray_count, where, "predicted (rays x 3 f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(target_rgba, 4ull * ray_count, where, "target_rgba (rays x 4 f32)", t));
    ORBEEZ_RETURN_IF_ERROR(get(d_predicted, 3ull * ray_count, where, "d_predicted (rays x 3 f32)", d));
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, 16, where, scratch));
    ORBEEZ_CUDA_TRY(where, dev::color_loss(config, p, t, ray_count, d, scratch, loss, s));
    return Status::ok();
  }

  Status depth_loss(const LossConfig& config, float weight, BufferHandle predicted, BufferHandle target,
                    std::uint32_t ray_count, BufferHandle d_predicted, double& loss, StreamHandle stream) override {
    const char* where = "depth_loss";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_loss(config, where));
    if (!(weight >= 0.0f && std::isfinite(weight)))
      return Status::invalid_argument("gpu_cuda: depth_loss weight must be finite and >= 0");
    const float *p = nullptr, *t = nullptr;
    float* d = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(predicted, ray_count, where, "predicted (rays f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(target, ray_count, where, "target (rays f32)", t));
    ORBEEZ_RETURN_IF_ERROR(get(d_predicted, ray_count, where, "d_predicted (rays f32)", d));
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, 16, where, scratch));
    ORBEEZ_CUDA_TRY(where, dev::depth_loss(config, weight, p, t, ray_count, d, scratch, loss, s));
    return Status::ok();
  }

  Status adam_step(const AdamConfig& config, BufferHandle params, BufferHandle gradients, BufferHandle first_moment,
                   BufferHandle second_moment, std::uint64_t offset, std::uint64_t count, std::uint64_t step,
                   StreamHandle stream) override {
    const char* where = "adam_step";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(checked(where, adam_problem(config, step)));
    float *p = nullptr, *m = nullptr, *v = nullptr;
    const float* g = nullptr;
    const std::uint64_t end = offset + count;
    ORBEEZ_RETURN_IF_ERROR(get(params, end, where, "params (offset + count f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(gradients, end, where, "gradients (offset + count f32)", g));
    ORBEEZ_RETURN_IF_ERROR(get(first_moment, end, where, "first_moment (offset + count f32)", m));
    ORBEEZ_RETURN_IF_ERROR(get(second_moment, end, where, "second_moment (offset + count f32)", v));
    ORBEEZ_CUDA_TRY(where, dev::adam_step(config, p + offset, g + offset, m + offset, v + offset, count, step, s));
    return Status::ok();
  }

  // ---- occupancy grid ----
  Status occupancy_sample_cells(const OccupancyGrid& grid, std::uint32_t uniform_count, std::uint32_t occupied_count,
                                std::uint64_t seed, BufferHandle positions, BufferHandle cell_buffer,
                                std::uint32_t& count, StreamHandle stream) override {
    const char* where = "occupancy_sample_cells";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    const std::uint8_t* bits = nullptr;
    float* p = nullptr;
    std::uint32_t* c = nullptr;
    const std::uint64_t n = static_cast<std::uint64_t>(uniform_count) + occupied_count;
    ORBEEZ_RETURN_IF_ERROR(get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    ORBEEZ_RETURN_IF_ERROR(get(positions, 3 * n, where, "positions ((uniform + occupied) x 3 f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(cell_buffer, n, where, "cells (uniform + occupied u32)", c));
    std::size_t scratch_bytes = 0;
    void* scratch = nullptr;
    if (occupied_count > 0) {
      scratch_bytes = dev::occupancy_scratch_bytes(cells(grid));
      ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, scratch_bytes, where, scratch));
    }
    ORBEEZ_CUDA_TRY(where, dev::occupancy_sample_cells(bits, grid.resolution, grid.cascades, uniform_count,
                                                        occupied_count, seed, p, c, scratch, scratch_bytes, count, s));
    return Status::ok();
  }

  Status occupancy_update(const OccupancyGrid& grid, const OccupancyUpdateConfig& config, BufferHandle cell_buffer,
                          BufferHandle sample_density, std::uint32_t count, StreamHandle stream) override {
    const char* where = "occupancy_update";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, occupancy_update_problem(config)));
    float* density = nullptr;
    std::uint8_t* bits = nullptr;
    const std::uint32_t* c = nullptr;
    const float* d = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(grid.density, cells(grid), where, "grid.density (cascades x R^3 f32)", density));
    ORBEEZ_RETURN_IF_ERROR(get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    ORBEEZ_RETURN_IF_ERROR(get(cell_buffer, count, where, "cells (count u32)", c));
    ORBEEZ_RETURN_IF_ERROR(get(sample_density, count, where, "sample_density (count f32)", d));
    ORBEEZ_RETURN_IF_ERROR(check_cells(grid, c, count, stream, where, s));
    ORBEEZ_CUDA_TRY(where, dev::occupancy_update(density, bits, grid.resolution, grid.cascades, config, c, d, count, s));
    return Status::ok();
  }

  // ---- triangulation ----
  Status triangulation_accumulate(const OccupancyGrid& grid, BufferHandle counters, const SampleBatch& samples,
                                  BufferHandle weights, std::uint32_t sample_count, float weight_threshold,
                                  StreamHandle stream) override {
    const char* where = "triangulation_accumulate";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    std::uint32_t* c = nullptr;
    const float *p = nullptr, *w = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(counters, cells(grid), where, "counters (cascades x R^3 u32)", c));
    ORBEEZ_RETURN_IF_ERROR(get(samples.positions, 3ull * sample_count, where, "samples.positions (S x 3 f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(weights, sample_count, where, "weights (S f32)", w));
    ORBEEZ_CUDA_TRY(where, dev::triangulation_accumulate(c, grid.resolution, grid.cascades, p, w, sample_count,
                                                          weight_threshold, s));
    return Status::ok();
  }

  Status triangulation_boost(const OccupancyGrid& grid, BufferHandle counters, BufferHandle points,
                             std::uint32_t point_count, std::uint32_t boost, StreamHandle stream) override {
    const char* where = "triangulation_boost";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    std::uint32_t* c = nullptr;
    const float* p = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(counters, cells(grid), where, "counters (cascades x R^3 u32)", c));
    ORBEEZ_RETURN_IF_ERROR(get(points, 3ull * point_count, where, "points (M x 3 f32)", p));
    ORBEEZ_CUDA_TRY(where, dev::triangulation_boost(c, grid.resolution, grid.cascades, p, point_count, boost, s));
    return Status::ok();
  }

  // ---- inference rendering in rounds (kernels.cu render_rays) ----
  Status render_rays(const FieldConfig& config, BufferHandle params, const OccupancyGrid& grid,
                     const RenderConfig& render, const RayBatch& rays, const RenderOutput& output, RenderStats& stats,
                     StreamHandle stream) override {
    return render_in_rounds("render_rays", config, params, grid, render, rays, output, nullptr, stats, stream);
  }
  // SDK 1.6: render_rays with the readout (kernels.cu).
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
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_config(config, where));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, render_config_problem(render)));
    if (readout) ORBEEZ_RETURN_IF_ERROR(checked(where, render_readout_problem(*readout)));
    const dev::FieldShape& m = shape(config);
    const float* p = nullptr;
    const std::uint8_t* bits = nullptr;
    const float *o = nullptr, *d = nullptr;
    float *rgb = nullptr, *depth = nullptr, *opacity = nullptr, *depth_at_level = nullptr;
    const std::uint64_t n = rays.count;
    ORBEEZ_RETURN_IF_ERROR(get(params, m.total, where, "params (field_layout(config).total f32)", p));
    ORBEEZ_RETURN_IF_ERROR(get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    ORBEEZ_RETURN_IF_ERROR(get(rays.origins, 3 * n, where, "rays.origins (N x 3 f32)", o));
    ORBEEZ_RETURN_IF_ERROR(get(rays.directions, 3 * n, where, "rays.directions (N x 3 f32)", d));
    if (!(readout && readout->density_only) || output.rgb.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.rgb, 3 * n, where, "output.rgb (rays x 3 f32)", rgb));
    if (output.depth.valid()) ORBEEZ_RETURN_IF_ERROR(get(output.depth, n, where, "output.depth (rays f32)", depth));
    if (output.opacity.valid())
      ORBEEZ_RETURN_IF_ERROR(get(output.opacity, n, where, "output.opacity (rays f32)", opacity));
    if (readout && readout->depth_at_level.valid())
      ORBEEZ_RETURN_IF_ERROR(
          get(readout->depth_at_level, n, where, "readout.depth_at_level (rays f32)", depth_at_level));
    if (n == 0) return Status::ok();
    const std::size_t scratch_bytes = dev::render_scratch_bytes(m, render, rays.count);
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, scratch_bytes, where, scratch));
    ORBEEZ_CUDA_TRY(where, dev::render_rays(m, p, bits, grid.resolution, grid.cascades, render, o, d, rays.count, rgb,
                                             depth, opacity, scratch, scratch_bytes, stats, s, readout,
                                             depth_at_level));
    return Status::ok();
  }

  // ---- training-step helpers (SDK 1.5; kernels.cu) ----
  Status occupancy_finalize(const OccupancyGrid& grid, const OccupancyFinalizeConfig& config,
                            BufferHandle keep_empty, BufferHandle mean_excluded, OccupancyFinalizeResult& result,
                            StreamHandle stream) override {
    const char* where = "occupancy_finalize";
    result = OccupancyFinalizeResult{};
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, occupancy_finalize_problem(config)));
    const float* density = nullptr;
    std::uint8_t* bits = nullptr;
    const std::uint8_t *keep = nullptr, *excluded = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    if (config.adaptive)
      ORBEEZ_RETURN_IF_ERROR(get(grid.density, cells(grid), where, "grid.density (cascades x R^3 f32)", density));
    if (keep_empty.valid())
      ORBEEZ_RETURN_IF_ERROR(get(keep_empty, cells(grid) / 8, where, "keep_empty (cascades x R^3 / 8 u8)", keep));
    if (mean_excluded.valid() && config.adaptive)
      ORBEEZ_RETURN_IF_ERROR(
          get(mean_excluded, cells(grid) / 8, where, "mean_excluded (cascades x R^3 / 8 u8)", excluded));
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, dev::occupancy_finalize_scratch_bytes(cells(grid)), where, scratch));
    ORBEEZ_CUDA_TRY(where, dev::occupancy_finalize(density, bits, cells(grid), config, keep, excluded, scratch, result, s));
    return Status::ok();
  }

  Status occupancy_mark_cells(const OccupancyGrid& grid, BufferHandle cell_buffer, std::uint32_t count,
                              float density_floor, StreamHandle stream) override {
    const char* where = "occupancy_mark_cells";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    if (count == 0) return Status::ok();  // nothing to mark (other handles may be unset then)
    ORBEEZ_RETURN_IF_ERROR(check_grid(grid, where));
    ORBEEZ_RETURN_IF_ERROR(checked(where, mark_cells_problem(density_floor)));
    float* density = nullptr;
    std::uint8_t* bits = nullptr;
    const std::uint32_t* c = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(grid.density, cells(grid), where, "grid.density (cascades x R^3 f32)", density));
    ORBEEZ_RETURN_IF_ERROR(get(grid.bitfield, cells(grid) / 8, where, "grid.bitfield (cascades x R^3 / 8 u8)", bits));
    ORBEEZ_RETURN_IF_ERROR(get(cell_buffer, count, where, "cells (count u32)", c));
    ORBEEZ_RETURN_IF_ERROR(check_cells(grid, c, count, stream, where, s));
    ORBEEZ_CUDA_TRY(where, dev::occupancy_mark_cells(density, bits, c, count, density_floor, s));
    return Status::ok();
  }

  Status color_affine_forward(const ColorAffine& affine, BufferHandle corrected, StreamHandle stream) override {
    const char* where = "color_affine_forward";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    AffineInputs in;
    ORBEEZ_RETURN_IF_ERROR(affine_inputs(affine, where, in));
    float* out = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(corrected, 3ull * affine.ray_count, where, "corrected (rays x 3 f32)", out));
    ORBEEZ_CUDA_TRY(where, dev::color_affine_forward(in.rgb, in.ray_frame, affine.ray_count, in.frame_affine,
                                                      affine.frame_count, out, s));
    return Status::ok();
  }

  Status color_affine_backward(const ColorAffine& affine, BufferHandle d_rgb, const ColorAffineGradients& gradients,
                               StreamHandle stream) override {
    const char* where = "color_affine_backward";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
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
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, dev::color_affine_scratch_bytes(affine.frame_count), where, scratch));
    ORBEEZ_CUDA_TRY(where, dev::color_affine_backward(in.rgb, in.ray_frame, affine.ray_count, in.frame_affine,
                                                       affine.frame_count, d, d_affine, rays, scratch, s));
    return Status::ok();
  }

  Status scale_near_gradients(const SampleBatch& samples, std::uint32_t sample_count, float t0,
                              BufferHandle d_density, BufferHandle d_rgb, BufferHandle mean_factor,
                              StreamHandle stream) override {
    const char* where = "scale_near_gradients";
    dev::Stream s = nullptr;
    ORBEEZ_RETURN_IF_ERROR(ready(stream, where, s));
    ORBEEZ_RETURN_IF_ERROR(checked(where, near_gradient_problem(t0)));
    const float* t = nullptr;
    float *dd = nullptr, *dr = nullptr, *mean = nullptr;
    ORBEEZ_RETURN_IF_ERROR(get(samples.t, sample_count, where, "samples.t (S f32)", t));
    ORBEEZ_RETURN_IF_ERROR(get(d_density, sample_count, where, "d_density (S f32)", dd));
    if (d_rgb.valid()) ORBEEZ_RETURN_IF_ERROR(get(d_rgb, 3ull * sample_count, where, "d_rgb (S x 3 f32)", dr));
    if (mean_factor.valid()) ORBEEZ_RETURN_IF_ERROR(get(mean_factor, 1, where, "mean_factor (1 f32)", mean));
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, 8, where, scratch));
    ORBEEZ_CUDA_TRY(where, dev::scale_near_gradients(t, sample_count, t0, dd, dr, mean, scratch, s));
    return Status::ok();
  }

 private:
  // Every index of a device u32 array of cells inside the grid (one reduction, then the first bad
  // one read back for the message).
  Status check_cells(const OccupancyGrid& grid, const std::uint32_t* c, std::uint32_t count, StreamHandle stream,
                     const char* where, dev::Stream s) {
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, 16, where, scratch));
    std::uint32_t bad = ~0u;
    ORBEEZ_CUDA_TRY(where, dev::first_bad_cell(c, count, cells(grid), scratch, bad, s));
    if (bad == ~0u) return Status::ok();
    std::uint32_t value = 0;
    ORBEEZ_CUDA_TRY(where, dev::copy_to_host(&value, c + bad, sizeof(value), s));
    return Status::invalid_argument(std::string("gpu_cuda: ") + where + ": cells[" + std::to_string(bad) + "] = " +
                                    std::to_string(value) + " is outside the grid's " + std::to_string(cells(grid)) +
                                    " cells");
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

  void sync_all() {
    if (default_stream_) (void)dev::stream_sync(default_stream_);
    for (auto& s : streams_) (void)dev::stream_sync(s.second);
  }
  void device_free(DeviceBuffer& b) {
    if (!b.pointer) return;
    dev::device_free(b.pointer);  // cudaFree waits for work using it
    used_bytes_ -= b.bytes;
    b = {};
  }
  void release_all() {
    if (!configured_) return;
    select_device();
    sync_all();
    for (auto& b : buffers_) device_free(b.second);
    for (auto& w : workspaces_) device_free(w.second->storage);
    for (auto& s : scratch_) device_free(s.second);
    for (auto& s : streams_) dev::stream_destroy(s.second);
    dev::stream_destroy(default_stream_);
    buffers_.clear();
    workspaces_.clear();
    scratch_.clear();
    streams_.clear();
    default_stream_ = nullptr;
    used_bytes_ = 0;
    configured_ = false;
  }
  Status device_alloc(std::size_t bytes, const char* where, DeviceBuffer& out) {
    if (limit_bytes_ && used_bytes_ + bytes > limit_bytes_)
      return Status::out_of_memory(std::string("gpu_cuda: ") + where + " of " + bytes_text(bytes) +
                                   " exceeds the cap: " + bytes_text(used_bytes_) + " in use of memory_limit_mb = " +
                                   std::to_string(limit_bytes_ >> 20) + "; raise memory_limit_mb or release buffers");
    void* p = nullptr;
    const std::string error = dev::device_alloc(bytes, &p);
    if (!error.empty())
      return Status::out_of_memory(std::string("gpu_cuda: ") + where + " of " + bytes_text(bytes) +
                                   " failed on the device (" + error + "); " + bytes_text(used_bytes_) +
                                   " in use by this backend");
    out.pointer = p;
    out.bytes = bytes;
    used_bytes_ += bytes;
    peak_bytes_ = std::max(peak_bytes_, used_bytes_);
    return Status::ok();
  }
  // Grow-only device memory (workspaces, scratch): reallocated when too small.
  Status grow(DeviceBuffer& b, std::size_t bytes, const char* where) {
    if (b.bytes >= bytes) return Status::ok();
    sync_all();
    device_free(b);
    // 25 % headroom so slowly growing batches do not reallocate every call, where the cap allows.
    std::size_t ask = bytes + bytes / 4;
    if (limit_bytes_ && used_bytes_ + ask > limit_bytes_) ask = std::max<std::size_t>(bytes, limit_bytes_ - std::min(limit_bytes_, used_bytes_));
    return device_alloc(ask, where, b);
  }
  Status stream_scratch(StreamHandle stream, std::size_t bytes, const char* where, void*& out) {
    DeviceBuffer& b = scratch_[stream.id];
    ORBEEZ_RETURN_IF_ERROR(grow(b, std::max<std::size_t>(bytes, 256), where));
    out = b.pointer;
    return Status::ok();
  }
  // Every entry point that touches the device comes through here (or select_device): the
  // current device is per host thread, and configure may have run on another thread than the
  // map's worker that trains (with device: 1 the worker would otherwise allocate on device 0).
  Status configured(const char* where) const {
    if (!configured_)
      return Status::failed_precondition(std::string("gpu_cuda: ") + where + " before configure (or after stop)");
    ORBEEZ_CUDA_TRY(where, dev::set_device(device_));
    return Status::ok();
  }
  // The same for the release paths, which go on when selecting fails (nothing else to do).
  void select_device() const {
    if (configured_) (void)dev::set_device(device_);
  }
  Status ready(StreamHandle stream, const char* where, dev::Stream& out) const {
    ORBEEZ_RETURN_IF_ERROR(configured(where));
    if (stream.id == 0) {
      out = default_stream_;
      return Status::ok();
    }
    auto it = streams_.find(stream.id);
    if (it == streams_.end())
      return Status::invalid_argument(std::string("gpu_cuda: ") + where + ": stream " + std::to_string(stream.id) +
                                      " was not created by this backend");
    out = it->second;
    return Status::ok();
  }
  static Status unknown_buffer(BufferHandle b, const std::string& where) {
    return Status::invalid_argument("gpu_cuda: " + where + ": buffer " + std::to_string(b.id) +
                                    " is not a live buffer of this backend (never allocated, released, or from "
                                    "another backend)");
  }
  Status range(BufferHandle b, std::size_t offset, std::size_t bytes, const char* where, DeviceBuffer*& out) {
    auto it = buffers_.find(b.id);
    if (it == buffers_.end()) return unknown_buffer(b, where);
    if (offset > it->second.bytes || bytes > it->second.bytes - offset)
      return Status::invalid_argument(std::string("gpu_cuda: ") + where + ": bytes [" + std::to_string(offset) + ", " +
                                      std::to_string(offset + bytes) + ") run past the buffer's " +
                                      bytes_text(it->second.bytes));
    out = &it->second;
    return Status::ok();
  }
  template <typename T>
  Status get(BufferHandle b, std::uint64_t elements, const char* where, const char* what, T*& out) {
    using Plain = std::remove_const_t<T>;
    auto it = buffers_.find(b.id);
    if (it == buffers_.end()) return unknown_buffer(b, std::string(where) + " " + what);
    const std::uint64_t need = elements * sizeof(Plain);
    if (it->second.bytes < need)
      return Status::invalid_argument(std::string("gpu_cuda: ") + where + ": " + what + " holds " +
                                      bytes_text(it->second.bytes) + ", needs " + bytes_text(need));
    out = reinterpret_cast<T*>(it->second.pointer);
    return Status::ok();
  }
  Status find_workspace(WorkspaceHandle w, const char* where, Workspace*& out) {
    auto it = workspaces_.find(w.id);
    if (it == workspaces_.end())
      return Status::invalid_argument(std::string("gpu_cuda: ") + where + ": workspace " + std::to_string(w.id) +
                                      " was not created by this backend");
    out = it->second.get();
    return Status::ok();
  }
  // The value types' own rules live in the SDK (compute_checks.h), shared with gpu_cpu.
  static Status checked(const std::string& where, const std::string& problem) {
    if (problem.empty()) return Status::ok();
    return Status::invalid_argument("gpu_cuda: " + where + ": " + problem);
  }
  static Status check_config(const FieldConfig& config, const char* where) {
    const std::string problem = field_config_problem(config);
    return checked(where, problem.empty() ? problem : "FieldConfig: " + problem);
  }
  const dev::FieldShape& shape(const FieldConfig& config) {
    const std::string key = config_key(config);
    if (shape_key_ != key) {
      shape_ = dev::make_field_shape(config);
      shape_key_ = key;
    }
    shape_.tensor_cores = tensor_cores_;
    shape_.fused_mlp = fused_mlp_;
    return shape_;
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
  // The sample count comes from the ranges on the device (one small reduction and read-back).
  Status sample_inputs(const SampleBatch& s, std::uint32_t ray_count, BufferHandle density, BufferHandle rgb,
                       const char* where, StreamHandle stream, dev::Stream cuda_stream, SampleInputs& in) {
    ORBEEZ_RETURN_IF_ERROR(get(s.ray_ranges, 2ull * ray_count, where, "samples.ray_ranges (rays x 2 u32)", in.ranges));
    void* scratch = nullptr;
    ORBEEZ_RETURN_IF_ERROR(stream_scratch(stream, 16, where, scratch));
    ORBEEZ_CUDA_TRY(where, dev::ranges_end(in.ranges, ray_count, scratch, in.samples, cuda_stream));
    ORBEEZ_RETURN_IF_ERROR(get(s.t, in.samples, where, "samples.t (S f32)", in.t));
    ORBEEZ_RETURN_IF_ERROR(get(s.dt, in.samples, where, "samples.dt (S f32)", in.dt));
    ORBEEZ_RETURN_IF_ERROR(get(density, in.samples, where, "density (S f32)", in.density));
    ORBEEZ_RETURN_IF_ERROR(get(rgb, 3 * in.samples, where, "rgb (S x 3 f32)", in.rgb));
    return Status::ok();
  }

  bool configured_ = false;
  int device_ = 0;  // the configured ordinal, selected again on every call (configured())
  bool tensor_cores_ = false;
  bool fused_mlp_ = false;
  dev::DeviceProperties properties_;
  dev::Stream default_stream_ = nullptr;
  std::map<std::uint64_t, DeviceBuffer> buffers_;
  std::map<std::uint64_t, std::unique_ptr<Workspace>> workspaces_;
  std::map<std::uint64_t, dev::Stream> streams_;
  std::map<std::uint64_t, DeviceBuffer> scratch_;  // per stream id (0 = default stream)
  std::uint64_t next_id_ = 1;
  std::uint64_t used_bytes_ = 0, peak_bytes_ = 0, limit_bytes_ = 0;
  dev::FieldShape shape_;
  std::string shape_key_;
};

const ParamSpec kGpuCudaParams[] = {
    {"device", ParamType::integer, "0", "CUDA device ordinal", 0, 64},
    {"tensor_cores", ParamType::boolean, "false",
     "forward MLP layers on TF32 tensor cores (WMMA 16x16x8, fp32 accumulate; sm_80+); false: fp32 kernels "
     "(closest to gpu_cpu)"},
    {"fused_mlp", ParamType::boolean, "false",
     "field MLPs in one fused kernel per 128-sample tile (encoding, both nets, SH, sigma, sigmoid; activations in "
     "shared memory; fp32, or TF32 WMMA with tensor_cores) for the default 64-wide shapes, per-layer otherwise; the "
     "backward stays per layer. Off by default: not yet run on a device"},
    {"memory_limit_mb", ParamType::integer, "0",
     "cap on buffer + workspace + scratch device memory in MiB; alloc beyond it fails with out_of_memory (0 = no "
     "cap)",
     0, 1 << 24},
};

}  // namespace

ORBEEZ_PLUGIN(compute, CudaBackend, "gpu_cuda", "0.1.0",
              "CUDA NeRF kernels (hash grid with atomic scatter, tiled MLP products, occupancy marching with "
              "compaction, compositing, Adam); configure reports unavailable without a device",
              kGpuCudaParams)
