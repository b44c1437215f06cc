// An in-memory V4L2 capture device for tests, behind the V4l2Device seam.
//
// It answers the ioctls a single-planar MMAP capture client uses:
// VIDIOC_QUERYCAP, VIDIOC_ENUM_FMT, VIDIOC_G_FMT/S_FMT/TRY_FMT (the size is
// snapped to the nearest of its sensor modes, as real drivers adjust it),
// VIDIOC_G_PARM/S_PARM (the rate is clamped to (0, max_fps]),
// VIDIOC_REQBUFS (MMAP only; the count is clamped to [min_buffers,
// max_buffers], 0 frees), VIDIOC_QUERYBUF, VIDIOC_QBUF/DQBUF,
// VIDIOC_STREAMON/STREAMOFF, with the kernel's error codes (EINVAL, EBUSY,
// ENOTTY for anything else, EAGAIN from an empty DQBUF since the node is
// non-blocking, ENODEV once unplugged). Buffers live in host memory;
// mmap() hands out pointers into them.
//
// Frames exist only when the test calls capture(): the next queued buffer is
// filled (with pattern_byte() unless a pattern is set), stamped on the fake
// monotonic clock (or the stamp given) and moved to the done queue with the
// next sequence number. A capture with no queued buffer is lost, as in a
// real driver: its sequence number is used, so the client sees a gap.
// capture() and the ioctls are thread-safe; poll_readable() sleeps on a
// condition variable, so a test thread may capture while a driver polls.
// The steady state (capture, DQBUF, QBUF) does not allocate.
#pragma once

#include <linux/videodev2.h>

#include <array>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <vector>

#include "drivers/v4l2_camera/v4l2_device.hpp"

namespace rivermap::drivers::v4l2_camera {

struct FakeFormat {
  std::uint32_t fourcc = V4L2_PIX_FMT_GREY;
  std::string description = "8-bit Greyscale";
  std::uint32_t bytes_per_pixel = 1;  // for bytesperline; compressed formats: 1, sizeimage = w*h
};

struct FakeSize {
  std::uint32_t width = 0;
  std::uint32_t height = 0;
};

struct FakeDeviceConfig {
  std::string path = "/dev/video0";  // the only node that exists; others give ENOENT
  int open_errno = 0;                // forced open(2) failure (EACCES, EBUSY, ...)
  std::string driver = "fakecam";
  std::string card = "Fake V4L2 camera";
  std::string bus_info = "platform:fake";
  std::uint32_t device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
  std::vector<FakeFormat> formats = {{V4L2_PIX_FMT_YUYV, "YUYV 4:2:2", 2}, {V4L2_PIX_FMT_GREY, "8-bit Greyscale", 1}};
  std::vector<FakeSize> sizes = {{640, 480}, {1280, 960}};  // sensor modes, nearest wins
  std::uint32_t row_padding_bytes = 0;  // bytesperline = width * bytes_per_pixel + this
  bool timeperframe = true;             // V4L2_CAP_TIMEPERFRAME: S_PARM honoured
  double max_fps = 30;
  std::uint32_t min_buffers = 2;
  std::uint32_t max_buffers = 32;
  std::int64_t start_monotonic_ns = 100 * 1'000'000'000LL;
};

// What one capture() stamps on the frame.
struct FakeCapture {
  std::int64_t timestamp_ns = -1;  // monotonic stamp; -1 = the fake clock now
  bool error = false;              // V4L2_BUF_FLAG_ERROR
  std::uint32_t skip = 0;          // sequence numbers lost before this frame (drops)
  std::uint32_t timestamp_flags = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC | V4L2_BUF_FLAG_TSTAMP_SRC_EOF;
  std::uint32_t bytesused = 0;     // 0 = sizeimage
};

class FakeV4l2Device final : public V4l2Device {
 public:
  // Fills one buffer: the bytes of row `row` (bytesperline long) of frame `sequence`.
  using Pattern = std::function<void(std::uint32_t sequence, std::uint32_t row, std::span<std::uint8_t> line)>;

  explicit FakeV4l2Device(FakeDeviceConfig config = {});
  ~FakeV4l2Device() override;
  FakeV4l2Device(const FakeV4l2Device&) = delete;
  FakeV4l2Device& operator=(const FakeV4l2Device&) = delete;

