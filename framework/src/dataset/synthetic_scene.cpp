#include "synthetic_scene.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <thread>

#include "orbeez/framework/parallel.h"

namespace orbeez::synthetic {
namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kInf = std::numeric_limits<double>::infinity();
// Hits closer than this are the surface a ray starts on (never happens for camera rays, which
// start in free space, but keeps the tests robust).
constexpr double kMinT = 1e-6;
// Camera path ellipse (metres at scale 1) and the sweep's starting scale.
constexpr double kEllipseX = 1.25;
constexpr double kEllipseZ = 0.95;
constexpr double kSweepStartScale = 0.55;

double deg(double degrees) { return degrees * kPi / 180.0; }

// splitmix64 finaliser: a strong 64-bit mix, so hashed lattice values look independent.
std::uint64_t mix64(std::uint64_t x) {
  x ^= x >> 30;
  x *= 0xbf58476d1ce4e5b9ULL;
  x ^= x >> 27;
  x *= 0x94d049bb133111ebULL;
  x ^= x >> 31;
  return x;
}

std::uint64_t hash_cell(std::uint64_t salt, std::int64_t i, std::int64_t j) {
  // One finaliser round suffices: the odd multipliers already spread i and j over all bits.
  return mix64(salt + static_cast<std::uint64_t>(i) * 0x9E3779B97F4A7C15ULL +
               static_cast<std::uint64_t>(j) * 0xC2B2AE3D27D4EB4FULL);
}

// [0, 1) from the top 53 bits.
double unit_of(std::uint64_t h) { return static_cast<double>(h >> 11) * (1.0 / 9007199254740992.0); }

// k-th independent value derived from one hash.
double unit_of(std::uint64_t h, int k) {
  return unit_of(mix64(h + static_cast<std::uint64_t>(k) * 0x9E3779B97F4A7C15ULL));
}

// Random numbers from an explicitly seeded engine. The conversions are written out here rather
// than taken from <random>'s distributions, whose algorithms differ between standard libraries;
// mt19937_64's output sequence itself is fixed by the standard.
class SeededRandom {
 public:
  explicit SeededRandom(std::uint64_t seed) : engine_(seed) {}
  double uniform(double lo, double hi) { return lo + (hi - lo) * unit_of(engine_()); }
  int below(int n) { return static_cast<int>(unit_of(engine_()) * n); }
  double sign() { return unit_of(engine_()) < 0.5 ? -1.0 : 1.0; }

 private:
  std::mt19937_64 engine_;
};

double smooth(double t) { return t * t * (3.0 - 2.0 * t); }

// Value noise on the unit lattice, in [0, 1].
double value_noise(double x, double y, std::uint64_t salt) {
  const double fx = std::floor(x), fy = std::floor(y);
  const auto i = static_cast<std::int64_t>(fx), j = static_cast<std::int64_t>(fy);
  const double sx = smooth(x - fx), sy = smooth(y - fy);
  const double a = unit_of(hash_cell(salt, i, j)), b = unit_of(hash_cell(salt, i + 1, j));
  const double c = unit_of(hash_cell(salt, i, j + 1)), d = unit_of(hash_cell(salt, i + 1, j + 1));
  return (a + (b - a) * sx) + ((c + (d - c) * sx) - (a + (b - a) * sx)) * sy;
}

// Octaves of value noise from `cell` metres down, normalised to [0, 1] with its contrast
// stretched (a plain sum clusters around 0.5).
double fractal_noise(double u, double v, std::uint64_t salt, double cell, int octaves) {
  double sum = 0.0, norm = 0.0, amplitude = 1.0;
  for (int k = 0; k < octaves; ++k) {
    sum += amplitude * value_noise(u / cell, v / cell, salt + static_cast<std::uint64_t>(k));
    norm += amplitude;
    amplitude *= 0.55;
    cell *= 0.5;
  }
  return std::clamp((sum / norm - 0.5) * 2.2 + 0.5, 0.0, 1.0);
}

Eigen::Vector3d hsv(double h, double s, double v) {
  h = (h - std::floor(h)) * 6.0;
  const int sector = static_cast<int>(h) % 6;
  const double f = h - std::floor(h);
  const double p = v * (1 - s), q = v * (1 - s * f), t = v * (1 - s * (1 - f));
  switch (sector) {
    case 0: return {v, t, p};
    case 1: return {q, v, p};
    case 2: return {p, v, t};
    case 3: return {p, q, v};
    case 4: return {t, p, v};
    default: return {v, p, q};
  }
}

Material make_material(SeededRandom& rng, Pattern pattern, double scale, double sticker_cell,
                       double sticker_density, double poster_density) {
  Material m;
  m.pattern = pattern;
  m.salt = mix64(static_cast<std::uint64_t>(rng.uniform(0.0, 1.0) * 9007199254740992.0) + 1);
  const double ground_hue = rng.uniform(0.0, 1.0);
  m.ground_a = hsv(ground_hue, rng.uniform(0.1, 0.45), rng.uniform(0.45, 0.65));
  m.ground_b = hsv(ground_hue + rng.uniform(-0.12, 0.12), rng.uniform(0.15, 0.5), rng.uniform(0.6, 0.85));
  m.accent = hsv(rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.3), rng.uniform(0.12, 0.3));
  const double palette_hue = rng.uniform(0.0, 1.0);
  for (std::size_t k = 0; k < m.palette.size(); ++k) {
    // Alternate dark and bright entries so neighbouring stickers always contrast.
    const bool dark = k % 2 == 0;
    m.palette[k] = hsv(palette_hue + k / 6.0 + rng.uniform(-0.05, 0.05), rng.uniform(0.45, 0.95),
                       dark ? rng.uniform(0.1, 0.35) : rng.uniform(0.75, 0.97));
  }
  m.scale = scale;
  m.sticker_cell = sticker_cell;
  m.sticker_density = sticker_density;
  m.poster_density = poster_density;
  return m;
}

