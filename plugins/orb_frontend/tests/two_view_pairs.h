// Relative pose of image pairs with known ground truth (ScanNet pairs in SuperGlue's format,
// ../shared/data/scannet_pairs): ORB features, descriptor matching across the whole image, and
// the monocular initializer (initialize_two_view), scored as SuperGlue scores pose estimation
// (Sarlin et al. 2020, Sec. 5.2): rotation error, angle between the translation directions, the
// pose error as their maximum, and the area under its cumulative curve up to 5 / 10 / 20 degrees.
// Shared by the real-data test and bench_orb_two_view.
#pragma once

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "orb_features.h"
#include "orb_geometry.h"

namespace orbeez::orb::pairs {

constexpr double kRadToDeg = 180.0 / 3.14159265358979323846;

// One line of SuperGlue's pair files: image0 image1 rot0 rot1 K0 (9, row-major) K1 (9) T_0to1
// (16, row-major: p1 = R p0 + t maps camera-0 points into camera 1).
struct PosePair {
  std::string image0, image1;
  Eigen::Matrix3d K0, K1;
  Eigen::Matrix3d R_1_0;
  Eigen::Vector3d t_1_0;
};

inline std::vector<PosePair> read_pairs(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot open pair file '" + path + "'");
  std::vector<PosePair> pairs;
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    if (line.find_first_not_of(" \t\r") == std::string::npos || line[0] == '#') continue;
    std::istringstream fields(line);
    PosePair p;
    int rot0 = 0, rot1 = 0;
    double v[34];
    fields >> p.image0 >> p.image1 >> rot0 >> rot1;
    for (double& x : v) fields >> x;
    std::string extra;
    if (!fields || (fields >> extra)) {
      throw std::runtime_error(path + ":" + std::to_string(number) +
                               ": expected image0 image1 rot0 rot1 K0(9) K1(9) T_0to1(16), 38 fields");
    }
    if (rot0 != 0 || rot1 != 0) {
      throw std::runtime_error(path + ":" + std::to_string(number) + ": EXIF rotations are not supported");
    }
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) {
        p.K0(r, c) = v[3 * r + c];
        p.K1(r, c) = v[9 + 3 * r + c];
        p.R_1_0(r, c) = v[18 + 4 * r + c];
      }
    p.t_1_0 = Eigen::Vector3d(v[18 + 3], v[18 + 7], v[18 + 11]);
    pairs.push_back(p);
  }
  return pairs;
}

struct PairOptions {
  int width = 640, height = 480;  // images resized to this, K scaled with them (SuperGlue's 640x480)
  OrbOptions orb;
  int max_distance = 64;  // descriptor distance of an accepted match
  float ratio = 0.8f;     // best < ratio * second best (Lowe)
  TwoViewOptions two_view;
};

struct PairEstimate {
  bool success = false;
  std::string failure;
  int matches = 0;
  int triangulated = 0;
  bool used_homography = false;
  double rotation_error_deg = std::numeric_limits<double>::infinity();
  double translation_error_deg = std::numeric_limits<double>::infinity();
  double pose_error_deg() const { return std::max(rotation_error_deg, translation_error_deg); }
};

// Rotation error angle(R_est^T R_gt) and the angle between the translation directions, taken as
// min(e, 180 - e) as SuperGlue does for an essential matrix's sign ambiguity.
inline void score(const Eigen::Matrix3d& R_est, const Eigen::Vector3d& t_est, const PosePair& gt, PairEstimate& e) {
  const double c = std::clamp(((R_est.transpose() * gt.R_1_0).trace() - 1.0) / 2.0, -1.0, 1.0);
  e.rotation_error_deg = std::acos(c) * kRadToDeg;
  const double n = t_est.norm() * gt.t_1_0.norm();
  if (!(n > 0)) {  // no direction to compare: as bad as a failure
    e.translation_error_deg = std::numeric_limits<double>::infinity();
    return;
  }
  const double angle = std::acos(std::clamp(t_est.dot(gt.t_1_0) / n, -1.0, 1.0)) * kRadToDeg;
  e.translation_error_deg = std::min(angle, 180.0 - angle);
}

