// learn_orb_pattern: learns the rBRIEF test pattern by ORB's greedy search (Rublee et al. 2011,
// Sec. 4.3; orb_pattern.h learn_pattern) from oriented keypoint patches of training images, and
// writes it as the C++ table src/features/orb_pattern_learned.inc that the extractor compiles in.
// Also prints the bit statistics (mean distance of the bit means from 0.5, mean |correlation|
// between bits) of the learned and the G II pattern on the training set and on held-out images.
//
//   learn_orb_pattern --out FILE [--data DIR] [--patches N] [--candidates N]
//
// Training images (licences permitting derived statistics): TUM fr3 long_office (17 frames, CC BY
// 4.0), KITTI odometry snippet (51 frames), EuRoC V1_01 (every 8th of 40). Held out: 7-Scenes
// redkitchen frames 0, 100, ..., 400 (the benchmark's and tests' sequence).
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <string>
#include <vector>

#include "orb_features.h"
#include "orb_pattern.h"

namespace {
namespace fs = std::filesystem;
using namespace orbeez::orb;

std::vector<std::string> images_in(const fs::path& dir, std::size_t stride) {
  std::vector<std::string> files;
  if (!fs::is_directory(dir)) return files;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.path().extension() == ".png" || e.path().extension() == ".jpg") files.push_back(e.path().string());
  std::sort(files.begin(), files.end());
  std::vector<std::string> kept;
  for (std::size_t i = 0; i < files.size(); i += stride) kept.push_back(files[i]);
  return kept;
}

cv::Mat patches_of(const std::vector<std::string>& files, const OrbExtractor& extractor,
                   const std::vector<cv::Point>& lattice) {
  cv::Mat all;
  for (const auto& f : files) {
    const cv::Mat gray = cv::imread(f, cv::IMREAD_GRAYSCALE);
    if (gray.empty()) {
      std::fprintf(stderr, "cannot read %s\n", f.c_str());
      std::exit(1);
    }
    all.push_back(sample_oriented_patches(extractor, gray, lattice));
  }
  return all;
}

// Mean |bit mean - 0.5| and mean |Pearson correlation| over bit pairs of `pattern` on `patches`.
void bit_statistics(const cv::Mat& patches, const std::vector<cv::Point>& lattice,
                    const std::vector<PatternPair>& pattern, double& bias, double& correlation) {
  const auto index = [&](float x, float y) {
    for (std::size_t i = 0; i < lattice.size(); ++i)
      if (lattice[i].x == static_cast<int>(x) && lattice[i].y == static_cast<int>(y))
        return static_cast<int>(i);
    std::fprintf(stderr, "pattern point outside the lattice\n");
    std::exit(1);
  };
  const int n = patches.rows, bits = static_cast<int>(pattern.size());
  std::vector<std::vector<char>> b(static_cast<std::size_t>(bits),
                                   std::vector<char>(static_cast<std::size_t>(n)));
  std::vector<double> mean(static_cast<std::size_t>(bits), 0.0);
  for (int t = 0; t < bits; ++t) {
    const auto& p = pattern[static_cast<std::size_t>(t)];
    const int i1 = index(p.x1, p.y1), i2 = index(p.x2, p.y2);
    for (int k = 0; k < n; ++k) {
      const char v = patches.at<std::uint8_t>(k, i1) < patches.at<std::uint8_t>(k, i2);
      b[static_cast<std::size_t>(t)][static_cast<std::size_t>(k)] = v;
      mean[static_cast<std::size_t>(t)] += v;
    }
    mean[static_cast<std::size_t>(t)] /= n;
  }
  bias = 0;
  for (double m : mean) bias += std::abs(m - 0.5);
  bias /= bits;
  correlation = 0;
  int pairs = 0;
  for (int s = 0; s < bits; ++s)
    for (int t = s + 1; t < bits; ++t) {
      const double ms = mean[static_cast<std::size_t>(s)], mt = mean[static_cast<std::size_t>(t)];
      const double denominator = std::sqrt(ms * (1 - ms) * mt * (1 - mt));
      if (!(denominator > 0)) continue;
      int both = 0;
      for (int k = 0; k < n; ++k)
        both += b[static_cast<std::size_t>(s)][static_cast<std::size_t>(k)] &
                b[static_cast<std::size_t>(t)][static_cast<std::size_t>(k)];
      correlation += std::abs((static_cast<double>(both) / n - ms * mt) / denominator);
      ++pairs;
    }
  correlation /= std::max(pairs, 1);
}

