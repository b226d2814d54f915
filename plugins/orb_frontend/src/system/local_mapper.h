// Local mapping (paper Sec. IV-B, ORB-SLAM2 LocalMapping): for each new keyframe, cull recent map
// points, triangulate new ones with the covisible neighbours, fuse duplicates, then the local
// bundle adjustment of Eq. 7-8. The BA is split in three so the caller can solve it without
// holding the map mutex: prepare (locked) -> solve (unlocked) -> apply (locked).
#pragma once

#include <deque>
#include <functional>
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
  BundleAdjustmentResult result;
  bool empty() const { return observations.empty(); }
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
  void solve(LocalBaProblem& problem, double max_seconds, const std::function<bool()>& stop = {}) const;
  // Writes poses and points back, removes outlier observations; returns the moved keyframes.
  std::vector<int> apply(const LocalBaProblem& problem);

 private:
  void cull_recent_points(int keyframe_id);
  void fuse_with_neighbors(int keyframe_id);

  const SystemOptions& options_;
  const Calibration& calibration_;
  SparseMap& map_;
  std::deque<int> recent_points_;
};

}  // namespace orbeez::orb
