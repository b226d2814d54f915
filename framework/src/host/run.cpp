#include "orbeez/framework/run.h"

#include <sys/resource.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <iomanip>
#include <map>
#include <mutex>
#include <unordered_map>
#include <numeric>
#include <sstream>
#include <thread>

#include <spdlog/spdlog.h>

#include "orbeez/framework/bounded_queue.h"
#include "orbeez/framework/io.h"
#include "orbeez/framework/map_worker.h"
#include "orbeez/framework/metrics_json.h"
#include "orbeez/framework/report.h"
#include "run_components.h"

namespace orbeez {
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

void throw_if_error(const sdk::Status& status) {
  if (!status.is_ok()) throw RunError(status.message() + " (" + sdk::to_string(status.code()) + ")");
}

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

std::uint64_t peak_rss_bytes() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return static_cast<std::uint64_t>(usage.ru_maxrss) * 1024;  // Linux reports KiB
}

// Checks output.dir without creating or changing anything: a run that cannot start must not touch
// the folder (an earlier run's results in it stay whole).
void check_output_dir(const OutputConfig& output) {
  if (output.dir.empty()) throw RunError("output.dir is empty; set it in the config or with --set output.dir=...");
  std::error_code ec;
  if (!fs::exists(output.dir, ec)) return;  // created by OutputFolderClaim
  if (!fs::is_directory(output.dir, ec)) {
    throw RunError("output folder '" + output.dir + "' is a file; choose another with --set output.dir=...");
  }
  if (!output.overwrite && !fs::is_empty(output.dir, ec)) {
    throw RunError("output folder '" + output.dir +
                   "' exists and is not empty, and output.overwrite is false; choose another output.dir");
  }
}

// The output folder through a run's set-up (dataset open, plugins created, configured and
// started). Until commit() it only creates what the plugins need (the folder, frontend/,
// maps/<name>/); a set-up that fails removes what it created, so a fresh folder disappears and an
// earlier run's folder keeps its results, config.resolved.yaml and metrics.json included. After
// commit() the run owns the folder: the earlier metrics.json (which marks a finished run) goes,
// so a failed rerun cannot pass for a finished one, and config.resolved.yaml is this run's.
class OutputFolderClaim {
 public:
  OutputFolderClaim(const std::string& out, const RunConfig& config) : out_(out) {
    std::error_code ec;
    fresh_ = !fs::exists(out_, ec);
    if (!fresh_) {
      std::vector<fs::path> sub = {fs::path(out_) / "frontend", fs::path(out_) / "maps"};
      for (const MapConfig& m : config.maps) sub.push_back(fs::path(out_) / "maps" / map_name(m));
      for (const fs::path& p : sub)
        if (!fs::exists(p, ec)) created_.push_back(p);
    }
    try {
      ensure_writable_dir(out_);
    } catch (const std::runtime_error& e) {
      throw RunError(e.what());
    }
  }
  OutputFolderClaim(const OutputFolderClaim&) = delete;
  OutputFolderClaim& operator=(const OutputFolderClaim&) = delete;
  ~OutputFolderClaim() {
    if (committed_) return;
    std::error_code ec;
    if (fresh_) {
      fs::remove_all(out_, ec);
      return;
    }
    // Deepest first (maps/<name> before maps), each only if this set-up made it.
    for (auto it = created_.rbegin(); it != created_.rend(); ++it) fs::remove_all(*it, ec);
  }

  void commit(const RunConfig& config) {
    std::error_code ec;
    if (config.output.overwrite) fs::remove(fs::path(out_) / "metrics.json", ec);
    write_text_atomic(out_ + "/config.resolved.yaml", to_yaml(config));
    committed_ = true;
  }

 private:
  std::string out_;
  bool fresh_ = false;
  bool committed_ = false;
  std::vector<fs::path> created_;  // subfolders absent before the set-up, in creation order
};

// Statistics of per-frame tracking times.
struct TimingStats {
  double mean = 0, median = 0, p95 = 0, max = 0;
};
TimingStats timing_stats(std::vector<double> ms) {
  TimingStats s;
  if (ms.empty()) return s;
  std::sort(ms.begin(), ms.end());
  s.mean = std::accumulate(ms.begin(), ms.end(), 0.0) / ms.size();
  s.median = ms[ms.size() / 2];
  s.p95 = ms[std::min(ms.size() - 1, static_cast<std::size_t>(0.95 * ms.size()))];
  s.max = ms.back();
  return s;
}

// Everything the tracking side produces, guarded by one mutex in realtime mode.
// One tracked frame as frames.csv records it (the report's timeline).
struct FrameRecord {
  std::uint64_t index = 0;
  double timestamp = 0.0;
  double wall_s = 0.0;  // since tracking started
  sdk::TrackingState state = sdk::TrackingState::not_initialized;
  std::uint32_t tracked_points = 0;
  double track_ms = 0.0;
  std::int64_t keyframe_id = -1;  // keyframe made from this frame, -1 = none
  bool keyframe_dropped = false;
};

struct TrackingLog {
  std::mutex mutex;
  std::vector<FrameRecord> frames_log;
  AnchoredTrajectory trajectory;  // frames with a pose, anchored to their keyframes' corrections
  Trajectory keyframes;   // keyframe poses (corrected ones updated in place)
  std::vector<double> track_ms;
  double track_ms_total = 0.0;
  std::size_t frames = 0;
  std::size_t tracked = 0;
  std::size_t lost = 0;          // frames reported lost
  std::size_t initializing = 0;  // frames before the front end had a map
  std::size_t keyframes_withheld = 0;  // front end reported a keyframe dropped (maps busy)
  std::size_t corrections = 0;
  std::size_t sparse_points = 0;
};

