#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "orbeez/framework/io.h"
#include "orbeez/sdk/file_io.h"
#include "test_support.h"

namespace orbeez {
namespace {

TEST(AtomicWrite, WritesWholeFileAndLeavesNoTemporary) {
  const std::string dir = test::make_temp_dir("io");
  const std::string path = dir + "/a.txt";
  write_text_atomic(path, "hello\n");
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);
  EXPECT_EQ(line, "hello");
  int files = 0;
  for (auto& e : std::filesystem::directory_iterator(dir)) files += e.is_regular_file();
  EXPECT_EQ(files, 1);
}

TEST(AtomicWrite, FailureKeepsPreviousContents) {
  const std::string dir = test::make_temp_dir("io");
  const std::string path = dir + "/a.txt";
  write_text_atomic(path, "old");
  EXPECT_THROW(write_file_atomic(path, [](std::ostream& out) {
                 out << "partial";
                 throw std::runtime_error("boom");
               }),
               std::runtime_error);
  std::ifstream in(path);
  std::string s;
  in >> s;
  EXPECT_EQ(s, "old");
  int files = 0;
  for (auto& e : std::filesystem::directory_iterator(dir)) files += e.is_regular_file();
  EXPECT_EQ(files, 1);
}

TEST(AtomicWrite, UnwritableFolderNamesTheProblem) {
  try {
    ensure_writable_dir("/proc/orbeez-not-writable");
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("output.dir"), std::string::npos) << e.what();
  }
}

TEST(AtomicWrite, TheFixNamesTheCallersOption) {
  try {
    ensure_writable_dir("/proc/orbeez-not-writable", "choose another with --out");
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("; choose another with --out"), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).find("output.dir"), std::string::npos) << e.what();
  }
}

// A binary mesh as tsdf_map writes it: float x y z, then faces as a uchar count and int indices.
std::string binary_mesh(int vertices, const std::vector<std::vector<int>>& faces) {
  std::string bytes = "ply\nformat binary_little_endian 1.0\ncomment a test mesh\nelement vertex " +
                      std::to_string(vertices) +
                      "\nproperty float x\nproperty float y\nproperty float z\nelement face " +
                      std::to_string(faces.size()) + "\nproperty list uchar int vertex_indices\nend_header\n";
  for (int v = 0; v < vertices; ++v) {
    const float xyz[3] = {static_cast<float>(v), 0.5f, -1.0f};
    bytes.append(reinterpret_cast<const char*>(xyz), sizeof(xyz));
  }
  for (const auto& f : faces) {
    bytes.push_back(static_cast<char>(f.size()));
    for (int i : f) bytes.append(reinterpret_cast<const char*>(&i), sizeof(i));
  }
  return bytes;
}

TEST(PlyCheck, WholeFilesPassAndTruncatedOrForeignOnesAreNamed) {
  const std::string dir = test::make_temp_dir("ply");
  const auto write = [&](const std::string& name, const std::string& bytes) {
    const std::string path = dir + "/" + name;
    std::ofstream(path, std::ios::binary) << bytes;
    return path;
  };
  const std::string mesh = binary_mesh(4, {{0, 1, 2}, {0, 2, 3}, {0, 1, 2, 3}});
  EXPECT_EQ(ply_file_problem(write("mesh.ply", mesh)), "");
  // Lists walked record by record: one byte short, or one byte over, is caught.
  EXPECT_NE(ply_file_problem(write("short.ply", mesh.substr(0, mesh.size() - 1))).find("truncated"), std::string::npos);
  EXPECT_NE(ply_file_problem(write("long.ply", mesh + "x")).find("1 bytes after"), std::string::npos);
  // Cut in the vertices: the fixed-size element is checked before the faces are walked.
  EXPECT_NE(ply_file_problem(write("cut.ply", mesh.substr(0, mesh.find("end_header") + 20))).find("truncated"),
            std::string::npos);
  EXPECT_NE(ply_file_problem(write("header.ply", "ply\nformat binary_little_endian 1.0\nelement vertex 3\n"))
                .find("no end_header"),
            std::string::npos);
  EXPECT_NE(ply_file_problem(write("garbage.ply", "GIF89a....")).find("not a PLY file"), std::string::npos);
  EXPECT_NE(ply_file_problem(write("type.ply", "ply\nformat binary_little_endian 1.0\nelement vertex 1\n"
                                               "property quad x\nend_header\n"))
                .find("unknown property type"),
            std::string::npos);
  EXPECT_NE(ply_file_problem(dir + "/missing.ply").find("cannot be opened"), std::string::npos);
  // A header that declares more vertices than any file could hold is truncated, not an overflow.
  EXPECT_NE(ply_file_problem(write("huge.ply", "ply\nformat binary_little_endian 1.0\nelement vertex "
                                               "4000000000000000000\nproperty double x\nend_header\n"))
                .find("truncated"),
            std::string::npos);
  const std::string ascii = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n2\n";
  EXPECT_EQ(ply_file_problem(write("ascii.ply", ascii)), "");
  EXPECT_NE(ply_file_problem(write("ascii_short.ply", ascii.substr(0, ascii.size() - 2))).find("truncated"),
            std::string::npos);
  // What the host's own writer produces passes.
  sdk::PointCloud cloud;
  cloud.positions = {{0, 0, 1}, {1, 2, 3}};
  cloud.colors = {{255, 0, 0}, {0, 255, 0}};
  ASSERT_TRUE(sdk::write_point_cloud_ply(dir + "/cloud.ply", cloud, "two points").is_ok());
  EXPECT_EQ(ply_file_problem(dir + "/cloud.ply"), "");
}

