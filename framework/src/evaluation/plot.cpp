// Trajectory plot (top view and side view of ground truth vs the aligned estimate) and geometry
// plot (a map's points and the reference surface coloured by their distances), drawn with OpenCV
// imgproc only (no plotting library), equal metres per pixel on both axes of a panel.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "orbeez/framework/evaluation.h"
#include "orbeez/framework/io.h"

namespace orbeez {

namespace {

// BGR colours.
const cv::Scalar kBackground(255, 255, 255);
const cv::Scalar kPlotBackground(250, 250, 250);
const cv::Scalar kGrid(225, 225, 225);
const cv::Scalar kFrame(120, 120, 120);
const cv::Scalar kText(30, 30, 30);
const cv::Scalar kGroundTruthColour(40, 40, 40);
const cv::Scalar kEstimateColour(200, 110, 20);
const cv::Scalar kStartColour(60, 170, 60);
const cv::Scalar kEndColour(40, 40, 210);

constexpr int kCanvasWidth = 1600;
constexpr int kCanvasHeight = 860;
constexpr int kTitleBand = 90;
constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
// Sub-pixel drawing: OpenCV takes fixed-point coordinates with this many fractional bits.
constexpr int kShift = 4;
constexpr double kShiftScale = 1 << kShift;

const char* axis_name(int axis) {
  static const char* names[] = {"x", "y", "z"};
  return names[axis];
}

// Positions with non-finite coordinates dropped (they would break the bounds and the lines),
// and for each whether it follows a gap in time: ground truth often has dropouts (fr2/desk has
// 27), and a straight line across one would look like a real path.
struct Path {
  std::vector<Eigen::Vector3d> points;
  std::vector<bool> after_gap;
};

Path make_path(const Trajectory& trajectory) {
  std::vector<double> spacings;
  for (std::size_t i = 1; i < trajectory.size(); ++i) {
    spacings.push_back(std::abs(trajectory[i].timestamp - trajectory[i - 1].timestamp));
  }
  double gap = std::numeric_limits<double>::infinity();
  if (!spacings.empty()) {
    std::nth_element(spacings.begin(), spacings.begin() + static_cast<std::ptrdiff_t>(spacings.size() / 2),
                     spacings.end());
    // Sparse keyframe trajectories have irregular spacing, hence the generous factor and floor.
    gap = std::max(10.0 * spacings[spacings.size() / 2], 0.5);
  }
  Path path;
  double previous_time = std::numeric_limits<double>::quiet_NaN();
  for (const StampedPose& p : trajectory) {
    if (!p.T_world_cam.translation().allFinite()) continue;
    path.points.push_back(p.T_world_cam.translation());
    path.after_gap.push_back(std::abs(p.timestamp - previous_time) > gap);
    previous_time = p.timestamp;
  }
  return path;
}

// 1, 2 or 5 times a power of ten, close to range / target_ticks: the usual "nice" tick spacing.
double nice_step(double range, int target_ticks) {
  const double raw = range / target_ticks;
  const double magnitude = std::pow(10.0, std::floor(std::log10(raw)));
  const double fraction = raw / magnitude;
  const double nice = fraction < 1.5 ? 1.0 : fraction < 3.5 ? 2.0 : fraction < 7.5 ? 5.0 : 10.0;
  return nice * magnitude;
}

std::string format_tick(double value, double step) {
  const int decimals = std::max(0, static_cast<int>(-std::floor(std::log10(step) + 1e-9)));
  char buffer[32];
  std::snprintf(buffer, sizeof(buffer), "%.*f", decimals, std::abs(value) < 0.5 * step * 1e-6 ? 0.0 : value);
  return buffer;
}

void put_text_centered(cv::Mat& canvas, const std::string& text, cv::Point centre, double scale,
                       int thickness, const cv::Scalar& colour) {
  int baseline = 0;
  const cv::Size size = cv::getTextSize(text, kFont, scale, thickness, &baseline);
  cv::putText(canvas, text, cv::Point(centre.x - size.width / 2, centre.y + size.height / 2), kFont, scale,
              colour, thickness, cv::LINE_AA);
}

// One panel: the projection of both trajectories onto (horizontal, vertical) world axes.
class Panel {
 public:
  Panel(cv::Rect area, int horizontal_axis, int vertical_axis)
      : area_(area), horizontal_(horizontal_axis), vertical_(vertical_axis) {}

