// The rBRIEF test pattern: 256 point pairs inside the 31x31 patch around a keypoint.
//
// Which pattern, and why: ORB's own learned table (Rublee et al. 2011, Sec. 4.3) is the result of a
// greedy search over PASCAL training patches; OpenCV's copy of it is source code we do not copy.
// We run the same search ourselves (learn_pattern below; the tool bench/learn_orb_pattern.cpp)
// on oriented patches of TUM fr3, KITTI and EuRoC frames and compile in its output
// (orb_pattern_learned.inc): 256 tests I(p1) < I(p2) on the blurred level, points inside the disc
// of radius 15, chosen for bit means near 0.5 and low mutual correlation. On held-out 7-Scenes
// frames its bits are far less predictable than steered BRIEF's Gaussian "G II" pattern
// (Calonder et al. 2010; points i.i.d. N(0, S^2/25), S = 31): mean |bit mean - 0.5| 0.106 vs
// 0.239, mean |bit correlation| 0.089 vs 0.140 (README, Features). The G II generator is kept as
// the documented starting point and for comparisons. Points lie in the disc of radius 15 so that a
// rotated point stays in the patch that the 16-pixel detection margin guarantees.
#pragma once

#include <array>
#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

namespace orbeez::orb {

struct PatternPair {
  float x1, y1, x2, y2;  // level pixels relative to the keypoint; bit = I(p1) < I(p2)
};

inline constexpr int kPatternBits = 256;
inline constexpr int kPatternRadius = 15;                           // every point has x^2 + y^2 <= 15^2
inline constexpr std::uint64_t kPatternSeed = 0x0B5EEDB1EF2011ull;  // fixed forever: descriptors depend on it

// The pattern the extractor uses.
const std::array<PatternPair, kPatternBits>& rbrief_pattern();

// The G II generator, exposed for the test of its statistics.
std::array<PatternPair, kPatternBits> generate_gaussian_pattern(std::uint64_t seed);

// ---------------------------------------------------------------- learning (ORB Sec. 4.3)

// Integer offsets of every pixel of the disc of radius kPatternRadius: the candidate test points.
std::vector<cv::Point> pattern_lattice();

class OrbExtractor;
// Runs `extractor` on `gray` and samples, for each keypoint, the blurred level image (the one the
// descriptor reads) at every `lattice` offset rotated by the keypoint angle and rounded exactly
// as the descriptor does. Returns one CV_8UC1 row per keypoint, one column per lattice point:
// the data a steered test sees.
cv::Mat sample_oriented_patches(const OrbExtractor& extractor, const cv::Mat& gray,
                                const std::vector<cv::Point>& lattice);

struct PatternLearningOptions {
  int candidates = 40000;            // random point pairs of the lattice considered
  double initial_correlation = 0.2;  // greedy threshold on |Pearson correlation| ...
  double correlation_step = 0.05;    // ... raised by this until `bits` tests are found
  std::uint64_t seed = 1;
};

// ORB's greedy search for uncorrelated, high-variance binary tests: every candidate test
// (I(p1) < I(p2)) is run over the training patches (rows of `patches`, columns = `lattice`
// points), ordered by the distance of its mean from 0.5, and taken in that order when its
// correlation with every test taken so far stays below the threshold; when fewer than `bits`
// are found, the threshold is raised and the search repeated. Returns `bits` tests (fewer only
// when the candidates run out), the best first. Deterministic for a given seed.
std::vector<PatternPair> learn_pattern(const cv::Mat& patches, const std::vector<cv::Point>& lattice,
                                       int bits, const PatternLearningOptions& options = {});

}  // namespace orbeez::orb
