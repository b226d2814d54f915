// Timestamped camera trajectories and their file formats.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "orbeez/sdk/geometry.h"

namespace orbeez {

struct StampedPose {
  double timestamp = 0.0;  // seconds
  sdk::SE3 T_world_cam;
};

using Trajectory = std::vector<StampedPose>;

enum class TrajectoryFormat { tum, euroc_csv, kitti };

// Writes "timestamp tx ty tz qx qy qz qw" lines (TUM RGB-D format), atomically.
// Throws std::runtime_error with a one-line message on failure.
void write_trajectory_tum(const std::string& path, const Trajectory& trajectory);

// Reads TUM ("#" comments allowed), EuRoC csv (timestamp in ns, position, quaternion w x y z)
// or KITTI (12 numbers per line, row-major 3x4 T_world_cam; timestamps = line index / rate,
// or taken from `kitti_times` when given). The format is detected from the content when
// `format` is empty. Throws std::runtime_error naming the file and line on malformed input.
Trajectory read_trajectory(const std::string& path, std::optional<TrajectoryFormat> format = std::nullopt,
                           const std::vector<double>* kitti_times = nullptr);

}  // namespace orbeez