  void fit(const std::vector<const std::vector<Eigen::Vector3d>*>& sets) {
    double h_lo = std::numeric_limits<double>::infinity(), h_hi = -h_lo, v_lo = h_lo, v_hi = -h_lo;
    for (const auto* set : sets) {
      for (const Eigen::Vector3d& p : *set) {
        h_lo = std::min(h_lo, p(horizontal_));
        h_hi = std::max(h_hi, p(horizontal_));
        v_lo = std::min(v_lo, p(vertical_));
        v_hi = std::max(v_hi, p(vertical_));
      }
    }
    if (!std::isfinite(h_lo)) h_lo = h_hi = v_lo = v_hi = 0.0;
    // 6 % margin, and at least 1 cm of range so a static camera still gets a sensible scale.
    const double span = std::max({h_hi - h_lo, v_hi - v_lo, 0.01});
    const double pad = 0.06 * span;
    const double h_range = std::max(h_hi - h_lo, 0.01) + 2 * pad;
    const double v_range = std::max(v_hi - v_lo, 0.01) + 2 * pad;
    // Equal metres per pixel on both axes, so shapes are not distorted.
    metres_per_pixel_ = std::max(h_range / area_.width, v_range / area_.height);
    h_centre_ = 0.5 * (h_lo + h_hi);
    v_centre_ = 0.5 * (v_lo + v_hi);
  }

  cv::Point2d to_pixel(const Eigen::Vector3d& p) const {
    const double x = area_.x + 0.5 * area_.width + (p(horizontal_) - h_centre_) / metres_per_pixel_;
    // Image rows grow downwards; the vertical world axis is drawn upwards.
    const double y = area_.y + 0.5 * area_.height - (p(vertical_) - v_centre_) / metres_per_pixel_;
    return {x, y};
  }

  void draw_axes(cv::Mat& canvas, const std::string& heading) const {
    cv::rectangle(canvas, area_, kPlotBackground, cv::FILLED);
    const double h_min = h_centre_ - 0.5 * area_.width * metres_per_pixel_;
    const double h_max = h_centre_ + 0.5 * area_.width * metres_per_pixel_;
    const double v_min = v_centre_ - 0.5 * area_.height * metres_per_pixel_;
    const double v_max = v_centre_ + 0.5 * area_.height * metres_per_pixel_;
    // Same tick step on both axes, matching the equal scale.
    const double step = nice_step(std::max(h_max - h_min, v_max - v_min), 8);
    for (double h = std::ceil(h_min / step) * step; h <= h_max; h += step) {
      const int x =
          static_cast<int>(std::lround(area_.x + 0.5 * area_.width + (h - h_centre_) / metres_per_pixel_));
      cv::line(canvas, {x, area_.y}, {x, area_.y + area_.height}, kGrid, 1);
      cv::line(canvas, {x, area_.y + area_.height}, {x, area_.y + area_.height + 5}, kFrame, 1);
      put_text_centered(canvas, format_tick(h, step), {x, area_.y + area_.height + 18}, 0.42, 1, kText);
    }
    for (double v = std::ceil(v_min / step) * step; v <= v_max; v += step) {
      const int y =
          static_cast<int>(std::lround(area_.y + 0.5 * area_.height - (v - v_centre_) / metres_per_pixel_));
      cv::line(canvas, {area_.x, y}, {area_.x + area_.width, y}, kGrid, 1);
      cv::line(canvas, {area_.x - 5, y}, {area_.x, y}, kFrame, 1);
      const std::string label = format_tick(v, step);
      int baseline = 0;
      const cv::Size size = cv::getTextSize(label, kFont, 0.42, 1, &baseline);
      cv::putText(canvas, label, {area_.x - 8 - size.width, y + size.height / 2}, kFont, 0.42, kText, 1,
                  cv::LINE_AA);
    }
    cv::rectangle(canvas, area_, kFrame, 1);
    put_text_centered(canvas, std::string(axis_name(horizontal_)) + " [m]",
                      {area_.x + area_.width / 2, area_.y + area_.height + 42}, 0.55, 1, kText);
    // Vertical axis label above the tick labels (putText cannot rotate text).
    cv::putText(canvas, std::string(axis_name(vertical_)) + " [m]", {area_.x - 55, area_.y - 10}, kFont, 0.55,
                kText, 1, cv::LINE_AA);
    put_text_centered(canvas, heading, {area_.x + area_.width / 2, area_.y - 18}, 0.65, 1, kText);
  }

