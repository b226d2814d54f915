// gpu_cpu tests against ground truth: analytic vs numeric gradients (a double-precision
// reference of the field written independently here, central differences), the hash indexing
// of compute_backend.h, marching and the occupancy grid on an analytic sphere, ray geometry
// against camera.h's projection (with distortion), Adam by hand, determinism, the memory cap,
// bad input, and a tiny end-to-end fit of a coloured sphere. The plugin's entry points are
// compiled into this executable and driven through its guarded exports.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <set>
#include <sstream>
#include <vector>

#include "field.h"
#include "kernels.h"
#include "simd_kernels.h"
#include "orbeez/sdk/orbeez_sdk.h"
#include "test_host.h"

namespace orbeez_plugin_exports {
const orbeez::sdk::PluginDescriptor* descriptor();
orbeez::sdk::Plugin* create();
void destroy(orbeez::sdk::Plugin* plugin);
}  // namespace orbeez_plugin_exports

namespace {
using namespace orbeez::sdk;
namespace core = orbeez::gpu_cpu;

// ---------------------------------------------------------------------------------------------
// Harness: a configured backend and typed buffer helpers.
struct Backend {
  explicit Backend(int threads = 2, int memory_limit_mb = 0) {
    plugin = orbeez_plugin_exports::create();
    backend = static_cast<ComputeBackend*>(plugin);
    ParamSet params;
    params.set("threads", std::int64_t{threads});
    params.set("memory_limit_mb", std::int64_t{memory_limit_mb});
    const Status s = backend->configure(params, host);
    EXPECT_TRUE(s.is_ok()) << s.to_string();
  }
  ~Backend() {
    EXPECT_TRUE(backend->stop().is_ok());
    orbeez_plugin_exports::destroy(plugin);
  }
  template <typename T>
  BufferHandle upload(const std::vector<T>& v) {
    BufferHandle b;
    EXPECT_TRUE(backend->alloc(std::max<std::size_t>(1, v.size() * sizeof(T)), b).is_ok());
    if (!v.empty()) {
      EXPECT_TRUE(backend->upload(b, 0, v.data(), v.size() * sizeof(T)).is_ok());
    }
    return b;
  }
  template <typename T>
  BufferHandle zeros(std::size_t n) {
    return upload(std::vector<T>(n, T{}));
  }
  template <typename T>
  std::vector<T> download(BufferHandle b, std::size_t n) {
    std::vector<T> v(n);
    const Status s = backend->download(b, 0, v.data(), n * sizeof(T));
    EXPECT_TRUE(s.is_ok()) << s.to_string();
    return v;
  }
  ComputeBackend* operator->() { return backend; }

  orbeez::test::TestHost host;
  Plugin* plugin = nullptr;
  ComputeBackend* backend = nullptr;
};

#define EXPECT_OK(expr)                        \
  do {                                         \
    const ::orbeez::sdk::Status s_ = (expr);   \
    EXPECT_TRUE(s_.is_ok()) << s_.to_string(); \
  } while (false)

// A small field: 8 levels of F = 2 (E = 16) on a 2^14 table (5 dense and 3 hashed levels), narrow
// MLPs, SH degree 4 -> colour input 32.
FieldConfig small_config() {
  FieldConfig c;
  c.grid.levels = 8;
  c.grid.features_per_level = 2;
  c.grid.log2_table_size = 14;
  c.grid.base_resolution = 4;
  c.grid.per_level_scale = 1.5;
  c.density_hidden = 16;
  c.geo_features = 16;
  c.color_hidden = 16;
  c.color_hidden_layers = 2;
  c.sh_degree = 4;
  return c;
}

// ---------------------------------------------------------------------------------------------
// Double-precision reference of the field, written from compute_backend.h's text.
struct Reference {
  FieldConfig config;
  FieldLayout layout;

  explicit Reference(const FieldConfig& c) : config(c), layout(field_layout(c)) {}

  std::uint64_t row(int l, std::int64_t x, std::int64_t y, std::int64_t z) const {
    const std::uint64_t R = hash_level_resolution(config.grid, l);
    const std::uint64_t V = R + 1, T = 1ull << config.grid.log2_table_size;
    if (V * V * V <= T) return x + V * (y + V * z);
    const std::uint32_t h = static_cast<std::uint32_t>(x) ^ (static_cast<std::uint32_t>(y) * 2654435761u) ^
                            (static_cast<std::uint32_t>(z) * 805459861u);
    return h % T;
  }

  void encode(const std::vector<double>& p, const float* pos, std::vector<double>& enc) const {
    const int F = config.grid.features_per_level;
    enc.assign(layout.encoding_width, 0.0);
    for (int l = 0; l < config.grid.levels; ++l) {
      const double R = hash_level_resolution(config.grid, l);
      double s[3];
      std::int64_t i[3];
      double f[3];
      for (int a = 0; a < 3; ++a) {
        // Same fp32 scaling as the contract's kernels, so cell choice matches bit for bit.
        const float clamped = std::min(std::max(pos[a], 0.0f), 1.0f);
        s[a] = static_cast<double>(clamped * static_cast<float>(R));
        i[a] = std::min<std::int64_t>(static_cast<std::int64_t>(std::floor(s[a])),
                                      static_cast<std::int64_t>(R) - 1);
        f[a] = s[a] - static_cast<double>(i[a]);
      }
      for (int c = 0; c < 8; ++c) {
        const int bx = c & 1, by = (c >> 1) & 1, bz = (c >> 2) & 1;
        const double w = (bx ? f[0] : 1 - f[0]) * (by ? f[1] : 1 - f[1]) * (bz ? f[2] : 1 - f[2]);
        const std::uint64_t r = row(l, i[0] + bx, i[1] + by, i[2] + bz);
        for (int k = 0; k < F; ++k) enc[l * F + k] += w * p[layout.level_offset[l] + r * F + k];
      }
    }
  }

  static void dense(const std::vector<double>& p, std::uint64_t offset, int outputs,
                    const std::vector<double>& in, std::vector<double>& out, bool relu) {
    out.assign(outputs, 0.0);
    for (int o = 0; o < outputs; ++o) {
      double acc = 0.0;
      for (std::size_t k = 0; k < in.size(); ++k) acc += p[offset + o * in.size() + k] * in[k];
      out[o] = relu ? std::max(acc, 0.0) : acc;
    }
  }

  // sigma and rgb of one sample.
  void forward(const std::vector<double>& p, const float* pos, const float* dir, double& sigma,
               double rgb[3]) const {
    std::vector<double> enc, h, geo, x;
    encode(p, pos, enc);
    dense(p, layout.density_w0, config.density_hidden, enc, h, true);
    dense(p, layout.density_w1, config.geo_features, h, geo, false);
    sigma = std::exp(std::min(geo[0], 15.0));
    float sh[16];
    core::spherical_harmonics(dir, config.sh_degree * config.sh_degree, sh);
    x = geo;
    for (int k = 0; k < config.sh_degree * config.sh_degree; ++k) x.push_back(sh[k]);
    for (int i = 0; i < config.color_hidden_layers; ++i) {
      dense(p, layout.color_w[i], config.color_hidden, x, h, true);
      x = h;
    }
    dense(p, layout.color_w[config.color_hidden_layers], 3, x, h, false);
    for (int k = 0; k < 3; ++k) rgb[k] = 1.0 / (1.0 + std::exp(-h[k]));
  }
};

struct FieldProblem {
  FieldConfig config = small_config();
  FieldLayout layout = field_layout(config);
  std::vector<float> params, positions, directions, a, b;  // L = sum a sigma + sum b . rgb
  std::uint32_t n = 300;                                   // one full block and a partial one

  explicit FieldProblem(std::uint32_t seed = 7) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(-1.0f, 1.0f);
    params.resize(layout.total);
    // Larger than field_init's values so every layer is exercised away from zero.
    for (std::uint64_t i = 0; i < layout.hash_count; ++i) params[i] = 0.5f * u(rng);
    for (std::uint64_t i = layout.hash_count; i < layout.total; ++i) params[i] = 0.4f * u(rng);
    for (std::uint32_t i = 0; i < n; ++i) {
      for (int k = 0; k < 3; ++k) positions.push_back(0.5f + 0.55f * u(rng));  // a few outside [0,1]
      float d[3] = {u(rng), u(rng), u(rng)};
      const float norm = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) + 1e-6f;
      for (float x : d) directions.push_back(x / norm);
      a.push_back(0.3f * u(rng));
      for (int k = 0; k < 3; ++k) b.push_back(u(rng));
    }
  }

  double reference_loss(const Reference& ref, const std::vector<double>& p, bool density_only) const {
    double loss = 0.0;
    for (std::uint32_t i = 0; i < n; ++i) {
      double sigma, rgb[3];
      ref.forward(p, &positions[3 * i], &directions[3 * i], sigma, rgb);
      loss += a[i] * sigma;
      if (!density_only)
        for (int k = 0; k < 3; ++k) loss += b[3 * i + k] * rgb[k];
    }
    return loss;
  }
};

// Runs forward + backward on the backend; returns density, rgb, gradients.
void run_field(Backend& be, const FieldProblem& fp, bool density_only, std::vector<float>& density,
               std::vector<float>& rgb, std::vector<float>& grads) {
  BufferHandle params = be.upload(fp.params), pos = be.upload(fp.positions), dir = be.upload(fp.directions);
  BufferHandle d_out = be.zeros<float>(fp.n), rgb_out = be.zeros<float>(3 * fp.n);
  BufferHandle da = be.upload(fp.a), db = be.upload(fp.b), g = be.zeros<float>(fp.layout.total);
  WorkspaceHandle ws;
  EXPECT_OK(be->create_workspace(ws));
  FieldQuery q{pos, dir, fp.n, density_only};
  EXPECT_OK(be->field_forward(fp.config, params, q, FieldOutput{d_out, rgb_out}, ws));
  EXPECT_OK(be->field_backward(fp.config, params, q, da, db, ws, g));
  density = be.download<float>(d_out, fp.n);
  rgb = be.download<float>(rgb_out, 3 * fp.n);
  grads = be.download<float>(g, fp.layout.total);
  EXPECT_OK(be->release_workspace(ws));
}

// Central differences of the double reference at chosen parameters vs the backend's gradient.
void check_gradients(const FieldProblem& fp, bool density_only) {
  Backend be;
  std::vector<float> density, rgb, grads;
  run_field(be, fp, density_only, density, rgb, grads);
  const Reference ref(fp.config);
  std::vector<double> p(fp.params.begin(), fp.params.end());

  // Forward values first: fp32 kernels vs the double reference.
  for (std::uint32_t i = 0; i < fp.n; ++i) {
    double sigma, c[3];
    ref.forward(p, &fp.positions[3 * i], &fp.directions[3 * i], sigma, c);
    ASSERT_NEAR(density[i], sigma, 1e-4 * sigma + 1e-6) << "sample " << i;
    if (!density_only) {
      for (int k = 0; k < 3; ++k) ASSERT_NEAR(rgb[3 * i + k], c[k], 2e-5) << "sample " << i;
    }
  }

  // Parameters to check: per block, some random entries; for the tables, entries the samples
  // touch (non-zero gradient) on every level, and some untouched ones (zero both ways).
  std::mt19937 rng(3);
  std::vector<std::uint64_t> picks;
  const FieldLayout& L = fp.layout;
  for (int l = 0; l < fp.config.grid.levels; ++l) {
    const std::uint64_t begin = L.level_offset[l];
    const std::uint64_t end = l + 1 < fp.config.grid.levels ? L.level_offset[l + 1] : L.hash_count;
    std::vector<std::uint64_t> touched, untouched;
    for (std::uint64_t i = begin; i < end; ++i) (grads[i] != 0.0f ? touched : untouched).push_back(i);
    ASSERT_FALSE(touched.empty()) << "level " << l;
    for (int k = 0; k < 12; ++k) picks.push_back(touched[rng() % touched.size()]);
    if (!untouched.empty()) picks.push_back(untouched[rng() % untouched.size()]);
  }
  std::vector<std::pair<std::uint64_t, std::uint64_t>> blocks = {{L.density_w0, L.density_w1},
                                                                 {L.density_w1, L.color_w[0]}};
  if (!density_only) {
    for (std::size_t i = 0; i < L.color_w.size(); ++i)
      blocks.push_back({L.color_w[i], i + 1 < L.color_w.size() ? L.color_w[i + 1] : L.total});
  }
  for (auto [begin, end] : blocks)
    for (int k = 0; k < 25; ++k) picks.push_back(begin + rng() % (end - begin));

  double rms = 0.0;
  for (auto i : picks) rms += static_cast<double>(grads[i]) * grads[i];
  rms = std::sqrt(rms / picks.size());
  int checked = 0;
  for (auto i : picks) {
    const double h = 1e-5;
    std::vector<double> q = p;
    q[i] = p[i] + h;
    const double up = fp.reference_loss(ref, q, density_only);
    q[i] = p[i] - h;
    const double down = fp.reference_loss(ref, q, density_only);
    const double numeric = (up - down) / (2 * h);
    // fp32 accumulation over 300 samples (relative ~1e-5) against an O(h^2) difference quotient.
    EXPECT_NEAR(grads[i], numeric, 2e-3 * std::fabs(numeric) + 2e-4 * rms) << "param " << i;
    ++checked;
  }
  EXPECT_GT(checked, 150);
  // Colour weights get nothing in a density-only pass.
  if (density_only) {
    for (std::uint64_t i = L.color_w[0]; i < L.total; ++i) ASSERT_EQ(grads[i], 0.0f);
  }
}

TEST(GpuCpuField, GradientsMatchCentralDifferences) { check_gradients(FieldProblem(7), false); }

TEST(GpuCpuField, DensityOnlyGradientsMatchCentralDifferences) { check_gradients(FieldProblem(11), true); }

TEST(GpuCpuField, HashIndexingFollowsTheContract) {
  // At a vertex the trilinear weights are one-hot: the encoding is that vertex's row.
  const FieldConfig config = small_config();
  const core::FieldModel model = core::make_field_model(config);
  std::vector<float> params(model.layout.total);
  for (std::size_t i = 0; i < params.size(); ++i) params[i] = static_cast<float>(i % 977) * 1e-3f;
  const Reference ref(config);
  int dense = 0, hashed = 0;
  for (int l = 0; l < config.grid.levels; ++l) {
    const std::uint32_t R = hash_level_resolution(config.grid, l);
    const std::uint64_t V = R + 1;
    (V * V * V <= (1u << config.grid.log2_table_size) ? dense : hashed)++;
    EXPECT_EQ(model.dense[l], V * V * V <= (1u << config.grid.log2_table_size));
    for (std::uint32_t x : {0u, 1u, R / 2, R - 1}) {
      const std::uint32_t y = (x * 7 + 1) % R, z = (x * 3 + 2) % R;
      const float pos[3] = {static_cast<float>(x) / R, static_cast<float>(y) / R, static_cast<float>(z) / R};
      // Positions are exact multiples of 1/R only approximately; pick the vertex the fp32 scale lands on.
      std::int64_t v[3];
      for (int a = 0; a < 3; ++a)
        v[a] = static_cast<std::int64_t>(std::lround(pos[a] * static_cast<float>(R)));
      float out[2];
      core::hash_encode_point(model, params.data(), l, pos, out);
      const std::uint64_t row = ref.row(l, v[0], v[1], v[2]);
      EXPECT_NEAR(out[0], params[model.layout.level_offset[l] + 2 * row], 1e-5f) << "level " << l;
      EXPECT_NEAR(out[1], params[model.layout.level_offset[l] + 2 * row + 1], 1e-5f) << "level " << l;
    }
  }
  EXPECT_EQ(dense, 5);
  EXPECT_EQ(hashed, 3);
}

