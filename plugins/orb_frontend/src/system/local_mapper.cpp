#include "local_mapper.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>

#include <Eigen/Geometry>
#include <set>

#include "matching.h"

namespace orbeez::orb {
namespace {

Eigen::Vector3d normalized_ray(const Calibration& c, const Keypoint& kp) {
  return {(kp.undistorted.x() - c.K.cx) / c.K.fx, (kp.undistorted.y() - c.K.cy) / c.K.fy, 1.0};
}

std::array<std::uint8_t, 3> keyframe_color(const KeyframeData& kf, const Keypoint& kp) {
  if (!kf.published || kf.published->color.empty()) return {{128, 128, 128}};
  const sdk::ColorImage& image = kf.published->color;
  const int u = std::clamp(static_cast<int>(std::lround(kp.pixel.x())), 0, image.width() - 1);
  const int v = std::clamp(static_cast<int>(std::lround(kp.pixel.y())), 0, image.height() - 1);
  if (image.channels() >= 3) return {{image.at(u, v, 0), image.at(u, v, 1), image.at(u, v, 2)}};
  return {{image.at(u, v, 0), image.at(u, v, 0), image.at(u, v, 0)}};
}

double median_depth(const SparseMap& map, const KeyframeData& kf) {
  std::vector<double> depths;
  for (int pid : kf.map_points)
    if (pid != kNoPoint && !map.point(pid).bad) depths.push_back((kf.T_cam_world * map.point(pid).position).z());
  if (depths.empty()) return 0;
  std::nth_element(depths.begin(), depths.begin() + static_cast<long>(depths.size() / 2), depths.end());
  return depths[depths.size() / 2];
}

// Reprojection chi-square test of a world point in a keyframe feature (with the virtual right
// coordinate when the feature has depth).
bool reprojection_ok(const Calibration& c, const SystemOptions& o, const KeyframeData& kf, std::size_t feature,
                     const Eigen::Vector3d& p_cam) {
  const Keypoint& kp = kf.features.keypoints[feature];
  const Eigen::Vector2d uv = c.K.project(p_cam);
  const double ex = uv.x() - kp.undistorted.x(), ey = uv.y() - kp.undistorted.y();
  const double sigma2 = c.sigma2[static_cast<std::size_t>(kp.level)];
  if (c.rgbd && kf.depth[feature] > 0) {
    const double ur = uv.x() - c.K.bf / p_cam.z();
    const double er = ur - virtual_right(c, kp.undistorted.x(), kf.depth[feature]);
    return ex * ex + ey * ey + er * er <= o.chi2_depth * sigma2;
  }
  return ex * ex + ey * ey <= o.chi2_mono * sigma2;
}

// ICP from a good start moves a keyframe by millimetres to a few centimetres; a correction over
// 10 cm / 5 deg is a wrong basin (repeated structure, little overlap), not a correction.
bool wrong_basin(const sdk::SE3& correction) {
  return correction.translation().norm() > 0.1 || Eigen::AngleAxisd(correction.rotation()).angle() > 0.0873;
}

}  // namespace

LocalMapper::LocalMapper(const SystemOptions& options, const Calibration& calibration, SparseMap& map)
    : options_(options), calibration_(calibration), map_(map) {}

void LocalMapper::process_keyframe(int keyframe_id, std::vector<int>& new_points) {
  // Queued before a monocular reset retired it: its map is gone.
  if (map_.keyframe(keyframe_id).retired) return;
  // Points this keyframe created from depth are "recent" too (culled if not re-observed).
  for (int pid : map_.keyframe(keyframe_id).map_points)
    if (pid != kNoPoint && map_.point(pid).first_keyframe == keyframe_id) recent_points_.push_back(pid);
  cull_recent_points(keyframe_id);
  const int neighbors = calibration_.rgbd ? options_.triangulation_neighbors_rgbd : options_.triangulation_neighbors_mono;
  for (int n : map_.keyframe(keyframe_id).best_covisible(neighbors)) triangulate_pair(keyframe_id, n, new_points);
  fuse_with_neighbors(keyframe_id);
}

DepthEdgeJob LocalMapper::prepare_depth_edges(int keyframe_id) const {
  DepthEdgeJob job;
  // Projective association needs a pinhole image: a distorted camera's depth is left out (the
  // datasets with depth here have none; undistorting the depth map first would lift this).
  if (!calibration_.rgbd || options_.depth_alignment_neighbors <= 0 || calibration_.camera.has_distortion()) return job;
  const KeyframeData& kf = map_.keyframe(keyframe_id);
  if (kf.retired || !kf.published) return job;
  std::vector<int> partners;
  for (int id = keyframe_id - 1; id >= map_.origin_keyframe; --id) {
    if (!map_.keyframe(id).retired) {
      partners.push_back(id);  // the previous live keyframe: the pair the camera's motion links
      break;
    }
  }
  // Only older keyframes: a newer one (already covisible when a burst queued both) makes its own
  // terms with this one when it is mapped, and the pair must not enter BA twice.
  for (int id : kf.best_covisible(-1)) {
    if (static_cast<int>(partners.size()) >= options_.depth_alignment_neighbors) break;
    if (id >= keyframe_id || map_.keyframe(id).retired ||
        std::find(partners.begin(), partners.end(), id) != partners.end())
      continue;
    partners.push_back(id);
  }
  if (static_cast<int>(partners.size()) > options_.depth_alignment_neighbors)
    partners.resize(static_cast<std::size_t>(options_.depth_alignment_neighbors));
  job.keyframe_id = keyframe_id;
  job.keyframe = kf.published;
  for (int id : partners) {
    const KeyframeData& partner = map_.keyframe(id);
    if (!partner.published) continue;
    job.partners.push_back({id, partner.published, partner.T_cam_world * kf.T_cam_world.inverse()});
  }
  return job;
}

std::shared_ptr<const AlignmentDepth> LocalMapper::alignment_depth(int keyframe_id, const sdk::Keyframe& keyframe) {
  for (const auto& [id, depth] : depth_cache_)
    if (id == keyframe_id) return depth;
  auto depth = std::make_shared<AlignmentDepth>();
  if (!keyframe.depth.empty()) {
    const sdk::DepthImage& d = keyframe.depth;
    *depth = make_alignment_depth(d.data(), d.width(), d.height(), static_cast<std::size_t>(d.width()), calibration_.K,
                                  options_.depth_alignment_factor, options_.max_depth);
  }
  depth_cache_.emplace_back(keyframe_id, depth);
  // Each new keyframe aligns to the previous one and its covisible ones, mostly recent: a few
  // cached depths spare most reductions (28 bytes a pixel: 0.5 MB at 160x120, 8 MB at 640x480),
  // at most 18 whatever the neighbour count.
  const std::size_t capacity = static_cast<std::size_t>(std::min(2 * options_.depth_alignment_neighbors + 2, 18));
  while (depth_cache_.size() > capacity) depth_cache_.pop_front();
  return depth;
}

void LocalMapper::compute_depth_edges(DepthEdgeJob& job, const std::function<bool()>& stop) {
  if (job.empty()) return;
  const auto t0 = std::chrono::steady_clock::now();
  const std::shared_ptr<const AlignmentDepth> cur = alignment_depth(job.keyframe_id, *job.keyframe);
  if (options_.depth_alignment_model) {
    compute_model_edges(job, *cur, stop);
    job.milliseconds = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    return;
  }
  for (const DepthEdgeJob::Partner& partner : job.partners) {
    if (cur->empty() || (stop && stop())) break;  // shutdown: the rest is not needed
    const std::shared_ptr<const AlignmentDepth> ref = alignment_depth(partner.id, *partner.keyframe);
    if (ref->empty()) continue;
    ++job.tried;
    const DepthAlignmentResult r = align_depth(*ref, *cur, partner.T_ref_cur_init);
    if (!r.ok || wrong_basin(r.T_ref_cur * partner.T_ref_cur_init.inverse())) {
      ++job.refused;
      continue;
    }
    DepthEdge edge;
    edge.a = partner.id;
    edge.b = job.keyframe_id;
    edge.T_a_b = r.T_ref_cur;
    edge.sqrt_information = sqrt_information(options_.depth_alignment_weight * r.information);
    job.weak_directions += static_cast<std::uint64_t>(r.weak_directions);
    job.edges.push_back(edge);
  }
  job.milliseconds = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

void LocalMapper::compute_model_edges(DepthEdgeJob& job, const AlignmentDepth& cur, const std::function<bool()>& stop) {
  if (cur.empty()) return;
  // The model lives in the new keyframe's camera at the poses of prepare (frame m): each
  // partner's depth enters it through T_m_partner = T_ref_cur_init^-1.
  std::vector<std::shared_ptr<const AlignmentDepth>> depths;
  std::vector<DepthModelView> views;
  std::vector<const DepthEdgeJob::Partner*> used;
  for (const DepthEdgeJob::Partner& partner : job.partners) {
    if (stop && stop()) return;
    std::shared_ptr<const AlignmentDepth> ref = alignment_depth(partner.id, *partner.keyframe);
    if (ref->empty()) continue;
    views.push_back({ref.get(), partner.T_ref_cur_init.inverse()});
    depths.push_back(std::move(ref));
    used.push_back(&partner);
  }
  if (views.empty() || (stop && stop())) return;
  DepthModelOptions model_options;
  model_options.voxel = options_.depth_model_voxel;
  model_options.truncation = 3 * options_.depth_model_voxel;
  // max_depth 0 keeps all depth, as the pairwise path does (the ray-cast ends at the farthest
  // fused voxel, so a far bound costs nothing).
  model_options.max_depth = options_.max_depth > 0 ? options_.max_depth : 1e3;
  const AlignmentDepth model = render_depth_model(views, cur.K, cur.width, cur.height, model_options);
  ++job.tried;
  const DepthAlignmentResult r = align_depth(model, cur, sdk::SE3());
  if (!r.ok || wrong_basin(r.T_ref_cur)) {
    ++job.refused;
    return;
  }
  // T_m_k = r.T_ref_cur; each partner p gets T_p_k = T_p_m T_m_k with 1/N of the information.
  std::vector<sdk::SE3> T_partner_model;
  for (const DepthEdgeJob::Partner* partner : used) T_partner_model.push_back(partner->T_ref_cur_init);
  const std::vector<BaRelativePose> terms =
      share_model_alignment(r.T_ref_cur, options_.depth_alignment_weight * r.information, T_partner_model);
  job.weak_directions += static_cast<std::uint64_t>(r.weak_directions);
  for (std::size_t k = 0; k < terms.size(); ++k) {
    DepthEdge edge;
    edge.a = used[k]->id;
    edge.b = job.keyframe_id;
    edge.T_a_b = terms[k].T_a_b;
    edge.sqrt_information = terms[k].sqrt_information;
    job.edges.push_back(edge);
  }
}

void LocalMapper::apply_depth_edges(const DepthEdgeJob& job) {
  depth_stats_.tried += job.tried;
  depth_stats_.refused += job.refused;
  depth_stats_.weak_directions += job.weak_directions;
  depth_stats_.milliseconds += job.milliseconds;
  // A monocular reset cannot retire RGB-D keyframes, but the check costs nothing.
  for (const DepthEdge& e : job.edges) {
    if (map_.keyframe(e.a).retired || map_.keyframe(e.b).retired) continue;
    map_.depth_edges.push_back(e);
    ++depth_stats_.edges;
  }
}

void LocalMapper::cull_recent_points(int keyframe_id) {
  // ORB-SLAM2 MapPointCulling: found in < 25% of the frames predicted to see it, or seen by too
  // few keyframes two keyframes after its creation; mature after three.
  const int min_weight = calibration_.rgbd ? 3 : 2;
  std::deque<int> kept;
  for (int pid : recent_points_) {
    MapPoint& p = map_.point(pid);
    if (p.bad) continue;
    const int age = keyframe_id - p.first_keyframe;
    if (p.found_ratio() < 0.25) {
      map_.set_bad(pid);
    } else if (age >= 2 && map_.observation_weight(p) <= min_weight) {
      map_.set_bad(pid);
    } else if (age < 3) {
      kept.push_back(pid);
    }
  }
  recent_points_.swap(kept);
}

int LocalMapper::triangulate_pair(int keyframe_id, int neighbor_id, std::vector<int>& new_points) {
  KeyframeData& kf1 = map_.keyframe(keyframe_id);
  KeyframeData& kf2 = map_.keyframe(neighbor_id);
  const Eigen::Vector3d c1 = kf1.camera_center(), c2 = kf2.camera_center();
  const double baseline = (c2 - c1).norm();
  if (calibration_.rgbd) {
    if (baseline < options_.stereo_baseline) return 0;
  } else {
    // Too short a baseline for the scene depth: no reliable triangulation (a neighbour without
    // points yet, e.g. a relocalization map under construction, has no depth to compare with).
    const double depth = median_depth(map_, kf2);
    if (depth > 0 && baseline / depth < 0.01) return 0;
  }
  const std::vector<std::pair<int, int>> pairs = search_for_triangulation(calibration_, kf1, kf2, !calibration_.rgbd);
  const sdk::SE3 T_world_1 = kf1.T_cam_world.inverse(), T_world_2 = kf2.T_cam_world.inverse();
  const Eigen::Matrix3d R_w1 = T_world_1.rotation_matrix(), R_w2 = T_world_2.rotation_matrix();
  const Eigen::Matrix<double, 3, 4> P1 = projection_matrix(calibration_.K, kf1.T_cam_world);
  const Eigen::Matrix<double, 3, 4> P2 = projection_matrix(calibration_.K, kf2.T_cam_world);
  const double ratio_factor = 1.5 * calibration_.scale_factor;
  const double half_baseline = 0.5 * options_.stereo_baseline;
  int created = 0;
  for (const auto& [i1, i2] : pairs) {
    const std::size_t f1 = static_cast<std::size_t>(i1), f2 = static_cast<std::size_t>(i2);
    if (kf1.map_points[f1] != kNoPoint || kf2.map_points[f2] != kNoPoint) continue;
    const Keypoint& kp1 = kf1.features.keypoints[f1];
    const Keypoint& kp2 = kf2.features.keypoints[f2];
    const Eigen::Vector3d xn1 = normalized_ray(calibration_, kp1), xn2 = normalized_ray(calibration_, kp2);
    const Eigen::Vector3d ray1 = R_w1 * xn1, ray2 = R_w2 * xn2;
    const double cos_rays = ray1.dot(ray2) / (ray1.norm() * ray2.norm());
    const float d1 = kf1.depth[f1], d2 = kf2.depth[f2];
    // Parallax a depth measurement gives (ORB-SLAM2 cosParallaxStereo); above any ray parallax
    // when absent.
    const double cos_stereo1 = d1 > 0 ? std::cos(2.0 * std::atan2(half_baseline, d1)) : cos_rays + 1;
    const double cos_stereo2 = d2 > 0 ? std::cos(2.0 * std::atan2(half_baseline, d2)) : cos_rays + 1;
    const double cos_stereo = std::min(cos_stereo1, cos_stereo2);
    Eigen::Vector3d x_world;
    if (cos_rays < cos_stereo && cos_rays > 0 && (d1 > 0 || d2 > 0 || cos_rays < 0.9998)) {
      if (!triangulate_dlt(P1, P2, kp1.undistorted.cast<double>(), kp2.undistorted.cast<double>(), x_world)) continue;
    } else if (d1 > 0 && cos_stereo1 < cos_stereo2) {
      x_world = T_world_1 * (xn1 * d1);
    } else if (d2 > 0 && cos_stereo2 < cos_stereo1) {
      x_world = T_world_2 * (xn2 * d2);
    } else {
      continue;  // too little parallax for a reliable point
    }
    if (!x_world.allFinite()) continue;
    const Eigen::Vector3d p1 = kf1.T_cam_world * x_world, p2 = kf2.T_cam_world * x_world;
    if (p1.z() <= 0 || p2.z() <= 0) continue;
    if (!reprojection_ok(calibration_, options_, kf1, f1, p1) || !reprojection_ok(calibration_, options_, kf2, f2, p2))
      continue;
    // Scale consistency: the distance ratio must agree with the pyramid-level ratio.
    const double dist1 = (x_world - c1).norm(), dist2 = (x_world - c2).norm();
    if (dist1 <= 0 || dist2 <= 0) continue;
    const double ratio_dist = dist2 / dist1;
    const double ratio_octave = calibration_.scale[static_cast<std::size_t>(kp1.level)] /
                                calibration_.scale[static_cast<std::size_t>(kp2.level)];
    if (ratio_dist * ratio_factor < ratio_octave || ratio_dist > ratio_octave * ratio_factor) continue;
    MapPoint& p = map_.add_point(x_world, kf1.features.descriptors[f1], keyframe_id);
    p.color = keyframe_color(kf1, kp1);
    map_.add_observation(p.id, keyframe_id, i1);
    map_.add_observation(p.id, neighbor_id, i2);
    map_.update_descriptor(p.id);
    map_.update_normal_and_depth(p.id, calibration_);
    recent_points_.push_back(p.id);
    new_points.push_back(p.id);
    ++created;
  }
  return created;
}

void LocalMapper::fuse_with_neighbors(int keyframe_id) {
  const int n = calibration_.rgbd ? 10 : 20;
  std::vector<int> targets;
  std::set<int> in_targets{keyframe_id};
  for (int id : map_.keyframe(keyframe_id).best_covisible(n)) {
    if (!in_targets.insert(id).second) continue;
    targets.push_back(id);
  }
  const std::size_t first_ring = targets.size();
  for (std::size_t k = 0; k < first_ring; ++k)
    for (int id : map_.keyframe(targets[k]).best_covisible(5))
      if (in_targets.insert(id).second) targets.push_back(id);

  std::vector<int> own;
  for (int pid : map_.keyframe(keyframe_id).map_points)
    if (pid != kNoPoint && !map_.point(pid).bad) own.push_back(pid);
  for (int target : targets)
    fuse_points(map_, calibration_, target, own, 3.f, options_.chi2_mono, options_.chi2_depth);

  std::vector<int> theirs;
  std::set<int> seen;
  for (int target : targets)
    for (int pid : map_.keyframe(target).map_points)
      if (pid != kNoPoint && !map_.point(pid).bad && seen.insert(pid).second) theirs.push_back(pid);
  fuse_points(map_, calibration_, keyframe_id, theirs, 3.f, options_.chi2_mono, options_.chi2_depth);

  for (int pid : map_.keyframe(keyframe_id).map_points) {
    if (pid == kNoPoint || map_.point(pid).bad) continue;
    map_.update_descriptor(pid);
    map_.update_normal_and_depth(pid, calibration_);
  }
  map_.update_connections(keyframe_id);
}

LocalBaProblem LocalMapper::prepare_bundle_adjustment(int keyframe_id) const {
  LocalBaProblem problem;
  problem.keyframe_id = keyframe_id;
  problem.origin = map_.origin_keyframe;
  problem.map_keyframes = map_.keyframes.size();
  std::vector<int> local;
  if (keyframe_id >= 0) {
    if (map_.keyframe(keyframe_id).retired) return problem;
    local.push_back(keyframe_id);
    for (int id : map_.keyframe(keyframe_id).best_covisible(-1)) local.push_back(id);
  } else {
    for (const KeyframeData& kf : map_.keyframes)
      if (!kf.retired) local.push_back(kf.id);
  }
  std::vector<int> kf_index(map_.keyframes.size(), -1);
  for (int id : local) {
    kf_index[static_cast<std::size_t>(id)] = static_cast<int>(problem.keyframe_ids.size());
    problem.keyframe_ids.push_back(id);
    // The current map's first keyframe anchors the gauge.
    problem.keyframes.push_back({map_.keyframe(id).T_cam_world, id == map_.origin_keyframe});
  }
  // The problem index of a keyframe; one not in it yet joins fixed (an outer observer of a local
  // point, or a dense-term partner outside the window).
  auto index_of = [&](int id) {
    int& index = kf_index[static_cast<std::size_t>(id)];
    if (index < 0) {
      index = static_cast<int>(problem.keyframe_ids.size());
      problem.keyframe_ids.push_back(id);
      problem.keyframes.push_back({map_.keyframe(id).T_cam_world, true});
    }
    return index;
  };
  std::vector<char> seen(map_.points.size(), 0);
  for (int id : local) {
    for (int pid : map_.keyframe(id).map_points) {
      if (pid == kNoPoint || seen[static_cast<std::size_t>(pid)] || map_.point(pid).bad) continue;
      seen[static_cast<std::size_t>(pid)] = 1;
      problem.point_ids.push_back(pid);
    }
  }
  std::sort(problem.point_ids.begin(), problem.point_ids.end());
  for (int pid : problem.point_ids) {
    const MapPoint& p = map_.point(pid);
    const int point_index = static_cast<int>(problem.points.size());
    problem.points.push_back(p.position);
    for (const auto& [kf_id, feature] : p.observations) {
      const int index = index_of(kf_id);
      const KeyframeData& kf = map_.keyframe(kf_id);
      const Keypoint& kp = kf.features.keypoints[static_cast<std::size_t>(feature)];
      BaObservation o;
      o.keyframe = index;
      o.point = point_index;
      o.pixel = kp.undistorted.cast<double>();
      o.inv_sigma2 = calibration_.inv_sigma2[static_cast<std::size_t>(kp.level)];
      o.depth = calibration_.rgbd ? kf.depth[static_cast<std::size_t>(feature)] : 0.0;
      problem.observations.push_back(o);
      problem.observation_feature.push_back(feature);
    }
  }
  // Dense depth terms touching a free keyframe; a partner outside the window joins it fixed, as
  // an outer observer does.
  for (const DepthEdge& e : map_.depth_edges) {
    const int ia = kf_index[static_cast<std::size_t>(e.a)], ib = kf_index[static_cast<std::size_t>(e.b)];
    const bool a_free = ia >= 0 && !problem.keyframes[static_cast<std::size_t>(ia)].fixed;
    const bool b_free = ib >= 0 && !problem.keyframes[static_cast<std::size_t>(ib)].fixed;
    if (!a_free && !b_free) continue;
    if (map_.keyframe(e.a).retired || map_.keyframe(e.b).retired) continue;
    BaRelativePose term;
    term.keyframe_a = index_of(e.a);
    term.keyframe_b = index_of(e.b);
    term.T_a_b = e.T_a_b;
    term.sqrt_information = e.sqrt_information;
    problem.relative.push_back(term);
  }
  for (const BaKeyframe& k : problem.keyframes) problem.before.push_back(k.T_cam_world);
  bool any_free = false;
  for (const BaKeyframe& k : problem.keyframes) any_free = any_free || !k.fixed;
  if (!any_free || problem.keyframes.size() < 2) problem.observations.clear();
  return problem;
}

void LocalMapper::solve(LocalBaProblem& problem, double max_seconds, const std::function<bool()>& stop,
                        const std::function<bool()>& interrupt) const {
  if (problem.empty()) return;
  BundleAdjustmentOptions ba;
  ba.solver = options_.ba_solver;
  ba.iterations = options_.ba_iterations;
  ba.chi2_mono = options_.chi2_mono;
  ba.chi2_depth = options_.chi2_depth;
  ba.threads = options_.threads;
  ba.max_seconds = max_seconds;
  ba.stop = stop;
  ba.interrupt = interrupt;
  problem.result =
      bundle_adjust(calibration_.K, problem.keyframes, problem.points, problem.observations, ba, problem.relative);
}

std::vector<int> LocalMapper::apply(const LocalBaProblem& problem) {
  std::vector<int> moved;
  if (problem.empty() || !problem.result.ok) return moved;
  for (std::size_t k = 0; k < problem.keyframe_ids.size(); ++k) {
    if (problem.keyframes[k].fixed || map_.keyframe(problem.keyframe_ids[k]).retired) continue;
    map_.keyframe(problem.keyframe_ids[k]).T_cam_world = problem.keyframes[k].T_cam_world;
    moved.push_back(problem.keyframe_ids[k]);
  }
  // Outlier observations go (if tracking/fusion did not already change them meanwhile).
  for (std::size_t k = 0; k < problem.observations.size(); ++k) {
    if (k >= problem.result.outlier.size() || !problem.result.outlier[k]) continue;
    const BaObservation& o = problem.observations[k];
    const int pid = problem.point_ids[static_cast<std::size_t>(o.point)];
    const int kf_id = problem.keyframe_ids[static_cast<std::size_t>(o.keyframe)];
    MapPoint& p = map_.point(pid);
    auto it = p.observations.find(kf_id);
    if (!p.bad && it != p.observations.end() && it->second == problem.observation_feature[k])
      map_.erase_observation(pid, kf_id);
  }
  for (std::size_t i = 0; i < problem.point_ids.size(); ++i) {
    MapPoint& p = map_.point(problem.point_ids[i]);
    if (p.bad || !problem.points[i].allFinite()) continue;
    p.position = problem.points[i];
    p.dirty = true;
    map_.update_normal_and_depth(p.id, calibration_);
  }
  // A reset during the solve moved the origin: the problem's map is retired (its points bad, its
  // keyframes skipped above) and the new one was never in it.
  if (problem.keyframe_id < 0 && map_.origin_keyframe == problem.origin) propagate_global_correction(problem, moved);
  return moved;
}

void LocalMapper::propagate_global_correction(const LocalBaProblem& problem, std::vector<int>& moved) {
  const std::size_t n = map_.keyframes.size();
  // Per keyframe id: pose before and after the correction, once known.
  std::vector<sdk::SE3> T_old(n), T_new(n);
  std::vector<char> known(n, 0);
  for (std::size_t k = 0; k < problem.keyframe_ids.size(); ++k) {
    const std::size_t id = static_cast<std::size_t>(problem.keyframe_ids[k]);
    T_old[id] = problem.before[k];
    T_new[id] = problem.keyframes[k].T_cam_world;  // fixed ones: unchanged
    known[id] = 1;
  }
  // The keyframe keeps its pose relative to `ref` (tracking placed it against ref's old pose).
  auto follow = [&](std::size_t k, std::size_t ref) {
    KeyframeData& kf = map_.keyframes[k];
    T_old[k] = kf.T_cam_world;
    T_new[k] = T_old[k] * T_old[ref].inverse() * T_new[ref];
    kf.T_cam_world = T_new[k];
    known[k] = 1;
    moved.push_back(kf.id);
  };
  std::vector<char> visited(n, 0);
  auto walk = [&](std::size_t root) {  // breadth first down the spanning tree: parents first
    std::deque<std::size_t> queue{root};
    visited[root] = 1;
    while (!queue.empty()) {
      const std::size_t p = queue.front();
      queue.pop_front();
      for (int c : map_.keyframes[p].children) {
        const std::size_t child = static_cast<std::size_t>(c);
        if (child >= n || visited[child] || map_.keyframes[child].retired) continue;
        visited[child] = 1;
        if (!known[child]) follow(child, p);
        queue.push_back(child);
      }
    }
  };
  const std::size_t origin = static_cast<std::size_t>(problem.origin);
  if (origin >= n || !known[origin]) return;  // nothing anchored the problem: nothing to carry
  walk(origin);
  // Not reached from the origin: a keyframe tracking made without a parent yet (no shared points
  // when created), and its subtree. Ids grow with time, so an earlier keyframe is corrected.
  for (std::size_t k = origin + 1; k < n; ++k) {
    if (visited[k] || map_.keyframes[k].retired) continue;
    if (!known[k]) {
      const int parent = map_.keyframes[k].parent;
      std::size_t ref = parent >= 0 && known[static_cast<std::size_t>(parent)] ? static_cast<std::size_t>(parent) : k - 1;
      while (ref > origin && !known[ref]) --ref;
      follow(k, ref);
    }
    walk(k);
  }
  // Points the problem did not hold (made by tracking during the solve) follow their creator.
  std::vector<char> point_in_problem(map_.points.size(), 0);
  for (int pid : problem.point_ids) point_in_problem[static_cast<std::size_t>(pid)] = 1;
  for (MapPoint& p : map_.points) {
    if (p.bad || point_in_problem[static_cast<std::size_t>(p.id)]) continue;
    if (p.first_keyframe < 0 || p.first_keyframe >= static_cast<int>(n)) continue;
    const std::size_t ref = static_cast<std::size_t>(p.first_keyframe);
    if (!known[ref]) continue;
    p.position = T_new[ref].inverse() * (T_old[ref] * p.position);
    p.dirty = true;
    map_.update_normal_and_depth(p.id, calibration_);
  }
}

}  // namespace orbeez::orb