class Pipeline {
 public:
  Pipeline(const RunConfig& config, const Registry& registry, const RunCallbacks& callbacks)
      : config_(config), registry_(registry), callbacks_(callbacks) {}

  // On an error path the plugins still get stop() (the SDK's lifecycle promise) before they are
  // destroyed, threads first.
  ~Pipeline() {
    stop_ = true;
    for (auto& w : workers_) w->stop();
    if (plugins_stopped_) return;
    stop_maps(maps_);
    if (frontend_) (void)frontend_->stop();
  }

  RunSummary run() {
    const auto t_start = Clock::now();
    check_output_dir(config_.output);
    const std::string out = fs::absolute(config_.output.dir).string();

    dataset_ = open_dataset(config_.dataset);
    if (dataset_->size() == 0) {
      throw RunError("dataset '" + config_.dataset.path + "' has no frames (after start/stride/max_frames); "
                     "check dataset.path and dataset.start");
    }
    spdlog::info("dataset {}: {} frames, {}x{}, {}", dataset_->name(), dataset_->size(), dataset_->camera().width,
                 dataset_->camera().height, dataset_->has_depth() ? "rgb-d" : "monocular");

    const bool realtime = config_.pipeline.mode == PipelineMode::realtime;
    {
      OutputFolderClaim claim(out, config_);
      set_up(out, realtime);
      claim.commit(with_plugin_defaults(config_, registry_));
    }

    const auto t_track = Clock::now();
    t_track_ = t_track;
    try {
      if (realtime) {
        run_realtime();
      } else {
        run_sequential();
      }
    } catch (...) {
      // An exception out of tracking (a corrupt image the loader hit, a dataset file gone): the
      // plugins are stopped by the destructor; what was tracked so far is kept, as for a
      // plugin's error below.
      stop_ = true;
      for (auto& w : workers_) w->stop();
      keep_tracking_outputs(out);
      throw;
    }
    const double tracking_seconds = seconds_since(t_track);
    std::size_t fed = 0;  // frames the front end was to see (held-out ones excluded)
    for (std::size_t i = 0; i < dataset_->size(); ++i) fed += !is_held_out(config_.evaluation, i);
    tracking_interrupted_ = interrupted() && log_.frames < fed;

    // Further training after tracking (Fig. 6, "after the real-time SLAM is ended").
    const auto t_train_after = Clock::now();
    if (realtime && config_.pipeline.train_after_s > 0 && !maps_.empty()) {
      report("training", dataset_->size());
      for (auto& w : workers_) w->set_training(true);
      // train_after_s is training time: the progress renders (evaluation.progress_at_s) a map runs
      // meanwhile hold it, so the phase is extended by the longest evaluation time any map spent
      // in it (each map then had at least train_after_s to train). Without this, 7-Scenes' five
      // 9 s progress renders at 10 and 30 s took 90 of the 120 s after tracking and the map
      // trained 30 s. Sliced so Ctrl-C (a flag set by a signal handler, which cannot notify)
      // ends it early.
      std::vector<double> evaluation_before;
      for (auto& w : workers_) evaluation_before.push_back(w->counters().checkpoint_seconds);
      const auto evaluation_in_phase = [&] {
        double longest = 0.0;
        for (std::size_t k = 0; k < workers_.size(); ++k)
          longest = std::max(longest, workers_[k]->counters().checkpoint_seconds - evaluation_before[k]);
        return longest;
      };
      const auto start = Clock::now();
      while (!interrupted() && !stop_ &&
             seconds_since(start) < config_.pipeline.train_after_s + evaluation_in_phase()) {
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
      }
    }
    for (auto& w : workers_) w->set_training(false);
    for (auto& w : workers_) w->drain();
    if (!realtime && config_.pipeline.train_after_steps > 0 && !stop_) {
      report("training", dataset_->size());
      for (auto& w : workers_) {
        if (interrupted() || stop_) break;
        check_status(w->step_inline(config_.pipeline.train_after_steps, 1), "map training");
      }
    }
    for (auto& w : workers_) w->stop();
    // A signal up to here has stopped tracking or the training after it; one from now on (saving,
    // the evaluation) stops the evaluation.
    interrupt_consumed_ = interrupted();
    training_interrupted_ = interrupt_consumed_ && !tracking_interrupted_ &&
                            (config_.pipeline.train_after_s > 0 || config_.pipeline.train_after_steps > 0);
    const double train_after_seconds = seconds_since(t_train_after);
    // The maps' backend traffic of tracking and training alone (saving and the evaluation renders
    // come after and are not a training cost).
    training_traffic_.clear();
    for (std::size_t i = 0; i < maps_.size(); ++i) {
      VersionedCompute::Traffic t = maps_[i]->compute_view ? maps_[i]->compute_view->traffic() : VersionedCompute::Traffic{};
      std::lock_guard<std::mutex> lock(evaluation_traffic_mutex_);
      const auto progress = evaluation_traffic_.find(i);  // the progress checkpoints' renders
      if (progress != evaluation_traffic_.end()) t -= progress->second;
      training_traffic_.push_back(t);
    }
    // These errors already name the component and the call ("map 'nerf' step: ..."). The first
    // real one is reported: the plugins that saw stop_requested() after it may only say
    // `cancelled` (the front end's comes first among equals, as before).
    std::vector<sdk::Status> errors{frontend_error()};
    for (auto& w : workers_) errors.push_back(w->error());
    const sdk::Status* failure = nullptr;
    for (const sdk::Status& e : errors) {
      if (!e.is_ok() && e.code() != sdk::StatusCode::cancelled) {
        failure = &e;
        break;
      }
    }
    if (!failure && !errors.front().is_ok()) failure = &errors.front();
    if (failure) {
      keep_tracking_outputs(out);
      throw_if_error(*failure);
    }

    // Results first, evaluation second: a failing render must not cost the trajectory or maps.
    nlohmann::json metrics;
    const auto t_save = Clock::now();
    save_outputs(out, metrics);
    const double saving_seconds = seconds_since(t_save);
    const auto t_evaluate = Clock::now();
    merge_json(metrics, collect_metrics(out, tracking_seconds));
    // Where the wall time went, by stage (DESIGN.md, Outputs): the front end's mapping side
    // (local BA, loop closing) and its finish (final BA) inside tracking_wall_s; then training
    // after tracking, saving, and the statistics and evaluation renders.
    metrics["frontend_background_s"] = 1e-9 * static_cast<double>(frontend_background_ns_.load());
    metrics["frontend_finish_s"] = frontend_finish_seconds_;
    metrics["train_after_wall_s"] = train_after_seconds;
    metrics["saving_s"] = saving_seconds;
    metrics["evaluation_s"] = seconds_since(t_evaluate);
    metrics["wall_time_s"] = seconds_since(t_start);
    metrics["peak_rss_bytes"] = peak_rss_bytes();
    write_json_atomic(out + "/metrics.json", metrics);
    // The report only reads what is already written: a failure costs the page, not the run.
    try {
      write_run_report(out);
    } catch (const std::exception& e) {
      spdlog::warn("report.html not written: {}", e.what());
    }

    // Every plugin gets its stop() even when an earlier one fails (the SDK's lifecycle promise);
    // the first failure is reported after.
    plugins_stopped_ = true;
    std::string stop_failure;
    const auto stopped = [&](const sdk::Status& status, const std::string& what) {
      if (!status.is_ok() && stop_failure.empty()) stop_failure = what + ": " + status.to_string();
    };
    for (auto& m : maps_) {
      stopped(m->map->stop(), "map '" + m->name + "' stop");
      if (m->compute) stopped(m->compute->stop(), "compute '" + m->compute_plugin + "' stop");
    }
    stopped(frontend_->stop(), "frontend stop");
    if (!stop_failure.empty()) throw RunError(stop_failure);
    return RunSummary{out, metrics};
  }

