// The online NeRF map (Orbeez-SLAM Sec. III-IV, instant-ngp's training loop) driven entirely
// through an sdk::ComputeBackend: keyframe packing, scene normalisation, the training step
// (ray sampling -> occupancy-grid marching -> field -> compositing -> loss -> backward ->
// Adam), occupancy updates, ray-casting triangulation, rendering, the dense cloud and snapshots.
// Host-side only: no kernel code lives here, so it runs unchanged on gpu_cpu or gpu_cuda.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include "color_extrinsic.h"
#include "depth_readout.h"
#include "field_space.h"
#include "keyframe_exposure.h"
#include "mesh.h"
#include "opacity_prior.h"
#include "orbeez/sdk/compute_backend.h"
#include "orbeez/sdk/map.h"
#include "pose_refinement.h"
#include "ray_frames.h"
#include "snapshot.h"

namespace orbeez::nerf {

struct NerfOptions {
  sdk::FieldConfig field;
  int grid_resolution = 128;  // occupancy cells per axis and cascade (multiple of 8)
  BoundsOptions bounds;
  std::uint32_t target_samples = 1u << 18;  // samples per training step (instant-ngp: 256Ki)
  std::uint32_t initial_rays = 4096;
  std::uint32_t min_rays = 64;
  std::uint32_t max_rays = 1u << 20;
  std::uint32_t max_samples_per_ray = 1024;
  float cone_angle = 1.0f / 256.0f;
  float learning_rate = 1e-2f;
  std::uint64_t lr_decay_start = 20000;  // steps; then x lr_decay_factor every lr_decay_interval
  std::uint64_t lr_decay_interval = 10000;
  double lr_decay_factor = 0.33;
  float l2 = 1e-6f;  // on MLP weights only
  std::uint32_t occupancy_interval = 16;
  std::uint32_t occupancy_warmup = 256;  // steps during which every cell is sampled uniformly
  double occupancy_samples = 0.25;  // after warm-up: fraction of the cells sampled uniformly (and as many occupied)
  float occupancy_decay = 0.95f;
  float occupancy_threshold = 0.01f;
  bool adaptive_occupancy_threshold = true;  // min(threshold, mean density) as instant-ngp
  // Late occupancy threshold (opacity per minimal step, as occupancy_threshold; 0 = off): from
  // training step occupancy_late_step on, a cell is occupied only above max(the threshold above,
  // occupancy_late_threshold / min_step), without the cap by the grid's mean density that keeps a
  // young field from emptying the grid. Cells whose density stayed low (fog in front of the
  // surfaces) leave the bitfield, so rays spend their samples on the surfaces (instant-ngp's grid,
  // Mueller et al. 2022, App. E.2, with its threshold raised late). Adaptive threshold only.
  // 7-Scenes, 2000 steps: 0.01 from step 1000 (the cap lifted only) Depth L1 0.163 -> 0.159 m,
  // -0.10 dB; 0.02 / 0.05 cull faint surfaces too (worse; nerf_map README).
  float occupancy_late_threshold = 0.0f;
  std::uint64_t occupancy_late_step = 0;
  float triangulation_weight = 0.1f;
  std::uint32_t triangulation_count = 64;
  std::uint32_t triangulation_boost = 64;
  std::uint32_t export_samples_per_cell = 8;
  // Dense-cloud points per surface cell: its S^3 sub-cells (S = export_subdivisions) each give the
  // density-weighted mean of their export_samples_per_cell jittered samples, where one exceeds the
  // occupancy threshold; S = 1: one point per cell.
  std::uint32_t export_subdivisions = 4;
  std::array<float, 3> background{{0, 0, 0}};
  float depth_weight = 0.0f;
  // mip-NeRF 360's distortion loss (Eq. 15, distortion_loss.h) on the training rays' weights,
  // times this weight, added to the colour loss; 0 = off (the step is then exactly as without it).
  float distortion_weight = 0.0f;
  // > 0: the distortion loss divided by (ray opacity + this)^2 (distortion_loss.h), so a ray lowers
  // it only by concentrating its weight, not by turning transparent; 0 = Eq. 15 as is.
  double distortion_normalization = 0.0;
  // Opacity prior on the training rays (opacity_prior.h): weight times the mean over rays of the
  // binary entropy of the ray's opacity, or of -ln(opacity); from opacity_prior_start_step on.
  // 0 = off (the step is then exactly as without it).
  float opacity_prior_weight = 0.0f;
  OpacityPrior opacity_prior = OpacityPrior::entropy;
  std::uint64_t opacity_prior_start_step = 0;
  // Near-camera gradient scaling (near_gradient_scale.h, Philip & Deschaintre 2023): each training
  // sample's dL/dsigma and dL/dcolour times min(1, (t / t0)^2), t its distance from the ray's
  // camera centre, t0 this many metres. 0 = off (the step is then exactly as without it).
  double near_gradient_scale_m = 0.0;
  sdk::LossConfig loss;
  std::uint32_t recent_keyframes = 4;
  double recent_fraction = 0.25;
  std::uint64_t seed = 0;
  std::uint32_t render_chunk = 1u << 14;
  bool render_in_rounds = true;  // backend render_rays when it has one (early ray termination)
  float render_min_opacity = 0.5f;
  // Rendered depth: median (where the accumulated opacity reaches 1/2; depth_readout.h) or the
  // opacity-normalised mean sum w_i t_i / sum w_i. The median needs the per-sample weights, so
  // depth comes from a density pass (march -> density-only field -> host compositing, no early
  // termination) and colour from its own render_rays pass.
  DepthReadout depth_readout = DepthReadout::median;
  // Median read-out with render_in_rounds: the density pass retires a ray once its opacity reaches
  // max(1/2, render_min_opacity), where its depth is decided (the same depth as a full pass); the
  // opacity image then saturates there. false: rays run to T < 1e-4 (exact opacity).
  bool depth_early_stop = true;
  // Intrinsics of the colour images when they differ from the keyframe camera's (the dataset's,
  // which on 7-Scenes is the depth sensor's: colour and depth are not registered there):
  // [fx, fy, cx, cy, width, height], pixels of a width x height image; empty = the keyframe
  // camera's. Training rays use them; renders give colour through them and depth / opacity
  // through the requested camera. The colour camera is taken at the same pose.
  std::vector<double> color_intrinsics;
  // Free-space carving: the sight line from a keyframe's centre to each point it observed (the
  // keyframe's observations) is empty up to carve_margin metres before the point; those cells
  // stay out of the occupancy bitfield. Uses the front end's sparse map only (no depth images).
  bool carve_free_space = false;
  double carve_margin = 0.1;
  std::uint32_t carve_keep_cells = 1;  // cells around a sparse point's cell that are never carved
  // Content clipping: occupancy cells whose centre lies outside the content box never enter the
  // bitfield, so rays stop sampling behind the walls / under the floor of a room the field cube
  // (a cube around the longest side) extends past. The box is the aabb parameter, else the
  // clip_quantile box of every sparse point so far plus the camera centres; grown by clip_margin
  // metres, recomputed at occupancy updates when points or keyframes arrived, and only ever grows.
  bool clip_to_content = false;
  // SDK 1.5's training-step helpers on the backend (occupancy_finalize, color_affine_*,
  // scale_near_gradients); false, or a backend that answers unimplemented: the host path.
  bool step_helpers_on_backend = true;
  double clip_margin = 0.3;
  double clip_quantile = 0.005;
  bool save_optimizer = true;
  // save() also writes mesh.ply (export_mesh): the density's iso-surface at
  // sigma = mesh_threshold / min_step (opacity per minimal step, as occupancy_threshold), on a
  // lattice of mesh_resolution steps across the field cube (a multiple of grid_resolution), inside
  // the ray-casting triangulation's surface cells grown by one, near the dense cloud
  // (mesh_cloud_subcells).
  bool save_mesh = true;
  int mesh_resolution = 256;  // the plugin's default 0 means 2 x grid_resolution
  // 0.015: the best F-score of the area-sampled geometry metrics on two maps (nerf_map README).
  float mesh_threshold = 0.015f;
  // Keeps the mesh's triangles within this many sub-cells (cell / export_subdivisions) of the
  // dense cloud's points (export_points): the iso-surface where the triangulation found surface
  // and its continuation across cell borders, without the fog in the grown ring. 0 = keep all.
  // 2 (2.3 cm in 7-Scenes): precision 86 -> 98 %, F-score 0.79 -> 0.81 (nerf_map README).
  double mesh_cloud_subcells = 2.0;
  bool save_keyframe_images = true;  // keyframe pixels in snapshots (a loaded map resumes training)
  PoseRefinementOptions pose_refinement;  // photometric pose refinement (off: poses from L_rpj only)
  // A shared colour-camera extrinsic T_depth_color learned from the photometric loss
  // (color_extrinsic.h): training rays and colour renders start at T_world_cam * T_depth_color,
  // depth renders at T_world_cam. Off: the colour camera is taken at the keyframe's pose.
  ColorExtrinsicOptions color_extrinsic;
  // Per-keyframe exposure / white balance (keyframe_exposure.h): each keyframe's training rays are
  // compared with its pixels after a learned C' = exp(s_k) C + b_k. Renders use the identity.
  KeyframeExposureOptions keyframe_exposure;
  // Renders at a time (Map::render_at_time) show that moment's exposure; false: always neutral.
  bool keyframe_exposure_render_at_time = true;
  std::string config_text;  // written into snapshots
};

class NerfEngine {
 public:
  // `backend` must outlive the engine.
  NerfEngine(const NerfOptions& options, sdk::ComputeBackend& backend, sdk::HostContext* host = nullptr);
  ~NerfEngine();
  NerfEngine(const NerfEngine&) = delete;
  NerfEngine& operator=(const NerfEngine&) = delete;

