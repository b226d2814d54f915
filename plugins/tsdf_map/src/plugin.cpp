// tsdf_map: an OpenVDB TSDF (or log-odds density) map. Integrates each keyframe's depth - sensor
// depth, or in monocular runs depth rendered by another map named in `depth_from_map` - follows
// pose corrections by de-integrating at the old pose and re-integrating at the new one, renders
// any view by ray casting the zero crossing, and saves tsdf.vdb (grids tsdf/weight/color) plus a
// coloured mesh.ply.
#include <chrono>
#include <cmath>
#include <unordered_map>

#include "orbeez/sdk/orbeez_sdk.h"
#include "tsdf_volume.h"

namespace {
using namespace orbeez::sdk;
using orbeez::tsdf::IntegrateStats;
using orbeez::tsdf::Mode;
using orbeez::tsdf::TsdfVolume;
using orbeez::tsdf::VolumeOptions;

struct Record {
  KeyframePtr keyframe;  // null once dropped (keep_keyframes: false) after integration
  DepthImage rendered;   // depth rendered by depth_from_map (monocular), else empty
  SE3 target_pose;       // latest pose (publication or correction)
  SE3 integrated_pose;   // pose the volume holds this keyframe at
  bool integrated = false;
  bool queued = false;  // waiting in pending_ or reintegrate_
};

bool same_pose(const SE3& a, const SE3& b) {
  return (a.translation() - b.translation()).norm() < 1e-9 &&
         a.rotation().angularDistance(b.rotation()) < 1e-9;
}

class TsdfMap : public Map {
 public:
  Status configure(const ParamSet& params, HostContext& host) override {
    host_ = &host;
    VolumeOptions o;
    const std::string& mode = params.get_string("mode");
    if (mode != "tsdf" && mode != "density") {
      return Status::invalid_argument("tsdf_map: parameter 'mode' must be tsdf or density (got '" + mode +
                                      "')");
    }
    o.mode = mode == "tsdf" ? Mode::tsdf : Mode::density;
    o.voxel_size = params.get_real("voxel_size");
    const double trunc = params.get_real("truncation");
    o.truncation = trunc > 0 ? trunc : 4.0 * o.voxel_size;
    if (o.truncation < o.voxel_size) {
      return Status::invalid_argument("tsdf_map: parameter 'truncation' (" + std::to_string(o.truncation) +
                                      " m) must be at least one voxel (" + std::to_string(o.voxel_size) +
                                      " m); set maps[i].params.truncation, or 0 for 4 voxels");
    }
    o.min_depth = params.get_real("min_depth");
    o.max_depth = params.get_real("max_depth");
    if (!(o.min_depth < o.max_depth)) {
      return Status::invalid_argument("tsdf_map: 'min_depth' must be below 'max_depth' (got " +
                                      std::to_string(o.min_depth) + " and " + std::to_string(o.max_depth) +
                                      ")");
    }
    o.weight_reference_depth = params.get_real("weight_reference_depth");
    o.weight_exponent = params.get_real("weight_exponent");
    o.behind_weight = params.get_real("behind_weight");
    o.edge_jump_ratio = params.get_real("edge_jump_ratio");
    o.render_step_fraction = params.get_real("render_step_fraction");
    o.min_weight = params.get_real("min_weight");
    o.block_pixel_stride = static_cast<int>(params.get_int("block_pixel_stride"));
    o.log_odds_hit = params.get_real("log_odds_hit");
    o.log_odds_miss = params.get_real("log_odds_miss");
    o.log_odds_min = params.get_real("log_odds_min");
    o.log_odds_max = params.get_real("log_odds_max");
    if (!(o.log_odds_min < 0 && o.log_odds_max > 0)) {
      return Status::invalid_argument("tsdf_map: need log_odds_min < 0 < log_odds_max");
    }
    const int threads = static_cast<int>(params.get_int("threads"));
    o.threads = threads > 0 ? std::min(threads, host.thread_budget()) : host.thread_budget();
    depth_from_map_ = params.get_string("depth_from_map");
    keep_keyframes_ = params.get_bool("keep_keyframes");
    save_mesh_ = params.get_bool("save_mesh");
    volume_ = std::make_unique<TsdfVolume>(o);
    return Status::ok();
  }

  Status stop() override {
    pending_.clear();
    reintegrate_.clear();
    return Status::ok();
  }

