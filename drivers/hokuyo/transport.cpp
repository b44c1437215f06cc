#include "drivers/hokuyo/transport.hpp"

#include <arpa/inet.h>
#include <cerrno>
#include <cstring>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <termios.h>
#include <thread>
#include <unistd.h>

namespace rivermap::drivers::hokuyo {
namespace {

Status os_error(ErrorCode code, const std::string& device, const char* what, int err) {
  return Status(code, device + ": " + what + ": " + std::strerror(err));
}

// Waits for fd to be readable/writable. 1 ready, 0 timeout, -1 error (errno).
int wait_fd(int fd, short events, int timeout_ms) {
  pollfd p{fd, events, 0};
  for (;;) {
    const int r = ::poll(&p, 1, timeout_ms);
    if (r < 0 && errno == EINTR) continue;
    if (r > 0 && (p.revents & (POLLERR | POLLNVAL))) {
      errno = EIO;
      return -1;
    }
    return r;
  }
}

Result<std::size_t> fd_read(int fd, std::span<char> out, int timeout_ms, const std::string& name) {
  if (fd < 0) return Status(ErrorCode::kUnavailable, name + ": not open");
  const int w = wait_fd(fd, POLLIN, timeout_ms);
  if (w < 0) return os_error(ErrorCode::kUnavailable, name, "poll", errno);
  if (w == 0) return std::size_t{0};
  for (;;) {
    const ssize_t n = ::read(fd, out.data(), out.size());
    if (n > 0) return static_cast<std::size_t>(n);
    if (n == 0) return Status(ErrorCode::kUnavailable, name + ": closed by peer");
    if (errno == EINTR) continue;
    if (errno == EAGAIN || errno == EWOULDBLOCK) return std::size_t{0};
    // EIO: a tty whose device went away (USB unplug, pty master closed).
    return os_error(ErrorCode::kUnavailable, name, "read", errno);
  }
}

Status fd_write(int fd, std::string_view bytes, int timeout_ms, const std::string& name) {
  if (fd < 0) return Status(ErrorCode::kUnavailable, name + ": not open");
  while (!bytes.empty()) {
    const int w = wait_fd(fd, POLLOUT, timeout_ms);
    if (w < 0) return os_error(ErrorCode::kUnavailable, name, "poll", errno);
    if (w == 0) return Status(ErrorCode::kTimeout, name + ": write timed out");
    const ssize_t n = ::send(fd, bytes.data(), bytes.size(), MSG_NOSIGNAL);
    if (n < 0 && errno == ENOTSOCK) {
      const ssize_t m = ::write(fd, bytes.data(), bytes.size());
      if (m < 0) {
        if (errno == EINTR || errno == EAGAIN) continue;
        return os_error(ErrorCode::kUnavailable, name, "write", errno);
      }
      bytes.remove_prefix(static_cast<std::size_t>(m));
      continue;
    }
    if (n < 0) {
      if (errno == EINTR || errno == EAGAIN) continue;
      return os_error(ErrorCode::kUnavailable, name, "send", errno);
    }
    bytes.remove_prefix(static_cast<std::size_t>(n));
  }
  return Status::ok();
}

speed_t baud_constant(std::uint32_t baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 500000: return B500000;
    case 921600: return B921600;
    default: return B0;
  }
}

}  // namespace

// ---- SerialTransport ------------------------------------------------------------

SerialTransport::SerialTransport(std::string device, std::uint32_t baud) : device_(std::move(device)), baud_(baud) {}

Status SerialTransport::open() {
  close();
  const speed_t speed = baud_constant(baud_);
  if (speed == B0) return Status(ErrorCode::kInvalidArgument, device_ + ": unsupported baud " + std::to_string(baud_));
  const int fd = ::open(device_.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) return os_error(errno == ENOENT ? ErrorCode::kNotFound : ErrorCode::kUnavailable, device_, "open", errno);
  termios tio{};
  if (::tcgetattr(fd, &tio) != 0) {
    const int err = errno;
    ::close(fd);
    return os_error(ErrorCode::kIo, device_, "tcgetattr", err);
  }
  ::cfmakeraw(&tio);
  tio.c_cflag |= CLOCAL | CREAD;
  tio.c_cflag &= ~static_cast<tcflag_t>(CSTOPB | CRTSCTS);
  tio.c_cc[VMIN] = 0;
  tio.c_cc[VTIME] = 0;
  if (::cfsetispeed(&tio, speed) != 0 || ::cfsetospeed(&tio, speed) != 0 || ::tcsetattr(fd, TCSANOW, &tio) != 0) {
    const int err = errno;
    ::close(fd);
    return os_error(ErrorCode::kIo, device_, "tcsetattr", err);
  }
  // Stale bytes from before this open belong to no command of ours.
  if (::tcflush(fd, TCIOFLUSH) != 0) {
    const int err = errno;
    ::close(fd);
    return os_error(ErrorCode::kIo, device_, "tcflush", err);
  }
  fd_ = fd;
  return Status::ok();
}