 private:
  // Plugins created, configured and started (the front end, then each map behind its worker);
  // throws on the first failure, the plugins made so far are stopped by the destructor.
  void set_up(const std::string& out, bool realtime) {
    const int threads = thread_budget(config_.pipeline);
    // Sequential runs use one thread at a time, so every plugin may use all of them; realtime
    // runs split them between the tracking side and the maps.
    const int frontend_threads = realtime ? std::max(1, threads / 2) : threads;
    const int map_threads =
        realtime ? std::max(1, (threads - threads / 2) / std::max<int>(1, static_cast<int>(config_.maps.size())))
                 : threads;

    // Front end.
    ensure_writable_dir(out + "/frontend");
    frontend_context_ = std::make_unique<HostContextImpl>(config_.frontend.plugin, out + "/frontend", frontend_threads,
                                                          plugin_seed(config_.pipeline.seed, "frontend"), !realtime, &stop_);
    frontend_ = registry_.create_frontend(config_.frontend.plugin);
    const sdk::ParamSet params = plugin_params(registry_, config_.frontend.plugin, sdk::PluginKind::frontend,
                                               config_.frontend.params, param_where(config_, "frontend"));
    check_status(frontend_->configure(params, *frontend_context_), "frontend '" + config_.frontend.plugin + "' configure");

    // Maps, each behind a worker.
    if (realtime && config_.pipeline.map_nice > 0) {
      // Configured on a thread at the maps' priority, so the threads a map or its compute
      // backend starts there (gpu_cpu's pool) inherit it and tracking keeps its own.
      std::exception_ptr error;
      std::thread configure([&] {
        try {
          lower_thread_priority(config_.pipeline.map_nice, "maps");
          create_maps(config_, registry_, out, map_threads, &stop_, maps_);
        } catch (...) {
          error = std::current_exception();
        }
      });
      configure.join();
      if (error) std::rethrow_exception(error);
    } else {
      create_maps(config_, registry_, out, map_threads, &stop_, maps_);
    }
    progress_.resize(maps_.size());
    for (auto& m : maps_) {
      workers_.push_back(std::make_unique<MapWorker>(m->name, *m->map, config_.pipeline.keyframe_queue, realtime,
                                                     config_.pipeline.map_step_ms / 1000.0));
      if (realtime) workers_.back()->set_thread_nice(config_.pipeline.map_nice);
      workers_.back()->set_map_sdk_minor(m->sdk_minor);
      // A failing map stops the run (tracking, the other maps' training, stop_requested() for
      // every plugin), as a failing front end does, instead of letting it run to the end.
      workers_.back()->set_on_error([this] { stop_ = true; });
      if (!config_.evaluation.progress_at_s.empty() && config_.evaluation.enabled &&
          !dataset_->ground_truth().empty()) {
        const std::size_t index = workers_.size() - 1;
        workers_.back()->set_checkpoints(
            config_.evaluation.progress_at_s,
            [this, index](double training_s, double wall_s, const RenderFunction& render) {
              // The checkpoint's renders are evaluation, not training: their backend traffic is
              // kept apart (on this map's thread, the only one calling its backend meanwhile).
              VersionedCompute* view = maps_[index]->compute_view.get();
              const VersionedCompute::Traffic before = view ? view->traffic() : VersionedCompute::Traffic{};
              const bool done = progress_checkpoint(index, training_s, wall_s, render);
              if (view) {
                VersionedCompute::Traffic spent = view->traffic();
                spent -= before;
                std::lock_guard<std::mutex> lock(evaluation_traffic_mutex_);
                evaluation_traffic_[index] += spent;
              }
              return done;
            });
      }
      m->context->set_render_function(
          [this](const std::string& name, const sdk::RenderRequest& request, sdk::RenderResult& result) {
            return render_named(name, request, result);
          });
    }
    check_status(frontend_->start(), "frontend start");
  }