TEST(PlyRead, GeometryOfTheSdkWritersAsciiFilesAndPolygonsReadBack) {
  const std::string dir = test::make_temp_dir("ply-read");
  // The SDK's mesh writer (with colours, which are skipped) and point-cloud writer.
  sdk::TriangleMesh mesh;
  mesh.vertices = {{0, 0, 0}, {1.5f, 0, 0}, {0, 2.25f, 0}, {0, 0, -3}};
  mesh.colors = {{1, 2, 3}, {4, 5, 6}, {7, 8, 9}, {10, 11, 12}};
  mesh.triangles = {{0, 1, 2}, {0, 2, 3}};
  ASSERT_TRUE(sdk::write_mesh_ply(dir + "/mesh.ply", mesh, "test").is_ok());
  const PlyGeometry m = read_ply_geometry(dir + "/mesh.ply");
  EXPECT_EQ(m.positions, mesh.vertices);
  ASSERT_EQ(m.triangles.size(), 2u);
  EXPECT_EQ(m.triangles[1], Eigen::Vector3i(0, 2, 3));
  sdk::PointCloud cloud;
  cloud.positions = {{0.25f, -1, 7}, {1, 2, 3}};
  cloud.colors = {{255, 0, 0}, {0, 255, 0}};
  ASSERT_TRUE(sdk::write_point_cloud_ply(dir + "/cloud.ply", cloud, "two points").is_ok());
  const PlyGeometry c = read_ply_geometry(dir + "/cloud.ply");
  EXPECT_EQ(c.positions, cloud.positions);
  EXPECT_TRUE(c.triangles.empty());
  // The binary test mesh with a quad: fanned into two triangles around its first corner.
  std::ofstream(dir + "/quad.ply", std::ios::binary) << binary_mesh(4, {{0, 1, 2}, {3, 2, 1, 0}});
  const PlyGeometry q = read_ply_geometry(dir + "/quad.ply");
  ASSERT_EQ(q.triangles.size(), 3u);
  EXPECT_EQ(q.triangles[1], Eigen::Vector3i(3, 2, 1));
  EXPECT_EQ(q.triangles[2], Eigen::Vector3i(3, 1, 0));
  EXPECT_EQ(q.positions[2], Eigen::Vector3f(2, 0.5f, -1));
  // ASCII, double coordinates after another property, an extra element, a pentagon.
  std::ofstream(dir + "/ascii.ply") << "ply\nformat ascii 1.0\nelement vertex 5\nproperty uchar flag\n"
                                       "property double x\nproperty double y\nproperty double z\n"
                                       "element face 1\nproperty list uchar uint vertex_index\n"
                                       "element camera 1\nproperty float f\nend_header\n"
                                       "1 0 0 0\n0 1 0 0\n1 1 1 0\n\n0 0 1 0\n1 0.5 0.5 2.5\n5 0 1 2 3 4\n"
                                       "500\n";
  const PlyGeometry a = read_ply_geometry(dir + "/ascii.ply");
  ASSERT_EQ(a.positions.size(), 5u);
  EXPECT_EQ(a.positions[4], Eigen::Vector3f(0.5f, 0.5f, 2.5f));
  ASSERT_EQ(a.triangles.size(), 3u);
  EXPECT_EQ(a.triangles[2], Eigen::Vector3i(0, 3, 4));
}

