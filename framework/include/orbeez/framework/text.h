// Small text helpers for user-facing messages, shared by the config parser, the plugin registry
// and the CLI so every "did you mean ...?" hint is computed the same way.
#pragma once

#include <cstddef>
#include <string>
#include <vector>

namespace orbeez {

// Levenshtein distance: the fewest single-character insertions, deletions and substitutions
// that turn `a` into `b` (byte-wise; names in configs are ASCII).
std::size_t edit_distance(const std::string& a, const std::string& b);

// The entry of `valid` closest to `wrong` by edit_distance, or "" when none is reasonably close
// (distance > max(2, wrong.size() / 2)), so a hint is only offered when it is likely the intended
// name. Ties go to the earliest entry, so callers control the preference by their order.
std::string nearest_name(const std::string& wrong, const std::vector<std::string>& valid);

// "a, b, c" for join({"a", "b", "c"}, ", "); "" for an empty list.
std::string join(const std::vector<std::string>& parts, const std::string& separator);

}  // namespace orbeez
