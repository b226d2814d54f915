#include "matching.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace orbeez::orb {
namespace {

// Applies the rotation-consistency filter to (current feature -> matched thing) assignments and
// clears the rejected ones in `assigned` (kNoPoint).
void rotation_filter(const std::vector<DescriptorMatch>& matches, const std::vector<Keypoint>& query,
                     const std::vector<Keypoint>& train, std::vector<int>& assigned, int& count) {
  if (matches.empty()) return;
  const std::vector<DescriptorMatch> kept = filter_by_rotation(matches, query, train);
  std::vector<char> keep(query.size(), 0);
  for (const auto& m : kept) keep[static_cast<std::size_t>(m.query)] = 1;
  for (const auto& m : matches) {
    if (!keep[static_cast<std::size_t>(m.query)]) {
      assigned[static_cast<std::size_t>(m.query)] = kNoPoint;
      --count;
    }
  }
}

}  // namespace

float virtual_right(const Calibration& calibration, float u, float depth) {
  if (!(depth > 0) || calibration.K.bf <= 0) return -1.f;
  return u - static_cast<float>(calibration.K.bf) / depth;
}

int search_by_projection_last_frame(const SparseMap& map, const Calibration& calibration, TrackFrame& current,
                                    const TrackFrame& last, float radius_factor) {
  const sdk::SE3& T = current.T_cam_world;
  // Current camera centre in the last camera's frame: moving forward makes points look bigger,
  // so they are found at the same or a finer scale (ORB-SLAM2 SearchByProjection, stereo case).
  const Eigen::Vector3d t_last_cur = last.T_cam_world * current.camera_center();
  const double baseline = calibration.K.bf / calibration.K.fx;
  const bool rgbd = calibration.rgbd;
  const bool forward = rgbd && t_last_cur.z() > baseline;
  const bool backward = rgbd && -t_last_cur.z() > baseline;

  std::vector<DescriptorMatch> matches;
  std::vector<int> candidates;  // reused by every window query
  int count = 0;
  for (std::size_t i = 0; i < last.size(); ++i) {
    if (last.map_points[i] == kNoPoint || last.outlier[i]) continue;
    const int pid = map.resolve(last.map_points[i]);
    if (pid == kNoPoint) continue;
    const MapPoint& p = map.point(pid);
    const Eigen::Vector3d pc = T * p.position;
    if (pc.z() <= 0) continue;
    const Eigen::Vector2d uv = calibration.K.project(pc);
    if (!calibration.in_image(uv.x(), uv.y())) continue;
    const int last_level = last.features.keypoints[i].level;
    const float radius = radius_factor * calibration.scale[static_cast<std::size_t>(last_level)];
    if (forward) {
      current.features.features_in_area(float(uv.x()), float(uv.y()), radius, last_level, -1, candidates);
    } else if (backward) {
      current.features.features_in_area(float(uv.x()), float(uv.y()), radius, 0, last_level, candidates);
    } else {
      current.features.features_in_area(float(uv.x()), float(uv.y()), radius, std::max(0, last_level - 1),
                                        last_level + 1, candidates);
    }
    const float ur_projected = rgbd ? static_cast<float>(uv.x() - calibration.K.bf / pc.z()) : -1.f;
    int best = kDescriptorHigh + 1, best_index = -1;
    for (int c : candidates) {
      const int existing = current.map_points[static_cast<std::size_t>(c)];
      if (existing != kNoPoint && !map.point(existing).observations.empty()) continue;
      if (rgbd && current.depth[static_cast<std::size_t>(c)] > 0) {
        const float ur = virtual_right(calibration, current.features.keypoints[static_cast<std::size_t>(c)].undistorted.x(),
                                       current.depth[static_cast<std::size_t>(c)]);
        if (std::abs(ur_projected - ur) > radius) continue;
      }
      const int d = map.descriptor_distance(p, current.features.descriptors[static_cast<std::size_t>(c)]);
      if (d < best) {
        best = d;
        best_index = c;
      }
    }
    if (best_index < 0 || best > kDescriptorHigh) continue;
    if (current.map_points[static_cast<std::size_t>(best_index)] == kNoPoint) ++count;
    current.map_points[static_cast<std::size_t>(best_index)] = pid;
    matches.push_back({best_index, static_cast<int>(i), best});
  }
  // A feature may have been claimed twice; keep each query once for the histogram.
  std::vector<DescriptorMatch> unique;
  std::vector<char> seen(current.size(), 0);
  for (auto it = matches.rbegin(); it != matches.rend(); ++it) {
    if (seen[static_cast<std::size_t>(it->query)]) continue;
    seen[static_cast<std::size_t>(it->query)] = 1;
    unique.push_back(*it);
  }
  rotation_filter(unique, current.features.keypoints, last.features.keypoints, current.map_points, count);
  return count;
}