// The backend caches the field's model (level resolutions, offsets) by a key of the config. Two
// configs whose per_level_scale agree to 6 significant digits but floor to different finest
// resolutions (63 / 64 cells here) must not share it: the key once printed the scale at the
// stream's default precision, and the second config then ran with the first one's levels.
TEST(GpuCpuField, ConfigsThatDifferBeyondSixDigitsAreNotConfused) {
  FieldConfig a = small_config(), b = small_config();
  const double exact = std::pow(16.0, 1.0 / 7.0);  // 4 * b^7 = 64 cells at the finest level
  a.grid.per_level_scale = exact - 3e-7;
  b.grid.per_level_scale = exact + 3e-7;
  ASSERT_EQ(hash_level_resolution(a.grid, 7), 63u);
  ASSERT_EQ(hash_level_resolution(b.grid, 7), 64u);
  ASSERT_EQ(field_layout(a).total, field_layout(b).total);  // the same buffers fit both
  std::ostringstream six_a, six_b;
  six_a << a.grid.per_level_scale;
  six_b << b.grid.per_level_scale;
  ASSERT_EQ(six_a.str(), six_b.str());
  const std::uint64_t n = 64;
  std::vector<float> positions(3 * n), directions(3 * n, 0.0f);
  for (std::uint64_t i = 0; i < n; ++i) {
    for (int k = 0; k < 3; ++k) positions[3 * i + k] = static_cast<float>((i * (7 + 5 * k) + 3 * k) % 61) / 61.0f;
    directions[3 * i + 2] = 1.0f;
  }
  auto forward = [&](Backend& be, const FieldConfig& config, BufferHandle params) {
    BufferHandle pos = be.upload(positions), dir = be.upload(directions);
    BufferHandle sigma = be.zeros<float>(n), rgb = be.zeros<float>(3 * n);
    EXPECT_OK(be->field_forward(config, params, FieldQuery{pos, dir, n, false}, FieldOutput{sigma, rgb}, {}));
    return be.download<float>(sigma, n);
  };
  Backend shared, fresh;
  BufferHandle shared_params = shared.zeros<float>(field_layout(a).total);
  BufferHandle fresh_params = fresh.zeros<float>(field_layout(b).total);
  EXPECT_OK(shared->field_init(a, shared_params, 9));
  EXPECT_OK(fresh->field_init(b, fresh_params, 9));
  // The hash rows carry a visible signal (init leaves them at 1e-4).
  std::vector<float> p = shared.download<float>(shared_params, field_layout(a).total);
  for (std::uint64_t i = 0; i < field_layout(a).hash_count; ++i) p[i] = static_cast<float>((i * 2654435761u) % 1000) * 1e-3f;
  EXPECT_OK(shared->upload(shared_params, 0, p.data(), p.size() * sizeof(float)));
  EXPECT_OK(fresh->upload(fresh_params, 0, p.data(), p.size() * sizeof(float)));
  const std::vector<float> sigma_a = forward(shared, a, shared_params);
  const std::vector<float> sigma_b_after_a = forward(shared, b, shared_params);
  const std::vector<float> sigma_b = forward(fresh, b, fresh_params);
  EXPECT_NE(sigma_a, sigma_b);  // the finest level's lattice differs
  EXPECT_EQ(sigma_b_after_a, sigma_b);
}

TEST(GpuCpuField, InitIsDeterministicAndInRange) {
  Backend be;
  const FieldConfig config;  // the default 16 x 2^19 field
  const FieldLayout L = field_layout(config);
  BufferHandle p1 = be.zeros<float>(L.total), p2 = be.zeros<float>(L.total);
  EXPECT_OK(be->field_init(config, p1, 42));
  EXPECT_OK(be->field_init(config, p2, 42));
  const auto a = be.download<float>(p1, L.total), b = be.download<float>(p2, L.total);
  EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float)));
  float hash_max = 0, w0_max = 0;
  for (std::uint64_t i = 0; i < L.hash_count; ++i) hash_max = std::max(hash_max, std::fabs(a[i]));
  for (std::uint64_t i = L.density_w0; i < L.density_w1; ++i) w0_max = std::max(w0_max, std::fabs(a[i]));
  EXPECT_LE(hash_max, 1e-4f);
  EXPECT_GT(hash_max, 0.99e-4f);
  const float bound = std::sqrt(6.0f / (32 + 64));
  EXPECT_LE(w0_max, bound);
  EXPECT_GT(w0_max, 0.98f * bound);
}

// ---------------------------------------------------------------------------------------------
// Input gradients (photometric pose refinement): dL/d(position), dL/d(direction), dL/d(ray).

// Real SH up to degree 4 in double, from the polynomials (tiny-cuda-nn's constants).
void sh_double(const double* d, int coefficients, double* out) {
  const double x = d[0], y = d[1], z = d[2], xx = x * x, yy = y * y, zz = z * z;
  const double v[16] = {0.28209479177387814,
                        -0.48860251190291987 * y,
                        0.48860251190291987 * z,
                        -0.48860251190291987 * x,
                        1.0925484305920792 * x * y,
                        -1.0925484305920792 * y * z,
                        0.94617469575755997 * zz - 0.31539156525251999,
                        -1.0925484305920792 * x * z,
                        0.54627421529603959 * (xx - yy),
                        0.59004358992664352 * y * (-3.0 * xx + yy),
                        2.8906114426405538 * x * y * z,
                        0.45704579946446572 * y * (1.0 - 5.0 * zz),
                        0.3731763325901154 * z * (5.0 * zz - 3.0),
                        0.45704579946446572 * x * (1.0 - 5.0 * zz),
                        1.4453057213202769 * z * (xx - yy),
                        0.59004358992664352 * x * (-xx + 3.0 * yy)};
  for (int k = 0; k < coefficients; ++k) out[k] = v[k];
}

// The field of Reference, but with double positions and directions (so central differences in
// the inputs are exact to ~1e-10), trilinear interpolation written out again.
void reference_forward_d(const Reference& ref, const std::vector<double>& p, const double* pos, const double* dir,
                         double& sigma, double rgb[3]) {
  const FieldConfig& c = ref.config;
  const FieldLayout& L = ref.layout;
  const int F = c.grid.features_per_level;
  std::vector<double> enc(L.encoding_width, 0.0), h, geo, x;
  for (int l = 0; l < c.grid.levels; ++l) {
    const double R = hash_level_resolution(c.grid, l);
    std::int64_t i[3];
    double f[3];
    for (int a = 0; a < 3; ++a) {
      const double s = std::min(std::max(pos[a], 0.0), 1.0) * R;
      i[a] = std::min<std::int64_t>(static_cast<std::int64_t>(std::floor(s)), static_cast<std::int64_t>(R) - 1);
      f[a] = s - static_cast<double>(i[a]);
    }
    for (int k = 0; k < 8; ++k) {
      const int bx = k & 1, by = (k >> 1) & 1, bz = (k >> 2) & 1;
      const double w = (bx ? f[0] : 1 - f[0]) * (by ? f[1] : 1 - f[1]) * (bz ? f[2] : 1 - f[2]);
      const std::uint64_t r = ref.row(l, i[0] + bx, i[1] + by, i[2] + bz);
      for (int q = 0; q < F; ++q) enc[l * F + q] += w * p[L.level_offset[l] + r * F + q];
    }
  }
  Reference::dense(p, L.density_w0, c.density_hidden, enc, h, true);
  Reference::dense(p, L.density_w1, c.geo_features, h, geo, false);
  sigma = std::exp(std::min(geo[0], 15.0));
  double sh[16];
  sh_double(dir, c.sh_degree * c.sh_degree, sh);
  x = geo;
  for (int k = 0; k < c.sh_degree * c.sh_degree; ++k) x.push_back(sh[k]);
  for (int i = 0; i < c.color_hidden_layers; ++i) {
    Reference::dense(p, L.color_w[i], c.color_hidden, x, h, true);
    x = h;
  }
  Reference::dense(p, L.color_w[c.color_hidden_layers], 3, x, h, false);
  for (int k = 0; k < 3; ++k) rgb[k] = 1.0 / (1.0 + std::exp(-h[k]));
}

TEST(GpuCpuField, InputGradientsMatchCentralDifferences) {
  const FieldProblem fp(13);
  Backend be;
  BufferHandle params = be.upload(fp.params), pos = be.upload(fp.positions), dir = be.upload(fp.directions);
  BufferHandle d_out = be.zeros<float>(fp.n), rgb_out = be.zeros<float>(3 * fp.n);
  BufferHandle da = be.upload(fp.a), db = be.upload(fp.b);
  BufferHandle g_plain = be.zeros<float>(fp.layout.total), g_inputs = be.zeros<float>(fp.layout.total);
  BufferHandle gp = be.zeros<float>(3 * fp.n), gd = be.zeros<float>(3 * fp.n);
  WorkspaceHandle ws;
  EXPECT_OK(be->create_workspace(ws));
  const FieldQuery q{pos, dir, fp.n, false};
  EXPECT_OK(be->field_forward(fp.config, params, q, FieldOutput{d_out, rgb_out}, ws));
  EXPECT_OK(be->field_backward(fp.config, params, q, da, db, ws, g_plain));
  EXPECT_OK(be->field_backward_inputs(fp.config, params, q, da, db, ws, g_inputs, FieldInputGradients{gp, gd}));
  // The parameter gradients do not change when the input gradients are asked for.
  EXPECT_EQ(be.download<float>(g_plain, fp.layout.total), be.download<float>(g_inputs, fp.layout.total));
  const auto d_pos = be.download<float>(gp, 3 * fp.n), d_dir = be.download<float>(gd, 3 * fp.n);
  // Inputs only (no parameter gradient buffer): the same input gradients.
  BufferHandle gp2 = be.zeros<float>(3 * fp.n);
  EXPECT_OK(be->field_backward_inputs(fp.config, params, q, da, db, ws, BufferHandle{}, FieldInputGradients{gp2, {}}));
  EXPECT_EQ(be.download<float>(gp2, 3 * fp.n), d_pos);

  const Reference ref(fp.config);
  const std::vector<double> p(fp.params.begin(), fp.params.end());
  auto sample_loss = [&](std::uint32_t i, const double* x, const double* d) {
    double sigma, rgb[3];
    reference_forward_d(ref, p, x, d, sigma, rgb);
    return fp.a[i] * sigma + fp.b[3 * i] * rgb[0] + fp.b[3 * i + 1] * rgb[1] + fp.b[3 * i + 2] * rgb[2];
  };
  double rms_p = 0, rms_d = 0;
  for (std::uint32_t i = 0; i < 3 * fp.n; ++i) {
    rms_p += static_cast<double>(d_pos[i]) * d_pos[i];
    rms_d += static_cast<double>(d_dir[i]) * d_dir[i];
  }
  rms_p = std::sqrt(rms_p / (3 * fp.n));
  rms_d = std::sqrt(rms_d / (3 * fp.n));
  ASSERT_GT(rms_p, 0.0);
  ASSERT_GT(rms_d, 0.0);
  int clamped = 0, inside = 0;
  for (std::uint32_t i = 0; i < fp.n; i += 3) {
    for (int a = 0; a < 3; ++a) {
      double x[3], d[3];
      for (int k = 0; k < 3; ++k) {
        x[k] = fp.positions[3 * i + k];
        d[k] = fp.directions[3 * i + k];
      }
      const double h = 1e-6;  // far below the finest cell (1/68): kinks are crossed rarely
      x[a] += h;
      const double up = sample_loss(i, x, d);
      x[a] -= 2 * h;
      const double down = sample_loss(i, x, d);
      x[a] += h;
      const double numeric = (up - down) / (2 * h);
      EXPECT_NEAR(d_pos[3 * i + a], numeric, 2e-3 * std::fabs(numeric) + 2e-4 * rms_p) << "position " << i << "." << a;
      if (x[a] < 0.0 || x[a] > 1.0) {
        ++clamped;
        EXPECT_EQ(d_pos[3 * i + a], 0.0f) << "clamped component " << i << "." << a;
      } else {
        ++inside;
      }
      d[a] += h;
      const double dup = sample_loss(i, x, d);
      d[a] -= 2 * h;
      const double ddown = sample_loss(i, x, d);
      const double dnumeric = (dup - ddown) / (2 * h);
      EXPECT_NEAR(d_dir[3 * i + a], dnumeric, 2e-3 * std::fabs(dnumeric) + 2e-4 * rms_d) << "direction " << i << "." << a;
    }
  }
  EXPECT_GT(clamped, 5);
  EXPECT_GT(inside, 200);
  EXPECT_OK(be->release_workspace(ws));

  // A density-only forward: direction gradients are 0, position gradients are sigma's alone.
  WorkspaceHandle ws2;
  EXPECT_OK(be->create_workspace(ws2));
  const FieldQuery qd{pos, BufferHandle{}, fp.n, true};
  EXPECT_OK(be->field_forward(fp.config, params, qd, FieldOutput{d_out, BufferHandle{}}, ws2));
  BufferHandle gd3 = be.upload(std::vector<float>(3 * fp.n, 7.0f)), gp3 = be.zeros<float>(3 * fp.n);
  EXPECT_OK(be->field_backward_inputs(fp.config, params, qd, da, BufferHandle{}, ws2, BufferHandle{},
                                      FieldInputGradients{gp3, gd3}));
  for (float v : be.download<float>(gd3, 3 * fp.n)) ASSERT_EQ(v, 0.0f);
  const auto d_pos_density = be.download<float>(gp3, 3 * fp.n);
  for (std::uint32_t i = 0; i < fp.n; i += 7) {
    for (int a = 0; a < 3; ++a) {
      double x[3] = {fp.positions[3 * i], fp.positions[3 * i + 1], fp.positions[3 * i + 2]};
      const double d[3] = {0, 0, 1};
      double s_up, s_down, c[3];
      x[a] += 1e-6;
      reference_forward_d(ref, p, x, d, s_up, c);
      x[a] -= 2e-6;
      reference_forward_d(ref, p, x, d, s_down, c);
      const double numeric = fp.a[i] * (s_up - s_down) / 2e-6;
      EXPECT_NEAR(d_pos_density[3 * i + a], numeric, 2e-3 * std::fabs(numeric) + 2e-4 * rms_p);
    }
  }
  EXPECT_OK(be->release_workspace(ws2));
}

// Rays x_i = o + t_i d through a field, composited, L = sum u . C: dL/do and dL/dd from
// field_backward_inputs -> ray_gradients against central differences of the double reference
// (t_i, dt_i held fixed, as the contract states).
TEST(GpuCpuField, RayGradientsChainPositionsAndDirectionsToRays) {
  const FieldProblem fp(17);
  Backend be;
  const int rays = 12;
  std::mt19937 rng(21);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  std::vector<float> origins, dirs, t, dt, ray_u;
  std::vector<std::uint32_t> ranges;
  std::uint32_t first = 0;
  for (int r = 0; r < rays; ++r) {
    const float o[3] = {0.5f + 0.2f * u(rng), 0.5f + 0.2f * u(rng), -0.3f};
    float d[3] = {0.3f * u(rng), 0.3f * u(rng), 1.0f};
    const float norm = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    for (int k = 0; k < 3; ++k) {
      origins.push_back(o[k]);
      dirs.push_back(d[k] / norm);
      ray_u.push_back(u(rng));
    }
    const std::uint32_t n = r == 3 ? 0 : 20 + rng() % 20;
    ranges.push_back(first);
    ranges.push_back(n);
    for (std::uint32_t i = 0; i < n; ++i) {
      t.push_back(0.35f + 0.03f * static_cast<float>(i));
      dt.push_back(0.03f);
    }
    first += n;
  }
  const std::uint32_t S = first;
  std::vector<float> positions, sample_dirs;
  for (int r = 0; r < rays; ++r)
    for (std::uint32_t i = ranges[2 * r]; i < ranges[2 * r] + ranges[2 * r + 1]; ++i)
      for (int k = 0; k < 3; ++k) {
        positions.push_back(origins[3 * r + k] + t[i] * dirs[3 * r + k]);
        sample_dirs.push_back(dirs[3 * r + k]);
      }
  // Densities of this random field are exp(O(1)): scale the steps so the rays are half opaque.
  SampleBatch batch{be.upload(positions), be.upload(sample_dirs), be.upload(t), be.upload(dt), be.upload(ranges), S};
  BufferHandle params = be.upload(fp.params), sigma = be.zeros<float>(S), rgb = be.zeros<float>(3 * S);
  WorkspaceHandle ws;
  EXPECT_OK(be->create_workspace(ws));
  const FieldQuery q{batch.positions, batch.directions, S, false};
  EXPECT_OK(be->field_forward(fp.config, params, q, FieldOutput{sigma, rgb}, ws));
  CompositeConfig config;
  config.background[1] = 1.0f;
  config.min_transmittance = 0.0f;
  CompositeOutput out{be.zeros<float>(3 * rays), be.zeros<float>(rays), be.zeros<float>(rays), be.zeros<float>(S)};
  EXPECT_OK(be->composite_forward(config, batch, rays, sigma, rgb, out));
  BufferHandle g_sigma = be.zeros<float>(S), g_rgb = be.zeros<float>(3 * S);
  EXPECT_OK(be->composite_backward(config, batch, rays, sigma, rgb, out, be.upload(ray_u), BufferHandle{}, g_sigma,
                                   g_rgb));
  BufferHandle gp = be.zeros<float>(3 * S), gd = be.zeros<float>(3 * S);
  EXPECT_OK(be->field_backward_inputs(fp.config, params, q, g_sigma, g_rgb, ws, BufferHandle{},
                                      FieldInputGradients{gp, gd}));
  RayGradients rg{be.zeros<float>(3 * rays), be.zeros<float>(3 * rays)};
  EXPECT_OK(be->ray_gradients(batch, rays, gp, gd, rg));
  const auto d_o = be.download<float>(rg.d_origins, 3 * rays), d_d = be.download<float>(rg.d_directions, 3 * rays);
  // The position-only chain (no direction term) differs by exactly the summed direction gradients.
  RayGradients rg_pos{be.zeros<float>(3 * rays), be.zeros<float>(3 * rays)};
  EXPECT_OK(be->ray_gradients(batch, rays, gp, BufferHandle{}, rg_pos));
  const auto d_d_pos = be.download<float>(rg_pos.d_directions, 3 * rays);
  EXPECT_EQ(be.download<float>(rg_pos.d_origins, 3 * rays), d_o);

  const Reference ref(fp.config);
  const std::vector<double> p(fp.params.begin(), fp.params.end());
  auto ray_loss = [&](int r, const double* o, const double* d) {
    double T = 1.0, C[3] = {0, 0, 0};
    for (std::uint32_t i = ranges[2 * r]; i < ranges[2 * r] + ranges[2 * r + 1]; ++i) {
      const double x[3] = {o[0] + t[i] * d[0], o[1] + t[i] * d[1], o[2] + t[i] * d[2]};
      double s, c[3];
      reference_forward_d(ref, p, x, d, s, c);
      const double alpha = 1.0 - std::exp(-s * dt[i]);
      for (int k = 0; k < 3; ++k) C[k] += T * alpha * c[k];
      T *= 1.0 - alpha;
    }
    double L = 0;
    for (int k = 0; k < 3; ++k) L += ray_u[3 * r + k] * (C[k] + T * config.background[k]);
    return L;
  };
  double rms = 0;
  for (int i = 0; i < 3 * rays; ++i) rms += static_cast<double>(d_o[i]) * d_o[i] + static_cast<double>(d_d[i]) * d_d[i];
  rms = std::sqrt(rms / (6 * rays));
  ASSERT_GT(rms, 1e-3);
  for (int r = 0; r < rays; ++r) {
    for (int a = 0; a < 3; ++a) {
      double o[3], d[3];
      for (int k = 0; k < 3; ++k) {
        o[k] = origins[3 * r + k];
        d[k] = dirs[3 * r + k];
      }
      const double h = 1e-6;
      o[a] += h;
      const double up = ray_loss(r, o, d);
      o[a] -= 2 * h;
      const double down = ray_loss(r, o, d);
      o[a] += h;
      const double numeric_o = (up - down) / (2 * h);
      d[a] += h;
      const double dup = ray_loss(r, o, d);
      d[a] -= 2 * h;
      const double ddown = ray_loss(r, o, d);
      const double numeric_d = (dup - ddown) / (2 * h);
      EXPECT_NEAR(d_o[3 * r + a], numeric_o, 3e-3 * std::fabs(numeric_o) + 3e-4 * rms) << "ray " << r << " origin " << a;
      EXPECT_NEAR(d_d[3 * r + a], numeric_d, 3e-3 * std::fabs(numeric_d) + 3e-4 * rms) << "ray " << r << " dir " << a;
      if (r == 3) {
        EXPECT_EQ(d_o[3 * r + a], 0.0f);  // no samples
        EXPECT_EQ(d_d[3 * r + a], 0.0f);
      }
    }
  }
  // Direction term by hand: d_d - d_d_pos = sum of the samples' direction gradients.
  const auto g_dir = be.download<float>(gd, 3 * S);
  for (int r = 0; r < rays; ++r)
    for (int a = 0; a < 3; ++a) {
      double sum = 0;
      for (std::uint32_t i = ranges[2 * r]; i < ranges[2 * r] + ranges[2 * r + 1]; ++i) sum += g_dir[3 * i + a];
      EXPECT_NEAR(d_d[3 * r + a] - d_d_pos[3 * r + a], sum, 1e-5 + 1e-4 * std::fabs(sum));
    }
  EXPECT_OK(be->release_workspace(ws));
}