  sdk::Status add_keyframe(const sdk::KeyframePtr& keyframe);
  sdk::Status apply_corrections(const std::vector<sdk::PoseCorrection>& corrections);
  sdk::Status add_sparse_points(const std::vector<sdk::SparsePoint>& points);
  sdk::Status step(const sdk::StepBudget& budget, sdk::StepResult& result);
  sdk::Status render(const sdk::RenderRequest& request, sdk::RenderResult& result);
  // render(), then (keyframe_exposure with keyframe_exposure_render_at_time) the colour at the
  // exposure correction of `timestamp` (KeyframeExposure::at_time); depth and opacity unchanged.
  sdk::Status render_at_time(const sdk::RenderRequest& request, double timestamp, sdk::RenderResult& result);
  sdk::Status export_points(sdk::PointCloud& cloud) { return dense_points(cloud, true); }
  // The field's surface as a mesh (mesh.h), world frame, coloured by the colour net seen along
  // each vertex's inward normal (a camera facing the surface). Empty before the first step.
  sdk::Status export_mesh(sdk::TriangleMesh& mesh, IsoSurfaceStats* stats = nullptr);
  sdk::Status save(const std::string& dir);
  sdk::Status load(const std::string& dir);
  sdk::Status stats(sdk::MapStats& stats) const;
  // Diagnostics (bench/nerf_depth_probe): the samples of every pixel's ray of a render request,
  // in marching order: t and dt in metres along the unit ray, the weights w_i (Eq. 5), and the
  // opacity sum w_i; from the density pass of a median-depth render.
  struct RayProbe {
    std::vector<float> t, dt, w;
    float opacity = 0.0f;
  };
  sdk::Status probe_rays(const sdk::RenderRequest& request, std::vector<RayProbe>& rays);
  // Frees every backend buffer (also done by the destructor).
  void release_all();

