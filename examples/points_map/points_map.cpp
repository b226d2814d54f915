// points_map: the smallest useful map, and the template a third party copies. It back-projects
// keyframe depth into a voxel-downsampled coloured point cloud, renders it by z-buffered
// splatting, and saves it as PLY.
//
// Pose corrections are honoured exactly: each keyframe's points are kept in its camera frame, so
// a correction only changes the keyframe's pose and the voxel cloud is rebuilt from all
// keyframes on the next step. A correction may name a keyframe not integrated yet: it waits with
// it. render, export_points and save show everything received so far, stepped or not
// (catch_up, which ignores the step budget: the host asks for the whole map then); stats counts
// the waiting keyframes as held, its voxel count is as of the last step or catch-up. A realtime
// run's last keyframes can arrive after the last step.
#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>
#include <unordered_map>

#include "orbeez/sdk/orbeez_sdk.h"

namespace {
using namespace orbeez::sdk;

struct CameraPoint {
  Eigen::Vector3f p_cam;
  std::array<std::uint8_t, 3> rgb;
};

struct StoredKeyframe {
  std::uint64_t id;
  SE3 T_world_cam;
  std::vector<CameraPoint> points;
};

// A keyframe received and not integrated yet, at its latest pose (corrections may come first).
struct PendingKeyframe {
  KeyframePtr keyframe;
  SE3 T_world_cam;
};

struct VoxelSum {
  Eigen::Vector3d position_sum{0, 0, 0};
  Eigen::Vector3d color_sum{0, 0, 0};
  std::uint32_t count = 0;
};

class PointsMap : public Map {
 public:
  Status configure(const ParamSet& params, HostContext& host) override {
    host_ = &host;
    voxel_size_ = params.get_real("voxel_size");
    pixel_stride_ = static_cast<int>(params.get_int("pixel_stride"));
    max_depth_ = params.get_real("max_depth");
    splat_scale_ = params.get_real("splat_scale");
    return Status::ok();
  }

  Status add_keyframe(const KeyframePtr& keyframe) override {
    // Monocular keyframes have no depth; this map then stays empty (and says so once).
    if (keyframe->depth.empty()) {
      if (!warned_no_depth_) ORBEEZ_LOG(*host_, warn, "keyframes carry no depth; points_map stays empty");
      warned_no_depth_ = true;
      return Status::ok();
    }
    pending_.push_back({keyframe, keyframe->T_world_cam});
    return Status::ok();
  }

  Status apply_corrections(const std::vector<PoseCorrection>& corrections) override {
    for (const auto& c : corrections) {
      auto it = index_.find(c.keyframe_id);
      if (it != index_.end()) {
        keyframes_[it->second].T_world_cam = c.T_world_cam;
        dirty_ = true;
        continue;
      }
      // Not integrated yet: it integrates at the corrected pose.
      for (PendingKeyframe& k : pending_)
        if (k.keyframe->id == c.keyframe_id) k.T_world_cam = c.T_world_cam;
    }
    return Status::ok();
  }

  // One iteration integrates one pending keyframe; a correction costs one rebuild.
  Status step(const StepBudget& budget, StepResult& result) override {
    result = StepResult{};
    const std::uint64_t limit = budget.iterations ? budget.iterations : ~0ull;
    while (!pending_.empty() && result.iterations < limit && !host_->stop_requested()) {
      integrate(pending_.front());
      pending_.erase(pending_.begin());
      ++result.iterations;
    }
    if (dirty_) rebuild();
    iterations_ += result.iterations;
    result.loss = std::nan("");
    result.idle = pending_.empty();
    return Status::ok();
  }

