// `orbeez render RUN_DIR` and `orbeez export RUN_DIR` (orbeez/framework/run.h): both rebuild the
// run's maps from their snapshots (Map::load), so they work on any finished run folder.
#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <optional>
#include <sstream>

#include <opencv2/imgproc.hpp>
#include <spdlog/spdlog.h>

#include "orbeez/framework/io.h"
#include "orbeez/framework/run.h"
#include "orbeez/framework/tum_writer.h"
#include "run_components.h"

namespace orbeez {
namespace fs = std::filesystem;
namespace {

// Stops every created plugin however the caller is left.
struct MapsGuard {
  std::vector<std::unique_ptr<MapInstance>> maps;
  ~MapsGuard() { stop_maps(maps); }
};

bool have_ffmpeg() { return std::system("command -v ffmpeg >/dev/null 2>&1") == 0; }

std::string shell_quote(const std::string& s) {
  std::string out = "'";
  for (const char c : s) out += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return out + "'";
}

}  // namespace

RenderRunResult render_run_dir(const std::string& run_dir_in, const Registry& registry,
                               const RenderRunOptions& options) {
  const RunConfig config = load_run_config(run_dir_in);
  const std::string run_dir = fs::absolute(run_dir_in).string();
  if (options.scale <= 0 || options.scale > 4) {
    throw RunError("render scale " + std::to_string(options.scale) + " is out of range; pass --scale in (0, 4]");
  }
  std::unique_ptr<Dataset> dataset = open_dataset(config.dataset);

  // The run's alignment to the ground truth, where it has both: it places ground-truth poses in
  // the map's frame, and its scale makes a monocular map's sequence metric.
  Sim3 alignment;
  bool aligned = false;
  if (!dataset->ground_truth().empty()) {
    const Trajectory estimate = read_trajectory(run_dir + "/trajectory.txt", TrajectoryFormat::tum);
    if (estimate.size() >= 3) (void)evaluate_trajectory(estimate, dataset->ground_truth(), config, alignment, aligned);
  }
  // The poses, in the map's frame.
  Trajectory poses;
  if (!options.poses.empty()) {
    if (!fs::exists(options.poses)) {
      throw RunError("poses file '" + options.poses + "' not found; pass a TUM trajectory (e.g. " + run_dir +
                     "/trajectory.txt)");
    }
    poses = read_trajectory(options.poses);
  } else {
    const Trajectory& gt = dataset->ground_truth();
    if (gt.empty()) {
      throw RunError("dataset '" + config.dataset.path + "' has no ground truth to render along; pass --poses FILE");
    }
    if (!aligned && effective_align(config.evaluation.align, config.dataset.sensor) != AlignMode::none) {
      throw RunError("the run's trajectory could not be aligned to the ground truth, so ground-truth poses have no "
                     "place in its maps; pass --poses FILE in the map's frame");
    }
    for (const StampedPose& p : gt) poses.push_back({p.timestamp, to_map_frame(p.T_world_cam, alignment)});
  }
  if (poses.empty()) {
    throw RunError(options.poses.empty() ? "no poses to render; pass --poses FILE"
                                         : "poses file '" + options.poses + "' holds no poses; pass a TUM trajectory");
  }

  MapsGuard guard;
  std::atomic<bool> stop{false};
  load_run_maps(config, registry, run_dir, run_dir + "/render.scratch", &stop, guard.maps);
  std::error_code ec;
  fs::remove_all(run_dir + "/render.scratch", ec);
  if (!options.map.empty()) {
    guard.maps.erase(std::remove_if(guard.maps.begin(), guard.maps.end(),
                                    [&](const auto& m) {
                                      if (m->name == options.map) return false;
                                      (void)m->map->stop();
                                      return true;
                                    }),
                     guard.maps.end());
    if (guard.maps.empty()) {
      throw RunError("no loadable map named '" + options.map + "' in run '" + run_dir + "'; see its maps/ folder");
    }
  }
  if (guard.maps.empty()) throw RunError("run '" + run_dir + "' has no map that can load its snapshot to render");

  RenderRunResult result;
  result.out_dir = options.out_dir.empty() ? run_dir + "/render" : fs::absolute(options.out_dir).string();
  ensure_writable_dir(result.out_dir, "choose another with --out");
  const sdk::Camera camera = dataset->camera().scaled(options.scale);
  const std::size_t stride = std::max<std::size_t>(1, options.stride);
  const std::size_t total = (poses.size() + stride - 1) / stride;
  for (auto& instance : guard.maps) {
    std::size_t written = 0;
    std::optional<TumSequenceWriter> sequence;
    // A map in the estimate's frame has the estimate's scale: 1 with depth (SE3), any for a
    // monocular run (Sim3). The sequence is written in metres, the map frame scaled by it.
    const double metres_per_unit = aligned ? alignment.scale : 1.0;
    if (options.sequence && !aligned && effective_align(config.evaluation.align, config.dataset.sensor) == AlignMode::sim3) {
      spdlog::warn("map '{}': the run has no alignment to a ground truth, so its sequence is in the map's own units "
                   "(a monocular map's scale is arbitrary), not metres",
                   instance->name);
    }
    if (options.sequence) {
      sequence.emplace(result.out_dir + "/" + instance->name + "_sequence",
                       "map '" + instance->name + "''s renders as a sequence", "choose another with --out");
    }
    for (std::size_t k = 0; k < poses.size(); k += stride) {
      sdk::RenderRequest request;
      request.camera = camera;
      request.T_world_cam = poses[k].T_world_cam;
      sdk::RenderResult rendered;
      check_status(
          render_map_at_time(*instance->map, instance->sdk_minor, request, poses[k].timestamp, rendered),
          "map '" + instance->name + "' render");
      const cv::Size size(camera.width, camera.height);
      cv::Mat color = cv::Mat::zeros(size, CV_8UC3), depth = cv::Mat::zeros(size, CV_8UC3);
      if (!rendered.color.empty() && rendered.color.width() == camera.width &&
          rendered.color.height() == camera.height && rendered.color.channels() == 3) {
        cv::Mat rgb(size, CV_32FC3, const_cast<float*>(rendered.color.data()));
        cv::Mat bgr;
        cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
        bgr.convertTo(color, CV_8UC3, 255.0);
      }
      if (!rendered.depth.empty() && rendered.depth.width() == camera.width &&
          rendered.depth.height() == camera.height) {
        const cv::Mat d(size, CV_32FC1, const_cast<float*>(rendered.depth.data()));
        double max_depth = 0;
        cv::minMaxLoc(d, nullptr, &max_depth);
        depth = colorize_depth(d, max_depth > 0 ? max_depth : 1.0);
      }
      if (sequence) {
        // Metric depth next to the colour, as a dataset reads them (the sheet's depth is a picture).
        try {
          sdk::DepthImage depth_m = rendered.depth;
          for (std::size_t p = 0; p < depth_m.size(); ++p) depth_m.data()[p] *= static_cast<float>(metres_per_unit);
          const sdk::SE3 T_metric(request.T_world_cam.rotation(), metres_per_unit * request.T_world_cam.translation());
          sequence->add(poses[k].timestamp, color, depth_m.view(), T_metric);
        } catch (const std::invalid_argument& e) {
          const bool order = std::string(e.what()).find("strictly increasing") != std::string::npos;
          throw RunError("map '" + instance->name + "': " + e.what() +
                         (order && !options.poses.empty() ? "; sort the poses file (" + options.poses + ") by time"
                                                          : std::string()));
        }
      }
      cv::Mat sheet;
      cv::hconcat(color, depth, sheet);
      std::ostringstream name;
      name << result.out_dir << "/" << instance->name << "_" << std::setw(6) << std::setfill('0') << written
           << ".png";
      write_image_atomic(name.str(), sheet);
      ++written;
      if (options.progress) options.progress(written, total);
    }
    result.frames = written;
    if (sequence) {
      sequence->finish(camera, "Camera of map '" + instance->name + "''s renders of run '" + run_dir + "'.");
      result.sequences.push_back(sequence->dir());
    }
    if (options.video && have_ffmpeg()) {
      const std::string video = result.out_dir + "/" + instance->name + ".mp4";
      const std::string tmp = result.out_dir + "/." + instance->name + ".tmp.mp4";
      // 30 fps, yuv420p so every player opens it; even sizes are required by libx264.
      const std::string cmd = "ffmpeg -y -loglevel error -framerate 30 -i " +
                              shell_quote(result.out_dir + "/" + instance->name + "_%06d.png") +
                              " -vf 'pad=ceil(iw/2)*2:ceil(ih/2)*2' -pix_fmt yuv420p " + shell_quote(tmp);
      if (std::system(cmd.c_str()) == 0) {
        fs::rename(tmp, video, ec);
        if (!ec) result.videos.push_back(video);
      } else {
        fs::remove(tmp, ec);
        spdlog::warn("ffmpeg failed to encode {}; the PNG frames are in {}", video, result.out_dir);
      }
    }
  }
  return result;
}

std::vector<std::string> export_run_dir(const std::string& run_dir_in, const Registry& registry,
                                        const std::string& out_dir_in) {
  const RunConfig config = load_run_config(run_dir_in);
  const std::string run_dir = fs::absolute(run_dir_in).string();
  const std::string out_dir = out_dir_in.empty() ? run_dir + "/export" : fs::absolute(out_dir_in).string();
  std::error_code ec;
  // Everything that can fail on the run's side comes first (a copied file that is not whole, a
  // map that does not load or export), so a failed export writes nothing.
  const auto checked_source = [&](const std::string& path) {
    const std::string problem = ply_file_problem(path);
    if (!problem.empty()) {
      throw RunError("'" + path + "' " + problem + "; rerun the run that wrote it (orbeez run its config.resolved.yaml)");
    }
    return path;
  };
  std::vector<std::pair<std::string, std::string>> copies;  // from, to
  if (fs::exists(run_dir + "/sparse.ply")) copies.emplace_back(checked_source(run_dir + "/sparse.ply"), out_dir + "/sparse.ply");
  // Meshes are what a map saved (tsdf_map: mesh.ply); maps without one have none to export.
  for (const MapConfig& m : config.maps) {
    const std::string name = map_name(m);
    const std::string mesh = run_dir + "/maps/" + name + "/mesh.ply";
    if (fs::exists(mesh)) copies.emplace_back(checked_source(mesh), out_dir + "/" + name + "_mesh.ply");
  }
  MapsGuard guard;
  std::atomic<bool> stop{false};
  load_run_maps(config, registry, run_dir, run_dir + "/export.scratch", &stop, guard.maps);
  fs::remove_all(run_dir + "/export.scratch", ec);
  std::vector<std::pair<std::string, sdk::PointCloud>> clouds;  // name, dense cloud
  for (auto& instance : guard.maps) {
    sdk::PointCloud dense;
    const sdk::Status s = instance->map->export_points(dense);
    if (s.code() == sdk::StatusCode::unimplemented) continue;
    check_status(s, "map '" + instance->name + "' export_points");
    clouds.emplace_back(instance->name, std::move(dense));
  }
  if (copies.empty() && clouds.empty()) {
    throw RunError("run '" + run_dir + "' has nothing to export (no sparse.ply, no map output); "
                   "check it is a run folder of a finished run");
  }

  // Each file goes in whole, through the writer every output uses (a temporary renamed into place).
  ensure_writable_dir(out_dir, "choose another with --out");
  std::vector<std::string> files;
  for (const auto& [from, to] : copies) {
    write_file_atomic(to, [&](std::ostream& out) { out << std::ifstream(from, std::ios::binary).rdbuf(); });
    files.push_back(to);
  }
  for (const auto& [name, dense] : clouds) {
    const std::string path = out_dir + "/" + name + "_dense.ply";
    write_ply(path, dense);
    files.push_back(path);
  }
  return files;
}

}  // namespace orbeez
