// Guided matching between frames, keyframes and map points (ORB-SLAM2 ORBmatcher semantics, no
// bag of words): search by projection with a motion model, keyframe-to-frame window matching,
// local-map projection with a visibility test, epipolar search for triangulation, and fusion of
// duplicate points. All pixel positions are undistorted (orb_features.h `undistorted`).
#pragma once

#include <utility>
#include <vector>

#include "sparse_map.h"
#include "system_options.h"
#include "track_frame.h"

namespace orbeez::orb {

constexpr int kDescriptorHigh = 100;  // ORB-SLAM2 TH_HIGH: projection searches
constexpr int kDescriptorLow = 50;    // TH_LOW: searches without a pose prior

// Virtual right-image coordinate of an RGB-D feature (u - bf / d), or -1 without depth.
float virtual_right(const Calibration& calibration, float u, float depth);

// Last frame's tracked points projected with the current frame's predicted pose; window radius
// radius_factor * scale(level of the last observation), levels limited by the direction of
// motion for RGB-D, rotation consistency check. Fills current.map_points; returns the matches.
int search_by_projection_last_frame(const SparseMap& map, const Calibration& calibration, TrackFrame& current,
                                    const TrackFrame& last, float radius_factor);

// Reference keyframe to frame without a pose prior: each keyframe feature with a map point looks
// for the best descriptor in a `radius` window around its own position (ratio 0.7, rotation
// check). Used when the motion model fails and right after relocalization.
int search_keyframe_window(const SparseMap& map, const Calibration& calibration, const KeyframeData& keyframe,
                           TrackFrame& current, float radius);

// A map point predicted in a view: where, at which level, under which viewing angle.
struct ProjectedPoint {
  int point = kNoPoint;
  float u = 0, v = 0, u_right = -1;
  int level = 0;
  float view_cos = 1;
};

// ORB-SLAM2 Frame::isInFrustum: in front, inside the image, distance inside the point's
// scale-invariance range (with 20% slack), viewing angle within acos(min_view_cos) of its normal.
bool project_if_visible(const MapPoint& point, const Calibration& calibration, const sdk::SE3& T_cam_world,
                        const Eigen::Vector3d& camera_center, float min_view_cos, ProjectedPoint& out);

// Local map points into the frame: radius th * (2.5 if seen head-on else 4) * scale(level),
// levels [level - 1, level], ratio 0.8 between the two best at the same level.
int search_by_projection_points(const SparseMap& map, const Calibration& calibration, TrackFrame& current,
                                const std::vector<ProjectedPoint>& candidates, float th);

// Unmatched feature pairs of two keyframes consistent with the epipolar geometry of their poses
// (distance to the epipolar line < sqrt(3.84) sigma), best descriptor <= TH_LOW, ratio 0.8,
// rotation check. `check_epipole` (monocular) rejects candidates near the epipole. Returns
// (feature in kf1, feature in kf2).
std::vector<std::pair<int, int>> search_for_triangulation(const Calibration& calibration, const KeyframeData& kf1,
                                                          const KeyframeData& kf2, bool check_epipole);

// Projects `point_ids` into a keyframe and merges each with the best feature within
// th * scale(level) whose reprojection error passes chi-square: a feature with its own point
// fuses the two (the one with more observations survives), a free feature gains an observation.
// Returns the number of fused or added observations.
int fuse_points(SparseMap& map, const Calibration& calibration, int keyframe_id, const std::vector<int>& point_ids,
                float th, double chi2_mono, double chi2_depth);

}  // namespace orbeez::orb
