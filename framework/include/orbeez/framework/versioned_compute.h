// What a map calls when it calls its compute backend: a forwarding proxy, compiled with this
// host's SDK headers, in front of the backend plugin. The SDK's interfaces are append-only
// within a major version (sdk/version.h): a backend built against SDK 1.0 has no vtable slots
// for the methods 1.1 appended, so calling them on it directly would jump through garbage. The
// proxy knows which minor the backend's descriptor declares and answers the newer methods with
// `unimplemented` (the documented "fall back to the reference path" answer) without touching
// the plugin; everything else is forwarded as is. Same threads, ownership and lifetime rules as
// the backend it wraps; it owns nothing.
//
// It also counts what crosses between the map and its backend (traffic()): bytes uploaded and
// downloaded, and host waits - the calls the SDK says wait for the stream (download,
// synchronize, and every call with a host result: march_rays' count, the losses, ...). On a GPU
// those are the PCIe copies and pipeline stalls of a training step; metrics.json reports them per
// map (map_<name>_compute_*), so backends and map options can be compared by them. These are the
// waits the SDK's contract promises; a backend may stall more often inside a call (gpu_cuda reads
// back the end of the sample ranges in composite_* and the first bad cell in occupancy_update /
// occupancy_mark_cells to validate them), which only the backend itself could count.
#pragma once

#include <atomic>
#include <cstdint>
#include <string>

#include "orbeez/sdk/compute_backend.h"

namespace orbeez {

class VersionedCompute final : public sdk::ComputeBackend {
 public:
  // SDK minor version in which each appended ComputeBackend method first appeared.
  static constexpr std::uint32_t kRenderRaysMinor = 1;
  static constexpr std::uint32_t kInputGradientsMinor = 1;
  static constexpr std::uint32_t kTrainingHelpersMinor = 5;
  static constexpr std::uint32_t kRenderReadoutMinor = 6;

  VersionedCompute(sdk::ComputeBackend& inner, std::string plugin, std::uint32_t sdk_minor)
      : inner_(inner), plugin_(std::move(plugin)), minor_(sdk_minor) {}

  struct Traffic {
    std::uint64_t upload_bytes = 0, download_bytes = 0, host_waits = 0;
    Traffic& operator+=(const Traffic& o) {
      upload_bytes += o.upload_bytes;
      download_bytes += o.download_bytes;
      host_waits += o.host_waits;
      return *this;
    }
    Traffic& operator-=(const Traffic& o) {
      upload_bytes -= o.upload_bytes;
      download_bytes -= o.download_bytes;
      host_waits -= o.host_waits;
      return *this;
    }
  };
  // Totals since construction (successful calls; readable from any thread).
  Traffic traffic() const {
    return Traffic{uploaded_.load(std::memory_order_relaxed), downloaded_.load(std::memory_order_relaxed),
                   waits_.load(std::memory_order_relaxed)};
  }

  // The host configures, starts and stops the backend itself; a map never does.
  sdk::Status configure(const sdk::ParamSet&, sdk::HostContext&) override {
    return sdk::Status::failed_precondition("compute backends are configured by the host, not by a map");
  }

