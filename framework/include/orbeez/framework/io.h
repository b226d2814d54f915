// File output helpers: every result file is written to "<path>.tmp-<pid>" and renamed into place,
// so a crash or a full disk never leaves a half-written file under the final name.
#pragma once

#include <functional>
#include <ostream>
#include <string>
#include <vector>

#include <Eigen/Core>

#include <opencv2/core.hpp>

#include "orbeez/sdk/image.h"

namespace orbeez {

// Calls `write(stream)` on a temporary file next to `path`, then renames it to `path`.
// Throws std::runtime_error naming the path (and the OS error) if anything fails; the temporary
// file is removed on failure.
void write_file_atomic(const std::string& path, const std::function<void(std::ostream&)>& write);
void write_text_atomic(const std::string& path, const std::string& contents);
// PNG/JPG by extension via OpenCV (expects BGR order for colour, as cv::imwrite).
void write_image_atomic(const std::string& path, const cv::Mat& image);

// Creates the folder (and parents) and checks it is writable; throws std::runtime_error
// "output folder '...' is not writable: <reason>; <fix>", the fix naming the option the user
// sets (run: output.dir; render, export, compare and synth: --out).
void ensure_writable_dir(const std::string& path, const std::string& fix = "choose another with --set output.dir=...");

// Why the PLY file at `path` is not whole, "" when it is: the header (magic, format, elements,
// properties) must parse and the body hold exactly what it declares (binary_little_endian: every
// record walked, lists included; ascii: a line per record). For files the host copies rather than
// writes (export's sparse.ply and mesh.ply), so a truncated or foreign file is not passed on.
std::string ply_file_problem(const std::string& path);

// A PLY file's geometry, binary little-endian or ASCII, other properties and elements skipped:
// vertex positions (x, y, z of any numeric type) and faces (vertex_indices / vertex_index lists)
// as triangles, polygons fanned around their first corner. Faces must follow the vertices (as
// every writer orders them). List counts must have an integer type. Throws std::runtime_error
// "'<path>' <problem>" for what ply_file_problem reports (a negative or floating-point list count
// among them), vertices without scalar x/y/z, or a face index past the vertices.
struct PlyGeometry {
  std::vector<Eigen::Vector3f> positions;
  std::vector<Eigen::Vector3i> triangles;
};
PlyGeometry read_ply_geometry(const std::string& path);

// Conversions between SDK images (RGB order) and OpenCV matrices (BGR order for colour).
// The returned Mat owns its pixels.
cv::Mat to_bgr_mat(const sdk::ColorView& rgb);       // CV_8UC3 (grey input gives grey->BGR)
cv::Mat to_mat(const sdk::DepthView& depth);          // CV_32FC1
cv::Mat float_rgb_to_bgr_mat(const sdk::FloatImage& rgb);  // CV_32FC3, [0,1]
sdk::ColorImage from_bgr_mat(const cv::Mat& bgr_or_grey);  // CV_8UC3 -> RGB, CV_8UC1 -> grey
sdk::DepthImage depth_from_mat(const cv::Mat& depth_f32);  // CV_32FC1

}  // namespace orbeez
