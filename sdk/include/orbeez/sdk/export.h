// Exporting a plugin: one macro per library.
//
//   #include "orbeez/sdk/export.h"
//   class MyMap : public orbeez::sdk::Map { ... };   // may throw freely inside
//   static const orbeez::sdk::ParamSpec kMyMapParams[] = {
//       {"voxel_size", orbeez::sdk::ParamType::real, "0.02", "voxel edge in metres", 1e-4, 10.0},
//   };
//   ORBEEZ_PLUGIN(map, MyMap, "my_map", "0.1.0", "what it does in one line", kMyMapParams)
//
// The macro exports the descriptor, create and destroy functions under fixed Boost.DLL aliases
// (PARAMS_ARRAY may be nullptr for a plugin without parameters) and instantiates Guarded<...> around the class: every virtual entry point is wrapped so that an
// exception thrown inside the plugin comes back to the host as a Status (internal or
// out_of_memory), never as an exception crossing the library boundary. Use it once per library,
// at namespace scope in one .cpp.
//
// CLASS must be default-constructible. Its constructor and destructor are not guarded: a
// constructor that throws makes create return nullptr (the host reports it), a destructor must
// not throw. Keep construction cheap and do the real work in configure(). Everything but the
// three exports stays hidden (orbeez_add_plugin builds with -fvisibility=hidden).
#pragma once

#include <cstddef>
#include <type_traits>

#include <boost/dll/alias.hpp>

#include "orbeez/sdk/compute_backend.h"
#include "orbeez/sdk/descriptor.h"
#include "orbeez/sdk/frontend.h"
#include "orbeez/sdk/map.h"

