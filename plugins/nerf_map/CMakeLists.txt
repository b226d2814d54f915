# nerf_map: the online hash-grid NeRF map. The host-side algorithm lives in a static library
# (nerf_map_core, SDK + Eigen only: every kernel runs in the configured ComputeBackend) shared by
# the plugin and the tests.
add_library(nerf_map_core STATIC src/field_space.cpp src/ray_frames.cpp src/snapshot.cpp src/nerf_engine.cpp src/depth_readout.cpp
  src/pose_refinement.cpp src/distortion_loss.cpp src/color_extrinsic.cpp src/keyframe_exposure.cpp
  src/opacity_prior.cpp src/near_gradient_scale.cpp src/mesh.cpp)
target_include_directories(nerf_map_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(nerf_map_core PUBLIC orbeez::sdk)
target_compile_features(nerf_map_core PUBLIC cxx_std_17)
target_compile_options(nerf_map_core PRIVATE ${ORBEEZ_WARNINGS})
set_target_properties(nerf_map_core PROPERTIES POSITION_INDEPENDENT_CODE ON
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)

orbeez_add_plugin(nerf_map KIND map SOURCES src/plugin.cpp LINK nerf_map_core)

if(ORBEEZ_BUILD_TESTS)
  find_package(GTest REQUIRED)
  include(GoogleTest)
  get_filename_component(NERF_DEFAULT_DATA_DIR "${CMAKE_SOURCE_DIR}/../shared/data" ABSOLUTE)
  # plugin.cpp is compiled in, so the tests drive the plugin's guarded entry points. The kernels
  # come from the gpu_cpu plugin, loaded at run time through the host's registry (tests that
  # need it skip with a message while it is not built).
  add_executable(test_nerf_map tests/nerf_map_test.cpp src/plugin.cpp ${CMAKE_SOURCE_DIR}/tests/support/test_support.cpp)
  target_include_directories(test_nerf_map PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_compile_options(test_nerf_map PRIVATE ${ORBEEZ_WARNINGS})
  target_link_libraries(test_nerf_map PRIVATE nerf_map_core orbeez::dataset orbeez::host GTest::gtest GTest::gtest_main)
  target_compile_definitions(test_nerf_map PRIVATE ORBEEZ_DEFAULT_DATA_DIR="${NERF_DEFAULT_DATA_DIR}"
    NERF_TEST_PLUGIN_DIR="${CMAKE_BINARY_DIR}/plugins")
  gtest_discover_tests(test_nerf_map PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
  # Photometric pose refinement (pose_refinement.h): gradient chain and pose handling on gpu_cpu.
  add_executable(test_nerf_pose tests/pose_refinement_test.cpp)
  target_compile_options(test_nerf_pose PRIVATE ${ORBEEZ_WARNINGS})
  target_include_directories(test_nerf_pose PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_link_libraries(test_nerf_pose PRIVATE nerf_map_core orbeez::host GTest::gtest GTest::gtest_main)
  target_compile_definitions(test_nerf_pose PRIVATE NERF_TEST_PLUGIN_DIR="${CMAKE_BINARY_DIR}/plugins")
  gtest_discover_tests(test_nerf_pose PROPERTIES LABELS plugin DISCOVERY_TIMEOUT 60)
endif()

# Dense-cloud accuracy against a dataset's ground-truth depth (README's 7-Scenes number).
add_executable(nerf_cloud_accuracy bench/nerf_cloud_accuracy.cpp)
target_compile_options(nerf_cloud_accuracy PRIVATE ${ORBEEZ_WARNINGS})
target_link_libraries(nerf_cloud_accuracy PRIVATE orbeez::dataset)
set_target_properties(nerf_cloud_accuracy PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

# Photometric pose refinement on a real dataset with perturbed poses (README's lego table).
if(ORBEEZ_BUILD_TESTS)
  add_executable(nerf_pose_refinement bench/nerf_pose_refinement.cpp)
  target_compile_options(nerf_pose_refinement PRIVATE ${ORBEEZ_WARNINGS})
  target_include_directories(nerf_pose_refinement PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_link_libraries(nerf_pose_refinement PRIVATE nerf_map_core orbeez::dataset orbeez::host)
  set_target_properties(nerf_pose_refinement PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()

# A saved map meshed again at other iso-surface settings (README's mesh table).
if(ORBEEZ_BUILD_TESTS)
  add_executable(nerf_mesh bench/nerf_mesh.cpp)
  target_compile_options(nerf_mesh PRIVATE ${ORBEEZ_WARNINGS})
  target_include_directories(nerf_mesh PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_link_libraries(nerf_mesh PRIVATE nerf_map_core orbeez::host)
  set_target_properties(nerf_mesh PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()

# Depth read-outs of a saved map against ground-truth depth, pixel by pixel (README's diagnosis).
if(ORBEEZ_BUILD_TESTS)
  add_executable(nerf_depth_probe bench/nerf_depth_probe.cpp)
  target_compile_options(nerf_depth_probe PRIVATE ${ORBEEZ_WARNINGS})
  target_include_directories(nerf_depth_probe PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_link_libraries(nerf_depth_probe PRIVATE nerf_map_core orbeez::dataset orbeez::evaluation orbeez::host)
  set_target_properties(nerf_depth_probe PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()

# Training keyframes rendered at the poses the map trained on vs at their ground-truth poses
# (README's 7-Scenes pose-refinement PSNR question).
if(ORBEEZ_BUILD_TESTS)
  add_executable(nerf_train_views bench/nerf_train_views.cpp)
  target_compile_options(nerf_train_views PRIVATE ${ORBEEZ_WARNINGS})
  target_include_directories(nerf_train_views PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_link_libraries(nerf_train_views PRIVATE nerf_map_core orbeez::dataset orbeez::evaluation orbeez::host)
  set_target_properties(nerf_train_views PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()

# Exposure / white balance change between neighbouring keyframes from reprojected ground-truth
# depth (README's keyframe_exposure check on 7-Scenes).
if(ORBEEZ_BUILD_TESTS)
  add_executable(nerf_exposure_pairs bench/nerf_exposure_pairs.cpp)
  target_compile_options(nerf_exposure_pairs PRIVATE ${ORBEEZ_WARNINGS})
  target_include_directories(nerf_exposure_pairs PRIVATE ${CMAKE_SOURCE_DIR}/tests/support)
  target_link_libraries(nerf_exposure_pairs PRIVATE nerf_map_core orbeez::dataset orbeez::host)
  set_target_properties(nerf_exposure_pairs PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()