// One grid of randomly placed rectangles, discs, checkers and frames; each cell draws at most
// one sticker, kept inside the cell, so only that cell's hash is needed per point.
void apply_stickers(double u, double v, std::uint64_t salt, double cell, double density, const Material& m,
                    Eigen::Vector3d& colour) {
  const double x = u / cell + unit_of(salt, 1), y = v / cell + unit_of(salt, 2);
  const double fx = std::floor(x), fy = std::floor(y);
  const std::uint64_t h = hash_cell(salt, static_cast<std::int64_t>(fx), static_cast<std::int64_t>(fy));
  if (unit_of(h) >= density) return;
  const double w = 0.3 + 0.6 * unit_of(h, 1), ht = 0.3 + 0.6 * unit_of(h, 2);
  const double lx = (x - fx - (1.0 - w) * unit_of(h, 3)) / w;
  const double ly = (y - fy - (1.0 - ht) * unit_of(h, 4)) / ht;
  if (lx < 0.0 || lx >= 1.0 || ly < 0.0 || ly >= 1.0) return;
  const std::size_t first = static_cast<std::size_t>(unit_of(h, 5) * 6.0) % 6;
  const Eigen::Vector3d& a = m.palette[first];
  const Eigen::Vector3d& b = m.palette[(first + 1 + 2 * static_cast<std::size_t>(unit_of(h, 6) * 2.0)) % 6];
  const double kind = unit_of(h, 7);
  if (kind < 0.4) {
    colour = a;
  } else if (kind < 0.65) {
    const int n = unit_of(h, 8) < 0.5 ? 2 : 3;
    const int parity = (static_cast<int>(lx * n) + static_cast<int>(ly * n)) & 1;
    colour = parity ? a : b;
  } else if (kind < 0.85) {
    const double dx = lx - 0.5, dy = ly - 0.5;
    if (dx * dx + dy * dy < 0.25) colour = a;
  } else {
    const bool border = lx < 0.22 || lx > 0.78 || ly < 0.22 || ly > 0.78;
    colour = border ? a : b;
  }
}

