#include "orbeez/framework/text.h"

#include <algorithm>
#include <numeric>

namespace orbeez {

std::size_t edit_distance(const std::string& a, const std::string& b) {
  // One row of the dynamic-programming table is enough: row[j] is the distance between the
  // current prefix of `a` and the first j characters of `b`.
  std::vector<std::size_t> row(b.size() + 1);
  std::iota(row.begin(), row.end(), std::size_t{0});
  for (std::size_t i = 1; i <= a.size(); ++i) {
    std::size_t diagonal = row[0];  // distance(a[0, i-1), b[0, j-1)) for the next column
    row[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t above = row[j];
      const std::size_t substitution = diagonal + (a[i - 1] == b[j - 1] ? 0 : 1);
      row[j] = std::min({above + 1, row[j - 1] + 1, substitution});
      diagonal = above;
    }
  }
  return row[b.size()];
}

std::string nearest_name(const std::string& wrong, const std::vector<std::string>& valid) {
  const std::size_t limit = std::max<std::size_t>(2, wrong.size() / 2);
  std::string best;
  std::size_t best_distance = limit + 1;
  for (const std::string& candidate : valid) {
    const std::size_t d = edit_distance(wrong, candidate);
    if (d < best_distance) {
      best = candidate;
      best_distance = d;
    }
  }
  return best;
}

std::string join(const std::vector<std::string>& parts, const std::string& separator) {
  std::string out;
  for (std::size_t i = 0; i < parts.size(); ++i) {
    if (i) out += separator;
    out += parts[i];
  }
  return out;
}

}  // namespace orbeez
