#include "orb_pattern.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <random>
#include <stdexcept>
#include <string>

namespace orbeez::orb {
namespace {

// Gaussian draws by Box-Muller on mt19937_64 words: std::normal_distribution's algorithm is
// implementation-defined, and the pattern must be the same with every standard library.
class PortableGaussian {
 public:
  explicit PortableGaussian(std::uint64_t seed) : engine_(seed) {}
  double next(double sigma) {
    if (has_spare_) {
      has_spare_ = false;
      return spare_ * sigma;
    }
    // Uniform in (0, 1] from the top 53 bits, so log() never sees zero.
    const double u1 = (static_cast<double>(engine_() >> 11) + 1.0) * 0x1.0p-53;
    const double u2 = static_cast<double>(engine_() >> 11) * 0x1.0p-53;
    const double r = std::sqrt(-2.0 * std::log(u1));
    const double theta = 2.0 * M_PI * u2;
    spare_ = r * std::sin(theta);
    has_spare_ = true;
    return r * std::cos(theta) * sigma;
  }

 private:
  std::mt19937_64 engine_;
  double spare_ = 0;
  bool has_spare_ = false;
};

// One point of G II on the integer lattice inside the disc (rejection keeps the distribution a
// truncated Gaussian rather than piling mass on the clip boundary).
void draw_point(PortableGaussian& gauss, double sigma, float& x, float& y) {
  for (;;) {
    const double px = std::round(gauss.next(sigma));
    const double py = std::round(gauss.next(sigma));
    if (px * px + py * py <= kPatternRadius * kPatternRadius) {
      x = static_cast<float>(px);
      y = static_cast<float>(py);
      return;
    }
  }
}

}  // namespace

std::array<PatternPair, kPatternBits> generate_gaussian_pattern(std::uint64_t seed) {
  constexpr double kPatchSide = 2 * kPatternRadius + 1;            // S = 31
  const double sigma = std::sqrt(kPatchSide * kPatchSide / 25.0);  // G II: sigma^2 = S^2 / 25
  PortableGaussian gauss(seed);
  std::array<PatternPair, kPatternBits> pattern{};
  for (auto& pair : pattern) {
    do {
      draw_point(gauss, sigma, pair.x1, pair.y1);
      draw_point(gauss, sigma, pair.x2, pair.y2);
    } while (pair.x1 == pair.x2 && pair.y1 == pair.y2);
  }
  return pattern;
}

const std::array<PatternPair, kPatternBits>& rbrief_pattern() {
  static const std::array<PatternPair, kPatternBits> learned = {{
#include "orb_pattern_learned.inc"
  }};
  return learned;
}

std::vector<cv::Point> pattern_lattice() {
  std::vector<cv::Point> lattice;
  for (int y = -kPatternRadius; y <= kPatternRadius; ++y)
    for (int x = -kPatternRadius; x <= kPatternRadius; ++x)
      if (x * x + y * y <= kPatternRadius * kPatternRadius) lattice.emplace_back(x, y);
  return lattice;
}

namespace {

// Bits of one test over all training patches, packed 64 per word.
struct TestBits {
  int p1, p2;  // lattice indices; bit = I(p1) < I(p2)
  double mean;
  std::vector<std::uint64_t> words;
};

__attribute__((target_clones("popcnt", "default"))) int popcount_and(const std::uint64_t* a,
                                                                     const std::uint64_t* b,
                                                                     std::size_t words) {
  int n = 0;
  for (std::size_t w = 0; w < words; ++w) n += __builtin_popcountll(a[w] & b[w]);
  return n;
}

}  // namespace

std::vector<PatternPair> learn_pattern(const cv::Mat& patches, const std::vector<cv::Point>& lattice,
                                       int bits, const PatternLearningOptions& options) {
  if (patches.type() != CV_8UC1 || patches.cols != static_cast<int>(lattice.size()) || patches.rows < 2)
    throw std::invalid_argument(
        "learn_pattern: patches must be CV_8UC1 with one column per lattice point and "
        "at least two rows (got " +
        std::to_string(patches.rows) + "x" + std::to_string(patches.cols) + " for " +
        std::to_string(lattice.size()) + " points)");
  const int n = patches.rows, points = patches.cols;
  const std::size_t words = static_cast<std::size_t>((n + 63) / 64);

  // Candidate tests: distinct unordered point pairs drawn at random (all pairs of the 709-point
  // disc would be 251k tests; a random subset finds as good a set far faster).
  std::mt19937_64 rng(options.seed);
  std::uniform_int_distribution<int> pick(0, points - 1);
  std::vector<std::pair<int, int>> pairs;
  {
    std::vector<std::uint64_t> seen;
    const long long all_pairs = static_cast<long long>(points) * (points - 1) / 2;
    const int wanted = static_cast<int>(std::min<long long>(options.candidates, all_pairs));
    while (static_cast<int>(pairs.size()) < wanted) {
      int a = pick(rng), b = pick(rng);
      if (a == b) continue;
      if (a > b) std::swap(a, b);
      const std::uint64_t key =
          static_cast<std::uint64_t>(a) * static_cast<std::uint64_t>(points) + static_cast<std::uint64_t>(b);
      auto it = std::lower_bound(seen.begin(), seen.end(), key);
      if (it != seen.end() && *it == key) continue;
      seen.insert(it, key);
      // Random orientation of the comparison, so both senses are represented.
      if (rng() & 1) std::swap(a, b);
      pairs.emplace_back(a, b);
    }
  }

  std::vector<TestBits> tests(pairs.size());
  for (std::size_t t = 0; t < pairs.size(); ++t) {
    TestBits& test = tests[t];
    test.p1 = pairs[t].first;
    test.p2 = pairs[t].second;
    test.words.assign(words, 0);
    int ones = 0;
    for (int k = 0; k < n; ++k) {
      const std::uint8_t* row = patches.ptr<std::uint8_t>(k);
      if (row[test.p1] < row[test.p2]) {
        test.words[static_cast<std::size_t>(k / 64)] |= std::uint64_t{1} << (k % 64);
        ++ones;
      }
    }
    test.mean = static_cast<double>(ones) / n;
  }
  // Highest variance first: mean closest to 0.5 (ties by candidate order, for determinism).
  std::vector<std::size_t> order(tests.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return std::abs(tests[a].mean - 0.5) < std::abs(tests[b].mean - 0.5);
  });
  // Constant tests carry no information at any threshold.
  order.erase(std::remove_if(order.begin(), order.end(),
                             [&](std::size_t t) { return tests[t].mean <= 0.0 || tests[t].mean >= 1.0; }),
              order.end());