// Large framed "paintings" made of irregular coloured blocks: strong corners at a coarse scale.
void apply_posters(double u, double v, std::uint64_t salt, double density, const Material& m,
                   Eigen::Vector3d& colour) {
  constexpr double cell = 1.2;
  const double x = u / cell + unit_of(salt, 1), y = v / cell + unit_of(salt, 2);
  const double fx = std::floor(x), fy = std::floor(y);
  const std::uint64_t h = hash_cell(salt, static_cast<std::int64_t>(fx), static_cast<std::int64_t>(fy));
  if (unit_of(h) >= density) return;
  const double w = 0.45 + 0.4 * unit_of(h, 1), ht = 0.4 + 0.45 * unit_of(h, 2);
  const double lx = (x - fx - (1.0 - w) * unit_of(h, 3)) / w;
  const double ly = (y - fy - (1.0 - ht) * unit_of(h, 4)) / ht;
  if (lx < 0.0 || lx >= 1.0 || ly < 0.0 || ly >= 1.0) return;
  const double frame = 0.04;
  if (lx < frame || lx > 1.0 - frame || ly < frame || ly > 1.0 - frame) {
    colour = m.accent * 0.6;
    return;
  }
  // Warp the block grid so blocks have unequal sizes.
  const int nx = 3 + static_cast<int>(unit_of(h, 5) * 3), ny = 2 + static_cast<int>(unit_of(h, 6) * 3);
  const double wx = lx + 0.12 * std::sin(lx * 7.0 + 6.0 * unit_of(h, 7));
  const double wy = ly + 0.12 * std::sin(ly * 5.0 + 6.0 * unit_of(h, 8));
  const double bx = wx * nx, by = wy * ny;
  const double ex = bx - std::floor(bx), ey = by - std::floor(by);
  if (ex < 0.04 || ey < 0.05) {
    colour = m.accent * 0.4;
    return;
  }
  const std::uint64_t block = hash_cell(h, static_cast<std::int64_t>(bx), static_cast<std::int64_t>(by));
  colour = m.palette[static_cast<std::size_t>(unit_of(block) * 6.0) % 6];
}

Eigen::Vector3d lerp(const Eigen::Vector3d& a, const Eigen::Vector3d& b, double t) { return a + (b - a) * t; }

// Footprint of an object in the floor plane, for the layout's overlap checks.
struct Footprint {
  double x0, x1, z0, z1;
  bool overlaps(const Footprint& o, double gap) const {
    return x0 < o.x1 + gap && o.x0 < x1 + gap && z0 < o.z1 + gap && o.z0 < z1 + gap;
  }
};

Footprint footprint_of(const Object& o) {
  double ex = o.half_extent.x(), ez = o.half_extent.x();
  if (o.shape == Shape::box) {
    const double c = std::abs(std::cos(o.yaw)), s = std::abs(std::sin(o.yaw));
    ex = c * o.half_extent.x() + s * o.half_extent.z();
    ez = s * o.half_extent.x() + c * o.half_extent.z();
  }
  return {o.centre.x() - ex, o.centre.x() + ex, o.centre.z() - ez, o.centre.z() + ez};
}

bool intersect_box(const Object& o, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, Hit& hit) {
  const double c = o.cos_yaw, s = o.sin_yaw;
  // World -> box frame: inverse yaw about y.
  const Eigen::Vector3d rel = origin - o.centre;
  const Eigen::Vector3d lo(c * rel.x() - s * rel.z(), rel.y(), s * rel.x() + c * rel.z());
  const Eigen::Vector3d ld(c * dir.x() - s * dir.z(), dir.y(), s * dir.x() + c * dir.z());
  double t_near = -kInf, t_far = kInf;
  int axis = -1;
  for (int a = 0; a < 3; ++a) {
    const double h = o.half_extent[a];
    if (ld[a] == 0.0) {
      if (std::abs(lo[a]) > h) return false;
      continue;
    }
    double t0 = (-h - lo[a]) / ld[a], t1 = (h - lo[a]) / ld[a];
    if (t0 > t1) std::swap(t0, t1);
    if (t0 > t_near) {
      t_near = t0;
      axis = a;
    }
    t_far = std::min(t_far, t1);
    if (t_near > t_far) return false;
  }
  if (axis < 0 || t_near <= kMinT || t_near >= hit.t) return false;
  const double sign = ld[axis] > 0 ? -1.0 : 1.0;
  Eigen::Vector3d ln = Eigen::Vector3d::Zero();
  ln[axis] = sign;
  const Eigen::Vector3d lp = lo + t_near * ld + o.half_extent;  // corner-relative, world-fixed
  hit.t = t_near;
  hit.normal = Eigen::Vector3d(c * ln.x() + s * ln.z(), ln.y(), -s * ln.x() + c * ln.z());
  hit.material = o.material;
  hit.face_salt = static_cast<std::uint64_t>(axis * 2 + (sign > 0 ? 1 : 0) + 1) * 0x51ED27ULL;
  if (axis == 0) {
    hit.u = lp.z(), hit.v = lp.y();
  } else if (axis == 1) {
    hit.u = lp.x(), hit.v = lp.z();
  } else {
    hit.u = lp.x(), hit.v = lp.y();
  }
  return true;
}

