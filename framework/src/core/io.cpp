#include "orbeez/framework/io.h"

#include <unistd.h>  // access

#include <cerrno>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <vector>
#include <stdexcept>

#include <opencv2/imgcodecs.hpp>

#include "orbeez/sdk/file_io.h"

namespace orbeez {
namespace fs = std::filesystem;

void write_file_atomic(const std::string& path, const std::function<void(std::ostream&)>& write) {
  // One implementation for the host and the plugins (the SDK's); the host reports by exception.
  const sdk::Status status = sdk::write_file_atomic(path, write);
  if (!status.is_ok()) throw std::runtime_error(status.message());
}

void write_text_atomic(const std::string& path, const std::string& contents) {
  write_file_atomic(path, [&](std::ostream& out) { out << contents; });
}

void write_image_atomic(const std::string& path, const cv::Mat& image) {
  std::string ext = fs::path(path).extension().string();
  if (ext.empty()) ext = ".png";
  std::vector<uchar> bytes;
  if (!cv::imencode(ext, image, bytes)) {
    throw std::runtime_error("cannot encode image for '" + path + "'");
  }
  write_file_atomic(path, [&](std::ostream& out) {
    out.write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  });
}

void ensure_writable_dir(const std::string& path, const std::string& fix) {
  std::error_code ec;
  fs::create_directories(path, ec);
  if (ec) throw std::runtime_error("output folder '" + path + "' cannot be created: " + ec.message() + "; " + fix);
  if (::access(path.c_str(), W_OK) != 0) {
    throw std::runtime_error("output folder '" + path + "' is not writable: " + std::strerror(errno) + "; " + fix);
  }
}

namespace {
// Bytes of a PLY scalar type (both spellings of the 1.0 spec), 0 for an unknown name.
int ply_type_size(const std::string& type) {
  if (type == "char" || type == "uchar" || type == "int8" || type == "uint8") return 1;
  if (type == "short" || type == "ushort" || type == "int16" || type == "uint16") return 2;
  if (type == "int" || type == "uint" || type == "float" || type == "int32" || type == "uint32" ||
      type == "float32")
    return 4;
  if (type == "double" || type == "float64") return 8;
  return 0;
}

struct PlyProperty {
  std::string name;
  std::string type;        // scalar type, or the list's item type
  std::string count_type;  // a list's count type ("" for a scalar)
  int size = 0;            // scalar bytes, or the list's item bytes
  int count_size = 0;      // > 0 for a list: bytes of its count
};
struct PlyElement {
  std::string name;
  std::uint64_t count = 0;
  std::vector<PlyProperty> properties;
};
struct PlyHeader {
  std::string format;
  std::vector<PlyElement> elements;
};

// Reads the header up to and including end_header; "" when it parses, else what is wrong.
std::string parse_ply_header(std::istream& in, PlyHeader& header) {
  std::string line;
  if (!std::getline(in, line) || line != "ply") return "is not a PLY file (no 'ply' first line)";
  while (std::getline(in, line)) {
    std::istringstream words(line);
    std::string key;
    words >> key;
    if (key == "end_header") return "";
    if (key == "format") {
      words >> header.format;
    } else if (key == "element") {
      PlyElement e;
      if (!(words >> e.name >> e.count)) return "has a malformed element line: '" + line + "'";
      header.elements.push_back(e);
    } else if (key == "property") {
      if (header.elements.empty()) return "declares a property before any element";
      PlyProperty prop;
      words >> prop.type;
      if (prop.type == "list") {
        words >> prop.count_type >> prop.type;
        prop.count_size = ply_type_size(prop.count_type);
        if (prop.count_type == "float" || prop.count_type == "float32" || prop.count_type == "double" ||
            prop.count_type == "float64") {
          return "has a list counted by a floating-point type: '" + line + "'";
        }
        prop.size = ply_type_size(prop.type);
        if (prop.count_size == 0 || prop.size == 0) return "has an unknown list type: '" + line + "'";
      } else {
        prop.size = ply_type_size(prop.type);
        if (prop.size == 0) return "has an unknown property type: '" + line + "'";
      }
      words >> prop.name;
      header.elements.back().properties.push_back(prop);
    } else if (key != "comment" && key != "obj_info" && !key.empty()) {
      return "has an unknown header line: '" + line + "'";
    }
  }
  return "is truncated in its header (no end_header)";
}

// A little-endian binary PLY scalar of `type` (a name ply_type_size knows) as a double.
double decode_ply_scalar(const unsigned char* bytes, const std::string& type) {
  const auto as = [&](auto value) {
    std::memcpy(&value, bytes, sizeof value);
    return static_cast<double>(value);
  };
  if (type == "char" || type == "int8") return as(std::int8_t{});
  if (type == "uchar" || type == "uint8") return as(std::uint8_t{});
  if (type == "short" || type == "int16") return as(std::int16_t{});
  if (type == "ushort" || type == "uint16") return as(std::uint16_t{});
  if (type == "int" || type == "int32") return as(std::int32_t{});
  if (type == "uint" || type == "uint32") return as(std::uint32_t{});
  if (type == "float" || type == "float32") return as(float{});
  return as(double{});
}
// A binary list count of an integer `type`; false for a negative one (signed count types).
bool decode_ply_count(const unsigned char* bytes, const std::string& type, std::uint64_t& count) {
  const double v = decode_ply_scalar(bytes, type);
  if (v < 0) return false;
  count = static_cast<std::uint64_t>(v);
  return true;
}
}  // namespace

namespace {
// A PLY file's header and its body in memory (one read; a million-face mesh walked record by
// record through the stream cost a seek and a read per face).
struct PlyBuffer {
  PlyHeader header;
  std::string body;  // everything after end_header's line
};

// Parses the header from the file and reads the body; "" when both work, else what is wrong.
std::string load_ply(const std::string& path, PlyBuffer& ply) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return "cannot be opened";
  const std::string problem = parse_ply_header(in, ply.header);
  if (!problem.empty()) return problem;
  // A file that ends right after "end_header" (no newline) leaves the stream at eof, where tellg
  // answers -1: its body is empty.
  const std::streamoff body = in.tellg();
  if (body < 0) return "";
  in.seekg(0, std::ios::end);
  const std::streamoff end = in.tellg();
  in.seekg(body);
  ply.body.resize(static_cast<std::size_t>(end - body));
  if (!in.read(ply.body.data(), static_cast<std::streamsize>(ply.body.size()))) return "cannot be read";
  return "";
}

// "" when the body holds exactly what the header declares (binary: every record walked, lists
// included; ascii: a line per record).
std::string ply_body_problem(const PlyBuffer& ply) {
  const std::vector<PlyElement>& elements = ply.header.elements;
  if (ply.header.format == "ascii") {
    std::uint64_t records = 0, lines = 0;
    for (const PlyElement& e : elements) records += e.count;
    std::istringstream in(ply.body);
    std::string line;
    while (std::getline(in, line))
      if (line.find_first_not_of(" \t\r") != std::string::npos) ++lines;
    if (lines < records) {
      return "is truncated: the header declares " + std::to_string(records) + " records, the body holds " +
             std::to_string(lines) + " lines";
    }
    return "";
  }
  if (ply.header.format != "binary_little_endian") return "has an unsupported format '" + ply.header.format + "'";
  const std::uint64_t end = ply.body.size();
  std::uint64_t at = 0;
  for (const PlyElement& e : elements) {
    bool fixed = true;
    std::uint64_t record = 0;
    for (const PlyProperty& p : e.properties) {
      if (p.count_size > 0) fixed = false;
      record += static_cast<std::uint64_t>(p.size);
    }
    if (fixed) {
      // Guards the product against a header that declares more than any file could hold.
      if (record > 0 && e.count > (end - at) / record) {
        return "is truncated: element '" + e.name + "' needs " + std::to_string(e.count) + " records of " +
               std::to_string(record) + " bytes";
      }
      at += e.count * record;
      continue;
    }
    for (std::uint64_t r = 0; r < e.count; ++r) {
      for (const PlyProperty& p : e.properties) {
        if (p.count_size == 0) {
          at += static_cast<std::uint64_t>(p.size);
          continue;
        }
        if (at + static_cast<std::uint64_t>(p.count_size) > end) return "is truncated in element '" + e.name + "'";
        std::uint64_t n = 0;
        if (!decode_ply_count(reinterpret_cast<const unsigned char*>(ply.body.data()) + at, p.count_type, n)) {
          return "has a negative list count in element '" + e.name + "'";
        }
        if (n > end) return "is truncated in element '" + e.name + "'";  // before n * size can overflow
        at += static_cast<std::uint64_t>(p.count_size) + n * static_cast<std::uint64_t>(p.size);
      }
      if (at > end) return "is truncated in element '" + e.name + "'";
    }
  }
  if (at > end) return "is truncated: the header declares more data than the file holds";
  if (at < end) {
    return "has " + std::to_string(end - at) + " bytes after the data its header declares (corrupt or not this format)";
  }
  return "";
}
}  // namespace