// ---------------------------------------------------------------------------------------------
// Compositing, losses, Adam.

struct RaySamples {
  std::vector<float> t, dt, sigma, rgb;
  std::vector<std::uint32_t> ranges;
};

RaySamples random_rays(int rays, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  RaySamples s;
  std::uint32_t first = 0;
  for (int r = 0; r < rays; ++r) {
    const std::uint32_t n = r == 2 ? 0 : 1 + rng() % 12;
    s.ranges.push_back(first);
    s.ranges.push_back(n);
    float t = 0.2f + u(rng);
    for (std::uint32_t i = 0; i < n; ++i) {
      const float dt = 0.01f + 0.05f * u(rng);
      s.t.push_back(t);
      s.dt.push_back(dt);
      s.sigma.push_back(30.0f * u(rng) * u(rng));
      for (int k = 0; k < 3; ++k) s.rgb.push_back(u(rng));
      t += dt;
    }
    first += n;
  }
  return s;
}

// Eq. 3-5 in double: colour (with background) and depth of one ray.
void reference_composite(const RaySamples& s, int r, const std::vector<double>& sigma,
                         const std::vector<double>& rgb, const float bg[3], double C[3], double& D) {
  double T = 1.0;
  C[0] = C[1] = C[2] = D = 0.0;
  for (std::uint32_t i = s.ranges[2 * r]; i < s.ranges[2 * r] + s.ranges[2 * r + 1]; ++i) {
    const double alpha = 1.0 - std::exp(-sigma[i] * s.dt[i]);
    for (int k = 0; k < 3; ++k) C[k] += T * alpha * rgb[3 * i + k];
    D += T * alpha * s.t[i];
    T *= 1.0 - alpha;
  }
  for (int k = 0; k < 3; ++k) C[k] += T * bg[k];
}

TEST(GpuCpuComposite, ForwardAndGradientsMatchTheReference) {
  Backend be;
  const int rays = 9;
  const RaySamples s = random_rays(rays, 5);
  const std::uint32_t S = static_cast<std::uint32_t>(s.t.size());
  CompositeConfig config;
  config.background[0] = 0.2f;
  config.background[1] = 0.5f;
  config.background[2] = 0.9f;
  config.min_transmittance = 0.0f;  // no termination: a smooth function for differences
  SampleBatch batch;
  batch.t = be.upload(s.t);
  batch.dt = be.upload(s.dt);
  batch.ray_ranges = be.upload(s.ranges);
  batch.capacity = S;
  BufferHandle sigma = be.upload(s.sigma), rgb = be.upload(s.rgb);
  CompositeOutput out{be.zeros<float>(3 * rays), be.zeros<float>(rays), be.zeros<float>(rays),
                      be.zeros<float>(S)};
  EXPECT_OK(be->composite_forward(config, batch, rays, sigma, rgb, out));
  const auto C = be.download<float>(out.rgb, 3 * rays), D = be.download<float>(out.depth, rays);
  const auto O = be.download<float>(out.opacity, rays), W = be.download<float>(out.weights, S);
  std::vector<double> sig(s.sigma.begin(), s.sigma.end()), col(s.rgb.begin(), s.rgb.end());
  for (int r = 0; r < rays; ++r) {
    double c[3], d;
    reference_composite(s, r, sig, col, config.background, c, d);
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(C[3 * r + k], c[k], 1e-5);
    EXPECT_NEAR(D[r], d, 1e-5);
    double wsum = 0;
    for (std::uint32_t i = s.ranges[2 * r]; i < s.ranges[2 * r] + s.ranges[2 * r + 1]; ++i) wsum += W[i];
    EXPECT_NEAR(O[r], wsum, 1e-5);
  }
  // L = sum u . C + v D (depth loss path included).
  std::mt19937 rng(9);
  std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
  std::vector<float> dC(3 * rays), dD(rays);
  for (auto& x : dC) x = uni(rng);
  for (auto& x : dD) x = uni(rng);
  BufferHandle gs = be.zeros<float>(S), gc = be.zeros<float>(3 * S);
  EXPECT_OK(
      be->composite_backward(config, batch, rays, sigma, rgb, out, be.upload(dC), be.upload(dD), gs, gc));
  const auto g_sigma = be.download<float>(gs, S), g_rgb = be.download<float>(gc, 3 * S);
  auto loss = [&](const std::vector<double>& sg, const std::vector<double>& cl) {
    double L = 0;
    for (int r = 0; r < rays; ++r) {
      double c[3], d;
      reference_composite(s, r, sg, cl, config.background, c, d);
      for (int k = 0; k < 3; ++k) L += dC[3 * r + k] * c[k];
      L += dD[r] * d;
    }
    return L;
  };
  for (std::uint32_t i = 0; i < S; ++i) {
    const double h = 1e-6;
    auto sp = sig, sm = sig;
    sp[i] += h;
    sm[i] -= h;
    EXPECT_NEAR(g_sigma[i], (loss(sp, col) - loss(sm, col)) / (2 * h), 1e-4) << "sigma " << i;
    for (int k = 0; k < 3; ++k) {
      auto cp = col, cm = col;
      cp[3 * i + k] += h;
      cm[3 * i + k] -= h;
      EXPECT_NEAR(g_rgb[3 * i + k], (loss(sig, cp) - loss(sig, cm)) / (2 * h), 1e-5) << "rgb " << i;
    }
  }
}

TEST(GpuCpuComposite, UniformMediumAndEarlyTermination) {
  // A constant sigma along a ray: T = exp(-sigma sum dt), C = (1 - T) c + T bg. With the
  // default min_transmittance, samples past T < 1e-4 weigh exactly 0.
  Backend be;
  const std::uint32_t n = 200;
  std::vector<float> t(n), dt(n, 0.01f), sigma(n, 5.0f), rgb(3 * n, 0.25f);
  for (std::uint32_t i = 0; i < n; ++i) t[i] = 0.5f + 0.01f * i;
  std::vector<std::uint32_t> ranges = {0, 50, 50, 150};      // ray 0: 50 samples (T = e^-2.5); ray 1: 150
  for (std::uint32_t i = 50; i < n; ++i) sigma[i] = 100.0f;  // ray 1: T falls below 1e-4 after 10 samples
  SampleBatch batch;
  batch.t = be.upload(t);
  batch.dt = be.upload(dt);
  batch.ray_ranges = be.upload(ranges);
  CompositeConfig config;
  config.background[0] = config.background[1] = config.background[2] = 1.0f;
  CompositeOutput out{be.zeros<float>(6), be.zeros<float>(2), be.zeros<float>(2), be.zeros<float>(n)};
  EXPECT_OK(be->composite_forward(config, batch, 2, be.upload(sigma), be.upload(rgb), out));
  const auto C = be.download<float>(out.rgb, 6), O = be.download<float>(out.opacity, 2);
  const auto W = be.download<float>(out.weights, n);
  const double T0 = std::exp(-2.5);
  EXPECT_NEAR(C[0], (1 - T0) * 0.25 + T0, 1e-5);
  EXPECT_NEAR(O[0], 1 - T0, 1e-5);
  // Ray 1: exp(-100*0.01*k) < 1e-4 from k = 10 on: samples 60.. carry no weight.
  for (std::uint32_t i = 50; i < 60; ++i) EXPECT_GT(W[i], 0.0f);
  for (std::uint32_t i = 60; i < n; ++i) EXPECT_EQ(W[i], 0.0f);
  EXPECT_NEAR(O[1], 1 - std::exp(-10.0), 1e-5);
}

TEST(GpuCpuLoss, ColorAndDepthLossesAndDerivatives) {
  Backend be;
  std::vector<float> pred = {0.1f, 0.5f, 0.9f, 0.3f, 0.3f, 0.3f};
  std::vector<float> target = {0.2f, 0.5f, 0.5f, 1.0f, 0.0f, 0.35f, 0.3f, 1.0f};
  BufferHandle p = be.upload(pred), t = be.upload(target), d = be.zeros<float>(6);
  double loss = 0;
  EXPECT_OK(be->color_loss(LossConfig{}, p, t, 2, d, loss));
  // MSE over 6 elements: residuals -0.1, 0, 0.4, 0.3, -0.05, 0.
  EXPECT_NEAR(loss, (0.01 + 0.16 + 0.09 + 0.0025) / 6.0, 1e-7);
  auto g = be.download<float>(d, 6);
  EXPECT_NEAR(g[0], 2 * (0.1 - 0.2) / 6, 1e-7);
  EXPECT_NEAR(g[2], 2 * 0.4 / 6, 1e-7);
  LossConfig huber{LossKind::huber, 0.1f};
  EXPECT_OK(be->color_loss(huber, p, t, 2, d, loss));
  // 0.5*0.01, 0, 0.1*(0.4-0.05), 0.1*(0.3-0.05), 0.5*0.0025, 0.
  EXPECT_NEAR(loss, (0.005 + 0.035 + 0.025 + 0.00125) / 6.0, 1e-7);
  g = be.download<float>(d, 6);
  EXPECT_NEAR(g[2], 0.1 / 6, 1e-7);   // clipped at delta
  EXPECT_NEAR(g[0], -0.1 / 6, 1e-7);  // |r| = delta: still quadratic
  // Depth: targets of 0 are skipped; mean over the rest, times the weight.
  std::vector<float> dp = {1.0f, 2.0f, 3.0f}, dt = {1.5f, 0.0f, 2.0f};
  BufferHandle dd = be.zeros<float>(3);
  EXPECT_OK(be->depth_loss(LossConfig{}, 0.5f, be.upload(dp), be.upload(dt), 3, dd, loss));
  EXPECT_NEAR(loss, 0.5 * (0.25 + 1.0) / 2, 1e-7);
  const auto gd = be.download<float>(dd, 3);
  EXPECT_NEAR(gd[0], 0.5 * 2 * (-0.5) / 2, 1e-7);
  EXPECT_EQ(gd[1], 0.0f);
  EXPECT_NEAR(gd[2], 0.5 * 2 * 1.0 / 2, 1e-7);
}

TEST(GpuCpuAdam, MatchesAHandComputation) {
  Backend be;
  std::vector<float> p = {1.0f, -2.0f, 0.5f, 3.0f}, m(4, 0.0f), v(4, 0.0f);
  BufferHandle P = be.upload(p), M = be.upload(m), V = be.upload(v);
  AdamConfig c;
  c.learning_rate = 0.1f;
  c.l2 = 0.01f;
  const std::vector<std::vector<float>> steps = {{0.5f, 0.0f, -1.0f, 2.0f}, {0.25f, 0.0f, 0.0f, -1.0f}};
  // By hand in double: only offsets 1..3 are updated (offset 1, count 3); zero gradients skipped.
  std::vector<double> hp(p.begin(), p.end()), hm(4, 0.0), hv(4, 0.0);
  for (std::size_t s = 0; s < steps.size(); ++s) {
    EXPECT_OK(be->adam_step(c, P, be.upload(steps[s]), M, V, 1, 3, s + 1));
    for (int i = 1; i < 4; ++i) {
      if (steps[s][i] == 0.0f) continue;
      const double g = steps[s][i] + 0.01 * hp[i];
      hm[i] = 0.9 * hm[i] + 0.1 * g;
      hv[i] = 0.99 * hv[i] + 0.01 * g * g;
      const double mh = hm[i] / (1 - std::pow(0.9, s + 1)), vh = hv[i] / (1 - std::pow(0.99, s + 1));
      hp[i] -= 0.1 * mh / (std::sqrt(vh) + 1e-15);
    }
  }
  const auto got = be.download<float>(P, 4), gm = be.download<float>(M, 4);
  EXPECT_EQ(got[0], 1.0f);   // outside the range
  EXPECT_EQ(got[1], -2.0f);  // gradient always 0: untouched
  EXPECT_EQ(gm[1], 0.0f);
  for (int i = 2; i < 4; ++i) EXPECT_NEAR(got[i], hp[i], 1e-6) << i;
  for (int i = 2; i < 4; ++i) EXPECT_NEAR(gm[i], hm[i], 1e-7) << i;
  // Entry 2 had g = 0 at step 2: its moments are those of step 1 (no decay).
  EXPECT_NEAR(gm[2], 0.1 * (-1.0 + 0.01 * 0.5), 1e-7);
}

// simd::transpose (8 x 8 register tiles, scalar edges) against the definition, bit for bit, on
// shapes with full tiles, edges in both directions and padded leading dimensions.
TEST(GpuCpuSimd, TransposeMatchesTheDefinition) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  for (const auto& shape : std::vector<std::array<int, 4>>{{32, 256, 256, 32}, {64, 256, 256, 64}, {13, 21, 24, 17}, {8, 8, 8, 8}, {3, 40, 41, 5}}) {
    const int rows = shape[0], cols = shape[1], lds = shape[2], ldd = shape[3];
    std::vector<float> src(static_cast<std::size_t>(rows) * lds), dst(static_cast<std::size_t>(cols) * ldd, -7.0f);
    for (auto& x : src) x = u(rng);
    orbeez::gpu_cpu::simd::transpose(src.data(), rows, cols, lds, dst.data(), ldd);
    for (int r = 0; r < rows; ++r)
      for (int c = 0; c < cols; ++c) ASSERT_EQ(dst[static_cast<std::size_t>(c) * ldd + r], src[static_cast<std::size_t>(r) * lds + c]) << rows << "x" << cols << " at " << r << "," << c;
    for (int c = 0; c < cols; ++c)
      for (int r = rows; r < ldd; ++r) ASSERT_EQ(dst[static_cast<std::size_t>(c) * ldd + r], -7.0f) << "padding written";
  }
}

