// The synthetic generator is the ground truth of many other tests, so its numbers are checked
// against geometry here: determinism, multi-view consistency of depth/colour with the poses, the
// path's shape and speeds, texture richness and the TUM files it writes.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <yaml-cpp/yaml.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "orbeez/framework/io.h"
#include "orbeez/framework/synthetic.h"
#include "test_support.h"

namespace orbeez {
namespace {
namespace fs = std::filesystem;

constexpr double kPi = 3.14159265358979323846;

SyntheticOptions small_options(std::uint64_t seed = 7, const std::string& path = "orbit") {
  SyntheticOptions o;
  o.seed = seed;
  o.path = path;
  o.frames = 300;  // the full-length path; tests render only the frames they need
  o.width = 160;
  o.height = 120;
  return o;
}

DatasetOptions rgbd() {
  DatasetOptions d;
  d.format = "synthetic";
  d.sensor = sdk::SensorType::rgbd;
  return d;
}

double mean_abs_diff(const sdk::ColorImage& a, const sdk::ColorImage& b) {
  double sum = 0.0;
  for (std::size_t i = 0; i < a.size(); ++i) sum += std::abs(int(a.data()[i]) - int(b.data()[i]));
  return sum / static_cast<double>(a.size());
}

bool same_bytes(const sdk::ColorImage& a, const sdk::ColorImage& b) {
  return a.size() == b.size() && std::equal(a.data(), a.data() + a.size(), b.data());
}

bool same_bytes(const sdk::DepthImage& a, const sdk::DepthImage& b) {
  return a.size() == b.size() && std::equal(a.data(), a.data() + a.size(), b.data());
}

cv::Mat grey_of(const sdk::ColorImage& image) {
  cv::Mat grey;
  cv::cvtColor(to_bgr_mat(image.view()), grey, cv::COLOR_BGR2GRAY);
  return grey;
}

// Bilinear sample of a float matrix (1 or 3 channels) at a sub-pixel position inside the image.
cv::Vec3f bilinear(const cv::Mat& m, double u, double v) {
  const int x = static_cast<int>(std::floor(u)), y = static_cast<int>(std::floor(v));
  const double a = u - x, b = v - y;
  cv::Vec3f out(0, 0, 0);
  const double weights[4] = {(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b};
  const int dx[4] = {0, 1, 0, 1}, dy[4] = {0, 0, 1, 1};
  for (int k = 0; k < 4; ++k) {
    for (int c = 0; c < m.channels(); ++c)
      out[c] += weights[k] * m.ptr<float>(y + dy[k])[(x + dx[k]) * m.channels() + c];
  }
  return out;
}

// Spread of the depths in the 3x3 neighbourhood: large at occlusion edges, where interpolated
// depth means nothing.
double depth_spread(const cv::Mat& depth, int x, int y) {
  float lo = 1e9f, hi = -1e9f;
  for (int j = -1; j <= 1; ++j) {
    for (int i = -1; i <= 1; ++i) {
      const float d = depth.at<float>(y + j, x + i);
      lo = std::min(lo, d);
      hi = std::max(hi, d);
    }
  }
  return hi - lo;
}

TEST(Synthetic, SameSeedGivesIdenticalBytesAndOtherSeedsDiffer) {
  const auto a = make_synthetic_dataset(small_options(7), rgbd());
  const auto b = make_synthetic_dataset(small_options(7), rgbd());
  const auto c = make_synthetic_dataset(small_options(8), rgbd());
  for (std::size_t i : {0u, 123u}) {
    const LoadedFrame fa = a->load(i), fb = b->load(i), fc = c->load(i);
    EXPECT_TRUE(same_bytes(fa.color, fb.color)) << "frame " << i;
    EXPECT_TRUE(same_bytes(fa.depth, fb.depth)) << "frame " << i;
    EXPECT_GT(mean_abs_diff(fa.color, fc.color), 20.0) << "seed 8 should give another scene and path";
  }
}

TEST(Synthetic, ImageNoiseIsSeededAndHasTheRequestedStrength) {
  SyntheticOptions noisy = small_options();
  noisy.noise_px = 3.0;
  const LoadedFrame clean = make_synthetic_dataset(small_options(), rgbd())->load(10);
  const LoadedFrame n1 = make_synthetic_dataset(noisy, rgbd())->load(10);
  const LoadedFrame n2 = make_synthetic_dataset(noisy, rgbd())->load(10);
  EXPECT_TRUE(same_bytes(n1.color, n2.color));
  EXPECT_TRUE(same_bytes(clean.depth, n1.depth)) << "noise is on the image only";
  double sum = 0.0, sum2 = 0.0;
  for (std::size_t i = 0; i < clean.color.size(); ++i) {
    const double d = int(n1.color.data()[i]) - int(clean.color.data()[i]);
    sum += d;
    sum2 += d * d;
  }
  const double n = static_cast<double>(clean.color.size());
  EXPECT_NEAR(sum / n, 0.0, 0.2);
  EXPECT_NEAR(std::sqrt(sum2 / n), 3.0, 0.4);  // clipping at 0/255 lowers it a little
}

TEST(Synthetic, CameraOptionsAndFrameSelection) {
  SyntheticOptions o = small_options();
  o.width = 320;
  o.height = 240;
  o.fov_x_deg = 70.0;
  DatasetOptions d = rgbd();
  d.start = 10;
  d.stride = 3;
  d.max_frames = 5;
  const auto dataset = make_synthetic_dataset(o, d);
  EXPECT_EQ(dataset->name(), "synthetic:seed=7,path=orbit");
  const sdk::Camera& cam = dataset->camera();
  EXPECT_EQ(cam.width, 320);
  EXPECT_EQ(cam.height, 240);
  EXPECT_NEAR(cam.fx, 160.0 / std::tan(35.0 * kPi / 180.0), 1e-9);
  EXPECT_DOUBLE_EQ(cam.fx, cam.fy);
  EXPECT_DOUBLE_EQ(cam.cx, 159.5);
  EXPECT_DOUBLE_EQ(cam.cy, 119.5);
  EXPECT_FALSE(cam.has_distortion());
  ASSERT_EQ(dataset->size(), 5u);
  ASSERT_EQ(dataset->ground_truth().size(), 5u);
  EXPECT_TRUE(dataset->has_depth());
  EXPECT_NEAR(dataset->frame_rate(), 10.0, 1e-9);
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_NEAR(dataset->timestamp(i), 1000.0 + (10 + 3 * i) / 30.0, 1e-9);
    EXPECT_DOUBLE_EQ(dataset->ground_truth()[i].timestamp, dataset->timestamp(i));
  }
  const LoadedFrame f = dataset->load(2);
  EXPECT_EQ(f.index, 16u);
  EXPECT_EQ(f.color.width(), 320);
  EXPECT_EQ(f.color.channels(), 3);
  EXPECT_EQ(f.depth.width(), 320);
  ASSERT_TRUE(f.T_world_cam_gt.has_value());
  EXPECT_LT((f.T_world_cam_gt->translation() - dataset->ground_truth()[2].T_world_cam.translation()).norm(),
            1e-12);

  DatasetOptions mono = rgbd();
  mono.sensor = sdk::SensorType::monocular;
  const auto monocular = make_synthetic_dataset(small_options(), mono);
  EXPECT_FALSE(monocular->has_depth());
  EXPECT_TRUE(monocular->load(0).depth.empty());
  EXPECT_EQ(monocular->size(), 300u);

  SyntheticOptions bad = small_options();
  bad.path = "zigzag";
  EXPECT_THROW(make_synthetic_dataset(bad, rgbd()), DatasetError);
  DatasetOptions past_end = rgbd();
  past_end.start = 300;
  EXPECT_THROW(make_synthetic_dataset(small_options(), past_end), DatasetError);
}

TEST(Synthetic, DepthAndColourAgreeAcrossViews) {
  SyntheticOptions o = small_options();
  o.width = 320;
  o.height = 240;
  for (const std::string path : {"orbit", "sweep"}) {
    o.path = path;
    const auto dataset = make_synthetic_dataset(o, rgbd());
    const sdk::Camera& cam = dataset->camera();
    for (const auto& [i, j] : std::vector<std::pair<std::size_t, std::size_t>>{{0, 6}, {40, 60}}) {
      const LoadedFrame fi = dataset->load(i), fj = dataset->load(j);
      const cv::Mat depth_i = to_mat(fi.depth.view()), depth_j = to_mat(fj.depth.view());
      // Slight blur so colours compare the same surface patch despite different pixel footprints.
      cv::Mat colour_i, colour_j;
      to_bgr_mat(fi.color.view()).convertTo(colour_i, CV_32FC3);
      to_bgr_mat(fj.color.view()).convertTo(colour_j, CV_32FC3);
      cv::GaussianBlur(colour_i, colour_i, cv::Size(5, 5), 1.2);
      cv::GaussianBlur(colour_j, colour_j, cv::Size(5, 5), 1.2);
      struct Agreement {
        int compared = 0, depth_ok = 0;
        double colour_median = 0.0, colour_p90 = 0.0;
      };
      const auto agreement = [&](const sdk::SE3& T_j_i) {
        Agreement a;
        std::vector<double> colour_errors;
        for (int y = 2; y < cam.height - 2; y += 3) {
          for (int x = 2; x < cam.width - 2; x += 3) {
            if (depth_spread(depth_i, x, y) > 0.03) continue;
            const Eigen::Vector3d p_j = T_j_i * cam.unproject(Eigen::Vector2d(x, y), depth_i.at<float>(y, x));
            if (p_j.z() < 0.1) continue;
            const Eigen::Vector2d uv = cam.project(p_j);
            if (uv.x() < 2 || uv.y() < 2 || uv.x() > cam.width - 3 || uv.y() > cam.height - 3) continue;
            const int ux = static_cast<int>(std::lround(uv.x())), uy = static_cast<int>(std::lround(uv.y()));
            if (depth_spread(depth_j, ux, uy) > 0.03) continue;
            const double predicted = p_j.z(), observed = bilinear(depth_j, uv.x(), uv.y())[0];
            if (observed < predicted - 0.05) continue;  // occluded in view j
            ++a.compared;
            if (std::abs(observed - predicted) < 0.01) ++a.depth_ok;
            const cv::Vec3f ci = colour_i.at<cv::Vec3f>(y, x), cj = bilinear(colour_j, uv.x(), uv.y());
            colour_errors.push_back(
                (std::abs(ci[0] - cj[0]) + std::abs(ci[1] - cj[1]) + std::abs(ci[2] - cj[2])) / 3.0);
          }
        }
        if (colour_errors.empty()) return a;
        std::sort(colour_errors.begin(), colour_errors.end());
        a.colour_median = colour_errors[colour_errors.size() / 2];
        a.colour_p90 = colour_errors[colour_errors.size() * 9 / 10];
        return a;
      };
      SCOPED_TRACE(path + " frames " + std::to_string(i) + "," + std::to_string(j));
      const sdk::SE3 T_j_i = fj.T_world_cam_gt->inverse() * *fi.T_world_cam_gt;
      const Agreement exact = agreement(T_j_i);
      ASSERT_GT(exact.compared, 1500) << "the views should overlap";
      EXPECT_GT(exact.depth_ok, 0.99 * exact.compared);
      EXPECT_LT(exact.colour_median, 2.0) << "grey levels";
      EXPECT_LT(exact.colour_p90, 6.0) << "grey levels";
      // The check has teeth: a pose off by 2 cm already breaks the colour agreement.
      const sdk::SE3 shifted = sdk::SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(0.02, 0, 0)) * T_j_i;
      EXPECT_GT(agreement(shifted).colour_p90, 2.0 * exact.colour_p90 + 3.0);
    }
  }
}

TEST(Synthetic, OrbitClosesExactlyAndSweepNeverReturns) {
  const auto orbit = make_synthetic_dataset(small_options(7, "orbit"), rgbd());
  const Trajectory& loop = orbit->ground_truth();
  ASSERT_EQ(loop.size(), 300u);
  const sdk::SE3 error = loop.front().T_world_cam.inverse() * loop.back().T_world_cam;
  EXPECT_LT(error.translation().norm(), 1e-3);
  EXPECT_LT(sdk::rotation_angle(error.rotation()) * 180.0 / kPi, 0.1);
  // The start is seen again: the last frame's image equals the first's.
  EXPECT_LT(mean_abs_diff(orbit->load(0).color, orbit->load(299).color), 0.5);
  // ...but half-way round the camera is elsewhere.
  EXPECT_GT((loop[150].T_world_cam.translation() - loop[0].T_world_cam.translation()).norm(), 0.8);

  for (std::uint64_t seed : {7u, 11u}) {
    const auto sweep = make_synthetic_dataset(small_options(seed, "sweep"), rgbd());
    const Trajectory& open = sweep->ground_truth();
    EXPECT_GT((open.back().T_world_cam.translation() - open.front().T_world_cam.translation()).norm(), 1.0);
    double closest = 1e9;
    for (std::size_t i = 0; i < open.size(); ++i) {
      for (std::size_t j = i + 60; j < open.size(); ++j) {
        closest =
            std::min(closest, (open[i].T_world_cam.translation() - open[j].T_world_cam.translation()).norm());
      }
    }
    EXPECT_GT(closest, 0.4) << "poses two seconds apart should be far apart (seed " << seed << ")";
  }
}

TEST(Synthetic, PathStaysInsideTheRoomAtHandHeldSpeeds) {
  for (const std::string path : {"orbit", "sweep"}) {
    for (std::uint64_t seed : {1u, 7u, 42u}) {
      SCOPED_TRACE(path + " seed " + std::to_string(seed));
      SyntheticOptions o = small_options(seed, path);
      const auto dataset = make_synthetic_dataset(o, rgbd());
      const Trajectory& poses = dataset->ground_truth();
      double speed_sum = 0.0, speed_max = 0.0, turn_sum = 0.0, turn_max = 0.0;
      for (std::size_t i = 0; i < poses.size(); ++i) {
        const Eigen::Vector3d p = poses[i].T_world_cam.translation();
        // Room |x| <= 3, |y| <= 1.5, |z| <= 2.5; at least 0.8 m from every wall.
        EXPECT_LE(std::abs(p.x()), 3.0 - 0.8);
        EXPECT_LE(std::abs(p.y()), 1.5 - 0.8);
        EXPECT_LE(std::abs(p.z()), 2.5 - 0.8);
        if (i == 0) continue;
        const double dt = poses[i].timestamp - poses[i - 1].timestamp;
        const sdk::SE3 step = poses[i - 1].T_world_cam.inverse() * poses[i].T_world_cam;
        const double speed = step.translation().norm() / dt;
        const double turn = sdk::rotation_angle(step.rotation()) * 180.0 / kPi / dt;
        speed_sum += speed;
        turn_sum += turn;
        speed_max = std::max(speed_max, speed);
        turn_max = std::max(turn_max, turn);
      }
      const double steps = static_cast<double>(poses.size() - 1);
      EXPECT_GE(speed_sum / steps, 0.3);
      EXPECT_LE(speed_sum / steps, 0.6);
      EXPECT_LT(speed_max, 0.8);
      EXPECT_GT(turn_sum / steps, 3.0) << "deg/s";
      EXPECT_LT(turn_sum / steps, 60.0) << "deg/s";
      EXPECT_LT(turn_max, 100.0) << "deg/s";
    }
  }
}

TEST(Synthetic, DepthIsValidAndAtRoomScale) {
  for (const std::string path : {"orbit", "sweep"}) {
    const auto dataset = make_synthetic_dataset(small_options(3, path), rgbd());
    for (std::size_t i = 0; i < dataset->size(); i += 37) {
      const LoadedFrame f = dataset->load(i);
      std::vector<float> depths(f.depth.data(), f.depth.data() + f.depth.size());
      const auto [lo, hi] = std::minmax_element(depths.begin(), depths.end());
      EXPECT_GE(*lo, 0.3f) << path << " frame " << i;
      EXPECT_LE(*hi, 8.0f) << path << " frame " << i;
      std::nth_element(depths.begin(), depths.begin() + depths.size() / 2, depths.end());
      const float median = depths[depths.size() / 2];
      EXPECT_GT(median, 1.0f);
      EXPECT_LT(median, 5.0f);
    }
  }
}

// Corners as a FAST/ORB front end would need them: Shi-Tomasi response, non-maximum suppressed,
// counted per cell of a 4x4 grid.
TEST(Synthetic, TexturesGiveManyWellSpreadCorners) {
  SyntheticOptions o = small_options();
  o.width = 320;
  o.height = 240;
  for (const std::string path : {"orbit", "sweep"}) {
    o.path = path;
    const auto dataset = make_synthetic_dataset(o, rgbd());
    for (std::size_t i : {0u, 100u, 200u}) {
      const cv::Mat grey = grey_of(dataset->load(i).color);
      cv::Mat response, dilated;
      cv::cornerMinEigenVal(grey, response, 3, 3);
      cv::dilate(response, dilated, cv::Mat::ones(5, 5, CV_8U));
      // Calibrated against cv::FAST (threshold 20, as ORB-SLAM starts with), which finds 600-1000
      // corners in these frames with every 4x4 cell covered.
      const float threshold = 0.01f;
      int cells[4][4] = {};
      int total = 0;
      for (int y = 4; y < grey.rows - 4; ++y) {
        for (int x = 4; x < grey.cols - 4; ++x) {
          const float r = response.at<float>(y, x);
          if (r < threshold || r < dilated.at<float>(y, x)) continue;
          ++cells[y * 4 / grey.rows][x * 4 / grey.cols];
          ++total;
        }
      }
      int covered = 0;
      for (const auto& row : cells)
        covered += static_cast<int>(std::count_if(row, row + 4, [](int n) { return n >= 5; }));
      SCOPED_TRACE(path + " frame " + std::to_string(i));
      EXPECT_GT(total, 300);
      EXPECT_GE(covered, 14) << "of 16 cells with at least 5 corners";
    }
  }
}

std::vector<std::vector<std::string>> read_tum_lines(const std::string& path) {
  std::ifstream in(path);
  std::vector<std::vector<std::string>> lines;
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::vector<std::string> row;
    for (std::string f; fields >> f;) row.push_back(f);
    lines.push_back(row);
  }
  return lines;
}

