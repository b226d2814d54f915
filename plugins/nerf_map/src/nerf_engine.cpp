#include "nerf_engine.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <random>
#include <sstream>

#include "distortion_loss.h"
#include "near_gradient_scale.h"
#include "orbeez/sdk/compute_checks.h"

namespace orbeez::nerf {
namespace {

using sdk::BufferHandle;
using sdk::Status;

std::uint64_t mix_seed(std::uint64_t a, std::uint64_t b) {
  // splitmix64 of a combination: independent streams per step and purpose.
  std::uint64_t z = a + 0x9E3779B97F4A7C15ull * (b + 1);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

std::size_t align16(std::size_t n) { return (n + 15) / 16 * 16; }

bool finite_pose(const sdk::SE3& T) {
  return T.translation().allFinite() && T.rotation().coeffs().allFinite();
}

}  // namespace

NerfEngine::NerfEngine(const NerfOptions& options, sdk::ComputeBackend& backend, sdk::HostContext* host)
    : options_(options), backend_(backend), host_(host), layout_(sdk::field_layout(options.field)),
      refiner_(options.pose_refinement), extrinsic_(options.color_extrinsic), exposure_(options.keyframe_exposure) {
  grid_.resolution = options_.grid_resolution;
  rays_per_step_ = options_.initial_rays;
  occupancy_on_device_ = mark_on_device_ = affine_on_device_ = near_on_device_ = options_.step_helpers_on_backend;
}

NerfEngine::~NerfEngine() { release_all(); }

void NerfEngine::free_buffer(Buffer& buffer) {
  if (buffer.handle.valid()) (void)backend_.release(buffer.handle);
  buffer = Buffer{};
}

void NerfEngine::release_all() {
  invalidate_dense_cloud();
  for (Buffer* b : {&params_, &gradients_, &adam_m_, &adam_v_, &counters_, &images_, &frames_, &ray_origins_,
                    &ray_directions_, &target_rgba_, &target_depth_, &ray_frame_index_, &sample_positions_,
                    &sample_directions_, &sample_t_, &sample_dt_, &ray_ranges_, &sample_density_, &sample_rgb_,
                    &weights_, &ray_rgb_, &ray_depth_, &ray_opacity_, &d_ray_rgb_, &d_ray_depth_, &d_density_,
                    &d_rgb_, &occ_positions_, &occ_cells_, &occ_density_, &corrected_rgb_, &keep_empty_bits_,
                    &mean_excluded_bits_, &frame_affine_, &d_frame_affine_, &frame_rays_, &near_factor_,
                    &ray_level_depth_}) {
    free_buffer(*b);
  }
  empty_masks_dirty_ = true;
  exposure_sums_pending_ = near_factor_pending_ = false;
  release_pose_refinement();
  if (grid_.density.valid()) (void)backend_.release(grid_.density);
  if (grid_.bitfield.valid()) (void)backend_.release(grid_.bitfield);
  grid_.density = grid_.bitfield = BufferHandle{};
  if (workspace_.valid()) (void)backend_.release_workspace(workspace_);
  workspace_ = sdk::WorkspaceHandle{};
  images_used_ = 0;
  initialized_ = false;
}

// Grows a scratch buffer to at least `bytes` (contents are not kept).
Status NerfEngine::ensure(Buffer& buffer, std::size_t bytes) {
  if (buffer.handle.valid() && buffer.bytes >= bytes) return Status::ok();
  free_buffer(buffer);
  const std::size_t size = std::max<std::size_t>(bytes + bytes / 4, 64);
  ORBEEZ_RETURN_IF_ERROR(backend_.alloc(size, buffer.handle));
  buffer.bytes = size;
  return Status::ok();
}

Status NerfEngine::query_field_on_host(const float* positions, const float* directions, std::size_t n, float* sigma,
                                       float* rgb) {
  if (n == 0) return Status::ok();
  const bool color = directions != nullptr;
  ORBEEZ_RETURN_IF_ERROR(ensure(occ_positions_, n * 12));
  ORBEEZ_RETURN_IF_ERROR(ensure(occ_density_, n * 4));
  ORBEEZ_RETURN_IF_ERROR(backend_.upload(occ_positions_.handle, 0, positions, n * 12));
  if (color) {
    ORBEEZ_RETURN_IF_ERROR(ensure(sample_directions_, n * 12));
    ORBEEZ_RETURN_IF_ERROR(ensure(sample_rgb_, n * 12));
    ORBEEZ_RETURN_IF_ERROR(backend_.upload(sample_directions_.handle, 0, directions, n * 12));
  }
  const sdk::FieldQuery q{occ_positions_.handle, color ? sample_directions_.handle : BufferHandle{},
                          static_cast<std::uint32_t>(n), !color};
  ORBEEZ_RETURN_IF_ERROR(backend_.field_forward(options_.field, params_.handle, q,
                                                sdk::FieldOutput{occ_density_.handle,
                                                                 color ? sample_rgb_.handle : BufferHandle{}},
                                                sdk::WorkspaceHandle{}));
  if (sigma) ORBEEZ_RETURN_IF_ERROR(backend_.download(occ_density_.handle, 0, sigma, n * 4));
  if (rgb && color) ORBEEZ_RETURN_IF_ERROR(backend_.download(sample_rgb_.handle, 0, rgb, n * 12));
  return Status::ok();
}

float NerfEngine::occupancy_sigma_threshold() const {
  return options_.occupancy_threshold / sdk::MarchConfig{}.min_step;
}

sdk::MarchConfig NerfEngine::march_config(bool training) const {
  sdk::MarchConfig m;
  m.cone_angle = options_.cone_angle;
  m.max_samples_per_ray = options_.max_samples_per_ray;
  m.jitter = training;
  m.seed = mix_seed(options_.seed, 3 * steps_ + 1);
  return m;
}

std::vector<Eigen::Vector3d> NerfEngine::camera_centres() const {
  std::vector<Eigen::Vector3d> c;
  c.reserve(records_.size());
  for (const auto& r : records_) c.push_back(r.T_world_cam.translation());
  return c;
}

// ---------------------------------------------------------------------------------------------
// Input

Status NerfEngine::add_keyframe(const sdk::KeyframePtr& keyframe) {
  invalidate_dense_cloud();
  if (!keyframe) return Status::invalid_argument("nerf_map: add_keyframe got a null keyframe");
  const sdk::Keyframe& k = *keyframe;
  const std::string name = "nerf_map: keyframe " + std::to_string(k.id);
  if (record_index_.count(k.id)) return Status::invalid_argument(name + " was already added (ids must be unique)");
  if (!k.camera.valid()) {
    return Status::invalid_argument(name + " has an invalid camera (" + std::to_string(k.camera.width) + "x" +
                                    std::to_string(k.camera.height) + ", fx " + std::to_string(k.camera.fx) +
                                    "); the front end must set width, height, fx, fy > 0");
  }
  if (k.color.empty()) return Status::invalid_argument(name + " has no colour image; a NeRF trains on colour");
  if (k.color.width() != k.camera.width || k.color.height() != k.camera.height) {
    return Status::invalid_argument(name + ": colour image is " + std::to_string(k.color.width()) + "x" +
                                    std::to_string(k.color.height()) + " but its camera is " +
                                    std::to_string(k.camera.width) + "x" + std::to_string(k.camera.height));
  }
  if (k.color.channels() != 1 && k.color.channels() != 3 && k.color.channels() != 4) {
    return Status::invalid_argument(name + ": colour image has " + std::to_string(k.color.channels()) +
                                    " channels; expected 1 (grey), 3 (RGB) or 4 (RGBA)");
  }
  if (!k.depth.empty() && (k.depth.width() != k.camera.width || k.depth.height() != k.camera.height ||
                           k.depth.channels() != 1)) {
    return Status::invalid_argument(name + ": depth image is " + std::to_string(k.depth.width()) + "x" +
                                    std::to_string(k.depth.height()) + "x" + std::to_string(k.depth.channels()) +
                                    " but its camera is " + std::to_string(k.camera.width) + "x" +
                                    std::to_string(k.camera.height) + "x1");
  }
  if (!finite_pose(k.T_world_cam)) return Status::invalid_argument(name + " has a non-finite pose (NaN or inf)");
  if (static_cast<std::uint64_t>(k.camera.width) * k.camera.height > (1ull << 31)) {
    return Status::invalid_argument(name + " is too large (" + std::to_string(k.camera.width) + "x" +
                                    std::to_string(k.camera.height) + ")");
  }
  if (options_.carve_free_space) {
    // Sight lines keyframe centre -> observed point, carved once the field space is fixed.
    for (const auto& o : k.observations)
      if (o.position_world.allFinite()) pending_carves_.push_back({k.T_world_cam.translation(), o.position_world});
  }
  Record r;
  r.id = k.id;
  r.keyframe = keyframe;
  r.T_world_cam = k.T_world_cam;
  r.camera = k.camera;
  r.timestamp = k.timestamp;
  record_index_[k.id] = records_.size();
  records_.push_back(std::move(r));
  refiner_.resize(records_.size());
  exposure_.resize(records_.size());
  exposure_.set_timestamp(records_.size() - 1, k.timestamp);  // render_at_time's lookup
  clip_inputs_changed_ = true;  // a new camera centre for the clip box
  images_dirty_ = true;
  frames_dirty_ = true;
  return Status::ok();
}

Status NerfEngine::apply_corrections(const std::vector<sdk::PoseCorrection>& corrections) {
  invalidate_dense_cloud();
  for (const auto& c : corrections) {
    if (!finite_pose(c.T_world_cam)) {
      return Status::invalid_argument("nerf_map: pose correction for keyframe " + std::to_string(c.keyframe_id) +
                                      " is not finite (NaN or inf); no correction of this batch applied");
    }
  }
  for (const auto& c : corrections) {
    auto it = record_index_.find(c.keyframe_id);
    if (it == record_index_.end()) continue;
    records_[it->second].T_world_cam = c.T_world_cam;
    refiner_.reset(it->second);  // the photometric correction was relative to the old pose
    clip_inputs_changed_ = true;
    frames_dirty_ = true;  // the RayFrames are rebuilt and re-uploaded before the next step
  }
  return Status::ok();
}

Status NerfEngine::add_sparse_points(const std::vector<sdk::SparsePoint>& points) {
  invalidate_dense_cloud();
  for (const auto& p : points) {
    if (!p.position_world.allFinite()) continue;  // a front end's failed triangulation: ignore
    const bool is_new = sparse_points_.count(p.landmark_id) == 0;
    sparse_points_[p.landmark_id] = p.position_world;
    if (is_new) pending_seeds_.push_back(p.position_world);
    clip_inputs_changed_ = true;
  }
  return Status::ok();
}

// ---------------------------------------------------------------------------------------------
// Setup

Status NerfEngine::initialize() {
  invalidate_dense_cloud();
  if (initialized_) return Status::ok();
  std::vector<Eigen::Vector3d> points;
  points.reserve(sparse_points_.size());
  for (const auto& kv : sparse_points_) points.push_back(kv.second);
  SceneBounds bounds;
  ORBEEZ_RETURN_IF_ERROR(compute_scene_bounds(options_.bounds, points, camera_centres(), bounds));
  world_to_field_ = make_world_to_field(options_.bounds, bounds, camera_centres());
  bounds_source_ = bounds.source;
  grid_.cascades = world_to_field_.cascades;
  grid_.resolution = options_.grid_resolution;

  const std::size_t params_bytes = layout_.total * sizeof(float);
  ORBEEZ_RETURN_IF_ERROR(ensure(params_, params_bytes));
  ORBEEZ_RETURN_IF_ERROR(ensure(gradients_, params_bytes));
  ORBEEZ_RETURN_IF_ERROR(ensure(adam_m_, params_bytes));
  ORBEEZ_RETURN_IF_ERROR(ensure(adam_v_, params_bytes));
  ORBEEZ_RETURN_IF_ERROR(backend_.field_init(options_.field, params_.handle, options_.seed));
  ORBEEZ_RETURN_IF_ERROR(backend_.fill_zero(adam_m_.handle, 0, params_bytes));
  ORBEEZ_RETURN_IF_ERROR(backend_.fill_zero(adam_v_.handle, 0, params_bytes));

  const std::size_t cells = sdk::occupancy_cells(grid_);
  ORBEEZ_RETURN_IF_ERROR(backend_.alloc(cells * sizeof(float), grid_.density));
  ORBEEZ_RETURN_IF_ERROR(backend_.alloc(cells / 8, grid_.bitfield));
  ORBEEZ_RETURN_IF_ERROR(ensure(counters_, cells * sizeof(std::uint32_t)));
  ORBEEZ_RETURN_IF_ERROR(backend_.fill_zero(counters_.handle, 0, cells * sizeof(std::uint32_t)));
  // Every cell starts occupied (bitfield all set) with density 0, so the first rays sample the
  // whole volume and the first occupancy update keeps only what the field's fresh samples say
  // (instant-ngp); an initial density above the fresh values would flatten the grid instead.
  // Cells outside the clip box (clip_to_content) start, and stay, empty.
  const std::vector<float> density(cells, 0.0f);
  std::vector<std::uint8_t> bits(cells / 8, 0xFF);
  initialized_ = true;
  clip_box_valid_ = false;
  clip_inputs_changed_ = true;
  outside_cells_.clear();
  outside_count_ = 0;
  update_clip_mask();
  bool masked = false;
  const std::vector<std::uint8_t> empty = empty_cell_bits(masked);
  if (masked)
    for (std::size_t i = 0; i < bits.size(); ++i) bits[i] &= static_cast<std::uint8_t>(~empty[i]);
  ORBEEZ_RETURN_IF_ERROR(backend_.upload(grid_.density, 0, density.data(), density.size() * sizeof(float)));
  ORBEEZ_RETURN_IF_ERROR(backend_.upload(grid_.bitfield, 0, bits.data(), bits.size()));
  ORBEEZ_RETURN_IF_ERROR(backend_.create_workspace(workspace_));
  // Every landmark known so far seeds the grid and the counters.
  pending_seeds_ = points;
  images_dirty_ = frames_dirty_ = true;
  if (host_) {
    ORBEEZ_LOG(*host_, info,
               "field space: " << world_to_field_.scale << " field units per metre, " << grid_.cascades
                               << " cascade(s), bounds from "
                               << (bounds.source == BoundsSource::aabb            ? "the aabb parameter"
                                   : bounds.source == BoundsSource::sparse_points ? "sparse points"
                                                                                   : "camera centres (no sparse points)")
                               << ", " << layout_.total << " field parameters");
  }
  return Status::ok();
}

Status NerfEngine::upload_images() {
  if (!images_dirty_) return Status::ok();
  images_dirty_ = false;
  const bool depth = options_.depth_weight > 0;
  // Offsets of every keyframe with pixels; the buffer is rebuilt whole when it must grow (the
  // host keeps the keyframes, and growth doubles, so this happens O(log n) times).
  std::size_t total = 0;
  for (const auto& r : records_) {
    if (!r.keyframe) continue;
    total += align16(static_cast<std::size_t>(r.camera.width) * r.camera.height * 4);
    if (depth && !r.keyframe->depth.empty()) total += align16(static_cast<std::size_t>(r.camera.width) * r.camera.height * 4);
  }
  const bool rebuild = !images_.handle.valid() || images_.bytes < total;
  if (rebuild) {
    free_buffer(images_);
    const std::size_t size = std::max<std::size_t>(total * 2, 64);
    ORBEEZ_RETURN_IF_ERROR(backend_.alloc(size, images_.handle));
    images_.bytes = size;
    images_used_ = 0;
    for (auto& r : records_) r.pixel_offset = kNoDepth;
  }
  for (auto& r : records_) {
    if (!r.keyframe || r.pixel_offset != kNoDepth) continue;
    const std::size_t pixels = static_cast<std::size_t>(r.camera.width) * r.camera.height;
    const std::vector<std::uint8_t> rgba = to_rgba8(r.keyframe->color);
    r.pixel_offset = images_used_;
    ORBEEZ_RETURN_IF_ERROR(backend_.upload(images_.handle, images_used_, rgba.data(), rgba.size()));
    images_used_ += align16(rgba.size());
    r.depth_offset = kNoDepth;
    if (depth && !r.keyframe->depth.empty()) {
      r.depth_offset = images_used_;
      ORBEEZ_RETURN_IF_ERROR(
          backend_.upload(images_.handle, images_used_, r.keyframe->depth.data(), pixels * sizeof(float)));
      images_used_ += align16(pixels * sizeof(float));
    }
  }
  frames_dirty_ = true;
  return Status::ok();
}

Status NerfEngine::upload_frames() {
  if (!frames_dirty_) return Status::ok();
  frames_dirty_ = false;
  std::vector<std::size_t> trainable;
  for (std::size_t i = 0; i < records_.size(); ++i)
    if (records_[i].keyframe) trainable.push_back(i);
  uploaded_frames_.clear();
  frame_record_.clear();
  have_depth_targets_ = false;
  const auto order = training_frame_order(static_cast<std::uint32_t>(trainable.size()), options_.recent_keyframes,
                                          options_.recent_fraction);
  for (std::uint32_t i : order) {
    const Record& r = records_[trainable[i]];
    // The pose trained on: the front end's, with the photometric correction when refining, and
    // the colour camera's offset from it when the extrinsic is learned (color_extrinsic.h).
    uploaded_frames_.push_back(make_ray_frame(color_camera(r.camera),
                                              extrinsic_.color_pose(refiner_.refined(trainable[i], r.T_world_cam)),
                                              world_to_field_, r.pixel_offset, r.depth_offset));
    frame_record_.push_back(static_cast<std::uint32_t>(trainable[i]));
    if (r.depth_offset != kNoDepth) have_depth_targets_ = true;
  }
  trainable_frames_ = static_cast<std::uint32_t>(uploaded_frames_.size());
  if (uploaded_frames_.empty()) return Status::ok();
  ORBEEZ_RETURN_IF_ERROR(ensure(frames_, uploaded_frames_.size() * sizeof(sdk::RayFrame)));
  return backend_.upload(frames_.handle, 0, uploaded_frames_.data(), uploaded_frames_.size() * sizeof(sdk::RayFrame));
}

// Sparse points mark likely surface (paper Sec. IV-C): their cells get a head start in the
// triangulation counters and are marked occupied in the density grid, with a density that
// survives a few decays even if the young field has not learnt them yet.
Status NerfEngine::seed_sparse_points() {
  if (pending_seeds_.empty()) return Status::ok();
  std::vector<float> field_points;
  field_points.reserve(3 * pending_seeds_.size());
  for (const auto& p : pending_seeds_) {
    const Eigen::Vector3d f = world_to_field_.to_field(p);
    if (!world_to_field_.inside_cascade(f, grid_.cascades - 1)) continue;
    for (int i = 0; i < 3; ++i) field_points.push_back(static_cast<float>(f[i]));
  }
  pending_seeds_.clear();
  const auto n = static_cast<std::uint32_t>(field_points.size() / 3);
  if (n == 0) return Status::ok();
  Buffer points;
  ORBEEZ_RETURN_IF_ERROR(ensure(points, field_points.size() * sizeof(float)));
  Status s = backend_.upload(points.handle, 0, field_points.data(), field_points.size() * sizeof(float));
  if (s.is_ok() && options_.triangulation_boost > 0) {
    s = backend_.triangulation_boost(grid_, counters_.handle, points.handle, n, options_.triangulation_boost);
  }
  free_buffer(points);
  ORBEEZ_RETURN_IF_ERROR(s);

  const int R = grid_.resolution;
  const std::size_t cells = sdk::occupancy_cells(grid_);
  const float seed_density = 4.0f * occupancy_sigma_threshold();
  std::vector<std::uint32_t> seed_cells;
  seed_cells.reserve(n);
  for (std::uint32_t i = 0; i < n; ++i) {
    const Eigen::Vector3d f(field_points[3 * i], field_points[3 * i + 1], field_points[3 * i + 2]);
    // The finest cascade that contains the point.
    int c = 0;
    while (c < grid_.cascades - 1 && !world_to_field_.inside_cascade(f, c)) ++c;
    const double side = static_cast<double>(1 << c);
    const Eigen::Vector3d local = (f.array() - (0.5 - 0.5 * side)) / side * R;
    const int x = std::clamp(static_cast<int>(std::floor(local.x())), 0, R - 1);
    const int y = std::clamp(static_cast<int>(std::floor(local.y())), 0, R - 1);
    const int z = std::clamp(static_cast<int>(std::floor(local.z())), 0, R - 1);
    const std::size_t cell = static_cast<std::size_t>(x) + static_cast<std::size_t>(R) * (y + static_cast<std::size_t>(R) * z) +
                             static_cast<std::size_t>(c) * R * R * R;
    seed_cells.push_back(static_cast<std::uint32_t>(cell));
    if (options_.carve_free_space) {
      // Cells within carve_keep_cells of a point are never carved: a sight line that ends
      // carve_margin before its own point still grazes the surface near it at shallow angles.
      if (point_cells_.size() != cells) point_cells_.assign(cells, 0);
      const int k = static_cast<int>(options_.carve_keep_cells);
      const std::size_t base = static_cast<std::size_t>(c) * R * R * R;
      for (int dz = -k; dz <= k; ++dz)
        for (int dy = -k; dy <= k; ++dy)
          for (int dx = -k; dx <= k; ++dx) {
            const int X = x + dx, Y = y + dy, Z = z + dz;
            if (X < 0 || Y < 0 || Z < 0 || X >= R || Y >= R || Z >= R) continue;
            point_cells_[base + static_cast<std::size_t>(X) + static_cast<std::size_t>(R) * (Y + static_cast<std::size_t>(R) * Z)] = 1;
          }
    }
  }
  if (options_.carve_free_space) empty_masks_dirty_ = true;  // new point cells are never carved
  if (mark_on_device_) {
    // Only the cells go to the backend (SDK 1.5), not the grid both ways.
    Buffer cell_buffer;
    Status marked = ensure(cell_buffer, seed_cells.size() * sizeof(std::uint32_t));
    if (marked.is_ok())
      marked = backend_.upload(cell_buffer.handle, 0, seed_cells.data(), seed_cells.size() * sizeof(std::uint32_t));
    if (marked.is_ok()) marked = backend_.occupancy_mark_cells(grid_, cell_buffer.handle, n, seed_density);
    free_buffer(cell_buffer);
    if (marked.code() != sdk::StatusCode::unimplemented) return marked;
    mark_on_device_ = false;
  }
  std::vector<float> density;
  std::vector<std::uint8_t> bits;
  ORBEEZ_RETURN_IF_ERROR(download_grid(density, bits));
  for (std::uint32_t cell : seed_cells) {
    density[cell] = std::max(density[cell], seed_density);
    bits[cell / 8] |= static_cast<std::uint8_t>(1u << (cell % 8));
  }
  ORBEEZ_RETURN_IF_ERROR(backend_.upload(grid_.density, 0, density.data(), density.size() * sizeof(float)));
  return backend_.upload(grid_.bitfield, 0, bits.data(), bits.size());
}

// Free-space carving from the sparse map (carve_free_space): a point a keyframe observed means
// its line of sight was empty, so the cells from the keyframe's centre to carve_margin before the
// point are marked free and stay out of the bitfield (occupancy updates clear them again), unless
// a sparse point lies in them. Without it the young colour-only field fills the room in front of
// the surfaces with a fog the occupancy grid keeps (nerf_map README, 7-Scenes diagnosis). Cells of
// cascade 0 only (the unit cube; outer cascades are not carved); each line visits exactly the
// cells it crosses (3-D DDA).
Status NerfEngine::carve_free_space() {
  if (!options_.carve_free_space || pending_carves_.empty()) return Status::ok();
  const int R = grid_.resolution;
  const std::size_t cells = sdk::occupancy_cells(grid_);
  if (free_cells_.size() != cells) free_cells_.assign(cells, 0);
  if (point_cells_.size() != cells) point_cells_.assign(cells, 0);
  const double margin = options_.carve_margin * world_to_field_.scale;
  for (const auto& line : pending_carves_) {
    const Eigen::Vector3d a = world_to_field_.to_field(line.first), b = world_to_field_.to_field(line.second);
    const double length = (b - a).norm() - margin;
    if (!(length > 0)) continue;
    const Eigen::Vector3d d = (b - a).normalized();
    // Clip [0, length] to the unit cube, then walk its cells exactly (Amanatides & Woo DDA).
    double t0 = 0.0, t1 = length;
    for (int k = 0; k < 3; ++k) {
      if (std::abs(d[k]) < 1e-12) {
        if (a[k] < 0.0 || a[k] > 1.0) t0 = t1 + 1.0;
        continue;
      }
      double lo = (0.0 - a[k]) / d[k], hi = (1.0 - a[k]) / d[k];
      if (lo > hi) std::swap(lo, hi);
      t0 = std::max(t0, lo);
      t1 = std::min(t1, hi);
    }
    if (!(t0 < t1)) continue;
    const Eigen::Vector3d start = (a + t0 * d) * R;
    int cell[3], step[3];
    double next[3], delta[3];
    for (int k = 0; k < 3; ++k) {
      cell[k] = std::clamp(static_cast<int>(std::floor(start[k])), 0, R - 1);
      step[k] = d[k] > 0 ? 1 : -1;
      delta[k] = std::abs(d[k]) > 1e-12 ? 1.0 / (R * std::abs(d[k])) : 1e300;
      const double boundary = d[k] > 0 ? cell[k] + 1.0 : static_cast<double>(cell[k]);
      next[k] = std::abs(d[k]) > 1e-12 ? t0 + (boundary - start[k]) / (R * d[k]) : 1e300;
    }
    for (;;) {
      free_cells_[static_cast<std::size_t>(cell[0]) +
                  static_cast<std::size_t>(R) * (cell[1] + static_cast<std::size_t>(R) * cell[2])] = 1;
      const int k = next[0] < next[1] ? (next[0] < next[2] ? 0 : 2) : (next[1] < next[2] ? 1 : 2);
      if (next[k] > t1) break;
      cell[k] += step[k];
      if (cell[k] < 0 || cell[k] >= R) break;
      next[k] += delta[k];
    }
  }
  pending_carves_.clear();
  empty_masks_dirty_ = true;
  return finalize_occupancy(false);  // clears the newly carved cells' bits (and the clipped ones)
}

bool NerfEngine::update_clip_mask() {
  if (!options_.clip_to_content || !initialized_ || !clip_inputs_changed_) return false;
  clip_inputs_changed_ = false;
  Aabb box{Eigen::Vector3d::Constant(1e300), Eigen::Vector3d::Constant(-1e300)};
  bool have = false;
  if (options_.bounds.aabb.size() == 6) {
    const auto& a = options_.bounds.aabb;
    box.min = Eigen::Vector3d(a[0], a[1], a[2]);
    box.max = Eigen::Vector3d(a[3], a[4], a[5]);
    have = true;
  } else {
    std::vector<double> values[3];
    for (const auto& kv : sparse_points_) {
      if (!kv.second.allFinite()) continue;
      for (int a = 0; a < 3; ++a) values[a].push_back(kv.second[a]);
    }
    if (static_cast<int>(values[0].size()) >= options_.bounds.min_points) {
      for (int a = 0; a < 3; ++a) {
        std::vector<double>& v = values[a];
        const double q = std::clamp(options_.clip_quantile, 0.0, 0.5);
        const auto k_lo = static_cast<std::ptrdiff_t>(q * static_cast<double>(v.size() - 1) + 0.5);
        const auto k_hi = static_cast<std::ptrdiff_t>((1.0 - q) * static_cast<double>(v.size() - 1) + 0.5);
        std::nth_element(v.begin(), v.begin() + k_lo, v.end());
        box.min[a] = v[static_cast<std::size_t>(k_lo)];
        std::nth_element(v.begin(), v.begin() + k_hi, v.end());
        box.max[a] = v[static_cast<std::size_t>(k_hi)];
      }
      have = true;
    }
  }
  if (!have) return false;  // nothing known about the content yet: no clipping
  for (const auto& c : camera_centres())
    if (c.allFinite()) box.extend(c);  // the space a camera stands in is seen from inside
  box.min -= Eigen::Vector3d::Constant(options_.clip_margin);
  box.max += Eigen::Vector3d::Constant(options_.clip_margin);
  if (clip_box_valid_) {
    box.extend(clip_box_.min);  // only grows: a cell once allowed stays allowed
    box.extend(clip_box_.max);
    if (box.min == clip_box_.min && box.max == clip_box_.max) return false;
  }
  clip_box_ = box;
  clip_box_valid_ = true;
  empty_masks_dirty_ = true;
  // Per axis, whether a cell's centre lies inside the box (world -> field is a scale and an
  // offset per axis, so the test separates).
  const int R = grid_.resolution;
  const std::size_t per_cascade = static_cast<std::size_t>(R) * R * R;
  outside_cells_.assign(per_cascade * static_cast<std::size_t>(grid_.cascades), 0);
  outside_count_ = 0;
  std::vector<std::uint8_t> inside(3ull * R);
  for (int c = 0; c < grid_.cascades; ++c) {
    const double side = static_cast<double>(1 << c), lo = 0.5 - 0.5 * side;
    for (int a = 0; a < 3; ++a)
      for (int i = 0; i < R; ++i) {
        const double field = lo + (i + 0.5) * side / R;
        const double world = (field - world_to_field_.offset[a]) / world_to_field_.scale;
        inside[static_cast<std::size_t>(a) * R + i] = world >= box.min[a] && world <= box.max[a];
      }
    std::size_t cell = per_cascade * static_cast<std::size_t>(c);
    for (int z = 0; z < R; ++z)
      for (int y = 0; y < R; ++y)
        for (int x = 0; x < R; ++x, ++cell) {
          const bool in = inside[x] && inside[static_cast<std::size_t>(R) + y] && inside[2ull * R + z];
          outside_cells_[cell] = in ? 0 : 1;
          outside_count_ += in ? 0 : 1;
        }
  }
  if (host_) {
    ORBEEZ_LOG(*host_, debug,
               "clip box [" << box.min.transpose() << "] - [" << box.max.transpose() << "] m: "
                            << 100.0 * static_cast<double>(outside_count_) / static_cast<double>(outside_cells_.size())
                            << "% of the cells outside");
  }
  return true;
}

std::vector<std::uint8_t> NerfEngine::empty_cell_bits(bool& any) const {
  const std::size_t cells = sdk::occupancy_cells(grid_);
  const bool carved = free_cells_.size() == cells && point_cells_.size() == cells;
  const bool clipped = outside_cells_.size() == cells;
  std::vector<std::uint8_t> bits(cells / 8, 0);
  any = false;
  if (!carved && !clipped) return bits;
  for (std::size_t i = 0; i < cells; ++i) {
    if (!((carved && free_cells_[i] && !point_cells_[i]) || (clipped && outside_cells_[i]))) continue;
    bits[i / 8] |= static_cast<std::uint8_t>(1u << (i % 8));
    any = true;
  }
  return bits;
}

// ---------------------------------------------------------------------------------------------
// Training

float NerfEngine::learning_rate_at(std::uint64_t step) const {
  if (step < options_.lr_decay_start || options_.lr_decay_interval == 0) return options_.learning_rate;
  const double k = std::floor(static_cast<double>(step - options_.lr_decay_start) / options_.lr_decay_interval) + 1.0;
  return static_cast<float>(options_.learning_rate * std::pow(options_.lr_decay_factor, k));
}

Status NerfEngine::step(const sdk::StepBudget& budget, sdk::StepResult& result) {
  invalidate_dense_cloud();
  result = sdk::StepResult{};
  result.loss = std::nan("");
  bool any_pixels = false;
  for (const auto& r : records_) any_pixels = any_pixels || static_cast<bool>(r.keyframe);
  if (!any_pixels) {
    result.idle = true;
    return Status::ok();
  }
  // The field space is fixed at the first step. When that step came before any sparse point
  // (realtime: a keyframe can reach the map before its points; seen in 2 of 9 7-Scenes runs, which
  // then trained a 3 m cube around the first camera: 17.2 dB, Depth L1 1.14 m instead of 19.7 dB,
  // 0.34 m) and points arrive within the first kRefitSteps steps, the field restarts in their box.
  constexpr std::uint64_t kRefitSteps = 256;
  if (initialized_ && bounds_source_ == BoundsSource::camera_centres && options_.bounds.aabb.empty() &&
      sparse_points_.size() >= static_cast<std::size_t>(options_.bounds.min_points) && steps_ < kRefitSteps) {
    if (host_) {
      ORBEEZ_LOG(*host_, info,
                 "sparse points arrived after " << steps_ << " training step(s) in the camera-centre box: the field restarts in the points' box");
    }
    release_all();
    // Carved and point cells were indexed in the old field space: dropped (the points are seeded
    // again from pending_seeds_; sight lines already carved are not replayed).
    free_cells_.clear();
    point_cells_.clear();
    steps_ = adam_steps_ = 0;
    rays_per_step_ = options_.initial_rays;
    has_loss_ = false;
    occupied_fraction_ = 1.0;
    images_dirty_ = frames_dirty_ = true;
  }
  ORBEEZ_RETURN_IF_ERROR(initialize());
  ORBEEZ_RETURN_IF_ERROR(upload_images());
  ORBEEZ_RETURN_IF_ERROR(upload_frames());
  ORBEEZ_RETURN_IF_ERROR(seed_sparse_points());
  ORBEEZ_RETURN_IF_ERROR(carve_free_space());
  const auto t0 = std::chrono::steady_clock::now();
  const std::uint64_t limit = budget.iterations ? budget.iterations : ~0ull;
  double loss_sum = 0;
  while (result.iterations < limit) {
    if (budget.seconds > 0 && result.iterations > 0 &&
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() >= budget.seconds) {
      break;
    }
    if (host_ && host_->stop_requested()) break;
    double loss = 0;
    ORBEEZ_RETURN_IF_ERROR(train_step(loss));
    loss_sum += loss;
    ++result.iterations;
  }
  train_seconds_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (result.iterations > 0) {
    last_loss_ = loss_sum / static_cast<double>(result.iterations);
    has_loss_ = true;
    result.loss = last_loss_;
  }
  return Status::ok();
}

Status NerfEngine::train_step(double& loss) {
  const auto rays = static_cast<std::uint32_t>(
      std::clamp(rays_per_step_, static_cast<double>(options_.min_rays), static_cast<double>(options_.max_rays)));
  // Samples beyond the target are cut off by the march; a little headroom keeps that rare.
  const std::uint32_t capacity = options_.target_samples + options_.target_samples / 4;
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_origins_, rays * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_directions_, rays * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(target_rgba_, rays * 16ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(target_depth_, rays * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_frame_index_, rays * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_ranges_, rays * 8ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_rgb_, rays * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_depth_, rays * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_opacity_, rays * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(d_ray_rgb_, rays * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(d_ray_depth_, rays * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_positions_, capacity * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_directions_, capacity * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_t_, capacity * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_dt_, capacity * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_density_, capacity * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_rgb_, capacity * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(weights_, capacity * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(d_density_, capacity * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(d_rgb_, capacity * 12ull));

  const bool use_depth = options_.depth_weight > 0 && have_depth_targets_;
  sdk::TrainingRays training;
  training.rays = sdk::RayBatch{ray_origins_.handle, ray_directions_.handle, rays};
  training.target_rgba = target_rgba_.handle;
  training.target_depth = use_depth ? target_depth_.handle : BufferHandle{};
  training.ray_frame = ray_frame_index_.handle;
  ORBEEZ_RETURN_IF_ERROR(backend_.sample_training_rays(frames_.handle, trainable_frames_, images_.handle, rays,
                                                       mix_seed(options_.seed, 3 * steps_), training));

  sdk::SampleBatch samples{sample_positions_.handle, sample_directions_.handle, sample_t_.handle,
                           sample_dt_.handle,        ray_ranges_.handle,        capacity};
  sdk::MarchResult marched;
  ORBEEZ_RETURN_IF_ERROR(backend_.march_rays(grid_, march_config(true), training.rays, samples, marched));

  sdk::CompositeConfig composite;
  std::copy(options_.background.begin(), options_.background.end(), composite.background);
  const sdk::CompositeOutput out{ray_rgb_.handle, ray_depth_.handle, ray_opacity_.handle, weights_.handle};
  const sdk::FieldQuery query{sample_positions_.handle, sample_directions_.handle, marched.sample_count, false};
  if (marched.sample_count > 0) {
    ORBEEZ_RETURN_IF_ERROR(backend_.field_forward(options_.field, params_.handle, query,
                                                  sdk::FieldOutput{sample_density_.handle, sample_rgb_.handle},
                                                  workspace_));
  }
  ORBEEZ_RETURN_IF_ERROR(backend_.composite_forward(composite, samples, rays, sample_density_.handle,
                                                    sample_rgb_.handle, out));
  double color = 0, depth = 0;
  const bool exposure = exposure_.active(steps_);
  if (exposure) {
    ORBEEZ_RETURN_IF_ERROR(exposure_color_loss(rays, color));
  } else {
    ORBEEZ_RETURN_IF_ERROR(backend_.color_loss(options_.loss, ray_rgb_.handle, target_rgba_.handle, rays,
                                               d_ray_rgb_.handle, color));
  }
  if (use_depth) {
    ORBEEZ_RETURN_IF_ERROR(backend_.depth_loss(options_.loss, options_.depth_weight, ray_depth_.handle,
                                               target_depth_.handle, rays, d_ray_depth_.handle, depth));
  }
  loss = color + depth;

  if (marched.sample_count > 0) {
    ORBEEZ_RETURN_IF_ERROR(backend_.composite_backward(composite, samples, rays, sample_density_.handle,
                                                       sample_rgb_.handle, out, d_ray_rgb_.handle,
                                                       use_depth ? d_ray_depth_.handle : BufferHandle{},
                                                       d_density_.handle, d_rgb_.handle));
    const bool distortion = options_.distortion_weight > 0;
    const bool opacity_prior = options_.opacity_prior_weight > 0 && steps_ >= options_.opacity_prior_start_step;
    const bool near_scale = options_.near_gradient_scale_m > 0;
    if (distortion || opacity_prior || (near_scale && !near_on_device_)) {
      double extra = 0;
      ORBEEZ_RETURN_IF_ERROR(add_host_density_gradients(rays, marched.sample_count, composite, distortion,
                                                        opacity_prior, near_scale && !near_on_device_, extra));
      loss += extra;
    }
    if (near_scale && near_on_device_) {
      // Last, as on the host: it scales each sample's whole dL/dsigma and dL/dcolour.
      ORBEEZ_RETURN_IF_ERROR(ensure(near_factor_, 4));
      const auto t0 = static_cast<float>(options_.near_gradient_scale_m * world_to_field_.scale);
      const Status scaled = backend_.scale_near_gradients(samples, marched.sample_count, t0, d_density_.handle,
                                                          d_rgb_.handle, near_factor_.handle);
      if (scaled.code() == sdk::StatusCode::unimplemented) {
        near_on_device_ = false;
        double none = 0;
        ORBEEZ_RETURN_IF_ERROR(
            add_host_density_gradients(rays, marched.sample_count, composite, false, false, true, none));
      } else {
        ORBEEZ_RETURN_IF_ERROR(scaled);
        near_factor_pending_ = true;
      }
    }
    ORBEEZ_RETURN_IF_ERROR(backend_.fill_zero(gradients_.handle, 0, layout_.total * sizeof(float)));
    if (refiner_.active(steps_) || extrinsic_.active(steps_)) {
      ORBEEZ_RETURN_IF_ERROR(refine_poses_backward(samples, rays, query));  // field gradients too
    } else {
      ORBEEZ_RETURN_IF_ERROR(backend_.field_backward(options_.field, params_.handle, query, d_density_.handle,
                                                     d_rgb_.handle, workspace_, gradients_.handle));
    }
    // Adam, lr 1e-2 with step decay; L2 1e-6 on the MLP weights only (instant-ngp).
    ++adam_steps_;
    sdk::AdamConfig adam;
    adam.learning_rate = learning_rate_at(steps_);
    adam.l2 = 0.0f;
    ORBEEZ_RETURN_IF_ERROR(backend_.adam_step(adam, params_.handle, gradients_.handle, adam_m_.handle,
                                              adam_v_.handle, 0, layout_.hash_count, adam_steps_));
    adam.l2 = options_.l2;
    ORBEEZ_RETURN_IF_ERROR(backend_.adam_step(adam, params_.handle, gradients_.handle, adam_m_.handle,
                                              adam_v_.handle, layout_.hash_count, layout_.mlp_count, adam_steps_));
    if (exposure) {
      ORBEEZ_RETURN_IF_ERROR(collect_exposure_gradients());
      exposure_.step();  // from this step's gradients, as the field's Adam step
    }
    // Ray-casting triangulation (Sec. IV-C): count high-weight samples per cell.
    ORBEEZ_RETURN_IF_ERROR(backend_.triangulation_accumulate(grid_, counters_.handle, samples, weights_.handle,
                                                             marched.sample_count, options_.triangulation_weight));
  }
  ++steps_;
  // Keep the samples per step near the target (instant-ngp): rays scale with the measured
  // samples per ray; a full sample buffer means too many rays.
  last_samples_ = marched.sample_count;
  double next = rays_per_step_;
  if (marched.capacity_reached) {
    next *= 0.75;
  } else if (marched.sample_count > 0) {
    const double ratio = static_cast<double>(options_.target_samples) / marched.sample_count;
    next *= std::clamp(ratio, 0.5, 2.0);
  } else {
    next *= 2.0;
  }
  rays_per_step_ = std::clamp(next, static_cast<double>(options_.min_rays), static_cast<double>(options_.max_rays));

  if (steps_ % options_.occupancy_interval == 0) ORBEEZ_RETURN_IF_ERROR(update_occupancy());
  return Status::ok();
}

// The colour loss through the keyframes' corrections (keyframe_exposure.h). The backend's loss
// kernel runs on C' = g C + b (a scratch buffer: composite_backward reads the uncorrected
// composite from ray_rgb_), so any LossKind applies; dL/dC' then becomes dL/dC = g dL/dC' for
// composite_backward, and dL/d(s, b) is kept for the keyframes' Adam step: on the backend
// (color_affine_*, SDK 1.5), or on the host after downloading the rays' colours and gradients.
Status NerfEngine::exposure_color_loss(std::uint32_t rays, double& loss) {
  ORBEEZ_RETURN_IF_ERROR(ensure(corrected_rgb_, rays * 12ull));
  if (affine_on_device_) {
    // On the backend (SDK 1.5): only the frames' (g, b) go up and their gradient sums come back
    // (collect_exposure_gradients, before the Adam step). Buffer frames repeat records (the
    // training order weights the newest keyframes up): each carries its record's correction.
    const auto frames = static_cast<std::uint32_t>(frame_record_.size());
    host_frame_affine_.assign(6ull * frames, 0.0f);
    for (std::uint32_t f = 0; f < frames; ++f) {
      float* a = host_frame_affine_.data() + 6ull * f;
      const std::uint32_t record = frame_record_[f];
      if (record >= exposure_.size()) {
        a[0] = a[1] = a[2] = 1.0f;  // identity
        continue;
      }
      const ExposureCorrection& e = exposure_.correction(record);
      const Eigen::Vector3d gain = e.gain();
      for (int c = 0; c < 3; ++c) {
        a[c] = static_cast<float>(gain[c]);
        a[3 + c] = static_cast<float>(e.bias[c]);
      }
    }
    ORBEEZ_RETURN_IF_ERROR(ensure(frame_affine_, host_frame_affine_.size() * 4));
    ORBEEZ_RETURN_IF_ERROR(ensure(d_frame_affine_, host_frame_affine_.size() * 4));
    ORBEEZ_RETURN_IF_ERROR(ensure(frame_rays_, frames * 4ull));
    if (frames > 0)
      ORBEEZ_RETURN_IF_ERROR(
          backend_.upload(frame_affine_.handle, 0, host_frame_affine_.data(), host_frame_affine_.size() * 4));
    const sdk::ColorAffine affine{ray_rgb_.handle, ray_frame_index_.handle, frame_affine_.handle, rays, frames};
    const Status forward = backend_.color_affine_forward(affine, corrected_rgb_.handle);
    if (forward.code() == sdk::StatusCode::unimplemented) {
      affine_on_device_ = false;  // a pre-1.5 backend: the host path below from now on
    } else {
      ORBEEZ_RETURN_IF_ERROR(forward);
      ORBEEZ_RETURN_IF_ERROR(backend_.color_loss(options_.loss, corrected_rgb_.handle, target_rgba_.handle, rays,
                                                 d_ray_rgb_.handle, loss));
      // Ray counts only feed the prior's (n_k / N) share: without a prior they are not asked for.
      const bool counts = options_.keyframe_exposure.prior_weight > 0;
      ORBEEZ_RETURN_IF_ERROR(backend_.color_affine_backward(
          affine, d_ray_rgb_.handle,
          sdk::ColorAffineGradients{d_frame_affine_.handle, counts ? frame_rays_.handle : BufferHandle{}}));
      // Read back before this step's Adam step; a step that marched no sample takes no Adam step,
      // and its sums are overwritten by the next one (the host path kept them for it: both are
      // gradients of a step the field did not take).
      affine_frames_ = frames;
      affine_rays_ = rays;
      exposure_sums_pending_ = true;
      return Status::ok();
    }
  }
  host_ray_rgb_.resize(3ull * rays);
  host_d_ray_rgb_.resize(3ull * rays);
  host_ray_record_.resize(rays);
  ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_rgb_.handle, 0, host_ray_rgb_.data(), host_ray_rgb_.size() * 4));
  ORBEEZ_RETURN_IF_ERROR(
      backend_.download(ray_frame_index_.handle, 0, host_ray_record_.data(), host_ray_record_.size() * 4));
  // Buffer frames -> keyframe records (the training order repeats the newest keyframes).
  for (auto& f : host_ray_record_) f = f < frame_record_.size() ? frame_record_[f] : ~0u;
  exposure_.apply(host_ray_record_, host_ray_rgb_, host_corrected_rgb_);
  ORBEEZ_RETURN_IF_ERROR(
      backend_.upload(corrected_rgb_.handle, 0, host_corrected_rgb_.data(), host_corrected_rgb_.size() * 4));
  ORBEEZ_RETURN_IF_ERROR(backend_.color_loss(options_.loss, corrected_rgb_.handle, target_rgba_.handle, rays,
                                             d_ray_rgb_.handle, loss));
  ORBEEZ_RETURN_IF_ERROR(backend_.download(d_ray_rgb_.handle, 0, host_d_ray_rgb_.data(), host_d_ray_rgb_.size() * 4));
  exposure_.backward(host_ray_record_, host_ray_rgb_, host_d_ray_rgb_);
  return backend_.upload(d_ray_rgb_.handle, 0, host_d_ray_rgb_.data(), host_d_ray_rgb_.size() * 4);
}

Status NerfEngine::collect_exposure_gradients() {
  if (!exposure_sums_pending_) return Status::ok();
  exposure_sums_pending_ = false;
  const bool counts = options_.keyframe_exposure.prior_weight > 0;
  host_d_frame_affine_.resize(6ull * affine_frames_);
  host_frame_rays_.resize(counts ? affine_frames_ : 0);
  if (affine_frames_ > 0) {
    ORBEEZ_RETURN_IF_ERROR(backend_.download(d_frame_affine_.handle, 0, host_d_frame_affine_.data(),
                                             host_d_frame_affine_.size() * 4));
    if (counts)
      ORBEEZ_RETURN_IF_ERROR(
          backend_.download(frame_rays_.handle, 0, host_frame_rays_.data(), host_frame_rays_.size() * 4));
  }
  exposure_.add_frame_gradients(frame_record_, host_d_frame_affine_, host_frame_rays_, affine_rays_);
  return Status::ok();
}

// The distortion loss needs every sample of a ray in order with its density, and the opacity prior
// (opacity_prior.h) the ray's samples for its opacity; composite_backward's interface (per-ray
// dL/drgb, dL/ddepth) can carry neither, so both run on the host between composite_backward and
// field_backward, in one round trip: download dL/dsigma and only what the terms read (t:
// distortion, gradient scaling; the ray ranges, dt, sigma: distortion, prior), add each term's
// weight * dL/dsigma (distortion first), upload dL/dsigma. On gpu_cpu the transfers are copies of
// ~1 MB per step at 64 Ki samples. The near-camera gradient scaling (near_gradient_scale.h) comes
// last, so it scales each sample's whole dL/dsigma (colour, distortion and prior terms) and its
// dL/dcolour (downloaded and uploaded for it only).
Status NerfEngine::add_host_density_gradients(std::uint32_t rays, std::uint32_t sample_count,
                                              const sdk::CompositeConfig& composite, bool distortion,
                                              bool opacity_prior, bool near_scale, double& loss) {
  loss = 0;
  host_d_density_.resize(sample_count);
  if (distortion || near_scale) {
    host_t_.resize(sample_count);
    ORBEEZ_RETURN_IF_ERROR(backend_.download(sample_t_.handle, 0, host_t_.data(), sample_count * 4ull));
  }
  if (distortion || opacity_prior) {
    host_ranges_.resize(2ull * rays);
    host_dt_.resize(sample_count);
    host_density_.resize(sample_count);
    ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_ranges_.handle, 0, host_ranges_.data(), host_ranges_.size() * 4ull));
    ORBEEZ_RETURN_IF_ERROR(backend_.download(sample_dt_.handle, 0, host_dt_.data(), sample_count * 4ull));
    ORBEEZ_RETURN_IF_ERROR(backend_.download(sample_density_.handle, 0, host_density_.data(), sample_count * 4ull));
  }
  ORBEEZ_RETURN_IF_ERROR(backend_.download(d_density_.handle, 0, host_d_density_.data(), sample_count * 4ull));
  if (distortion) {
    std::uint64_t counted = 0;
    last_distortion_loss_ = distortion_loss_batch(host_t_.data(), host_dt_.data(), host_density_.data(),
                                                  host_ranges_.data(), rays, composite.min_transmittance,
                                                  options_.distortion_weight, host_d_density_.data(), &counted,
                                                  options_.distortion_normalization);
    last_counted_fraction_ = sample_count > 0 ? static_cast<double>(counted) / sample_count : 0.0;
    loss += last_distortion_loss_;
  }
  if (opacity_prior) {
    last_opacity_prior_loss_ = opacity_prior_batch(options_.opacity_prior, host_dt_.data(), host_density_.data(),
                                                   host_ranges_.data(), rays, composite.min_transmittance,
                                                   options_.opacity_prior_weight, host_d_density_.data(),
                                                   &last_training_opacity_);
    loss += last_opacity_prior_loss_;
  }
  if (near_scale) {
    // t: field units from the ray's origin, the training (colour) camera's centre.
    host_d_sample_rgb_.resize(3ull * sample_count);
    ORBEEZ_RETURN_IF_ERROR(backend_.download(d_rgb_.handle, 0, host_d_sample_rgb_.data(), sample_count * 12ull));
    last_near_gradient_factor_ =
        scale_near_gradients(host_t_.data(), sample_count, options_.near_gradient_scale_m, world_to_field_.scale,
                             host_d_density_.data(), host_d_sample_rgb_.data());
    ORBEEZ_RETURN_IF_ERROR(backend_.upload(d_rgb_.handle, 0, host_d_sample_rgb_.data(), sample_count * 12ull));
  }
  return backend_.upload(d_density_.handle, 0, host_d_density_.data(), sample_count * 4ull);
}

// instant-ngp's density-grid update: during warm-up every cell gets a fresh density sample;
// afterwards occupancy_samples (instant-ngp: a quarter) of the cells uniformly plus as many
// among the occupied ones. Its cost is a density-only field pass over those samples, so with
// fewer training samples per step than instant-ngp's 256Ki the same update is a larger share of
// the step time (at 64Ki: 1Mi update samples per 16 steps = one per training sample).
Status NerfEngine::update_occupancy() {
  const std::uint64_t cells = sdk::occupancy_cells(grid_);
  std::uint32_t uniform = 0, occupied = 0;
  if (steps_ <= options_.occupancy_warmup) {
    uniform = static_cast<std::uint32_t>(cells);
  } else {
    // instant-ngp: a quarter of the cells uniformly and a quarter among the occupied ones
    // (occupancy_samples 0.25).
    uniform = static_cast<std::uint32_t>(std::max<double>(1.0, static_cast<double>(cells) * options_.occupancy_samples));
    occupied = uniform;
  }
  const std::size_t n = static_cast<std::size_t>(uniform) + occupied;
  ORBEEZ_RETURN_IF_ERROR(ensure(occ_positions_, n * 12));
  ORBEEZ_RETURN_IF_ERROR(ensure(occ_cells_, n * 4));
  ORBEEZ_RETURN_IF_ERROR(ensure(occ_density_, n * 4));
  std::uint32_t count = 0;
  ORBEEZ_RETURN_IF_ERROR(backend_.occupancy_sample_cells(grid_, uniform, occupied, mix_seed(options_.seed, 3 * steps_ + 2),
                                                         occ_positions_.handle, occ_cells_.handle, count));
  if (count > 0) {
    const sdk::FieldQuery q{occ_positions_.handle, BufferHandle{}, count, true};
    ORBEEZ_RETURN_IF_ERROR(backend_.field_forward(options_.field, params_.handle, q,
                                                  sdk::FieldOutput{occ_density_.handle, BufferHandle{}},
                                                  sdk::WorkspaceHandle{}));
  }
  sdk::OccupancyUpdateConfig u;
  u.decay = options_.occupancy_decay;
  u.opacity_threshold = options_.occupancy_threshold;
  ORBEEZ_RETURN_IF_ERROR(backend_.occupancy_update(grid_, u, occ_cells_.handle, occ_density_.handle, count));
  update_clip_mask();
  return finalize_occupancy(options_.adaptive_occupancy_threshold);
}

Status NerfEngine::finalize_occupancy(bool adaptive) {
  const std::uint64_t cells = sdk::occupancy_cells(grid_);
  sdk::OccupancyFinalizeConfig config;
  // instant-ngp marks a cell occupied above min(0.01 opacity per minimal step, the grid's mean
  // density): with the fixed threshold alone a young field whose density is still ~exp(0) = 1
  // everywhere empties the whole grid at the first update and no ray is ever sampled again. The
  // mean runs over the cells that can be occupied: counting the clipped ones as empty would lower
  // the threshold with the clipped share and let fog in (plane test: 73 % clipped gave 1.5x the
  // samples per ray). Without the adaptive threshold occupancy_update's fixed-threshold bits stay
  // and are only masked and counted (the occupied_fraction stat).
  config.adaptive = adaptive;
  config.sigma_threshold = occupancy_sigma_threshold();
  if (options_.occupancy_late_threshold > 0 && steps_ >= options_.occupancy_late_step)
    config.sigma_floor = options_.occupancy_late_threshold / sdk::MarchConfig{}.min_step;
  sdk::OccupancyFinalizeResult result;
  if (occupancy_on_device_) {
    ORBEEZ_RETURN_IF_ERROR(sync_empty_masks());
    const Status s = backend_.occupancy_finalize(grid_, config, have_keep_empty_ ? keep_empty_bits_.handle : BufferHandle{},
                                                 have_mean_excluded_ ? mean_excluded_bits_.handle : BufferHandle{},
                                                 result);
    if (s.code() == sdk::StatusCode::unimplemented) {
      occupancy_on_device_ = false;
    } else {
      ORBEEZ_RETURN_IF_ERROR(s);
    }
  }
  if (!occupancy_on_device_) ORBEEZ_RETURN_IF_ERROR(finalize_occupancy_on_host(config, result));
  occupied_fraction_ = static_cast<double>(result.occupied_cells) / static_cast<double>(cells);
  if (host_ && adaptive) {
    ORBEEZ_LOG(*host_, debug,
               "occupancy update at step " << steps_ << ": mean density " << result.mean_density << ", threshold "
                                           << result.threshold << ", " << 100.0 * occupied_fraction_
                                           << "% occupied, last step " << last_samples_ << " samples from "
                                           << rays_per_step_ << " rays");
  }
  return Status::ok();
}

// The same arithmetic as gpu_cpu's occupancy_finalize, for backends built before SDK 1.5: the
// density grid comes to the host every update (the round trip the kernel avoids).
Status NerfEngine::finalize_occupancy_on_host(const sdk::OccupancyFinalizeConfig& config,
                                              sdk::OccupancyFinalizeResult& result) {
  result = sdk::OccupancyFinalizeResult{};
  std::vector<float> density;
  std::vector<std::uint8_t> bits;
  if (config.adaptive) {
    ORBEEZ_RETURN_IF_ERROR(download_grid(density, bits));
  } else {
    // Masks and counts only: the bits (cells / 8 bytes) are all it reads.
    bits.resize(sdk::occupancy_cells(grid_) / 8);
    ORBEEZ_RETURN_IF_ERROR(backend_.download(grid_.bitfield, 0, bits.data(), bits.size()));
  }
  if (config.adaptive) {
    double sum = 0;
    const bool clipped = outside_cells_.size() == density.size();
    for (std::size_t i = 0; i < density.size(); ++i)
      if (!clipped || !outside_cells_[i]) sum += density[i];
    const std::size_t counted = density.size() - (clipped ? outside_count_ : 0);
    result.mean_density = sum / static_cast<double>(std::max<std::size_t>(1, counted));
    result.threshold =
        std::max(std::min(config.sigma_threshold, static_cast<float>(result.mean_density)), config.sigma_floor);
    std::fill(bits.begin(), bits.end(), 0);
    for (std::size_t i = 0; i < density.size(); ++i)
      if (density[i] > result.threshold) bits[i / 8] |= static_cast<std::uint8_t>(1u << (i % 8));
  }
  bool masked = false;
  const std::vector<std::uint8_t> empty = empty_cell_bits(masked);
  if (masked)
    for (std::size_t i = 0; i < bits.size(); ++i) bits[i] &= static_cast<std::uint8_t>(~empty[i]);
  for (std::uint8_t byte : bits) result.occupied_cells += static_cast<std::uint64_t>(__builtin_popcount(byte));
  if (!config.adaptive && !masked) return Status::ok();
  return backend_.upload(grid_.bitfield, 0, bits.data(), bits.size());
}

Status NerfEngine::sync_empty_masks() {
  if (!empty_masks_dirty_) return Status::ok();
  const std::size_t cells = sdk::occupancy_cells(grid_);
  const bool clipped = outside_cells_.size() == cells;
  bool any = false;
  std::vector<std::uint8_t> keep = empty_cell_bits(any);
  have_keep_empty_ = any;
  if (any) {
    ORBEEZ_RETURN_IF_ERROR(ensure(keep_empty_bits_, keep.size()));
    ORBEEZ_RETURN_IF_ERROR(backend_.upload(keep_empty_bits_.handle, 0, keep.data(), keep.size()));
  }
  have_mean_excluded_ = clipped && outside_count_ > 0;
  if (have_mean_excluded_) {
    std::fill(keep.begin(), keep.end(), 0);
    for (std::size_t i = 0; i < cells; ++i)
      if (outside_cells_[i]) keep[i / 8] |= static_cast<std::uint8_t>(1u << (i % 8));
    ORBEEZ_RETURN_IF_ERROR(ensure(mean_excluded_bits_, keep.size()));
    ORBEEZ_RETURN_IF_ERROR(backend_.upload(mean_excluded_bits_.handle, 0, keep.data(), keep.size()));
  }
  empty_masks_dirty_ = false;  // only once both are on the backend: a failed upload retries
  return Status::ok();
}

// ---------------------------------------------------------------------------------------------
// Output

// One batch of render rays (ray_origins_/ray_directions_, n of them) -> ray_rgb_, ray_depth_,
// ray_opacity_. The backend's render_rays marches, evaluates and composites in rounds and retires
// rays at low transmittance (the same image as the reference path at a fraction of the samples in
// a room, where a ray otherwise samples every occupied cell to the far wall); backends without it
// (unimplemented) and render_in_rounds: false take the reference path, march_rays ->
// field_forward -> composite_forward, which halves n when the sample buffer overflows (the caller
// re-generates the rays of the shorter batch).
Status NerfEngine::render_batch(const sdk::MarchConfig& march, const sdk::CompositeConfig& composite,
                                std::uint32_t& n, bool& rendered) {
  rendered = false;
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_rgb_, n * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_depth_, n * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_opacity_, n * 4ull));
  const sdk::RayBatch rays{ray_origins_.handle, ray_directions_.handle, n};
  if (options_.render_in_rounds && backend_renders_) {
    sdk::RenderConfig rc;
    rc.march = march;
    rc.composite = composite;
    // ~4 samples per ray in the first round, up to 16 as rays retire (instant-ngp's schedule).
    rc.round_samples = std::max<std::uint32_t>(4u * n, 1u << 12);
    sdk::RenderStats stats;
    const Status s = backend_.render_rays(options_.field, params_.handle, grid_, rc, rays,
                                          sdk::RenderOutput{ray_rgb_.handle, ray_depth_.handle, ray_opacity_.handle},
                                          stats);
    if (s.is_ok()) {
      render_samples_ += stats.samples;
      render_rays_ += n;
      rendered = true;
      return Status::ok();
    }
    if (s.code() != sdk::StatusCode::unimplemented) return s;
    backend_renders_ = false;
    if (host_) ORBEEZ_LOG(*host_, info, "compute backend has no render_rays (" << s.message() << "); rendering by march -> field -> composite");
  }
  const std::uint32_t capacity = std::max<std::uint32_t>(options_.target_samples, 16u * n);
  sdk::SampleBatch samples;
  sdk::MarchResult marched;
  bool retry = false;
  ORBEEZ_RETURN_IF_ERROR(march_into_buffers(march, n, capacity, true, samples, marched, retry));
  if (retry) return Status::ok();  // too many samples for the buffer: fewer rays (n was halved)
  if (marched.sample_count > 0) {
    const sdk::FieldQuery q{sample_positions_.handle, sample_directions_.handle, marched.sample_count, false};
    ORBEEZ_RETURN_IF_ERROR(backend_.field_forward(options_.field, params_.handle, q,
                                                  sdk::FieldOutput{sample_density_.handle, sample_rgb_.handle},
                                                  sdk::WorkspaceHandle{}));
  }
  // Rays without samples composite to the background (ranges of count 0).
  const sdk::CompositeOutput out{ray_rgb_.handle, ray_depth_.handle, ray_opacity_.handle, weights_.handle};
  ORBEEZ_RETURN_IF_ERROR(
      backend_.composite_forward(composite, samples, n, sample_density_.handle, sample_rgb_.handle, out));
  render_samples_ += marched.sample_count;
  render_rays_ += n;
  rendered = true;
  return Status::ok();
}

Status NerfEngine::march_into_buffers(const sdk::MarchConfig& march, std::uint32_t& n, std::uint32_t capacity,
                                      bool with_rgb, sdk::SampleBatch& samples, sdk::MarchResult& marched,
                                      bool& retry) {
  retry = false;
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_ranges_, n * 8ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_positions_, capacity * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_directions_, capacity * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_t_, capacity * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_dt_, capacity * 4ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(sample_density_, capacity * 4ull));
  if (with_rgb) {
    ORBEEZ_RETURN_IF_ERROR(ensure(sample_rgb_, capacity * 12ull));
    ORBEEZ_RETURN_IF_ERROR(ensure(weights_, capacity * 4ull));
  }
  samples = sdk::SampleBatch{sample_positions_.handle, sample_directions_.handle, sample_t_.handle,
                             sample_dt_.handle,        ray_ranges_.handle,        capacity};
  const sdk::RayBatch rays{ray_origins_.handle, ray_directions_.handle, n};
  ORBEEZ_RETURN_IF_ERROR(backend_.march_rays(grid_, march, rays, samples, marched));
  if (marched.capacity_reached && n > 1) {
    n = std::max<std::uint32_t>(1, n / 2);
    retry = true;
  }
  return Status::ok();
}

