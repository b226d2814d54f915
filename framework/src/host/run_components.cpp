#include "run_components.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <iomanip>
#include <sstream>

#include <opencv2/imgproc.hpp>
#include <spdlog/spdlog.h>

#include "orbeez/framework/io.h"
#include "orbeez/framework/metrics_json.h"
#include "orbeez/framework/parallel.h"
#include "orbeez/framework/run.h"
#include "orbeez/sdk/file_io.h"

namespace orbeez {
namespace fs = std::filesystem;

void check_status(const sdk::Status& status, const std::string& what) {
  if (!status.is_ok()) throw RunError(what + ": " + status.to_string());
}

sdk::ParamSet plugin_params(const Registry& registry, const std::string& plugin, sdk::PluginKind kind,
                            const RawParams& raw, const std::string& where) {
  const PluginInfo& info = registry.require(plugin, kind);
  const auto specs = info.param_specs();
  return validate_params(info.name, specs.data(), specs.size(), raw, where);
}

namespace {

// Tries the requested backend, then the fallback; the first that configures wins.
void attach_compute(MapInstance& instance, const MapConfig& map_config, const RunConfig& config,
                    const Registry& registry, const std::string& dir, int threads, const std::atomic<bool>* stop,
                    const std::string& where) {
  std::vector<std::string> candidates{map_config.compute.plugin};
  if (!map_config.compute.fallback.empty()) candidates.push_back(map_config.compute.fallback);
  std::string first_failure;
  for (std::size_t i = 0; i < candidates.size(); ++i) {
    const std::string& name = candidates[i];
    const bool last = i + 1 == candidates.size();
    try {
      auto context = std::make_unique<HostContextImpl>(
          name, dir, threads, plugin_seed(config.pipeline.seed, "compute:" + instance.name),
          config.pipeline.mode == PipelineMode::sequential, stop);
      auto backend = registry.create_compute(name);
      // The fallback is configured with its own defaults: the params belong to the requested
      // backend, whose parameter names may not exist in the fallback.
      const sdk::ParamSet params =
          i == 0 ? plugin_params(registry, name, sdk::PluginKind::compute, map_config.compute.params, where + ".compute")
                 : plugin_params(registry, name, sdk::PluginKind::compute, {}, where + ".compute.fallback");
      const sdk::Status status = backend->configure(params, *context);
      if (!status.is_ok()) {
        (void)backend->stop();  // the lifecycle promise holds for a refused candidate too
        if (last) throw RunError(where + ".compute '" + name + "' configure: " + status.to_string());
        first_failure = status.to_string();
        continue;
      }
      check_status(backend->start(), where + ".compute '" + name + "' start");
      if (i > 0) {
        spdlog::warn("map '{}': compute backend '{}' is unavailable ({}); falling back to '{}'", instance.name,
                     candidates[0], first_failure, name);
      }
      instance.compute_plugin = name;
      instance.compute_context = std::move(context);
      instance.compute = std::move(backend);
      const PluginInfo* info = registry.find(name);
      instance.compute_view =
          std::make_unique<VersionedCompute>(*instance.compute, name, info ? info->sdk_minor : 0u);
      return;
    } catch (const RegistryError& e) {
      if (last) throw RunError(where + ".compute: " + e.what());
      first_failure = e.what();
    }
  }
}

}  // namespace

void create_maps(const RunConfig& config, const Registry& registry, const std::string& output_dir,
                 int threads_per_map, const std::atomic<bool>* stop_flag,
                 std::vector<std::unique_ptr<MapInstance>>& maps) {
  for (std::size_t i = 0; i < config.maps.size(); ++i) {
    const MapConfig& mc = config.maps[i];
    const std::string where = "maps[" + std::to_string(i) + "]";
    maps.push_back(std::make_unique<MapInstance>());
    MapInstance& instance = *maps.back();
    instance.name = map_name(mc);
    instance.plugin = mc.plugin;
    instance.dir = output_dir + "/maps/" + instance.name;
    ensure_writable_dir(instance.dir);
    instance.map = registry.create_map(mc.plugin);  // first: names an unknown plugin best
    if (const PluginInfo* info = registry.find(mc.plugin)) instance.sdk_minor = info->sdk_minor;
    const sdk::ParamSet params =
        plugin_params(registry, mc.plugin, sdk::PluginKind::map, mc.params, param_where(config, where));
    if (mc.compute.requested()) {
      attach_compute(instance, mc, config, registry, instance.dir, threads_per_map, stop_flag,
                     param_where(config, where));
    }
    instance.context = std::make_unique<HostContextImpl>(instance.name, instance.dir, threads_per_map,
                                                         plugin_seed(config.pipeline.seed, "map:" + instance.name),
                                                         config.pipeline.mode == PipelineMode::sequential, stop_flag);
    instance.context->set_compute_backend(instance.compute_view.get());
    check_status(instance.map->configure(params, *instance.context), "map '" + instance.name + "' configure");
    check_status(instance.map->start(), "map '" + instance.name + "' start");
  }
}

RunConfig with_plugin_defaults(const RunConfig& config, const Registry& registry) {
  RunConfig resolved = config;
  const auto complete = [&](const std::string& plugin, RawParams& raw) {
    if (const PluginInfo* info = registry.find(plugin)) {
      const auto specs = info->param_specs();
      raw = with_declared_defaults(specs.data(), specs.size(), raw);
    }
  };
  complete(resolved.frontend.plugin, resolved.frontend.params);
  for (MapConfig& m : resolved.maps) {
    complete(m.plugin, m.params);
    if (m.compute.requested()) complete(m.compute.plugin, m.compute.params);
  }
  return resolved;
}

void check_run_plugins(const RunConfig& config, const Registry& registry) {
  (void)plugin_params(registry, config.frontend.plugin, sdk::PluginKind::frontend, config.frontend.params,
                      param_where(config, "frontend"));
  for (std::size_t i = 0; i < config.maps.size(); ++i) {
    const MapConfig& mc = config.maps[i];
    const std::string where = "maps[" + std::to_string(i) + "]";
    (void)plugin_params(registry, mc.plugin, sdk::PluginKind::map, mc.params, param_where(config, where));
    // The fallback is optional at run time (tried when the requested backend refuses), so only
    // the requested backend must exist here.
    if (mc.compute.requested()) {
      (void)plugin_params(registry, mc.compute.plugin, sdk::PluginKind::compute, mc.compute.params,
                          param_where(config, where + ".compute"));
    }
  }
}

void stop_maps(std::vector<std::unique_ptr<MapInstance>>& maps) noexcept {
  for (auto& m : maps) {
    if (m->map) (void)m->map->stop();
    if (m->compute) (void)m->compute->stop();
  }
}

std::string map_name(const MapConfig& map) { return map.name.empty() ? map.plugin : map.name; }

Alignment run_alignment(const RunConfig& config) {
  const AlignMode mode = effective_align(config.evaluation.align, config.dataset.sensor);
  return mode == AlignMode::se3 ? Alignment::se3 : mode == AlignMode::sim3 ? Alignment::sim3 : Alignment::none;
}

std::uint64_t plugin_seed(std::uint64_t run_seed, const std::string& label) {
  // FNV-1a over the label, mixed with the run seed by a splitmix64 finaliser.
  std::uint64_t h = 1469598103934665603ull;
  for (unsigned char c : label) h = (h ^ c) * 1099511628211ull;
  std::uint64_t z = run_seed + 0x9e3779b97f4a7c15ull * (h | 1);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}

nlohmann::json evaluate_trajectory(const Trajectory& estimate, const Trajectory& groundtruth,
                                   const RunConfig& config, Sim3& alignment, bool& aligned) {
  aligned = false;
  const Alignment a = run_alignment(config);
  nlohmann::json j;
  try {
    const AteResult ate = compute_ate(estimate, groundtruth, a, config.evaluation.association_max_dt);
    j = ate_to_json(ate, a);
    // Renders along the ground truth need the orientation too: ATE's position-only fit leaves
    // the roll about a near-straight path free (see pose_alignment).
    alignment = pose_alignment(estimate, groundtruth, a, config.evaluation.association_max_dt);
    aligned = true;
    const RpeResult rpe = compute_rpe(estimate, groundtruth, config.evaluation.rpe_delta_s,
                                      config.evaluation.association_max_dt, ate.alignment.scale);
    merge_json(j, rpe_to_json(rpe));
  } catch (const std::invalid_argument& e) {
    spdlog::warn("trajectory not evaluated: {}", e.what());
  }
  return j;
}

nlohmann::json evaluate_online_trajectory(const Trajectory& online, const Trajectory& groundtruth,
                                          const RunConfig& config) {
  nlohmann::json j = nlohmann::json::object();
  if (online.size() < 3) return j;
  try {
    const Alignment a = run_alignment(config);
    const AteResult ate = compute_ate(online, groundtruth, a, config.evaluation.association_max_dt);
    j["ate_online_rmse_m"] = ate.translation.rmse;
    j["ate_online_median_m"] = ate.translation.median;
    j["ate_online_max_m"] = ate.translation.max;
  } catch (const std::invalid_argument& e) {
    spdlog::warn("online trajectory not evaluated: {}", e.what());
  }
  return j;
}

nlohmann::json evaluate_refined_keyframes(const Trajectory& keyframes, const Trajectory& groundtruth,
                                          const RunConfig& config,
                                          const std::vector<std::pair<std::string, std::string>>& map_dirs) {
  nlohmann::json j = nlohmann::json::object();
  const Alignment a = run_alignment(config);
  const double max_dt = config.evaluation.association_max_dt;
  for (const auto& [name, dir] : map_dirs) {
    const std::string path = dir + "/refined_keyframes.txt";
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path, ec)) continue;
    try {
      const Trajectory refined = read_trajectory(path, TrajectoryFormat::tum);
      if (refined.size() < 3 || keyframes.size() < 3) continue;
      if (!j.contains("keyframe_ate_rmse_m")) {
        j["keyframe_ate_rmse_m"] = compute_ate(keyframes, groundtruth, a, max_dt).translation.rmse;
      }
      j["map_" + name + "_refined_keyframe_ate_rmse_m"] = compute_ate(refined, groundtruth, a, max_dt).translation.rmse;
    } catch (const std::exception& e) {
      spdlog::warn("map '{}': refined keyframes in {} not evaluated: {}", name, path, e.what());
    }
  }
  return j;
}

