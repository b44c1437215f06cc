#include "platform/core/atomic_file.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>

namespace rivermap {

namespace {

std::string temp_path_for(const std::string& path) {
  const std::size_t slash = path.rfind('/');
  std::string tmp = slash == std::string::npos ? std::string() : path.substr(0, slash + 1);
  tmp += '.';
  tmp += slash == std::string::npos ? path : path.substr(slash + 1);
  tmp += ".tmp.";
  tmp += std::to_string(::getpid());
  return tmp;
}

Status failed(const std::string& path, const char* step, int err) {
  return Status(ErrorCode::kIo, "cannot write " + path + " (" + step + "): " + std::strerror(err));
}

// fsync, then rename over path; removes tmp on failure.
Status sync_and_rename(const std::string& tmp, const std::string& path) {
  const int fd = ::open(tmp.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    const int err = errno;
    static_cast<void>(::unlink(tmp.c_str()));
    return failed(path, "reopen", err);
  }
  if (::fsync(fd) != 0) {
    const int err = errno;
    static_cast<void>(::close(fd));
    static_cast<void>(::unlink(tmp.c_str()));
    return failed(path, "fsync", err);
  }
  static_cast<void>(::close(fd));  // read-only: nothing left to flush
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    static_cast<void>(::unlink(tmp.c_str()));
    return failed(path, "rename", err);
  }
  return Status::ok();
}

}  // namespace

Status write_file_atomic(const std::string& path, std::string_view bytes) {
  const std::string tmp = temp_path_for(path);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return failed(path, "open", errno);
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int err = n < 0 ? errno : EIO;
      static_cast<void>(::close(fd));
      static_cast<void>(::unlink(tmp.c_str()));
      return failed(path, "write", err);
    }
    done += static_cast<std::size_t>(n);
  }
  if (::close(fd) != 0) {
    const int err = errno;
    static_cast<void>(::unlink(tmp.c_str()));
    return failed(path, "close", err);
  }
  return sync_and_rename(tmp, path);
}

Status write_file_atomic(const std::string& path, const std::function<bool(std::ostream&)>& fill) {
  const std::string tmp = temp_path_for(path);
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) return failed(path, "open", errno);
    const bool filled = fill(out);
    out.flush();
    if (!filled || !out) {
      out.close();
      static_cast<void>(::unlink(tmp.c_str()));
      return Status(ErrorCode::kIo, "cannot write " + path + (filled ? " (stream error: disk full?)" : " (fill)"));
    }
    out.close();
    if (!out) {
      static_cast<void>(::unlink(tmp.c_str()));
      return Status(ErrorCode::kIo, "cannot write " + path + " (close)");
    }
  }
  return sync_and_rename(tmp, path);
}

}  // namespace rivermap
