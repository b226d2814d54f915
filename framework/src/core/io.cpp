#include "orbeez/framework/io.h"

#include <unistd.h>  // access

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <stdexcept>

#include <opencv2/imgcodecs.hpp>

#include "orbeez/sdk/file_io.h"

namespace orbeez {
namespace fs = std::filesystem;

void write_file_atomic(const std::string& path, const std::function<void(std::ostream&)>& write) {
  // One implementation for the host and the plugins (the SDK's); the host reports by exception.
  const sdk::Status status = sdk::write_file_atomic(path, write);
  if (!status.is_ok()) throw std::runtime_error(status.message());
}

void write_text_atomic(const std::string& path, const std::string& contents) {
  write_file_atomic(path, [&](std::ostream& out) { out << contents; });
}

void write_image_atomic(const std::string& path, const cv::Mat& image) {
  std::string ext = fs::path(path).extension().string();
  if (ext.empty()) ext = ".png";
  std::vector<uchar> bytes;
  if (!cv::imencode(ext, image, bytes)) {
    throw std::runtime_error("cannot encode image for '" + path + "'");
  }
  write_file_atomic(path, [&](std::ostream& out) {
    out.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  });
}

void ensure_writable_dir(const std::string& path) {
  std::error_code ec;
  fs::create_directories(path, ec);
  if (ec) {
    throw std::runtime_error("output folder '" + path + "' cannot be created: " + ec.message() +
                             "; choose another with --set output.dir=...");
  }
  if (::access(path.c_str(), W_OK) != 0) {
    throw std::runtime_error("output folder '" + path + "' is not writable: " + std::strerror(errno) +
                             "; choose another with --set output.dir=...");
  }
}

cv::Mat to_bgr_mat(const sdk::ColorView& rgb) {
  if (rgb.empty()) return {};
  const int type = rgb.channels == 1 ? CV_8UC1 : CV_8UC3;
  cv::Mat wrapped(rgb.height, rgb.width, type, const_cast<std::uint8_t*>(rgb.data), rgb.row_stride());
  cv::Mat out;
  if (rgb.channels == 1) {
    cv::Mat grey = wrapped.clone();
    cv::Mat channels[] = {grey, grey, grey};
    cv::merge(channels, 3, out);
  } else {
    // RGB -> BGR without imgproc: swap channels 0 and 2.
    out.create(rgb.height, rgb.width, CV_8UC3);
    const int from_to[] = {0, 2, 1, 1, 2, 0};
    cv::mixChannels(&wrapped, 1, &out, 1, from_to, 3);
  }
  return out;
}

cv::Mat to_mat(const sdk::DepthView& depth) {
  if (depth.empty()) return {};
  cv::Mat wrapped(depth.height, depth.width, CV_32FC1, const_cast<float*>(depth.data),
                  depth.row_stride() * sizeof(float));
  return wrapped.clone();
}

cv::Mat float_rgb_to_bgr_mat(const sdk::FloatImage& rgb) {
  if (rgb.empty()) return {};
  cv::Mat wrapped(rgb.height(), rgb.width(), rgb.channels() == 1 ? CV_32FC1 : CV_32FC3,
                  const_cast<float*>(rgb.data()));
  if (rgb.channels() == 1) return wrapped.clone();
  cv::Mat out(rgb.height(), rgb.width(), CV_32FC3);
  const int from_to[] = {0, 2, 1, 1, 2, 0};
  cv::mixChannels(&wrapped, 1, &out, 1, from_to, 3);
  return out;
}

sdk::ColorImage from_bgr_mat(const cv::Mat& bgr_or_grey) {
  if (bgr_or_grey.empty()) return {};
  if (bgr_or_grey.depth() != CV_8U || (bgr_or_grey.channels() != 1 && bgr_or_grey.channels() != 3)) {
    throw std::invalid_argument("from_bgr_mat expects CV_8UC1 or CV_8UC3");
  }
  const int channels = bgr_or_grey.channels();
  sdk::ColorImage image(bgr_or_grey.cols, bgr_or_grey.rows, channels);
  for (int y = 0; y < bgr_or_grey.rows; ++y) {
    const std::uint8_t* src = bgr_or_grey.ptr<std::uint8_t>(y);
    std::uint8_t* dst = image.data() + static_cast<std::size_t>(y) * bgr_or_grey.cols * channels;
    if (channels == 1) {
      std::memcpy(dst, src, bgr_or_grey.cols);
    } else {
      for (int x = 0; x < bgr_or_grey.cols; ++x) {
        dst[3 * x + 0] = src[3 * x + 2];
        dst[3 * x + 1] = src[3 * x + 1];
        dst[3 * x + 2] = src[3 * x + 0];
      }
    }
  }
  return image;
}

sdk::DepthImage depth_from_mat(const cv::Mat& depth_f32) {
  if (depth_f32.empty()) return {};
  if (depth_f32.type() != CV_32FC1) throw std::invalid_argument("depth_from_mat expects CV_32FC1");
  sdk::DepthImage image(depth_f32.cols, depth_f32.rows, 1);
  for (int y = 0; y < depth_f32.rows; ++y) {
    std::memcpy(image.data() + static_cast<std::size_t>(y) * depth_f32.cols, depth_f32.ptr<float>(y),
                sizeof(float) * depth_f32.cols);
  }
  return image;
}

}  // namespace orbeez
