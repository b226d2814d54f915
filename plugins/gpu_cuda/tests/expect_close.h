// The element-wise comparison both gpu_cuda test files use against gpu_cpu's results.
#pragma once

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <string>
#include <vector>

namespace orbeez {
namespace gpu_cuda_test {

// |a - b| <= tol * max(max|b|, floor) over [begin, end); reports the worst element (index from
// begin), named `a_name` / `b_name`. A NaN is the worst element and stays so: it would otherwise
// be replaced by the next finite error (NaN <= x is false), and a NaN output could pass.
inline void expect_close_range(const std::vector<float>& a, const std::vector<float>& b, std::size_t begin,
                               std::size_t end, double tol, double floor, const std::string& what,
                               const char* a_name, const char* b_name) {
  double scale = floor, worst = 0;
  std::size_t at = begin;
  for (std::size_t i = begin; i < end; ++i) scale = std::max(scale, static_cast<double>(std::fabs(b[i])));
  for (std::size_t i = begin; i < end; ++i) {
    const double e = std::fabs(static_cast<double>(a[i]) - b[i]);
    if (std::isnan(e)) {
      worst = e;
      at = i;
      break;
    }
    if (e > worst) {
      worst = e;
      at = i;
    }
  }
  if (begin == end) return;
  EXPECT_LE(worst, tol * scale) << what << ": worst element " << at - begin << " " << a_name << " " << a[at] << " "
                                << b_name << " " << b[at] << " (scale " << scale << ")";
}

}  // namespace gpu_cuda_test
}  // namespace orbeez