namespace {
constexpr std::uint32_t kDepthChunk = 4096;         // rays per chunk of a density pass
constexpr std::uint32_t kDepthFirstRound = 32;  // samples per ray of its first round
// The per-ray sample limit grows x1.5 a round (rounded up to 16): a ray evaluates at most ~1.5x
// the samples up to its termination, and the prefixes re-marched add up to ~3x one march.
std::uint32_t next_depth_limit(std::uint32_t limit) { return (limit + limit / 2 + 15) / 16 * 16; }
}  // namespace

// Depth pass: march, density-only field, then composite on the host (composite_forward's float
// operations in its order: alpha = 1 - exp(-sigma dt), w = T alpha, weights 0 once T is below
// min_transmittance), so each ray's weights are at hand for the median. The colour net is
// skipped. With render_in_rounds the rays go in rounds with early ray termination: round k marches
// each alive ray up to ~32 * 1.5^k samples (max_samples_per_ray at most), evaluates only the samples
// it had not evaluated before, and retires the ray once T < min_transmittance or its march ended.
// The march has no jitter, so a ray's first m samples do not depend on the limit and every ray
// gets exactly the samples, weights and opacity of one unlimited pass (render_in_rounds: false,
// one round), only the samples behind its termination are not evaluated; re-marching the prefix
// costs marching only. A ray also retires once its
// opacity reaches stop_opacity (> 1: never): its samples up to that round are kept, so the
// median (first crossing of 1/2) and the opacity test against a level <= stop_opacity come out
// as in the full pass, while the opacity itself then stops growing there.
Status NerfEngine::density_batch(const sdk::RayFrame& frame, std::size_t first, std::uint32_t n, float stop_opacity,
                                 DensityBatch& out) {
  sdk::MarchConfig march = march_config(false);
  const std::uint32_t max_samples = std::max<std::uint32_t>(1, march.max_samples_per_ray);
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_origins_, n * 12ull));
  ORBEEZ_RETURN_IF_ERROR(ensure(ray_directions_, n * 12ull));
  ORBEEZ_RETURN_IF_ERROR(
      backend_.camera_rays(frame, static_cast<std::uint32_t>(first), n, sdk::RayBatch{ray_origins_.handle, ray_directions_.handle, n}));
  // The chunk's rays stay on the host so each round uploads the alive ones.
  std::vector<float> origins(3ull * n), directions(3ull * n);
  ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_origins_.handle, 0, origins.data(), origins.size() * 4));
  ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_directions_.handle, 0, directions.data(), directions.size() * 4));
  const float min_transmittance = sdk::CompositeConfig{}.min_transmittance;
  // Bounds the sample buffers: a round of m rays with limit L holds at most m * L samples.
  const std::uint64_t buffer_samples = std::max<std::uint64_t>(options_.target_samples, 256ull * kDepthChunk);

  std::vector<float> T(n, 1.0f);
  out.opacity.assign(n, 0.0f);
  std::vector<std::uint32_t> evaluated(n, 0);
  // The evaluated samples of all rounds, ray after ray within a round; seg_* say where.
  std::vector<float> all_t, all_dt, all_w;
  std::vector<std::uint32_t> seg_ray, seg_first, seg_count;
  std::vector<std::uint32_t> alive(n), next_alive;
  for (std::uint32_t r = 0; r < n; ++r) alive[r] = r;
  std::uint32_t limit = options_.render_in_rounds ? std::min(kDepthFirstRound, max_samples) : max_samples;
  std::vector<std::uint32_t> ranges;
  std::vector<float> t, dt, positions, new_positions, sigma;
  while (!alive.empty()) {
    march.max_samples_per_ray = limit;
    next_alive.clear();
    const auto per_batch = static_cast<std::uint32_t>(std::max<std::uint64_t>(1, buffer_samples / limit));
    for (std::size_t a0 = 0; a0 < alive.size(); a0 += per_batch) {
      std::uint32_t m = static_cast<std::uint32_t>(std::min<std::size_t>(per_batch, alive.size() - a0));
      std::vector<float> o(3ull * m), d(3ull * m);
      for (std::uint32_t i = 0; i < m; ++i)
        for (int k = 0; k < 3; ++k) {
          o[3 * i + k] = origins[3ull * alive[a0 + i] + k];
          d[3 * i + k] = directions[3ull * alive[a0 + i] + k];
        }
      ORBEEZ_RETURN_IF_ERROR(backend_.upload(ray_origins_.handle, 0, o.data(), o.size() * 4));
      ORBEEZ_RETURN_IF_ERROR(backend_.upload(ray_directions_.handle, 0, d.data(), d.size() * 4));
      // Each ray gives at most `limit` samples: m * limit never overflows.
      const auto capacity = static_cast<std::uint32_t>(static_cast<std::uint64_t>(m) * limit);
      sdk::SampleBatch samples;
      sdk::MarchResult marched;
      bool retry = false;
      ORBEEZ_RETURN_IF_ERROR(march_into_buffers(march, m, capacity, false, samples, marched, retry));
      if (retry) return Status::internal("nerf_map: density pass overflowed a buffer sized for its sample limit");
      const std::uint32_t S = marched.sample_count;
      ranges.resize(2ull * m);
      ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_ranges_.handle, 0, ranges.data(), ranges.size() * 4));
      t.resize(S);
      dt.resize(S);
      positions.resize(3ull * S);
      if (S > 0) {
        ORBEEZ_RETURN_IF_ERROR(backend_.download(sample_t_.handle, 0, t.data(), S * 4ull));
        ORBEEZ_RETURN_IF_ERROR(backend_.download(sample_dt_.handle, 0, dt.data(), S * 4ull));
        ORBEEZ_RETURN_IF_ERROR(backend_.download(sample_positions_.handle, 0, positions.data(), S * 12ull));
      }
      // Only the samples past what earlier rounds evaluated go to the field.
      new_positions.clear();
      const std::size_t base = all_t.size();
      for (std::uint32_t i = 0; i < m; ++i) {
        const std::uint32_t r = alive[a0 + i];
        const std::uint32_t b = ranges[2 * i], c = ranges[2 * i + 1];
        const std::uint32_t fresh_first = std::min(c, evaluated[r]);
        seg_ray.push_back(r);
        seg_first.push_back(static_cast<std::uint32_t>(all_t.size()));
        seg_count.push_back(c - fresh_first);
        for (std::uint32_t k = b + fresh_first; k < b + c; ++k) {
          all_t.push_back(t[k]);
          all_dt.push_back(dt[k]);
          for (int a = 0; a < 3; ++a) new_positions.push_back(positions[3ull * k + a]);
        }
      }
      const auto fresh = static_cast<std::uint32_t>(all_t.size() - base);
      sigma.resize(fresh);
      ORBEEZ_RETURN_IF_ERROR(query_field_on_host(new_positions.data(), nullptr, fresh, sigma.data(), nullptr));
      all_w.resize(all_t.size());
      const std::size_t first_segment = seg_ray.size() - m;
      for (std::uint32_t i = 0; i < m; ++i) {
        const std::size_t sgm = first_segment + i;
        const std::uint32_t r = seg_ray[sgm];
        float Tr = T[r], opacity = out.opacity[r];
        for (std::uint32_t k = seg_first[sgm]; k < seg_first[sgm] + seg_count[sgm]; ++k) {
          if (Tr < min_transmittance) {
            all_w[k] = 0.0f;
            continue;
          }
          const float alpha = 1.0f - std::exp(-sigma[k - base] * all_dt[k]);
          all_w[k] = Tr * alpha;
          opacity += all_w[k];
          Tr *= 1.0f - alpha;
        }
        T[r] = Tr;
        out.opacity[r] = opacity;
        const std::uint32_t c = ranges[2 * i + 1];
        evaluated[r] = std::max(evaluated[r], c);
        // Alive while it can still change: transmittance left, its march not exhausted (fewer
        // samples than the limit means the march ended) and its opacity below stop_opacity.
        if (!(Tr < min_transmittance) && c >= limit && limit < max_samples && opacity < stop_opacity)
          next_alive.push_back(r);
      }
      render_samples_ += fresh;
    }
    alive.swap(next_alive);
    limit = std::min(next_depth_limit(limit), max_samples);
  }
  render_rays_ += n;
  // Flatten: each ray's segments in round order are its samples in marching order.
  std::vector<std::uint32_t> count(n, 0);
  for (std::size_t g = 0; g < seg_ray.size(); ++g) count[seg_ray[g]] += seg_count[g];
  out.ranges.resize(2ull * n);
  std::uint32_t offset = 0;
  for (std::uint32_t r = 0; r < n; ++r) {
    out.ranges[2 * r] = offset;
    out.ranges[2 * r + 1] = 0;
    offset += count[r];
  }
  out.t.resize(offset);
  out.dt.resize(offset);
  out.w.resize(offset);
  for (std::size_t g = 0; g < seg_ray.size(); ++g) {
    const std::uint32_t r = seg_ray[g];
    const std::uint32_t dst = out.ranges[2 * r] + out.ranges[2 * r + 1];
    std::copy_n(all_t.begin() + seg_first[g], seg_count[g], out.t.begin() + dst);
    std::copy_n(all_dt.begin() + seg_first[g], seg_count[g], out.dt.begin() + dst);
    std::copy_n(all_w.begin() + seg_first[g], seg_count[g], out.w.begin() + dst);
    out.ranges[2 * r + 1] += seg_count[g];
  }
  return Status::ok();
}

