// bench_orb_two_view: relative pose accuracy on image pairs with ground truth (the ScanNet pairs
// of ../shared/data/scannet_pairs, SuperGlue's format), ORB matches into our monocular
// initializer (initialize_two_view, H/F as ORB-SLAM2) beside OpenCV's five-point RANSAC on the
// same matches in the same run. Prints one row per pair and SuperGlue's pose AUC at 5/10/20 deg.
//
//   bench_orb_two_view [--data DIR] [--features N] [--ransac N] [--min_triangulated N] [--ratio R]
//                      [--max_distance D]
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "two_view_pairs.h"

int main(int argc, char** argv) {
  using namespace orbeez::orb;
  std::string data = ORBEEZ_DEFAULT_DATA_DIR;
  if (const char* env = std::getenv("ORBEEZ_DATA_DIR"); env && *env) data = env;
  pairs::PairOptions options;
  options.orb.features = 2000;
  options.two_view.ransac_iterations = 2000;
  options.two_view.min_triangulated = 30;
  const auto usage = [](const std::string& why) {
    std::fprintf(stderr,
                 "bench_orb_two_view: %s (flags: --data DIR --features N --ransac N --min_triangulated N "
                 "--ratio R in (0, 1] --max_distance D in [0, 256])\n",
                 why.c_str());
    return 2;
  };
  for (int i = 1; i < argc; i += 2) {
    const std::string flag = argv[i];
    if (i + 1 >= argc) return usage(flag + " needs a value");
    const std::string value = argv[i + 1];
    char* end = nullptr;
    const double number = std::strtod(value.c_str(), &end);
    const bool numeric = end && *end == '\0' && !value.empty();
    const auto positive_int = [&](int& out) {
      if (!numeric || number < 1 || number != static_cast<int>(number)) return false;
      out = static_cast<int>(number);
      return true;
    };
    bool ok = true;
    if (flag == "--data") data = value;
    else if (flag == "--features") ok = positive_int(options.orb.features);
    else if (flag == "--ransac") ok = positive_int(options.two_view.ransac_iterations);
    else if (flag == "--min_triangulated") ok = positive_int(options.two_view.min_triangulated);
    else if (flag == "--ratio") {
      ok = numeric && number > 0 && number <= 1;
      if (ok) options.ratio = static_cast<float>(number);
    } else if (flag == "--max_distance") {
      ok = numeric && number >= 0 && number <= 256 && number == static_cast<int>(number);
      if (ok) options.max_distance = static_cast<int>(number);
    } else {
      return usage("unknown flag " + flag);
    }
    if (!ok) return usage("bad value '" + value + "' for " + flag);
  }
  const std::string folder = data + "/scannet_pairs";
  try {
    const std::vector<pairs::PosePair> list = pairs::read_pairs(folder + "/scannet_sample_pairs_with_gt.txt");
    std::printf("ScanNet pairs at %dx%d, %d ORB features, initializer: %d RANSAC iterations, >= %d points\n\n",
                options.width, options.height, options.orb.features, options.two_view.ransac_iterations,
                options.two_view.min_triangulated);
    std::printf("| pair | gt angle deg | matches | gt-consistent (2 px) | ours: model, R err, t err | OpenCV 5-pt: R err, t err | ours ms | OpenCV ms |\n");
    std::printf("|---|---|---|---|---|---|---|---|\n");
    std::vector<double> ours, opencv;
    for (const pairs::PosePair& pair : list) {
      const pairs::PairMatches m = pairs::match_pair(folder + "/scannet_sample_images", pair, options);
      const auto t0 = std::chrono::steady_clock::now();
      const pairs::PairEstimate a = pairs::estimate_with_initializer(m, pair, options.two_view);
      const auto t1 = std::chrono::steady_clock::now();
      const pairs::PairEstimate b = pairs::estimate_with_opencv(m, pair);
      const auto t2 = std::chrono::steady_clock::now();
      ours.push_back(a.pose_error_deg());
      opencv.push_back(b.pose_error_deg());
      const double gt_angle = Eigen::AngleAxisd(pair.R_1_0).angle() * pairs::kRadToDeg;
      char ours_cell[96], cv_cell[64];
      if (a.success) {
        std::snprintf(ours_cell, sizeof(ours_cell), "%s, %.2f, %.2f", a.used_homography ? "H" : "F",
                      a.rotation_error_deg, a.translation_error_deg);
      } else {
        std::snprintf(ours_cell, sizeof(ours_cell), "refused (%.60s)", a.failure.c_str());
      }
      if (b.success) {
        std::snprintf(cv_cell, sizeof(cv_cell), "%.2f, %.2f", b.rotation_error_deg, b.translation_error_deg);
      } else {
        std::snprintf(cv_cell, sizeof(cv_cell), "failed (%.40s)", b.failure.c_str());
      }
      std::printf("| %s / %s | %.1f | %d | %d | %s | %s | %.1f | %.1f |\n", pair.image0.c_str(), pair.image1.c_str(),
                  gt_angle, a.matches, pairs::consistent_with_ground_truth(m, pair), ours_cell, cv_cell,
                  std::chrono::duration<double, std::milli>(t1 - t0).count(),
                  std::chrono::duration<double, std::milli>(t2 - t1).count());
    }
    std::printf("\n| pose AUC (SuperGlue) | @5 deg | @10 deg | @20 deg |\n|---|---|---|---|\n");
    for (const auto& [name, errors] : {std::make_pair("ours (initialize_two_view)", &ours),
                                       std::make_pair("OpenCV findEssentialMat + recoverPose", &opencv)}) {
      std::printf("| %s | %.1f %% | %.1f %% | %.1f %% |\n", name, 100 * pairs::pose_auc(*errors, 5),
                  100 * pairs::pose_auc(*errors, 10), 100 * pairs::pose_auc(*errors, 20));
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_orb_two_view: %s (set ORBEEZ_DATA_DIR or --data to the folder holding scannet_pairs)\n",
                 e.what());
    return 1;
  }
  return 0;
}
