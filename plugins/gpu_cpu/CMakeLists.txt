# gpu_cpu: the CPU ComputeBackend. The kernels live in a static library (gpu_cpu_core, SDK only)
# so the plugin, the tests and the benchmark share one build of them.
add_library(gpu_cpu_core STATIC src/thread_pool.cpp src/simd_kernels.cpp src/field.cpp src/rays.cpp
  src/rendering.cpp src/occupancy.cpp src/render.cpp src/training_helpers.cpp)
target_include_directories(gpu_cpu_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(gpu_cpu_core PUBLIC orbeez::sdk Threads::Threads)
target_compile_options(gpu_cpu_core PRIVATE ${ORBEEZ_WARNINGS})
# The MLP and encoding loops are contracted into FMAs in every target_clones variant.
set_source_files_properties(src/simd_kernels.cpp src/field.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=fast")
# Adam's vectorised clones (rendering.cpp) must round as the baseline does: no FMA contraction,
# and sqrt without errno so it vectorises (its argument is never negative).
set_source_files_properties(src/rendering.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=off;-fno-math-errno")
set_target_properties(gpu_cpu_core PROPERTIES POSITION_INDEPENDENT_CODE ON
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)

orbeez_add_plugin(gpu_cpu KIND compute SOURCES src/plugin.cpp LINK gpu_cpu_core)
# Unloadable: no STB_GNU_UNIQUE statics (dlclose would be a no-op).
target_compile_options(gpu_cpu_core PRIVATE -fno-gnu-unique)
target_compile_options(gpu_cpu PRIVATE -fno-gnu-unique)

if(ORBEEZ_BUILD_TESTS)
  find_package(GTest REQUIRED)
  include(GoogleTest)
  # plugin.cpp is compiled in as well, so the tests drive the plugin's guarded entry points.
  add_executable(test_gpu_cpu tests/gpu_cpu_test.cpp src/plugin.cpp)
  target_compile_options(test_gpu_cpu PRIVATE ${ORBEEZ_WARNINGS})
  target_include_directories(test_gpu_cpu PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_link_libraries(test_gpu_cpu PRIVATE gpu_cpu_core Eigen3::Eigen GTest::gtest GTest::gtest_main)
  gtest_discover_tests(test_gpu_cpu PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
endif()

# Benchmark: a table of field and training-step throughput against the FMA peak.
add_executable(bench_gpu_cpu bench/bench_gpu_cpu.cpp)
target_compile_options(bench_gpu_cpu PRIVATE ${ORBEEZ_WARNINGS})
target_link_libraries(bench_gpu_cpu PRIVATE gpu_cpu_core)
set_target_properties(bench_gpu_cpu PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