Status NerfEngine::depth_pass(const sdk::RenderRequest& request, sdk::RenderResult& result) {
  const sdk::Camera& cam = request.camera;
  const std::size_t pixels = static_cast<std::size_t>(cam.width) * cam.height;
  const sdk::RayFrame frame = make_ray_frame(cam, request.T_world_cam, world_to_field_);
  const std::uint32_t chunk = std::min<std::uint32_t>(kDepthChunk, std::max<std::uint32_t>(1, options_.render_chunk));
  // The median and the depth-or-not decision need the opacity up to max(1/2, render_min_opacity)
  // only (depth_early_stop); the mean needs every weight.
  const bool early = options_.depth_early_stop && options_.render_in_rounds && options_.depth_readout == DepthReadout::median;
  const float stop_opacity = early ? std::max(0.5f, options_.render_min_opacity) : 2.0f;
  DensityBatch batch;
  for (std::size_t first = 0; first < pixels;) {
    if (host_ && host_->stop_requested()) return Status::cancelled("nerf_map: render cancelled");
    const auto n = static_cast<std::uint32_t>(std::min<std::size_t>(chunk, pixels - first));
    ORBEEZ_RETURN_IF_ERROR(density_batch(frame, first, n, stop_opacity, batch));
    for (std::uint32_t i = 0; i < n; ++i) {
      const std::size_t p = first + i;
      const float opacity = batch.opacity[i];
      result.opacity.data()[p] = std::clamp(opacity, 0.0f, 1.0f);
      if (!request.want_depth || opacity < options_.render_min_opacity) continue;
      const std::uint32_t b = batch.ranges[2 * i], c = batch.ranges[2 * i + 1];
      float d = 0.0f;
      if (options_.depth_readout == DepthReadout::median && opacity >= 0.5f) {
        depth_at_opacity(batch.t.data() + b, batch.dt.data() + b, batch.w.data() + b, c, 0.5f, d);
      } else {
        double wt = 0.0;
        for (std::uint32_t k = b; k < b + c; ++k) wt += static_cast<double>(batch.w[k]) * batch.t[k];
        d = static_cast<float>(wt / opacity);
      }
      const int u = static_cast<int>(p % cam.width), v = static_cast<int>(p / cam.width);
      const double z = d / world_to_field_.scale * cam.ray_direction(Eigen::Vector2d(u, v)).z();
      if (request.max_depth <= 0 || z <= request.max_depth) result.depth.data()[p] = static_cast<float>(z);
    }
    first += n;
  }
  return Status::ok();
}

