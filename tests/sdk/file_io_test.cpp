// The SDK's atomic file writer and point-cloud and mesh PLYs (orbeez/sdk/file_io.h), shared by
// the host and the plugins.
#include "orbeez/sdk/file_io.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>

namespace orbeez {
namespace {

namespace fs = std::filesystem;

fs::path scratch(const std::string& name) {
  const fs::path dir = fs::temp_directory_path() / ("orbeez_file_io_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

std::string read_all(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

bool only_file_is(const fs::path& dir, const std::string& name) {
  int count = 0;
  for (const auto& entry : fs::directory_iterator(dir)) {
    ++count;
    if (entry.path().filename() != name) return false;
  }
  return count == 1;
}

TEST(SdkFileIo, WritesAtomicallyAndKeepsTheOldFileWhenTheWriterThrows) {
  const fs::path dir = scratch("atomic");
  const std::string path = (dir / "out.txt").string();
  ASSERT_TRUE(sdk::write_file_atomic(path, [](std::ostream& out) { out << "first"; }).is_ok());
  EXPECT_EQ(read_all(path), "first");
  ASSERT_TRUE(sdk::write_file_atomic(path, [](std::ostream& out) { out << "second"; }).is_ok());
  EXPECT_EQ(read_all(path), "second");
  // A writer that fails half way: the exception propagates, the old file stays, no temporary is left.
  EXPECT_THROW(sdk::write_file_atomic(path,
                                      [](std::ostream& out) {
                                        out << "half";
                                        throw std::runtime_error("writer failed");
                                      }),
               std::runtime_error);
  EXPECT_EQ(read_all(path), "second");
  EXPECT_TRUE(only_file_is(dir, "out.txt"));
  fs::remove_all(dir);
}

TEST(SdkFileIo, AnUnwritableFolderIsAnIoErrorNamingThePath) {
  const std::string path = "/proc/orbeez-not-writable/out.txt";
  bool called = false;
  const sdk::Status s = sdk::write_file_atomic(path, [&](std::ostream&) { called = true; });
  EXPECT_EQ(s.code(), sdk::StatusCode::io_error);
  EXPECT_NE(s.message().find(path), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("writable"), std::string::npos) << s.message();
  EXPECT_FALSE(called);
}

TEST(SdkFileIo, AFailedRenameIsAnIoErrorAndLeavesNoTemporary) {
  // The target is a folder with a file in it: writing the temporary succeeds, rename(2) fails
  // (EISDIR), and whatever was there must stay as it was.
  const fs::path dir = scratch("rename");
  const fs::path target = dir / "out.ply";
  fs::create_directories(target);
  { std::ofstream(target / "keep.txt") << "kept"; }
  bool called = false;
  const sdk::Status s = sdk::write_file_atomic(target.string(), [&](std::ostream& out) {
    called = true;
    out << "new";
  });
  EXPECT_TRUE(called);
  EXPECT_EQ(s.code(), sdk::StatusCode::io_error);
  EXPECT_NE(s.message().find("cannot move"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find(target.string()), std::string::npos) << s.message();
  EXPECT_TRUE(only_file_is(dir, "out.ply"));
  EXPECT_TRUE(only_file_is(target, "keep.txt"));
  EXPECT_EQ(read_all(target / "keep.txt"), "kept");
  fs::remove_all(dir);
}

struct ParsedPly {
  std::size_t vertices = 0;
  std::vector<std::string> properties;
  std::string comment;
  std::string body;
};

ParsedPly parse_ply(const std::string& bytes) {
  ParsedPly ply;
  std::istringstream in(bytes);
  std::string line;
  while (std::getline(in, line) && line != "end_header") {
    std::istringstream words(line);
    std::string word;
    words >> word;
    if (word == "element") {
      words >> word >> ply.vertices;
    } else if (word == "property") {
      words >> word >> word;
      ply.properties.push_back(word);
    } else if (word == "comment") {
      ply.comment = line.substr(8);
    }
  }
  ply.body = bytes.substr(static_cast<std::size_t>(in.tellg()));
  return ply;
}

TEST(SdkFileIo, PointCloudPlyLaysOutPositionsNormalsColoursAndDropsNonFinitePoints) {
  const fs::path dir = scratch("ply");
  sdk::PointCloud cloud;
  cloud.positions = {{1.f, 2.f, 3.f}, {std::numeric_limits<float>::quiet_NaN(), 0.f, 0.f}, {-1.f, 0.5f, 4.f}};
  cloud.normals = {{0.f, 0.f, 1.f}, {1.f, 0.f, 0.f}, {0.f, std::numeric_limits<float>::infinity(), 0.f}};
  cloud.colors = {{{10, 20, 30}}, {{0, 0, 0}}, {{200, 100, 50}}};
  const std::string path = (dir / "cloud.ply").string();
  ASSERT_TRUE(sdk::write_point_cloud_ply(path, cloud, "test cloud").is_ok());
  const ParsedPly ply = parse_ply(read_all(path));
  EXPECT_EQ(ply.comment, "test cloud");
  EXPECT_EQ(ply.vertices, 2u) << "the NaN point is dropped";
  EXPECT_EQ(ply.properties, (std::vector<std::string>{"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue"}));
  ASSERT_EQ(ply.body.size(), 2u * (6 * sizeof(float) + 3));
  float xyz_n[6];
  std::memcpy(xyz_n, ply.body.data() + 27, sizeof(xyz_n));  // the second vertex
  EXPECT_EQ(xyz_n[0], -1.f);
  EXPECT_EQ(xyz_n[2], 4.f);
  EXPECT_EQ(xyz_n[4], 0.f) << "its non-finite normal is written as zero";
  EXPECT_EQ(static_cast<unsigned char>(ply.body[27 + 24]), 200);
  // Colours of another count than the positions are left out, as are missing normals.
  cloud.colors.pop_back();
  cloud.normals.clear();
  ASSERT_TRUE(sdk::write_point_cloud_ply(path, cloud).is_ok());
  const ParsedPly plain = parse_ply(read_all(path));
  EXPECT_EQ(plain.properties, (std::vector<std::string>{"x", "y", "z"}));
  EXPECT_TRUE(plain.comment.empty());
  EXPECT_EQ(plain.body.size(), 2u * 3 * sizeof(float));
  fs::remove_all(dir);
}

TEST(SdkFileIo, MeshPlyLaysOutVerticesColoursAndFacesAndRefusesBrokenMeshes) {
  const fs::path dir = scratch("mesh");
  sdk::TriangleMesh mesh;
  mesh.vertices = {{0.f, 0.f, 0.f}, {1.f, 0.f, 0.f}, {0.f, 1.f, 0.f}, {0.f, 0.f, 1.f}};
  mesh.colors = {{{1, 2, 3}}, {{40, 50, 60}}, {{7, 8, 9}}, {{10, 11, 12}}};
  mesh.triangles = {{{0, 2, 1}}, {{0, 1, 3}}};
  const std::string path = (dir / "mesh.ply").string();
  ASSERT_TRUE(sdk::write_mesh_ply(path, mesh, "test mesh").is_ok());
  const std::string header =
      "ply\nformat binary_little_endian 1.0\ncomment test mesh\nelement vertex 4\nproperty float x\n"
      "property float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
      "element face 2\nproperty list uchar int vertex_indices\nend_header\n";
  const std::string bytes = read_all(path);
  ASSERT_EQ(bytes.substr(0, header.size()), header);
  const std::string body = bytes.substr(header.size());
  ASSERT_EQ(body.size(), 4u * 15 + 2u * 13);
  float x = 0;
  std::memcpy(&x, body.data() + 15, sizeof(x));  // the second vertex
  EXPECT_EQ(x, 1.f);
  EXPECT_EQ(static_cast<unsigned char>(body[15 + 12]), 40);
  EXPECT_EQ(static_cast<unsigned char>(body[60]), 3) << "a face is a count then three ints";
  std::int32_t face[3];
  std::memcpy(face, body.data() + 61, sizeof(face));
  EXPECT_EQ(face[0], 0);
  EXPECT_EQ(face[1], 2);
  EXPECT_EQ(face[2], 1);
  // Colours of another count than the vertices are left out.
  mesh.colors.pop_back();
  ASSERT_TRUE(sdk::write_mesh_ply(path, mesh).is_ok());
  const std::string plain = read_all(path);
  EXPECT_EQ(plain.find("red"), std::string::npos);
  EXPECT_EQ(plain.find("comment"), std::string::npos);
  EXPECT_EQ(plain.size() - (plain.find("end_header\n") + 11), 4u * 12 + 2u * 13);
  // A triangle past the vertices or a non-finite vertex: refused, the file there is kept.
  sdk::TriangleMesh broken = mesh;
  broken.triangles.push_back({{0, 1, 4}});
  sdk::Status s = sdk::write_mesh_ply(path, broken);
  EXPECT_EQ(s.code(), sdk::StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("past its vertices"), std::string::npos) << s.message();
  broken = mesh;
  broken.vertices[2].y() = std::numeric_limits<float>::infinity();
  s = sdk::write_mesh_ply(path, broken);
  EXPECT_EQ(s.code(), sdk::StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("non-finite vertex"), std::string::npos) << s.message();
  EXPECT_EQ(read_all(path), plain);
  EXPECT_TRUE(only_file_is(dir, "mesh.ply"));
  fs::remove_all(dir);
}

}  // namespace
}  // namespace orbeez
