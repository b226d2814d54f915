// Counter-based random numbers: value `index` of stream `seed` is a pure function of both, so a
// kernel gives the same numbers whatever the thread count or the order its work runs in, and a
// GPU backend can reproduce them element by element (parity tests). The generator is the SDK's
// (compute_backend.h), so field_init agrees across backends by construction.
#pragma once

#include <cstdint>

#include "orbeez/sdk/compute_backend.h"

namespace orbeez::gpu_cpu {

inline std::uint64_t random_bits(std::uint64_t seed, std::uint64_t index) {
  return sdk::compute_random_bits(seed, index);
}

// Uniform in [0, 1) with 24 bits (exactly representable in f32).
inline float random_unit(std::uint64_t seed, std::uint64_t index) {
  return sdk::compute_random_unit(seed, index);
}

// Uniform integer in [0, n) by the multiply-high method (Lemire) on 64 random bits.
inline std::uint64_t random_below(std::uint64_t seed, std::uint64_t index, std::uint64_t n) {
  __extension__ typedef unsigned __int128 u128;
  return static_cast<std::uint64_t>((static_cast<u128>(random_bits(seed, index)) * n) >> 64);
}

}  // namespace orbeez::gpu_cpu