int search_keyframe_window(const SparseMap& map, const Calibration& calibration, const KeyframeData& keyframe,
                           TrackFrame& current, float radius) {
  std::vector<int> best_distance(current.size(), 256);
  std::vector<int> best_source(current.size(), -1);
  std::vector<int> candidates;
  for (std::size_t i = 0; i < keyframe.features.size(); ++i) {
    const int pid = keyframe.map_points[i] == kNoPoint ? kNoPoint : map.resolve(keyframe.map_points[i]);
    if (pid == kNoPoint) continue;
    const Keypoint& kp = keyframe.features.keypoints[i];
    current.features.features_in_area(kp.undistorted.x(), kp.undistorted.y(), radius, std::max(0, kp.level - 2),
                                      kp.level + 2, candidates);
    const Descriptor& d = keyframe.features.descriptors[i];
    int best = 256, second = 256, best_index = -1;
    for (int c : candidates) {
      const int dist = hamming(d, current.features.descriptors[static_cast<std::size_t>(c)]);
      if (dist < best) {
        second = best;
        best = dist;
        best_index = c;
      } else if (dist < second) {
        second = dist;
      }
    }
    if (best_index < 0 || best > kDescriptorLow || best >= 0.7f * second) continue;
    if (best < best_distance[static_cast<std::size_t>(best_index)]) {
      best_distance[static_cast<std::size_t>(best_index)] = best;
      best_source[static_cast<std::size_t>(best_index)] = static_cast<int>(i);
    }
  }
  std::vector<DescriptorMatch> matches;
  int count = 0;
  for (std::size_t c = 0; c < current.size(); ++c) {
    if (best_source[c] < 0) continue;
    current.map_points[c] = map.resolve(keyframe.map_points[static_cast<std::size_t>(best_source[c])]);
    ++count;
    matches.push_back({static_cast<int>(c), best_source[c], best_distance[c]});
  }
  rotation_filter(matches, current.features.keypoints, keyframe.features.keypoints, current.map_points, count);
  (void)calibration;
  return count;
}

bool project_if_visible(const MapPoint& point, const Calibration& calibration, const sdk::SE3& T_cam_world,
                        const Eigen::Vector3d& camera_center, float min_view_cos, ProjectedPoint& out) {
  const Eigen::Vector3d pc = T_cam_world * point.position;
  if (pc.z() <= 0) return false;
  const Eigen::Vector2d uv = calibration.K.project(pc);
  if (!calibration.in_image(uv.x(), uv.y())) return false;
  const Eigen::Vector3d ray = point.position - camera_center;
  const double distance = ray.norm();
  if (distance < 0.8 * point.min_distance || distance > 1.2 * point.max_distance) return false;
  const double view_cos = ray.dot(point.normal) / distance;
  if (view_cos < min_view_cos) return false;
  out.point = point.id;
  out.u = static_cast<float>(uv.x());
  out.v = static_cast<float>(uv.y());
  out.u_right = calibration.rgbd ? static_cast<float>(uv.x() - calibration.K.bf / pc.z()) : -1.f;
  out.level = calibration.predict_level(distance, point.max_distance);
  out.view_cos = static_cast<float>(view_cos);
  return true;
}

