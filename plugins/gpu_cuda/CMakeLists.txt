# gpu_cuda: the CUDA ComputeBackend. The kernels (.cu) live in a static library behind a plain
# C++ interface (src/device.h, no CUDA types), so plugin.cpp is built by the host compiler with the
# project's warnings; the CUDA runtime is linked statically and loads libcuda lazily, so the
# plugin dlopens on machines without a driver and configure reports "no CUDA device".
find_package(CUDAToolkit REQUIRED)

add_library(gpu_cuda_core STATIC src/device.cu src/field.cu src/kernels.cu)
target_include_directories(gpu_cuda_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(gpu_cuda_core PUBLIC orbeez::sdk CUDA::cudart_static)
target_compile_features(gpu_cuda_core PUBLIC cxx_std_17)
set_target_properties(gpu_cuda_core PROPERTIES POSITION_INDEPENDENT_CODE ON CUDA_STANDARD 17
  CUDA_STANDARD_REQUIRED ON CUDA_VISIBILITY_PRESET hidden CUDA_SEPARABLE_COMPILATION OFF)
# Host-side warnings of the .cu files through nvcc (ORBEEZ_WARNINGS are host-compiler flags;
# -Wpedantic is left out: nvcc's generated host stubs are not pedantic-clean).
# The SDK headers pull in Eigen; the .cu files use none of it, so Eigen's CUDA annotations are off
# (they raise nvcc diagnostics that -Werror would turn into errors).
target_compile_definitions(gpu_cuda_core PRIVATE $<$<COMPILE_LANGUAGE:CUDA>:EIGEN_NO_CUDA>)
target_compile_options(gpu_cuda_core PRIVATE
  $<$<COMPILE_LANGUAGE:CUDA>:-Xcompiler=-Wall,-Wextra,-Wno-unused-parameter,-fno-gnu-unique>
  $<$<COMPILE_LANGUAGE:CUDA>:--Werror=all-warnings>)
# Rays, marching, Adam and the grid: no contracted multiply-adds, so they round as gpu_cpu does.
set_source_files_properties(src/kernels.cu PROPERTIES COMPILE_OPTIONS "--fmad=false")

orbeez_add_plugin(gpu_cuda KIND compute SOURCES src/plugin.cpp LINK gpu_cuda_core)
target_compile_options(gpu_cuda PRIVATE -fno-gnu-unique)
# The descriptor says which CUDA runtime the plugin carries (CUDART_VERSION's encoding, major x
# 1000 + minor x 10), so the host can refuse it, by name, on a driver of an older CUDA major.
math(EXPR orbeez_cudart_version "${CUDAToolkit_VERSION_MAJOR} * 1000 + ${CUDAToolkit_VERSION_MINOR} * 10")
target_compile_definitions(gpu_cuda PRIVATE ORBEEZ_PLUGIN_CUDA_RUNTIME_VERSION=${orbeez_cudart_version})

if(ORBEEZ_BUILD_TESTS)
  find_package(GTest REQUIRED)
  include(GoogleTest)
  # Parity and device tests load gpu_cuda and gpu_cpu through the registry (the plugins as
  # shipped); they skip with a message where no CUDA device is present. Labelled gpu.
  add_executable(test_gpu_cuda tests/gpu_cuda_test.cpp ${CMAKE_SOURCE_DIR}/tests/support/test_support.cpp)
  target_compile_options(test_gpu_cuda PRIVATE ${ORBEEZ_WARNINGS})
  target_include_directories(test_gpu_cuda PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_link_libraries(test_gpu_cuda PRIVATE orbeez::host GTest::gtest GTest::gtest_main)
  target_compile_definitions(test_gpu_cuda PRIVATE ORBEEZ_BUILD_PLUGIN_DIR="${ORBEEZ_BUILD_PLUGIN_DIR}"
    ORBEEZ_DEFAULT_DATA_DIR="${CMAKE_SOURCE_DIR}/../shared/data" ORBEEZ_CLI="${CMAKE_BINARY_DIR}/bin/orbeez")
  # The fallback test runs `orbeez run` with the example plugins.
  add_dependencies(test_gpu_cuda gpu_cuda gpu_cpu orbeez replay_frontend points_map)
  gtest_discover_tests(test_gpu_cuda PROPERTIES LABELS gpu DISCOVERY_TIMEOUT 60)

  # The fused MLP's fp32 kernels (header-only, src/fused_mlp.cuh) compiled by the host compiler
  # under an emulation of the CUDA subset they use and checked against gpu_cpu: runs everywhere
  # (no GPU, no CUDA runtime), so it is not labelled gpu. #pragma unroll is unknown to the host.
  add_executable(test_gpu_cuda_emulation tests/fused_mlp_emulation_test.cpp)
  target_compile_options(test_gpu_cuda_emulation PRIVATE ${ORBEEZ_WARNINGS} -Wno-unknown-pragmas)
  target_include_directories(test_gpu_cuda_emulation PRIVATE ${CMAKE_SOURCE_DIR}/tests/support
                             ${CMAKE_CURRENT_SOURCE_DIR}/src)
  # gpu_cuda_core for make_field_shape / field_floats_per_sample (host functions of field.cu).
  target_link_libraries(test_gpu_cuda_emulation PRIVATE gpu_cuda_core orbeez::host GTest::gtest GTest::gtest_main
                        Threads::Threads)
  target_compile_definitions(test_gpu_cuda_emulation PRIVATE ORBEEZ_BUILD_PLUGIN_DIR="${ORBEEZ_BUILD_PLUGIN_DIR}")
  add_dependencies(test_gpu_cuda_emulation gpu_cpu)
  gtest_discover_tests(test_gpu_cuda_emulation PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
endif()

# Benchmark: field and training-step throughput on gpu_cuda beside gpu_cpu (one binary, both
# plugins through the registry); skips the CUDA rows without a device.
add_executable(bench_gpu_cuda bench/bench_gpu_cuda.cpp)
target_compile_options(bench_gpu_cuda PRIVATE ${ORBEEZ_WARNINGS})
target_link_libraries(bench_gpu_cuda PRIVATE orbeez::host)
target_compile_definitions(bench_gpu_cuda PRIVATE ORBEEZ_BUILD_PLUGIN_DIR="${ORBEEZ_BUILD_PLUGIN_DIR}")
add_dependencies(bench_gpu_cuda gpu_cuda gpu_cpu)
set_target_properties(bench_gpu_cuda PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
