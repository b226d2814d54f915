// Strict parser of the run config: YAML text + --set overrides -> RunConfig.
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <set>
#include <sstream>

#include <yaml-cpp/yaml.h>

#include "orbeez/framework/config.h"
#include "orbeez/framework/text.h"
#include "scalar_text.h"

namespace orbeez {
namespace {

namespace fs = std::filesystem;
using config_detail::parse_bool;
using config_detail::parse_int;
using config_detail::parse_real;
using config_detail::parse_uint;

constexpr std::int64_t kMaxCount = std::numeric_limits<std::int64_t>::max();
constexpr double kInf = std::numeric_limits<double>::infinity();

std::string in_quotes(const std::string& text) { return "'" + text + "'"; }

// An allowed interval of real numbers, with open or closed ends; infinite ends mean unbounded.
struct RealRange {
  double min = -kInf;
  bool min_open = false;
  double max = kInf;
  bool max_open = false;

  bool contains(double v) const {
    const bool above = min_open ? v > min : v >= min;
    const bool below = max_open ? v < max : v <= max;
    return above && below;
  }
  std::string describe() const {
    using config_detail::format_real;
    if (std::isinf(min) && std::isinf(max)) return "";
    if (std::isinf(max)) return std::string(min_open ? " > " : " >= ") + format_real(min);
    if (std::isinf(min)) return std::string(max_open ? " < " : " <= ") + format_real(max);
    return std::string(" in ") + (min_open ? "(" : "[") + format_real(min) + ", " + format_real(max) +
           (max_open ? ")" : "]");
  }
};

RealRange at_least(double min) { return {min, false, kInf, false}; }
RealRange above(double min) { return {min, true, kInf, false}; }
const RealRange kAnyReal{};

std::string describe_int_range(std::int64_t min, std::int64_t max) {
  if (max == kMaxCount)
    return min == std::numeric_limits<std::int64_t>::min() ? "" : " >= " + std::to_string(min);
  return " in [" + std::to_string(min) + ", " + std::to_string(max) + "]";
}

// "maps[0].params" style paths: "maps.0.params" and "maps[0].params" both split into
// {"maps", "0", "params"}. Returns false on an empty segment or an unclosed bracket.
bool split_key_path(const std::string& path, std::vector<std::string>& segments) {
  segments.clear();
  std::string current;
  bool after_bracket = false;  // "maps[0].x": the '.' after ']' does not end an empty segment
  for (std::size_t i = 0; i < path.size(); ++i) {
    const char c = path[i];
    if (c == '.') {
      if (current.empty() && !after_bracket) return false;
      if (!current.empty()) segments.push_back(current);
      current.clear();
      after_bracket = false;
    } else if (c == '[') {
      if (current.empty() && segments.empty()) return false;
      if (!current.empty()) segments.push_back(current);
      current.clear();
      const std::size_t close = path.find(']', i);
      if (close == std::string::npos || close == i + 1) return false;
      const std::string index = path.substr(i + 1, close - i - 1);
      if (index.find_first_not_of("0123456789") != std::string::npos) return false;
      segments.push_back(index);
      i = close;
      after_bracket = true;
      if (i + 1 < path.size() && path[i + 1] != '.' && path[i + 1] != '[') return false;
    } else if (c == ']') {
      return false;
    } else {
      current += c;
      after_bracket = false;
    }
  }
  if (current.empty() && !after_bracket) return false;
  if (!current.empty()) segments.push_back(current);
  return !segments.empty();
}

bool is_index(const std::string& segment) {
  return !segment.empty() && segment.find_first_not_of("0123456789") == std::string::npos;
}

std::string trim(const std::string& s) {
  const std::size_t b = s.find_first_not_of(" \t");
  if (b == std::string::npos) return "";
  const std::size_t e = s.find_last_not_of(" \t");
  return s.substr(b, e - b + 1);
}

const char* node_kind(const YAML::Node& node) {
  if (node.IsSequence()) return "a list";
  if (node.IsMap()) return "a map";
  if (node.IsNull()) return "nothing";
  return "a value";
}

class Parser {
 public:
  Parser(std::string source, std::string base_dir)
      : source_(std::move(source)), base_dir_(std::move(base_dir)) {}

  // --- overrides -------------------------------------------------------------------------------

