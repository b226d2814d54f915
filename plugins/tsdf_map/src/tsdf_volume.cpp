// TsdfVolume implementation: projective, frustum-limited fusion into OpenVDB grids, ray casting,
// meshing and .vdb I/O. See tsdf_volume.h for frames, units and the grid layout.
#include "tsdf_volume.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <mutex>

namespace orbeez::tsdf {
namespace {

using openvdb::Coord;
using FloatLeaf = openvdb::FloatGrid::TreeType::LeafNodeType;
using ColorLeaf = openvdb::Vec3SGrid::TreeType::LeafNodeType;
constexpr int kLeafDim = FloatLeaf::DIM;  // 8 voxels per leaf edge
constexpr int kLeafMask = ~(kLeafDim - 1);

void initialize_openvdb_once() {
  static std::once_flag once;
  std::call_once(once, [] { openvdb::initialize(); });
}

inline Coord leaf_origin(const Coord& ijk) {
  return Coord(ijk.x() & kLeafMask, ijk.y() & kLeafMask, ijk.z() & kLeafMask);
}

inline bool depth_ok(float d, float min_depth, float max_depth) {
  return d >= min_depth && d <= max_depth;  // false for NaN as well
}

// Trilinear interpolation of the 8 voxels around index-space point p; `all_active` tells whether
// every corner was observed (the value is meaningless for the surface otherwise).
template <typename Accessor>
float trilinear(Accessor& acc, const openvdb::Vec3d& p, bool& all_active) {
  const double fx = std::floor(p.x()), fy = std::floor(p.y()), fz = std::floor(p.z());
  const Coord base(static_cast<int>(fx), static_cast<int>(fy), static_cast<int>(fz));
  const double tx = p.x() - fx, ty = p.y() - fy, tz = p.z() - fz;
  float v[8];
  all_active = true;
  for (int i = 0; i < 8; ++i) {
    const Coord c = base.offsetBy(i & 1, (i >> 1) & 1, (i >> 2) & 1);
    all_active &= acc.probeValue(c, v[i]);
  }
  const double x00 = v[0] + tx * (v[1] - v[0]), x10 = v[2] + tx * (v[3] - v[2]);
  const double x01 = v[4] + tx * (v[5] - v[4]), x11 = v[6] + tx * (v[7] - v[6]);
  const double y0 = x00 + ty * (x10 - x00), y1 = x01 + ty * (x11 - x01);
  return static_cast<float>(y0 + tz * (y1 - y0));
}

// The field at index-space point p from the observed corners of its trilinear stencil:
// trilinear interpolation with the unobserved corners left out and the weights renormalised.
// `observed` is the observed corners' share of the trilinear weight: 1 = whole stencil (plain
// trilinear), 0 = none (value undefined), in between = an estimate, always within the range of
// the observed values, so unobserved space never creates a sign change. At the rim of the
// observed region the estimate can be off by up to a voxel along the ray. (A least-squares
// linear fit over the 4x4x4 neighbourhood was tried instead: it extrapolates past the observed
// values, made false crossings in front of surfaces and raised 7-Scenes Depth L1.)
template <typename Accessor>
float field_observed(Accessor& acc, const openvdb::Vec3d& p, double& observed) {
  const double fx = std::floor(p.x()), fy = std::floor(p.y()), fz = std::floor(p.z());
  const Coord base(static_cast<int>(fx), static_cast<int>(fy), static_cast<int>(fz));
  const double t[3] = {p.x() - fx, p.y() - fy, p.z() - fz};
  double value = 0.0, wsum = 0.0;
  int count = 0;
  for (int i = 0; i < 8; ++i) {
    const int o[3] = {i & 1, (i >> 1) & 1, (i >> 2) & 1};
    float v;
    if (!acc.probeValue(base.offsetBy(o[0], o[1], o[2]), v)) continue;
    double w = 1.0;
    for (int a = 0; a < 3; ++a) w *= o[a] ? t[a] : 1.0 - t[a];
    value += w * v;
    wsum += w;
    ++count;
  }
  if (count == 8) {
    observed = 1.0;
    return static_cast<float>(value);
  }
  if (count == 0) {
    observed = 0.0;
    return 0.0f;
  }
  // A corner can carry zero trilinear weight (p on a cell face): fall back to the plain mean.
  observed = std::clamp(wsum, 1e-5, 1.0 - 1e-5);  // defined, and never taken for a whole stencil
  if (!(wsum > 1e-9)) {
    value = 0.0;
    for (int i = 0; i < 8; ++i) {
      float v;
      if (acc.probeValue(base.offsetBy(i & 1, (i >> 1) & 1, (i >> 2) & 1), v)) value += v;
    }
    return static_cast<float>(value / count);
  }
  return static_cast<float>(value / wsum);
}

// Colour at p: trilinear over the corners that hold colour evidence (weight > 0: in density mode
// free voxels are observed but carry no colour), renormalised.
template <typename ColorAccessor, typename WeightAccessor>
openvdb::Vec3s trilinear_color(ColorAccessor& cacc, WeightAccessor& wacc, const openvdb::Vec3d& p) {
  const double fx = std::floor(p.x()), fy = std::floor(p.y()), fz = std::floor(p.z());
  const Coord base(static_cast<int>(fx), static_cast<int>(fy), static_cast<int>(fz));
  const double t[3] = {p.x() - fx, p.y() - fy, p.z() - fz};
  openvdb::Vec3d sum(0.0);
  double wsum = 0.0;
  for (int i = 0; i < 8; ++i) {
    const int o[3] = {i & 1, (i >> 1) & 1, (i >> 2) & 1};
    const Coord c = base.offsetBy(o[0], o[1], o[2]);
    float weight = 0.0f;
    openvdb::Vec3s colour;
    if (!wacc.probeValue(c, weight) || !(weight > 0.0f) || !cacc.probeValue(c, colour)) continue;
    double w = 1.0;
    for (int a = 0; a < 3; ++a) w *= o[a] ? t[a] : 1.0 - t[a];
    sum += w * openvdb::Vec3d(colour);
    wsum += w;
  }
  return wsum > 0 ? openvdb::Vec3s(sum / wsum) : openvdb::Vec3s(0.0f);
}

}  // namespace

struct TsdfVolume::Arena {
  explicit Arena(int threads) : arena(std::max(1, threads)) {}
  tbb::task_arena arena;
};

TsdfVolume::TsdfVolume(const VolumeOptions& options) : options_(options) {
  initialize_openvdb_once();
  arena_ = std::make_unique<Arena>(options_.threads);
  clear();
}

TsdfVolume::~TsdfVolume() = default;

void TsdfVolume::clear() {
  const double vs = options_.voxel_size;
  const float background = options_.mode == Mode::tsdf ? static_cast<float>(options_.truncation) : 0.0f;
  field_ = openvdb::FloatGrid::create(background);
  weight_ = openvdb::FloatGrid::create(0.0f);
  color_ = openvdb::Vec3SGrid::create(openvdb::Vec3s(0.0f));
  const auto transform = openvdb::math::Transform::createLinearTransform(vs);
  for (openvdb::GridBase* g :
       {static_cast<openvdb::GridBase*>(field_.get()), static_cast<openvdb::GridBase*>(weight_.get()),
        static_cast<openvdb::GridBase*>(color_.get())}) {
    g->setTransform(transform->copy());
  }
  field_->setName(options_.mode == Mode::tsdf ? "tsdf" : "density");
  field_->setGridClass(options_.mode == Mode::tsdf ? openvdb::GRID_LEVEL_SET : openvdb::GRID_FOG_VOLUME);
  weight_->setName("weight");
  color_->setName("color");
}

void TsdfVolume::set_surface_options(double render_step_fraction, double min_weight) {
  options_.render_step_fraction = render_step_fraction;
  options_.min_weight = min_weight;
}

bool TsdfVolume::empty() const { return field_->tree().activeVoxelCount() == 0; }
std::uint64_t TsdfVolume::active_voxels() const { return field_->tree().activeVoxelCount(); }
std::uint64_t TsdfVolume::memory_bytes() const {
  return field_->tree().memUsage() + weight_->tree().memUsage() + color_->tree().memUsage();
}

template <typename Body>
void TsdfVolume::parallel(Body&& body) const {
  arena_->arena.execute(body);
}

float TsdfVolume::read_log_odds(float raw) const {
  return std::clamp(raw, static_cast<float>(options_.log_odds_min),
                    static_cast<float>(options_.log_odds_max));
}

sdk::Status TsdfVolume::integrate(const sdk::DepthView& depth, const sdk::ColorView& color,
                                  const sdk::Camera& camera, const sdk::SE3& T_world_cam, float sign,
                                  IntegrateStats* stats_out) {
  IntegrateStats stats;
  if (!camera.valid()) return sdk::Status::invalid_argument("tsdf: camera has no size or focal length");
  if (depth.empty()) return sdk::Status::invalid_argument("tsdf: empty depth image");
  if (depth.width != camera.width || depth.height != camera.height || depth.channels != 1) {
    return sdk::Status::invalid_argument("tsdf: depth image is " + std::to_string(depth.width) + "x" +
                                         std::to_string(depth.height) + "x" + std::to_string(depth.channels) +
                                         ", camera is " + std::to_string(camera.width) + "x" +
                                         std::to_string(camera.height) + "x1");
  }
  const bool has_color = !color.empty();
  if (has_color && (color.width != depth.width || color.height != depth.height ||
                    (color.channels != 1 && color.channels != 3))) {
    return sdk::Status::invalid_argument("tsdf: colour image size or channels do not match the depth image");
  }
  const int W = camera.width, H = camera.height;
  const double vs = options_.voxel_size;
  const float min_depth = static_cast<float>(options_.min_depth),
              max_depth = static_cast<float>(options_.max_depth);
  const bool density = options_.mode == Mode::density;
  const float trunc = static_cast<float>(options_.truncation);
  // Density: a hit is within half a voxel of the depth; the band beyond it is unknown.
  const float hit_band = static_cast<float>(0.5 * vs * std::sqrt(3.0));

  // Normalised coordinates of every pixel (cached per camera: undistortion is iterative).
  if (rays_.size() != static_cast<std::size_t>(W) * H || rays_camera_.width != W ||
      rays_camera_.height != H || rays_camera_.fx != camera.fx || rays_camera_.fy != camera.fy ||
      rays_camera_.cx != camera.cx || rays_camera_.cy != camera.cy ||
      rays_camera_.distortion != camera.distortion || rays_camera_.model != camera.model) {
    rays_.resize(static_cast<std::size_t>(W) * H);
    for (int v = 0; v < H; ++v)
      for (int u = 0; u < W; ++u)
        rays_[static_cast<std::size_t>(v) * W + u] =
            camera.pixel_to_normalized(Eigen::Vector2d(u, v)).cast<float>();
    rays_camera_ = camera;
  }

  const Eigen::Matrix3d R_wc = T_world_cam.rotation_matrix();
  const Eigen::Vector3d t_wc = T_world_cam.translation();

  // The depth that is fused: invalid and out-of-range pixels as 0, and depth edges removed. A
  // pure function of the input, so removing an observation sees exactly what adding it saw.
  filtered_.resize(static_cast<std::size_t>(W) * H);
  const float jump = static_cast<float>(options_.edge_jump_ratio);
  parallel([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, H), [&](const tbb::blocked_range<int>& rows) {
      for (int v = rows.begin(); v < rows.end(); ++v) {
        const float* row = depth.row(v);
        float* out = filtered_.data() + static_cast<std::size_t>(v) * W;
        for (int u = 0; u < W; ++u) {
          const float d = row[u];
          float keep = depth_ok(d, min_depth, max_depth) ? d : 0.0f;
          if (keep > 0 && jump > 0) {
            const float limit = jump * d;
            auto far_from = [&](float n) { return !(n > 0) || std::abs(n - d) > limit; };
            // Missing neighbours (0/NaN) count as edges too: the mixed pixel borders a hole.
            if ((u > 0 && far_from(row[u - 1])) || (u + 1 < W && far_from(row[u + 1])) ||
                (v > 0 && far_from(depth.row(v - 1)[u])) || (v + 1 < H && far_from(depth.row(v + 1)[u]))) {
              keep = 0.0f;
            }
          }
          out[u] = keep;
        }
      }
    });
  });

  // 1. Blocks the frame touches: sample each (strided) pixel's ray over the updated depth
  // interval - the truncation band for a TSDF, camera to surface for density - at a quarter of a
  // leaf. Only these blocks are visited, so cost follows what the camera sees.
  using Clock = std::chrono::steady_clock;
  auto ms = [](Clock::time_point a) {
    return 1000.0 * std::chrono::duration<double>(Clock::now() - a).count();
  };
  auto phase = Clock::now();
  const int stride = std::max(1, options_.block_pixel_stride);
  const double sample_step = 0.25 * kLeafDim * vs;
  std::atomic<std::size_t> valid_pixels{0};
  // Per thread: the blocks found, behind a small direct-mapped cache of recent blocks, because
  // neighbouring pixels and samples hit the same few blocks hundreds of times.
  struct Found {
    std::vector<Coord> blocks;
    std::vector<Coord> cache = std::vector<Coord>(1024, Coord(std::numeric_limits<int>::max()));
  };
  tbb::enumerable_thread_specific<Found> local_blocks;
  parallel([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, H), [&](const tbb::blocked_range<int>& rows) {
      Found& found = local_blocks.local();
      std::size_t valid = 0;
      for (int v = rows.begin(); v < rows.end(); ++v) {
        const float* row = filtered_.data() + static_cast<std::size_t>(v) * W;
        for (int u = 0; u < W; ++u) {
          const float d = row[u];
          if (!(d > 0)) continue;
          ++valid;
          if (v % stride != 0 || u % stride != 0) continue;
          const Eigen::Vector2f& xy = rays_[static_cast<std::size_t>(v) * W + u];
          const Eigen::Vector3d ray_w =
              R_wc * Eigen::Vector3d(xy.x(), xy.y(), 1.0) / vs;  // index units per metre of z
          const Eigen::Vector3d origin = t_wc / vs;
          const double z0 = density ? min_depth : std::max<double>(min_depth, d - trunc);
          const double z1 = d + (density ? hit_band : trunc);
          const int n = static_cast<int>(std::ceil((z1 - z0) / sample_step));
          for (int i = 0; i <= n; ++i) {
            const double z = std::min(z1, z0 + i * sample_step);
            const Eigen::Vector3d p = origin + z * ray_w;
            const Coord o = leaf_origin(Coord(static_cast<int>(std::floor(p.x() + 0.5)),
                                              static_cast<int>(std::floor(p.y() + 0.5)),
                                              static_cast<int>(std::floor(p.z() + 0.5))));
            const std::size_t h = (static_cast<std::size_t>(o.x() >> 3) * 73856093u ^
                                   static_cast<std::size_t>(o.y() >> 3) * 19349663u ^
                                   static_cast<std::size_t>(o.z() >> 3) * 83492791u) &
                                  1023u;
            if (found.cache[h] == o) continue;
            found.cache[h] = o;
            found.blocks.push_back(o);
          }
        }
      }
      valid_pixels += valid;
    });
  });
  stats.valid_pixels = valid_pixels.load();
  if (stats.valid_pixels == 0) {
    if (stats_out) *stats_out = stats;
    return sdk::Status::ok();
  }
  std::vector<Coord> blocks;
  for (auto& local : local_blocks) blocks.insert(blocks.end(), local.blocks.begin(), local.blocks.end());
  std::sort(blocks.begin(), blocks.end());
  blocks.erase(std::unique(blocks.begin(), blocks.end()), blocks.end());
  stats.ms_find = ms(phase);
  phase = Clock::now();

  // 2. Allocate the leaves serially (tree topology is not thread-safe); removal only visits
  // leaves that exist. After this the parallel pass only writes inside distinct leaves.
  struct Block {
    FloatLeaf* field;
    FloatLeaf* weight;
    ColorLeaf* color;
    bool created;
  };
  std::vector<Block> work;
  work.reserve(blocks.size());
  auto& field_tree = field_->tree();
  auto& weight_tree = weight_->tree();
  auto& color_tree = color_->tree();
  for (const Coord& o : blocks) {
    FloatLeaf* f = field_tree.probeLeaf(o);
    const bool created = f == nullptr;
    if (created) {
      if (sign < 0) continue;
      f = field_tree.touchLeaf(o);
    }
    work.push_back({f, weight_tree.touchLeaf(o), color_tree.touchLeaf(o), created});
  }
  stats.blocks = work.size();
  stats.ms_allocate = ms(phase);
  phase = Clock::now();

  // 3. Project every voxel centre of the visited blocks into the image and update it.
  const Eigen::Matrix3d R_cw = R_wc.transpose();
  const Eigen::Vector3d t_cw = -(R_cw * t_wc);
  const Eigen::Matrix3d A = R_cw * vs;  // index -> camera, linear part
  const bool distorted = camera.has_distortion();
  const double fx = camera.fx, fy = camera.fy, cx = camera.cx, cy = camera.cy;
  const double ref2 = options_.weight_reference_depth * options_.weight_reference_depth;
  const double weight_exp = options_.weight_exponent;
  const float behind = static_cast<float>(options_.behind_weight);
  const float miss = static_cast<float>(options_.log_odds_miss),
              hit = static_cast<float>(options_.log_odds_hit);
  std::atomic<std::size_t> updated{0};
  parallel([&] {
    tbb::parallel_for(
        tbb::blocked_range<std::size_t>(0, work.size(), 4), [&](const tbb::blocked_range<std::size_t>& r) {
          std::size_t count = 0;
          for (std::size_t b = r.begin(); b < r.end(); ++b) {
            Block& blk = work[b];
            const Coord o = blk.field->origin();
            float* field_data = blk.field->buffer().data();
            float* weight_data = blk.weight->buffer().data();
            openvdb::Vec3s* color_data = blk.color->buffer().data();
            auto& field_mask = blk.field->getValueMask();
            auto& weight_mask = blk.weight->getValueMask();
            auto& color_mask = blk.color->getValueMask();
            const Eigen::Vector3d p0 = A * Eigen::Vector3d(o.x(), o.y(), o.z()) + t_cw;
            for (int lx = 0; lx < kLeafDim; ++lx) {
              for (int ly = 0; ly < kLeafDim; ++ly) {
                Eigen::Vector3d pc = p0 + A.col(0) * lx + A.col(1) * ly;
                const openvdb::Index row_off = static_cast<openvdb::Index>((lx << 6) | (ly << 3));
                for (int lz = 0; lz < kLeafDim; ++lz, pc += A.col(2)) {
                  const openvdb::Index off = row_off + static_cast<openvdb::Index>(lz);
                  if (pc.z() < 1e-3) continue;
                  double u, v;
                  if (distorted) {
                    const Eigen::Vector2d uv = camera.project(pc);
                    u = uv.x();
                    v = uv.y();
                  } else {
                    const double inv_z = 1.0 / pc.z();
                    u = fx * pc.x() * inv_z + cx;
                    v = fy * pc.y() * inv_z + cy;
                  }
                  if (!(u > -0.5 && v > -0.5 && u < W - 0.5 && v < H - 0.5)) continue;
                  const int ui = static_cast<int>(u + 0.5), vi = static_cast<int>(v + 0.5);
                  const float d = filtered_[static_cast<std::size_t>(vi) * W + ui];
                  if (!(d > 0)) continue;
                  const float sdf = d - static_cast<float>(pc.z());
                  float obs;
                  float w;
                  bool colour_update;
                  if (density) {
                    if (sdf < -hit_band) continue;
                    const bool is_hit = sdf <= hit_band;
                    obs = is_hit ? hit : miss;
                    w = is_hit ? 1.0f : 0.0f;  // weight counts hits
                    colour_update = is_hit;
                  } else {
                    if (sdf < -trunc) continue;  // hidden behind the surface: unknown
                    obs = std::min(sdf, trunc);
                    // Exponents 1, 2 and 0 without pow() (it would cost more than the update).
                    w = weight_exp == 1.0   ? static_cast<float>(options_.weight_reference_depth / d)
                        : weight_exp == 2.0 ? static_cast<float>(ref2 / (static_cast<double>(d) * d))
                        : weight_exp == 0.0
                            ? 1.0f
                            : static_cast<float>(std::pow(options_.weight_reference_depth / d, weight_exp));
                    if (sdf < 0 && behind < 1.0f) w *= 1.0f + (behind - 1.0f) * (-sdf / trunc);
                    colour_update = true;
                  }
                  w *= sign;
                  openvdb::Vec3s c(0.0f);
                  if (has_color) {
                    for (int ch = 0; ch < 3; ++ch)
                      c[ch] = color.at(ui, vi, color.channels == 3 ? ch : 0) / 255.0f;
                  }
                  // Raw leaf buffers: this thread owns the leaf, and the masks say what is observed.
                  const bool was_on = weight_mask.isOn(off);
                  const float W0 = was_on ? weight_data[off] : 0.0f;
                  const float F0 = was_on ? field_data[off] : 0.0f;
                  const openvdb::Vec3s c0 = was_on ? color_data[off] : openvdb::Vec3s(0.0f);
                  auto set_off = [&](float background) {
                    field_data[off] = background;
                    weight_data[off] = 0.0f;
                    color_data[off] = openvdb::Vec3s(0.0f);
                    field_mask.setOff(off);
                    weight_mask.setOff(off);
                    color_mask.setOff(off);
                  };
                  auto set_on = [&](float f, float wt, const openvdb::Vec3s& col) {
                    field_data[off] = f;
                    weight_data[off] = wt;
                    color_data[off] = col;
                    field_mask.setOn(off);
                    weight_mask.setOn(off);
                    color_mask.setOn(off);
                  };
                  if (density) {
                    // Log-odds add exactly (clamped only when read); the weight counts hits. A voxel is
                    // observed while it holds any evidence.
                    const float F1 = F0 + sign * obs;
                    const float W1 = std::max(0.0f, W0 + w);
                    if (std::abs(F1) < 1e-5f && W1 <= 0.0f) {
                      set_off(0.0f);
                    } else {
                      set_on(
                          F1, W1,
                          colour_update ? (W1 > 0.0f ? (c0 * W0 + c * w) / W1 : openvdb::Vec3s(0.0f)) : c0);
                    }
                  } else {
                    const float W1 = W0 + w;
                    // Removed the last observation: back to unobserved. The test is relative: a
                    // weight summed and subtracted in float keeps a residue of a few ulps of the
                    // sum (~1e-7 of it per operation), and a voxel left on with that residue holds
                    // a distance of (F0 W0 + obs w) / residue, i.e. noise, where a fresh
                    // integration has nothing: after ORB loop closing and BA had moved every
                    // keyframe a few times, the demo's TSDF rendered 7.6 cm Depth L1 against 0.94
                    // cm for the same keyframes integrated once at their final poses
                    // (RepeatedMovesEqualAFreshIntegration). 1e-5 leaves room for ~100 operations.
                    if (W1 <= 1e-5f * (W0 + std::abs(w))) {
                      set_off(trunc);
                    } else {
                      // Distance and colour are weighted means with the same per-pixel weight;
                      // a removal can still leave rounding beyond the truncation band: clamp.
                      const float F1 = std::clamp((F0 * W0 + obs * w) / W1, -trunc, trunc);
                      set_on(F1, W1, (c0 * W0 + c * w) / W1);
                    }
                  }
                  ++count;
                }
              }
            }
          }
          updated += count;
        });
  });
  stats.voxels_updated = updated.load();
  stats.ms_update = ms(phase);
  phase = Clock::now();

  // 4. Drop leaves left without an observed voxel (new blocks at the band's corners, or blocks
  // emptied by a removal) so memory follows the observed surface.
  for (const Block& blk : work) {
    if (!blk.weight->isEmpty()) continue;
    const Coord o = blk.field->origin();
    delete field_tree.stealNode<FloatLeaf>(o, field_->background(), false);
    delete weight_tree.stealNode<FloatLeaf>(o, 0.0f, false);
    delete color_tree.stealNode<ColorLeaf>(o, openvdb::Vec3s(0.0f), false);
  }
  stats.ms_prune = ms(phase);
  if (stats_out) *stats_out = stats;
  return sdk::Status::ok();
}