int search_by_projection_points(const SparseMap& map, const Calibration& calibration, TrackFrame& current,
                                const std::vector<ProjectedPoint>& candidates, float th) {
  int count = 0;
  std::vector<int> features;
  for (const ProjectedPoint& c : candidates) {
    const MapPoint& p = map.point(c.point);
    if (p.bad) continue;
    const float radius =
        th * (c.view_cos > 0.998f ? 2.5f : 4.0f) * calibration.scale[static_cast<std::size_t>(c.level)];
    current.features.features_in_area(c.u, c.v, radius, std::max(0, c.level - 1), c.level, features);
    int best = 256, second = 256, best_level = -1, second_level = -1, best_index = -1;
    for (int f : features) {
      const std::size_t fi = static_cast<std::size_t>(f);
      const int existing = current.map_points[fi];
      if (existing != kNoPoint && !map.point(existing).observations.empty()) continue;
      if (c.u_right >= 0 && current.depth[fi] > 0) {
        const float ur = virtual_right(calibration, current.features.keypoints[fi].undistorted.x(), current.depth[fi]);
        if (std::abs(c.u_right - ur) > radius) continue;
      }
      const int d = map.descriptor_distance(p, current.features.descriptors[fi]);
      const int level = current.features.keypoints[fi].level;
      if (d < best) {
        second = best;
        second_level = best_level;
        best = d;
        best_level = level;
        best_index = f;
      } else if (d < second) {
        second = d;
        second_level = level;
      }
    }
    if (best_index < 0 || best > kDescriptorHigh) continue;
    if (best_level == second_level && best > 0.8f * second) continue;
    current.map_points[static_cast<std::size_t>(best_index)] = c.point;
    current.outlier[static_cast<std::size_t>(best_index)] = false;
    ++count;
  }
  return count;
}

std::vector<std::pair<int, int>> search_for_triangulation(const Calibration& calibration, const KeyframeData& kf1,
                                                          const KeyframeData& kf2, bool check_epipole) {
  // F21 maps a pixel of kf1 to its epipolar line in kf2: x2^T F21 x1 = 0 with
  // F21 = K^-T [t21]x R21 K^-1 and T21 = T2w * T1w^-1.
  const sdk::SE3 T21 = kf2.T_cam_world * kf1.T_cam_world.inverse();
  const Eigen::Matrix3d R = T21.rotation_matrix();
  const Eigen::Vector3d t = T21.translation();
  Eigen::Matrix3d t_hat;
  t_hat << 0, -t.z(), t.y(), t.z(), 0, -t.x(), -t.y(), t.x(), 0;
  Eigen::Matrix3d K;
  K << calibration.K.fx, 0, calibration.K.cx, 0, calibration.K.fy, calibration.K.cy, 0, 0, 1;
  const Eigen::Matrix3d K_inv = K.inverse();
  const Eigen::Matrix3d F21 = K_inv.transpose() * t_hat * R * K_inv;
  // Epipole in kf2: kf1's centre projected.
  const Eigen::Vector3d c1_in_2 = kf2.T_cam_world * kf1.camera_center();
  const bool epipole_valid = c1_in_2.z() > 1e-9;
  const Eigen::Vector2d epipole = epipole_valid ? calibration.K.project(c1_in_2) : Eigen::Vector2d(0, 0);

  std::vector<int> free2;
  for (std::size_t j = 0; j < kf2.features.size(); ++j)
    if (kf2.map_points[j] == kNoPoint) free2.push_back(static_cast<int>(j));

  std::vector<int> best_for_2(kf2.features.size(), -1), best_distance_2(kf2.features.size(), 256);
  for (std::size_t i = 0; i < kf1.features.size(); ++i) {
    if (kf1.map_points[i] != kNoPoint) continue;
    const Keypoint& kp1 = kf1.features.keypoints[i];
    const Eigen::Vector3d line = F21 * Eigen::Vector3d(kp1.undistorted.x(), kp1.undistorted.y(), 1.0);
    const double line_norm2 = line.x() * line.x() + line.y() * line.y();
    if (line_norm2 < 1e-18) continue;
    const Descriptor& d1 = kf1.features.descriptors[i];
    int best = kDescriptorLow + 1, second = 256, best_j = -1;
    for (int j : free2) {
      const Keypoint& kp2 = kf2.features.keypoints[static_cast<std::size_t>(j)];
      const double num = line.x() * kp2.undistorted.x() + line.y() * kp2.undistorted.y() + line.z();
      if (num * num / line_norm2 >= 3.84 * calibration.sigma2[static_cast<std::size_t>(kp2.level)]) continue;
      const int dist = hamming(d1, kf2.features.descriptors[static_cast<std::size_t>(j)]);
      if (dist > kDescriptorLow) continue;
      if (check_epipole && epipole_valid && kf2.depth[static_cast<std::size_t>(j)] <= 0) {
        const double de = (kp2.undistorted.cast<double>() - epipole).squaredNorm();
        const double limit = 100.0 * calibration.scale[static_cast<std::size_t>(kp2.level)];
        if (de < limit) continue;
      }
      if (dist < best) {
        second = best;
        best = dist;
        best_j = j;
      } else if (dist < second) {
        second = dist;
      }
    }
    if (best_j < 0 || best > kDescriptorLow || best >= 0.8f * second) continue;
    const std::size_t bj = static_cast<std::size_t>(best_j);
    if (best < best_distance_2[bj]) {
      best_distance_2[bj] = best;
      best_for_2[bj] = static_cast<int>(i);
    }
  }
  std::vector<DescriptorMatch> matches;
  for (std::size_t j = 0; j < best_for_2.size(); ++j)
    if (best_for_2[j] >= 0) matches.push_back({best_for_2[j], static_cast<int>(j), best_distance_2[j]});
  const std::vector<DescriptorMatch> kept = filter_by_rotation(matches, kf1.features.keypoints, kf2.features.keypoints);
  std::vector<std::pair<int, int>> pairs;
  pairs.reserve(kept.size());
  for (const auto& m : kept) pairs.emplace_back(m.query, m.train);
  std::sort(pairs.begin(), pairs.end());
  return pairs;
}