  void apply_override(YAML::Node& root, const std::string& text) {
    const std::size_t eq = text.find('=');
    const std::string key = eq == std::string::npos ? "" : trim(text.substr(0, eq));
    std::vector<std::string> segments;
    if (eq == std::string::npos || key.empty() || !split_key_path(key, segments)) {
      throw ConfigError("config '" + source_ + "': --set '" + text +
                        "' is malformed; expected KEY.PATH=VALUE, e.g. --set pipeline.mode=realtime or "
                        "--set maps.0.params.voxel_size=0.05");
    }
    YAML::Node value;
    try {
      value = YAML::Load(text.substr(eq + 1));
    } catch (const YAML::Exception& e) {
      throw ConfigError("config '" + source_ + "': --set '" + text + "': the value is not valid YAML (" +
                        e.msg + "); quote it if it is text, e.g. --set " + key + "='\"...\"'");
    }

    YAML::Node current = root;  // copies of a Node refer to the same node
    std::string walked;
    for (std::size_t i = 0; i < segments.size(); ++i) {
      const std::string& segment = segments[i];
      const bool last = i + 1 == segments.size();
      const std::string here = walked.empty() ? segment : walked + "." + segment;
      YAML::Node next;
      bool created = false;
      // A missing or empty key followed by an index ("maps.0.plugin=x" without maps) is a list.
      if (current.IsSequence() || (current.IsNull() && is_index(segment))) {
        const std::optional<std::uint64_t> index = parse_uint(segment);
        if (!is_index(segment) || !index) {
          throw ConfigError("config '" + source_ + "': --set '" + text + "': '" + walked +
                            "' is a list, so the next part of the key must be an index such as " + walked +
                            ".0 (got '" + segment + "')");
        }
        if (*index > current.size()) {
          throw ConfigError("config '" + source_ + "': --set '" + text + "': '" + walked + "' has " +
                            std::to_string(current.size()) + " entries; use an index from 0 to " +
                            std::to_string(current.size()) + " (the last one adds an entry)");
        }
        if (*index == current.size()) {
          current.push_back(last ? value : YAML::Node(YAML::NodeType::Map));
          created = true;
        } else if (last) {
          current[static_cast<std::size_t>(*index)] = value;
        }
        next = current[static_cast<std::size_t>(*index)];
      } else if (current.IsMap() || current.IsNull() || !current.IsDefined()) {
        // A key with no value ("params:") becomes a section when something is set below it.
        if (last) {
          current[segment] = value;
        } else if (!current[segment].IsDefined()) {
          const bool list = is_index(segments[i + 1]);
          current[segment] = YAML::Node(list ? YAML::NodeType::Sequence : YAML::NodeType::Map);
          created = true;
        }
        next = current[segment];
      } else {
        throw ConfigError("config '" + source_ + "': --set '" + text + "': '" + walked +
                          "' holds a single value, so it has no key '" + segment + "'");
      }
      // Sections the override had to create have no line in the file; errors in them (an unknown
      // key, say) then point at the --set instead.
      if (!last && created) note_override(next, text, false);
      current.reset(next);
      walked = here;
    }
    note_override(value, text, true);
  }

  // --- messages --------------------------------------------------------------------------------

  // " line 4", " (--set a.b=c)" or "" for a node, as it goes after "config 'x.yaml'".
  std::string location(const YAML::Node& node) const {
    if (const std::string* text = override_of(node)) return " (--set " + *text + ")";
    if (node.IsDefined() && node.Mark().line >= 0) return " line " + std::to_string(node.Mark().line + 1);
    return "";
  }

  [[noreturn]] void fail(const YAML::Node& at, const std::string& problem) const {
    throw ConfigError("config '" + source_ + "'" + location(at) + ": " + problem);
  }
  [[noreturn]] void fail(const std::string& problem) const {
    throw ConfigError("config '" + source_ + "': " + problem);
  }

  RawParam raw_origin(RawParam raw, const YAML::Node& node) const {
    if (const std::string* text = override_of(node)) {
      raw.override_text = *text;
      raw.line = 0;
    } else if (node.Mark().line >= 0) {
      raw.line = node.Mark().line + 1;
    }
    return raw;
  }

  // --- sections --------------------------------------------------------------------------------

