// Datasets: a sequence of frames with one camera and optional ground truth, all converted to one
// convention on load:
//  - colour: RGB uint8 (3 channels) or grey (1 channel) for grey-only sensors (EuRoC, KITTI);
//  - depth: float metres along z, 0 = invalid (dataset depth scales applied here);
//  - poses: T_world_cam in the OpenCV camera convention (x right, y down, z forward), metres;
//    OpenGL/Blender cameras (NeRF transforms.json) are converted by flipping the y and z axes;
//  - timestamps: seconds (EuRoC nanoseconds divided by 1e9; KITTI from times.txt or 10 Hz).
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "orbeez/framework/trajectory.h"
#include "orbeez/sdk/camera.h"
#include "orbeez/sdk/data.h"
#include "orbeez/sdk/image.h"

namespace orbeez {

// Procedural scene generator settings (format: synthetic; see synthetic.h).
struct SyntheticOptions {
  std::uint64_t seed = 7;
  std::size_t frames = 300;
  int width = 320;
  int height = 240;
  double fps = 30.0;
  double fov_x_deg = 70.0;
  // Path shape: "orbit" (a wobbling loop around the room centre that returns to its start,
  // for loop-closure tests) or "sweep" (an open hand-held path that never revisits, for
  // checks that no false loop is found).
  std::string path = "orbit";
  double noise_px = 0.0;  // std-dev of Gaussian image noise in grey levels (0 = clean)
};

// Everything a dataset reader needs from the config's `dataset:` section.
struct DatasetOptions {
  std::string format;      // tum | 7scenes | euroc | kitti | nerf | synthetic | auto
  std::string path;        // dataset root folder
  sdk::SensorType sensor = sdk::SensorType::monocular;  // rgbd loads depth
  std::size_t start = 0;   // first frame (index into the full sequence)
  std::size_t stride = 1;  // take every stride-th frame
  std::size_t max_frames = 0;  // 0 = all
  double depth_scale = 0.0;    // raw depth units per metre; 0 = the format's default
  double max_depth = 0.0;      // metres; larger depths become 0 (invalid); 0 = keep all
  double association_max_dt = 0.02;  // seconds, rgb/depth/ground-truth association (TUM: 20 ms)
  std::optional<sdk::Camera> camera;  // overrides the format's intrinsics
  // Depth registration, for sensors whose depth images come from another camera than the
  // colour images (7-Scenes and raw Kinect v1 recordings: the published intrinsics are the depth
  // camera's and the colour camera has a shorter focal length). When set, each depth pixel is
  // back-projected with these intrinsics, moved into the colour camera by T_color_depth, and
  // written at its colour pixel (nearest pixel, the nearest surface wins); `camera` (or the
  // format's) is then the colour camera, and every consumer gets depth aligned with colour.
  // Ground-truth poses are taken to be the depth camera's (KinectFusion's, as 7-Scenes) and are
  // converted to the colour camera: T_world_color = T_world_depth * T_color_depth^-1.
  std::optional<sdk::Camera> depth_camera;
  sdk::SE3 T_color_depth;  // maps depth-camera points into the colour camera (metres)
  SyntheticOptions synthetic;         // used by format: synthetic
};

// Depth registration (see DatasetOptions::depth_camera): returns `depth` (metres along z of
// `depth_camera`) re-expressed in `color_camera`: z along the colour camera's axis at the colour
// pixels the depth pixels land on, 0 where none lands. Each depth pixel covers the footprint of
// its square (so a colour camera with a longer focal length gets no holes), and where several
// land on one colour pixel the nearest wins (occlusion). Both cameras are treated as pinhole
// (distortion is not applied). Throws std::invalid_argument when `depth` is not depth_camera's size.
sdk::DepthImage register_depth(const sdk::DepthImage& depth, const sdk::Camera& depth_camera,
                               const sdk::SE3& T_color_depth, const sdk::Camera& color_camera);

// One frame with its pixels loaded and owned.
struct LoadedFrame {
  std::uint64_t index = 0;
  double timestamp = 0.0;
  sdk::ColorImage color;
  sdk::DepthImage depth;  // empty for monocular or when the frame has no depth
  std::optional<sdk::SE3> T_world_cam_gt;

  // A view of this frame as the SDK's Frame (valid while this LoadedFrame lives).
  sdk::Frame as_frame(const sdk::Camera& camera) const;
};

class Dataset {
 public:
  virtual ~Dataset() = default;
  virtual std::string name() const = 0;     // e.g. "tum:rgbd_dataset_freiburg3_long_office"
  virtual const sdk::Camera& camera() const = 0;
  virtual std::size_t size() const = 0;     // frames after start/stride/max_frames
  virtual bool has_depth() const = 0;       // true when depth is loaded for frames
  virtual double timestamp(std::size_t i) const = 0;
  // Loads frame i (0 <= i < size()). Throws DatasetError naming the file on a missing or
  // corrupt image. Thread-safe: the realtime loader and the maps' progress evaluations
  // (evaluation.progress_at_s) call it at the same time, so readers keep no mutable state.
  virtual LoadedFrame load(std::size_t i) const = 0;
  // Ground-truth poses (T_world_cam) associated to frames, in frame order; may be empty. Only
  // frames with a ground-truth pose within association_max_dt appear.
  virtual const Trajectory& ground_truth() const = 0;
  // Frame rate in Hz (from timestamps or the dataset's nominal rate).
  virtual double frame_rate() const = 0;
};

struct DatasetError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// Opens a dataset; `format: auto` detects it from the folder's contents. Throws DatasetError
// with one line naming the problem and the fix (missing folder, no frames, unknown format).
std::unique_ptr<Dataset> open_dataset(const DatasetOptions& options);

// Names of the supported formats, for error messages.
std::vector<std::string> dataset_formats();

}  // namespace orbeez
