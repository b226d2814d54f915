#include "scalar_text.h"

#include <charconv>
#include <cmath>
#include <system_error>

namespace orbeez::config_detail {
namespace {

// from_chars rejects a leading '+', which YAML allows; a second sign is still rejected.
std::string_view without_plus(const std::string& text) {
  std::string_view view(text);
  if (view.size() > 1 && view[0] == '+' && view[1] != '-' && view[1] != '+') view.remove_prefix(1);
  return view;
}

template <typename T>
std::optional<T> parse_whole(std::string_view view) {
  T value{};
  if (view.empty()) return std::nullopt;
  const auto [end, error] = std::from_chars(view.data(), view.data() + view.size(), value);
  if (error != std::errc() || end != view.data() + view.size()) return std::nullopt;
  return value;
}

}  // namespace

std::optional<std::int64_t> parse_int(const std::string& text) {
  return parse_whole<std::int64_t>(without_plus(text));
}

std::optional<std::uint64_t> parse_uint(const std::string& text) {
  return parse_whole<std::uint64_t>(without_plus(text));
}

std::optional<double> parse_real(const std::string& text) {
  const std::string_view view = without_plus(text);
  // from_chars also accepts "inf" and "nan"; a config number is always decimal.
  if (view.empty() || view.find_first_not_of("0123456789+-.eE") != std::string_view::npos)
    return std::nullopt;
  const std::optional<double> value = parse_whole<double>(view);
  if (!value || !std::isfinite(*value)) return std::nullopt;
  return value;
}

std::optional<bool> parse_bool(const std::string& text) {
  if (text == "true" || text == "True" || text == "TRUE") return true;
  if (text == "false" || text == "False" || text == "FALSE") return false;
  return std::nullopt;
}

std::string format_real(double value) {
  char buffer[400];
  // Shortest round-trip digits; plain notation for everyday magnitudes (10000000 reads better
  // than 1e+07 in a config), exponent notation for the very small and very large.
  const double magnitude = std::fabs(value);
  const bool plain = value == 0.0 || (magnitude >= 1e-4 && magnitude < 1e15);
  const auto [end, error] =
      plain ? std::to_chars(buffer, buffer + sizeof(buffer), value, std::chars_format::fixed)
            : std::to_chars(buffer, buffer + sizeof(buffer), value);
  if (error != std::errc()) return std::to_string(value);
  return std::string(buffer, end);
}

}  // namespace orbeez::config_detail
