// PSNR, SSIM and depth L1 against OpenCV and analytic values.
#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "orbeez/framework/evaluation.h"

namespace orbeez {
namespace {

cv::Mat random_u8(int rows, int cols, int type, uint64_t seed) {
  cv::Mat m(rows, cols, type);
  cv::RNG rng(seed);
  rng.fill(m, cv::RNG::UNIFORM, cv::Scalar::all(0), cv::Scalar::all(256));
  return m;
}

// A smooth test image (gradients and a disc) so that SSIM sees structure, not only noise.
cv::Mat structured_image() {
  cv::Mat img(120, 160, CV_32FC3);
  for (int r = 0; r < img.rows; ++r) {
    for (int c = 0; c < img.cols; ++c) {
      img.at<cv::Vec3f>(r, c) = cv::Vec3f(c / 160.0f, r / 120.0f, 0.5f + 0.4f * std::sin(0.1f * (r + c)));
    }
  }
  cv::circle(img, {80, 60}, 30, cv::Scalar(0.9, 0.2, 0.1), cv::FILLED);
  return img;
}

cv::Mat with_noise(const cv::Mat& img, double sigma, uint64_t seed) {
  cv::Mat noise(img.size(), img.type());
  cv::RNG rng(seed);
  rng.fill(noise, cv::RNG::NORMAL, cv::Scalar::all(0.0), cv::Scalar::all(sigma));
  return img + noise;
}

TEST(Psnr, EqualsOpenCvOnRandom8BitImages) {
  for (int type : {CV_8UC1, CV_8UC3}) {
    for (uint64_t seed : {1u, 2u, 3u}) {
      const cv::Mat a = random_u8(48, 64, type, seed);
      const cv::Mat b = random_u8(48, 64, type, seed + 100);
      EXPECT_NEAR(psnr(a, b), cv::PSNR(a, b, 255), 1e-9) << "type " << type << " seed " << seed;
    }
  }
  // Nearly identical images (a few pixels differ) exercise the high-PSNR end.
  const cv::Mat a = random_u8(32, 32, CV_8UC3, 9);
  cv::Mat b = a.clone();
  b.at<cv::Vec3b>(3, 4)[1] ^= 1;
  b.at<cv::Vec3b>(10, 20)[2] ^= 8;
  EXPECT_NEAR(psnr(a, b), cv::PSNR(a, b, 255), 1e-9);
}

TEST(Psnr, FloatInputUsesPeakOneAndMatches8Bit) {
  const cv::Mat a8 = random_u8(20, 30, CV_8UC3, 5), b8 = random_u8(20, 30, CV_8UC3, 6);
  cv::Mat a, b;
  a8.convertTo(a, CV_32F, 1.0 / 255.0);
  b8.convertTo(b, CV_32F, 1.0 / 255.0);
  EXPECT_NEAR(psnr(a, b), psnr(a8, b8), 1e-5);
  // Uniform error of 0.1 -> MSE 0.01 -> 20 dB.
  const cv::Mat grey(10, 10, CV_32FC1, cv::Scalar(0.5));
  const cv::Mat brighter(10, 10, CV_32FC1, cv::Scalar(0.6));
  EXPECT_NEAR(psnr(grey, brighter), 20.0, 1e-5);
}

TEST(Psnr, IdenticalImagesArePlusInfinity) {
  const cv::Mat a = random_u8(16, 16, CV_8UC3, 4);
  EXPECT_EQ(psnr(a, a.clone()), std::numeric_limits<double>::infinity());
}

TEST(Psnr, MismatchedImagesThrow) {
  EXPECT_THROW(psnr(cv::Mat(4, 4, CV_8UC3), cv::Mat(4, 5, CV_8UC3)), std::invalid_argument);
  EXPECT_THROW(psnr(cv::Mat(4, 4, CV_8UC3), cv::Mat(4, 4, CV_8UC1)), std::invalid_argument);
  EXPECT_THROW(psnr(cv::Mat(), cv::Mat()), std::invalid_argument);
}

// Colour-corrected PSNR: a real image that is the render under another exposure (per-channel
// gain and offset, kept inside [0,1]) scores as the render itself; noise is not corrected away.
TEST(PsnrColorCorrected, UndoesAPerChannelGainAndOffset) {
  const cv::Mat render = structured_image() * 0.8 + cv::Scalar::all(0.05);  // inside [0.05, 0.85]
  std::vector<cv::Mat> planes;
  cv::split(render, planes);
  const double gain[3] = {1.15, 0.9, 1.05}, offset[3] = {-0.02, 0.06, 0.0};
  for (int ch = 0; ch < 3; ++ch) planes[ch] = planes[ch] * gain[ch] + offset[ch];
  cv::Mat exposed;
  cv::merge(planes, exposed);
  const double plain = psnr(render, exposed);
  EXPECT_LT(plain, 30.0) << "the exposure change must cost PSNR, or this test proves nothing";
  EXPECT_GT(psnr_color_corrected(render, exposed), 100.0) << "an affine change is undone exactly";
  // With noise on top, correction removes the exposure part only: the result is the noise's
  // PSNR (sigma 0.02 -> ~34 dB), whatever the exposure.
  const cv::Mat noisy = with_noise(exposed, 0.02, 7);
  const double noise_only = psnr(exposed, noisy);
  EXPECT_NEAR(psnr_color_corrected(render, noisy), noise_only, 0.3);
  EXPECT_LT(psnr(render, noisy), noise_only - 3.0);
  // Never below the plain PSNR by more than clipping can cost (least squares can only help).
  EXPECT_GE(psnr_color_corrected(render, noisy) + 1e-9, psnr(render, noisy));
  // A constant render gets its channel means: the PSNR of the image against its own mean colour.
  const cv::Mat flat(render.size(), CV_32FC3, cv::Scalar(0.3, 0.3, 0.3));
  cv::Scalar mean = cv::mean(exposed);
  const cv::Mat mean_image(render.size(), CV_32FC3, mean);
  EXPECT_NEAR(psnr_color_corrected(flat, exposed), psnr(mean_image, exposed), 1e-6);
  EXPECT_THROW(psnr_color_corrected(render, cv::Mat(10, 10, CV_32FC3, cv::Scalar::all(0))), std::invalid_argument);
}

TEST(Ssim, IdenticalImagesAreOne) {
  const cv::Mat img = structured_image();
  EXPECT_NEAR(ssim(img, img.clone()), 1.0, 1e-12);
  const cv::Mat a8 = random_u8(40, 50, CV_8UC1, 3);
  EXPECT_NEAR(ssim(a8, a8), 1.0, 1e-12);
}

TEST(Ssim, DecreasesWithNoise) {
  const cv::Mat img = structured_image();
  double previous = 1.0;
  for (double sigma : {0.01, 0.03, 0.1, 0.3}) {
    const double value = ssim(img, with_noise(img, sigma, 77));
    EXPECT_LT(value, previous) << "sigma " << sigma;
    EXPECT_GT(value, -1.0);
    previous = value;
  }
  EXPECT_LT(previous, 0.5);  // sigma 0.3 is heavy noise
}

TEST(Ssim, KnownValueForAConstantShift) {
  // Both images constant: sigma terms vanish and SSIM reduces to the luminance term
  // (2 mu_x mu_y + C1) / (mu_x^2 + mu_y^2 + C1) (Wang et al. Eq. 6 with C1).
  const cv::Mat a(30, 30, CV_32FC1, cv::Scalar(0.4));
  const cv::Mat b(30, 30, CV_32FC1, cv::Scalar(0.6));
  const double C1 = 1e-4;
  EXPECT_NEAR(ssim(a, b), (2 * 0.4 * 0.6 + C1) / (0.16 + 0.36 + C1), 1e-6);
  // Smaller than the 11x11 window: same-size filtering still gives the same constant answer.
  EXPECT_NEAR(ssim(a(cv::Rect(0, 0, 8, 8)), b(cv::Rect(0, 0, 8, 8))),
              (2 * 0.4 * 0.6 + C1) / (0.16 + 0.36 + C1), 1e-6);
}

// Direct evaluation of Wang et al. Eq. 13-16 with explicit 11x11 Gaussian weights over every
// window wholly inside the image: an independent check of the blur-based implementation.
double naive_ssim(const cv::Mat& a, const cv::Mat& b) {
  const int half = 5;
  double weights[11][11], total = 0;
  for (int i = -half; i <= half; ++i) {
    for (int j = -half; j <= half; ++j)
      total += weights[i + half][j + half] = std::exp(-(i * i + j * j) / (2 * 1.5 * 1.5));
  }
  const double C1 = 1e-4, C2 = 9e-4;
  double sum = 0;
  int count = 0;
  for (int ch = 0; ch < a.channels(); ++ch) {
    for (int r = half; r < a.rows - half; ++r) {
      for (int c = half; c < a.cols - half; ++c) {
        double mx = 0, my = 0, sxx = 0, syy = 0, sxy = 0;
        for (int i = -half; i <= half; ++i) {
          for (int j = -half; j <= half; ++j) {
            const double w = weights[i + half][j + half] / total;
            const double x = a.ptr<float>(r + i)[(c + j) * a.channels() + ch];
            const double y = b.ptr<float>(r + i)[(c + j) * b.channels() + ch];
            mx += w * x;
            my += w * y;
            sxx += w * x * x;
            syy += w * y * y;
            sxy += w * x * y;
          }
        }
        sxx -= mx * mx;
        syy -= my * my;
        sxy -= mx * my;
        sum += (2 * mx * my + C1) * (2 * sxy + C2) / ((mx * mx + my * my + C1) * (sxx + syy + C2));
        ++count;
      }
    }
  }
  return sum / count;
}

TEST(Ssim, MatchesDirectEvaluationOfTheDefinition) {
  const cv::Mat img = structured_image()(cv::Rect(60, 30, 40, 32)).clone();
  const cv::Mat noisy = with_noise(img, 0.05, 5);
  EXPECT_NEAR(ssim(img, noisy), naive_ssim(img, noisy), 1e-9);
  // Per channel too (a scalar added to a multi-channel cv::Mat would touch channel 0 only).
  std::vector<cv::Mat> planes, noisy_planes;
  cv::split(img, planes);
  cv::split(noisy, noisy_planes);
  double mean_of_channels = 0;
  for (int c = 0; c < 3; ++c) mean_of_channels += ssim(planes[c], noisy_planes[c]) / 3;
  EXPECT_NEAR(ssim(img, noisy), mean_of_channels, 1e-12);
}

TEST(DepthL1, IgnoresInvalidPixels) {
  cv::Mat_<float> est(2, 3), gt(2, 3);
  est << 1.0f, 2.0f, 0.0f, 4.0f, std::numeric_limits<float>::quiet_NaN(), 3.0f;
  gt << 1.5f, 1.0f, 9.0f, 0.0f, 2.0f, 3.25f;
  // Valid in both: (0,0) |1-1.5|, (0,1) |2-1|, (1,2) |3-3.25| -> (0.5 + 1 + 0.25) / 3.
  EXPECT_NEAR(depth_l1(est, gt), 1.75 / 3.0, 1e-7);
}

TEST(DepthL1, NoValidPixelsIsNan) {
  const cv::Mat zeros = cv::Mat::zeros(4, 4, CV_32FC1);
  const cv::Mat ones = cv::Mat::ones(4, 4, CV_32FC1);
  EXPECT_TRUE(std::isnan(depth_l1(zeros, ones)));
  EXPECT_TRUE(std::isnan(depth_l1(ones, zeros)));
  EXPECT_EQ(depth_l1(ones, ones), 0.0);
  EXPECT_THROW(depth_l1(ones, cv::Mat::ones(4, 5, CV_32FC1)), std::invalid_argument);
  EXPECT_THROW(depth_l1(ones, cv::Mat::ones(4, 4, CV_16UC1)), std::invalid_argument);
}

}  // namespace
}  // namespace orbeez
