#include "commands.h"

#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <atomic>
#include <csignal>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <map>
#include <optional>
#include <set>
#include <sstream>

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "orbeez/framework/config.h"
#include "orbeez/framework/evaluation.h"
#include "orbeez/framework/io.h"
#include "orbeez/framework/metrics_json.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/run.h"
#include "orbeez/framework/synthetic.h"
#include "orbeez/framework/text.h"
#include "orbeez/framework/trajectory.h"

extern char** environ;

namespace orbeez::cli {
namespace fs = std::filesystem;

ProgressBar::ProgressBar(std::string label, bool enabled)
    : label_(std::move(label)), enabled_(enabled), tty_(::isatty(STDERR_FILENO) != 0) {}

void ProgressBar::update(std::size_t done, std::size_t total, const std::string& suffix) {
  if (!enabled_ || total == 0) return;
  const double fraction = std::min(1.0, static_cast<double>(done) / total);
  if (tty_) {
    const int width = 30;
    const int filled = static_cast<int>(fraction * width);
    std::fprintf(stderr, "\r%s [%s%s] %zu/%zu %s\033[K", label_.c_str(), std::string(filled, '#').c_str(),
                 std::string(width - filled, '.').c_str(), done, total, suffix.c_str());
    std::fflush(stderr);
    drawn_ = true;
  } else {
    const int decile = static_cast<int>(fraction * 10);
    if (decile != last_decile_) {
      last_decile_ = decile;
      spdlog::info("{} {}/{} {}", label_, done, total, suffix);
    }
  }
}

void ProgressBar::finish() {
  if (drawn_) std::fprintf(stderr, "\n");
  drawn_ = false;
}

namespace {

std::string fmt_number(const nlohmann::json& m, const std::string& key, int precision, double scale = 1.0) {
  if (!m.contains(key) || !m[key].is_number()) return "-";
  std::ostringstream ss;
  ss << std::fixed << std::setprecision(precision) << m[key].get<double>() * scale;
  return ss.str();
}

}  // namespace

namespace {
// Ctrl-C (SIGINT) or SIGTERM during `orbeez run`: the first stops tracking (or, arriving during
// the evaluation, the evaluation) and the results are still written; a second one ends an
// evaluation the first did not reach; a third (default handler restored) ends the process.
// Signal handlers can only reach process state, so these are the CLI's globals.
std::atomic<bool> g_interrupt{false};
std::atomic<bool> g_cancel_evaluation{false};
std::atomic<int> g_signal{0};
std::atomic<int> g_signals{0};
extern "C" void on_sigint(int signal_number) {
  g_signal = signal_number;
  const int n = ++g_signals;
  if (n == 1) {
    g_interrupt = true;
  } else {
    g_cancel_evaluation = true;
    // Whichever of the two comes next ends the process (signal() is async-signal-safe).
    std::signal(SIGINT, SIG_DFL);
    std::signal(SIGTERM, SIG_DFL);
  }
}
}  // namespace

int run_command(const RunArgs& args, bool quiet) {
  const RunConfig config = load_config(args.config, args.overrides);
  switch (config.log.level) {
    case LogLevel::trace: spdlog::set_level(spdlog::level::trace); break;
    case LogLevel::debug: spdlog::set_level(spdlog::level::debug); break;
    case LogLevel::info: if (!quiet) spdlog::set_level(spdlog::level::info); break;
    case LogLevel::warn: spdlog::set_level(spdlog::level::warn); break;
    case LogLevel::error: spdlog::set_level(spdlog::level::err); break;
  }
  Registry registry;
  ProgressBar bar("tracking", !quiet);
  std::string stage = "tracking";
  RunCallbacks callbacks;
  callbacks.interrupt = &g_interrupt;
  callbacks.cancel_evaluation = &g_cancel_evaluation;
  std::signal(SIGINT, on_sigint);
  std::signal(SIGTERM, on_sigint);
  callbacks.progress = [&](const RunProgress& p) {
    if (p.stage != stage) {
      bar.finish();
      stage = p.stage;
      if (!quiet) spdlog::info("{}...", stage);
      return;
    }
    std::ostringstream suffix;
    suffix << "frames, " << p.keyframes << " keyframes, " << std::fixed << std::setprecision(1) << p.tracking_fps
           << " fps";
    bar.update(p.frames_done, p.frames_total, suffix.str());
  };
  const RunSummary summary = run_pipeline(config, registry, callbacks);
  bar.finish();
  std::signal(SIGINT, SIG_DFL);
  std::signal(SIGTERM, SIG_DFL);
  const bool interrupted = summary.metrics.value("interrupted", false);
  if (summary.metrics.value("evaluation_interrupted", false)) {
    std::cout << "orbeez run: evaluation interrupted; metrics.json covers what was evaluated before the signal\n";
  } else if (interrupted) {
    std::cout << "orbeez run: interrupted; results cover the frames tracked so far\n";
  }
  const nlohmann::json& m = summary.metrics;
  // One-line summary, then where the results are.
  std::cout << "orbeez run: " << m.value("frames", 0) << " frames, tracked "
            << fmt_number(m, "tracked_fraction", 1, 100.0) << "%, " << m.value("keyframes", 0) << " keyframes ("
            << m.value("keyframes_dropped", 0) << " dropped), ATE " << fmt_number(m, "ate_rmse_m", 4)
            << " m, PSNR " << fmt_number(m, "psnr_db", 2) << " dB, SSIM " << fmt_number(m, "ssim", 3)
            << ", Depth L1 " << fmt_number(m, "depth_l1_m", 4) << " m, tracking " << fmt_number(m, "tracking_fps", 1)
            << " fps\n";
  std::cout << "results: " << summary.output_dir << " (metrics.json, trajectory.txt, trajectory.png, renders/)\n";
  if (fs::exists(summary.output_dir + "/report.html")) {
    std::cout << "report: " << summary.output_dir << "/report.html\n";
  }
  // The shell convention 128 + signal (130 SIGINT, 143 SIGTERM); results are written nonetheless.
  return interrupted ? 128 + (g_signal.load() ? g_signal.load() : SIGINT) : 0;
}

int eval_command(const EvalArgs& args) {
  if (!args.run_dir.empty()) {
    if (!args.estimate.empty()) throw UsageError("pass either RUN_DIR or --estimate/--groundtruth, not both");
    Registry registry;
    const RunSummary summary = evaluate_run_dir(args.run_dir, registry);
    std::cout << summary.metrics.dump(2) << "\n";
    return 0;
  }
  if (args.estimate.empty() || args.groundtruth.empty()) {
    throw UsageError("orbeez eval needs RUN_DIR, or --estimate FILE --groundtruth FILE_OR_DATASET_DIR");
  }
  if (!fs::exists(args.estimate)) {
    throw UsageError("estimate file '" + args.estimate +
                     "' not found; pass the trajectory.txt of a run or another TUM/EuRoC/KITTI trajectory file");
  }
  const Trajectory estimate = read_trajectory(args.estimate);
  Trajectory groundtruth;
  if (fs::is_directory(args.groundtruth)) {
    DatasetOptions options;
    options.format = "auto";
    options.path = args.groundtruth;
    groundtruth = open_dataset(options)->ground_truth();
  } else if (fs::exists(args.groundtruth)) {
    groundtruth = read_trajectory(args.groundtruth);
  } else {
    throw UsageError("ground truth '" + args.groundtruth + "' not found; pass a trajectory file or a dataset folder");
  }
  if (groundtruth.empty()) throw UsageError("ground truth '" + args.groundtruth + "' holds no poses");
  const Alignment alignment = parse_alignment(args.align);
  AteResult ate;
  try {
    ate = compute_ate(estimate, groundtruth, alignment, args.max_dt);
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string(e.what()) + " (--max-dt widens matching)");
  }
  nlohmann::json metrics = ate_to_json(ate, alignment);
  merge_json(metrics, rpe_to_json(compute_rpe(estimate, groundtruth, args.rpe_delta_s, args.max_dt, ate.alignment.scale)));
  metrics["estimate_poses"] = estimate.size();
  metrics["groundtruth_poses"] = groundtruth.size();
  std::cout << metrics.dump(2) << "\n";
  if (!args.json.empty()) write_json_atomic(args.json, metrics);
  if (!args.plot.empty()) {
    plot_trajectories(args.plot, transform_trajectory(estimate, ate.alignment), groundtruth,
                      fs::path(args.estimate).filename().string());
  }
  return 0;
}