  Status render(const RenderRequest& request, RenderResult& result) override {
    const Camera& cam = request.camera;
    if (!cam.valid()) return Status::invalid_argument("points_map: render camera has no size/focal length");
    catch_up();
    result.color = FloatImage(cam.width, cam.height, 3, 0.0f);
    result.depth = DepthImage(cam.width, cam.height, 1, 0.0f);
    result.opacity = FloatImage(cam.width, cam.height, 1, 0.0f);
    const SE3 T_cam_world = request.T_world_cam.inverse();
    const double max_depth = request.max_depth > 0 ? request.max_depth : 1e9;
    for (const auto& [key, voxel] : voxels_) {
      const Eigen::Vector3d p_world = voxel.position_sum / voxel.count;
      const Eigen::Vector3d p_cam = T_cam_world * p_world;
      if (p_cam.z() <= 1e-3 || p_cam.z() > max_depth) continue;
      const Eigen::Vector2d uv = cam.project(p_cam);
      // Splat a square covering the voxel's projected size, with a z-buffer.
      const int radius = std::max(0, static_cast<int>(std::ceil(0.5 * splat_scale_ * voxel_size_ * cam.fx / p_cam.z())));
      const int u0 = static_cast<int>(std::lround(uv.x())), v0 = static_cast<int>(std::lround(uv.y()));
      const Eigen::Vector3d rgb = voxel.color_sum / (255.0 * voxel.count);
      for (int v = v0 - radius; v <= v0 + radius; ++v) {
        if (v < 0 || v >= cam.height) continue;
        for (int u = u0 - radius; u <= u0 + radius; ++u) {
          if (u < 0 || u >= cam.width) continue;
          float& z = result.depth.at(u, v);
          if (z > 0 && z <= p_cam.z()) continue;
          z = static_cast<float>(p_cam.z());
          for (int c = 0; c < 3; ++c) result.color.at(u, v, c) = static_cast<float>(rgb[c]);
          result.opacity.at(u, v) = 1.0f;
        }
      }
    }
    return Status::ok();
  }

  Status export_points(PointCloud& cloud) override {
    catch_up();
    cloud = PointCloud{};
    for (const auto& [key, voxel] : voxels_) {
      cloud.positions.push_back((voxel.position_sum / voxel.count).cast<float>());
      const Eigen::Vector3d rgb = voxel.color_sum / voxel.count;
      cloud.colors.push_back({static_cast<std::uint8_t>(std::lround(rgb.x())),
                              static_cast<std::uint8_t>(std::lround(rgb.y())),
                              static_cast<std::uint8_t>(std::lround(rgb.z()))});
    }
    return Status::ok();
  }

  // points.ply: ASCII PLY with x y z red green blue.
  Status save(const std::string& dir) override {
    PointCloud cloud;
    ORBEEZ_RETURN_IF_ERROR(export_points(cloud));
    const std::string path = dir + "/points.ply";
    // Atomic (temporary file, then rename): a reader never sees half a file.
    const Status written = write_file_atomic(path, [&](std::ostream& out) {
      out << "ply\nformat ascii 1.0\nelement vertex " << cloud.positions.size()
          << "\nproperty float x\nproperty float y\nproperty float z\n"
             "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
      for (std::size_t i = 0; i < cloud.positions.size(); ++i) {
        const auto& p = cloud.positions[i];
        const auto& c = cloud.colors[i];
        out << p.x() << ' ' << p.y() << ' ' << p.z() << ' ' << int(c[0]) << ' ' << int(c[1]) << ' ' << int(c[2])
            << '\n';
      }
    });
    if (!written.is_ok()) return Status(written.code(), "points_map: " + written.message());
    return Status::ok();
  }

  // Reads points.ply back as a fixed cloud (keyframes are not stored, so corrections no longer
  // apply to loaded points).
  Status load(const std::string& dir) override {
    const std::string path = dir + "/points.ply";
    std::ifstream in(path);
    if (!in) return Status::not_found("points_map: '" + path + "' not found");
    std::string line;
    std::size_t count = 0;
    while (std::getline(in, line) && line != "end_header") {
      if (line.rfind("element vertex ", 0) == 0) count = std::stoull(line.substr(15));
    }
    loaded_.clear();
    voxels_.clear();
    for (std::size_t i = 0; i < count; ++i) {
      double x, y, z;
      int r, g, b;
      if (!(in >> x >> y >> z >> r >> g >> b)) return Status::io_error("points_map: '" + path + "' is truncated");
      add_to_voxels(Eigen::Vector3d(x, y, z), {std::uint8_t(r), std::uint8_t(g), std::uint8_t(b)});
      loaded_.push_back({Eigen::Vector3f(x, y, z), {std::uint8_t(r), std::uint8_t(g), std::uint8_t(b)}});
    }
    return Status::ok();
  }

