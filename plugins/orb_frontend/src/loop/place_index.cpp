#include "place_index.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace orbeez::orb::loop {
namespace {

inline int distance(const Descriptor& a, const Descriptor& b) {
  return __builtin_popcountll(a[0] ^ b[0]) + __builtin_popcountll(a[1] ^ b[1]) +
         __builtin_popcountll(a[2] ^ b[2]) + __builtin_popcountll(a[3] ^ b[3]);
}

// Nearest descriptor of `candidates[ids[k]]` to `d` (the vocabulary's hot loop: every descriptor of
// every keyframe scans one leaf). Runtime-dispatched to the popcnt instruction where the CPU has it,
// as hamming() in orb_matching.cpp.
__attribute__((target_clones("popcnt", "default"))) int scan_nearest(const Descriptor* candidates, const int* ids,
                                                                   std::size_t count, const Descriptor& d,
                                                                   int& best) {
  best = std::numeric_limits<int>::max();
  int best_k = -1;
  for (std::size_t k = 0; k < count; ++k) {
    const Descriptor& c = candidates[ids ? ids[k] : static_cast<int>(k)];
    const int dist = distance(d, c);
    if (dist < best) {
      best = dist;
      best_k = static_cast<int>(k);
    }
  }
  return best_k;
}

// Bitwise majority of a set of descriptors (ties -> 0): the binary centroid of k-majority.
Descriptor majority(const std::vector<const Descriptor*>& members) {
  std::array<int, 256> ones{};
  for (const Descriptor* d : members)
    for (int w = 0; w < 4; ++w) {
      std::uint64_t bits = (*d)[static_cast<std::size_t>(w)];
      while (bits) {
        const int b = __builtin_ctzll(bits);
        ++ones[static_cast<std::size_t>(w * 64 + b)];
        bits &= bits - 1;
      }
    }
  Descriptor out{};
  const int half = static_cast<int>(members.size());
  for (int i = 0; i < 256; ++i)
    if (2 * ones[static_cast<std::size_t>(i)] > half) out[static_cast<std::size_t>(i / 64)] |= 1ull << (i % 64);
  return out;
}


// Greedy descent (nearest centroid at each level) from `root` to a leaf.
__attribute__((target_clones("popcnt", "default"))) int greedy_leaf(const std::vector<VocabularyNode>& nodes, int root,
                                                                  const Descriptor& d) {
  int node = root;
  while (!nodes[static_cast<std::size_t>(node)].leaf()) {
    const VocabularyNode& n = nodes[static_cast<std::size_t>(node)];
    int best = std::numeric_limits<int>::max(), best_c = 0;
    for (std::size_t c = 0; c < n.centroids.size(); ++c) {
      const int dist = distance(d, n.centroids[c]);
      if (dist < best) {
        best = dist;
        best_c = static_cast<int>(c);
      }
    }
    node = n.children[static_cast<std::size_t>(best_c)];
  }
  return node;
}

// Beam descent in every tree: the `beam` nodes whose centroids are nearest at each level, so a
// descriptor near a cluster boundary still reaches the leaf holding its word (greedy descent in
// one tree loses about half of the 10-bit-noise instances of random descriptors; see the tests);
// then the nearest word of the leaves reached. No allocation: the frontier lives on the stack.
__attribute__((target_clones("popcnt", "default"))) int beam_search(const std::vector<VocabularyNode>& nodes,
                                                                  const std::vector<int>& roots,
                                                                  const std::vector<Descriptor>& words,
                                                                  const Descriptor& d, std::size_t beam, int& best) {
  constexpr std::size_t kMax = 8 * 16;  // beam <= 8, branching <= 16
  std::pair<int, int> frontier[8], next[kMax];  // (centroid distance, node)
  best = std::numeric_limits<int>::max();
  int best_word = -1;
  for (int root : roots) {
    std::size_t size = 1;
    frontier[0] = {0, root};
    for (bool internal = true; internal;) {
      internal = false;
      std::size_t count = 0;
      for (std::size_t f = 0; f < size; ++f) {
        const VocabularyNode& n = nodes[static_cast<std::size_t>(frontier[f].second)];
        if (n.leaf()) {
          next[count++] = frontier[f];
          continue;
        }
        internal = true;
        for (std::size_t c = 0; c < n.children.size(); ++c) next[count++] = {distance(d, n.centroids[c]), n.children[c]};
      }
      size = std::min(count, beam);
      std::partial_sort(next, next + size, next + count);
      std::copy(next, next + size, frontier);
    }
    for (std::size_t f = 0; f < size; ++f) {
      const VocabularyNode& leaf = nodes[static_cast<std::size_t>(frontier[f].second)];
      for (std::size_t k = 0; k < leaf.words.size(); ++k) {
        const int dist = distance(d, leaf.word_descriptors[k]);
        if (dist < best) {
          best = dist;
          best_word = leaf.words[k];
        }
      }
    }
  }
  return best_word;
}

}  // namespace