cv::Mat random_rows(const cv::Mat& m, int count, std::uint64_t seed) {
  if (m.rows <= count) return m;
  std::vector<int> rows(static_cast<std::size_t>(m.rows));
  for (int i = 0; i < m.rows; ++i) rows[static_cast<std::size_t>(i)] = i;
  std::mt19937_64 rng(seed);
  for (int i = 0; i < count; ++i) {  // partial Fisher-Yates
    std::uniform_int_distribution<int> pick(i, m.rows - 1);
    std::swap(rows[static_cast<std::size_t>(i)], rows[static_cast<std::size_t>(pick(rng))]);
  }
  cv::Mat out(count, m.cols, m.type());
  for (int i = 0; i < count; ++i) m.row(rows[static_cast<std::size_t>(i)]).copyTo(out.row(i));
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  std::string data = ORBEEZ_DEFAULT_DATA_DIR, out;
  int patches_wanted = 8192, candidates = 40000;
  for (int i = 1; i < argc; ++i) {
    const auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", argv[i]);
        std::exit(2);
      }
      return argv[++i];
    };
    if (!std::strcmp(argv[i], "--data"))
      data = value();
    else if (!std::strcmp(argv[i], "--out"))
      out = value();
    else if (!std::strcmp(argv[i], "--patches"))
      patches_wanted = std::atoi(value().c_str());
    else if (!std::strcmp(argv[i], "--candidates"))
      candidates = std::atoi(value().c_str());
    else {
      std::fprintf(stderr, "usage: %s --out FILE [--data DIR] [--patches N] [--candidates N]\n", argv[0]);
      return 2;
    }
  }
  if (out.empty()) {
    std::fprintf(stderr, "--out FILE is required (src/features/orb_pattern_learned.inc)\n");
    return 2;
  }
  std::vector<std::string> train;
  for (const auto& [dir, stride] :
       std::vector<std::pair<std::string, std::size_t>>{{"tum_fr3_long_office_17/rgb", 1},
                                                        {"kitti_odom_snippet_a/image_l", 1},
                                                        {"euroc_v101_head/mav0/cam0/data", 8}}) {
    const auto files = images_in(fs::path(data) / dir, stride);
    std::printf("%-34s %zu images\n", dir.c_str(), files.size());
    train.insert(train.end(), files.begin(), files.end());
  }
  if (train.empty()) {
    std::fprintf(stderr, "no training images under '%s'; pass --data DIR\n", data.c_str());
    return 1;
  }
  const OrbExtractor extractor{OrbOptions{}};
  const std::vector<cv::Point> lattice = pattern_lattice();
  const cv::Mat training = random_rows(patches_of(train, extractor, lattice), patches_wanted, 7);
  std::printf("training patches: %d of %zu lattice points\n", training.rows, lattice.size());

  PatternLearningOptions options;
  options.candidates = candidates;
  const std::vector<PatternPair> learned = learn_pattern(training, lattice, kPatternBits, options);
  if (static_cast<int>(learned.size()) != kPatternBits) {
    std::fprintf(stderr, "only %zu tests found\n", learned.size());
    return 1;
  }
  const auto gauss_array = generate_gaussian_pattern(kPatternSeed);
  const std::vector<PatternPair> gauss(gauss_array.begin(), gauss_array.end());

  std::vector<std::string> held_out;
  for (int f = 0; f < 500; f += 100) {
    char name[64];
    std::snprintf(name, sizeof(name), "/frame-%06d.color.jpg", f);
    const std::string path = data + "/7scenes_redkitchen_a" + name;
    if (fs::exists(path)) held_out.push_back(path);
  }
  const cv::Mat test = held_out.empty() ? cv::Mat() : patches_of(held_out, extractor, lattice);
  std::printf(
      "\n| pattern | set | patches | mean abs(bit mean - 0.5) | mean abs(bit correlation) "
      "|\n|---|---|---|---|---|\n");
  for (const auto& [name, pattern] : {std::make_pair("learned", &learned), std::make_pair("G II", &gauss)}) {
    double bias = 0, corr = 0;
    bit_statistics(training, lattice, *pattern, bias, corr);
    std::printf("| %s | training | %d | %.3f | %.3f |\n", name, training.rows, bias, corr);
    if (!test.empty()) {
      bit_statistics(test, lattice, *pattern, bias, corr);
      std::printf("| %s | 7-Scenes (held out) | %d | %.3f | %.3f |\n", name, test.rows, bias, corr);
    }
  }

  std::ofstream file(out);
  file << "// Generated by bench/learn_orb_pattern.cpp (ORB's greedy test search, Rublee et al. 2011 Sec. "
          "4.3)\n"
          "// from "
       << training.rows << " oriented patches of TUM fr3, KITTI and EuRoC frames, " << candidates
       << " candidate tests. Do not edit: rerun\n//   build/bin/learn_orb_pattern --out "
          "plugins/orb_frontend/src/features/orb_pattern_learned.inc\n"
       << "// {x1, y1, x2, y2}: bit i = I(p1) < I(p2), level pixels around the keypoint before steering.\n";
  for (const auto& p : learned)
    file << "{" << static_cast<int>(p.x1) << ", " << static_cast<int>(p.y1) << ", " << static_cast<int>(p.x2)
         << ", " << static_cast<int>(p.y2) << "},\n";
  if (!file) {
    std::fprintf(stderr, "cannot write %s\n", out.c_str());
    return 1;
  }
  std::printf("\nwrote %s\n", out.c_str());
  return 0;
}