  sdk::Status info(sdk::BackendInfo& i) const override { return inner_.info(i); }
  sdk::Status memory_usage(sdk::MemoryUsage& u) const override { return inner_.memory_usage(u); }
  sdk::Status alloc(std::size_t bytes, sdk::BufferHandle& b) override { return inner_.alloc(bytes, b); }
  sdk::Status release(sdk::BufferHandle b) override { return inner_.release(b); }
  sdk::Status upload(sdk::BufferHandle d, std::size_t o, const void* s, std::size_t n, sdk::StreamHandle st) override {
    return count_upload(inner_.upload(d, o, s, n, st), n);
  }
  sdk::Status download(sdk::BufferHandle s, std::size_t o, void* d, std::size_t n, sdk::StreamHandle st) override {
    return count_download(inner_.download(s, o, d, n, st), n);
  }
  sdk::Status fill_zero(sdk::BufferHandle b, std::size_t o, std::size_t n, sdk::StreamHandle st) override {
    return inner_.fill_zero(b, o, n, st);
  }
  sdk::Status create_stream(sdk::StreamHandle& s) override { return inner_.create_stream(s); }
  sdk::Status destroy_stream(sdk::StreamHandle s) override { return inner_.destroy_stream(s); }
  sdk::Status synchronize(sdk::StreamHandle s) override { return count_wait(inner_.synchronize(s)); }
  sdk::Status create_workspace(sdk::WorkspaceHandle& w) override { return inner_.create_workspace(w); }
  sdk::Status release_workspace(sdk::WorkspaceHandle w) override { return inner_.release_workspace(w); }
  sdk::Status field_init(const sdk::FieldConfig& c, sdk::BufferHandle p, std::uint64_t seed,
                         sdk::StreamHandle st) override {
    return inner_.field_init(c, p, seed, st);
  }
  sdk::Status field_forward(const sdk::FieldConfig& c, sdk::BufferHandle p, const sdk::FieldQuery& q,
                            const sdk::FieldOutput& o, sdk::WorkspaceHandle w, sdk::StreamHandle st) override {
    return inner_.field_forward(c, p, q, o, w, st);
  }
  sdk::Status field_backward(const sdk::FieldConfig& c, sdk::BufferHandle p, const sdk::FieldQuery& q,
                             sdk::BufferHandle dd, sdk::BufferHandle dr, sdk::WorkspaceHandle w, sdk::BufferHandle g,
                             sdk::StreamHandle st) override {
    return inner_.field_backward(c, p, q, dd, dr, w, g, st);
  }
  sdk::Status sample_training_rays(sdk::BufferHandle f, std::uint32_t fc, sdk::BufferHandle im, std::uint32_t n,
                                   std::uint64_t seed, const sdk::TrainingRays& o, sdk::StreamHandle st) override {
    return inner_.sample_training_rays(f, fc, im, n, seed, o, st);
  }
  sdk::Status camera_rays(const sdk::RayFrame& c, std::uint32_t first, std::uint32_t n, const sdk::RayBatch& o,
                          sdk::StreamHandle st) override {
    return inner_.camera_rays(c, first, n, o, st);
  }
  sdk::Status march_rays(const sdk::OccupancyGrid& g, const sdk::MarchConfig& c, const sdk::RayBatch& r,
                         const sdk::SampleBatch& s, sdk::MarchResult& res, sdk::StreamHandle st) override {
    return count_wait(inner_.march_rays(g, c, r, s, res, st));
  }
  sdk::Status composite_forward(const sdk::CompositeConfig& c, const sdk::SampleBatch& s, std::uint32_t n,
                                sdk::BufferHandle d, sdk::BufferHandle rgb, const sdk::CompositeOutput& o,
                                sdk::StreamHandle st) override {
    return inner_.composite_forward(c, s, n, d, rgb, o, st);
  }
  sdk::Status composite_backward(const sdk::CompositeConfig& c, const sdk::SampleBatch& s, std::uint32_t n,
                                 sdk::BufferHandle d, sdk::BufferHandle rgb, const sdk::CompositeOutput& f,
                                 sdk::BufferHandle drr, sdk::BufferHandle drd, sdk::BufferHandle dd,
                                 sdk::BufferHandle dr, sdk::StreamHandle st) override {
    return inner_.composite_backward(c, s, n, d, rgb, f, drr, drd, dd, dr, st);
  }
  sdk::Status color_loss(const sdk::LossConfig& c, sdk::BufferHandle p, sdk::BufferHandle t, std::uint32_t n,
                         sdk::BufferHandle dp, double& loss, sdk::StreamHandle st) override {
    return count_wait(inner_.color_loss(c, p, t, n, dp, loss, st));
  }
  sdk::Status depth_loss(const sdk::LossConfig& c, float w, sdk::BufferHandle p, sdk::BufferHandle t,
                         std::uint32_t n, sdk::BufferHandle dp, double& loss, sdk::StreamHandle st) override {
    return count_wait(inner_.depth_loss(c, w, p, t, n, dp, loss, st));
  }
  sdk::Status adam_step(const sdk::AdamConfig& c, sdk::BufferHandle p, sdk::BufferHandle g, sdk::BufferHandle m,
                        sdk::BufferHandle v, std::uint64_t o, std::uint64_t n, std::uint64_t step,
                        sdk::StreamHandle st) override {
    return inner_.adam_step(c, p, g, m, v, o, n, step, st);
  }
  sdk::Status occupancy_sample_cells(const sdk::OccupancyGrid& g, std::uint32_t u, std::uint32_t occ,
                                     std::uint64_t seed, sdk::BufferHandle pos, sdk::BufferHandle cells,
                                     std::uint32_t& count, sdk::StreamHandle st) override {
    return count_wait(inner_.occupancy_sample_cells(g, u, occ, seed, pos, cells, count, st));
  }
  sdk::Status occupancy_update(const sdk::OccupancyGrid& g, const sdk::OccupancyUpdateConfig& c,
                               sdk::BufferHandle cells, sdk::BufferHandle d, std::uint32_t n,
                               sdk::StreamHandle st) override {
    return inner_.occupancy_update(g, c, cells, d, n, st);
  }
  sdk::Status triangulation_accumulate(const sdk::OccupancyGrid& g, sdk::BufferHandle counters,
                                       const sdk::SampleBatch& s, sdk::BufferHandle w, std::uint32_t n, float thr,
                                       sdk::StreamHandle st) override {
    return inner_.triangulation_accumulate(g, counters, s, w, n, thr, st);
  }
  sdk::Status triangulation_boost(const sdk::OccupancyGrid& g, sdk::BufferHandle counters, sdk::BufferHandle p,
                                  std::uint32_t n, std::uint32_t boost, sdk::StreamHandle st) override {
    return inner_.triangulation_boost(g, counters, p, n, boost, st);
  }