// The ground-truth pose expressed in the map's (= estimate's) frame: the alignment maps estimate
// to ground truth, p_gt = s R p_est + t, so p_est = R^T (p_gt - t) / s and R_est = R^T R_gt.
sdk::SE3 to_map_frame(const sdk::SE3& T_world_cam_gt, const Sim3& alignment) {
  const Eigen::Matrix3d Rt = alignment.R.transpose();
  const Eigen::Vector3d p = Rt * (T_world_cam_gt.translation() - alignment.t) / alignment.scale;
  return sdk::SE3(Eigen::Matrix3d(Rt * T_world_cam_gt.rotation_matrix()), p);
}

cv::Mat to_rgb_float(const sdk::ColorImage& image, cv::Size size) {
  cv::Mat bgr = to_bgr_mat(image.view());
  if (bgr.size() != size) cv::resize(bgr, bgr, size, 0, 0, cv::INTER_AREA);
  cv::Mat f;
  bgr.convertTo(f, CV_32FC3, 1.0 / 255.0);
  return f;
}

cv::Mat colorize_depth(const cv::Mat& depth, double max_depth) {
  cv::Mat scaled;
  depth.convertTo(scaled, CV_8UC1, 255.0 / std::max(1e-6, max_depth));
  cv::Mat colored;
  cv::applyColorMap(scaled, colored, cv::COLORMAP_TURBO);
  colored.setTo(cv::Scalar(0, 0, 0), depth <= 0);
  return colored;
}

