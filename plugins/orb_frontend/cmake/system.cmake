# The system part (src/system: map, tracking, local mapping, matching by projection), the
# orb_frontend plugin on top of it, its tests and its benchmark. Included by ../CMakeLists.txt.
file(GLOB orb_system_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/system/*.cpp)
if(NOT orb_system_sources)
  return()
endif()

add_library(orb_system STATIC ${orb_system_sources})
target_include_directories(orb_system PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src/system
  ${CMAKE_CURRENT_SOURCE_DIR}/src/features ${CMAKE_CURRENT_SOURCE_DIR}/src/geometry)
target_compile_options(orb_system PRIVATE ${ORBEEZ_WARNINGS})
set_target_properties(orb_system PROPERTIES POSITION_INDEPENDENT_CODE ON
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
target_link_libraries(orb_system PUBLIC orbeez::sdk opencv::core opencv::imgproc)

# The library compiles on its own; the plugin, tests and bench need the two parts it links,
# with every solver the system calls defined (the geometry part lands solver by solver).
if(NOT (TARGET orb_features AND TARGET orb_geometry))
  message(STATUS "orb_frontend: orb_features/orb_geometry not built yet; plugin, tests and bench skipped")
  return()
endif()
file(GLOB orb_geometry_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/geometry/*.cpp)
set(orb_geometry_text "")
foreach(source ${orb_geometry_sources})
  file(READ ${source} text)
  string(APPEND orb_geometry_text "${text}")
endforeach()
foreach(solver "TwoViewResult initialize_two_view(" "PnpResult solve_pnp_ransac(" "BundleAdjustmentResult bundle_adjust(")
  string(FIND "${orb_geometry_text}" "${solver}" found)
  if(found EQUAL -1)
    message(STATUS "orb_frontend: '${solver}' not in src/geometry yet; plugin, tests and bench skipped")
    # Re-check when the geometry sources change.
    set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${orb_geometry_sources})
    return()
  endif()
endforeach()
target_link_libraries(orb_system PUBLIC orb_features orb_geometry)

orbeez_add_plugin(orb_frontend KIND frontend SOURCES src/plugin.cpp LINK orb_system)

if(ORBEEZ_BUILD_TESTS)
  file(GLOB orb_system_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tests/system_*.cpp)
  if(orb_system_tests)
    # plugin.cpp is compiled in, so tests drive the plugin's guarded entry points as the host does;
    # the framework's dataset readers, synthetic generator and evaluation give the ground truth.
    add_executable(test_orb_system ${orb_system_tests} src/plugin.cpp ${CMAKE_SOURCE_DIR}/tests/support/test_support.cpp)
    target_include_directories(test_orb_system PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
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
