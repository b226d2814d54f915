// Images crossing the SDK boundary. Row-major, interleaved channels, no padding between rows
// unless `stride` says so (stride counts elements, not bytes).
//
//  - colour: uint8, 3 channels RGB (not BGR) or 1 channel grey; sRGB-encoded 0..255.
//  - depth:  float, 1 channel, metres along the optical axis (z, not ray length); 0 = invalid.
//  - rendered colour: float, 3 channels RGB in [0, 1] (linear in the network's output).
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

// Non-owning view. The owner keeps the pixels alive for as long as the view is used
// (for Frame: for the duration of the call that receives it). A view with data == nullptr is
// empty whatever its sizes say (e.g. the depth of a monocular frame).
template <typename T>
struct ImageView {
  const T* data = nullptr;
  int width = 0;
  int height = 0;
  int channels = 0;
  std::size_t stride = 0;  // elements per row; 0 means width * channels

  bool empty() const { return data == nullptr || width <= 0 || height <= 0; }
  std::size_t row_stride() const { return stride ? stride : static_cast<std::size_t>(width) * channels; }
  const T* row(int y) const { return data + static_cast<std::size_t>(y) * row_stride(); }
  const T& at(int x, int y, int c = 0) const { return row(y)[static_cast<std::size_t>(x) * channels + c]; }
};

// Owning image (value type, cheap to move; copying copies the pixels). Used inside Keyframe and
// RenderResult. Always tightly packed (its view() has stride 0). No internal locking: a published
// Keyframe's images are read-only and may be read from several threads at once.
template <typename T>
class Image {
 public:
  Image() = default;
  Image(int width, int height, int channels, T fill = T())
      : width_(width), height_(height), channels_(channels),
        pixels_(static_cast<std::size_t>(width) * height * channels, fill) {}
  // Deep copy of a view.
  static Image from_view(const ImageView<T>& view) {
    if (view.empty()) return Image();  // a null view has no rows to read
    Image image(view.width, view.height, view.channels);
    const std::size_t row_elems = static_cast<std::size_t>(view.width) * view.channels;
    for (int y = 0; y < view.height; ++y) {
      const T* src = view.row(y);
      std::copy(src, src + row_elems, image.pixels_.begin() + y * row_elems);
    }
    return image;
  }

  bool empty() const { return pixels_.empty(); }
  int width() const { return width_; }
  int height() const { return height_; }
  int channels() const { return channels_; }
  T* data() { return pixels_.data(); }
  const T* data() const { return pixels_.data(); }
  std::size_t size() const { return pixels_.size(); }
  T& at(int x, int y, int c = 0) { return pixels_[(static_cast<std::size_t>(y) * width_ + x) * channels_ + c]; }
  const T& at(int x, int y, int c = 0) const {
    return pixels_[(static_cast<std::size_t>(y) * width_ + x) * channels_ + c];
  }
  ImageView<T> view() const { return ImageView<T>{pixels_.data(), width_, height_, channels_, 0}; }

 private:
  int width_ = 0;
  int height_ = 0;
  int channels_ = 0;
  std::vector<T> pixels_;
};

using ColorImage = Image<std::uint8_t>;   // RGB or grey, 8 bit
using DepthImage = Image<float>;          // metres, 0 = invalid
using FloatImage = Image<float>;          // rendered colour / opacity
using ColorView = ImageView<std::uint8_t>;
using DepthView = ImageView<float>;

ORBEEZ_SDK_NAMESPACE_END