  void report(const std::string& stage, std::size_t done) {
    if (!callbacks_.progress) return;
    RunProgress p;
    p.stage = stage;
    p.frames_done = done;
    p.frames_total = dataset_->size();
    {
      std::lock_guard<std::mutex> lock(log_.mutex);
      p.keyframes = log_.keyframes.size();
      p.tracking_fps = log_.track_ms_total > 0 ? 1000.0 * log_.track_ms.size() / log_.track_ms_total : 0.0;
    }
    callbacks_.progress(p);
  }

  sdk::Status render_named(const std::string& name, const sdk::RenderRequest& request, sdk::RenderResult& result) {
    for (auto& w : workers_)
      if (w->name() == name) return w->render(request, result);
    return sdk::Status::not_found("no map named '" + name + "' in this run");
  }

  // evaluation.progress_at_s: on map `index`'s thread, a few evaluation renders with the
  // alignment of the trajectory so far. False (try again after the next step) while the
  // trajectory cannot be aligned yet; a failure costs this row only, never the run.
  bool progress_checkpoint(std::size_t index, double training_s, double wall_s, const RenderFunction& render) {
    const std::string& name = maps_[index]->name;
    try {
      Trajectory trajectory;
      {
        std::lock_guard<std::mutex> lock(log_.mutex);
        trajectory = log_.trajectory.corrected();
      }
      Sim3 alignment;
      bool aligned = false;
      if (trajectory.size() >= 3) {
        (void)evaluate_trajectory(trajectory, dataset_->ground_truth(), config_, alignment, aligned);
      }
      if (!aligned && effective_align(config_.evaluation.align, config_.dataset.sensor) != AlignMode::none) {
        return false;
      }
      RunConfig probe = config_;
      const std::size_t frames = std::max(config_.evaluation.progress_frames, std::size_t{1});
      const std::size_t candidates =
          config_.evaluation.holdout_every > 1 ? dataset_->size() / config_.evaluation.holdout_every : dataset_->size();
      probe.evaluation.render_stride = std::max<std::size_t>(1, candidates / frames);
      probe.evaluation.max_render_frames = frames;
      probe.evaluation.save_renders = 0;
      const nlohmann::json r = evaluate_renders(*dataset_, probe, alignment, name, render, "");
      ProgressRow row;
      row.training_s = training_s;
      row.wall_s = wall_s;
      row.psnr_db = r.value("psnr_db", std::nan(""));
      row.ssim = r.value("ssim", std::nan(""));
      row.depth_l1_m = r.value("depth_l1_m", std::nan(""));
      row.depth_hit_fraction = r.value("depth_hit_fraction", std::nan(""));
      row.frames = r.value("rendered_frames", std::size_t{0});
      spdlog::info("map '{}' after {:.1f} s of training: PSNR {:.2f} dB over {} views", name, training_s, row.psnr_db,
                   row.frames);
      std::lock_guard<std::mutex> lock(progress_mutex_);
      progress_[index].push_back(row);
    } catch (const std::exception& e) {
      spdlog::warn("map '{}' progress evaluation at {:.1f} s failed: {}", name, training_s, e.what());
    }
    return true;
  }

  bool interrupted() const { return callbacks_.interrupt && callbacks_.interrupt->load(); }
  // Whether Ctrl-C cut tracking short (read when tracking ends, so a Ctrl-C during evaluation
  // does not mark a complete run as interrupted).
  bool tracking_interrupted_ = false;
  bool training_interrupted_ = false;  // a signal cut the training after tracking short
  bool interrupt_consumed_ = false;    // the signal (if any) stopped tracking or that training
  Clock::time_point t_track_ = Clock::now();
  // evaluation.progress_at_s rows, one list per map (written by that map's thread).
  struct ProgressRow {
    double training_s = 0, wall_s = 0, psnr_db = 0, ssim = 0, depth_l1_m = 0, depth_hit_fraction = 0;
    std::size_t frames = 0;
  };
  std::mutex progress_mutex_;
  std::vector<std::vector<ProgressRow>> progress_;

  sdk::Status frontend_error() {
    std::lock_guard<std::mutex> lock(frontend_error_mutex_);
    return frontend_error_;
  }
  void set_frontend_error(const sdk::Status& s, const std::string& what) {
    std::lock_guard<std::mutex> lock(frontend_error_mutex_);
    if (frontend_error_.is_ok()) frontend_error_ = sdk::Status(s.code(), what + ": " + s.message());
    stop_ = true;
  }

  bool maps_busy() const {
    for (const auto& w : workers_)
      if (w->keyframes_full()) return true;
    return false;
  }