// The vectorised Adam (branch-free, target_clones) against the scalar loop it replaced, in fp32
// with the same operation order: bit for bit, on an odd count (vector tails), 30 % zero
// gradients (entries left untouched, moments not decayed), with L2, over 5 steps, 2 threads.
TEST(GpuCpuAdam, VectorisedStepEqualsTheScalarLoopBitwise) {
  Backend be;
  const std::size_t n = 10007;
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  std::vector<float> p(n), m(n, 0.0f), v(n, 0.0f);
  for (auto& x : p) x = u(rng);
  BufferHandle P = be.upload(p), M = be.upload(m), V = be.upload(v);
  AdamConfig c;
  c.learning_rate = 0.01f;
  c.l2 = 1e-3f;
  for (std::uint64_t step = 1; step <= 5; ++step) {
    std::vector<float> g(n);
    for (auto& x : g) x = u(rng) < -0.4f ? 0.0f : 0.1f * u(rng);
    EXPECT_OK(be->adam_step(c, P, be.upload(g), M, V, 0, n, step));
    const float inv_c1 = static_cast<float>(1.0 / (1.0 - std::pow(static_cast<double>(c.beta1), static_cast<double>(step))));
    const float inv_c2 = static_cast<float>(1.0 / (1.0 - std::pow(static_cast<double>(c.beta2), static_cast<double>(step))));
    for (std::size_t i = 0; i < n; ++i) {
      float gi = g[i];
      if (gi == 0.0f) continue;
      gi += c.l2 * p[i];
      m[i] = c.beta1 * m[i] + (1.0f - c.beta1) * gi;
      v[i] = c.beta2 * v[i] + (1.0f - c.beta2) * gi * gi;
      const float m_hat = m[i] * inv_c1, v_hat = v[i] * inv_c2;
      p[i] -= c.learning_rate * m_hat / (std::sqrt(v_hat) + c.epsilon);
    }
  }
  const auto gp = be.download<float>(P, n), gm = be.download<float>(M, n), gv = be.download<float>(V, n);
  EXPECT_EQ(0, std::memcmp(gp.data(), p.data(), n * sizeof(float)));
  EXPECT_EQ(0, std::memcmp(gm.data(), m.data(), n * sizeof(float)));
  EXPECT_EQ(0, std::memcmp(gv.data(), v.data(), n * sizeof(float)));
}

// ---------------------------------------------------------------------------------------------
// Occupancy grid and marching on an analytic sphere.

constexpr float kCentre[3] = {0.5f, 0.5f, 0.5f};
constexpr float kRadius = 0.25f;

float sphere_sdf(const float* p) {
  const float d[3] = {p[0] - kCentre[0], p[1] - kCentre[1], p[2] - kCentre[2]};
  return std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) - kRadius;
}

// Cell bounds of grid index `cell`.
void cell_bounds(std::uint32_t cell, int R, float lo[3], float& size) {
  const std::uint32_t R3 = R * R * R;
  const int c = static_cast<int>(cell / R3);
  const std::uint32_t l = cell % R3;
  const std::uint32_t xyz[3] = {l % R, (l / R) % R, l / (R * R)};
  size = std::ldexp(1.0f, c) / R;
  for (int a = 0; a < 3; ++a) lo[a] = 0.5f - std::ldexp(0.5f, c) + xyz[a] * size;
}

// Occupancy grid whose occupied cells are those the sphere (solid) overlaps, set through
// occupancy_update with decay 0.
OccupancyGrid sphere_grid(Backend& be, int R, int cascades, std::uint32_t* occupied_out = nullptr) {
  OccupancyGrid g;
  g.resolution = R;
  g.cascades = cascades;
  const std::uint32_t total = cascades * R * R * R;
  g.density = be.zeros<float>(total);
  g.bitfield = be.zeros<std::uint8_t>(total / 8);
  std::vector<std::uint32_t> cells(total);
  std::vector<float> density(total);
  std::uint32_t occupied = 0;
  for (std::uint32_t i = 0; i < total; ++i) {
    float lo[3], size;
    cell_bounds(i, R, lo, size);
    const float centre[3] = {lo[0] + size / 2, lo[1] + size / 2, lo[2] + size / 2};
    const bool overlaps = sphere_sdf(centre) < 0.5f * std::sqrt(3.0f) * size;
    cells[i] = i;
    density[i] = overlaps ? 1000.0f : 0.0f;
    occupied += overlaps;
  }
  OccupancyUpdateConfig u;
  u.decay = 0.0f;
  EXPECT_OK(be->occupancy_update(g, u, be.upload(cells), be.upload(density), total));
  if (occupied_out) *occupied_out = occupied;
  return g;
}

struct Marched {
  MarchResult result;
  std::vector<float> pos, t, dt;
  std::vector<std::uint32_t> ranges;
};

Marched march(Backend& be, const OccupancyGrid& g, const MarchConfig& mc, const std::vector<float>& o,
              const std::vector<float>& d, std::uint32_t capacity) {
  const std::uint32_t n = static_cast<std::uint32_t>(o.size() / 3);
  RayBatch rays{be.upload(o), be.upload(d), n};
  SampleBatch s{be.zeros<float>(3 * capacity), be.zeros<float>(3 * capacity),  be.zeros<float>(capacity),
                be.zeros<float>(capacity),     be.zeros<std::uint32_t>(2 * n), capacity};
  Marched m;
  EXPECT_OK(be->march_rays(g, mc, rays, s, m.result));
  m.pos = be.download<float>(s.positions, 3 * capacity);
  m.t = be.download<float>(s.t, capacity);
  m.dt = be.download<float>(s.dt, capacity);
  m.ranges = be.download<std::uint32_t>(s.ray_ranges, 2 * n);
  return m;
}

// Rays from outside the whole grid (z = -1.2, outside cascade 1's [-0.5, 1.5]) towards the sphere.
void sphere_rays(int n, std::vector<float>& o, std::vector<float>& d, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-0.4f, 0.4f);
  for (int i = 0; i < n; ++i) {
    const float origin[3] = {0.5f + u(rng), 0.5f + u(rng), -1.2f};
    const float target[3] = {0.5f + u(rng), 0.5f + u(rng), 0.5f};
    float dir[3], norm = 0;
    for (int a = 0; a < 3; ++a) {
      dir[a] = target[a] - origin[a];
      norm += dir[a] * dir[a];
    }
    norm = std::sqrt(norm);
    for (int a = 0; a < 3; ++a) {
      o.push_back(origin[a]);
      d.push_back(dir[a] / norm);
    }
  }
}

// Distance along the ray to the sphere's entry, or -1 when the ray passes more than 0.9 radius off
// centre (grazing rays are left out of the "must hit" check).
float sphere_entry(const float* o, const float* d) {
  float oc[3], b = 0, c = 0;
  for (int a = 0; a < 3; ++a) {
    oc[a] = o[a] - kCentre[a];
    b += oc[a] * d[a];
    c += oc[a] * oc[a];
  }
  const float miss2 = c - b * b;  // squared distance of the line from the centre
  if (miss2 > 0.81f * kRadius * kRadius) return -1.0f;
  return -b - std::sqrt(kRadius * kRadius - miss2);
}

TEST(GpuCpuMarch, SkipsEmptyCellsAndSamplesTheSphere) {
  Backend be;
  const int R = 64, cascades = 2;
  const OccupancyGrid g = sphere_grid(be, R, cascades);
  std::vector<float> o, d;
  sphere_rays(400, o, d, 1);
  // One ray that misses the grid entirely and one through empty space only.
  o.insert(o.end(), {3.0f, 3.0f, -2.0f, 0.05f, 0.05f, -1.0f});
  d.insert(d.end(), {0.0f, 0.0f, 1.0f, 0.0f, 0.0f, 1.0f});
  MarchConfig mc;
  const Marched m = march(be, g, mc, o, d, 400000);
  ASSERT_FALSE(m.result.capacity_reached);
  ASSERT_GT(m.result.sample_count, 1000u);
  const float cell_diagonal = std::sqrt(3.0f) / R;
  int hits = 0;
  for (std::uint32_t r = 0; r < 402; ++r) {
    const std::uint32_t first = m.ranges[2 * r], n = m.ranges[2 * r + 1];
    if (r > 0) {
      EXPECT_EQ(first, m.ranges[2 * r - 2] + m.ranges[2 * r - 1]);
    }
    bool inside = false;
    for (std::uint32_t i = first; i < first + n; ++i) {
      // Only occupied cells are sampled: every sample lies within a cell diagonal of the solid.
      ASSERT_LT(sphere_sdf(&m.pos[3 * i]), cell_diagonal) << "ray " << r;
      // Steps as configured; positions on the ray at t.
      EXPECT_FLOAT_EQ(m.dt[i], std::min(std::max(m.t[i] * mc.cone_angle, mc.min_step), mc.max_step));
      for (int a = 0; a < 3; ++a) EXPECT_NEAR(m.pos[3 * i + a], o[3 * r + a] + m.t[i] * d[3 * r + a], 1e-5f);
      if (i > first) {
        EXPECT_GE(m.t[i], m.t[i - 1] + m.dt[i - 1] - 1e-6f);
      }
      inside = inside || sphere_sdf(&m.pos[3 * i]) <= 0.0f;
    }
    if (r >= 400) {
      EXPECT_EQ(n, 0u) << "ray " << r << " should find no occupied cell";
      continue;
    }
    const float entry = sphere_entry(&o[3 * r], &d[3 * r]);
    if (entry < 0) continue;
    ++hits;
    ASSERT_GT(n, 0u) << "ray " << r << " hits the sphere at t = " << entry;
    EXPECT_TRUE(inside) << "ray " << r;
    // The first sample is no later than one step past the surface (nothing occupied is skipped).
    EXPECT_LE(m.t[first], entry + m.dt[first] + 1e-4f) << "ray " << r;
    EXPECT_GE(m.t[first], entry - 2 * cell_diagonal) << "ray " << r;
  }
  EXPECT_GT(hits, 60);
}

TEST(GpuCpuMarch, ConeStepsCapacityJitterAndLimits) {
  Backend be;
  const int R = 64;
  const OccupancyGrid g = sphere_grid(be, R, 3);
  std::vector<float> o, d;
  sphere_rays(64, o, d, 2);
  // Large cone angle: steps grow with t, capped at max_step, and the coarser cascade is consulted.
  MarchConfig cone;
  cone.cone_angle = 0.05f;
  cone.max_step = 0.04f;
  const Marched mc = march(be, g, cone, o, d, 100000);
  ASSERT_GT(mc.result.sample_count, 0u);
  for (std::uint32_t i = 0; i < mc.result.sample_count; ++i) {
    EXPECT_FLOAT_EQ(mc.dt[i], std::min(std::max(mc.t[i] * 0.05f, cone.min_step), 0.04f));
    EXPECT_LT(sphere_sdf(&mc.pos[3 * i]), 2 * std::sqrt(3.0f) * 2 / R);  // within cascade-1 cells
  }
  // Capacity: the samples kept are the unlimited run's first ones, in ray order.
  MarchConfig plain;
  const Marched full = march(be, g, plain, o, d, 100000);
  const std::uint32_t cap = full.result.sample_count / 3;
  const Marched part = march(be, g, plain, o, d, cap);
  EXPECT_TRUE(part.result.capacity_reached);
  EXPECT_EQ(part.result.sample_count, cap);
  for (std::uint32_t i = 0; i < cap; ++i) ASSERT_EQ(part.t[i], full.t[i]);
  std::uint32_t kept = 0;
  for (std::size_t r = 0; r < part.ranges.size() / 2; ++r) {
    kept += part.ranges[2 * r + 1];
    EXPECT_LE(part.ranges[2 * r] + part.ranges[2 * r + 1], cap);
  }
  EXPECT_EQ(kept, cap);
  // max_samples_per_ray and t_far.
  MarchConfig limited;
  limited.max_samples_per_ray = 5;
  const Marched lim = march(be, g, limited, o, d, 100000);
  for (std::size_t r = 0; r < lim.ranges.size() / 2; ++r) EXPECT_LE(lim.ranges[2 * r + 1], 5u);
  MarchConfig near_far;
  near_far.t_far = 1.6f;
  const Marched nf = march(be, g, near_far, o, d, 100000);
  for (std::uint32_t i = 0; i < nf.result.sample_count; ++i) EXPECT_LT(nf.t[i], 1.6f);
  // Jitter: repeatable for a seed, different for another, first sample within one step.
  MarchConfig j1;
  j1.jitter = true;
  j1.seed = 5;
  const Marched a = march(be, g, j1, o, d, 100000), b = march(be, g, j1, o, d, 100000);
  j1.seed = 6;
  const Marched c = march(be, g, j1, o, d, 100000);
  EXPECT_EQ(a.t, b.t);
  EXPECT_NE(a.t, c.t);
}

TEST(GpuCpuOccupancy, DecayMaxBitfieldAndCellSampling) {
  Backend be;
  const int R = 16, C = 2;
  const std::uint32_t total = C * R * R * R;
  OccupancyGrid g;
  g.resolution = R;
  g.cascades = C;
  std::vector<float> density(total, 0.0f);
  density[10] = 100.0f;  // decays to 95 < threshold (0.01 / min_step = 5.91) ? no: stays occupied
  density[11] = 6.0f;    // decays to 5.7: no longer occupied
  density[12] = 1.0f;
  g.density = be.upload(density);
  g.bitfield = be.zeros<std::uint8_t>(total / 8);
  std::vector<std::uint32_t> cells = {12, 12, 4000};
  std::vector<float> fresh = {3.0f, 8.0f, 7.0f};
  EXPECT_OK(be->occupancy_update(g, OccupancyUpdateConfig{}, be.upload(cells), be.upload(fresh), 3));
  const auto dens = be.download<float>(g.density, total);
  const auto bits = be.download<std::uint8_t>(g.bitfield, total / 8);
  EXPECT_FLOAT_EQ(dens[10], 95.0f);
  EXPECT_FLOAT_EQ(dens[11], 5.7f);
  EXPECT_FLOAT_EQ(dens[12], 8.0f);  // max(0.95, 3, 8)
  EXPECT_FLOAT_EQ(dens[4000], 7.0f);
  const float threshold = 0.01f / (1.7320508f / 1024.0f);
  int set = 0;
  for (std::uint32_t i = 0; i < total; ++i) {
    const bool bit = (bits[i / 8] >> (i % 8)) & 1;
    EXPECT_EQ(bit, dens[i] > threshold) << i;
    set += bit;
  }
  EXPECT_EQ(set, 3);  // 10, 12, 4000
  // Sampling: uniform cells anywhere, occupied picks only among {10, 12, 4000}; each position
  // inside its cell.
  BufferHandle pos = be.zeros<float>(3 * 300), cel = be.zeros<std::uint32_t>(300);
  std::uint32_t count = 0;
  EXPECT_OK(be->occupancy_sample_cells(g, 200, 100, 9, pos, cel, count));
  EXPECT_EQ(count, 300u);
  const auto p = be.download<float>(pos, 900);
  const auto c = be.download<std::uint32_t>(cel, 300);
  std::set<std::uint32_t> distinct_uniform;
  for (std::uint32_t i = 0; i < 300; ++i) {
    ASSERT_LT(c[i], total);
    if (i < 200)
      distinct_uniform.insert(c[i]);
    else
      EXPECT_TRUE(c[i] == 10 || c[i] == 12 || c[i] == 4000) << c[i];
    float lo[3], size;
    cell_bounds(c[i], R, lo, size);
    for (int a = 0; a < 3; ++a) {
      EXPECT_GE(p[3 * i + a], lo[a]);
      EXPECT_LE(p[3 * i + a], lo[a] + size);
    }
  }
  EXPECT_GT(distinct_uniform.size(), 190u);  // 200 draws out of 8192 cells
  // Cells outside the grid are refused, with the grid untouched.
  std::vector<std::uint32_t> bad = {total};
  const Status s = be->occupancy_update(g, OccupancyUpdateConfig{}, be.upload(bad), be.upload(fresh), 1);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("outside the grid"), std::string::npos) << s.message();
}

