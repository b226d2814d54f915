// report.html: see orbeez/framework/report.h. Charts are drawn here as SVG (no plotting
// library: a few polylines with axes is all a run report needs, and SVG keeps them sharp and
// small inside the page).
#include "orbeez/framework/report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "orbeez/framework/io.h"

namespace orbeez {
namespace {
namespace fs = std::filesystem;

std::string html_escape(const std::string& s) {
  std::string out;
  out.reserve(s.size());
  for (const char c : s) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      default: out += c;
    }
  }
  return out;
}

std::string base64(const std::vector<unsigned char>& bytes) {
  static const char* alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  std::size_t i = 0;
  for (; i + 2 < bytes.size(); i += 3) {
    const unsigned v = (bytes[i] << 16) | (bytes[i + 1] << 8) | bytes[i + 2];
    out += alphabet[(v >> 18) & 63];
    out += alphabet[(v >> 12) & 63];
    out += alphabet[(v >> 6) & 63];
    out += alphabet[v & 63];
  }
  if (i < bytes.size()) {
    const unsigned v = (bytes[i] << 16) | (i + 1 < bytes.size() ? bytes[i + 1] << 8 : 0);
    out += alphabet[(v >> 18) & 63];
    out += alphabet[(v >> 12) & 63];
    out += i + 1 < bytes.size() ? alphabet[(v >> 6) & 63] : '=';
    out += '=';
  }
  return out;
}

// An image file as a data URI: PNGs of plots are kept (sharp lines), render sheets re-encoded
// as JPEG at most `max_width` wide so a report with a strip of renders stays a few MB.
std::string image_data_uri(const std::string& path, bool as_jpeg, int max_width) {
  if (!as_jpeg) {
    std::ifstream in(path, std::ios::binary);
    if (!in) return {};
    const std::vector<unsigned char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    return "data:image/png;base64," + base64(bytes);
  }
  cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  if (image.empty()) return {};
  if (image.cols > max_width) {
    const double s = static_cast<double>(max_width) / image.cols;
    cv::resize(image, image, cv::Size(), s, s, cv::INTER_AREA);
  }
  std::vector<unsigned char> bytes;
  cv::imencode(".jpg", image, bytes, {cv::IMWRITE_JPEG_QUALITY, 85});
  return "data:image/jpeg;base64," + base64(bytes);
}

// A CSV with a header row; cells stay strings, `number` parses one (NaN when empty).
struct Csv {
  std::vector<std::string> header;
  std::vector<std::vector<std::string>> rows;
  int column(const std::string& name) const {
    for (std::size_t i = 0; i < header.size(); ++i)
      if (header[i] == name) return static_cast<int>(i);
    return -1;
  }
  double number(std::size_t row, int col) const {
    if (col < 0 || col >= static_cast<int>(rows[row].size()) || rows[row][col].empty()) {
      return std::numeric_limits<double>::quiet_NaN();
    }
    try {
      return std::stod(rows[row][col]);
    } catch (const std::exception&) {
      return std::numeric_limits<double>::quiet_NaN();
    }
  }
};

std::vector<std::string> split_commas(const std::string& line) {
  std::vector<std::string> cells;
  std::string cell;
  std::istringstream in(line);
  while (std::getline(in, cell, ',')) cells.push_back(cell);
  if (!line.empty() && line.back() == ',') cells.emplace_back();
  return cells;
}

bool read_csv(const std::string& path, Csv& csv) {
  std::ifstream in(path);
  if (!in) return false;
  std::string line;
  if (!std::getline(in, line)) return false;
  csv.header = split_commas(line);
  while (std::getline(in, line))
    if (!line.empty()) csv.rows.push_back(split_commas(line));
  return true;
}

struct Series {
  std::string name;
  std::string color;
  std::vector<std::pair<double, double>> points;  // (x, y); non-finite y are skipped
};

std::string fmt(double v, int precision = 3) {
  std::ostringstream s;
  s << std::setprecision(precision) << v;
  return s.str();
}

