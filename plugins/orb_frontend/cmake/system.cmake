# The system part (src/system: map, tracking, local mapping, matching by projection), the
# orb_frontend plugin on top of it, its tests and its benchmark. Included by ../CMakeLists.txt.
file(GLOB orb_system_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/system/*.cpp)
if(NOT orb_system_sources)
  return()
endif()

add_library(orb_system STATIC ${orb_system_sources})
target_include_directories(orb_system PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src/system
  ${CMAKE_CURRENT_SOURCE_DIR}/src/features ${CMAKE_CURRENT_SOURCE_DIR}/src/geometry)
target_compile_options(orb_system PRIVATE ${ORBEEZ_WARNINGS} -fno-gnu-unique)
set_target_properties(orb_system PROPERTIES POSITION_INDEPENDENT_CODE ON
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
target_link_libraries(orb_system PUBLIC orbeez::sdk opencv::core opencv::imgproc)

target_link_libraries(orb_system PUBLIC orb_features orb_geometry)
target_link_libraries(orb_system PUBLIC orb_loop)  # place index (relocalization) and loop closing

orbeez_add_plugin(orb_frontend KIND frontend SOURCES src/plugin.cpp LINK orb_system)
# Unloadable (conformance: clean unload): no STB_GNU_UNIQUE statics, and only the three
# ORBEEZ_PLUGIN exports global, so Ceres/OpenCV/OpenGV never bind to symbols of ours.
target_compile_options(orb_frontend PRIVATE -fno-gnu-unique)
target_link_options(orb_frontend PRIVATE -Wl,--version-script=${CMAKE_CURRENT_SOURCE_DIR}/src/exports.map)
set_property(TARGET orb_frontend APPEND PROPERTY LINK_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/exports.map)

if(ORBEEZ_BUILD_TESTS)
  file(GLOB orb_system_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tests/system_*.cpp)
  if(orb_system_tests)
    # plugin.cpp is compiled in, so tests drive the plugin's guarded entry points as the host does;
    # the framework's dataset readers, synthetic generator and evaluation give the ground truth.
    add_executable(test_orb_system ${orb_system_tests} src/plugin.cpp ${CMAKE_SOURCE_DIR}/tests/support/test_support.cpp)
    # framework/src: the synthetic renderer itself, for a revisit along poses of the test's choosing.
    target_include_directories(test_orb_system PRIVATE ${CMAKE_SOURCE_DIR}/tests/support ${CMAKE_SOURCE_DIR}/framework/src)
    target_compile_options(test_orb_system PRIVATE ${ORBEEZ_WARNINGS})
    target_link_libraries(test_orb_system PRIVATE orb_system orbeez::dataset orbeez::evaluation
      GTest::gtest GTest::gtest_main)
    target_compile_definitions(test_orb_system PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${ORB_DEFAULT_DATA_DIR}")
    gtest_discover_tests(test_orb_system PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
  endif()
endif()

if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench/bench_orb_tracking.cpp)
  add_executable(bench_orb_tracking bench/bench_orb_tracking.cpp)
  target_compile_options(bench_orb_tracking PRIVATE ${ORBEEZ_WARNINGS})
  target_compile_definitions(bench_orb_tracking PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${ORB_DEFAULT_DATA_DIR}")
  target_link_libraries(bench_orb_tracking PRIVATE orb_system orbeez::dataset)
  set_target_properties(bench_orb_tracking PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()