std::string ply_file_problem(const std::string& path) {
  PlyBuffer ply;
  const std::string problem = load_ply(path, ply);
  return problem.empty() ? ply_body_problem(ply) : problem;
}

PlyGeometry read_ply_geometry(const std::string& path) {
  PlyBuffer ply;
  std::string problem = load_ply(path, ply);
  if (problem.empty()) problem = ply_body_problem(ply);
  if (!problem.empty()) throw std::runtime_error("'" + path + "' " + problem);
  const PlyHeader& header = ply.header;
  const bool ascii = header.format == "ascii";
  std::istringstream text(ascii ? ply.body : std::string());
  std::size_t at = 0;  // binary cursor; ply_body_problem checked every record fits
  PlyGeometry geometry;
  std::vector<double> values;           // one record's scalars (lists: their items), in order
  std::vector<std::size_t> list_items;  // per property: items of that record's list (1 for scalars)
  const auto read_record = [&](const PlyElement& e) {
    values.clear();
    list_items.clear();
    if (ascii) {
      std::string line;
      do {
        if (!std::getline(text, line)) throw std::runtime_error("'" + path + "' is truncated in element '" + e.name + "'");
      } while (line.find_first_not_of(" \t\r") == std::string::npos);
      std::istringstream words(line);
      for (const PlyProperty& p : e.properties) {
        double v = 0;
        std::size_t n = 1;
        if (p.count_size > 0) {
          if (!(words >> v) || v < 0) throw std::runtime_error("'" + path + "' has a bad list count in '" + e.name + "'");
          n = static_cast<std::size_t>(v);
        }
        for (std::size_t k = 0; k < n; ++k) {
          if (!(words >> v)) throw std::runtime_error("'" + path + "' has a short record in '" + e.name + "': '" + line + "'");
          values.push_back(v);
        }
        list_items.push_back(n);
      }
      return;
    }
    const auto* bytes = reinterpret_cast<const unsigned char*>(ply.body.data());
    for (const PlyProperty& p : e.properties) {
      std::size_t n = 1;
      if (p.count_size > 0) {
        std::uint64_t count = 0;
        (void)decode_ply_count(bytes + at, p.count_type, count);  // ply_body_problem refused negative ones
        n = static_cast<std::size_t>(count);
        at += static_cast<std::size_t>(p.count_size);
      }
      for (std::size_t k = 0; k < n; ++k) {
        values.push_back(decode_ply_scalar(bytes + at, p.type));
        at += static_cast<std::size_t>(p.size);
      }
      list_items.push_back(n);
    }
  };
  for (const PlyElement& e : header.elements) {
    // Where each wanted property's first value sits in a record of fixed-size scalars before it.
    int x = -1, y = -1, z = -1, indices = -1;
    for (std::size_t k = 0; k < e.properties.size(); ++k) {
      const std::string& name = e.properties[k].name;
      const bool scalar = e.properties[k].count_size == 0;
      if (name == "x" && scalar) x = static_cast<int>(k);
      if (name == "y" && scalar) y = static_cast<int>(k);
      if (name == "z" && scalar) z = static_cast<int>(k);
      if ((name == "vertex_indices" || name == "vertex_index") && e.properties[k].count_size > 0) {
        indices = static_cast<int>(k);
      }
    }
    if (e.name == "vertex" && (x < 0 || y < 0 || z < 0)) {
      throw std::runtime_error("'" + path + "' has vertices without scalar x, y, z properties");
    }
    // Elements the geometry does not use are stepped over whole where their records have a fixed
    // size (an element of empty records, however many, takes no bytes and no time).
    const bool wanted = e.name == "vertex" || (e.name == "face" && indices >= 0);
    if (!wanted && !ascii) {
      bool fixed = true;
      std::size_t record = 0;
      for (const PlyProperty& p : e.properties) {
        fixed = fixed && p.count_size == 0;
        record += static_cast<std::size_t>(p.size);
      }
      if (fixed) {
        at += static_cast<std::size_t>(e.count) * record;  // ply_body_problem checked it fits
        continue;
      }
    }
    const auto offset_of = [&](int property) {
      std::size_t at = 0;
      for (int k = 0; k < property; ++k) at += list_items[static_cast<std::size_t>(k)];
      return at;
    };
    for (std::uint64_t r = 0; r < e.count; ++r) {
      read_record(e);
      if (e.name == "vertex") {
        geometry.positions.emplace_back(static_cast<float>(values[offset_of(x)]),
                                        static_cast<float>(values[offset_of(y)]),
                                        static_cast<float>(values[offset_of(z)]));
      } else if (e.name == "face" && indices >= 0) {
        const std::size_t first = offset_of(indices), n = list_items[static_cast<std::size_t>(indices)];
        for (std::size_t k = first; k < first + n; ++k) {
          if (!(values[k] >= 0) || values[k] >= static_cast<double>(geometry.positions.size())) {
            throw std::runtime_error("'" + path + "' has a face index " + std::to_string(values[k]) + " past its " +
                                     std::to_string(geometry.positions.size()) + " vertices");
          }
        }
        // Polygons as triangle fans around their first corner.
        for (std::size_t k = 2; k < n; ++k) {
          geometry.triangles.emplace_back(static_cast<int>(values[first]), static_cast<int>(values[first + k - 1]),
                                          static_cast<int>(values[first + k]));
        }
      }
    }
  }
  return geometry;
}