  void draw_path(cv::Mat& canvas, const Path& path, const cv::Scalar& colour, int thickness) const {
    const std::vector<Eigen::Vector3d>& points = path.points;
    cv::Mat roi = canvas(area_);  // clip to the panel: lines outside it are cut by OpenCV
    const cv::Point2d offset(area_.x, area_.y);
    for (std::size_t i = 1; i < points.size(); ++i) {
      if (path.after_gap[i]) continue;
      cv::line(roi, fixed(to_pixel(points[i - 1]) - offset), fixed(to_pixel(points[i]) - offset), colour,
               thickness, cv::LINE_AA, kShift);
    }
    if (points.size() == 1) {
      cv::circle(roi, fixed(to_pixel(points[0]) - offset), static_cast<int>(2 * kShiftScale), colour,
                 cv::FILLED, cv::LINE_AA, kShift);
    }
  }

  void draw_marker(cv::Mat& canvas, const Eigen::Vector3d& p, const cv::Scalar& colour) const {
    cv::Mat roi = canvas(area_);
    const cv::Point centre = fixed(to_pixel(p) - cv::Point2d(area_.x, area_.y));
    cv::circle(roi, centre, static_cast<int>(6 * kShiftScale), colour, cv::FILLED, cv::LINE_AA, kShift);
    cv::circle(roi, centre, static_cast<int>(6 * kShiftScale), cv::Scalar(255, 255, 255), 1, cv::LINE_AA,
               kShift);
  }

 private:
  static cv::Point fixed(const cv::Point2d& p) {
    return {static_cast<int>(std::lround(p.x * kShiftScale)),
            static_cast<int>(std::lround(p.y * kShiftScale))};
  }