TEST(Synthetic, WritesATumSequenceMatchingTheRenderedFrames) {
  const std::string dir = test::make_temp_dir("synthetic") + "/sequence";
  SyntheticOptions o = small_options(5, "sweep");
  o.frames = 6;
  std::vector<std::pair<std::size_t, std::size_t>> calls;
  write_synthetic_sequence(o, dir,
                           [&](std::size_t done, std::size_t total) { calls.emplace_back(done, total); });
  ASSERT_EQ(calls.size(), 6u);
  EXPECT_EQ(calls.back(), std::make_pair(std::size_t{6}, std::size_t{6}));

  std::size_t pngs = 0, leftovers = 0;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    pngs += e.path().extension() == ".png";
    leftovers += e.path().string().find(".tmp-") != std::string::npos;
  }
  EXPECT_EQ(pngs, 12u);
  EXPECT_EQ(leftovers, 0u);

  const auto rgb = read_tum_lines(dir + "/rgb.txt");
  const auto depth = read_tum_lines(dir + "/depth.txt");
  const auto truth = read_tum_lines(dir + "/groundtruth.txt");
  ASSERT_EQ(rgb.size(), 6u);
  ASSERT_EQ(depth.size(), 6u);
  ASSERT_EQ(truth.size(), 6u);

  const auto dataset = make_synthetic_dataset(o, rgbd());
  for (std::size_t i = 0; i < 6; ++i) {
    SCOPED_TRACE("frame " + std::to_string(i));
    ASSERT_EQ(rgb[i].size(), 2u);
    ASSERT_EQ(truth[i].size(), 8u);
    EXPECT_EQ(rgb[i][0], depth[i][0]);
    EXPECT_EQ(rgb[i][0], truth[i][0]);
    EXPECT_NEAR(std::stod(rgb[i][0]), 1000.0 + i / 30.0, 1e-6);
    EXPECT_EQ(rgb[i][1], "rgb/" + rgb[i][0] + ".png");

    const LoadedFrame frame = dataset->load(i);
    const Eigen::Vector3d t(std::stod(truth[i][1]), std::stod(truth[i][2]), std::stod(truth[i][3]));
    const Eigen::Quaterniond q(std::stod(truth[i][7]), std::stod(truth[i][4]), std::stod(truth[i][5]),
                               std::stod(truth[i][6]));
    EXPECT_LT((t - frame.T_world_cam_gt->translation()).norm(), 1e-8);
    EXPECT_LT(frame.T_world_cam_gt->rotation().angularDistance(q), 1e-7);

    const cv::Mat colour = cv::imread(dir + "/" + rgb[i][1], cv::IMREAD_COLOR);
    ASSERT_FALSE(colour.empty());
    EXPECT_TRUE(same_bytes(from_bgr_mat(colour), frame.color));
    const cv::Mat depth16 = cv::imread(dir + "/" + depth[i][1], cv::IMREAD_UNCHANGED);
    ASSERT_EQ(depth16.type(), CV_16UC1);
    double worst = 0.0;
    for (int y = 0; y < depth16.rows; ++y) {
      for (int x = 0; x < depth16.cols; ++x) {
        worst = std::max(worst, std::abs(depth16.at<std::uint16_t>(y, x) / 5000.0 - frame.depth.at(x, y)));
      }
    }
    EXPECT_LE(worst, 0.5 / 5000.0 + 1e-7);
  }

  const YAML::Node yaml = YAML::LoadFile(dir + "/camera.yaml");
  const sdk::Camera& cam = dataset->camera();
  EXPECT_EQ(yaml["camera"]["model"].as<std::string>(), "pinhole");
  EXPECT_EQ(yaml["camera"]["width"].as<int>(), 160);
  EXPECT_EQ(yaml["camera"]["height"].as<int>(), 120);
  EXPECT_NEAR(yaml["camera"]["fx"].as<double>(), cam.fx, 1e-6);
  EXPECT_NEAR(yaml["camera"]["fy"].as<double>(), cam.fy, 1e-6);
  EXPECT_NEAR(yaml["camera"]["cx"].as<double>(), cam.cx, 1e-6);
  EXPECT_NEAR(yaml["camera"]["cy"].as<double>(), cam.cy, 1e-6);
  EXPECT_EQ(yaml["camera"]["distortion"].size(), 5u);
  EXPECT_EQ(yaml["depth_scale"].as<double>(), 5000.0);
}

TEST(Synthetic, UnwritableOutputFolderThrowsOneLine) {
  const std::string dir = test::make_temp_dir("synthetic");
  write_text_atomic(dir + "/not-a-folder", "x");
  SyntheticOptions o = small_options();
  o.frames = 2;
  try {
    write_synthetic_sequence(o, dir + "/not-a-folder/out");
    FAIL() << "expected an exception";
  } catch (const std::runtime_error& e) {
    const std::string message = e.what();
    EXPECT_NE(message.find("not-a-folder/out"), std::string::npos) << message;
    EXPECT_EQ(message.find('\n'), std::string::npos) << message;
  }
}

}  // namespace
}  // namespace orbeez