  // A YAML map with a fixed set of keys; the constructor rejects unknown and duplicate keys.
  class Section {
   public:
    Section(const Parser& parser, const YAML::Node& node, std::string path, std::vector<std::string> keys)
        : parser_(parser), node_(node), path_(std::move(path)), keys_(std::move(keys)) {
      if (node_.IsDefined() && !node_.IsNull() && !node_.IsMap()) {
        parser_.fail(node_, in_quotes(path_) + " must be a section of keys (" + join(keys_, ", ") +
                                "), not " + node_kind(node_));
      }
      if (!node_.IsMap()) return;
      std::set<std::string> seen;
      for (auto it = node_.begin(); it != node_.end(); ++it) {
        const YAML::Node key = it->first;
        const YAML::Node at = key.Mark().line >= 0 ? key : it->second;
        if (!key.IsScalar()) parser_.fail(at, "a key inside " + in_quotes(path_) + " is not a plain name");
        const std::string name = key.Scalar();
        if (!seen.insert(name).second) {
          parser_.fail(at, "duplicate key " + in_quotes(key_path(name)) + "; keep only one of them");
        }
        if (std::find(keys_.begin(), keys_.end(), name) == keys_.end()) {
          const std::string suggestion = nearest_name(name, keys_);
          std::string problem = "unknown key " + in_quotes(key_path(name));
          if (!suggestion.empty())
            problem += " (did you mean " + in_quotes(key_path(suggestion)) + "?)";
          else
            problem += " (valid keys" + std::string(path_.empty() ? "" : " in " + in_quotes(path_)) + ": " +
                       join(keys_, ", ") + ")";
          parser_.fail(at, problem);
        }
        entries_.push_back({name, key, it->second});
      }
    }

    // The value of `key`, or an undefined node when absent.
    YAML::Node get(const std::string& key) const {
      for (const Entry& entry : entries_)
        if (entry.name == key) return entry.value;
      return YAML::Node(YAML::NodeType::Undefined);
    }
    // The key's own node (for its line), or an undefined node when absent.
    YAML::Node key_node(const std::string& key) const {
      for (const Entry& entry : entries_)
        if (entry.name == key) return entry.key;
      return YAML::Node(YAML::NodeType::Undefined);
    }
    bool has(const std::string& key) const { return get(key).IsDefined(); }
    const YAML::Node& node() const { return node_; }
    std::string key_path(const std::string& key) const { return path_.empty() ? key : path_ + "." + key; }

   private:
    const Parser& parser_;
    YAML::Node node_;
    std::string path_;
    std::vector<std::string> keys_;
    struct Entry {
      std::string name;
      YAML::Node key;
      YAML::Node value;
    };
    std::vector<Entry> entries_;
  };

  // Where to point for a key written without a value: yaml-cpp marks the empty value at the
  // start of the next line, so the key's own line is the useful one (unless a --set emptied it).
  YAML::Node empty_value_blame(const YAML::Node& key, const YAML::Node& value) const {
    if (override_of(value) || !key.IsDefined() || key.Mark().line < 0) return value;
    return key;
  }

  // The scalar text of `key`; false when absent (after failing if it is required).
  bool scalar(const Section& s, const std::string& key, std::string& text, YAML::Node& node, bool required,
              const std::string& hint = "") const {
    node = s.get(key);
    if (!node.IsDefined()) {
      if (required)
        fail("missing required key " + in_quotes(s.key_path(key)) + (hint.empty() ? "" : "; " + hint));
      return false;
    }
    if (node.IsNull()) {
      fail(empty_value_blame(s.key_node(key), node),
           in_quotes(s.key_path(key)) + " has no value; " +
               (hint.empty() ? "give it one or remove the key to use the default" : hint));
    }
    if (!node.IsScalar()) {
      fail(node, in_quotes(s.key_path(key)) + " must be a single value, not " + node_kind(node) +
                     (hint.empty() ? "" : "; " + hint));
    }
    text = node.Scalar();
    return true;
  }

  void read_string(const Section& s, const std::string& key, std::string& out, bool required = false,
                   const std::string& hint = "") const {
    std::string text;
    YAML::Node node;
    if (!scalar(s, key, text, node, required, hint)) return;
    if (text.empty())
      fail(node, in_quotes(s.key_path(key)) + " must not be empty" + (hint.empty() ? "" : "; " + hint));
    out = text;
  }

  template <typename Int>
  void read_int(const Section& s, const std::string& key, Int& out, std::int64_t min,
                std::int64_t max = kMaxCount) const {
    std::string text;
    YAML::Node node;
    if (!scalar(s, key, text, node, false)) return;
    const std::optional<std::int64_t> value = parse_int(text);
    if (!value || *value < min || *value > max) {
      fail(node, in_quotes(s.key_path(key)) + " must be an integer" + describe_int_range(min, max) +
                     " (got " + in_quotes(text) + ")");
    }
    out = static_cast<Int>(*value);
  }

  void read_seed(const Section& s, const std::string& key, std::uint64_t& out) const {
    std::string text;
    YAML::Node node;
    if (!scalar(s, key, text, node, false)) return;
    const std::optional<std::uint64_t> value = parse_uint(text);
    if (!value)
      fail(node, in_quotes(s.key_path(key)) + " must be an integer >= 0 (got " + in_quotes(text) + ")");
    out = *value;
  }