  // Introspection for tests.
  bool initialized() const { return initialized_; }
  const WorldToField& world_to_field() const { return world_to_field_; }
  BoundsSource bounds_source() const { return bounds_source_; }
  std::uint64_t training_steps() const { return steps_; }
  // How many times dense_points evaluated the field (export_points and save's mesh share a pass
  // when nothing changed in between).
  std::uint64_t dense_cloud_passes() const { return dense_cloud_passes_; }
  std::uint32_t rays_per_step() const { return static_cast<std::uint32_t>(rays_per_step_); }
  double last_samples_per_step() const { return last_samples_; }
  // RayFrames currently in the training buffer (as uploaded), in buffer order.
  const std::vector<sdk::RayFrame>& training_frames() const { return uploaded_frames_; }
  sdk::Status download_counters(std::vector<std::uint32_t>& counters);
  sdk::Status download_grid(std::vector<float>& density, std::vector<std::uint8_t>& bitfield);
  sdk::OccupancyGrid grid() const { return grid_; }
  // Fixes the field's frame now (normally done by the first training step).
  sdk::Status initialize();
  // Photometric pose refinement (pose_refinement.cpp): the keyframe poses the map trains on, as
  // absolute T_world_cam per keyframe id (only keyframes whose pose the refinement changed).
  std::vector<sdk::PoseCorrection> refined_poses() const;
  const PoseRefiner& pose_refiner() const { return refiner_; }
  // Test hook: sets the correction of a keyframe (by id) as if refinement had produced it.
  sdk::Status set_pose_delta(std::uint64_t keyframe_id, const Eigen::Vector3d& tau, const Eigen::Vector3d& phi);
  // The learned colour-camera extrinsic (color_extrinsic.h) and a test hook that sets it.
  const ColorExtrinsic& color_extrinsic() const { return extrinsic_; }
  void set_color_extrinsic(const Eigen::Vector3d& tau, const Eigen::Vector3d& phi);
  // The learned per-keyframe colour corrections (keyframe_exposure.h), by record (arrival order).
  const KeyframeExposure& keyframe_exposure() const { return exposure_; }