  int open(const std::string& path) override;
  void close() override;
  bool is_open() const override;
  int ioctl(unsigned long request, void* arg) override;
  int mmap(std::size_t length, std::uint32_t offset, void** addr) override;
  int munmap(void* addr, std::size_t length) override;
  int poll_readable(int timeout_ms, bool* ready) override;
  std::int64_t monotonic_now_ns() const override;

  // The default content: byte `col` of row `row` of frame `sequence`
  // (padding bytes past the image row are 0xA5).
  static std::uint8_t pattern_byte(std::uint32_t sequence, std::uint32_t row, std::uint32_t col) {
    return static_cast<std::uint8_t>(row * 7u + col * 3u + sequence * 11u);
  }
  static constexpr std::uint8_t kPaddingByte = 0xA5;
  void set_pattern(Pattern pattern);

  // One frame from the sensor (see the header comment). True when it reached
  // the done queue; false when not streaming, stopped, or no buffer was queued.
  bool capture(const FakeCapture& c = {});
  // A camera that stops streaming: capture() does nothing while false.
  void set_delivering(bool on);
  // STREAMOFF+STREAMON makes a stopped camera deliver again (a sensor that a
  // restart revives); off by default (the restart does not help).
  void set_restart_revives(bool on);
  // The node vanishes (USB unplug): every call fails with ENODEV until reopened.
  void unplug();
  // Brings an unplugged node back (open works again).
  void replug();
  void set_monotonic_ns(std::int64_t t);
  void advance_monotonic_ns(std::int64_t dt);

  // Observations for tests.
  std::uint32_t width() const;
  std::uint32_t height() const;
  std::uint32_t pixel_format() const;
  std::uint32_t bytes_per_line() const;
  std::uint32_t buffer_count() const;
  std::uint32_t next_sequence() const;
  int open_count() const;
  int streamon_count() const;
  int streamoff_count() const;
  int mapped_count() const;     // live mappings
  std::size_t queued_count() const;  // buffers the fake owns (queued or done)
  bool streaming() const;
  double fps() const;

 private:
  struct Buffer {
    std::unique_ptr<std::uint8_t[]> mem;
    std::uint32_t length = 0;
    bool queued = false;  // owned by the fake (incoming or done)
    bool mapped = false;
    v4l2_buffer done{};   // what DQBUF reports
  };
  static constexpr std::size_t kMaxBuffers = 32;
  static constexpr std::uint32_t kOffsetStep = 1u << 24;  // mmap cookie = index * step

  int ioctl_locked(unsigned long request, void* arg);
  int querycap(v4l2_capability& cap) const;
  int enum_fmt(v4l2_fmtdesc& d) const;
  int g_fmt(v4l2_format& f) const;
  int try_fmt(v4l2_format& f) const;
  int s_fmt(v4l2_format& f);
  int g_parm(v4l2_streamparm& p) const;
  int s_parm(v4l2_streamparm& p);
  int reqbufs(v4l2_requestbuffers& r);
  int querybuf(v4l2_buffer& b) const;
  int qbuf(const v4l2_buffer& b);
  int dqbuf(v4l2_buffer& b);
  int streamon(const int& type);
  int streamoff(const int& type);
  void fill_buffer_info(std::uint32_t index, v4l2_buffer& b) const;
  const FakeFormat* find_format(std::uint32_t fourcc) const;
  std::uint32_t size_image() const;

  FakeDeviceConfig config_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  Pattern pattern_;
  bool open_ = false;
  bool unplugged_ = false;
  bool delivering_ = true;
  bool restart_revives_ = false;
  bool streaming_ = false;
  std::uint32_t width_ = 0, height_ = 0, fourcc_ = 0, bytes_per_line_ = 0;
  v4l2_fract timeperframe_{1, 30};
  std::vector<Buffer> buffers_;  // sized at REQBUFS, never in the steady state
  // FIFO rings of buffer indices: queued by the client, done by the sensor.
  std::array<std::uint32_t, kMaxBuffers> incoming_{};
  std::size_t incoming_head_ = 0, incoming_size_ = 0;
  std::array<std::uint32_t, kMaxBuffers> done_{};
  std::size_t done_head_ = 0, done_size_ = 0;
  std::uint32_t sequence_ = 0;
  std::int64_t monotonic_ns_ = 0;
  int opens_ = 0, streamons_ = 0, streamoffs_ = 0;
};

}  // namespace rivermap::drivers::v4l2_camera