  void read_real(const Section& s, const std::string& key, double& out, const RealRange& range) const {
    std::string text;
    YAML::Node node;
    if (!scalar(s, key, text, node, false)) return;
    const std::optional<double> value = parse_real(text);
    if (!value || !range.contains(*value)) {
      fail(node, in_quotes(s.key_path(key)) + " must be a number" + range.describe() + " (got " +
                     in_quotes(text) + ")");
    }
    out = *value;
  }

  void read_bool(const Section& s, const std::string& key, bool& out) const {
    std::string text;
    YAML::Node node;
    if (!scalar(s, key, text, node, false)) return;
    const std::optional<bool> value = parse_bool(text);
    if (!value)
      fail(node, in_quotes(s.key_path(key)) + " must be true or false (got " + in_quotes(text) + ")");
    out = *value;
  }

  // Fails naming the allowed values (and the closest one) when `text` is not among them.
  void check_choice(const YAML::Node& node, const std::string& path, const std::string& text,
                    const std::vector<std::string>& names) const {
    if (std::find(names.begin(), names.end(), text) != names.end()) return;
    const std::string suggestion = nearest_name(text, names);
    fail(node, in_quotes(path) + " must be one of " + join(names, ", ") + " (got " + in_quotes(text) +
                   (suggestion.empty() ? "" : "; did you mean " + in_quotes(suggestion) + "?") + ")");
  }

  template <typename Enum>
  void read_enum(const Section& s, const std::string& key, Enum& out,
                 const std::vector<std::pair<std::string, Enum>>& table) const {
    std::string text;
    YAML::Node node;
    if (!scalar(s, key, text, node, false)) return;
    std::vector<std::string> names;
    for (const auto& [name, value] : table) {
      if (name == text) {
        out = value;
        return;
      }
      names.push_back(name);
    }
    check_choice(node, s.key_path(key), text, names);
  }

  // --- the schema ------------------------------------------------------------------------------

  RunConfig parse(const YAML::Node& root) const {
    if (root.IsDefined() && !root.IsNull() && !root.IsMap()) {
      fail(root,
           "the file must be a map of sections (dataset:, frontend:, maps:, pipeline:, evaluation:, "
           "output:, log:), not " +
               std::string(node_kind(root)));
    }
    const Section top(*this, root, "",
                      {"dataset", "frontend", "maps", "pipeline", "evaluation", "output", "log"});
    RunConfig config;
    config.source = source_;
    for (const char* required : {"dataset", "frontend", "output"}) {
      if (!top.has(required)) fail("missing required key " + in_quotes(required));
    }
    parse_dataset(top.get("dataset"), config.dataset);
    config.frontend = parse_frontend(top.get("frontend"));
    config.maps = parse_maps(top.get("maps"));
    parse_pipeline(top.get("pipeline"), config.pipeline);
    parse_evaluation(top.get("evaluation"), config.evaluation);
    parse_output(top.get("output"), config.output);
    const Section log(*this, top.get("log"), "log", {"level"});
    read_enum<LogLevel>(log, "level", config.log.level,
                        {{"trace", LogLevel::trace},
                         {"debug", LogLevel::debug},
                         {"info", LogLevel::info},
                         {"warn", LogLevel::warn},
                         {"error", LogLevel::error}});
    return config;
  }

 private:
  void parse_dataset(const YAML::Node& node, DatasetOptions& d) const {
    const Section s(*this, node, "dataset",
                    {"format", "path", "sensor", "start", "stride", "max_frames", "depth_scale", "max_depth",
                     "association_max_dt", "camera", "depth_camera", "T_color_depth", "synthetic"});
    const std::vector<std::string> formats = config_dataset_formats();
    std::string text;
    YAML::Node at;
    scalar(s, "format", text, at, true, "set it to one of " + join(formats, ", "));
    check_choice(at, "dataset.format", text, formats);
    d.format = text;

    const bool synthetic = d.format == "synthetic";
    if (scalar(s, "path", text, at, !synthetic,
               "set it to the dataset's folder (relative to the config file)")) {
      if (text.empty()) fail(at, "'dataset.path' must not be empty; set it to the dataset's folder");
      d.path = resolve_path(text);
    }
    read_enum<sdk::SensorType>(s, "sensor", d.sensor,
                               {{"monocular", sdk::SensorType::monocular}, {"rgbd", sdk::SensorType::rgbd}});
    read_int(s, "start", d.start, 0);
    read_int(s, "stride", d.stride, 1);
    read_int(s, "max_frames", d.max_frames, 0);
    read_real(s, "depth_scale", d.depth_scale, at_least(0));
    read_real(s, "max_depth", d.max_depth, at_least(0));
    read_real(s, "association_max_dt", d.association_max_dt, above(0));
    const YAML::Node camera = s.get("camera");
    if (camera.IsDefined() && !camera.IsNull()) d.camera = parse_camera(camera, "dataset.camera");
    const YAML::Node depth_camera = s.get("depth_camera");
    if (depth_camera.IsDefined() && !depth_camera.IsNull())
      d.depth_camera = parse_camera(depth_camera, "dataset.depth_camera");
    const YAML::Node extrinsic = s.get("T_color_depth");
    if (extrinsic.IsDefined() && !extrinsic.IsNull()) {
      const std::string expected =
          "'dataset.T_color_depth' must be a list of 7 numbers [tx, ty, tz, qx, qy, qz, qw] (metres; maps "
          "depth-camera points into the colour camera)";
      if (!extrinsic.IsSequence() || extrinsic.size() != 7) fail(extrinsic, expected);
      const std::vector<double> v = number_entries(extrinsic, expected);
      const Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
      if (!(std::abs(q.norm() - 1.0) < 1e-3))
        fail(extrinsic, "'dataset.T_color_depth' quaternion [qx, qy, qz, qw] must have unit norm");
      d.T_color_depth = sdk::SE3(q.normalized(), Eigen::Vector3d(v[0], v[1], v[2]));
      if (!depth_camera.IsDefined() || depth_camera.IsNull())
        fail(extrinsic, "'dataset.T_color_depth' needs 'dataset.depth_camera' (the depth images' intrinsics)");
    }
    parse_synthetic(s.get("synthetic"), d.synthetic);
  }