Status NerfEngine::readout_pass(const sdk::RenderRequest& request, const sdk::Camera& cam, const sdk::SE3& T_world_cam,
                                bool want_color, sdk::RenderResult& result, bool& supported) {
  supported = true;
  const std::size_t pixels = static_cast<std::size_t>(cam.width) * cam.height;
  const sdk::RayFrame frame = make_ray_frame(cam, T_world_cam, world_to_field_);
  sdk::RenderConfig rc;
  // To the grid's end, as density_batch: render() sends no max_depth request down this path.
  rc.march = march_config(false);
  std::copy(options_.background.begin(), options_.background.end(), rc.composite.background);
  sdk::RenderReadout readout;
  readout.level = 0.5f;
  readout.density_only = !want_color;
  // Colour needs every weight; the median and the depth-or-not test need the opacity up to
  // max(1/2, render_min_opacity) only (depth_early_stop, as depth_pass).
  readout.stop_opacity =
      !want_color && options_.depth_early_stop ? std::max(0.5f, options_.render_min_opacity) : 2.0f;
  const std::uint32_t chunk = std::max<std::uint32_t>(1, options_.render_chunk);
  std::vector<float> rgb, level_depth, opacity;
  for (std::size_t first = 0; first < pixels;) {
    if (host_ && host_->stop_requested()) return Status::cancelled("nerf_map: render cancelled");
    const auto n = static_cast<std::uint32_t>(std::min<std::size_t>(chunk, pixels - first));
    ORBEEZ_RETURN_IF_ERROR(ensure(ray_origins_, n * 12ull));
    ORBEEZ_RETURN_IF_ERROR(ensure(ray_directions_, n * 12ull));
    ORBEEZ_RETURN_IF_ERROR(ensure(ray_opacity_, n * 4ull));
    ORBEEZ_RETURN_IF_ERROR(ensure(ray_level_depth_, n * 4ull));
    if (want_color) ORBEEZ_RETURN_IF_ERROR(ensure(ray_rgb_, n * 12ull));
    const sdk::RayBatch rays{ray_origins_.handle, ray_directions_.handle, n};
    ORBEEZ_RETURN_IF_ERROR(backend_.camera_rays(frame, static_cast<std::uint32_t>(first), n, rays));
    rc.round_samples = std::max<std::uint32_t>(4u * n, 1u << 12);  // as render_batch
    readout.depth_at_level = ray_level_depth_.handle;
    sdk::RenderStats stats;
    const Status s = backend_.render_rays_readout(
        options_.field, params_.handle, grid_, rc, rays,
        sdk::RenderOutput{want_color ? ray_rgb_.handle : BufferHandle{}, BufferHandle{}, ray_opacity_.handle},
        readout, stats);
    if (s.code() == sdk::StatusCode::unimplemented && first == 0) {  // later: the backend's error
      backend_reads_out_ = supported = false;
      if (host_)
        ORBEEZ_LOG(*host_, info, "compute backend has no render_rays_readout (" << s.message()
                                                                                 << "); median depth by a density pass");
      return Status::ok();
    }
    ORBEEZ_RETURN_IF_ERROR(s);
    render_samples_ += stats.samples;
    render_rays_ += n;
    level_depth.resize(n);
    opacity.resize(n);
    ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_level_depth_.handle, 0, level_depth.data(), n * 4ull));
    ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_opacity_.handle, 0, opacity.data(), n * 4ull));
    if (want_color) {
      rgb.resize(3ull * n);
      ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_rgb_.handle, 0, rgb.data(), rgb.size() * 4));
    }
    for (std::uint32_t i = 0; i < n; ++i) {
      const std::size_t p = first + i;
      if (want_color)
        for (int c = 0; c < 3; ++c) result.color.data()[3 * p + c] = std::clamp(rgb[3 * i + c], 0.0f, 1.0f);
      result.opacity.data()[p] = std::clamp(opacity[i], 0.0f, 1.0f);
      if (opacity[i] < options_.render_min_opacity) continue;
      // depth_pass' choice: the crossing where the ray reaches 1/2 (0 when the double sum of its
      // weights just misses it); rays below 1/2 are below render_min_opacity here (render()).
      const float d = level_depth[i];
      const int u = static_cast<int>(p % cam.width), v = static_cast<int>(p / cam.width);
      const double z = d / world_to_field_.scale * cam.ray_direction(Eigen::Vector2d(u, v)).z();
      if (request.max_depth <= 0 || z <= request.max_depth) result.depth.data()[p] = static_cast<float>(z);
    }
    first += n;
  }
  return Status::ok();
}

