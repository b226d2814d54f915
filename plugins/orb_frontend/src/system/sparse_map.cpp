#include "sparse_map.h"

#include <algorithm>
#include <iterator>
#include <limits>

namespace orbeez::orb {
namespace {

void sort_covisible(KeyframeData& kf) {
  kf.ordered_covisible.clear();
  for (const auto& [id, weight] : kf.covisibility) kf.ordered_covisible.emplace_back(weight, id);
  // Descending weight, ties by ascending id: deterministic.
  std::sort(kf.ordered_covisible.begin(), kf.ordered_covisible.end(),
            [](const auto& a, const auto& b) { return a.first != b.first ? a.first > b.first : a.second < b.second; });
}

}  // namespace

std::vector<int> KeyframeData::best_covisible(int n) const {
  std::vector<int> ids;
  for (const auto& [weight, id] : ordered_covisible) {
    if (n >= 0 && static_cast<int>(ids.size()) >= n) break;
    ids.push_back(id);
  }
  return ids;
}

std::vector<int> KeyframeData::covisible_with_weight(int min_weight) const {
  std::vector<int> ids;
  for (const auto& [weight, id] : ordered_covisible)
    if (weight >= min_weight) ids.push_back(id);
  return ids;
}

MapPoint& SparseMap::add_point(const Eigen::Vector3d& position, const Descriptor& descriptor, int keyframe_id) {
  MapPoint& p = points.emplace_back();
  p.id = static_cast<int>(points.size()) - 1;
  p.position = position;
  p.descriptor = descriptor;
  p.first_keyframe = keyframe_id;
  return p;
}

namespace {
template <typename Key, typename Value>
std::uint64_t map_node_bytes(const std::map<Key, Value>& m) {
  return m.size() * (sizeof(std::pair<const Key, Value>) + 4 * sizeof(void*));
}
}  // namespace

std::uint64_t SparseMap::memory_bytes() const {
  std::uint64_t bytes = points.size() * sizeof(MapPoint) + keyframes.size() * sizeof(KeyframeData);
  for (const MapPoint& p : points) bytes += map_node_bytes(p.observations);
  bytes += recent_descriptors.size() * (sizeof(std::pair<const int, Descriptor>) + 2 * sizeof(void*)) +
           recent_descriptors.bucket_count() * sizeof(void*);
  for (const KeyframeData& kf : keyframes) {
    bytes += kf.features.memory_bytes() + kf.depth.capacity() * sizeof(float) +
             kf.map_points.capacity() * sizeof(int) + map_node_bytes(kf.covisibility) +
             kf.ordered_covisible.capacity() * sizeof(std::pair<int, int>) + kf.children.capacity() * sizeof(int);
    if (kf.published) {
      bytes += sizeof(sdk::Keyframe) + kf.published->color.size() * sizeof(std::uint8_t) +
               kf.published->depth.size() * sizeof(float) +
               kf.published->observations.capacity() * sizeof(sdk::Observation);
    }
  }
  return bytes;
}

KeyframeData& SparseMap::add_keyframe() {
  KeyframeData& kf = keyframes.emplace_back();
  kf.id = static_cast<int>(keyframes.size()) - 1;
  return kf;
}

void SparseMap::add_observation(int point_id, int keyframe_id, int feature) {
  point(point_id).observations[keyframe_id] = feature;
  keyframe(keyframe_id).map_points[static_cast<std::size_t>(feature)] = point_id;
}

int SparseMap::observation_weight(const MapPoint& p) const {
  int weight = 0;
  for (const auto& [kf_id, feature] : p.observations)
    weight += keyframe(kf_id).depth[static_cast<std::size_t>(feature)] > 0 ? 2 : 1;
  return weight;
}

int SparseMap::tracked_points(int keyframe_id, int min_weight) const {
  int count = 0;
  for (int id : keyframe(keyframe_id).map_points) {
    if (id == kNoPoint) continue;
    const MapPoint& p = point(id);
    if (!p.bad && observation_weight(p) >= min_weight) ++count;
  }
  return count;
}

void SparseMap::erase_observation(int point_id, int keyframe_id) {
  MapPoint& p = point(point_id);
  auto it = p.observations.find(keyframe_id);
  if (it == p.observations.end()) return;
  KeyframeData& kf = keyframe(keyframe_id);
  if (kf.map_points[static_cast<std::size_t>(it->second)] == point_id)
    kf.map_points[static_cast<std::size_t>(it->second)] = kNoPoint;
  // The recent descriptor is the newest observation's: when that one goes (an outlier local BA
  // dropped), it must not keep standing for the point.
  const bool newest = std::next(it) == p.observations.end();
  p.observations.erase(it);
  if (observation_weight(p) <= 2) {
    set_bad(point_id);
  } else if (newest && recent_descriptors.count(point_id)) {
    update_descriptor(point_id);
  }
}

void SparseMap::set_bad(int point_id) {
  MapPoint& p = point(point_id);
  p.bad = true;
  recent_descriptors.erase(point_id);
  for (const auto& [kf_id, feature] : p.observations) {
    KeyframeData& kf = keyframe(kf_id);
    if (kf.map_points[static_cast<std::size_t>(feature)] == point_id)
      kf.map_points[static_cast<std::size_t>(feature)] = kNoPoint;
  }
  p.observations.clear();
}

void SparseMap::replace(int from, int into) {
  if (from == into) return;
  MapPoint& a = point(from);
  MapPoint& b = point(into);
  for (const auto& [kf_id, feature] : a.observations) {
    KeyframeData& kf = keyframe(kf_id);
    if (b.observations.count(kf_id) == 0) {
      kf.map_points[static_cast<std::size_t>(feature)] = into;
      b.observations[kf_id] = feature;
    } else {
      kf.map_points[static_cast<std::size_t>(feature)] = kNoPoint;
    }
  }
  b.found += a.found;
  b.visible += a.visible;
  b.dirty = true;
  a.observations.clear();
  a.bad = true;
  recent_descriptors.erase(from);
  a.replaced_by = into;
}

int SparseMap::resolve(int point_id) const {
  for (int hops = 0; point_id != kNoPoint && hops < 64; ++hops) {
    const MapPoint& p = point(point_id);
    if (!p.bad) return point_id;
    point_id = p.replaced_by;
  }
  return kNoPoint;
}

void SparseMap::update_descriptor(int point_id) {
  MapPoint& p = point(point_id);
  std::vector<const Descriptor*> descriptors;
  for (const auto& [kf_id, feature] : p.observations)
    descriptors.push_back(&keyframe(kf_id).features.descriptors[static_cast<std::size_t>(feature)]);
  const std::size_t n = descriptors.size();
  if (n == 0) return;
  std::vector<int> distances(n * n, 0);
  for (std::size_t i = 0; i < n; ++i)
    for (std::size_t j = i + 1; j < n; ++j)
      distances[i * n + j] = distances[j * n + i] = hamming(*descriptors[i], *descriptors[j]);
  int best_median = std::numeric_limits<int>::max();
  std::size_t best = 0;
  std::vector<int> row(n);
  for (std::size_t i = 0; i < n; ++i) {
    std::copy(distances.begin() + static_cast<long>(i * n), distances.begin() + static_cast<long>((i + 1) * n),
              row.begin());
    std::nth_element(row.begin(), row.begin() + static_cast<long>((n - 1) / 2), row.end());
    const int median = row[(n - 1) / 2];
    if (median < best_median) {
      best_median = median;
      best = i;
    }
  }
  p.descriptor = *descriptors[best];
  if (!keep_recent_descriptor) return;
  // Observations are ordered by keyframe id: the last one is the newest view of the point.
  if (n > 1 && best != n - 1 && hamming(*descriptors[n - 1], p.descriptor) > 0) {
    recent_descriptors[point_id] = *descriptors[n - 1];
  } else {
    recent_descriptors.erase(point_id);
  }
}

int SparseMap::descriptor_distance(const MapPoint& p, const Descriptor& d) const {
  const int distinctive = hamming(p.descriptor, d);
  if (recent_descriptors.empty()) return distinctive;
  const auto it = recent_descriptors.find(p.id);
  return it == recent_descriptors.end() ? distinctive : std::min(distinctive, hamming(it->second, d));
}

void SparseMap::update_normal_and_depth(int point_id, const Calibration& calibration) {
  MapPoint& p = point(point_id);
  if (p.observations.empty()) return;
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();
  for (const auto& [kf_id, feature] : p.observations) {
    const Eigen::Vector3d ray = p.position - keyframe(kf_id).camera_center();
    const double norm = ray.norm();
    if (norm > 0) normal += ray / norm;
  }
  if (normal.norm() > 0) p.normal = normal.normalized();
  // Reference: the creating keyframe when it still observes the point, else the first observer.
  auto ref = p.observations.find(p.first_keyframe);
  if (ref == p.observations.end()) ref = p.observations.begin();
  const KeyframeData& kf = keyframe(ref->first);
  const double distance = (p.position - kf.camera_center()).norm();
  const int level = kf.features.keypoints[static_cast<std::size_t>(ref->second)].level;
  p.max_distance = static_cast<float>(distance * calibration.scale[static_cast<std::size_t>(level)]);
  p.min_distance = p.max_distance / calibration.scale[static_cast<std::size_t>(calibration.levels - 1)];
}

void SparseMap::publish_corrections(const std::vector<int>& keyframe_ids, std::vector<sdk::PoseCorrection>& out) {
  for (int id : keyframe_ids) {
    KeyframeData& kf = keyframe(id);
    const sdk::SE3 T_world_cam = kf.T_cam_world.inverse();
    const bool moved = (T_world_cam.translation() - kf.published_T_world_cam.translation()).norm() > 1e-9 ||
                       sdk::rotation_angle(T_world_cam.rotation() * kf.published_T_world_cam.rotation().conjugate()) > 1e-9;
    if (!moved) continue;
    out.push_back({static_cast<std::uint64_t>(id), T_world_cam});
    kf.published_T_world_cam = T_world_cam;
  }
}

void SparseMap::update_connections(int keyframe_id) {
  KeyframeData& kf = keyframe(keyframe_id);
  std::map<int, int> counts;
  for (int id : kf.map_points) {
    if (id == kNoPoint) continue;
    const MapPoint& p = point(id);
    if (p.bad) continue;
    for (const auto& [other, feature] : p.observations)
      if (other != keyframe_id) ++counts[other];
  }
  if (counts.empty()) return;
  constexpr int kMinWeight = 15;  // ORB-SLAM2 UpdateConnections
  int best_id = -1, best_weight = 0;
  std::map<int, int> edges;
  for (const auto& [other, weight] : counts) {
    if (weight > best_weight) {
      best_weight = weight;
      best_id = other;
    }
    if (weight >= kMinWeight) edges[other] = weight;
  }
  if (edges.empty()) edges[best_id] = best_weight;
  // Drop stale edges from former neighbours.
  for (const auto& [other, weight] : kf.covisibility) {
    if (edges.count(other)) continue;
    KeyframeData& n = keyframe(other);
    n.covisibility.erase(keyframe_id);
    sort_covisible(n);
  }
  kf.covisibility = edges;
  sort_covisible(kf);
  for (const auto& [other, weight] : edges) {
    KeyframeData& n = keyframe(other);
    n.covisibility[keyframe_id] = weight;
    sort_covisible(n);
  }
  if (kf.parent < 0 && keyframe_id != origin_keyframe && !kf.ordered_covisible.empty()) {
    kf.parent = kf.ordered_covisible.front().second;
    keyframe(kf.parent).children.push_back(keyframe_id);
  }
}

}  // namespace orbeez::orb
