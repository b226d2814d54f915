// nerf_map: the online hash-grid NeRF map of Orbeez-SLAM (Sec. III, IV-B(c), IV-C) as an
// orbeez::sdk::Map. Parameters are validated here; the algorithm is NerfEngine, which talks only
// to the ComputeBackend the host configured for this map (`compute: {plugin: gpu_cpu}`).
#include <cmath>
#include <memory>
#include <sstream>

#include "nerf_engine.h"
#include "orbeez/sdk/orbeez_sdk.h"

namespace {
using namespace orbeez::sdk;
using orbeez::nerf::NerfEngine;
using orbeez::nerf::NerfOptions;

Status bad(const std::string& name, const std::string& why) {
  return Status::invalid_argument("nerf_map: parameter '" + name + "' " + why + "; set maps[i].params." + name);
}

class NerfMap : public Map {
 public:
  Status configure(const ParamSet& params, HostContext& host) override {
    host_ = &host;
    ComputeBackend* backend = host.compute_backend();
    if (!backend) {
      return Status::failed_precondition(
          "nerf_map needs a compute backend for its kernels; add `compute: {plugin: gpu_cpu}` (or gpu_cuda with "
          "fallback: gpu_cpu) to this map's entry in the config");
    }
    NerfOptions o;
    o.field.grid.levels = static_cast<int>(params.get_int("levels"));
    o.field.grid.features_per_level = static_cast<int>(params.get_int("features_per_level"));
    o.field.grid.log2_table_size = static_cast<int>(params.get_int("log2_table_size"));
    o.field.grid.base_resolution = static_cast<int>(params.get_int("base_resolution"));
    const double finest = static_cast<double>(params.get_int("finest_resolution"));
    if (finest < o.field.grid.base_resolution) {
      return bad("finest_resolution", "must be >= base_resolution (" + std::to_string(o.field.grid.base_resolution) + ")");
    }
    // instant-ngp: b = exp(ln(N_max / N_min) / (L - 1)).
    o.field.grid.per_level_scale =
        o.field.grid.levels > 1 ? std::exp(std::log(finest / o.field.grid.base_resolution) / (o.field.grid.levels - 1))
                                : 1.0;
    const int fpl = o.field.grid.features_per_level;
    if (fpl != 1 && fpl != 2 && fpl != 4 && fpl != 8) return bad("features_per_level", "must be 1, 2, 4 or 8");
    o.field.density_hidden = static_cast<int>(params.get_int("hidden_width"));
    o.field.color_hidden = o.field.density_hidden;
    o.field.geo_features = static_cast<int>(params.get_int("geo_features"));
    o.field.color_hidden_layers = static_cast<int>(params.get_int("color_hidden_layers"));
    o.grid_resolution = static_cast<int>(params.get_int("grid_resolution"));
    if (o.grid_resolution % 8 != 0) return bad("grid_resolution", "must be a multiple of 8 (got " + std::to_string(o.grid_resolution) + ")");
    o.bounds.aabb = params.get_real_list("aabb");
    if (!o.bounds.aabb.empty() && o.bounds.aabb.size() != 6) {
      return bad("aabb", "needs 6 values [xmin, ymin, zmin, xmax, ymax, zmax] or none (got " +
                             std::to_string(o.bounds.aabb.size()) + ")");
    }
    if (o.bounds.aabb.size() == 6) {
      for (int i = 0; i < 3; ++i) {
        if (!(o.bounds.aabb[i] < o.bounds.aabb[i + 3]) || !std::isfinite(o.bounds.aabb[i]) || !std::isfinite(o.bounds.aabb[i + 3])) {
          return bad("aabb", "must have min < max on every axis");
        }
      }
    }
    o.bounds.margin = params.get_real("bounds_margin");
    o.bounds.fallback_margin_m = params.get_real("fallback_margin");
    o.bounds.view_sphere = params.get_bool("bounds_view_sphere");
    o.bounds.cascades = static_cast<int>(params.get_int("cascades"));
    o.target_samples = static_cast<std::uint32_t>(params.get_int("samples_per_step"));
    o.initial_rays = static_cast<std::uint32_t>(params.get_int("rays_per_step"));
    o.max_samples_per_ray = static_cast<std::uint32_t>(params.get_int("max_samples_per_ray"));
    o.cone_angle = static_cast<float>(params.get_real("cone_angle"));
    o.learning_rate = static_cast<float>(params.get_real("learning_rate"));
    o.lr_decay_start = static_cast<std::uint64_t>(params.get_int("lr_decay_start"));
    o.lr_decay_interval = static_cast<std::uint64_t>(params.get_int("lr_decay_interval"));
    o.lr_decay_factor = params.get_real("lr_decay_factor");
    o.l2 = static_cast<float>(params.get_real("l2_reg"));
    o.occupancy_interval = static_cast<std::uint32_t>(params.get_int("occupancy_interval"));
    o.occupancy_warmup = static_cast<std::uint32_t>(params.get_int("occupancy_warmup"));
    o.occupancy_decay = static_cast<float>(params.get_real("occupancy_decay"));
    o.occupancy_samples = params.get_real("occupancy_samples");
    o.occupancy_threshold = static_cast<float>(params.get_real("occupancy_threshold"));
    o.adaptive_occupancy_threshold = params.get_bool("adaptive_occupancy_threshold");
    o.triangulation_weight = static_cast<float>(params.get_real("triangulation_weight"));
    o.triangulation_count = static_cast<std::uint32_t>(params.get_int("triangulation_count"));
    o.triangulation_boost = static_cast<std::uint32_t>(params.get_int("triangulation_boost"));
    o.export_samples_per_cell = static_cast<std::uint32_t>(params.get_int("export_samples_per_cell"));
    o.export_subdivisions = static_cast<std::uint32_t>(params.get_int("export_subdivisions"));
    const std::vector<double>& bg = params.get_real_list("background");
    if (bg.size() != 3) return bad("background", "needs 3 values (RGB in [0, 1]), got " + std::to_string(bg.size()));
    for (int i = 0; i < 3; ++i) {
      if (!(bg[i] >= 0 && bg[i] <= 1)) return bad("background", "values must lie in [0, 1]");
      o.background[i] = static_cast<float>(bg[i]);
    }
    o.depth_weight = static_cast<float>(params.get_real("depth_weight"));
    o.distortion_weight = static_cast<float>(params.get_real("distortion_weight"));
    o.distortion_normalization = params.get_real("distortion_normalization");
    o.opacity_prior_weight = static_cast<float>(params.get_real("opacity_prior_weight"));
    if (!orbeez::nerf::parse_opacity_prior(params.get_string("opacity_prior"), o.opacity_prior))
      return bad("opacity_prior", "must be entropy or log");
    o.opacity_prior_start_step = static_cast<std::uint64_t>(params.get_int("opacity_prior_start_step"));
    o.near_gradient_scale_m = params.get_real("near_gradient_scale_m");
    o.occupancy_late_threshold = static_cast<float>(params.get_real("occupancy_late_threshold"));
    o.occupancy_late_step = static_cast<std::uint64_t>(params.get_int("occupancy_late_step"));
    const std::string& loss = params.get_string("loss");
    o.loss.kind = loss == "huber" ? LossKind::huber : LossKind::l2;
    o.loss.huber_delta = static_cast<float>(params.get_real("huber_delta"));
    o.recent_keyframes = static_cast<std::uint32_t>(params.get_int("recent_keyframes"));
    o.recent_fraction = params.get_real("recent_fraction");
    const std::int64_t seed = params.get_int("seed");
    o.seed = seed != 0 ? static_cast<std::uint64_t>(seed) : host.seed();
    o.render_chunk = static_cast<std::uint32_t>(params.get_int("render_chunk"));
    o.render_in_rounds = params.get_bool("render_in_rounds");
    o.render_min_opacity = static_cast<float>(params.get_real("render_min_opacity"));
    o.depth_readout = params.get_string("depth_readout") == "mean" ? orbeez::nerf::DepthReadout::mean : orbeez::nerf::DepthReadout::median;
    o.depth_early_stop = params.get_bool("depth_early_stop");
    o.color_intrinsics = params.get_real_list("color_intrinsics");
    o.carve_free_space = params.get_bool("carve_free_space");
    o.carve_margin = params.get_real("carve_margin");
    o.carve_keep_cells = static_cast<std::uint32_t>(params.get_int("carve_keep_cells"));
    o.clip_to_content = params.get_bool("clip_to_content");
    o.clip_margin = params.get_real("clip_margin");
    o.clip_quantile = params.get_real("clip_quantile");
    o.step_helpers_on_backend = params.get_bool("step_helpers_on_backend");
    if (!o.color_intrinsics.empty()) {
      const auto& c = o.color_intrinsics;
      if (c.size() != 6) {
        return bad("color_intrinsics", "needs 6 values [fx, fy, cx, cy, width, height], got " + std::to_string(c.size()));
      }
      for (double v : c)
        if (!(std::isfinite(v) && v > 0)) return bad("color_intrinsics", "values must be finite and > 0");
    }
    o.save_optimizer = params.get_bool("save_optimizer");
    o.save_mesh = params.get_bool("save_mesh");
    o.mesh_resolution = static_cast<int>(params.get_int("mesh_resolution"));
    if (o.mesh_resolution == 0) o.mesh_resolution = 2 * o.grid_resolution;
    o.mesh_threshold = static_cast<float>(params.get_real("mesh_threshold"));
    o.mesh_cloud_subcells = params.get_real("mesh_cloud_subcells");
    if (o.mesh_resolution % o.grid_resolution != 0)
      return bad("mesh_resolution", "must be a multiple of grid_resolution (" + std::to_string(o.grid_resolution) +
                                        "), got " + std::to_string(o.mesh_resolution));
    // Photometric pose refinement (the ablation's L_rpj + L_pht; pose_refinement.h).
    o.pose_refinement.enabled = params.get_bool("pose_refinement");
    o.pose_refinement.rotation_lr = params.get_real("pose_refinement_rotation_lr");
    o.pose_refinement.translation_lr = params.get_real("pose_refinement_translation_lr");
    o.pose_refinement.start_step = static_cast<std::uint64_t>(params.get_int("pose_refinement_start_step"));
    o.pose_refinement.fixed_keyframes = static_cast<std::uint32_t>(params.get_int("pose_refinement_fixed_keyframes"));
    o.pose_refinement.prior_translation_weight = params.get_real("pose_refinement_prior_translation");
    o.pose_refinement.prior_rotation_weight = params.get_real("pose_refinement_prior_rotation");
    // Shared colour-camera extrinsic T_depth_color learned photometrically (color_extrinsic.h).
    o.color_extrinsic.enabled = params.get_bool("color_extrinsic_refinement");
    o.color_extrinsic.rotation_lr = params.get_real("color_extrinsic_rotation_lr");
    o.color_extrinsic.translation_lr = params.get_real("color_extrinsic_translation_lr");
    o.color_extrinsic.start_step = static_cast<std::uint64_t>(params.get_int("color_extrinsic_start_step"));
    // Per-keyframe exposure / white balance (keyframe_exposure.h).
    o.keyframe_exposure.enabled = params.get_bool("keyframe_exposure");
    o.keyframe_exposure.learning_rate = params.get_real("keyframe_exposure_lr");
    o.keyframe_exposure.start_step = static_cast<std::uint64_t>(params.get_int("keyframe_exposure_start_step"));
    o.keyframe_exposure.fixed_keyframes = static_cast<std::uint32_t>(params.get_int("keyframe_exposure_fixed_keyframes"));
    o.keyframe_exposure.prior_weight = params.get_real("keyframe_exposure_prior");
    o.keyframe_exposure.mean_gauge = params.get_bool("keyframe_exposure_mean_gauge");
    o.keyframe_exposure.learn_bias = params.get_bool("keyframe_exposure_bias");
    o.keyframe_exposure_render_at_time = params.get_bool("keyframe_exposure_render_at_time");
    o.save_keyframe_images = params.get_bool("save_keyframe_images");
    o.min_rays = std::min<std::uint32_t>(64, o.initial_rays);
    // At least one sample per ray on average: more rays than samples only cost ray generation.
    o.max_rays = std::max(o.initial_rays, o.target_samples);
    std::ostringstream text;
    for (const auto& kv : params.values()) {
      text << kv.first << ": ";
      std::visit(
          [&](const auto& v) {
            using T = std::decay_t<decltype(v)>;
            if constexpr (std::is_same_v<T, std::vector<double>>) {
              text << "[";
              for (std::size_t i = 0; i < v.size(); ++i) text << (i ? ", " : "") << v[i];
              text << "]";
            } else if constexpr (std::is_same_v<T, bool>) {
              text << (v ? "true" : "false");
            } else {
              text << v;
            }
          },
          kv.second);
      text << "\n";
    }
    o.config_text = text.str();
    engine_ = std::make_unique<NerfEngine>(o, *backend, &host);
    return Status::ok();
  }

