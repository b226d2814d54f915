// The project rule for bad input, checked on the real `orbeez` binary: every mistake a user can
// make (config, dataset, plugin, output folder, command line) ends with exit code 2 and exactly one
// line "error: ..." on stderr that names the problem, never with a crash, an uncaught exception or a
// half-written result file.
#include <algorithm>
#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <csignal>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "orbeez/sdk/version.h"
#include "test_support.h"

namespace {
namespace fs = std::filesystem;

struct CliResult {
  int exit_code = -1;  // -1 when the process did not exit normally
  int signal = 0;      // the signal that ended it, 0 if none
  std::string out;
  std::string err;
};

std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void write_file(const std::string& path, const std::string& text) {
  fs::create_directories(fs::path(path).parent_path());
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << text;
  ASSERT_TRUE(out.good()) << "cannot write test file " << path;
}

// Runs the CLI as a child process (fork/exec, no shell, so paths need no quoting) with stdout and
// stderr captured through files. `env` adds or replaces environment variables in the child only.
CliResult run_cli(const std::vector<std::string>& args, const std::map<std::string, std::string>& env = {}) {
  static int calls = 0;
  const std::string capture = orbeez::test::make_temp_dir("cli-capture-" + std::to_string(calls++));
  const std::string out_path = capture + "/stdout", err_path = capture + "/stderr";
  std::vector<std::string> argv_storage{ORBEEZ_CLI};
  argv_storage.insert(argv_storage.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : argv_storage) argv.push_back(a.data());
  argv.push_back(nullptr);

  const pid_t pid = ::fork();
  if (pid == 0) {
    const int out_fd = ::open(out_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    const int err_fd = ::open(err_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (out_fd < 0 || err_fd < 0) ::_exit(126);
    ::dup2(out_fd, STDOUT_FILENO);
    ::dup2(err_fd, STDERR_FILENO);
    for (const auto& [key, value] : env) ::setenv(key.c_str(), value.c_str(), 1);
    // A hung child must not hang the suite: SIGALRM survives exec and ends it (reported below).
    ::alarm(120);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  CliResult result;
  int status = 0;
  if (pid < 0 || ::waitpid(pid, &status, 0) != pid) {
    ADD_FAILURE() << "cannot start " << ORBEEZ_CLI << ": " << std::strerror(errno);
    return result;
  }
  if (WIFEXITED(status)) result.exit_code = WEXITSTATUS(status);
  if (WIFSIGNALED(status)) result.signal = WTERMSIG(status);
  result.out = read_file(out_path);
  result.err = read_file(err_path);
  std::error_code ec;
  fs::remove_all(capture, ec);
  return result;
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);)
    if (!line.empty()) lines.push_back(line);
  return lines;
}

// Every file under `dir` whose name marks an interrupted atomic write ("<name>.tmp-<pid>").
std::vector<std::string> temp_leftovers(const std::string& dir) {
  std::vector<std::string> found;
  std::error_code ec;
  if (dir.empty() || !fs::exists(dir, ec)) return found;
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::recursive_directory_iterator();
       it.increment(ec)) {
    if (it->path().filename().string().find(".tmp-") != std::string::npos)
      found.push_back(it->path().string());
  }
  return found;
}

std::string describe(const CliResult& r) {
  std::ostringstream ss;
  ss << "exit " << r.exit_code << (r.signal ? ", killed by signal " + std::to_string(r.signal) : "")
     << "\n--- stderr ---\n"
     << r.err << "--- stdout ---\n"
     << r.out;
  return ss.str();
}

// The rule itself. `mentions` are the key words the error line must contain; `out_dir`, when
// given, is searched for half-written files.
void expect_refusal(const CliResult& r, const std::vector<std::string>& mentions,
                    const std::string& out_dir = "") {
  SCOPED_TRACE(describe(r));
  EXPECT_EQ(r.signal, 0) << "the CLI crashed";
  EXPECT_EQ(r.exit_code, 2);
  for (const char* crash :
       {"terminate called", "core dumped", "Aborted", "Segmentation fault", "internal error", "what():"}) {
    EXPECT_EQ(r.err.find(crash), std::string::npos) << "stderr shows a crash: " << crash;
  }
  const std::vector<std::string> lines = lines_of(r.err);
  ASSERT_FALSE(lines.empty()) << "nothing on stderr";
  std::size_t error_lines = 0;
  for (const auto& line : lines) {
    if (line.rfind("error: ", 0) == 0) {
      ++error_lines;
    } else {
      // With -q only warnings may precede the error, and they come through spdlog ("[time] [level]").
      EXPECT_EQ(line.rfind("[", 0), 0u) << "stray stderr line: " << line;
    }
  }
  EXPECT_EQ(error_lines, 1u) << "expected exactly one 'error: ' line";
  const std::string& last = lines.back();
  EXPECT_EQ(last.rfind("error: ", 0), 0u) << "the error must be the last line";
  for (const auto& m : mentions)
    EXPECT_NE(last.find(m), std::string::npos) << "error line does not mention '" << m << "'";
  for (const auto& f : temp_leftovers(out_dir)) ADD_FAILURE() << "half-written file left behind: " << f;
}

class CliBadInput : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(fs::exists(ORBEEZ_CLI)) << ORBEEZ_CLI << " is missing; build the orbeez target";
    dir_ = orbeez::test::make_temp_dir("cli-bad-input");
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  // A small, fast, valid run config on the synthetic sequence; `maps` replaces the maps section.
  std::string write_config(const std::string& name, const std::string& out_dir,
                           const std::string& maps = "[{plugin: points_map, name: points}]",
                           const std::string& mode = "sequential") {
    const std::string path = dir_ + "/" + name;
    write_file(path,
               "dataset:\n"
               "  format: synthetic\n"
               "  sensor: rgbd\n"
               "  synthetic: {seed: 3, frames: 6, width: 64, height: 48, path: orbit}\n"
               "frontend: {plugin: replay_frontend}\n"
               "maps: " +
                   maps +
                   "\n"
                   "pipeline: {mode: " +
                   mode +
                   "}\n"
                   "evaluation: {save_renders: 1}\n"
                   "output: {dir: " +
                   out_dir + "}\n");
    return path;
  }

