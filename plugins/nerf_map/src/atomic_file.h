// Writing a file so that nothing is ever half-written: the bytes go to `path`.tmp, which is then
// renamed over `path` (atomic on POSIX within one file system), so a reader sees the old file or
// the new one, and a failed write leaves the old one in place.
#pragma once

#include <initializer_list>
#include <string>
#include <string_view>

#include "orbeez/sdk/status.h"

namespace orbeez::nerf {

// Writes the pieces one after the other (no joined copy: a snapshot is hundreds of MB); io_error
// naming the file on failure (the temporary is removed).
sdk::Status write_file_atomic(const std::string& path, std::initializer_list<std::string_view> pieces);

}  // namespace orbeez::nerf