cv::Mat to_bgr_mat(const sdk::ColorView& rgb) {
  if (rgb.empty()) return {};
  const int type = rgb.channels == 1 ? CV_8UC1 : CV_8UC3;
  cv::Mat wrapped(rgb.height, rgb.width, type, const_cast<std::uint8_t*>(rgb.data), rgb.row_stride());
  cv::Mat out;
  if (rgb.channels == 1) {
    cv::Mat grey = wrapped.clone();
    cv::Mat channels[] = {grey, grey, grey};
    cv::merge(channels, 3, out);
  } else {
    // RGB -> BGR without imgproc: swap channels 0 and 2.
    out.create(rgb.height, rgb.width, CV_8UC3);
    const int from_to[] = {0, 2, 1, 1, 2, 0};
    cv::mixChannels(&wrapped, 1, &out, 1, from_to, 3);
  }
  return out;
}

cv::Mat to_mat(const sdk::DepthView& depth) {
  if (depth.empty()) return {};
  cv::Mat wrapped(depth.height, depth.width, CV_32FC1, const_cast<float*>(depth.data),
                  depth.row_stride() * sizeof(float));
  return wrapped.clone();
}

cv::Mat float_rgb_to_bgr_mat(const sdk::FloatImage& rgb) {
  if (rgb.empty()) return {};
  cv::Mat wrapped(rgb.height(), rgb.width(), rgb.channels() == 1 ? CV_32FC1 : CV_32FC3,
                  const_cast<float*>(rgb.data()));
  if (rgb.channels() == 1) return wrapped.clone();
  cv::Mat out(rgb.height(), rgb.width(), CV_32FC3);
  const int from_to[] = {0, 2, 1, 1, 2, 0};
  cv::mixChannels(&wrapped, 1, &out, 1, from_to, 3);
  return out;
}