 private:
  // export_points' cloud; without colours (the mesh's culling) it skips the colour net.
  // `field_positions` (optional) receives the same points in the field frame. The last cloud is
  // kept (DenseCloudCache) and handed out again while nothing it depends on changed.
  sdk::Status dense_points(sdk::PointCloud& cloud, bool colors, std::vector<Eigen::Vector3f>* field_positions = nullptr);
  // Every input, step, load or test hook that can change what dense_points returns (the field,
  // the occupancy grid and counters, the field frame, the keyframe poses that pick the colours'
  // view directions) bumps this; the cache below is valid only for the generation it was made at.
  void invalidate_dense_cloud() { ++generation_; }
  struct DenseCloudCache {
    bool valid = false;
    bool colors = false;
    std::uint64_t generation = 0;
    sdk::PointCloud cloud;                       // world frame
    std::vector<Eigen::Vector3f> field_positions;  // the same points in the field frame
  };
  std::uint64_t generation_ = 0;
  DenseCloudCache dense_cache_;
  std::uint64_t dense_cloud_passes_ = 0;  // field passes dense_points made (the cache's test)
  struct Record {
    std::uint64_t id = 0;
    sdk::KeyframePtr keyframe;  // null for keyframes restored from a snapshot without pixels
    sdk::SE3 T_world_cam;
    sdk::Camera camera;
    double timestamp = std::numeric_limits<double>::quiet_NaN();  // seconds; NaN: unknown (old snapshot)
    std::uint64_t pixel_offset = kNoDepth;  // kNoDepth until uploaded
    std::uint64_t depth_offset = kNoDepth;
  };

  struct Buffer {
    sdk::BufferHandle handle;
    std::size_t bytes = 0;
  };

