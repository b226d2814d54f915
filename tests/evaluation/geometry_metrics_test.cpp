// Reconstruction metrics (evaluation.h): compare_point_sets against brute force and against
// closed forms on planes, sample_mesh_surface's density and uniformity, voxel_downsample.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <stdexcept>

#include "orbeez/framework/evaluation.h"

namespace orbeez {
namespace {

std::vector<Eigen::Vector3f> random_cloud(std::size_t n, std::uint32_t seed, float spread) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> cluster(0.0f, spread);
  std::uniform_real_distribution<float> centre(-1.0f, 1.0f);
  std::vector<Eigen::Vector3f> points;
  // Clustered (as surfaces are), so the tree's splits see uneven extents.
  for (std::size_t c = 0; points.size() < n; ++c) {
    const Eigen::Vector3f mid(centre(rng), centre(rng), 0.3f * centre(rng));
    for (int k = 0; k < 100 && points.size() < n; ++k) {
      points.push_back(mid + Eigen::Vector3f(cluster(rng), cluster(rng), cluster(rng)));
    }
  }
  return points;
}

// Nearest distances by brute force, summed as compare_point_sets documents.
void brute_force(const std::vector<Eigen::Vector3f>& from, const std::vector<Eigen::Vector3f>& to, double radius,
                 double& mean, double& within) {
  double sum = 0;
  std::size_t near = 0;
  for (const auto& p : from) {
    float best = std::numeric_limits<float>::infinity();
    for (const auto& q : to) best = std::min(best, (q - p).squaredNorm());
    const float d = std::sqrt(best);
    sum += d;
    near += d <= radius;
  }
  mean = sum / from.size();
  within = static_cast<double>(near) / from.size();
}

TEST(GeometryMetrics, EqualBruteForceOnClusteredCloudsForAnyThreadCount) {
  // More than 4096 queries a thread, so 3 threads do split the work (nearest_distances).
  const auto points = random_cloud(13000, 1, 0.05f), reference = random_cloud(9000, 2, 0.08f);
  double accuracy, precision, completion, recall;
  brute_force(points, reference, 0.05, accuracy, precision);
  brute_force(reference, points, 0.05, completion, recall);
  ASSERT_GT(precision, 0.05);  // the sets overlap in places, not everywhere
  ASSERT_LT(precision, 0.95);
  for (const int threads : {1, 3}) {
    SCOPED_TRACE("threads " + std::to_string(threads));
    const GeometryMetrics m = compare_point_sets(points, reference, 0.05, threads);
    EXPECT_EQ(m.points, 13000u);
    EXPECT_EQ(m.reference_points, 9000u);
    EXPECT_DOUBLE_EQ(m.accuracy_m, accuracy);  // the same float minima, summed in the same order
    EXPECT_DOUBLE_EQ(m.completion_m, completion);
    EXPECT_DOUBLE_EQ(m.precision, precision);
    EXPECT_DOUBLE_EQ(m.recall, recall);
    EXPECT_NEAR(m.fscore, 2 * precision * recall / (precision + recall), 1e-12);
  }
}

// A 1 m x 1 m plane sampled every 1 cm as the reference.
std::vector<Eigen::Vector3f> plane_grid(int nx, float z) {
  std::vector<Eigen::Vector3f> grid;
  for (int i = 0; i < nx; ++i)
    for (int j = 0; j < 101; ++j) grid.emplace_back(0.01f * i, 0.01f * j, z);
  return grid;
}

TEST(GeometryMetrics, ClosedFormsOnPlanes) {
  const auto reference = plane_grid(101, 0.0f);
  // The same grid 3 cm above: every distance is 3 cm.
  const GeometryMetrics lifted = compare_point_sets(plane_grid(101, 0.03f), reference, 0.05);
  EXPECT_NEAR(lifted.accuracy_m, 0.03, 1e-6);
  EXPECT_NEAR(lifted.completion_m, 0.03, 1e-6);
  EXPECT_EQ(lifted.precision, 1.0);
  EXPECT_EQ(lifted.recall, 1.0);
  EXPECT_EQ(lifted.fscore, 1.0);
  const GeometryMetrics tight = compare_point_sets(plane_grid(101, 0.03f), reference, 0.02);
  EXPECT_EQ(tight.precision, 0.0);
  EXPECT_EQ(tight.recall, 0.0);
  EXPECT_EQ(tight.fscore, 0.0);
  // Only the columns x <= 0.50 m reconstructed, exactly: accurate, half complete. A reference
  // column at x = 0.5 + k cm is k cm from the nearest reconstructed point.
  // (The radius 4.5 cm keeps the float distances clear of its edge.)
  const GeometryMetrics half = compare_point_sets(plane_grid(51, 0.0f), reference, 0.045);
  EXPECT_EQ(half.accuracy_m, 0.0);
  EXPECT_EQ(half.precision, 1.0);
  double expected_completion = 0;
  for (int k = 1; k <= 50; ++k) expected_completion += 0.01 * k;
  expected_completion /= 101;  // per column; every column has 101 points
  EXPECT_NEAR(half.completion_m, expected_completion, 1e-6);
  EXPECT_NEAR(half.recall, 55.0 / 101.0, 1e-12);  // columns 0..50 and the four within 4.5 cm
}

TEST(GeometryMetrics, EmptySetsAndBadRadius) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const GeometryMetrics m = compare_point_sets({Eigen::Vector3f(nan, 0, 0)}, plane_grid(3, 0.0f), 0.05);
  EXPECT_EQ(m.points, 0u);  // the NaN point is left out
  EXPECT_EQ(m.reference_points, 303u);
  EXPECT_TRUE(std::isnan(m.accuracy_m) && std::isnan(m.recall) && std::isnan(m.fscore));
  EXPECT_THROW(compare_point_sets(plane_grid(3, 0.0f), plane_grid(3, 0.0f), 0.0), std::invalid_argument);
}

