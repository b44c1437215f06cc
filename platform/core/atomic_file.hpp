// Writing a file so that a reader (or a crash) sees either the old file or
// the whole new one: the bytes go to a hidden temporary beside it
// (".NAME.tmp.PID"), which is fsynced and renamed over the target. On any
// failure the temporary is removed, the target is left as it was, and the
// Status (kIo) names the path and the step that failed.
#pragma once

#include <functional>
#include <iosfwd>
#include <string>
#include <string_view>

#include "platform/core/status.hpp"

namespace rivermap {

Status write_file_atomic(const std::string& path, std::string_view bytes);

// For large outputs: fill streams into the temporary and returns false on
// its own failure (the stream's state is checked as well).
Status write_file_atomic(const std::string& path, const std::function<bool(std::ostream&)>& fill);

}  // namespace rivermap