sdk::Status TsdfVolume::render(const sdk::RenderRequest& request, sdk::RenderResult& result) const {
  const sdk::Camera& cam = request.camera;
  if (!cam.valid()) return sdk::Status::invalid_argument("tsdf: render camera has no size or focal length");
  const int W = cam.width, H = cam.height;
  result.color = request.want_color ? sdk::FloatImage(W, H, 3, 0.0f) : sdk::FloatImage();
  result.depth = sdk::DepthImage(W, H, 1, 0.0f);
  result.opacity = sdk::FloatImage(W, H, 1, 0.0f);
  if (empty()) return sdk::Status::ok();

  const double vs = options_.voxel_size;
  const bool density = options_.mode == Mode::density;
  const double trunc = options_.truncation;
  const double max_z = request.max_depth > 0 ? request.max_depth : options_.max_depth + trunc;
  const double min_z = std::min(options_.min_depth, max_z);
  const Eigen::Matrix3d R_wc = request.T_world_cam.rotation_matrix();
  const openvdb::Vec3d origin_idx(request.T_world_cam.translation().x() / vs,
                                  request.T_world_cam.translation().y() / vs,
                                  request.T_world_cam.translation().z() / vs);
  const float min_weight = static_cast<float>(options_.min_weight);
  const float occupied = static_cast<float>(options_.occupied_log_odds);
  const double step_fraction = options_.render_step_fraction;

  parallel([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, H), [&](const tbb::blocked_range<int>& rows) {
      auto facc = field_->getConstAccessor();
      auto wacc = weight_->getConstAccessor();
      auto cacc = color_->getConstAccessor();
      for (int v = rows.begin(); v < rows.end(); ++v) {
        for (int u = 0; u < W; ++u) {
          const Eigen::Vector3d dir_cam = cam.ray_direction(Eigen::Vector2d(u, v));  // unit
          if (dir_cam.z() <= 1e-6) continue;
          const Eigen::Vector3d dw = R_wc * dir_cam;
          const openvdb::Vec3d d_idx(dw.x() / vs, dw.y() / vs, dw.z() / vs);  // index units per metre
          const double t_min = min_z / dir_cam.z(), t_max = max_z / dir_cam.z();
          auto at = [&](double t) { return origin_idx + d_idx * t; };
          double t = t_min, prev_t = 0.0;
          float prev_v = 0.0f;
          bool prev_ok = false;
          double hit_t = -1.0;
          while (t <= t_max) {
            const openvdb::Vec3d p = at(t);
            const Coord ijk(static_cast<int>(std::floor(p.x())), static_cast<int>(std::floor(p.y())),
                            static_cast<int>(std::floor(p.z())));
            if (!facc.probeConstLeaf(ijk)) {
              // Empty 8^3 block: jump to where the ray leaves it (a tiny DDA over leaves).
              const Coord lo = leaf_origin(ijk);
              double dt = std::numeric_limits<double>::infinity();
              for (int a = 0; a < 3; ++a) {
                if (d_idx[a] > 1e-12)
                  dt = std::min(dt, (lo[a] + kLeafDim - p[a]) / d_idx[a]);
                else if (d_idx[a] < -1e-12)
                  dt = std::min(dt, (lo[a] - p[a]) / d_idx[a]);
              }
              t += std::max(dt, 1e-3) + 1e-4;
              prev_ok = false;
              continue;
            }
            if (density) {
              // First voxel whose (clamped) log-odds says occupied; linear in log-odds between
              // the two samples for a sub-voxel entry point.
              float raw = 0.0f;
              const Coord nearest(static_cast<int>(std::lround(p.x())), static_cast<int>(std::lround(p.y())),
                                  static_cast<int>(std::lround(p.z())));
              const bool on = facc.probeValue(nearest, raw);
              const float lo = on ? read_log_odds(raw) : 0.0f;
              float wv = 0.0f;
              wacc.probeValue(nearest, wv);
              if (on && lo > occupied && wv >= min_weight) {
                hit_t = t;
                if (prev_ok && prev_v <= occupied && lo != prev_v) {
                  hit_t = prev_t + (t - prev_t) * (occupied - prev_v) / (lo - prev_v);
                }
                break;
              }
              prev_v = lo;
              prev_t = t;
              prev_ok = true;
              t += 0.5 * vs;
              continue;
            }
            // The field from the observed corners only: defined as soon as one corner was seen,
            // so a ray entering the band through a partly observed stencil still sees the
            // positive side, while the band's back (negative voxels next to unobserved ones) gets
            // no false crossing - unobserved space never counts as positive.
            double observed = 0.0;
            const float val = field_observed(facc, p, observed);
            const bool defined = observed > 1e-6;
            if (defined && prev_ok && prev_v > 0.0f && val <= 0.0f) {
              // Zero crossing between prev_t and t: regula falsi, two refinements.
              double a = prev_t, b = t;
              float fa = prev_v, fb = val;
              for (int it = 0; it < 3; ++it) {
                const double m = a + (b - a) * fa / (fa - fb);
                double observed_m = 0.0;
                const float fm = field_observed(facc, at(m), observed_m);
                if (observed_m <= 1e-6 || it == 2) {
                  a = m;
                  b = m;
                  break;
                }
                if (fm > 0) {
                  a = m;
                  fa = fm;
                } else {
                  b = m;
                  fb = fm;
                }
                if (std::abs(fm) < 1e-5f) {
                  a = b = m;
                  break;
                }
              }
              const double tm = a + (b - a) * (fa != fb ? fa / (fa - fb) : 0.5);
              bool w_on = false;
              const float wv = trilinear(wacc, at(tm), w_on);
              if (wv >= min_weight) {
                hit_t = tm;
                break;
              }
            }
            prev_ok = defined;
            prev_v = val;
            prev_t = t;
            // Step by a fraction of the distance the field promises, never below half a voxel.
            // Where the stencil is only partly observed the value promises nothing: half a voxel
            // (a coarse step there used to jump over the surface, and the ray then went on to the
            // background or out of the map: 1 % of the pixels of 7-Scenes). Inside the surface
            // (negative without a crossing) march on at the coarse step.
            const double step = observed < 1.0 - 1e-6 ? 0.5 * vs
                                : val > 0 ? std::max(0.5 * vs, step_fraction * std::min<double>(val, trunc))
                                          : std::max(0.5 * vs, step_fraction * trunc);
            t += step;
          }
          if (hit_t < 0) continue;
          const float z = static_cast<float>(hit_t * dir_cam.z());
          if (z <= 0 || z > max_z) continue;
          result.depth.at(u, v) = z;
          result.opacity.at(u, v) = 1.0f;
          if (request.want_color) {
            const openvdb::Vec3s c = trilinear_color(cacc, wacc, at(hit_t));
            for (int ch = 0; ch < 3; ++ch) result.color.at(u, v, ch) = std::clamp(c[ch], 0.0f, 1.0f);
          }
        }
      }
    });
  });
  return sdk::Status::ok();
}

