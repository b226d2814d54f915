// The CLI's subcommands, each a function returning the process exit code.
#pragma once

#include <stdexcept>
#include <string>
#include <vector>

#include "orbeez/framework/dataset.h"

namespace orbeez::cli {

struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct RunArgs {
  std::string config;
  std::vector<std::string> overrides;
};
struct EvalArgs {
  std::string run_dir;
  std::string estimate;
  std::string groundtruth;
  std::string align = "se3";
  double max_dt = 0.02;
  double rpe_delta_s = 1.0;
  std::string json;
  std::string plot;
};
struct CompareArgs {
  std::vector<std::string> configs;
  std::vector<std::string> overrides;
  // "NAME: key=value; key=value" (overrides may be empty: the baseline). With variants every
  // config runs once per variant, as row "<config stem>/<NAME>"; without, once as "<config stem>".
  std::vector<std::string> variants;
  int repeat = 1;
  std::string out = "runs/compare";
};
struct PluginsArgs {
  std::string params_of;
};
struct SynthArgs {
  std::string out;
  SyntheticOptions options;
};

struct RenderArgs {
  std::string run_dir;
  std::string poses;
  std::string out;
  double scale = 1.0;
  std::size_t stride = 1;
  std::string map;
  bool no_video = false;
  bool sequence = false;
};
struct ExportArgs {
  std::string run_dir;
  std::string out;
};

int run_command(const RunArgs& args, bool quiet);
int eval_command(const EvalArgs& args);
int compare_command(const CompareArgs& args, const char* argv0);
int plugins_command(const PluginsArgs& args);
int synth_command(const SynthArgs& args, bool quiet);
int render_command(const RenderArgs& args, bool quiet);
int export_command(const ExportArgs& args);

// A one-line progress bar on stderr when it is a terminal, else a log line every 10%.
class ProgressBar {
 public:
  ProgressBar(std::string label, bool enabled);
  void update(std::size_t done, std::size_t total, const std::string& suffix);
  void finish();

 private:
  std::string label_;
  bool enabled_;
  bool tty_;
  int last_decile_ = -1;
  bool drawn_ = false;
};

}  // namespace orbeez::cli
