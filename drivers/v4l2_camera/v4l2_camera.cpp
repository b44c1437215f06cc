#include "drivers/v4l2_camera/v4l2_camera.hpp"

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <limits>

namespace rivermap::drivers::v4l2_camera {
namespace {

constexpr std::array<PixelFormatInfo, kPixelFormatCount> kFormats{{
    {PixelFormat::kSrggb8, "SRGGB8", V4L2_PIX_FMT_SRGGB8, 1, msg::PIXEL_ENCODING_BAYER_RGGB8, 1, 0},
    {PixelFormat::kSbggr8, "SBGGR8", V4L2_PIX_FMT_SBGGR8, 1, msg::PIXEL_ENCODING_BAYER_RGGB8, 1, 1},
    {PixelFormat::kGrey, "GREY", V4L2_PIX_FMT_GREY, 1, msg::PIXEL_ENCODING_MONO8, 1, 0},
    {PixelFormat::kYuyv, "YUYV", V4L2_PIX_FMT_YUYV, 2, msg::PIXEL_ENCODING_MONO8, 1, 0},
    {PixelFormat::kRgb24, "RGB24", V4L2_PIX_FMT_RGB24, 3, msg::PIXEL_ENCODING_RGB8, 3, 0},
    {PixelFormat::kBgr24, "BGR24", V4L2_PIX_FMT_BGR24, 3, msg::PIXEL_ENCODING_BGR8, 3, 0},
    {PixelFormat::kY16, "Y16", V4L2_PIX_FMT_Y16, 2, msg::PIXEL_ENCODING_MONO16, 2, 0},
}};

constexpr std::int64_t kNsPerSecSigned = 1'000'000'000;
constexpr int kPollSliceMs = 100;  // longest single wait of run(), so stop requests are seen
constexpr int kOffsetSamples = 5;

constexpr std::uint32_t kCapture = V4L2_BUF_TYPE_VIDEO_CAPTURE;

const config::ParamSpec& param(std::string_view key) {
  for (const config::ParamSpec& p : kCameraParams) {
    if (p.key == key) return p;
  }
  return kCameraParams.front();  // not reached: keys are literals of this file
}

std::string number_text(double v) {
  std::array<char, 32> buf{};
  std::snprintf(buf.data(), buf.size(), "%g", v);
  return std::string(buf.data());
}

// Bounded copy of a fixed V4L2 text field (not necessarily NUL-terminated).
template <std::size_t N, std::size_t M>
void copy_field(std::array<char, N>& dst, const __u8 (&src)[M]) {
  std::size_t n = 0;
  while (n < M && n + 1 < N && src[n] != 0) {
    dst[n] = static_cast<char>(src[n]);
    ++n;
  }
  dst[n] = '\0';
}

template <std::size_t M>
std::string field_text(const __u8 (&src)[M]) {
  std::size_t n = 0;
  while (n < M && src[n] != 0) ++n;
  return std::string(reinterpret_cast<const char*>(src), n);
}

Status open_error(const std::string& path, int e) {
  const std::string why = std::strerror(e);
  switch (e) {
    case ENOENT:
    case ENODEV:
    case ENXIO:
      return Status(ErrorCode::kNotFound, "no such device " + path + " (" + why + ")");
    case EACCES:
    case EPERM:
      return Status(ErrorCode::kUnavailable, "permission denied: " + path + " (is the user in group 'video'?)");
    case EBUSY:
      return Status(ErrorCode::kUnavailable, path + ": device busy (in use by another program)");
    default:
      return Status(ErrorCode::kIo, path + ": open: " + why);
  }
}

}  // namespace

// ---- formats --------------------------------------------------------------------------

const PixelFormatInfo& pixel_format_info(PixelFormat format) { return kFormats[static_cast<std::size_t>(format)]; }

const PixelFormatInfo* find_pixel_format(std::string_view name) {
  for (const PixelFormatInfo& f : kFormats) {
    if (f.name == name) return &f;
  }
  return nullptr;
}

const PixelFormatInfo* find_pixel_format_fourcc(std::uint32_t fourcc) {
  for (const PixelFormatInfo& f : kFormats) {
    if (f.fourcc == fourcc) return &f;
  }
  return nullptr;
}

std::array<char, 5> fourcc_text(std::uint32_t fourcc) {
  std::array<char, 5> s{};
  for (int i = 0; i < 4; ++i) {
    const unsigned c = (fourcc >> (8 * i)) & 0xFFu;
    s[static_cast<std::size_t>(i)] = (c >= 0x20 && c < 0x7F) ? static_cast<char>(c) : '?';
  }
  return s;
}

std::string_view encoding_name(msg::PixelEncoding encoding) {
  switch (encoding) {
    case msg::PIXEL_ENCODING_MONO8: return "mono8";
    case msg::PIXEL_ENCODING_MONO16: return "mono16";
    case msg::PIXEL_ENCODING_RGB8: return "rgb8";
    case msg::PIXEL_ENCODING_BGR8: return "bgr8";
    case msg::PIXEL_ENCODING_BAYER_RGGB8: return "bayer_rggb8";
    case msg::PIXEL_ENCODING_UNKNOWN: break;
  }
  return "unknown";
}

// ---- URI ------------------------------------------------------------------------------

Result<CameraConfig> parse_uri(std::string_view uri, const CameraConfig& base) {
  constexpr std::string_view kScheme = "v4l2://";
  const auto bad = [&](const std::string& what) {
    return Status(ErrorCode::kInvalidArgument, "v4l2 URI '" + std::string(uri) + "': " + what);
  };
  if (uri.substr(0, kScheme.size()) != kScheme) return bad("expected the scheme v4l2:// (v4l2:///dev/video0)");
  const std::string_view rest = uri.substr(kScheme.size());
  const std::size_t q = rest.find('?');
  const std::string_view path = rest.substr(0, q);
  if (path.size() < 2 || path.front() != '/' || path.back() == '/') {
    return bad("expected a device path after v4l2:// (v4l2:///dev/video0)");
  }
  CameraConfig c = base;
  c.device = std::string(path);
  if (q == std::string_view::npos) return c;
  std::string_view query = rest.substr(q + 1);
  unsigned seen = 0;
  while (true) {
    const std::size_t amp = query.find('&');
    const std::string_view item = query.substr(0, amp);
    const std::size_t eq = item.find('=');
    const std::string_view key = item.substr(0, eq);
    if (key.empty()) return bad("empty parameter (expected key=value)");
    if (eq == std::string_view::npos) return bad("key '" + std::string(key) + "' has no value");
    const std::string_view value = item.substr(eq + 1);
    unsigned bit = 0;
    if (key == "width") bit = 1;
    else if (key == "height") bit = 2;
    else if (key == "fps") bit = 4;
    else if (key == "buffers") bit = 8;
    else return bad("unknown key '" + std::string(key) + "' (keys: width, height, fps, buffers)");
    if (seen & bit) return bad("key '" + std::string(key) + "' given twice");
    seen |= bit;
    const config::ParamSpec& spec = param(key);
    double v = 0;
    if (key == "fps") {
      const auto r = std::from_chars(value.data(), value.data() + value.size(), v);
      if (value.empty() || r.ec != std::errc() || r.ptr != value.data() + value.size() || !std::isfinite(v)) {
        return bad("key 'fps': '" + std::string(value) + "' is not a number");
      }
    } else {
      std::int64_t i = 0;
      const auto r = std::from_chars(value.data(), value.data() + value.size(), i);
      if (value.empty() || r.ec != std::errc() || r.ptr != value.data() + value.size()) {
        return bad("key '" + std::string(key) + "': '" + std::string(value) + "' is not an integer");
      }
      v = static_cast<double>(i);
    }
    if (v < spec.min || v > spec.max) {
      return bad("key '" + std::string(key) + "' = " + std::string(value) + " is outside [" + number_text(spec.min) +
                 ", " + number_text(spec.max) + "]" + (spec.unit == "1" ? "" : " " + std::string(spec.unit)));
    }
    if (bit == 1) c.width_px = static_cast<std::uint32_t>(v);
    if (bit == 2) c.height_px = static_cast<std::uint32_t>(v);
    if (bit == 4) c.fps = v;
    if (bit == 8) c.buffers = static_cast<std::uint32_t>(v);
    if (amp == std::string_view::npos) break;
    query = query.substr(amp + 1);
  }
  return c;
}

// ---- time -----------------------------------------------------------------------------

std::int64_t timeval_ns(const timeval& tv) {
  return static_cast<std::int64_t>(tv.tv_sec) * kNsPerSecSigned + static_cast<std::int64_t>(tv.tv_usec) * 1000;
}

TimeNs monotonic_to_mission(std::int64_t monotonic_ns, std::int64_t offset_ns, std::int64_t shift_ns) {
  const std::int64_t t = monotonic_ns + offset_ns + shift_ns;
  return t > 0 ? static_cast<TimeNs>(t) : 0;
}

std::int64_t mid_exposure_shift_ns(std::uint32_t buffer_flags, std::int64_t exposure_ns) {
  if (exposure_ns <= 0) return 0;
  const bool start_of_exposure = (buffer_flags & V4L2_BUF_FLAG_TSTAMP_SRC_MASK) == V4L2_BUF_FLAG_TSTAMP_SRC_SOE;
  return start_of_exposure ? exposure_ns / 2 : -(exposure_ns / 2);
}

std::int64_t measure_clock_offset(const V4l2Device& device, const Clock& clock) {
  std::int64_t best_span = std::numeric_limits<std::int64_t>::max();
  std::int64_t offset = 0;
  for (int i = 0; i < kOffsetSamples; ++i) {
    const std::int64_t m0 = device.monotonic_now_ns();
    const TimeNs c = clock.now_ns();
    const std::int64_t m1 = device.monotonic_now_ns();
    const std::int64_t span = m1 - m0;
    if (span < best_span) {
      best_span = span;
      offset = static_cast<std::int64_t>(c) - (m0 + span / 2);
    }
  }
  return offset;
}

// ---- pixels ---------------------------------------------------------------------------

void image_size(const PixelFormatInfo& info, std::uint32_t width_px, std::uint32_t height_px,
                std::uint32_t* out_width_px, std::uint32_t* out_height_px) {
  const std::uint32_t crop = 2 * info.crop_px;
  if (width_px <= crop || height_px <= crop) {
    *out_width_px = *out_height_px = 0;
    return;
  }
  *out_width_px = width_px - crop;
  *out_height_px = height_px - crop;
}

void convert_frame(const PixelFormatInfo& info, const std::uint8_t* src, std::size_t bytes_per_line,
                   std::uint32_t width_px, std::uint32_t height_px, std::uint8_t* dst) {
  std::uint32_t w = 0, h = 0;
  image_size(info, width_px, height_px, &w, &h);
  const std::size_t out_row = static_cast<std::size_t>(w) * info.image_bytes_per_px;
  const std::size_t first = static_cast<std::size_t>(info.crop_px) * info.device_bytes_per_px;
  for (std::uint32_t r = 0; r < h; ++r) {
    const std::uint8_t* s = src + static_cast<std::size_t>(r + info.crop_px) * bytes_per_line + first;
    std::uint8_t* d = dst + static_cast<std::size_t>(r) * out_row;
    if (info.format == PixelFormat::kYuyv) {
      for (std::uint32_t x = 0; x < w; ++x) d[x] = s[2 * static_cast<std::size_t>(x)];  // Y0 U Y1 V
    } else {
      std::memcpy(d, s, out_row);
    }
  }
}

std::string describe(const NegotiatedFormat& f) {
  std::array<char, 256> buf{};
  const std::string_view name = pixel_format_info(f.format).name;
  const std::string_view enc = encoding_name(f.encoding);
  std::array<char, 48> asked{};
  if (f.size_adjusted) {
    std::snprintf(asked.data(), asked.size(), " (asked %ux%u)", f.requested_width_px, f.requested_height_px);
  }
  std::snprintf(buf.data(), buf.size(), "%.*s %ux%u%s, %s%g Hz, %u buffers -> %.*s %ux%u stride %u",
                static_cast<int>(name.size()), name.data(), f.width_px, f.height_px, asked.data(),
                f.fps_settable ? "" : "rate fixed, ", f.fps, f.buffers, static_cast<int>(enc.size()), enc.data(),
                f.image_width_px, f.image_height_px, f.image_stride_bytes);
  return std::string(buf.data());
}

// ---- V4l2Camera -----------------------------------------------------------------------

V4l2Camera::V4l2Camera(CameraConfig config, V4l2Device& device, const Clock& clock, FrameCallback on_frame)
    : config_(std::move(config)), device_(device), clock_(clock), on_frame_(std::move(on_frame)) {
  config_.buffers = std::clamp<std::uint32_t>(config_.buffers, 2, kMaxBuffers);
  config_.stall_timeout_ms = std::max(config_.stall_timeout_ms, 1);
}

V4l2Camera::~V4l2Camera() { stop(); }

Result<CameraConfig> V4l2Camera::config_from(const config::Config& cfg) {
  auto section = cfg.section("v4l2_camera", kCameraParams);
  if (!section) return section.status();
  CameraConfig c;
  c.device = section->get_string("device");
  if (c.device.empty()) return Status(ErrorCode::kConfig, "key 'v4l2_camera.device' is empty (expected e.g. /dev/video0)");
  c.width_px = static_cast<std::uint32_t>(section->get_int("width"));
  c.height_px = static_cast<std::uint32_t>(section->get_int("height"));
  c.fps = section->get_double("fps");
  c.buffers = static_cast<std::uint32_t>(section->get_int("buffers"));
  c.preference.clear();
  for (const std::string& name : section->get_strings("pixel_format")) {
    const PixelFormatInfo* f = find_pixel_format(name);
    if (f == nullptr) return Status(ErrorCode::kConfig, "key 'v4l2_camera.pixel_format': unknown format " + name);
    if (std::find(c.preference.begin(), c.preference.end(), f->format) != c.preference.end()) {
      return Status(ErrorCode::kConfig, "key 'v4l2_camera.pixel_format' lists " + name + " twice");
    }
    c.preference.push_back(f->format);
  }
  switch (section->get_enum_index("frame_id")) {
    case 1: c.camera_frame = msg::FRAME_CAMERA_RIGHT; break;
    default: c.camera_frame = msg::FRAME_CAMERA_LEFT; break;  // left, mono
  }
  c.stall_timeout_ms = static_cast<int>(section->get_int("stall_timeout_ms"));
  c.restart_after_timeouts = static_cast<int>(section->get_int("restart_after_timeouts"));
  c.exposure_ns = section->get_int("exposure_ns");
  return c;
}

void V4l2Camera::set_error(const char* fmt, ...) {
  std::lock_guard lock(health_mu_);
  va_list args;
  va_start(args, fmt);
  std::vsnprintf(health_.last_error.data(), health_.last_error.size(), fmt, args);
  va_end(args);
}

CameraHealth V4l2Camera::health() const {
  std::lock_guard lock(health_mu_);
  return health_;
}

Status V4l2Camera::open() {
  if (device_.is_open()) return Status::ok();
  const std::string& path = config_.device;
  if (const int e = device_.open(path); e != 0) return open_error(path, e);
  v4l2_capability cap{};
  if (const int e = device_.ioctl(VIDIOC_QUERYCAP, &cap); e != 0) {
    device_.close();
    if (e == ENOTTY || e == EINVAL) {
      return Status(ErrorCode::kUnsupported, path + " is not a V4L2 device (VIDIOC_QUERYCAP: " + std::strerror(e) + ")");
    }
    return Status(ErrorCode::kIo, path + ": VIDIOC_QUERYCAP: " + std::strerror(e));
  }
  format_ = NegotiatedFormat{};
  copy_field(format_.driver, cap.driver);
  copy_field(format_.card, cap.card);
  copy_field(format_.bus_info, cap.bus_info);
  const std::uint32_t caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
  const std::string who = path + " (" + format_.card.data() + ", driver " + format_.driver.data() + ")";
  if (!(caps & V4L2_CAP_VIDEO_CAPTURE)) {
    device_.close();
    if (caps & V4L2_CAP_VIDEO_CAPTURE_MPLANE) {
      return Status(ErrorCode::kUnsupported,
                    who + " is a multi-planar capture device; only the single-planar capture API is supported");
    }
    std::array<char, 16> hex{};
    std::snprintf(hex.data(), hex.size(), "0x%08x", caps);
    return Status(ErrorCode::kUnsupported, who + " is not a video capture device (capabilities " + hex.data() + ")");
  }
  if (!(caps & V4L2_CAP_STREAMING)) {
    device_.close();
    return Status(ErrorCode::kUnsupported, who + " does not support streaming I/O (no V4L2_CAP_STREAMING)");
  }
  Status st = negotiate_format(cap);
  if (st) st = set_rate();
  if (!st) device_.close();
  return st;
}

Status V4l2Camera::negotiate_format(const v4l2_capability& cap) {
  const std::string& path = config_.device;
  const std::string who = path + " (" + field_text(cap.card) + ")";
  constexpr std::uint32_t kMaxOffered = 64;
  std::array<std::uint32_t, kMaxOffered> offered{};
  std::uint32_t n_offered = 0;
  std::string offered_text;
  for (std::uint32_t i = 0; i < kMaxOffered; ++i) {
    v4l2_fmtdesc d{};
    d.index = i;
    d.type = kCapture;
    const int e = device_.ioctl(VIDIOC_ENUM_FMT, &d);
    if (e == EINVAL) break;  // end of the list
    if (e != 0) return Status(ErrorCode::kIo, path + ": VIDIOC_ENUM_FMT: " + std::strerror(e));
    offered[n_offered++] = d.pixelformat;
    if (!offered_text.empty()) offered_text += ", ";
    offered_text += fourcc_text(d.pixelformat).data();
    offered_text += " '" + field_text(d.description) + "'";
  }
  std::string wanted_text;
  std::string refused_text;
  for (const PixelFormat pref : config_.preference) {
    const PixelFormatInfo& info = pixel_format_info(pref);
    if (!wanted_text.empty()) wanted_text += ", ";
    wanted_text += info.name;
    if (std::find(offered.begin(), offered.begin() + n_offered, info.fourcc) == offered.begin() + n_offered) continue;
    v4l2_format f{};
    f.type = kCapture;
    f.fmt.pix.width = config_.width_px;
    f.fmt.pix.height = config_.height_px;
    f.fmt.pix.pixelformat = info.fourcc;
    f.fmt.pix.field = V4L2_FIELD_NONE;
    if (const int e = device_.ioctl(VIDIOC_S_FMT, &f); e != 0) {
      if (e == EBUSY) return Status(ErrorCode::kUnavailable, who + ": format busy (another program is streaming)");
      return Status(ErrorCode::kIo, who + ": VIDIOC_S_FMT " + std::string(info.name) + ": " + std::strerror(e));
    }
    const v4l2_pix_format& p = f.fmt.pix;
    if (p.pixelformat != info.fourcc) {  // listed, but the device would not take it
      if (!refused_text.empty()) refused_text += ", ";
      refused_text += info.name;
      continue;
    }
    const std::uint32_t row_bytes = p.width * info.device_bytes_per_px;
    const std::uint32_t bpl = p.bytesperline == 0 ? row_bytes : p.bytesperline;
    std::uint32_t iw = 0, ih = 0;
    image_size(info, p.width, p.height, &iw, &ih);
    if (iw == 0 || ih == 0 || bpl < row_bytes) {
      return Status(ErrorCode::kUnsupported, who + ": the device set an unusable " + std::string(info.name) + " frame " +
                                                 std::to_string(p.width) + "x" + std::to_string(p.height) +
                                                 " with " + std::to_string(bpl) + " bytes per line");
    }
    const std::uint64_t image_bytes = static_cast<std::uint64_t>(iw) * ih * info.image_bytes_per_px;
    if (iw > std::numeric_limits<std::uint16_t>::max() || ih > std::numeric_limits<std::uint16_t>::max() ||
        image_bytes > msg::IMAGE_MAX_BYTES) {
      return Status(ErrorCode::kCapacity, who + ": " + std::string(info.name) + " " + std::to_string(p.width) + "x" +
                                              std::to_string(p.height) + " makes an image of " +
                                              std::to_string(image_bytes) + " bytes, more than msg::IMAGE_MAX_BYTES = " +
                                              std::to_string(msg::IMAGE_MAX_BYTES));
    }
    const std::size_t min_bytes = static_cast<std::size_t>(bpl) * (p.height - 1) + row_bytes;
    const std::size_t size_image = p.sizeimage == 0 ? static_cast<std::size_t>(bpl) * p.height : p.sizeimage;
    if (size_image < min_bytes) {
      return Status(ErrorCode::kUnsupported, who + ": sizeimage " + std::to_string(size_image) + " is smaller than a " +
                                                 std::to_string(p.width) + "x" + std::to_string(p.height) + " frame");
    }
    info_ = &info;
    min_frame_bytes_ = min_bytes;
    format_.format = info.format;
    format_.fourcc = info.fourcc;
    format_.width_px = p.width;
    format_.height_px = p.height;
    format_.bytes_per_line = bpl;
    format_.size_image = static_cast<std::uint32_t>(size_image);
    format_.requested_width_px = config_.width_px;
    format_.requested_height_px = config_.height_px;
    format_.size_adjusted = p.width != config_.width_px || p.height != config_.height_px;
    format_.image_width_px = iw;
    format_.image_height_px = ih;
    format_.image_stride_bytes = iw * info.image_bytes_per_px;
    format_.encoding = info.encoding;
    return Status::ok();
  }
  if (n_offered == 0) return Status(ErrorCode::kUnsupported, who + " offers no capture pixel formats");
  return Status(ErrorCode::kUnsupported, who + ": none of the preferred pixel formats (" + wanted_text + ") is " +
                                             (refused_text.empty() ? "offered" : "usable; refused by S_FMT: " + refused_text) +
                                             "; the device offers " + offered_text);
}

Status V4l2Camera::set_rate() {
  v4l2_streamparm p{};
  p.type = kCapture;
  if (const int e = device_.ioctl(VIDIOC_G_PARM, &p); e != 0) {
    if (e == ENOTTY || e == EINVAL) return Status::ok();  // no rate control: fps unknown
    return Status(ErrorCode::kIo, config_.device + ": VIDIOC_G_PARM: " + std::strerror(e));
  }
  format_.fps_settable = (p.parm.capture.capability & V4L2_CAP_TIMEPERFRAME) != 0;
  if (config_.fps > 0 && format_.fps_settable) {
    const double whole = std::round(config_.fps);
    p = v4l2_streamparm{};
    p.type = kCapture;
    if (std::fabs(config_.fps - whole) < 1e-9) {
      p.parm.capture.timeperframe = {1, static_cast<std::uint32_t>(whole)};
    } else {
      p.parm.capture.timeperframe = {1000, static_cast<std::uint32_t>(std::llround(config_.fps * 1000))};
    }
    if (const int e = device_.ioctl(VIDIOC_S_PARM, &p); e != 0) {
      return Status(ErrorCode::kIo, config_.device + ": VIDIOC_S_PARM " + number_text(config_.fps) + " Hz: " +
                                        std::strerror(e));
    }
  }
  const v4l2_fract t = p.parm.capture.timeperframe;
  format_.fps = (t.numerator != 0 && t.denominator != 0) ? static_cast<double>(t.denominator) / t.numerator : 0.0;
  return Status::ok();
}

Status V4l2Camera::map_buffers() {
  const std::string& path = config_.device;
  v4l2_requestbuffers r{};
  r.count = config_.buffers;
  r.type = kCapture;
  r.memory = V4L2_MEMORY_MMAP;
  if (const int e = device_.ioctl(VIDIOC_REQBUFS, &r); e != 0) {
    if (e == EINVAL) return Status(ErrorCode::kUnsupported, path + " does not support MMAP streaming (VIDIOC_REQBUFS)");
    if (e == EBUSY) return Status(ErrorCode::kUnavailable, path + ": buffers busy (another program is streaming)");
    return Status(ErrorCode::kIo, path + ": VIDIOC_REQBUFS: " + std::strerror(e));
  }
  buffer_count_ = std::min<std::uint32_t>(r.count, kMaxBuffers);
  if (r.count < 2 || r.count > kMaxBuffers) {
    return Status(ErrorCode::kCapacity, path + ": the device granted " + std::to_string(r.count) + " of " +
                                            std::to_string(config_.buffers) + " buffers (2.." +
                                            std::to_string(kMaxBuffers) + " usable)");
  }
  format_.buffers = r.count;
  for (std::uint32_t i = 0; i < buffer_count_; ++i) {
    v4l2_buffer b{};
    b.index = i;
    b.type = kCapture;
    b.memory = V4L2_MEMORY_MMAP;
    if (const int e = device_.ioctl(VIDIOC_QUERYBUF, &b); e != 0) {
      return Status(ErrorCode::kIo, path + ": VIDIOC_QUERYBUF " + std::to_string(i) + ": " + std::strerror(e));
    }
    if (b.length < min_frame_bytes_) {
      return Status(ErrorCode::kUnsupported, path + ": buffer " + std::to_string(i) + " holds " +
                                                 std::to_string(b.length) + " bytes, a frame needs " +
                                                 std::to_string(min_frame_bytes_));
    }
    void* addr = nullptr;
    if (const int e = device_.mmap(b.length, b.m.offset, &addr); e != 0) {
      return Status(ErrorCode::kIo, path + ": mmap of buffer " + std::to_string(i) + ": " + std::strerror(e));
    }
    maps_[i] = {addr, b.length};
  }
  return Status::ok();
}

int V4l2Camera::queue_all() {
  for (std::uint32_t i = 0; i < buffer_count_; ++i) {
    v4l2_buffer b{};
    b.index = i;
    b.type = kCapture;
    b.memory = V4L2_MEMORY_MMAP;
    if (const int e = device_.ioctl(VIDIOC_QBUF, &b); e != 0) return e;
  }
  return 0;
}

void V4l2Camera::release() {
  if (device_.is_open() && streaming_) {
    int type = static_cast<int>(kCapture);
    static_cast<void>(device_.ioctl(VIDIOC_STREAMOFF, &type));  // best effort: the device may be gone
  }
  streaming_ = false;
  for (Mapping& m : maps_) {
    if (m.addr != nullptr) static_cast<void>(device_.munmap(m.addr, m.length));
    m = Mapping{};
  }
  if (device_.is_open() && buffer_count_ > 0) {
    v4l2_requestbuffers r{};
    r.count = 0;
    r.type = kCapture;
    r.memory = V4L2_MEMORY_MMAP;
    static_cast<void>(device_.ioctl(VIDIOC_REQBUFS, &r));
  }
  buffer_count_ = 0;
  device_.close();
  std::lock_guard lock(health_mu_);
  health_.streaming = false;
}

Status V4l2Camera::start() {
  if (streaming_) return Status::ok();
  if (Status st = open(); !st) return st;
  Status st = map_buffers();
  if (st) {
    // The one allocation of the stream: the Image, at its final size.
    msg::ImagePlane& plane = image_.plane();
    plane.width_px(static_cast<std::uint16_t>(format_.image_width_px));
    plane.height_px(static_cast<std::uint16_t>(format_.image_height_px));
    plane.encoding(format_.encoding);
    plane.stride_bytes(format_.image_stride_bytes);
    plane.exposure_us(config_.exposure_ns > 0 ? static_cast<float>(static_cast<double>(config_.exposure_ns) / 1e3)
                                              : std::numeric_limits<float>::quiet_NaN());
    plane.gain_db(std::numeric_limits<float>::quiet_NaN());
    plane.data().resize(static_cast<std::size_t>(format_.image_stride_bytes) * format_.image_height_px);
    image_.camera_frame(config_.camera_frame);
    if (const int e = queue_all(); e != 0) st = Status(ErrorCode::kIo, config_.device + ": VIDIOC_QBUF: " + std::strerror(e));
  }
  if (st) {
    offset_ns_ = measure_clock_offset(device_, clock_);
    int type = static_cast<int>(kCapture);
    if (const int e = device_.ioctl(VIDIOC_STREAMON, &type); e != 0) {
      st = Status(ErrorCode::kIo, config_.device + ": VIDIOC_STREAMON: " + std::strerror(e));
    }
  }
  if (!st) {
    release();
    return st;
  }
  streaming_ = true;
  ever_started_ = true;
  expected_seq_ = 0;  // the kernel numbers buffers from 0 after every STREAMON
  consecutive_timeouts_ = 0;
  last_progress_ns_ = clock_.now_ns();
  std::lock_guard lock(health_mu_);
  health_.streaming = true;
  health_.device_lost = false;
  health_.clock_offset_ns = offset_ns_;
  return Status::ok();
}

void V4l2Camera::lose_device(const char* what, int err) {
  release();
  next_attempt_ns_ = clock_.now_ns() + static_cast<TimeNs>(config_.stall_timeout_ms) * kNsPerMs;
  {
    std::lock_guard lock(health_mu_);
    ++health_.io_errors;
    health_.device_lost = true;
    health_.stalled = true;
  }
  set_error("%s: %s: %s; reopening every %d ms", config_.device.c_str(), what, std::strerror(err),
            config_.stall_timeout_ms);
}

void V4l2Camera::handle_buffer(const v4l2_buffer& b, TimeNs arrival_ns) {
  last_progress_ns_ = arrival_ns;
  consecutive_timeouts_ = 0;
  const std::uint32_t d = b.sequence - expected_seq_;
  const std::uint32_t gap = d < 0x80000000u ? d : 0;  // a step back is a renumbering, not a drop
  expected_seq_ = b.sequence + 1;
  frame_seq_ += gap;
  const std::uint32_t seq = frame_seq_++;
  const bool error = (b.flags & V4L2_BUF_FLAG_ERROR) != 0;
  const bool is_short = !error && b.bytesused < min_frame_bytes_;
  const bool monotonic = (b.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
  {
    std::lock_guard lock(health_mu_);
    health_.dropped += gap;
    if (health_.stalled) {
      health_.stalled = false;
      ++health_.recoveries;
    }
    if (error) ++health_.error_frames;
    if (is_short) ++health_.short_frames;
    if (!error && !is_short && !monotonic) ++health_.non_monotonic_stamps;
  }
  if (error || is_short) return;

  convert_frame(*info_, static_cast<const std::uint8_t*>(maps_[b.index].addr), format_.bytes_per_line,
                format_.width_px, format_.height_px, image_.plane().data().data());
  TimeNs t_sample = 0;
  if (monotonic) {
    t_sample = monotonic_to_mission(timeval_ns(b.timestamp), offset_ns_,
                                    mid_exposure_shift_ns(b.flags, config_.exposure_ns));
  } else {
    // Arrival on the mission clock, taken as an end-of-frame stamp.
    t_sample = monotonic_to_mission(static_cast<std::int64_t>(arrival_ns), 0,
                                    mid_exposure_shift_ns(V4L2_BUF_FLAG_TSTAMP_SRC_EOF, config_.exposure_ns));
  }
  image_.timestamp_sample(t_sample);
  image_.frame_seq(seq);
  image_.timestamp(clock_.now_ns());
  {
    std::lock_guard lock(health_mu_);
    ++health_.frames;
  }
  if (on_frame_) on_frame_(image_);
}

bool V4l2Camera::drain() {
  bool got = false;
  for (std::uint32_t k = 0; k < buffer_count_ && streaming_; ++k) {
    v4l2_buffer b{};
    b.type = kCapture;
    b.memory = V4L2_MEMORY_MMAP;
    const int e = device_.ioctl(VIDIOC_DQBUF, &b);
    if (e == EAGAIN) break;
    if (e == EIO) {  // transient (signal loss); the stall logic restarts a stream that died
      {
        std::lock_guard lock(health_mu_);
        ++health_.io_errors;
      }
      set_error("%s: VIDIOC_DQBUF: %s", config_.device.c_str(), std::strerror(e));
      break;
    }
    if (e != 0) {
      lose_device("VIDIOC_DQBUF", e);
      break;
    }
    if (b.index >= buffer_count_) {
      lose_device("VIDIOC_DQBUF returned an unknown buffer", EINVAL);
      break;
    }
    got = true;
    handle_buffer(b, clock_.now_ns());
    v4l2_buffer q{};
    q.index = b.index;
    q.type = kCapture;
    q.memory = V4L2_MEMORY_MMAP;
    if (const int eq = device_.ioctl(VIDIOC_QBUF, &q); eq != 0) {
      lose_device("VIDIOC_QBUF", eq);
      break;
    }
  }
  return got;
}

bool V4l2Camera::restart_stream() {
  int type = static_cast<int>(kCapture);
  if (const int e = device_.ioctl(VIDIOC_STREAMOFF, &type); e != 0) {
    lose_device("VIDIOC_STREAMOFF", e);
    return false;
  }
  if (const int e = queue_all(); e != 0) {
    lose_device("VIDIOC_QBUF", e);
    return false;
  }
  offset_ns_ = measure_clock_offset(device_, clock_);
  if (const int e = device_.ioctl(VIDIOC_STREAMON, &type); e != 0) {
    lose_device("VIDIOC_STREAMON", e);
    return false;
  }
  expected_seq_ = 0;
  std::lock_guard lock(health_mu_);
  ++health_.restarts;
  health_.clock_offset_ns = offset_ns_;
  return true;
}

void V4l2Camera::on_silence(TimeNs now) {
  const TimeNs stall_ns = static_cast<TimeNs>(config_.stall_timeout_ms) * kNsPerMs;
  if (now <= last_progress_ns_ || now - last_progress_ns_ <= stall_ns) return;
  last_progress_ns_ = now;  // the next timeout after another stall_timeout_ms
  ++consecutive_timeouts_;
  {
    std::lock_guard lock(health_mu_);
    ++health_.timeouts;
    health_.stalled = true;
  }
  set_error("camera stopped streaming: no frame from %s for %d ms", config_.device.c_str(), config_.stall_timeout_ms);
  if (config_.restart_after_timeouts > 0 && consecutive_timeouts_ >= config_.restart_after_timeouts) {
    consecutive_timeouts_ = 0;
    static_cast<void>(restart_stream());
  }
}

bool V4l2Camera::wait_ms(int ms) {
  std::unique_lock lock(wait_mu_);
  return !wait_cv_.wait_for(lock, std::chrono::milliseconds(ms), [&] { return stop_.load(std::memory_order_acquire); });
}

bool V4l2Camera::poll_once(int timeout_ms) {
  if (stop_.load(std::memory_order_acquire)) return false;
  timeout_ms = std::max(timeout_ms, 0);
  if (!streaming_) {
    const TimeNs now = clock_.now_ns();
    if (now < next_attempt_ns_) {
      const TimeNs left_ms = (next_attempt_ns_ - now) / kNsPerMs + 1;
      return wait_ms(static_cast<int>(std::min<TimeNs>(left_ms, static_cast<TimeNs>(timeout_ms))));
    }
    const bool again = ever_started_;
    if (Status st = start(); st) {
      if (again) {
        std::lock_guard lock(health_mu_);
        ++health_.reconnects;
      }
    } else {
      {
        std::lock_guard lock(health_mu_);
        ++health_.start_failures;
      }
      set_error("%s", st.message().c_str());
      next_attempt_ns_ = now + static_cast<TimeNs>(config_.stall_timeout_ms) * kNsPerMs;
    }
    return !stop_.load(std::memory_order_acquire);
  }
  bool ready = false;
  const int e = device_.poll_readable(std::min(timeout_ms, config_.stall_timeout_ms), &ready);
  const TimeNs now = clock_.now_ns();
  if (e != 0) {
    lose_device("poll", e);
    return !stop_.load(std::memory_order_acquire);
  }
  const bool got = ready && drain();
  if (!got && streaming_) on_silence(now);
  return !stop_.load(std::memory_order_acquire);
}

void V4l2Camera::run() {
  while (poll_once(kPollSliceMs)) {
  }
  stop();
}

void V4l2Camera::request_stop() {
  {
    std::lock_guard lock(wait_mu_);
    stop_.store(true, std::memory_order_release);
  }
  wait_cv_.notify_all();
}

void V4l2Camera::stop() { release(); }

}  // namespace rivermap::drivers::v4l2_camera