  cv::Rect area_;
  int horizontal_, vertical_;
  double metres_per_pixel_ = 1.0;
  double h_centre_ = 0.0, v_centre_ = 0.0;
};

void draw_legend(cv::Mat& canvas, bool has_estimate) {
  struct Entry {
    std::string label;
    cv::Scalar colour;
    bool line;
  };
  std::vector<Entry> entries = {{"ground truth", kGroundTruthColour, true}};
  if (has_estimate) entries.push_back({"estimate (aligned)", kEstimateColour, true});
  entries.push_back({"start", kStartColour, false});
  entries.push_back({"end", kEndColour, false});

  // A row under the title, so it never hides data.
  std::vector<int> widths;
  for (const Entry& e : entries) {
    int baseline = 0;
    widths.push_back(cv::getTextSize(e.label, kFont, 0.55, 1, &baseline).width);
  }
  int x = 30;
  const int y = 76;
  for (std::size_t i = 0; i < entries.size(); ++i) {
    const Entry& e = entries[i];
    if (e.line) {
      cv::line(canvas, {x, y - 5}, {x + 32, y - 5}, e.colour, 3, cv::LINE_AA);
    } else {
      cv::circle(canvas, {x + 16, y - 5}, 6, e.colour, cv::FILLED, cv::LINE_AA);
    }
    cv::putText(canvas, e.label, {x + 40, y}, kFont, 0.55, kText, 1, cv::LINE_AA);
    x += 40 + widths[i] + 28;
  }
}

// The two axes of largest extent of `points`, in index order (plot_trajectories' top view), and
// the remaining one.
std::array<int, 3> view_axes(const std::vector<Eigen::Vector3d>& points) {
  std::array<double, 3> extent{0.0, 0.0, 0.0};
  if (!points.empty()) {
    Eigen::Vector3d lo = points.front(), hi = points.front();
    for (const Eigen::Vector3d& p : points) {
      lo = lo.cwiseMin(p);
      hi = hi.cwiseMax(p);
    }
    for (int a = 0; a < 3; ++a) extent[a] = hi(a) - lo(a);
  }
  std::array<int, 3> axes{0, 1, 2};
  std::stable_sort(axes.begin(), axes.end(), [&](int a, int b) { return extent[a] > extent[b]; });
  return {std::min(axes[0], axes[1]), std::max(axes[0], axes[1]), axes[2]};
}

// The title at the top left, shrunk to fit the width rather than cut off.
void draw_title(cv::Mat& canvas, const std::string& title) {
  double title_scale = 0.9;
  int baseline = 0;
  const int title_width = cv::getTextSize(title, kFont, title_scale, 2, &baseline).width;
  if (title_width > kCanvasWidth - 60) title_scale *= static_cast<double>(kCanvasWidth - 60) / title_width;
  cv::putText(canvas, title, {30, 40}, kFont, title_scale, kText, 2, cv::LINE_AA);
}

}  // namespace

cv::Vec3b distance_colour(double distance, double radius) {
  // Green -> yellow over [0, radius] (inside the precision / recall radius), yellow -> red over
  // [radius, 2 radius], red beyond. NaN is drawn as beyond.
  const double t = radius > 0 && distance == distance ? std::clamp(distance / (2.0 * radius), 0.0, 1.0) : 1.0;
  const Eigen::Vector3d green(60, 170, 40), yellow(40, 210, 240), red(40, 40, 210);  // BGR
  const Eigen::Vector3d c = t < 0.5 ? green + (yellow - green) * (2 * t) : yellow + (red - yellow) * (2 * t - 1);
  return cv::Vec3b(static_cast<unsigned char>(std::lround(c[0])), static_cast<unsigned char>(std::lround(c[1])),
                   static_cast<unsigned char>(std::lround(c[2])));
}

void plot_geometry(const std::string& png_path, const GeometryDistances& distances, double radius,
                   const std::string& title) {
  cv::Mat canvas(kCanvasHeight, kCanvasWidth, CV_8UC3, kBackground);
  draw_title(canvas, title);
  // Finite points with their distances (a distance may be +inf: drawn as beyond the scale).
  const auto finite = [](const std::vector<Eigen::Vector3f>& in, const std::vector<float>& d,
                         std::vector<float>& d_out) {
    std::vector<Eigen::Vector3d> out;
    for (std::size_t i = 0; i < std::min(in.size(), d.size()); ++i) {
      if (!in[i].allFinite()) continue;
      out.push_back(in[i].cast<double>());
      d_out.push_back(d[i]);
    }
    return out;
  };
  std::vector<float> point_distance, reference_distance;
  const std::vector<Eigen::Vector3d> points = finite(distances.points, distances.point_distance, point_distance);
  const std::vector<Eigen::Vector3d> reference =
      finite(distances.reference, distances.reference_distance, reference_distance);

  // The panels fit the 0.5-99.5 % range of both sets per axis, so one far floater does not
  // shrink the room to a dot; what lies outside is left out of the picture (not of the metrics).
  std::vector<Eigen::Vector3d> bounds;
  {
    std::array<std::vector<double>, 3> values;
    for (const auto* set : {&points, &reference}) {
      for (const Eigen::Vector3d& p : *set)
        for (int a = 0; a < 3; ++a) values[a].push_back(p(a));
    }
    if (!values[0].empty()) {
      Eigen::Vector3d lo, hi;
      for (int a = 0; a < 3; ++a) {
        std::vector<double>& v = values[a];
        const std::size_t n = v.size();
        const std::size_t k_lo = n / 200, k_hi = n - 1 - n / 200;
        std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k_lo), v.end());
        lo(a) = v[k_lo];
        std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k_hi), v.end());
        hi(a) = v[k_hi];
      }
      bounds = {lo, hi};
    }
  }
  const std::array<int, 3> axes = view_axes(bounds);

  // Legend row: the colour scale with ticks at 0, the radius and twice the radius (centimetres).
  {
    const int x0 = 60, y0 = 62, width = 360, height = 16;
    for (int i = 0; i < width; ++i) {
      const cv::Vec3b c = distance_colour(2.0 * radius * i / (width - 1), radius);
      cv::line(canvas, {x0 + i, y0}, {x0 + i, y0 + height}, cv::Scalar(c[0], c[1], c[2]), 1);
    }
    cv::rectangle(canvas, cv::Rect(x0, y0, width, height + 1), kFrame, 1);
    for (int k = 0; k <= 2; ++k) {
      const int x = x0 + k * (width - 1) / 2;
      char label[32];
      std::snprintf(label, sizeof(label), k == 2 ? ">= %.1f cm" : "%.1f cm", 100.0 * radius * k);
      put_text_centered(canvas, label, {x, y0 + height + 14}, 0.45, 1, kText);
    }
    cv::putText(canvas, "mean distance to the other set, per 2x2 pixels (the radius is the yellow tick)",
                {x0 + width + 40, y0 + 14}, kFont, 0.55, kText, 1, cv::LINE_AA);
  }

  const int margin_left = 80, margin_right = 30, margin_top = kTitleBand + 45, margin_bottom = 70, gap = 90;
  const int panel_width = (kCanvasWidth - margin_left - margin_right - gap) / 2;
  const int panel_height = kCanvasHeight - margin_top - margin_bottom;
  const std::string view = std::string(" (") + axis_name(axes[0]) + "-" + axis_name(axes[1]) + ", top view)";
  struct Side {
    const std::vector<Eigen::Vector3d>* set;
    const std::vector<float>* distance;
    std::string heading;
    int x;
  };
  const Side sides[] = {
      {&points, &point_distance, "map -> ground truth: accuracy, precision" + view, margin_left},
      {&reference, &reference_distance, "ground truth -> map: completion, recall" + view,
       margin_left + panel_width + gap}};
  constexpr int kBin = 2;  // pixels per bin side
  for (const Side& side : sides) {
    const cv::Rect area(side.x, margin_top, panel_width, panel_height);
    Panel panel(area, axes[0], axes[1]);
    panel.fit({&bounds});
    panel.draw_axes(canvas, side.heading);
    const int bins_x = panel_width / kBin, bins_y = panel_height / kBin;
    std::vector<double> sum(static_cast<std::size_t>(bins_x) * bins_y, 0.0);
    std::vector<std::uint32_t> count(sum.size(), 0);
    const std::size_t n = std::min(side.set->size(), side.distance->size());
    for (std::size_t i = 0; i < n; ++i) {
      const cv::Point2d px = panel.to_pixel((*side.set)[i]);
      const double bx = std::floor((px.x - area.x) / kBin), by = std::floor((px.y - area.y) / kBin);
      if (!(bx >= 0 && bx < bins_x && by >= 0 && by < bins_y)) continue;
      const std::size_t b = static_cast<std::size_t>(by) * bins_x + static_cast<std::size_t>(bx);
      sum[b] += (*side.distance)[i];
      ++count[b];
    }
    for (int by = 0; by < bins_y; ++by) {
      for (int bx = 0; bx < bins_x; ++bx) {
        const std::size_t b = static_cast<std::size_t>(by) * bins_x + bx;
        if (!count[b]) continue;
        const cv::Vec3b c = distance_colour(sum[b] / count[b], radius);
        cv::rectangle(canvas, cv::Rect(area.x + bx * kBin, area.y + by * kBin, kBin, kBin), cv::Scalar(c[0], c[1], c[2]),
                      cv::FILLED);
      }
    }
    cv::rectangle(canvas, area, kFrame, 1);
    if (n == 0) put_text_centered(canvas, "no points", {area.x + area.width / 2, area.y + area.height / 2}, 1.0, 2, kEndColour);
  }
  write_image_atomic(png_path, canvas);
}

