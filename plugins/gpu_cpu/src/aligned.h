// 64-byte aligned, uninitialised storage (a cache line, one zmm): the backend's buffers, the
// field's workspaces and the kernels' scratch.
#pragma once

#include <cstddef>
#include <cstdlib>
#include <memory>
#include <new>

#include <sys/mman.h>

namespace orbeez::gpu_cpu {

class AlignedBytes {
 public:
  static constexpr std::size_t kHugePage = std::size_t{2} << 20;
  static constexpr std::size_t kHugeFrom = std::size_t{8} << 20;

  AlignedBytes() = default;
  explicit AlignedBytes(std::size_t bytes) { resize(bytes); }
  // Contents are lost; throws std::bad_alloc when the system refuses.
  void resize(std::size_t bytes) {
    if (bytes == size_) return;
    data_.reset();
    size_ = 0;
    if (bytes == 0) return;
    // Large buffers (hash tables, their gradients and Adam moments: megabytes hit at random) go
    // on 2 MiB pages where the kernel offers transparent huge pages: with 4 KiB pages nearly
    // every gather of a fine level misses the TLB as well as the caches. Only from 8 MiB on: a
    // partly used last huge page is resident whole, so the memory beyond what memory_usage
    // reports (the requested bytes) stays under 2 MiB per buffer, a quarter at most.
    if (bytes > std::size_t{1} << 62) throw std::bad_alloc();  // no wrap in the rounding below
    const bool huge = bytes >= kHugeFrom;
    const std::size_t rounded = (bytes + 63) / 64 * 64;
    void* p = nullptr;
    if (posix_memalign(&p, huge ? kHugePage : 64, rounded) != 0 || !p) throw std::bad_alloc();
#ifdef MADV_HUGEPAGE
    if (huge) madvise(p, rounded, MADV_HUGEPAGE);  // advice only: no huge pages is not an error
#endif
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
