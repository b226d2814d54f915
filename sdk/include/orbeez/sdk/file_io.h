// Writing output files so that nothing is ever half-written, and the point-cloud and mesh PLYs
// maps export: shared by the host and the plugins (header-only, no ABI of its own).
//
// write_file_atomic writes to a temporary `path`.tmp-<unique> and renames that over `path`
// (atomic on POSIX within one file system): a reader, or a run stopped mid-write, sees the old
// file or the new one. Any thread may call it; two writers of one path at once leave one whole
// file, the last renamed.
#pragma once

#include <array>
#include <atomic>
#include <chrono>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <ostream>
#include <string>
#include <thread>
#include <vector>

#include "orbeez/sdk/data.h"
#include "orbeez/sdk/status.h"

namespace orbeez::sdk {

// `write` fills the stream (binary mode). An io_error Status names the file and the likely fix
// when the folder is not writable, the write fails (disk full) or the rename does; the temporary
// is removed then. An exception thrown by `write` removes the temporary and propagates (a plugin
// must not let it cross its boundary; ORBEEZ_PLUGIN's guards turn it into a Status).
inline Status write_file_atomic(const std::string& path, const std::function<void(std::ostream&)>& write) {
  // Unique per call across threads and processes (thread id, a counter, the clock), without
  // pulling POSIX headers into every plugin.
  static std::atomic<unsigned long long> counter{0};
  const auto thread = std::hash<std::thread::id>{}(std::this_thread::get_id()) % 1000000007ULL;
  const auto ticks = std::chrono::steady_clock::now().time_since_epoch().count() % 1000000007LL;
  const std::string tmp = path + ".tmp-" + std::to_string(thread) + "-" + std::to_string(counter.fetch_add(1)) + "-" +
                          std::to_string(ticks);
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) {
      return Status::io_error("cannot write '" + path + "': " + std::strerror(errno) +
                              "; check the output folder exists and is writable");
    }
    try {
      write(out);
    } catch (...) {
      out.close();
      std::remove(tmp.c_str());
      throw;
    }
    out.flush();
    if (!out) {
      out.close();
      std::remove(tmp.c_str());
      return Status::io_error("writing '" + path + "' failed (disk full?); free space or write elsewhere");
    }
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const std::string why = std::strerror(errno);
    std::remove(tmp.c_str());
    return Status::io_error("cannot move '" + tmp + "' to '" + path + "': " + why + "; remove or rename what is at '" +
                            path + "', or write elsewhere");
  }
  return Status::ok();
}

// Binary little-endian PLY of `cloud` (what MeshLab, CloudCompare, Open3D and Blender read):
// x y z as float, then nx ny nz (float) when there is one normal per position, then red green
// blue (uchar) when there is one colour per position; colours or normals of another count are
// left out. Points with a non-finite position are dropped and non-finite normals written as zero
// (PLY readers choke on NaN). `comment` (one line, may be empty) goes into the header. Written
// with write_file_atomic.
inline Status write_point_cloud_ply(const std::string& path, const PointCloud& cloud, const std::string& comment = "") {
  const bool colors = cloud.colors.size() == cloud.positions.size();
  const bool normals = cloud.normals.size() == cloud.positions.size();
  std::vector<std::size_t> finite;
  finite.reserve(cloud.positions.size());
  for (std::size_t i = 0; i < cloud.positions.size(); ++i)
    if (cloud.positions[i].allFinite()) finite.push_back(i);
  return write_file_atomic(path, [&](std::ostream& out) {
    out << "ply\nformat binary_little_endian 1.0\n";
    if (!comment.empty()) out << "comment " << comment << "\n";
    out << "element vertex " << finite.size() << "\nproperty float x\nproperty float y\nproperty float z\n";
    if (normals) out << "property float nx\nproperty float ny\nproperty float nz\n";
    if (colors) out << "property uchar red\nproperty uchar green\nproperty uchar blue\n";
    out << "end_header\n";
    // x86-64 and aarch64 are little-endian, as the header declares.
    for (const std::size_t i : finite) {
      out.write(reinterpret_cast<const char*>(cloud.positions[i].data()), 3 * sizeof(float));
      if (normals) {
        const Eigen::Vector3f n = cloud.normals[i].allFinite() ? cloud.normals[i] : Eigen::Vector3f::Zero();
        out.write(reinterpret_cast<const char*>(n.data()), 3 * sizeof(float));
      }
      if (colors) out.write(reinterpret_cast<const char*>(cloud.colors[i].data()), 3);
    }
  });
}

// A triangle mesh as maps save it (tsdf_map, nerf_map: mesh.ply in the map's folder, which
// `orbeez export` copies). Vertices in the world frame, metres (map units for a monocular map);
// colours one per vertex or none; triangles index the vertices (a map documents its winding;
// nerf_map's are counter-clockwise seen from outside: (b - a) x (c - a) points out of the surface).
struct TriangleMesh {
  std::vector<Eigen::Vector3f> vertices;
  std::vector<std::array<std::uint8_t, 3>> colors;
  std::vector<std::array<std::uint32_t, 3>> triangles;
};

// Binary little-endian PLY of `mesh`: vertex x y z (float), red green blue (uchar) when there is
// one colour per vertex, faces as uchar-counted int lists. A mesh with a non-finite vertex or a
// triangle indexing past the vertices is refused (invalid_argument, nothing written): PLY
// readers choke on both. `comment` (one line, may be empty) goes into the header. Written with
// write_file_atomic.
inline Status write_mesh_ply(const std::string& path, const TriangleMesh& mesh, const std::string& comment = "") {
  const bool colors = mesh.colors.size() == mesh.vertices.size();
  for (const auto& v : mesh.vertices)
    if (!v.allFinite()) return Status::invalid_argument("mesh for '" + path + "' has a non-finite vertex");
  for (const auto& t : mesh.triangles)
    for (const std::uint32_t i : t)
      if (i >= mesh.vertices.size())
        return Status::invalid_argument("mesh for '" + path + "' has a triangle past its vertices");
  return write_file_atomic(path, [&](std::ostream& out) {
    out << "ply\nformat binary_little_endian 1.0\n";
    if (!comment.empty()) out << "comment " << comment << "\n";
    out << "element vertex " << mesh.vertices.size() << "\nproperty float x\nproperty float y\nproperty float z\n";
    if (colors) out << "property uchar red\nproperty uchar green\nproperty uchar blue\n";
    out << "element face " << mesh.triangles.size() << "\nproperty list uchar int vertex_indices\nend_header\n";
    // x86-64 and aarch64 are little-endian, as the header declares.
    for (std::size_t i = 0; i < mesh.vertices.size(); ++i) {
      out.write(reinterpret_cast<const char*>(mesh.vertices[i].data()), 3 * sizeof(float));
      if (colors) out.write(reinterpret_cast<const char*>(mesh.colors[i].data()), 3);
    }
    for (const auto& t : mesh.triangles) {
      const std::uint8_t three = 3;
      out.write(reinterpret_cast<const char*>(&three), 1);
      for (const std::uint32_t i : t) {
        const std::int32_t index = static_cast<std::int32_t>(i);
        out.write(reinterpret_cast<const char*>(&index), sizeof(index));
      }
    }
  });
}

}  // namespace orbeez::sdk
