# Tests and benchmark of the geometry part (orb_geometry): synthetic scenes with exact ground truth.
if(TARGET orb_geometry AND ORBEEZ_BUILD_TESTS)
  file(GLOB orb_geometry_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tests/geometry_*.cpp)
  # The Schur kernels once more per instruction set (schur::v1 / v3 / v4), so the kernel tests
  # run every clone's code whatever this CPU picks (those it cannot run are skipped).
  set(orb_schur_variants)
  foreach(level 1 3 4)
    add_library(orb_schur_v${level} OBJECT ${CMAKE_CURRENT_SOURCE_DIR}/src/geometry/schur_kernels.cpp)
    target_compile_definitions(orb_schur_v${level} PRIVATE ORBEEZ_SCHUR_VARIANT_LEVEL=${level})
    target_compile_options(orb_schur_v${level} PRIVATE ${ORBEEZ_WARNINGS} -ffp-contract=fast)
    target_include_directories(orb_schur_v${level} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src/geometry)
    list(APPEND orb_schur_variants $<TARGET_OBJECTS:orb_schur_v${level}>)
  endforeach()
  add_executable(test_orb_geometry ${orb_geometry_tests} ${orb_schur_variants})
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

# Relative pose on real image pairs with ground truth (../shared/data/scannet_pairs): ORB matches
# into initialize_two_view, scored as SuperGlue scores pose (tests/two_view_pairs.h); the test
# checks it, the bench prints it beside OpenCV's five-point RANSAC on the same matches.
if(TARGET orb_geometry AND TARGET orb_features)
  set(orb_two_view_includes ${CMAKE_CURRENT_SOURCE_DIR}/tests ${CMAKE_CURRENT_SOURCE_DIR}/src/features
    ${CMAKE_CURRENT_SOURCE_DIR}/src/geometry)
  if(ORBEEZ_BUILD_TESTS)
    add_executable(test_orb_two_view_pairs ${CMAKE_CURRENT_SOURCE_DIR}/tests/two_view_pairs_test.cpp
      ${CMAKE_SOURCE_DIR}/tests/support/test_support.cpp)
    target_include_directories(test_orb_two_view_pairs PRIVATE ${orb_two_view_includes} ${CMAKE_SOURCE_DIR}/tests/support)
    target_compile_options(test_orb_two_view_pairs PRIVATE ${ORBEEZ_WARNINGS})
    target_link_libraries(test_orb_two_view_pairs PRIVATE orb_geometry orb_features opencv::imgcodecs opencv::calib3d
      GTest::gtest GTest::gtest_main)
    target_compile_definitions(test_orb_two_view_pairs PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${ORB_DEFAULT_DATA_DIR}")
    gtest_discover_tests(test_orb_two_view_pairs PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
  endif()
  add_executable(bench_orb_two_view ${CMAKE_CURRENT_SOURCE_DIR}/bench/bench_orb_two_view.cpp)
  target_include_directories(bench_orb_two_view PRIVATE ${orb_two_view_includes})
  target_compile_options(bench_orb_two_view PRIVATE ${ORBEEZ_WARNINGS})
  target_compile_definitions(bench_orb_two_view PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${ORB_DEFAULT_DATA_DIR}")
  target_link_libraries(bench_orb_two_view PRIVATE orb_geometry orb_features opencv::imgcodecs opencv::calib3d)
  set_target_properties(bench_orb_two_view PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()
