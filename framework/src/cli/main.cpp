// The `orbeez` command line: run, eval, compare, plugins, synth, render, export.
//
// Exit codes: 0 success, 2 a problem with the user's input (config, dataset, plugin, output
// folder) reported as one line "error: <problem>; <fix>", 1 an internal error.
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <iostream>

#include <CLI/CLI.hpp>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "commands.h"
#include "orbeez/framework/config.h"
#include "orbeez/framework/dataset.h"
#include "orbeez/framework/registry.h"
#include "orbeez/framework/run.h"
#include "orbeez/framework/text.h"

int main(int argc, char** argv) {
  using namespace orbeez;
  // The host owns logging: one stderr logger, set as the default for host code; plugins log
  // through their HostContext into it.
  auto logger = spdlog::stderr_color_mt("orbeez");
  logger->set_pattern("[%H:%M:%S.%e] [%^%l%$] %v");
  spdlog::set_default_logger(logger);
  spdlog::set_level(spdlog::level::info);

  CLI::App app{"Orbeez: real-time visual SLAM with dense neural maps"};
  app.require_subcommand(1);
  app.set_version_flag("--version", std::string("orbeez 0.1.0 (SDK ") + std::to_string(ORBEEZ_SDK_VERSION_MAJOR) +
                                        "." + std::to_string(ORBEEZ_SDK_VERSION_MINOR) + ")");
  bool quiet = false, verbose = false;
  app.add_flag("-q,--quiet", quiet, "only warnings and errors");
  app.add_flag("-v,--verbose", verbose, "debug logging");

  cli::RunArgs run_args;
  auto* run = app.add_subcommand("run", "run a config: track, map, evaluate, write the output folder");
  run->add_option("config", run_args.config, "run config (YAML)")->required();
  run->add_option("--set", run_args.overrides, "override a config value, e.g. --set pipeline.mode=realtime");

  cli::EvalArgs eval_args;
  auto* eval = app.add_subcommand("eval", "recompute a run's metrics, or score any TUM trajectory");
  eval->add_option("run_dir", eval_args.run_dir, "output folder of an earlier `orbeez run`");
  eval->add_option("--estimate", eval_args.estimate, "trajectory file to score (TUM, EuRoC csv or KITTI)");
  eval->add_option("--groundtruth", eval_args.groundtruth, "ground-truth trajectory file, or a dataset folder");
  eval->add_option("--align", eval_args.align, "se3 | sim3 | none (default se3)")
      ->check(CLI::IsMember({"se3", "sim3", "none"}));
  eval->add_option("--max-dt", eval_args.max_dt, "timestamp association tolerance in seconds (default 0.02)")
      ->check(CLI::NonNegativeNumber);
  eval->add_option("--rpe-delta", eval_args.rpe_delta_s, "RPE frame spacing in seconds (default 1)");
  eval->add_option("--json", eval_args.json, "also write the metrics to this JSON file");
  eval->add_option("--plot", eval_args.plot, "also write a trajectory plot (PNG)");

  cli::CompareArgs compare_args;
  auto* compare = app.add_subcommand("compare", "run several configs on the same sequence and tabulate metrics");
  compare->add_option("configs", compare_args.configs, "run configs")->required();
  compare->add_option("--set", compare_args.overrides, "override applied to every config");
  compare->add_option("--variant", compare_args.variants,
                      "'NAME: key=value; key=value' - run every config once per variant with these overrides "
                      "(an ablation from one config; 'NAME:' alone is the baseline)");
  compare->add_option("--repeat", compare_args.repeat, "runs per config (median and spread reported)");
  compare->add_option("--out", compare_args.out, "folder for compare.md/compare.csv and the runs");

  cli::PluginsArgs plugins_args;
  auto* plugins = app.add_subcommand("plugins", "list the plugins found and their parameters");
  plugins->add_option("--params", plugins_args.params_of, "show the parameters of one plugin");

  cli::SynthArgs synth_args;
  auto* synth = app.add_subcommand("synth", "write the synthetic sequence in TUM RGB-D layout");
  synth->add_option("--out", synth_args.out, "output folder")->required();
  synth->add_option("--frames", synth_args.options.frames, "number of frames");
  synth->add_option("--seed", synth_args.options.seed, "scene and path seed");
  synth->add_option("--width", synth_args.options.width, "image width");
  synth->add_option("--height", synth_args.options.height, "image height");
  synth->add_option("--fps", synth_args.options.fps, "frame rate");
  synth->add_option("--path", synth_args.options.path, "orbit (closed loop) | sweep (open)")
      ->check(CLI::IsMember({"orbit", "sweep"}));
  synth->add_option("--noise", synth_args.options.noise_px, "image noise std-dev in grey levels");

  cli::RenderArgs render_args;
  auto* render = app.add_subcommand("render", "render a finished run's maps along a trajectory (PNG, MP4 with ffmpeg)");
  render->add_option("run_dir", render_args.run_dir, "output folder of an earlier `orbeez run`")->required();
  render->add_option("--poses", render_args.poses,
                     "TUM trajectory in the map's frame (default: the ground truth, aligned as in evaluation)");
  render->add_option("--out", render_args.out, "output folder (default RUN_DIR/render)");
  render->add_option("--scale", render_args.scale, "image scale of the dataset camera (default 1)");
  render->add_option("--stride", render_args.stride, "render every N-th pose (default 1)")
      ->check(CLI::PositiveNumber);
  render->add_option("--map", render_args.map, "render only this map");
  render->add_flag("--no-video", render_args.no_video, "write PNGs only, even when ffmpeg is present");
  render->add_flag("--sequence", render_args.sequence,
                   "also write each map's renders as a TUM RGB-D sequence (metric 16-bit depth, poses, "
                   "camera.yaml) in OUT/<map>_sequence, to run again as a dataset");

  cli::ExportArgs export_args;
  auto* export_cmd = app.add_subcommand("export", "write a finished run's dense cloud, sparse cloud and mesh");
  export_cmd->add_option("run_dir", export_args.run_dir, "output folder of an earlier `orbeez run`")->required();
  export_cmd->add_option("--out", export_args.out, "output folder (default RUN_DIR/export)");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // --help and --version arrive as "successful" parse errors and print their own text.
    if (e.get_exit_code() == 0) return app.exit(e);
    // A usage mistake is bad input like any other: one "error:" line, not CLI11's two-line form.
    const auto chosen = app.get_subcommands();
    if (chosen.empty()) {
      // CLI11 reports a misspelt command as "a subcommand is required"; name the word it did not know.
      for (int i = 1; i < argc; ++i) {
        const std::string word = argv[i];
        if (word.empty() || word[0] == '-') continue;
        std::vector<std::string> commands;
        for (const auto* sub : app.get_subcommands({})) commands.push_back(sub->get_name());
        const std::string guess = nearest_name(word, commands);
        std::cerr << "error: unknown command '" << word << "'"
                  << (guess.empty() ? std::string() : " (did you mean '" + guess + "'?)") << "; commands are "
                  << join(commands, ", ") << " (see `orbeez --help`)\n";
        return 2;
      }
    }
    const std::string help =
        chosen.empty() ? "orbeez --help" : "orbeez " + chosen.back()->get_name() + " --help";
    std::cerr << "error: " << e.what() << "; see `" << help << "`\n";
    return 2;
  }
  if (quiet) spdlog::set_level(spdlog::level::warn);
  if (verbose) spdlog::set_level(spdlog::level::debug);

  try {
    if (*run) return cli::run_command(run_args, quiet);
    if (*eval) return cli::eval_command(eval_args);
    if (*compare) return cli::compare_command(compare_args, argv[0]);
    if (*plugins) return cli::plugins_command(plugins_args);
    if (*synth) return cli::synth_command(synth_args, quiet);
    if (*render) return cli::render_command(render_args, quiet);
    if (*export_cmd) return cli::export_command(export_args);
  } catch (const std::runtime_error& e) {
    // Every user-facing error type (ConfigError, DatasetError, RegistryError, RunError,
    // UsageError) is a runtime_error, and so are file and format problems (unreadable
    // trajectory, unwritable file): all are the user's input, reported as one line.
    std::cerr << "error: " << e.what() << "\n";
    return 2;
  } catch (const std::exception& e) {
    std::cerr << "internal error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
