// The ioctl seam under the V4L2 camera driver: the handful of system calls a
// V4L2 capture client makes (open, ioctl, mmap, poll, close), plus the clock
// the kernel stamps buffers with. LinuxV4l2Device makes the real calls;
// FakeV4l2Device (fake_v4l2_device.hpp) emulates a capture device in memory
// for tests. Every call reports failure as an errno value (0 = success), never
// by throwing, never through the global errno.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

namespace rivermap::drivers::v4l2_camera {

class V4l2Device {
 public:
  virtual ~V4l2Device() = default;

  // Opens the device node read-write and non-blocking (VIDIOC_DQBUF then
  // returns EAGAIN instead of sleeping). 0, or the errno of open(2).
  virtual int open(const std::string& path) = 0;
  // Closes the node (unmapping is the caller's job); a no-op when closed.
  virtual void close() = 0;
  virtual bool is_open() const = 0;
  // ioctl(2) on the open node, retried on EINTR. 0, or the errno.
  virtual int ioctl(unsigned long request, void* arg) = 0;
  // Maps `length` bytes of the buffer at `offset` (v4l2_buffer.m.offset)
  // read-only and shared. 0 with *addr set, or the errno.
  virtual int mmap(std::size_t length, std::uint32_t offset, void** addr) = 0;
  virtual int munmap(void* addr, std::size_t length) = 0;
  // Waits at most timeout_ms (0 = do not wait) for a buffer to dequeue.
  // 0 with *ready set (false = timed out), or the errno (ENODEV: the device
  // went away; EIO: the device reported an error condition).
  virtual int poll_readable(int timeout_ms, bool* ready) = 0;
  // Now on the clock of the buffer timestamps flagged
  // V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC: CLOCK_MONOTONIC for a real device.
  virtual std::int64_t monotonic_now_ns() const = 0;
};

// The real system calls. One node per object; the destructor closes it.
class LinuxV4l2Device final : public V4l2Device {
 public:
  LinuxV4l2Device() = default;
  ~LinuxV4l2Device() override { close(); }
  LinuxV4l2Device(const LinuxV4l2Device&) = delete;
  LinuxV4l2Device& operator=(const LinuxV4l2Device&) = delete;

  int open(const std::string& path) override;
  void close() override;
  bool is_open() const override { return fd_ >= 0; }
  int ioctl(unsigned long request, void* arg) override;
  int mmap(std::size_t length, std::uint32_t offset, void** addr) override;
  int munmap(void* addr, std::size_t length) override;
  int poll_readable(int timeout_ms, bool* ready) override;
  std::int64_t monotonic_now_ns() const override;

 private:
  int fd_ = -1;
};

}  // namespace rivermap::drivers::v4l2_camera