  Status stop() override {
    if (engine_) engine_->release_all();  // backend buffers go back before the backend stops
    return Status::ok();
  }

  Status add_keyframe(const KeyframePtr& keyframe) override {
    if (!engine_) return Status::failed_precondition("nerf_map: add_keyframe before configure");
    return engine_->add_keyframe(keyframe);
  }
  Status apply_corrections(const std::vector<PoseCorrection>& corrections) override {
    if (!engine_) return Status::failed_precondition("nerf_map: apply_corrections before configure");
    return engine_->apply_corrections(corrections);
  }
  Status add_sparse_points(const std::vector<SparsePoint>& points) override {
    if (!engine_) return Status::failed_precondition("nerf_map: add_sparse_points before configure");
    return engine_->add_sparse_points(points);
  }
  Status step(const StepBudget& budget, StepResult& result) override {
    if (!engine_) return Status::failed_precondition("nerf_map: step before configure");
    return engine_->step(budget, result);
  }
  Status render(const RenderRequest& request, RenderResult& result) override {
    if (!engine_) return Status::failed_precondition("nerf_map: render before configure");
    return engine_->render(request, result);
  }
  Status render_at_time(const RenderRequest& request, double timestamp, RenderResult& result) override {
    if (!engine_) return Status::failed_precondition("nerf_map: render before configure");
    return engine_->render_at_time(request, timestamp, result);
  }
  Status export_points(PointCloud& cloud) override {
    if (!engine_) return Status::failed_precondition("nerf_map: export_points before configure");
    return engine_->export_points(cloud);
  }
  Status save(const std::string& dir) override {
    if (!engine_) return Status::failed_precondition("nerf_map: save before configure");
    return engine_->save(dir);
  }
  Status load(const std::string& dir) override {
    if (!engine_) return Status::failed_precondition("nerf_map: load before configure");
    return engine_->load(dir);
  }
  Status stats(MapStats& stats) const override {
    if (!engine_) return Status::failed_precondition("nerf_map: stats before configure");
    return engine_->stats(stats);
  }