  // Hands front-end output to every map: keyframes, then corrections, then sparse points.
  // Called from the tracking thread and the front end's mapping thread; one mutex keeps their
  // deliveries whole and ordered. A correction can still arrive before the keyframe it names
  // (track() returned the keyframe, the mapping thread corrected it before the tracking thread
  // delivered it): such corrections wait and go out right after that keyframe.
  void deliver(sdk::FrontendOutput& output, bool block) {
    if (output.empty()) return;
    std::lock_guard<std::mutex> order(deliver_mutex_);
    // Maps may keep keyframes after the front end (whose code deletes them) is destroyed.
    for (auto& kf : output.keyframes) kf = share_with_library(std::move(kf), frontend_.get_deleter().library_guard());
    std::vector<sdk::PoseCorrection> ready;
    {
      std::lock_guard<std::mutex> lock(log_.mutex);
      for (const auto& kf : output.keyframes) {
        keyframe_index_[kf->id] = log_.keyframes.size();
        log_.keyframes.push_back({kf->timestamp, kf->T_world_cam});
        auto waiting = pending_corrections_.find(kf->id);
        if (waiting != pending_corrections_.end()) {
          ready.push_back(waiting->second);
          pending_corrections_.erase(waiting);
        }
      }
      for (const auto& c : output.corrections) {
        if (keyframe_index_.count(c.keyframe_id)) {
          ready.push_back(c);
        } else {
          pending_corrections_[c.keyframe_id] = c;  // a later correction replaces an earlier one
        }
      }
      for (const auto& c : ready) {
        log_.keyframes[keyframe_index_.at(c.keyframe_id)].T_world_cam = c.T_world_cam;
        log_.trajectory.correct_keyframe(c.keyframe_id, c.T_world_cam);
      }
      log_.corrections += output.corrections.size();
      log_.sparse_points += output.sparse_points.size();
    }
    for (auto& w : workers_) {
      for (const auto& kf : output.keyframes) w->offer_keyframe(kf, block);
      w->post_corrections(ready);
      w->post_sparse_points(output.sparse_points);
    }
  }

  void record_tracking(const LoadedFrame& frame, const sdk::TrackingResult& result, double ms) {
    std::lock_guard<std::mutex> lock(log_.mutex);
    ++log_.frames;
    log_.track_ms.push_back(ms);
    log_.track_ms_total += ms;
    // A keyframe made from this frame anchors it and the frames after it (AnchoredTrajectory);
    // it is added here, on the tracking thread, before deliver() can see corrections naming it.
    for (const auto& kf : result.output.keyframes) {
      if (kf) log_.trajectory.add_keyframe(kf->id, kf->T_world_cam);
    }
    if (result.has_pose && result.state == sdk::TrackingState::ok) {
      ++log_.tracked;
      log_.trajectory.add_frame(frame.timestamp, result.T_world_cam);
    }
    if (result.state == sdk::TrackingState::lost) ++log_.lost;
    if (result.state == sdk::TrackingState::initializing || result.state == sdk::TrackingState::not_initialized) {
      ++log_.initializing;
    }
    if (result.keyframe_dropped) ++log_.keyframes_withheld;
    FrameRecord r;
    r.index = frame.index;
    r.timestamp = frame.timestamp;
    r.wall_s = seconds_since(t_track_);
    r.state = result.state;
    r.tracked_points = result.tracked_points;
    r.track_ms = ms;
    if (!result.output.keyframes.empty() && result.output.keyframes.front()) {
      r.keyframe_id = static_cast<std::int64_t>(result.output.keyframes.front()->id);
    }
    r.keyframe_dropped = result.keyframe_dropped;
    log_.frames_log.push_back(r);
  }

  // Tracks one frame; returns false when the run must stop.
  bool track_one(const LoadedFrame& frame, bool realtime, sdk::TrackingResult& result) {
    sdk::Frame view = frame.as_frame(dataset_->camera());
    sdk::TrackContext context;
    // on_full: block trades real time for completeness: no keyframe is withheld, the push waits
    // for room instead (deliver). drop is the paper's second keyframe condition.
    context.maps_busy = realtime && config_.pipeline.on_full == QueueFullPolicy::drop && maps_busy();
    const auto t0 = Clock::now();
    const sdk::Status status = frontend_->track(view, context, result);
    const double ms = 1000.0 * seconds_since(t0);
    if (!status.is_ok()) {
      set_frontend_error(status, "frontend track (frame " + std::to_string(frame.index) + ")");
      return false;
    }
    record_tracking(frame, result, ms);
    return true;
  }