  sdk::Status ensure(Buffer& buffer, std::size_t bytes);
  // The field at n host positions (field frame, 3n floats) through the scratch buffers
  // occ_positions_ / sample_directions_ / occ_density_ / sample_rgb_: sigma (n floats) and, with
  // directions, rgb (3n floats) back on the host; either output may be null (not downloaded).
  // Without directions the query is density-only and rgb must be null.
  sdk::Status query_field_on_host(const float* positions, const float* directions, std::size_t n, float* sigma,
                                  float* rgb);
  void free_buffer(Buffer& buffer);
  sdk::Status upload_images();
  sdk::Status upload_frames();
  sdk::Status seed_sparse_points();
  sdk::Status carve_free_space();
  // The cells that must stay out of the occupancy bitfield, as a bitfield in grid bit order
  // (cells / 8 bytes): carved free and holding no sparse point, or outside the clip box. `any`
  // says whether one is set. The one definition behind the backend's keep_empty mask and the
  // host path's masking.
  std::vector<std::uint8_t> empty_cell_bits(bool& any) const;
  // clip_to_content: recomputes the clip box and the per-cell mask when points or keyframes
  // arrived since the last call (returns whether it changed).
  bool update_clip_mask();
  sdk::Status train_step(double& loss);
  // Adds the distortion loss's and / or the opacity prior's density gradients to d_density_, then
  // (near_scale: the host path of scale_near_gradients) scales d_density_ and d_rgb_ per sample by
  // near_gradient_scale_m (one host round trip; returns the sum of their losses).
  sdk::Status add_host_density_gradients(std::uint32_t rays, std::uint32_t sample_count,
                                         const sdk::CompositeConfig& composite, bool distortion, bool opacity_prior,
                                         bool near_scale, double& loss);
  // keyframe_exposure: replaces the colour loss of C with that of C' = g C + b per keyframe (on the
  // backend, or a host round trip of the rays' colours and colour gradients for a pre-1.5 one);
  // d_ray_rgb_ then holds dL/dC.
  sdk::Status exposure_color_loss(std::uint32_t rays, double& loss);
  sdk::Status update_occupancy();
  // Masks (carved, clipped) and counts the bitfield; with `adaptive` first rebuilds it with
  // instant-ngp's threshold min(0.01 opacity per minimal step, mean density), floored by the late
  // threshold. On the backend (occupancy_finalize) or, for a pre-1.5 backend, on the host.
  sdk::Status finalize_occupancy(bool adaptive);
  sdk::Status finalize_occupancy_on_host(const sdk::OccupancyFinalizeConfig& config,
                                         sdk::OccupancyFinalizeResult& result);
  // Uploads the finalize masks when carving, seeding or clipping changed them.
  sdk::Status sync_empty_masks();
  // keyframe_exposure on the device: dL/d(s, b) sums of color_affine_backward -> the keyframes.
  sdk::Status collect_exposure_gradients();
  float learning_rate_at(std::uint64_t step) const;
  float occupancy_sigma_threshold() const;
  std::vector<Eigen::Vector3d> camera_centres() const;
  sdk::MarchConfig march_config(bool training) const;
  // Pose refinement (pose_refinement.cpp): the backward pass with input gradients, chained to
  // the rays and into the keyframes' corrections and / or the colour extrinsic (one Adam step
  // each); replaces field_backward.
  sdk::Status refine_poses_backward(const sdk::SampleBatch& samples, std::uint32_t rays, const sdk::FieldQuery& query);
  void release_pose_refinement();
  // With pose refinement on, save() also writes `refined_keyframes.txt` (TUM: timestamp tx ty tz
  // qx qy qz qw, world frame, every keyframe as trained on) into the map's folder.
  sdk::Status write_refined_poses(const std::string& dir) const;
  void append_pose_refinement_stats(sdk::MapStats& stats) const;
  // One chunk of render rays (already in ray_origins_/ray_directions_) into ray_rgb_/ray_depth_/
  // ray_opacity_: the backend's render_rays, or march -> field -> composite. `n` may be lowered
  // (halved chunk) when the reference path's sample buffer overflows; rendered says whether
  // anything was written.
  sdk::Status render_batch(const sdk::MarchConfig& march, const sdk::CompositeConfig& composite, std::uint32_t& n,
                           bool& rendered);
  // The colour camera of a keyframe / render camera (color_intrinsics scaled to its size).
  sdk::Camera color_camera(const sdk::Camera& camera) const;
  // One render_batch pass through `camera` at `T_world_cam` of the colour (want_color) and/or
  // depth and opacity (want_depth; a colour-only pass also writes the opacity when the request
  // wants no depth).
  sdk::Status render_pass(const sdk::RenderRequest& request, const sdk::Camera& camera, const sdk::SE3& T_world_cam,
                          bool want_color, bool want_depth, sdk::RenderResult& result);
  // Sizes the sample buffers (positions, directions, t, dt, ray ranges, density; rgb and weights
  // when with_rgb) for `capacity` samples and marches the n rays of ray_origins_/ray_directions_
  // into them. When the march fills the buffer and n > 1, n is halved and retry set: the caller
  // regenerates its rays for the shorter batch (nothing is cut off silently).
  sdk::Status march_into_buffers(const sdk::MarchConfig& march, std::uint32_t& n, std::uint32_t capacity,
                                 bool with_rgb, sdk::SampleBatch& samples, sdk::MarchResult& marched, bool& retry);
  // Density pass over pixels first .. first+n-1 of `frame`: march, density-only field, host
  // compositing, in rounds with early ray termination when render_in_rounds (nerf_engine.cpp);
  // per ray its samples in marching order (ranges: first, count), t, dt in field units, weights.
  struct DensityBatch {
    std::vector<std::uint32_t> ranges;
    std::vector<float> t, dt, w, opacity;
  };
  sdk::Status density_batch(const sdk::RayFrame& frame, std::size_t first, std::uint32_t n, float stop_opacity,
                            DensityBatch& out);
  // Depth and opacity of a request through its camera by density passes (median or mean).
  sdk::Status depth_pass(const sdk::RenderRequest& request, sdk::RenderResult& result);
  // The median read-out by the backend's render_rays_readout (SDK 1.6; used while
  // render_min_opacity >= 1/2): one pass through `camera` at `T_world_cam` gives the opacity, the
  // depth (the crossing of 1/2) and, with want_color, the colour; without colour it runs
  // density-only and stops each ray at render_min_opacity (depth_early_stop).
  // supported: false when the backend lacks the method (nothing written then).
  sdk::Status readout_pass(const sdk::RenderRequest& request, const sdk::Camera& camera, const sdk::SE3& T_world_cam,
                           bool want_color, sdk::RenderResult& result, bool& supported);

