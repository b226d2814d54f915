// The project's synthetic RGB-D sequence as a dataset to open beside a run's outputs (the ground
// truth that a run on it rendered or exported), for the integration tests.
#pragma once

#include <cstddef>
#include <cstdint>

#include "orbeez/framework/dataset.h"

namespace orbeez::test {

inline DatasetOptions synthetic_rgbd(std::uint64_t seed, std::size_t frames, int width, int height) {
  DatasetOptions options;
  options.format = "synthetic";
  options.sensor = sdk::SensorType::rgbd;
  options.synthetic.seed = seed;
  options.synthetic.frames = frames;
  options.synthetic.width = width;
  options.synthetic.height = height;
  return options;
}

}  // namespace orbeez::test