IncrementalVocabulary::IncrementalVocabulary(const VocabularyOptions& options) : options_(options) {
  if (options_.branching < 2 || options_.leaf_capacity < options_.branching || options_.merge_distance < 0 || options_.beam < 1 || options_.beam > 8 || options_.branching > 16 || options_.trees < 1 ||
      options_.merge_distance > 256 || options_.kmajority_iterations < 1)
    throw std::invalid_argument("loop vocabulary: branching >= 2, leaf_capacity >= branching, merge_distance in [0, 256]");
  for (int t = 0; t < options_.trees; ++t) {
    roots_.push_back(static_cast<int>(nodes_.size()));
    nodes_.emplace_back();
    nodes_.back().capacity = options_.leaf_capacity;
  }
}

int IncrementalVocabulary::descend(const Descriptor& d, int root) const { return greedy_leaf(nodes_, root, d); }

int IncrementalVocabulary::nearest_in_leaf(const Node& leaf, const Descriptor& d, int& best) const {
  const int k = scan_nearest(leaf.word_descriptors.data(), nullptr, leaf.words.size(), d, best);
  return k < 0 ? -1 : leaf.words[static_cast<std::size_t>(k)];
}

int IncrementalVocabulary::search(const Descriptor& d, int& best) const {
  return beam_search(nodes_, roots_, words_, d, static_cast<std::size_t>(options_.beam), best);
}

int IncrementalVocabulary::lookup(const Descriptor& d) const {
  int dist = 0;
  const int w = search(d, dist);
  return w >= 0 && dist <= options_.merge_distance ? w : -1;
}

int IncrementalVocabulary::insert(const Descriptor& d) {
  int dist = 0;
  const int w = search(d, dist);
  if (w >= 0 && dist <= options_.merge_distance) return w;
  // A new word goes to the greedy leaf (nearest centroid at each level) of every tree.
  const int id = static_cast<int>(words_.size());
  words_.push_back(d);
  for (std::size_t t = 0; t < roots_.size(); ++t) {
    const int leaf_id = descend(d, roots_[t]);
    Node& leaf = nodes_[static_cast<std::size_t>(leaf_id)];
    leaf.words.push_back(id);
    leaf.word_descriptors.push_back(d);
    leaf.tree = static_cast<int>(t);
    if (static_cast<int>(leaf.words.size()) > leaf.capacity) split(leaf_id);
  }
  return id;
}

void IncrementalVocabulary::split(int node_id) {
  const std::vector<int> words = nodes_[static_cast<std::size_t>(node_id)].words;
  const std::size_t k = static_cast<std::size_t>(options_.branching);
  // Seeds: k distinct words picked by a hash of (tree, node), so the trees partition the space
  // differently and their misses are independent (OBIndex2's randomized trees). Farthest-point
  // seeding was tried first: on real ORB descriptors it picks outliers as seeds, one cluster keeps
  // most words and the trees degenerate into chains (depth 21 after 500 7-Scenes keyframes).
  const int tree = nodes_[static_cast<std::size_t>(node_id)].tree;
  std::uint64_t h = (static_cast<std::uint64_t>(node_id) + 1) * 0x9E3779B97F4A7C15ull ^ (static_cast<std::uint64_t>(tree) << 40);
  std::vector<Descriptor> centroids;
  for (std::size_t attempt = 0; attempt < 4 * k && centroids.size() < k; ++attempt) {
    h ^= h >> 29;
    h *= 0xBF58476D1CE4E5B9ull;
    h ^= h >> 32;
    const Descriptor& candidate = words_[static_cast<std::size_t>(words[static_cast<std::size_t>(h % words.size())])];
    if (std::none_of(centroids.begin(), centroids.end(), [&](const Descriptor& c) { return c == candidate; }))
      centroids.push_back(candidate);
  }
  std::vector<int> assignment(words.size(), 0);
  for (int it = 0; it < options_.kmajority_iterations; ++it) {
    for (std::size_t i = 0; i < words.size(); ++i) {
      int best = 0;
      assignment[i] = scan_nearest(centroids.data(), nullptr, centroids.size(), words_[static_cast<std::size_t>(words[i])], best);
    }
    if (it + 1 == options_.kmajority_iterations) break;
    for (std::size_t c = 0; c < centroids.size(); ++c) {
      std::vector<const Descriptor*> members;
      for (std::size_t i = 0; i < words.size(); ++i)
        if (assignment[i] == static_cast<int>(c)) members.push_back(&words_[static_cast<std::size_t>(words[i])]);
      if (!members.empty()) centroids[c] = majority(members);
    }
  }
  std::vector<std::vector<int>> groups(centroids.size());
  for (std::size_t i = 0; i < words.size(); ++i) groups[static_cast<std::size_t>(assignment[i])].push_back(words[i]);
  std::size_t non_empty = 0;
  for (const auto& g : groups) non_empty += g.empty() ? 0 : 1;
  if (non_empty < 2) {  // near-identical words: no split helps; let the leaf grow instead
    nodes_[static_cast<std::size_t>(node_id)].capacity *= 2;
    return;
  }
  std::vector<Descriptor> kept_centroids;
  std::vector<int> children;
  for (std::size_t c = 0; c < groups.size(); ++c) {
    if (groups[c].empty()) continue;
    Node child;
    child.tree = tree;
    child.words = std::move(groups[c]);
    for (int w : child.words) child.word_descriptors.push_back(words_[static_cast<std::size_t>(w)]);
    child.capacity = options_.leaf_capacity;
    kept_centroids.push_back(centroids[c]);
    children.push_back(static_cast<int>(nodes_.size()));
    nodes_.push_back(std::move(child));  // invalidates references into nodes_
  }
  Node& node = nodes_[static_cast<std::size_t>(node_id)];
  node.words.clear();
  node.words.shrink_to_fit();
  node.word_descriptors.clear();
  node.word_descriptors.shrink_to_fit();
  node.centroids = std::move(kept_centroids);
  node.children = std::move(children);
  // A child that is still over capacity (one dominant cluster) splits on its next insertion.
}

