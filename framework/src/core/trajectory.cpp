#include "orbeez/framework/trajectory.h"

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <stdexcept>

#include "orbeez/framework/io.h"

namespace orbeez {

namespace {

// KITTI odometry files carry no timestamps; the sequences are recorded at 10 Hz.
constexpr double kKittiRateHz = 10.0;

std::string trim(const std::string& s) {
  const auto begin = s.find_first_not_of(" \t\r\n");
  if (begin == std::string::npos) return "";
  const auto end = s.find_last_not_of(" \t\r\n");
  return s.substr(begin, end - begin + 1);
}

bool is_comment_or_blank(const std::string& trimmed) {
  return trimmed.empty() || trimmed[0] == '#';
}

[[noreturn]] void fail(const std::string& path, std::size_t line_number, const std::string& what) {
  throw std::runtime_error("trajectory file '" + path + "' line " + std::to_string(line_number) + ": " + what +
                           "; fix that line (TUM: 'timestamp tx ty tz qx qy qz qw' per line)");
}

// Splits on commas (EuRoC csv) or whitespace (TUM, KITTI).
std::vector<std::string> split_fields(const std::string& line, bool comma_separated) {
  std::vector<std::string> fields;
  if (comma_separated) {
    std::stringstream stream(line);
    std::string field;
    while (std::getline(stream, field, ',')) fields.push_back(trim(field));
  } else {
    std::istringstream stream(line);
    std::string field;
    while (stream >> field) fields.push_back(field);
  }
  return fields;
}

// Parses a finite number; long double keeps nanosecond integers (19 digits) exact on x86.
bool parse_number(const std::string& text, long double& value) {
  if (text.empty()) return false;
  errno = 0;
  char* end = nullptr;
  value = std::strtold(text.c_str(), &end);
  return end == text.c_str() + text.size() && errno != ERANGE && std::isfinite(value);
}

std::vector<long double> parse_numbers(const std::vector<std::string>& fields, std::size_t count,
                                       const std::string& path, std::size_t line_number) {
  std::vector<long double> values(count);
  for (std::size_t i = 0; i < count; ++i) {
    if (!parse_number(fields[i], values[i])) {
      fail(path, line_number, "field " + std::to_string(i + 1) + " ('" + fields[i] + "') is not a number");
    }
  }
  return values;
}

sdk::SE3 pose_from_quaternion(const std::vector<long double>& v, std::size_t t_at, double qw, double qx,
                              double qy, double qz, const std::string& path, std::size_t line_number) {
  const double norm = std::sqrt(qw * qw + qx * qx + qy * qy + qz * qz);
  if (!(norm > 1e-6)) fail(path, line_number, "quaternion has zero length");
  const Eigen::Vector3d t(static_cast<double>(v[t_at]), static_cast<double>(v[t_at + 1]),
                          static_cast<double>(v[t_at + 2]));
  return sdk::SE3(Eigen::Quaterniond(qw, qx, qy, qz), t);
}

TrajectoryFormat detect_format(const std::string& first_data_line, const std::string& path,
                               std::size_t line_number) {
  if (first_data_line.find(',') != std::string::npos) return TrajectoryFormat::euroc_csv;
  const std::size_t n = split_fields(first_data_line, false).size();
  if (n == 12) return TrajectoryFormat::kitti;
  if (n == 8) return TrajectoryFormat::tum;
  fail(path, line_number,
       "cannot detect the trajectory format from " + std::to_string(n) +
           " fields (expected 8 for TUM, 12 for KITTI, or comma-separated EuRoC csv)");
}

}  // namespace

void write_trajectory_tum(const std::string& path, const Trajectory& trajectory) {
  write_file_atomic(path, [&](std::ostream& out) {
    out << "# timestamp tx ty tz qx qy qz qw\n";
    out << std::fixed;
    for (const StampedPose& pose : trajectory) {
      const Eigen::Vector3d& t = pose.T_world_cam.translation();
      const Eigen::Quaterniond& q = pose.T_world_cam.rotation();
      // Nanosecond timestamps (EuRoC) survive; 9 decimals of metres is far below any error.
      out << std::setprecision(9) << pose.timestamp << ' ' << t.x() << ' ' << t.y() << ' ' << t.z() << ' '
          << q.x() << ' ' << q.y() << ' ' << q.z() << ' ' << q.w() << '\n';
    }
  });
}

Trajectory read_trajectory(const std::string& path, std::optional<TrajectoryFormat> format,
                           const std::vector<double>* kitti_times) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    throw std::runtime_error("trajectory file '" + path + "' is a folder; pass the trajectory file itself");
  }
  std::ifstream in(path);
  if (!in) {
    throw std::runtime_error("cannot open trajectory file '" + path + "': " + std::strerror(errno) +
                             "; check the path");
  }
  Trajectory trajectory;
  std::string line;
  std::size_t line_number = 0;
  std::size_t kitti_index = 0;
  while (std::getline(in, line)) {
    ++line_number;
    const std::string trimmed = trim(line);
    if (is_comment_or_blank(trimmed)) continue;
    if (!format) format = detect_format(trimmed, path, line_number);

    StampedPose pose;
    switch (*format) {
      case TrajectoryFormat::tum: {
        const auto fields = split_fields(trimmed, false);
        if (fields.size() != 8) {
          fail(path, line_number,
               "expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got " + std::to_string(fields.size()));
        }
        const auto v = parse_numbers(fields, 8, path, line_number);
        pose.timestamp = static_cast<double>(v[0]);
        pose.T_world_cam =
            pose_from_quaternion(v, 1, static_cast<double>(v[7]), static_cast<double>(v[4]),
                                 static_cast<double>(v[5]), static_cast<double>(v[6]), path, line_number);
        break;
      }
      case TrajectoryFormat::euroc_csv: {
        const auto fields = split_fields(trimmed, true);
        // Ground-truth csv files carry velocities and biases after the pose; they are ignored.
        if (fields.size() < 8) {
          fail(path, line_number,
               "expected at least 8 comma-separated values 'timestamp_ns,px,py,pz,qw,qx,qy,qz', got " +
                   std::to_string(fields.size()));
        }
        const auto v = parse_numbers(fields, 8, path, line_number);
        pose.timestamp = static_cast<double>(v[0] / 1e9L);
        pose.T_world_cam =
            pose_from_quaternion(v, 1, static_cast<double>(v[4]), static_cast<double>(v[5]),
                                 static_cast<double>(v[6]), static_cast<double>(v[7]), path, line_number);
        break;
      }
      case TrajectoryFormat::kitti: {
        const auto fields = split_fields(trimmed, false);
        if (fields.size() != 12) {
          fail(path, line_number,
               "expected 12 numbers (row-major 3x4 matrix), got " + std::to_string(fields.size()));
        }
        const auto v = parse_numbers(fields, 12, path, line_number);
        Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
        for (int r = 0; r < 3; ++r)
          for (int c = 0; c < 4; ++c) T(r, c) = static_cast<double>(v[static_cast<std::size_t>(r * 4 + c)]);
        pose.T_world_cam = sdk::SE3::from_matrix(T);
        if (kitti_times) {
          if (kitti_index >= kitti_times->size()) {
            fail(path, line_number,
                 "more poses than timestamps (" + std::to_string(kitti_times->size()) + " times given)");
          }
          pose.timestamp = (*kitti_times)[kitti_index];
        } else {
          pose.timestamp = static_cast<double>(kitti_index) / kKittiRateHz;
        }
        ++kitti_index;
        break;
      }
    }
    trajectory.push_back(pose);
  }
  if (in.bad()) throw std::runtime_error("reading trajectory file '" + path + "' failed; check the file is readable");
  return trajectory;
}

