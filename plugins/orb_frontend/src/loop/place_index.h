// Place recognition without a pre-trained vocabulary (issue: "pre-training-free" loop closing):
// an incremental binary bag of words learned from the run's own keyframes, in the spirit of
// iBoW-LCD / OBIndex2, with an inverted index and tf-idf scores (the DBoW2 L1 score ORB-SLAM
// uses).
//
// Vocabulary: visual words are 256-bit ORB descriptors held in a tree that grows with the data.
// A descriptor descends by the nearest child centroids (a small beam of them) to the leaves; the
// nearest word found within `merge_distance` bits absorbs it ("merged": the descriptor becomes an instance of that
// word), otherwise it founds a new word there. A leaf holding more than `leaf_capacity` words is
// split by k-majority clustering (binary k-means whose centroids are bitwise majorities) into
// `branching` children. Several trees index the same words, each split from differently chosen
// seeds (OBIndex2 uses randomized trees the same way): a descriptor routed away from its word in
// one tree usually reaches it in another. Word ids are stable for the life of the index; a word's representative
// is the descriptor that founded it (no per-bit accumulators: 32 bytes a word).
//
// Index: per word the keyframes containing it (ascending ids), per keyframe its term counts.
// Scores use the idf of the moment, idf(w) = log(N / N_w) with N keyframes indexed and N_w of
// them containing w, so a word's weight follows the run as the vocabulary grows.
//
// Thread safety: none inside. The front end holds its map mutex around every call (adds and loop
// queries on the mapping thread, relocalization queries on the tracking thread).
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <utility>
#include <vector>

#include "orb_features.h"

namespace orbeez::orb::loop {

struct VocabularyOptions {
  int branching = 8;        // children per split leaf (<= 16)
  int leaf_capacity = 64;   // words a leaf holds before it is split
  int merge_distance = 50;  // bits: a descriptor this close to a word is an instance of it (TH_LOW)
  int kmajority_iterations = 4;
  int beam = 2;             // nodes kept per level and tree when searching (1 = greedy, <= 8)
  int trees = 3;            // trees over the same words, seeded differently
};

// Term frequencies of one image: (word id, count), ascending word id; `total` descriptors were
// quantized (including those that matched no word on a lookup-only quantization).
struct BowVector {
  std::vector<std::pair<int, int>> words;
  int total = 0;
};

// A node of the vocabulary trees (internal to IncrementalVocabulary).
struct VocabularyNode {
  std::vector<Descriptor> centroids;  // one per child (internal nodes)
  std::vector<int> children;          // node ids (internal nodes)
  std::vector<int> words;             // word ids (leaves)
  std::vector<Descriptor> word_descriptors;  // their descriptors, inline: a leaf scan reads one
                                             // contiguous block instead of missing the cache per word
  int capacity = 0;                   // a leaf that could not be split gets a larger one
  int tree = 0;
  bool leaf() const { return children.empty(); }
};

class IncrementalVocabulary {
 public:
  explicit IncrementalVocabulary(const VocabularyOptions& options = {});

  // Word of `d`, founding a new word when no word within merge_distance is found.
  int insert(const Descriptor& d);
  // Word of `d` without changing the vocabulary; -1 when no word is within merge_distance.
  int lookup(const Descriptor& d) const;

  std::size_t size() const { return words_.size(); }
  const Descriptor& word(int id) const { return words_[static_cast<std::size_t>(id)]; }
  std::size_t memory_bytes() const;
  int depth() const;  // levels of the deepest tree (1 = a single leaf)
  std::size_t largest_leaf() const;  // words in the fullest leaf
  std::size_t leaves() const;

 private:
  using Node = VocabularyNode;
  int descend(const Descriptor& d, int root) const;  // leaf node id (greedy)
  int search(const Descriptor& d, int& best) const;  // nearest word found by the beam, -1 if none
  int nearest_in_leaf(const Node& leaf, const Descriptor& d, int& distance) const;
  void split(int node_id);

  VocabularyOptions options_;
  std::vector<Descriptor> words_;
  std::vector<Node> nodes_;  // all trees' nodes
  std::vector<int> roots_;
};

struct PlaceCandidate {
  int keyframe = -1;
  double score = 0;      // tf-idf L1 score in [0, 1] (1 = identical word histograms)
  int common_words = 0;  // distinct words shared with the query
};

class PlaceIndex {
 public:
  explicit PlaceIndex(const VocabularyOptions& options = {});

  // Quantizes a keyframe's descriptors (growing the vocabulary) and indexes it. Keyframe ids
  // must be new; they need not be contiguous. Returns the word of each descriptor.
  std::vector<int> add(int keyframe_id, const std::vector<Descriptor>& descriptors);
  // Quantization without changing anything (queries: a frame to relocalize, a keyframe before
  // it is added).
  BowVector quantize(const std::vector<Descriptor>& descriptors) const;

  // Keyframes sharing words with `query`, except those `exclude` rejects: those sharing at least
  // `min_common_ratio` of the best one's common words (ORB-SLAM: 0.8) and at least
  // `min_common_words`, scored, best first, at most `max_results` (<= 0: all).
  std::vector<PlaceCandidate> query(const BowVector& query, const std::function<bool(int)>& exclude,
                                    double min_common_ratio = 0.8, int min_common_words = 1,
                                    int max_results = 0) const;

  // tf-idf L1 score between two histograms with the current idf: s = 1 - |a/|a| - b/|b||_1 / 2,
  // i.e. the sum over shared words of min(a_w, b_w) of the L1-normalized weight vectors.
  double score(const BowVector& a, const BowVector& b) const;
  // Score between the query and an indexed keyframe (0 when the keyframe is not indexed).
  double score(const BowVector& a, int keyframe_id) const;

  bool contains(int keyframe_id) const;
  const BowVector& keyframe_bow(int keyframe_id) const;  // requires contains()
  std::size_t keyframes() const { return indexed_; }
  const IncrementalVocabulary& vocabulary() const { return vocabulary_; }
  // Vocabulary, inverted lists and per-keyframe histograms.
  std::size_t memory_bytes() const;

 private:
  double idf(int word) const;
  double l1_norm(const BowVector& v) const;

  IncrementalVocabulary vocabulary_;
  std::vector<std::vector<int>> inverted_;  // word -> keyframe ids (ascending insertion)
  std::vector<BowVector> bows_;             // keyframe id -> histogram
  std::vector<char> present_;               // keyframe id -> indexed
  std::size_t indexed_ = 0;
};

}  // namespace orbeez::orb::loop
