// Trajectory error metrics: timestamp association, ATE (Sturm et al. 2012, TUM RGB-D benchmark,
// Eq. 3-4 after Umeyama alignment) and RPE (Eq. 1-2).
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <sstream>
#include <stdexcept>
#include <tuple>

#include "orbeez/framework/evaluation.h"

namespace orbeez {

namespace {

// Indices of `trajectory` sorted by timestamp, so the association can binary-search even when a
// file is not in time order.
std::vector<std::size_t> sorted_by_time(const Trajectory& trajectory) {
  std::vector<std::size_t> order(trajectory.size());
  std::iota(order.begin(), order.end(), std::size_t{0});
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return trajectory[a].timestamp < trajectory[b].timestamp;
  });
  return order;
}

std::string time_range(const Trajectory& trajectory) {
  if (trajectory.empty()) return "no poses";
  double lo = trajectory.front().timestamp, hi = lo;
  for (const StampedPose& p : trajectory) {
    lo = std::min(lo, p.timestamp);
    hi = std::max(hi, p.timestamp);
  }
  std::ostringstream out;
  out.precision(16);
  out << trajectory.size() << " poses, t = " << lo << " .. " << hi << " s";
  return out.str();
}

}  // namespace

std::vector<AssociatedPair> associate(const Trajectory& estimate, const Trajectory& groundtruth,
                                      double max_dt) {
  // As TUM's associate.py: collect every (estimate, ground truth) candidate within max_dt, then
  // accept them greedily from the smallest time difference, each pose used at most once.
  struct Candidate {
    double dt;
    std::size_t estimate_index;
    std::size_t groundtruth_index;
  };
  const std::vector<std::size_t> gt_order = sorted_by_time(groundtruth);
  std::vector<double> gt_times(gt_order.size());
  for (std::size_t k = 0; k < gt_order.size(); ++k) gt_times[k] = groundtruth[gt_order[k]].timestamp;

  std::vector<Candidate> candidates;
  for (std::size_t i = 0; i < estimate.size(); ++i) {
    const double t = estimate[i].timestamp;
    auto it = std::lower_bound(gt_times.begin(), gt_times.end(), t - max_dt);
    for (; it != gt_times.end() && *it <= t + max_dt; ++it) {
      const std::size_t k = static_cast<std::size_t>(it - gt_times.begin());
      candidates.push_back({std::abs(*it - t), i, gt_order[k]});
    }
  }
  // Ties broken by index so the result does not depend on the sort implementation.
  std::sort(candidates.begin(), candidates.end(), [](const Candidate& a, const Candidate& b) {
    return std::tie(a.dt, a.estimate_index, a.groundtruth_index) <
           std::tie(b.dt, b.estimate_index, b.groundtruth_index);
  });

  std::vector<bool> estimate_used(estimate.size(), false);
  std::vector<bool> gt_used(groundtruth.size(), false);
  std::vector<AssociatedPair> pairs;
  for (const Candidate& c : candidates) {
    if (estimate_used[c.estimate_index] || gt_used[c.groundtruth_index]) continue;
    estimate_used[c.estimate_index] = true;
    gt_used[c.groundtruth_index] = true;
    pairs.push_back({c.estimate_index, c.groundtruth_index});
  }
  std::sort(pairs.begin(), pairs.end(), [&](const AssociatedPair& a, const AssociatedPair& b) {
    return std::make_tuple(estimate[a.estimate_index].timestamp, a.estimate_index) <
           std::make_tuple(estimate[b.estimate_index].timestamp, b.estimate_index);
  });
  return pairs;
}

ErrorStats error_stats(std::vector<double> errors) {
  ErrorStats s;
  s.count = errors.size();
  if (errors.empty()) {
    const double nan = std::numeric_limits<double>::quiet_NaN();
    s.rmse = s.mean = s.median = s.std = s.min = s.max = nan;
    return s;
  }
  const double n = static_cast<double>(errors.size());
  double sum = 0.0, sum_sq = 0.0;
  for (double e : errors) {
    sum += e;
    sum_sq += e * e;
  }
  s.mean = sum / n;
  s.rmse = std::sqrt(sum_sq / n);
  // Population standard deviation (as numpy.std in TUM's scripts), computed from deviations
  // rather than sum_sq/n - mean^2 to avoid cancellation.
  double dev_sq = 0.0;
  for (double e : errors) dev_sq += (e - s.mean) * (e - s.mean);
  s.std = std::sqrt(dev_sq / n);
  std::sort(errors.begin(), errors.end());
  s.min = errors.front();
  s.max = errors.back();
  const std::size_t mid = errors.size() / 2;
  s.median = errors.size() % 2 == 1 ? errors[mid] : 0.5 * (errors[mid - 1] + errors[mid]);
  return s;
}

