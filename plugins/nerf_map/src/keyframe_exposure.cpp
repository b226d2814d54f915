#include "keyframe_exposure.h"

#include "atomic_file.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <sstream>
#include <unordered_map>

namespace orbeez::nerf {

void KeyframeExposure::apply(const std::vector<std::uint32_t>& ray_record, const std::vector<float>& rgb,
                             std::vector<float>& corrected) const {
  corrected.resize(rgb.size());
  for (std::size_t i = 0; i < ray_record.size() && 3 * i + 2 < rgb.size(); ++i) {
    const std::uint32_t k = ray_record[i];
    if (k >= corrections_.size()) {
      for (int c = 0; c < 3; ++c) corrected[3 * i + c] = rgb[3 * i + c];
      continue;
    }
    const Eigen::Vector3d g = corrections_[k].gain();
    for (int c = 0; c < 3; ++c)
      corrected[3 * i + c] = static_cast<float>(g[c] * rgb[3 * i + c] + corrections_[k].bias[c]);
  }
}

void KeyframeExposure::backward(const std::vector<std::uint32_t>& ray_record, const std::vector<float>& rgb,
                                std::vector<float>& d_rgb) {
  std::vector<std::uint64_t> rays_on(corrections_.size(), 0);
  std::vector<Eigen::Vector3d> gains(corrections_.size());
  for (std::size_t k = 0; k < corrections_.size(); ++k) gains[k] = corrections_[k].gain();
  for (std::size_t i = 0; i < ray_record.size() && 3 * i + 2 < rgb.size(); ++i) {
    const std::uint32_t k = ray_record[i];
    if (k >= corrections_.size()) continue;
    ++rays_on[k];
    const Eigen::Vector3d d_corrected(d_rgb[3 * i], d_rgb[3 * i + 1], d_rgb[3 * i + 2]);
    const Eigen::Vector3d c(rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]);
    // C' = exp(s) C + b: dC'/ds = exp(s) C = g C, dC'/db = 1, dC'/dC = g (per channel).
    if (d_corrected.allFinite() && c.allFinite()) {
      corrections_[k].gradient.head<3>() += gains[k].cwiseProduct(c).cwiseProduct(d_corrected);
      corrections_[k].gradient.tail<3>() += d_corrected;
    }
    for (int ch = 0; ch < 3; ++ch) d_rgb[3 * i + ch] = static_cast<float>(gains[k][ch] * d_corrected[ch]);
  }
  add_prior_gradients(rays_on, ray_record.size());
}

void KeyframeExposure::add_prior_gradients(const std::vector<std::uint64_t>& rays_on, std::size_t total_rays) {
  if (!(options_.prior_weight > 0) || total_rays == 0) return;
  // d/ds_k of mean_r 1/2 w (|s_k(r)|^2 + |b_k(r)|^2) = (n_k / N) w s_k (and alike for b).
  const double N = static_cast<double>(total_rays);
  for (std::size_t k = 0; k < corrections_.size() && k < rays_on.size(); ++k) {
    if (rays_on[k] == 0) continue;
    const double share = static_cast<double>(rays_on[k]) / N;
    corrections_[k].gradient.head<3>() += share * options_.prior_weight * corrections_[k].log_gain;
    corrections_[k].gradient.tail<3>() += share * options_.prior_weight * corrections_[k].bias;
  }
}

void KeyframeExposure::add_frame_gradients(const std::vector<std::uint32_t>& frame_record,
                                           const std::vector<float>& d_frame_affine,
                                           const std::vector<std::uint32_t>& frame_rays, std::size_t total_rays) {
  std::vector<std::uint64_t> rays_on(corrections_.size(), 0);
  const bool counted = !frame_rays.empty();
  std::size_t frames = std::min(frame_record.size(), d_frame_affine.size() / 6);
  if (counted) frames = std::min(frames, frame_rays.size());
  for (std::size_t f = 0; f < frames; ++f) {
    const std::uint32_t k = frame_record[f];
    if (k >= corrections_.size()) continue;
    if (counted) rays_on[k] += frame_rays[f];
    for (int i = 0; i < 6; ++i) corrections_[k].gradient[i] += d_frame_affine[6 * f + i];
  }
  if (counted) add_prior_gradients(rays_on, total_rays);
}

std::size_t KeyframeExposure::step() {
  std::size_t moved = 0;
  const KeyframeExposureOptions& o = options_;
  for (std::size_t k = 0; k < corrections_.size(); ++k) {
    ExposureCorrection& e = corrections_[k];
    const Eigen::Matrix<double, 6, 1> g = e.gradient;
    e.gradient.setZero();
    if ((!o.mean_gauge && k < o.fixed_keyframes) || g.isZero(0.0)) continue;  // no rays this step: moments kept
    ++e.steps;
    e.m = o.beta1 * e.m + (1.0 - o.beta1) * g;
    e.v = o.beta2 * e.v + (1.0 - o.beta2) * g.cwiseProduct(g);
    const double c1 = 1.0 - std::pow(o.beta1, static_cast<double>(e.steps));
    const double c2 = 1.0 - std::pow(o.beta2, static_cast<double>(e.steps));
    for (int i = 0; i < 6; ++i) {
      const double update = o.learning_rate * (e.m[i] / c1) / (std::sqrt(e.v[i] / c2) + o.epsilon);
      if (i < 3) {
        e.log_gain[i] -= update;
      } else if (o.learn_bias) {
        e.bias[i - 3] -= update;
      }
    }
    ++moved;
  }
  if (o.mean_gauge && moved > 0) {
    // Project onto the zero-mean corrections (over the keyframes that have been updated).
    Eigen::Vector3d mean_log_gain = Eigen::Vector3d::Zero(), mean_bias = Eigen::Vector3d::Zero();
    std::size_t n = 0;
    for (const ExposureCorrection& e : corrections_) {
      if (e.steps == 0) continue;
      mean_log_gain += e.log_gain;
      mean_bias += e.bias;
      ++n;
    }
    mean_log_gain /= static_cast<double>(n);
    mean_bias /= static_cast<double>(n);
    for (ExposureCorrection& e : corrections_) {
      if (e.steps == 0) continue;
      e.log_gain -= mean_log_gain;
      e.bias -= mean_bias;
    }
  }
  return moved;
}