nlohmann::json evaluate_renders(const Dataset& dataset, const RunConfig& config, const Sim3& alignment,
                                const std::string& map_name, const RenderFunction& render,
                                const std::string& renders_dir, const Trajectory* at_estimate, const CancelFunction& cancelled) {
  const EvaluationConfig& ec = config.evaluation;
  // Frames with a pose (ground truth, or the estimate's), in order.
  const Trajectory& poses = at_estimate ? *at_estimate : dataset.ground_truth();
  std::vector<std::pair<std::size_t, sdk::SE3>> frames;
  std::size_t g = 0;
  for (std::size_t i = 0; i < dataset.size() && g < poses.size(); ++i) {
    // With a hold-out split the maps are judged on the views they never trained on.
    if (ec.holdout_every > 1 && !is_held_out(ec, i)) continue;
    const double t = dataset.timestamp(i);
    while (g < poses.size() && poses[g].timestamp < t - ec.association_max_dt) ++g;
    // The nearest pose within the window (sorted by time).
    std::size_t best = g;
    while (best + 1 < poses.size() && std::abs(poses[best + 1].timestamp - t) < std::abs(poses[best].timestamp - t)) ++best;
    if (best < poses.size() && std::abs(poses[best].timestamp - t) <= ec.association_max_dt) {
      frames.emplace_back(i, poses[best].T_world_cam);
    }
  }
  std::vector<std::pair<std::size_t, sdk::SE3>> selected;
  for (std::size_t k = 0; k < frames.size(); k += std::max<std::size_t>(1, ec.render_stride)) {
    selected.push_back(frames[k]);
    if (ec.max_render_frames && selected.size() >= ec.max_render_frames) break;
  }
  nlohmann::json j;
  if (selected.empty()) return j;

  const sdk::Camera camera = dataset.camera().scaled(ec.render_scale);
  const cv::Size size(camera.width, camera.height);
  double psnr_sum = 0, psnr_cc_sum = 0, ssim_sum = 0, depth_sum = 0, ms_sum = 0;
  std::size_t color_n = 0, depth_n = 0, saved = 0;
  std::size_t depth_valid_pixels = 0, depth_hit_pixels = 0;
  bool unsupported = false;
  // One row per rendered frame (renders/<map>_frames.csv, read by report.html): empty cells
  // where the map gave no colour or the dataset no depth.
  std::ostringstream rows;
  rows << "frame_index,timestamp,psnr_db,ssim,depth_l1_m,depth_hit_fraction\n";
  // Progress every 10 s: a NeRF evaluated along 500 poses renders for many minutes on a CPU.
  auto last_progress = std::chrono::steady_clock::now();
  std::size_t rendered = selected.size();  // frames evaluated (fewer when cancelled)
  for (std::size_t k = 0; k < selected.size(); ++k) {
    if (cancelled && cancelled()) {
      rendered = k;
      spdlog::warn("evaluating map '{}': interrupted after {}/{} frames; its metrics cover those", map_name, k,
                   selected.size());
      break;
    }
    if (k > 0 && std::chrono::steady_clock::now() - last_progress >= std::chrono::seconds(10)) {
      last_progress = std::chrono::steady_clock::now();
      spdlog::info("evaluating map '{}': {}/{} frames rendered, {:.0f} ms a frame", map_name, k, selected.size(),
                   ms_sum / static_cast<double>(k));
    }
    const LoadedFrame frame = dataset.load(selected[k].first);
    sdk::RenderRequest request;
    request.camera = camera;
    request.T_world_cam = at_estimate ? selected[k].second : to_map_frame(selected[k].second, alignment);
    sdk::RenderResult result;
    const auto t0 = std::chrono::steady_clock::now();
    const sdk::Status s = render(request, dataset.timestamp(selected[k].first), result);
    ms_sum += 1000.0 * std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (s.code() == sdk::StatusCode::unimplemented) {
      unsupported = true;
      break;
    }
    check_status(s, "map '" + map_name + "' render");
    const cv::Mat real = to_rgb_float(frame.color, size);
    // A map that breaks the RenderResult contract (size, channels) is reported, not misread.
    const auto check_image = [&](const char* what, int width, int height, int channels, int want_channels) {
      if (width != size.width || height != size.height || channels != want_channels) {
        throw RunError("map '" + map_name + "' rendered " + what + " as " + std::to_string(width) + "x" +
                       std::to_string(height) + "x" + std::to_string(channels) + " for a " +
                       std::to_string(size.width) + "x" + std::to_string(size.height) + "x" +
                       std::to_string(want_channels) + " request (a bug in the map plugin)");
      }
    };
    cv::Mat rendered;
    // 17 digits: TUM-style epoch stamps (~1.3e9 s) keep their microseconds.
    rows << frame.index << "," << std::setprecision(17) << dataset.timestamp(selected[k].first)
         << std::setprecision(6) << ",";
    if (!result.color.empty()) {
      check_image("colour", result.color.width(), result.color.height(), result.color.channels(), 3);
      rendered = float_rgb_to_bgr_mat(result.color);
      // A perfect render has infinite PSNR; cap it so it still counts in the mean.
      const double frame_psnr = std::min(psnr(rendered, real), 100.0);
      const double frame_ssim = ssim(rendered, real);
      psnr_sum += frame_psnr;
      psnr_cc_sum += std::min(psnr_color_corrected(rendered, real), 100.0);
      ssim_sum += frame_ssim;
      ++color_n;
      rows << frame_psnr << "," << frame_ssim;
    } else {
      rows << ",";
    }
    rows << ",";
    cv::Mat depth_rendered, depth_real;
    if (!result.depth.empty()) {
      check_image("depth", result.depth.width(), result.depth.height(), result.depth.channels(), 1);
      depth_rendered = to_mat(result.depth.view()) * alignment.scale;
    }
    if (!frame.depth.empty()) {
      depth_real = to_mat(frame.depth.view());
      if (depth_real.size() != size) cv::resize(depth_real, depth_real, size, 0, 0, cv::INTER_NEAREST);
      if (!depth_rendered.empty()) {
        const double l1 = depth_l1(depth_rendered, depth_real);
        if (std::isfinite(l1)) {
          depth_sum += l1;
          ++depth_n;
          rows << l1;
        }
        // Hit fraction: of the pixels with real depth, how many the map rendered a surface for.
        const cv::Mat real_valid = depth_real > 0;
        const auto valid = static_cast<std::size_t>(cv::countNonZero(real_valid));
        const auto hits = static_cast<std::size_t>(cv::countNonZero(real_valid & (depth_rendered > 0)));
        depth_valid_pixels += valid;
        depth_hit_pixels += hits;
        rows << ",";
        if (valid) rows << static_cast<double>(hits) / valid;
      } else {
        rows << ",";
      }
    } else {
      rows << ",";
    }
    rows << "\n";
    if (!renders_dir.empty() && saved < ec.save_renders) {
      ensure_writable_dir(renders_dir);
      // [real | render] on top, [real depth | rendered depth] below when depth exists.
      cv::Mat top;
      cv::Mat real8, rendered8;
      real.convertTo(real8, CV_8UC3, 255.0);
      (rendered.empty() ? cv::Mat::zeros(size, CV_32FC3) : rendered).convertTo(rendered8, CV_8UC3, 255.0);
      cv::hconcat(real8, rendered8, top);
      cv::Mat sheet = top;
      if (!depth_rendered.empty() || !depth_real.empty()) {
        double max_depth = 1.0;
        const cv::Mat& ref = depth_real.empty() ? depth_rendered : depth_real;
        cv::minMaxLoc(ref, nullptr, &max_depth);
        cv::Mat bottom;
        cv::hconcat(depth_real.empty() ? cv::Mat::zeros(size, CV_8UC3) : colorize_depth(depth_real, max_depth),
                    depth_rendered.empty() ? cv::Mat::zeros(size, CV_8UC3) : colorize_depth(depth_rendered, max_depth),
                    bottom);
        cv::vconcat(top, bottom, sheet);
      }
      std::ostringstream name;
      name << renders_dir << "/" << map_name << "_" << std::setw(6) << std::setfill('0') << frame.index << ".png";
      write_image_atomic(name.str(), sheet);
      ++saved;
    }
  }
  if (unsupported) return j;
  if (!renders_dir.empty()) {
    ensure_writable_dir(renders_dir);
    write_text_atomic(renders_dir + "/" + map_name + "_frames.csv", rows.str());
  }
  j["rendered_frames"] = rendered;
  if (rendered) j["render_ms_mean"] = ms_sum / static_cast<double>(rendered);
  if (color_n) {
    j["psnr_db"] = psnr_sum / color_n;
    j["psnr_cc_db"] = psnr_cc_sum / color_n;
    j["ssim"] = ssim_sum / color_n;
  }
  if (depth_n) j["depth_l1_m"] = depth_sum / depth_n;
  if (depth_valid_pixels) j["depth_hit_fraction"] = static_cast<double>(depth_hit_pixels) / depth_valid_pixels;
  if (rendered < selected.size()) j["evaluation_interrupted"] = true;
  return j;
}