  // The entries of a YAML sequence as numbers; the first that is not one fails with `expected`
  // and its index. The caller has checked that `node` is a sequence of the right length.
  std::vector<double> number_entries(const YAML::Node& node, const std::string& expected) const {
    std::vector<double> values;
    for (std::size_t i = 0; i < node.size(); ++i) {
      const YAML::Node item = node[i];
      const std::optional<double> value = item.IsScalar() ? parse_real(item.Scalar()) : std::nullopt;
      if (!value) fail(item, expected + " (entry " + std::to_string(i) + " is not a number)");
      values.push_back(*value);
    }
    return values;
  }

  sdk::Camera parse_camera(const YAML::Node& node, const std::string& key) const {
    const Section s(*this, node, key,
                    {"model", "width", "height", "fx", "fy", "cx", "cy", "distortion"});
    for (const char* required : {"width", "height", "fx", "fy", "cx", "cy"}) {
      if (!s.has(required)) {
        fail(node, "missing required key " + in_quotes(s.key_path(required)) +
                       "; a camera needs width, height, fx, fy, cx and cy");
      }
    }
    sdk::Camera c;
    read_enum<sdk::CameraModel>(
        s, "model", c.model,
        {{"pinhole", sdk::CameraModel::pinhole}, {"pinhole_radtan", sdk::CameraModel::pinhole_radtan}});
    read_int(s, "width", c.width, 1, std::numeric_limits<int>::max());
    read_int(s, "height", c.height, 1, std::numeric_limits<int>::max());
    read_real(s, "fx", c.fx, above(0));
    read_real(s, "fy", c.fy, above(0));
    read_real(s, "cx", c.cx, kAnyReal);
    read_real(s, "cy", c.cy, kAnyReal);
    const YAML::Node distortion = s.get("distortion");
    if (distortion.IsDefined()) {
      const std::string expected =
          "'" + key + ".distortion' must be a list of 4 or 5 numbers [k1, k2, p1, p2(, k3)]";
      if (!distortion.IsSequence() || (distortion.size() != 4 && distortion.size() != 5)) {
        fail(distortion, expected + " (got " +
                             (distortion.IsSequence() ? std::to_string(distortion.size()) + " entries"
                                                      : node_kind(distortion)) +
                             ")");
      }
      const std::vector<double> k = number_entries(distortion, expected);
      std::copy(k.begin(), k.end(), c.distortion.begin());
      if (distortion.size() == 4) c.distortion[4] = 0.0;
    }
    return c;
  }

  void parse_synthetic(const YAML::Node& node, SyntheticOptions& o) const {
    const Section s(*this, node, "dataset.synthetic",
                    {"seed", "frames", "width", "height", "fps", "fov_x_deg", "path", "noise_px"});
    read_seed(s, "seed", o.seed);
    read_int(s, "frames", o.frames, 1);
    read_int(s, "width", o.width, 1, std::numeric_limits<int>::max());
    read_int(s, "height", o.height, 1, std::numeric_limits<int>::max());
    read_real(s, "fps", o.fps, above(0));
    read_real(s, "fov_x_deg", o.fov_x_deg, RealRange{0, true, 180, true});
    std::string path;
    YAML::Node at;
    if (scalar(s, "path", path, at, false)) {
      check_choice(at, "dataset.synthetic.path", path, {"orbit", "sweep"});
      o.path = path;
    }
    read_real(s, "noise_px", o.noise_px, at_least(0));
  }

