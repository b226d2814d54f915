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


// Dataset that renders frames on demand (format: synthetic).
std::unique_ptr<Dataset> make_synthetic_dataset(const SyntheticOptions& options,
                                                const DatasetOptions& dataset_options);

// Writes the sequence in TUM RGB-D layout (rgb/, depth/ 16-bit png scaled by 5000, rgb.txt,
// depth.txt, groundtruth.txt) plus camera.yaml with the intrinsics, atomically per file.
// `progress(done, total)` is called after each frame when set.
void write_synthetic_sequence(const SyntheticOptions& options, const std::string& out_dir,
                              const std::function<void(std::size_t, std::size_t)>& progress = {});

}  // namespace orbeez