  NerfOptions options_;
  sdk::ComputeBackend& backend_;
  sdk::HostContext* host_;
  sdk::FieldLayout layout_;

  std::vector<Record> records_;
  std::unordered_map<std::uint64_t, std::size_t> record_index_;
  std::unordered_map<std::uint64_t, Eigen::Vector3d> sparse_points_;
  std::vector<Eigen::Vector3d> pending_seeds_;  // new landmarks not yet in the grid/counters
  // Free-space carving: sight lines (camera centre, point; world) not yet carved, and per cell of
  // the grid: carved free / holds a sparse point (never carved). Empty while carving is off.
  std::vector<std::pair<Eigen::Vector3d, Eigen::Vector3d>> pending_carves_;
  std::vector<std::uint8_t> free_cells_, point_cells_;
  // clip_to_content: the clip box (world), per cell 1 = outside it; empty while clipping is off.
  Aabb clip_box_;
  bool clip_box_valid_ = false, clip_inputs_changed_ = true;
  std::vector<std::uint8_t> outside_cells_;
  std::size_t outside_count_ = 0;

  bool initialized_ = false;
  WorldToField world_to_field_;
  BoundsSource bounds_source_ = BoundsSource::camera_centres;
  sdk::OccupancyGrid grid_;
  sdk::WorkspaceHandle workspace_;

  Buffer params_, gradients_, adam_m_, adam_v_, counters_;
  Buffer images_, frames_;
  std::size_t images_used_ = 0;
  bool images_dirty_ = false, frames_dirty_ = false;
  std::vector<sdk::RayFrame> uploaded_frames_;
  std::uint32_t trainable_frames_ = 0;
  bool have_depth_targets_ = false;

