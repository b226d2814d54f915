// Loop closing on the sparse map (ORB-SLAM2 LoopClosing, Mur-Artal et al. 2015 Sec. VII, with the
// pre-training-free place index of src/loop): every mapped keyframe is indexed; when loop closing
// is on, it is first queried for consistent loop candidates, which are verified geometrically
// (descriptor matches between the keyframes' map points, Sim3 / SE3 RANSAC, refinement, guided
// search of the candidate's neighbourhood) and, once verified, corrected:
//   prepare_correction (map mutex held) - Sim3 poses of the query's neighbourhood moved through
//       the loop transform, the essential graph (spanning tree, strong covisibility, past and
//       new loop edges) copied into a PoseGraph problem; the map is not changed yet;
//   solve_correction   (no lock)         - Ceres pose graph;
//   apply_correction   (map mutex held)  - poses and points follow their keyframe (keyframes made
//       meanwhile follow their spanning-tree parent), duplicated points across the loop fused,
//       covisibility rebuilt. A solve that did not converge changes nothing (one warning).
// The tracker's relocalization queries the same index (relocalization_candidates).
//
// Thread safety: none inside; OrbSystem calls everything except solve_correction with its map
// mutex held (mapping thread; relocalization_candidates on the tracking thread).
#pragma once

#include <functional>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "loop_detector.h"
#include "place_index.h"
#include "pose_graph.h"
#include "sparse_map.h"
#include "system_options.h"

namespace orbeez::orb {

struct LoopCorrection {
  int query = -1, loop = -1;  // keyframe ids
  loop::Sim3 S_query_loop;    // verified: query camera <- loop camera
  std::vector<std::pair<int, int>> fused;  // (query feature, loop-side map point) to fuse
  std::vector<int> keyframe_ids;           // node index -> keyframe id
  std::vector<sdk::SE3> before;            // node index -> T_cam_world when prepared
  std::vector<loop::PoseGraphNode> nodes;
  std::vector<loop::PoseGraphEdge> edges;
  loop::PoseGraphResult result;
  int matches = 0;                         // verified matches (RANSAC inliers + guided search)
  double solve_ms = 0;
};

struct LoopStats {
  int detected = 0;   // consistent candidates from the detector
  int verified = 0;   // passed geometric verification
  int closed = 0;     // corrected (pose graph converged)
  int failed_solves = 0;
  int queries = 0;              // keyframes queried for a loop
  double query_ms_total = 0;    // quantize + detection, summed over the queries
  double last_query_ms = 0, last_verify_ms = 0, last_solve_ms = 0;
};

class LoopCloser {
 public:
  LoopCloser(const SystemOptions& options, const Calibration& calibration, SparseMap& map);

  // Leveled log (info: loops closed; warn: a solve that did not converge; debug: rejected
  // candidates). Set before the first keyframe.
  void set_log(std::function<void(int level, const std::string&)> log) { log_ = std::move(log); }

  // Indexes a keyframe local mapping has finished (every keyframe, also with loop closing off:
  // relocalization needs the index) after querying it for a loop when loop closing is on.
  // Returns true and fills `correction` (query, loop, transform, matches) for a verified loop.
  bool process_keyframe(int keyframe_id, LoopCorrection& correction);

  void prepare_correction(LoopCorrection& correction) const;
  // `stop` (optional, polled per Ceres iteration, thread-safe) cancels the solve (shutdown).
  void solve_correction(LoopCorrection& correction, const std::function<bool()>& stop = {}) const;
  // Returns the keyframes whose pose changed: empty when the solve failed (one warning) or was
  // cancelled (one info line); then nothing in the map changed.
  std::vector<int> apply_correction(const LoopCorrection& correction);

  // Up to `max_candidates` keyframes that look like the frame's descriptors, best first.
  std::vector<int> relocalization_candidates(const std::vector<Descriptor>& descriptors, int max_candidates) const;

  const loop::PlaceIndex& index() const { return index_; }
  const LoopStats& stats() const { return stats_; }
  // One line: keyframes indexed, candidates, verified, closed, mean query ms, index memory.
  std::string summary() const;

 private:
  bool verify(int query, int candidate, LoopCorrection& out);
  int guided_search(int query, const loop::Sim3& S_query_world, const std::vector<int>& loop_points,
                    std::vector<int>& matched_point) const;
  void log(int level, const std::string& message) const {
    if (log_) log_(level, message);
  }

  const SystemOptions& options_;
  const Calibration& calibration_;
  SparseMap& map_;
  std::function<void(int, const std::string&)> log_;
  loop::PlaceIndex index_;
  loop::LoopDetector detector_;
  std::set<std::pair<int, int>> loop_edges_;  // (a, b), a < b: every loop closed so far
  int last_loop_keyframe_ = -1;
  LoopStats stats_;
};

}  // namespace orbeez::orb
