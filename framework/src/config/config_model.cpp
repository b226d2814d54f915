// The RunConfig value type: equality, enum names and the resolved-YAML writer.
#include <algorithm>
#include <thread>

#include <yaml-cpp/yaml.h>

#include "orbeez/framework/config.h"
#include "scalar_text.h"

namespace orbeez {

using config_detail::format_real;

RawParam RawParam::scalar(std::string text, int line) {
  RawParam raw;
  raw.text = std::move(text);
  raw.line = line;
  return raw;
}

RawParam RawParam::list(std::vector<std::string> items, int line) {
  RawParam raw;
  raw.is_list = true;
  raw.items = std::move(items);
  raw.line = line;
  return raw;
}

bool operator==(const RawParam& a, const RawParam& b) {
  if (a.is_list != b.is_list) return false;
  return a.is_list ? a.items == b.items : a.text == b.text;
}

bool operator==(const PluginConfig& a, const PluginConfig& b) {
  return a.plugin == b.plugin && a.params == b.params;
}

bool operator==(const ComputeConfig& a, const ComputeConfig& b) {
  return a.plugin == b.plugin && a.fallback == b.fallback && a.params == b.params;
}

bool operator==(const MapConfig& a, const MapConfig& b) {
  return a.plugin == b.plugin && a.name == b.name && a.compute == b.compute && a.params == b.params;
}

int thread_budget(const PipelineConfig& pipeline) {
  if (pipeline.threads > 0) return static_cast<int>(pipeline.threads);
  return static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
}

bool operator==(const PipelineConfig& a, const PipelineConfig& b) {
  return a.mode == b.mode && a.pace == b.pace && a.keyframe_queue == b.keyframe_queue &&
         a.on_full == b.on_full && a.map_step_ms == b.map_step_ms &&
         a.map_steps_per_keyframe == b.map_steps_per_keyframe && a.train_after_s == b.train_after_s &&
         a.train_after_steps == b.train_after_steps && a.threads == b.threads && a.seed == b.seed &&
         a.map_nice == b.map_nice;
}

bool operator==(const EvaluationConfig& a, const EvaluationConfig& b) {
  return a.enabled == b.enabled && a.render_stride == b.render_stride &&
         a.max_render_frames == b.max_render_frames && a.render_scale == b.render_scale &&
         a.align == b.align && a.rpe_delta_s == b.rpe_delta_s &&
         a.association_max_dt == b.association_max_dt && a.save_renders == b.save_renders &&
         a.render_at_estimate == b.render_at_estimate &&
         a.holdout_every == b.holdout_every && a.progress_at_s == b.progress_at_s &&
         a.progress_frames == b.progress_frames && a.geometry == b.geometry &&
         a.geometry_radius == b.geometry_radius && a.geometry_stride == b.geometry_stride &&
         a.geometry_max_frames == b.geometry_max_frames &&
         a.geometry_voxel == b.geometry_voxel;
}

bool operator==(const OutputConfig& a, const OutputConfig& b) {
  return a.dir == b.dir && a.overwrite == b.overwrite;
}

bool operator==(const LogConfig& a, const LogConfig& b) { return a.level == b.level; }

bool operator==(const SyntheticOptions& a, const SyntheticOptions& b) {
  return a.seed == b.seed && a.frames == b.frames && a.width == b.width && a.height == b.height &&
         a.fps == b.fps && a.fov_x_deg == b.fov_x_deg && a.path == b.path && a.noise_px == b.noise_px;
}

bool same_camera(const sdk::Camera& a, const sdk::Camera& b) {
  return a.model == b.model && a.width == b.width && a.height == b.height && a.fx == b.fx && a.fy == b.fy &&
         a.cx == b.cx && a.cy == b.cy && a.distortion == b.distortion;
}

bool operator==(const DatasetOptions& a, const DatasetOptions& b) {
  const bool cameras_equal =
      a.camera.has_value() == b.camera.has_value() && (!a.camera || same_camera(*a.camera, *b.camera));
  const bool depth_cameras_equal = a.depth_camera.has_value() == b.depth_camera.has_value() &&
                                   (!a.depth_camera || same_camera(*a.depth_camera, *b.depth_camera));
  const bool extrinsics_equal = a.T_color_depth.translation() == b.T_color_depth.translation() &&
                                a.T_color_depth.rotation().coeffs() == b.T_color_depth.rotation().coeffs();
  return depth_cameras_equal && extrinsics_equal && a.format == b.format && a.path == b.path &&
         a.sensor == b.sensor && a.start == b.start &&
         a.stride == b.stride && a.max_frames == b.max_frames && a.depth_scale == b.depth_scale &&
         a.max_depth == b.max_depth && a.association_max_dt == b.association_max_dt && cameras_equal &&
         a.synthetic == b.synthetic;
}

bool operator==(const RunConfig& a, const RunConfig& b) {
  return a.dataset == b.dataset && a.frontend == b.frontend && a.maps == b.maps && a.pipeline == b.pipeline &&
         a.evaluation == b.evaluation && a.output == b.output && a.log == b.log;
}

AlignMode effective_align(AlignMode align, sdk::SensorType sensor) {
  if (align != AlignMode::automatic) return align;
  return sensor == sdk::SensorType::rgbd ? AlignMode::se3 : AlignMode::sim3;
}

const char* to_string(PipelineMode mode) {
  return mode == PipelineMode::realtime ? "realtime" : "sequential";
}

const char* to_string(Pace pace) { return pace == Pace::max ? "max" : "dataset"; }

const char* to_string(QueueFullPolicy policy) { return policy == QueueFullPolicy::block ? "block" : "drop"; }

const char* to_string(AlignMode align) {
  switch (align) {
    case AlignMode::automatic:
      return "auto";
    case AlignMode::se3:
      return "se3";
    case AlignMode::sim3:
      return "sim3";
    case AlignMode::none:
      return "none";
  }
  return "auto";
}

const char* to_string(LogLevel level) {
  switch (level) {
    case LogLevel::trace:
      return "trace";
    case LogLevel::debug:
      return "debug";
    case LogLevel::info:
      return "info";
    case LogLevel::warn:
      return "warn";
    case LogLevel::error:
      return "error";
  }
  return "info";
}

std::vector<std::string> config_dataset_formats() {
  // The built-in names stay valid even if the reader library lists fewer, so a config never
  // becomes unparsable; open_dataset() reports a format it cannot read with its own fix.
  std::vector<std::string> formats = {"tum", "7scenes", "euroc", "kitti", "nerf", "synthetic"};
  for (const std::string& format : dataset_formats()) {
    if (std::find(formats.begin(), formats.end(), format) == formats.end()) formats.push_back(format);
  }
  formats.erase(std::remove(formats.begin(), formats.end(), "auto"), formats.end());
  formats.push_back("auto");
  return formats;
}

std::string param_where(const RunConfig& config, const std::string& section) {
  return "config '" + config.source + "' " + section;
}

namespace {

const char* sensor_name(sdk::SensorType sensor) {
  return sensor == sdk::SensorType::rgbd ? "rgbd" : "monocular";
}

template <typename T>
void emit_entry(YAML::Emitter& out, const char* key, const T& value) {
  out << YAML::Key << key << YAML::Value << value;
}

void emit_real(YAML::Emitter& out, const char* key, double value) {
  emit_entry(out, key, format_real(value));
}

void emit_count(YAML::Emitter& out, const char* key, std::uint64_t value) {
  emit_entry(out, key, std::to_string(value));
}

void emit_params(YAML::Emitter& out, const RawParams& params) {
  out << YAML::Key << "params" << YAML::Value;
  if (params.empty()) {
    out << YAML::Flow << YAML::BeginMap << YAML::EndMap;
    return;
  }
  out << YAML::BeginMap;
  for (const auto& [name, raw] : params) {
    out << YAML::Key << name << YAML::Value;
    if (raw.is_list) {
      out << YAML::Flow << YAML::BeginSeq;
      for (const std::string& item : raw.items) out << item;
      out << YAML::EndSeq;
    } else {
      out << raw.text;
    }
  }
  out << YAML::EndMap;
}

}  // namespace

std::string to_yaml(const RunConfig& c) {
  YAML::Emitter out;
  out << YAML::BeginMap;

  const DatasetOptions& d = c.dataset;
  out << YAML::Key << "dataset" << YAML::Value << YAML::BeginMap;
  emit_entry(out, "format", d.format);
  if (!d.path.empty()) emit_entry(out, "path", d.path);
  emit_entry(out, "sensor", sensor_name(d.sensor));
  emit_count(out, "start", d.start);
  emit_count(out, "stride", d.stride);
  emit_count(out, "max_frames", d.max_frames);
  emit_real(out, "depth_scale", d.depth_scale);
  emit_real(out, "max_depth", d.max_depth);
  emit_real(out, "association_max_dt", d.association_max_dt);
  const auto emit_camera = [&out](const char* key, const sdk::Camera& cam) {
    out << YAML::Key << key << YAML::Value << YAML::BeginMap;
    emit_entry(out, "model", cam.model == sdk::CameraModel::pinhole_radtan ? "pinhole_radtan" : "pinhole");
    emit_entry(out, "width", cam.width);
    emit_entry(out, "height", cam.height);
    emit_real(out, "fx", cam.fx);
    emit_real(out, "fy", cam.fy);
    emit_real(out, "cx", cam.cx);
    emit_real(out, "cy", cam.cy);
    out << YAML::Key << "distortion" << YAML::Value << YAML::Flow << YAML::BeginSeq;
    for (double k : cam.distortion) out << format_real(k);
    out << YAML::EndSeq << YAML::EndMap;
  };
  if (d.camera) emit_camera("camera", *d.camera);
  if (d.depth_camera) {
    emit_camera("depth_camera", *d.depth_camera);
    const Eigen::Vector3d& t = d.T_color_depth.translation();
    const Eigen::Quaterniond& q = d.T_color_depth.rotation();
    out << YAML::Key << "T_color_depth" << YAML::Value << YAML::Flow << YAML::BeginSeq;
    for (double v : {t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()}) out << format_real(v);
    out << YAML::EndSeq;
  }
  const SyntheticOptions& s = d.synthetic;
  out << YAML::Key << "synthetic" << YAML::Value << YAML::BeginMap;
  emit_count(out, "seed", s.seed);
  emit_count(out, "frames", s.frames);
  emit_entry(out, "width", s.width);
  emit_entry(out, "height", s.height);
  emit_real(out, "fps", s.fps);
  emit_real(out, "fov_x_deg", s.fov_x_deg);
  emit_entry(out, "path", s.path);
  emit_real(out, "noise_px", s.noise_px);
  out << YAML::EndMap << YAML::EndMap;

  out << YAML::Key << "frontend" << YAML::Value << YAML::BeginMap;
  emit_entry(out, "plugin", c.frontend.plugin);
  emit_params(out, c.frontend.params);
  out << YAML::EndMap;

  out << YAML::Key << "maps" << YAML::Value;
  if (c.maps.empty()) {
    out << YAML::Flow << YAML::BeginSeq << YAML::EndSeq;
  } else {
    out << YAML::BeginSeq;
    for (const MapConfig& map : c.maps) {
      out << YAML::BeginMap;
      emit_entry(out, "plugin", map.plugin);
      emit_entry(out, "name", map.name);
      if (map.compute.requested()) {
        out << YAML::Key << "compute" << YAML::Value << YAML::BeginMap;
        emit_entry(out, "plugin", map.compute.plugin);
        if (!map.compute.fallback.empty()) emit_entry(out, "fallback", map.compute.fallback);
        emit_params(out, map.compute.params);
        out << YAML::EndMap;
      }
      emit_params(out, map.params);
      out << YAML::EndMap;
    }
    out << YAML::EndSeq;
  }

  const PipelineConfig& p = c.pipeline;
  out << YAML::Key << "pipeline" << YAML::Value << YAML::BeginMap;
  emit_entry(out, "mode", to_string(p.mode));
  emit_entry(out, "pace", to_string(p.pace));
  emit_count(out, "keyframe_queue", p.keyframe_queue);
  emit_entry(out, "on_full", to_string(p.on_full));
  emit_real(out, "map_step_ms", p.map_step_ms);
  emit_count(out, "map_steps_per_keyframe", p.map_steps_per_keyframe);
  emit_real(out, "train_after_s", p.train_after_s);
  emit_count(out, "train_after_steps", p.train_after_steps);
  emit_count(out, "threads", p.threads);
  emit_count(out, "seed", p.seed);
  emit_count(out, "map_nice", static_cast<std::uint64_t>(p.map_nice));
  out << YAML::EndMap;

  const EvaluationConfig& e = c.evaluation;
  out << YAML::Key << "evaluation" << YAML::Value << YAML::BeginMap;
  emit_entry(out, "enabled", e.enabled ? "true" : "false");
  emit_count(out, "render_stride", e.render_stride);
  emit_count(out, "max_render_frames", e.max_render_frames);
  emit_real(out, "render_scale", e.render_scale);
  emit_entry(out, "align", to_string(e.align));
  emit_real(out, "rpe_delta_s", e.rpe_delta_s);
  emit_real(out, "association_max_dt", e.association_max_dt);
  emit_count(out, "save_renders", e.save_renders);
  emit_entry(out, "render_at_estimate", e.render_at_estimate ? "true" : "false");
  emit_count(out, "holdout_every", e.holdout_every);
  out << YAML::Key << "progress_at_s" << YAML::Value << YAML::Flow << YAML::BeginSeq;
  for (double t : e.progress_at_s) out << format_real(t);
  out << YAML::EndSeq;
  emit_count(out, "progress_frames", e.progress_frames);
  emit_entry(out, "geometry", e.geometry ? "true" : "false");
  emit_real(out, "geometry_radius", e.geometry_radius);
  emit_count(out, "geometry_stride", e.geometry_stride);
  emit_count(out, "geometry_max_frames", e.geometry_max_frames);
  emit_real(out, "geometry_voxel", e.geometry_voxel);
  out << YAML::EndMap;

  out << YAML::Key << "output" << YAML::Value << YAML::BeginMap;
  emit_entry(out, "dir", c.output.dir);
  emit_entry(out, "overwrite", c.output.overwrite ? "true" : "false");
  out << YAML::EndMap;

  out << YAML::Key << "log" << YAML::Value << YAML::BeginMap;
  emit_entry(out, "level", to_string(c.log.level));
  out << YAML::EndMap;

  out << YAML::EndMap;
  return std::string(out.c_str()) + "\n";
}

}  // namespace orbeez
