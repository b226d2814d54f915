// Deterministic procedural indoor scene rendered by ray casting: a textured room with objects,
// seen by a pinhole camera moving on a smooth hand-held-like path. Exact colour, depth and
// poses make it both the README demo's data and the ground truth of tests.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "orbeez/framework/dataset.h"

namespace orbeez {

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
  double noise_px = 0.0;  // std-dev of Gaussian image noise (0 = clean)
};

// Dataset that renders frames on demand (format: synthetic).
std::unique_ptr<Dataset> make_synthetic_dataset(const SyntheticOptions& options,
                                                const DatasetOptions& dataset_options);

// Writes the sequence in TUM RGB-D layout (rgb/, depth/ 16-bit png scaled by 5000, rgb.txt,
// depth.txt, groundtruth.txt) plus camera.yaml with the intrinsics, atomically per file.
// `progress(done, total)` is called after each frame when set.
void write_synthetic_sequence(const SyntheticOptions& options, const std::string& out_dir,
                              const std::function<void(std::size_t, std::size_t)>& progress = {});

}  // namespace orbeez
