// Shared machinery of the file-based dataset readers (internal to orbeez_dataset): each format
// parses its folder into a SequenceSpec (frame files, camera, ground truth), and one Dataset
// implementation applies the options (selection, depth scale, camera override) and loads pixels.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "orbeez/framework/dataset.h"

namespace orbeez::dataset_detail {

enum class ColorMode { rgb, grey };

struct FrameRecord {
  double timestamp = 0.0;
  std::string color_path;
  std::string depth_path;  // empty when the frame has no depth
  std::optional<sdk::SE3> T_world_cam_gt;
};

struct SequenceSpec {
  std::string name;  // "format:folder"
  sdk::Camera camera;
  std::vector<FrameRecord> frames;  // the full sequence, before start/stride/max_frames
  ColorMode color_mode = ColorMode::rgb;
  double default_depth_scale = 0.0;  // raw units per metre; 0 when the format has no depth
  // Raw depth values meaning "no measurement" besides 0 (7-Scenes writes 65535).
  std::optional<std::uint16_t> depth_invalid_raw;
  double nominal_rate = 0.0;  // Hz; used when timestamps cannot give one
  // Colour images larger than the camera are resized to it (ScanNet colour vs depth size).
  bool resize_color_to_camera = false;
};

// Builds the dataset from a parsed folder and the user's options.
std::unique_ptr<Dataset> make_sequence_dataset(SequenceSpec spec, const DatasetOptions& options);

// Format readers: parse options.path into a SequenceSpec. Throw DatasetError.
SequenceSpec read_tum(const DatasetOptions& options);
SequenceSpec read_7scenes(const DatasetOptions& options);
SequenceSpec read_euroc(const DatasetOptions& options);
SequenceSpec read_kitti(const DatasetOptions& options);
SequenceSpec read_nerf(const DatasetOptions& options);
SequenceSpec read_replica(const DatasetOptions& options);
SequenceSpec read_scannet(const DatasetOptions& options);

// --- helpers shared by the readers ---

bool is_directory(const std::string& path);
bool is_file(const std::string& path);
std::string join_path(const std::string& a, const std::string& b);
std::string folder_name(const std::string& path);     // last component, trailing '/' ignored
std::string read_text_file(const std::string& path);  // throws DatasetError naming the file
std::string trim(const std::string& s);
std::string to_lower(std::string s);
std::vector<std::string> split_whitespace(const std::string& line);
// Parses a number or throws DatasetError "<file> line <n>: ...".
double parse_double(const std::string& text, const std::string& file, std::size_t line);
// All whitespace/comma-separated numbers of a text file (e.g. a 4x4 matrix file).
std::vector<double> read_numbers(const std::string& path);
// A 4x4 row-major camera-to-world matrix file; nullopt when it holds non-finite values
// (ScanNet and 7-Scenes mark lost tracking with inf/nan). Throws on a wrong count.
std::optional<sdk::SE3> read_pose_matrix_file(const std::string& path);

// Pairs every a[i] with the nearest unused b[j] with |a - b| <= max_dt, greedily in order of
// increasing difference (TUM's associate.py). Returns, for every a, the index into b or -1.
// Both inputs must be sorted increasingly.
std::vector<long> associate_timestamps(const std::vector<double>& a, const std::vector<double>& b,
                                       double max_dt);

// The camera of a camera.yaml as written by the synthetic generator (and depth_scale, if set).
struct CameraFile {
  sdk::Camera camera;
  double depth_scale = 0.0;
};
CameraFile read_camera_yaml(const std::string& path);

// cv::imread(IMREAD_UNCHANGED); throws DatasetError "<what> '<path>' does not exist / cannot be decoded".
cv::Mat read_image(const std::string& path, const std::string& what);

// Reads only the size of an image file (by decoding it); throws DatasetError naming the file.
void image_size(const std::string& path, int& width, int& height);

}  // namespace orbeez::dataset_detail
