# Example plugins: the templates a third party copies. They include only the SDK and build with
# the SDK's orbeez_add_plugin helper, both inside the Orbeez tree and standalone against an
# installed SDK:
#   cmake -S examples -B build-examples -DCMAKE_PREFIX_PATH=<orbeez install prefix>
cmake_minimum_required(VERSION 3.22)
if(NOT TARGET orbeez::sdk)
  project(orbeez_examples LANGUAGES CXX)
  set(CMAKE_CXX_STANDARD 17)
  find_package(orbeez_sdk 1 REQUIRED)
endif()

orbeez_add_plugin(replay_frontend KIND frontend SOURCES replay_frontend/replay_frontend.cpp)
orbeez_add_plugin(points_map KIND map SOURCES points_map/points_map.cpp)