  Status add_keyframe(const KeyframePtr& keyframe) override {
    if (!volume_) return Status::failed_precondition("tsdf_map: add_keyframe before configure");
    if (keyframe->depth.empty() && depth_from_map_.empty()) {
      if (!warned_no_depth_) {
        ORBEEZ_LOG(*host_, warn,
                   "keyframes carry no depth and no 'depth_from_map' is set; tsdf_map stays empty "
                   "(set maps[i].params.depth_from_map to a map's name to mesh its renders)");
      }
      warned_no_depth_ = true;
      return Status::ok();
    }
    Record& r = records_[keyframe->id];
    r.keyframe = keyframe;
    r.target_pose = keyframe->T_world_cam;
    r.queued = true;
    pending_.push_back(keyframe->id);
    return Status::ok();
  }

  Status apply_corrections(const std::vector<PoseCorrection>& corrections) override {
    for (const auto& c : corrections) {
      auto it = records_.find(c.keyframe_id);
      if (it == records_.end()) continue;
      Record& r = it->second;
      r.target_pose = c.T_world_cam;
      if (!r.integrated || r.queued || same_pose(r.integrated_pose, r.target_pose)) continue;
      if (!r.keyframe) {
        if (!warned_dropped_) {
          ORBEEZ_LOG(*host_, warn,
                     "pose corrections ignored: keep_keyframes is false, so integrated keyframes "
                     "cannot be moved");
        }
        warned_dropped_ = true;
        continue;
      }
      r.queued = true;
      reintegrate_.push_back(c.keyframe_id);
    }
    return Status::ok();
  }

  // One work unit integrates one new keyframe or moves one corrected keyframe.
  Status step(const StepBudget& budget, StepResult& result) override {
    result = StepResult{};
    if (!volume_) return Status::failed_precondition("tsdf_map: step before configure");
    const auto t0 = std::chrono::steady_clock::now();
    const std::uint64_t limit = budget.iterations ? budget.iterations : ~0ull;
    auto out_of_time = [&] {
      return budget.seconds > 0 &&
             std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() >= budget.seconds;
    };
    while (result.iterations < limit && !out_of_time() && !host_->stop_requested()) {
      bool did = false;
      ORBEEZ_RETURN_IF_ERROR(do_next_work(did));
      if (!did) break;
      ++result.iterations;
    }
    iterations_ += result.iterations;
    result.loss = std::nan("");
    result.idle = pending_.empty() && reintegrate_.empty();
    return Status::ok();
  }

  // Renders, exports and snapshots show every keyframe and correction received so far: step()
  // spreads that work over its budget (new keyframes first), and a sequential run that ends with
  // loop closing's corrections still queued was evaluated on a volume half at the old poses (the
  // demo's room: Depth L1 10.0 cm instead of 0.94 cm; RenderIncludesQueuedCorrections).
  Status render(const RenderRequest& request, RenderResult& result) override {
    if (!volume_) return Status::failed_precondition("tsdf_map: render before configure");
    ORBEEZ_RETURN_IF_ERROR(catch_up());
    return volume_->render(request, result);
  }

  Status export_points(PointCloud& cloud) override {
    if (!volume_) return Status::failed_precondition("tsdf_map: export_points before configure");
    ORBEEZ_RETURN_IF_ERROR(catch_up());
    volume_->surface_points(cloud);
    return Status::ok();
  }

  Status save(const std::string& dir) override {
    if (!volume_) return Status::failed_precondition("tsdf_map: save before configure");
    ORBEEZ_RETURN_IF_ERROR(catch_up());
    ORBEEZ_RETURN_IF_ERROR(volume_->save_vdb(dir + "/tsdf.vdb"));
    if (save_mesh_) {
      const auto t0 = std::chrono::steady_clock::now();
      const orbeez::tsdf::Mesh mesh = volume_->extract_mesh();
      mesh_ms_ = 1000.0 * std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      mesh_vertices_ = mesh.vertices.size();
      ORBEEZ_RETURN_IF_ERROR(orbeez::sdk::write_mesh_ply(dir + "/mesh.ply", mesh, orbeez::tsdf::kMeshComment));
      ORBEEZ_LOG(*host_, info,
                 "mesh.ply: " << mesh.vertices.size() << " vertices, " << mesh.triangles.size()
                              << " triangles in " << mesh_ms_ << " ms");
    }
    return Status::ok();
  }

  // Reads tsdf.vdb back. Loaded voxels have no keyframes behind them, so corrections cannot move
  // them; new keyframes integrate on top.
  Status load(const std::string& dir) override {
    if (!volume_) return Status::failed_precondition("tsdf_map: load before configure");
    ORBEEZ_RETURN_IF_ERROR(volume_->load_vdb(dir + "/tsdf.vdb"));
    records_.clear();
    pending_.clear();
    reintegrate_.clear();
    return Status::ok();
  }

