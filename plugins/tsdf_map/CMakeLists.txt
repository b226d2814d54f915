# tsdf_map: OpenVDB TSDF / density map. The algorithm lives in a static library (tsdf_map_core,
# SDK + OpenVDB + Eigen only) so the plugin, the tests and the benchmark share one build of it.
find_package(OpenVDB REQUIRED)  # Debian's FindOpenVDB.cmake (top-level CMAKE_MODULE_PATH); pulls TBB, Boost

add_library(tsdf_map_core STATIC src/tsdf_volume.cpp)
target_include_directories(tsdf_map_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(tsdf_map_core PUBLIC orbeez::sdk OpenVDB::openvdb)
# OpenVDB's and TBB's headers do not build cleanly under -Wpedantic -Werror: mark them SYSTEM.
get_target_property(tsdf_vdb_includes OpenVDB::openvdb INTERFACE_INCLUDE_DIRECTORIES)
if(tsdf_vdb_includes)
  target_include_directories(tsdf_map_core SYSTEM PUBLIC ${tsdf_vdb_includes})
endif()
target_compile_options(tsdf_map_core PRIVATE ${ORBEEZ_WARNINGS})
# The plugin is a MODULE with hidden visibility; the core is linked into it.
set_target_properties(tsdf_map_core PROPERTIES POSITION_INDEPENDENT_CODE ON
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)

orbeez_add_plugin(tsdf_map KIND map SOURCES src/plugin.cpp LINK tsdf_map_core)
# OpenVDB's headers are included with default visibility (src/vdb.h). For the plugin to unload:
# no STB_GNU_UNIQUE template statics (dlclose would be a no-op), and a version script that keeps
# every symbol but the three exports local (libopenvdb would otherwise bind to ours and pin us).
target_compile_options(tsdf_map_core PRIVATE -fno-gnu-unique)
target_compile_options(tsdf_map PRIVATE -fno-gnu-unique)
target_link_options(tsdf_map PRIVATE -Wl,--version-script=${CMAKE_CURRENT_SOURCE_DIR}/src/exports.map)
set_property(TARGET tsdf_map APPEND PROPERTY LINK_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/exports.map)

if(ORBEEZ_BUILD_TESTS)
  find_package(GTest REQUIRED)
  include(GoogleTest)
  get_filename_component(TSDF_DEFAULT_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data" ABSOLUTE)
  # plugin.cpp is compiled in as well, so the tests drive the plugin's guarded entry points.
  add_executable(test_tsdf_map tests/tsdf_map_test.cpp src/plugin.cpp ${CMAKE_SOURCE_DIR}/tests/support/test_support.cpp)
  target_include_directories(test_tsdf_map PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_compile_options(test_tsdf_map PRIVATE ${ORBEEZ_WARNINGS})
  # The real-data test reads 7-Scenes with the host's dataset reader (tests may use the framework;
  # the plugin itself never does).
  target_link_libraries(test_tsdf_map PRIVATE tsdf_map_core orbeez::dataset GTest::gtest GTest::gtest_main)
  target_compile_definitions(test_tsdf_map PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${TSDF_DEFAULT_DATA_DIR}")
  gtest_discover_tests(test_tsdf_map PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
endif()

# Benchmark: a small CLI that prints a table (integration ms/frame, mesh, render, memory, accuracy).
add_executable(bench_tsdf_map bench/bench_tsdf_map.cpp)
target_compile_options(bench_tsdf_map PRIVATE ${ORBEEZ_WARNINGS})
target_link_libraries(bench_tsdf_map PRIVATE tsdf_map_core orbeez::dataset)
set_target_properties(bench_tsdf_map PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