AteResult compute_ate(const Trajectory& estimate, const Trajectory& groundtruth, Alignment alignment,
                      double max_dt) {
  const std::vector<AssociatedPair> pairs = associate(estimate, groundtruth, max_dt);
  if (pairs.size() < 3) {
    std::ostringstream msg;
    msg << "ATE needs at least 3 estimate poses whose timestamps match ground truth within " << max_dt
        << " s, but only " << pairs.size() << " matched (estimate: " << time_range(estimate)
        << "; ground truth: " << time_range(groundtruth)
        << "); check that both use the same clock and units (seconds)";
    throw std::invalid_argument(msg.str());
  }

  std::vector<Eigen::Vector3d> estimate_positions, gt_positions;
  estimate_positions.reserve(pairs.size());
  gt_positions.reserve(pairs.size());
  for (const AssociatedPair& p : pairs) {
    estimate_positions.push_back(estimate[p.estimate_index].T_world_cam.translation());
    gt_positions.push_back(groundtruth[p.groundtruth_index].T_world_cam.translation());
  }

  AteResult result;
  if (alignment != Alignment::none) {
    result.alignment = umeyama_alignment(estimate_positions, gt_positions, alignment == Alignment::sim3);
  }
  result.matched = pairs.size();
  result.errors.reserve(pairs.size());
  for (std::size_t i = 0; i < pairs.size(); ++i) {
    result.errors.push_back((gt_positions[i] - result.alignment.apply(estimate_positions[i])).norm());
  }
  result.translation = error_stats(result.errors);
  return result;
}

Sim3 pose_alignment(const Trajectory& estimate, const Trajectory& groundtruth, Alignment alignment,
                    double max_dt) {
  if (alignment == Alignment::none) return Sim3{};
  const std::vector<AssociatedPair> pairs = associate(estimate, groundtruth, max_dt);
  if (pairs.size() < 3) {
    throw std::invalid_argument("pose alignment needs at least 3 estimate poses matching ground truth within " +
                                std::to_string(max_dt) + " s, got " + std::to_string(pairs.size()));
  }
  std::vector<const sdk::SE3*> est_poses, gt_poses;
  for (const AssociatedPair& p : pairs) {
    est_poses.push_back(&estimate[p.estimate_index].T_world_cam);
    gt_poses.push_back(&groundtruth[p.groundtruth_index].T_world_cam);
  }
  // RMS spread of the camera centres about their centroid.
  const auto spread = [](const std::vector<const sdk::SE3*>& poses) {
    Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
    for (const sdk::SE3* T : poses) centroid += T->translation();
    centroid /= static_cast<double>(poses.size());
    double sum = 0.0;
    for (const sdk::SE3* T : poses) sum += (T->translation() - centroid).squaredNorm();
    return std::sqrt(sum / static_cast<double>(poses.size()));
  };
  const double spread_gt = spread(gt_poses), spread_est = spread(est_poses);
  // The lever arm in each frame's units: the scale guess only balances the two sides; the fit
  // below estimates the scale itself.
  const double lever_gt = std::max(0.1, spread_gt);
  const double scale_guess = alignment == Alignment::sim3 && spread_est > 1e-9 && spread_gt > 1e-9
                                 ? spread_gt / spread_est
                                 : 1.0;
  const double lever_est = lever_gt / scale_guess;
  // Centre, then one point a lever arm along each camera axis (p + l R e_k).
  const auto add = [](const sdk::SE3& T, double lever, std::vector<Eigen::Vector3d>& out) {
    const Eigen::Matrix3d R = T.rotation_matrix();
    out.push_back(T.translation());
    for (int k = 0; k < 3; ++k) out.push_back(T.translation() + lever * R.col(k));
  };
  std::vector<Eigen::Vector3d> src, dst;
  src.reserve(4 * pairs.size());
  dst.reserve(4 * pairs.size());
  for (std::size_t i = 0; i < pairs.size(); ++i) {
    add(*est_poses[i], lever_est, src);
    add(*gt_poses[i], lever_gt, dst);
  }
  return umeyama_alignment(src, dst, alignment == Alignment::sim3);
}