  // A run config on a TUM-layout folder.
  std::string write_tum_config(const std::string& name, const std::string& dataset_dir,
                               const std::string& out_dir) {
    const std::string path = dir_ + "/" + name;
    write_file(path, "dataset: {format: tum, path: " + dataset_dir +
                         ", sensor: monocular}\n"
                         "frontend: {plugin: replay_frontend}\n"
                         "maps: [{plugin: points_map}]\n"
                         "pipeline: {mode: sequential}\n"
                         "output: {dir: " +
                         out_dir + "}\n");
    return path;
  }

  // A TUM folder of our own: camera.yaml, and rgb.txt listing `images` (name -> file contents;
  // empty contents = listed but not written).
  std::string write_tum_folder(const std::string& name,
                               const std::vector<std::pair<std::string, std::string>>& images) {
    const std::string root = dir_ + "/" + name;
    write_file(root + "/camera.yaml",
               "camera: {model: pinhole, width: 64, height: 48, fx: 50, fy: 50, cx: 32, cy: 24, "
               "distortion: [0,0,0,0,0]}\n");
    std::string list = "# color images\n# timestamp filename\n";
    double t = 100.0;
    for (const auto& [file, contents] : images) {
      list += std::to_string(t) + " " + file + "\n";
      t += 0.1;
      if (!contents.empty()) write_file(root + "/" + file, contents);
    }
    write_file(root + "/rgb.txt", list);
    return root;
  }

  // Plugin fixtures are built by test_fixture_plugins, which test_registry pulls in.
  bool fixtures_built(const std::string& plugin) const {
    return fs::exists(std::string(ORBEEZ_TEST_PLUGIN_DIR) + "/orbeez_" + plugin + ".so");
  }
  std::map<std::string, std::string> fixture_env() const {
    return {{"ORBEEZ_PLUGIN_PATH", ORBEEZ_TEST_PLUGIN_DIR}};
  }

  std::string dir_;
};

#define REQUIRE_FIXTURE(plugin) \
  if (!fixtures_built(plugin))  \
  GTEST_SKIP() << "fixture plugin '" << plugin << "' not built; build the test_fixture_plugins target"