bool intersect_sphere(const Object& o, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, Hit& hit) {
  const double r = o.half_extent.x();
  const Eigen::Vector3d oc = origin - o.centre;
  const double a = dir.squaredNorm(), b = oc.dot(dir), c = oc.squaredNorm() - r * r;
  const double disc = b * b - a * c;
  if (disc < 0.0) return false;
  const double t = (-b - std::sqrt(disc)) / a;
  if (t <= kMinT || t >= hit.t) return false;
  const Eigen::Vector3d n = (oc + t * dir) / r;
  hit.t = t;
  hit.normal = n;
  hit.material = o.material;
  hit.face_salt = 0;
  hit.u = r * std::atan2(n.z(), n.x());
  hit.v = r * std::asin(std::clamp(n.y(), -1.0, 1.0));
  return true;
}

bool intersect_cylinder(const Object& o, const Eigen::Vector3d& origin, const Eigen::Vector3d& dir,
                        Hit& hit) {
  const double r = o.half_extent.x(), half_height = o.half_extent.y();
  const double ox = origin.x() - o.centre.x(), oz = origin.z() - o.centre.z();
  bool found = false;
  const double a = dir.x() * dir.x() + dir.z() * dir.z();
  if (a > 0.0) {
    const double b = ox * dir.x() + oz * dir.z(), c = ox * ox + oz * oz - r * r;
    const double disc = b * b - a * c;
    if (disc >= 0.0) {
      const double t = (-b - std::sqrt(disc)) / a;
      const double y = origin.y() + t * dir.y() - o.centre.y();
      if (t > kMinT && t < hit.t && std::abs(y) <= half_height) {
        const double nx = (ox + t * dir.x()) / r, nz = (oz + t * dir.z()) / r;
        hit.t = t;
        hit.normal = Eigen::Vector3d(nx, 0.0, nz);
        hit.u = r * std::atan2(nz, nx);
        hit.v = y;
        hit.face_salt = 0;
        hit.material = o.material;
        found = true;
      }
    }
  }
  if (dir.y() != 0.0) {
    for (const double side : {-1.0, 1.0}) {
      const double t = (o.centre.y() + side * half_height - origin.y()) / dir.y();
      if (t <= kMinT || t >= hit.t) continue;
      const double px = ox + t * dir.x(), pz = oz + t * dir.z();
      if (px * px + pz * pz > r * r) continue;
      hit.t = t;
      hit.normal = Eigen::Vector3d(0.0, side, 0.0);
      hit.u = px;
      hit.v = pz;
      hit.face_salt = side > 0 ? 0x1234ULL : 0x4321ULL;
      hit.material = o.material;
      found = true;
    }
  }
  return found;
}

}  // namespace

