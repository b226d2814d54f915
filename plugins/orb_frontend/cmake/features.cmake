# Tests and benchmark of the ORB feature part (src/features), included by ../CMakeLists.txt.
if(NOT TARGET orb_features)
  return()
endif()

if(ORBEEZ_BUILD_TESTS)
  file(GLOB orb_features_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tests/features_*.cpp)
  if(orb_features_tests)
    add_executable(test_orb_features ${orb_features_tests} ${CMAKE_SOURCE_DIR}/tests/support/test_support.cpp)
    target_include_directories(test_orb_features PRIVATE ${CMAKE_SOURCE_DIR}/tests/support
      ${CMAKE_CURRENT_SOURCE_DIR}/src/features)
    target_compile_options(test_orb_features PRIVATE ${ORBEEZ_WARNINGS})
    # Real frames are read with OpenCV directly; calib3d gives the fundamental-matrix check.
    target_link_libraries(test_orb_features PRIVATE orb_features opencv::imgcodecs opencv::calib3d
      GTest::gtest GTest::gtest_main)
    target_compile_definitions(test_orb_features PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${ORB_DEFAULT_DATA_DIR}")
    gtest_discover_tests(test_orb_features PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
  endif()
endif()

if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench/bench_orb_features.cpp)
  add_executable(bench_orb_features bench/bench_orb_features.cpp)
  target_compile_options(bench_orb_features PRIVATE ${ORBEEZ_WARNINGS})
  target_compile_definitions(bench_orb_features PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${ORB_DEFAULT_DATA_DIR}")
  target_link_libraries(bench_orb_features PRIVATE orb_features opencv::imgcodecs)
  set_target_properties(bench_orb_features PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()

# The generator of src/features/orb_pattern_learned.inc (run by hand; see its header).
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench/learn_orb_pattern.cpp)
  add_executable(learn_orb_pattern bench/learn_orb_pattern.cpp)
  target_compile_options(learn_orb_pattern PRIVATE ${ORBEEZ_WARNINGS})
  target_compile_definitions(learn_orb_pattern PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${ORB_DEFAULT_DATA_DIR}")
  target_link_libraries(learn_orb_pattern PRIVATE orb_features opencv::imgcodecs)
  set_target_properties(learn_orb_pattern PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()