void merge_map_render_metrics(nlohmann::json& metrics, const Dataset& dataset, const RunConfig& config,
                              const Sim3& alignment, const Trajectory& estimate,
                              std::vector<std::unique_ptr<MapInstance>>& maps, const std::string& renders_dir,
                              const CancelFunction& cancelled) {
  bool first = true;
  for (auto& instance : maps) {
    if (cancelled && cancelled()) {
      metrics["evaluation_interrupted"] = true;
      break;
    }
    const RenderFunction render = [&](const sdk::RenderRequest& q, double timestamp, sdk::RenderResult& res) {
      return render_map_at_time(*instance->map, instance->sdk_minor, q, timestamp, res);
    };
    nlohmann::json r = evaluate_renders(dataset, config, alignment, instance->name, render, renders_dir, nullptr, cancelled);
    if (config.evaluation.render_at_estimate && !estimate.empty()) {
      nlohmann::json e = evaluate_renders(dataset, config, alignment, instance->name, render, "", &estimate, cancelled);
      if (e.value("evaluation_interrupted", false)) r["evaluation_interrupted"] = true;
      e.erase("evaluation_interrupted");
      for (const auto& [key, value] : e.items()) r["est_" + key] = value;
    }
    if (r.value("evaluation_interrupted", false)) metrics["evaluation_interrupted"] = true;
    r.erase("evaluation_interrupted");
    for (const auto& [key, value] : r.items()) {
      metrics["map_" + instance->name + "_" + key] = value;
      if (first) metrics[key] = value;  // the first map's figures are the run's headline numbers
    }
    first = false;
  }
}