// The matched pixels of one pair (undistorted = pixel: ScanNet's images are undistorted) and the
// scaled intrinsics. Throws std::runtime_error for an image that does not load.
struct PairMatches {
  PinholeK K;
  std::vector<Eigen::Vector2d> pixels0, pixels1;
};

inline PairMatches match_pair(const std::string& image_dir, const PosePair& pair, const PairOptions& options) {
  const auto load = [&](const std::string& name) {
    const cv::Mat raw = cv::imread(image_dir + "/" + name, cv::IMREAD_GRAYSCALE);
    if (raw.empty()) throw std::runtime_error("cannot read image '" + image_dir + "/" + name + "'");
    cv::Mat resized;
    cv::resize(raw, resized, cv::Size(options.width, options.height), 0, 0, cv::INTER_AREA);
    return std::make_pair(resized, cv::Size(raw.cols, raw.rows));
  };
  const auto [gray0, size0] = load(pair.image0);
  const auto [gray1, size1] = load(pair.image1);
  if (size0 != size1 || !pair.K0.isApprox(pair.K1, 1e-9)) {
    throw std::runtime_error("pair " + pair.image0 + " / " + pair.image1 +
                             ": the two cameras differ (initialize_two_view takes one camera)");
  }
  // Pixel centres at integers: x' = (x + 0.5) s - 0.5.
  const double sx = static_cast<double>(options.width) / size0.width;
  const double sy = static_cast<double>(options.height) / size0.height;
  PairMatches m;
  m.K.fx = pair.K0(0, 0) * sx;
  m.K.fy = pair.K0(1, 1) * sy;
  m.K.cx = (pair.K0(0, 2) + 0.5) * sx - 0.5;
  m.K.cy = (pair.K0(1, 2) + 0.5) * sy - 0.5;
  sdk::Camera camera;
  camera.width = options.width;
  camera.height = options.height;
  camera.fx = m.K.fx, camera.fy = m.K.fy, camera.cx = m.K.cx, camera.cy = m.K.cy;
  const OrbExtractor extractor(options.orb);
  FeatureSet a, b;
  extractor.extract(gray0, a);
  extractor.extract(gray1, b);
  undistort_keypoints(camera, a);
  undistort_keypoints(camera, b);
  // Wide baselines: every level, and a window as large as the image.
  const float everywhere = static_cast<float>(options.width + options.height);
  const std::vector<DescriptorMatch> matches = match_in_window(a, b, everywhere, options.max_distance, options.ratio,
                                                               true, options.orb.levels - 1);
  for (const DescriptorMatch& d : matches) {
    m.pixels0.push_back(a.keypoints[static_cast<std::size_t>(d.query)].undistorted.cast<double>());
    m.pixels1.push_back(b.keypoints[static_cast<std::size_t>(d.train)].undistorted.cast<double>());
  }
  return m;
}

// Matches consistent with the ground-truth epipolar geometry: Sampson distance to
// F = K^-T [t]x R K^-1 within `max_px` pixels. (An upper bound on what any estimator can use.)
inline int consistent_with_ground_truth(const PairMatches& m, const PosePair& gt, double max_px = 2.0) {
  Eigen::Matrix3d K;
  K << m.K.fx, 0, m.K.cx, 0, m.K.fy, m.K.cy, 0, 0, 1;
  Eigen::Matrix3d tx;
  tx << 0, -gt.t_1_0.z(), gt.t_1_0.y(), gt.t_1_0.z(), 0, -gt.t_1_0.x(), -gt.t_1_0.y(), gt.t_1_0.x(), 0;
  const Eigen::Matrix3d F = K.inverse().transpose() * tx * gt.R_1_0 * K.inverse();
  int n = 0;
  for (std::size_t i = 0; i < m.pixels0.size(); ++i) {
    const Eigen::Vector3d x0 = m.pixels0[i].homogeneous(), x1 = m.pixels1[i].homogeneous();
    const Eigen::Vector3d l1 = F * x0, l0 = F.transpose() * x1;
    const double e = x1.dot(F * x0);
    const double sampson2 = e * e / (l1.head<2>().squaredNorm() + l0.head<2>().squaredNorm());
    n += sampson2 <= max_px * max_px;
  }
  return n;
}