// A baseline: the config the other cases break is itself good, so each refusal is caused by the
// one thing the case changes.
TEST_F(CliBadInput, BaselineConfigRuns) {
  const std::string out = dir_ + "/out";
  const CliResult r = run_cli({"-q", "run", write_config("ok.yaml", out)});
  ASSERT_EQ(r.exit_code, 0) << describe(r);
  EXPECT_TRUE(fs::exists(out + "/metrics.json"));
  EXPECT_TRUE(temp_leftovers(out).empty());
}

TEST_F(CliBadInput, MissingConfig) {
  expect_refusal(run_cli({"-q", "run", dir_ + "/missing.yaml"}), {"missing.yaml", "not found"});
}

TEST_F(CliBadInput, UnreadableConfig) {
  // A folder where the file should be: unreadable as a config for every user, root included.
  fs::create_directories(dir_ + "/folder.yaml");
  expect_refusal(run_cli({"-q", "run", dir_ + "/folder.yaml"}), {"folder.yaml"});
  if (::geteuid() != 0) {  // permission bits do not stop root
    const std::string path = write_config("locked.yaml", dir_ + "/out");
    ::chmod(path.c_str(), 0);
    expect_refusal(run_cli({"-q", "run", path}), {"locked.yaml"}, dir_ + "/out");
  }
}

TEST_F(CliBadInput, BadYaml) {
  write_file(dir_ + "/bad.yaml", "dataset: {format: synthetic\nmaps: [1,\n");
  expect_refusal(run_cli({"-q", "run", dir_ + "/bad.yaml"}), {"bad.yaml", "line"});
  write_file(dir_ + "/tabs.yaml", "dataset:\n\tformat: tum\n");
  expect_refusal(run_cli({"-q", "run", dir_ + "/tabs.yaml"}), {"tabs.yaml"});
}

