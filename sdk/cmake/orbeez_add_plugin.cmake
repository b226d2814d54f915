# orbeez_add_plugin(<name> KIND frontend|map|compute SOURCES <files>...
#                   [LINK <libraries>...] [OUTPUT_DIR <dir>] [NO_INSTALL])
#
# Builds a plugin as a MODULE library named orbeez_<name>.so that the host's registry finds.
# Symbols are hidden except the three exported by ORBEEZ_PLUGIN (descriptor, create, destroy),
# so plugins cannot clash with each other. No -march flags are added: the descriptor records
# EIGEN_MAX_ALIGN_BYTES and the host refuses a plugin whose Eigen alignment differs from its own.
# Files that need AVX2/AVX-512 should dispatch at run time (target_clones) instead.
#
# Output folder: OUTPUT_DIR, else ORBEEZ_PLUGIN_OUTPUT_DIR, else ORBEEZ_BUILD_PLUGIN_DIR (set by
# the Orbeez build tree), else <build>/plugins. Install destination: ORBEEZ_SDK_PLUGIN_INSTALL_DIR
# (from the installed package) or lib/orbeez/plugins.
function(orbeez_add_plugin name)
  cmake_parse_arguments(ARG "NO_INSTALL" "KIND;OUTPUT_DIR" "SOURCES;LINK" ${ARGN})
  if(NOT ARG_KIND MATCHES "^(frontend|map|compute)$")
    message(FATAL_ERROR "orbeez_add_plugin(${name}): KIND must be frontend, map or compute (got '${ARG_KIND}')")
  endif()
  if(NOT ARG_SOURCES)
    message(FATAL_ERROR "orbeez_add_plugin(${name}): SOURCES is empty")
  endif()
  add_library(${name} MODULE ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE orbeez::sdk ${ARG_LINK})
  target_compile_features(${name} PRIVATE cxx_std_17)
  target_compile_definitions(${name} PRIVATE ORBEEZ_PLUGIN_KIND_${ARG_KIND}=1)
  # Inside the Orbeez tree our own plugins get the project's warning flags (-Werror in CI).
  if(DEFINED ORBEEZ_WARNINGS)
    target_compile_options(${name} PRIVATE ${ORBEEZ_WARNINGS})
  endif()
  if(ARG_OUTPUT_DIR)
    set(out_dir "${ARG_OUTPUT_DIR}")
  elseif(ORBEEZ_PLUGIN_OUTPUT_DIR)
    set(out_dir "${ORBEEZ_PLUGIN_OUTPUT_DIR}")
  elseif(ORBEEZ_BUILD_PLUGIN_DIR)
    set(out_dir "${ORBEEZ_BUILD_PLUGIN_DIR}")
  else()
    set(out_dir "${CMAKE_BINARY_DIR}/plugins")
  endif()
  set_target_properties(${name} PROPERTIES
    PREFIX ""
    OUTPUT_NAME "orbeez_${name}"
    LIBRARY_OUTPUT_DIRECTORY "${out_dir}"
    CXX_VISIBILITY_PRESET hidden
    VISIBILITY_INLINES_HIDDEN ON)
  if(UNIX AND NOT APPLE)
    # Fail at link time, not at dlopen time, on a missing symbol.
    target_link_options(${name} PRIVATE -Wl,--no-undefined)
  endif()
  if(NOT ARG_NO_INSTALL)
    if(ORBEEZ_SDK_PLUGIN_INSTALL_DIR)
      set(dest "${ORBEEZ_SDK_PLUGIN_INSTALL_DIR}")
    else()
      set(dest "lib/orbeez/plugins")
    endif()
    install(TARGETS ${name} LIBRARY DESTINATION "${dest}")
  endif()
endfunction()