TEST(GeometryMetrics, DistancesBehindTheMetricsAreReturned) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::vector<Eigen::Vector3f> points = plane_grid(51, 0.02f);
  points.emplace_back(nan, 0.0f, 0.0f);  // left out of the distances as of the counts
  const auto reference = plane_grid(101, 0.0f);
  GeometryDistances d;
  const GeometryMetrics m = compare_point_sets(points, reference, 0.045, 2, &d);
  ASSERT_EQ(d.points.size(), m.points);
  ASSERT_EQ(d.point_distance.size(), m.points);
  ASSERT_EQ(d.reference.size(), reference.size());
  ASSERT_EQ(d.reference_distance.size(), reference.size());
  double accuracy = 0, completion = 0;
  std::size_t recalled = 0;
  for (const float v : d.point_distance) accuracy += v;
  for (const float v : d.reference_distance) {
    completion += v;
    recalled += v <= 0.045;
  }
  EXPECT_NEAR(accuracy / m.points, m.accuracy_m, 1e-9);
  EXPECT_NEAR(m.accuracy_m, 0.02, 1e-6);
  EXPECT_NEAR(completion / reference.size(), m.completion_m, 1e-9);
  EXPECT_EQ(static_cast<double>(recalled) / reference.size(), m.recall);
  // Each reference point's distance is to its own nearest point: at x <= 0.5 m, 2 cm (above it).
  for (std::size_t i = 0; i < reference.size(); ++i) {
    if (reference[i].x() <= 0.5f) {
      EXPECT_NEAR(d.reference_distance[i], 0.02f, 1e-6f) << i;
    }
  }
  // Without the out-parameter nothing changes.
  const GeometryMetrics plain = compare_point_sets(points, reference, 0.045, 2);
  EXPECT_EQ(plain.accuracy_m, m.accuracy_m);
  EXPECT_EQ(plain.completion_m, m.completion_m);
  EXPECT_EQ(plain.precision, m.precision);
  EXPECT_EQ(plain.recall, m.recall);
  // An empty map: the reference is returned, all of it infinitely far (all missed in a plot).
  compare_point_sets({}, reference, 0.045, 1, &d);
  EXPECT_TRUE(d.points.empty() && d.point_distance.empty());
  ASSERT_EQ(d.reference.size(), reference.size());
  ASSERT_EQ(d.reference_distance.size(), reference.size());
  EXPECT_TRUE(std::isinf(d.reference_distance.front()) && std::isinf(d.reference_distance.back()));
  // A bad radius throws and leaves nothing of an earlier call behind.
  EXPECT_THROW(compare_point_sets(points, reference, 0.0, 1, &d), std::invalid_argument);
  EXPECT_TRUE(d.points.empty() && d.reference.empty() && d.reference_distance.empty());
}