TEST(GpuCpuTriangulation, CountersConcentrateOnAPlane) {
  // Grid occupied on the slab around the plane z = 0.6; rays straight down +z; densities from
  // the analytic plane (opaque below it), so the composite weights peak at the plane.
  Backend be;
  const int R = 32;
  const std::uint32_t total = R * R * R;
  OccupancyGrid g;
  g.resolution = R;
  g.cascades = 1;
  std::vector<std::uint32_t> all(total);
  std::vector<float> dens(total);
  for (std::uint32_t i = 0; i < total; ++i) {
    all[i] = i;
    const float z = (static_cast<float>(i / (R * R)) + 0.5f) / R;
    dens[i] = std::fabs(z - 0.6f) < 2.0f / R ? 1000.0f : 0.0f;
  }
  g.density = be.zeros<float>(total);
  g.bitfield = be.zeros<std::uint8_t>(total / 8);
  OccupancyUpdateConfig u;
  u.decay = 0;
  EXPECT_OK(be->occupancy_update(g, u, be.upload(all), be.upload(dens), total));
  std::vector<float> o, d;
  for (int i = 0; i < 100; ++i) {
    o.insert(o.end(), {0.05f + 0.009f * i, 0.3f + 0.004f * i, -0.2f});
    d.insert(d.end(), {0.0f, 0.0f, 1.0f});
  }
  const Marched m = march(be, g, MarchConfig{}, o, d, 100000);
  const std::uint32_t S = m.result.sample_count;
  ASSERT_GT(S, 100u);
  std::vector<float> sigma(S), rgb(3 * S, 0.5f);
  for (std::uint32_t i = 0; i < S; ++i)
    sigma[i] = m.pos[3 * i + 2] > 0.6f ? 4000.0f : 0.0f;  // alpha 0.999 per step
  SampleBatch batch{be.upload(m.pos), be.zeros<float>(3 * S), be.upload(m.t),
                    be.upload(m.dt),  be.upload(m.ranges),    S};
  CompositeOutput out{be.zeros<float>(300), be.zeros<float>(100), be.zeros<float>(100), be.zeros<float>(S)};
  EXPECT_OK(be->composite_forward(CompositeConfig{}, batch, 100, be.upload(sigma), be.upload(rgb), out));
  BufferHandle counters = be.zeros<std::uint32_t>(total);
  EXPECT_OK(be->triangulation_accumulate(g, counters, batch, out.weights, S, 0.1f));
  auto cnt = be.download<std::uint32_t>(counters, total);
  std::uint32_t sum = 0;
  for (std::uint32_t i = 0; i < total; ++i) {
    if (!cnt[i]) continue;
    sum += cnt[i];
    const float z_lo = static_cast<float>(i / (R * R)) / R;
    EXPECT_LE(z_lo, 0.6f + 1e-6f);             // the cell holding the plane ...
    EXPECT_GT(z_lo + 1.0f / R, 0.6f - 1e-6f);  // ... and no other
  }
  EXPECT_EQ(sum, 100u);  // one sample per ray carries > 0.1 of the weight (the first past z = 0.6)
  // Boost: every sparse point adds `boost` to its cell.
  std::vector<float> pts = {0.5f, 0.5f, 0.6f, 0.51f, 0.5f, 0.6f, 0.9f, 0.1f, 0.6f, 5.0f, 5.0f, 5.0f};
  std::fill(cnt.begin(), cnt.end(), 0u);
  BufferHandle c2 = be.upload(cnt);
  EXPECT_OK(be->triangulation_boost(g, c2, be.upload(pts), 4, 1000));
  cnt = be.download<std::uint32_t>(c2, total);
  std::uint32_t cell_a, cell_b;
  ASSERT_TRUE(core::cell_of(&pts[0], R, 1, cell_a));
  ASSERT_TRUE(core::cell_of(&pts[6], R, 1, cell_b));
  EXPECT_EQ(cnt[cell_a], 2000u);  // two points share a cell
  EXPECT_EQ(cnt[cell_b], 1000u);
  std::uint64_t all_sum = 0;
  for (auto x : cnt) all_sum += x;
  EXPECT_EQ(all_sum, 3000u);  // the point outside the grid is dropped
}

// The marcher's exponent arithmetic (kernels.h: pow2f, frexp_exponent_clamped, cascade_of,
// cell_in_cascade) replaced libm's ldexp / frexp calls at every step; the results must be those
// of the libm definitions exactly, or march_rays / render_rays would move samples.
int reference_cascade_of(const float p[3]) {
  const float m = std::max({std::fabs(p[0] - 0.5f), std::fabs(p[1] - 0.5f), std::fabs(p[2] - 0.5f)});
  int e = 0;
  std::frexp(2.0f * m, &e);
  int c = std::max(e, 0);
  if (c > 0) {
    const float lo = 0.5f - std::ldexp(0.5f, c - 1), hi = 0.5f + std::ldexp(0.5f, c - 1);
    bool inside = true;
    for (int a = 0; a < 3; ++a) inside = inside && p[a] >= lo && p[a] < hi;
    if (inside) --c;
  }
  return c;
}
std::uint32_t reference_cell_in_cascade(const float p[3], int c, int resolution) {
  const float size = std::ldexp(1.0f, c);
  const float lo = 0.5f - 0.5f * size;
  const float scale = static_cast<float>(resolution) / size;
  std::uint32_t xyz[3];
  for (int a = 0; a < 3; ++a) {
    const float x = std::floor((p[a] - lo) * scale);
    xyz[a] = static_cast<std::uint32_t>(std::min(std::max(x, 0.0f), static_cast<float>(resolution - 1)));
  }
  const auto R = static_cast<std::uint32_t>(resolution);
  return xyz[0] + R * (xyz[1] + R * xyz[2]) + static_cast<std::uint32_t>(c) * R * R * R;
}

TEST(GpuCpuGrid, ExponentArithmeticEqualsLibm) {
  for (int e = -126; e <= 127; ++e) EXPECT_EQ(core::pow2f(e), std::ldexp(1.0f, e)) << e;
  std::vector<float> xs = {0.0f, -0.0f, std::numeric_limits<float>::denorm_min(), 1e-40f,
                           std::numeric_limits<float>::min(), 0.25f, 0.5f, 0.999999f, 1.0f, 1.5f, 2.0f, 3.0f,
                           1e30f, std::numeric_limits<float>::max()};
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> exponent(-40.0f, 40.0f);
  for (int i = 0; i < 20000; ++i) xs.push_back(std::exp2(exponent(rng)));
  for (const float x : xs) {
    int e = 0;
    std::frexp(x, &e);
    EXPECT_EQ(core::frexp_exponent_clamped(x), std::max(e, 0)) << x;
  }
  EXPECT_EQ(core::frexp_exponent_clamped(std::numeric_limits<float>::infinity()), 0);
  EXPECT_EQ(core::frexp_exponent_clamped(std::nanf("")), 0);

  // Points across five cascades, on their cubes' faces and cell boundaries and at random.
  std::vector<std::array<float, 3>> points;
  for (int c = 0; c < 5; ++c) {
    const float half = std::ldexp(0.5f, c);
    for (const float v : {0.5f - half, 0.5f + half, std::nextafter(0.5f + half, 0.0f), 0.5f, 0.5f - half / 64})
      points.push_back({v, 0.5f, 0.5f}), points.push_back({0.3f, v, v}), points.push_back({v, v, v});
  }
  std::uniform_real_distribution<float> coordinate(-8.0f, 9.0f);
  for (int i = 0; i < 50000; ++i) points.push_back({coordinate(rng), coordinate(rng), coordinate(rng)});
  int cascades_seen[6] = {};
  for (const auto& p : points) {
    const int c = core::cascade_of(p.data());
    ASSERT_EQ(c, reference_cascade_of(p.data())) << p[0] << " " << p[1] << " " << p[2];
    ++cascades_seen[std::min(c, 5)];
    for (int k = 0; k < 5; ++k) {
      std::uint32_t xyz[3];
      const std::uint32_t cell = core::cell_in_cascade(p.data(), k, 32, xyz);
      ASSERT_EQ(cell, reference_cell_in_cascade(p.data(), k, 32));
      EXPECT_EQ(cell, xyz[0] + 32 * (xyz[1] + 32 * xyz[2]) + k * 32u * 32 * 32);
    }
  }
  for (int c = 0; c < 5; ++c) EXPECT_GT(cascades_seen[c], 0) << c;  // every branch ran
}

// ---------------------------------------------------------------------------------------------
// Rays against camera.h.

Camera distorted_camera() {
  Camera c;
  c.model = CameraModel::pinhole_radtan;
  c.width = 64;
  c.height = 48;
  c.fx = 52.0;
  c.fy = 51.0;
  c.cx = 31.7;
  c.cy = 24.2;
  c.distortion = {0.2624, -0.9531, -0.0054, 0.0026, 1.1633};  // TUM fr1's calibration
  return c;
}

RayFrame frame_of(const Camera& cam, const double R[9], const double t[3], float depth_to_field) {
  RayFrame f{};
  for (int i = 0; i < 9; ++i) f.R_field_cam[i] = static_cast<float>(R[i]);
  for (int i = 0; i < 3; ++i) f.t_field_cam[i] = static_cast<float>(t[i]);
  f.fx = static_cast<float>(cam.fx);
  f.fy = static_cast<float>(cam.fy);
  f.cx = static_cast<float>(cam.cx);
  f.cy = static_cast<float>(cam.cy);
  for (int i = 0; i < 5; ++i) f.distortion[i] = static_cast<float>(cam.distortion[i]);
  f.depth_to_field = depth_to_field;
  f.width = cam.width;
  f.height = cam.height;
  f.pixel_offset = 0;
  f.depth_offset = ~0ull;
  return f;
}

// A rotation about an oblique axis and a translation.
void test_pose(double R[9], double t[3]) {
  const double ax[3] = {0.3, -0.5, 0.81}, n = std::sqrt(0.09 + 0.25 + 0.6561), angle = 0.7;
  const double x = ax[0] / n, y = ax[1] / n, z = ax[2] / n, c = std::cos(angle), s = std::sin(angle);
  const double m[9] = {c + x * x * (1 - c),     x * y * (1 - c) - z * s, x * z * (1 - c) + y * s,
                       y * x * (1 - c) + z * s, c + y * y * (1 - c),     y * z * (1 - c) - x * s,
                       z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)};
  std::copy(m, m + 9, R);
  t[0] = 0.4;
  t[1] = 0.55;
  t[2] = -0.3;
}

// Pixel of a field-space point seen by the posed camera (camera.h's projection, distortion on).
Eigen::Vector2d project_field(const Camera& cam, const double R[9], const double t[3],
                              const Eigen::Vector3d& p) {
  Eigen::Vector3d rel = p - Eigen::Vector3d(t[0], t[1], t[2]), pc;
  for (int r = 0; r < 3; ++r) pc[r] = R[r] * rel[0] + R[3 + r] * rel[1] + R[6 + r] * rel[2];  // R^T (p - t)
  return cam.project(pc);
}

TEST(GpuCpuRays, CameraRaysReprojectToTheirPixels) {
  Backend be;
  const Camera cam = distorted_camera();
  double R[9], t[3];
  test_pose(R, t);
  const RayFrame f = frame_of(cam, R, t, 1.0f);
  const std::uint32_t first = 100, n = cam.width * cam.height - 100;
  RayBatch out{be.zeros<float>(3 * n), be.zeros<float>(3 * n), n};
  EXPECT_OK(be->camera_rays(f, first, n, out));
  const auto o = be.download<float>(out.origins, 3 * n), d = be.download<float>(out.directions, 3 * n);
  double worst = 0;
  for (std::uint32_t i = 0; i < n; ++i) {
    const std::uint32_t pixel = first + i;
    const Eigen::Vector3d dir(d[3 * i], d[3 * i + 1], d[3 * i + 2]);
    EXPECT_NEAR(dir.norm(), 1.0, 1e-6);
    for (int a = 0; a < 3; ++a) EXPECT_FLOAT_EQ(o[3 * i + a], static_cast<float>(t[a]));
    const Eigen::Vector3d p = Eigen::Vector3d(t[0], t[1], t[2]) + 2.5 * dir;
    const Eigen::Vector2d uv = project_field(cam, R, t, p);
    worst = std::max(worst, (uv - Eigen::Vector2d(pixel % cam.width, pixel / cam.width)).norm());
  }
  EXPECT_LT(worst, 2e-3);  // pixels, fp32 undistortion at TUM fr1's corners
  // Past the image: refused.
  const Status s = be->camera_rays(f, first, n + 1, out);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
}

TEST(GpuCpuRays, TrainingRaysCarryTheirPixelsColourAndDepth) {
  Backend be;
  const Camera cam = distorted_camera();
  double R[9], t[3];
  test_pose(R, t);
  // Two frames, the second 2x2 smaller in pixels and offset in the images buffer, with depth.
  Camera small = cam;
  small.width = 32;
  small.height = 24;
  std::vector<RayFrame> frames = {frame_of(cam, R, t, 0.5f), frame_of(small, R, t, 0.5f)};
  const std::uint64_t px0 = 64ull * 48, px1 = 32ull * 24;
  std::vector<std::uint8_t> images(4 * px0 + 4 * px1 + 4 * px1);
  frames[1].pixel_offset = 4 * px0;
  frames[1].depth_offset = 4 * px0 + 4 * px1;
  auto paint = [&](std::uint64_t offset, const Camera& c, std::uint8_t tag) {
    for (int y = 0; y < c.height; ++y)
      for (int x = 0; x < c.width; ++x) {
        std::uint8_t* p = &images[offset + 4 * (y * c.width + x)];
        p[0] = static_cast<std::uint8_t>(x * 3);
        p[1] = static_cast<std::uint8_t>(y * 5);
        p[2] = tag;
        p[3] = 255;
      }
  };
  paint(0, cam, 10);
  paint(4 * px0, small, 200);
  for (std::uint64_t i = 0; i < px1; ++i) {
    const float z = 1.0f + 0.01f * static_cast<float>(i % 32);  // depth grows with x
    std::memcpy(&images[frames[1].depth_offset + 4 * i], &z, 4);
  }
  BufferHandle fb;
  EXPECT_OK(be->alloc(frames.size() * sizeof(RayFrame), fb));
  EXPECT_OK(be->upload(fb, 0, frames.data(), frames.size() * sizeof(RayFrame)));
  const std::uint32_t n = 4000;
  TrainingRays out{{be.zeros<float>(3 * n), be.zeros<float>(3 * n), n},
                   be.zeros<float>(4 * n),
                   be.zeros<float>(n),
                   be.zeros<std::uint32_t>(n)};
  EXPECT_OK(be->sample_training_rays(fb, 2, be.upload(images), n, 77, out));
  const auto o = be.download<float>(out.rays.origins, 3 * n),
             d = be.download<float>(out.rays.directions, 3 * n);
  const auto rgba = be.download<float>(out.target_rgba, 4 * n),
             depth = be.download<float>(out.target_depth, n);
  const auto fr = be.download<std::uint32_t>(out.ray_frame, n);
  int in_second = 0;
  for (std::uint32_t i = 0; i < n; ++i) {
    const Camera& c = fr[i] == 0 ? cam : small;
    ASSERT_LT(fr[i], 2u);
    in_second += fr[i];
    const Eigen::Vector3d dir(d[3 * i], d[3 * i + 1], d[3 * i + 2]);
    const Eigen::Vector2d uv =
        project_field(c, R, t, Eigen::Vector3d(o[3 * i], o[3 * i + 1], o[3 * i + 2]) + dir);
    const long x = std::lround(uv.x()), y = std::lround(uv.y());
    EXPECT_NEAR(uv.x(), x, 2e-3);
    EXPECT_NEAR(uv.y(), y, 2e-3);
    EXPECT_FLOAT_EQ(rgba[4 * i], static_cast<float>(x * 3) / 255.0f);
    EXPECT_FLOAT_EQ(rgba[4 * i + 1], static_cast<float>(y * 5) / 255.0f);
    EXPECT_FLOAT_EQ(rgba[4 * i + 2], (fr[i] ? 200.0f : 10.0f) / 255.0f);
    if (fr[i] == 0) {
      EXPECT_EQ(depth[i], 0.0f);  // no depth for frame 0
    } else {
      // z * depth_to_field / cos: the field distance of the surface point along the unit ray.
      const float z = 1.0f + 0.01f * static_cast<float>(x);
      Eigen::Vector3d pc;
      for (int r = 0; r < 3; ++r)
        pc[r] = R[r] * dir[0] + R[3 + r] * dir[1] + R[6 + r] * dir[2];  // camera frame
      EXPECT_NEAR(depth[i], z * 0.5 / pc.z(), 1e-5);
    }
  }
  // Uniform over pixels: the small frame holds 768 of 3840 pixels (20%).
  EXPECT_NEAR(in_second / static_cast<double>(n), 0.2, 0.03);
  // Repeatable for the seed.
  EXPECT_OK(be->sample_training_rays(fb, 2, be.upload(images), n, 77, out));
  EXPECT_EQ(be.download<float>(out.rays.directions, 3 * n), d);
}

// ---------------------------------------------------------------------------------------------
// A whole training step, memory, bad input.