Scene::Scene(std::uint64_t seed) {
  SeededRandom rng(mix64(seed ^ 0x5CE7E5EEDULL));

  // Walls get a seed-dependent assignment of patterns so every wall looks different.
  std::array<Pattern, 4> wall_patterns{Pattern::bricks, Pattern::stickers, Pattern::tiles, Pattern::stickers};
  for (int k = 3; k > 0; --k) std::swap(wall_patterns[k], wall_patterns[rng.below(k + 1)]);
  for (const Pattern p : wall_patterns) {
    const double scale = p == Pattern::bricks ? rng.uniform(0.22, 0.3) : rng.uniform(0.3, 0.45);
    materials_.push_back(make_material(rng, p, scale, rng.uniform(0.25, 0.35), rng.uniform(0.3, 0.42),
                                       rng.uniform(0.35, 0.55)));
  }
  materials_.push_back(make_material(rng, Pattern::tiles, rng.uniform(0.4, 0.6), 0.3, 0.35, 0.0));  // floor
  materials_.push_back(
      make_material(rng, Pattern::panels, rng.uniform(0.55, 0.7), 0.3, 0.3, 0.0));  // ceiling

  // Objects stand on the floor around the walls, outside the region the camera moves in.
  const Footprint keep_out{-kCameraHalfX - kObjectClearance, kCameraHalfX + kObjectClearance,
                           -kCameraHalfZ - kObjectClearance, kCameraHalfZ + kObjectClearance};
  const int boxes = 4 + rng.below(3), spheres = 2 + rng.below(2), cylinders = 1 + rng.below(2);
  std::vector<Shape> shapes;
  shapes.insert(shapes.end(), boxes, Shape::box);
  shapes.insert(shapes.end(), spheres, Shape::sphere);
  shapes.insert(shapes.end(), cylinders, Shape::cylinder);
  std::vector<Footprint> taken;
  for (const Shape shape : shapes) {
    for (int attempt = 0; attempt < 200; ++attempt) {
      Object o;
      o.shape = shape;
      if (shape == Shape::box) {
        o.half_extent = {rng.uniform(0.15, 0.45), rng.uniform(0.15, 0.9), rng.uniform(0.15, 0.45)};
        o.yaw = rng.uniform(0.0, 1.0) < 0.3 ? 0.0 : rng.uniform(deg(-40), deg(40));
      } else if (shape == Shape::sphere) {
        const double r = rng.uniform(0.18, 0.4);
        o.half_extent = {r, r, r};
      } else {
        const double r = rng.uniform(0.12, 0.3);
        const double height = rng.uniform(0.0, 1.0) < 0.4 ? 2.0 * kRoomHalfY : rng.uniform(0.4, 1.6);
        o.half_extent = {r, 0.5 * height, r};
      }
      o.centre = {rng.uniform(-kRoomHalfX, kRoomHalfX), kRoomHalfY - o.half_extent.y(),
                  rng.uniform(-kRoomHalfZ, kRoomHalfZ)};
      const Footprint f = footprint_of(o);
      const double wall_gap = 0.05;
      if (f.x0 < -kRoomHalfX + wall_gap || f.x1 > kRoomHalfX - wall_gap || f.z0 < -kRoomHalfZ + wall_gap ||
          f.z1 > kRoomHalfZ - wall_gap || f.overlaps(keep_out, 0.0)) {
        continue;
      }
      if (std::any_of(taken.begin(), taken.end(), [&](const Footprint& t) { return t.overlaps(f, 0.15); })) {
        continue;
      }
      const Pattern pattern = shape == Shape::cylinder       ? Pattern::stripes
                              : rng.uniform(0.0, 1.0) < 0.35 ? Pattern::tiles
                                                             : Pattern::stickers;
      o.material = static_cast<int>(materials_.size());
      materials_.push_back(make_material(rng, pattern, rng.uniform(0.08, 0.16), rng.uniform(0.12, 0.2),
                                         rng.uniform(0.4, 0.55), 0.0));
      o.cos_yaw = std::cos(o.yaw);
      o.sin_yaw = std::sin(o.yaw);
      taken.push_back(f);
      objects_.push_back(o);
      break;
    }
  }
}

Hit Scene::intersect(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction) const {
  // Room from the inside: the nearest of the three walls the ray heads for.
  Hit hit;
  hit.t = kInf;
  const double half[3] = {kRoomHalfX, kRoomHalfY, kRoomHalfZ};
  int axis = 0;
  double sign = 1.0;
  for (int a = 0; a < 3; ++a) {
    if (direction[a] == 0.0) continue;
    const double wall = direction[a] > 0 ? half[a] : -half[a];
    const double t = (wall - origin[a]) / direction[a];
    if (t < hit.t) {
      hit.t = t;
      axis = a;
      sign = direction[a] > 0 ? 1.0 : -1.0;
    }
  }
  const Eigen::Vector3d p = origin + hit.t * direction;
  hit.normal = Eigen::Vector3d::Zero();
  hit.normal[axis] = -sign;
  hit.face_salt = 0;
  if (axis == 0) {
    hit.material = sign > 0 ? 0 : 1;
    hit.u = p.z(), hit.v = p.y();
  } else if (axis == 2) {
    hit.material = sign > 0 ? 2 : 3;
    hit.u = p.x(), hit.v = p.y();
  } else {
    hit.material = sign > 0 ? 4 : 5;
    hit.u = p.x(), hit.v = p.z();
  }
  for (const Object& o : objects_) {
    switch (o.shape) {
      case Shape::box: intersect_box(o, origin, direction, hit); break;
      case Shape::sphere: intersect_sphere(o, origin, direction, hit); break;
      case Shape::cylinder: intersect_cylinder(o, origin, direction, hit); break;
    }
  }
  return hit;
}