// One prepared reference scores several sets exactly as the one-call form does (brute force
// checks that form above), and leaves its non-finite points out.
TEST(GeometryMetrics, PreparedReferenceScoresManySetsAsTheOneCallForm) {
  std::vector<Eigen::Vector3f> reference = random_cloud(3000, 11, 0.05f);
  reference.push_back(Eigen::Vector3f(std::numeric_limits<float>::quiet_NaN(), 0, 0));
  const GeometryReference prepared(reference);
  EXPECT_EQ(prepared.size(), reference.size() - 1);
  for (std::uint32_t seed : {12u, 13u, 14u}) {
    const std::vector<Eigen::Vector3f> points = random_cloud(800 + 100 * seed, seed, 0.05f);
    const GeometryMetrics once = compare_point_sets(points, reference, 0.03, 1);
    GeometryDistances d;
    const GeometryMetrics m = compare_point_sets(points, prepared, 0.03, 2, &d);
    EXPECT_EQ(m.points, once.points);
    EXPECT_EQ(m.reference_points, reference.size() - 1);
    EXPECT_EQ(m.accuracy_m, once.accuracy_m);
    EXPECT_EQ(m.completion_m, once.completion_m);
    EXPECT_EQ(m.precision, once.precision);
    EXPECT_EQ(m.recall, once.recall);
    EXPECT_EQ(d.reference.size(), reference.size() - 1);
    EXPECT_GT(m.precision, 0.0);
    EXPECT_LT(m.precision, 1.0);
  }
  EXPECT_THROW(compare_point_sets(reference, prepared, -1.0), std::invalid_argument);
}

TEST(GeometryMetrics, MeshSamplesAreUniformOnTheSurfaceAtTheDensityAsked) {
  // The unit square as two triangles, plus a degenerate one.
  const std::vector<Eigen::Vector3f> v = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}, {2, 2, 2}};
  const std::vector<Eigen::Vector3i> t = {{0, 1, 2}, {0, 2, 3}, {4, 4, 4}};
  const auto samples = sample_mesh_surface(v, t, 10000, 0, 7);
  // Each triangle's expected count is 5000 exactly (no remainder), so the count is exact.
  ASSERT_EQ(samples.size(), 10000u);
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  int quadrant[4] = {0, 0, 0, 0};
  for (const auto& p : samples) {
    ASSERT_GE(p.x(), 0.0f);
    ASSERT_LE(p.x(), 1.0f);
    ASSERT_GE(p.y(), 0.0f);
    ASSERT_LE(p.y(), 1.0f);
    ASSERT_EQ(p.z(), 0.0f);
    mean += p.cast<double>();
    ++quadrant[(p.x() >= 0.5f ? 1 : 0) + (p.y() >= 0.5f ? 2 : 0)];
  }
  mean /= samples.size();
  EXPECT_NEAR(mean.x(), 0.5, 0.01);  // sigma of the mean: 0.29 / 100
  EXPECT_NEAR(mean.y(), 0.5, 0.01);
  for (int q = 0; q < 4; ++q) EXPECT_NEAR(quadrant[q], 2500, 175) << "quadrant " << q;  // 4 sigma
  // Deterministic per seed.
  EXPECT_EQ(sample_mesh_surface(v, t, 10000, 0, 7), samples);
  EXPECT_NE(sample_mesh_surface(v, t, 10000, 0, 8), samples);
  // A cap lowers the density to 95 % of it: 475 expected per triangle, exactly.
  EXPECT_EQ(sample_mesh_surface(v, t, 10000, 1000, 7).size(), 950u);
  // A fractional density: 0.5 expected per triangle of the 1 m^2 square at 1 per m^2, on average.
  std::size_t total = 0;
  for (std::uint64_t seed = 1; seed <= 200; ++seed) total += sample_mesh_surface(v, t, 1.0, 0, seed).size();
  EXPECT_NEAR(total / 200.0, 1.0, 0.25);
  EXPECT_THROW(sample_mesh_surface(v, {{0, 1, 5}}, 100, 0), std::invalid_argument);
}

TEST(GeometryMetrics, VoxelDownsampleKeepsOneMeanPerVoxel) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const std::vector<Eigen::Vector3f> points = {{0.001f, 0.002f, 0.003f}, {0.2f, 0, 0},       {0.003f, 0.004f, 0.005f},
                                               {nan, 0, 0},               {-0.001f, 0, 0}, {0.205f, 0.001f, 0}};
  const auto out = voxel_downsample(points, 0.01);
  ASSERT_EQ(out.size(), 3u);
  EXPECT_TRUE(out[0].isApprox(Eigen::Vector3f(0.002f, 0.003f, 0.004f)));
  EXPECT_TRUE(out[1].isApprox(Eigen::Vector3f(0.2025f, 0.0005f, 0)));
  EXPECT_TRUE(out[2].isApprox(Eigen::Vector3f(-0.001f, 0, 0)));  // x < 0 is the voxel below
  EXPECT_THROW(voxel_downsample(points, 0), std::invalid_argument);
}

}  // namespace
}  // namespace orbeez
