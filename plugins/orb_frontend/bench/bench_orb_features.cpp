// bench_orb_features: ORB extraction time on real 640x480 frames (7-Scenes redkitchen), ours
// (orb_features) beside plain cv::ORB on the same frames in the same run, plus the hamming
// distance throughput. Prints a table.
//
//   bench_orb_features [--data DIR] [--frames N] [--features N] [--levels N] [--repeat N]
#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <opencv2/core/hal/hal.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "orb_features.h"

namespace {
using Clock = std::chrono::steady_clock;

double ms_since(Clock::time_point t0) {
  return 1000.0 * std::chrono::duration<double>(Clock::now() - t0).count();
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(q * static_cast<double>(v.size())))];
}

struct Timing {
  std::vector<double> ms;
  double features = 0;  // mean count
};

void print_row(const char* name, const Timing& t, double reference_median) {
  const double median = percentile(t.ms, 0.5);
  std::printf("| %-34s | %8.2f | %8.2f | %8.2f | %8.0f | %6.2f |\n", name, median, percentile(t.ms, 0.1),
              percentile(t.ms, 0.9), t.features, reference_median > 0 ? median / reference_median : 1.0);
}

}  // namespace

int main(int argc, char** argv) {
  std::string data = std::string(ORBEEZ_DEFAULT_DATA_DIR) + "/7scenes_redkitchen_a";
  if (const char* env = std::getenv("ORBEEZ_DATA_DIR"); env && *env)
    data = std::string(env) + "/7scenes_redkitchen_a";
  int frames = 50, features = 1000, levels = 8, repeat = 5;
  for (int i = 1; i < argc; ++i) {
    const auto next = [&](const char* flag) -> const char* {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", flag);
        std::exit(2);
      }
      return argv[++i];
    };
    if (!std::strcmp(argv[i], "--data"))
      data = next("--data");
    else if (!std::strcmp(argv[i], "--frames"))
      frames = std::atoi(next("--frames"));
    else if (!std::strcmp(argv[i], "--features"))
      features = std::atoi(next("--features"));
    else if (!std::strcmp(argv[i], "--levels"))
      levels = std::atoi(next("--levels"));
    else if (!std::strcmp(argv[i], "--repeat"))
      repeat = std::atoi(next("--repeat"));
    else {
      std::fprintf(stderr, "usage: %s [--data DIR] [--frames N] [--features N] [--levels N] [--repeat N]\n",
                   argv[0]);
      return 2;
    }
  }

  std::vector<cv::Mat> images;
  for (int f = 0; f < frames; ++f) {
    char name[64];
    std::snprintf(name, sizeof(name), "/frame-%06d.color.jpg", f);
    cv::Mat gray = cv::imread(data + name, cv::IMREAD_GRAYSCALE);
    if (gray.empty()) break;
    images.push_back(gray);
  }
  if (images.empty()) {
    std::fprintf(stderr, "no frames under '%s' (frame-000000.color.jpg ...); pass --data DIR\n",
                 data.c_str());
    return 1;
  }

  orbeez::orb::OrbOptions options;
  options.features = features;
  options.levels = levels;
  if (const auto status = options.check(); !status.is_ok()) {
    std::fprintf(stderr, "%s\n", status.to_string().c_str());
    return 2;
  }
  orbeez::orb::OrbOptions single = options;
  single.threads = 1;
  const orbeez::orb::OrbExtractor ours(options), ours_single(single);
  cv::Ptr<cv::ORB> opencv = cv::ORB::create(features, 1.2f, levels);

  Timing t_ours, t_single, t_cv;
  orbeez::orb::FeatureSet set;
  std::vector<cv::KeyPoint> cv_keypoints;
  cv::Mat cv_descriptors;
  // Interleaved per frame so the three see the same cache and clock conditions.
  for (int r = 0; r < repeat; ++r) {
    for (const cv::Mat& image : images) {
      auto t0 = Clock::now();
      ours.extract(image, set);
      t_ours.ms.push_back(ms_since(t0));
      t_ours.features += static_cast<double>(set.size());
      t0 = Clock::now();
      ours_single.extract(image, set);
      t_single.ms.push_back(ms_since(t0));
      t_single.features += static_cast<double>(set.size());
      t0 = Clock::now();
      opencv->detectAndCompute(image, cv::noArray(), cv_keypoints, cv_descriptors);
      t_cv.ms.push_back(ms_since(t0));
      t_cv.features += static_cast<double>(cv_keypoints.size());
    }
  }
  const double n = static_cast<double>(images.size()) * repeat;
  t_ours.features /= n;
  t_single.features /= n;
  t_cv.features /= n;

  std::printf(
      "ORB extraction, %zu frames %dx%d of %s, %d features, %d levels, x%d passes (OpenCV threads %d)\n\n",
      images.size(), images[0].cols, images[0].rows, data.c_str(), features, levels, repeat,
      cv::getNumThreads());
  std::printf("| %-34s | %8s | %8s | %8s | %8s | %6s |\n", "extractor", "median", "p10", "p90", "features",
              "ratio");
  std::printf("|%s|%s|%s|%s|%s|%s|\n", std::string(36, '-').c_str(), std::string(10, '-').c_str(),
              std::string(10, '-').c_str(), std::string(10, '-').c_str(), std::string(10, '-').c_str(),
              std::string(8, '-').c_str());
  const double cv_median = percentile(t_cv.ms, 0.5);
  print_row("cv::ORB::create(N, 1.2f, L)", t_cv, cv_median);
  print_row("orb_features, 2 threads", t_ours, cv_median);
  print_row("orb_features, 1 thread", t_single, cv_median);

  // Hamming throughput: all pairs of one frame's descriptors against the next frame's.
  orbeez::orb::FeatureSet a, b;
  ours.extract(images[0], a);
  ours.extract(images[std::min<std::size_t>(1, images.size() - 1)], b);
  long long checksum = 0;
  const auto t0 = Clock::now();
  for (const auto& da : a.descriptors)
    for (const auto& db : b.descriptors) checksum += orbeez::orb::hamming(da, db);
  const double ms = ms_since(t0);
  const double pairs = static_cast<double>(a.size()) * static_cast<double>(b.size());
  long long cv_checksum = 0;
  const auto t1 = Clock::now();
  for (const auto& da : a.descriptors)
    for (const auto& db : b.descriptors)
      cv_checksum += cv::hal::normHamming(reinterpret_cast<const std::uint8_t*>(da.data()),
                                          reinterpret_cast<const std::uint8_t*>(db.data()), 32);
  const double cv_ms = ms_since(t1);
  std::printf(
      "\nhamming (256 bit), %.0f pairs: orb::hamming %.1f M/s (%.2f ns/pair), cv::hal::normHamming %.1f M/s "
      "(%.2f ns/pair)%s\n",
      pairs, pairs / ms / 1e3, ms * 1e6 / pairs, pairs / cv_ms / 1e3, cv_ms * 1e6 / pairs,
      checksum == cv_checksum ? "" : "  CHECKSUM MISMATCH");
  return checksum == cv_checksum ? 0 : 1;
}
