// Per-keyframe exposure / white balance: a learned affine colour correction of each keyframe's
// training rays. Consumer RGB-D cameras (Kinect v1 on 7-Scenes) run auto exposure and auto white
// balance, so one surface point reaches the images of two keyframes with different colours. A
// field whose colour depends only on position and direction can explain that only with
// view-dependent colour or with semi-transparent fog in front of the surface whose share of the
// composite changes from view to view. With the correction the composited colour C(r) of a ray of
// keyframe k (Eq. 4) is compared with its pixel after
//     C'(r) = g_k (.) C(r) + b_k,    g_k = exp(s_k)                       (per channel, (.) = product)
// so a brightness or white-balance change of a whole image is the keyframe's (s_k, b_k), not the
// field's. The gain is parametrised by its logarithm s_k (a gain stays positive, and an Adam step
// of about lr moves it by a relative lr). Gradients of the colour loss L(C', t):
//     dL/dC = g_k (.) dL/dC'    (into the field, through composite_backward)
//     dL/ds_k = sum_{r in k} g_k (.) C(r) (.) dL/dC'(r),   dL/db_k = sum_{r in k} dL/dC'(r)
// and an optional Gaussian prior 1/2 w (|s_k|^2 + |b_k|^2) per training ray, averaged over the
// step's N rays like the colour loss, adds (n_k / N) w (s_k, b_k) (as pose_refinement.h's prior).
// Gauge: a global change of every gain could equally be absorbed by the field's colours (the field
// would drift in brightness). Either the first `fixed_keyframes` keyframes keep the identity, so
// the field's colour is that of the first keyframe's exposure, or (mean_gauge) the corrections are
// kept at zero mean over the keyframes, so it is the average exposure's. Renders without a time use
// the identity (the field's neutral colour). Renders at a time (Map::render_at_time, SDK 1.4: the
// evaluation's frames, which were taken at their own exposure) use at_time(): the corrections of
// the keyframes before and after that moment, interpolated linearly in time, as a camera's auto
// exposure drifts smoothly between two keyframes (a third of a second apart on 7-Scenes).
//
// Threads: used by the engine's thread only.
#pragma once

#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace orbeez::nerf {

constexpr const char* kKeyframeExposureFile = "keyframe_exposure.txt";

struct KeyframeExposureOptions {
  bool enabled = false;
  double learning_rate = 1e-3;  // log-gain and bias change per Adam step (about)
  std::uint64_t start_step = 100;  // training steps of the field alone before the corrections move
  std::uint32_t fixed_keyframes = 1;  // the first keyframes (arrival order) keep the identity: the gauge
  // The other gauge: no keyframe is fixed; after each step the mean log-gain and mean bias over the
  // keyframes with a correction are subtracted from every one, so the field's colour is that of
  // the average exposure (what renders compared with images of unknown exposure should show).
  bool mean_gauge = false;
  bool learn_bias = true;  // false: gains only (C' = g C), the biases stay 0
  double prior_weight = 0.0;  // w of the prior towards the identity (MSE units); 0 = off
  double beta1 = 0.9, beta2 = 0.999, epsilon = 1e-12;
};

// One keyframe's correction (log-gain s, bias b per RGB channel) and its Adam state.
struct ExposureCorrection {
  Eigen::Vector3d log_gain = Eigen::Vector3d::Zero();
  Eigen::Vector3d bias = Eigen::Vector3d::Zero();
  Eigen::Matrix<double, 6, 1> m = Eigen::Matrix<double, 6, 1>::Zero();  // moments of (s, b)
  Eigen::Matrix<double, 6, 1> v = Eigen::Matrix<double, 6, 1>::Zero();
  Eigen::Matrix<double, 6, 1> gradient = Eigen::Matrix<double, 6, 1>::Zero();  // this step's dL/d(s, b)
  std::uint64_t steps = 0;
  double timestamp = std::numeric_limits<double>::quiet_NaN();  // the keyframe's (s); NaN = unknown
  Eigen::Vector3d gain() const { return log_gain.array().exp().matrix(); }
  bool identity() const { return log_gain.isZero(0.0) && bias.isZero(0.0); }
};