// "Nice" tick values covering [lo, hi] (1, 2, 5 times a power of ten).
std::vector<double> ticks(double lo, double hi, int target = 5) {
  std::vector<double> t;
  if (!(hi > lo)) return {lo};
  const double raw = (hi - lo) / target;
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  const double step = raw / mag < 1.5 ? mag : raw / mag < 3.5 ? 2 * mag : raw / mag < 7.5 ? 5 * mag : 10 * mag;
  for (double v = std::ceil(lo / step) * step; v <= hi + 1e-9 * step; v += step) {
    t.push_back(std::abs(v) < 1e-9 * step ? 0.0 : v);  // no "-0" label
  }
  return t;
}

// A line chart as inline SVG: axes with ticks, one polyline per series, a legend. `log_y` plots
// log10(y) with decade ticks (losses span orders of magnitude).
std::string line_chart(const std::string& title, const std::string& x_label, const std::string& y_label,
                       const std::vector<Series>& series, bool log_y = false) {
  const double W = 640, H = 300, left = 64, right = 16, top = 28, bottom = 44;
  double x0 = std::numeric_limits<double>::infinity(), x1 = -x0, y0 = x0, y1 = -x0;
  const auto ty = [&](double y) { return log_y ? std::log10(y) : y; };
  for (const Series& s : series) {
    for (const auto& [x, y] : s.points) {
      if (!std::isfinite(x) || !std::isfinite(y) || (log_y && y <= 0)) continue;
      x0 = std::min(x0, x);
      x1 = std::max(x1, x);
      y0 = std::min(y0, ty(y));
      y1 = std::max(y1, ty(y));
    }
  }
  std::ostringstream svg;
  svg << "<svg xmlns='http://www.w3.org/2000/svg' class='chart' viewBox='0 0 " << W << " " << H << "' width='" << W
      << "' height='" << H << "'>";
  svg << "<text x='" << W / 2 << "' y='18' text-anchor='middle' class='title'>" << html_escape(title) << "</text>";
  if (!std::isfinite(x0)) {
    svg << "<text x='" << W / 2 << "' y='" << H / 2 << "' text-anchor='middle'>no data</text></svg>";
    return svg.str();
  }
  if (x1 <= x0) x1 = x0 + 1;
  if (y1 <= y0) {
    y0 -= 0.5;
    y1 += 0.5;
  }
  const double pad = 0.05 * (y1 - y0);
  y0 -= pad;
  y1 += pad;
  const auto px = [&](double x) { return left + (x - x0) / (x1 - x0) * (W - left - right); };
  const auto py = [&](double y) { return H - bottom - (y - y0) / (y1 - y0) * (H - top - bottom); };
  svg << "<rect x='" << left << "' y='" << top << "' width='" << W - left - right << "' height='"
      << H - top - bottom << "' class='frame'/>";
  for (const double t : ticks(x0, x1)) {
    svg << "<line x1='" << px(t) << "' y1='" << H - bottom << "' x2='" << px(t) << "' y2='" << H - bottom + 4
        << "' class='axis'/><text x='" << px(t) << "' y='" << H - bottom + 16 << "' text-anchor='middle'>" << fmt(t, 4)
        << "</text>";
  }
  const std::vector<double> yt = log_y ? ticks(std::floor(y0), std::ceil(y1), 4) : ticks(y0, y1);
  for (const double t : yt) {
    if (t < y0 || t > y1) continue;
    svg << "<line x1='" << left << "' y1='" << py(t) << "' x2='" << W - right << "' y2='" << py(t)
        << "' class='grid'/><text x='" << left - 6 << "' y='" << py(t) + 4 << "' text-anchor='end'>"
        << (log_y ? fmt(std::pow(10.0, t), 2) : fmt(t, 4)) << "</text>";
  }
  svg << "<text x='" << (left + W - right) / 2 << "' y='" << H - 8 << "' text-anchor='middle'>" << html_escape(x_label)
      << "</text>";
  svg << "<text x='14' y='" << (top + H - bottom) / 2 << "' text-anchor='middle' transform='rotate(-90 14 "
      << (top + H - bottom) / 2 << ")'>" << html_escape(y_label) << "</text>";
  double legend_x = left + 8;
  for (const Series& s : series) {
    svg << "<polyline fill='none' stroke='" << s.color << "' stroke-width='1.5' points='";
    for (const auto& [x, y] : s.points) {
      if (!std::isfinite(x) || !std::isfinite(y) || (log_y && y <= 0)) continue;
      svg << fmt(px(x), 6) << "," << fmt(py(ty(y)), 6) << " ";
    }
    svg << "'/>";
    if (series.size() > 1 || !s.name.empty()) {
      svg << "<rect x='" << legend_x << "' y='" << top + 6 << "' width='10' height='10' fill='" << s.color
          << "'/><text x='" << legend_x + 14 << "' y='" << top + 15 << "'>" << html_escape(s.name) << "</text>";
      legend_x += 24 + 7.0 * s.name.size();
    }
  }
  svg << "</svg>";
  return svg.str();
}

