// Compute backends: the NeRF kernels of Orbeez-SLAM (instant-ngp style) behind one interface, so
// `nerf_map` runs unchanged on the CPU (gpu_cpu) or CUDA (gpu_cuda) and both can be compared on
// one sequence. nerf_map orchestrates a training step as a sequence of calls on one backend;
// data stays in backend memory between calls (BufferHandle), and only small results (counts,
// the loss) come back to the caller. No device type appears in this header.
//
// Threading: a backend instance is used by one map at a time; calls on one stream execute in
// issue order. Calls may run asynchronously: a call returns once its work is queued; reading
// results back (download, synchronize, and every call with a host out-parameter such as a
// count or a loss) waits for the stream's earlier work.
//
// Conventions shared by every backend (the parity tests compare results element by element):
//  - All arrays are tightly packed little-endian; types are stated per buffer as f32 / u32 /
//    u8; "N x 3" means N consecutive xyz (or rgb) triples (array of structures).
//  - Field space: the scene is mapped by nerf_map (a similarity, world -> field) so that
//    cascade 0 of the occupancy grid is the unit cube [0,1]^3; cascade c covers the cube of side
//    2^c centred at (0.5, 0.5, 0.5). Positions, ray origins and distances t are in field units.
//  - Occupancy cells: index = x + R*(y + R*z) + c*R^3 for cascade c and resolution R, cell
//    (x,y,z) of cascade c spanning [0.5 - 2^(c-1) + (x, y, z) * 2^c / R, ... + 2^c / R).
//  - Parameters of the field: one f32 buffer laid out by field_layout() below.
//  - Camera poses are inputs to the training kernels; the paper optimises poses with the
//    reprojection error alone (Tab. IV). Its ablation's photometric refinement (L_rpj + L_pht) is
//    served by the appended input-gradient kernels (field_backward_inputs, ray_gradients, below):
//    dL/d(ray origin, direction), which the caller chains into its pose parameters.
//  - Sizes and offsets of alloc/upload/download/fill_zero are in bytes; adam_step's offset and
//    count are in f32 elements.
//
// Ownership: a buffer, stream or workspace belongs to whoever created it until they release it;
// the backend frees whatever is left at stop() and destruction. Handles mean nothing to another
// backend instance. The backend never keeps host pointers passed to it past the call (upload
// copies, or finishes reading before it returns).
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "orbeez/sdk/plugin.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