struct StepOutputs {
  std::vector<float> gradients, ray_rgb;
  double loss = 0;
};

StepOutputs training_step(int threads, std::uint64_t seed) {
  Backend be(threads);
  const FieldConfig config = small_config();
  const FieldLayout L = field_layout(config);
  BufferHandle params = be.zeros<float>(L.total), grads = be.zeros<float>(L.total);
  EXPECT_OK(be->field_init(config, params, 3));
  const OccupancyGrid g = sphere_grid(be, 32, 1);
  const Camera cam = distorted_camera();
  double R[9], t[3];
  test_pose(R, t);
  RayFrame f = frame_of(cam, R, t, 1.0f);
  f.t_field_cam[0] = 0.5f - 1.2f * f.R_field_cam[2];  // look at the sphere from 1.2 away
  f.t_field_cam[1] = 0.5f - 1.2f * f.R_field_cam[5];
  f.t_field_cam[2] = 0.5f - 1.2f * f.R_field_cam[8];
  std::vector<std::uint8_t> image(4ull * cam.width * cam.height, 128);
  BufferHandle fb;
  EXPECT_OK(be->alloc(sizeof(RayFrame), fb));
  EXPECT_OK(be->upload(fb, 0, &f, sizeof(RayFrame)));
  const std::uint32_t n = 700, cap = 200000;
  TrainingRays tr{{be.zeros<float>(3 * n), be.zeros<float>(3 * n), n}, be.zeros<float>(4 * n), {}, {}};
  EXPECT_OK(be->sample_training_rays(fb, 1, be.upload(image), n, seed, tr));
  SampleBatch s{be.zeros<float>(3 * cap), be.zeros<float>(3 * cap),       be.zeros<float>(cap),
                be.zeros<float>(cap),     be.zeros<std::uint32_t>(2 * n), cap};
  MarchConfig mc;
  mc.jitter = true;
  mc.seed = seed;
  MarchResult mr;
  EXPECT_OK(be->march_rays(g, mc, tr.rays, s, mr));
  EXPECT_GT(mr.sample_count, 1000u);
  WorkspaceHandle ws;
  EXPECT_OK(be->create_workspace(ws));
  BufferHandle sigma = be.zeros<float>(cap), rgb = be.zeros<float>(3 * cap);
  FieldQuery q{s.positions, s.directions, mr.sample_count, false};
  EXPECT_OK(be->field_forward(config, params, q, FieldOutput{sigma, rgb}, ws));
  CompositeOutput co{be.zeros<float>(3 * n), be.zeros<float>(n), be.zeros<float>(n), {}};
  EXPECT_OK(be->composite_forward(CompositeConfig{}, s, n, sigma, rgb, co));
  BufferHandle d_ray = be.zeros<float>(3 * n), d_sigma = be.zeros<float>(cap),
               d_rgb = be.zeros<float>(3 * cap);
  StepOutputs result;
  EXPECT_OK(be->color_loss(LossConfig{}, co.rgb, tr.target_rgba, n, d_ray, result.loss));
  EXPECT_OK(be->composite_backward(CompositeConfig{}, s, n, sigma, rgb, co, d_ray, {}, d_sigma, d_rgb));
  EXPECT_OK(be->field_backward(config, params, q, d_sigma, d_rgb, ws, grads));
  result.gradients = be.download<float>(grads, L.total);
  result.ray_rgb = be.download<float>(co.rgb, 3 * n);
  return result;
}

TEST(GpuCpuDeterminism, SameSeedAndThreadsGiveBitwiseIdenticalSteps) {
  const StepOutputs a = training_step(2, 5), b = training_step(2, 5);
  ASSERT_EQ(a.gradients.size(), b.gradients.size());
  EXPECT_EQ(0, std::memcmp(a.gradients.data(), b.gradients.data(), a.gradients.size() * sizeof(float)));
  EXPECT_EQ(a.loss, b.loss);
  // One thread: the same numbers up to the order of the MLP-gradient sums.
  const StepOutputs c = training_step(1, 5);
  EXPECT_EQ(a.ray_rgb, c.ray_rgb);
  double max_g = 0, max_diff = 0;
  std::size_t non_finite = 0;  // std::max would skip a NaN, so count them apart
  for (std::size_t i = 0; i < a.gradients.size(); ++i) {
    non_finite += !std::isfinite(a.gradients[i]) || !std::isfinite(c.gradients[i]);
    max_g = std::max(max_g, std::fabs(static_cast<double>(a.gradients[i])));
    max_diff = std::max(max_diff, std::fabs(static_cast<double>(a.gradients[i]) - c.gradients[i]));
  }
  EXPECT_EQ(non_finite, 0u);
  EXPECT_GT(max_g, 0.0);
  EXPECT_LT(max_diff, 1e-5 * max_g);
  // Another seed: other rays.
  const StepOutputs d = training_step(2, 6);
  EXPECT_NE(a.loss, d.loss);
}

TEST(GpuCpuMemory, CapUsageAndPeak) {
  Backend be(2, 1);  // 1 MiB cap
  BufferHandle a, b, c;
  EXPECT_OK(be->alloc(600 << 10, a));
  const Status s = be->alloc(600 << 10, b);
  EXPECT_EQ(s.code(), StatusCode::out_of_memory);
  EXPECT_NE(s.message().find("memory_limit_mb"), std::string::npos) << s.message();
  MemoryUsage u;
  EXPECT_OK(be->memory_usage(u));
  EXPECT_EQ(u.used_bytes, 600u << 10);
  EXPECT_EQ(u.limit_bytes, 1u << 20);
  EXPECT_OK(be->release(a));
  EXPECT_OK(be->alloc(300 << 10, b));
  EXPECT_OK(be->alloc(300 << 10, c));
  EXPECT_OK(be->memory_usage(u));
  EXPECT_EQ(u.used_bytes, 600u << 10);
  EXPECT_EQ(u.peak_bytes, 600u << 10);
  // Workspaces count too: a forward whose activations do not fit is refused.
  const FieldConfig config = small_config();
  WorkspaceHandle ws;
  EXPECT_OK(be->create_workspace(ws));
  FieldProblem fp;
  BufferHandle params, pos, dir, dens, rgb;
  EXPECT_OK(be->release(b));
  EXPECT_OK(be->release(c));
  std::vector<float> many_pos(3 * 2000, 0.5f), many_dir(3 * 2000, 0.0f);
  params = be.upload(fp.params);
  pos = be.upload(many_pos);
  dir = be.upload(many_dir);
  dens = be.zeros<float>(2000);
  rgb = be.zeros<float>(6000);
  const Status f =
      be->field_forward(config, params, FieldQuery{pos, dir, 2000, false}, FieldOutput{dens, rgb}, ws);
  EXPECT_EQ(f.code(), StatusCode::out_of_memory) << f.to_string();
  EXPECT_OK(be->field_forward(config, params, FieldQuery{pos, dir, 2000, false}, FieldOutput{dens, rgb}, {}));
  BackendInfo info;
  EXPECT_OK(be->info(info));
  EXPECT_FALSE(info.is_gpu);
  EXPECT_EQ(info.threads, 2);
  EXPECT_NE(info.device_name.find("CPU"), std::string::npos);
}

TEST(GpuCpuBadInput, ClearStatusesInsteadOfCrashes) {
  Backend be;
  const FieldConfig config = small_config();
  BufferHandle small = be.zeros<float>(10), unknown{999999};
  float x[4] = {};
  Status s = be->upload(small, 32, x, 16);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  s = be->download(unknown, 0, x, 4);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("not a live buffer"), std::string::npos) << s.message();
  s = be->field_init(config, small, 1);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("params"), std::string::npos) << s.message();
  FieldConfig odd = config;
  odd.density_hidden = 20;
  s = be->field_init(odd, small, 1);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("density_hidden"), std::string::npos) << s.message();
  WorkspaceHandle ws;
  EXPECT_OK(be->create_workspace(ws));
  const FieldLayout L = field_layout(config);
  BufferHandle params = be.zeros<float>(L.total);
  s = be->field_backward(config, params, FieldQuery{small, small, 1, false}, small, small, ws, params);
  EXPECT_EQ(s.code(), StatusCode::failed_precondition) << s.to_string();
  s = be->synchronize(StreamHandle{12345});
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  StreamHandle st;
  EXPECT_OK(be->create_stream(st));
  EXPECT_OK(be->upload(small, 0, x, 16, st));
  EXPECT_OK(be->synchronize(st));
  EXPECT_OK(be->destroy_stream(st));
  EXPECT_EQ(be->destroy_stream(st).code(), StatusCode::invalid_argument);
  OccupancyGrid g;
  g.resolution = 7;
  MarchResult mr;
  s = be->march_rays(g, MarchConfig{}, RayBatch{}, SampleBatch{}, mr);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_EQ(be->release(unknown).code(), StatusCode::invalid_argument);
  EXPECT_EQ(be->adam_step(AdamConfig{}, small, small, small, small, 0, 10, 0).code(),
            StatusCode::invalid_argument);
  EXPECT_EQ(be->adam_step(AdamConfig{}, small, small, small, small, 5, 10, 1).code(),
            StatusCode::invalid_argument);
  // Before configure.
  Plugin* raw = orbeez_plugin_exports::create();
  BufferHandle b;
  EXPECT_EQ(static_cast<ComputeBackend*>(raw)->alloc(16, b).code(), StatusCode::failed_precondition);
  orbeez_plugin_exports::destroy(raw);
}

// ---------------------------------------------------------------------------------------------
// End to end: fit a coloured sphere rendered analytically from four poses.

TEST(GpuCpuEndToEnd, FitsAColouredSphere) {
  Backend be;
  FieldConfig config = small_config();
  config.grid.levels = 8;
  config.grid.base_resolution = 8;
  config.grid.log2_table_size = 15;
  const FieldLayout L = field_layout(config);
  BufferHandle params = be.zeros<float>(L.total), grads = be.zeros<float>(L.total);
  BufferHandle m1 = be.zeros<float>(L.total), m2 = be.zeros<float>(L.total);
  EXPECT_OK(be->field_init(config, params, 1));
  const OccupancyGrid grid = sphere_grid(be, 32, 1);
  // Four pinhole views from 1.3 away; the sphere's colour follows its normal.
  Camera cam;
  cam.width = cam.height = 40;
  cam.fx = cam.fy = 45.0;
  cam.cx = cam.cy = 19.5;
  std::vector<RayFrame> frames;
  std::vector<std::uint8_t> images;
  for (int v = 0; v < 4; ++v) {
    const double a = v * 1.5708 + 0.3;
    const Eigen::Vector3d centre(0.5 + 1.3 * std::sin(a), 0.5 - 0.3, 0.5 - 1.3 * std::cos(a));
    const Eigen::Vector3d z = (Eigen::Vector3d(0.5, 0.5, 0.5) - centre).normalized();
    const Eigen::Vector3d x = Eigen::Vector3d(0, 1, 0).cross(z).normalized(), y = z.cross(x);
    double R[9], t[3] = {centre.x(), centre.y(), centre.z()};
    for (int r = 0; r < 3; ++r) {
      R[3 * r] = x[r];
      R[3 * r + 1] = y[r];
      R[3 * r + 2] = z[r];
    }
    RayFrame f = frame_of(cam, R, t, 1.0f);
    f.pixel_offset = images.size();
    for (int py = 0; py < cam.height; ++py)
      for (int px = 0; px < cam.width; ++px) {
        const Eigen::Vector3d d =
            (x * ((px - cam.cx) / cam.fx) + y * ((py - cam.cy) / cam.fy) + z).normalized();
        const float o[3] = {static_cast<float>(t[0]), static_cast<float>(t[1]), static_cast<float>(t[2])};
        const float df[3] = {static_cast<float>(d.x()), static_cast<float>(d.y()), static_cast<float>(d.z())};
        float rgb[3] = {0, 0, 0};
        const float entry = sphere_entry(o, df);
        float oc[3], b = 0, c2 = 0;
        for (int k = 0; k < 3; ++k) {
          oc[k] = o[k] - kCentre[k];
          b += oc[k] * df[k];
          c2 += oc[k] * oc[k];
        }
        const float disc = b * b - (c2 - kRadius * kRadius);
        if (disc > 0 || entry > 0) {
          const float th = -b - std::sqrt(std::max(disc, 0.0f));
          for (int k = 0; k < 3; ++k) rgb[k] = 0.5f + 0.5f * (o[k] + th * df[k] - kCentre[k]) / kRadius;
        }
        for (int k = 0; k < 3; ++k)
          images.push_back(static_cast<std::uint8_t>(std::lround(255 * std::clamp(rgb[k], 0.0f, 1.0f))));
        images.push_back(255);
      }
    frames.push_back(f);
  }
  BufferHandle fb;
  EXPECT_OK(be->alloc(frames.size() * sizeof(RayFrame), fb));
  EXPECT_OK(be->upload(fb, 0, frames.data(), frames.size() * sizeof(RayFrame)));
  BufferHandle img = be.upload(images);
  const std::uint32_t n = 1024, cap = 1 << 17;
  TrainingRays tr{{be.zeros<float>(3 * n), be.zeros<float>(3 * n), n}, be.zeros<float>(4 * n), {}, {}};
  SampleBatch s{be.zeros<float>(3 * cap), be.zeros<float>(3 * cap),       be.zeros<float>(cap),
                be.zeros<float>(cap),     be.zeros<std::uint32_t>(2 * n), cap};
  WorkspaceHandle ws;
  EXPECT_OK(be->create_workspace(ws));
  BufferHandle sigma = be.zeros<float>(cap), rgb = be.zeros<float>(3 * cap);
  BufferHandle d_sigma = be.zeros<float>(cap), d_rgb = be.zeros<float>(3 * cap),
               d_ray = be.zeros<float>(3 * n);
  CompositeOutput co{be.zeros<float>(3 * n), {}, {}, {}};
  AdamConfig adam;
  adam.learning_rate = 2e-2f;
  double first_loss = 0, last_loss = 0;
  const int steps = 150;
  for (int step = 1; step <= steps; ++step) {
    EXPECT_OK(be->sample_training_rays(fb, 4, img, n, step, tr));
    MarchConfig mc;
    mc.min_step = 1.7320508f / 256.0f;
    mc.jitter = true;
    mc.seed = step;
    MarchResult mr;
    EXPECT_OK(be->march_rays(grid, mc, tr.rays, s, mr));
    FieldQuery q{s.positions, s.directions, mr.sample_count, false};
    EXPECT_OK(be->field_forward(config, params, q, FieldOutput{sigma, rgb}, ws));
    EXPECT_OK(be->composite_forward(CompositeConfig{}, s, n, sigma, rgb, co));
    double loss = 0;
    EXPECT_OK(be->color_loss(LossConfig{}, co.rgb, tr.target_rgba, n, d_ray, loss));
    EXPECT_OK(be->composite_backward(CompositeConfig{}, s, n, sigma, rgb, co, d_ray, {}, d_sigma, d_rgb));
    EXPECT_OK(be->fill_zero(grads, 0, L.total * sizeof(float)));
    EXPECT_OK(be->field_backward(config, params, q, d_sigma, d_rgb, ws, grads));
    EXPECT_OK(be->adam_step(adam, params, grads, m1, m2, 0, L.total, step));
    if (step <= 5) first_loss += loss / 5;
    if (step > steps - 10) last_loss += loss / 10;
  }
  const double psnr_first = -10 * std::log10(first_loss), psnr_last = -10 * std::log10(last_loss);
  std::printf("end-to-end fit: PSNR %.1f dB (first 5 steps) -> %.1f dB (last 10 of %d)\n", psnr_first,
              psnr_last, steps);
  EXPECT_GT(psnr_last, 20.0);
  EXPECT_GT(psnr_last, psnr_first + 8.0);
}

// ---------------------------------------------------------------------------------------------
// render_rays (rounds with early ray termination) against march_rays -> field_forward ->
// composite_forward.

// A field whose density varies strongly in space: the initialised tables scaled up (encoding
// of order 1) and the log-density row made positive and scaled (log-density = 4 |w| . h, h >= 0
// after the ReLU): about three quarters of the rays through the sphere turn opaque (T < 1e-4)
// part way, the rest cross it translucent.
std::vector<float> contrasty_field(const FieldConfig& config, Backend& be) {
  const FieldLayout L = field_layout(config);
  BufferHandle params = be.zeros<float>(L.total);
  EXPECT_OK(be->field_init(config, params, 5));
  std::vector<float> p = be.download<float>(params, L.total);
  for (std::uint64_t i = 0; i < L.hash_count; ++i) p[i] *= 2e4f;
  for (int k = 0; k < config.density_hidden; ++k) p[L.density_w1 + k] = std::fabs(p[L.density_w1 + k]) * 4.0f;
  return p;
}

struct Rendered {
  std::vector<float> rgb, depth, opacity;
  std::uint64_t samples = 0;
  std::uint32_t rounds = 0;
};

