// Helpers shared by the .cu files: launch geometry, error text, and the min/max/exp semantics of
// gpu_cpu (std::min/std::max, not fminf/fmaxf, so NaN handling matches element by element).
#pragma once

#include <cuda_runtime.h>

#include <cstdint>
#include <string>

namespace orbeez::gpu_cuda::detail {

inline std::string launch_error(const char* kernel) {
  const cudaError_t e = cudaGetLastError();
  if (e == cudaSuccess) return {};
  return std::string(kernel) + ": " + cudaGetErrorName(e) + " (" + cudaGetErrorString(e) + ")";
}
inline std::string call_error(cudaError_t e, const char* what) {
  if (e == cudaSuccess) return {};
  (void)cudaGetLastError();  // reported here, not again by the next launch_error (device.cu's error_text)
  return std::string(what) + ": " + cudaGetErrorName(e) + " (" + cudaGetErrorString(e) + ")";
}

constexpr int kThreads = 256;
inline unsigned blocks_for(std::uint64_t n, int threads = kThreads) {
  const std::uint64_t b = (n + threads - 1) / threads;
  return static_cast<unsigned>(b < 1 ? 1 : b);
}

__device__ __forceinline__ float smin(float a, float b) { return b < a ? b : a; }  // std::min
__device__ __forceinline__ float smax(float a, float b) { return a < b ? b : a; }  // std::max

// compute_backend.h's counter-based generator, on the device (same integer arithmetic).
__device__ __forceinline__ std::uint64_t random_mix(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
__device__ __forceinline__ std::uint64_t random_bits(std::uint64_t seed, std::uint64_t index) {
  return random_mix(random_mix(seed) ^ (index * 0xD1B54A32D192ED03ull));
}
__device__ __forceinline__ float random_unit(std::uint64_t seed, std::uint64_t index) {
  return static_cast<float>(random_bits(seed, index) >> 40) * (1.0f / 16777216.0f);
}
// gpu_cpu's random_below: multiply-high of 64 random bits by n (Lemire).
__device__ __forceinline__ std::uint64_t random_below(std::uint64_t seed, std::uint64_t index, std::uint64_t n) {
  return __umul64hi(random_bits(seed, index), n);
}

}  // namespace orbeez::gpu_cuda::detail