namespace {
// The surface the ground-truth depth saw: every `stride`-th frame's depth (every 2nd pixel)
// back-projected at its ground-truth pose, one point per voxel. Empty without depth.
std::vector<Eigen::Vector3f> reference_surface(const Dataset& run_dataset, const RunConfig& config,
                                               std::size_t& frames_used, const CancelFunction& cancelled,
                                               bool& cancelled_early) {
  cancelled_early = false;
  std::unique_ptr<Dataset> reopened;
  const Dataset* dataset = &run_dataset;
  if (!run_dataset.has_depth()) {
    DatasetOptions with_depth = config.dataset;
    with_depth.sensor = sdk::SensorType::rgbd;
    try {
      reopened = open_dataset(with_depth);
    } catch (const std::exception& e) {
      spdlog::info("geometry metrics skipped: the dataset has no depth to compare with ({})", e.what());
      return {};
    }
    if (!reopened->has_depth()) return {};
    dataset = reopened.get();
  }
  const EvaluationConfig& e = config.evaluation;
  const sdk::Camera& camera = dataset->camera();
  std::vector<std::size_t> indices;
  const std::size_t configured_stride = std::max<std::size_t>(1, e.geometry_stride);
  std::size_t stride = configured_stride;
  if (e.geometry_max_frames > 0)
    stride = std::max(stride, (dataset->size() + e.geometry_max_frames - 1) / e.geometry_max_frames);
  if (stride != configured_stride) {
    spdlog::info("geometry reference: every {}th of {} frames (evaluation.geometry_max_frames {})", stride,
                 dataset->size(), e.geometry_max_frames);
  }
  for (std::size_t i = 0; i < dataset->size(); i += stride) indices.push_back(i);
  // Frames load and back-project on the run's threads (Dataset::load is thread-safe); the voxel means
  // take them in frame order, so the reference does not depend on the thread count.
  const std::size_t threads = static_cast<std::size_t>(thread_budget(config.pipeline));
  const std::size_t batch = 4 * threads;
  VoxelMeans points(e.geometry_voxel);
  frames_used = 0;
  for (std::size_t begin = 0; begin < indices.size(); begin += batch) {
    if (cancelled && cancelled()) {
      cancelled_early = true;
      return {};
    }
    const std::size_t n = std::min(batch, indices.size() - begin);
    std::vector<std::vector<Eigen::Vector3f>> per_frame(n);
    std::vector<char> used(n, 0);
    run_in_parallel(threads, [&](std::size_t t) {
      for (std::size_t k = t; k < n; k += threads) {
        const LoadedFrame f = dataset->load(indices[begin + k]);
        if (!f.T_world_cam_gt || f.depth.empty()) continue;
        used[k] = 1;
        for (int v = 0; v < f.depth.height(); v += 2) {
          for (int u = 0; u < f.depth.width(); u += 2) {
            const float d = f.depth.at(u, v);
            if (!(d > 0) || !std::isfinite(d)) continue;
            per_frame[k].push_back((*f.T_world_cam_gt * camera.unproject(Eigen::Vector2d(u, v), d)).cast<float>());
          }
        }
      }
    });
    for (std::size_t k = 0; k < n; ++k) {
      frames_used += static_cast<std::size_t>(used[k]);
      for (const Eigen::Vector3f& p : per_frame[k]) points.add(p);
    }
  }
  return points.means();
}

// The per-set metric names evaluate_map_geometry writes after "<kind>_" (kind cloud or mesh).
constexpr const char* kGeometryMetricNames[] = {"accuracy_m", "completion_m", "precision", "recall", "fscore", "points"};
}  // namespace

