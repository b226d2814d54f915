// Local mapping (paper Sec. IV-B, ORB-SLAM2 LocalMapping): for each new keyframe, cull recent map
// points, triangulate new ones with the covisible neighbours, fuse duplicates, then the local
// bundle adjustment of Eq. 7-8. The BA is split in three so the caller can solve it without
// holding the map mutex: prepare (locked) -> solve (unlocked) -> apply (locked).
#pragma once

#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <utility>
#include <vector>

#include "orb_geometry.h"
#include "sparse_map.h"
#include "system_options.h"

namespace orbeez::orb {

struct LocalBaProblem {
  int keyframe_id = -1;                 // the keyframe that triggered it (-1: global BA)
  std::vector<int> keyframe_ids;        // BaKeyframe index -> keyframe id
  std::vector<BaKeyframe> keyframes;
  std::vector<int> point_ids;           // point index -> map point id
  std::vector<Eigen::Vector3d> points;
  std::vector<BaObservation> observations;
  std::vector<int> observation_feature; // feature index of each observation
  std::vector<BaRelativePose> relative;  // dense depth terms (SparseMap::depth_edges) between its keyframes
  // The map as prepare saw it (solve overwrites `keyframes` in place; apply needs both):
  std::vector<sdk::SE3> before;         // BaKeyframe index -> T_cam_world when prepared
  int origin = -1;                      // SparseMap::origin_keyframe when prepared
  std::size_t map_keyframes = 0;        // keyframes in the map when prepared (later ids: made during the solve)
  BundleAdjustmentResult result;
  bool empty() const { return observations.empty(); }
};

// Dense depth alignments for one new keyframe (SystemOptions::depth_alignment_neighbors), split
// like the BA: prepare (map locked) picks the partners and their starting poses, compute
// (unlocked) runs the ICPs on the keyframes' published depth, which never changes, and apply
// (locked) adds the converged ones to SparseMap::depth_edges.
struct DepthEdgeJob {
  struct Partner {
    int id = -1;
    sdk::KeyframePtr keyframe;  // its published depth
    sdk::SE3 T_ref_cur_init;    // partner camera <- new keyframe camera, at the poses of prepare
  };
  int keyframe_id = -1;
  sdk::KeyframePtr keyframe;
  std::vector<Partner> partners;
  std::vector<DepthEdge> edges;  // compute's result, and its counts (LocalMapper::DepthAlignmentStats)
  std::uint64_t tried = 0, refused = 0, weak_directions = 0;
  double milliseconds = 0;
  bool empty() const { return partners.empty(); }
};

class LocalMapper {
 public:
  LocalMapper(const SystemOptions& options, const Calibration& calibration, SparseMap& map);

  // Culling, triangulation and fusion for a keyframe that tracking already inserted. Appends the
  // ids of the points it created to `new_points`.
  void process_keyframe(int keyframe_id, std::vector<int>& new_points);

  // New points between two keyframes by epipolar search and triangulation; their ids are
  // appended to `new_points`. Returns how many.
  int triangulate_pair(int keyframe_id, int neighbor_id, std::vector<int>& new_points);

  // Local BA over the keyframe and its covisible neighbours (outer observers fixed); with
  // keyframe_id < 0 over every keyframe (first fixed).
  LocalBaProblem prepare_bundle_adjustment(int keyframe_id) const;
  // `stop` (optional, polled per Ceres iteration) cancels it: problem.result.cancelled, not ok.
  // `interrupt` (optional, likewise) ends it early and keeps it (BundleAdjustmentOptions).
  void solve(LocalBaProblem& problem, double max_seconds, const std::function<bool()>& stop = {},
             const std::function<bool()>& interrupt = {}) const;
  // RGB-D with depth_alignment_neighbors > 0 (DepthEdgeJob): the new keyframe's depth against
  // the previous live keyframe's and its best covisible older ones'. prepare and apply with the
  // map mutex held, compute without; all on the mapping thread. The depth is back-projected with
  // the frame camera's intrinsics: the depth must be registered to it (check_frame), so on
  // 7-Scenes, whose dataset camera is the depth sensor's (585 px), a colour focal override would
  // scale the alignments' rotations too.
  DepthEdgeJob prepare_depth_edges(int keyframe_id) const;
  // `stop` (optional) ends it early on shutdown.
  void compute_depth_edges(DepthEdgeJob& job, const std::function<bool()>& stop = {});
  void apply_depth_edges(const DepthEdgeJob& job);
  // Writes poses and points back, removes outlier observations; returns the moved keyframes.
  // Keyframes retired meanwhile (a monocular reset during the solve) are left alone.
  // Global problems (keyframe_id < 0) then carry the correction to what the problem did not
  // hold (propagate_global_correction); their return value includes those keyframes.
  std::vector<int> apply(const LocalBaProblem& problem);

  // Dense depth alignment counters (compute_depth_edges, added up by apply under the map mutex
  // that stats() takes): alignments tried, refused (no convergence, too little overlap,
  // degenerate, or a jump from the start), and their time.
  struct DepthAlignmentStats {
    std::uint64_t tried = 0, refused = 0, edges = 0;
    std::uint64_t weak_directions = 0;  // taken out of accepted alignments' information
    double milliseconds = 0;  // reductions and alignments
  };
  // A copy: the counters change under the map mutex, which the caller holds.
  DepthAlignmentStats depth_alignment_stats() const { return depth_stats_; }

 private:
  // After a global BA (ORB-SLAM2 RunGlobalBundleAdjustment's propagation, Mur-Artal et al. 2017
  // Sec. V-C): the map was unlocked while it solved, so tracking may have added keyframes (and,
  // RGB-D, their points from depth) positioned against the poses before the solve. Walking the
  // spanning tree from the origin, each live keyframe not in the problem takes its parent's
  // correction, T_new = T_old * T_parent_old^-1 * T_parent_new (T_cam_world; its pose relative to
  // the parent is kept), so children of new keyframes follow too. A live keyframe no tree path
  // reaches (no parent yet) follows the nearest earlier corrected keyframe. Every live point not in
  // the problem moves rigidly with the keyframe that created it: x_new = T_ref_new^-1 T_ref_old x.
  // Appends the moved keyframes to `moved`. Map mutex held.
  void propagate_global_correction(const LocalBaProblem& problem, std::vector<int>& moved);
  // The keyframe's reduced depth (a few recent ones cached: each new keyframe aligns to its
  // neighbours); empty when it has none. Mapping thread only (the cache is not locked).
  std::shared_ptr<const AlignmentDepth> alignment_depth(int keyframe_id, const sdk::Keyframe& keyframe);
  // depth_alignment_model: the new keyframe against a TSDF of its partners (one alignment, one
  // term per partner).
  void compute_model_edges(DepthEdgeJob& job, const AlignmentDepth& cur, const std::function<bool()>& stop);
  void cull_recent_points(int keyframe_id);
  void fuse_with_neighbors(int keyframe_id);

  const SystemOptions& options_;
  const Calibration& calibration_;
  SparseMap& map_;
  std::deque<int> recent_points_;
  std::deque<std::pair<int, std::shared_ptr<const AlignmentDepth>>> depth_cache_;  // newest last
  DepthAlignmentStats depth_stats_;
};

}  // namespace orbeez::orb