  // Per-step buffers (training and rendering share them).
  Buffer ray_origins_, ray_directions_, target_rgba_, target_depth_, ray_frame_index_;
  Buffer sample_positions_, sample_directions_, sample_t_, sample_dt_, ray_ranges_;
  Buffer sample_density_, sample_rgb_, weights_;
  Buffer ray_rgb_, ray_depth_, ray_opacity_, d_ray_rgb_, d_ray_depth_, d_density_, d_rgb_;
  Buffer occ_positions_, occ_cells_, occ_density_;

  std::uint64_t steps_ = 0;
  std::uint64_t adam_steps_ = 0;
  double rays_per_step_ = 0;
  double last_samples_ = 0;
  double last_loss_ = 0;
  double last_distortion_loss_ = 0;  // weight * mean L_dist of the last step (distortion_weight > 0)
  double last_counted_fraction_ = 0;  // its samples in front of the T < 1e-4 cut, share of all
  double last_opacity_prior_loss_ = 0, last_training_opacity_ = 0;  // opacity_prior_weight > 0
  mutable double last_near_gradient_factor_ = 1;  // mean min(1, (t / t0)^2) of the last step's samples
  // Host copies of a training step's samples for the distortion loss (distortion_weight > 0), the
  // opacity prior and the near-camera gradient scaling.
  std::vector<float> host_t_, host_dt_, host_density_, host_d_density_, host_d_sample_rgb_;
  std::vector<std::uint32_t> host_ranges_;
  double occupied_fraction_ = 1.0;
  double train_seconds_ = 0;
  bool has_loss_ = false;
  // Pose refinement state: a delta per record, the record of every uploaded RayFrame, buffers.
  PoseRefiner refiner_;
  std::vector<std::uint32_t> frame_record_;
  Buffer d_sample_positions_, d_sample_directions_, d_ray_origins_, d_ray_directions_;
  std::uint64_t pose_steps_ = 0;
  ColorExtrinsic extrinsic_;  // the colour camera in the depth camera's frame (zero while off)
  KeyframeExposure exposure_;  // per-keyframe colour corrections (identity while off)
  Buffer corrected_rgb_;
  std::vector<float> host_ray_rgb_, host_corrected_rgb_, host_d_ray_rgb_;
  std::vector<std::uint32_t> host_ray_record_;
  bool backend_renders_ = true;  // cleared when render_rays answers unimplemented
  bool backend_reads_out_ = true;  // cleared when render_rays_readout answers unimplemented
  Buffer ray_level_depth_;         // render_rays_readout's crossing of 1/2 per ray
  // SDK 1.5 training-step helpers (compute_backend.h): each flag is cleared when the backend
  // answers unimplemented, and the host path (download, compute, upload) takes over for good.
  bool occupancy_on_device_ = true, mark_on_device_ = true, affine_on_device_ = true, near_on_device_ = true;
  // occupancy_finalize's masks on the device: cells that stay empty (carved and not holding a
  // point, or clipped) and cells left out of the mean (clipped); rebuilt when their inputs change.
  Buffer keep_empty_bits_, mean_excluded_bits_;
  bool empty_masks_dirty_ = true, have_keep_empty_ = false, have_mean_excluded_ = false;
  // The exposure's per-buffer-frame affine (g, b) and its gradient sums on the device.
  Buffer frame_affine_, d_frame_affine_, frame_rays_;
  std::vector<float> host_frame_affine_, host_d_frame_affine_;
  std::vector<std::uint32_t> host_frame_rays_;
  std::uint32_t affine_frames_ = 0, affine_rays_ = 0;
  bool exposure_sums_pending_ = false;  // color_affine_backward ran; its sums are read before Adam
  // scale_near_gradients' mean factor (f32 [1]), read back only when stats() asks.
  Buffer near_factor_;
  mutable bool near_factor_pending_ = false;
  std::uint64_t render_samples_ = 0, render_rays_ = 0;  // totals for stats
};

}  // namespace orbeez::nerf
