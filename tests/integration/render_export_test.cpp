// `orbeez render RUN_DIR` and `orbeez export RUN_DIR` on a finished synthetic run: the map is
// rebuilt from its snapshot, rendered along the ground truth or a given trajectory, and its
// geometry exported; bad input gets one error line and exit code 2.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "orbeez/framework/dataset.h"
#include "orbeez/framework/trajectory.h"
#include "dataset_options.h"
#include "test_support.h"

namespace orbeez {
namespace {
namespace fs = std::filesystem;

using test::run_orbeez;

std::size_t count_files(const std::string& dir, const std::string& extension) {
  std::size_t n = 0;
  for (const auto& e : fs::directory_iterator(dir)) n += e.path().extension() == extension;
  return n;
}

class RenderExport : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new std::string(test::make_temp_dir("render-export"));
    std::ofstream(*dir_ + "/config.yaml") << "dataset:\n  format: synthetic\n  sensor: rgbd\n"
                                             "  synthetic: {seed: 5, frames: 30, width: 120, height: 90}\n"
                                             "frontend: {plugin: replay_frontend, params: {keyframe_every: 3}}\n"
                                             "maps: [{plugin: points_map, name: pts, params: {voxel_size: 0.02}}]\n"
                                             "evaluation: {render_stride: 10, save_renders: 0}\n"
                                             "output: {dir: " + *dir_ + "/run}\n";
    exit_code_ = run_orbeez("run " + *dir_ + "/config.yaml", output_);
  }
  static void TearDownTestSuite() {
    delete dir_;
    delete output_;
  }
  static std::string run() { return *dir_ + "/run"; }
  static std::string* dir_;
  static std::string* output_;
  static int exit_code_;
};
std::string* RenderExport::dir_ = nullptr;
std::string* RenderExport::output_ = new std::string;
int RenderExport::exit_code_ = -1;

TEST_F(RenderExport, RendersAlongTheGroundTruth) {
  ASSERT_EQ(exit_code_, 0) << *output_;
  std::string out;
  ASSERT_EQ(run_orbeez("render " + run() + " --stride 3 --scale 0.5 --no-video", &out), 0) << out;
  EXPECT_NE(out.find("10 frames per map"), std::string::npos) << out;
  ASSERT_TRUE(fs::is_directory(run() + "/render"));
  EXPECT_EQ(count_files(run() + "/render", ".png"), 10u);
  EXPECT_EQ(count_files(run() + "/render", ".mp4"), 0u);
  // Colour beside depth, at half the 120x90 camera; the point map shows the scene (not black).
  const cv::Mat sheet = cv::imread(run() + "/render/pts_000000.png", cv::IMREAD_COLOR);
  ASSERT_FALSE(sheet.empty());
  EXPECT_EQ(sheet.cols, 120);
  EXPECT_EQ(sheet.rows, 45);
  EXPECT_GT(cv::countNonZero(sheet.reshape(1)), static_cast<int>(sheet.total()));  // > 1/3 of channels lit
}