TEST_F(CliBadInput, MissingDataset) {
  const std::string out = dir_ + "/out";
  const std::string config = write_tum_config("tum.yaml", dir_ + "/no_such_dataset", out);
  expect_refusal(run_cli({"-q", "run", config}), {"no_such_dataset", "dataset.path"}, out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json"));
}

TEST_F(CliBadInput, UnreadableDataset) {
  // rgb.txt is a folder: the list cannot be read, whoever runs the test.
  const std::string root = write_tum_folder("tum", {});
  fs::remove(root + "/rgb.txt");
  fs::create_directories(root + "/rgb.txt");
  const std::string out = dir_ + "/out";
  expect_refusal(run_cli({"-q", "run", write_tum_config("tum.yaml", root, out)}), {"rgb.txt"}, out);
}

TEST_F(CliBadInput, UnknownPluginSuggestsNearestName) {
  const std::string out = dir_ + "/out";
  const std::string config = write_config("ok.yaml", out);
  expect_refusal(run_cli({"-q", "run", config, "--set", "frontend.plugin=replay_fronted"}),
                 {"replay_fronted", "did you mean 'replay_frontend'"}, out);
  expect_refusal(
      run_cli({"-q", "run", config, "--set", "maps.0.plugin=point_map", "--set", "output.overwrite=true"}),
      {"point_map", "did you mean 'points_map'"}, out);
}

// Set-up failures (a plugin refused, unknown or misconfigured) must not touch the output folder:
// a fresh one is not left behind half made, and an earlier run's results stay whole.
TEST_F(CliBadInput, ASetUpFailureLeavesNoFolderAndAnEarlierRunWhole) {
  const std::string fresh = dir_ + "/fresh";
  const std::string bad_param = write_config("bad_param.yaml", fresh, "[{plugin: points_map, params: {voxel_size: -1}}]");
  expect_refusal(run_cli({"-q", "run", bad_param}), {"voxel_size"});
  EXPECT_FALSE(fs::exists(fresh)) << "a run that never started left its output folder";
  expect_refusal(run_cli({"-q", "run", write_config("unknown.yaml", fresh, "[{plugin: point_map}]")}),
                 {"point_map"});
  EXPECT_FALSE(fs::exists(fresh));

  const std::string out = dir_ + "/good";
  ASSERT_EQ(run_cli({"-q", "run", write_config("good.yaml", out)}).exit_code, 0);
  const std::string metrics = read_file(out + "/metrics.json");
  const std::string resolved = read_file(out + "/config.resolved.yaml");
  ASSERT_FALSE(metrics.empty());
  std::vector<std::string> before;
  for (const auto& e : fs::recursive_directory_iterator(out)) before.push_back(e.path().string());
  std::sort(before.begin(), before.end());
  // Overwriting it with a config whose set-up fails: a bad parameter, then a map of another name
  // (its maps/<name> folder would be new).
  for (const std::string& maps : {std::string("[{plugin: points_map, name: points, params: {voxel_size: -1}}]"),
                                  std::string("[{plugin: points_map, name: other, params: {voxel_size: -1}}]")}) {
    const std::string config = write_config("overwrite.yaml", out, maps);
    expect_refusal(run_cli({"-q", "run", config, "--set", "output.overwrite=true"}), {"voxel_size"}, out);
    EXPECT_EQ(read_file(out + "/metrics.json"), metrics) << "the earlier run's metrics.json changed";
    EXPECT_EQ(read_file(out + "/config.resolved.yaml"), resolved) << "the earlier run's config changed";
    std::vector<std::string> after;
    for (const auto& e : fs::recursive_directory_iterator(out)) after.push_back(e.path().string());
    std::sort(after.begin(), after.end());
    EXPECT_EQ(after, before) << "files came or went in the earlier run's folder";
  }
}

TEST_F(CliBadInput, AbiMismatchedPluginNamesBothVersions) {
  REQUIRE_FIXTURE("bad_sdk_major");
  const std::string out = dir_ + "/out";
  const std::string config = write_config("abi.yaml", out, "[{plugin: bad_sdk_major}]");
  const std::string plugin_sdk = "SDK " + std::to_string(ORBEEZ_SDK_VERSION_MAJOR + 1) + ".";
  const std::string host_sdk = "SDK " + std::to_string(ORBEEZ_SDK_VERSION_MAJOR) + ".";
  expect_refusal(run_cli({"-q", "run", config}, fixture_env()),
                 {"bad_sdk_major", "refused", plugin_sdk, host_sdk}, out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json"));
}

TEST_F(CliBadInput, CorruptImage) {
  const std::string root =
      write_tum_folder("tum", {{"rgb/1.png", "this is not a png"}, {"rgb/2.png", "nor this"}});
  const std::string out = dir_ + "/out";
  expect_refusal(run_cli({"-q", "run", write_tum_config("tum.yaml", root, out)}), {"rgb/1.png", "corrupt"},
                 out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json"));
  // The realtime loader thread hits the same image: the error must reach the main thread intact.
  expect_refusal(run_cli({"-q", "run", write_tum_config("tum.yaml", root, out), "--set",
                          "pipeline.mode=realtime", "--set", "output.overwrite=true"}),
                 {"rgb/1.png", "corrupt"}, out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json"));
}

TEST_F(CliBadInput, MissingImage) {
  const std::string root = write_tum_folder("tum", {{"rgb/1.png", ""}});
  const std::string out = dir_ + "/out";
  expect_refusal(run_cli({"-q", "run", write_tum_config("tum.yaml", root, out)}),
                 {"rgb/1.png", "does not exist"}, out);
}

TEST_F(CliBadInput, EmptySequence) {
  const std::string root = write_tum_folder("tum", {});
  const std::string out = dir_ + "/out";
  expect_refusal(run_cli({"-q", "run", write_tum_config("tum.yaml", root, out)}), {"rgb.txt", "no images"},
                 out);
  // A sequence that start/stride leave empty.
  expect_refusal(run_cli({"-q", "run", write_config("ok.yaml", dir_ + "/out2"), "--set", "dataset.start=50"}),
                 {"start"}, dir_ + "/out2");
}

TEST_F(CliBadInput, GroundTruthCoversNoFrame) {
  // Estimate at t = 1..1.3 s, ground truth at t = 500..503 s: nothing can be associated.
  std::string estimate, groundtruth;
  for (int i = 0; i < 4; ++i) {
    estimate += std::to_string(1.0 + 0.1 * i) + " " + std::to_string(0.1 * i) + " 0 0 0 0 0 1\n";
    groundtruth += std::to_string(500.0 + i) + " " + std::to_string(0.1 * i) + " 0 0 0 0 0 1\n";
  }
  write_file(dir_ + "/estimate.txt", estimate);
  write_file(dir_ + "/groundtruth.txt", groundtruth);
  const std::string json = dir_ + "/eval/metrics.json";
  fs::create_directories(dir_ + "/eval");
  expect_refusal(run_cli({"-q", "eval", "--estimate", dir_ + "/estimate.txt", "--groundtruth",
                          dir_ + "/groundtruth.txt", "--json", json}),
                 {"matched", "--max-dt"}, dir_ + "/eval");
  EXPECT_FALSE(fs::exists(json)) << "a refused evaluation must not write metrics";

  // The same ground truth inside a TUM folder whose frames it does not cover.
  const std::string root = write_tum_folder("tum", {{"rgb/1.png", "x"}, {"rgb/2.png", "x"}});
  write_file(root + "/groundtruth.txt", groundtruth);
  expect_refusal(run_cli({"-q", "eval", "--estimate", dir_ + "/estimate.txt", "--groundtruth", root}),
                 {"ground truth", "covers none of the frames"});
  // A run on that folder is refused up front instead of silently skipping the evaluation.
  const std::string config = dir_ + "/tum_run.yaml";
  write_file(config, "dataset: {format: tum, path: " + root +
                         ", sensor: monocular}\nfrontend: {plugin: replay_frontend}\noutput: {dir: " + dir_ +
                         "/tum_run}\n");
  expect_refusal(run_cli({"-q", "run", config}), {"ground truth", "covers none of the frames"});
}

// The replay front end on a sequence without ground truth (and no trajectory file) has nothing
// to replay: one error naming the way out, not a finished run that tracked 0 %.
TEST_F(CliBadInput, ReplayWithoutPosesSaysWhatToGive) {
  const std::string root = dir_ + "/synth";
  ASSERT_EQ(run_cli({"-q", "synth", "--out", root, "--frames", "5", "--width", "64", "--height", "48"}).exit_code, 0);
  fs::remove(root + "/groundtruth.txt");
  const std::string out = dir_ + "/out";
  const std::string config = dir_ + "/replay.yaml";
  write_file(config, "dataset: {format: tum, path: " + root +
                         ", sensor: rgbd, camera: {fx: 50, fy: 50, cx: 32, cy: 24, width: 64, height: 48}}\n"
                         "frontend: {plugin: replay_frontend}\nmaps: []\noutput: {dir: " + out + "}\n");
  expect_refusal(run_cli({"-q", "run", config}),
                 {"replay_frontend had no pose for any of the 5 frames", "frontend.params.trajectory"}, out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json"));
}

// A corrupt image part way through a sequence stops the run with one line naming the file; the
// frames tracked before it are kept (trajectory.txt, frames.csv), with no metrics.json. Both modes.
TEST_F(CliBadInput, ACorruptImagePartWayKeepsTheFramesBeforeIt) {
  const std::string root = dir_ + "/synth";
  ASSERT_EQ(run_cli({"-q", "synth", "--out", root, "--frames", "8", "--width", "64", "--height", "48"}).exit_code, 0);
  std::vector<std::string> images;
  for (const auto& e : fs::directory_iterator(root + "/rgb")) images.push_back(e.path().string());
  std::sort(images.begin(), images.end());
  ASSERT_EQ(images.size(), 8u);
  fs::resize_file(images[5], fs::file_size(images[5]) / 2);  // frame 5 cut short
  for (const std::string mode : {"sequential", "realtime"}) {
    SCOPED_TRACE(mode);
    const std::string out = dir_ + "/out_" + mode;
    const std::string config = dir_ + "/cut_" + mode + ".yaml";
    write_file(config, "dataset: {format: tum, path: " + root +
                           ", sensor: rgbd, camera: {fx: 50, fy: 50, cx: 32, cy: 24, width: 64, height: 48}}\n"
                           "frontend: {plugin: replay_frontend}\nmaps: []\npipeline: {mode: " + mode +
                           ", pace: max}\noutput: {dir: " + out + "}\n");
    expect_refusal(run_cli({"-q", "run", config}), {fs::path(images[5]).filename().string(), "truncated"}, out);
    EXPECT_FALSE(fs::exists(out + "/metrics.json"));
    ASSERT_TRUE(fs::exists(out + "/trajectory.txt")) << "the frames tracked before the bad image were lost";
    std::ifstream trajectory(out + "/trajectory.txt");
    std::string line;
    int poses = 0;
    while (std::getline(trajectory, line)) poses += !line.empty() && line[0] != '#';
    // Sequential tracks frames 0-4 before it loads the cut one; realtime's loader runs up to four
    // frames ahead of tracking, so tracking may stop sooner.
    if (mode == "sequential") {
      EXPECT_EQ(poses, 5) << "frames 0-4 come before the cut image";
    } else {
      EXPECT_GE(poses, 1);
      EXPECT_LE(poses, 5);
    }
  }
}

TEST_F(CliBadInput, GroundTruthCoversNoFrameOfRealDataset) {
  ORBEEZ_REQUIRE_DATASET(seven_scenes, "7scenes_redkitchen_a");
  // 7-Scenes frames are at n / 30 s (0 .. 16.7 s); this estimate lies an hour later.
  std::string estimate;
  for (int i = 0; i < 5; ++i) estimate += std::to_string(3600.0 + i) + " 0 0 0 0 0 0 1\n";
  write_file(dir_ + "/estimate.txt", estimate);
  expect_refusal(run_cli({"-q", "eval", "--estimate", dir_ + "/estimate.txt", "--groundtruth", seven_scenes}),
                 {"matched"});
}

TEST_F(CliBadInput, OutputFolderNotWritable) {
  // A folder below a regular file cannot be created, for root too.
  write_file(dir_ + "/a_file", "x");
  const std::string out = dir_ + "/a_file/out";
  expect_refusal(run_cli({"-q", "run", write_config("ok.yaml", out)}), {"a_file/out", "output.dir"});
  if (::geteuid() != 0) {
    fs::create_directories(dir_ + "/locked");
    ::chmod((dir_ + "/locked").c_str(), 0555);
    expect_refusal(run_cli({"-q", "run", write_config("ok.yaml", dir_ + "/locked/out")}),
                   {"locked", "output.dir"});
    ::chmod((dir_ + "/locked").c_str(), 0755);
  }
}

TEST_F(CliBadInput, BadSet) {
  const std::string out = dir_ + "/out";
  const std::string config = write_config("ok.yaml", out);
  expect_refusal(run_cli({"-q", "run", config, "--set", "nope"}), {"--set", "nope", "KEY.PATH=VALUE"}, out);
  expect_refusal(run_cli({"-q", "run", config, "--set", "pipelin.mode=realtime"}),
                 {"pipelin", "did you mean 'pipeline'"}, out);
  expect_refusal(run_cli({"-q", "run", config, "--set", "pipeline.mode=fast"}), {"pipeline.mode", "fast"},
                 out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json"));
}

TEST_F(CliBadInput, BadPluginParams) {
  const std::string out = dir_ + "/out";
  const std::string config = write_config("ok.yaml", out);
  expect_refusal(run_cli({"-q", "run", config, "--set", "maps.0.params.voxel_size=abc"}),
                 {"voxel_size", "abc"}, out);
  expect_refusal(run_cli({"-q", "run", config, "--set", "maps.0.params.voxelsize=0.1", "--set",
                          "output.overwrite=true"}),
                 {"voxelsize", "did you mean 'voxel_size'", "orbeez plugins --params points_map"}, out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json"));
}

TEST_F(CliBadInput, EvalMissingEstimate) {
  expect_refusal(run_cli({"-q", "eval", "--estimate", dir_ + "/missing.txt", "--groundtruth", "x"}),
                 {"missing.txt", "not found"});
}

TEST_F(CliBadInput, EvalOfNonRunFolder) {
  fs::create_directories(dir_ + "/not_a_run");
  expect_refusal(run_cli({"-q", "eval", dir_ + "/not_a_run"}), {"not_a_run", "not a run folder"},
                 dir_ + "/not_a_run");
  EXPECT_FALSE(fs::exists(dir_ + "/not_a_run/metrics.json"));
}

TEST_F(CliBadInput, EvalOfFailedRun) {
  REQUIRE_FIXTURE("throwing_map");
  // The run fails while saving, after trajectory.txt is written: the folder is incomplete, and
  // `orbeez eval` must say so instead of writing a metrics.json that makes it look finished.
  const std::string out = dir_ + "/out";
  const std::string config =
      write_config("throw.yaml", out, "[{plugin: throwing_map, params: {throw_in: save}}]");
  ASSERT_EQ(run_cli({"-q", "run", config}, fixture_env()).exit_code, 2);
  expect_refusal(run_cli({"-q", "eval", out}, fixture_env()), {"metrics.json", "did not finish"}, out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json"));
}

TEST_F(CliBadInput, PluginsParamsOfUnknownPlugin) {
  expect_refusal(run_cli({"-q", "plugins", "--params", "nope"}), {"nope", "orbeez plugins"});
  expect_refusal(run_cli({"-q", "plugins", "--params", "points_mapp"}), {"did you mean 'points_map'"});
}

TEST_F(CliBadInput, CompareWithOneBadConfigRunsNothing) {
  const std::string good = write_config("good.yaml", dir_ + "/unused");
  write_file(dir_ + "/broken.yaml", "dataset: [\n");
  const std::string out = dir_ + "/compare";
  expect_refusal(run_cli({"-q", "compare", good, dir_ + "/broken.yaml", "--out", out}), {"broken.yaml"}, out);
  // Validation comes first: not even the good config's run folder may exist.
  EXPECT_FALSE(fs::exists(out))
      << "compare created its folder (or started a run) before checking every config";
}

// A plugin parameter out of range in the second variant is found before the first row runs, and
// the error names the variant, not a --set the user never typed.
TEST_F(CliBadInput, CompareChecksEveryVariantsPluginParametersFirst) {
  const std::string config = write_config("base.yaml", dir_ + "/unused");
  const std::string out = dir_ + "/compare";
  expect_refusal(run_cli({"-q", "compare", config, "--variant", "a:", "--variant",
                          "b: maps.0.params.voxel_size=-1", "--out", out}),
                 {"compare row 'base/b'", "voxel_size", "--variant 'b'"}, out);
  EXPECT_FALSE(fs::exists(out)) << "compare ran (or created) something before checking every row";
  expect_refusal(run_cli({"-q", "compare", config, "--variant", "a:", "--variant", "b: maps.0.plugin=point_map",
                          "--out", out}),
                 {"compare row 'base/b'", "point_map", "did you mean 'points_map'"}, out);
  EXPECT_FALSE(fs::exists(out));
  expect_refusal(run_cli({"-q", "compare", config, "--variant", "b: pipeline.sead=1", "--out", out}),
                 {"--variant 'b': pipeline.sead=1", "did you mean 'pipeline.seed'"});
}

// Rows on different sequences still run (a deliberate table), with one warning that their
// metrics are not like for like; rows on one sequence get none.
TEST_F(CliBadInput, CompareWarnsWhenRowsRunOnDifferentSequences) {
  const std::string config = write_config("base.yaml", dir_ + "/unused");
  const CliResult other = run_cli({"-q", "compare", config, "--variant", "a:", "--variant",
                                   "b: dataset.synthetic.seed=4", "--out", dir_ + "/cmp_other"});
  ASSERT_EQ(other.exit_code, 0) << describe(other);
  EXPECT_NE(other.err.find("run on different sequences"), std::string::npos) << other.err;
  EXPECT_NE(other.err.find("seed 4"), std::string::npos) << other.err;
  const CliResult same = run_cli({"-q", "compare", config, "--variant", "a:", "--variant",
                                  "b: maps.0.params.voxel_size=0.1", "--out", dir_ + "/cmp_same"});
  ASSERT_EQ(same.exit_code, 0) << describe(same);
  EXPECT_EQ(same.err.find("different sequences"), std::string::npos) << same.err;
}

TEST_F(CliBadInput, SynthOptionsOutOfRange) {
  // The fix names synth's own flags (it reads no config), and an absurd size is refused before
  // any allocation rather than ending in bad_alloc.
  expect_refusal(run_cli({"-q", "synth", "--out", dir_ + "/s", "--frames", "0"}), {"frames", "orbeez synth"});
  expect_refusal(run_cli({"-q", "synth", "--out", dir_ + "/s", "--width", "100000", "--height", "100000"}),
                 {"at most 16384", "--width"});
  EXPECT_FALSE(fs::exists(dir_ + "/s"));
}

TEST_F(CliBadInput, SynthToUnwritableFolder) {
  write_file(dir_ + "/a_file", "x");
  expect_refusal(run_cli({"-q", "synth", "--out", dir_ + "/a_file/seq", "--frames", "3", "--width", "64",
                          "--height", "48"}),
                 {"a_file/seq"});
}

TEST_F(CliBadInput, PluginThrowingDuringRun) {
  REQUIRE_FIXTURE("throwing_map");
  for (const std::string mode : {"sequential", "realtime"}) {
    SCOPED_TRACE(mode);
    const std::string out = dir_ + "/out_" + mode;
    const std::string config = write_config("throw_" + mode + ".yaml", out,
                                            "[{plugin: throwing_map, params: {throw_in: step}}]", mode);
    // Without -q: info lines come first, the error is still the single last line.
    expect_refusal(run_cli({"run", config}, fixture_env()), {"fixture threw in step"}, out);
    EXPECT_FALSE(fs::exists(out + "/metrics.json")) << "a failed run must not look finished";
  }
  // Later entry points fail while results are being written: still one line, nothing half-written.
  for (const std::string where : {"render", "save", "export_points", "stats", "step_bad_alloc"}) {
    SCOPED_TRACE(where);
    const std::string out = dir_ + "/out_" + where;
    const std::string config = write_config("throw_" + where + ".yaml", out,
                                            "[{plugin: throwing_map, params: {throw_in: " + where + "}}]");
    expect_refusal(run_cli({"-q", "run", config}, fixture_env()), {"map"}, out);
    EXPECT_FALSE(fs::exists(out + "/metrics.json"));
  }
}

// A map failing early in a realtime run stops it (tracking does not run on to the end of the
// sequence) and the trajectory tracked so far is kept, with no metrics.json.
TEST_F(CliBadInput, AFailingMapStopsARealtimeRunAndKeepsTheTrajectory) {
  REQUIRE_FIXTURE("throwing_map");
  const std::string out = dir_ + "/out";
  const std::string config = dir_ + "/long.yaml";
  // 150 frames paced at 30 fps: 5 s of tracking if nothing stopped it.
  write_file(config,
             "dataset:\n  format: synthetic\n  sensor: rgbd\n"
             "  synthetic: {seed: 3, frames: 150, width: 64, height: 48, path: orbit}\n"
             "frontend: {plugin: replay_frontend}\n"
             "maps: [{plugin: throwing_map, params: {throw_in: add_keyframe}}]\n"
             "pipeline: {mode: realtime, pace: dataset}\n"
             "output: {dir: " + out + "}\n");
  expect_refusal(run_cli({"-q", "run", config}, fixture_env()), {"fixture threw in add_keyframe"}, out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json")) << "a failed run must not look finished";
  ASSERT_TRUE(fs::exists(out + "/trajectory.txt")) << "the trajectory tracked so far was not kept";
  ASSERT_TRUE(fs::exists(out + "/frames.csv"));
  std::ifstream frames(out + "/frames.csv");
  std::string line;
  int rows = -1;  // the header
  while (std::getline(frames, line)) ++rows;
  EXPECT_GT(rows, 0);
  EXPECT_LT(rows, 150) << "tracking ran on to the end of the sequence after the map had failed";
}

TEST_F(CliBadInput, FailedRerunLeavesNoStaleMetrics) {
  REQUIRE_FIXTURE("throwing_map");
  const std::string out = dir_ + "/out";
  ASSERT_EQ(run_cli({"-q", "run", write_config("ok.yaml", out)}).exit_code, 0);
  ASSERT_TRUE(fs::exists(out + "/metrics.json"));
  // Re-running into the same folder: a failure must not leave the earlier run's metrics.json
  // next to the new config.resolved.yaml, where it would pass for this run's results.
  const std::string config =
      write_config("throw.yaml", out, "[{plugin: throwing_map, params: {throw_in: step}}]");
  expect_refusal(run_cli({"-q", "run", config, "--set", "output.overwrite=true"}, fixture_env()),
                 {"fixture threw in step"}, out);
  EXPECT_FALSE(fs::exists(out + "/metrics.json"));
}

TEST_F(CliBadInput, CommandLineMistakes) {
  expect_refusal(run_cli({"-q", "run"}), {"config", "orbeez run --help"});
  expect_refusal(run_cli({"-q", "run", write_config("ok.yaml", dir_ + "/out"), "--bogus"}), {"--bogus"});
  expect_refusal(run_cli({"-q", "frobnicate"}), {"unknown command 'frobnicate'", "orbeez --help"});
  expect_refusal(run_cli({"-q", "rn", "x.yaml"}), {"'rn'", "did you mean 'run'"});
  expect_refusal(run_cli({"-q", "eval"}), {"RUN_DIR", "--estimate"});
}

}  // namespace