 private:
  HostContext* host_ = nullptr;
  std::unique_ptr<NerfEngine> engine_;
};

const ParamSpec kParams[] = {
    {"log2_table_size", ParamType::integer, "19", "hash table rows per level, log2 (instant-ngp T)", 14, 24},
    {"levels", ParamType::integer, "16", "hash-grid levels L", 1, 32},
    {"features_per_level", ParamType::integer, "2", "features per level F (1, 2, 4 or 8)", 1, 8},
    {"base_resolution", ParamType::integer, "16", "coarsest grid resolution N_min", 2, 4096},
    {"finest_resolution", ParamType::integer, "2048", "finest grid resolution N_max (sets the per-level scale)", 2, 1 << 20},
    {"hidden_width", ParamType::integer, "64", "neurons of the hidden layers (density and colour MLPs)", 8, 256},
    {"geo_features", ParamType::integer, "16", "density MLP outputs (log-density + geometric features)", 2, 64},
    {"color_hidden_layers", ParamType::integer, "2", "hidden layers of the colour MLP", 1, 8},
    {"grid_resolution", ParamType::integer, "128", "occupancy cells per axis and cascade (multiple of 8)", 8, 512},
    {"cascades", ParamType::integer, "1", "occupancy cascades (1 = the unit cube the hash encoding covers; 0 = enough for every camera, plus one)", 0, 8},
    {"aabb", ParamType::real_list, "[]", "scene box [xmin, ymin, zmin, xmax, ymax, zmax] in world metres (empty = from sparse points / cameras)"},
    {"bounds_margin", ParamType::real, "0.1", "margin added to the sparse-point box, fraction of its size per side", 0, 10},
    {"bounds_view_sphere", ParamType::boolean, "false",
     "inside-out captures (a room scanned from within): the box also holds a sphere around each camera of the first views' "
     "sparse-point distance (their 98 % quantile)"},
    {"fallback_margin", ParamType::real, "1.5", "metres around the camera centres when there are no sparse points", 0.01, 1e4},
    {"samples_per_step", ParamType::integer, "262144", "target samples per training step (rays adapt to it)", 256, 1 << 24},
    {"rays_per_step", ParamType::integer, "4096", "initial rays per training step", 1, 1 << 22},
    {"max_samples_per_ray", ParamType::integer, "1024", "march limit per ray", 1, 1 << 16},
    {"cone_angle", ParamType::real, "0.00390625", "step growth with distance (instant-ngp cone angle; 0 = constant steps)", 0, 1},
    {"learning_rate", ParamType::real, "0.01", "Adam learning rate", 1e-6, 1},
    {"lr_decay_start", ParamType::integer, "20000", "training step where the learning-rate decay begins", 0, 1e12},
    {"lr_decay_interval", ParamType::integer, "10000", "steps between learning-rate decays (0 = no decay)", 0, 1e12},
    {"lr_decay_factor", ParamType::real, "0.33", "learning-rate factor per decay", 1e-6, 1},
    {"l2_reg", ParamType::real, "1e-6", "L2 regularisation on the MLP weights (not the hash tables)", 0, 1},
    {"occupancy_interval", ParamType::integer, "16", "training steps between occupancy-grid updates", 1, 1e6},
    {"occupancy_warmup", ParamType::integer, "256", "steps during which occupancy updates sample every cell", 0, 1e9},
    {"occupancy_decay", ParamType::real, "0.95", "occupancy density decay per update", 0, 1},
    {"occupancy_samples", ParamType::real, "0.25",
     "after warm-up, each occupancy update samples this fraction of the cells uniformly and as many among the "
     "occupied ones (instant-ngp: 0.25)", 1e-6, 1},
    {"occupancy_threshold", ParamType::real, "0.01", "opacity per minimal step that marks a cell occupied", 1e-6, 1},
    {"adaptive_occupancy_threshold", ParamType::boolean, "true", "occupied above min(occupancy_threshold, mean grid density), as instant-ngp"},
    {"triangulation_weight", ParamType::real, "0.1", "sample weight w_i (Eq. 5) counted as a surface hit", 0, 1},
    {"triangulation_count", ParamType::integer, "64", "hits for a cell to enter the dense cloud (paper: 64)", 1, 1e9},
    {"triangulation_boost", ParamType::integer, "64", "counter added to cells holding a sparse point (0 = off)", 0, 1e9},
    {"export_samples_per_cell", ParamType::integer, "8", "jittered density samples per dense-cloud cell", 1, 1024},
    {"export_subdivisions", ParamType::integer, "4",
     "dense cloud: each surface cell split into S^3 sub-cells, a point per occupied sub-cell (1: one per cell)", 1, 16},
    {"background", ParamType::real_list, "[0, 0, 0]", "background colour RGB in [0, 1] (NeRF-synthetic: [1, 1, 1])"},
    {"depth_weight", ParamType::real, "0", "depth supervision weight (0 = colour only, as the paper)", 0, 1e6},
    {"distortion_weight", ParamType::real, "0",
     "weight of mip-NeRF 360's distortion loss (Eq. 15) on the training rays' weights, distances in field units "
     "(0 = off); concentrates each ray's weight at one surface", 0, 1e3},
    {"opacity_prior_weight", ParamType::real, "0",
     "weight of the opacity prior on the training rays (mean over rays of opacity_prior of the ray's opacity; 0 = off)",
     0, 1e6},
    {"opacity_prior", ParamType::string, "entropy",
     "entropy: binary entropy of the ray's opacity (each ray passes or stops); log: -ln(opacity) (every ray stops)", 1, 0,
     "entropy|log"},
    {"opacity_prior_start_step", ParamType::integer, "0", "training step from which the opacity prior acts", 0, 1e12},
    {"near_gradient_scale_m", ParamType::real, "0",
     "> 0: near-camera gradient scaling (Philip & Deschaintre 2023): each training sample's dL/dsigma and dL/dcolour "
     "times min(1, (t / this)^2), t its distance in metres from the ray's camera (0 = off)", 0, 1e4},
    {"distortion_normalization", ParamType::real, "0",
     "> 0: the distortion loss divided by (ray opacity + this)^2, so a ray lowers it only by concentrating its weight, "
     "not by turning transparent (0 = Eq. 15 as is)", 0, 10},
    {"occupancy_late_threshold", ParamType::real, "0",
     "> 0: from occupancy_late_step on, cells are occupied only above max(adaptive threshold, this opacity per minimal "
     "step), not capped by the mean density (0 = off)", 0, 1},
    {"occupancy_late_step", ParamType::integer, "0", "training step from which occupancy_late_threshold applies", 0, 1e12},
    {"loss", ParamType::string, "l2", "colour loss", 1, 0, "l2|huber"},
    {"huber_delta", ParamType::real, "0.1", "Huber loss transition", 1e-6, 10},
    {"recent_keyframes", ParamType::integer, "4", "newest keyframes whose rays are weighted up", 0, 1e6},
    {"recent_fraction", ParamType::real, "0.25", "share of training rays from the newest keyframes", 0, 0.95},
    {"seed", ParamType::integer, "0", "random seed (0 = the host's per-plugin seed)", 0, 9.2e18},
    {"render_chunk", ParamType::integer, "16384", "rays per render chunk", 1, 1 << 22},
    {"render_in_rounds", ParamType::boolean, "true",
     "render with the backend's render_rays (rounds with early ray termination; same image); false or a "
     "backend without it: march all samples, then field, then composite"},
    {"render_min_opacity", ParamType::real, "0.5", "rendered depth only where the opacity reaches this", 0, 1},
    {"depth_readout", ParamType::string, "median", "rendered depth: median (opacity 1/2 crossing) or mean (sum w t / sum w)", 1, 0,
     "median|mean"},
    {"depth_early_stop", ParamType::boolean, "true",
     "median depth in rounds: a ray's density pass stops once its opacity reaches max(0.5, render_min_opacity) "
     "(same depth, opacity saturates there); false = every ray to T < 1e-4 (exact opacity)"},
    {"carve_free_space", ParamType::boolean, "false",
     "keep the sight lines keyframe -> observed sparse point out of the occupancy grid (free space)"},
    {"carve_margin", ParamType::real, "0.1", "carving stops this many metres before the observed point", 0, 10},
    {"carve_keep_cells", ParamType::integer, "1", "occupancy cells around a sparse point's cell that are never carved", 0, 8},
    {"clip_to_content", ParamType::boolean, "false",
     "occupancy cells outside the content box (the aabb, else the box of all sparse points so far and the cameras, "
     "grown by clip_margin) are never occupied: rays stop sampling where the scene's points end"},
    {"clip_margin", ParamType::real, "0.3", "metres added to each side of the content box for clip_to_content", 0, 1e4},
    {"step_helpers_on_backend", ParamType::boolean, "true",
     "run the occupancy threshold, the keyframe exposure and near-camera gradient scaling on the compute backend "
     "(SDK 1.5); false runs them on the host after a download, as for an older backend (for comparisons)"},
    {"clip_quantile", ParamType::real, "0.005",
     "fraction of the sparse points per axis and side left outside the clip box (stray triangulations)", 0, 0.25},
    {"color_intrinsics", ParamType::real_list, "[]",
     "colour camera [fx, fy, cx, cy, width, height] when the colour images are not registered to the dataset camera "
     "(7-Scenes: the given camera is the depth sensor's); empty = the keyframe camera"},
    {"save_optimizer", ParamType::boolean, "true", "store the Adam moments in snapshots (resumable training)"},
    {"save_mesh", ParamType::boolean, "true",
     "save() also writes mesh.ply: the density's iso-surface by marching tetrahedra, vertex colours from the colour net"},
    {"mesh_resolution", ParamType::integer, "0",
     "mesh lattice steps across the field cube, a multiple of grid_resolution (0 = 2 x grid_resolution)", 0, 4096},
    {"mesh_threshold", ParamType::real, "0.015",
     "mesh iso-surface: density as opacity per minimal step (sigma = this / min_step, as occupancy_threshold)", 1e-6, 1e6},
    {"mesh_cloud_subcells", ParamType::real, "2",
     "keep the mesh's triangles within this many sub-cells (cell / export_subdivisions) of the dense cloud's points "
     "(0 = keep all)", 0, 1e6},
    {"pose_refinement", ParamType::boolean, "false",
     "photometric pose refinement: keyframe poses also optimised by the NeRF colour loss (paper ablation L_rpj + "
     "L_pht; off = poses from the front end / bundle adjustment only, as the paper)"},
    {"pose_refinement_rotation_lr", ParamType::real, "0.001", "pose refinement Adam step on rotations (radians)", 0, 1},
    {"pose_refinement_translation_lr", ParamType::real, "0.001", "pose refinement Adam step on translations (metres)", 0, 10},
    {"pose_refinement_start_step", ParamType::integer, "200", "training steps of the field alone before poses move", 0, 1e12},
    {"pose_refinement_fixed_keyframes", ParamType::integer, "1", "first keyframes whose poses stay (at least 1: the gauge, as bundle adjustment)", 0, 1e9},
    {"pose_refinement_prior_translation", ParamType::real, "0",
     "pose refinement prior towards the front end's pose: 1/2 w |tau|^2 per training ray of the keyframe (MSE per m^2; 0 = off)",
     0, 1e12},
    {"pose_refinement_prior_rotation", ParamType::real, "0",
     "the same on the rotation correction: 1/2 w |phi|^2 per training ray (MSE per rad^2; 0 = off)", 0, 1e12},
    {"color_extrinsic_refinement", ParamType::boolean, "false",
     "learn one colour-camera extrinsic T_depth_color for all keyframes from the colour loss (keyframe poses are the "
     "depth camera's, as 7-Scenes' ground truth); training rays and colour renders start at T_world_cam * "
     "T_depth_color, depth renders at T_world_cam"},
    {"color_extrinsic_rotation_lr", ParamType::real, "0.0001", "colour extrinsic Adam step on its rotation (radians)", 0, 1},
    {"color_extrinsic_translation_lr", ParamType::real, "0.0001", "colour extrinsic Adam step on its translation (metres)",
     0, 10},
    {"color_extrinsic_start_step", ParamType::integer, "200", "training steps of the field alone before the extrinsic moves",
     0, 1e12},
    {"keyframe_exposure", ParamType::boolean, "false",
     "learn a colour correction C' = exp(s_k) C + b_k per keyframe (auto exposure / white balance) applied to its "
     "training rays before the colour loss; renders use the identity (the field's neutral colour), renders at a "
     "time (evaluation) that moment's correction (keyframe_exposure_render_at_time)"},
    {"keyframe_exposure_render_at_time", ParamType::boolean, "true",
     "renders at a time (the evaluation's frames, orbeez render) apply the correction interpolated in time between "
     "the keyframes before and after it; false: every render at the identity"},
    {"keyframe_exposure_lr", ParamType::real, "0.001", "exposure correction Adam step on log-gains and biases", 0, 1},
    {"keyframe_exposure_start_step", ParamType::integer, "100", "training steps of the field alone before the corrections move",
     0, 1e12},
    {"keyframe_exposure_fixed_keyframes", ParamType::integer, "1",
     "first keyframes that keep the identity (at least 1: the gauge, else the field's colours drift)", 0, 1e9},
    {"keyframe_exposure_mean_gauge", ParamType::boolean, "false",
     "gauge of the corrections: zero mean over the keyframes (the field shows the average exposure) instead of the "
     "first keyframes fixed at the identity"},
    {"keyframe_exposure_bias", ParamType::boolean, "true", "learn the biases b_k too (false: gains only)"},
    {"keyframe_exposure_prior", ParamType::real, "0",
     "prior towards the identity: 1/2 w (|s_k|^2 + |b_k|^2) per training ray of the keyframe (0 = off)", 0, 1e12},
    {"save_keyframe_images", ParamType::boolean, "true",
     "store the keyframes' pixels in snapshots (a loaded map resumes training; depth only with depth_weight > 0)"},
};

}  // namespace

ORBEEZ_PLUGIN(map, NerfMap, "nerf_map", "0.1.0",
              "online hash-grid NeRF (instant-ngp) with occupancy grid and ray-casting triangulation", kParams)