// Our monocular initializer on the matches.
inline PairEstimate estimate_with_initializer(const PairMatches& m, const PosePair& gt, const TwoViewOptions& options) {
  PairEstimate e;
  e.matches = static_cast<int>(m.pixels0.size());
  const TwoViewResult r = initialize_two_view(m.K, m.pixels0, m.pixels1, options);
  e.used_homography = r.used_homography;
  e.triangulated = static_cast<int>(std::count(r.triangulated.begin(), r.triangulated.end(), true));
  if (!r.success) {
    e.failure = r.failure;
    return e;
  }
  e.success = true;
  score(r.T_cam2_cam1.rotation_matrix(), r.T_cam2_cam1.translation(), gt, e);
  return e;
}

// The usual baseline on the same matches: OpenCV's five-point essential matrix in RANSAC (1 px)
// and its cheirality-checked decomposition.
inline PairEstimate estimate_with_opencv(const PairMatches& m, const PosePair& gt) {
  PairEstimate e;
  e.matches = static_cast<int>(m.pixels0.size());
  if (m.pixels0.size() < 5) {
    e.failure = "fewer than 5 matches";
    return e;
  }
  std::vector<cv::Point2d> p0, p1;
  for (std::size_t i = 0; i < m.pixels0.size(); ++i) {
    p0.emplace_back(m.pixels0[i].x(), m.pixels0[i].y());
    p1.emplace_back(m.pixels1[i].x(), m.pixels1[i].y());
  }
  const cv::Mat K = (cv::Mat_<double>(3, 3) << m.K.fx, 0, m.K.cx, 0, m.K.fy, m.K.cy, 0, 0, 1);
  cv::Mat inliers;
  const cv::Mat E = cv::findEssentialMat(p0, p1, K, cv::RANSAC, 0.99999, 1.0, inliers);
  if (E.rows != 3 || E.cols != 3) {
    e.failure = "no essential matrix";
    return e;
  }
  cv::Mat R, t;
  e.triangulated = cv::recoverPose(E, p0, p1, K, R, t, inliers);
  if (e.triangulated < 5) {
    e.failure = "recoverPose kept fewer than 5 points";
    return e;
  }
  Eigen::Matrix3d R_est;
  Eigen::Vector3d t_est;
  cv::cv2eigen(R, R_est);
  cv::cv2eigen(t, t_est);
  e.success = true;
  score(R_est, t_est, gt, e);
  return e;
}

// SuperGlue's pose AUC: the area under the recall-vs-error curve up to `threshold` degrees by
// the trapezoid rule through (0, 0), (e_1, 1/n), ..., (e_k, k/n) for the errors below the
// threshold and (threshold, k/n), normalised by the threshold; failures are infinite errors.
inline double pose_auc(std::vector<double> errors, double threshold) {
  if (errors.empty()) return 0.0;
  std::sort(errors.begin(), errors.end());
  const double n = static_cast<double>(errors.size());
  double area = 0.0, last_error = 0.0, last_recall = 0.0;
  for (std::size_t i = 0; i < errors.size() && errors[i] < threshold; ++i) {
    const double recall = static_cast<double>(i + 1) / n;
    area += 0.5 * (last_recall + recall) * (errors[i] - last_error);
    last_error = errors[i];
    last_recall = recall;
  }
  area += last_recall * (threshold - last_error);
  return area / threshold;
}

}  // namespace orbeez::orb::pairs