void drop_geometry_metrics(nlohmann::json& metrics) {
  const auto ends_with = [](const std::string& s, const std::string& tail) {
    return s.size() >= tail.size() && s.compare(s.size() - tail.size(), tail.size(), tail) == 0;
  };
  std::vector<std::string> doomed;
  for (const auto& [key, value] : metrics.items()) {
    bool geometry = key == "geometry_reference_points" || key == "geometry_reference_frames";
    for (const char* name : kGeometryMetricNames) geometry = geometry || key == std::string("sparse_cloud_") + name;
    for (const char* kind : {"cloud_", "mesh_"}) {
      for (const char* name : kGeometryMetricNames) {
        const std::string tail = std::string(kind) + name;
        // "<kind>_<name>" (the first map's) or "map_<map name>_<kind>_<name>".
        geometry = geometry || key == tail || (key.rfind("map_", 0) == 0 && ends_with(key, "_" + tail));
      }
    }
    if (geometry) doomed.push_back(key);
  }
  for (const std::string& key : doomed) metrics.erase(key);
}

nlohmann::json evaluate_map_geometry(const Dataset& dataset, const RunConfig& config, const Sim3& alignment,
                                     const std::vector<std::pair<std::string, std::string>>& map_dirs,
                                     const std::string& plot_dir, const std::string& sparse_ply,
                                     const CancelFunction& cancelled) {
  nlohmann::json j = nlohmann::json::object();
  const EvaluationConfig& e = config.evaluation;
  // Plots of an earlier evaluation of this folder would outlive metrics that are not computed
  // again (geometry off, a map's files gone): the folder is this function's alone.
  if (!plot_dir.empty()) {
    std::error_code ec;
    fs::remove_all(plot_dir, ec);
  }
  if (!e.geometry || dataset.ground_truth().empty()) return j;
  // The front end's sparse cloud, when it has points (an empty one is no reason to build the
  // reference; a tracking-only run with points gets its sparse_cloud_* metrics).
  std::vector<Eigen::Vector3f> sparse_positions;
  if (!sparse_ply.empty() && fs::is_regular_file(sparse_ply)) {
    try {
      sparse_positions = read_ply_geometry(sparse_ply).positions;
    } catch (const std::exception& ex) {
      spdlog::warn("sparse cloud: geometry metrics skipped: {}", ex.what());
    }
  }
  const bool sparse = !sparse_positions.empty();
  bool any = sparse;
  for (const auto& [name, dir] : map_dirs) {
    any = any || fs::is_regular_file(dir + "/dense.ply") || fs::is_regular_file(dir + "/mesh.ply");
  }
  if (!any) return j;
  std::size_t frames = 0;
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<Eigen::Vector3f> reference_points;
  bool cancelled_early = false;
  try {
    reference_points = reference_surface(dataset, config, frames, cancelled, cancelled_early);
  } catch (const std::exception& ex) {
    // A monocular run reads the depth images here for the first time: a corrupt one costs the
    // geometry metrics, not the run's other results.
    spdlog::warn("geometry metrics skipped: {}", ex.what());
    return j;
  }
  if (cancelled_early) {
    spdlog::warn("geometry metrics skipped: the evaluation was interrupted while building the reference");
    j["evaluation_interrupted"] = true;
    return j;
  }
  if (reference_points.empty()) {
    spdlog::info("geometry metrics skipped: no ground-truth depth with a pose in the dataset");
    return j;
  }
  // One k-d tree of the reference for every scored set (up to 2 per map and the sparse cloud).
  const GeometryReference reference(reference_points);
  std::vector<Eigen::Vector3f>().swap(reference_points);
  const double reference_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  j["geometry_reference_points"] = reference.size();
  j["geometry_reference_frames"] = frames;
  const int threads = thread_budget(config.pipeline);
  bool first_cloud = true, first_mesh = true;
  // name empty: the front end's sparse cloud (keys sparse_cloud_*, not per map; sparse_points is
  // the run's own count of points handed to the maps, run.cpp).
  const auto put = [&](const std::string& name, const std::string& kind, const GeometryMetrics& m, bool& first) {
    const std::pair<const char*, nlohmann::json> values[] = {
        {kGeometryMetricNames[0], m.accuracy_m}, {kGeometryMetricNames[1], m.completion_m},
        {kGeometryMetricNames[2], m.precision},  {kGeometryMetricNames[3], m.recall},
        {kGeometryMetricNames[4], m.fscore},     {kGeometryMetricNames[5], m.points}};
    for (const auto& [key, value] : values) {
      const std::string k = kind + "_" + key;
      if (!name.empty()) j["map_" + name + "_" + k] = value;
      if (first) j[k] = value;
    }
    first = false;
  };
  // The metrics, and with plot_dir the picture of where they come from.
  const auto score = [&](const std::string& name, const std::string& kind, const std::vector<Eigen::Vector3f>& points,
                         bool& first) {
    GeometryDistances distances;
    const GeometryMetrics m = compare_point_sets(points, reference, e.geometry_radius, threads,
                                                 plot_dir.empty() ? nullptr : &distances);
    put(name, kind, m, first);
    if (plot_dir.empty()) return;
    try {
      fs::create_directories(plot_dir);
      const auto percent = [](double v) {
        if (!std::isfinite(v)) return std::string("n/a");
        char text[32];
        std::snprintf(text, sizeof(text), "%.1f %%", 100 * v);
        return std::string(text);
      };
      char title[256];
      const char* what = kind == "cloud" ? "dense cloud" : kind == "mesh" ? "mesh (area samples)" : "sparse cloud of the front end";
      std::snprintf(title, sizeof(title), "%s%s%s: precision %s, recall %s within %.1f cm (%zu points, %zu reference)",
                    name.c_str(), name.empty() ? "" : " ", what, percent(m.precision).c_str(), percent(m.recall).c_str(),
                    100 * e.geometry_radius, m.points, m.reference_points);
      plot_geometry(plot_dir + "/" + (name.empty() ? kind : name + "_" + kind) + ".png", distances, e.geometry_radius,
                    title);
    } catch (const std::exception& ex) {
      spdlog::warn("{}: geometry plot not written: {}", name.empty() ? kind : "map '" + name + "'", ex.what());
    }
  };
  const auto aligned = [&](std::vector<Eigen::Vector3f> points) {
    for (Eigen::Vector3f& p : points) p = alignment.apply(p.cast<double>()).cast<float>();
    return points;
  };
  if (sparse) {
    try {
      bool first_sparse = true;
      score("", "sparse_cloud", aligned(std::move(sparse_positions)), first_sparse);
    } catch (const std::exception& ex) {
      spdlog::warn("sparse cloud: geometry metrics skipped: {}", ex.what());
    }
  }
  for (const auto& [name, dir] : map_dirs) {
    if (cancelled && cancelled()) {
      j["evaluation_interrupted"] = true;
      break;
    }
    try {
      if (fs::is_regular_file(dir + "/dense.ply")) {
        score(name, "cloud", aligned(read_ply_geometry(dir + "/dense.ply").positions), first_cloud);
      }
      if (fs::is_regular_file(dir + "/mesh.ply")) {
        PlyGeometry mesh = read_ply_geometry(dir + "/mesh.ply");
        const std::vector<Eigen::Vector3f> vertices = aligned(std::move(mesh.positions));
        // One sample per voxel face of surface, as dense as the reference, at most 1 Mi (a foggy
        // NeRF mesh of the demo room has 270 m^2; the fractions need no more samples than that).
        const std::vector<Eigen::Vector3f> samples = sample_mesh_surface(
            vertices, mesh.triangles, 1.0 / (e.geometry_voxel * e.geometry_voxel), std::size_t{1} << 20);
        score(name, "mesh", samples, first_mesh);
      }
    } catch (const std::exception& ex) {
      spdlog::warn("map '{}': geometry metrics skipped: {}", name, ex.what());
    }
  }
  spdlog::info("geometry: {} reference points from {} frames in {:.1f} s, {} maps{} scored in {:.1f} s",
               reference.size(), frames, reference_s, map_dirs.size(), sparse ? " and the sparse cloud" : "",
               std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() - reference_s);
  return j;
}

void write_ply(const std::string& path, const sdk::PointCloud& cloud) {
  if (cloud.colors.size() != cloud.positions.size() && !cloud.colors.empty()) {
    spdlog::warn("{}: {} colours for {} points; writing them without colours", path, cloud.colors.size(),
                 cloud.positions.size());
  }
  const sdk::Status status = sdk::write_point_cloud_ply(path, cloud, "written by orbeez");
  if (!status.is_ok()) throw std::runtime_error(status.message());
}

}  // namespace orbeez