Rendered render_reference(Backend& be, const FieldConfig& config, BufferHandle params, const OccupancyGrid& g,
                          const RenderConfig& rc, const std::vector<float>& o, const std::vector<float>& d,
                          std::vector<float>* sigma_out = nullptr, std::vector<std::uint32_t>* ranges_out = nullptr,
                          std::vector<float>* dt_out = nullptr, std::vector<float>* t_out = nullptr) {
  const std::uint32_t n = static_cast<std::uint32_t>(o.size() / 3), cap = 1u << 21;
  RayBatch rays{be.upload(o), be.upload(d), n};
  SampleBatch s{be.zeros<float>(3 * cap), be.zeros<float>(3 * cap),  be.zeros<float>(cap),
                be.zeros<float>(cap),     be.zeros<std::uint32_t>(2 * n), cap};
  MarchResult mr;
  EXPECT_OK(be->march_rays(g, rc.march, rays, s, mr));
  EXPECT_FALSE(mr.capacity_reached);
  BufferHandle sigma = be.zeros<float>(cap), rgb = be.zeros<float>(3 * cap);
  if (mr.sample_count > 0)
    EXPECT_OK(be->field_forward(config, params, FieldQuery{s.positions, s.directions, mr.sample_count, false},
                                FieldOutput{sigma, rgb}, {}));
  CompositeOutput co{be.zeros<float>(3 * n), be.zeros<float>(n), be.zeros<float>(n), {}};
  EXPECT_OK(be->composite_forward(rc.composite, s, n, sigma, rgb, co));
  Rendered r;
  r.rgb = be.download<float>(co.rgb, 3 * n);
  r.depth = be.download<float>(co.depth, n);
  r.opacity = be.download<float>(co.opacity, n);
  r.samples = mr.sample_count;
  if (sigma_out) *sigma_out = be.download<float>(sigma, std::max<std::uint32_t>(1, mr.sample_count));
  if (ranges_out) *ranges_out = be.download<std::uint32_t>(s.ray_ranges, 2 * n);
  if (dt_out) *dt_out = be.download<float>(s.dt, std::max<std::uint32_t>(1, mr.sample_count));
  if (t_out) *t_out = be.download<float>(s.t, std::max<std::uint32_t>(1, mr.sample_count));
  return r;
}

Rendered render_in_rounds(Backend& be, const FieldConfig& config, BufferHandle params, const OccupancyGrid& g,
                          const RenderConfig& rc, const std::vector<float>& o, const std::vector<float>& d) {
  const std::uint32_t n = static_cast<std::uint32_t>(o.size() / 3);
  RayBatch rays{be.upload(o), be.upload(d), n};
  RenderOutput out{be.zeros<float>(3 * n), be.zeros<float>(n), be.zeros<float>(n)};
  RenderStats stats;
  EXPECT_OK(be->render_rays(config, params, g, rc, rays, out, stats));
  Rendered r;
  r.rgb = be.download<float>(out.rgb, 3 * n);
  r.depth = be.download<float>(out.depth, n);
  r.opacity = be.download<float>(out.opacity, n);
  r.samples = stats.samples;
  r.rounds = stats.rounds;
  return r;
}

TEST(GpuCpuRender, RoundsGiveTheReferenceImageWithEarlyTermination) {
  const FieldConfig config = small_config();
  std::vector<float> o, d;
  sphere_rays(700, o, d, 4);
  // A ray that misses the grid, one through empty space only, one starting inside the sphere.
  o.insert(o.end(), {3.0f, 3.0f, -2.0f, 0.05f, 0.05f, -1.0f, 0.5f, 0.52f, 0.47f});
  d.insert(d.end(), {0.0f, 0.0f, 1.0f, 0.0f, 0.0f, 1.0f, 0.0f, 0.6f, 0.8f});
  const std::uint32_t n = static_cast<std::uint32_t>(o.size() / 3);

  // Schedules: the default, one sample per round, a fixed 3; marching: plain, and jittered with
  // cone steps, a sample cap and a near t_far.
  std::vector<RenderConfig> configs(4);
  configs[0].march.min_step = 1.7320508f / 256.0f;
  configs[1] = configs[0];
  configs[1].round_samples = 1;
  configs[2] = configs[0];
  configs[2].min_steps_per_round = configs[2].max_steps_per_round = 3;
  configs[3].march.min_step = 1.7320508f / 512.0f;
  configs[3].march.cone_angle = 1.0f / 64.0f;
  configs[3].march.jitter = true;
  configs[3].march.seed = 77;
  configs[3].march.max_samples_per_ray = 40;
  configs[3].march.t_far = 2.0f;
  configs[3].composite.background[0] = 0.3f;
  configs[3].composite.background[2] = 0.9f;

  for (int threads : {2, 1}) {
    Backend be(threads);
    const OccupancyGrid g = sphere_grid(be, 32, 2);
    BufferHandle params = be.upload(contrasty_field(config, be));
    for (std::size_t k = 0; k < configs.size(); ++k) {
      SCOPED_TRACE("threads " + std::to_string(threads) + ", config " + std::to_string(k));
      const RenderConfig& rc = configs[k];
      std::vector<float> sigma, dt;
      std::vector<std::uint32_t> ranges;
      const Rendered ref = render_reference(be, config, params, g, rc, o, d, &sigma, &ranges, &dt);
      const Rendered got = render_in_rounds(be, config, params, g, rc, o, d);
      // The same samples composited by the same operations: bit for bit.
      EXPECT_EQ(got.rgb, ref.rgb);
      EXPECT_EQ(got.depth, ref.depth);
      EXPECT_EQ(got.opacity, ref.opacity);
      // Samples the reference reaches with T >= min_transmittance (the ones that count): the
      // rounds evaluate those, plus at most steps - 1 past the termination per ray.
      std::uint64_t needed = 0, terminated = 0, translucent = 0, hit = 0;
      for (std::uint32_t r = 0; r < n; ++r) {
        double T = 1.0;
        float Tf = 1.0f;
        const std::uint32_t first = ranges[2 * r], count = ranges[2 * r + 1];
        for (std::uint32_t i = first; i < first + count && Tf >= rc.composite.min_transmittance; ++i) {
          ++needed;
          const float alpha = 1.0f - std::exp(-sigma[i] * dt[i]);
          Tf *= 1.0f - alpha;
          T = Tf;
        }
        if (count > 0) ++hit;
        if (T < rc.composite.min_transmittance) ++terminated;
        if (count > 0 && ref.opacity[r] < 0.9f) ++translucent;
      }
      const std::uint32_t max_steps = std::max(rc.min_steps_per_round, rc.max_steps_per_round);
      EXPECT_GE(got.samples, needed);
      EXPECT_LE(got.samples, needed + terminated * (max_steps - 1));
      if (rc.round_samples == 1) {
        EXPECT_EQ(got.samples, needed);  // one sample per round: exact
        EXPECT_GT(got.rounds, 10u);
      }
      // The scene exercises both outcomes, and termination saves most of the samples.
      EXPECT_GT(terminated, hit / 4) << "rays terminated " << terminated << " of " << hit;
      EXPECT_GT(translucent, 10u);
      if (k == 0) {
        EXPECT_LT(got.samples, ref.samples * 3 / 4) << "rounds " << got.samples << " vs reference " << ref.samples;
        std::printf("render_rays: %llu samples in %u rounds vs %llu marched (%.1fx fewer), %llu of %llu rays terminated\n",
                    static_cast<unsigned long long>(got.samples), got.rounds,
                    static_cast<unsigned long long>(ref.samples), static_cast<double>(ref.samples) / got.samples,
                    static_cast<unsigned long long>(terminated), static_cast<unsigned long long>(hit));
      }
    }
    // Background, opacity 0 and depth 0 for the ray that misses the grid and the empty one.
    const Rendered got = render_in_rounds(be, config, params, g, configs[3], o, d);
    for (std::uint32_t r : {n - 3, n - 2}) {
      EXPECT_EQ(got.opacity[r], 0.0f);
      EXPECT_EQ(got.depth[r], 0.0f);
      EXPECT_EQ(got.rgb[3 * r], 0.3f);
      EXPECT_EQ(got.rgb[3 * r + 2], 0.9f);
    }
    // Scratch is counted in memory_usage.
    MemoryUsage u;
    EXPECT_OK(be->memory_usage(u));
    EXPECT_GT(u.used_bytes, 0u);
    EXPECT_GE(u.peak_bytes, u.used_bytes);
  }
}

// render_rays_readout (SDK 1.6) against the reference path's samples and weights: the same
// image as render_rays, the opacity crossing where the opacity of a homogeneous step reaches the
// level, the density-only mode, and the opacity stop.
struct ReadoutRender {
  Rendered image;
  std::vector<float> crossing;
};
ReadoutRender render_readout(Backend& be, const FieldConfig& config, BufferHandle params, const OccupancyGrid& g,
                             const RenderConfig& rc, const std::vector<float>& o, const std::vector<float>& d,
                             const RenderReadout& readout_in, float rgb_fill = 0.0f) {
  const std::uint32_t n = static_cast<std::uint32_t>(o.size() / 3);
  RayBatch rays{be.upload(o), be.upload(d), n};
  RenderOutput out{be.upload(std::vector<float>(3 * n, rgb_fill)), be.zeros<float>(n), be.zeros<float>(n)};
  RenderReadout readout = readout_in;
  readout.depth_at_level = be.upload(std::vector<float>(n, -1.0f));
  RenderStats stats;
  EXPECT_OK(be->render_rays_readout(config, params, g, rc, rays, out, readout, stats));
  ReadoutRender r;
  r.image.rgb = be.download<float>(out.rgb, 3 * n);
  r.image.depth = be.download<float>(out.depth, n);
  r.image.opacity = be.download<float>(out.opacity, n);
  r.image.samples = stats.samples;
  r.crossing = be.download<float>(readout.depth_at_level, n);
  return r;
}

TEST(GpuCpuRender, ReadoutGivesTheOpacityCrossingDensityOnlyAndTheStop) {
  const FieldConfig config = small_config();
  std::vector<float> o, d;
  sphere_rays(700, o, d, 4);
  o.insert(o.end(), {3.0f, 3.0f, -2.0f, 0.05f, 0.05f, -1.0f});  // misses the grid; empty space only
  d.insert(d.end(), {0.0f, 0.0f, 1.0f, 0.0f, 0.0f, 1.0f});
  const std::uint32_t n = static_cast<std::uint32_t>(o.size() / 3);
  std::vector<RenderConfig> configs(3);
  configs[0].march.min_step = 1.7320508f / 256.0f;
  configs[1] = configs[0];
  configs[1].round_samples = 1;  // one sample per round
  configs[2].march.min_step = 1.7320508f / 512.0f;
  configs[2].march.cone_angle = 1.0f / 64.0f;
  configs[2].march.jitter = true;
  configs[2].march.seed = 77;
  for (int threads : {2, 1}) {
    Backend be(threads);
    const OccupancyGrid g = sphere_grid(be, 32, 2);
    BufferHandle params = be.upload(contrasty_field(config, be));
    for (std::size_t k = 0; k < configs.size(); ++k) {
      const RenderConfig& rc = configs[k];
      std::vector<float> sigma, dt, t;
      std::vector<std::uint32_t> ranges;
      render_reference(be, config, params, g, rc, o, d, &sigma, &ranges, &dt, &t);
      const Rendered plain = render_in_rounds(be, config, params, g, rc, o, d);
      for (const float level : {0.5f, 0.25f}) {
        SCOPED_TRACE("threads " + std::to_string(threads) + ", config " + std::to_string(k) + ", level " +
                     std::to_string(level));
        RenderReadout readout;
        readout.level = level;
        const ReadoutRender full = render_readout(be, config, params, g, rc, o, d, readout);
        // render_rays' image, bit for bit.
        EXPECT_EQ(full.image.rgb, plain.rgb);
        EXPECT_EQ(full.image.depth, plain.depth);
        EXPECT_EQ(full.image.opacity, plain.opacity);
        // The crossing from the reference's weights (composite_forward's float operations): inside
        // the step of the first sample whose running opacity reaches the level, where a homogeneous
        // step's opacity 1 - T_i (1 - alpha_i)^f takes the level.
        std::uint32_t crossed = 0, missed = 0;
        for (std::uint32_t r = 0; r < n; ++r) {
          float T = 1.0f;
          double before = 0.0;
          bool found = false;
          for (std::uint32_t i = ranges[2 * r]; i < ranges[2 * r] + ranges[2 * r + 1]; ++i) {
            if (T < rc.composite.min_transmittance) break;
            const float alpha = 1.0f - std::exp(-sigma[i] * dt[i]);
            const float w = T * alpha;
            T *= 1.0f - alpha;
            if (before + w < level) {
              before += w;
              continue;
            }
            found = true;
            const float x = full.crossing[r];
            ASSERT_GE(x, t[i] - 0.5f * dt[i] - 1e-5f) << "ray " << r;
            ASSERT_LE(x, t[i] + 0.5f * dt[i] + 1e-5f) << "ray " << r;
            const double f = (x - (t[i] - 0.5 * dt[i])) / dt[i];
            const double a = w / (1.0 - before);
            if (a > 1.0 - 1e-6) {
              // An opaque step: the level is reached right at its start (alpha is held below 1).
              EXPECT_LT(f, 0.05) << "ray " << r;
            } else {
              const double reached = before + (1.0 - before) * (1.0 - std::pow(1.0 - a, std::clamp(f, 0.0, 1.0)));
              EXPECT_NEAR(reached, level, 2e-4) << "ray " << r;
            }
            break;
          }
          if (found) {
            ++crossed;
          } else {
            EXPECT_EQ(full.crossing[r], 0.0f) << "ray " << r;  // never reaches the level
            ++missed;
          }
        }
        EXPECT_GT(crossed, n / 4);
        EXPECT_GE(missed, 2u);  // at least the ray that misses the grid and the one through empty space
        // Density only: no colour written (the buffer keeps its fill), everything else the same.
        readout.density_only = true;
        const ReadoutRender dens = render_readout(be, config, params, g, rc, o, d, readout, 7.0f);
        EXPECT_EQ(dens.image.rgb, std::vector<float>(3 * n, 7.0f));
        EXPECT_EQ(dens.image.depth, full.image.depth);
        EXPECT_EQ(dens.image.opacity, full.image.opacity);
        EXPECT_EQ(dens.crossing, full.crossing);
        // The stop: compositing ends at the first sample where the float opacity has reached the
        // stop and the (lower) level has been crossed, so the opacity is the running sum there;
        // the crossings are unchanged.
        readout.stop_opacity = 0.6f;
        const ReadoutRender stopped = render_readout(be, config, params, g, rc, o, d, readout);
        std::uint32_t cut = 0;
        for (std::uint32_t r = 0; r < n; ++r) {
          float T = 1.0f, opacity = 0.0f;
          double before = 0.0;
          bool crossed = false;
          for (std::uint32_t i = ranges[2 * r]; i < ranges[2 * r] + ranges[2 * r + 1]; ++i) {
            if (T < rc.composite.min_transmittance) break;
            const float alpha = 1.0f - std::exp(-sigma[i] * dt[i]);
            const float w = T * alpha;
            opacity += w;
            T *= 1.0f - alpha;
            if (!crossed) {
              crossed = before + w >= level;
              before += w;
            }
            if (opacity >= 0.6f && crossed) break;
          }
          EXPECT_EQ(stopped.image.opacity[r], opacity) << "ray " << r;
          cut += opacity < full.image.opacity[r];
        }
        EXPECT_EQ(stopped.crossing, full.crossing);
        EXPECT_GT(cut, n / 4);
        EXPECT_LT(stopped.image.samples, full.image.samples);
        // A level above the stop is not waited for: rays stop at 0.6 and cross 0.7 only where
        // the stopping sample itself does.
        RenderReadout high = readout;
        high.level = 0.7f;
        const ReadoutRender high_full = render_readout(be, config, params, g, rc, o, d, RenderReadout{0.7f, {}, false, 2.0f});
        const ReadoutRender high_stopped = render_readout(be, config, params, g, rc, o, d, high);
        std::uint32_t lost = 0;
        for (std::uint32_t r = 0; r < n; ++r) {
          if (high_stopped.crossing[r] != 0.0f) {
            EXPECT_EQ(high_stopped.crossing[r], high_full.crossing[r]) << "ray " << r;
          }
          lost += high_stopped.crossing[r] == 0.0f && high_full.crossing[r] > 0.0f;
        }
        EXPECT_GT(lost, n / 20);  // 54 of 702 rays with the finest steps (config 2)
        EXPECT_EQ(high_stopped.image.opacity, stopped.image.opacity);
      }
    }
  }
}

