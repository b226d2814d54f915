cmake_minimum_required(VERSION 3.22)
project(orbeez VERSION 0.1.0 DESCRIPTION "Real-time visual SLAM with dense neural maps" LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(ORBEEZ_WERROR "Treat warnings as errors" OFF)
option(ORBEEZ_BUILD_TESTS "Build the test suite" ON)
option(ORBEEZ_SANITIZE "Build with address and undefined-behaviour sanitizers" OFF)

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
  set(CMAKE_CUDA_COMPILER_LAUNCHER "${CCACHE_PROGRAM}")
endif()

include(GNUInstallDirs)
list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")
# Debian's libopenvdb-dev ships FindOpenVDB.cmake in its own folder instead of a config file.
list(APPEND CMAKE_MODULE_PATH "/usr/lib/${CMAKE_LIBRARY_ARCHITECTURE}/cmake/OpenVDB")

set(ORBEEZ_WARNINGS -Wall -Wextra -Wpedantic -Wno-unused-parameter)
if(ORBEEZ_WERROR)
  list(APPEND ORBEEZ_WARNINGS -Werror)
endif()
if(ORBEEZ_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenCVModules REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d)
find_package(Boost 1.74 REQUIRED COMPONENTS filesystem)
find_package(spdlog REQUIRED)
find_package(yaml-cpp REQUIRED)
find_package(CLI11 REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(Threads REQUIRED)

# CUDA is optional: the gpu_cuda backend is built only where nvcc is found (the CUDA 13 toolkit
# at /usr/local/cuda on our machines); everything else builds without it.
option(ORBEEZ_ENABLE_CUDA "Build the CUDA compute backend when nvcc is available" ON)
set(ORBEEZ_HAVE_CUDA OFF)
if(ORBEEZ_ENABLE_CUDA)
  if(NOT CMAKE_CUDA_COMPILER AND EXISTS /usr/local/cuda/bin/nvcc)
    set(CMAKE_CUDA_COMPILER /usr/local/cuda/bin/nvcc)
  endif()
  include(CheckLanguage)
  check_language(CUDA)
  if(CMAKE_CUDA_COMPILER)
    if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES)
      set(CMAKE_CUDA_ARCHITECTURES 80 86 89 90)
    endif()
    enable_language(CUDA)
    set(ORBEEZ_HAVE_CUDA ON)
    message(STATUS "orbeez: CUDA ${CMAKE_CUDA_COMPILER_VERSION} found, archs ${CMAKE_CUDA_ARCHITECTURES}")
  else()
    message(STATUS "orbeez: nvcc not found, the gpu_cuda plugin is skipped")
  endif()
endif()

# Where the project's own plugins land in the build tree; the host searches it first.
set(ORBEEZ_BUILD_PLUGIN_DIR "${CMAKE_BINARY_DIR}/plugins")
# Plugins are private to Orbeez, so they live in lib/orbeez/plugins under every prefix, not in
# CMAKE_INSTALL_LIBDIR (lib/x86_64-linux-gnu for a Debian /usr install): the host finds them
# relative to its executable, and orbeez_add_plugin installs there by default.
set(ORBEEZ_INSTALL_PLUGIN_DIR "lib/orbeez/plugins")

# Before any subdirectory: plugins register their own tests (e.g. plugins/tsdf_map).
if(ORBEEZ_BUILD_TESTS)
  enable_testing()
endif()

add_subdirectory(sdk)
add_subdirectory(framework)
add_subdirectory(plugins)
add_subdirectory(examples)

if(ORBEEZ_BUILD_TESTS)
  add_subdirectory(tests)
endif()