// Opaque handles; id 0 is "none". Only the backend that made a handle may interpret it.
// The seeded random numbers both backends use where values must agree (field_init): value
// `index` of stream `seed`, counter-based (SplitMix64's finaliser) so thread order and device do
// not matter. Uniform in [0, 1) with 24 bits.
inline std::uint64_t compute_random_mix(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
inline std::uint64_t compute_random_bits(std::uint64_t seed, std::uint64_t index) {
  return compute_random_mix(compute_random_mix(seed) ^ (index * 0xD1B54A32D192ED03ull));
}
inline float compute_random_unit(std::uint64_t seed, std::uint64_t index) {
  return static_cast<float>(compute_random_bits(seed, index) >> 40) * (1.0f / 16777216.0f);
}

struct BufferHandle {
  std::uint64_t id = 0;
  bool valid() const { return id != 0; }
};
struct StreamHandle {
  std::uint64_t id = 0;  // 0 = the backend's default stream
};
struct WorkspaceHandle {
  std::uint64_t id = 0;  // per-kernel scratch memory the backend manages (e.g. activations)
  bool valid() const { return id != 0; }
};

struct BackendInfo {
  std::string device_name;            // "CPU (2 threads, AVX-512)", "NVIDIA H100 80GB"
  bool is_gpu = false;
  std::uint64_t device_memory_bytes = 0;  // total device memory (host RAM for the CPU backend)
  int threads = 1;                    // CPU threads used / SM count on a GPU
  bool half_precision_tables = false; // hash tables held in fp16 (fp32 master copy for Adam)
};

struct MemoryUsage {
  std::uint64_t used_bytes = 0;   // currently allocated by this backend instance
  std::uint64_t peak_bytes = 0;
  std::uint64_t limit_bytes = 0;  // 0 = no cap; alloc fails with out_of_memory beyond it
};

// ---- The field: multiresolution hash encoding + two small MLPs (instant-ngp, Sec. 3) ----

struct HashGridConfig {
  int levels = 16;              // L
  int features_per_level = 2;   // F
  int log2_table_size = 19;     // T = 2^19 rows per level (configurable 14..22)
  int base_resolution = 16;     // N_min
  double per_level_scale = 1.5; // b; N_l = floor(N_min * b^l); nerf_map derives it from N_max
};

struct FieldConfig {
  HashGridConfig grid;
  int density_hidden = 64;       // density net: L*F -> 64 (ReLU) -> geo_features
  int geo_features = 16;         // density net outputs; output 0 is log-density, sigma = exp(out0)
  int color_hidden = 64;         // colour net: geo_features + SH(dir) -> 64 -> 64 (ReLU) -> 3
  int color_hidden_layers = 2;
  int sh_degree = 4;             // spherical harmonics degree; sh_degree^2 coefficients (16)
};

// Grid resolution of level l (cells per axis); vertices per axis are resolution + 1.
// per_level_scale is usually derived from a target N_max as exp(ln(N_max / N_min) / (L - 1)), and
// pow() then lands a few ulps below the intended integer (2047.9999999999984 for N_max = 2048);
// the relative 1e-9 nudge keeps floor() from losing a whole cell at such levels.
inline std::uint32_t hash_level_resolution(const HashGridConfig& grid, int level) {
  const double n = grid.base_resolution * std::pow(grid.per_level_scale, level);
  return static_cast<std::uint32_t>(std::floor(n * (1.0 + 1e-9)));
}

// Rows of level l: dense indexing (x + (R+1)(y + (R+1)z)) when (R+1)^3 <= T (it fits), else
// T rows addressed by the spatial hash (x*1 XOR y*2654435761 XOR z*805459861) mod T. Row
// counts are rounded up to a multiple of 8 so every level starts aligned.
inline std::uint64_t hash_level_rows(const HashGridConfig& grid, int level) {
  const std::uint64_t vertices = hash_level_resolution(grid, level) + 1ull;
  const std::uint64_t dense = vertices * vertices * vertices;
  const std::uint64_t table = 1ull << grid.log2_table_size;
  const std::uint64_t rows = dense < table ? dense : table;
  return (rows + 7) / 8 * 8;
}

// Offsets (in f32 elements) of each parameter block in the field's parameter buffer. Matrices
// are row-major [outputs x inputs] with no biases (as tiny-cuda-nn's fully fused MLP).
struct FieldLayout {
  std::vector<std::uint64_t> level_offset;  // hash table of level l: rows_l x F
  std::uint64_t hash_count = 0;             // all hash-table parameters (they come first)
  std::uint64_t density_w0 = 0;             // density_hidden x (L*F)
  std::uint64_t density_w1 = 0;             // geo_features x density_hidden
  std::vector<std::uint64_t> color_w;       // color_hidden x (geo+sh^2), [hidden x hidden]..., 3 x hidden
  std::uint64_t mlp_count = 0;              // all MLP weights (they follow the tables)
  std::uint64_t total = 0;
  int encoding_width = 0;                   // L * F
  int color_input_width = 0;                // geo_features + sh_degree^2
};

inline FieldLayout field_layout(const FieldConfig& config) {
  FieldLayout layout;
  std::uint64_t offset = 0;
  for (int l = 0; l < config.grid.levels; ++l) {
    layout.level_offset.push_back(offset);
    offset += hash_level_rows(config.grid, l) * config.grid.features_per_level;
  }
  layout.hash_count = offset;
  layout.encoding_width = config.grid.levels * config.grid.features_per_level;
  layout.color_input_width = config.geo_features + config.sh_degree * config.sh_degree;
  layout.density_w0 = offset;
  offset += static_cast<std::uint64_t>(config.density_hidden) * layout.encoding_width;
  layout.density_w1 = offset;
  offset += static_cast<std::uint64_t>(config.geo_features) * config.density_hidden;
  int inputs = layout.color_input_width;
  for (int i = 0; i < config.color_hidden_layers; ++i) {
    layout.color_w.push_back(offset);
    offset += static_cast<std::uint64_t>(config.color_hidden) * inputs;
    inputs = config.color_hidden;
  }
  layout.color_w.push_back(offset);
  offset += 3ull * inputs;
  layout.mlp_count = offset - layout.hash_count;
  layout.total = offset;
  return layout;
}

// Points to evaluate. positions: f32 N x 3 (field space); directions: f32 N x 3 unit vectors
// (ignored, may be invalid, when density_only).
struct FieldQuery {
  BufferHandle positions;
  BufferHandle directions;
  std::uint32_t count = 0;
  bool density_only = false;
};

// density: f32 N, sigma = exp(log-density) in 1/field unit; rgb: f32 N x 3 in [0,1] (sigmoid),
// not written when density_only. Both backends: sigma = exp(min(out0, 15)) with d sigma / d out0
// = exp(min(out0, 15)) (instant-ngp's truncated exp), and positions are clamped to [0,1]^3 (the
// hash grid spans cascade 0) before encoding.
struct FieldOutput {
  BufferHandle density;
  BufferHandle rgb;
};

// ---- Rays and samples ----

// One keyframe (or render camera) as the ray generators read it; an array of these lives in a
// buffer. Pose maps camera to field space (rotation row-major, then translation), camera
// convention of camera.h; pixels are RGBA8 rows in the `images` buffer at pixel_offset (bytes);
// depth (f32 z-depth in metres, 0 = none) at depth_offset, or depth_offset = ~0 for none.
// Plain data with no implicit padding (112 bytes), copied byte for byte to the device.
struct RayFrame {
  float R_field_cam[9];
  float t_field_cam[3];
  float fx, fy, cx, cy;
  float distortion[5];          // k1 k2 p1 p2 k3 (zeros: pinhole); rays are undistorted
  float depth_to_field;         // field units per metre (the world -> field similarity's scale)
  std::uint32_t width, height;
  std::uint64_t pixel_offset;
  std::uint64_t depth_offset;
};
static_assert(sizeof(RayFrame) == 112, "RayFrame is copied to devices byte for byte: keep it packed");

// origins, directions: f32 N x 3 in field space (directions unit length).
struct RayBatch {
  BufferHandle origins;
  BufferHandle directions;
  std::uint32_t count = 0;
};

// Training rays drawn uniformly over the pixels of the frames. target_rgba: f32 N x 4 in [0,1];
// target_depth: f32 N, distance along the ray to the observed surface in field units - the
// frame's z-depth * depth_to_field divided by the ray's cosine to the optical axis, so it
// compares directly with composite depth (0 = none; may be an invalid handle);
// ray_frame: u32 N, index of the frame each ray came from (may be invalid).
struct TrainingRays {
  RayBatch rays;
  BufferHandle target_rgba;
  BufferHandle target_depth;
  BufferHandle ray_frame;
};

// Ray marching through the occupancy grid with the skip-voxel strategy (paper Fig. 2):
// unoccupied cells are jumped over, occupied cells are sampled with step
// dt = clamp(t * cone_angle, min_step, max_step) (instant-ngp: min_step = sqrt(3)/1024 for
// cascade 0's 1024 steps across the diagonal; cone_angle 1/256 makes steps grow with distance in
// outer cascades). Rays start at t_near, stop at t_far, outside the last cascade, or after
// max_samples_per_ray samples.
struct MarchConfig {
  float min_step = 1.7320508f / 1024.0f;
  float max_step = 1.7320508f * 8.0f / 128.0f;
  float cone_angle = 1.0f / 256.0f;
  float t_near = 0.0f;
  float t_far = 1e4f;
  std::uint32_t max_samples_per_ray = 1024;
  // Training: jitter each ray's first sample by a random fraction of a step (seeded, so runs
  // repeat) so samples do not sit on the same lattice every step. Rendering: jitter = false.
  bool jitter = false;
  std::uint64_t seed = 0;
};

// Samples grouped by ray: positions, directions f32 S x 3; t, dt f32 S (t at the sample, dt its
// step); ray_ranges u32 rays x 2 (first sample, sample count) - rays with no samples have count
// 0. capacity bounds S; marching stops adding samples when it is reached (and says so).
struct SampleBatch {
  BufferHandle positions;
  BufferHandle directions;
  BufferHandle t;
  BufferHandle dt;
  BufferHandle ray_ranges;
  std::uint32_t capacity = 0;
};

struct MarchResult {
  std::uint32_t sample_count = 0;
  bool capacity_reached = false;
};

// ---- Occupancy (density) grid ----

// density: f32 cascades x R^3, the running estimate of sigma per cell; bitfield: u8
// cascades x R^3 / 8, bit (i % 8) of byte i / 8 set when cell i is occupied.
struct OccupancyGrid {
  BufferHandle density;
  BufferHandle bitfield;
  int resolution = 128;
  int cascades = 1;
};

// Occupancy update (instant-ngp Sec. 4, every 16 training steps): every cell's density decays
// by `decay`, then takes the max with fresh density samples; a cell is occupied when
// sigma * min_step > opacity_threshold (0.01 in opacity per minimal step).
struct OccupancyUpdateConfig {
  float decay = 0.95f;
  float opacity_threshold = 0.01f;
  float min_step = 1.7320508f / 1024.0f;
};

// ---- Compositing, loss, optimizer ----

// Volume rendering (paper Eq. 3-5): alpha_i = 1 - exp(-sigma_i dt_i), T_i = prod_{j<i}(1 -
// alpha_j), w_i = T_i alpha_i; C = sum w_i c_i + T_N * background; depth = sum w_i t_i (field
// units along the ray; nerf_map converts to z-depth); opacity = sum w_i. Marching along a ray
// stops once T_i < min_transmittance (early ray termination).
struct CompositeConfig {
  float background[3] = {0.0f, 0.0f, 0.0f};
  float min_transmittance = 1e-4f;
};

// rgb: f32 rays x 3; depth, opacity: f32 rays; weights: f32 S (per sample, may be invalid when
// not needed); the backward pass recomputes what it needs from the inputs and these outputs.
struct CompositeOutput {
  BufferHandle rgb;
  BufferHandle depth;
  BufferHandle opacity;
  BufferHandle weights;
};

enum class LossKind : int { l2 = 0, huber = 1 };

struct LossConfig {
  LossKind kind = LossKind::l2;
  float huber_delta = 0.1f;
};

// Adam (Kingma & Ba) with beta1/beta2/eps as instant-ngp (0.9, 0.99, 1e-15); L2 regularisation
// `l2` is added to the gradient (applied by nerf_map to the MLP range only); entries whose
// gradient is exactly zero are skipped entirely (their moments do not decay), which keeps hash
// rows that no ray touched untouched, as instant-ngp does.
struct AdamConfig {
  float learning_rate = 1e-2f;
  float beta1 = 0.9f;
  float beta2 = 0.99f;
  float epsilon = 1e-15f;
  float l2 = 0.0f;
};

// ---- Inference rendering in rounds (render_rays) ----

// render_rays marches, evaluates and composites in rounds (instant-ngp's testbed renderer):
// each round every alive ray marches up to `steps` more samples (steps = clamp(round_samples /
// alive rays, min_steps_per_round, max_steps_per_round)), the field runs on those samples only,
// they are composited into the ray's running colour / depth / opacity / transmittance, and a ray
// retires once its transmittance drops below composite.min_transmittance, it leaves the grid or
// t_far, or it has max_samples_per_ray samples; the alive rays are compacted for the next round.
// The samples are exactly those march_rays gives the ray (same lattice, skips and jitter), cut
// where compositing stops counting them, so the output equals march_rays -> field_forward ->
// composite_forward on an unlimited sample capacity up to float rounding, for any round
// schedule; the schedule only changes the work (early ray termination: a ray behind an opaque
// surface costs a few samples past it instead of every occupied cell to the far wall).
struct RenderConfig {
  MarchConfig march;
  CompositeConfig composite;
  std::uint32_t round_samples = 1u << 18;  // target samples per round over all alive rays
  std::uint32_t min_steps_per_round = 1;
  std::uint32_t max_steps_per_round = 16;
};

// rgb: f32 rays x 3 (composited on composite.background); depth: f32 rays, sum w_i t_i (field
// units along the ray, as composite_forward); opacity: f32 rays, sum w_i. depth and opacity may be
// invalid handles (not written).
struct RenderOutput {
  BufferHandle rgb;
  BufferHandle depth;
  BufferHandle opacity;
};

// What a render cost: samples the field evaluated (only real samples are counted), rounds run.
struct RenderStats {
  std::uint64_t samples = 0;
  std::uint32_t rounds = 0;
};

// ---- Depth read-outs inside the renderer (render_rays_readout, SDK 1.6) ----

// What render_rays_readout adds to render_rays. A depth map of surfaces wants the distance where
// a ray is stopped - where its accumulated opacity crosses 1/2 (the median) - which the mean
// sum w_i t_i of RenderOutput::depth is not once weight spreads along the ray; without this a map
// needs a second, density-only pass that keeps every ray's weights (nerf_map's depth pass).
struct RenderReadout {
  // The opacity whose first crossing is read out, in (0, 1).
  float level = 0.5f;
  // f32 rays, or invalid (not written): the distance along the ray (field units from the
  // origin, as RenderOutput::depth) where O_i = sum_{j<=i} w_j first reaches `level`. Inside the
  // crossing sample's step [t_i - dt_i/2, t_i + dt_i/2] the segment is homogeneous, its opacity
  // grows as O_{i-1} + T_i (1 - (1 - alpha_i)^f), f in [0, 1], and the crossing is placed at that
  // f (alpha_i = w_i / T_i, T_i = 1 - O_{i-1}). The sums and f run in double over the weights
  // that are finite and > 0, in marching order. 0 where the ray's opacity never reaches `level`.
  BufferHandle depth_at_level;
  // Skip the colour net: output.rgb is not written and may be invalid; densities, weights,
  // opacity and both depths are those of the full field.
  bool density_only = false;
  // A ray stops compositing after the first sample at which its float opacity (RenderOutput::
  // opacity's running sum) is >= stop_opacity and, when level <= stop_opacity, its crossing of
  // the level has happened (the float sum can reach the stop a sample before the double sum
  // reaches an equal level); > 1: never. Its opacity and mean depth then stop there and its
  // crossing is unchanged: an early exit for read-outs that need the opacity up to a level only.
  float stop_opacity = 2.0f;
};

// The crossing arithmetic of RenderReadout::depth_at_level, one sample at a time, for backends
// and maps to share: `before` is the double sum of the clean (finite, > 0) weights of the ray's
// earlier samples. When this sample (weight w at t, step dt) brings it to `level`, returns true
// with the crossing distance; otherwise adds its clean weight to `before` and returns false.
inline bool opacity_crossing_step(double& before, float w, float t, float dt, float level, float& crossing) {
  const double wi = w > 0.0f && std::isfinite(w) ? w : 0.0;
  if (before + wi < level) {
    before += wi;
    return false;
  }
  // Inside this step the opacity is before + T (1 - (1 - alpha)^f): solve for f in [0, 1].
  const double T = std::fmax(1.0 - before, 1e-12);
  const double alpha = std::fmin(wi / T, 1.0 - 1e-12);
  const double need = std::fmin(std::fmax((level - before) / T, 0.0), alpha);
  const double f = alpha > 0.0 ? std::log1p(-need) / std::log1p(-alpha) : 0.0;
  crossing = static_cast<float>(t - 0.5 * dt + std::fmin(std::fmax(f, 0.0), 1.0) * dt);
  return true;
}

// ---- Input gradients for photometric pose refinement (field_backward_inputs, ray_gradients) ----

// Gradients of the loss with respect to the field's inputs (written, not added), from the same
// backward pass as the parameter gradients. d_positions: f32 N x 3, dL/d(query position) through
// the hash encoding (the derivative of the trilinear weights of every level, through the density
// net and, unless density_only, the colour net's geo inputs); 0 on a component whose position lies
// outside [0,1] (the encoding clamps it there). d_directions: f32 N x 3, dL/d(query direction)
// through SH_4 and the colour net, taken on the raw direction the SH polynomials read (no
// renormalisation; a caller that keeps directions unit uses the tangential part); 0 for a
// density_only forward. Either handle may be invalid (not computed).
struct FieldInputGradients {
  BufferHandle d_positions;
  BufferHandle d_directions;
};

// Per-ray gradients (written): d_origins, d_directions f32 rays x 3, dL/do and dL/dd for the rays
// a SampleBatch was marched from.
struct RayGradients {
  BufferHandle d_origins;
  BufferHandle d_directions;
};

// ---- Training-step helpers on the device (appended in SDK 1.5) ----
// What nerf_map used to do on the host between kernels, moved behind the interface so a GPU
// backend keeps the whole training step on the device: only the small results below (three
// scalars of the occupancy grid, frames x 7 numbers of the colour correction, one mean) come back,
// and seeding the grid from sparse points sends only the points' cells.

// occupancy_finalize (after occupancy_update): applies a mask of cells that must stay empty and,
// with `adaptive`, rebuilds the bits with instant-ngp's threshold
//   threshold = max(min(sigma_threshold, mean density), sigma_floor)
// (a young field whose density is still ~exp(0) everywhere would otherwise be emptied by the
// fixed threshold at the first update); the mean runs over the cells not in `mean_excluded`.
// Without `adaptive` the bits occupancy_update set are kept and only masked and counted.
struct OccupancyFinalizeConfig {
  bool adaptive = true;
  float sigma_threshold = 0.0f;  // 1/field unit (occupancy_update's opacity_threshold / min_step)
  float sigma_floor = 0.0f;      // 1/field unit; 0 = none
};

struct OccupancyFinalizeResult {
  std::uint64_t occupied_cells = 0;  // set bits after the mask
  double mean_density = 0.0;         // over the cells not in mean_excluded (adaptive only, else 0)
  float threshold = 0.0f;            // the threshold used (adaptive only, else 0)
};

// Per-frame affine colour correction of training rays (nerf_map's per-keyframe exposure):
// C' = g_f (.) C + b_f per channel for a ray of frame f. frame_affine: f32 frames x 6, (g_r, g_g,
// g_b, b_r, b_g, b_b) per frame of the ray's TrainingRays::ray_frame index; a ray whose index is
// >= frame_count keeps its colour (and its gradient).
struct ColorAffine {
  BufferHandle rgb;           // f32 rays x 3, C (the composite)
  BufferHandle ray_frame;     // u32 rays
  BufferHandle frame_affine;  // f32 frame_count x 6
  std::uint32_t ray_count = 0;
  std::uint32_t frame_count = 0;
};

// Outputs of color_affine_backward, per frame (written, not added; frames without rays get 0):
// d_frame_affine f32 frames x 6 = (sum_r g (.) C (.) dL/dC', sum_r dL/dC'), i.e. dL/d(log g) and
// dL/db; frame_rays u32 frames, the rays of each frame (may be invalid). Rays whose dL/dC' or C is
// not finite are left out of both sums (their dL/dC is still written).
struct ColorAffineGradients {
  BufferHandle d_frame_affine;
  BufferHandle frame_rays;
};

class ComputeBackend : public Plugin {
 public:
  virtual Status info(BackendInfo& info) const = 0;
  virtual Status memory_usage(MemoryUsage& usage) const = 0;

  // -- memory (bytes; contents undefined after alloc) --
  virtual Status alloc(std::size_t bytes, BufferHandle& buffer) = 0;
  virtual Status release(BufferHandle buffer) = 0;
  virtual Status upload(BufferHandle dst, std::size_t dst_offset, const void* src, std::size_t bytes,
                        StreamHandle stream = {}) = 0;
  // Waits for the stream, then copies into host memory.
  virtual Status download(BufferHandle src, std::size_t src_offset, void* dst, std::size_t bytes,
                          StreamHandle stream = {}) = 0;
  virtual Status fill_zero(BufferHandle buffer, std::size_t offset, std::size_t bytes, StreamHandle stream = {}) = 0;
  virtual Status create_stream(StreamHandle& stream) = 0;
  virtual Status destroy_stream(StreamHandle stream) = 0;
  virtual Status synchronize(StreamHandle stream = {}) = 0;
  virtual Status create_workspace(WorkspaceHandle& workspace) = 0;
  virtual Status release_workspace(WorkspaceHandle workspace) = 0;

  // -- field --
  // Initialises `params` (field_layout(config).total f32): hash entries uniform in [-1e-4,
  // 1e-4], MLP weights uniform in +-sqrt(6 / (fan_in + fan_out)); deterministic for a seed
  // (both backends produce the same values from the same seed: element i is
  // (2 u - 1) * half_width with u = compute_random_unit(seed, i), below).
  virtual Status field_init(const FieldConfig& config, BufferHandle params, std::uint64_t seed,
                            StreamHandle stream = {}) = 0;
  // Hash-grid encoding (trilinear interpolation per level) -> density MLP -> sigma, and (unless
  // density_only) colour MLP on [geo features, SH_4(direction)] -> rgb. With a valid
  // workspace, keeps what field_backward needs (valid until the next forward on it).
  virtual Status field_forward(const FieldConfig& config, BufferHandle params, const FieldQuery& query,
                               const FieldOutput& output, WorkspaceHandle workspace, StreamHandle stream = {}) = 0;
  // Given dL/dsigma (f32 N) and dL/drgb (f32 N x 3) for the last forward on `workspace`, adds
  // dL/dparams into `gradients` (f32, layout total; the caller zeroes it per step).
  virtual Status field_backward(const FieldConfig& config, BufferHandle params, const FieldQuery& query,
                                BufferHandle d_density, BufferHandle d_rgb, WorkspaceHandle workspace,
                                BufferHandle gradients, StreamHandle stream = {}) = 0;

  // -- rays --
  // Draws `count` training rays uniformly over the pixels of frames[0..frame_count) (a buffer of
  // RayFrame) with their target colours (and depths), deterministic for `seed`.
  virtual Status sample_training_rays(BufferHandle frames, std::uint32_t frame_count, BufferHandle images,
                                      std::uint32_t count, std::uint64_t seed, const TrainingRays& output,
                                      StreamHandle stream = {}) = 0;
  // Rays through the pixel centres first_pixel .. first_pixel+count-1 (row-major) of one camera.
  virtual Status camera_rays(const RayFrame& camera, std::uint32_t first_pixel, std::uint32_t count,
                             const RayBatch& output, StreamHandle stream = {}) = 0;
  virtual Status march_rays(const OccupancyGrid& grid, const MarchConfig& config, const RayBatch& rays,
                            const SampleBatch& samples, MarchResult& result, StreamHandle stream = {}) = 0;

  // -- compositing and loss --
  virtual Status composite_forward(const CompositeConfig& config, const SampleBatch& samples,
                                   std::uint32_t ray_count, BufferHandle density, BufferHandle rgb,
                                   const CompositeOutput& output, StreamHandle stream = {}) = 0;
  // From dL/d(ray rgb) (f32 rays x 3) and optionally dL/d(ray depth) (f32 rays; may be invalid)
  // computes dL/dsigma (f32 S) and dL/d(sample rgb) (f32 S x 3).
  virtual Status composite_backward(const CompositeConfig& config, const SampleBatch& samples,
                                    std::uint32_t ray_count, BufferHandle density, BufferHandle rgb,
                                    const CompositeOutput& forward, BufferHandle d_ray_rgb,
                                    BufferHandle d_ray_depth, BufferHandle d_density, BufferHandle d_rgb,
                                    StreamHandle stream = {}) = 0;
  // Mean colour loss over rays of predicted rgb (f32 rays x 3) against target_rgba's rgb; writes
  // dL/dpred (f32 rays x 3) and returns the mean loss (waits for the stream). The mean runs over
  // rays and the 3 channels of the per-element penalty r^2 (l2, so the loss is the MSE) or
  // 0.5 r^2 for |r| <= delta, delta (|r| - delta / 2) beyond (huber); depth_loss likewise.
  virtual Status color_loss(const LossConfig& config, BufferHandle predicted, BufferHandle target_rgba,
                            std::uint32_t ray_count, BufferHandle d_predicted, double& loss,
                            StreamHandle stream = {}) = 0;
  // Depth supervision (RGB-D runs): mean loss of predicted ray depth (f32 rays, composite
  // depth) against target depth (f32 rays, TrainingRays::target_depth) over rays whose target is
  // > 0, times `weight`; writes dL/dpred (f32 rays; 0 where the target is 0) for
  // composite_backward's d_ray_depth and returns the loss (waits for the stream).
  virtual Status depth_loss(const LossConfig& config, float weight, BufferHandle predicted, BufferHandle target,
                            std::uint32_t ray_count, BufferHandle d_predicted, double& loss,
                            StreamHandle stream = {}) = 0;
  // One Adam step on params[offset, offset+count) (f32 elements), moments m, v alike; `step` is
  // the 1-based step number for bias correction.
  virtual Status adam_step(const AdamConfig& config, BufferHandle params, BufferHandle gradients,
                           BufferHandle first_moment, BufferHandle second_moment, std::uint64_t offset,
                           std::uint64_t count, std::uint64_t step, StreamHandle stream = {}) = 0;

  // -- occupancy grid --
  // Picks `uniform_count` cells uniformly and `occupied_count` among currently occupied cells,
  // one jittered position inside each: positions f32 N x 3, cells u32 N; returns N.
  virtual Status occupancy_sample_cells(const OccupancyGrid& grid, std::uint32_t uniform_count,
                                        std::uint32_t occupied_count, std::uint64_t seed, BufferHandle positions,
                                        BufferHandle cells, std::uint32_t& count, StreamHandle stream = {}) = 0;
  // density[c] = max(decay * density[c], sigma of the samples in c) for the sampled cells, decay
  // only for the others; then rebuilds the bitfield.
  virtual Status occupancy_update(const OccupancyGrid& grid, const OccupancyUpdateConfig& config,
                                  BufferHandle cells, BufferHandle sample_density, std::uint32_t count,
                                  StreamHandle stream = {}) = 0;

  // -- ray-casting triangulation (paper Sec. IV-C) --
  // counters: u32 cascades x R^3 (grid indexing). Adds 1 to the cell of every sample whose
  // weight w_i (Eq. 5) exceeds weight_threshold.
  virtual Status triangulation_accumulate(const OccupancyGrid& grid, BufferHandle counters,
                                          const SampleBatch& samples, BufferHandle weights,
                                          std::uint32_t sample_count, float weight_threshold,
                                          StreamHandle stream = {}) = 0;
  // Adds `boost` to the cells containing the given points (f32 M x 3, field space): sparse map
  // points mark likely surface ("we add a significant number to the sample counter").
  virtual Status triangulation_boost(const OccupancyGrid& grid, BufferHandle counters, BufferHandle points,
                                     std::uint32_t point_count, std::uint32_t boost, StreamHandle stream = {}) = 0;

  // -- inference rendering (appended; see RenderConfig above) --
  // Renders `rays` (a RayBatch, e.g. from camera_rays) through the field and the occupancy grid
  // in rounds with early ray termination; waits for the stream (stats is a host result). The
  // backend keeps its own scratch (sample lists, ray state), counted in memory_usage. Backends
  // without it return unimplemented and callers fall back to march_rays -> field_forward ->
  // composite_forward.
  virtual Status render_rays(const FieldConfig& config, BufferHandle params, const OccupancyGrid& grid,
                             const RenderConfig& render, const RayBatch& rays, const RenderOutput& output,
                             RenderStats& stats, StreamHandle stream = {}) {
    (void)config, (void)params, (void)grid, (void)render, (void)rays, (void)output, (void)stream;
    stats = RenderStats{};
    return Status::unimplemented("this compute backend has no render_rays; use march_rays + field_forward + "
                                 "composite_forward");
  }

  // -- input gradients (appended; photometric pose refinement, see FieldInputGradients above) --
  // field_backward that also writes the input gradients `inputs` asks for. `gradients` may be
  // invalid: then no parameter gradient is computed or added (pose-only passes, tests).
  virtual Status field_backward_inputs(const FieldConfig& config, BufferHandle params, const FieldQuery& query,
                                       BufferHandle d_density, BufferHandle d_rgb, WorkspaceHandle workspace,
                                       BufferHandle gradients, const FieldInputGradients& inputs,
                                       StreamHandle stream = {}) {
    (void)config, (void)params, (void)query, (void)d_density, (void)d_rgb, (void)workspace, (void)gradients,
        (void)inputs, (void)stream;
    return Status::unimplemented("this compute backend has no field_backward_inputs (input gradients for "
                                 "photometric pose refinement); turn pose refinement off or use gpu_cpu");
  }
  // Chains per-sample input gradients (f32 S x 3 each, from field_backward_inputs on the samples'
  // positions and directions) to the rays they were marched from. The march places sample i of a
  // ray at x_i = o + t_i d with direction d, so with t_i and dt_i held fixed (the placement is
  // piecewise constant in the ray: lattice and skipped cells do not move under an infinitesimal
  // change): dL/do = sum_i dL/dx_i, dL/dd = sum_i (t_i dL/dx_i + dL/d dir_i), over each ray's
  // range in samples.ray_ranges, summed in sample order. d_sample_directions may be invalid (no
  // direction term). Rays with no samples get 0.
  virtual Status ray_gradients(const SampleBatch& samples, std::uint32_t ray_count, BufferHandle d_sample_positions,
                               BufferHandle d_sample_directions, const RayGradients& output,
                               StreamHandle stream = {}) {
    (void)samples, (void)ray_count, (void)d_sample_positions, (void)d_sample_directions, (void)output,
        (void)stream;
    return Status::unimplemented("this compute backend has no ray_gradients (photometric pose refinement); turn "
                                 "pose refinement off or use gpu_cpu");
  }

  // -- training-step helpers (appended in SDK 1.5; see OccupancyFinalizeConfig and ColorAffine
  // above). Backends without them return unimplemented and nerf_map runs the same arithmetic on
  // the host (downloading what it needs).
  // Masks and counts the bitfield (and with config.adaptive rebuilds it from grid.density):
  // keep_empty, mean_excluded: u8 bitfields of cascades x R^3 / 8 bytes (grid bit order) or
  // invalid (none). A cell is occupied when density > threshold and its keep_empty bit is clear.
  // Waits for the stream (result is a host result).
  virtual Status occupancy_finalize(const OccupancyGrid& grid, const OccupancyFinalizeConfig& config,
                                    BufferHandle keep_empty, BufferHandle mean_excluded,
                                    OccupancyFinalizeResult& result, StreamHandle stream = {}) {
    (void)grid, (void)config, (void)keep_empty, (void)mean_excluded, (void)stream;
    result = OccupancyFinalizeResult{};
    return Status::unimplemented("this compute backend has no occupancy_finalize (SDK 1.5)");
  }
  // Seeds the grid where sparse map points lie (paper Sec. IV-C: landmarks mark likely surface):
  // for each of the `count` cell indices in `cells` (u32, grid indexing, computed by the caller;
  // repeats allowed) density = max(density, density_floor) and the cell's bit set. A cell index
  // outside the grid is an error, and nothing is changed then.
  virtual Status occupancy_mark_cells(const OccupancyGrid& grid, BufferHandle cells, std::uint32_t count,
                                      float density_floor, StreamHandle stream = {}) {
    (void)grid, (void)cells, (void)count, (void)density_floor, (void)stream;
    return Status::unimplemented("this compute backend has no occupancy_mark_cells (SDK 1.5)");
  }
  // corrected: f32 rays x 3, C' of every ray (may alias nothing else).
  virtual Status color_affine_forward(const ColorAffine& affine, BufferHandle corrected, StreamHandle stream = {}) {
    (void)affine, (void)corrected, (void)stream;
    return Status::unimplemented("this compute backend has no color_affine_forward (SDK 1.5)");
  }
  // d_rgb: f32 rays x 3, dL/dC' on entry, overwritten with dL/dC = g (.) dL/dC'; gradients per
  // ColorAffineGradients. Sums over a frame's rays are accumulated in double and written as f32:
  // gpu_cpu in ray order (results repeat bitwise), gpu_cuda by atomics (order varies by run).
  virtual Status color_affine_backward(const ColorAffine& affine, BufferHandle d_rgb,
                                       const ColorAffineGradients& gradients, StreamHandle stream = {}) {
    (void)affine, (void)d_rgb, (void)gradients, (void)stream;
    return Status::unimplemented("this compute backend has no color_affine_backward (SDK 1.5)");
  }
  // Near-camera gradient scaling (Philip & Deschaintre, EGSR 2023): multiplies each sample's
  // dL/dsigma (d_density, f32 S) and dL/drgb (d_rgb, f32 S x 3; may be invalid) by
  // s = min(1, (t / t0)^2), t from samples.t (field units from the ray's origin), t0 in field units
  // (t0 <= 0: s = 1). mean_factor: f32 [1], written with the mean of s over the S samples (1 for
  // none); may be invalid. Nothing comes back to the host, so the step does not wait.
  virtual Status scale_near_gradients(const SampleBatch& samples, std::uint32_t sample_count, float t0,
                                      BufferHandle d_density, BufferHandle d_rgb, BufferHandle mean_factor,
                                      StreamHandle stream = {}) {
    (void)samples, (void)sample_count, (void)t0, (void)d_density, (void)d_rgb, (void)mean_factor, (void)stream;
    return Status::unimplemented("this compute backend has no scale_near_gradients (SDK 1.5)");
  }

  // -- depth read-outs in the renderer (appended in SDK 1.6; see RenderReadout above) --
  // render_rays (same rounds, samples, retirement and outputs, and the same equality with
  // march_rays -> field_forward -> composite_forward up to float rounding), plus the readout's
  // crossing per ray, its colour-free mode and its opacity stop. Waits for the stream, as
  // render_rays. Backends without it return unimplemented; a map then renders colour with
  // render_rays and reads depths from its own density pass.
  virtual Status render_rays_readout(const FieldConfig& config, BufferHandle params, const OccupancyGrid& grid,
                                     const RenderConfig& render, const RayBatch& rays, const RenderOutput& output,
                                     const RenderReadout& readout, RenderStats& stats, StreamHandle stream = {}) {
    (void)config, (void)params, (void)grid, (void)render, (void)rays, (void)output, (void)readout, (void)stream;
    stats = RenderStats{};
    return Status::unimplemented("this compute backend has no render_rays_readout (SDK 1.6)");
  }
};

ORBEEZ_SDK_NAMESPACE_END
