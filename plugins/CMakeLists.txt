# Each plugin folder is built when it has a CMakeLists.txt (folders start empty until their
# issue lands; no placeholder plugins).
foreach(plugin orb_frontend nerf_map tsdf_map gpu_cpu gpu_cuda)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${plugin}/CMakeLists.txt)
    add_subdirectory(${plugin})
  endif()
endforeach()
