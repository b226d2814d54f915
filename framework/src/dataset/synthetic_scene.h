// Private parts of the synthetic data generator: the procedural scene (room + objects with
// world-fixed textures), its ray caster and the camera path. Everything is a pure function of the
// seed, so two runs (or two machines) produce the same bytes.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "orbeez/framework/dataset.h"
#include "orbeez/sdk/camera.h"
#include "orbeez/sdk/geometry.h"
#include "orbeez/sdk/image.h"

namespace orbeez::synthetic {

// World frame: x right, y down (gravity along +y), z forward, so the identity pose looks
// horizontally along +z. The room is the box |x| <= 3, |y| <= 1.5, |z| <= 2.5 (floor at y = 1.5).
inline constexpr double kRoomHalfX = 3.0;
inline constexpr double kRoomHalfY = 1.5;
inline constexpr double kRoomHalfZ = 2.5;
// Camera positions stay inside |x| <= kCameraHalfX, |z| <= kCameraHalfZ; objects keep clear of
// that region by kObjectClearance so no view starts inside or right in front of an object.
inline constexpr double kCameraHalfX = 1.4;
inline constexpr double kCameraHalfZ = 1.1;
inline constexpr double kObjectClearance = 0.45;
// TUM-style clock of the generated sequences.
inline constexpr double kFirstTimestamp = 1000.0;

enum class Pattern { stickers, bricks, tiles, panels, stripes };

struct Material {
  Pattern pattern = Pattern::stickers;
  std::uint64_t salt = 0;                   // seeds every hashed texture detail of this material
  Eigen::Vector3d ground_a{0.5, 0.5, 0.5};  // noise-blended base colours
  Eigen::Vector3d ground_b{0.5, 0.5, 0.5};
  Eigen::Vector3d accent{0.2, 0.2, 0.2};   // mortar, grout, frames
  std::array<Eigen::Vector3d, 6> palette;  // sticker / poster colours
  double scale = 0.3;                      // main cell of the pattern, metres
  double sticker_cell = 0.3;               // coarse sticker grid, metres (a finer grid uses 0.4 of it)
  double sticker_density = 0.5;            // fraction of cells carrying a sticker
  double poster_density = 0.0;             // fraction of ~1.2 m cells carrying a poster (walls)
};

enum class Shape { box, sphere, cylinder };

struct Object {
  Shape shape = Shape::box;
  Eigen::Vector3d centre{0, 0, 0};
  Eigen::Vector3d half_extent{0.5, 0.5, 0.5};  // box; sphere/cylinder: x = radius, y = half height
  double yaw = 0.0;                            // box rotation about the world y axis, radians
  double cos_yaw = 1.0, sin_yaw = 0.0;         // of yaw, precomputed (the ray caster's hot loop needs them)
  int material = 0;
};

struct Hit {
  double t = 0.0;                   // ray parameter: point = origin + t * direction
  Eigen::Vector3d normal{0, 0, 0};  // unit, world frame, fixed per surface (not flipped to the viewer)
  double u = 0.0, v = 0.0;          // surface coordinates in metres
  int material = 0;
  std::uint64_t face_salt = 0;  // distinguishes the faces sharing a material
};

class Scene {
 public:
  explicit Scene(std::uint64_t seed);

  // Nearest surface along origin + t * direction (t > 0); the camera is inside the room, so
  // there is always one. `direction` need not be unit length.
  Hit intersect(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction) const;
  // Lambertian colour (RGB in [0, 1]) of a hit: world-fixed albedo times fixed lighting.
  Eigen::Vector3d shade(const Hit& hit) const;

  const std::vector<Object>& objects() const { return objects_; }

 private:
  Eigen::Vector3d albedo(const Material& material, std::uint64_t face_salt, double u, double v) const;

  std::vector<Material> materials_;  // 0..5: walls +x, -x, +z, -z, floor, ceiling; then objects
  std::vector<Object> objects_;
};

// Smooth hand-held-like camera path (see synthetic.h for the two shapes).
class CameraPath {
 public:
  explicit CameraPath(const SyntheticOptions& options);
  sdk::SE3 pose(std::size_t frame) const;  // T_world_cam
  double timestamp(std::size_t frame) const { return kFirstTimestamp + frame / fps_; }

 private:
  struct Wobble {
    double amplitude = 0.0;
    double cycles = 0.0;  // whole cycles over the sequence, so an orbit closes exactly
    double phase = 0.0;
    double at(double s) const;
  };
  double wobble_sum(const std::array<Wobble, 2>& terms, double s) const;

  bool orbit_ = true;
  std::size_t frames_ = 1;
  double fps_ = 30.0;
  // Both shapes run along an ellipse around the room centre (radii 1.25 x 0.95 m at scale 1)
  // with the camera looking outward, turned into the direction of travel.
  double start_angle_ = 0.0;
  double direction_ = 1.0;  // +1 or -1: sense of travel
  // Orbit: constant scale, whole laps.
  double orbit_scale_ = 1.0;
  double orbit_laps_ = 1.0;
  // Sweep: an open spiral arc (at most 3/4 of a turn) whose scale grows from 0.55 to 1, so
  // neither the positions nor the viewing directions repeat.
  double sweep_arc_ = 0.0;  // radians
  std::array<Wobble, 2> radial_, height_, yaw_, pitch_, roll_;
};

// Pinhole camera of the options (square pixels, principal point at the image centre).
sdk::Camera make_camera(const SyntheticOptions& options);

// Renders colour (2x2 supersampled) and z-depth (centre ray) for one pose. The normalised ray
// coordinates of every sample are precomputed once for the camera.
class Renderer {
 public:
  Renderer(const Scene& scene, const sdk::Camera& camera);
  // Either output may be null. Rows are split over a few threads; the result does not depend on
  // the thread count.
  void render(const sdk::SE3& T_world_cam, sdk::ColorImage* color, sdk::DepthImage* depth) const;

 private:
  const Scene& scene_;
  sdk::Camera camera_;
  std::vector<Eigen::Vector2f> rays_;  // per pixel: centre sample, then 4 colour samples
};

// Adds zero-mean Gaussian noise of `sigma` grey levels, seeded by (seed, frame).
void add_image_noise(sdk::ColorImage& image, double sigma, std::uint64_t seed, std::size_t frame);

}  // namespace orbeez::synthetic