namespace {

// Runs `orbeez run` in a child process so each config gets a fresh process (fair peak memory,
// no state carried between runs). Returns the exit code.
int run_child(const std::string& exe, const std::vector<std::string>& arguments) {
  std::vector<char*> argv;
  argv.push_back(const_cast<char*>(exe.c_str()));
  for (const auto& a : arguments) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);
  pid_t pid;
  if (posix_spawn(&pid, exe.c_str(), nullptr, nullptr, argv.data(), environ) != 0) return 127;
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128;
}

struct Column {
  const char* title;
  const char* key;
  int precision;
  double scale;
};

const Column kColumns[] = {
    {"tracked %", "tracked_fraction", 1, 100.0},   {"keyframes", "keyframes", 0, 1.0},
    {"dropped", "keyframes_dropped", 0, 1.0},       {"ATE (m)", "ate_rmse_m", 4, 1.0},
    {"keyframe ATE (m)", "keyframe_ate_rmse_m", 4, 1.0},
    {"refined keyframe ATE (m)", "map_refined_keyframe_ate_rmse_m", 4, 1.0},
    {"rotation ratio", "rpe_rot_ratio", 3, 1.0},
    {"PSNR (dB)", "psnr_db", 2, 1.0},               {"SSIM", "ssim", 3, 1.0},
    {"Depth L1 (m)", "depth_l1_m", 4, 1.0},
    // The front end's sparse cloud and the first map's geometry against the ground-truth depth
    // (evaluation.geometry).
    {"sparse precision %", "sparse_cloud_precision", 1, 100.0},
    {"cloud precision %", "cloud_precision", 1, 100.0}, {"cloud recall %", "cloud_recall", 1, 100.0},
    {"mesh F-score", "mesh_fscore", 3, 1.0},
    {"tracking fps", "tracking_fps", 1, 1.0},
    {"map it/s", "map_iterations_per_s", 1, 1.0},
    // What the first map's backend sent back per training iteration (versioned_compute.h): on a
    // GPU, PCIe copies and stalls.
    {"map KiB down/it", "map_compute_download_bytes_per_iteration", 1, 1.0 / 1024},
    {"map waits/it", "map_compute_host_waits_per_iteration", 2, 1.0},
    {"peak MiB", "peak_rss_bytes", 0, 1.0 / (1 << 20)},
    {"wall (s)", "wall_time_s", 1, 1.0},
};

