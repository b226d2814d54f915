#include "loop_detector.h"

#include <algorithm>
#include <map>

namespace orbeez::orb::loop {

LoopDetection LoopDetector::detect(const PlaceIndex& index, int query, const BowVector& bow,
                                   const CovisibilityView& view) {
  LoopDetection out;
  if (static_cast<int>(index.keyframes()) < options_.min_keyframes) {
    consistent_.clear();
    return out;
  }
  // The neighbourhood's own scores set the bar (scores vary a lot with the scene's texture, so an
  // absolute threshold would not transfer between sequences).
  const std::vector<int> connected = view.best_covisible(query, -1);
  const std::set<int> excluded(connected.begin(), connected.end());
  double best_neighbour = 0, weakest_neighbour = 1;
  bool any = false;
  for (int n : connected) {
    if (!index.contains(n)) continue;
    const double s = index.score(bow, n);
    best_neighbour = std::max(best_neighbour, s);
    weakest_neighbour = std::min(weakest_neighbour, s);
    any = true;
  }
  if (!any) {  // no neighbourhood to compare with: nothing can be judged
    consistent_.clear();
    return out;
  }
  out.reference_score = best_neighbour;
  const double min_score = std::max(weakest_neighbour, options_.min_score_ratio * best_neighbour);

  const auto rejected = [&](int kf) {
    return kf == query || excluded.count(kf) > 0 || (view.excluded && view.excluded(kf));
  };
  const std::vector<PlaceCandidate> found =
      index.query(bow, rejected, options_.min_common_ratio, options_.min_common_words);
  std::map<int, double> candidate_score;
  for (const PlaceCandidate& c : found)
    if (c.score >= min_score) candidate_score[c.keyframe] = c.score;
  out.raw_candidates = static_cast<int>(candidate_score.size());

  // Group score: each candidate with its covisible keyframes that are candidates too; the group's
  // representative is its best-scoring member.
  struct Scored {
    PlaceCandidate best;
    double accumulated = 0;
    std::set<int> members;
  };
  std::vector<Scored> groups;
  double best_accumulated = 0;
  for (const auto& [kf, score] : candidate_score) {
    Scored g;
    g.best = {kf, score, 0};
    g.accumulated = score;
    g.members.insert(kf);
    for (int n : view.best_covisible(kf, options_.group_size)) {
      g.members.insert(n);
      auto it = candidate_score.find(n);
      if (it == candidate_score.end()) continue;
      g.accumulated += it->second;
      if (it->second > g.best.score) g.best = {n, it->second, 0};
    }
    best_accumulated = std::max(best_accumulated, g.accumulated);
    groups.push_back(std::move(g));
  }

  // Consistency with the groups of the previous queries: a group sharing a keyframe with a previous
  // consistent group continues its count.
  std::vector<Group> next;
  std::set<int> accepted_ids;
  for (const Scored& g : groups) {
    if (g.accumulated < options_.group_score_ratio * best_accumulated) continue;
    int count = 0;
    for (const Group& previous : consistent_) {
      const bool shares = std::any_of(g.members.begin(), g.members.end(),
                                      [&](int kf) { return previous.members.count(kf) > 0; });
      if (shares) count = std::max(count, previous.count + 1);
    }
    next.push_back({g.members, count});
    if (count + 1 >= options_.consistency && accepted_ids.insert(g.best.keyframe).second) out.accepted.push_back(g.best);
  }
  consistent_ = std::move(next);
  std::sort(out.accepted.begin(), out.accepted.end(),
            [](const PlaceCandidate& a, const PlaceCandidate& b) { return a.score > b.score; });
  return out;
}

}  // namespace orbeez::orb::loop
