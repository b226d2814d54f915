#include "orbeez/framework/synthetic.h"

#include <cmath>

#include <opencv2/core.hpp>

#include "orbeez/framework/io.h"
#include "orbeez/framework/tum_writer.h"
#include "synthetic_scene.h"

namespace orbeez {
namespace {
namespace fs = std::filesystem;

// `fix` names where the options came from: the config's dataset.synthetic, or `orbeez synth`'s flags.
void validate(const SyntheticOptions& o, const std::string& fix = "fix dataset.synthetic in the config") {
  const auto fail = [&](const std::string& what) { throw DatasetError("synthetic dataset: " + what + "; " + fix); };
  if (o.frames == 0) fail("frames must be at least 1");
  if (o.width < 8 || o.height < 8) fail("width and height must be at least 8 pixels");
  // A frame is rendered in memory (colour, depth and the renderer's buffers, ~40 bytes a pixel):
  // 16384 a side is 10 GB, beyond that the allocation fails.
  if (o.width > 16384 || o.height > 16384) fail("width and height must be at most 16384 pixels");
  if (!(o.fps > 0.0)) fail("fps must be positive");
  if (!(o.fov_x_deg > 1.0 && o.fov_x_deg < 170.0)) fail("fov_x_deg must be between 1 and 170 degrees");
  if (o.path != "orbit" && o.path != "sweep") fail("path '" + o.path + "' is unknown (use orbit or sweep)");
  if (!(o.noise_px >= 0.0)) fail("noise_px must be >= 0");
}

class SyntheticDataset final : public Dataset {
 public:
  SyntheticDataset(const SyntheticOptions& options, const DatasetOptions& dataset_options)
      : options_((validate(options), options)),
        dataset_options_(dataset_options),
        camera_(dataset_options.camera && dataset_options.camera->valid() ? *dataset_options.camera
                                                                          : synthetic::make_camera(options)),
        scene_(options.seed),
        path_(options),
        renderer_(scene_, camera_) {
    const std::size_t stride = std::max<std::size_t>(1, dataset_options.stride);
    for (std::size_t f = dataset_options.start; f < options.frames; f += stride) {
      if (dataset_options.max_frames && frames_.size() >= dataset_options.max_frames) break;
      frames_.push_back(f);
      ground_truth_.push_back({path_.timestamp(f), path_.pose(f)});
    }
    if (frames_.empty()) {
      throw DatasetError(
          "synthetic dataset: no frames left after start=" + std::to_string(dataset_options.start) + " of " +
          std::to_string(options.frames) + "; lower dataset.start or raise frames");
    }
    name_ = "synthetic:seed=" + std::to_string(options.seed) + ",path=" + options.path;
  }

  std::string name() const override { return name_; }
  const sdk::Camera& camera() const override { return camera_; }
  std::size_t size() const override { return frames_.size(); }
  bool has_depth() const override { return dataset_options_.sensor == sdk::SensorType::rgbd; }
  double timestamp(std::size_t i) const override { return ground_truth_.at(i).timestamp; }
  const Trajectory& ground_truth() const override { return ground_truth_; }
  double frame_rate() const override {
    return options_.fps / static_cast<double>(std::max<std::size_t>(1, dataset_options_.stride));
  }

  LoadedFrame load(std::size_t i) const override {
    if (i >= frames_.size()) {
      throw DatasetError("synthetic dataset: frame " + std::to_string(i) + " out of range (size " +
                         std::to_string(frames_.size()) + ")");
    }
    LoadedFrame frame;
    frame.index = frames_[i];  // full-sequence index, as the file-based readers report it
    frame.timestamp = ground_truth_[i].timestamp;
    frame.T_world_cam_gt = ground_truth_[i].T_world_cam;
    renderer_.render(ground_truth_[i].T_world_cam, &frame.color, has_depth() ? &frame.depth : nullptr);
    synthetic::add_image_noise(frame.color, options_.noise_px, options_.seed, frames_[i]);
    if (has_depth() && dataset_options_.max_depth > 0.0) {
      float* d = frame.depth.data();
      for (std::size_t k = 0; k < frame.depth.size(); ++k) {
        if (d[k] > dataset_options_.max_depth) d[k] = 0.0f;
      }
    }
    return frame;
  }

 private:
  SyntheticOptions options_;
  DatasetOptions dataset_options_;
  sdk::Camera camera_;
  synthetic::Scene scene_;
  synthetic::CameraPath path_;
  synthetic::Renderer renderer_;
  std::vector<std::size_t> frames_;  // indices into the full sequence
  Trajectory ground_truth_;
  std::string name_;
};

}  // namespace

std::unique_ptr<Dataset> make_synthetic_dataset(const SyntheticOptions& options,
                                                const DatasetOptions& dataset_options) {
  return std::make_unique<SyntheticDataset>(options, dataset_options);
}

void write_synthetic_sequence(const SyntheticOptions& options, const std::string& out_dir,
                              const std::function<void(std::size_t, std::size_t)>& progress) {
  DatasetOptions dataset_options;
  dataset_options.format = "synthetic";
  dataset_options.sensor = sdk::SensorType::rgbd;
  validate(options, "fix the option of orbeez synth (--frames, --width, --height, --fps, --path, --noise)");
  const SyntheticDataset dataset(options, dataset_options);
  TumSequenceWriter writer(out_dir, "the synthetic sequence", "choose another with --out");
  const std::size_t total = dataset.size();
  for (std::size_t i = 0; i < total; ++i) {
    const LoadedFrame frame = dataset.load(i);
    writer.add(frame.timestamp, to_bgr_mat(frame.color.view()), frame.depth.view(), *frame.T_world_cam_gt);
    if (progress) progress(i + 1, total);
  }
  writer.finish(dataset.camera(), "Intrinsics of the synthetic sequence '" + dataset.name() + "'.");
}

}  // namespace orbeez