double median_of(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// (median, max - min) of a metric over the repeats of one config; nullopt if no run has it.
std::optional<std::pair<double, double>> summarize(const std::vector<nlohmann::json>& runs, const std::string& key,
                                                   double scale) {
  std::vector<double> values;
  for (const auto& m : runs)
    if (m.contains(key) && m[key].is_number()) values.push_back(m[key].get<double>() * scale);
  if (values.empty()) return std::nullopt;
  const auto [lo, hi] = std::minmax_element(values.begin(), values.end());
  return std::make_pair(median_of(values), *hi - *lo);
}

struct Variant {
  std::string name;                    // empty: no variants given (rows are the configs)
  std::vector<std::string> overrides;  // key=value, as --set
};

std::string trimmed(const std::string& s) {
  const auto first = s.find_first_not_of(" \t");
  if (first == std::string::npos) return {};
  return s.substr(first, s.find_last_not_of(" \t") - first + 1);
}

// "NAME: key=value; key=value" -> Variant. No variants -> one unnamed variant without overrides.
std::vector<Variant> parse_variants(const std::vector<std::string>& specs) {
  if (specs.empty()) return {Variant{}};
  std::vector<Variant> variants;
  for (const auto& spec : specs) {
    const auto colon = spec.find(':');
    Variant v;
    v.name = trimmed(spec.substr(0, colon));
    const bool named = colon != std::string::npos && !v.name.empty() &&
                       v.name.find_first_of("/\\=; \t") == std::string::npos && v.name != "." && v.name != "..";
    if (!named)
      throw UsageError("--variant '" + spec + "': expected 'NAME: key=value; key=value' (NAME without spaces, '/', "
                       "'=' or ';'; 'NAME:' alone for the baseline)");
    for (const auto& v2 : variants)
      if (v2.name == v.name) throw UsageError("--variant '" + v.name + "' is given twice; name each variant once");
    std::string rest = spec.substr(colon + 1);
    std::size_t begin = 0;
    while (begin <= rest.size()) {
      const auto end = std::min(rest.find(';', begin), rest.size());
      const std::string item = trimmed(rest.substr(begin, end - begin));
      if (!item.empty()) {
        if (item.find('=') == std::string::npos || item.front() == '=')
          throw UsageError("--variant '" + v.name + "': '" + item +
                           "' is not key=value; write it as --variant 'NAME: key=value; key=value'");
        v.overrides.push_back(item);
      }
      begin = end + 1;
    }
    variants.push_back(std::move(v));
  }
  return variants;
}

}  // namespace