  Status stats(MapStats& stats) const override {
    stats.keyframes = keyframes_.size() + pending_.size();  // held: integrated or waiting
    stats.iterations = iterations_;
    stats.loss = std::nan("");
    std::uint64_t points = 0;
    for (const auto& k : keyframes_) points += k.points.size();
    stats.memory_bytes = points * sizeof(CameraPoint) + voxels_.size() * (sizeof(VoxelSum) + 16);
    stats.extra = {{"voxels", static_cast<double>(voxels_.size())}};
    return Status::ok();
  }

 private:
  std::int64_t voxel_key(const Eigen::Vector3d& p) const {
    // 21 bits per axis, centred, enough for +-10 km at 1 cm voxels.
    const auto q = [&](double v) {
      return static_cast<std::int64_t>(std::floor(v / voxel_size_)) + (1ll << 20);
    };
    return (q(p.x()) & 0x1fffff) | ((q(p.y()) & 0x1fffff) << 21) | ((q(p.z()) & 0x1fffff) << 42);
  }

  void add_to_voxels(const Eigen::Vector3d& p_world, const std::array<std::uint8_t, 3>& rgb) {
    VoxelSum& v = voxels_[voxel_key(p_world)];
    v.position_sum += p_world;
    v.color_sum += Eigen::Vector3d(rgb[0], rgb[1], rgb[2]);
    ++v.count;
  }

  void integrate(const PendingKeyframe& pending) {
    const Keyframe& keyframe = *pending.keyframe;
    StoredKeyframe stored{keyframe.id, pending.T_world_cam, {}};
    const int step = std::max(1, pixel_stride_);
    for (int v = 0; v < keyframe.depth.height(); v += step) {
      for (int u = 0; u < keyframe.depth.width(); u += step) {
        const float z = keyframe.depth.at(u, v);
        if (!(z > 0.0f) || z > max_depth_) continue;
        const Eigen::Vector3d p_cam = keyframe.camera.unproject(Eigen::Vector2d(u, v), z);
        std::array<std::uint8_t, 3> rgb;
        for (int c = 0; c < 3; ++c) rgb[c] = keyframe.color.at(u, v, keyframe.color.channels() == 3 ? c : 0);
        stored.points.push_back({p_cam.cast<float>(), rgb});
        add_to_voxels(stored.T_world_cam * p_cam, rgb);
      }
    }
    index_[keyframe.id] = keyframes_.size();
    keyframes_.push_back(std::move(stored));
  }

  // What step() has not done yet, all of it: the waiting keyframes, then the rebuild a
  // correction asked for.
  void catch_up() {
    for (const PendingKeyframe& k : pending_) integrate(k);
    iterations_ += pending_.size();  // the work step() would have counted
    pending_.clear();
    if (dirty_) rebuild();
  }

  void rebuild() {
    voxels_.clear();
    for (const auto& p : loaded_) add_to_voxels(p.p_cam.cast<double>(), p.rgb);
    for (const auto& k : keyframes_)
      for (const auto& p : k.points) add_to_voxels(k.T_world_cam * p.p_cam.cast<double>(), p.rgb);
    dirty_ = false;
  }

  HostContext* host_ = nullptr;
  double voxel_size_ = 0.02;
  int pixel_stride_ = 2;
  double max_depth_ = 8.0;
  double splat_scale_ = 1.5;
  bool warned_no_depth_ = false;
  bool dirty_ = false;
  std::uint64_t iterations_ = 0;
  std::vector<PendingKeyframe> pending_;
  std::vector<StoredKeyframe> keyframes_;
  std::unordered_map<std::uint64_t, std::size_t> index_;
  std::vector<CameraPoint> loaded_;  // points read by load(), in world coordinates
  std::unordered_map<std::int64_t, VoxelSum> voxels_;
};

const ParamSpec kParams[] = {
    {"voxel_size", ParamType::real, "0.02", "voxel edge in metres for downsampling", 1e-4, 10},
    {"pixel_stride", ParamType::integer, "2", "back-project every n-th pixel in x and y", 1, 64},
    {"max_depth", ParamType::real, "8", "ignore depth beyond this many metres", 0.01, 1e3},
    {"splat_scale", ParamType::real, "1.5", "rendered splat size in voxel edges", 0.1, 10},
};

}  // namespace

ORBEEZ_PLUGIN(map, PointsMap, "points_map", "0.1.0",
              "voxel-downsampled coloured point cloud from keyframe depth; splat rendering; PLY", kParams)