  PluginConfig parse_frontend(const YAML::Node& node) const {
    const Section s(*this, node, "frontend", {"plugin", "params"});
    PluginConfig frontend;
    read_string(s, "plugin", frontend.plugin, true, "run `orbeez plugins` to list the installed front ends");
    frontend.params = parse_params(s.get("params"), "frontend.params");
    return frontend;
  }

  std::vector<MapConfig> parse_maps(const YAML::Node& node) const {
    std::vector<MapConfig> maps;
    if (!node.IsDefined() || node.IsNull()) return maps;
    if (!node.IsSequence()) {
      fail(node, "'maps' must be a list, one entry per map (\"- plugin: points_map\"), not " +
                     std::string(node_kind(node)));
    }
    for (std::size_t i = 0; i < node.size(); ++i) {
      const std::string path = "maps[" + std::to_string(i) + "]";
      const YAML::Node item = node[i];
      if (item.IsScalar()) {
        fail(item, in_quotes(path) + " must be a section; write \"- plugin: " + item.Scalar() + "\"");
      }
      const Section s(*this, item, path, {"plugin", "name", "compute", "params"});
      MapConfig map;
      if (!s.has("plugin"))
        fail(item, "missing required key " + in_quotes(path + ".plugin") +
                       "; run `orbeez plugins` to list the installed maps");
      read_string(s, "plugin", map.plugin, true);
      map.name = map.plugin;
      std::string name;
      YAML::Node at;
      if (scalar(s, "name", name, at, false)) {
        const bool valid = !name.empty() &&
                           name.find_first_not_of(
                               "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"
                               "0123456789_.-") == std::string::npos &&
                           name != "." && name != "..";
        // Map names become file and folder names in the run's output.
        if (!valid)
          fail(at, in_quotes(path + ".name") + " must be letters, digits, '_', '-' or '.' (got " +
                       in_quotes(name) + ")");
        map.name = name;
      }
      for (std::size_t j = 0; j < maps.size(); ++j) {
        if (maps[j].name == map.name) {
          fail(item, in_quotes(path) + " is named " + in_quotes(map.name) + " like maps[" +
                         std::to_string(j) +
                         "]; map names must be unique, so give one of them another `name:`");
        }
      }
      map.compute = parse_compute(s.get("compute"), path + ".compute");
      map.params = parse_params(s.get("params"), path + ".params");
      maps.push_back(std::move(map));
    }
    return maps;
  }

  ComputeConfig parse_compute(const YAML::Node& node, const std::string& path) const {
    ComputeConfig compute;
    if (!node.IsDefined() || node.IsNull()) return compute;
    if (node.IsScalar()) {
      if (node.Scalar().empty()) fail(node, in_quotes(path) + " must name a compute plugin");
      compute.plugin = node.Scalar();
      return compute;
    }
    if (!node.IsMap()) {
      fail(node, in_quotes(path) +
                     " must be a plugin name or {plugin: NAME, fallback: NAME, params: {...}}, not " +
                     std::string(node_kind(node)));
    }
    const Section s(*this, node, path, {"plugin", "fallback", "params"});
    if (!s.has("plugin")) fail(node, "missing required key " + in_quotes(path + ".plugin"));
    read_string(s, "plugin", compute.plugin, true);
    read_string(s, "fallback", compute.fallback);
    compute.params = parse_params(s.get("params"), path + ".params");
    return compute;
  }

  RawParams parse_params(const YAML::Node& node, const std::string& path) const {
    RawParams params;
    if (!node.IsDefined() || node.IsNull()) return params;
    if (!node.IsMap()) {
      fail(node, in_quotes(path) + " must be a map of parameter names to values, not " +
                     std::string(node_kind(node)));
    }
    for (auto it = node.begin(); it != node.end(); ++it) {
      const YAML::Node key = it->first;
      const YAML::Node value = it->second;
      const YAML::Node key_at = key.Mark().line >= 0 ? key : value;
      if (!key.IsScalar()) fail(key_at, "a parameter name in " + in_quotes(path) + " is not a plain name");
      const std::string name = key.Scalar();
      const std::string where = in_quotes(path + "." + name);
      for (const auto& existing : params) {
        if (existing.first == name) fail(key_at, "duplicate parameter " + where + "; keep only one of them");
      }
      if (value.IsNull()) {
        fail(empty_value_blame(key, value),
             where + " has no value; give it one or remove it to use the plugin's default");
      }
      if (value.IsScalar()) {
        params.emplace_back(name, raw_origin(RawParam::scalar(value.Scalar()), value));
      } else if (value.IsSequence()) {
        std::vector<std::string> items;
        for (std::size_t i = 0; i < value.size(); ++i) {
          if (!value[i].IsScalar()) {
            fail(value[i], where + " must be a list of plain values; entry " + std::to_string(i) + " is " +
                               node_kind(value[i]));
          }
          items.push_back(value[i].Scalar());
        }
        params.emplace_back(name, raw_origin(RawParam::list(std::move(items)), value));
      } else {
        fail(value, where + " must be a value or a list of values, not a map");
      }
    }
    return params;
  }

