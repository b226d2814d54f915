# The SDK: header-only interfaces and value types, plus the CMake helper every plugin (ours and
# third parties') is built with. Installed as the CMake package `orbeez_sdk`.
add_library(orbeez_sdk INTERFACE)
add_library(orbeez::sdk ALIAS orbeez_sdk)
target_include_directories(orbeez_sdk INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(orbeez_sdk INTERFACE cxx_std_17)
# Boost.DLL (header-only in 1.74) provides the export alias used by ORBEEZ_PLUGIN.
target_link_libraries(orbeez_sdk INTERFACE Eigen3::Eigen Boost::headers)
set_target_properties(orbeez_sdk PROPERTIES EXPORT_NAME sdk)

include(${CMAKE_CURRENT_SOURCE_DIR}/cmake/orbeez_add_plugin.cmake)

include(CMakePackageConfigHelpers)
set(ORBEEZ_SDK_CMAKE_DIR "${CMAKE_INSTALL_LIBDIR}/cmake/orbeez_sdk")
install(TARGETS orbeez_sdk EXPORT orbeez_sdk_targets)
install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
# The package config checks that the plugin folder exists; create it even when no plugin is
# installed with the SDK.
install(DIRECTORY DESTINATION ${ORBEEZ_INSTALL_PLUGIN_DIR})
install(EXPORT orbeez_sdk_targets NAMESPACE orbeez:: DESTINATION ${ORBEEZ_SDK_CMAKE_DIR})
configure_package_config_file(cmake/orbeez_sdkConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/orbeez_sdkConfig.cmake
  INSTALL_DESTINATION ${ORBEEZ_SDK_CMAKE_DIR}
  PATH_VARS ORBEEZ_INSTALL_PLUGIN_DIR)
# SDK major versions are incompatible with each other (the namespace changes). The version is
# version.h's, read here so the package (find_package(orbeez_sdk 1.4)) and the headers agree.
file(STRINGS ${CMAKE_CURRENT_SOURCE_DIR}/include/orbeez/sdk/version.h orbeez_sdk_version_lines
  REGEX "^#define ORBEEZ_SDK_VERSION_(MAJOR|MINOR) [0-9]+$")
foreach(line IN LISTS orbeez_sdk_version_lines)
  string(REGEX REPLACE "^#define ORBEEZ_SDK_VERSION_(MAJOR|MINOR) ([0-9]+)$" "\\1;\\2" pair "${line}")
  list(GET pair 0 part)
  list(GET pair 1 number)
  set(ORBEEZ_SDK_VERSION_${part} ${number})
endforeach()
if(NOT DEFINED ORBEEZ_SDK_VERSION_MAJOR OR NOT DEFINED ORBEEZ_SDK_VERSION_MINOR)
  message(FATAL_ERROR "sdk/include/orbeez/sdk/version.h: ORBEEZ_SDK_VERSION_MAJOR/MINOR not found")
endif()
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/orbeez_sdkConfigVersion.cmake
  VERSION ${ORBEEZ_SDK_VERSION_MAJOR}.${ORBEEZ_SDK_VERSION_MINOR}.0 COMPATIBILITY SameMajorVersion)
install(FILES
  ${CMAKE_CURRENT_BINARY_DIR}/orbeez_sdkConfig.cmake
  ${CMAKE_CURRENT_BINARY_DIR}/orbeez_sdkConfigVersion.cmake
  cmake/orbeez_add_plugin.cmake
  DESTINATION ${ORBEEZ_SDK_CMAKE_DIR})
