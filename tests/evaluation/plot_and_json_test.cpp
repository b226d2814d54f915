// Trajectory plot PNGs and the flat metrics JSON.
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "orbeez/framework/evaluation.h"
#include "orbeez/framework/metrics_json.h"
#include "test_support.h"

namespace orbeez {
namespace {
namespace fs = std::filesystem;

Trajectory helix(int n, double radius, double z_extent) {
  Trajectory t;
  for (int i = 0; i < n; ++i) {
    const double s = i / 30.0;
    t.push_back({s, sdk::SE3(Eigen::Quaterniond::Identity(),
                             Eigen::Vector3d(radius * std::cos(0.5 * s), z_extent * s / (n / 30.0),
                                             radius * std::sin(0.5 * s)))});
  }
  return t;
}

// Folder for plots to look at: ORBEEZ_TEST_PLOT_DIR when set (kept), else a fresh temp folder.
std::string plot_dir() {
  if (const char* env = std::getenv("ORBEEZ_TEST_PLOT_DIR"); env && *env) {
    fs::create_directories(env);
    return env;
  }
  return test::make_temp_dir("plot");
}

// Share of pixels that differ from the white background.
double drawn_fraction(const cv::Mat& image) {
  cv::Mat grey;
  cv::cvtColor(image, grey, cv::COLOR_BGR2GRAY);
  return static_cast<double>(cv::countNonZero(grey < 245)) / static_cast<double>(grey.total());
}

// Pixels close to a BGR colour.
int pixels_near(const cv::Mat& image, const cv::Scalar& bgr, int tolerance) {
  cv::Mat mask;
  cv::inRange(image, bgr - cv::Scalar::all(tolerance), bgr + cv::Scalar::all(tolerance), mask);
  return cv::countNonZero(mask);
}

TEST(Plot, WritesAReadableNonBlankPng) {
  const std::string dir = plot_dir();
  const Trajectory gt = helix(600, 2.0, 0.5);
  Sim3 off;
  off.t = Eigen::Vector3d(0.1, 0.0, -0.05);
  off.scale = 1.03;
  const std::string path = dir + "/helix.png";
  plot_trajectories(path, transform_trajectory(gt, off), gt, "synthetic helix: ATE test");
  const cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  ASSERT_FALSE(image.empty()) << path;
  EXPECT_EQ(image.cols, 1600);
  EXPECT_EQ(image.rows, 860);
  EXPECT_GT(drawn_fraction(image), 0.02);
  // Both trajectories are drawn in their colours (ground truth dark grey, estimate blue).
  EXPECT_GT(pixels_near(image, cv::Scalar(200, 110, 20), 30), 500);
  EXPECT_GT(pixels_near(image, cv::Scalar(40, 40, 40), 20), 500);
  EXPECT_FALSE(fs::exists(path + ".tmp-" + std::to_string(::getpid())));
}

TEST(Plot, EmptyEstimateDrawsGroundTruthOnly) {
  const std::string dir = plot_dir();
  const std::string path = dir + "/gt_only.png";
  plot_trajectories(path, {}, helix(300, 1.0, 0.2), "ground truth only");
  const cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  ASSERT_FALSE(image.empty());
  EXPECT_GT(pixels_near(image, cv::Scalar(40, 40, 40), 20), 300);
  EXPECT_EQ(pixels_near(image, cv::Scalar(200, 110, 20), 30), 0);

  // Nothing at all, or a single static pose, still gives a valid picture.
  plot_trajectories(dir + "/empty.png", {}, {}, "nothing");
  EXPECT_FALSE(cv::imread(dir + "/empty.png").empty());
  const Trajectory one = {{0.0, sdk::SE3()}};
  plot_trajectories(dir + "/single.png", one, one, "one pose");
  EXPECT_FALSE(cv::imread(dir + "/single.png").empty());
}

TEST(Plot, UnwritableFolderThrows) {
  EXPECT_THROW(plot_trajectories("/nonexistent-folder/x/plot.png", {}, helix(10, 1, 1), "t"),
               std::runtime_error);
}

TEST(Plot, RealMonocularRunAlignedWithSim3) {
  ORBEEZ_REQUIRE_DATASET(data, "trajectories");
  const Trajectory gt = read_trajectory(data + "/fr2_desk_groundtruth.txt");
  const Trajectory est = read_trajectory(data + "/fr2_desk_ORB_kf_mono.txt");
  const AteResult ate = compute_ate(est, gt, Alignment::sim3);
  const std::string dir = plot_dir();
  char title[128];
  std::snprintf(title, sizeof(title), "fr2/desk ORB-SLAM mono keyframes, sim3 aligned, ATE RMSE %.1f mm",
                1000.0 * ate.translation.rmse);
  plot_trajectories(dir + "/fr2_desk_mono.png", transform_trajectory(est, ate.alignment), gt, title);
  const cv::Mat image = cv::imread(dir + "/fr2_desk_mono.png");
  ASSERT_FALSE(image.empty());
  EXPECT_GT(pixels_near(image, cv::Scalar(200, 110, 20), 30), 500);

  const std::vector<double> times = [&] {
    std::ifstream in(data + "/KITTI_00_gt_times.txt");
    std::vector<double> t;
    for (double v; in >> v;) t.push_back(v);
    return t;
  }();
  const Trajectory kitti_gt = read_trajectory(data + "/KITTI_00_gt.txt", TrajectoryFormat::kitti, &times);
  const Trajectory kitti_est = read_trajectory(data + "/KITTI_00_ORB.txt", TrajectoryFormat::kitti, &times);
  const AteResult kitti = compute_ate(kitti_est, kitti_gt, Alignment::se3, 0.001);
  plot_trajectories(dir + "/kitti00.png", transform_trajectory(kitti_est, kitti.alignment), kitti_gt,
                    "KITTI 00 ORB-SLAM2 stereo, se3");
  EXPECT_FALSE(cv::imread(dir + "/kitti00.png").empty());
}

TEST(GeometryPlot, ColourScaleRunsGreenYellowRed) {
  const double r = 0.05;
  EXPECT_EQ(distance_colour(0.0, r), cv::Vec3b(60, 170, 40));
  EXPECT_EQ(distance_colour(r, r), cv::Vec3b(40, 210, 240));
  EXPECT_EQ(distance_colour(2 * r, r), cv::Vec3b(40, 40, 210));
  EXPECT_EQ(distance_colour(10 * r, r), cv::Vec3b(40, 40, 210));
  EXPECT_EQ(distance_colour(std::nan(""), r), cv::Vec3b(40, 40, 210));
  // Red grows and green falls with the distance beyond the radius: the scale is monotone.
  for (int k = 0; k < 10; ++k) {
    const double near = k * r / 10, far = r + k * r / 10;
    EXPECT_GE(distance_colour(near + r / 10, r)[2], distance_colour(near, r)[2]) << near;
    EXPECT_LE(distance_colour(far + r / 10, r)[1], distance_colour(far, r)[1]) << far;
  }
}

// A 1 m square reference; the map has its left half on it and, of its right half, only the
// lower quarter (y < 0.5 m), 20 cm above. Top view x-y: the map's panel shows the left half green,
// the lower right quarter red and nothing in the upper right; the reference's panel shows its
// left half green and its whole right half red (away from the map).
TEST(GeometryPlot, PanelsColourWhereTheMapIsOff) {
  std::vector<Eigen::Vector3f> reference, map;
  for (int i = 0; i <= 100; ++i) {
    for (int j = 0; j <= 100; ++j) {
      if (i <= 50) map.emplace_back(0.01f * i, 0.01f * j, 0.0f);
      if (i > 50 && j < 50) map.emplace_back(0.01f * i, 0.01f * j, 0.2f);
    }
  }
  // Rows first, so a panel that took the other set's distances would be scrambled.
  for (int j = 0; j <= 100; ++j)
    for (int i = 0; i <= 100; ++i) reference.emplace_back(0.01f * i, 0.01f * j, 0.0f);
  GeometryDistances distances;
  const GeometryMetrics m = compare_point_sets(map, reference, 0.05, 1, &distances);
  EXPECT_NEAR(m.precision, 51.0 * 101.0 / (51.0 * 101.0 + 50.0 * 50.0), 1e-9);
  const std::string dir = plot_dir();
  const std::string path = dir + "/geometry_halves.png";
  plot_geometry(path, distances, 0.05, "left half on the plane, lower right quarter 20 cm above");
  const cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  ASSERT_FALSE(image.empty());
  EXPECT_EQ(image.cols, 1600);
  EXPECT_EQ(image.rows, 860);
  // Panel centres (layout: 80 px margin, two 700 x 655 px panels 90 px apart from row 135): the
  // data's (0.5 m, 0.5 m). The 1 cm grid is ~6 px apart at this scale, so its 2x2 bins fill ~12 %.
  const auto count = [&](int x0, int x1, int y0, int y1, const cv::Scalar& bgr) {
    return pixels_near(image(cv::Range(y0, y1), cv::Range(x0, x1)), bgr, 12);
  };
  const cv::Scalar green(60, 170, 40), red(40, 40, 210);
  const int middle = 462, top = middle - 280, bottom = middle + 280;
  for (const int centre : {430, 1220}) {
    SCOPED_TRACE(centre);
    const int left = centre - 280, right = centre + 280;
    EXPECT_GT(count(left, centre - 10, top, bottom, green), 12000);
    EXPECT_LT(count(left, centre - 10, top, bottom, red), 100);
    EXPECT_GT(count(centre + 70, right, middle + 10, bottom, red), 5000);
    EXPECT_LT(count(centre + 70, right, top, bottom, green), 100);
  }
  // The upper right quarter: the map has nothing there, the reference is missed (red).
  EXPECT_EQ(count(430 + 20, 430 + 280, top, middle - 10, red) + count(430 + 20, 430 + 280, top, middle - 10, green), 0);
  EXPECT_GT(count(1220 + 70, 1220 + 280, top, middle - 10, red), 5000);
  // Empty sets still give a picture; an unwritable path throws.
  plot_geometry(dir + "/geometry_empty.png", GeometryDistances{}, 0.05, "nothing");
  EXPECT_FALSE(cv::imread(dir + "/geometry_empty.png").empty());
  EXPECT_THROW(plot_geometry("/nonexistent-folder/x/g.png", distances, 0.05, "t"), std::runtime_error);
}

TEST(MetricsJson, AteAndRpeKeysInSiUnits) {
  const Trajectory gt = helix(300, 1.0, 0.3);
  Sim3 shift;
  shift.t = Eigen::Vector3d(0.0, 0.0, 0.05);
  const Trajectory est = transform_trajectory(gt, shift);
  const AteResult ate = compute_ate(est, gt, Alignment::none);
  const nlohmann::json j = ate_to_json(ate, Alignment::none);
  EXPECT_NEAR(j.at("ate_rmse_m").get<double>(), 0.05, 1e-12);
  EXPECT_NEAR(j.at("ate_mean_m").get<double>(), 0.05, 1e-12);
  EXPECT_NEAR(j.at("ate_median_m").get<double>(), 0.05, 1e-12);
  EXPECT_NEAR(j.at("ate_max_m").get<double>(), 0.05, 1e-12);
  EXPECT_NEAR(j.at("ate_std_m").get<double>(), 0.0, 1e-12);
  EXPECT_EQ(j.at("ate_matched").get<std::size_t>(), 300u);
  EXPECT_EQ(j.at("ate_alignment").get<std::string>(), "none");
  EXPECT_EQ(j.at("ate_scale").get<double>(), 1.0);
  EXPECT_EQ(ate_to_json(compute_ate(est, gt, Alignment::sim3), Alignment::sim3).at("ate_alignment"), "sim3");

  const nlohmann::json r = rpe_to_json(compute_rpe(est, gt, 0.5));
  EXPECT_NEAR(r.at("rpe_trans_rmse_m").get<double>(), 0.0, 1e-12);
  EXPECT_NEAR(r.at("rpe_rot_rmse_rad").get<double>(), 0.0, 1e-6);
  EXPECT_EQ(r.at("rpe_delta_s").get<double>(), 0.5);
  // A shifted copy moves exactly as the ground truth; the helix never turns the camera, so no
  // pair qualifies for the rotation ratio (NaN, written as null).
  EXPECT_NEAR(r.at("rpe_trans_ratio").get<double>(), 1.0, 1e-9);
  EXPECT_GT(r.at("rpe_trans_ratio_pairs").get<std::size_t>(), 0u);
  EXPECT_TRUE(std::isnan(r.at("rpe_rot_ratio").get<double>()));
  EXPECT_EQ(r.at("rpe_rot_ratio_pairs").get<std::size_t>(), 0u);

  nlohmann::json all = j;
  merge_json(all, r);
  EXPECT_EQ(all.size(), 18u);
}

TEST(MetricsJson, WritesAtomicallyAndNanBecomesNull) {
  const std::string dir = test::make_temp_dir("metrics-json");
  RpeResult empty_rpe;
  empty_rpe.translation = error_stats({});
  empty_rpe.rotation = error_stats({});
  nlohmann::json record = rpe_to_json(empty_rpe);
  record["run"] = "demo";
  const std::string path = dir + "/metrics.json";
  write_json_atomic(path, record);
  std::ifstream in(path);
  const nlohmann::json back = nlohmann::json::parse(in);
  EXPECT_TRUE(back.at("rpe_trans_rmse_m").is_null());
  EXPECT_TRUE(back.at("rpe_rot_ratio").is_null());  // no pair qualified: null, not 0
  EXPECT_EQ(back.at("rpe_rot_ratio_pairs").get<int>(), 0);
  EXPECT_EQ(back.at("run"), "demo");
  EXPECT_EQ(back.at("rpe_delta_s").get<double>(), 1.0);
  EXPECT_THROW(write_json_atomic("/nonexistent-folder/m.json", record), std::runtime_error);
}

TEST(MetricsJson, AlignmentNamesRoundTrip) {
  for (Alignment a : {Alignment::none, Alignment::se3, Alignment::sim3}) {
    EXPECT_EQ(parse_alignment(alignment_name(a)), a);
  }
  EXPECT_THROW(parse_alignment("SE3x"), std::invalid_argument);
}

}  // namespace
}  // namespace orbeez