// With ffmpeg on the PATH the PNG frames also become one MP4 per map; 120x45 sheets have an odd
// height, which libx264 refuses, so this also checks the padding. ffprobe decodes every frame.
TEST_F(RenderExport, WritesAnMp4WhenFfmpegIsPresent) {
  ASSERT_EQ(exit_code_, 0) << *output_;
  if (std::system("command -v ffmpeg >/dev/null 2>&1 && command -v ffprobe >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "ffmpeg/ffprobe not on the PATH (Debian package ffmpeg; scripts/test.sh installs it)";
  }
  std::string out;
  const std::string dir = *dir_ + "/video";
  ASSERT_EQ(run_orbeez("render " + run() + " --stride 3 --scale 0.5 --out " + dir, &out), 0) << out;
  ASSERT_TRUE(fs::is_regular_file(dir + "/pts.mp4")) << out;
  EXPECT_FALSE(fs::exists(dir + "/.pts.tmp.mp4"));
  const std::string probe = "ffprobe -v error -count_frames -select_streams v:0 -show_entries "
                            "stream=nb_read_frames,width,height -of csv=p=0 " + dir + "/pts.mp4";
  FILE* pipe = popen(probe.c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  char line[256] = {};
  const bool got = std::fgets(line, sizeof line, pipe) != nullptr;
  pclose(pipe);
  ASSERT_TRUE(got) << "ffprobe printed nothing for " << dir << "/pts.mp4";
  int width = 0, height = 0, frames = 0;
  ASSERT_EQ(std::sscanf(line, "%d,%d,%d", &width, &height, &frames), 3) << line;
  EXPECT_EQ(width, 120);
  EXPECT_EQ(height, 46);  // 45 padded to even
  EXPECT_EQ(frames, 10);
}

TEST_F(RenderExport, RendersAlongAGivenTrajectory) {
  ASSERT_EQ(exit_code_, 0) << *output_;
  // The run's own keyframe poses, in the map's frame.
  const Trajectory keyframes = read_trajectory(run() + "/keyframes.txt");
  ASSERT_FALSE(keyframes.empty());
  std::string out;
  ASSERT_EQ(run_orbeez("render " + run() + " --poses " + run() + "/keyframes.txt --out " + *dir_ +
                        "/along_keyframes --map pts --no-video",
                    &out),
            0)
      << out;
  EXPECT_EQ(count_files(*dir_ + "/along_keyframes", ".png"), keyframes.size());
}

// --sequence writes the renders as a TUM RGB-D sequence: it opens as a dataset, its poses are the
// rendered ones, its depth is metric (the point map's renders against the synthetic scene's true
// depth), and it runs again through `orbeez run`.
TEST_F(RenderExport, SequenceOfRendersIsADatasetWithMetricDepth) {
  ASSERT_EQ(exit_code_, 0) << *output_;
  const std::string out_dir = *dir_ + "/as_sequence";
  std::string out;
  ASSERT_EQ(run_orbeez("render " + run() + " --stride 3 --sequence --no-video --out " + out_dir, &out), 0) << out;
  const std::string seq = out_dir + "/pts_sequence";
  EXPECT_NE(out.find("sequence (TUM RGB-D, metric depth): " + seq), std::string::npos) << out;

  const std::unique_ptr<Dataset> renders = open_dataset(test::rgbd_folder(seq));
  ASSERT_EQ(renders->size(), 10u);
  const std::unique_ptr<Dataset> truth = open_dataset(test::synthetic_rgbd(5, 30, 120, 90));  // the fixture's run
  EXPECT_EQ(renders->camera().width, truth->camera().width);
  EXPECT_EQ(renders->camera().fx, truth->camera().fx);  // 17 digits round-trip exactly
  for (std::size_t i = 0; i < renders->size(); ++i) {
    SCOPED_TRACE("render " + std::to_string(i));
    const LoadedFrame rendered = renders->load(i);
    const LoadedFrame real = truth->load(3 * i);
    EXPECT_NEAR(rendered.timestamp, real.timestamp, 1e-6);
    // Replay poses: the run's alignment to the ground truth is the identity up to its solve.
    EXPECT_LT((rendered.T_world_cam_gt->translation() - real.T_world_cam_gt->translation()).norm(), 1e-4);
    std::vector<float> errors;
    for (int y = 0; y < real.depth.height(); ++y) {
      for (int x = 0; x < real.depth.width(); ++x) {
        const float d = rendered.depth.at(x, y), t = real.depth.at(x, y);
        if (d > 0 && t > 0) errors.push_back(std::abs(d - t));
      }
    }
    ASSERT_GT(errors.size(), real.depth.size() / 2) << "the point map's renders cover the view";
    std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
    EXPECT_LT(errors[errors.size() / 2], 0.03f) << "median depth error (m), 2 cm voxels";
  }

  // The renders run again as a dataset.
  std::ofstream(*dir_ + "/rerun.yaml") << "dataset: {format: tum, path: " + seq + ", sensor: rgbd}\n"
                                          "frontend: {plugin: replay_frontend, params: {keyframe_every: 2}}\n"
                                          "maps: [{plugin: points_map, name: pts, params: {voxel_size: 0.02}}]\n"
                                          "evaluation: {render_stride: 5, save_renders: 0}\n"
                                          "output: {dir: " + *dir_ + "/rerun}\n";
  ASSERT_EQ(run_orbeez("run " + *dir_ + "/rerun.yaml", &out), 0) << out;
  EXPECT_TRUE(fs::is_regular_file(*dir_ + "/rerun/metrics.json"));

  // Poses out of time order cannot name a sequence's files: one line, exit 2.
  Trajectory reversed = read_trajectory(run() + "/keyframes.txt");
  ASSERT_GE(reversed.size(), 2u);
  std::reverse(reversed.begin(), reversed.end());
  write_trajectory_tum(*dir_ + "/reversed.txt", reversed);
  EXPECT_EQ(run_orbeez("render " + run() + " --poses " + *dir_ + "/reversed.txt --sequence --no-video --out " +
                           *dir_ + "/reversed",
                       &out),
            2)
      << out;
  EXPECT_NE(out.find("strictly increasing"), std::string::npos) << out;
  EXPECT_NE(out.find("sort the poses file"), std::string::npos) << out;
}

TEST_F(RenderExport, ExportWritesCloudsAndMeshes) {
  ASSERT_EQ(exit_code_, 0) << *output_;
  std::string out;
  ASSERT_EQ(run_orbeez("export " + run() + " --out " + *dir_ + "/export", &out), 0) << out;
  EXPECT_TRUE(fs::exists(*dir_ + "/export/sparse.ply"));
  ASSERT_TRUE(fs::exists(*dir_ + "/export/pts_dense.ply"));
  std::ifstream ply(*dir_ + "/export/pts_dense.ply");
  std::string magic;
  std::getline(ply, magic);
  EXPECT_EQ(magic, "ply");
  EXPECT_GT(fs::file_size(*dir_ + "/export/pts_dense.ply"), 1000u);
  // Nothing half-written left behind.
  for (const auto& e : fs::directory_iterator(*dir_ + "/export")) {
    EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos) << e.path();
  }
}

// export checks what it copies and loads every map before it writes anything: a truncated or
// foreign sparse.ply, or a map that does not load, is one error line and no export folder.
TEST_F(RenderExport, ExportOfABrokenRunWritesNothing) {
  ASSERT_EQ(exit_code_, 0) << *output_;
  const auto broken_copy = [&](const std::string& name) {
    const std::string copy = *dir_ + "/" + name;
    fs::remove_all(copy);
    fs::copy(run(), copy, fs::copy_options::recursive);
    return copy;
  };
  std::string out;
  {
    const std::string copy = broken_copy("truncated");
    const auto size = fs::file_size(copy + "/sparse.ply");
    ASSERT_GT(size, 200u);
    fs::resize_file(copy + "/sparse.ply", size / 2);
    EXPECT_EQ(run_orbeez("export " + copy, &out), 2) << out;
    EXPECT_NE(out.find("error: '" + copy + "/sparse.ply' is truncated"), std::string::npos) << out;
    EXPECT_FALSE(fs::exists(copy + "/export")) << "a failed export left its folder";
  }
  {
    const std::string copy = broken_copy("garbage");
    std::ofstream(copy + "/sparse.ply", std::ios::trunc) << "not a point cloud at all\n";
    EXPECT_EQ(run_orbeez("export " + copy, &out), 2) << out;
    EXPECT_NE(out.find("sparse.ply' is not a PLY file"), std::string::npos) << out;
    EXPECT_FALSE(fs::exists(copy + "/export"));
  }
  {
    const std::string copy = broken_copy("no_maps");
    fs::remove_all(copy + "/maps");
    EXPECT_EQ(run_orbeez("export " + copy, &out), 2) << out;
    EXPECT_FALSE(fs::exists(copy + "/export")) << "export wrote sparse.ply before the maps loaded";
  }
}

TEST_F(RenderExport, BadInputIsOneErrorLine) {
  ASSERT_EQ(exit_code_, 0) << *output_;
  std::string out;
  EXPECT_EQ(run_orbeez("render " + *dir_ + "/nowhere", &out), 2);
  EXPECT_NE(out.find("error: '" + *dir_ + "/nowhere' is not a run folder"), std::string::npos) << out;
  EXPECT_EQ(run_orbeez("render " + run() + " --poses " + *dir_ + "/missing.txt", &out), 2);
  EXPECT_NE(out.find("poses file"), std::string::npos) << out;
  EXPECT_EQ(run_orbeez("render " + run() + " --map nosuchmap --no-video", &out), 2);
  EXPECT_NE(out.find("no loadable map named 'nosuchmap'"), std::string::npos) << out;
  EXPECT_EQ(run_orbeez("render " + run() + " --scale 0", &out), 2);
  EXPECT_NE(out.find("--scale"), std::string::npos) << out;
  EXPECT_EQ(run_orbeez("render " + run() + " --stride 0 --no-video", &out), 2);
  EXPECT_NE(out.find("--stride"), std::string::npos) << out;
  // A file where the output folder should go: the fix names render's own option.
  std::ofstream(*dir_ + "/a_file") << "x";
  EXPECT_EQ(run_orbeez("render " + run() + " --no-video --out " + *dir_ + "/a_file/r", &out), 2);
  EXPECT_NE(out.find("choose another with --out"), std::string::npos) << out;
  EXPECT_EQ(out.find("--set output.dir"), std::string::npos) << out;
  EXPECT_EQ(run_orbeez("export " + *dir_ + "/nowhere", &out), 2);
  EXPECT_NE(out.find("is not a run folder"), std::string::npos) << out;
}

}  // namespace
}  // namespace orbeez
