// The nerf_map snapshot (Map::save / load): one versioned binary file, nerf.snapshot.
//
//   "ORBZNERF" | u32 version | u64 payload bytes | payload | u64 FNV-1a of the payload
//
// Payload, little-endian, in this order: the field's shape (ints), the config text (the
// resolved parameters, for humans), the world -> field similarity, the training state, the
// field parameters, the Adam moments (possibly empty), the occupancy grid (density and bitfield),
// the triangulation counters and every keyframe's id, pose, camera, (version 3) timestamp and
// (version 2) its pixels - colour as given (grey / RGB / RGBA, 8 bit) and depth (f32 metres),
// each possibly absent - so a loaded map can resume training, and render and write its refined
// poses at the keyframes' times. Written to a temporary
// name and renamed; read whole, checked (magic, version, length, checksum) before anything is
// handed to the map, so a truncated, corrupt or foreign file loads nothing.
#pragma once

#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include "field_space.h"
#include "orbeez/sdk/compute_backend.h"
#include "orbeez/sdk/data.h"

namespace orbeez::nerf {

constexpr char kSnapshotMagic[8] = {'O', 'R', 'B', 'Z', 'N', 'E', 'R', 'F'};
constexpr std::uint32_t kSnapshotVersion = 3;  // 2: keyframe pixels; 3: keyframe timestamps
constexpr const char* kSnapshotFile = "nerf.snapshot";

struct SnapshotKeyframe {
  std::uint64_t id = 0;
  sdk::SE3 T_world_cam;
  sdk::Camera camera;
  double timestamp = std::numeric_limits<double>::quiet_NaN();  // seconds; NaN: unknown (versions 1, 2)
};

// A keyframe's pixels (Snapshot::pixels, parallel to keyframes).
struct SnapshotPixels {
  sdk::ColorImage color;  // empty: not saved (the map renders and exports, but cannot train on it)
  sdk::DepthImage depth;  // empty: none or not saved
};

struct Snapshot {
  // Shape of the field and grid: must match the loading map's configuration.
  sdk::FieldConfig field;
  int grid_resolution = 0;
  std::string config_text;
  WorldToField world_to_field;
  std::uint64_t steps = 0;
  std::uint64_t adam_steps = 0;
  double rays_per_step = 0;
  double loss = 0;
  std::vector<float> params;
  std::vector<float> adam_m, adam_v;  // empty when saved without the optimizer state
  std::vector<float> grid_density;
  std::vector<std::uint8_t> grid_bitfield;
  std::vector<std::uint32_t> counters;
  std::vector<SnapshotKeyframe> keyframes;
  // Pixels of keyframes[i] (version 2); shorter than keyframes (or empty) means none for the rest.
  std::vector<SnapshotPixels> pixels;
};

sdk::Status write_snapshot(const std::string& path, const Snapshot& snapshot);
sdk::Status read_snapshot(const std::string& path, Snapshot& snapshot);

// Same field shape (everything field_layout and the grid depend on)?
bool same_shape(const sdk::FieldConfig& a, const sdk::FieldConfig& b);

}  // namespace orbeez::nerf
