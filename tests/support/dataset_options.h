// Dataset options the tests open beside a run's outputs: the project's synthetic RGB-D sequence
// (the ground truth a run on it rendered or exported) and an RGB-D folder a run wrote
// (`orbeez render --sequence`, TumSequenceWriter). Header-only: include it where the test links
// the framework's datasets.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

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

inline DatasetOptions rgbd_folder(const std::string& path, const std::string& format = "auto") {
  DatasetOptions options;
  options.format = format;
  options.path = path;
  options.sensor = sdk::SensorType::rgbd;
  return options;
}

}  // namespace orbeez::test
