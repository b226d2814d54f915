#include "snapshot.h"

#include "atomic_file.h"

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iterator>
#include <type_traits>

namespace orbeez::nerf {
namespace {

std::uint64_t fnv1a(const std::string& bytes) {
  std::uint64_t h = 1469598103934665603ull;
  for (unsigned char c : bytes) {
    h ^= c;
    h *= 1099511628211ull;
  }
  return h;
}

class Writer {
 public:
  template <typename T>
  void put(const T& value) {
    static_assert(std::is_trivially_copyable<T>::value, "plain values only");
    bytes_.append(reinterpret_cast<const char*>(&value), sizeof(T));
  }
  template <typename T>
  void put_vector(const std::vector<T>& v) {
    put<std::uint64_t>(v.size());
    if (!v.empty()) bytes_.append(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(T));
  }
  void put_string(const std::string& s) {
    put<std::uint64_t>(s.size());
    bytes_.append(s);
  }
  const std::string& bytes() const { return bytes_; }

 private:
  std::string bytes_;
};

// Reads with bounds checks; the first failure sticks (ok() false) and later reads are no-ops.
class Reader {
 public:
  Reader(const char* data, std::size_t size) : data_(data), size_(size) {}
  template <typename T>
  T get() {
    T value{};
    if (!take(sizeof(T))) return value;
    std::memcpy(&value, data_ + pos_ - sizeof(T), sizeof(T));
    return value;
  }
  template <typename T>
  std::vector<T> get_vector() {
    const auto n = get<std::uint64_t>();
    std::vector<T> v;
    if (!ok_ || n > (size_ - pos_) / sizeof(T)) {
      ok_ = false;
      return v;
    }
    v.resize(n);
    if (n) std::memcpy(v.data(), data_ + pos_, n * sizeof(T));
    pos_ += n * sizeof(T);
    return v;
  }
  std::string get_string() {
    const auto n = get<std::uint64_t>();
    if (!ok_ || n > size_ - pos_) {
      ok_ = false;
      return {};
    }
    std::string s(data_ + pos_, n);
    pos_ += n;
    return s;
  }
  bool ok() const { return ok_; }
  bool at_end() const { return pos_ == size_; }

