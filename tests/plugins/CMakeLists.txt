# Fixture plugins for the registry and conformance tests. They land in <build>/test_plugins,
# which the host does not search by default (tests point a Registry at it explicitly).
set(fixture_dir ${CMAKE_BINARY_DIR}/test_plugins)

# A well-formed map plugin whose entry points throw on request.
orbeez_add_plugin(throwing_map KIND map SOURCES throwing_map.cpp OUTPUT_DIR ${fixture_dir} NO_INSTALL)

# Libraries with a wrong descriptor, built without the SDK macro on purpose.
foreach(fixture bad_sdk_major bad_alignment bad_stdlib)
  add_library(fixture_${fixture} MODULE bad_descriptor.cpp)
  target_link_libraries(fixture_${fixture} PRIVATE orbeez::sdk)
  string(TOUPPER ${fixture} define)
  target_compile_definitions(fixture_${fixture} PRIVATE FIXTURE_${define}=1 FIXTURE_NAME="${fixture}")
  set_target_properties(fixture_${fixture} PROPERTIES PREFIX "" OUTPUT_NAME orbeez_${fixture}
    LIBRARY_OUTPUT_DIRECTORY ${fixture_dir} CXX_VISIBILITY_PRESET hidden)
endforeach()

# A shared library named like a plugin that exports nothing.
add_library(fixture_not_a_plugin MODULE not_a_plugin.cpp)
set_target_properties(fixture_not_a_plugin PROPERTIES PREFIX "" OUTPUT_NAME orbeez_not_a_plugin
  LIBRARY_OUTPUT_DIRECTORY ${fixture_dir})

add_custom_target(test_fixture_plugins DEPENDS throwing_map fixture_bad_sdk_major fixture_bad_alignment
  fixture_bad_stdlib fixture_not_a_plugin)