Mesh TsdfVolume::extract_mesh() const {
  Mesh mesh;
  if (empty()) return mesh;
  std::vector<openvdb::Vec3s> points;
  std::vector<openvdb::Vec3I> tris;
  std::vector<openvdb::Vec4I> quads;
  const bool density = options_.mode == Mode::density;
  const float min_weight = static_cast<float>(options_.min_weight);
  parallel([&] {
    if (!density) {
      openvdb::tools::volumeToMesh(*field_, points, tris, quads, 0.0, 0.0);
    } else {
      // Occupied = inside: mesh the negated, clamped log-odds at minus the threshold.
      openvdb::FloatGrid::Ptr g = openvdb::FloatGrid::create(0.0f);
      g->setTransform(field_->transform().copy());
      g->tree().topologyUnion(field_->tree());
      for (auto it = g->tree().beginValueOn(); it; ++it) {
        it.setValue(-read_log_odds(field_->tree().getValue(it.getCoord())));
      }
      openvdb::tools::volumeToMesh(*g, points, tris, quads, -options_.occupied_log_odds, 0.0);
    }
  });
  // Keep vertices whose interpolation stencil is fully observed: the jump from the band's last
  // negative voxel to the unobserved background behind it would otherwise add a false surface.
  const double vs = options_.voxel_size;
  std::vector<std::int64_t> remap(points.size(), -1);
  {
    auto wacc = weight_->getConstAccessor();
    auto cacc = color_->getConstAccessor();
    for (std::size_t i = 0; i < points.size(); ++i) {
      const openvdb::Vec3d p = openvdb::Vec3d(points[i]) / vs;
      bool all_on = false;
      const float w = trilinear(wacc, p, all_on);
      if (!all_on || w < min_weight) continue;
      remap[i] = static_cast<std::int64_t>(mesh.vertices.size());
      mesh.vertices.emplace_back(points[i].x(), points[i].y(), points[i].z());
      const openvdb::Vec3s c = trilinear_color(cacc, wacc, p);
      mesh.colors.push_back({static_cast<std::uint8_t>(std::lround(std::clamp(c[0], 0.0f, 1.0f) * 255.0f)),
                             static_cast<std::uint8_t>(std::lround(std::clamp(c[1], 0.0f, 1.0f) * 255.0f)),
                             static_cast<std::uint8_t>(std::lround(std::clamp(c[2], 0.0f, 1.0f) * 255.0f))});
    }
  }
  auto add = [&](std::uint32_t a, std::uint32_t b, std::uint32_t c) {
    if (remap[a] < 0 || remap[b] < 0 || remap[c] < 0) return;
    // volumeToMesh winds polygons for an outward normal of the negative (inside) region; PLY
    // viewers expect counter-clockwise front faces seen from outside, which is the reverse.
    mesh.triangles.push_back({static_cast<std::uint32_t>(remap[a]), static_cast<std::uint32_t>(remap[c]),
                              static_cast<std::uint32_t>(remap[b])});
  };
  for (const auto& t : tris) add(t[0], t[1], t[2]);
  for (const auto& q : quads) {
    add(q[0], q[1], q[2]);
    add(q[0], q[2], q[3]);
  }
  return mesh;
}