KeyframeExposure::Summary KeyframeExposure::summary() const {
  Summary s;
  if (corrections_.empty()) return s;
  s.gain_min = 1e300;
  s.gain_max = -1e300;
  double sum = 0, sum2 = 0;
  std::size_t n = 0;
  for (const ExposureCorrection& e : corrections_) {
    for (int c = 0; c < 3; ++c) {
      const double g = std::exp(e.log_gain[c]);
      s.gain_min = std::min(s.gain_min, g);
      s.gain_max = std::max(s.gain_max, g);
      sum += e.log_gain[c];
      sum2 += e.log_gain[c] * e.log_gain[c];
      ++n;
      s.bias_abs_max = std::max(s.bias_abs_max, std::abs(e.bias[c]));
    }
    s.steps = std::max(s.steps, e.steps);
  }
  const double mean = sum / static_cast<double>(n);
  s.log_gain_std = std::sqrt(std::max(0.0, sum2 / static_cast<double>(n) - mean * mean));
  return s;
}

std::size_t KeyframeExposure::untimed() const {
  std::size_t n = 0;
  for (const ExposureCorrection& e : corrections_) n += !std::isfinite(e.timestamp);
  return n;
}

bool KeyframeExposure::at_time(double t, Eigen::Vector3d& log_gain, Eigen::Vector3d& bias) const {
  log_gain.setZero();
  bias.setZero();
  if (!std::isfinite(t)) return false;
  const ExposureCorrection* before = nullptr;  // latest keyframe at or before t
  const ExposureCorrection* after = nullptr;   // earliest keyframe at or after t
  for (const ExposureCorrection& e : corrections_) {
    if (!std::isfinite(e.timestamp)) continue;
    if (e.timestamp <= t && (!before || e.timestamp > before->timestamp)) before = &e;
    if (e.timestamp >= t && (!after || e.timestamp < after->timestamp)) after = &e;
  }
  if (!before && !after) return false;
  if (!before || !after || after->timestamp <= before->timestamp) {
    const ExposureCorrection& nearest = before ? *before : *after;
    log_gain = nearest.log_gain;
    bias = nearest.bias;
    return true;
  }
  const double a = (t - before->timestamp) / (after->timestamp - before->timestamp);
  log_gain = (1.0 - a) * before->log_gain + a * after->log_gain;
  bias = (1.0 - a) * before->bias + a * after->bias;
  return true;
}

bool KeyframeExposure::write(const std::string& path, const std::vector<std::uint64_t>& ids) const {
  std::ostringstream out;
  out << "# keyframe_id log_gain_r log_gain_g log_gain_b bias_r bias_g bias_b timestamp (C' = exp(log_gain) C + "
         "bias; timestamp in seconds, nan = unknown)\n";
  out.precision(17);
  for (std::size_t k = 0; k < corrections_.size() && k < ids.size(); ++k) {
    const ExposureCorrection& e = corrections_[k];
    out << ids[k];
    for (int c = 0; c < 3; ++c) out << ' ' << e.log_gain[c];
    for (int c = 0; c < 3; ++c) out << ' ' << e.bias[c];
    if (std::isfinite(e.timestamp))
      out << ' ' << e.timestamp;
    else
      out << " nan";
    out << '\n';
  }
  return write_file_atomic(path, {out.str()}).is_ok();
}

bool KeyframeExposure::read(const std::string& path, const std::vector<std::uint64_t>& ids) {
  std::ifstream in(path);
  if (!in) return false;
  std::unordered_map<std::uint64_t, std::size_t> index;
  for (std::size_t k = 0; k < ids.size(); ++k) index[ids[k]] = k;
  corrections_.assign(ids.size(), ExposureCorrection{});
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream row(line);
    std::uint64_t id = 0;
    Eigen::Vector3d s, b;
    if (!(row >> id >> s[0] >> s[1] >> s[2] >> b[0] >> b[1] >> b[2])) return false;
    // The timestamp column (absent in older files; "nan" where unknown: strtod reads both).
    std::string stamp;
    double timestamp = std::numeric_limits<double>::quiet_NaN();
    if (row >> stamp) {
      char* end = nullptr;
      timestamp = std::strtod(stamp.c_str(), &end);
      if (end == stamp.c_str() || *end != '\0') return false;
    }
    const auto it = index.find(id);
    if (it == index.end()) continue;
    corrections_[it->second].log_gain = s;
    corrections_[it->second].bias = b;
    corrections_[it->second].timestamp = timestamp;
  }
  return true;
}

}  // namespace orbeez::nerf