// The tracking timeline: one band coloured by tracking state per frame, ticks for keyframes
// (blue, above) and dropped keyframes (orange, below).
std::string timeline_chart(const Csv& frames) {
  const int ci = frames.column("frame_index"), cs = frames.column("state"), ck = frames.column("keyframe_id"),
            cd = frames.column("keyframe_dropped");
  const double W = 640, H = 110, left = 64, right = 16;
  const std::size_t n = frames.rows.size();
  double f0 = n ? frames.number(0, ci) : 0, f1 = n ? frames.number(n - 1, ci) : 1;
  if (!(f1 > f0)) f1 = f0 + 1;
  // Frame f's band spans [f, f + 1) so the last one ends at the right edge.
  const auto px = [&](double f) { return left + (f - f0) / (f1 + 1 - f0) * (W - left - right); };
  const double band_w = std::max(1.0, (W - left - right) / (f1 + 1 - f0));
  std::ostringstream svg;
  std::size_t keyframes = 0, dropped = 0;
  svg << "<svg xmlns='http://www.w3.org/2000/svg' class='chart' viewBox='0 0 " << W << " " << H << "' width='" << W
      << "' height='" << H << "'>";
  for (std::size_t r = 0; r < n; ++r) {
    const double x = px(frames.number(r, ci));
    const std::string state = cs >= 0 && cs < static_cast<int>(frames.rows[r].size()) ? frames.rows[r][cs] : "";
    const char* color = state == "ok" ? "#4caf50" : state == "lost" ? "#e53935" : "#9e9e9e";
    svg << "<rect x='" << fmt(x, 6) << "' y='40' width='" << fmt(band_w, 4) << "' height='20' fill='" << color << "'/>";
    if (frames.number(r, ck) >= 0) {
      ++keyframes;
      svg << "<line x1='" << fmt(x, 6) << "' y1='22' x2='" << fmt(x, 6) << "' y2='38' stroke='#1e88e5'/>";
    }
    if (frames.number(r, cd) > 0) {
      ++dropped;
      svg << "<line x1='" << fmt(x, 6) << "' y1='62' x2='" << fmt(x, 6) << "' y2='78' stroke='#fb8c00'/>";
    }
  }
  svg << "<text x='" << left - 6 << "' y='34' text-anchor='end'>keyframes</text>"
      << "<text x='" << left - 6 << "' y='54' text-anchor='end'>state</text>"
      << "<text x='" << left - 6 << "' y='74' text-anchor='end'>dropped</text>";
  for (const double t : ticks(f0, f1)) {
    svg << "<text x='" << px(t) << "' y='94' text-anchor='middle'>" << fmt(t, 6) << "</text>";
  }
  svg << "<text x='" << (left + W - right) / 2 << "' y='108' text-anchor='middle'>frame (" << keyframes
      << " keyframes, " << dropped
      << " dropped; green ok, grey initializing, red lost)</text></svg>";
  return svg.str();
}

