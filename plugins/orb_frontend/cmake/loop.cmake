# Loop closing and place recognition (src/loop: incremental vocabulary + inverted index, loop
# detector, Sim3/SE3 verification, pose graph), its tests and benchmark. Included by
# ../CMakeLists.txt before system.cmake: orb_system links orb_loop.
orb_static_lib(orb_loop loop)
if(NOT TARGET orb_loop)
  return()
endif()
target_link_libraries(orb_loop PUBLIC orbeez::sdk orb_features orb_geometry Ceres::ceres)

if(ORBEEZ_BUILD_TESTS)
  # Unit tests of the parts on synthetic descriptors and geometry with exact ground truth.
  file(GLOB orb_loop_unit_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tests/test_orb_loop_*.cpp)
  list(REMOVE_ITEM orb_loop_unit_tests ${CMAKE_CURRENT_SOURCE_DIR}/tests/test_orb_loop_system.cpp
    ${CMAKE_CURRENT_SOURCE_DIR}/tests/test_orb_loop_closing.cpp)
  add_executable(test_orb_loop ${orb_loop_unit_tests})
  target_compile_options(test_orb_loop PRIVATE ${ORBEEZ_WARNINGS})
  target_link_libraries(test_orb_loop PRIVATE orb_loop GTest::gtest GTest::gtest_main)
  gtest_discover_tests(test_orb_loop PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)

  # LoopCloser (orb_system) on a hand-built map with exact ground truth: correction, fusion,
  # the anchor after a monocular reset, failed and cancelled solves.
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/tests/test_orb_loop_closing.cpp)
    add_executable(test_orb_loop_closing tests/test_orb_loop_closing.cpp)
    target_compile_options(test_orb_loop_closing PRIVATE ${ORBEEZ_WARNINGS})
    target_link_libraries(test_orb_loop_closing PRIVATE orb_system GTest::gtest GTest::gtest_main)
    gtest_discover_tests(test_orb_loop_closing PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
  endif()

  # The front end with loop closing on the framework's synthetic orbit / sweep (through the
  # plugin's entry points, as the host drives it) and relocalization through the index.
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/tests/test_orb_loop_system.cpp)
    add_executable(test_orb_loop_system tests/test_orb_loop_system.cpp src/plugin.cpp
      ${CMAKE_SOURCE_DIR}/tests/support/test_support.cpp)
    target_include_directories(test_orb_loop_system PRIVATE ${CMAKE_SOURCE_DIR}/tests/support
      ${CMAKE_CURRENT_SOURCE_DIR}/tests)
    target_compile_options(test_orb_loop_system PRIVATE ${ORBEEZ_WARNINGS})
    target_link_libraries(test_orb_loop_system PRIVATE orb_system orbeez::dataset orbeez::evaluation
      GTest::gtest GTest::gtest_main)
    target_compile_definitions(test_orb_loop_system PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${ORB_DEFAULT_DATA_DIR}")
    # One ctest entry, one process: the tests share the synthetic renderings (function statics),
    # which cost more than the front-end runs.
    add_test(NAME test_orb_loop_system COMMAND test_orb_loop_system)
    set_tests_properties(test_orb_loop_system PROPERTIES LABELS plugin)
  endif()
endif()

# Query ms per keyframe and index memory after 500 keyframes (real 7-Scenes frames when present).
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench/bench_orb_loop.cpp)
  add_executable(bench_orb_loop bench/bench_orb_loop.cpp)
  target_compile_options(bench_orb_loop PRIVATE ${ORBEEZ_WARNINGS})
  target_compile_definitions(bench_orb_loop PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${ORB_DEFAULT_DATA_DIR}")
  target_link_libraries(bench_orb_loop PRIVATE orb_loop opencv::imgcodecs)
  set_target_properties(bench_orb_loop PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()
