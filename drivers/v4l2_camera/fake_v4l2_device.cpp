#include "drivers/v4l2_camera/fake_v4l2_device.hpp"

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>

namespace rivermap::drivers::v4l2_camera {
namespace {

template <std::size_t N>
void copy_text(__u8 (&dst)[N], const std::string& src) {
  const std::size_t n = std::min(src.size(), N - 1);
  std::memcpy(dst, src.data(), n);
  dst[n] = 0;
}

bool is_capture(std::uint32_t type) { return type == V4L2_BUF_TYPE_VIDEO_CAPTURE; }

}  // namespace

FakeV4l2Device::FakeV4l2Device(FakeDeviceConfig config) : config_(std::move(config)) {
  monotonic_ns_ = config_.start_monotonic_ns;
  if (!config_.formats.empty()) fourcc_ = config_.formats.front().fourcc;
  if (!config_.sizes.empty()) {
    width_ = config_.sizes.front().width;
    height_ = config_.sizes.front().height;
  }
  const FakeFormat* f = find_format(fourcc_);
  bytes_per_line_ = width_ * (f ? f->bytes_per_pixel : 1) + config_.row_padding_bytes;
  timeperframe_ = {1, static_cast<std::uint32_t>(std::max(1.0, std::floor(config_.max_fps)))};
}

FakeV4l2Device::~FakeV4l2Device() = default;

// ---- seam ---------------------------------------------------------------------------

int FakeV4l2Device::open(const std::string& path) {
  std::lock_guard lock(mu_);
  if (path != config_.path || unplugged_) return ENOENT;
  if (config_.open_errno != 0) return config_.open_errno;
  if (open_) return EBUSY;  // one client at a time, like most capture drivers
  open_ = true;
  ++opens_;
  return 0;
}

void FakeV4l2Device::close() {
  std::lock_guard lock(mu_);
  if (!open_) return;
  open_ = false;
  // Closing the last file handle stops streaming and frees unmapped buffers.
  streaming_ = false;
  incoming_size_ = done_size_ = 0;
  for (Buffer& b : buffers_) b.queued = false;
  const bool any_mapped = std::any_of(buffers_.begin(), buffers_.end(), [](const Buffer& b) { return b.mapped; });
  if (!any_mapped) buffers_.clear();
  cv_.notify_all();
}

bool FakeV4l2Device::is_open() const {
  std::lock_guard lock(mu_);
  return open_;
}

int FakeV4l2Device::ioctl(unsigned long request, void* arg) {
  std::lock_guard lock(mu_);
  if (!open_) return EBADF;
  if (unplugged_) return ENODEV;
  if (arg == nullptr) return EFAULT;
  return ioctl_locked(request, arg);
}

int FakeV4l2Device::mmap(std::size_t length, std::uint32_t offset, void** addr) {
  std::lock_guard lock(mu_);
  if (!open_) return EBADF;
  if (unplugged_) return ENODEV;
  const std::uint32_t index = offset / kOffsetStep;
  if (offset % kOffsetStep != 0 || index >= buffers_.size() || length == 0 || length > buffers_[index].length) {
    return EINVAL;
  }
  buffers_[index].mapped = true;
  *addr = buffers_[index].mem.get();
  return 0;
}

int FakeV4l2Device::munmap(void* addr, std::size_t length) {
  std::lock_guard lock(mu_);
  for (Buffer& b : buffers_) {
    if (b.mapped && b.mem.get() == addr) {
      if (length > b.length) return EINVAL;
      b.mapped = false;
      break;
    }
  }
  // Buffers freed by close() while mapped go away with their last mapping.
  if (!open_ && std::none_of(buffers_.begin(), buffers_.end(), [](const Buffer& b) { return b.mapped; })) {
    buffers_.clear();
  }
  return 0;
}

int FakeV4l2Device::poll_readable(int timeout_ms, bool* ready) {
  std::unique_lock lock(mu_);
  *ready = false;
  if (!open_) return EBADF;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(std::max(timeout_ms, 0));
  for (;;) {
    if (unplugged_) return ENODEV;
    if (done_size_ > 0) {
      *ready = true;
      return 0;
    }
    // Not streaming, or nothing queued: the kernel reports POLLERR.
    if (!streaming_ || incoming_size_ == 0) return EIO;
    if (timeout_ms <= 0 || cv_.wait_until(lock, deadline) == std::cv_status::timeout) {
      *ready = done_size_ > 0;
      return unplugged_ ? ENODEV : 0;
    }
  }
}

std::int64_t FakeV4l2Device::monotonic_now_ns() const {
  std::lock_guard lock(mu_);
  return monotonic_ns_;
}

// ---- test controls ------------------------------------------------------------------

void FakeV4l2Device::set_pattern(Pattern pattern) {
  std::lock_guard lock(mu_);
  pattern_ = std::move(pattern);
}

bool FakeV4l2Device::capture(const FakeCapture& c) {
  std::lock_guard lock(mu_);
  if (!open_ || unplugged_ || !streaming_ || !delivering_) return false;
  sequence_ += c.skip;
  const std::uint32_t seq = sequence_++;
  if (incoming_size_ == 0) return false;  // overrun: the frame is lost
  const std::uint32_t index = incoming_[incoming_head_];
  incoming_head_ = (incoming_head_ + 1) % kMaxBuffers;
  --incoming_size_;
  Buffer& b = buffers_[index];
  const std::uint32_t image_bytes = size_image();
  const FakeFormat* f = find_format(fourcc_);
  const std::uint32_t row_bytes = width_ * (f ? f->bytes_per_pixel : 1);
  for (std::uint32_t r = 0; r < height_ && (r + 1) * bytes_per_line_ <= b.length; ++r) {
    std::span<std::uint8_t> line(b.mem.get() + static_cast<std::size_t>(r) * bytes_per_line_, bytes_per_line_);
    if (pattern_) {
      pattern_(seq, r, line);
      continue;
    }
    for (std::uint32_t col = 0; col < bytes_per_line_; ++col) {
      line[col] = col < row_bytes ? pattern_byte(seq, r, col) : kPaddingByte;
    }
  }
  fill_buffer_info(index, b.done);
  b.done.bytesused = c.bytesused != 0 ? c.bytesused : image_bytes;
  b.done.flags = (b.done.flags & ~(V4L2_BUF_FLAG_QUEUED | V4L2_BUF_FLAG_TIMESTAMP_MASK | V4L2_BUF_FLAG_TSTAMP_SRC_MASK)) |
                 V4L2_BUF_FLAG_DONE | c.timestamp_flags | (c.error ? V4L2_BUF_FLAG_ERROR : 0u);
  const std::int64_t ts = c.timestamp_ns >= 0 ? c.timestamp_ns : monotonic_ns_;
  b.done.timestamp.tv_sec = static_cast<decltype(b.done.timestamp.tv_sec)>(ts / 1'000'000'000);
  b.done.timestamp.tv_usec = static_cast<decltype(b.done.timestamp.tv_usec)>((ts % 1'000'000'000) / 1000);
  b.done.sequence = seq;
  b.done.field = V4L2_FIELD_NONE;
  done_[(done_head_ + done_size_) % kMaxBuffers] = index;
  ++done_size_;
  cv_.notify_all();
  return true;
}

void FakeV4l2Device::set_delivering(bool on) {
  std::lock_guard lock(mu_);
  delivering_ = on;
}

void FakeV4l2Device::set_restart_revives(bool on) {
  std::lock_guard lock(mu_);
  restart_revives_ = on;
}

void FakeV4l2Device::unplug() {
  std::lock_guard lock(mu_);
  unplugged_ = true;
  streaming_ = false;
  cv_.notify_all();
}

void FakeV4l2Device::replug() {
  std::lock_guard lock(mu_);
  unplugged_ = false;
}

void FakeV4l2Device::set_monotonic_ns(std::int64_t t) {
  std::lock_guard lock(mu_);
  monotonic_ns_ = t;
}

void FakeV4l2Device::advance_monotonic_ns(std::int64_t dt) {
  std::lock_guard lock(mu_);
  monotonic_ns_ += dt;
}

std::uint32_t FakeV4l2Device::width() const { std::lock_guard lock(mu_); return width_; }
std::uint32_t FakeV4l2Device::height() const { std::lock_guard lock(mu_); return height_; }
std::uint32_t FakeV4l2Device::pixel_format() const { std::lock_guard lock(mu_); return fourcc_; }
std::uint32_t FakeV4l2Device::bytes_per_line() const { std::lock_guard lock(mu_); return bytes_per_line_; }
std::uint32_t FakeV4l2Device::buffer_count() const {
  std::lock_guard lock(mu_);
  return static_cast<std::uint32_t>(buffers_.size());
}
std::uint32_t FakeV4l2Device::next_sequence() const { std::lock_guard lock(mu_); return sequence_; }
int FakeV4l2Device::open_count() const { std::lock_guard lock(mu_); return opens_; }
int FakeV4l2Device::streamon_count() const { std::lock_guard lock(mu_); return streamons_; }
int FakeV4l2Device::streamoff_count() const { std::lock_guard lock(mu_); return streamoffs_; }
int FakeV4l2Device::mapped_count() const {
  std::lock_guard lock(mu_);
  return static_cast<int>(std::count_if(buffers_.begin(), buffers_.end(), [](const Buffer& b) { return b.mapped; }));
}
std::size_t FakeV4l2Device::queued_count() const { std::lock_guard lock(mu_); return incoming_size_ + done_size_; }
bool FakeV4l2Device::streaming() const { std::lock_guard lock(mu_); return streaming_; }
double FakeV4l2Device::fps() const {
  std::lock_guard lock(mu_);
  return timeperframe_.numerator == 0 ? 0.0 : static_cast<double>(timeperframe_.denominator) / timeperframe_.numerator;
}

// ---- ioctls -------------------------------------------------------------------------

int FakeV4l2Device::ioctl_locked(unsigned long request, void* arg) {
  switch (request) {
    case VIDIOC_QUERYCAP: return querycap(*static_cast<v4l2_capability*>(arg));
    case VIDIOC_ENUM_FMT: return enum_fmt(*static_cast<v4l2_fmtdesc*>(arg));
    case VIDIOC_G_FMT: return g_fmt(*static_cast<v4l2_format*>(arg));
    case VIDIOC_TRY_FMT: return try_fmt(*static_cast<v4l2_format*>(arg));
    case VIDIOC_S_FMT: return s_fmt(*static_cast<v4l2_format*>(arg));
    case VIDIOC_G_PARM: return g_parm(*static_cast<v4l2_streamparm*>(arg));
    case VIDIOC_S_PARM: return s_parm(*static_cast<v4l2_streamparm*>(arg));
    case VIDIOC_REQBUFS: return reqbufs(*static_cast<v4l2_requestbuffers*>(arg));
    case VIDIOC_QUERYBUF: return querybuf(*static_cast<v4l2_buffer*>(arg));
    case VIDIOC_QBUF: return qbuf(*static_cast<const v4l2_buffer*>(arg));
    case VIDIOC_DQBUF: return dqbuf(*static_cast<v4l2_buffer*>(arg));
    case VIDIOC_STREAMON: return streamon(*static_cast<const int*>(arg));
    case VIDIOC_STREAMOFF: return streamoff(*static_cast<const int*>(arg));
    default: return ENOTTY;
  }
}

int FakeV4l2Device::querycap(v4l2_capability& cap) const {
  cap = v4l2_capability{};
  copy_text(cap.driver, config_.driver);
  copy_text(cap.card, config_.card);
  copy_text(cap.bus_info, config_.bus_info);
  cap.version = (6u << 16) | (1u << 8);  // "6.1.0"
  cap.device_caps = config_.device_caps;
  cap.capabilities = config_.device_caps | V4L2_CAP_DEVICE_CAPS;
  return 0;
}

int FakeV4l2Device::enum_fmt(v4l2_fmtdesc& d) const {
  if (!is_capture(d.type)) return EINVAL;
  if (!(config_.device_caps & V4L2_CAP_VIDEO_CAPTURE)) return EINVAL;
  if (d.index >= config_.formats.size()) return EINVAL;
  const FakeFormat& f = config_.formats[d.index];
  const std::uint32_t index = d.index;
  const std::uint32_t type = d.type;
  d = v4l2_fmtdesc{};
  d.index = index;
  d.type = type;
  d.pixelformat = f.fourcc;
  copy_text(d.description, f.description);
  return 0;
}

const FakeFormat* FakeV4l2Device::find_format(std::uint32_t fourcc) const {
  for (const FakeFormat& f : config_.formats) {
    if (f.fourcc == fourcc) return &f;
  }
  return nullptr;
}

std::uint32_t FakeV4l2Device::size_image() const { return bytes_per_line_ * height_; }

int FakeV4l2Device::g_fmt(v4l2_format& f) const {
  if (!is_capture(f.type)) return EINVAL;
  f.fmt.pix = v4l2_pix_format{};
  f.fmt.pix.width = width_;
  f.fmt.pix.height = height_;
  f.fmt.pix.pixelformat = fourcc_;
  f.fmt.pix.field = V4L2_FIELD_NONE;
  f.fmt.pix.bytesperline = bytes_per_line_;
  f.fmt.pix.sizeimage = size_image();
  f.fmt.pix.colorspace = V4L2_COLORSPACE_SRGB;
  return 0;
}

int FakeV4l2Device::try_fmt(v4l2_format& f) const {
  if (!is_capture(f.type) || config_.formats.empty()) return EINVAL;
  v4l2_pix_format& p = f.fmt.pix;
  // Unknown formats are replaced by the first one (what the spec asks of drivers).
  const FakeFormat* fmt = find_format(p.pixelformat);
  if (fmt == nullptr) fmt = &config_.formats.front();
  std::uint32_t w = width_, h = height_;
  std::int64_t best = -1;
  for (const FakeSize& s : config_.sizes) {
    const std::int64_t d = std::llabs(static_cast<std::int64_t>(s.width) - p.width) +
                           std::llabs(static_cast<std::int64_t>(s.height) - p.height);
    if (best < 0 || d < best) {
      best = d;
      w = s.width;
      h = s.height;
    }
  }
  p = v4l2_pix_format{};
  p.width = w;
  p.height = h;
  p.pixelformat = fmt->fourcc;
  p.field = V4L2_FIELD_NONE;
  p.bytesperline = w * fmt->bytes_per_pixel + config_.row_padding_bytes;
  p.sizeimage = p.bytesperline * h;
  p.colorspace = V4L2_COLORSPACE_SRGB;
  return 0;
}

int FakeV4l2Device::s_fmt(v4l2_format& f) {
  if (!buffers_.empty() || streaming_) return EBUSY;
  if (const int e = try_fmt(f); e != 0) return e;
  width_ = f.fmt.pix.width;
  height_ = f.fmt.pix.height;
  fourcc_ = f.fmt.pix.pixelformat;
  bytes_per_line_ = f.fmt.pix.bytesperline;
  return 0;
}

int FakeV4l2Device::g_parm(v4l2_streamparm& p) const {
  if (!is_capture(p.type)) return EINVAL;
  p.parm.capture = v4l2_captureparm{};
  p.parm.capture.capability = config_.timeperframe ? V4L2_CAP_TIMEPERFRAME : 0;
  p.parm.capture.timeperframe = timeperframe_;
  p.parm.capture.readbuffers = 0;
  return 0;
}

int FakeV4l2Device::s_parm(v4l2_streamparm& p) {
  if (!is_capture(p.type)) return EINVAL;
  if (config_.timeperframe) {
    const v4l2_fract want = p.parm.capture.timeperframe;
    if (want.numerator != 0 && want.denominator != 0) {
      const double fps = std::min(static_cast<double>(want.denominator) / want.numerator, config_.max_fps);
      // The sensor runs at whole frame rates: 1 / round(fps).
      timeperframe_ = {1, static_cast<std::uint32_t>(std::max(1.0, std::round(fps)))};
    }
  }
  return g_parm(p);
}

void FakeV4l2Device::fill_buffer_info(std::uint32_t index, v4l2_buffer& b) const {
  const Buffer& buf = buffers_[index];
  b = v4l2_buffer{};
  b.index = index;
  b.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  b.memory = V4L2_MEMORY_MMAP;
  b.m.offset = index * kOffsetStep;
  b.length = buf.length;
  b.field = V4L2_FIELD_NONE;
  b.flags = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC | (buf.mapped ? V4L2_BUF_FLAG_MAPPED : 0u) |
            (buf.queued ? V4L2_BUF_FLAG_QUEUED : 0u);
}

int FakeV4l2Device::reqbufs(v4l2_requestbuffers& r) {
  if (!is_capture(r.type) || r.memory != V4L2_MEMORY_MMAP) return EINVAL;
  if (streaming_) return EBUSY;
  if (std::any_of(buffers_.begin(), buffers_.end(), [](const Buffer& b) { return b.mapped; })) return EBUSY;
  buffers_.clear();
  incoming_size_ = done_size_ = 0;
  incoming_head_ = done_head_ = 0;
  if (r.count == 0) return 0;
  const std::uint32_t n = std::clamp<std::uint32_t>(r.count, config_.min_buffers,
                                                    std::min<std::uint32_t>(config_.max_buffers, kMaxBuffers));
  buffers_.resize(n);
  for (Buffer& b : buffers_) {
    b.length = size_image();
    b.mem = std::make_unique<std::uint8_t[]>(b.length);
  }
  r.count = n;
  r.capabilities = V4L2_BUF_CAP_SUPPORTS_MMAP;
  return 0;
}

int FakeV4l2Device::querybuf(v4l2_buffer& b) const {
  if (!is_capture(b.type) || b.memory != V4L2_MEMORY_MMAP || b.index >= buffers_.size()) return EINVAL;
  fill_buffer_info(b.index, b);
  return 0;
}

int FakeV4l2Device::qbuf(const v4l2_buffer& b) {
  if (!is_capture(b.type) || b.memory != V4L2_MEMORY_MMAP || b.index >= buffers_.size()) return EINVAL;
  Buffer& buf = buffers_[b.index];
  if (buf.queued) return EINVAL;
  buf.queued = true;
  incoming_[(incoming_head_ + incoming_size_) % kMaxBuffers] = b.index;
  ++incoming_size_;
  return 0;
}

int FakeV4l2Device::dqbuf(v4l2_buffer& b) {
  if (!is_capture(b.type) || b.memory != V4L2_MEMORY_MMAP) return EINVAL;
  if (!streaming_) return EINVAL;
  if (done_size_ == 0) return EAGAIN;
  const std::uint32_t index = done_[done_head_];
  done_head_ = (done_head_ + 1) % kMaxBuffers;
  --done_size_;
  Buffer& buf = buffers_[index];
  buf.queued = false;
  b = buf.done;
  b.flags &= ~(V4L2_BUF_FLAG_QUEUED | V4L2_BUF_FLAG_DONE);
  if (buf.mapped) b.flags |= V4L2_BUF_FLAG_MAPPED;
  return 0;
}

int FakeV4l2Device::streamon(const int& type) {
  if (!is_capture(static_cast<std::uint32_t>(type))) return EINVAL;
  if (!(config_.device_caps & V4L2_CAP_STREAMING) || buffers_.empty()) return EINVAL;
  if (streaming_) return 0;
  streaming_ = true;
  sequence_ = 0;  // the kernel restarts the sequence at every STREAMON
  ++streamons_;
  if (restart_revives_ && streamoffs_ > 0) delivering_ = true;
  return 0;
}

int FakeV4l2Device::streamoff(const int& type) {
  if (!is_capture(static_cast<std::uint32_t>(type))) return EINVAL;
  // STREAMOFF returns every buffer to the client, queued or done.
  streaming_ = false;
  incoming_size_ = done_size_ = 0;
  incoming_head_ = done_head_ = 0;
  for (Buffer& b : buffers_) b.queued = false;
  ++streamoffs_;
  cv_.notify_all();
  return 0;
}

}  // namespace rivermap::drivers::v4l2_camera
