// Strict conversions between YAML scalar text and numbers, shared by the config parser and the
// plugin parameter validator so both accept exactly the same spellings. Locale-independent.
#pragma once

#include <cstdint>
#include <optional>
#include <string>

namespace orbeez::config_detail {

// Decimal integers with an optional sign ("42", "-3", "+7"); nothing else, no overflow.
std::optional<std::int64_t> parse_int(const std::string& text);
std::optional<std::uint64_t> parse_uint(const std::string& text);
// Finite decimal numbers ("1", "0.02", "-1.5e-3", ".5"); no inf/nan, no trailing text.
std::optional<double> parse_real(const std::string& text);
// YAML 1.2 core booleans only: true/false in lower, Title or UPPER case. "yes"/"on" are
// rejected on purpose: YAML 1.1 reads them as booleans and other tools as strings.
std::optional<bool> parse_bool(const std::string& text);

// The shortest text that parses back to exactly `value` ("0.02", "1", "1e-07").
std::string format_real(double value);

}  // namespace orbeez::config_detail