ORBEEZ_SDK_NAMESPACE_BEGIN
namespace detail {

#define ORBEEZ_SDK_GUARDED(where, call) return ::orbeez::sdk::guard(where, [&]() -> Status { return call; })

// Shared lifecycle wrapping.
template <typename Impl, typename Interface>
class GuardedLifecycle : public Impl {
 public:
  Status configure(const ParamSet& params, HostContext& host) override {
    ORBEEZ_SDK_GUARDED("configure", Impl::configure(params, host));
  }
  Status start() override { ORBEEZ_SDK_GUARDED("start", Impl::start()); }
  Status stop() override { ORBEEZ_SDK_GUARDED("stop", Impl::stop()); }
};

template <typename Impl>
class GuardedFrontend final : public GuardedLifecycle<Impl, Frontend> {
 public:
  Status track(const Frame& frame, const TrackContext& context, TrackingResult& result) override {
    ORBEEZ_SDK_GUARDED("track", Impl::track(frame, context, result));
  }
  Status background_step(FrontendOutput& output, bool& did_work) override {
    ORBEEZ_SDK_GUARDED("background_step", Impl::background_step(output, did_work));
  }
  Status finish(FrontendOutput& output) override { ORBEEZ_SDK_GUARDED("finish", Impl::finish(output)); }
  Status sparse_points(std::vector<SparsePoint>& points) const override {
    ORBEEZ_SDK_GUARDED("sparse_points", Impl::sparse_points(points));
  }
  // SDK 1.3; the host calls it only on 1.3+ front ends, whose vtables have the slot.
  Status stats(FrontendStats& stats) const override { ORBEEZ_SDK_GUARDED("stats", Impl::stats(stats)); }
};

template <typename Impl>
class GuardedMap final : public GuardedLifecycle<Impl, Map> {
 public:
  Status add_keyframe(const KeyframePtr& keyframe) override {
    ORBEEZ_SDK_GUARDED("add_keyframe", Impl::add_keyframe(keyframe));
  }
  Status apply_corrections(const std::vector<PoseCorrection>& corrections) override {
    ORBEEZ_SDK_GUARDED("apply_corrections", Impl::apply_corrections(corrections));
  }
  Status add_sparse_points(const std::vector<SparsePoint>& points) override {
    ORBEEZ_SDK_GUARDED("add_sparse_points", Impl::add_sparse_points(points));
  }
  Status step(const StepBudget& budget, StepResult& result) override {
    ORBEEZ_SDK_GUARDED("step", Impl::step(budget, result));
  }
  Status render(const RenderRequest& request, RenderResult& result) override {
    ORBEEZ_SDK_GUARDED("render", Impl::render(request, result));
  }
  Status export_points(PointCloud& cloud) override { ORBEEZ_SDK_GUARDED("export_points", Impl::export_points(cloud)); }
  Status save(const std::string& dir) override { ORBEEZ_SDK_GUARDED("save", Impl::save(dir)); }
  Status load(const std::string& dir) override { ORBEEZ_SDK_GUARDED("load", Impl::load(dir)); }
  Status stats(MapStats& stats) const override { ORBEEZ_SDK_GUARDED("stats", Impl::stats(stats)); }
  Status render_at_time(const RenderRequest& request, double timestamp, RenderResult& result) override {
    ORBEEZ_SDK_GUARDED("render_at_time", Impl::render_at_time(request, timestamp, result));
  }
};

template <typename Impl>
class GuardedCompute final : public GuardedLifecycle<Impl, ComputeBackend> {
 public:
  Status info(BackendInfo& i) const override { ORBEEZ_SDK_GUARDED("info", Impl::info(i)); }
  Status memory_usage(MemoryUsage& u) const override { ORBEEZ_SDK_GUARDED("memory_usage", Impl::memory_usage(u)); }
  Status alloc(std::size_t bytes, BufferHandle& b) override { ORBEEZ_SDK_GUARDED("alloc", Impl::alloc(bytes, b)); }
  Status release(BufferHandle b) override { ORBEEZ_SDK_GUARDED("release", Impl::release(b)); }
  Status upload(BufferHandle d, std::size_t o, const void* s, std::size_t n, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("upload", Impl::upload(d, o, s, n, st));
  }
  Status download(BufferHandle s, std::size_t o, void* d, std::size_t n, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("download", Impl::download(s, o, d, n, st));
  }
  Status fill_zero(BufferHandle b, std::size_t o, std::size_t n, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("fill_zero", Impl::fill_zero(b, o, n, st));
  }
  Status create_stream(StreamHandle& s) override { ORBEEZ_SDK_GUARDED("create_stream", Impl::create_stream(s)); }
  Status destroy_stream(StreamHandle s) override { ORBEEZ_SDK_GUARDED("destroy_stream", Impl::destroy_stream(s)); }
  Status synchronize(StreamHandle s) override { ORBEEZ_SDK_GUARDED("synchronize", Impl::synchronize(s)); }
  Status create_workspace(WorkspaceHandle& w) override {
    ORBEEZ_SDK_GUARDED("create_workspace", Impl::create_workspace(w));
  }
  Status release_workspace(WorkspaceHandle w) override {
    ORBEEZ_SDK_GUARDED("release_workspace", Impl::release_workspace(w));
  }
  Status field_init(const FieldConfig& c, BufferHandle p, std::uint64_t seed, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("field_init", Impl::field_init(c, p, seed, st));
  }
  Status field_forward(const FieldConfig& c, BufferHandle p, const FieldQuery& q, const FieldOutput& o,
                       WorkspaceHandle w, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("field_forward", Impl::field_forward(c, p, q, o, w, st));
  }
  Status field_backward(const FieldConfig& c, BufferHandle p, const FieldQuery& q, BufferHandle dd, BufferHandle dr,
                        WorkspaceHandle w, BufferHandle g, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("field_backward", Impl::field_backward(c, p, q, dd, dr, w, g, st));
  }
  Status sample_training_rays(BufferHandle f, std::uint32_t fc, BufferHandle im, std::uint32_t n, std::uint64_t seed,
                              const TrainingRays& o, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("sample_training_rays", Impl::sample_training_rays(f, fc, im, n, seed, o, st));
  }
  Status camera_rays(const RayFrame& c, std::uint32_t first, std::uint32_t n, const RayBatch& o,
                     StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("camera_rays", Impl::camera_rays(c, first, n, o, st));
  }
  Status march_rays(const OccupancyGrid& g, const MarchConfig& c, const RayBatch& r, const SampleBatch& s,
                    MarchResult& res, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("march_rays", Impl::march_rays(g, c, r, s, res, st));
  }
  Status composite_forward(const CompositeConfig& c, const SampleBatch& s, std::uint32_t n, BufferHandle d,
                           BufferHandle rgb, const CompositeOutput& o, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("composite_forward", Impl::composite_forward(c, s, n, d, rgb, o, st));
  }
  Status composite_backward(const CompositeConfig& c, const SampleBatch& s, std::uint32_t n, BufferHandle d,
                            BufferHandle rgb, const CompositeOutput& f, BufferHandle drr, BufferHandle drd,
                            BufferHandle dd, BufferHandle dr, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("composite_backward", Impl::composite_backward(c, s, n, d, rgb, f, drr, drd, dd, dr, st));
  }
  Status color_loss(const LossConfig& c, BufferHandle p, BufferHandle t, std::uint32_t n, BufferHandle dp,
                    double& loss, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("color_loss", Impl::color_loss(c, p, t, n, dp, loss, st));
  }
  Status depth_loss(const LossConfig& c, float w, BufferHandle p, BufferHandle t, std::uint32_t n, BufferHandle dp,
                    double& loss, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("depth_loss", Impl::depth_loss(c, w, p, t, n, dp, loss, st));
  }
  Status adam_step(const AdamConfig& c, BufferHandle p, BufferHandle g, BufferHandle m, BufferHandle v,
                   std::uint64_t o, std::uint64_t n, std::uint64_t step, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("adam_step", Impl::adam_step(c, p, g, m, v, o, n, step, st));
  }
  Status occupancy_sample_cells(const OccupancyGrid& g, std::uint32_t u, std::uint32_t occ, std::uint64_t seed,
                                BufferHandle pos, BufferHandle cells, std::uint32_t& count, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("occupancy_sample_cells", Impl::occupancy_sample_cells(g, u, occ, seed, pos, cells, count, st));
  }
  Status occupancy_update(const OccupancyGrid& g, const OccupancyUpdateConfig& c, BufferHandle cells,
                          BufferHandle d, std::uint32_t n, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("occupancy_update", Impl::occupancy_update(g, c, cells, d, n, st));
  }
  Status triangulation_accumulate(const OccupancyGrid& g, BufferHandle counters, const SampleBatch& s,
                                  BufferHandle w, std::uint32_t n, float thr, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("triangulation_accumulate", Impl::triangulation_accumulate(g, counters, s, w, n, thr, st));
  }
  Status triangulation_boost(const OccupancyGrid& g, BufferHandle counters, BufferHandle p, std::uint32_t n,
                             std::uint32_t boost, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("triangulation_boost", Impl::triangulation_boost(g, counters, p, n, boost, st));
  }
  // SDK 1.1 (an Impl without them inherits ComputeBackend's unimplemented defaults).
  Status render_rays(const FieldConfig& c, BufferHandle p, const OccupancyGrid& g, const RenderConfig& r,
                     const RayBatch& rays, const RenderOutput& o, RenderStats& stats, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("render_rays", Impl::render_rays(c, p, g, r, rays, o, stats, st));
  }
  Status field_backward_inputs(const FieldConfig& c, BufferHandle p, const FieldQuery& q, BufferHandle dd,
                               BufferHandle dr, WorkspaceHandle w, BufferHandle g, const FieldInputGradients& in,
                               StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("field_backward_inputs", Impl::field_backward_inputs(c, p, q, dd, dr, w, g, in, st));
  }
  Status ray_gradients(const SampleBatch& s, std::uint32_t n, BufferHandle dp, BufferHandle dd,
                       const RayGradients& o, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("ray_gradients", Impl::ray_gradients(s, n, dp, dd, o, st));
  }
  // SDK 1.5 (likewise).
  Status occupancy_finalize(const OccupancyGrid& g, const OccupancyFinalizeConfig& c, BufferHandle keep,
                            BufferHandle excluded, OccupancyFinalizeResult& r, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("occupancy_finalize", Impl::occupancy_finalize(g, c, keep, excluded, r, st));
  }
  Status occupancy_mark_cells(const OccupancyGrid& g, BufferHandle cells, std::uint32_t n, float floor,
                              StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("occupancy_mark_cells", Impl::occupancy_mark_cells(g, cells, n, floor, st));
  }
  Status color_affine_forward(const ColorAffine& a, BufferHandle out, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("color_affine_forward", Impl::color_affine_forward(a, out, st));
  }
  Status color_affine_backward(const ColorAffine& a, BufferHandle d, const ColorAffineGradients& g,
                               StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("color_affine_backward", Impl::color_affine_backward(a, d, g, st));
  }
  Status scale_near_gradients(const SampleBatch& s, std::uint32_t n, float t0, BufferHandle dd, BufferHandle dr,
                              BufferHandle mean, StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("scale_near_gradients", Impl::scale_near_gradients(s, n, t0, dd, dr, mean, st));
  }
  // SDK 1.6 (likewise).
  Status render_rays_readout(const FieldConfig& c, BufferHandle p, const OccupancyGrid& g, const RenderConfig& r,
                             const RayBatch& rays, const RenderOutput& o, const RenderReadout& ro, RenderStats& stats,
                             StreamHandle st) override {
    ORBEEZ_SDK_GUARDED("render_rays_readout", Impl::render_rays_readout(c, p, g, r, rays, o, ro, stats, st));
  }
};

// Picks the wrapper and the interface for a kind.
template <PluginKind K, typename Impl> struct KindTraits;
template <typename Impl> struct KindTraits<PluginKind::frontend, Impl> {
  using Interface = Frontend;
  using Wrapped = GuardedFrontend<Impl>;
};
template <typename Impl> struct KindTraits<PluginKind::map, Impl> {
  using Interface = Map;
  using Wrapped = GuardedMap<Impl>;
};
template <typename Impl> struct KindTraits<PluginKind::compute, Impl> {
  using Interface = ComputeBackend;
  using Wrapped = GuardedCompute<Impl>;
};

// Parameter arrays for the descriptor: a static ParamSpec array, or nullptr for none.
template <std::size_t N>
constexpr std::size_t param_count(const ParamSpec (&)[N]) { return N; }
constexpr std::size_t param_count(std::nullptr_t) { return 0; }
template <std::size_t N>
constexpr const ParamSpec* param_pointer(const ParamSpec (&specs)[N]) { return specs; }
constexpr const ParamSpec* param_pointer(std::nullptr_t) { return nullptr; }

template <PluginKind K, typename Impl>
Plugin* create_guarded() noexcept {
  using Traits = KindTraits<K, Impl>;
  static_assert(std::is_base_of<typename Traits::Interface, Impl>::value,
                "ORBEEZ_PLUGIN: the class must derive from the interface of its kind");
  try {
    // Upcast through the interface so the host can static_cast Plugin* back to it.
    typename Traits::Interface* object = new typename Traits::Wrapped();
    return object;
  } catch (...) {
    return nullptr;
  }
}

}  // namespace detail
ORBEEZ_SDK_NAMESPACE_END