Eigen::Vector3d Scene::albedo(const Material& m, std::uint64_t face_salt, double u, double v) const {
  const std::uint64_t salt = m.salt ^ face_salt;
  const double n = fractal_noise(u, v, salt, 0.5, 3);
  Eigen::Vector3d colour = lerp(m.ground_a, m.ground_b, n);
  const double shade_noise = 0.88 + 0.24 * n;
  switch (m.pattern) {
    case Pattern::bricks: {
      const double height = 0.38 * m.scale, mortar = 0.012;
      const double row = std::floor(v / height);
      const double shifted = u + (static_cast<std::int64_t>(row) & 1) * 0.5 * m.scale;
      const double col = std::floor(shifted / m.scale);
      if (shifted - col * m.scale < mortar || v - row * height < mortar) {
        colour = m.accent * shade_noise;
      } else {
        const std::uint64_t h =
            hash_cell(salt + 11, static_cast<std::int64_t>(col), static_cast<std::int64_t>(row));
        colour = lerp(m.palette[static_cast<std::size_t>(unit_of(h) * 6.0) % 6], m.ground_b, 0.55) *
                 ((0.8 + 0.4 * unit_of(h, 1)) * shade_noise);
      }
      break;
    }
    case Pattern::tiles:
    case Pattern::panels: {
      const double grout = m.pattern == Pattern::tiles ? 0.012 : 0.025;
      const double i = std::floor(u / m.scale), j = std::floor(v / m.scale);
      if (u - i * m.scale < grout || v - j * m.scale < grout) {
        colour = m.accent * shade_noise;
      } else {
        const std::uint64_t h =
            hash_cell(salt + 12, static_cast<std::int64_t>(i), static_cast<std::int64_t>(j));
        const bool odd = m.pattern == Pattern::tiles && ((static_cast<std::int64_t>(i + j) & 1) != 0);
        colour = (odd ? m.ground_a : m.ground_b) * ((0.8 + 0.35 * unit_of(h)) * shade_noise);
      }
      break;
    }
    case Pattern::stripes: {
      const double band = std::floor(u / (0.5 * m.scale));
      const std::uint64_t h = hash_cell(salt + 13, static_cast<std::int64_t>(band), 0);
      colour = lerp(m.palette[static_cast<std::size_t>(unit_of(h) * 6.0) % 6], colour, 0.3);
      break;
    }
    case Pattern::stickers: break;
  }
  if (m.poster_density > 0.0) apply_posters(u, v, salt + 21, m.poster_density, m, colour);
  apply_stickers(u, v, salt + 22, m.sticker_cell, m.sticker_density, m, colour);
  apply_stickers(u, v, salt + 23, 0.4 * m.sticker_cell, 0.7 * m.sticker_density, m, colour);
  return colour;
}

Eigen::Vector3d Scene::shade(const Hit& hit) const {
  // Fixed key light from above and a weak fill from the opposite side: view-independent
  // Lambertian shading, so a surface point has the same colour in every view.
  static const Eigen::Vector3d key = Eigen::Vector3d(0.35, -0.85, 0.4).normalized();
  static const Eigen::Vector3d fill = Eigen::Vector3d(-0.6, 0.3, -0.5).normalized();
  const double light =
      0.58 + 0.45 * std::max(0.0, hit.normal.dot(key)) + 0.2 * std::max(0.0, hit.normal.dot(fill));
  const Eigen::Vector3d c =
      albedo(materials_[static_cast<std::size_t>(hit.material)], hit.face_salt, hit.u, hit.v) * light;
  return c.cwiseMax(0.0).cwiseMin(1.0);
}

// ---------------------------------------------------------------------------------------------
// Camera path

double CameraPath::Wobble::at(double s) const { return amplitude * std::sin(2.0 * kPi * cycles * s + phase); }

double CameraPath::wobble_sum(const std::array<Wobble, 2>& terms, double s) const {
  return terms[0].at(s) + terms[1].at(s);
}