Status NerfEngine::probe_rays(const sdk::RenderRequest& request, std::vector<RayProbe>& probes) {
  probes.clear();
  const sdk::Camera& cam = request.camera;
  if (!cam.valid()) return Status::invalid_argument("nerf_map: probe camera is invalid");
  if (!finite_pose(request.T_world_cam)) return Status::invalid_argument("nerf_map: probe pose is not finite");
  if (!initialized_) return Status::failed_precondition("nerf_map: no field yet");
  const std::size_t pixels = static_cast<std::size_t>(cam.width) * cam.height;
  probes.resize(pixels);
  const sdk::RayFrame frame = make_ray_frame(cam, request.T_world_cam, world_to_field_);
  const std::uint32_t chunk = kDepthChunk;
  const double to_m = 1.0 / world_to_field_.scale;
  DensityBatch batch;
  for (std::size_t first = 0; first < pixels;) {
    const auto n = static_cast<std::uint32_t>(std::min<std::size_t>(chunk, pixels - first));
    ORBEEZ_RETURN_IF_ERROR(density_batch(frame, first, n, 2.0f, batch));  // every weight
    for (std::uint32_t i = 0; i < n; ++i) {
      RayProbe& p = probes[first + i];
      const std::uint32_t b = batch.ranges[2 * i], c = batch.ranges[2 * i + 1];
      p.opacity = batch.opacity[i];
      for (std::uint32_t k = b; k < b + c; ++k) {
        p.t.push_back(static_cast<float>(batch.t[k] * to_m));
        p.dt.push_back(static_cast<float>(batch.dt[k] * to_m));
        p.w.push_back(batch.w[k]);
      }
    }
    first += n;
  }
  return Status::ok();
}

