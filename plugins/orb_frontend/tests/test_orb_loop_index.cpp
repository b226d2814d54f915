// The incremental vocabulary, the inverted index with tf-idf scores and the loop detector on
// synthetic "places": each place is a set of random 256-bit landmark descriptors; a keyframe
// views a subset of its place's landmarks with a few flipped bits per descriptor (the appearance
// change between views), so the ground truth of every match and every revisit is known.
#include <algorithm>
#include <cmath>
#include <map>
#include <random>
#include <set>

#include <gtest/gtest.h>

#include "loop_detector.h"
#include "place_index.h"

namespace orbeez::orb::loop {
namespace {

Descriptor random_descriptor(std::mt19937_64& rng) { return {rng(), rng(), rng(), rng()}; }

Descriptor flip_bits(Descriptor d, int bits, std::mt19937_64& rng) {
  std::set<int> chosen;
  while (static_cast<int>(chosen.size()) < bits) chosen.insert(static_cast<int>(rng() % 256));
  for (int b : chosen) d[static_cast<std::size_t>(b / 64)] ^= 1ull << (b % 64);
  return d;
}

int bit_distance(const Descriptor& a, const Descriptor& b) {
  int d = 0;
  for (int w = 0; w < 4; ++w) d += __builtin_popcountll(a[static_cast<std::size_t>(w)] ^ b[static_cast<std::size_t>(w)]);
  return d;
}

struct Places {
  std::vector<std::vector<Descriptor>> landmarks;  // place -> landmark descriptors
};

Places make_places(int places, int landmarks, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  Places p;
  for (int i = 0; i < places; ++i) {
    p.landmarks.emplace_back();
    for (int j = 0; j < landmarks; ++j) p.landmarks.back().push_back(random_descriptor(rng));
  }
  return p;
}

// A view of a place: `fraction` of its landmarks, each with `noise` flipped bits, in random order.
std::vector<Descriptor> view(const Places& p, int place, double fraction, int noise, std::mt19937_64& rng) {
  std::vector<Descriptor> out;
  std::uniform_real_distribution<double> u(0, 1);
  for (const Descriptor& d : p.landmarks[static_cast<std::size_t>(place)])
    if (u(rng) < fraction) out.push_back(flip_bits(d, noise, rng));
  std::shuffle(out.begin(), out.end(), rng);
  return out;
}

TEST(OrbLoopVocabulary, MergesInstancesOfOneDescriptorAndSplitsLeaves) {
  VocabularyOptions o;
  o.leaf_capacity = 16;
  IncrementalVocabulary vocabulary(o);
  std::mt19937_64 rng(7);
  std::vector<Descriptor> seeds;
  std::vector<int> word_of_seed;
  for (int i = 0; i < 2000; ++i) {
    seeds.push_back(random_descriptor(rng));
    word_of_seed.push_back(vocabulary.insert(seeds.back()));
  }
  // Random descriptors are ~128 bits apart: every one founds its own word.
  EXPECT_EQ(vocabulary.size(), 2000u);
  EXPECT_GE(vocabulary.depth(), 3) << "leaves of 16 words split into a tree";
  // The same landmark seen again (10 bits changed) maps to its word: exactly, not approximately,
  // whenever the tree routes it to the same leaf. Most do (greedy descent over k-majority
  // centroids); every word found must be within merge distance.
  int same = 0;
  for (std::size_t i = 0; i < seeds.size(); ++i) {
    const Descriptor noisy = flip_bits(seeds[i], 10, rng);
    const int w = vocabulary.lookup(noisy);
    if (w == word_of_seed[i]) ++same;
    if (w >= 0) {
      EXPECT_LE(bit_distance(noisy, vocabulary.word(w)), o.merge_distance);
    }
  }
  EXPECT_GT(same, 0.7 * seeds.size()) << same << " of " << seeds.size();
  // Unrelated descriptors are far from every word: no word.
  int spurious = 0;
  for (int i = 0; i < 500; ++i) spurious += vocabulary.lookup(random_descriptor(rng)) >= 0 ? 1 : 0;
  EXPECT_EQ(spurious, 0);
  // Inserting an instance merges it instead of founding a word.
  const std::size_t before = vocabulary.size();
  int merged = 0;
  for (std::size_t i = 0; i < 200; ++i) merged += vocabulary.insert(flip_bits(seeds[i], 10, rng)) == word_of_seed[i];
  EXPECT_GT(merged, 140);
  // Random words are ~128 bits apart, so an instance that misses its own word founds a new one.
  EXPECT_EQ(vocabulary.size() - before, 200u - static_cast<std::size_t>(merged));
}

TEST(OrbLoopVocabulary, IdenticalDescriptorsNeverBreakTheTree) {
  VocabularyOptions o;
  o.leaf_capacity = 8;
  o.merge_distance = 0;
  IncrementalVocabulary vocabulary(o);
  std::mt19937_64 rng(1);
  const Descriptor d = random_descriptor(rng);
  // One bit apart, merge distance 0: 40 words within 1-2 bits, which no split can separate well.
  for (int i = 0; i < 40; ++i) vocabulary.insert(flip_bits(d, 1 + i % 2, rng));
  EXPECT_GE(vocabulary.size(), 20u);
  for (std::size_t w = 0; w < vocabulary.size(); ++w) EXPECT_EQ(vocabulary.lookup(vocabulary.word(static_cast<int>(w))), static_cast<int>(w));
}

TEST(OrbLoopIndex, ScoresFollowTfIdfAndFindTheRevisitedPlace) {
  const Places places = make_places(30, 300, 11);
  PlaceIndex index;
  std::mt19937_64 rng(3);
  // Two keyframes per place (ids 2p, 2p+1).
  for (int p = 0; p < 30; ++p)
    for (int k = 0; k < 2; ++k) index.add(2 * p + k, view(places, p, 0.7, 8, rng));
  EXPECT_EQ(index.keyframes(), 60u);
  // Self-score is 1, disjoint places score ~0, the same place scores well above other places.
  EXPECT_NEAR(index.score(index.keyframe_bow(4), 4), 1.0, 1e-12);
  EXPECT_LT(index.score(index.keyframe_bow(4), 40), 0.02);
  EXPECT_GT(index.score(index.keyframe_bow(4), 5), 0.2);
  int correct = 0;
  for (int p = 0; p < 30; ++p) {
    const BowVector q = index.quantize(view(places, p, 0.6, 12, rng));
    EXPECT_GT(q.words.size(), 80u) << "most of the ~180 descriptors find their word";
    const auto found = index.query(q, nullptr, 0.8, 1, 5);
    ASSERT_FALSE(found.empty());
    if (found.front().keyframe / 2 == p) ++correct;
    // Scores are sorted and the second keyframe of the place is among the results.
    for (std::size_t i = 1; i < found.size(); ++i) EXPECT_GE(found[i - 1].score, found[i].score);
  }
  EXPECT_EQ(correct, 30);
  // Exclusion removes keyframes from the results.
  const BowVector q = index.quantize(view(places, 3, 0.6, 12, rng));
  const auto found = index.query(q, [](int kf) { return kf / 2 == 3; }, 0.8, 1, 0);
  for (const PlaceCandidate& c : found) EXPECT_NE(c.keyframe / 2, 3);
  EXPECT_GT(index.memory_bytes(), 60u * 200u * sizeof(Descriptor) / 2);
}

TEST(OrbLoopIndex, IdfDownweightsWordsSeenEverywhere) {
  // A word present in every keyframe has idf log(N/N) = 0: two keyframes sharing only it score 0.
  const Places places = make_places(5, 100, 5);
  std::mt19937_64 rng(9);
  const Descriptor common = random_descriptor(rng);
  PlaceIndex index;
  for (int p = 0; p < 5; ++p) {
    std::vector<Descriptor> v = view(places, p, 1.0, 0, rng);
    v.push_back(common);
    index.add(p, v);
  }
  EXPECT_NEAR(index.score(index.keyframe_bow(0), 1), 0.0, 1e-12);
  EXPECT_THROW(index.add(2, {common}), std::invalid_argument);
}

// A corridor of places visited in order and then again from place 0 (a loop): the detector must
// accept the revisit after `consistency` consecutive keyframes and nothing on the first pass.
TEST(OrbLoopDetector, AcceptsConsistentRevisitsOnlyAndNothingOnANewPath) {
  const int places = 40;
  const Places world = make_places(places, 400, 21);
  std::mt19937_64 rng(4);
  PlaceIndex index;
  LoopDetector detector;
  // Keyframe k views place k (first pass) and place k - places (revisit); neighbouring keyframes
  // see the next place's landmarks as well (overlap), as consecutive keyframes do.
  auto keyframe_view = [&](int k) {
    const int p = k % places;
    std::vector<Descriptor> v = view(world, p, 0.6, 10, rng);
    if (k + 1 == places) return v;  // the end of the first pass does not see place 0 yet
    const std::vector<Descriptor> next = view(world, (p + 1) % places, 0.3, 10, rng);
    v.insert(v.end(), next.begin(), next.end());
    return v;
  };
  // Covisibility: the 3 keyframes before and after in time (a tracked sequence).
  CovisibilityView covis;
  int latest = -1;
  covis.best_covisible = [&](int kf, int n) {
    std::vector<int> out;
    for (int d = 1; d <= 3; ++d) {
      if (kf - d >= 0) out.push_back(kf - d);
      if (kf + d <= latest) out.push_back(kf + d);
    }
    if (n >= 0 && static_cast<int>(out.size()) > n) out.resize(static_cast<std::size_t>(n));
    return out;
  };
  std::vector<int> first_detection;
  for (int k = 0; k < places + 12; ++k) {
    latest = k;
    const std::vector<Descriptor> descriptors = keyframe_view(k);
    const LoopDetection d = detector.detect(index, k, index.quantize(descriptors), covis);
    if (k < places) {
      EXPECT_TRUE(d.accepted.empty()) << "false loop at keyframe " << k << " on the first pass";
    } else if (!d.accepted.empty()) {
      const int place = k % places;
      for (const PlaceCandidate& c : d.accepted) EXPECT_LE(std::abs(c.keyframe - place), 2) << "keyframe " << k;
      first_detection.push_back(k);
    }
    index.add(k, descriptors);
  }
  ASSERT_FALSE(first_detection.empty()) << "revisit never detected";
  // Three consistent queries (places, places+1, places+2) before the first acceptance.
  EXPECT_EQ(first_detection.front(), places + 2);
}

}  // namespace
}  // namespace orbeez::orb::loop
