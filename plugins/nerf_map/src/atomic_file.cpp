#include "atomic_file.h"

#include <cstdio>
#include <fstream>

namespace orbeez::nerf {

sdk::Status write_file_atomic(const std::string& path, std::initializer_list<std::string_view> pieces) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) return sdk::Status::io_error("nerf_map: cannot write '" + tmp + "'; check the output folder is writable");
    for (const std::string_view piece : pieces) out.write(piece.data(), static_cast<std::streamsize>(piece.size()));
    out.flush();
    if (!out) {
      std::remove(tmp.c_str());
      return sdk::Status::io_error("nerf_map: writing '" + tmp + "' failed (disk full?)");
    }
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    return sdk::Status::io_error("nerf_map: cannot rename '" + tmp + "' to '" + path + "'");
  }
  return sdk::Status::ok();
}

}  // namespace orbeez::nerf