  Status stats(MapStats& stats) const override {
    stats.iterations = iterations_;
    stats.loss = std::nan("");
    if (!volume_) return Status::ok();
    std::uint64_t held = 0, image_bytes = 0;
    for (const auto& [id, r] : records_) {
      if (!r.keyframe) continue;
      ++held;
      image_bytes += r.rendered.size() * sizeof(float);
    }
    stats.keyframes = held;
    // Keyframe images are shared with the host; only our own depth renders are counted.
    stats.memory_bytes = volume_->memory_bytes() + image_bytes;
    stats.extra = {{"active_voxels", static_cast<double>(volume_->active_voxels())},
                   {"integrated_keyframes", static_cast<double>(integrated_)},
                   {"reintegrated_keyframes", static_cast<double>(reintegrated_)},
                   {"skipped_keyframes", static_cast<double>(skipped_)},
                   {"integrate_ms_mean", integrated_ ? integrate_ms_ / integrated_ : 0.0},
                   {"mesh_ms", mesh_ms_},
                   {"mesh_vertices", static_cast<double>(mesh_vertices_)}};
    return Status::ok();
  }

 private:
  // Depth for a record: the keyframe's own, or (monocular) a render of another map at the
  // keyframe's pose, kept so the keyframe can be removed again exactly.
  Status depth_of(Record& r, DepthView& depth) {
    if (!r.keyframe->depth.empty()) {
      depth = r.keyframe->depth.view();
      return Status::ok();
    }
    if (r.rendered.empty()) {
      RenderRequest request;
      request.camera = r.keyframe->camera;
      request.T_world_cam = r.target_pose;
      request.want_color = false;
      request.want_depth = true;
      RenderResult rendered;
      const Status s = host_->render_map(depth_from_map_, request, rendered);
      if (s.code() == StatusCode::not_found) {
        return Status::invalid_argument("tsdf_map: depth_from_map names '" + depth_from_map_ +
                                        "', which is not a map of this run; " + s.message());
      }
      ORBEEZ_RETURN_IF_ERROR(s);
      r.rendered = std::move(rendered.depth);
    }
    depth = r.rendered.view();
    return Status::ok();
  }

  Status integrate_at(Record& r, const SE3& pose, float sign, bool& integrated_any) {
    integrated_any = false;
    DepthView depth;
    ORBEEZ_RETURN_IF_ERROR(depth_of(r, depth));
    ColorView color = r.keyframe->color.view();
    if (!color.empty() && (color.width != depth.width || color.height != depth.height)) color = ColorView{};
    IntegrateStats st;
    const auto t0 = std::chrono::steady_clock::now();
    const Status s = volume_->integrate(depth, color, r.keyframe->camera, pose, sign, &st);
    if (!s.is_ok()) {
      if (s.code() != StatusCode::invalid_argument) return s;
      if (!warned_bad_depth_) {
        ORBEEZ_LOG(*host_, warn,
                   "keyframe " << r.keyframe->id << " skipped: " << s.message()
                               << " (further bad keyframes are skipped silently)");
      }
      warned_bad_depth_ = true;
      return Status::ok();
    }
    if (sign > 0)
      integrate_ms_ += 1000.0 * std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (st.valid_pixels == 0) {
      if (!warned_out_of_range_) {
        const VolumeOptions& o = volume_->options();
        ORBEEZ_LOG(*host_, warn,
                   "keyframe " << r.keyframe->id << " has no depth inside [" << o.min_depth << ", "
                               << o.max_depth << "] m (wrong dataset.depth_scale?); nothing integrated"
                               << " (warned once)");
      }
      warned_out_of_range_ = true;
      return Status::ok();
    }
    integrated_any = true;
    return Status::ok();
  }

  Status integrate_new(Record& r, std::uint64_t id) {
    r.queued = false;
    bool any = false;
    ORBEEZ_RETURN_IF_ERROR(integrate_at(r, r.target_pose, 1.0f, any));
    if (any) {
      r.integrated = true;
      r.integrated_pose = r.target_pose;
      ++integrated_;
    } else {
      ++skipped_;
    }
    if (!any || !keep_keyframes_) {
      r.keyframe.reset();
      r.rendered = DepthImage();
    }
    if (!any) records_.erase(id);
    return Status::ok();
  }

  // One unit of queued work: a new keyframe first, else one move; `did` false when none is left.
  Status do_next_work(bool& did) {
    did = false;
    if (!pending_.empty()) {
      const std::uint64_t id = pending_.front();
      pending_.erase(pending_.begin());
      did = true;
      return integrate_new(records_.at(id), id);
    }
    if (!reintegrate_.empty()) {
      const std::uint64_t id = reintegrate_.front();
      reintegrate_.erase(reintegrate_.begin());
      did = true;
      return move_keyframe(records_.at(id));
    }
    return Status::ok();
  }

  // Does all queued work (what step() would, without its budget).
  Status catch_up() {
    for (bool did = true; did && !(host_ && host_->stop_requested());) {
      ORBEEZ_RETURN_IF_ERROR(do_next_work(did));
      if (did) ++iterations_;
    }
    return Status::ok();
  }

