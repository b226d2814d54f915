# One gtest executable per folder: tests/<area>/*_test.cpp -> test_<area>, registered with CTest
# per test case (gtest_discover_tests) and labelled. Add a file to a folder and it is built.
find_package(GTest REQUIRED)
include(GoogleTest)

# Where tests find the read-only real datasets (they skip with a message when it is absent).
get_filename_component(ORBEEZ_DEFAULT_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data" ABSOLUTE)

function(orbeez_test_area area label)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${area}/*_test.cpp)
  if(NOT sources)
    return()
  endif()
  add_executable(test_${area} ${sources} ${CMAKE_CURRENT_SOURCE_DIR}/support/test_support.cpp)
  target_include_directories(test_${area} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support)
  target_compile_options(test_${area} PRIVATE ${ORBEEZ_WARNINGS})
  target_link_libraries(test_${area} PRIVATE GTest::gtest GTest::gtest_main ${ARGN})
  target_compile_definitions(test_${area} PRIVATE
    ORBEEZ_DEFAULT_DATA_DIR="${ORBEEZ_DEFAULT_DATA_DIR}"
    ORBEEZ_TEST_BINARY_DIR="${CMAKE_BINARY_DIR}"
    ORBEEZ_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
    ORBEEZ_BUILD_PLUGIN_DIR="${ORBEEZ_BUILD_PLUGIN_DIR}"
    ORBEEZ_TEST_PLUGIN_DIR="${CMAKE_BINARY_DIR}/test_plugins"
    ORBEEZ_CLI="${CMAKE_BINARY_DIR}/bin/orbeez")
  gtest_discover_tests(test_${area} PROPERTIES LABELS ${label} DISCOVERY_TIMEOUT 60)
endfunction()

add_subdirectory(plugins)  # fixture plugins for the conformance/registry tests

orbeez_test_area(sdk unit orbeez::core)
orbeez_test_area(core unit orbeez::core)
orbeez_test_area(dataset unit orbeez::dataset)
orbeez_test_area(evaluation unit orbeez::evaluation orbeez::dataset)
orbeez_test_area(config unit orbeez::config)
orbeez_test_area(pipeline unit orbeez::host)
orbeez_test_area(registry plugin orbeez::host)
orbeez_test_area(integration integration orbeez::host)
# The example plugins' algorithms, compiled into the test (a plugin module cannot be linked).
orbeez_test_area(examples unit orbeez::dataset opencv::core opencv::imgproc opencv::features2d)
if(TARGET test_examples)
  target_sources(test_examples PRIVATE ${CMAKE_SOURCE_DIR}/examples/replay_frontend/point_triangulator.cpp)
  target_include_directories(test_examples PRIVATE ${CMAKE_SOURCE_DIR}/examples/replay_frontend)
endif()

# Tests that load plugins or run the CLI need them built first.
if(TARGET test_registry)
  add_dependencies(test_registry test_fixture_plugins replay_frontend points_map)
  if(TARGET tsdf_map)
    add_dependencies(test_registry tsdf_map)  # map_contract_test
  endif()
endif()
if(TARGET test_integration)
  add_dependencies(test_integration orbeez replay_frontend points_map test_fixture_plugins)
endif()
if(TARGET test_pipeline)
  add_dependencies(test_pipeline replay_frontend points_map test_fixture_plugins)
endif()

# Installs the whole project into a temporary prefix and builds examples/ against that installed
# SDK, as a third party would; then runs the installed host on both sets of plugins. It builds
# the tree first (everything installed must exist), so it runs alone.
add_test(NAME sdk_install_out_of_tree
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/sdk/install_and_build_examples.sh ${CMAKE_BINARY_DIR} ${CMAKE_SOURCE_DIR})
set_tests_properties(sdk_install_out_of_tree PROPERTIES LABELS integration RUN_SERIAL TRUE TIMEOUT 3600)