int compare_command(const CompareArgs& args, const char* argv0) {
  if (args.repeat < 1) throw UsageError("--repeat must be >= 1");
  std::error_code ec;
  const fs::path exe_path = fs::read_symlink("/proc/self/exe", ec);
  const std::string exe = ec ? std::string(argv0) : exe_path.string();
  const std::vector<Variant> variants = parse_variants(args.variants);
  // One job per (config, variant): the rows of the table. Every config is validated with each
  // variant's overrides before spending time on any run, or creating anything on disk.
  // Each job's config is resolved now, with --set for every config, then the variant's.
  std::vector<RunConfig> jobs;
  std::vector<std::string> names;
  const Registry registry;
  for (const auto& c : args.configs) {
    for (const auto& v : variants) {
      std::vector<std::string> overrides = args.overrides;
      overrides.insert(overrides.end(), v.overrides.begin(), v.overrides.end());
      std::string name = fs::path(c).stem().string() + (v.name.empty() ? "" : "/" + v.name);
      while (std::count(names.begin(), names.end(), name)) name += "_";
      try {
        RunConfig job = load_config(c, overrides);
        // The plugins and their parameters too (a value out of range in the last variant must
        // not surface after the other rows ran).
        check_run_plugins(job, registry);
        jobs.push_back(std::move(job));
      } catch (const std::runtime_error& e) {
        // The config parser labels every override "--set"; name the variant it came from.
        std::string message = e.what();
        for (const std::string& item : v.overrides) {
          const std::string as_set = "--set " + item;
          const std::string as_variant = "--variant '" + v.name + "': " + item;
          for (auto at = message.find(as_set); at != std::string::npos; at = message.find(as_set, at + as_variant.size()))
            message.replace(at, as_set.size(), as_variant);
        }
        throw UsageError("compare row '" + name + "': " + message);
      }
      names.push_back(name);
    }
  }
  // Rows on different sequences (another dataset, another frame range) are still run, as they
  // can be a deliberate table, but their metrics do not compare like for like: say so once.
  {
    const auto sequence_of = [](const RunConfig& job) {
      const DatasetOptions& d = job.dataset;
      std::ostringstream key;
      key << d.format << " '" << d.path << "' start " << d.start << " stride " << d.stride << " max_frames "
          << d.max_frames;
      if (d.format == "synthetic") {
        const SyntheticOptions& o = d.synthetic;
        key << " (seed " << o.seed << ", " << o.frames << " frames, " << o.width << "x" << o.height << ", " << o.fps
            << " fps, " << o.fov_x_deg << " deg, " << o.path << ", noise " << o.noise_px << ")";
      }
      return key.str();
    };
    const std::string first = jobs.empty() ? std::string() : sequence_of(jobs[0]);
    for (std::size_t i = 1; i < jobs.size(); ++i) {
      const std::string other = sequence_of(jobs[i]);
      if (other == first) continue;
      spdlog::warn("compare: rows '{}' and '{}' run on different sequences ({} vs {}); their metrics are not "
                   "like for like",
                   names[0], names[i], first, other);
      break;
    }
  }
  ensure_writable_dir(args.out, "choose another with --out");
  // Every run reads the config as it was when the compare started, not the file at the time its
  // turn comes (a config edited during an hour-long compare would otherwise change later rows):
  // the resolved configs (dataset paths absolute, overrides applied) are written to
  // OUT/configs/<row>.yaml and the runs are made from those.
  std::vector<std::string> folders, snapshots;
  fs::create_directories(fs::path(args.out) / "configs");
  for (std::size_t i = 0; i < jobs.size(); ++i) {
    std::string folder = names[i];
    std::replace(folder.begin(), folder.end(), '/', '-');
    folders.push_back(folder);
    snapshots.push_back((fs::path(args.out) / "configs" / (folder + ".yaml")).string());
    write_text_atomic(snapshots.back(), to_yaml(jobs[i]));
  }
  std::vector<std::vector<nlohmann::json>> results(jobs.size());
  for (std::size_t i = 0; i < jobs.size(); ++i) {
    for (int r = 0; r < args.repeat; ++r) {
      const std::string run_dir =
          (fs::path(args.out) / (folders[i] + (args.repeat > 1 ? "_r" + std::to_string(r) : ""))).string();
      spdlog::info("compare: {} (run {}/{}) -> {}", names[i], r + 1, args.repeat, run_dir);
      std::vector<std::string> child{"-q", "run", snapshots[i]};
      child.push_back("--set");
      child.push_back("output.dir=" + run_dir);
      const int code = run_child(exe, child);
      if (code != 0) throw UsageError("run of '" + names[i] + "' failed (exit " + std::to_string(code) + ")");
      // A child that exits 0 always writes metrics.json; anything else here means the folder was
      // changed under us, which is worth one clear line rather than a JSON parser's exception.
      std::ifstream in(run_dir + "/metrics.json");
      nlohmann::json m = nlohmann::json::parse(in, nullptr, false);
      if (!in || m.is_discarded() || !m.is_object()) {
        throw UsageError("run of '" + names[i] + "' left no readable " + run_dir +
                         "/metrics.json; check the folder is not shared with another run");
      }
      // The first map's training throughput, backend traffic and refined-keyframe ATE (the L_rpj +
      // L_pht ablation), under config-independent keys; collected first, added after the iteration.
      nlohmann::json headline = nlohmann::json::object();
      for (const auto& [key, value] : m.items()) {
        for (const std::string suffix : {"_iterations_per_s", "_refined_keyframe_ate_rmse_m",
                                         "_compute_download_bytes_per_iteration", "_compute_host_waits_per_iteration"}) {
          const std::string general = "map" + suffix;
          if (key != general && key.rfind("map_", 0) == 0 && key.size() > suffix.size() &&
              key.compare(key.size() - suffix.size(), suffix.size(), suffix) == 0 && !m.contains(general) &&
              !headline.contains(general)) {
            headline[general] = value;
          }
        }
      }
      merge_json(m, headline);
      results[i].push_back(m);
    }
  }
  // Headline table (markdown): median over repeats, with half the spread when repeated.
  std::ostringstream md, csv;
  md << "| config |";
  for (const auto& c : kColumns) md << " " << c.title << " |";
  md << "\n|---|";
  for (std::size_t k = 0; k < std::size(kColumns); ++k) md << "---:|";
  md << "\n";
  const auto cell = [&](std::size_t config, const std::string& key, int precision, double scale) -> std::string {
    const auto s = summarize(results[config], key, scale);
    if (!s) return "-";
    std::ostringstream out;
    out << std::fixed << std::setprecision(precision) << s->first;
    if (args.repeat > 1) out << " ± " << s->second / 2;
    return out.str();
  };
  for (std::size_t i = 0; i < results.size(); ++i) {
    md << "| " << names[i] << " |";
    for (const auto& c : kColumns) md << " " << cell(i, c.key, c.precision, c.scale) << " |";
    md << "\n";
  }
  // Every numeric metric any run reported: a transposed markdown table and the CSV.
  std::set<std::string> keys;
  for (const auto& runs : results)
    for (const auto& m : runs)
      for (const auto& [key, value] : m.items())
        if (value.is_number()) keys.insert(key);
  md << "\n### All metrics\n\n| metric |";
  for (const auto& n : names) md << " " << n << " |";
  md << "\n|---|";
  for (std::size_t i = 0; i < names.size(); ++i) md << "---:|";
  md << "\n";
  for (const auto& key : keys) {
    md << "| " << key << " |";
    for (std::size_t i = 0; i < names.size(); ++i) md << " " << cell(i, key, 4, 1.0) << " |";
    md << "\n";
  }
  csv << "config";
  for (const auto& key : keys) csv << "," << key << (args.repeat > 1 ? "," + key + "_spread" : "");
  csv << "\n";
  for (std::size_t i = 0; i < results.size(); ++i) {
    csv << names[i] << std::setprecision(10);
    for (const auto& key : keys) {
      const auto s = summarize(results[i], key, 1.0);
      csv << ",";
      if (s) csv << s->first;
      if (args.repeat > 1) {
        csv << ",";
        if (s) csv << s->second;
      }
    }
    csv << "\n";
  }
  md << "\nMedian over " << args.repeat << " run(s) per config" << (args.repeat > 1 ? "; ± is half the spread (max - min)" : "")
     << ". Runs are sequential, each in its own process.\n";
  if (!args.variants.empty()) {
    md << "\nVariants (overrides on top of each config";
    if (!args.overrides.empty()) md << " and of --set for all";
    md << "):\n\n";
    for (const auto& v : variants) {
      md << "- `" << v.name << "`:";
      if (v.overrides.empty()) md << " none (baseline)";
      for (const auto& o : v.overrides) md << " `" << o << "`";
      md << "\n";
    }
  }
  write_text_atomic((fs::path(args.out) / "compare.md").string(), md.str());
  write_text_atomic((fs::path(args.out) / "compare.csv").string(), csv.str());
  std::cout << md.str();
  std::cout << "results: " << fs::absolute(args.out).string() << "/compare.md\n";
  return 0;
}

