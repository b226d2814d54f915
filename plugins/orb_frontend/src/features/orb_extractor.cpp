// ORB extraction after ORB-SLAM2's ORBextractor (paper Sec. IV-A): pyramid, FAST per cell with an
// initial and a fallback threshold, quadtree distribution per level, intensity-centroid angle and
// steered BRIEF on the blurred level.
#include <algorithm>
#include <cmath>
#include <exception>
#include <numeric>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <queue>
#include <stdexcept>
#include <string>
#include <thread>
#include <utility>

#include "orb_features.h"
#include "orb_pattern.h"

namespace orbeez::orb {
namespace {

// Keypoints keep this distance (level pixels) from every level border: the orientation disc and
// the steered pattern reach 15 pixels, plus one so rounding never leaves the image.
constexpr int kEdgeMargin = kPatternRadius + 1;
constexpr int kFastRadius = 3;  // FAST's Bresenham circle; its ROI needs this much context
constexpr int kOrientationRadius = 15;

struct Candidate {
  float x, y;  // level pixels
  float response;
};

// ------------------------------------------------------------------ detection

// FAST over the detection area of one level with the initial threshold, then again with the
// fallback threshold in each cell that got nothing (ORB-SLAM2's ComputeKeyPointsOctTree, cells of
// options.cell_size). One
// full-level pass is cheaper than one FAST call per cell and gives the same corners: a cell's
// corners at the initial threshold are the full pass's corners that fall inside it.
std::vector<Candidate> detect_fast(const cv::Mat& level, const OrbOptions& options) {
  std::vector<Candidate> candidates;
  const int area_w = level.cols - 2 * kEdgeMargin, area_h = level.rows - 2 * kEdgeMargin;
  if (area_w <= 0 || area_h <= 0) return candidates;
  const int cols = std::max(1, area_w / options.cell_size), rows = std::max(1, area_h / options.cell_size);
  const int cell_w = (area_w + cols - 1) / cols, cell_h = (area_h + rows - 1) / rows;

  const int context = kEdgeMargin - kFastRadius;
  const cv::Rect area_roi(context, context, area_w + 2 * kFastRadius, area_h + 2 * kFastRadius);
  std::vector<cv::KeyPoint> corners;
  cv::FAST(level(area_roi), corners, options.fast_threshold, true, cv::FastFeatureDetector::TYPE_9_16);

  std::vector<char> cell_has_corner(static_cast<std::size_t>(cols * rows), 0);
  candidates.reserve(corners.size() + 256);
  for (const auto& c : corners) {
    const float x = c.pt.x + context, y = c.pt.y + context;
    const int cx = std::min(cols - 1, static_cast<int>(x - kEdgeMargin) / cell_w);
    const int cy = std::min(rows - 1, static_cast<int>(y - kEdgeMargin) / cell_h);
    cell_has_corner[static_cast<std::size_t>(cy * cols + cx)] = 1;
    candidates.push_back({x, y, c.response});
  }
  if (options.fast_threshold_min >= options.fast_threshold) return candidates;

  // Runs of horizontally adjacent empty cells share one FAST call (a call costs ~15 us of set-up
  // on a 36x36 patch, and low-texture walls empty whole rows of cells). Within a run, non-maximum
  // suppression then also acts across the cell borders, as the full-level pass does.
  for (int cy = 0; cy < rows; ++cy) {
    const int y0 = kEdgeMargin + cy * cell_h,
              y1 = std::min(kEdgeMargin + (cy + 1) * cell_h, level.rows - kEdgeMargin);
    if (y1 <= y0) continue;
    for (int cx = 0; cx < cols;) {
      if (cell_has_corner[static_cast<std::size_t>(cy * cols + cx)]) {
        ++cx;
        continue;
      }
      int run_end = cx + 1;
      while (run_end < cols && !cell_has_corner[static_cast<std::size_t>(cy * cols + run_end)]) ++run_end;
      const int x0 = kEdgeMargin + cx * cell_w,
                x1 = std::min(kEdgeMargin + run_end * cell_w, level.cols - kEdgeMargin);
      cx = run_end;
      if (x1 <= x0) continue;
      const cv::Rect run_roi(x0 - kFastRadius, y0 - kFastRadius, x1 - x0 + 2 * kFastRadius,
                             y1 - y0 + 2 * kFastRadius);
      corners.clear();
      cv::FAST(level(run_roi), corners, options.fast_threshold_min, true, cv::FastFeatureDetector::TYPE_9_16);
      for (const auto& c : corners)
        candidates.push_back({c.pt.x + run_roi.x, c.pt.y + run_roi.y, c.response});
    }
  }
  return candidates;
}

// ------------------------------------------------------------------ quadtree distribution

struct QuadNode {
  float x0, y0, x1, y1;
  int begin, end;  // range of `order` holding this node's candidates
  bool alive = true;
  int count() const { return end - begin; }
  // A node of one candidate is final; so is a node too small to split meaningfully.
  bool splittable() const { return count() > 1 && x1 - x0 > 1.0f && y1 - y0 > 1.0f; }
};

// Splits `node` into its non-empty quadrants, partitioning its range of `order` in place.
void split_node(const QuadNode& node, const std::vector<Candidate>& cands, std::vector<int>& order,
                std::vector<QuadNode>& out) {
  const float xm = 0.5f * (node.x0 + node.x1), ym = 0.5f * (node.y0 + node.y1);
  auto first = order.begin() + node.begin, last = order.begin() + node.end;
  auto mid_y =
      std::stable_partition(first, last, [&](int i) { return cands[static_cast<std::size_t>(i)].y < ym; });
  auto left_top =
      std::stable_partition(first, mid_y, [&](int i) { return cands[static_cast<std::size_t>(i)].x < xm; });
  auto left_bottom =
      std::stable_partition(mid_y, last, [&](int i) { return cands[static_cast<std::size_t>(i)].x < xm; });
  const auto index = [&](std::vector<int>::iterator it) { return static_cast<int>(it - order.begin()); };
  const QuadNode children[4] = {
      {node.x0, node.y0, xm, ym, index(first), index(left_top)},
      {xm, node.y0, node.x1, ym, index(left_top), index(mid_y)},
      {node.x0, ym, xm, node.y1, index(mid_y), index(left_bottom)},
      {xm, ym, node.x1, node.y1, index(left_bottom), index(last)},
  };
  for (const auto& child : children)
    if (child.count() > 0) out.push_back(child);
}

// ORB-SLAM2's DistributeOctTree: start from ~square nodes over the area, split every node holding
// more than one candidate into quadrants, round by round, until there are `target` nodes (the
// last round splits the most populated nodes first), then keep the strongest candidate of each
// node. Spreads keypoints over textured and weakly textured regions alike. Returns at most
// `target` candidate indices, ascending.
std::vector<int> distribute_quadtree(const std::vector<Candidate>& cands, float x0, float y0, float x1,
                                     float y1, int target) {
  std::vector<int> selected;
  if (target <= 0 || cands.empty()) return selected;
  if (static_cast<int>(cands.size()) <= target) {
    selected.resize(cands.size());
    std::iota(selected.begin(), selected.end(), 0);
    return selected;
  }
  std::vector<int> order(cands.size());
  std::iota(order.begin(), order.end(), 0);

  // Initial nodes: as many side by side as the area is wider than tall.
  const int initial = std::max(1, static_cast<int>(std::lround((x1 - x0) / (y1 - y0))));
  const float node_w = (x1 - x0) / static_cast<float>(initial);
  std::sort(order.begin(), order.end(), [&](int a, int b) {
    return cands[static_cast<std::size_t>(a)].x < cands[static_cast<std::size_t>(b)].x;
  });
  std::vector<QuadNode> nodes;
  {
    int begin = 0;
    for (int i = 0; i < initial; ++i) {
      const float nx1 = i + 1 == initial ? x1 : x0 + node_w * static_cast<float>(i + 1);
      int end = begin;
      while (
          end < static_cast<int>(order.size()) &&
          (i + 1 == initial || cands[static_cast<std::size_t>(order[static_cast<std::size_t>(end)])].x < nx1))
        ++end;
      if (end > begin) nodes.push_back({x0 + node_w * static_cast<float>(i), y0, nx1, y1, begin, end});
      begin = end;
    }
  }

  std::vector<QuadNode> next;
  for (;;) {
    int splittable = 0;
    for (const auto& n : nodes) splittable += n.splittable() ? 1 : 0;
    if (static_cast<int>(nodes.size()) >= target || splittable == 0) break;
    if (static_cast<int>(nodes.size()) + 3 * splittable <= target) {
      next.clear();
      for (const auto& n : nodes) {
        if (n.splittable())
          split_node(n, cands, order, next);
        else
          next.push_back(n);
      }
      nodes.swap(next);
      continue;
    }
    // Last round: split the most populated nodes first until the target is reached.
    std::priority_queue<std::pair<int, int>> by_count;  // (count, -index): ties to the older node
    for (std::size_t i = 0; i < nodes.size(); ++i)
      if (nodes[i].splittable()) by_count.push({nodes[i].count(), -static_cast<int>(i)});
    int alive = static_cast<int>(nodes.size());
    while (alive < target && !by_count.empty()) {
      const std::size_t i = static_cast<std::size_t>(-by_count.top().second);
      by_count.pop();
      nodes[i].alive = false;
      const std::size_t first_child = nodes.size();
      const QuadNode parent = nodes[i];
      split_node(parent, cands, order, nodes);
      alive += static_cast<int>(nodes.size() - first_child) - 1;
      for (std::size_t c = first_child; c < nodes.size(); ++c)
        if (nodes[c].splittable()) by_count.push({nodes[c].count(), -static_cast<int>(c)});
    }
    break;
  }

  for (const auto& n : nodes) {
    if (!n.alive) continue;
    int best = order[static_cast<std::size_t>(n.begin)];
    for (int k = n.begin + 1; k < n.end; ++k) {
      const int i = order[static_cast<std::size_t>(k)];
      const float r = cands[static_cast<std::size_t>(i)].response,
                  rb = cands[static_cast<std::size_t>(best)].response;
      if (r > rb || (r == rb && i < best)) best = i;
    }
    selected.push_back(best);
  }
  // The last split can overshoot by up to three nodes: drop the weakest so the count is exact.
  if (static_cast<int>(selected.size()) > target) {
    std::sort(selected.begin(), selected.end(), [&](int a, int b) {
      const float ra = cands[static_cast<std::size_t>(a)].response,
                  rb = cands[static_cast<std::size_t>(b)].response;
      return ra > rb || (ra == rb && a < b);
    });
    selected.resize(static_cast<std::size_t>(target));
  }
  std::sort(selected.begin(), selected.end());
  return selected;
}

// ------------------------------------------------------------------ orientation and descriptor

// Half-widths of the circular patch per row offset |v| (ORB's disc of radius 15).
struct DiscRows {
  int umax[kOrientationRadius + 1];
  DiscRows() {
    for (int v = 0; v <= kOrientationRadius; ++v)
      umax[v] = static_cast<int>(
          std::floor(std::sqrt(static_cast<double>(kOrientationRadius * kOrientationRadius - v * v))));
  }
};
const DiscRows& disc_rows() {
  static const DiscRows rows;
  return rows;
}

// Intensity-centroid orientation (Rosin; ORB Sec. 3.2): theta = atan2(m01, m10) with the moments
// m_pq = sum x^p y^q I(x, y) over the disc of radius 15 around the keypoint. Degrees, [0, 360).
__attribute__((target_clones("avx512f", "avx2", "default"))) float intensity_centroid_angle(
    const cv::Mat& level, int x, int y) {
  const DiscRows& disc = disc_rows();
  const std::ptrdiff_t step = static_cast<std::ptrdiff_t>(level.step1());
  const std::uint8_t* center = level.ptr<std::uint8_t>(y) + x;
  int m10 = 0, m01 = 0;
  for (int v = -kOrientationRadius; v <= kOrientationRadius; ++v) {
    const int half = disc.umax[std::abs(v)];
    const std::uint8_t* row = center + v * step;
    int row_sum = 0, row_moment = 0;
    for (int u = -half; u <= half; ++u) {
      const int value = row[u];
      row_sum += value;
      row_moment += u * value;
    }
    m10 += row_moment;
    m01 += v * row_sum;
  }
  float angle =
      static_cast<float>(std::atan2(static_cast<double>(m01), static_cast<double>(m10)) * (180.0 / M_PI));
  if (angle < 0) angle += 360.0f;
  if (angle >= 360.0f) angle -= 360.0f;
  return angle;
}

// The pattern as structure-of-arrays so the rotation below vectorises.
struct PatternSoA {
  alignas(64) float x1[kPatternBits], y1[kPatternBits], x2[kPatternBits], y2[kPatternBits];
  PatternSoA() {
    const auto& p = rbrief_pattern();
    for (int i = 0; i < kPatternBits; ++i) {
      x1[i] = p[static_cast<std::size_t>(i)].x1;
      y1[i] = p[static_cast<std::size_t>(i)].y1;
      x2[i] = p[static_cast<std::size_t>(i)].x2;
      y2[i] = p[static_cast<std::size_t>(i)].y2;
    }
  }
};
const PatternSoA& pattern_soa() {
  static const PatternSoA soa;
  return soa;
}

inline int round_half_away(float v) { return static_cast<int>(v + (v >= 0 ? 0.5f : -0.5f)); }

// cos/sin of the steering angle, computed once per keypoint the same way wherever a pattern is
// rotated (descriptor and learning must see identical pixels).
inline void steering(float angle_deg, float& c, float& s) {
  const float angle = angle_deg * static_cast<float>(M_PI / 180.0);
  c = std::cos(angle);
  s = std::sin(angle);
}

// Steered BRIEF (ORB Sec. 4): the pattern rotated by the keypoint angle, each point rounded to a
// pixel of the blurred level, bit i = I(p1_i) < I(p2_i).
__attribute__((target_clones("avx512f", "avx2", "default"))) void steered_brief(const cv::Mat& blurred, int x,
                                                                                int y, float angle_deg,
                                                                                Descriptor& out) {
  const PatternSoA& p = pattern_soa();
  float c, s;
  steering(angle_deg, c, s);
  const int step = static_cast<int>(blurred.step1());
  alignas(64) int offset1[kPatternBits], offset2[kPatternBits];
  for (int i = 0; i < kPatternBits; ++i) {
    offset1[i] =
        round_half_away(p.x1[i] * s + p.y1[i] * c) * step + round_half_away(p.x1[i] * c - p.y1[i] * s);
    offset2[i] =
        round_half_away(p.x2[i] * s + p.y2[i] * c) * step + round_half_away(p.x2[i] * c - p.y2[i] * s);
  }
  const std::uint8_t* center = blurred.ptr<std::uint8_t>(y) + x;
  for (int w = 0; w < 4; ++w) {
    std::uint64_t word = 0;
    for (int b = 0; b < 64; ++b) {
      const int i = w * 64 + b;
      word |= static_cast<std::uint64_t>(center[offset1[i]] < center[offset2[i]]) << b;
    }
    out[static_cast<std::size_t>(w)] = word;
  }
}

constexpr int kMinSide = 2 * kEdgeMargin + 1;  // a level smaller than this has no detection area

// Pyramid by successive bilinear downscaling (ORB-SLAM2); level l is round(size / scale^l).
// Levels too small to hold a keypoint are left empty.
std::vector<cv::Mat> build_pyramid(const cv::Mat& gray, const std::vector<float>& inv_scale) {
  std::vector<cv::Mat> pyramid(inv_scale.size());
  pyramid[0] = gray;
  for (std::size_t l = 1; l < inv_scale.size(); ++l) {
    const cv::Size size(static_cast<int>(std::lround(gray.cols * inv_scale[l])),
                        static_cast<int>(std::lround(gray.rows * inv_scale[l])));
    if (size.width < kMinSide || size.height < kMinSide) break;  // coarser levels hold no feature
    cv::resize(pyramid[l - 1], pyramid[l], size, 0, 0, cv::INTER_LINEAR);
  }
  return pyramid;
}

// rBRIEF compares single pixels, so it reads a smoothed level (ORB-SLAM2: 7x7, sigma 2).
// BORDER_ISOLATED: an ROI's outside pixels must not leak in (the result equals its copy's).
cv::Mat blur_for_descriptor(const cv::Mat& level) {
  cv::Mat blurred;
  cv::GaussianBlur(level, blurred, cv::Size(7, 7), 2.0, 2.0, cv::BORDER_REFLECT_101 | cv::BORDER_ISOLATED);
  return blurred;
}

struct LevelOutput {
  std::vector<Keypoint> keypoints;
  std::vector<Descriptor> descriptors;
};

}  // namespace

// ------------------------------------------------------------------ OrbOptions / OrbExtractor

sdk::Status OrbOptions::check() const {
  const auto bad = [](const std::string& what) {
    return sdk::Status::invalid_argument("ORB options: " + what);
  };
  if (features < 1 || features > 100000)
    return bad("features must be in [1, 100000] (got " + std::to_string(features) + ")");
  if (levels < 1 || levels > 32) return bad("levels must be in [1, 32] (got " + std::to_string(levels) + ")");
  if (!(scale_factor > 1.0f && scale_factor <= 4.0f))
    return bad("scale_factor must be in (1, 4] (got " + std::to_string(scale_factor) + ")");
  if (fast_threshold < 1 || fast_threshold > 254)
    return bad("fast_threshold must be in [1, 254] (got " + std::to_string(fast_threshold) + ")");
  if (fast_threshold_min < 1 || fast_threshold_min > fast_threshold)
    return bad("fast_threshold_min must be in [1, fast_threshold] (got " +
               std::to_string(fast_threshold_min) + " with fast_threshold " + std::to_string(fast_threshold) +
               ")");
  if (cell_size < 8 || cell_size > 1000)
    return bad("cell_size must be in [8, 1000] pixels (got " + std::to_string(cell_size) + ")");
  if (threads < 1 || threads > 64)
    return bad("threads must be in [1, 64] (got " + std::to_string(threads) + ")");
  return sdk::Status::ok();
}

OrbExtractor::OrbExtractor(const OrbOptions& options) : options_(options) {
  if (const sdk::Status status = options.check(); !status.is_ok())
    throw std::invalid_argument(status.message());
  const int levels = options.levels;
  scale_.resize(static_cast<std::size_t>(levels));
  inv_scale_.resize(scale_.size());
  sigma2_.resize(scale_.size());
  inv_sigma2_.resize(scale_.size());
  for (int l = 0; l < levels; ++l) {
    const std::size_t i = static_cast<std::size_t>(l);
    scale_[i] = l == 0 ? 1.0f : scale_[i - 1] * options.scale_factor;
    inv_scale_[i] = 1.0f / scale_[i];
    sigma2_[i] = scale_[i] * scale_[i];
    inv_sigma2_[i] = 1.0f / sigma2_[i];
  }
  // Features per level: n_l = n_0 q^l with q = 1/scale_factor and sum n_l = features, so each level
  // gets a share proportional to its linear size (ORB-SLAM2). The last level takes the remainder.
  const double q = 1.0 / options.scale_factor;
  double desired = options.features * (1.0 - q) / (1.0 - std::pow(q, levels));
  features_per_level_.assign(static_cast<std::size_t>(levels), 0);
  int assigned = 0;
  for (int l = 0; l + 1 < levels; ++l) {
    const int n = std::min(options.features - assigned, static_cast<int>(std::lround(desired)));
    features_per_level_[static_cast<std::size_t>(l)] = n;
    assigned += n;
    desired *= q;
  }
  features_per_level_.back() = std::max(0, options.features - assigned);
}

sdk::Status OrbExtractor::extract_checked(const cv::Mat& gray, FeatureSet& out) const {
  out = FeatureSet();
  if (gray.empty())
    return sdk::Status::invalid_argument("ORB extract: the image is empty; pass a loaded grey image");
  if (gray.type() != CV_8UC1)
    return sdk::Status::invalid_argument(
        "ORB extract: the image must be 8-bit single channel (CV_8UC1), got " +
        std::to_string(gray.channels()) + " channel(s) of depth " + std::to_string(gray.depth()) +
        "; convert with cv::cvtColor to grey");
  if (gray.cols < kMinSide || gray.rows < kMinSide)
    return sdk::Status::invalid_argument("ORB extract: the image is " + std::to_string(gray.cols) + "x" +
                                         std::to_string(gray.rows) + " pixels; both sides must be at least " +
                                         std::to_string(kMinSide));

  // Level sizes are rounded, so coordinates map back with each level's exact per-axis ratio.
  const int levels = options_.levels;
  const std::vector<cv::Mat> pyramid = build_pyramid(gray, inv_scale_);

  std::vector<LevelOutput> per_level(static_cast<std::size_t>(levels));
  const auto process_level = [&](int l) {
    const cv::Mat& level = pyramid[static_cast<std::size_t>(l)];
    if (level.empty()) return;
    const int target = features_per_level_[static_cast<std::size_t>(l)];
    const std::vector<Candidate> cands = detect_fast(level, options_);
    const std::vector<int> selected = distribute_quadtree(
        cands, static_cast<float>(kEdgeMargin), static_cast<float>(kEdgeMargin),
        static_cast<float>(level.cols - kEdgeMargin), static_cast<float>(level.rows - kEdgeMargin), target);
    if (selected.empty()) return;
    const cv::Mat blurred = blur_for_descriptor(level);
    // Level pixel -> level-0 pixel with pixel centres: u0 + 0.5 = (u_l + 0.5) * W / w_l.
    const float ratio_x = static_cast<float>(gray.cols) / static_cast<float>(level.cols);
    const float ratio_y = static_cast<float>(gray.rows) / static_cast<float>(level.rows);
    LevelOutput& result = per_level[static_cast<std::size_t>(l)];
    result.keypoints.resize(selected.size());
    result.descriptors.resize(selected.size());
    for (std::size_t k = 0; k < selected.size(); ++k) {
      const Candidate& c = cands[static_cast<std::size_t>(selected[k])];
      const int x = static_cast<int>(c.x), y = static_cast<int>(c.y);
      Keypoint& kp = result.keypoints[k];
      kp.angle_deg = intensity_centroid_angle(level, x, y);
      kp.response = c.response;
      kp.level = l;
      kp.pixel = {(c.x + 0.5f) * ratio_x - 0.5f, (c.y + 0.5f) * ratio_y - 0.5f};
      kp.undistorted = kp.pixel;
      steered_brief(blurred, x, y, kp.angle_deg, result.descriptors[k]);
    }
  };

  // Levels over the threads: largest level first to the least loaded thread (work ~ level area).
  const int threads = std::min(options_.threads, levels);
  if (threads <= 1) {
    for (int l = 0; l < levels; ++l) process_level(l);
  } else {
    std::vector<std::vector<int>> assignment(static_cast<std::size_t>(threads));
    std::vector<double> load(static_cast<std::size_t>(threads), 0.0);
    for (int l = 0; l < levels; ++l) {
      const std::size_t t =
          static_cast<std::size_t>(std::min_element(load.begin(), load.end()) - load.begin());
      assignment[t].push_back(l);
      load[t] += static_cast<double>(pyramid[static_cast<std::size_t>(l)].total());
    }
    // An exception in a worker (OpenCV's, or bad_alloc) is carried to the caller, not terminate().
    std::vector<std::exception_ptr> errors(static_cast<std::size_t>(threads));
    const auto run = [&](int t) {
      try {
        for (int l : assignment[static_cast<std::size_t>(t)]) process_level(l);
      } catch (...) {
        errors[static_cast<std::size_t>(t)] = std::current_exception();
      }
    };
    std::vector<std::thread> workers;
    workers.reserve(static_cast<std::size_t>(threads - 1));
    for (int t = 1; t < threads; ++t) workers.emplace_back(run, t);
    run(0);
    for (auto& w : workers) w.join();
    for (const auto& e : errors)
      if (e) std::rethrow_exception(e);
  }

  std::size_t total = 0;
  for (const auto& r : per_level) total += r.keypoints.size();
  out.keypoints.reserve(total);
  out.descriptors.reserve(total);
  for (auto& r : per_level) {
    out.keypoints.insert(out.keypoints.end(), r.keypoints.begin(), r.keypoints.end());
    out.descriptors.insert(out.descriptors.end(), r.descriptors.begin(), r.descriptors.end());
  }
  return sdk::Status::ok();
}

void OrbExtractor::extract(const cv::Mat& gray, FeatureSet& out) const {
  if (const sdk::Status status = extract_checked(gray, out); !status.is_ok())
    throw std::invalid_argument(status.message());
}

cv::Mat sample_oriented_patches(const OrbExtractor& extractor, const cv::Mat& gray,
                                const std::vector<cv::Point>& lattice) {
  FeatureSet set;
  extractor.extract(gray, set);
  const std::vector<cv::Mat> pyramid = build_pyramid(gray, extractor.inv_scale_factors());
  std::vector<cv::Mat> blurred(pyramid.size());
  cv::Mat patches(static_cast<int>(set.size()), static_cast<int>(lattice.size()), CV_8UC1);
  for (std::size_t k = 0; k < set.size(); ++k) {
    const Keypoint& kp = set.keypoints[k];
    const std::size_t l = static_cast<std::size_t>(kp.level);
    if (blurred[l].empty()) blurred[l] = blur_for_descriptor(pyramid[l]);
    const cv::Mat& level = blurred[l];
    // Invert the level -> level-0 mapping of extract(); level coordinates are integers.
    const int x = static_cast<int>(std::lround(
        (kp.pixel.x() + 0.5f) * static_cast<float>(level.cols) / static_cast<float>(gray.cols) - 0.5f));
    const int y = static_cast<int>(std::lround(
        (kp.pixel.y() + 0.5f) * static_cast<float>(level.rows) / static_cast<float>(gray.rows) - 0.5f));
    float c, s;
    steering(kp.angle_deg, c, s);
    std::uint8_t* row = patches.ptr<std::uint8_t>(static_cast<int>(k));
    for (std::size_t i = 0; i < lattice.size(); ++i) {
      const float px = static_cast<float>(lattice[i].x), py = static_cast<float>(lattice[i].y);
      const int dx = round_half_away(px * c - py * s), dy = round_half_away(px * s + py * c);
      row[i] = level.at<std::uint8_t>(std::clamp(y + dy, 0, level.rows - 1),
                                      std::clamp(x + dx, 0, level.cols - 1));
    }
  }
  return patches;
}

}  // namespace orbeez::orb