std::size_t IncrementalVocabulary::memory_bytes() const {
  std::size_t bytes = words_.capacity() * sizeof(Descriptor) + nodes_.capacity() * sizeof(Node) +
                      roots_.capacity() * sizeof(int);
  for (const Node& n : nodes_)
    bytes += (n.centroids.capacity() + n.word_descriptors.capacity()) * sizeof(Descriptor) +
             (n.children.capacity() + n.words.capacity()) * sizeof(int);
  return bytes;
}

std::size_t IncrementalVocabulary::largest_leaf() const {
  std::size_t m = 0;
  for (const Node& n : nodes_) m = std::max(m, n.words.size());
  return m;
}

std::size_t IncrementalVocabulary::leaves() const {
  return static_cast<std::size_t>(std::count_if(nodes_.begin(), nodes_.end(), [](const Node& n) { return n.leaf(); }));
}

int IncrementalVocabulary::depth() const {
  std::vector<int> level(nodes_.size(), 1);
  int deepest = 1;
  for (std::size_t i = 0; i < nodes_.size(); ++i)  // children always come after their parent (per tree)
    for (int c : nodes_[i].children) {
      level[static_cast<std::size_t>(c)] = level[i] + 1;
      deepest = std::max(deepest, level[static_cast<std::size_t>(c)]);
    }
  return deepest;
}

// ---------------------------------------------------------------- index

PlaceIndex::PlaceIndex(const VocabularyOptions& options) : vocabulary_(options) {}

std::vector<int> PlaceIndex::add(int keyframe_id, const std::vector<Descriptor>& descriptors) {
  if (keyframe_id < 0) throw std::invalid_argument("PlaceIndex::add: negative keyframe id");
  if (contains(keyframe_id)) throw std::invalid_argument("PlaceIndex::add: keyframe indexed twice");
  std::vector<int> words;
  words.reserve(descriptors.size());
  for (const Descriptor& d : descriptors) words.push_back(vocabulary_.insert(d));
  if (inverted_.size() < vocabulary_.size()) inverted_.resize(vocabulary_.size());
  std::vector<int> sorted = words;
  std::sort(sorted.begin(), sorted.end());
  BowVector bow;
  bow.total = static_cast<int>(descriptors.size());
  for (std::size_t i = 0; i < sorted.size();) {
    std::size_t j = i;
    while (j < sorted.size() && sorted[j] == sorted[i]) ++j;
    bow.words.emplace_back(sorted[i], static_cast<int>(j - i));
    inverted_[static_cast<std::size_t>(sorted[i])].push_back(keyframe_id);
    i = j;
  }
  const std::size_t slot = static_cast<std::size_t>(keyframe_id);
  if (bows_.size() <= slot) {
    bows_.resize(slot + 1);
    present_.resize(slot + 1, 0);
  }
  bows_[slot] = std::move(bow);
  present_[slot] = 1;
  ++indexed_;
  return words;
}