void TsdfVolume::surface_points(sdk::PointCloud& cloud) const {
  cloud = sdk::PointCloud{};
  const double vs = options_.voxel_size;
  const bool density = options_.mode == Mode::density;
  const float min_weight = static_cast<float>(options_.min_weight);
  auto facc = field_->getConstAccessor();
  auto wacc = weight_->getConstAccessor();
  auto cacc = color_->getConstAccessor();
  for (auto it = field_->tree().cbeginValueOn(); it; ++it) {
    const Coord ijk = it.getCoord();
    const float f = *it;
    float w = 0.0f;
    if (!wacc.probeValue(ijk, w) || w < min_weight) continue;
    bool keep = false;
    if (density) {
      keep = read_log_odds(f) > options_.occupied_log_odds;
    } else {
      // A sign change to an observed 6-neighbour, and this voxel is the closer of the pair.
      for (int a = 0; a < 3 && !keep; ++a) {
        for (int s = -1; s <= 1 && !keep; s += 2) {
          Coord n = ijk;
          n[a] += s;
          float g = 0.0f;
          if (!facc.probeValue(n, g)) continue;
          if ((f > 0) != (g > 0) && std::abs(f) <= std::abs(g)) keep = true;
        }
      }
    }
    if (!keep) continue;
    cloud.positions.emplace_back(static_cast<float>(ijk.x() * vs), static_cast<float>(ijk.y() * vs),
                                 static_cast<float>(ijk.z() * vs));
    openvdb::Vec3s c(0.0f);
    cacc.probeValue(ijk, c);
    cloud.colors.push_back({static_cast<std::uint8_t>(std::lround(std::clamp(c[0], 0.0f, 1.0f) * 255.0f)),
                            static_cast<std::uint8_t>(std::lround(std::clamp(c[1], 0.0f, 1.0f) * 255.0f)),
                            static_cast<std::uint8_t>(std::lround(std::clamp(c[2], 0.0f, 1.0f) * 255.0f))});
    // Normal: central differences of the field (tsdf: towards free space; density: outwards).
    Eigen::Vector3f grad;
    for (int a = 0; a < 3; ++a) {
      Coord lo = ijk, hi = ijk;
      lo[a] -= 1;
      hi[a] += 1;
      grad[a] = facc.getValue(hi) - facc.getValue(lo);
    }
    if (density) grad = -grad;
    const float n = grad.norm();
    cloud.normals.push_back(n > 0 ? Eigen::Vector3f(grad / n) : Eigen::Vector3f(0, 0, 1));
  }
}

