// The rBRIEF test pattern: 256 point pairs inside the 31x31 patch around a keypoint.
//
// Which pattern, and why: ORB's learned pattern (Rublee et al. 2011, Sec. 4.3) is a table found by
// a greedy search over training data; it is not reproducible from its description, and OpenCV's
// copy of it is source code we do not copy. We use BRIEF's "G II" sampling instead (Calonder et
// al. 2010, Sec. 3.2): both points of a test i.i.d. Gaussian around the keypoint with
// sigma^2 = S^2 / 25 for a patch of side S = 31, drawn from a fixed seed so the pattern (and every
// descriptor) is identical on every platform. BRIEF reports G II as its best-performing sampling;
// steering it by the keypoint angle makes it rotation invariant as in ORB (steered BRIEF), at
// the price of somewhat more correlated tests than the learned table. Points are kept inside the
// disc of radius 15, so a rotated point still lies in the patch that the orientation (radius 15)
// and the 16-pixel detection margin guarantee; pairs of coincident points are redrawn.
#pragma once

#include <array>
#include <cstdint>

namespace orbeez::orb {

struct PatternPair {
  float x1, y1, x2, y2;  // level pixels relative to the keypoint; bit = I(p1) < I(p2)
};

inline constexpr int kPatternBits = 256;
inline constexpr int kPatternRadius = 15;  // every point has x^2 + y^2 <= 15^2
inline constexpr std::uint64_t kPatternSeed = 0x0B5EEDB1EF2011ull;  // fixed forever: descriptors depend on it

// The pattern, generated once (thread-safe static) from the fixed seed.
const std::array<PatternPair, kPatternBits>& rbrief_pattern();

// The generator itself, exposed for the test of its statistics.
std::array<PatternPair, kPatternBits> generate_gaussian_pattern(std::uint64_t seed);

}  // namespace orbeez::orb