void AnchoredTrajectory::add_keyframe(std::uint64_t id, const sdk::SE3& T_world_kf) {
  index_of_[id] = keyframes_.size();
  keyframes_.push_back(T_world_kf);
}

bool AnchoredTrajectory::correct_keyframe(std::uint64_t id, const sdk::SE3& T_world_kf) {
  const auto it = index_of_.find(id);
  if (it == index_of_.end()) return false;
  keyframes_[it->second] = T_world_kf;
  return true;
}

void AnchoredTrajectory::add_frame(double timestamp, const sdk::SE3& T_world_cam) {
  online_.push_back({timestamp, T_world_cam});
  Anchor anchor;
  if (!keyframes_.empty()) {
    anchor.keyframe = static_cast<std::int64_t>(keyframes_.size() - 1);
    anchor.T_world_kf_then = keyframes_.back();
    anchor.T_kf_frame = anchor.T_world_kf_then.inverse() * T_world_cam;
  }
  anchors_.push_back(anchor);
}

namespace {
bool same_pose(const sdk::SE3& a, const sdk::SE3& b) {
  return a.translation() == b.translation() && a.rotation().coeffs() == b.rotation().coeffs();
}
}  // namespace

Trajectory AnchoredTrajectory::corrected() const {
  Trajectory out = online_;
  for (std::size_t i = 0; i < out.size(); ++i) {
    const Anchor& a = anchors_[i];
    if (a.keyframe < 0) continue;
    const sdk::SE3& T_world_kf = keyframes_[static_cast<std::size_t>(a.keyframe)];
    if (same_pose(T_world_kf, a.T_world_kf_then)) continue;
    out[i].T_world_cam = T_world_kf * a.T_kf_frame;
  }
  return out;
}

}  // namespace orbeez
