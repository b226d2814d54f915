// Counter-based random numbers: value `index` of stream `seed` is a pure function of both, so a
// kernel gives the same numbers whatever the thread count or the order its work runs in, and a
// GPU backend can reproduce them element by element (parity tests).
#pragma once

#include <cstdint>

namespace orbeez::gpu_cpu {

// SplitMix64's finaliser (Steele, Lea, Flood 2014): a bijective 64-bit mix.
inline std::uint64_t mix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}

// 64 random bits for (seed, index).
inline std::uint64_t random_bits(std::uint64_t seed, std::uint64_t index) {
  return mix64(mix64(seed) ^ (index * 0xD1B54A32D192ED03ull));
}

// Uniform in [0, 1) with 24 bits (exactly representable in f32).
inline float random_unit(std::uint64_t seed, std::uint64_t index) {
  return static_cast<float>(random_bits(seed, index) >> 40) * (1.0f / 16777216.0f);
}

// Uniform integer in [0, n) (n > 0) by the multiply-high method (no modulo bias worth noting
// for n << 2^32).
inline std::uint64_t random_below(std::uint64_t seed, std::uint64_t index, std::uint64_t n) {
  const std::uint64_t r = random_bits(seed, index) >> 32;
  return (r * n) >> 32;
}

}  // namespace orbeez::gpu_cpu
