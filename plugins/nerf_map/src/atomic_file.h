// The map's files (snapshot, exposure, colour extrinsic, refined poses) are written with the
// SDK's write_file_atomic (orbeez/sdk/file_io.h): a reader sees the old file or the new one, and
// a failed write leaves the old one in place.
#pragma once

#include <initializer_list>
#include <ostream>
#include <string>
#include <string_view>

#include "orbeez/sdk/file_io.h"

namespace orbeez::nerf {

// Writes the pieces one after the other (no joined copy: a snapshot is hundreds of MB); an
// io_error names the file, prefixed with the plugin's name.
inline sdk::Status write_file_atomic(const std::string& path, std::initializer_list<std::string_view> pieces) {
  const sdk::Status status = sdk::write_file_atomic(path, [&](std::ostream& out) {
    for (const std::string_view piece : pieces) out.write(piece.data(), static_cast<std::streamsize>(piece.size()));
  });
  return status.is_ok() ? status : sdk::Status(status.code(), "nerf_map: " + status.message());
}

}  // namespace orbeez::nerf
