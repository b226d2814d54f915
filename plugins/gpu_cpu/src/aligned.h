// 64-byte aligned, uninitialised storage (a cache line, one zmm): the backend's buffers, the
// field's workspaces and the kernels' scratch.
#pragma once

#include <cstddef>
#include <cstdlib>
#include <memory>
#include <new>

namespace orbeez::gpu_cpu {

class AlignedBytes {
 public:
  AlignedBytes() = default;
  explicit AlignedBytes(std::size_t bytes) { resize(bytes); }
  // Contents are lost; throws std::bad_alloc when the system refuses.
  void resize(std::size_t bytes) {
    if (bytes == size_) return;
    data_.reset();
    size_ = 0;
    if (bytes == 0) return;
    const std::size_t rounded = (bytes + 63) / 64 * 64;
    void* p = std::aligned_alloc(64, rounded);
    if (!p) throw std::bad_alloc();
    data_.reset(static_cast<unsigned char*>(p));
    size_ = bytes;
  }
  // Grows (never shrinks) scratch to at least `bytes`.
  void reserve(std::size_t bytes) {
    if (bytes > size_) resize(bytes);
  }
  std::size_t size() const { return size_; }
  unsigned char* data() { return data_.get(); }
  const unsigned char* data() const { return data_.get(); }
  template <typename T>
  T* as() {
    return reinterpret_cast<T*>(data_.get());
  }
  template <typename T>
  const T* as() const {
    return reinterpret_cast<const T*>(data_.get());
  }

 private:
  struct Free {
    void operator()(unsigned char* p) const { std::free(p); }
  };
  std::unique_ptr<unsigned char[], Free> data_;
  std::size_t size_ = 0;
};

}  // namespace orbeez::gpu_cpu