sdk::Camera NerfEngine::color_camera(const sdk::Camera& camera) const {
  const std::vector<double>& c = options_.color_intrinsics;
  if (c.size() != 6) return camera;
  // Given for a c[4] x c[5] image; a camera of another resolution (a scaled render) scales them.
  sdk::Camera out = camera;
  const double sx = camera.width / c[4], sy = camera.height / c[5];
  out.fx = c[0] * sx;
  out.fy = c[1] * sy;
  // Pixel centres at integer coordinates (camera.h): (c + 0.5) s - 0.5 maps centre to centre.
  out.cx = (c[2] + 0.5) * sx - 0.5;
  out.cy = (c[3] + 0.5) * sy - 0.5;
  return out;
}

Status NerfEngine::render(const sdk::RenderRequest& request, sdk::RenderResult& result) {
  const sdk::Camera& cam = request.camera;
  if (!cam.valid()) {
    return Status::invalid_argument("nerf_map: render camera is invalid (" + std::to_string(cam.width) + "x" +
                                    std::to_string(cam.height) + ", fx " + std::to_string(cam.fx) + ")");
  }
  if (!finite_pose(request.T_world_cam)) return Status::invalid_argument("nerf_map: render pose is not finite");
  const std::size_t pixels = static_cast<std::size_t>(cam.width) * cam.height;
  result = sdk::RenderResult{};
  if (request.want_color) {
    result.color = sdk::FloatImage(cam.width, cam.height, 3);
    for (std::size_t i = 0; i < pixels; ++i)
      for (int c = 0; c < 3; ++c) result.color.data()[3 * i + c] = options_.background[c];
  }
  if (request.want_depth) result.depth = sdk::DepthImage(cam.width, cam.height, 1, 0.0f);
  result.opacity = sdk::FloatImage(cam.width, cam.height, 1, 0.0f);
  if (!initialized_) return Status::ok();  // nothing trained yet: background, opacity 0

  // Colour through the colour camera (color_intrinsics; else the requested one) at the colour
  // camera's pose (T_world_cam * T_depth_color when the extrinsic is learned), by render_rays.
  // Depth and opacity through the requested camera and pose (on 7-Scenes: the depth sensor's):
  // the median needs each ray's weights, so it takes the density pass (depth_pass); the mean
  // comes with the colour when both cameras are the same.
  const bool separate_colour = options_.color_intrinsics.size() == 6 || options_.color_extrinsic.enabled;
  const bool median = options_.depth_readout == DepthReadout::median;
  const sdk::SE3 T_world_color = extrinsic_.color_pose(request.T_world_cam);
  if (!request.want_depth)
    return render_pass(request, color_camera(cam), T_world_color, request.want_color, false, result);
  // render_min_opacity below 1/2 reads the mean (sum w t / opacity) where the opacity stays under
  // 1/2, which the density pass sums in double: that case keeps the density pass.
  if (median && options_.render_in_rounds && backend_renders_ && backend_reads_out_ &&
      options_.render_min_opacity >= 0.5f) {
    // SDK 1.6: the median comes out of the renderer, so one camera needs one pass, and the
    // depth camera's pass is the renderer's (marched once, in rounds) instead of density_batch's.
    // A max_depth clips the colour pass's march (render_pass) but not the depth's: two passes.
    bool supported = true;
    const bool together = request.want_color && !separate_colour && request.max_depth <= 0;
    ORBEEZ_RETURN_IF_ERROR(readout_pass(request, cam, request.T_world_cam, together, result, supported));
    if (supported) {
      if (request.want_color && !together)
        return render_pass(request, color_camera(cam), T_world_color, true, false, result);
      return Status::ok();
    }
  }
  if (request.want_color && (median || separate_colour)) {
    ORBEEZ_RETURN_IF_ERROR(render_pass(request, color_camera(cam), T_world_color, true, false, result));
  }
  if (median) return depth_pass(request, result);
  return render_pass(request, cam, request.T_world_cam, request.want_color && !separate_colour, true, result);
}

Status NerfEngine::render_at_time(const sdk::RenderRequest& request, double timestamp,
                                  sdk::RenderResult& result) {
  ORBEEZ_RETURN_IF_ERROR(render(request, result));
  if (!options_.keyframe_exposure.enabled || !options_.keyframe_exposure_render_at_time ||
      result.color.empty())
    return Status::ok();
  Eigen::Vector3d log_gain, bias;
  if (!exposure_.at_time(timestamp, log_gain, bias)) return Status::ok();
  // The training model C' = exp(s) C + b (keyframe_exposure.h) on the rendered colour, clamped
  // to the range an image has.
  const Eigen::Vector3d gain = log_gain.array().exp().matrix();
  float* rgb = result.color.data();
  const std::size_t pixels = static_cast<std::size_t>(result.color.width()) * result.color.height();
  for (std::size_t i = 0; i < pixels; ++i)
    for (int c = 0; c < 3; ++c)
      rgb[3 * i + c] = static_cast<float>(std::clamp(gain[c] * rgb[3 * i + c] + bias[c], 0.0, 1.0));
  return Status::ok();
}

Status NerfEngine::render_pass(const sdk::RenderRequest& request, const sdk::Camera& cam, const sdk::SE3& T_world_cam,
                               bool want_color, bool want_depth, sdk::RenderResult& result) {
  const std::size_t pixels = static_cast<std::size_t>(cam.width) * cam.height;
  const sdk::RayFrame frame = make_ray_frame(cam, T_world_cam, world_to_field_);
  sdk::MarchConfig march = march_config(false);
  if (request.max_depth > 0) march.t_far = static_cast<float>(request.max_depth * world_to_field_.scale * 2.0);
  sdk::CompositeConfig composite;
  std::copy(options_.background.begin(), options_.background.end(), composite.background);

  std::uint32_t chunk = std::max<std::uint32_t>(1, options_.render_chunk);
  std::vector<float> rgb, depth, opacity;
  std::size_t first = 0;
  while (first < pixels) {
    if (host_ && host_->stop_requested()) return Status::cancelled("nerf_map: render cancelled");
    std::uint32_t n = static_cast<std::uint32_t>(std::min<std::size_t>(chunk, pixels - first));
    ORBEEZ_RETURN_IF_ERROR(ensure(ray_origins_, n * 12ull));
    ORBEEZ_RETURN_IF_ERROR(ensure(ray_directions_, n * 12ull));
    const sdk::RayBatch rays{ray_origins_.handle, ray_directions_.handle, n};
    ORBEEZ_RETURN_IF_ERROR(backend_.camera_rays(frame, static_cast<std::uint32_t>(first), n, rays));
    bool rendered = false;
    ORBEEZ_RETURN_IF_ERROR(render_batch(march, composite, n, rendered));
    chunk = std::min(chunk, n);  // the reference path halves n when its sample buffer overflows
    if (!rendered) continue;     // retry these pixels with the shorter batch
    rgb.resize(3ull * n);
    depth.resize(n);
    opacity.resize(n);
    ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_rgb_.handle, 0, rgb.data(), rgb.size() * 4));
    ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_depth_.handle, 0, depth.data(), depth.size() * 4));
    ORBEEZ_RETURN_IF_ERROR(backend_.download(ray_opacity_.handle, 0, opacity.data(), opacity.size() * 4));
    for (std::uint32_t i = 0; i < n; ++i) {
      const std::size_t p = first + i;
      if (want_color)
        for (int c = 0; c < 3; ++c) result.color.data()[3 * p + c] = std::clamp(rgb[3 * i + c], 0.0f, 1.0f);
      if (!want_depth && request.want_depth) continue;  // the depth pass writes the opacity
      result.opacity.data()[p] = std::clamp(opacity[i], 0.0f, 1.0f);
      if (want_depth && opacity[i] >= options_.render_min_opacity) {
        // Composite depth is sum w_i t_i along the unit ray in field units: normalise by the
        // opacity (expected termination distance given a hit) and convert to z metres.
        const int u = static_cast<int>(p % cam.width), v = static_cast<int>(p / cam.width);
        const double cos_axis = cam.ray_direction(Eigen::Vector2d(u, v)).z();
        const double z = depth[i] / opacity[i] / world_to_field_.scale * cos_axis;
        if (request.max_depth <= 0 || z <= request.max_depth) result.depth.data()[p] = static_cast<float>(z);
      }
    }
    first += n;
  }
  return Status::ok();
}

