// Descriptor distance and the matching helpers shared by initialization and tracking.
#include <algorithm>
#include <climits>
#include <cmath>

#include "orb_features.h"

namespace orbeez::orb {
namespace {

// Inlined into the dispatched clones below, so each gets the clone's popcount instruction.
inline int hamming_inline(const Descriptor& a, const Descriptor& b) {
  return __builtin_popcountll(a[0] ^ b[0]) + __builtin_popcountll(a[1] ^ b[1]) +
         __builtin_popcountll(a[2] ^ b[2]) + __builtin_popcountll(a[3] ^ b[3]);
}

constexpr int kRotationBins = 30;  // 12 degrees per bin

}  // namespace

// Without the popcnt target GCC calls a libgcc bit-twiddling routine; dispatch picks POPCNT.
__attribute__((target_clones("popcnt", "default"))) int hamming(const Descriptor& a, const Descriptor& b) {
  return hamming_inline(a, b);
}

std::vector<DescriptorMatch> filter_by_rotation(const std::vector<DescriptorMatch>& matches,
                                                const std::vector<Keypoint>& query,
                                                const std::vector<Keypoint>& train) {
  // Rotation between the two images is one angle for a rigid motion, so correct matches pile up
  // in one bin of the angle difference (and its neighbours, for noise at a bin edge); ORB-SLAM2
  // keeps the three fullest bins, the second and third only when they hold >= 10% of the first.
  std::vector<int> bin_of(matches.size(), -1);
  int counts[kRotationBins] = {0};
  for (std::size_t m = 0; m < matches.size(); ++m) {
    const int q = matches[m].query, t = matches[m].train;
    if (q < 0 || t < 0 || static_cast<std::size_t>(q) >= query.size() ||
        static_cast<std::size_t>(t) >= train.size())
      continue;  // a malformed match is dropped, not dereferenced
    float rot = query[static_cast<std::size_t>(q)].angle_deg - train[static_cast<std::size_t>(t)].angle_deg;
    rot = std::fmod(rot, 360.0f);
    if (rot < 0) rot += 360.0f;
    if (!std::isfinite(rot)) continue;
    const int bin = std::min(kRotationBins - 1, static_cast<int>(rot * (kRotationBins / 360.0f)));
    bin_of[m] = bin;
    ++counts[bin];
  }
  int max1 = 0, max2 = 0, max3 = 0, ind1 = -1, ind2 = -1, ind3 = -1;
  for (int i = 0; i < kRotationBins; ++i) {
    const int s = counts[i];
    if (s > max1) {
      max3 = max2, ind3 = ind2;
      max2 = max1, ind2 = ind1;
      max1 = s, ind1 = i;
    } else if (s > max2) {
      max3 = max2, ind3 = ind2;
      max2 = s, ind2 = i;
    } else if (s > max3) {
      max3 = s, ind3 = i;
    }
  }
  if (max2 < 0.1f * static_cast<float>(max1)) {
    ind2 = ind3 = -1;
  } else if (max3 < 0.1f * static_cast<float>(max1)) {
    ind3 = -1;
  }
  std::vector<DescriptorMatch> kept;
  kept.reserve(matches.size());
  for (std::size_t m = 0; m < matches.size(); ++m) {
    const int bin = bin_of[m];
    if (bin >= 0 && (bin == ind1 || bin == ind2 || bin == ind3)) kept.push_back(matches[m]);
  }
  return kept;
}

__attribute__((target_clones("popcnt", "default"))) std::vector<DescriptorMatch> match_in_window(
    const FeatureSet& query, const FeatureSet& train, float radius, int max_distance, float ratio,
    bool check_rotation, int max_level) {
  std::vector<DescriptorMatch> matches;
  if (query.descriptors.size() != query.keypoints.size() ||
      train.descriptors.size() != train.keypoints.size())
    return matches;  // a set without its descriptors cannot be matched
  std::vector<int> train_of_query(query.size(), -1), query_of_train(train.size(), -1);
  std::vector<int> matched_distance(train.size(), INT_MAX), distance_of_query(query.size(), INT_MAX);
  for (std::size_t i1 = 0; i1 < query.size(); ++i1) {
    const Keypoint& kp = query.keypoints[i1];
    if (kp.level > max_level) continue;
    const std::vector<int> candidates =
        train.features_in_area(kp.undistorted.x(), kp.undistorted.y(), radius, -1, std::max(0, max_level));
    int best = INT_MAX, second = INT_MAX, best_index = -1;
    for (int i2 : candidates) {
      const int d = hamming_inline(query.descriptors[i1], train.descriptors[static_cast<std::size_t>(i2)]);
      // A train keypoint already matched at least as well keeps its match.
      if (matched_distance[static_cast<std::size_t>(i2)] <= d) continue;
      if (d < best) {
        second = best;
        best = d;
        best_index = i2;
      } else if (d < second) {
        second = d;
      }
    }
    if (best_index < 0 || best > max_distance) continue;
    if (!(static_cast<float>(best) < ratio * static_cast<float>(second))) continue;
    const std::size_t i2 = static_cast<std::size_t>(best_index);
    // One-to-one: a better match to the same train keypoint replaces the earlier one.
    if (query_of_train[i2] >= 0) train_of_query[static_cast<std::size_t>(query_of_train[i2])] = -1;
    train_of_query[i1] = best_index;
    distance_of_query[i1] = best;
    query_of_train[i2] = static_cast<int>(i1);
    matched_distance[i2] = best;
  }
  for (std::size_t i1 = 0; i1 < query.size(); ++i1)
    if (train_of_query[i1] >= 0)
      matches.push_back({static_cast<int>(i1), train_of_query[i1], distance_of_query[i1]});
  if (check_rotation) matches = filter_by_rotation(matches, query.keypoints, train.keypoints);
  return matches;
}

}  // namespace orbeez::orb