#define ORBEEZ_PLUGIN(KIND, CLASS, NAME, VERSION, DESCRIPTION, PARAMS_ARRAY)                            \
  namespace orbeez_plugin_exports {                                                                     \
  const ::orbeez::sdk::PluginDescriptor* descriptor() {                                                 \
    static const ::orbeez::sdk::PluginDescriptor d{                                                     \
        sizeof(::orbeez::sdk::PluginDescriptor), ORBEEZ_SDK_VERSION_MAJOR, ORBEEZ_SDK_VERSION_MINOR,    \
        ::orbeez::sdk::PluginKind::KIND, NAME, VERSION, DESCRIPTION, ORBEEZ_SDK_COMPILER,               \
        ORBEEZ_SDK_STDLIB, EIGEN_MAX_ALIGN_BYTES, ORBEEZ_PLUGIN_CUDA_RUNTIME_VERSION,                   \
        ::orbeez::sdk::detail::param_pointer(PARAMS_ARRAY),                                             \
        ::orbeez::sdk::detail::param_count(PARAMS_ARRAY)};                                              \
    return &d;                                                                                          \
  }                                                                                                     \
  ::orbeez::sdk::Plugin* create() {                                                                     \
    return ::orbeez::sdk::detail::create_guarded<::orbeez::sdk::PluginKind::KIND, CLASS>();             \
  }                                                                                                     \
  void destroy(::orbeez::sdk::Plugin* plugin) { delete plugin; }                                        \
  }                                                                                                     \
  BOOST_DLL_ALIAS(orbeez_plugin_exports::descriptor, orbeez_plugin_descriptor_v1)                       \
  BOOST_DLL_ALIAS(orbeez_plugin_exports::create, orbeez_plugin_create_v1)                               \
  BOOST_DLL_ALIAS(orbeez_plugin_exports::destroy, orbeez_plugin_destroy_v1)

// A CUDA plugin defines this to CUDART_VERSION before including export.h.
#ifndef ORBEEZ_PLUGIN_CUDA_RUNTIME_VERSION
#define ORBEEZ_PLUGIN_CUDA_RUNTIME_VERSION 0
#endif
