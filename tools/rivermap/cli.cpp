#include "tools/rivermap/cli.hpp"

#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>

namespace rivermap::cli {

int exit_code_for(const Status& st) {
  switch (st.code()) {
    case ErrorCode::kOk: return kExitOk;
    case ErrorCode::kInvalidArgument: return kExitUsage;
    case ErrorCode::kNotFound:
    case ErrorCode::kIo:
    case ErrorCode::kCorrupt:
    case ErrorCode::kTruncated:
    case ErrorCode::kUnsupported: return kExitInput;
    case ErrorCode::kConfig: return kExitConfig;
    default: return kExitFailure;
  }
}

int fail(std::string_view command, const Status& st) {
  std::fprintf(stderr, "rivermap %.*s: %s\n", static_cast<int>(command.size()), command.data(),
               st.to_string().c_str());
  return exit_code_for(st);
}

bool stderr_is_terminal() { return isatty(STDERR_FILENO) == 1; }

Status make_dirs(const std::string& dir) {
  for (std::size_t pos = 1; pos <= dir.size(); ++pos) {
    if (pos == dir.size() || dir[pos] == '/') {
      const std::string part = dir.substr(0, pos);
      if (mkdir(part.c_str(), 0755) != 0 && errno != EEXIST) {
        return Status(ErrorCode::kIo, "cannot create directory " + part + ": " + std::strerror(errno));
      }
    }
  }
  return Status::ok();
}

std::string json_escape(std::string_view s) {
  std::string out;
  for (char c : s) {
    if (c == '"' || c == '\\') {
      out.push_back('\\');
      out.push_back(c);
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char buf[8];
      std::snprintf(buf, sizeof(buf), "\\u%04x", c);
      out += buf;
    } else {
      out.push_back(c);
    }
  }
  return out;
}

}  // namespace rivermap::cli
