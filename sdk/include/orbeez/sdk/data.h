// Data exchanged between the host, front ends and maps. Value types; ownership as documented
// per type. Frames are world-fixed right-handed, metres, T_a_b maps b into a (geometry.h).
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "orbeez/sdk/camera.h"
#include "orbeez/sdk/geometry.h"
#include "orbeez/sdk/image.h"
#include "orbeez/sdk/version.h"

ORBEEZ_SDK_NAMESPACE_BEGIN

enum class SensorType : int { monocular = 0, rgbd = 1 };

// One input image (and depth) as the host hands it to Frontend::track. Views are non-owning:
// the host keeps the pixels alive only for the duration of that call, so a front end that
// keeps the images (e.g. to make a keyframe) copies them.
struct Frame {
  std::uint64_t index = 0;   // position in the sequence, 0-based, strictly increasing
  double timestamp = 0.0;    // seconds, same clock as the dataset's ground truth (TUM style)
  Camera camera;             // the dataset's calibration; color (and depth) are camera.width x height
  ColorView color;           // RGB (3 channels) or grey (1 channel)
  DepthView depth;           // metres, 0 = invalid, registered to color; empty for monocular input
  // Ground-truth pose when the dataset has one for this frame, else nullptr. Only for oracle
  // front ends (replay_frontend) and debugging; a real front end must not look at it. Points
  // at host memory valid only during the call, like the views.
  const SE3* T_world_cam_groundtruth = nullptr;
};

// A landmark of a front end's sparse map.
struct SparsePoint {
  std::uint64_t landmark_id = 0;       // unique within the front end's run
  Eigen::Vector3d position_world{0, 0, 0};
  std::array<std::uint8_t, 3> color{{0, 0, 0}};  // RGB
  std::uint32_t observation_count = 0; // keyframes observing it
};

// A keyframe's observation of a landmark at a pixel.
struct Observation {
  std::uint64_t landmark_id = 0;
  Eigen::Vector2f pixel{0, 0};          // raw (distorted) image coordinates, camera.h pixel centres
  Eigen::Vector3d position_world{0, 0, 0};  // landmark position when the keyframe was published
};

// A keyframe as published by a front end. Immutable once published and shared read-only
// between maps as shared_ptr<const Keyframe>; later pose changes arrive as PoseCorrection, never
// by editing the keyframe. The front end creates it (std::make_shared is fine: C++17 new honours
// Eigen's alignment), so the shared_ptr's deleter is code of the front end's library; the host
// re-owns every keyframe it delivers by a holder that keeps that library loaded, so maps may
// keep the pointer as long as they like, even after the front end is destroyed.
struct Keyframe {
  std::uint64_t id = 0;          // unique within the run, increasing in publication order
  std::uint64_t frame_index = 0; // Frame::index it was made from
  double timestamp = 0.0;
  SE3 T_world_cam;               // pose at publication time
  Camera camera;                 // intrinsics of these images (color.width() == camera.width)
  ColorImage color;              // owned copy of the frame's colour image
  DepthImage depth;              // owned copy of the depth (empty for monocular)
  std::vector<Observation> observations;  // sparse points seen in this keyframe
};
using KeyframePtr = std::shared_ptr<const Keyframe>;

// New pose of a published keyframe (from local BA or loop closing): the absolute T_world_cam,
// not a delta. Corrections come in batches; a later batch overrides an earlier one for the same
// id; a correction never precedes the keyframe it names (FrontendOutput delivery order).
struct PoseCorrection {
  std::uint64_t keyframe_id = 0;
  SE3 T_world_cam;
};

// A dense or sparse coloured point cloud (e.g. Map::export_points).
struct PointCloud {
  std::vector<Eigen::Vector3f> positions;            // world frame, metres
  std::vector<std::array<std::uint8_t, 3>> colors;   // RGB; empty or one per position
  std::vector<Eigen::Vector3f> normals;              // unit; empty or one per position
};

// Render a map from any camera and pose.
struct RenderRequest {
  Camera camera;                 // the output images have camera.width x camera.height pixels
  SE3 T_world_cam;
  bool want_color = true;
  bool want_depth = true;
  float max_depth = 0.0f;        // metres; 0 = the map's own bound
};

// Filled by Map::render into a default-constructed result; every non-empty image has the
// request's camera.width x camera.height pixels. A map with nothing to show yet returns ok with
// opacity 0 (or empty images), not an error.

struct RenderResult {
  FloatImage color;    // RGB in [0,1], 3 channels (empty if not requested or not supported)
  DepthImage depth;    // metres along z, 0 = no surface
  FloatImage opacity;  // accumulated alpha in [0,1], 1 channel (may be empty)
};

ORBEEZ_SDK_NAMESPACE_END
