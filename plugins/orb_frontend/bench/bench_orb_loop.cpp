// bench_orb_loop: the pre-training-free place index as loop closing uses it. Every frame of the
// sequence (7-Scenes redkitchen, 500 real 640x480 frames, ORB 1000 features) becomes a keyframe:
// it is first queried (quantize + inverted-index query + tf-idf scores, what detection costs per
// keyframe), then added (vocabulary insert + index). Prints per-stage medians, the vocabulary
// size and the index memory after the last keyframe. With --keyframes above the frame count the
// frames are reused with fresh descriptors noise (a longer run). Timing only; nothing asserted.
//
//   bench_orb_loop [--data DIR] [--keyframes N] [--features N]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <string>
#include <vector>

#include "orb_features.h"
#include "place_index.h"

namespace {
using Clock = std::chrono::steady_clock;
using orbeez::orb::Descriptor;

double ms_since(Clock::time_point t0) { return 1000.0 * std::chrono::duration<double>(Clock::now() - t0).count(); }

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(q * static_cast<double>(v.size())))];
}

void row(const char* name, const std::vector<double>& ms) {
  std::printf("| %-28s | %8.3f | %8.3f | %8.3f |\n", name, percentile(ms, 0.5), percentile(ms, 0.1), percentile(ms, 0.9));
}

}  // namespace

int main(int argc, char** argv) {
  std::string data = std::string(ORBEEZ_DEFAULT_DATA_DIR) + "/7scenes_redkitchen_a";
  if (const char* env = std::getenv("ORBEEZ_DATA_DIR"); env && *env) data = std::string(env) + "/7scenes_redkitchen_a";
  int keyframes = 500, features = 1000;
  for (int i = 1; i < argc; ++i) {
    if (i + 1 >= argc) {
      std::fprintf(stderr, "%s needs a value\n", argv[i]);
      return 2;
    }
    if (!std::strcmp(argv[i], "--data")) data = argv[++i];
    else if (!std::strcmp(argv[i], "--keyframes")) keyframes = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--features")) features = std::atoi(argv[++i]);
    else {
      std::fprintf(stderr, "unknown option %s (--data DIR --keyframes N --features N)\n", argv[i]);
      return 2;
    }
  }
  orbeez::orb::OrbOptions orb;
  orb.features = features;
  orb.threads = 1;
  const orbeez::orb::OrbExtractor extractor(orb);
  std::vector<std::vector<Descriptor>> frames;
  for (int i = 0; i < 500; ++i) {
    char name[64];
    std::snprintf(name, sizeof name, "/frame-%06d.color.jpg", i);
    const cv::Mat gray = cv::imread(data + name, cv::IMREAD_GRAYSCALE);
    if (gray.empty()) break;
    orbeez::orb::FeatureSet f;
    extractor.extract(gray, f);
    frames.push_back(f.descriptors);
  }
  if (frames.empty()) {
    std::fprintf(stderr, "no frames in %s (set --data or ORBEEZ_DATA_DIR)\n", data.c_str());
    return 1;
  }
  std::printf("bench_orb_loop: %zu real frames from %s, %d keyframes, %d features\n", frames.size(), data.c_str(),
              keyframes, features);
  orbeez::orb::loop::PlaceIndex index;
  std::vector<double> quantize_ms, query_ms, add_ms, total_ms;
  std::mt19937_64 rng(1);
  double mean_words = 0;
  for (int k = 0; k < keyframes; ++k) {
    std::vector<Descriptor> d = frames[static_cast<std::size_t>(k) % frames.size()];
    if (k >= static_cast<int>(frames.size()))  // a later pass over the same place: a few bits differ
      for (Descriptor& x : d) x[rng() % 4] ^= 1ull << (rng() % 64);
    const auto t0 = Clock::now();
    const orbeez::orb::loop::BowVector bow = index.quantize(d);
    quantize_ms.push_back(ms_since(t0));
    const auto t1 = Clock::now();
    const auto candidates = index.query(bow, [k](int kf) { return kf >= k - 10; }, 0.8, 20, 0);
    query_ms.push_back(ms_since(t1));
    (void)candidates;
    const auto t2 = Clock::now();
    index.add(k, d);
    add_ms.push_back(ms_since(t2));
    total_ms.push_back(ms_since(t0));
    mean_words += static_cast<double>(bow.words.size());
  }
  std::printf("| %-28s | %8s | %8s | %8s |\n", "stage (per keyframe)", "median", "p10", "p90");
  std::printf("|------------------------------|----------|----------|----------|\n");
  row("quantize (lookup)", quantize_ms);
  row("query + tf-idf scores", query_ms);
  row("add (insert + index)", add_ms);
  row("total", total_ms);
  std::printf("words %zu, leaves %zu (largest %zu words), tree depth %d, mean words per query %.0f, index memory after %d keyframes: %.2f MiB\n",
              index.vocabulary().size(), index.vocabulary().leaves(), index.vocabulary().largest_leaf(),
              index.vocabulary().depth(), mean_words / keyframes, keyframes,
              static_cast<double>(index.memory_bytes()) / (1024.0 * 1024.0));
  return 0;
}
