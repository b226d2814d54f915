// The front end's sparse map: map points (landmarks), keyframes with their features, the
// covisibility graph and the spanning tree (ORB-SLAM2 semantics). Everything is addressed by id
// (map point id = SDK landmark_id, keyframe id = SDK keyframe id), never by pointer, and stored in
// deques so references stay valid while the map grows. Nothing is ever erased: a culled point is
// marked bad, keyframes are never culled (the paper keeps every keyframe for the NeRF).
//
// Thread safety: none inside. The system holds one mutex around every access from the tracking
// and mapping threads (OrbSystem).
#pragma once

#include <array>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <unordered_map>
#include <vector>

#include <Eigen/Core>

#include "orb_features.h"
#include "orbeez/sdk/data.h"
#include "system_options.h"

namespace orbeez::orb {

constexpr int kNoPoint = -1;

struct MapPoint {
  int id = 0;
  Eigen::Vector3d position{0, 0, 0};  // world
  Descriptor descriptor{};            // the observation descriptor with least median distance
  std::map<int, int> observations;    // keyframe id -> feature index (ordered: deterministic)
  Eigen::Vector3d normal{0, 0, 1};    // mean unit viewing direction (camera centre -> point)
  float min_distance = 0, max_distance = 0;  // scale-invariance range (ORB-SLAM2 Sec. III-C)
  int first_keyframe = 0;             // keyframe that created it
  int visible = 1, found = 1;         // frames it was predicted in / matched in
  bool bad = false;
  int replaced_by = kNoPoint;         // after fusion, the point that absorbed this one
  std::array<std::uint8_t, 3> color{{128, 128, 128}};
  bool dirty = true;                  // new or moved since last emitted as a SparsePoint

  double found_ratio() const { return static_cast<double>(found) / visible; }
};

struct KeyframeData {
  int id = 0;
  std::uint64_t frame_index = 0;
  double timestamp = 0;
  sdk::SE3 T_cam_world;
  FeatureSet features;
  std::vector<float> depth;    // per feature, metres, 0 = none (monocular: all 0)
  std::vector<int> map_points; // per feature, map point id or kNoPoint
  std::map<int, int> covisibility;                  // keyframe id -> shared points
  std::vector<std::pair<int, int>> ordered_covisible;  // (weight, id), descending weight
  int parent = -1;
  std::vector<int> children;
  sdk::KeyframePtr published;  // the SDK keyframe (its colour image colours new points)
  sdk::SE3 published_T_world_cam;  // pose last sent to the maps (publication or correction)
  // Belongs to a map abandoned by a monocular reset (Tracker): kept because it was published,
  // but without map points or covisibility edges, so nothing matches, fuses or optimizes it again.
  bool retired = false;

  Eigen::Vector3d camera_center() const { return T_cam_world.inverse().translation(); }
  // Top-n covisible keyframe ids (all when n < 0).
  std::vector<int> best_covisible(int n) const;
  // Keyframes sharing at least `min_weight` points.
  std::vector<int> covisible_with_weight(int min_weight) const;
};

// A dense depth alignment between two keyframes (SystemOptions::depth_alignment_neighbors), by
// keyframe id: T_a_b maps b's camera points into a's; sqrt_information whitens the left-tangent
// error at a (orb_geometry.h BaRelativePose). Made once, when b is mapped, at the poses of then.
struct DepthEdge {
  int a = -1, b = -1;
  sdk::SE3 T_a_b;
  Eigen::Matrix<double, 6, 6> sqrt_information = Eigen::Matrix<double, 6, 6>::Identity();
};

class SparseMap {
 public:
  std::vector<DepthEdge> depth_edges;
  std::deque<MapPoint> points;
  std::deque<KeyframeData> keyframes;
  // First keyframe of the current map: 0, or the first one after a monocular reset (the earlier
  // ones are retired). It anchors the bundle-adjustment gauge and roots the spanning tree.
  int origin_keyframe = 0;
  // Points also keep their newest observation's descriptor (SystemOptions::point_recent_descriptor).
  bool keep_recent_descriptor = false;
  // With keep_recent_descriptor: point id -> the descriptor of its newest keyframe observation,
  // where that differs from the distinctive one (the point's latest appearance: a revisit's new
  // viewpoint, scale or lighting, which the distinctive descriptor, a median, is slow to take
  // on). A side table, so points cost nothing more with the option off.
  std::unordered_map<int, Descriptor> recent_descriptors;
  int live_keyframes() const { return static_cast<int>(keyframes.size()) - origin_keyframe; }

  MapPoint& point(int id) { return points[static_cast<std::size_t>(id)]; }
  const MapPoint& point(int id) const { return points[static_cast<std::size_t>(id)]; }
  KeyframeData& keyframe(int id) { return keyframes[static_cast<std::size_t>(id)]; }
  const KeyframeData& keyframe(int id) const { return keyframes[static_cast<std::size_t>(id)]; }

  // A new point, first seen by `keyframe_id` (no observation added yet).
  MapPoint& add_point(const Eigen::Vector3d& position, const Descriptor& descriptor, int keyframe_id);
  KeyframeData& add_keyframe();

  // Links point and feature both ways.
  void add_observation(int point_id, int keyframe_id, int feature);
  // Unlinks; a point left with fewer than 2 observation weights becomes bad (ORB-SLAM).
  void erase_observation(int point_id, int keyframe_id);
  void set_bad(int point_id);
  // Fusion: every observation of `from` goes to `into` (unless that keyframe already sees `into`).
  void replace(int from, int into);
  // Follows replaced_by links to a live point (or kNoPoint).
  int resolve(int point_id) const;

  // Observation weight: an RGB-D observation (feature with depth) counts twice, as in ORB-SLAM2.
  int observation_weight(const MapPoint& point) const;
  // Points of a keyframe with at least `min_weight` observation weight (ORB-SLAM2
  // KeyFrame::TrackedMapPoints).
  int tracked_points(int keyframe_id, int min_weight) const;

  // Descriptor with the least median Hamming distance to the others (ORB-SLAM2
  // ComputeDistinctiveDescriptors); with keep_recent_descriptor also the newest keyframe's.
  void update_descriptor(int point_id);
  // Hamming distance of a feature's descriptor to a point: to its distinctive descriptor, or the
  // nearer of that and its recent one where the point has both. Every point-to-feature match
  // goes through here.
  int descriptor_distance(const MapPoint& point, const Descriptor& d) const;
  // Mean viewing direction and the distance range from the reference keyframe's level.
  void update_normal_and_depth(int point_id, const Calibration& calibration);
  // The SDK contract for moved keyframes (maps must follow): a PoseCorrection (T_world_cam) for
  // each of `keyframe_ids` whose pose differs from the one last published (first publication or
  // correction; 1e-9 m / rad), which then becomes the published pose. Unmoved ones emit nothing.
  void publish_corrections(const std::vector<int>& keyframe_ids, std::vector<sdk::PoseCorrection>& out);
  // Rebuilds the covisibility edges of a keyframe (weight >= 15, or the strongest edge), updates
  // its neighbours' edges and sets the spanning-tree parent on first call.
  void update_connections(int keyframe_id);

  // Heap bytes held: points with their observation lists, keyframes with their features and
  // graph edges, and the pixels of the SDK keyframes they keep (payload sizes; a std::map node is
  // taken as its element plus three pointers and a colour word, allocator overhead aside).
  std::uint64_t memory_bytes() const;
};

}  // namespace orbeez::orb
