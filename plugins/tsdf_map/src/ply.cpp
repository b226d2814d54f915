// Binary little-endian PLY of the mesh (what MeshLab, CloudCompare, Open3D and Blender read),
// written with the SDK's write_file_atomic so a reader never sees half a file. The dense cloud goes
// through Map::export_points to the host, which writes it (sdk::write_point_cloud_ply).
#include <cstdint>
#include <ostream>

#include "orbeez/sdk/file_io.h"

#include "tsdf_volume.h"

namespace orbeez::tsdf {
namespace {

template <typename T>
void put(std::ostream& out, T value) {
  // x86-64 and aarch64 are little-endian, as the header declares.
  out.write(reinterpret_cast<const char*>(&value), sizeof(T));
}

}  // namespace

sdk::Status write_mesh_ply(const std::string& path, const Mesh& mesh) {
  const sdk::Status status = sdk::write_file_atomic(path, [&](std::ostream& out) {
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
  return status.is_ok() ? status : sdk::Status(status.code(), "tsdf: " + status.message());
}

}  // namespace orbeez::tsdf