int plugins_command(const PluginsArgs& args) {
  Registry registry;
  if (!args.params_of.empty()) {
    const PluginInfo* info = registry.find(args.params_of);
    if (!info) {
      std::vector<std::string> names;
      for (const auto& p : registry.plugins()) names.push_back(p.name);
      const std::string guess = nearest_name(args.params_of, names);
      throw UsageError("unknown plugin '" + args.params_of + "'" +
                       (guess.empty() ? std::string() : " (did you mean '" + guess + "'?)") +
                       "; `orbeez plugins` lists them");
    }
    std::cout << info->name << " (" << sdk::to_string(info->kind) << " " << info->version << "): " << info->description
              << "\n";
    if (info->params.empty()) std::cout << "  (no parameters)\n";
    for (const auto& p : info->params) {
      std::cout << "  " << std::left << std::setw(22) << p.name << std::setw(10) << sdk::to_string(p.type)
                << "default " << std::setw(10) << (p.default_value.empty() ? "\"\"" : p.default_value);
      if (p.min <= p.max) std::cout << " range [" << p.min << ", " << p.max << "]";
      if (!p.choices.empty()) std::cout << " one of " << p.choices;
      std::cout << "\n      " << p.doc << "\n";
    }
    return 0;
  }
  std::cout << std::left << std::setw(18) << "NAME" << std::setw(10) << "KIND" << std::setw(9) << "VERSION"
            << std::setw(8) << "PARAMS" << "PATH\n";
  for (const auto& p : registry.plugins()) {
    std::cout << std::left << std::setw(18) << p.name << std::setw(10) << sdk::to_string(p.kind) << std::setw(9)
              << p.version << std::setw(8) << p.params.size() << p.path << "\n";
    std::cout << "    " << p.description << "\n";
    if (p.cuda_runtime_version > 0) {
      const int driver = cuda_driver_version();
      std::cout << "    CUDA runtime " << cuda_version_text(static_cast<int>(p.cuda_runtime_version)) << "; driver: "
                << (driver > 0 ? "CUDA " + cuda_version_text(driver)
                               : std::string("none found (the backend reports unavailable at configure)"))
                << "\n";
    }
    std::cout << "    params:";
    for (const auto& param : p.params) std::cout << " " << param.name << "=" << (param.default_value.empty() ? "\"\"" : param.default_value);
    std::cout << "\n";
  }
  for (const auto& r : registry.rejected()) std::cout << "refused " << r.path << ": " << r.reason << "\n";
  if (registry.plugins().empty()) {
    std::cout << "no plugins found in:";
    for (const auto& p : registry.search_paths()) std::cout << " " << p;
    std::cout << "\n(set ORBEEZ_PLUGIN_PATH)\n";
  }
  return 0;
}

