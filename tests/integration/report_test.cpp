// report.html: written by `orbeez run` (and again by `orbeez eval RUN_DIR`) from the run folder,
// self-contained (every image a data URI, charts inline SVG, no external reference), and - where
// Debian's chromium is installed - rendered by headless Chromium into a page that is not blank.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "orbeez/framework/report.h"
#include "test_support.h"

namespace orbeez {
namespace {
namespace fs = std::filesystem;

using test::run_orbeez;

std::string read_file(const std::string& path) {
  std::ifstream in(path);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::size_t data_lines(const std::string& path) {
  std::ifstream in(path);
  std::string line;
  std::size_t n = 0;
  std::getline(in, line);  // header
  while (std::getline(in, line)) n += !line.empty();
  return n;
}

// One small synthetic run shared by the tests of this file (the replay front end makes a
// keyframe every 5th frame and wherever the camera moved enough).
class Report : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new std::string(test::make_temp_dir("report"));
    const std::string config = *dir_ + "/config.yaml";
    std::ofstream(config) << "dataset:\n  format: synthetic\n  sensor: rgbd\n"
                             "  synthetic: {seed: 3, frames: 40, width: 160, height: 120}\n"
                             "frontend: {plugin: replay_frontend, params: {keyframe_every: 5}}\n"
                             "maps: [{plugin: points_map, name: points, params: {voxel_size: 0.02}}]\n"
                             "evaluation: {render_stride: 4, save_renders: 3, progress_at_s: [1e-6, 1e-5, 1e4],"
                             " progress_frames: 2}\n"
                             "output: {dir: " + *dir_ + "/run}\n";
    exit_code_ = run_orbeez("run " + config, &output_);
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static std::string run_dir() { return *dir_ + "/run"; }
  static std::string* dir_;
  static std::string output_;
  static int exit_code_;
};
std::string* Report::dir_ = nullptr;
std::string Report::output_;
int Report::exit_code_ = -1;

TEST_F(Report, RunWritesASelfContainedReport) {
  ASSERT_EQ(exit_code_, 0) << output_;
  EXPECT_NE(output_.find("report: " + run_dir() + "/report.html"), std::string::npos) << output_;
  const std::string html = read_file(run_dir() + "/report.html");
  ASSERT_FALSE(html.empty());
  EXPECT_EQ(html.rfind("<!DOCTYPE html>", 0), 0u);
  EXPECT_NE(html.find("</html>"), std::string::npos);
  // Every section a reader looks for.
  for (const char* needle : {"<h2>Metrics</h2>", "ATE RMSE", "<h2>Trajectory</h2>", "<h2>Tracking</h2>",
                             "<h2>Renders</h2>", "<h2>Config</h2>", "landmarks tracked per frame",
                             "PSNR of renders along the ground truth", "keyframes, 0 dropped", "The front end holds",
                             "Geometry against the ground-truth depth", "<td>points</td><td>dense cloud</td>",
                             "<td>front end</td><td>sparse cloud</td>"}) {
    EXPECT_NE(html.find(needle), std::string::npos) << needle;
  }
  // The trajectory plot inline as PNG, the renders inline as JPEG (3 saved, all shown), and the
  // geometry plots of the dense cloud and of the front end's sparse cloud as JPEG.
  EXPECT_NE(html.find("src='data:image/png;base64,"), std::string::npos);
  std::size_t jpegs = 0;
  for (std::size_t p = html.find("data:image/jpeg;base64,"); p != std::string::npos;
       p = html.find("data:image/jpeg;base64,", p + 1))
    ++jpegs;
  EXPECT_EQ(jpegs, 5u);
  EXPECT_NE(html.find("<h2>Geometry</h2>"), std::string::npos);
  // Nothing outside the page: every src is a data URI, no stylesheet or script is fetched.
  const std::regex external(R"((src|href)\s*=\s*['"](?!data:))");
  EXPECT_FALSE(std::regex_search(html, external));
  EXPECT_EQ(html.find("<script"), std::string::npos);
  EXPECT_EQ(html.find("<link"), std::string::npos);
}

TEST_F(Report, PerFrameLogsBehindTheCharts) {
  ASSERT_EQ(exit_code_, 0) << output_;
  // frames.csv: one row per frame; keyframes where the replay front end made them (every 5th).
  const std::string frames = run_dir() + "/frames.csv";
  ASSERT_TRUE(fs::exists(frames));
  EXPECT_EQ(data_lines(frames), 40u);
  std::ifstream in(frames);
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "frame_index,timestamp,wall_s,state,tracked_points,track_ms,keyframe_id,keyframe_dropped");
  std::size_t keyframes = 0, ok = 0;
  while (std::getline(in, line)) {
    ok += line.find(",ok,") != std::string::npos;
    keyframes += line.find(",-1,") == std::string::npos;
  }
  const nlohmann::json m = nlohmann::json::parse(read_file(run_dir() + "/metrics.json"));
  EXPECT_EQ(ok, 40u);
  EXPECT_EQ(keyframes, m["keyframes"].get<std::size_t>());
  EXPECT_GE(keyframes, 8u);
  // renders/<map>_frames.csv: one row per evaluation render, numbers matching metrics.json.
  const std::string renders = run_dir() + "/renders/points_frames.csv";
  ASSERT_TRUE(fs::exists(renders));
  EXPECT_EQ(data_lines(renders), m["rendered_frames"].get<std::size_t>());
  std::ifstream r(renders);
  std::getline(r, line);
  double psnr_sum = 0;
  std::size_t n = 0;
  while (std::getline(r, line)) {
    std::stringstream cells(line);
    std::string index, t, psnr;
    std::getline(cells, index, ',');
    std::getline(cells, t, ',');
    std::getline(cells, psnr, ',');
    psnr_sum += std::stod(psnr);
    ++n;
  }
  ASSERT_GT(n, 0u);
  EXPECT_NEAR(psnr_sum / n, m["psnr_db"].get<double>(), 1e-3);
}