 private:
  bool take(std::size_t n) {
    if (!ok_ || n > size_ - pos_) {
      ok_ = false;
      return false;
    }
    pos_ += n;
    return true;
  }
  const char* data_;
  std::size_t size_;
  std::size_t pos_ = 0;
  bool ok_ = true;
};

void put_field(Writer& w, const sdk::FieldConfig& f) {
  w.put<std::int32_t>(f.grid.levels);
  w.put<std::int32_t>(f.grid.features_per_level);
  w.put<std::int32_t>(f.grid.log2_table_size);
  w.put<std::int32_t>(f.grid.base_resolution);
  w.put<double>(f.grid.per_level_scale);
  w.put<std::int32_t>(f.density_hidden);
  w.put<std::int32_t>(f.geo_features);
  w.put<std::int32_t>(f.color_hidden);
  w.put<std::int32_t>(f.color_hidden_layers);
  w.put<std::int32_t>(f.sh_degree);
}

sdk::FieldConfig get_field(Reader& r) {
  sdk::FieldConfig f;
  f.grid.levels = r.get<std::int32_t>();
  f.grid.features_per_level = r.get<std::int32_t>();
  f.grid.log2_table_size = r.get<std::int32_t>();
  f.grid.base_resolution = r.get<std::int32_t>();
  f.grid.per_level_scale = r.get<double>();
  f.density_hidden = r.get<std::int32_t>();
  f.geo_features = r.get<std::int32_t>();
  f.color_hidden = r.get<std::int32_t>();
  f.color_hidden_layers = r.get<std::int32_t>();
  f.sh_degree = r.get<std::int32_t>();
  return f;
}

}  // namespace

bool same_shape(const sdk::FieldConfig& a, const sdk::FieldConfig& b) {
  return a.grid.levels == b.grid.levels && a.grid.features_per_level == b.grid.features_per_level &&
         a.grid.log2_table_size == b.grid.log2_table_size && a.grid.base_resolution == b.grid.base_resolution &&
         a.grid.per_level_scale == b.grid.per_level_scale && a.density_hidden == b.density_hidden &&
         a.geo_features == b.geo_features && a.color_hidden == b.color_hidden &&
         a.color_hidden_layers == b.color_hidden_layers && a.sh_degree == b.sh_degree;
}

sdk::Status write_snapshot(const std::string& path, const Snapshot& s) {
  Writer w;
  put_field(w, s.field);
  w.put<std::int32_t>(s.grid_resolution);
  w.put_string(s.config_text);
  w.put<double>(s.world_to_field.scale);
  for (int i = 0; i < 3; ++i) w.put<double>(s.world_to_field.offset[i]);
  w.put<std::int32_t>(s.world_to_field.cascades);
  w.put<std::uint64_t>(s.steps);
  w.put<std::uint64_t>(s.adam_steps);
  w.put<double>(s.rays_per_step);
  w.put<double>(s.loss);
  w.put_vector(s.params);
  w.put_vector(s.adam_m);
  w.put_vector(s.adam_v);
  w.put_vector(s.grid_density);
  w.put_vector(s.grid_bitfield);
  w.put_vector(s.counters);
  w.put<std::uint64_t>(s.keyframes.size());
  for (std::size_t i = 0; i < s.keyframes.size(); ++i) {
    const SnapshotKeyframe& k = s.keyframes[i];
    w.put<std::uint64_t>(k.id);
    const Eigen::Quaterniond& q = k.T_world_cam.rotation();
    w.put<double>(q.w());
    w.put<double>(q.x());
    w.put<double>(q.y());
    w.put<double>(q.z());
    for (int i = 0; i < 3; ++i) w.put<double>(k.T_world_cam.translation()[i]);
    w.put<std::int32_t>(static_cast<std::int32_t>(k.camera.model));
    w.put<std::int32_t>(k.camera.width);
    w.put<std::int32_t>(k.camera.height);
    w.put<double>(k.camera.fx);
    w.put<double>(k.camera.fy);
    w.put<double>(k.camera.cx);
    w.put<double>(k.camera.cy);
    for (double d : k.camera.distortion) w.put<double>(d);
    w.put<double>(k.timestamp);  // version 3
    // Pixels (version 2): a channel count (0 = none) then the tightly packed bytes; depth the same
    // with 1 or 0. Sizes are the camera's.
    static const SnapshotPixels kNone;
    const SnapshotPixels& px = i < s.pixels.size() ? s.pixels[i] : kNone;
    w.put<std::int32_t>(px.color.empty() ? 0 : px.color.channels());
    if (!px.color.empty()) w.put_vector(std::vector<std::uint8_t>(px.color.data(), px.color.data() + px.color.size()));
    w.put<std::int32_t>(px.depth.empty() ? 0 : 1);
    if (!px.depth.empty()) w.put_vector(std::vector<float>(px.depth.data(), px.depth.data() + px.depth.size()));
  }

  Writer file;
  for (char c : kSnapshotMagic) file.put<char>(c);
  file.put<std::uint32_t>(kSnapshotVersion);
  file.put<std::uint64_t>(w.bytes().size());
  const std::uint64_t checksum = fnv1a(w.bytes());
  return write_file_atomic(
      path, {file.bytes(), w.bytes(), std::string_view(reinterpret_cast<const char*>(&checksum), sizeof(checksum))});
}

sdk::Status read_snapshot(const std::string& path, Snapshot& snapshot) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return sdk::Status::not_found("nerf_map: no snapshot '" + path + "'; save a map there first");
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  constexpr std::size_t kHeader = sizeof(kSnapshotMagic) + sizeof(std::uint32_t) + sizeof(std::uint64_t);
  if (bytes.size() < kHeader || std::memcmp(bytes.data(), kSnapshotMagic, sizeof(kSnapshotMagic)) != 0) {
    return sdk::Status::invalid_argument("nerf_map: '" + path + "' is not a nerf_map snapshot (bad magic)");
  }
  Reader header(bytes.data() + sizeof(kSnapshotMagic), bytes.size() - sizeof(kSnapshotMagic));
  const auto version = header.get<std::uint32_t>();
  const auto payload_size = header.get<std::uint64_t>();
  // Version 2 is version 3 without the keyframe timestamps, version 1 also without the pixels:
  // both still read (a version-1 map renders and exports; it trains again once new keyframes
  // arrive; keyframes without a time render at the neutral exposure).
  if (version < 1 || version > kSnapshotVersion) {
    return sdk::Status::invalid_argument("nerf_map: snapshot '" + path + "' has version " + std::to_string(version) +
                                         ", this plugin reads versions 1 to " + std::to_string(kSnapshotVersion) +
                                         "; re-save it with a matching nerf_map");
  }
  if (bytes.size() != kHeader + payload_size + sizeof(std::uint64_t)) {
    return sdk::Status::invalid_argument("nerf_map: snapshot '" + path + "' is truncated or has trailing bytes (" +
                                         std::to_string(bytes.size()) + " bytes, expected " +
                                         std::to_string(kHeader + payload_size + 8) + "); nothing loaded");
  }
  const std::string payload = bytes.substr(kHeader, payload_size);
  std::uint64_t stored = 0;
  std::memcpy(&stored, bytes.data() + kHeader + payload_size, sizeof(stored));
  if (stored != fnv1a(payload)) {
    return sdk::Status::invalid_argument("nerf_map: snapshot '" + path + "' is corrupt (checksum mismatch); nothing loaded");
  }
  Reader r(payload.data(), payload.size());
  Snapshot s;
  s.field = get_field(r);
  s.grid_resolution = r.get<std::int32_t>();
  s.config_text = r.get_string();
  s.world_to_field.scale = r.get<double>();
  for (int i = 0; i < 3; ++i) s.world_to_field.offset[i] = r.get<double>();
  s.world_to_field.cascades = r.get<std::int32_t>();
  s.steps = r.get<std::uint64_t>();
  s.adam_steps = r.get<std::uint64_t>();
  s.rays_per_step = r.get<double>();
  s.loss = r.get<double>();
  s.params = r.get_vector<float>();
  s.adam_m = r.get_vector<float>();
  s.adam_v = r.get_vector<float>();
  s.grid_density = r.get_vector<float>();
  s.grid_bitfield = r.get_vector<std::uint8_t>();
  s.counters = r.get_vector<std::uint32_t>();
  const auto keyframes = r.get<std::uint64_t>();
  for (std::uint64_t i = 0; i < keyframes && r.ok(); ++i) {
    SnapshotKeyframe k;
    k.id = r.get<std::uint64_t>();
    const double qw = r.get<double>(), qx = r.get<double>(), qy = r.get<double>(), qz = r.get<double>();
    Eigen::Vector3d t;
    for (int j = 0; j < 3; ++j) t[j] = r.get<double>();
    k.T_world_cam = sdk::SE3(Eigen::Quaterniond(qw, qx, qy, qz), t);
    k.camera.model = static_cast<sdk::CameraModel>(r.get<std::int32_t>());
    k.camera.width = r.get<std::int32_t>();
    k.camera.height = r.get<std::int32_t>();
    k.camera.fx = r.get<double>();
    k.camera.fy = r.get<double>();
    k.camera.cx = r.get<double>();
    k.camera.cy = r.get<double>();
    for (double& d : k.camera.distortion) d = r.get<double>();
    if (version >= 3) k.timestamp = r.get<double>();
    const std::size_t pixels = k.camera.width > 0 && k.camera.height > 0
                                   ? static_cast<std::size_t>(k.camera.width) * static_cast<std::size_t>(k.camera.height)
                                   : 0;
    SnapshotPixels px;
    const auto channels = version >= 2 ? r.get<std::int32_t>() : 0;
    if (channels != 0) {
      const std::vector<std::uint8_t> bytes = r.get_vector<std::uint8_t>();
      if (!(channels == 1 || channels == 3 || channels == 4) || bytes.size() != pixels * channels) {
        return sdk::Status::invalid_argument("nerf_map: snapshot '" + path + "': keyframe " + std::to_string(k.id) +
                                             " colour does not match its camera; nothing loaded");
      }
      px.color = sdk::ColorImage(k.camera.width, k.camera.height, channels);
      std::copy(bytes.begin(), bytes.end(), px.color.data());
    }
    const auto has_depth = version >= 2 ? r.get<std::int32_t>() : 0;
    if (has_depth != 0) {
      const std::vector<float> depth = r.get_vector<float>();
      if (has_depth != 1 || depth.size() != pixels) {
        return sdk::Status::invalid_argument("nerf_map: snapshot '" + path + "': keyframe " + std::to_string(k.id) +
                                             " depth does not match its camera; nothing loaded");
      }
      px.depth = sdk::DepthImage(k.camera.width, k.camera.height, 1);
      std::copy(depth.begin(), depth.end(), px.depth.data());
    }
    s.keyframes.push_back(k);
    s.pixels.push_back(std::move(px));
  }
  if (!r.ok() || !r.at_end()) {
    return sdk::Status::invalid_argument("nerf_map: snapshot '" + path + "' is malformed (sections do not add up); nothing loaded");
  }
  snapshot = std::move(s);
  return sdk::Status::ok();
}

}  // namespace orbeez::nerf
