#include "drivers/v4l2_camera/v4l2_device.hpp"

#include <cerrno>
#include <ctime>
#include <fcntl.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

namespace rivermap::drivers::v4l2_camera {

int LinuxV4l2Device::open(const std::string& path) {
  close();
  for (;;) {
    const int fd = ::open(path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (fd >= 0) {
      fd_ = fd;
      return 0;
    }
    if (errno != EINTR) return errno;
  }
}

void LinuxV4l2Device::close() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

int LinuxV4l2Device::ioctl(unsigned long request, void* arg) {
  if (fd_ < 0) return EBADF;
  for (;;) {
    if (::ioctl(fd_, request, arg) == 0) return 0;
    if (errno != EINTR) return errno;
  }
}

int LinuxV4l2Device::mmap(std::size_t length, std::uint32_t offset, void** addr) {
  if (fd_ < 0) return EBADF;
  void* p = ::mmap(nullptr, length, PROT_READ, MAP_SHARED, fd_, static_cast<off_t>(offset));
  if (p == MAP_FAILED) return errno;
  *addr = p;
  return 0;
}

int LinuxV4l2Device::munmap(void* addr, std::size_t length) { return ::munmap(addr, length) == 0 ? 0 : errno; }

int LinuxV4l2Device::poll_readable(int timeout_ms, bool* ready) {
  *ready = false;
  if (fd_ < 0) return EBADF;
  pollfd p{fd_, POLLIN, 0};
  for (;;) {
    const int r = ::poll(&p, 1, timeout_ms);
    if (r < 0) {
      if (errno == EINTR) continue;
      return errno;
    }
    if (r == 0) return 0;
    if (p.revents & POLLNVAL) return EBADF;
    // V4L2 raises POLLERR when the device is gone or not streaming; POLLHUP
    // on disconnect.
    if (p.revents & POLLHUP) return ENODEV;
    if (p.revents & POLLERR) return EIO;
    *ready = (p.revents & POLLIN) != 0;
    return 0;
  }
}

std::int64_t LinuxV4l2Device::monotonic_now_ns() const {
  timespec ts{};
  ::clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1'000'000'000 + static_cast<std::int64_t>(ts.tv_nsec);
}

}  // namespace rivermap::drivers::v4l2_camera