int fuse_points(SparseMap& map, const Calibration& calibration, int keyframe_id, const std::vector<int>& point_ids,
                float th, double chi2_mono, double chi2_depth) {
  int fused = 0;
  std::vector<int> features;
  for (int pid0 : point_ids) {
    const int pid = map.resolve(pid0);
    if (pid == kNoPoint) continue;
    KeyframeData& kf = map.keyframe(keyframe_id);
    const MapPoint& p = map.point(pid);
    if (p.observations.count(keyframe_id)) continue;
    ProjectedPoint proj;
    if (!project_if_visible(p, calibration, kf.T_cam_world, kf.camera_center(), 0.5f, proj)) continue;
    const float radius = th * calibration.scale[static_cast<std::size_t>(proj.level)];
    kf.features.features_in_area(proj.u, proj.v, radius, -1, -1, features);
    int best = 256, best_index = -1;
    for (int f : features) {
      const std::size_t fi = static_cast<std::size_t>(f);
      const Keypoint& kp = kf.features.keypoints[fi];
      if (kp.level < proj.level - 1 || kp.level > proj.level) continue;
      const double ex = proj.u - kp.undistorted.x(), ey = proj.v - kp.undistorted.y();
      double e2 = ex * ex + ey * ey;
      double chi2 = chi2_mono;
      if (proj.u_right >= 0 && kf.depth[fi] > 0) {
        const double er = proj.u_right - virtual_right(calibration, kp.undistorted.x(), kf.depth[fi]);
        e2 += er * er;
        chi2 = chi2_depth;
      }
      if (e2 * calibration.inv_sigma2[static_cast<std::size_t>(kp.level)] > chi2) continue;
      const int d = map.descriptor_distance(p, kf.features.descriptors[fi]);
      if (d < best) {
        best = d;
        best_index = f;
      }
    }
    if (best_index < 0 || best > kDescriptorLow) continue;
    const int existing = kf.map_points[static_cast<std::size_t>(best_index)];
    if (existing != kNoPoint && !map.point(existing).bad) {
      // Keep the better-established point.
      if (map.point(existing).observations.size() > p.observations.size()) {
        map.replace(pid, existing);
      } else {
        map.replace(existing, pid);
      }
    } else {
      map.add_observation(pid, keyframe_id, best_index);
    }
    ++fused;
  }
  return fused;
}

}  // namespace orbeez::orb