std::string metric_cell(const nlohmann::json& m, const std::string& key, double scale, int precision,
                        const std::string& unit) {
  if (!m.contains(key) || !m[key].is_number()) return "&ndash;";
  std::ostringstream s;
  s << std::fixed << std::setprecision(precision) << m[key].get<double>() * scale << unit;
  return s.str();
}

std::string json_value(const nlohmann::json& v) {
  if (v.is_string()) return v.get<std::string>();
  if (v.is_number_float()) return fmt(v.get<double>(), 6);
  return v.dump();
}

// Names of the maps that have a folder in the run (maps/<name>/), in order.
std::vector<std::string> map_names(const std::string& run_dir) {
  std::vector<std::string> names;
  std::error_code ec;
  if (fs::is_directory(run_dir + "/maps", ec)) {
    for (const auto& e : fs::directory_iterator(run_dir + "/maps", ec))
      if (e.is_directory()) names.push_back(e.path().filename().string());
  }
  std::sort(names.begin(), names.end());
  return names;
}

const char* kPalette[] = {"#1e88e5", "#e53935", "#43a047", "#8e24aa", "#fb8c00", "#00897b"};

}  // namespace

std::string write_run_report(const std::string& run_dir) {
  const std::string metrics_path = run_dir + "/metrics.json";
  nlohmann::json m;
  {
    std::ifstream in(metrics_path);
    if (!in) throw std::runtime_error("no " + metrics_path + ": report.html is written for finished runs only");
    try {
      m = nlohmann::json::parse(in);
    } catch (const std::exception& e) {
      throw std::runtime_error(metrics_path + " is not valid JSON (" + e.what() + "); rerun `orbeez eval " + run_dir +
                               "`");
    }
  }
  const std::vector<std::string> maps = map_names(run_dir);
  std::ostringstream h;
  const std::string title = "Orbeez run: " + (m.contains("dataset") ? json_value(m["dataset"]) : std::string("?"));
  h << "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>" << html_escape(title) << "</title><style>"
    << "body{font-family:sans-serif;margin:24px;color:#222;max-width:1320px}"
    << "table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:4px 10px;text-align:left}"
    << "th{background:#f3f3f3}img{max-width:100%;border:1px solid #ddd}"
    << "svg.chart{background:#fff;margin:4px 8px 4px 0}svg text{font-size:11px;fill:#333}"
    << "svg text.title{font-size:13px;font-weight:bold}svg .frame{fill:none;stroke:#999}"
    << "svg .grid{stroke:#eee}svg .axis{stroke:#999}.note{color:#777}pre{background:#f6f6f6;padding:8px}"
    << "</style></head><body>";
  h << "<h1>" << html_escape(title) << "</h1>";
  h << "<p>" << html_escape(m.contains("frontend") ? json_value(m["frontend"]) : std::string("?")) << " front end, "
    << html_escape(m.contains("sensor") ? json_value(m["sensor"]) : std::string("?")) << ", mode "
    << html_escape(m.contains("mode") ? json_value(m["mode"]) : std::string("?"));
  if (m.value("interrupted", false)) h << " &mdash; <b>interrupted: partial results</b>";
  h << "</p>";

  // Headline table: the numbers a reader compares first.
  h << "<h2>Metrics</h2><table><tr><th>tracked</th><th>keyframes (dropped)</th><th>ATE RMSE</th><th>PSNR</th>"
       "<th>SSIM</th><th>Depth L1</th><th>depth hits</th><th>tracking fps</th><th>track ms median</th>"
       "<th>peak memory</th><th>wall time</th></tr><tr>"
    << "<td>" << metric_cell(m, "tracked_fraction", 100, 1, " %") << "</td><td>"
    << metric_cell(m, "keyframes", 1, 0, "") << " (" << metric_cell(m, "keyframes_dropped", 1, 0, "") << ")</td><td>"
    << metric_cell(m, "ate_rmse_m", 100, 2, " cm") << "</td><td>" << metric_cell(m, "psnr_db", 1, 2, " dB")
    << "</td><td>" << metric_cell(m, "ssim", 1, 3, "") << "</td><td>" << metric_cell(m, "depth_l1_m", 100, 2, " cm")
    << "</td><td>" << metric_cell(m, "depth_hit_fraction", 100, 1, " %") << "</td><td>"
    << metric_cell(m, "tracking_fps", 1, 1, "") << "</td><td>" << metric_cell(m, "track_ms_median", 1, 1, "")
    << "</td><td>" << metric_cell(m, "peak_rss_bytes", 1.0 / (1 << 20), 0, " MiB") << "</td><td>"
    << metric_cell(m, "wall_time_s", 1, 1, " s") << "</td></tr></table>";
  if (m.contains("frontend_memory_bytes")) {
    h << "<p>The front end holds " << metric_cell(m, "frontend_keyframes", 1, 0, "") << " keyframes and "
      << metric_cell(m, "frontend_points", 1, 0, "") << " points in "
      << metric_cell(m, "frontend_memory_bytes", 1.0 / (1 << 20), 0, " MiB") << ".</p>";
  }
  if (!maps.empty()) {
    h << "<table><tr><th>map</th><th>plugin</th><th>PSNR</th><th>Depth L1</th><th>iterations/s</th><th>loss</th>"
         "<th>memory</th></tr>";
    for (const std::string& name : maps) {
      const std::string p = "map_" + name + "_";
      h << "<tr><td>" << html_escape(name) << "</td><td>"
        << html_escape(m.contains(p + "plugin") ? json_value(m[p + "plugin"]) : std::string()) << "</td><td>"
        << metric_cell(m, p + "psnr_db", 1, 2, " dB") << "</td><td>" << metric_cell(m, p + "depth_l1_m", 100, 2, " cm")
        << "</td><td>" << metric_cell(m, p + "iterations_per_s", 1, 2, "") << "</td><td>"
        << metric_cell(m, p + "loss", 1, 5, "") << "</td><td>"
        << metric_cell(m, p + "memory_bytes", 1.0 / (1 << 20), 0, " MiB") << "</td></tr>";
    }
    h << "</table>";
  }
  // Reconstruction metrics (evaluation.geometry): the front end's sparse cloud, and each map's
  // cloud and mesh where it saved them.
  std::ostringstream rows;
  const auto geometry_row = [&](const std::string& owner, const std::string& what, const std::string& p) {
    rows << "<tr><td>" << html_escape(owner) << "</td><td>" << what << "</td><td>" << metric_cell(m, p + "points", 1, 0, "")
         << "</td><td>" << metric_cell(m, p + "accuracy_m", 100, 2, " cm") << "</td><td>"
         << metric_cell(m, p + "completion_m", 100, 2, " cm") << "</td><td>"
         << metric_cell(m, p + "precision", 100, 1, " %") << "</td><td>" << metric_cell(m, p + "recall", 100, 1, " %")
         << "</td><td>" << metric_cell(m, p + "fscore", 1, 3, "") << "</td></tr>";
  };
  if (m.contains("sparse_cloud_points")) geometry_row("front end", "sparse cloud", "sparse_cloud_");
  for (const std::string& name : maps) {
    for (const char* kind : {"cloud", "mesh"}) {
      const std::string p = "map_" + name + "_" + kind + "_";
      if (m.contains(p + "points")) geometry_row(name, std::string(kind) == "cloud" ? "dense cloud" : "mesh", p);
    }
  }
  if (!rows.str().empty()) {
    h << "<p>Geometry against the ground-truth depth (" << metric_cell(m, "geometry_reference_frames", 1, 0, "")
      << " frames; precision and recall within the config's evaluation.geometry_radius):</p>"
      << "<table><tr><th>map</th><th>geometry</th><th>points</th><th>accuracy</th><th>completion</th>"
         "<th>precision</th><th>recall</th><th>F-score</th></tr>"
      << rows.str() << "</table>";
  }
  h << "<details><summary>all metrics (metrics.json)</summary><table>";
  for (const auto& [key, value] : m.items()) {
    h << "<tr><td>" << html_escape(key) << "</td><td>" << html_escape(json_value(value)) << "</td></tr>";
  }
  h << "</table></details>";

  h << "<h2>Trajectory</h2>";
  const std::string plot = image_data_uri(run_dir + "/trajectory.png", false, 0);
  if (plot.empty()) {
    h << "<p class='note'>no trajectory.png (the dataset has no ground truth, or evaluation was off)</p>";
  } else {
    h << "<img alt='trajectory: estimate vs ground truth' src='" << plot << "'>";
  }

  // Where the geometry metrics come from (evaluate_map_geometry's plots), per map and kind.
  std::ostringstream geometry;
  if (m.contains("sparse_cloud_points")) {
    const std::string uri = image_data_uri(run_dir + "/geometry/sparse_cloud.png", true, 1600);
    if (!uri.empty()) geometry << "<img alt='sparse cloud: distances to the ground-truth surface' src='" << uri << "'>";
  }
  for (const std::string& name : maps) {
    for (const char* kind : {"cloud", "mesh"}) {
      if (!m.contains("map_" + name + "_" + kind + "_points")) continue;  // a plot without its metrics
      // As JPEG: the PNG of a dense cloud's coloured bins is ~0.8 MB, the JPEG a fifth of it.
      const std::string uri = image_data_uri(run_dir + "/geometry/" + name + "_" + kind + ".png", true, 1600);
      if (uri.empty()) continue;
      geometry << "<img alt='" << html_escape(name) << " " << kind << ": distances to the ground-truth surface' src='"
               << uri << "'>";
    }
  }
  if (!geometry.str().empty()) {
    h << "<h2>Geometry</h2><p>Each map's points by their distance to the ground-truth surface (left: "
         "precision), and the ground-truth surface by its distance to the map (right: recall).</p>"
      << geometry.str();
  }

  h << "<h2>Training</h2>";
  std::vector<Series> losses;
  for (std::size_t i = 0; i < maps.size(); ++i) {
    Csv csv;
    if (!read_csv(run_dir + "/maps/" + maps[i] + "/loss.csv", csv)) continue;
    Series s{maps[i], kPalette[i % 6], {}};
    const int ct = csv.column("seconds"), cl = csv.column("loss");
    for (std::size_t r = 0; r < csv.rows.size(); ++r) s.points.emplace_back(csv.number(r, ct), csv.number(r, cl));
    losses.push_back(std::move(s));
  }
  if (losses.empty()) {
    h << "<p class='note'>no map reported a training loss</p>";
  } else {
    h << line_chart("training loss over time", "seconds since the map started", "loss", losses, true);
  }
  // PSNR over training time (evaluation.progress_at_s), the paper's Fig. 6.
  std::vector<Series> progress;
  std::ostringstream progress_table;
  for (std::size_t i = 0; i < maps.size(); ++i) {
    Csv csv;
    if (!read_csv(run_dir + "/maps/" + maps[i] + "/progress.csv", csv)) continue;
    Series s{maps[i], kPalette[i % 6], {}};
    const int ct = csv.column("training_s"), cp = csv.column("psnr_db"), cd = csv.column("depth_l1_m");
    for (std::size_t r = 0; r < csv.rows.size(); ++r) {
      s.points.emplace_back(csv.number(r, ct), csv.number(r, cp));
      progress_table << "<tr><td>" << html_escape(maps[i]) << "</td><td>" << fmt(csv.number(r, ct), 4) << "</td><td>"
                     << fmt(csv.number(r, cp), 4) << "</td><td>" << fmt(100.0 * csv.number(r, cd), 3) << "</td></tr>";
    }
    progress.push_back(std::move(s));
  }
  if (!progress.empty()) {
    h << line_chart("PSNR over training time (evaluation.progress_at_s)", "training seconds", "PSNR (dB)", progress);
    h << "<table><tr><th>map</th><th>training s</th><th>PSNR dB</th><th>Depth L1 cm</th></tr>" << progress_table.str()
      << "</table>";
  }
  std::vector<Series> psnr, depth;
  for (std::size_t i = 0; i < maps.size(); ++i) {
    Csv csv;
    if (!read_csv(run_dir + "/renders/" + maps[i] + "_frames.csv", csv)) continue;
    Series ps{maps[i], kPalette[i % 6], {}}, ds{maps[i], kPalette[i % 6], {}};
    const int cf = csv.column("frame_index"), cp = csv.column("psnr_db"), cd = csv.column("depth_l1_m");
    for (std::size_t r = 0; r < csv.rows.size(); ++r) {
      ps.points.emplace_back(csv.number(r, cf), csv.number(r, cp));
      ds.points.emplace_back(csv.number(r, cf), 100.0 * csv.number(r, cd));
    }
    psnr.push_back(std::move(ps));
    depth.push_back(std::move(ds));
  }
  if (psnr.empty()) {
    h << "<p class='note'>no evaluation renders (no ground truth, or no map renders)</p>";
  } else {
    h << line_chart("PSNR of renders along the ground truth (end of run)", "frame", "PSNR (dB)", psnr);
    h << line_chart("Depth L1 of renders along the ground truth", "frame", "Depth L1 (cm)", depth);
  }

  h << "<h2>Tracking</h2>";
  Csv frames;
  if (read_csv(run_dir + "/frames.csv", frames) && !frames.rows.empty()) {
    h << timeline_chart(frames) << "<br>";
    Series tracked{"tracked points", kPalette[0], {}}, ms{"track ms", kPalette[1], {}};
    const int cf = frames.column("frame_index"), cp = frames.column("tracked_points"), cm = frames.column("track_ms");
    for (std::size_t r = 0; r < frames.rows.size(); ++r) {
      tracked.points.emplace_back(frames.number(r, cf), frames.number(r, cp));
      ms.points.emplace_back(frames.number(r, cf), frames.number(r, cm));
    }
    h << line_chart("landmarks tracked per frame", "frame", "points", {tracked});
    h << line_chart("tracking time per frame", "frame", "ms", {ms});
  } else {
    h << "<p class='note'>no frames.csv</p>";
  }

  // A strip of render sheets: [real | render] over [real depth | rendered depth].
  h << "<h2>Renders</h2>";
  std::vector<std::string> sheets;
  std::error_code ec;
  if (fs::is_directory(run_dir + "/renders", ec)) {
    for (const auto& e : fs::directory_iterator(run_dir + "/renders", ec))
      if (e.path().extension() == ".png") sheets.push_back(e.path().string());
  }
  std::sort(sheets.begin(), sheets.end());
  if (sheets.empty()) {
    h << "<p class='note'>no saved renders (evaluation.save_renders = 0, or no map renders)</p>";
  } else {
    const std::size_t shown = std::min<std::size_t>(sheets.size(), 8);
    h << "<p>real (left) and rendered (right) colour, real and rendered depth below; " << shown << " of "
      << sheets.size() << " saved</p>";
    for (std::size_t k = 0; k < shown; ++k) {
      const std::string& path = sheets[k * sheets.size() / shown];
      const std::string uri = image_data_uri(path, true, 960);
      if (uri.empty()) continue;
      h << "<figure><img alt='render' src='" << uri << "'><figcaption>"
        << html_escape(fs::path(path).filename().string()) << "</figcaption></figure>";
    }
  }

  std::ifstream config(run_dir + "/config.resolved.yaml");
  if (config) {
    std::ostringstream yaml;
    yaml << config.rdbuf();
    h << "<h2>Config</h2><pre>" << html_escape(yaml.str()) << "</pre>";
  }
  h << "</body></html>\n";
  const std::string path = run_dir + "/report.html";
  write_text_atomic(path, h.str());
  return path;
}

}  // namespace orbeez