  // Local mapping (background_step) until the front end has nothing left to do for now. The
  // bound only guards against a front end that always claims work. False on a front-end error.
  bool background_until_idle(bool block) {
    for (int round = 0; round < 100000 && !stop_; ++round) {
      sdk::FrontendOutput output;
      bool did_work = false;
      const auto t0 = Clock::now();
      const sdk::Status s = frontend_->background_step(output, did_work);
      frontend_background_ns_ += std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0).count();
      if (!s.is_ok()) {
        set_frontend_error(s, "frontend background_step");
        return false;
      }
      deliver(output, block);
      if (!did_work) break;
    }
    return true;
  }

  void run_sequential() {
    for (auto& w : workers_) w->start();
    for (std::size_t i = 0; i < dataset_->size() && !stop_ && !interrupted(); ++i) {
      if (is_held_out(config_.evaluation, i)) continue;  // evaluation-only frame: the front end never sees it
      const LoadedFrame frame = dataset_->load(i);
      sdk::TrackingResult result;
      if (!track_one(frame, false, result)) break;
      const bool made_keyframe = !result.output.keyframes.empty();
      deliver(result.output, true);
      if (!background_until_idle(true)) return;
      if (made_keyframe) {
        for (auto& w : workers_) {
          const sdk::Status s = w->step_inline(config_.pipeline.map_steps_per_keyframe, 1);
          if (!s.is_ok()) return;
        }
      }
      report("tracking", i + 1);
    }
    finish_frontend(true);
  }

  void finish_frontend(bool block) {
    sdk::FrontendOutput output;
    const auto t0 = Clock::now();
    const sdk::Status s = frontend_->finish(output);
    frontend_finish_seconds_ += seconds_since(t0);
    if (!s.is_ok()) {
      set_frontend_error(s, "frontend finish");
      return;
    }
    deliver(output, block);
  }

  void run_realtime() {
    const bool block = config_.pipeline.on_full == QueueFullPolicy::block;
    for (auto& w : workers_) {
      w->start();
      w->set_training(true);
    }
    // Loader: reads (and paces) frames ahead of tracking.
    BoundedQueue<LoadedFrame> frames(4);
    std::exception_ptr loader_error;
    std::thread loader([&] {
      try {
        const auto t0 = Clock::now();
        const double first = dataset_->timestamp(0);
        for (std::size_t i = 0; i < dataset_->size() && !stop_ && !interrupted(); ++i) {
          if (is_held_out(config_.evaluation, i)) continue;
          LoadedFrame frame = dataset_->load(i);
          if (config_.pipeline.pace == Pace::dataset) {
            std::this_thread::sleep_until(t0 + std::chrono::duration_cast<Clock::duration>(
                                                   std::chrono::duration<double>(dataset_->timestamp(i) - first)));
          }
          // Pacing at the sensor rate: a frame the tracker is not ready for waits in a short queue.
          if (frames.push(std::move(frame), true) == PushResult::closed) break;
        }
      } catch (...) {
        loader_error = std::current_exception();
        stop_ = true;
      }
      frames.close();
    });

    // The front end's mapping thread: background_step whenever tracking produced something.
    std::mutex bg_mutex;
    std::condition_variable bg_cv;
    std::uint64_t bg_generation = 0;
    bool bg_stop = false;
    std::exception_ptr background_error;
    // Ends both threads on every way out of this function, exceptions included (a joinable
    // std::thread destroyed by unwinding would call std::terminate).
    std::thread background;
    struct JoinAll {
      std::function<void()> run;
      ~JoinAll() { run(); }
    } join_all{[&] {
      frames.close();
      {
        std::lock_guard<std::mutex> lock(bg_mutex);
        bg_stop = true;
        ++bg_generation;  // one last pass over what tracking produced
      }
      bg_cv.notify_one();
      if (loader.joinable()) loader.join();
      if (background.joinable()) background.join();
    }};
    background = std::thread([&] {
      try {
        std::uint64_t seen = 0;
        for (;;) {
          {
            std::unique_lock<std::mutex> lock(bg_mutex);
            bg_cv.wait(lock, [&] { return bg_stop || bg_generation != seen; });
            if (bg_stop && bg_generation == seen) return;
            seen = bg_generation;
          }
          if (!background_until_idle(block)) return;
        }
      } catch (...) {
        background_error = std::current_exception();
        stop_ = true;
      }
    });

    std::size_t done = 0;
    while (auto frame = frames.pop()) {
      sdk::TrackingResult result;
      if (!track_one(*frame, true, result)) break;
      deliver(result.output, block);
      {
        std::lock_guard<std::mutex> lock(bg_mutex);
        ++bg_generation;
      }
      bg_cv.notify_one();
      report("tracking", ++done);
      if (stop_ || interrupted()) break;
    }
    join_all.run();
    join_all.run = [] {};
    if (loader_error) std::rethrow_exception(loader_error);
    if (background_error) std::rethrow_exception(background_error);
    if (frontend_error().is_ok()) finish_frontend(true);
  }

  nlohmann::json collect_metrics(const std::string& out, double tracking_seconds) {
    nlohmann::json m;
    m["dataset"] = dataset_->name();
    m["sensor"] = config_.dataset.sensor == sdk::SensorType::rgbd ? "rgbd" : "monocular";
    m["mode"] = to_string(config_.pipeline.mode);
    m["frontend"] = config_.frontend.plugin;
    m["frames"] = log_.frames;
    if (config_.evaluation.holdout_every > 1) {
      std::size_t held_out = 0;
      for (std::size_t i = 0; i < dataset_->size(); ++i) held_out += is_held_out(config_.evaluation, i);
      m["holdout_frames"] = held_out;  // not tracked; the render metrics are on these only
    }
    m["frames_tracked"] = log_.tracked;
    m["tracked_fraction"] = log_.frames ? static_cast<double>(log_.tracked) / log_.frames : 0.0;
    m["frames_lost"] = log_.lost;
    m["frames_initializing"] = log_.initializing;
    m["interrupted"] = tracking_interrupted_ || training_interrupted_;
    if (training_interrupted_) m["train_after_interrupted"] = true;
    m["keyframes"] = log_.keyframes.size();
    m["keyframes_withheld"] = log_.keyframes_withheld;
    m["pose_corrections"] = log_.corrections;
    m["sparse_points"] = log_.sparse_points;
    const TimingStats t = timing_stats(log_.track_ms);
    m["track_ms_mean"] = t.mean;
    m["track_ms_median"] = t.median;
    m["track_ms_p95"] = t.p95;
    m["track_ms_max"] = t.max;
    m["tracking_fps"] = t.mean > 0 ? 1000.0 / t.mean : 0.0;  // throughput of track() alone
    m["tracking_wall_s"] = tracking_seconds;
    m["sequence_fps"] = tracking_seconds > 0 ? log_.frames / tracking_seconds : 0.0;  // frames / wall time

    std::uint64_t dropped = 0;
    for (std::size_t i = 0; i < maps_.size(); ++i) {
      const MapWorkerCounters c = workers_[i]->counters();
      sdk::MapStats stats;
      check_status(maps_[i]->map->stats(stats), "map '" + maps_[i]->name + "' stats");
      const std::string p = "map_" + maps_[i]->name + "_";
      m[p + "plugin"] = maps_[i]->plugin;
      if (!maps_[i]->compute_plugin.empty()) m[p + "compute"] = maps_[i]->compute_plugin;
      m[p + "keyframes"] = stats.keyframes;
      m[p + "keyframes_dropped"] = c.keyframes_dropped;
      m[p + "steps"] = c.steps;
      m[p + "iterations"] = stats.iterations;
      m[p + "step_s"] = c.step_seconds;
      m[p + "progress_eval_s"] = c.checkpoint_seconds;
      m[p + "iterations_per_s"] = c.step_seconds > 0 ? stats.iterations / c.step_seconds : 0.0;
      m[p + "memory_bytes"] = stats.memory_bytes;
      if (std::isfinite(stats.loss)) m[p + "loss"] = stats.loss;
      for (const auto& [key, value] : stats.extra) m[p + key] = value;
      if (maps_[i]->compute) {
        sdk::MemoryUsage usage;
        if (maps_[i]->compute->memory_usage(usage).is_ok()) m[p + "compute_peak_bytes"] = usage.peak_bytes;
      }
      if (maps_[i]->compute_view && i < training_traffic_.size()) {
        // Between the map and its backend while tracking and training (versioned_compute.h):
        // PCIe copies and stalls on a GPU.
        const VersionedCompute::Traffic& traffic = training_traffic_[i];
        m[p + "compute_upload_bytes"] = traffic.upload_bytes;
        m[p + "compute_download_bytes"] = traffic.download_bytes;
        m[p + "compute_host_waits"] = traffic.host_waits;
        if (stats.iterations > 0) {
          const double iterations = static_cast<double>(stats.iterations);
          m[p + "compute_download_bytes_per_iteration"] = static_cast<double>(traffic.download_bytes) / iterations;
          m[p + "compute_host_waits_per_iteration"] = static_cast<double>(traffic.host_waits) / iterations;
        }
      }
      dropped = std::max<std::uint64_t>(dropped, c.keyframes_dropped);
    }
    // What the front end holds (SDK 1.3; older front ends have no stats() slot and report none).
    const PluginInfo* frontend_info = registry_.find(config_.frontend.plugin);
    if (frontend_info && frontend_info->sdk_minor >= 3) {
      sdk::FrontendStats fs;
      check_status(frontend_->stats(fs), "frontend '" + frontend_info->name + "' stats");
      m["frontend_keyframes"] = fs.keyframes;
      m["frontend_points"] = fs.points;
      m["frontend_memory_bytes"] = fs.memory_bytes;
      for (const auto& [key, value] : fs.extra) m["frontend_" + key] = value;
    }

    // Keyframes lost to busy mapping: withheld by the front end (never made) plus the most any
    // one map refused (a keyframe refused by two maps counts once there; per map: map_*_...).
    m["keyframes_dropped"] = dropped + log_.keyframes_withheld;

    // Trajectory and render evaluation.
    Sim3 alignment;
    bool aligned = false;
    if (config_.evaluation.enabled) {
      report("evaluating", dataset_->size());
      // A signal after tracking and its training (saving, the evaluation) ends the evaluation
      // (what is evaluated stays); one that stopped tracking or that training has been spent, so
      // there the evaluation stops on the second (RunCallbacks::cancel_evaluation).
      const CancelFunction cancelled = [this] {
        return (callbacks_.cancel_evaluation && callbacks_.cancel_evaluation->load()) ||
               (!interrupt_consumed_ && interrupted());
      };
      bool evaluation_cut = false;
      const Trajectory& gt = dataset_->ground_truth();
      // The headline ATE and the renders use the trajectory through the keyframes' final poses (as
      // ORB-SLAM2 reports it); the poses as tracked, before later BA / loop corrections, get
      // ate_online_*.
      const Trajectory corrected = log_.trajectory.corrected();
      if (gt.empty()) {
        spdlog::warn("dataset has no ground truth: trajectory and render metrics are skipped");
      } else if (corrected.size() >= 3) {
        merge_json(m, evaluate_trajectory(corrected, gt, config_, alignment, aligned));
        merge_json(m, evaluate_online_trajectory(log_.trajectory.online(), gt, config_));
        plot_trajectories(out + "/trajectory.png", transform_trajectory(corrected, alignment), gt,
                          dataset_->name());
      } else {
        spdlog::warn("only {} tracked frames: ATE needs at least 3", log_.trajectory.size());
        plot_trajectories(out + "/trajectory.png", {}, gt, dataset_->name());
      }
      if (!gt.empty()) merge_json(m, evaluate_refined_keyframes(log_.keyframes, gt, config_, map_dirs()));
      // Renders are compared in the ground-truth frame, which needs the estimate's alignment to
      // it (unless the user said the frames coincide with align: none).
      const bool frames_known =
          aligned || effective_align(config_.evaluation.align, config_.dataset.sensor) == AlignMode::none;
      if (!gt.empty() && !frames_known && !maps_.empty()) {
        spdlog::warn("no trajectory alignment to the ground truth: render metrics are skipped");
      }
      if (!gt.empty() && frames_known) {
        merge_map_render_metrics(m, *dataset_, config_, alignment, corrected, maps_, out + "/renders", cancelled);
        // Cut in the renders, or before the geometry metrics start: those are not started.
        evaluation_cut = m.value("evaluation_interrupted", false) || cancelled();
        if (!evaluation_cut) {
          const nlohmann::json geometry = evaluate_map_geometry(*dataset_, config_, alignment, map_dirs(),
                                                                out + "/geometry", out + "/sparse.ply", cancelled);
          evaluation_cut = geometry.value("evaluation_interrupted", false);
          merge_json(m, geometry);
        }
      }
      if (evaluation_cut) {
        m["evaluation_interrupted"] = true;
        m["interrupted"] = true;
        spdlog::warn("evaluation interrupted: metrics.json has what was evaluated before the signal");
      }
    }
    return m;
  }

  std::vector<std::pair<std::string, std::string>> map_dirs() const {
    std::vector<std::pair<std::string, std::string>> dirs;
    for (const auto& m : maps_) dirs.emplace_back(m->name, m->dir);
    return dirs;
  }

  // On a failed run: the tracking so far is still a result (hours of it, in a long run), written
  // whole, while metrics.json stays absent, so the folder does not pass for a finished run. Best
  // effort: the run's own error is the one reported.
  void keep_tracking_outputs(const std::string& out) noexcept {
    try {
      save_tracking_outputs(out);
      spdlog::warn("the run failed; its trajectory so far is in {}/trajectory.txt (no metrics.json: not a finished run)",
                   out);
    } catch (const std::exception& e) {
      spdlog::warn("the run failed and its trajectory could not be written: {}", e.what());
    } catch (...) {
    }
  }

  // The tracking log: trajectory (corrected and online), keyframes and frames.csv.
  void save_tracking_outputs(const std::string& out) {
    write_trajectory_tum(out + "/trajectory.txt", log_.trajectory.corrected());
    write_trajectory_tum(out + "/trajectory_online.txt", log_.trajectory.online());
    write_trajectory_tum(out + "/keyframes.txt", log_.keyframes);
    {
      std::ostringstream csv;
      csv << "frame_index,timestamp,wall_s,state,tracked_points,track_ms,keyframe_id,keyframe_dropped\n";
      csv << std::setprecision(12);
      for (const FrameRecord& r : log_.frames_log) {
        csv << r.index << "," << r.timestamp << "," << r.wall_s << "," << sdk::to_string(r.state) << ","
            << r.tracked_points << "," << r.track_ms << "," << r.keyframe_id << "," << (r.keyframe_dropped ? 1 : 0)
            << "\n";
      }
      write_text_atomic(out + "/frames.csv", csv.str());
    }
  }

  void save_outputs(const std::string& out, nlohmann::json& metrics) {
    report("saving", dataset_->size());
    save_tracking_outputs(out);
    std::vector<sdk::SparsePoint> points;
    check_status(frontend_->sparse_points(points), "frontend sparse_points");
    sdk::PointCloud sparse;
    for (const auto& p : points) {
      sparse.positions.push_back(p.position_world.cast<float>());
      sparse.colors.push_back(p.color);
    }
    write_ply(out + "/sparse.ply", sparse);
    bool first = true;
    for (std::size_t i = 0; i < maps_.size(); ++i) {
      const MapWorkerCounters c = workers_[i]->counters();
      if (c.loss_history.empty()) continue;
      std::ostringstream csv;
      csv << "seconds,loss\n";
      for (const auto& [t, loss] : c.loss_history) csv << t << "," << loss << "\n";
      write_text_atomic(maps_[i]->dir + "/loss.csv", csv.str());
    }
    {
      std::lock_guard<std::mutex> lock(progress_mutex_);
      for (std::size_t i = 0; i < maps_.size() && i < progress_.size(); ++i) {
        if (progress_[i].empty()) continue;
        std::ostringstream csv;
        csv << "training_s,wall_s,psnr_db,ssim,depth_l1_m,depth_hit_fraction,rendered_frames\n";
        for (const ProgressRow& r : progress_[i]) {
          csv << r.training_s << "," << r.wall_s << "," << r.psnr_db << "," << r.ssim << "," << r.depth_l1_m << ","
              << r.depth_hit_fraction << "," << r.frames << "\n";
        }
        write_text_atomic(maps_[i]->dir + "/progress.csv", csv.str());
      }
    }
    for (auto& m : maps_) {
      // The cloud before the snapshot: a map may reuse it in save (nerf_map's mesh is kept near
      // its dense cloud). Both are attempted before either failure stops the run, so one failing
      // does not lose the other.
      sdk::PointCloud dense;
      const sdk::Status exported = m->map->export_points(dense);
      const bool has_points = exported.code() != sdk::StatusCode::unimplemented;
      if (has_points && exported.is_ok()) {
        write_ply(m->dir + "/dense.ply", dense);
        if (first) write_ply(out + "/dense.ply", dense);
        metrics["map_" + m->name + "_dense_points"] = dense.positions.size();
        first = false;
      }
      check_status(m->map->save(m->dir), "map '" + m->name + "' save");
      if (has_points) check_status(exported, "map '" + m->name + "' export_points");
    }
  }

  const RunConfig& config_;
  const Registry& registry_;
  const RunCallbacks& callbacks_;
  std::atomic<bool> stop_{false};
  // Stage timings for metrics.json: background_step runs on the front end's mapping thread.
  std::atomic<std::int64_t> frontend_background_ns_{0};
  double frontend_finish_seconds_ = 0;
  std::vector<VersionedCompute::Traffic> training_traffic_;  // per map, when training ended
  // Per map index: backend traffic of the progress checkpoints' renders (subtracted from training).
  std::mutex evaluation_traffic_mutex_;
  std::map<std::size_t, VersionedCompute::Traffic> evaluation_traffic_;
  bool plugins_stopped_ = false;
  std::unique_ptr<Dataset> dataset_;
  std::unique_ptr<HostContextImpl> frontend_context_;
  PluginPtr<sdk::Frontend> frontend_;
  // Destroyed in reverse order: workers (threads) before the maps they drive.
  std::vector<std::unique_ptr<MapInstance>> maps_;
  std::vector<std::unique_ptr<MapWorker>> workers_;
  TrackingLog log_;
  std::mutex deliver_mutex_;
  std::unordered_map<std::uint64_t, std::size_t> keyframe_index_;      // id -> log_.keyframes index
  std::map<std::uint64_t, sdk::PoseCorrection> pending_corrections_;  // for keyframes not delivered yet
  std::mutex frontend_error_mutex_;
  sdk::Status frontend_error_;
};

}  // namespace

RunSummary run_pipeline(const RunConfig& config, const Registry& registry, const RunCallbacks& callbacks) {
  Pipeline pipeline(config, registry, callbacks);
  return pipeline.run();
}

}  // namespace orbeez