  void parse_pipeline(const YAML::Node& node, PipelineConfig& p) const {
    const Section s(*this, node, "pipeline",
                    {"mode", "pace", "keyframe_queue", "on_full", "map_step_ms", "map_steps_per_keyframe",
                     "train_after_s", "train_after_steps", "threads", "seed", "map_nice"});
    read_enum<PipelineMode>(s, "mode", p.mode,
                            {{"sequential", PipelineMode::sequential}, {"realtime", PipelineMode::realtime}});
    read_enum<Pace>(s, "pace", p.pace, {{"dataset", Pace::dataset}, {"max", Pace::max}});
    read_int(s, "keyframe_queue", p.keyframe_queue, 1);
    read_enum<QueueFullPolicy>(s, "on_full", p.on_full,
                               {{"drop", QueueFullPolicy::drop}, {"block", QueueFullPolicy::block}});
    read_real(s, "map_step_ms", p.map_step_ms, above(0));
    read_int(s, "map_steps_per_keyframe", p.map_steps_per_keyframe, 0);
    read_real(s, "train_after_s", p.train_after_s, at_least(0));
    read_int(s, "train_after_steps", p.train_after_steps, 0);
    read_int(s, "threads", p.threads, 0, 4096);
    read_seed(s, "seed", p.seed);
    read_int(s, "map_nice", p.map_nice, 0, 19);
  }

  void parse_evaluation(const YAML::Node& node, EvaluationConfig& e) const {
    const Section s(*this, node, "evaluation",
                    {"enabled", "render_stride", "max_render_frames", "render_scale", "align", "rpe_delta_s",
                     "association_max_dt", "save_renders", "render_at_estimate", "holdout_every", "progress_at_s",
                     "progress_frames", "geometry", "geometry_radius", "geometry_stride", "geometry_max_frames",
                     "geometry_voxel"});
    read_bool(s, "enabled", e.enabled);
    read_int(s, "render_stride", e.render_stride, 1);
    read_int(s, "max_render_frames", e.max_render_frames, 0);
    read_real(s, "render_scale", e.render_scale, RealRange{0, true, 1, false});
    read_enum<AlignMode>(s, "align", e.align,
                         {{"auto", AlignMode::automatic},
                          {"se3", AlignMode::se3},
                          {"sim3", AlignMode::sim3},
                          {"none", AlignMode::none}});
    read_real(s, "rpe_delta_s", e.rpe_delta_s, above(0));
    read_real(s, "association_max_dt", e.association_max_dt, above(0));
    read_int(s, "save_renders", e.save_renders, 0);
    read_bool(s, "render_at_estimate", e.render_at_estimate);
    read_int(s, "holdout_every", e.holdout_every, 0);
    if (e.holdout_every == 1) {
      fail(in_quotes(s.key_path("holdout_every")) +
           " is 1, which would hold out every frame; use 0 (off) or N >= 2 (every N-th frame held out)");
    }
    read_int(s, "progress_frames", e.progress_frames, 1);
    read_bool(s, "geometry", e.geometry);
    read_real(s, "geometry_radius", e.geometry_radius, above(0));
    read_int(s, "geometry_stride", e.geometry_stride, 1);
    read_int(s, "geometry_max_frames", e.geometry_max_frames, 0);
    read_real(s, "geometry_voxel", e.geometry_voxel, above(0));
    if (e.geometry_voxel < 1e-4) {
      // Voxel keys hold 21 bits an axis (evaluation.h: VoxelMeans): 0.1 mm voxels span 210 m.
      fail(in_quotes(s.key_path("geometry_voxel")) + " is " + std::to_string(e.geometry_voxel) +
           " m; use at least 0.0001 m (the reference surface's voxel, e.g. 0.01)");
    }
    const YAML::Node at = s.get("progress_at_s");
    if (at.IsDefined() && !at.IsNull()) {
      const std::string expected = "'evaluation.progress_at_s' must be a list of increasing training times in "
                                   "seconds > 0, e.g. [10, 30, 100, 300]";
      if (!at.IsSequence()) fail(at, expected + " (got " + node_kind(at) + ")");
      e.progress_at_s.clear();
      for (std::size_t i = 0; i < at.size(); ++i) {
        const YAML::Node item = at[i];
        const std::optional<double> value = item.IsScalar() ? parse_real(item.Scalar()) : std::nullopt;
        if (!value || !(*value > 0) || !std::isfinite(*value) ||
            (!e.progress_at_s.empty() && *value <= e.progress_at_s.back())) {
          fail(item, expected + " (entry " + std::to_string(i) + ")");
        }
        e.progress_at_s.push_back(*value);
      }
    }
  }

