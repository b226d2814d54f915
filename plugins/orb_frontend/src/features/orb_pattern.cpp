#include "orb_pattern.h"

#include <cmath>
#include <random>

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
  constexpr double kPatchSide = 2 * kPatternRadius + 1;   // S = 31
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
  static const std::array<PatternPair, kPatternBits> pattern = generate_gaussian_pattern(kPatternSeed);
  return pattern;
}

}  // namespace orbeez::orb