  // -- SDK 1.1 --
  sdk::Status render_rays(const sdk::FieldConfig& c, sdk::BufferHandle p, const sdk::OccupancyGrid& g,
                          const sdk::RenderConfig& r, const sdk::RayBatch& rays, const sdk::RenderOutput& o,
                          sdk::RenderStats& stats, sdk::StreamHandle st) override {
    if (minor_ < kRenderRaysMinor) {
      stats = sdk::RenderStats{};
      return too_old("render_rays", kRenderRaysMinor);
    }
    return count_wait(inner_.render_rays(c, p, g, r, rays, o, stats, st));
  }
  sdk::Status field_backward_inputs(const sdk::FieldConfig& c, sdk::BufferHandle p, const sdk::FieldQuery& q,
                                    sdk::BufferHandle dd, sdk::BufferHandle dr, sdk::WorkspaceHandle w,
                                    sdk::BufferHandle g, const sdk::FieldInputGradients& in,
                                    sdk::StreamHandle st) override {
    if (minor_ < kInputGradientsMinor) return too_old("field_backward_inputs", kInputGradientsMinor);
    return inner_.field_backward_inputs(c, p, q, dd, dr, w, g, in, st);
  }
  sdk::Status ray_gradients(const sdk::SampleBatch& s, std::uint32_t n, sdk::BufferHandle dp, sdk::BufferHandle dd,
                            const sdk::RayGradients& o, sdk::StreamHandle st) override {
    if (minor_ < kInputGradientsMinor) return too_old("ray_gradients", kInputGradientsMinor);
    return inner_.ray_gradients(s, n, dp, dd, o, st);
  }