  void parse_output(const YAML::Node& node, OutputConfig& o) const {
    const Section s(*this, node, "output", {"dir", "overwrite"});
    read_string(s, "dir", o.dir, true, "set it to the folder for the run's results, e.g. runs/demo");
    read_bool(s, "overwrite", o.overwrite);
  }

  std::string resolve_path(const std::string& text) const {
    fs::path path(text);
    if (path.is_relative()) {
      const fs::path base = base_dir_.empty() ? fs::current_path() : fs::absolute(fs::path(base_dir_));
      path = base / path;
    }
    std::string normal = path.lexically_normal().string();
    // "a/b/" normalises to "a/b/"; drop the slash so equal folders compare equal.
    while (normal.size() > 1 && normal.back() == '/') normal.pop_back();
    return normal;
  }

  void note_override(const YAML::Node& node, const std::string& text, bool recursive) {
    if (!node.IsDefined()) return;
    overrides_.emplace_back(node, text);
    if (!recursive) return;
    if (node.IsSequence()) {
      for (std::size_t i = 0; i < node.size(); ++i) note_override(node[i], text, true);
    } else if (node.IsMap()) {
      for (auto it = node.begin(); it != node.end(); ++it) {
        note_override(it->first, text, true);
        note_override(it->second, text, true);
      }
    }
  }

  // The --set that produced `node`, or nullptr when it comes from the file. Later overrides win.
  const std::string* override_of(const YAML::Node& node) const {
    if (!node.IsDefined()) return nullptr;
    for (auto it = overrides_.rbegin(); it != overrides_.rend(); ++it) {
      if (it->first.IsDefined() && it->first.is(node)) return &it->second;
    }
    return nullptr;
  }

  std::string source_;
  std::string base_dir_;
  std::vector<std::pair<YAML::Node, std::string>> overrides_;
};

}  // namespace

RunConfig parse_config(const std::string& yaml_text, const std::string& source_name,
                       const std::vector<std::string>& overrides, const std::string& base_dir) {
  Parser parser(source_name, base_dir);
  YAML::Node root;
  try {
    // LoadAll rather than Load: a stray "---" would otherwise silently drop the rest of the file.
    const std::vector<YAML::Node> documents = YAML::LoadAll(yaml_text);
    if (documents.size() > 1) {
      throw ConfigError("config '" + source_name + "' holds " + std::to_string(documents.size()) +
                        " YAML documents (separated by '---'); a run config is a single document");
    }
    if (!documents.empty()) root = documents.front();
  } catch (const YAML::Exception& e) {
    const std::string where = e.mark.is_null() ? ""
                                               : " line " + std::to_string(e.mark.line + 1) + ", column " +
                                                     std::to_string(e.mark.column + 1);
    throw ConfigError("config '" + source_name + "'" + where + ": invalid YAML: " + e.msg +
                      " (check the indentation and brackets around there)");
  }
  // An empty file has no node to attach keys to; overrides may still supply every section.
  if (!overrides.empty() && root.IsNull()) root = YAML::Node(YAML::NodeType::Map);
  for (const std::string& text : overrides) parser.apply_override(root, text);
  return parser.parse(root);
}

RunConfig load_config(const std::string& path, const std::vector<std::string>& overrides) {
  std::error_code error;
  const fs::path file(path);
  const std::string hint = "; pass the path of a run config such as examples/configs/demo.yaml";
  if (!fs::exists(file, error)) throw ConfigError("config file '" + path + "' not found" + hint);
  if (fs::is_directory(file, error)) throw ConfigError("config file '" + path + "' is a folder" + hint);
  std::ifstream in(file, std::ios::binary);
  if (!in.is_open())
    throw ConfigError("config file '" + path + "' could not be opened (check its permissions)");
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) throw ConfigError("config file '" + path + "' could not be read");
  const fs::path base = fs::absolute(file, error).parent_path();
  return parse_config(text.str(), path, overrides, base.string());
}

}  // namespace orbeez