  std::vector<std::size_t> chosen;
  for (double threshold = options.initial_correlation; threshold <= 1.0;
       threshold += options.correlation_step) {
    chosen.clear();
    for (std::size_t t : order) {
      const TestBits& c = tests[t];
      const double var_c = c.mean * (1.0 - c.mean);
      bool independent = true;
      for (std::size_t s : chosen) {
        const TestBits& o = tests[s];
        const double both = static_cast<double>(popcount_and(c.words.data(), o.words.data(), words)) / n;
        const double corr = (both - c.mean * o.mean) / std::sqrt(var_c * o.mean * (1.0 - o.mean));
        if (std::abs(corr) >= threshold) {
          independent = false;
          break;
        }
      }
      if (!independent) continue;
      chosen.push_back(t);
      if (static_cast<int>(chosen.size()) == bits) break;
    }
    if (static_cast<int>(chosen.size()) == bits) break;
  }

  std::vector<PatternPair> pattern;
  pattern.reserve(chosen.size());
  for (std::size_t t : chosen) {
    const cv::Point& a = lattice[static_cast<std::size_t>(tests[t].p1)];
    const cv::Point& b = lattice[static_cast<std::size_t>(tests[t].p2)];
    pattern.push_back(
        {static_cast<float>(a.x), static_cast<float>(a.y), static_cast<float>(b.x), static_cast<float>(b.y)});
  }
  return pattern;
}

}  // namespace orbeez::orb