TEST(PlyRead, BrokenFilesAreOneLineNamingTheFile) {
  const std::string dir = test::make_temp_dir("ply-read-bad");
  const auto message_of = [&](const std::string& name, const std::string& bytes) {
    std::ofstream(dir + "/" + name, std::ios::binary) << bytes;
    try {
      (void)read_ply_geometry(dir + "/" + name);
    } catch (const std::runtime_error& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find("'" + dir + "/" + name + "'"), std::string::npos) << m;
      EXPECT_EQ(m.find('\n'), std::string::npos) << m;
      return m;
    }
    return std::string("no exception");
  };
  const std::string mesh = binary_mesh(4, {{0, 1, 2}});
  EXPECT_NE(message_of("short.ply", mesh.substr(0, mesh.size() - 1)).find("truncated"), std::string::npos);
  EXPECT_NE(message_of("index.ply", binary_mesh(3, {{0, 1, 3}})).find("face index 3"), std::string::npos);
  EXPECT_NE(message_of("noxyz.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float u\nend_header\n1\n")
                .find("without scalar x, y, z"),
            std::string::npos);
  EXPECT_NE(message_of("shortline.ply",
                       "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                       "property float z\nend_header\n1 2\n")
                .find("short record"),
            std::string::npos);
  EXPECT_NE(message_of("gif.ply", "GIF89a").find("not a PLY file"), std::string::npos);
  // A signed count of -1 (byte 0xFF) and a floating-point count type are refused, not read past.
  std::string signed_count = "ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n"
                             "property float y\nproperty float z\nelement face 1\n"
                             "property list char int vertex_indices\nend_header\n";
  signed_count.append(12, '\0');
  signed_count.push_back(static_cast<char>(0xFF));
  signed_count.append(255 * 4, '\0');  // what the count read unsigned would need
  EXPECT_NE(message_of("signed.ply", signed_count).find("negative list count"), std::string::npos);
  EXPECT_NE(message_of("floatcount.ply", "ply\nformat ascii 1.0\nelement face 1\n"
                                         "property list float int vertex_indices\nend_header\n3 0 1 2\n")
                .find("floating-point"),
            std::string::npos);
  EXPECT_NE(message_of("listx.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\n"
                                    "property float y\nproperty float z\nend_header\n0 1 2\n")
                .find("without scalar x, y, z"),
            std::string::npos);
}

TEST(PlyRead, EdgeFilesNeitherThrowOddlyNorHang) {
  const std::string dir = test::make_temp_dir("ply-read-edge");
  // Ends right at end_header, no newline: an empty body, not an exception.
  std::ofstream(dir + "/bare.ply", std::ios::binary) << "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\n"
                                                        "property float y\nproperty float z\nend_header";
  EXPECT_EQ(ply_file_problem(dir + "/bare.ply"), "");
  EXPECT_TRUE(read_ply_geometry(dir + "/bare.ply").positions.empty());
  // 2^64 - 1 records of nothing: no bytes, and stepped over at once.
  std::string empty_records = binary_mesh(3, {{0, 1, 2}});
  empty_records.insert(empty_records.find("end_header"), "element nothing 18446744073709551615\n");
  std::ofstream(dir + "/nothing.ply", std::ios::binary) << empty_records;
  ASSERT_EQ(ply_file_problem(dir + "/nothing.ply"), "");
  EXPECT_EQ(read_ply_geometry(dir + "/nothing.ply").triangles.size(), 1u);
}

TEST(ImageConversion, RgbBgrRoundTrip) {
  sdk::ColorImage rgb(4, 3, 3);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 4; ++x)
      for (int c = 0; c < 3; ++c) rgb.at(x, y, c) = static_cast<std::uint8_t>(10 * x + 40 * y + c);
  cv::Mat bgr = to_bgr_mat(rgb.view());
  EXPECT_EQ(bgr.at<cv::Vec3b>(1, 2)[0], rgb.at(2, 1, 2));
  EXPECT_EQ(bgr.at<cv::Vec3b>(1, 2)[2], rgb.at(2, 1, 0));
  sdk::ColorImage back = from_bgr_mat(bgr);
  ASSERT_EQ(back.size(), rgb.size());
  EXPECT_TRUE(std::equal(back.data(), back.data() + back.size(), rgb.data()));
}

}  // namespace
}  // namespace orbeez
