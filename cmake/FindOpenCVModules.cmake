# Finds the OpenCV 4 module libraries from Debian's per-module -dev packages (libopencv-core-dev,
# ...), which ship headers and .so files but no OpenCVConfig.cmake (that comes only with the
# full libopencv-dev). Defines an imported target opencv::<module> per requested component.
#   find_package(OpenCVModules REQUIRED COMPONENTS core imgproc imgcodecs)
find_path(OpenCVModules_INCLUDE_DIR opencv2/core.hpp PATH_SUFFIXES opencv4)
set(OpenCVModules_FOUND TRUE)
foreach(module IN LISTS OpenCVModules_FIND_COMPONENTS)
  find_library(OpenCVModules_${module}_LIBRARY NAMES opencv_${module})
  if(OpenCVModules_${module}_LIBRARY AND OpenCVModules_INCLUDE_DIR)
    set(OpenCVModules_${module}_FOUND TRUE)
    if(NOT TARGET opencv::${module})
      add_library(opencv::${module} UNKNOWN IMPORTED)
      set_target_properties(opencv::${module} PROPERTIES
        IMPORTED_LOCATION "${OpenCVModules_${module}_LIBRARY}"
        INTERFACE_INCLUDE_DIRECTORIES "${OpenCVModules_INCLUDE_DIR}")
    endif()
  else()
    set(OpenCVModules_${module}_FOUND FALSE)
    if(OpenCVModules_FIND_REQUIRED_${module})
      set(OpenCVModules_FOUND FALSE)
    endif()
  endif()
endforeach()
include(FindPackageHandleStandardArgs)
find_package_handle_standard_args(OpenCVModules REQUIRED_VARS OpenCVModules_INCLUDE_DIR HANDLE_COMPONENTS)
