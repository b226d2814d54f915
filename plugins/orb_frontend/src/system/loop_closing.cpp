#include "loop_closing.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <sstream>

#include "matching.h"

namespace orbeez::orb {
namespace {

constexpr int kDebug = 0, kInfo = 1, kWarn = 2;

double ms_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

loop::VocabularyOptions vocabulary_options(const SystemOptions& o) {
  loop::VocabularyOptions v;
  v.merge_distance = o.loop_merge_distance;
  return v;
}

loop::LoopDetectorOptions detector_options(const SystemOptions& o) {
  loop::LoopDetectorOptions d;
  d.min_score_ratio = o.loop_min_score_ratio;
  d.consistency = o.loop_consistency;
  return d;
}

// Live (resolved, not bad) map point of a keyframe feature, or kNoPoint.
int live_point(const SparseMap& map, const KeyframeData& kf, std::size_t feature) {
  const int pid = kf.map_points[feature];
  if (pid == kNoPoint) return kNoPoint;
  const int r = map.resolve(pid);
  return r != kNoPoint && !map.point(r).bad ? r : kNoPoint;
}

// Live points of a keyframe and its `n` strongest covisible keyframes, each once.
std::vector<int> neighbourhood_points(const SparseMap& map, int keyframe, int n) {
  std::vector<int> kfs = map.keyframe(keyframe).best_covisible(n);
  kfs.insert(kfs.begin(), keyframe);
  std::vector<int> out;
  std::vector<char> seen(map.points.size(), 0);
  for (int id : kfs) {
    const KeyframeData& kf = map.keyframe(id);
    for (std::size_t f = 0; f < kf.map_points.size(); ++f) {
      const int pid = live_point(map, kf, f);
      if (pid == kNoPoint || seen[static_cast<std::size_t>(pid)]) continue;
      seen[static_cast<std::size_t>(pid)] = 1;
      out.push_back(pid);
    }
  }
  return out;
}

}  // namespace

LoopCloser::LoopCloser(const SystemOptions& options, const Calibration& calibration, SparseMap& map)
    : options_(options), calibration_(calibration), map_(map), index_(vocabulary_options(options)),
      detector_(detector_options(options)) {}

bool LoopCloser::process_keyframe(int keyframe_id, LoopCorrection& correction) {
  const KeyframeData& kf = map_.keyframe(keyframe_id);
  // Queued before a monocular reset retired its map: nothing of it can be matched again.
  if (kf.retired) return false;
  bool found = false;
  // No detection right after a loop: the neighbourhood of the last loop would re-detect it
  // (ORB-SLAM2 waits 10 keyframes).
  if (options_.loop_closing && (last_loop_keyframe_ < 0 || keyframe_id >= last_loop_keyframe_ + 10)) {
    const auto t0 = std::chrono::steady_clock::now();
    const loop::BowVector bow = index_.quantize(kf.features.descriptors);
    loop::CovisibilityView view;
    view.best_covisible = [this](int id, int n) { return map_.keyframe(id).best_covisible(n); };
    // Keyframes indexed before a reset retired them have no points left to verify against.
    view.excluded = [this](int id) { return map_.keyframe(id).retired; };
    const loop::LoopDetection detection = detector_.detect(index_, keyframe_id, bow, view);
    stats_.last_query_ms = ms_since(t0);
    if (detection.raw_candidates > 0) {
      std::ostringstream line;
      line << "keyframe " << keyframe_id << ": " << detection.raw_candidates << " loop candidates above "
           << "the covisibility bar (best covisible score " << detection.reference_score << "), "
           << detection.accepted.size() << " consistent";
      for (const loop::PlaceCandidate& c : detection.accepted) line << " [kf " << c.keyframe << " score " << c.score << "]";
      log(kDebug, line.str());
    }
    stats_.query_ms_total += stats_.last_query_ms;
    ++stats_.queries;
    const auto t1 = std::chrono::steady_clock::now();
    for (const loop::PlaceCandidate& c : detection.accepted) {
      ++stats_.detected;
      LoopCorrection candidate;
      if (verify(keyframe_id, c.keyframe, candidate)) {
        correction = std::move(candidate);
        found = true;
        ++stats_.verified;
        break;
      }
    }
    stats_.last_verify_ms = ms_since(t1);
  }
  index_.add(keyframe_id, kf.features.descriptors);
  return found;
}

bool LoopCloser::verify(int query, int candidate, LoopCorrection& out) {
  const KeyframeData& kq = map_.keyframe(query);
  const KeyframeData& kc = map_.keyframe(candidate);
  auto reject = [&](const std::string& why) {
    log(kDebug, "loop candidate keyframe " + std::to_string(candidate) + " for keyframe " + std::to_string(query) +
                    " rejected: " + why);
    return false;
  };
  // Descriptor matches between the two keyframes' map points (ratio 0.75, TH_LOW, one-to-one,
  // rotation consistent): the loop keyframe is far in the graph, so there is no pose prior.
  std::vector<int> c_features;
  for (std::size_t j = 0; j < kc.map_points.size(); ++j)
    if (live_point(map_, kc, j) != kNoPoint) c_features.push_back(static_cast<int>(j));
  std::vector<DescriptorMatch> raw;
  std::vector<int> claimed(kc.map_points.size(), -1);
  for (std::size_t i = 0; i < kq.map_points.size(); ++i) {
    if (live_point(map_, kq, i) == kNoPoint) continue;
    int best = 257, second = 257, best_j = -1;
    for (int j : c_features) {
      const int d = hamming(kq.features.descriptors[i], kc.features.descriptors[static_cast<std::size_t>(j)]);
      if (d < best) {
        second = best;
        best = d;
        best_j = j;
      } else if (d < second) {
        second = d;
      }
    }
    if (best_j < 0 || best > kDescriptorLow || best >= 0.75 * second) continue;
    int& owner = claimed[static_cast<std::size_t>(best_j)];
    if (owner >= 0) {
      if (raw[static_cast<std::size_t>(owner)].distance <= best) continue;
      raw[static_cast<std::size_t>(owner)].query = -1;  // a better claimant takes the feature
    }
    owner = static_cast<int>(raw.size());
    raw.push_back({static_cast<int>(i), best_j, best});
  }
  raw.erase(std::remove_if(raw.begin(), raw.end(), [](const DescriptorMatch& m) { return m.query < 0; }), raw.end());
  raw = filter_by_rotation(raw, kq.features.keypoints, kc.features.keypoints);

  std::vector<loop::Sim3Match> matches;
  std::vector<std::pair<int, int>> match_of;  // (query feature, loop point)
  for (const DescriptorMatch& m : raw) {
    const int pq = live_point(map_, kq, static_cast<std::size_t>(m.query));
    const int pc = live_point(map_, kc, static_cast<std::size_t>(m.train));
    if (pq == pc) continue;  // already one point: not evidence of a loop
    const Keypoint& a = kq.features.keypoints[static_cast<std::size_t>(m.query)];
    const Keypoint& b = kc.features.keypoints[static_cast<std::size_t>(m.train)];
    loop::Sim3Match s;
    s.p1 = kq.T_cam_world * map_.point(pq).position;
    s.p2 = kc.T_cam_world * map_.point(pc).position;
    s.pixel1 = a.undistorted.cast<double>();
    s.pixel2 = b.undistorted.cast<double>();
    s.sigma2_1 = calibration_.sigma2[static_cast<std::size_t>(a.level)];
    s.sigma2_2 = calibration_.sigma2[static_cast<std::size_t>(b.level)];
    matches.push_back(s);
    match_of.emplace_back(m.query, pc);
  }
  if (static_cast<int>(matches.size()) < options_.loop_min_inliers)
    return reject(std::to_string(matches.size()) + " descriptor matches");

  loop::Sim3Options so;
  so.fix_scale = calibration_.rgbd;
  so.min_inliers = options_.loop_min_inliers;
  so.seed = options_.seed + static_cast<std::uint64_t>(query);
  const loop::Sim3Result r = loop::estimate_sim3_ransac(calibration_.K, matches, so);
  if (!r.success) return reject(r.failure);
  loop::Sim3 S_qc = r.S_12;
  std::vector<bool> inlier(matches.size(), false);
  for (int i : r.inliers) inlier[static_cast<std::size_t>(i)] = true;
  const int refined = loop::refine_sim3(calibration_.K, matches, S_qc, inlier, so.fix_scale);
  if (refined < options_.loop_min_inliers) return reject(std::to_string(refined) + " inliers after refinement");
  if (!(S_qc.s > 0.2 && S_qc.s < 5.0)) return reject("implausible scale " + std::to_string(S_qc.s));

  // Guided search: the candidate's neighbourhood projected into the query through the loop
  // transform must confirm it with many more matches (ORB-SLAM2: 40).
  std::vector<int> matched_point(kq.map_points.size(), kNoPoint);
  for (std::size_t k = 0; k < matches.size(); ++k)
    if (inlier[k]) matched_point[static_cast<std::size_t>(match_of[k].first)] = match_of[k].second;
  const loop::Sim3 S_qw = S_qc * loop::Sim3(kc.T_cam_world);
  const std::vector<int> loop_points = neighbourhood_points(map_, candidate, 10);
  guided_search(query, S_qw, loop_points, matched_point);
  const int total = static_cast<int>(
      std::count_if(matched_point.begin(), matched_point.end(), [](int p) { return p != kNoPoint; }));
  if (total < options_.loop_min_matches)
    return reject(std::to_string(total) + " matches after guided search (need " + std::to_string(options_.loop_min_matches) + ")");

  out = LoopCorrection{};
  out.query = query;
  out.loop = candidate;
  out.S_query_loop = S_qc;
  out.matches = total;
  for (std::size_t f = 0; f < matched_point.size(); ++f)
    if (matched_point[f] != kNoPoint) out.fused.emplace_back(static_cast<int>(f), matched_point[f]);
  return true;
}

int LoopCloser::guided_search(int query, const loop::Sim3& S_qw, const std::vector<int>& loop_points,
                              std::vector<int>& matched_point) const {
  const KeyframeData& kq = map_.keyframe(query);
  std::vector<char> used(map_.points.size(), 0);
  for (int p : matched_point)
    if (p != kNoPoint) used[static_cast<std::size_t>(p)] = 1;
  const Eigen::Vector3d center = S_qw.inverse().t;  // query camera centre in the loop side's world
  int added = 0;
  for (int pid : loop_points) {
    if (used[static_cast<std::size_t>(pid)]) continue;
    const MapPoint& p = map_.point(pid);
    const Eigen::Vector3d pc = S_qw * p.position;
    if (!(pc.z() > 0)) continue;
    const Eigen::Vector2d uv = calibration_.K.project(pc);
    if (!calibration_.in_image(uv.x(), uv.y())) continue;
    const Eigen::Vector3d ray = p.position - center;
    const double dist = ray.norm();
    if (dist < 0.8 * p.min_distance || dist > 1.2 * p.max_distance) continue;
    if (ray.dot(p.normal) < 0.5 * dist) continue;  // seen from more than 60 degrees off its normal
    const int level = calibration_.predict_level(dist, p.max_distance);
    const float radius = 10.f * calibration_.scale[static_cast<std::size_t>(level)];
    int best = 257, best_f = -1;
    for (int f : kq.features.features_in_area(static_cast<float>(uv.x()), static_cast<float>(uv.y()), radius,
                                               std::max(0, level - 1), level + 1)) {
      if (matched_point[static_cast<std::size_t>(f)] != kNoPoint) continue;
      const int d = map_.descriptor_distance(p, kq.features.descriptors[static_cast<std::size_t>(f)]);
      if (d < best) {
        best = d;
        best_f = f;
      }
    }
    if (best_f >= 0 && best <= kDescriptorLow) {
      matched_point[static_cast<std::size_t>(best_f)] = pid;
      used[static_cast<std::size_t>(pid)] = 1;
      ++added;
    }
  }
  return added;
}

void LoopCloser::prepare_correction(LoopCorrection& c) const {
  const std::size_t n = map_.keyframes.size();
  c.keyframe_ids.clear();
  c.before.clear();
  c.nodes.clear();
  c.edges.clear();
  // Gauge: the current map's origin keyframe, as in local and global BA (after a monocular reset
  // that is not keyframe 0), so the world frame the maps hold does not move with the correction.
  // Keyframes of a map a reset retired are fixed and take no edges: they are no part of this map.
  for (std::size_t k = 0; k < n; ++k) {
    const KeyframeData& kf = map_.keyframes[k];
    c.keyframe_ids.push_back(static_cast<int>(k));
    c.before.push_back(kf.T_cam_world);
    c.nodes.push_back({loop::Sim3(kf.T_cam_world), kf.retired || kf.id == map_.origin_keyframe});
  }
  // The query's neighbourhood moves rigidly (Sim3) with the verified loop transform.
  const KeyframeData& kq = map_.keyframe(c.query);
  const loop::Sim3 S_qw = c.S_query_loop * loop::Sim3(map_.keyframe(c.loop).T_cam_world);
  const loop::Sim3 S_wq_old = loop::Sim3(kq.T_cam_world).inverse();
  std::vector<int> connected = kq.best_covisible(-1);
  connected.push_back(c.query);
  for (int id : connected)
    if (!c.nodes[static_cast<std::size_t>(id)].fixed)
      c.nodes[static_cast<std::size_t>(id)].S_cw = loop::Sim3(map_.keyframe(id).T_cam_world) * S_wq_old * S_qw;

  std::set<std::pair<int, int>> have;
  auto add_edge = [&](int i, int j, const loop::Sim3& S_i, const loop::Sim3& S_j) {
    if (i == j || map_.keyframe(i).retired || map_.keyframe(j).retired) return;
    const std::pair<int, int> key(std::min(i, j), std::max(i, j));
    if (!have.insert(key).second) return;
    c.edges.push_back({i, j, S_i * S_j.inverse(), 1.0});
  };
  auto old_pose = [&](int id) { return loop::Sim3(c.before[static_cast<std::size_t>(id)]); };
  // New loop edges first (their values from the corrected poses): the query's neighbourhood to
  // the loop keyframe and its neighbours.
  std::vector<int> loop_side = map_.keyframe(c.loop).best_covisible(5);
  loop_side.push_back(c.loop);
  for (int i : connected)
    for (int j : loop_side) {
      if (std::find(connected.begin(), connected.end(), j) != connected.end()) continue;
      if (i != c.query && j != c.loop) continue;  // the query to every loop-side keyframe, every neighbour to the loop keyframe
      add_edge(i, j, c.nodes[static_cast<std::size_t>(i)].S_cw, c.nodes[static_cast<std::size_t>(j)].S_cw);
    }
  // The rest of the essential graph with the relative poses before the correction.
  for (const auto& [a, b] : loop_edges_) add_edge(a, b, old_pose(a), old_pose(b));
  for (std::size_t k = 0; k < n; ++k) {
    const KeyframeData& kf = map_.keyframes[k];
    if (kf.parent >= 0) add_edge(kf.id, kf.parent, old_pose(kf.id), old_pose(kf.parent));
    for (const auto& [weight, other] : kf.ordered_covisible) {
      if (weight < 100) break;  // ORB-SLAM2's essential graph: strong covisibility only
      if (other < kf.id) add_edge(kf.id, other, old_pose(kf.id), old_pose(other));
    }
  }
  // An origin without edges (no spanning tree down from it) cannot hold the gauge: then the loop
  // keyframe does, as in ORB-SLAM2.
  const int origin = map_.origin_keyframe;
  const bool origin_in_graph = std::any_of(c.edges.begin(), c.edges.end(),
                                           [origin](const loop::PoseGraphEdge& e) { return e.i == origin || e.j == origin; });
  if (!origin_in_graph) c.nodes[static_cast<std::size_t>(c.loop)].fixed = true;
}

std::string LoopCloser::summary() const {
  std::ostringstream line;
  line << "loop closing: " << index_.keyframes() << " keyframes indexed (" << index_.vocabulary().size()
       << " words, " << index_.memory_bytes() / 1024 << " KiB), " << stats_.queries << " queries (mean "
       << (stats_.queries ? stats_.query_ms_total / stats_.queries : 0.0) << " ms), " << stats_.detected
       << " consistent candidates, " << stats_.verified << " verified, " << stats_.closed << " loops closed, "
       << stats_.failed_solves << " solves not converged";
  return line.str();
}

void LoopCloser::solve_correction(LoopCorrection& c, const std::function<bool()>& stop) const {
  loop::PoseGraphOptions o;
  o.fix_scale = calibration_.rgbd;
  o.iterations = 20;
  o.max_seconds = options_.solve_seconds(options_.loop_pose_graph_seconds);
  o.threads = options_.threads;
  o.stop = stop;
  const auto t0 = std::chrono::steady_clock::now();
  c.result = loop::optimize_pose_graph(c.nodes, c.edges, o);
  c.solve_ms = ms_since(t0);
}

std::vector<int> LoopCloser::apply_correction(const LoopCorrection& c) {
  std::vector<int> moved;
  if (c.result.cancelled) {  // shutdown: not a failure of the graph
    log(kInfo, "loop keyframe " + std::to_string(c.query) + " <-> " + std::to_string(c.loop) +
                   ": pose graph cancelled (stop requested); trajectory left unchanged");
    return moved;
  }
  if (!c.result.converged) {
    ++stats_.failed_solves;
    log(kWarn, "loop keyframe " + std::to_string(c.query) + " <-> " + std::to_string(c.loop) +
                   ": pose graph did not converge (" + c.result.failure + "); trajectory left unchanged");
    return moved;
  }
  const std::size_t n = map_.keyframes.size();
  std::vector<loop::Sim3> S_new(n);
  std::vector<sdk::SE3> T_old(n);
  for (std::size_t k = 0; k < c.keyframe_ids.size(); ++k) {
    S_new[k] = c.nodes[k].S_cw;
    T_old[k] = c.before[k];
  }
  // Keyframes tracking created during the solve follow their spanning-tree parent (ids grow, so
  // the parent is already corrected).
  for (std::size_t k = c.keyframe_ids.size(); k < n; ++k) {
    const KeyframeData& kf = map_.keyframes[k];
    T_old[k] = kf.T_cam_world;
    const int parent = kf.parent >= 0 && kf.parent < static_cast<int>(k) ? kf.parent : static_cast<int>(k) - 1;
    const sdk::SE3 T_k_parent = kf.T_cam_world * map_.keyframe(parent).T_cam_world.inverse();
    S_new[k] = loop::Sim3(T_k_parent) * S_new[static_cast<std::size_t>(parent)];
  }
  // Points follow the keyframe that created them: x' = S_new^-1 (T_old x).
  for (MapPoint& p : map_.points) {
    if (p.bad) continue;  // (a retired map's points are all bad)
    const std::size_t r = static_cast<std::size_t>(std::clamp(p.first_keyframe, 0, static_cast<int>(n) - 1));
    p.position = S_new[r].inverse() * (T_old[r] * p.position);
    p.dirty = true;
  }
  for (std::size_t k = 0; k < n; ++k) {
    if (map_.keyframes[k].retired) continue;
    map_.keyframes[k].T_cam_world = S_new[k].to_se3();
    moved.push_back(static_cast<int>(k));
  }
  // Fuse the duplicates across the loop: the verified matches, then the loop side's points
  // projected into the query's (now corrected) neighbourhood.
  KeyframeData& kq = map_.keyframe(c.query);
  for (const auto& [feature, loop_point] : c.fused) {
    const int into = map_.resolve(loop_point);
    if (into == kNoPoint || map_.point(into).bad) continue;
    const int current = live_point(map_, kq, static_cast<std::size_t>(feature));
    if (current == into) continue;
    if (current != kNoPoint) {
      map_.replace(current, into);
    } else if (!map_.point(into).observations.count(c.query)) {
      map_.add_observation(into, c.query, feature);
    }
  }
  const std::vector<int> loop_points = neighbourhood_points(map_, c.loop, 10);
  std::vector<int> connected = kq.best_covisible(-1);
  connected.push_back(c.query);
  for (int id : connected)
    fuse_points(map_, calibration_, id, loop_points, 4.f, options_.chi2_mono, options_.chi2_depth);
  for (int id : connected) {
    for (std::size_t f = 0; f < map_.keyframe(id).map_points.size(); ++f) {
      const int pid = live_point(map_, map_.keyframe(id), f);
      if (pid == kNoPoint) continue;
      map_.update_descriptor(pid);
      map_.update_normal_and_depth(pid, calibration_);
    }
  }
  for (int id : connected) map_.update_connections(id);
  map_.update_connections(c.loop);
  loop_edges_.insert({std::min(c.query, c.loop), std::max(c.query, c.loop)});
  detector_.reset();
  last_loop_keyframe_ = c.query;
  ++stats_.closed;
  std::ostringstream line;
  line << "loop closed: keyframe " << c.query << " (frame " << kq.frame_index << ") <-> keyframe " << c.loop
       << " (frame " << map_.keyframe(c.loop).frame_index << "), " << c.matches << " matches, scale " << c.S_query_loop.s
       << ", pose graph cost " << c.result.initial_cost << " -> " << c.result.final_cost << " in " << c.solve_ms << " ms";
  log(kInfo, line.str());
  return moved;
}

std::vector<int> LoopCloser::relocalization_candidates(const std::vector<Descriptor>& descriptors,
                                                       int max_candidates) const {
  const loop::BowVector bow = index_.quantize(descriptors);
  std::vector<int> out;
  const auto retired = [this](int id) { return map_.keyframe(id).retired; };
  for (const loop::PlaceCandidate& c : index_.query(bow, retired, 0.8, 1, max_candidates)) out.push_back(c.keyframe);
  return out;
}

}  // namespace orbeez::orb