  Status move_keyframe(Record& r) {
    r.queued = false;
    if (same_pose(r.integrated_pose, r.target_pose)) return Status::ok();
    bool any = false;
    ORBEEZ_RETURN_IF_ERROR(integrate_at(r, r.integrated_pose, -1.0f, any));
    ORBEEZ_RETURN_IF_ERROR(integrate_at(r, r.target_pose, 1.0f, any));
    r.integrated_pose = r.target_pose;
    ++reintegrated_;
    return Status::ok();
  }

  HostContext* host_ = nullptr;
  std::unique_ptr<TsdfVolume> volume_;
  std::string depth_from_map_;
  bool keep_keyframes_ = true;
  bool save_mesh_ = true;
  bool warned_no_depth_ = false, warned_dropped_ = false, warned_bad_depth_ = false,
       warned_out_of_range_ = false;
  std::unordered_map<std::uint64_t, Record> records_;
  std::vector<std::uint64_t> pending_;
  std::vector<std::uint64_t> reintegrate_;
  std::uint64_t iterations_ = 0, integrated_ = 0, reintegrated_ = 0, skipped_ = 0;
  double integrate_ms_ = 0.0, mesh_ms_ = 0.0;
  std::uint64_t mesh_vertices_ = 0;
};

const ParamSpec kParams[] = {
    {"mode", ParamType::string, "tsdf",
     "tsdf: truncated signed distance surface; density: log-odds occupancy (free/occupied space)", 1, 0,
     "tsdf|density"},
    {"voxel_size", ParamType::real, "0.02", "voxel edge in metres", 1e-3, 1.0},
    {"truncation", ParamType::real, "0", "TSDF truncation distance in metres; 0 = 4 voxels", 0.0, 10.0},
    {"min_depth", ParamType::real, "0.1", "ignore depth nearer than this (metres)", 0.0, 100.0},
    {"max_depth", ParamType::real, "6", "ignore depth beyond this (metres); also the default render range",
     0.01, 1000.0},
    {"weight_reference_depth", ParamType::real, "1",
     "reference depth in metres of the per-pixel weight (see weight_exponent): far, noisier depth counts "
     "less",
     1e-3, 100.0},
    {"weight_exponent", ParamType::real, "1",
     "per-pixel weight is (weight_reference_depth / depth)^this; 0 = uniform (on 7-Scenes: 2 fattens "
     "silhouettes, 0 erodes them, 1 balances them and gives the lowest Depth L1)",
     0.0, 4.0},
    {"behind_weight", ParamType::real, "1",
     "weight fraction reached at -truncation behind the surface (linear falloff; 1 = none)", 0.0, 1.0},
    {"edge_jump_ratio", ParamType::real, "0",
     "skip pixels whose depth jumps by more than this fraction of it to a 4-neighbour (0 = off)", 0.0, 1.0},
    {"render_step_fraction", ParamType::real, "0.8",
     "ray casting steps by this fraction of the sampled distance (min half a voxel)", 0.05, 1.0},
    {"min_weight", ParamType::real, "0",
     "surfaces (render, mesh, points) only where the summed weight reaches this", 0.0, 1e9},
    {"block_pixel_stride", ParamType::integer, "2",
     "pixel stride when finding the 8^3 blocks a frame touches (1 = every pixel)", 1, 16},
    {"threads", ParamType::integer, "0", "integration/render/mesh threads; 0 = the host's thread budget", 0,
     256},
    {"depth_from_map", ParamType::string, "",
     "name of another map of the run whose rendered depth is fused when keyframes have none (monocular)"},
    {"keep_keyframes", ParamType::boolean, "true",
     "keep integrated keyframes so pose corrections can re-integrate them (false: less memory, no "
     "corrections)"},
    {"save_mesh", ParamType::boolean, "true", "save() also writes mesh.ply (marching cubes, vertex colours)"},
    {"log_odds_hit", ParamType::real, "0.85", "density mode: log-odds added where a ray ends", 0.0, 100.0},
    {"log_odds_miss", ParamType::real, "-0.4", "density mode: log-odds added where a ray passes", -100.0,
     0.0},
    {"log_odds_min", ParamType::real, "-2", "density mode: lower clamp of the log-odds when read", -1000.0,
     0.0},
    {"log_odds_max", ParamType::real, "3.5", "density mode: upper clamp of the log-odds when read", 0.0,
     1000.0},
};

}  // namespace

ORBEEZ_PLUGIN(
    map, TsdfMap, "tsdf_map", "0.1.0",
    "OpenVDB TSDF / log-odds density map: projective fusion, ray-cast rendering, mesh and .vdb export",
    kParams)
