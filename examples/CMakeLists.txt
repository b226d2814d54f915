# Example plugins: the templates a third party copies. They include the SDK (and replay_frontend
# OpenCV's core, imgproc and features2d) and build with the SDK's orbeez_add_plugin helper, both
# inside the Orbeez tree and standalone against an installed SDK:
#   cmake -S examples -B build-examples -DCMAKE_PREFIX_PATH=<orbeez install prefix>
cmake_minimum_required(VERSION 3.22)
if(NOT TARGET orbeez::sdk)
  project(orbeez_examples LANGUAGES CXX)
  set(CMAKE_CXX_STANDARD 17)
  find_package(orbeez_sdk 1 REQUIRED)
endif()

# replay_frontend's triangulated sparse points use OpenCV's ORB detector. Inside the Orbeez tree
# the top-level project has found OpenCV already; standalone, the module libraries are looked up
# directly, because Debian's per-module packages (libopencv-features2d-dev, ...) ship no
# OpenCVConfig.cmake.
if(NOT TARGET opencv::features2d)
  find_path(EXAMPLES_OPENCV_INCLUDE_DIR opencv2/features2d.hpp PATH_SUFFIXES opencv4 REQUIRED)
  foreach(module core imgproc features2d)
    if(NOT TARGET opencv::${module})
      find_library(EXAMPLES_OPENCV_${module}_LIBRARY NAMES opencv_${module} REQUIRED)
      add_library(opencv::${module} UNKNOWN IMPORTED)
      set_target_properties(opencv::${module} PROPERTIES IMPORTED_LOCATION "${EXAMPLES_OPENCV_${module}_LIBRARY}"
                            INTERFACE_INCLUDE_DIRECTORIES "${EXAMPLES_OPENCV_INCLUDE_DIR}")
    endif()
  endforeach()
endif()
orbeez_add_plugin(replay_frontend KIND frontend
  SOURCES replay_frontend/replay_frontend.cpp replay_frontend/point_triangulator.cpp
  LINK opencv::core opencv::imgproc opencv::features2d)
orbeez_add_plugin(points_map KIND map SOURCES points_map/points_map.cpp)
