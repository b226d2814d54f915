# Tests and benchmark of the geometry part (orb_geometry): synthetic scenes with exact ground truth.
if(TARGET orb_geometry AND ORBEEZ_BUILD_TESTS)
  file(GLOB orb_geometry_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tests/geometry_*.cpp)
  add_executable(test_orb_geometry ${orb_geometry_tests})
  target_compile_options(test_orb_geometry PRIVATE ${ORBEEZ_WARNINGS})
  target_include_directories(test_orb_geometry PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/tests)
  target_link_libraries(test_orb_geometry PRIVATE orb_geometry GTest::gtest GTest::gtest_main)
  gtest_discover_tests(test_orb_geometry PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
endif()

# Micro-benchmark: median ms of optimize_pose (300 / 1000 points), two-view init, PnP, 10-keyframe BA.
if(TARGET orb_geometry)
  add_executable(bench_orb_geometry ${CMAKE_CURRENT_SOURCE_DIR}/bench/bench_orb_geometry.cpp)
  target_compile_options(bench_orb_geometry PRIVATE ${ORBEEZ_WARNINGS})
  target_link_libraries(bench_orb_geometry PRIVATE orb_geometry)
  set_target_properties(bench_orb_geometry PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()
