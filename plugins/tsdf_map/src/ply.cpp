// Binary little-endian PLY writers (what MeshLab, CloudCompare, Open3D and Blender read). Written
// to a temporary file and renamed, so a reader never sees half a file.
#include <cstdio>
#include <cstring>
#include <fstream>

#include "tsdf_volume.h"

namespace orbeez::tsdf {
namespace {

template <typename T>
void put(std::ofstream& out, T value) {
  // x86-64 and aarch64 are little-endian, as the header declares.
  out.write(reinterpret_cast<const char*>(&value), sizeof(T));
}

template <typename Writer>
sdk::Status write_atomically(const std::string& path, Writer&& writer) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) return sdk::Status::io_error("tsdf: cannot write '" + path + "': " + std::strerror(errno));
    writer(out);
    out.flush();
    if (!out) {
      std::remove(tmp.c_str());
      return sdk::Status::io_error("tsdf: writing '" + path + "' failed (disk full?)");
    }
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    return sdk::Status::io_error("tsdf: cannot rename '" + tmp + "' to '" + path + "'");
  }
  return sdk::Status::ok();
}

}  // namespace

sdk::Status write_mesh_ply(const std::string& path, const Mesh& mesh) {
  return write_atomically(path, [&](std::ofstream& out) {
    out << "ply\nformat binary_little_endian 1.0\ncomment orbeez tsdf_map mesh, world frame, metres\n"
        << "element vertex " << mesh.vertices.size()
        << "\nproperty float x\nproperty float y\nproperty float z\n"
           "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        << "element face " << mesh.triangles.size()
        << "\nproperty list uchar int vertex_indices\nend_header\n";
    for (std::size_t i = 0; i < mesh.vertices.size(); ++i) {
      for (int a = 0; a < 3; ++a) put<float>(out, mesh.vertices[i][a]);
      for (int a = 0; a < 3; ++a) put<std::uint8_t>(out, mesh.colors[i][a]);
    }
    for (const auto& t : mesh.triangles) {
      put<std::uint8_t>(out, 3);
      for (int a = 0; a < 3; ++a) put<std::int32_t>(out, static_cast<std::int32_t>(t[a]));
    }
  });
}

sdk::Status write_points_ply(const std::string& path, const sdk::PointCloud& cloud) {
  const bool colors = cloud.colors.size() == cloud.positions.size();
  const bool normals = cloud.normals.size() == cloud.positions.size();
  return write_atomically(path, [&](std::ofstream& out) {
    out << "ply\nformat binary_little_endian 1.0\nelement vertex " << cloud.positions.size()
        << "\nproperty float x\nproperty float y\nproperty float z\n";
    if (normals) out << "property float nx\nproperty float ny\nproperty float nz\n";
    if (colors) out << "property uchar red\nproperty uchar green\nproperty uchar blue\n";
    out << "end_header\n";
    for (std::size_t i = 0; i < cloud.positions.size(); ++i) {
      for (int a = 0; a < 3; ++a) put<float>(out, cloud.positions[i][a]);
      if (normals)
        for (int a = 0; a < 3; ++a) put<float>(out, cloud.normals[i][a]);
      if (colors)
        for (int a = 0; a < 3; ++a) put<std::uint8_t>(out, cloud.colors[i][a]);
    }
  });
}

}  // namespace orbeez::tsdf