CameraPath::CameraPath(const SyntheticOptions& options)
    : orbit_(options.path != "sweep"), frames_(std::max<std::size_t>(1, options.frames)), fps_(options.fps) {
  SeededRandom rng(mix64(options.seed ^ 0xC0FFEE0DDBA11ULL));
  const double duration = static_cast<double>(std::max<std::size_t>(1, frames_ - 1)) / fps_;
  const double target_speed = 0.45;  // m/s, a slow walk with a hand-held camera
  const double length = target_speed * duration;

  // Wobble frequencies become whole cycles over the sequence, so an orbit's end pose equals its
  // start pose exactly.
  const auto wobble = [&](double amplitude, double lo_hz, double hi_hz) {
    Wobble w;
    w.amplitude = amplitude;
    w.cycles = std::max(1.0, std::round(rng.uniform(lo_hz, hi_hz) * duration));
    w.phase = rng.uniform(0.0, 2.0 * kPi);
    return w;
  };
  radial_ = {wobble(0.05, 0.12, 0.25), wobble(0.02, 0.4, 0.6)};
  height_ = {wobble(0.05, 0.12, 0.25), wobble(0.012, 0.5, 0.8)};
  yaw_ = {wobble(deg(7.0), 0.08, 0.2), wobble(deg(2.0), 0.4, 0.6)};
  pitch_ = {wobble(deg(4.0), 0.1, 0.2), wobble(deg(1.2), 0.45, 0.7)};
  roll_ = {wobble(deg(2.5), 0.08, 0.15), wobble(deg(0.8), 0.35, 0.55)};
  start_angle_ = rng.uniform(0.0, 2.0 * kPi);
  direction_ = rng.sign();

  // Ellipse at scale 1, kept inside the camera region with the radial wobble. Long orbits go
  // round several times rather than growing the loop; long sweeps slow down instead.
  const double perimeter =
      kPi * (3 * (kEllipseX + kEllipseZ) -
             std::sqrt((3 * kEllipseX + kEllipseZ) * (kEllipseX + 3 * kEllipseZ)));  // Ramanujan
  orbit_laps_ = std::max(1.0, std::round(length / perimeter));
  orbit_scale_ = std::clamp(length / (orbit_laps_ * perimeter), 0.35, 1.0);
  const double mean_sweep_scale = 0.5 * (kSweepStartScale + 1.0);
  sweep_arc_ = std::min(1.5 * kPi, 2.0 * kPi * length / (mean_sweep_scale * perimeter));
}

sdk::SE3 CameraPath::pose(std::size_t frame) const {
  const double s = frames_ > 1 ? static_cast<double>(frame) / static_cast<double>(frames_ - 1) : 0.0;
  const double camera_height = 0.1;  // 1.4 m above the floor
  const double angle = start_angle_ + direction_ * (orbit_ ? 2.0 * kPi * orbit_laps_ : sweep_arc_) * s;
  const double scale = orbit_ ? orbit_scale_ : kSweepStartScale + (1.0 - kSweepStartScale) * s;
  const double radius = scale * (1.0 + wobble_sum(radial_, s));
  const Eigen::Vector3d position(kEllipseX * radius * std::cos(angle), camera_height + wobble_sum(height_, s),
                                 kEllipseZ * radius * std::sin(angle));
  // Look outward at the walls and objects, turned 35 degrees into the direction of travel.
  const double heading = angle + direction_ * deg(35.0) + wobble_sum(yaw_, s);
  const double pitch = deg(8.0) + wobble_sum(pitch_, s);  // positive looks down
  const double roll = wobble_sum(roll_, s);

  const Eigen::Vector3d forward(std::cos(pitch) * std::cos(heading), std::sin(pitch),
                                std::cos(pitch) * std::sin(heading));
  const Eigen::Vector3d right = Eigen::Vector3d::UnitY().cross(forward).normalized();
  const Eigen::Vector3d down = forward.cross(right);
  Eigen::Matrix3d R;
  R.col(0) = std::cos(roll) * right + std::sin(roll) * down;
  R.col(1) = -std::sin(roll) * right + std::cos(roll) * down;
  R.col(2) = forward;
  return sdk::SE3(R, position);
}

// ---------------------------------------------------------------------------------------------
// Rendering

