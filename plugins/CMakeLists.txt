# Each plugin folder is built when it has a CMakeLists.txt (folders start with only a README until
# their issue lands; no placeholder plugins). gpu_cuda additionally needs nvcc (ORBEEZ_HAVE_CUDA).
foreach(plugin orb_frontend nerf_map tsdf_map gpu_cpu gpu_cuda)
  if(plugin STREQUAL "gpu_cuda" AND NOT ORBEEZ_HAVE_CUDA)
    continue()
  endif()
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${plugin}/CMakeLists.txt)
    add_subdirectory(${plugin})
  endif()
endforeach()
