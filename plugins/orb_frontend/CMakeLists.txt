# orb_frontend: ORB visual odometry (paper Sec. IV-A/B, after ORB-SLAM2). Three static libraries
# so each part is built and tested alone:
#   orb_features  (src/features)  ORB extraction, descriptor distance, grid, matching helpers
#   orb_geometry  (src/geometry)  two-view init, triangulation, PnP (OpenGV), pose opt + BA (Ceres)
#   orb_system    (src/system)    map, tracking, local mapping (uses the two above)
# and the plugin (src/plugin.cpp) on top.
find_package(Ceres REQUIRED)
find_package(opengv REQUIRED)

get_filename_component(ORB_DEFAULT_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data" ABSOLUTE)

function(orb_static_lib name dir)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/${dir}/*.cpp)
  if(NOT sources)  # a part not written yet: no target, and nothing that links it is defined
    return()
  endif()
  add_library(${name} STATIC ${sources})
  target_include_directories(${name} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src/${dir})
  # -fno-gnu-unique: template statics of the headers (Boost, libstdc++) would otherwise be
  # STB_GNU_UNIQUE symbols, which make dlclose a no-op and the plugin impossible to unload.
  target_compile_options(${name} PRIVATE ${ORBEEZ_WARNINGS} -fno-gnu-unique)
  set_target_properties(${name} PROPERTIES POSITION_INDEPENDENT_CODE ON
    CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
endfunction()

orb_static_lib(orb_features features)
if(TARGET orb_features)
  target_link_libraries(orb_features PUBLIC orbeez::sdk opencv::core opencv::imgproc opencv::features2d)
endif()

orb_static_lib(orb_geometry geometry)
if(TARGET orb_geometry)
  target_link_libraries(orb_geometry PUBLIC orbeez::sdk Ceres::ceres opengv)
  # The Schur complement's block products (target_clones) are contracted into FMAs.
  set_source_files_properties(src/geometry/schur_kernels.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=fast")
endif()

# Each part's tests, benchmarks (and, for the system part, orb_system and the plugin itself) are
# declared in cmake/<part>.cmake, so the parts are worked on without touching one file.
if(ORBEEZ_BUILD_TESTS)
  find_package(GTest REQUIRED)
  include(GoogleTest)
endif()
find_package(benchmark QUIET)
foreach(part features geometry loop system)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/cmake/${part}.cmake)
    include(${CMAKE_CURRENT_SOURCE_DIR}/cmake/${part}.cmake)
  endif()
endforeach()