Status NerfEngine::download_counters(std::vector<std::uint32_t>& counters) {
  if (!initialized_) return Status::failed_precondition("nerf_map: no field yet");
  const std::size_t cells = sdk::occupancy_cells(grid_);
  counters.resize(cells);
  return backend_.download(counters_.handle, 0, counters.data(), cells * 4);
}

Status NerfEngine::download_grid(std::vector<float>& density, std::vector<std::uint8_t>& bitfield) {
  if (!initialized_) return Status::failed_precondition("nerf_map: no field yet");
  const std::size_t cells = sdk::occupancy_cells(grid_);
  density.resize(cells);
  bitfield.resize(cells / 8);
  ORBEEZ_RETURN_IF_ERROR(backend_.download(grid_.density, 0, density.data(), cells * 4));
  return backend_.download(grid_.bitfield, 0, bitfield.data(), cells / 8);
}

// Dense cloud by ray-casting triangulation (Sec. IV-C): cells whose counter reached the
// threshold hold surface; each contributes the density-weighted mean of jittered samples inside
// it (so the point sits on the surface, not at the cell centre), coloured by the field as seen
// from the nearest keyframe, or nothing when the field's density there is below the occupancy
// threshold (a cell the field no longer believes in).
// The host exports a map's cloud and then saves it; save's mesh culling needs the same points. So
// the last cloud is kept and handed out again while the generation it was made at holds (a cloud
// without colours serves only calls without colours).
Status NerfEngine::dense_points(sdk::PointCloud& cloud, bool colors, std::vector<Eigen::Vector3f>* field_positions) {
  cloud = sdk::PointCloud{};
  if (field_positions) field_positions->clear();
  if (!initialized_) return Status::ok();
  if (dense_cache_.valid && dense_cache_.generation == generation_ && (dense_cache_.colors || !colors)) {
    cloud.positions = dense_cache_.cloud.positions;
    if (colors) cloud.colors = dense_cache_.cloud.colors;
    if (field_positions) *field_positions = dense_cache_.field_positions;
    return Status::ok();
  }
  dense_cache_ = DenseCloudCache{};
  ++dense_cloud_passes_;
  std::vector<Eigen::Vector3f> in_field;
  std::vector<std::uint32_t> counters;
  ORBEEZ_RETURN_IF_ERROR(download_counters(counters));
  const int R = grid_.resolution;
  const std::size_t per_cascade = static_cast<std::size_t>(R) * R * R;
  std::vector<std::uint32_t> cells;
  for (std::size_t i = 0; i < counters.size(); ++i) {
    if (counters[i] < options_.triangulation_count) continue;
    const int c = static_cast<int>(i / per_cascade);
    if (c > 0) {
      // Cascades overlap: the inner part of cascade c is cascade c-1's, which is finer.
      const std::size_t local = i % per_cascade;
      const double side = static_cast<double>(1 << c);
      const Eigen::Vector3d centre(0.5 - 0.5 * side + (static_cast<double>(local % R) + 0.5) * side / R,
                                   0.5 - 0.5 * side + (static_cast<double>((local / R) % R) + 0.5) * side / R,
                                   0.5 - 0.5 * side + (static_cast<double>(local / R / R) + 0.5) * side / R);
      if (world_to_field_.inside_cascade(centre, c - 1)) continue;
    }
    cells.push_back(static_cast<std::uint32_t>(i));
  }
  const std::vector<Eigen::Vector3d> centres = camera_centres();
  const std::uint32_t k = std::max<std::uint32_t>(1, options_.export_samples_per_cell);
  // Each cell as S^3 sub-cells of k jittered samples each, a point per sub-cell whose densest
  // sample is occupied (S = 1: one point per cell, as the paper's triangulation marks voxels).
  // The counters choose the cells, so fog outside them never enters; inside a 4.7 cm cell
  // (7-Scenes) the sub-cells follow where the density is.
  const std::uint32_t S = std::max<std::uint32_t>(1, options_.export_subdivisions);
  const std::uint32_t subcells = S * S * S, per_cell = subcells * k;
  const float sigma_threshold = occupancy_sigma_threshold();
  std::mt19937_64 rng(mix_seed(options_.seed, 0xE4407));
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const std::size_t cells_per_chunk = std::max<std::size_t>(1, (1u << 18) / per_cell);
  for (std::size_t begin = 0; begin < cells.size(); begin += cells_per_chunk) {
    const std::size_t end = std::min(cells.size(), begin + cells_per_chunk);
    const std::size_t n = (end - begin) * per_cell;
    std::vector<float> positions(3 * n), directions(3 * n);
    for (std::size_t j = begin; j < end; ++j) {
      const std::uint32_t cell = cells[j];
      const int c = static_cast<int>(cell / per_cascade);
      const std::size_t local = cell % per_cascade;
      const double side = static_cast<double>(1 << c);
      const Eigen::Vector3d corner(0.5 - 0.5 * side + static_cast<double>(local % R) * side / R,
                                   0.5 - 0.5 * side + static_cast<double>((local / R) % R) * side / R,
                                   0.5 - 0.5 * side + static_cast<double>(local / R / R) * side / R);
      const Eigen::Vector3d centre_world = world_to_field_.to_world(corner + Eigen::Vector3d::Constant(0.5 * side / R));
      Eigen::Vector3d view_dir(0, 0, 1);
      double best = 1e300;
      for (const auto& cam : centres) {
        const double d = (cam - centre_world).squaredNorm();
        if (d < best && d > 0) {
          best = d;
          view_dir = (centre_world - cam).normalized();
        }
      }
      const double sub = side / R / S;
      for (std::uint32_t b = 0; b < subcells; ++b) {
        const Eigen::Vector3d sub_corner = corner + sub * Eigen::Vector3d(b % S, (b / S) % S, b / S / S);
        for (std::uint32_t s = 0; s < k; ++s) {
          const std::size_t q = (j - begin) * per_cell + b * k + s;
          const Eigen::Vector3d jitter = k == 1 ? Eigen::Vector3d::Constant(0.5)
                                                : Eigen::Vector3d(unit(rng), unit(rng), unit(rng));
          const Eigen::Vector3d p = sub_corner + jitter * sub;
          for (int a = 0; a < 3; ++a) {
            positions[3 * q + a] = static_cast<float>(p[a]);
            directions[3 * q + a] = static_cast<float>(view_dir[a]);
          }
        }
      }
    }
    std::vector<float> sigma(n), rgb(colors ? 3 * n : 0);
    ORBEEZ_RETURN_IF_ERROR(query_field_on_host(positions.data(), colors ? directions.data() : nullptr, n, sigma.data(),
                                               colors ? rgb.data() : nullptr));
    for (std::size_t j = 0; j < (end - begin) * subcells; ++j) {
      double wsum = 0, wmax = 0;
      Eigen::Vector3d p = Eigen::Vector3d::Zero(), color = Eigen::Vector3d::Zero();
      for (std::uint32_t s = 0; s < k; ++s) {
        const std::size_t q = j * k + s;
        const double w = std::isfinite(sigma[q]) ? sigma[q] : 0.0;
        wmax = std::max(wmax, w);
        wsum += w;
        p += w * Eigen::Vector3d(positions[3 * q], positions[3 * q + 1], positions[3 * q + 2]);
        if (colors) color += w * Eigen::Vector3d(rgb[3 * q], rgb[3 * q + 1], rgb[3 * q + 2]);
      }
      if (wmax <= sigma_threshold || wsum <= 0) continue;
      const Eigen::Vector3d world = world_to_field_.to_world(p / wsum);
      in_field.push_back((p / wsum).cast<float>());
      cloud.positions.push_back(world.cast<float>());
      if (!colors) continue;
      color /= wsum;
      std::array<std::uint8_t, 3> c8{};
      for (int a = 0; a < 3; ++a) c8[a] = static_cast<std::uint8_t>(std::lround(255.0 * std::clamp(color[a], 0.0, 1.0)));
      cloud.colors.push_back(c8);
    }
  }
  dense_cache_.valid = true;
  dense_cache_.colors = colors;
  dense_cache_.generation = generation_;
  dense_cache_.cloud = cloud;
  if (field_positions) *field_positions = in_field;
  dense_cache_.field_positions = std::move(in_field);
  return Status::ok();
}

// The mesh (mesh.h): the density's iso-surface inside the surface cells of the ray-casting
// triangulation (Sec. IV-C: counters at triangulation_count, the cells export_points samples),
// grown by one cell. Measured on 7-Scenes (nerf_map README) against meshing every occupied cell:
// the same completeness, with the fog between the surfaces left out (72 % of the vertices within
// 5 cm of the ground-truth depth instead of 23 %). Then only the triangles within
// mesh_cloud_subcells sub-cells of the dense cloud stay (the grown ring's fog goes: precision 86
// -> 98 % on the 7-Scenes 150 s map). Cascade 0 only: outer cascades hold the far background at
// 2^c times coarser cells.
Status NerfEngine::export_mesh(sdk::TriangleMesh& mesh, IsoSurfaceStats* stats) {
  mesh = sdk::TriangleMesh{};
  if (stats) *stats = IsoSurfaceStats{};
  if (!initialized_) return Status::ok();
  std::vector<std::uint32_t> counters;
  ORBEEZ_RETURN_IF_ERROR(download_counters(counters));
  const std::size_t cascade0 = static_cast<std::size_t>(grid_.resolution) * grid_.resolution * grid_.resolution;
  std::vector<std::uint8_t> surface(cascade0 / 8, 0);
  for (std::size_t i = 0; i < std::min(cascade0, counters.size()); ++i)
    if (counters[i] >= options_.triangulation_count) surface[i / 8] |= static_cast<std::uint8_t>(1u << (i % 8));
  const std::vector<std::uint32_t> cells = cells_grown(surface, grid_.resolution, 1);
  IsoSurfaceLattice lattice;
  lattice.grid_resolution = grid_.resolution;
  lattice.cells_per_axis = options_.mesh_resolution;
  lattice.threshold = options_.mesh_threshold / sdk::MarchConfig{}.min_step;
  lattice.query_chunk = 1u << 18;
  const DensityQuery density = [&](const std::vector<float>& positions, std::vector<float>& sigma) -> Status {
    sigma.resize(positions.size() / 3);
    return query_field_on_host(positions.data(), nullptr, sigma.size(), sigma.data(), nullptr);
  };
  std::vector<Eigen::Vector3f> normals;
  ORBEEZ_RETURN_IF_ERROR(extract_iso_surface(cells, lattice, density, mesh, normals, stats));
  if (options_.mesh_cloud_subcells > 0 && !mesh.triangles.empty()) {
    // Only where the dense cloud is (its points in field coordinates, as the mesh is here).
    sdk::PointCloud cloud;
    std::vector<Eigen::Vector3f> cloud_in_field;
    ORBEEZ_RETURN_IF_ERROR(dense_points(cloud, false, &cloud_in_field));
    const double subcell = 1.0 / (grid_.resolution * std::max<std::uint32_t>(1, options_.export_subdivisions));
    keep_triangles_near(cloud_in_field, static_cast<float>(options_.mesh_cloud_subcells * subcell), mesh, normals);
  }

  // Vertex colours: the colour net looking along the inward normal.
  mesh.colors.resize(mesh.vertices.size());
  const std::size_t chunk = lattice.query_chunk;
  for (std::size_t begin = 0; begin < mesh.vertices.size(); begin += chunk) {
    const std::size_t n = std::min(mesh.vertices.size(), begin + chunk) - begin;
    std::vector<float> positions(3 * n), directions(3 * n), rgb(3 * n);
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector3f inward = normals[begin + i].squaredNorm() > 0 ? Eigen::Vector3f(-normals[begin + i])
                                                                          : Eigen::Vector3f(0, 0, 1);
      for (int a = 0; a < 3; ++a) {
        positions[3 * i + a] = mesh.vertices[begin + i][a];
        directions[3 * i + a] = inward[a];
      }
    }
    ORBEEZ_RETURN_IF_ERROR(query_field_on_host(positions.data(), directions.data(), n, nullptr, rgb.data()));
    for (std::size_t i = 0; i < n; ++i)
      for (int a = 0; a < 3; ++a)
        mesh.colors[begin + i][a] =
            static_cast<std::uint8_t>(std::lround(255.0f * std::clamp(rgb[3 * i + a], 0.0f, 1.0f)));
  }
  for (auto& v : mesh.vertices) v = world_to_field_.to_world(v.cast<double>()).cast<float>();
  return Status::ok();
}

// ---------------------------------------------------------------------------------------------
// Snapshots

