// Sparse points from colour alone at known poses: ORB features of each keyframe matched to the
// features of the last few keyframes along the epipolar lines the poses give, and triangulated.
//
// Why: replay_frontend's other source of points, the depth image, is the sensor's geometry. Maps
// that seed or boost from sparse points (nerf_map's ray-casting triangulation, paper Sec. IV-C)
// then measure the sensor, not the method. These points are what a feature-based front end with
// perfect poses would hand over, so a replay run with them is colour-only end to end.
//
// Per new keyframe K and each earlier keyframe J of the window (newest first):
//  1. Candidates: features of J whose pyramid octave is within one of K's feature and whose
//     epipolar line in K (E = [t]x R from J to K, the known relative pose) passes within
//     max_epipolar_px x 1.2^octave of it.
//  2. Match: the candidate with the smallest Hamming distance, if <= max_hamming and < ratio x
//     the second smallest among the candidates (a repeated texture along the line is refused);
//     a feature of J goes to at most one feature of K (the closest).
//  3. A feature of J that already belongs to a landmark adds K as a view of it, if the landmark
//     re-triangulated from all its views still projects within max_error_px x 1.2^octave into
//     every one of them; otherwise a new landmark is triangulated from the two rays and kept if
//     it lies in front of both cameras, within that error in both, and the rays meet at
//     >= min_parallax_deg.
// A landmark is published (handed to the maps) once min_views keyframes see it, and published
// again, same id, each time a further view moves it. Positions: the least-squares point of the
// viewing rays (sum of squared perpendicular distances; for two rays the midpoint of their
// closest approach), finished by Gauss-Newton steps on the reprojection errors.
//
// Threads: one instance is used by one thread at a time (the tracking thread). OpenCV's ORB
// detector may use OpenCV's own thread pool (cv::getNumThreads), which pipeline.threads does not
// bound.
// Units: metres, pixels; poses T_world_cam map camera points into the world.
#pragma once

#include <array>
#include <cstdint>
#include <deque>
#include <vector>

#include "orbeez/sdk/orbeez_sdk.h"

namespace replay {

struct TriangulatorOptions {
  int features = 2000;            // ORB features per keyframe (OpenCV's detector, 8 levels, 1.2)
  int window = 4;                 // earlier keyframes each new one is matched against
  int min_views = 3;              // keyframes that must see a landmark before it is published
  double max_epipolar_px = 2.0;   // distance to the epipolar line at octave 0
  double max_error_px = 2.0;      // reprojection error at octave 0, in every view
  double min_parallax_deg = 1.0;  // angle between the two rays that create a landmark
  int max_hamming = 50;           // of 256 descriptor bits
  double ratio = 0.8;             // best / second-best Hamming distance among the candidates
};

// A landmark as handed to the maps: new (first publication) or moved by a further view.
struct TriangulatedPoint {
  std::uint64_t id = 0;  // the caller's landmark id, fixed at first publication
  Eigen::Vector3d position_world{0, 0, 0};
  std::array<std::uint8_t, 3> color{{0, 0, 0}};
  std::uint32_t views = 0;
  bool first_publication = false;
};

// One published landmark seen in the keyframe just added, for its Keyframe::observations.
struct KeyframeObservation {
  std::uint64_t id = 0;
  Eigen::Vector2f pixel{0, 0};
  Eigen::Vector3d position_world{0, 0, 0};
};

class PointTriangulator {
 public:
  explicit PointTriangulator(const TriangulatorOptions& options) : options_(options) {}

  // Adds a keyframe: `camera` is the colour camera the pixels follow (intrinsics, distortion),
  // `color` RGB or grey. Appends the landmarks published or moved by it to `points` (ids taken
  // from `next_id`, which it advances) and this keyframe's views of published landmarks to
  // `observations`. Throws cv::Exception only on an OpenCV failure (the caller turns it into a
  // Status).
  void add_keyframe(const orbeez::sdk::SE3& T_world_cam, const orbeez::sdk::Camera& camera,
                    const orbeez::sdk::ColorView& color, std::uint64_t& next_id, std::vector<TriangulatedPoint>& points,
                    std::vector<KeyframeObservation>& observations);

  // Landmarks (published or not) that a keyframe of the window sees: the ones that can still
  // gain views.
  std::size_t landmarks() const { return active_.size(); }
  std::size_t published() const { return published_; }
  std::size_t memory_bytes() const;

 private:
  using Descriptor = std::array<std::uint64_t, 4>;
  // Every keyframe ever added (a landmark's views outlive the window, and a re-triangulation
  // needs their poses): ~230 bytes each.
  struct KeyframePose {
    orbeez::sdk::SE3 T_world_cam, T_cam_world;
    orbeez::sdk::Camera camera;
  };
  struct View {
    std::uint32_t keyframe = 0;  // index into poses_
    std::int32_t octave = 0;
    Eigen::Vector2f pixel{0, 0};
  };
  struct Landmark {
    Eigen::Vector3d position{0, 0, 0};
    std::array<std::uint8_t, 3> color{{0, 0, 0}};
    std::vector<View> views;
    bool published = false;
    std::uint64_t id = 0;
  };
  // The features of the keyframes still matched against (the window).
  struct KeyframeFeatures {
    std::uint32_t keyframe = 0;  // index into poses_
    std::vector<View> features;  // pixel and octave of each feature
    std::vector<Eigen::Vector3d> rays;  // (x, y, 1): undistorted normalised coordinates
    std::vector<Descriptor> descriptors;
    std::vector<std::int64_t> landmark;  // index into landmarks_, -1 for none
  };

  void match_pair(KeyframeFeatures& newer, KeyframeFeatures& older, const orbeez::sdk::ColorView& newer_color,
                  std::vector<std::size_t>& touched);
  // Least-squares point of the views' rays; false when they are (nearly) parallel.
  bool triangulate(const std::vector<View>& views, Eigen::Vector3d& point) const;
  // In front of the view's camera and within the reprojection error bound.
  bool consistent(const Eigen::Vector3d& point, const View& view) const;

  TriangulatorOptions options_;
  std::vector<KeyframePose> poses_;
  std::deque<KeyframeFeatures> window_;  // newest last; at most options_.window + 1
  std::vector<Landmark> landmarks_;  // slots; those in free_ are unused
  std::vector<std::size_t> active_;  // slots of landmarks some keyframe of the window sees
  std::vector<std::size_t> free_;
  std::size_t published_ = 0;
};

}  // namespace replay