sdk::ColorImage from_bgr_mat(const cv::Mat& bgr_or_grey) {
  if (bgr_or_grey.empty()) return {};
  if (bgr_or_grey.depth() != CV_8U || (bgr_or_grey.channels() != 1 && bgr_or_grey.channels() != 3)) {
    throw std::invalid_argument("from_bgr_mat expects CV_8UC1 or CV_8UC3");
  }
  const int channels = bgr_or_grey.channels();
  sdk::ColorImage image(bgr_or_grey.cols, bgr_or_grey.rows, channels);
  for (int y = 0; y < bgr_or_grey.rows; ++y) {
    const std::uint8_t* src = bgr_or_grey.ptr<std::uint8_t>(y);
    std::uint8_t* dst = image.data() + static_cast<std::size_t>(y) * bgr_or_grey.cols * channels;
    if (channels == 1) {
      std::memcpy(dst, src, bgr_or_grey.cols);
    } else {
      for (int x = 0; x < bgr_or_grey.cols; ++x) {
        dst[3 * x + 0] = src[3 * x + 2];
        dst[3 * x + 1] = src[3 * x + 1];
        dst[3 * x + 2] = src[3 * x + 0];
      }
    }
  }
  return image;
}

sdk::DepthImage depth_from_mat(const cv::Mat& depth_f32) {
  if (depth_f32.empty()) return {};
  if (depth_f32.type() != CV_32FC1) throw std::invalid_argument("depth_from_mat expects CV_32FC1");
  sdk::DepthImage image(depth_f32.cols, depth_f32.rows, 1);
  for (int y = 0; y < depth_f32.rows; ++y) {
    std::memcpy(image.data() + static_cast<std::size_t>(y) * depth_f32.cols, depth_f32.ptr<float>(y),
                sizeof(float) * depth_f32.cols);
  }
  return image;
}

}  // namespace orbeez