BowVector PlaceIndex::quantize(const std::vector<Descriptor>& descriptors) const {
  std::vector<int> words;
  words.reserve(descriptors.size());
  for (const Descriptor& d : descriptors) {
    const int w = vocabulary_.lookup(d);
    if (w >= 0) words.push_back(w);
  }
  std::sort(words.begin(), words.end());
  BowVector bow;
  bow.total = static_cast<int>(descriptors.size());
  for (std::size_t i = 0; i < words.size();) {
    std::size_t j = i;
    while (j < words.size() && words[j] == words[i]) ++j;
    bow.words.emplace_back(words[i], static_cast<int>(j - i));
    i = j;
  }
  return bow;
}

bool PlaceIndex::contains(int keyframe_id) const {
  return keyframe_id >= 0 && static_cast<std::size_t>(keyframe_id) < present_.size() &&
         present_[static_cast<std::size_t>(keyframe_id)];
}

const BowVector& PlaceIndex::keyframe_bow(int keyframe_id) const { return bows_.at(static_cast<std::size_t>(keyframe_id)); }

double PlaceIndex::idf(int word) const {
  const std::size_t containing = static_cast<std::size_t>(word) < inverted_.size() ? inverted_[static_cast<std::size_t>(word)].size() : 0;
  if (containing == 0 || indexed_ == 0) return 0.0;  // a word no keyframe holds says nothing
  return std::log(static_cast<double>(indexed_) / static_cast<double>(containing));
}

double PlaceIndex::l1_norm(const BowVector& v) const {
  // tf = count / total; the total cancels in the L1 normalization, so only counts * idf matter.
  double norm = 0;
  for (const auto& [w, count] : v.words) norm += count * idf(w);
  return norm;
}

double PlaceIndex::score(const BowVector& a, const BowVector& b) const {
  const double na = l1_norm(a), nb = l1_norm(b);
  if (!(na > 0) || !(nb > 0)) return 0.0;
  double s = 0;
  std::size_t i = 0, j = 0;
  while (i < a.words.size() && j < b.words.size()) {
    if (a.words[i].first < b.words[j].first) {
      ++i;
    } else if (b.words[j].first < a.words[i].first) {
      ++j;
    } else {
      const double weight = idf(a.words[i].first);
      s += std::min(a.words[i].second * weight / na, b.words[j].second * weight / nb);
      ++i;
      ++j;
    }
  }
  return s;
}

double PlaceIndex::score(const BowVector& a, int keyframe_id) const {
  return contains(keyframe_id) ? score(a, keyframe_bow(keyframe_id)) : 0.0;
}

std::vector<PlaceCandidate> PlaceIndex::query(const BowVector& q, const std::function<bool(int)>& exclude,
                                              double min_common_ratio, int min_common_words,
                                              int max_results) const {
  std::vector<int> common(bows_.size(), 0);
  std::vector<int> touched;
  for (const auto& [w, count] : q.words) {
    if (static_cast<std::size_t>(w) >= inverted_.size()) continue;
    for (int kf : inverted_[static_cast<std::size_t>(w)]) {
      if (common[static_cast<std::size_t>(kf)]++ == 0) touched.push_back(kf);
    }
  }
  int max_common = 0;
  std::vector<int> allowed;
  for (int kf : touched) {
    if (exclude && exclude(kf)) continue;
    allowed.push_back(kf);
    max_common = std::max(max_common, common[static_cast<std::size_t>(kf)]);
  }
  const int min_common = std::max(min_common_words, static_cast<int>(std::ceil(min_common_ratio * max_common)));
  std::vector<PlaceCandidate> out;
  for (int kf : allowed) {
    const int c = common[static_cast<std::size_t>(kf)];
    if (c < min_common) continue;
    out.push_back({kf, score(q, bows_[static_cast<std::size_t>(kf)]), c});
  }
  std::sort(out.begin(), out.end(), [](const PlaceCandidate& a, const PlaceCandidate& b) {
    return a.score != b.score ? a.score > b.score : a.keyframe < b.keyframe;
  });
  if (max_results > 0 && out.size() > static_cast<std::size_t>(max_results)) out.resize(static_cast<std::size_t>(max_results));
  return out;
}

std::size_t PlaceIndex::memory_bytes() const {
  std::size_t bytes = vocabulary_.memory_bytes() + inverted_.capacity() * sizeof(std::vector<int>) +
                      bows_.capacity() * sizeof(BowVector) + present_.capacity();
  for (const auto& list : inverted_) bytes += list.capacity() * sizeof(int);
  for (const auto& b : bows_) bytes += b.words.capacity() * sizeof(std::pair<int, int>);
  return bytes;
}

}  // namespace orbeez::orb::loop