sdk::Camera make_camera(const SyntheticOptions& options) {
  sdk::Camera camera;
  camera.model = sdk::CameraModel::pinhole;
  camera.width = options.width;
  camera.height = options.height;
  camera.fx = 0.5 * options.width / std::tan(0.5 * deg(options.fov_x_deg));
  camera.fy = camera.fx;
  camera.cx = 0.5 * (options.width - 1);
  camera.cy = 0.5 * (options.height - 1);
  return camera;
}

Renderer::Renderer(const Scene& scene, const sdk::Camera& camera) : scene_(scene), camera_(camera) {
  static constexpr double offsets[5][2] = {
      {0, 0}, {-0.25, -0.25}, {0.25, -0.25}, {-0.25, 0.25}, {0.25, 0.25}};
  rays_.resize(static_cast<std::size_t>(camera.width) * camera.height * 5);
  std::size_t k = 0;
  for (int y = 0; y < camera.height; ++y) {
    for (int x = 0; x < camera.width; ++x) {
      for (const auto& o : offsets) {
        rays_[k++] = camera_.pixel_to_normalized(Eigen::Vector2d(x + o[0], y + o[1])).cast<float>();
      }
    }
  }
}

void Renderer::render(const sdk::SE3& T_world_cam, sdk::ColorImage* color, sdk::DepthImage* depth) const {
  const int width = camera_.width, height = camera_.height;
  if (color) *color = sdk::ColorImage(width, height, 3);
  if (depth) *depth = sdk::DepthImage(width, height, 1);
  const Eigen::Matrix3d R = T_world_cam.rotation_matrix();
  const Eigen::Vector3d origin = T_world_cam.translation();

  const auto render_rows = [&](int first_row, int row_step) {
    for (int y = first_row; y < height; y += row_step) {
      for (int x = 0; x < width; ++x) {
        const Eigen::Vector2f* rays = &rays_[(static_cast<std::size_t>(y) * width + x) * 5];
        // Camera-frame direction (x, y, 1): the ray parameter of a hit is its z-depth.
        const auto direction = [&](int k) {
          return Eigen::Vector3d(R * Eigen::Vector3d(rays[k].x(), rays[k].y(), 1.0));
        };
        if (depth) depth->at(x, y) = static_cast<float>(scene_.intersect(origin, direction(0)).t);
        if (color) {
          Eigen::Vector3d sum = Eigen::Vector3d::Zero();
          for (int k = 1; k <= 4; ++k) sum += scene_.shade(scene_.intersect(origin, direction(k)));
          for (int c = 0; c < 3; ++c) {
            color->at(x, y, c) =
                static_cast<std::uint8_t>(std::clamp(std::lround(sum[c] * (255.0 / 4.0)), 0L, 255L));
          }
        }
      }
    }
  };

  const int threads = std::clamp(static_cast<int>(std::thread::hardware_concurrency()), 1, 4);
  if (threads == 1 || height < 16) {
    render_rows(0, 1);
    return;
  }
  run_in_parallel(static_cast<std::size_t>(threads),
                  [&](std::size_t t) { render_rows(static_cast<int>(t), threads); });
}

void add_image_noise(sdk::ColorImage& image, double sigma, std::uint64_t seed, std::size_t frame) {
  if (sigma <= 0.0) return;
  std::mt19937_64 engine(mix64(seed ^ mix64(0xA0153ULL + frame)));
  // Box-Muller on the engine's raw output (portable, unlike std::normal_distribution).
  const auto open_unit = [&] {
    return (static_cast<double>(engine() >> 11) + 0.5) * (1.0 / 9007199254740992.0);
  };
  std::uint8_t* pixels = image.data();
  for (std::size_t i = 0; i < image.size(); i += 2) {
    const double radius = sigma * std::sqrt(-2.0 * std::log(open_unit()));
    const double angle = 2.0 * kPi * open_unit();
    const double noise[2] = {radius * std::cos(angle), radius * std::sin(angle)};
    for (std::size_t k = 0; k < 2 && i + k < image.size(); ++k) {
      pixels[i + k] = static_cast<std::uint8_t>(std::clamp(std::lround(pixels[i + k] + noise[k]), 0L, 255L));
    }
  }
}

}  // namespace orbeez::synthetic
