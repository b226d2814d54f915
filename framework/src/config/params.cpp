// Plugin parameters: raw config text checked against the plugin's ParamSpecs -> typed ParamSet.
#include <algorithm>

#include <yaml-cpp/yaml.h>

#include "orbeez/framework/config.h"
#include "orbeez/framework/text.h"
#include "scalar_text.h"

namespace orbeez {
namespace {

using config_detail::format_real;

std::string in_quotes(const std::string& text) { return "'" + text + "'"; }

std::string raw_text(const RawParam& raw) {
  if (!raw.is_list) return raw.text;
  return "[" + join(raw.items, ", ") + "]";
}

std::vector<std::string> split_choices(const char* choices) {
  std::vector<std::string> out;
  if (!choices) return out;
  std::string current;
  for (const char* c = choices; *c; ++c) {
    if (*c == '|') {
      out.push_back(current);
      current.clear();
    } else {
      current += *c;
    }
  }
  if (!current.empty() || !out.empty()) out.push_back(current);
  return out;
}

bool has_range(const sdk::ParamSpec& spec) { return spec.min <= spec.max; }

std::string range_text(const sdk::ParamSpec& spec) {
  if (!has_range(spec)) return "";
  return " in [" + format_real(spec.min) + ", " + format_real(spec.max) + "]";
}

// Converts one raw value by the spec's rules; returns "" and sets `value`, or the problem.
std::string convert(const sdk::ParamSpec& spec, const RawParam& raw, sdk::ParamValue& value) {
  const std::string got = " (got " + in_quotes(raw_text(raw)) + ")";
  const std::string name = in_quotes(spec.name);
  switch (spec.type) {
    case sdk::ParamType::boolean: {
      const std::optional<bool> v = raw.is_list ? std::nullopt : config_detail::parse_bool(raw.text);
      if (!v) return "parameter " + name + " must be true or false" + got;
      value = *v;
      return "";
    }
    case sdk::ParamType::integer: {
      const std::optional<std::int64_t> v = raw.is_list ? std::nullopt : config_detail::parse_int(raw.text);
      const bool in_range =
          v &&
          (!has_range(spec) || (static_cast<double>(*v) >= spec.min && static_cast<double>(*v) <= spec.max));
      if (!in_range) return "parameter " + name + " must be an integer" + range_text(spec) + got;
      value = *v;
      return "";
    }
    case sdk::ParamType::real: {
      const std::optional<double> v = raw.is_list ? std::nullopt : config_detail::parse_real(raw.text);
      const bool in_range = v && (!has_range(spec) || (*v >= spec.min && *v <= spec.max));
      if (!in_range) return "parameter " + name + " must be a number" + range_text(spec) + got;
      value = *v;
      return "";
    }
    case sdk::ParamType::string: {
      if (raw.is_list) return "parameter " + name + " must be a single value, not a list" + got;
      const std::vector<std::string> choices = split_choices(spec.choices);
      if (!choices.empty() && std::find(choices.begin(), choices.end(), raw.text) == choices.end()) {
        const std::string suggestion = nearest_name(raw.text, choices);
        return "parameter " + name + " must be one of " + join(choices, ", ") + " (got " +
               in_quotes(raw.text) +
               (suggestion.empty() ? "" : "; did you mean " + in_quotes(suggestion) + "?") + ")";
      }
      value = raw.text;
      return "";
    }
    case sdk::ParamType::real_list: {
      const std::string expected = "parameter " + name + " must be a list of numbers" +
                                   (has_range(spec) ? ", each" + range_text(spec) : std::string()) +
                                   ", e.g. [0.1, 0.2]";
      if (!raw.is_list) return expected + got;
      std::vector<double> list;
      for (std::size_t i = 0; i < raw.items.size(); ++i) {
        const std::optional<double> v = config_detail::parse_real(raw.items[i]);
        if (!v || (has_range(spec) && (*v < spec.min || *v > spec.max))) {
          return expected + " (entry " + std::to_string(i) + " is " + in_quotes(raw.items[i]) + ")";
        }
        list.push_back(*v);
      }
      value = std::move(list);
      return "";
    }
  }
  return "parameter " + name + " has a type this host does not know (" +
         std::to_string(static_cast<int>(spec.type)) + ")";
}

// A spec's default text read the way a config value is read.
bool parse_default(const char* text, RawParam& raw) {
  YAML::Node node;
  try {
    node = YAML::Load(text ? text : "");
  } catch (const YAML::Exception&) {
    return false;
  }
  if (!node.IsDefined() || node.IsNull()) {
    raw = RawParam::scalar(text ? text : "");  // "" is a valid default for free text
    return true;
  }
  if (node.IsScalar()) {
    raw = RawParam::scalar(node.Scalar());
    return true;
  }
  if (!node.IsSequence()) return false;
  std::vector<std::string> items;
  for (std::size_t i = 0; i < node.size(); ++i) {
    if (!node[i].IsScalar()) return false;
    items.push_back(node[i].Scalar());
  }
  raw = RawParam::list(std::move(items));
  return true;
}

[[noreturn]] void plugin_bug(const std::string& plugin, const std::string& problem) {
  throw ConfigError("plugin '" + plugin + "' declares its parameters wrongly: " + problem +
                    "; this is a bug in the plugin, report it to its authors");
}

}  // namespace

sdk::ParamSet validate_params(const std::string& plugin_name, const sdk::ParamSpec* specs, std::size_t count,
                              const RawParams& raw, const std::string& where) {
  if (count > 0 && !specs) plugin_bug(plugin_name, "a parameter count without parameters");
  std::vector<std::string> names;
  for (std::size_t i = 0; i < count; ++i) {
    if (!specs[i].name || !*specs[i].name)
      plugin_bug(plugin_name, "parameter " + std::to_string(i) + " has no name");
    if (std::find(names.begin(), names.end(), specs[i].name) != names.end()) {
      plugin_bug(plugin_name, "parameter " + in_quotes(specs[i].name) + " is declared twice");
    }
    names.push_back(specs[i].name);
  }

  const std::string prefix = where + " (" + plugin_name + ")";
  auto fail = [&](const RawParam& at, const std::string& problem) {
    std::string origin;
    if (!at.override_text.empty())
      origin = ", --set " + at.override_text;
    else if (at.line > 0)
      origin = ", line " + std::to_string(at.line);
    throw ConfigError(prefix + origin + ": " + problem);
  };

  sdk::ParamSet set;
  for (const auto& [name, value] : raw) {
    const auto spec = std::find(names.begin(), names.end(), name);
    if (spec == names.end()) {
      const std::string list_hint = "; run `orbeez plugins --params " + plugin_name + "` to list them";
      if (names.empty())
        fail(value, "unknown parameter " + in_quotes(name) + ": this plugin takes no parameters");
      const std::string suggestion = nearest_name(name, names);
      fail(value, "unknown parameter " + in_quotes(name) +
                      (suggestion.empty() ? "" : " (did you mean " + in_quotes(suggestion) + "?)") +
                      list_hint);
    }
    sdk::ParamValue typed;
    const std::string problem = convert(specs[spec - names.begin()], value, typed);
    if (!problem.empty()) fail(value, problem);
    set.set(name, std::move(typed));
  }

  for (std::size_t i = 0; i < count; ++i) {
    const sdk::ParamSpec& spec = specs[i];
    if (set.has(spec.name)) continue;
    RawParam default_raw;
    const std::string default_text = spec.default_value ? spec.default_value : "";
    if (!parse_default(spec.default_value, default_raw)) {
      plugin_bug(plugin_name, "the default of " + in_quotes(spec.name) + " (" + in_quotes(default_text) +
                                  ") is not a YAML value");
    }
    sdk::ParamValue typed;
    const std::string problem = convert(spec, default_raw, typed);
    if (!problem.empty())
      plugin_bug(plugin_name, "its default " + in_quotes(default_text) + " fails its own rule: " + problem);
    set.set(spec.name, std::move(typed));
  }
  return set;
}

RawParams with_declared_defaults(const sdk::ParamSpec* specs, std::size_t count, const RawParams& raw) {
  RawParams out = raw;
  for (std::size_t i = 0; i < count && specs; ++i) {
    const sdk::ParamSpec& spec = specs[i];
    if (!spec.name) continue;
    const bool given = std::any_of(raw.begin(), raw.end(), [&](const auto& p) { return p.first == spec.name; });
    RawParam value;
    if (!given && parse_default(spec.default_value, value)) out.emplace_back(spec.name, std::move(value));
  }
  return out;
}

std::string format_param_value(const sdk::ParamValue& value) {
  struct Formatter {
    std::string operator()(bool v) const { return v ? "true" : "false"; }
    std::string operator()(std::int64_t v) const { return std::to_string(v); }
    std::string operator()(double v) const { return format_real(v); }
    std::string operator()(const std::string& v) const { return v; }
    std::string operator()(const std::vector<double>& v) const {
      std::vector<std::string> items;
      for (double x : v) items.push_back(format_real(x));
      return "[" + join(items, ", ") + "]";
    }
  };
  return std::visit(Formatter{}, value);
}

}  // namespace orbeez
