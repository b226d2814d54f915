// Image metrics of renders against real images: PSNR, SSIM (Wang et al. 2004) and depth L1.
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "orbeez/framework/evaluation.h"

namespace orbeez {

namespace {

std::string describe(const cv::Mat& m) {
  return std::to_string(m.cols) + "x" + std::to_string(m.rows) + " " + cv::typeToString(m.type());
}

// Both images as CV_64F with the same channel count, in [0,1]: 8-bit is scaled by 1/255, float
// is taken as already in [0,1]. Double precision keeps PSNR equal to cv::PSNR on 8-bit input.
void to_unit_doubles(const cv::Mat& a, const cv::Mat& b, const char* metric, cv::Mat& a64, cv::Mat& b64) {
  if (a.empty() || b.empty() || a.size() != b.size() || a.channels() != b.channels()) {
    throw std::invalid_argument(std::string(metric) +
                                ": images must be non-empty with equal size and channels, got " +
                                describe(a) + " and " + describe(b));
  }
  for (const cv::Mat* m : {&a, &b}) {
    const int depth = m->depth();
    if (depth != CV_8U && depth != CV_32F && depth != CV_64F) {
      throw std::invalid_argument(std::string(metric) + ": expected 8-bit or float images in [0,1], got " +
                                  describe(*m));
    }
  }
  a.convertTo(a64, CV_64F, a.depth() == CV_8U ? 1.0 / 255.0 : 1.0);
  b.convertTo(b64, CV_64F, b.depth() == CV_8U ? 1.0 / 255.0 : 1.0);
}

}  // namespace

double psnr(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat a64, b64;
  to_unit_doubles(a, b, "psnr", a64, b64);
  // PSNR = 10 log10(peak^2 / MSE) with peak 1, MSE over all pixels and channels. On 8-bit input
  // this is 20 log10(255 / sqrt(MSE_8bit)), i.e. cv::PSNR(a, b, 255). Identical images have MSE 0
  // and give +infinity (cv::PSNR instead adds DBL_EPSILON and returns ~361 dB).
  const double mse = cv::norm(a64, b64, cv::NORM_L2SQR) / static_cast<double>(a64.total() * a64.channels());
  if (mse == 0.0) return std::numeric_limits<double>::infinity();
  return 10.0 * std::log10(1.0 / mse);
}

double psnr_color_corrected(const cv::Mat& render, const cv::Mat& real) {
  cv::Mat x, y;
  to_unit_doubles(render, real, "psnr_color_corrected", x, y);
  std::vector<cv::Mat> x_planes, y_planes;
  cv::split(x, x_planes);
  cv::split(y, y_planes);
  for (std::size_t ch = 0; ch < x_planes.size(); ++ch) {
    // Least squares y = g x + c: g = cov(x, y) / var(x), c = mean(y) - g mean(x).
    cv::Scalar mean_x, std_x, mean_y, std_y;
    cv::meanStdDev(x_planes[ch], mean_x, std_x);
    cv::meanStdDev(y_planes[ch], mean_y, std_y);
    const double var_x = std_x[0] * std_x[0];
    const double cov = x_planes[ch].dot(y_planes[ch]) / static_cast<double>(x_planes[ch].total()) - mean_x[0] * mean_y[0];
    const double gain = var_x > 1e-12 ? cov / var_x : 0.0;
    const double offset = mean_y[0] - gain * mean_x[0];
    cv::Mat corrected = x_planes[ch] * gain + offset;
    cv::min(cv::max(corrected, 0.0), 1.0, x_planes[ch]);
  }
  cv::merge(x_planes, x);
  return psnr(x, y);
}

double ssim(const cv::Mat& a, const cv::Mat& b) {
  cv::Mat x, y;
  to_unit_doubles(a, b, "ssim", x, y);

  // Wang, Bovik, Sheikh, Simoncelli 2004, Eq. 13 with the local statistics of Eq. 14-16 weighted
  // by an 11x11 circular-symmetric Gaussian (sigma 1.5), K1 = 0.01, K2 = 0.03 and dynamic range 1.
  constexpr int window = 11;
  constexpr double sigma = 1.5;
  constexpr double C1 = 0.01 * 0.01;
  constexpr double C2 = 0.03 * 0.03;
  const auto blur = [&](const cv::Mat& m) {
    cv::Mat out;
    cv::GaussianBlur(m, out, cv::Size(window, window), sigma, sigma, cv::BORDER_REFLECT);
    return out;
  };
  // Channel by channel: OpenCV's matrix expressions add a scalar to the first channel only of a
  // multi-channel matrix, so single-channel planes keep the arithmetic below unambiguous.
  std::vector<cv::Mat> x_planes, y_planes;
  cv::split(x, x_planes);
  cv::split(y, y_planes);
  double sum = 0.0;
  for (std::size_t c = 0; c < x_planes.size(); ++c) {
    const cv::Mat& xc = x_planes[c];
    const cv::Mat& yc = y_planes[c];
    const cv::Mat mu_x = blur(xc), mu_y = blur(yc);
    const cv::Mat mu_x2 = mu_x.mul(mu_x), mu_y2 = mu_y.mul(mu_y), mu_xy = mu_x.mul(mu_y);
    const cv::Mat sigma_x2 = blur(xc.mul(xc)) - mu_x2;
    const cv::Mat sigma_y2 = blur(yc.mul(yc)) - mu_y2;
    const cv::Mat sigma_xy = blur(xc.mul(yc)) - mu_xy;
    const cv::Mat numerator = (2.0 * mu_xy + C1).mul(2.0 * sigma_xy + C2);
    const cv::Mat denominator = (mu_x2 + mu_y2 + C1).mul(sigma_x2 + sigma_y2 + C2);
    cv::Mat ssim_map;
    cv::divide(numerator, denominator, ssim_map);

    // "Valid" filtering as in the authors' ssim_index.m (filter2(..., 'valid')): only windows that
    // lie wholly inside the image count, so the 5-pixel border (where the blur above had to
    // reflect) is dropped. Images smaller than the window keep the reflected, same-size map.
    constexpr int half = window / 2;
    if (ssim_map.cols > 2 * half && ssim_map.rows > 2 * half) {
      ssim_map = ssim_map(cv::Rect(half, half, ssim_map.cols - 2 * half, ssim_map.rows - 2 * half));
    }
    sum += cv::mean(ssim_map)[0];
  }
  return sum / static_cast<double>(x_planes.size());
}

double depth_l1(const cv::Mat& estimate, const cv::Mat& groundtruth) {
  if (estimate.empty() || estimate.size() != groundtruth.size() || estimate.channels() != 1 ||
      groundtruth.channels() != 1 || (estimate.depth() != CV_32F && estimate.depth() != CV_64F) ||
      (groundtruth.depth() != CV_32F && groundtruth.depth() != CV_64F)) {
    throw std::invalid_argument(
        "depth_l1: expected two single-channel float depth maps in metres of equal size, got " +
        describe(estimate) + " and " + describe(groundtruth));
  }
  cv::Mat est64, gt64;
  estimate.convertTo(est64, CV_64F);
  groundtruth.convertTo(gt64, CV_64F);
  double sum = 0.0;
  std::size_t count = 0;
  for (int r = 0; r < est64.rows; ++r) {
    const double* e = est64.ptr<double>(r);
    const double* g = gt64.ptr<double>(r);
    for (int c = 0; c < est64.cols; ++c) {
      // 0 (and NaN / inf, which fail these tests) mark missing depth in either map.
      if (e[c] > 0.0 && g[c] > 0.0 && std::isfinite(e[c]) && std::isfinite(g[c])) {
        sum += std::abs(e[c] - g[c]);
        ++count;
      }
    }
  }
  return count == 0 ? std::numeric_limits<double>::quiet_NaN() : sum / static_cast<double>(count);
}

}  // namespace orbeez
