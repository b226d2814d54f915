// Evaluation: trajectory error (ATE after Umeyama alignment, RPE) and image metrics of renders
// (PSNR, SSIM, Depth L1), following the paper's protocol (Sec. V-A "Metrics"): renders along
// the ground-truth trajectory are compared with the real images.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "orbeez/framework/trajectory.h"

namespace orbeez {

enum class Alignment { none, se3, sim3 };

// Similarity transform dst ~ scale * R * src + t.
struct Sim3 {
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  double scale = 1.0;
  Eigen::Vector3d apply(const Eigen::Vector3d& p) const { return scale * (R * p) + t; }
};

// Least-squares alignment of corresponding points (Umeyama 1991, Eq. 40-42); with_scale = false
// gives the rigid (SE3) solution. Needs >= 3 non-collinear points; throws std::invalid_argument
// otherwise.
Sim3 umeyama_alignment(const std::vector<Eigen::Vector3d>& src, const std::vector<Eigen::Vector3d>& dst,
                       bool with_scale);

// Pairs estimate and ground truth by nearest timestamp within max_dt (each ground-truth pose
// used at most once), like TUM's associate.py.
struct AssociatedPair {
  std::size_t estimate_index;
  std::size_t groundtruth_index;
};
std::vector<AssociatedPair> associate(const Trajectory& estimate, const Trajectory& groundtruth, double max_dt);

struct ErrorStats {
  double rmse = 0, mean = 0, median = 0, std = 0, min = 0, max = 0;
  std::size_t count = 0;
};
ErrorStats error_stats(std::vector<double> errors);

struct AteResult {
  ErrorStats translation;          // metres, after alignment
  Sim3 alignment;                  // maps the estimate into the ground-truth frame
  std::size_t matched = 0;         // associated pairs used
  std::vector<double> errors;      // per matched pair
};
// Throws std::invalid_argument when fewer than 3 poses associate (names the problem).
AteResult compute_ate(const Trajectory& estimate, const Trajectory& groundtruth, Alignment alignment,
                      double max_dt = 0.02);

struct RpeResult {
  ErrorStats translation;  // metres per delta
  ErrorStats rotation;     // radians per delta
  double delta_s = 1.0;
};
// Relative pose error over pairs of frames `delta_s` seconds apart (TUM's evaluate_rpe.py);
// for monocular runs the estimate is first scaled by the Sim3 ATE alignment's scale.
RpeResult compute_rpe(const Trajectory& estimate, const Trajectory& groundtruth, double delta_s = 1.0,
                      double max_dt = 0.02, double scale = 1.0);

// Image metrics. Images are CV_32FC3/CV_32FC1 in [0,1] or CV_8UC3/CV_8UC1 (scaled to [0,1]).
double psnr(const cv::Mat& a, const cv::Mat& b);  // dB, peak 1.0 (= cv::PSNR at R=255 for 8 bit)
double ssim(const cv::Mat& a, const cv::Mat& b);  // Wang et al. 2004, 11x11 Gaussian, sigma 1.5
// Mean |a - b| in metres over pixels where both depths are valid (> 0); NaN if none.
double depth_l1(const cv::Mat& estimate, const cv::Mat& groundtruth);

// Top-view (x-z... chosen as the two axes of largest ground-truth extent) and side-view plot of
// estimate (aligned) vs ground truth, written atomically as PNG.
void plot_trajectories(const std::string& png_path, const Trajectory& estimate_aligned,
                       const Trajectory& groundtruth, const std::string& title);

// Applies a Sim3 to every pose of a trajectory (rotations by R, positions by the full Sim3).
Trajectory transform_trajectory(const Trajectory& trajectory, const Sim3& s);

}  // namespace orbeez
