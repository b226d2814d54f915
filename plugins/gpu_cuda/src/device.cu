// Device selection, memory and streams: thin wrappers of the CUDA runtime API. Only the runtime
// is used (never the driver API), so nothing touches libcuda until configure asks for the device
// count; the plugin loads on machines without a driver.
#include <cuda_runtime.h>

#include "device.h"

namespace orbeez::gpu_cuda {
namespace {
std::string error_text(cudaError_t e, const char* what) {
  if (e == cudaSuccess) return {};
  // The runtime also keeps a failed call's error as the thread's last error, which the next
  // kernel launch check (cudaGetLastError) would report as its own: consume it here, where it is
  // reported. A sticky error (a lost context) stays whatever is done.
  (void)cudaGetLastError();
  return std::string(what) + ": " + cudaGetErrorName(e) + " (" + cudaGetErrorString(e) + ")";
}
cudaStream_t as_stream(Stream s) { return static_cast<cudaStream_t>(s); }
}  // namespace

std::string device_count(int& count) {
  count = 0;
  const cudaError_t e = cudaGetDeviceCount(&count);
  if (e != cudaSuccess) {
    (void)cudaGetLastError();  // clear the sticky-free error so later probes start clean
    count = 0;
    return error_text(e, "cudaGetDeviceCount");
  }
  return {};
}

std::string use_device(int ordinal, DeviceProperties& properties) {
  std::string error = error_text(cudaSetDevice(ordinal), "cudaSetDevice");
  if (!error.empty()) return error;
  cudaDeviceProp prop{};
  error = error_text(cudaGetDeviceProperties(&prop, ordinal), "cudaGetDeviceProperties");
  if (!error.empty()) return error;
  properties.name = prop.name;
  properties.memory_bytes = prop.totalGlobalMem;
  properties.multiprocessors = prop.multiProcessorCount;
  properties.major = prop.major;
  properties.minor = prop.minor;
  return {};
}

std::string set_device(int ordinal) { return error_text(cudaSetDevice(ordinal), "cudaSetDevice"); }

std::string device_alloc(std::size_t bytes, void** pointer) {
  *pointer = nullptr;
  return error_text(cudaMalloc(pointer, (bytes + 15) / 16 * 16), "cudaMalloc");
}

void device_free(void* pointer) {
  if (pointer) (void)cudaFree(pointer);
}

std::string stream_create(Stream* stream) {
  cudaStream_t s = nullptr;
  const std::string error = error_text(cudaStreamCreateWithFlags(&s, cudaStreamNonBlocking), "cudaStreamCreate");
  *stream = s;
  return error;
}

void stream_destroy(Stream stream) {
  if (stream) (void)cudaStreamDestroy(as_stream(stream));
}

std::string stream_sync(Stream stream) {
  return error_text(cudaStreamSynchronize(as_stream(stream)), "cudaStreamSynchronize");
}

std::string copy_to_device(void* dst, const void* src, std::size_t bytes, Stream stream) {
  // From pageable memory the runtime stages the source before returning, so the caller's
  // buffer is free again when this returns (the SDK's "never keeps host pointers").
  return error_text(cudaMemcpyAsync(dst, src, bytes, cudaMemcpyHostToDevice, as_stream(stream)),
                    "cudaMemcpyAsync (upload)");
}

std::string copy_to_host(void* dst, const void* src, std::size_t bytes, Stream stream) {
  std::string error =
      error_text(cudaMemcpyAsync(dst, src, bytes, cudaMemcpyDeviceToHost, as_stream(stream)), "cudaMemcpyAsync (download)");
  if (!error.empty()) return error;
  return stream_sync(stream);
}

std::string fill_zero(void* dst, std::size_t bytes, Stream stream) {
  return error_text(cudaMemsetAsync(dst, 0, bytes, as_stream(stream)), "cudaMemsetAsync");
}

}  // namespace orbeez::gpu_cuda