sdk::Status TsdfVolume::save_vdb(const std::string& path) const {
  const std::string tmp = path + ".tmp";
  try {
    openvdb::GridPtrVec grids;
    openvdb::FloatGrid::Ptr field = field_->deepCopy();
    field->insertMeta("truncation_m", openvdb::DoubleMetadata(options_.truncation));
    field->insertMeta("voxel_size_m", openvdb::DoubleMetadata(options_.voxel_size));
    grids.push_back(field);
    grids.push_back(weight_);
    grids.push_back(color_);
    openvdb::io::File file(tmp);
    file.write(grids);
    file.close();
  } catch (const std::exception& e) {
    std::remove(tmp.c_str());
    return sdk::Status::io_error("tsdf: cannot write '" + path + "': " + e.what());
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    return sdk::Status::io_error("tsdf: cannot rename '" + tmp + "' to '" + path + "'");
  }
  return sdk::Status::ok();
}

sdk::Status TsdfVolume::load_vdb(const std::string& path) {
  openvdb::GridPtrVecPtr grids;
  try {
    openvdb::io::File file(path);
    file.open(false);  // no delayed loading: integration writes into the leaf buffers
    grids = file.getGrids();
    file.close();
  } catch (const std::exception& e) {
    return sdk::Status::io_error("tsdf: cannot read '" + path + "' as a .vdb file: " + e.what());
  }
  openvdb::FloatGrid::Ptr field, weight;
  openvdb::Vec3SGrid::Ptr color;
  Mode mode = Mode::tsdf;
  std::string names;
  for (const auto& g : *grids) {
    names += (names.empty() ? "" : ", ") + g->getName();
    if (g->getName() == "tsdf" || g->getName() == "density") {
      field = openvdb::gridPtrCast<openvdb::FloatGrid>(g);
      mode = g->getName() == "tsdf" ? Mode::tsdf : Mode::density;
    } else if (g->getName() == "weight") {
      weight = openvdb::gridPtrCast<openvdb::FloatGrid>(g);
    } else if (g->getName() == "color") {
      color = openvdb::gridPtrCast<openvdb::Vec3SGrid>(g);
    }
  }
  if (!field || !weight || !color) {
    return sdk::Status::invalid_argument("tsdf: '" + path +
                                         "' lacks the float grids 'tsdf' (or 'density') and 'weight' and the "
                                         "vec3s grid 'color' (it has: " +
                                         (names.empty() ? "no grids" : names) + ")");
  }
  const openvdb::Vec3d vsz = field->voxelSize();
  if (!field->transform().isLinear() || std::abs(vsz.x() - vsz.y()) > 1e-9 ||
      std::abs(vsz.x() - vsz.z()) > 1e-9 || weight->voxelSize() != vsz || color->voxelSize() != vsz) {
    return sdk::Status::invalid_argument("tsdf: '" + path + "' grids need one uniform linear voxel size");
  }
  options_.mode = mode;
  options_.voxel_size = vsz.x();
  if (auto meta = field->getMetadata<openvdb::DoubleMetadata>("truncation_m")) {
    options_.truncation = meta->value();
  } else if (mode == Mode::tsdf) {
    options_.truncation = field->background();
  }
  field_ = field;
  weight_ = weight;
  color_ = color;
  // Integration writes into leaves: expand any active tiles a foreign writer may have left.
  field_->tree().voxelizeActiveTiles();
  weight_->tree().voxelizeActiveTiles();
  color_->tree().voxelizeActiveTiles();
  return sdk::Status::ok();
}

}  // namespace orbeez::tsdf