class KeyframeExposure {
 public:
  explicit KeyframeExposure(const KeyframeExposureOptions& options = {}) : options_(options) {}
  const KeyframeExposureOptions& options() const { return options_; }
  bool active(std::uint64_t step) const { return options_.enabled && step >= options_.start_step; }

  void resize(std::size_t records) { corrections_.resize(records); }
  std::size_t size() const { return corrections_.size(); }
  const ExposureCorrection& correction(std::size_t record) const { return corrections_[record]; }
  void set(std::size_t record, const Eigen::Vector3d& log_gain, const Eigen::Vector3d& bias) {
    corrections_[record].log_gain = log_gain;
    corrections_[record].bias = bias;
  }
  void set_timestamp(std::size_t record, double timestamp) { corrections_[record].timestamp = timestamp; }
  // Records without a finite timestamp (at_time leaves them out).
  std::size_t untimed() const;

  // The correction of moment t (seconds, the keyframes' clock): linear in t between the latest
  // keyframe at or before t and the earliest at or after it, the nearer end's outside the span of
  // the keyframes' times. False (and the identity) when t is not finite or no keyframe has a time.
  bool at_time(double t, Eigen::Vector3d& log_gain, Eigen::Vector3d& bias) const;

  // corrected[3i..] = g (.) rgb[3i..] + b of ray i's keyframe ray_record[i] (a record >= size()
  // keeps the colour). rgb, corrected: rays x 3.
  void apply(const std::vector<std::uint32_t>& ray_record, const std::vector<float>& rgb,
             std::vector<float>& corrected) const;
  // From dL/dC' (d_rgb on entry, rays x 3) and the uncorrected C (rgb): adds each ray's
  // dL/d(s, b) to its keyframe's gradient (plus the prior's (n_k/N) w (s, b) when w > 0, N =
  // ray_record.size()) and overwrites d_rgb with dL/dC = g (.) dL/dC'. Non-finite ray
  // gradients are left out of the keyframe's sum.
  void backward(const std::vector<std::uint32_t>& ray_record, const std::vector<float>& rgb, std::vector<float>& d_rgb);
  // The same gradients from the backend's per-frame sums (ComputeBackend::color_affine_backward):
  // d_frame_affine (frames x 6, dL/d(s, b) summed over each training-buffer frame's rays) and
  // frame_rays (rays per frame; may be empty without a prior), with frame_record mapping buffer
  // frames to records (>= size(): none). Adds them to the records' gradients, and the prior's
  // (n_k / N) w (s, b) with N = total_rays, as backward() does.
  void add_frame_gradients(const std::vector<std::uint32_t>& frame_record, const std::vector<float>& d_frame_affine,
                           const std::vector<std::uint32_t>& frame_rays, std::size_t total_rays);
  // One Adam step on every keyframe with a gradient, except the first fixed_keyframes; clears
  // the gradients. Returns how many moved.
  std::size_t step();

  // Spread over the keyframes (the fixed ones included): min / max gain over keyframes and
  // channels, the standard deviation of the log-gains, the largest |bias|.
  struct Summary {
    double gain_min = 1, gain_max = 1, log_gain_std = 0, bias_abs_max = 0;
    std::uint64_t steps = 0;  // Adam steps of the most updated keyframe
  };
  Summary summary() const;

  // Text file, one line per record: "id s_r s_g s_b b_r b_g b_b timestamp" (ids given by the caller,
  // one per record, in record order), written to a temporary name and renamed; read() restores
  // the corrections by id (unknown ids are skipped) and the timestamps where the line has one
  // (files written before render_at_time have seven columns).
  bool write(const std::string& path, const std::vector<std::uint64_t>& ids) const;
  bool read(const std::string& path, const std::vector<std::uint64_t>& ids);

 private:
  // The prior's (n_k / N) w (s_k, b_k) for the records with rays_on[k] rays of N = total_rays.
  void add_prior_gradients(const std::vector<std::uint64_t>& rays_on, std::size_t total_rays);

  KeyframeExposureOptions options_;
  std::vector<ExposureCorrection> corrections_;
};

}  // namespace orbeez::nerf
