// Deterministic test images for the ORB feature tests.
#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

namespace orbeez::orb::test {

// A 640x480 grey image of random overlapping discs and rotated rectangles on a multi-scale noise
// background, slightly smoothed: corners of every size and contrast, everywhere, reproducible
// (cv::RNG is a fixed multiply-with-carry generator).
inline cv::Mat textured_image(int width = 640, int height = 480, std::uint64_t seed = 12345) {
  cv::RNG rng(seed);
  // Background: band-pass noise summed over octaves (roughly 1/f like natural images), so every
  // patch differs from every other instead of repeating a few flat shapes.
  cv::Mat sum(height, width, CV_32FC1, cv::Scalar(0));
  for (double sigma : {1.5, 3.0, 6.0, 12.0}) {
    cv::Mat noise(height, width, CV_32FC1);
    rng.fill(noise, cv::RNG::NORMAL, 0.0, 1.0);
    cv::GaussianBlur(noise, noise, cv::Size(0, 0), sigma);
    cv::Scalar mean, stddev;
    cv::meanStdDev(noise, mean, stddev);
    sum += noise * (sigma / stddev[0]);
  }
  cv::Scalar mean, stddev;
  cv::meanStdDev(sum, mean, stddev);
  cv::Mat image;
  sum.convertTo(image, CV_8U, 40.0 / stddev[0], 128.0 - 40.0 * mean[0] / stddev[0]);
  const int shapes = width * height / 500;
  for (int i = 0; i < shapes; ++i) {
    const cv::Point c(rng.uniform(0, width), rng.uniform(0, height));
    const int size = rng.uniform(3, 22);
    const int value = rng.uniform(0, 256);
    if (rng.uniform(0, 2) == 0) {
      cv::circle(image, c, size, cv::Scalar(value), cv::FILLED, cv::LINE_AA);
    } else {
      const cv::RotatedRect box(
          c, cv::Size2f(static_cast<float>(size * 2), static_cast<float>(rng.uniform(3, 30))),
          static_cast<float>(rng.uniform(0, 180)));
      cv::Point2f corners[4];
      box.points(corners);
      cv::Point poly[4];
      for (int k = 0; k < 4; ++k) poly[k] = cv::Point(cvRound(corners[k].x), cvRound(corners[k].y));
      cv::fillConvexPoly(image, poly, 4, cv::Scalar(value), cv::LINE_AA);
    }
  }
  cv::GaussianBlur(image, image, cv::Size(0, 0), 0.8);
  return image;
}

}  // namespace orbeez::orb::test