void plot_trajectories(const std::string& png_path, const Trajectory& estimate_aligned,
                       const Trajectory& groundtruth, const std::string& title) {
  const Path gt_path = make_path(groundtruth);
  const Path est_path = make_path(estimate_aligned);
  const std::vector<Eigen::Vector3d>& gt = gt_path.points;
  const std::vector<Eigen::Vector3d>& est = est_path.points;

  cv::Mat canvas(kCanvasHeight, kCanvasWidth, CV_8UC3, kBackground);
  draw_title(canvas, title);
  draw_legend(canvas, !est.empty());

  // The top view shows the two axes along which the ground truth moves most (for a ground robot
  // or car that is the ground plane whatever the world convention); the side view shares its
  // horizontal axis and shows the remaining one, as a front view under a plan drawing. Without
  // ground truth the estimate decides.
  const std::vector<Eigen::Vector3d>& reference = gt.empty() ? est : gt;
  // Top-view axes in index order (x-y, x-z or y-z): with z up (TUM, EuRoC) that looks down from
  // +z, with y down (KITTI, camera-initialised SLAM worlds) it looks down from -y, i.e. from above
  // in both conventions.
  const std::array<int, 3> axes = view_axes(reference);
  const int top_h = axes[0];
  const int top_v = axes[1];

  const int margin_left = 80, margin_right = 30, margin_top = kTitleBand + 45, margin_bottom = 70, gap = 90;
  const int panel_width = (kCanvasWidth - margin_left - margin_right - gap) / 2;
  const int panel_height = kCanvasHeight - margin_top - margin_bottom;
  Panel top(cv::Rect(margin_left, margin_top, panel_width, panel_height), top_h, top_v);
  Panel side(cv::Rect(margin_left + panel_width + gap, margin_top, panel_width, panel_height), top_h,
             axes[2]);
  const std::string top_heading = std::string("top view (") + axis_name(top_h) + "-" + axis_name(top_v) + ")";
  const std::string side_heading =
      std::string("side view (") + axis_name(top_h) + "-" + axis_name(axes[2]) + ")";

  for (auto [panel, heading] : {std::make_pair(&top, top_heading), std::make_pair(&side, side_heading)}) {
    panel->fit({&gt, &est});
    panel->draw_axes(canvas, heading);
    // Ground truth drawn thicker and first, so the estimate stays visible where they overlap.
    panel->draw_path(canvas, gt_path, kGroundTruthColour, 3);
    panel->draw_path(canvas, est_path, kEstimateColour, 2);
    if (!reference.empty()) {
      panel->draw_marker(canvas, reference.front(), kStartColour);
      panel->draw_marker(canvas, reference.back(), kEndColour);
    }
  }
  if (reference.empty()) {
    put_text_centered(canvas, "no poses to plot", {kCanvasWidth / 2, kCanvasHeight / 2}, 1.0, 2, kEndColour);
  }
  write_image_atomic(png_path, canvas);
}

}  // namespace orbeez