Status NerfEngine::save(const std::string& dir) {
  Snapshot s;
  s.field = options_.field;
  s.grid_resolution = options_.grid_resolution;
  s.config_text = options_.config_text;
  s.world_to_field = world_to_field_;
  s.steps = steps_;
  s.adam_steps = adam_steps_;
  s.rays_per_step = rays_per_step_;
  s.loss = last_loss_;
  if (initialized_) {
    s.params.resize(layout_.total);
    ORBEEZ_RETURN_IF_ERROR(backend_.download(params_.handle, 0, s.params.data(), layout_.total * 4));
    if (options_.save_optimizer) {
      s.adam_m.resize(layout_.total);
      s.adam_v.resize(layout_.total);
      ORBEEZ_RETURN_IF_ERROR(backend_.download(adam_m_.handle, 0, s.adam_m.data(), layout_.total * 4));
      ORBEEZ_RETURN_IF_ERROR(backend_.download(adam_v_.handle, 0, s.adam_v.data(), layout_.total * 4));
    }
    ORBEEZ_RETURN_IF_ERROR(download_grid(s.grid_density, s.grid_bitfield));
    ORBEEZ_RETURN_IF_ERROR(download_counters(s.counters));
  }
  // Keyframe poses as trained on (refined ones when pose refinement moved them).
  for (std::size_t i = 0; i < records_.size(); ++i) {
    SnapshotKeyframe k;
    k.id = records_[i].id;
    k.T_world_cam = refiner_.refined(i, records_[i].T_world_cam);
    k.camera = records_[i].camera;
    k.timestamp = records_[i].timestamp;
    s.keyframes.push_back(k);
  }
  // Keyframe pixels, so a loaded map can resume training (depth only where depth supervision
  // reads it: 1.2 MB a 640x480 frame).
  if (options_.save_keyframe_images) {
    s.pixels.resize(records_.size());
    for (std::size_t i = 0; i < records_.size(); ++i) {
      if (!records_[i].keyframe) continue;
      s.pixels[i].color = records_[i].keyframe->color;
      if (options_.depth_weight > 0) s.pixels[i].depth = records_[i].keyframe->depth;
    }
  }
  ORBEEZ_RETURN_IF_ERROR(write_refined_poses(dir));
  if (options_.save_mesh && initialized_) {
    const auto t0 = std::chrono::steady_clock::now();
    sdk::TriangleMesh mesh;
    IsoSurfaceStats mesh_stats;
    ORBEEZ_RETURN_IF_ERROR(export_mesh(mesh, &mesh_stats));
    ORBEEZ_RETURN_IF_ERROR(sdk::write_mesh_ply(dir + "/" + kMeshFile, mesh,
                                               "orbeez nerf_map mesh (density iso-surface), world frame"));
    if (host_)
      ORBEEZ_LOG(*host_, info,
               kMeshFile << ": " << mesh.vertices.size() << " vertices, " << mesh.triangles.size() << " triangles from "
                         << mesh_stats.cells << " occupancy cells in "
                         << std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() << " s");
  }
  // The learned colour extrinsic next to the snapshot (its format stays as it is).
  if (options_.color_extrinsic.enabled) ORBEEZ_RETURN_IF_ERROR(extrinsic_.write(dir + "/" + kColorExtrinsicFile));
  // The learned exposure corrections next to it, by keyframe id (a map that resumes keeps them).
  if (options_.keyframe_exposure.enabled) {
    std::vector<std::uint64_t> ids;
    for (const Record& r : records_) ids.push_back(r.id);
    if (!exposure_.write(dir + "/" + kKeyframeExposureFile, ids))
      return Status::io_error("nerf_map: cannot write " + dir + "/" + kKeyframeExposureFile);
  }
  return write_snapshot(dir + "/" + kSnapshotFile, s);
}

Status NerfEngine::load(const std::string& dir) {
  invalidate_dense_cloud();
  Snapshot s;
  ORBEEZ_RETURN_IF_ERROR(read_snapshot(dir + "/" + kSnapshotFile, s));
  if (!same_shape(s.field, options_.field) || s.grid_resolution != options_.grid_resolution) {
    return Status::invalid_argument(
        "nerf_map: snapshot in '" + dir +
        "' has another field shape (levels, table size, resolutions, widths or grid resolution) than this map's "
        "parameters; configure the map with the snapshot's parameters (its config text is saved inside)");
  }
  const std::uint64_t cells = static_cast<std::uint64_t>(s.world_to_field.cascades) * s.grid_resolution *
                              s.grid_resolution * s.grid_resolution;
  const bool has_field = !s.params.empty();
  if (has_field && (s.params.size() != layout_.total || s.grid_density.size() != cells ||
                    s.grid_bitfield.size() != cells / 8 || s.counters.size() != cells ||
                    (!s.adam_m.empty() && (s.adam_m.size() != layout_.total || s.adam_v.size() != layout_.total)) ||
                    s.world_to_field.cascades < 1 || !(s.world_to_field.scale > 0))) {
    return Status::invalid_argument("nerf_map: snapshot in '" + dir + "' has inconsistent section sizes; nothing loaded");
  }
  // The colour extrinsic saved with it (a snapshot of a map without the option has none: zero).
  ColorExtrinsic extrinsic(options_.color_extrinsic);
  if (options_.color_extrinsic.enabled && std::filesystem::exists(dir + "/" + kColorExtrinsicFile))
    ORBEEZ_RETURN_IF_ERROR(extrinsic.read(dir + "/" + kColorExtrinsicFile));
  // Checked: replace the state.
  release_all();
  extrinsic_ = extrinsic;
  records_.clear();
  record_index_.clear();
  sparse_points_.clear();
  pending_seeds_.clear();
  pending_carves_.clear();
  free_cells_.clear();  // the snapshot's bitfield already has the carved cells cleared
  point_cells_.clear();
  outside_cells_.clear();  // ... and the clipped ones; recomputed once points arrive again
  outside_count_ = 0;
  clip_box_valid_ = false;
  clip_inputs_changed_ = true;
  uploaded_frames_.clear();
  trainable_frames_ = 0;
  for (std::size_t i = 0; i < s.keyframes.size(); ++i) {
    const SnapshotKeyframe& k = s.keyframes[i];
    Record r;
    r.id = k.id;
    r.T_world_cam = k.T_world_cam;
    r.camera = k.camera;
    r.timestamp = k.timestamp;
    if (i < s.pixels.size() && !s.pixels[i].color.empty()) {
      // Saved pixels: the keyframe trains again (uploaded at the next step).
      auto keyframe = std::make_shared<sdk::Keyframe>();
      keyframe->id = k.id;
      keyframe->timestamp = std::isfinite(k.timestamp) ? k.timestamp : 0.0;
      keyframe->T_world_cam = k.T_world_cam;
      keyframe->camera = k.camera;
      keyframe->color = std::move(s.pixels[i].color);
      keyframe->depth = std::move(s.pixels[i].depth);
      r.keyframe = std::move(keyframe);
      images_dirty_ = frames_dirty_ = true;
    }
    record_index_[k.id] = records_.size();
    records_.push_back(r);
  }
  refiner_ = PoseRefiner(options_.pose_refinement);  // the snapshot's poses are the refined ones
  refiner_.resize(records_.size());
  exposure_ = KeyframeExposure(options_.keyframe_exposure);
  exposure_.resize(records_.size());
  if (options_.keyframe_exposure.enabled && std::filesystem::exists(dir + "/" + kKeyframeExposureFile)) {
    std::vector<std::uint64_t> ids;
    for (const Record& r : records_) ids.push_back(r.id);
    if (!exposure_.read(dir + "/" + kKeyframeExposureFile, ids))
      return Status::io_error("nerf_map: cannot read " + dir + "/" + kKeyframeExposureFile);
  }
  // The snapshot's times where it has them (version 3), else the exposure table's.
  for (std::size_t i = 0; i < records_.size(); ++i)
    if (std::isfinite(records_[i].timestamp)) exposure_.set_timestamp(i, records_[i].timestamp);
  const std::size_t untimed = exposure_.untimed();
  if (options_.keyframe_exposure.enabled && untimed > 0 && host_) {
    ORBEEZ_LOG(*host_, warn,
               "nerf_map: " << untimed << " of " << records_.size() << " keyframes in " << dir
                            << " have no timestamp (saved before snapshot version 3 and timed exposure tables); "
                               "renders at a time interpolate between the timed ones only (none: the neutral "
                               "colour)");
  }
  steps_ = s.steps;
  adam_steps_ = s.adam_steps;
  rays_per_step_ = s.rays_per_step;
  last_loss_ = s.loss;
  has_loss_ = s.steps > 0;
  world_to_field_ = s.world_to_field;
  if (!has_field) return Status::ok();
  grid_.cascades = world_to_field_.cascades;
  grid_.resolution = s.grid_resolution;
  const std::size_t params_bytes = layout_.total * sizeof(float);
  ORBEEZ_RETURN_IF_ERROR(ensure(params_, params_bytes));
  ORBEEZ_RETURN_IF_ERROR(ensure(gradients_, params_bytes));
  ORBEEZ_RETURN_IF_ERROR(ensure(adam_m_, params_bytes));
  ORBEEZ_RETURN_IF_ERROR(ensure(adam_v_, params_bytes));
  ORBEEZ_RETURN_IF_ERROR(backend_.upload(params_.handle, 0, s.params.data(), params_bytes));
  if (s.adam_m.empty()) {
    ORBEEZ_RETURN_IF_ERROR(backend_.fill_zero(adam_m_.handle, 0, params_bytes));
    ORBEEZ_RETURN_IF_ERROR(backend_.fill_zero(adam_v_.handle, 0, params_bytes));
    adam_steps_ = 0;
  } else {
    ORBEEZ_RETURN_IF_ERROR(backend_.upload(adam_m_.handle, 0, s.adam_m.data(), params_bytes));
    ORBEEZ_RETURN_IF_ERROR(backend_.upload(adam_v_.handle, 0, s.adam_v.data(), params_bytes));
  }
  ORBEEZ_RETURN_IF_ERROR(backend_.alloc(cells * sizeof(float), grid_.density));
  ORBEEZ_RETURN_IF_ERROR(backend_.alloc(cells / 8, grid_.bitfield));
  ORBEEZ_RETURN_IF_ERROR(backend_.upload(grid_.density, 0, s.grid_density.data(), cells * sizeof(float)));
  ORBEEZ_RETURN_IF_ERROR(backend_.upload(grid_.bitfield, 0, s.grid_bitfield.data(), cells / 8));
  ORBEEZ_RETURN_IF_ERROR(ensure(counters_, cells * 4));
  ORBEEZ_RETURN_IF_ERROR(backend_.upload(counters_.handle, 0, s.counters.data(), cells * 4));
  ORBEEZ_RETURN_IF_ERROR(backend_.create_workspace(workspace_));
  initialized_ = true;
  return Status::ok();
}

Status NerfEngine::stats(sdk::MapStats& stats) const {
  stats.keyframes = records_.size();
  stats.iterations = steps_;
  stats.loss = has_loss_ ? last_loss_ : std::nan("");
  sdk::MemoryUsage usage;
  std::uint64_t host_bytes = 0;
  for (const auto& r : records_)
    if (r.keyframe) host_bytes += r.keyframe->color.size() + r.keyframe->depth.size() * sizeof(float);
  // The kept dense cloud (world and field positions, colours, normals): held until the next
  // export replaces it, valid or not.
  const std::uint64_t cloud_bytes = dense_cache_.cloud.positions.capacity() * sizeof(Eigen::Vector3f) +
                                    dense_cache_.cloud.colors.capacity() * sizeof(dense_cache_.cloud.colors[0]) +
                                    dense_cache_.cloud.normals.capacity() * sizeof(Eigen::Vector3f) +
                                    dense_cache_.field_positions.capacity() * sizeof(Eigen::Vector3f);
  host_bytes += cloud_bytes;
  const bool have_usage = backend_.memory_usage(usage).is_ok();
  stats.memory_bytes = host_bytes + (have_usage ? usage.used_bytes : 0);
  stats.extra.emplace_back("dense_cloud_bytes", static_cast<double>(cloud_bytes));
  stats.extra.emplace_back("training_steps", static_cast<double>(steps_));
  stats.extra.emplace_back("train_s", train_seconds_);
  stats.extra.emplace_back("steps_per_s", train_seconds_ > 0 ? static_cast<double>(steps_) / train_seconds_ : 0.0);
  stats.extra.emplace_back("samples_per_step", last_samples_);
  stats.extra.emplace_back("render_samples_per_ray",
                           render_rays_ > 0 ? static_cast<double>(render_samples_) / static_cast<double>(render_rays_) : 0.0);
  stats.extra.emplace_back("rays_per_step", rays_per_step_);
  if (options_.distortion_weight > 0) {
    stats.extra.emplace_back("distortion_loss", last_distortion_loss_);
    // Share of the last step's samples in front of the T < 1e-4 cut (the rest get no gradient).
    stats.extra.emplace_back("training_counted_fraction", last_counted_fraction_);
  }
  if (options_.opacity_prior_weight > 0) {
    stats.extra.emplace_back("opacity_prior_loss", last_opacity_prior_loss_);
    stats.extra.emplace_back("training_mean_opacity", last_training_opacity_);  // of the last step's rays
  }
  if (options_.near_gradient_scale_m > 0) {
    // Mean min(1, (t / t0)^2) over the last step's samples (1: no sample nearer than t0).
    if (near_factor_pending_) {
      // Kept on the backend by scale_near_gradients so the step does not wait for it.
      float mean = 1.0f;
      if (backend_.download(near_factor_.handle, 0, &mean, sizeof(mean)).is_ok()) last_near_gradient_factor_ = mean;
      near_factor_pending_ = false;
    }
    stats.extra.emplace_back("near_gradient_mean_factor", last_near_gradient_factor_);
  }
  stats.extra.emplace_back("field_params", static_cast<double>(layout_.total));
  stats.extra.emplace_back("field_scale_per_m", world_to_field_.scale);
  stats.extra.emplace_back("occupied_fraction", occupied_fraction_);
  // SDK 1.5 helpers (finalize, mark cells, affine, near scaling) that fell back to the host (a
  // pre-1.5 backend, or step_helpers_on_backend: false): 0 keeps the step on the device.
  stats.extra.emplace_back("training_helpers_on_host",
                           static_cast<double>(!occupancy_on_device_ + !mark_on_device_ + !affine_on_device_ +
                                               !near_on_device_));
  stats.extra.emplace_back("cascades", static_cast<double>(initialized_ ? grid_.cascades : 0));
  stats.extra.emplace_back("backend_memory_bytes", have_usage ? static_cast<double>(usage.used_bytes) : 0.0);
  stats.extra.emplace_back("backend_peak_bytes", have_usage ? static_cast<double>(usage.peak_bytes) : 0.0);
  stats.extra.emplace_back("keyframe_image_bytes", static_cast<double>(host_bytes));
  append_pose_refinement_stats(stats);
  if (options_.color_extrinsic.enabled) {
    constexpr double kDeg = 180.0 / 3.14159265358979323846;
    stats.extra.emplace_back("color_extrinsic_steps", static_cast<double>(extrinsic_.steps()));
    const char* axes[3] = {"x", "y", "z"};
    for (int k = 0; k < 3; ++k) {
      stats.extra.emplace_back(std::string("color_extrinsic_t") + axes[k] + "_m", extrinsic_.tau()[k]);
      stats.extra.emplace_back(std::string("color_extrinsic_r") + axes[k] + "_deg", kDeg * extrinsic_.phi()[k]);
    }
  }
  if (options_.keyframe_exposure.enabled) {
    const KeyframeExposure::Summary e = exposure_.summary();
    stats.extra.emplace_back("keyframe_exposure_steps", static_cast<double>(e.steps));
    stats.extra.emplace_back("keyframe_exposure_gain_min", e.gain_min);
    stats.extra.emplace_back("keyframe_exposure_gain_max", e.gain_max);
    stats.extra.emplace_back("keyframe_exposure_log_gain_std", e.log_gain_std);
    stats.extra.emplace_back("keyframe_exposure_bias_abs_max", e.bias_abs_max);
    stats.extra.emplace_back("keyframe_exposure_untimed_keyframes", static_cast<double>(exposure_.untimed()));
  }
  return Status::ok();
}

void NerfEngine::set_color_extrinsic(const Eigen::Vector3d& tau, const Eigen::Vector3d& phi) {
  invalidate_dense_cloud();
  extrinsic_.set(tau, phi);
  frames_dirty_ = true;
}

}  // namespace orbeez::nerf
