# The host, split into small libraries by concern so each can be tested (and broken) alone.
# Sources are collected per folder: add a .cpp to framework/src/<area>/ and it is built.
function(orbeez_framework_library name area)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/${area}/*.cpp)
  add_library(${name} STATIC ${sources})
  add_library(orbeez::${area} ALIAS ${name})
  target_include_directories(${name} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_compile_options(${name} PRIVATE ${ORBEEZ_WARNINGS})
  target_link_libraries(${name} PUBLIC orbeez::sdk ${ARGN})
  set_target_properties(${name} PROPERTIES LINKER_LANGUAGE CXX)
endfunction()

orbeez_framework_library(orbeez_core core opencv::core opencv::imgcodecs spdlog::spdlog Threads::Threads)
orbeez_framework_library(orbeez_dataset dataset orbeez::core opencv::imgproc yaml-cpp nlohmann_json::nlohmann_json)
orbeez_framework_library(orbeez_evaluation evaluation orbeez::core opencv::imgproc nlohmann_json::nlohmann_json)
orbeez_framework_library(orbeez_config config orbeez::core orbeez::dataset yaml-cpp)
orbeez_framework_library(orbeez_host host orbeez::config orbeez::dataset orbeez::evaluation
  Boost::filesystem ${CMAKE_DL_LIBS} nlohmann_json::nlohmann_json)
target_compile_definitions(orbeez_host PRIVATE
  ORBEEZ_BUILD_PLUGIN_DIR="${ORBEEZ_BUILD_PLUGIN_DIR}"
  ORBEEZ_INSTALL_PLUGIN_DIR="${CMAKE_INSTALL_PREFIX}/${ORBEEZ_INSTALL_PLUGIN_DIR}")

file(GLOB cli_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/cli/*.cpp)
add_executable(orbeez ${cli_sources})
target_compile_options(orbeez PRIVATE ${ORBEEZ_WARNINGS})
target_link_libraries(orbeez PRIVATE orbeez::host CLI11::CLI11)
set_target_properties(orbeez PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
install(TARGETS orbeez RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