TEST(GpuCpuRender, BadInputGivesClearStatuses) {
  Backend be;
  const FieldConfig config = small_config();
  const OccupancyGrid g = sphere_grid(be, 16, 1);
  BufferHandle params = be.zeros<float>(field_layout(config).total);
  std::vector<float> o = {0.5f, 0.5f, -1.0f}, d = {0.0f, 0.0f, 1.0f};
  RayBatch rays{be.upload(o), be.upload(d), 1};
  RenderOutput out{be.zeros<float>(3), {}, {}};
  RenderStats stats;
  RenderConfig rc;
  EXPECT_OK(be->render_rays(config, params, g, rc, rays, out, stats));
  RenderConfig bad = rc;
  bad.min_steps_per_round = 0;
  Status s = be->render_rays(config, params, g, bad, rays, out, stats);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("min_steps_per_round"), std::string::npos) << s.message();
  bad = rc;
  bad.march.min_step = 0.0f;
  EXPECT_EQ(be->render_rays(config, params, g, bad, rays, out, stats).code(), StatusCode::invalid_argument);
  RenderOutput small{be.zeros<float>(2), {}, {}};
  s = be->render_rays(config, params, g, rc, RayBatch{rays.origins, rays.directions, 1}, small, stats);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("output.rgb"), std::string::npos) << s.message();
  s = be->render_rays(config, params, g, rc, RayBatch{rays.origins, rays.directions, 2}, out, stats);
  EXPECT_NE(s.message().find("rays.origins"), std::string::npos) << s.message();
  // render_rays_readout: the readout's level, stop and buffer; colour may be left out only
  // density-only.
  RenderReadout readout;
  readout.depth_at_level = be.zeros<float>(1);
  EXPECT_OK(be->render_rays_readout(config, params, g, rc, rays, out, readout, stats));
  for (const float level : {0.0f, 1.0f, std::nanf("")}) {
    RenderReadout bad_level = readout;
    bad_level.level = level;
    s = be->render_rays_readout(config, params, g, rc, rays, out, bad_level, stats);
    EXPECT_EQ(s.code(), StatusCode::invalid_argument);
    EXPECT_NE(s.message().find("RenderReadout.level"), std::string::npos) << s.message();
  }
  RenderReadout bad_stop = readout;
  bad_stop.stop_opacity = 0.0f;
  s = be->render_rays_readout(config, params, g, rc, rays, out, bad_stop, stats);
  EXPECT_NE(s.message().find("RenderReadout.stop_opacity"), std::string::npos) << s.message();
  RenderReadout two = readout;
  s = be->render_rays_readout(config, params, g, rc, RayBatch{rays.origins, rays.directions, 1},
                              RenderOutput{be.zeros<float>(3), {}, {}}, RenderReadout{0.5f, be.zeros<float>(0), false, 2.0f},
                              stats);
  EXPECT_NE(s.message().find("readout.depth_at_level"), std::string::npos) << s.message();
  const RenderOutput no_rgb{{}, {}, be.zeros<float>(1)};
  s = be->render_rays_readout(config, params, g, rc, rays, no_rgb, readout, stats);
  EXPECT_NE(s.message().find("output.rgb"), std::string::npos) << s.message();
  two.density_only = true;
  EXPECT_OK(be->render_rays_readout(config, params, g, rc, rays, no_rgb, two, stats));
}

// ---------------------------------------------------------------------------------------------
// SDK 1.5 training-step helpers against values worked out by hand here.

TEST(GpuCpuStepHelpers, OccupancyFinalizeThresholdMasksAndCounts) {
  Backend be;
  const int R = 8;
  const std::size_t cells = R * R * R;  // one cascade, 64 bytes of bits
  // Densities 0, 1, 2, ... 511 (exact in float and in their double sum).
  std::vector<float> density(cells);
  for (std::size_t i = 0; i < cells; ++i) density[i] = static_cast<float>(i);
  OccupancyGrid grid;
  grid.resolution = R;
  grid.cascades = 1;
  grid.density = be.upload(density);
  grid.bitfield = be.zeros<std::uint8_t>(cells / 8);
  // keep_empty: cells 300..303; mean_excluded: cells 256..511 (the upper half).
  std::vector<std::uint8_t> keep(cells / 8, 0), excluded(cells / 8, 0);
  for (int i = 300; i < 304; ++i) keep[i / 8] |= static_cast<std::uint8_t>(1u << (i % 8));
  for (int i = 256; i < 512; ++i) excluded[i / 8] |= static_cast<std::uint8_t>(1u << (i % 8));
  const BufferHandle keep_b = be.upload(keep), excluded_b = be.upload(excluded);

  // Mean over cells 0..255 = 127.5 < the fixed 400: cells 128..511 but 300..303 -> 380 occupied.
  OccupancyFinalizeConfig config;
  config.sigma_threshold = 400.0f;
  OccupancyFinalizeResult r;
  EXPECT_OK(be->occupancy_finalize(grid, config, keep_b, excluded_b, r));
  EXPECT_DOUBLE_EQ(r.mean_density, 127.5);
  EXPECT_FLOAT_EQ(r.threshold, 127.5f);
  EXPECT_EQ(r.occupied_cells, 384u - 4u);
  std::vector<std::uint8_t> bits = be.download<std::uint8_t>(grid.bitfield, cells / 8);
  for (std::size_t i = 0; i < cells; ++i) {
    const bool want = i >= 128 && !(i >= 300 && i < 304);
    EXPECT_EQ(core::cell_occupied(bits.data(), static_cast<std::uint32_t>(i)), want) << "cell " << i;
  }
  // Every cell in the mean (255.5) and a floor above it: the floor wins.
  config.sigma_floor = 500.0f;
  EXPECT_OK(be->occupancy_finalize(grid, config, {}, {}, r));
  EXPECT_DOUBLE_EQ(r.mean_density, 255.5);
  EXPECT_FLOAT_EQ(r.threshold, 500.0f);
  EXPECT_EQ(r.occupied_cells, 11u);  // 501..511
  // The fixed threshold below the mean wins.
  config.sigma_threshold = 10.0f;
  config.sigma_floor = 0.0f;
  EXPECT_OK(be->occupancy_finalize(grid, config, {}, {}, r));
  EXPECT_FLOAT_EQ(r.threshold, 10.0f);
  EXPECT_EQ(r.occupied_cells, 501u);  // 11..511

  // Not adaptive: the bits stay as they are, masked and counted; density is not read.
  std::vector<std::uint8_t> pattern(cells / 8, 0xF0);  // the upper 4 of every 8 cells
  EXPECT_OK(be->upload(grid.bitfield, 0, pattern.data(), pattern.size()));
  config.adaptive = false;
  OccupancyGrid no_density = grid;
  no_density.density = BufferHandle{};
  EXPECT_OK(be->occupancy_finalize(no_density, config, keep_b, {}, r));
  EXPECT_EQ(r.occupied_cells, cells / 2 - 4);  // 300..303 are the set half of byte 37
  EXPECT_EQ(r.threshold, 0.0f);
  bits = be.download<std::uint8_t>(grid.bitfield, cells / 8);
  EXPECT_EQ(bits[37], 0x00);
  EXPECT_EQ(bits[36], 0xF0);

  // Bad input names the argument.
  config.adaptive = true;
  config.sigma_threshold = std::nanf("");
  Status s = be->occupancy_finalize(grid, config, {}, {}, r);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("sigma_threshold"), std::string::npos) << s.message();
  config.sigma_threshold = 1.0f;
  s = be->occupancy_finalize(grid, config, be.zeros<std::uint8_t>(3), {}, r);
  EXPECT_NE(s.message().find("keep_empty"), std::string::npos) << s.message();
}

TEST(GpuCpuStepHelpers, OccupancyMarkCellsRaisesDensityAndSetsBits) {
  Backend be;
  const int R = 8;
  const std::size_t cells = 2 * R * R * R;  // two cascades
  std::vector<float> density(cells, 0.0f);
  density[100] = 5.0f;
  OccupancyGrid grid;
  grid.resolution = R;
  grid.cascades = 2;
  grid.density = be.upload(density);
  grid.bitfield = be.zeros<std::uint8_t>(cells / 8);
  const std::vector<std::uint32_t> marks = {3, 3, 100, 1000, 1023};
  EXPECT_OK(be->occupancy_mark_cells(grid, be.upload(marks), 5, 2.0f));
  const std::vector<float> d = be.download<float>(grid.density, cells);
  const std::vector<std::uint8_t> bits = be.download<std::uint8_t>(grid.bitfield, cells / 8);
  for (std::size_t i = 0; i < cells; ++i) {
    const bool marked = i == 3 || i == 100 || i == 1000 || i == 1023;
    EXPECT_EQ(core::cell_occupied(bits.data(), static_cast<std::uint32_t>(i)), marked) << "cell " << i;
    EXPECT_EQ(d[i], i == 100 ? 5.0f : marked ? 2.0f : 0.0f) << "cell " << i;  // a max, not a write
  }
  // A cell outside the grid: an error naming it, and nothing written.
  const Status s = be->occupancy_mark_cells(grid, be.upload(std::vector<std::uint32_t>{7, 1024}), 2, 9.0f);
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("cells[1] = 1024"), std::string::npos) << s.message();
  EXPECT_EQ(be.download<float>(grid.density, cells)[7], 0.0f);
  EXPECT_EQ(be->occupancy_mark_cells(grid, be.upload(marks), 5, -1.0f).code(), StatusCode::invalid_argument);
  EXPECT_OK(be->occupancy_mark_cells(grid, {}, 0, 1.0f));  // nothing to mark: no cells buffer needed
}

// The affine correction's gradients against central differences of a loss through it, in
// double: L = sum_r sum_c w_rc C'_rc with C' = exp(s_f) C + b_f, so dL/dC' = w.
TEST(GpuCpuStepHelpers, ColorAffineForwardAndBackwardMatchTheModel) {
  Backend be;
  const std::uint32_t rays = 50, frames = 3;
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> unit(0.0f, 1.0f);
  std::vector<float> rgb(3 * rays), w(3 * rays);
  std::vector<std::uint32_t> frame(rays);
  for (std::uint32_t r = 0; r < rays; ++r) {
    frame[r] = r % 5;  // frames 3 and 4 are outside frame_count: left as they are
    for (int c = 0; c < 3; ++c) {
      rgb[3 * r + c] = unit(rng);
      w[3 * r + c] = unit(rng) - 0.5f;
    }
  }
  w[3 * 7 + 1] = std::numeric_limits<float>::infinity();  // ray 7 (frame 2): left out of the sums
  std::vector<double> log_gain(3 * frames), bias(3 * frames);
  std::vector<float> affine(6 * frames);
  for (std::uint32_t f = 0; f < frames; ++f)
    for (int c = 0; c < 3; ++c) {
      log_gain[3 * f + c] = 0.2 * (unit(rng) - 0.5);
      bias[3 * f + c] = 0.1 * (unit(rng) - 0.5);
      affine[6 * f + c] = static_cast<float>(std::exp(log_gain[3 * f + c]));
      affine[6 * f + 3 + c] = static_cast<float>(bias[3 * f + c]);
    }
  const ColorAffine a{be.upload(rgb), be.upload(frame), be.upload(affine), rays, frames};
  const BufferHandle corrected = be.zeros<float>(3 * rays);
  EXPECT_OK(be->color_affine_forward(a, corrected));
  const std::vector<float> out = be.download<float>(corrected, 3 * rays);
  for (std::uint32_t r = 0; r < rays; ++r)
    for (int c = 0; c < 3; ++c) {
      const float want = frame[r] < frames ? affine[6 * frame[r] + c] * rgb[3 * r + c] + affine[6 * frame[r] + 3 + c]
                                           : rgb[3 * r + c];
      EXPECT_EQ(out[3 * r + c], want) << r << " " << c;
    }

  const BufferHandle d = be.upload(w);
  const ColorAffineGradients g{be.zeros<float>(6 * frames), be.zeros<std::uint32_t>(frames)};
  EXPECT_OK(be->color_affine_backward(a, d, g));
  const std::vector<float> d_rgb = be.download<float>(d, 3 * rays);
  const std::vector<float> d_affine = be.download<float>(g.d_frame_affine, 6 * frames);
  const std::vector<std::uint32_t> counts = be.download<std::uint32_t>(g.frame_rays, frames);
  for (std::uint32_t f = 0; f < frames; ++f) EXPECT_EQ(counts[f], f < 3 ? 10u : 0u);
  // Central differences of L in s_fc and b_fc (rays with a non-finite weight left out).
  auto loss = [&](const std::vector<double>& s, const std::vector<double>& b) {
    double sum = 0;
    for (std::uint32_t r = 0; r < rays; ++r) {
      if (frame[r] >= frames || r == 7) continue;
      for (int c = 0; c < 3; ++c)
        sum += w[3 * r + c] * (std::exp(s[3 * frame[r] + c]) * rgb[3 * r + c] + b[3 * frame[r] + c]);
    }
    return sum;
  };
  const double h = 1e-6;
  for (std::uint32_t f = 0; f < frames; ++f)
    for (int c = 0; c < 3; ++c) {
      std::vector<double> sp = log_gain, sm = log_gain, bp = bias, bm = bias;
      sp[3 * f + c] += h;
      sm[3 * f + c] -= h;
      bp[3 * f + c] += h;
      bm[3 * f + c] -= h;
      const double ds = (loss(sp, bias) - loss(sm, bias)) / (2 * h);
      const double db = (loss(log_gain, bp) - loss(log_gain, bm)) / (2 * h);
      EXPECT_NEAR(d_affine[6 * f + c], ds, 1e-5 * (1 + std::abs(ds))) << "frame " << f << " channel " << c;
      EXPECT_NEAR(d_affine[6 * f + 3 + c], db, 1e-5 * (1 + std::abs(db))) << "frame " << f << " channel " << c;
    }
  // dL/dC = g dL/dC' for rays of known frames, unchanged otherwise (ray 7's inf stays inf).
  for (std::uint32_t r = 0; r < rays; ++r)
    for (int c = 0; c < 3; ++c) {
      const float want = frame[r] < frames ? affine[6 * frame[r] + c] * w[3 * r + c] : w[3 * r + c];
      EXPECT_EQ(d_rgb[3 * r + c], want) << r << " " << c;
    }

  // Frame count 0: everything passes through; bad sizes are named.
  EXPECT_OK(be->color_affine_forward(ColorAffine{a.rgb, a.ray_frame, {}, rays, 0}, corrected));
  EXPECT_EQ(be.download<float>(corrected, 3 * rays), rgb);
  const Status s = be->color_affine_backward(a, d, ColorAffineGradients{be.zeros<float>(5), {}});
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("d_frame_affine"), std::string::npos) << s.message();
}

TEST(GpuCpuStepHelpers, NearGradientScalingByDistance) {
  Backend be;
  // t0 = 2: factors (t / 2)^2 below 2, 1 beyond.
  const std::vector<float> t = {0.0f, 0.5f, 1.0f, 2.0f, 3.0f};
  const std::vector<float> want = {0.0f, 0.0625f, 0.25f, 1.0f, 1.0f};
  SampleBatch samples;
  samples.t = be.upload(t);
  const BufferHandle dd = be.upload(std::vector<float>(5, 2.0f));
  const BufferHandle dr = be.upload(std::vector<float>(15, -4.0f));
  const BufferHandle mean = be.zeros<float>(1);
  EXPECT_OK(be->scale_near_gradients(samples, 5, 2.0f, dd, dr, mean));
  const std::vector<float> d_density = be.download<float>(dd, 5), d_rgb = be.download<float>(dr, 15);
  for (int i = 0; i < 5; ++i) {
    EXPECT_EQ(d_density[i], 2.0f * want[i]) << i;
    for (int c = 0; c < 3; ++c) EXPECT_EQ(d_rgb[3 * i + c], -4.0f * want[i]) << i;
  }
  EXPECT_FLOAT_EQ(be.download<float>(mean, 1)[0], (0.0f + 0.0625f + 0.25f + 1.0f + 1.0f) / 5.0f);
  // Off (t0 <= 0) and no samples: factor 1; d_rgb optional.
  EXPECT_OK(be->scale_near_gradients(samples, 5, 0.0f, dd, {}, mean));
  EXPECT_EQ(be.download<float>(dd, 5), d_density);
  EXPECT_EQ(be.download<float>(mean, 1)[0], 1.0f);
  EXPECT_OK(be->scale_near_gradients(samples, 0, 2.0f, dd, {}, {}));
  const Status s = be->scale_near_gradients(samples, 5, std::numeric_limits<float>::infinity(), dd, {}, {});
  EXPECT_EQ(s.code(), StatusCode::invalid_argument);
  EXPECT_NE(s.message().find("t0"), std::string::npos) << s.message();
  EXPECT_NE(be->scale_near_gradients(samples, 6, 2.0f, dd, {}, {}).message().find("samples.t"), std::string::npos);
}

}  // namespace
