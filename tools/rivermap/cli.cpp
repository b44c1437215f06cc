#include "tools/rivermap/cli.hpp"

#include <unistd.h>

#include <cstdio>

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

}  // namespace rivermap::cli