// evaluation.progress_at_s: the map's worker evaluates when its training time reaches each
// checkpoint (the tiny ones here pass on the first steps; 1e4 s never comes) with the
// alignment known so far, and the report charts PSNR over training time.
TEST_F(Report, ProgressCheckpointsRecordPsnrOverTrainingTime) {
  ASSERT_EQ(exit_code_, 0) << output_;
  const std::string path = run_dir() + "/maps/points/progress.csv";
  ASSERT_TRUE(fs::exists(path));
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "training_s,wall_s,psnr_db,ssim,depth_l1_m,depth_hit_fraction,rendered_frames");
  std::vector<double> times;
  while (std::getline(in, line)) {
    std::stringstream cells(line);
    std::vector<std::string> c;
    std::string cell;
    while (std::getline(cells, cell, ',')) c.push_back(cell);
    ASSERT_EQ(c.size(), 7u) << line;
    times.push_back(std::stod(c[0]));
    EXPECT_GT(std::stod(c[2]), 10.0) << line;  // a real PSNR of the point map, not NaN
    EXPECT_EQ(std::stoi(c[6]), 2) << line;     // progress_frames views
  }
  // One row per checkpoint passed (at most the two reachable ones), in increasing time.
  ASSERT_GE(times.size(), 1u);
  EXPECT_LE(times.size(), 2u);
  EXPECT_GE(times.front(), 1e-6);
  for (std::size_t i = 1; i < times.size(); ++i) EXPECT_GT(times[i], times[i - 1]);
  EXPECT_NE(read_file(run_dir() + "/report.html").find("PSNR over training time"), std::string::npos);
}

TEST_F(Report, EvalRewritesTheReport) {
  ASSERT_EQ(exit_code_, 0) << output_;
  const std::string path = run_dir() + "/report.html";
  fs::remove(path);
  std::string out;
  ASSERT_EQ(run_orbeez("eval " + run_dir(), &out), 0) << out;
  EXPECT_TRUE(fs::exists(path));
}

TEST(ReportErrors, FolderWithoutMetricsSaysSo) {
  const std::string dir = test::make_temp_dir("report-empty");
  try {
    write_run_report(dir);
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("metrics.json"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(dir + "/report.html"));
}

std::string find_chromium() {
  for (const char* name : {"chromium", "chromium-browser", "google-chrome"}) {
    const std::string cmd = std::string("command -v ") + name + " >/dev/null 2>&1";
    if (std::system(cmd.c_str()) == 0) return name;
  }
  return {};
}

// Share of pixels that are clearly not white in a PNG screenshot.
double inked_fraction(const std::string& png) {
  const cv::Mat image = cv::imread(png, cv::IMREAD_COLOR);
  if (image.empty()) return -1.0;
  std::size_t inked = 0;
  for (int y = 0; y < image.rows; ++y)
    for (int x = 0; x < image.cols; ++x) {
      const cv::Vec3b p = image.at<cv::Vec3b>(y, x);
      inked += (p[0] < 200 || p[1] < 200 || p[2] < 200);
    }
  return static_cast<double>(inked) / static_cast<double>(image.total());
}

// The check the issue asks for: the page opens in a browser without a server. Headless
// Chromium screenshots the report and a copy whose data URIs are broken: the real page must show
// its text and charts, and its inlined images must add a good deal of ink (the window is taller
// than the page, so both are captured whole; a page whose images
// failed to decode would look like the broken copy).
TEST_F(Report, RendersInHeadlessChromium) {
  ASSERT_EQ(exit_code_, 0) << output_;
  const std::string chromium = find_chromium();
  if (chromium.empty()) {
    GTEST_SKIP() << "chromium not installed (apt-get install chromium); the report's browser check is skipped";
  }
  const auto screenshot = [&](const std::string& html, const std::string& png) {
    const std::string cmd = chromium + " --headless --no-sandbox --disable-gpu --hide-scrollbars --user-data-dir=" +
                            *dir_ + "/chromium-profile --window-size=1320,9000 --screenshot=" + png + " file://" +
                            html + " >/dev/null 2>&1";
    return std::system(cmd.c_str());
  };
  const std::string html = read_file(run_dir() + "/report.html");
  std::string broken = html;
  for (std::size_t p = broken.find("src='data:"); p != std::string::npos; p = broken.find("src='data:", p + 1)) {
    broken.replace(p, 10, "src='xata:");
  }
  const std::string broken_html = *dir_ + "/report_broken.html";
  std::ofstream(broken_html) << broken;
  ASSERT_EQ(screenshot(run_dir() + "/report.html", *dir_ + "/report.png"), 0);
  ASSERT_EQ(screenshot(broken_html, *dir_ + "/broken.png"), 0);
  const double real = inked_fraction(*dir_ + "/report.png"), without = inked_fraction(*dir_ + "/broken.png");
  ASSERT_GE(real, 0.0) << "no screenshot written";
  ASSERT_GE(without, 0.0) << "no screenshot written";
  EXPECT_GT(without, 0.005);       // text, tables and the SVG charts are drawn
  EXPECT_GT(real, 1.5 * without);  // and the inlined plot and renders decode
}

}  // namespace
}  // namespace orbeez