Result<std::size_t> SerialTransport::read(std::span<char> out, int timeout_ms) {
  return fd_read(fd_, out, timeout_ms, device_);
}

Status SerialTransport::write(std::string_view bytes, int timeout_ms) { return fd_write(fd_, bytes, timeout_ms, device_); }

void SerialTransport::close() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

// ---- TcpTransport -----------------------------------------------------------------

TcpTransport::TcpTransport(std::string host_port, int connect_timeout_ms)
    : name_(std::move(host_port)), connect_timeout_ms_(connect_timeout_ms) {}

Status TcpTransport::open() {
  close();
  const std::size_t colon = name_.rfind(':');
  if (colon == std::string::npos) return Status(ErrorCode::kInvalidArgument, name_ + ": expected host:port");
  const std::string host = name_.substr(0, colon);
  const std::string port_text = name_.substr(colon + 1);
  char* end = nullptr;
  const unsigned long port = std::strtoul(port_text.c_str(), &end, 10);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<std::uint16_t>(port));
  if (port_text.empty() || *end != '\0' || port == 0 || port > 65535 || ::inet_pton(AF_INET, host.c_str(), &addr.sin_addr) != 1) {
    return Status(ErrorCode::kInvalidArgument, name_ + ": expected numeric IPv4 host:port");
  }
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  if (fd < 0) return os_error(ErrorCode::kIo, name_, "socket", errno);
  int one = 1;
  if (::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one) != 0) {
    const int err = errno;
    ::close(fd);
    return os_error(ErrorCode::kIo, name_, "setsockopt(TCP_NODELAY)", err);
  }
  if (::connect(fd, reinterpret_cast<const sockaddr*>(&addr), sizeof addr) != 0) {
    if (errno != EINPROGRESS) {
      const int err = errno;
      ::close(fd);
      return os_error(ErrorCode::kUnavailable, name_, "connect", err);
    }
    const int w = wait_fd(fd, POLLOUT, connect_timeout_ms_);
    int err = 0;
    socklen_t len = sizeof err;
    if (w == 0) {
      ::close(fd);
      return Status(ErrorCode::kTimeout, name_ + ": connect timed out");
    }
    if (w < 0 || ::getsockopt(fd, SOL_SOCKET, SO_ERROR, &err, &len) != 0 || err != 0) {
      if (err == 0) err = errno;
      ::close(fd);
      return os_error(ErrorCode::kUnavailable, name_, "connect", err);
    }
  }
  fd_ = fd;
  return Status::ok();
}

Result<std::size_t> TcpTransport::read(std::span<char> out, int timeout_ms) { return fd_read(fd_, out, timeout_ms, name_); }

Status TcpTransport::write(std::string_view bytes, int timeout_ms) { return fd_write(fd_, bytes, timeout_ms, name_); }

void TcpTransport::close() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

// ---- FakeTransport --------------------------------------------------------------------

Status FakeTransport::open() {
  std::lock_guard lock(mu_);
  ++opens_;
  if (failing_opens_ > 0) {
    --failing_opens_;
    return Status(ErrorCode::kUnavailable, name_ + ": open: No such device");
  }
  open_ = true;
  return Status::ok();
}

Result<std::size_t> FakeTransport::read(std::span<char> out, int timeout_ms) {
  {
    std::lock_guard lock(mu_);
    if (!open_) return Status(ErrorCode::kUnavailable, name_ + ": not open");
    if (!chunks_.empty()) {
      std::string& c = chunks_.front();
      if (c.empty()) {
        chunks_.pop_front();
        open_ = false;
        return Status(ErrorCode::kUnavailable, name_ + ": closed by peer");
      }
      const std::size_t n = std::min(out.size(), c.size());
      std::memcpy(out.data(), c.data(), n);
      if (n == c.size()) {
        chunks_.pop_front();
      } else {
        c.erase(0, n);
      }
      return n;
    }
  }
  // Nothing queued: behave like a quiet line, briefly.
  std::this_thread::sleep_for(std::chrono::milliseconds(std::min(timeout_ms, 1)));
  return std::size_t{0};
}

Status FakeTransport::write(std::string_view bytes, int /*timeout_ms*/) {
  {
    std::lock_guard lock(mu_);
    if (!open_) return Status(ErrorCode::kUnavailable, name_ + ": not open");
    written_.append(bytes);
  }
  if (on_write) on_write(bytes, *this);
  return Status::ok();
}

void FakeTransport::close() {
  std::lock_guard lock(mu_);
  open_ = false;
}

bool FakeTransport::is_open() const {
  std::lock_guard lock(mu_);
  return open_;
}

void FakeTransport::queue_read(std::string bytes) {
  if (bytes.empty()) return;
  std::lock_guard lock(mu_);
  chunks_.push_back(std::move(bytes));
}

void FakeTransport::queue_disconnect() {
  std::lock_guard lock(mu_);
  chunks_.emplace_back();
}

std::string FakeTransport::written() const {
  std::lock_guard lock(mu_);
  return written_;
}

}  // namespace rivermap::drivers::hokuyo
