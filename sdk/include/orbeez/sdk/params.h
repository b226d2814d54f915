// Plugin parameters. A plugin describes each parameter once, statically (ParamSpec), so the host
// can list them without creating the plugin (`orbeez plugins --params NAME`), reject unknown keys
// with the nearest valid name, check types and ranges, fill in defaults, and hand the plugin a
// fully typed ParamSet in configure(). Plugins therefore never parse YAML and never see a
// missing or mistyped value.
#pragma once

#include <cstdint>
#include <map>
#include <stdexcept>
#include <string>
#include <variant>
#include <vector>

#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

enum class ParamType : int {
  boolean = 0,   // true/false
  integer = 1,   // int64
  real = 2,      // double
  string = 3,    // free text, or one of `choices`
  real_list = 4, // list of doubles, e.g. [0.1, 0.2]
};

const char* to_string(ParamType type) noexcept;

// Static description of one parameter. All pointers point at string literals owned by the
// plugin library (valid while it is loaded). `default_value` is the text a user would write in
// YAML ("16", "0.02", "true", "l2", "[0, 0, 0]"). min/max bound integer and real values
// (inclusive; ignored when min > max). `choices` lists the allowed strings separated by '|'
// ("l2|huber"), or is empty for free text.
struct ParamSpec {
  const char* name;
  ParamType type;
  const char* default_value;
  const char* doc;
  double min = 1.0;
  double max = 0.0;
  const char* choices = "";
};

using ParamValue = std::variant<bool, std::int64_t, double, std::string, std::vector<double>>;

// Typed, validated parameter values: every parameter the plugin declared is present (defaults
// filled in by the host). Accessors throw std::out_of_range / std::bad_variant_access on a name
// or type the plugin did not declare; inside a plugin entry point that becomes a Status.
// Integer parameters also read as real (get_real promotes); nothing else converts. Handed to
// configure() by reference, valid only during that call.
class ParamSet {
 public:
  void set(const std::string& name, ParamValue value) { values_[name] = std::move(value); }
  bool has(const std::string& name) const { return values_.count(name) != 0; }
  const std::map<std::string, ParamValue>& values() const { return values_; }

  bool get_bool(const std::string& name) const { return std::get<bool>(at(name)); }
  std::int64_t get_int(const std::string& name) const { return std::get<std::int64_t>(at(name)); }
  double get_real(const std::string& name) const {
    const ParamValue& v = at(name);
    if (const auto* i = std::get_if<std::int64_t>(&v)) return static_cast<double>(*i);
    return std::get<double>(v);
  }
  const std::string& get_string(const std::string& name) const { return std::get<std::string>(at(name)); }
  const std::vector<double>& get_real_list(const std::string& name) const {
    return std::get<std::vector<double>>(at(name));
  }

 private:
  const ParamValue& at(const std::string& name) const {
    auto it = values_.find(name);
    if (it == values_.end()) throw std::out_of_range("parameter '" + name + "' was not declared by the plugin");
    return it->second;
  }
  std::map<std::string, ParamValue> values_;
};

inline const char* to_string(ParamType type) noexcept {
  switch (type) {
    case ParamType::boolean: return "bool";
    case ParamType::integer: return "int";
    case ParamType::real: return "real";
    case ParamType::string: return "string";
    case ParamType::real_list: return "real list";
  }
  return "unknown";
}

ORBEEZ_SDK_NAMESPACE_END