  // -- SDK 1.5 --
  sdk::Status occupancy_finalize(const sdk::OccupancyGrid& g, const sdk::OccupancyFinalizeConfig& c,
                                 sdk::BufferHandle keep, sdk::BufferHandle excluded, sdk::OccupancyFinalizeResult& r,
                                 sdk::StreamHandle st) override {
    if (minor_ < kTrainingHelpersMinor) {
      r = sdk::OccupancyFinalizeResult{};
      return too_old("occupancy_finalize", kTrainingHelpersMinor);
    }
    return count_wait(inner_.occupancy_finalize(g, c, keep, excluded, r, st));
  }
  sdk::Status occupancy_mark_cells(const sdk::OccupancyGrid& g, sdk::BufferHandle cells, std::uint32_t n, float floor,
                                   sdk::StreamHandle st) override {
    if (minor_ < kTrainingHelpersMinor) return too_old("occupancy_mark_cells", kTrainingHelpersMinor);
    return inner_.occupancy_mark_cells(g, cells, n, floor, st);
  }
  sdk::Status color_affine_forward(const sdk::ColorAffine& a, sdk::BufferHandle out, sdk::StreamHandle st) override {
    if (minor_ < kTrainingHelpersMinor) return too_old("color_affine_forward", kTrainingHelpersMinor);
    return inner_.color_affine_forward(a, out, st);
  }
  sdk::Status color_affine_backward(const sdk::ColorAffine& a, sdk::BufferHandle d, const sdk::ColorAffineGradients& g,
                                    sdk::StreamHandle st) override {
    if (minor_ < kTrainingHelpersMinor) return too_old("color_affine_backward", kTrainingHelpersMinor);
    return inner_.color_affine_backward(a, d, g, st);
  }
  sdk::Status scale_near_gradients(const sdk::SampleBatch& s, std::uint32_t n, float t0, sdk::BufferHandle dd,
                                   sdk::BufferHandle dr, sdk::BufferHandle mean, sdk::StreamHandle st) override {
    if (minor_ < kTrainingHelpersMinor) return too_old("scale_near_gradients", kTrainingHelpersMinor);
    return inner_.scale_near_gradients(s, n, t0, dd, dr, mean, st);
  }

  // -- SDK 1.6 --
  sdk::Status render_rays_readout(const sdk::FieldConfig& c, sdk::BufferHandle p, const sdk::OccupancyGrid& g,
                                  const sdk::RenderConfig& r, const sdk::RayBatch& rays, const sdk::RenderOutput& o,
                                  const sdk::RenderReadout& ro, sdk::RenderStats& stats, sdk::StreamHandle st) override {
    if (minor_ < kRenderReadoutMinor) {
      stats = sdk::RenderStats{};
      return too_old("render_rays_readout", kRenderReadoutMinor);
    }
    return count_wait(inner_.render_rays_readout(c, p, g, r, rays, o, ro, stats, st));
  }

 private:
  sdk::Status too_old(const char* method, std::uint32_t since) const {
    return sdk::Status::unimplemented("compute backend '" + plugin_ + "' was built for SDK 1." +
                                      std::to_string(minor_) + ", which has no " + method + " (SDK 1." +
                                      std::to_string(since) + "); rebuild it against the current orbeez_sdk");
  }

  sdk::Status count_upload(sdk::Status s, std::size_t bytes) {
    if (s.is_ok()) uploaded_.fetch_add(bytes, std::memory_order_relaxed);
    return s;
  }
  sdk::Status count_download(sdk::Status s, std::size_t bytes) {
    if (s.is_ok()) downloaded_.fetch_add(bytes, std::memory_order_relaxed);
    return count_wait(std::move(s));
  }
  sdk::Status count_wait(sdk::Status s) {
    if (s.is_ok()) waits_.fetch_add(1, std::memory_order_relaxed);
    return s;
  }

  sdk::ComputeBackend& inner_;
  std::string plugin_;
  std::uint32_t minor_;
  std::atomic<std::uint64_t> uploaded_{0}, downloaded_{0}, waits_{0};
};

}  // namespace orbeez
