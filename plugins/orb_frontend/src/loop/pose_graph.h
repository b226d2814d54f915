// Essential-graph optimization after a loop (ORB-SLAM2 Optimizer::OptimizeEssentialGraph, Strasdat
// et al. 2010 "Scale drift-aware large scale monocular SLAM"): every keyframe is a Sim3 node
// S_iw (world -> camera i), every edge a relative measurement S_ij = S_iw S_jw^-1 taken from the
// map before the correction (spanning tree, strong covisibility, the loop edges with their
// corrected values), and Ceres minimizes the sum of squared log-errors
//   e_ij = log(S_ij^-1 S_iw S_jw^-1)   (3 rotation, 3 translation, 1 scale)
// so the loop error spreads along the graph. Monocular keyframes keep the scale free (scale drift
// is corrected); RGB-D runs fix it (SE3).
//
// Thread-compatible; the caller runs it on a copy of the poses, outside the map mutex.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "sim3.h"

namespace orbeez::orb::loop {

struct PoseGraphNode {
  Sim3 S_cw;           // in: initial (loop-corrected around the loop), out: optimized
  bool fixed = false;  // gauge: the current map's origin keyframe (and nodes kept out of the graph)
};

struct PoseGraphEdge {
  int i = 0, j = 0;  // node indices
  Sim3 S_ij;         // measured S_iw * S_jw^-1
  double weight = 1.0;  // multiplies the residual (ORB-SLAM2: identity information)
};

struct PoseGraphOptions {
  bool fix_scale = false;
  int iterations = 20;     // ORB-SLAM2: 20 Levenberg-Marquardt iterations
  double max_seconds = 2.0;
  int threads = 1;
  // Polled after every Ceres iteration (any thread-safe predicate, e.g. the host's
  // stop_requested); true aborts the solve, which then counts as not converged with
  // `cancelled` set. Empty: never.
  std::function<bool()> stop;
};

struct PoseGraphResult {
  bool converged = false;  // usable solution with cost not above the initial one
  double initial_cost = 0, final_cost = 0;
  int iterations = 0;
  bool cancelled = false;  // stopped by PoseGraphOptions::stop (not a failure of the graph)
  std::string failure;     // why converged is false
};

// Nodes are updated in place only when the result converged; otherwise they are left as given.
PoseGraphResult optimize_pose_graph(std::vector<PoseGraphNode>& nodes, const std::vector<PoseGraphEdge>& edges,
                                    const PoseGraphOptions& options = {});

}  // namespace orbeez::orb::loop