int synth_command(const SynthArgs& args, bool quiet) {
  ProgressBar bar("synth", !quiet);
  write_synthetic_sequence(args.options, args.out, [&](std::size_t done, std::size_t total) {
    bar.update(done, total, "frames");
  });
  bar.finish();
  std::cout << "orbeez synth: " << args.options.frames << " frames (" << args.options.width << "x"
            << args.options.height << ", seed " << args.options.seed << ", path " << args.options.path
            << ") written to " << fs::absolute(args.out).string() << " (TUM RGB-D layout)\n";
  return 0;
}

int render_command(const RenderArgs& args, bool quiet) {
  Registry registry;
  RenderRunOptions options;
  options.poses = args.poses;
  options.out_dir = args.out;
  options.scale = args.scale;
  options.stride = args.stride;
  options.map = args.map;
  options.video = !args.no_video;
  options.sequence = args.sequence;
  ProgressBar bar("rendering", !quiet);
  options.progress = [&](std::size_t done, std::size_t total) { bar.update(done, total, "frames"); };
  const RenderRunResult result = render_run_dir(args.run_dir, registry, options);
  bar.finish();
  std::cout << "orbeez render: " << result.frames << " frames per map in " << result.out_dir << "\n";
  for (const std::string& video : result.videos) std::cout << "video: " << video << "\n";
  for (const std::string& dir : result.sequences) std::cout << "sequence (TUM RGB-D, metric depth): " << dir << "\n";
  return 0;
}

int export_command(const ExportArgs& args) {
  Registry registry;
  const std::vector<std::string> files = export_run_dir(args.run_dir, registry, args.out);
  for (const std::string& f : files) std::cout << "wrote " << f << "\n";
  return 0;
}

}  // namespace orbeez::cli