RpeResult compute_rpe(const Trajectory& estimate, const Trajectory& groundtruth, double delta_s,
                      double max_dt, double scale) {
  if (!(delta_s > 0.0))
    throw std::invalid_argument("RPE delta must be positive, got " + std::to_string(delta_s));

  // Only associated frames are used, so each estimate pose has its ground-truth counterpart; pairs
  // are in estimate time order.
  const std::vector<AssociatedPair> pairs = associate(estimate, groundtruth, max_dt);
  std::vector<double> times(pairs.size());
  for (std::size_t k = 0; k < pairs.size(); ++k) times[k] = estimate[pairs[k].estimate_index].timestamp;

  // How far a partner may lie from t_a + delta: half the typical frame spacing (so on a regular
  // trajectory the partner is the frame at t_a + delta and the end of the trajectory gives no
  // shorter intervals), at least the association tolerance, at most delta / 2 (sparse keyframe
  // trajectories still give pairs of roughly the requested spacing).
  std::vector<double> spacings;
  for (std::size_t k = 1; k < times.size(); ++k) spacings.push_back(times[k] - times[k - 1]);
  double tolerance = 0.5 * delta_s;
  if (!spacings.empty()) {
    std::nth_element(spacings.begin(), spacings.begin() + static_cast<std::ptrdiff_t>(spacings.size() / 2),
                     spacings.end());
    const double median_spacing = spacings[spacings.size() / 2];
    tolerance = std::min(0.5 * delta_s, std::max(max_dt, 0.5 * median_spacing));
  }

  std::vector<double> translation_errors, rotation_errors, rotation_ratios, translation_ratios;
  Eigen::Vector3d axis_products = Eigen::Vector3d::Zero(), axis_squares = Eigen::Vector3d::Zero();
  // Below these the ratio is dominated by noise (a 0.1 degree jitter on a 0.2 degree motion).
  const double min_ratio_angle_rad = 1.0 * M_PI / 180.0;
  const double min_ratio_translation_m = 0.01;
  for (std::size_t a = 0; a < pairs.size(); ++a) {
    // Partner: the associated frame nearest to t_a + delta, later than a.
    const double target = times[a] + delta_s;
    auto it = std::lower_bound(times.begin() + static_cast<std::ptrdiff_t>(a) + 1, times.end(), target);
    std::size_t b = pairs.size();
    double best = std::numeric_limits<double>::infinity();
    if (it != times.end()) {
      b = static_cast<std::size_t>(it - times.begin());
      best = std::abs(*it - target);
    }
    if (it != times.begin() + static_cast<std::ptrdiff_t>(a) + 1) {
      const std::size_t before = static_cast<std::size_t>(it - times.begin()) - 1;
      if (std::abs(times[before] - target) < best) {
        b = before;
        best = std::abs(times[before] - target);
      }
    }
    if (b >= pairs.size() || best > tolerance) continue;

    // E = (Q_a^-1 Q_b)^-1 (P_a^-1 P_b) (Sturm et al. Eq. 1), with the estimate's relative
    // translation scaled first for monocular runs.
    const sdk::SE3& gt_a = groundtruth[pairs[a].groundtruth_index].T_world_cam;
    const sdk::SE3& gt_b = groundtruth[pairs[b].groundtruth_index].T_world_cam;
    const sdk::SE3& est_a = estimate[pairs[a].estimate_index].T_world_cam;
    const sdk::SE3& est_b = estimate[pairs[b].estimate_index].T_world_cam;
    const sdk::SE3 gt_delta = gt_a.inverse() * gt_b;
    const sdk::SE3 est_delta_unscaled = est_a.inverse() * est_b;
    const sdk::SE3 est_delta(est_delta_unscaled.rotation(), scale * est_delta_unscaled.translation());
    const sdk::SE3 error = gt_delta.inverse() * est_delta;
    translation_errors.push_back(error.translation().norm());
    rotation_errors.push_back(sdk::rotation_angle(error.rotation()));
    const double gt_angle = sdk::rotation_angle(gt_delta.rotation());
    if (gt_angle > min_ratio_angle_rad) {
      rotation_ratios.push_back(sdk::rotation_angle(est_delta.rotation()) / gt_angle);
      // Rotation vectors (angle in [0, pi]) in each trajectory's own camera axes.
      const Eigen::Vector3d g = gt_delta.log().tail<3>();
      const Eigen::Vector3d e = est_delta.log().tail<3>();
      axis_products += e.cwiseProduct(g);
      axis_squares += g.cwiseProduct(g);
    }
    const double gt_distance = gt_delta.translation().norm();
    if (gt_distance > min_ratio_translation_m)
      translation_ratios.push_back(est_delta.translation().norm() / gt_distance);
  }

  RpeResult result;
  result.delta_s = delta_s;
  result.translation = error_stats(std::move(translation_errors));
  result.rotation = error_stats(std::move(rotation_errors));
  result.rotation_ratio_pairs = rotation_ratios.size();
  result.translation_ratio_pairs = translation_ratios.size();
  result.rotation_ratio = error_stats(std::move(rotation_ratios)).median;
  result.translation_ratio = error_stats(std::move(translation_ratios)).median;
  // An axis turned about by less than 0.1 degree per pair (RMS) has no usable slope.
  const double min_axis_rad = 0.1 * M_PI / 180.0;
  const double min_axis_square = static_cast<double>(result.rotation_ratio_pairs) * min_axis_rad * min_axis_rad;
  for (int k = 0; k < 3; ++k)
    if (result.rotation_ratio_pairs > 0 && axis_squares[k] > min_axis_square)
      result.rotation_axis_ratio[k] = axis_products[k] / axis_squares[k];
  return result;
}

}  // namespace orbeez
