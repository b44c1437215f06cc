// The V4L2 camera driver: one Linux video capture node (UVC webcam, CSI
// sensor behind a V4L2 driver) streamed as msg::Image, filled like the
// simulator fills its planes (tools/sim: row-major, tightly packed rows,
// stride = width * bytes per pixel, timestamp_sample = mid-exposure on the
// mission clock, timestamp = publish time, frame_seq = frames since start).
//
// Open: open(2) the node non-blocking, VIDIOC_QUERYCAP. Refused with a
// Status naming the path when the node is missing ("no such device
// /dev/video9", kNotFound), not accessible ("permission denied: ...",
// kUnavailable), busy, not V4L2, not a single-planar video capture device, or
// without streaming I/O (kUnsupported).
// Format: VIDIOC_ENUM_FMT, then the first entry of the preference list the
// device offers is set with VIDIOC_S_FMT at the requested size; drivers snap
// the size to a mode of theirs, and what they set is what is used and
// reported (NegotiatedFormat: size_adjusted). Pixel formats and what the
// Image carries (msg::PixelEncoding has no YUV encoding, so YUYV keeps its
// luma only):
//   SRGGB8 -> PIXEL_ENCODING_BAYER_RGGB8 (what tools/sim records)
//   SBGGR8 -> PIXEL_ENCODING_BAYER_RGGB8, one pixel cropped on every side so
//             the image starts on an R site: (w-2) x (h-2), principal point
//             moved by (-1, -1) px
//   GREY   -> PIXEL_ENCODING_MONO8
//   YUYV   -> PIXEL_ENCODING_MONO8 (the Y bytes)
//   RGB24  -> PIXEL_ENCODING_RGB8,  BGR24 -> PIXEL_ENCODING_BGR8
//   Y16    -> PIXEL_ENCODING_MONO16 (little-endian, as V4L2 defines it)
// When the device offers none of the list, the Status lists what it offers.
// The output must fit msg::IMAGE_MAX_BYTES (kCapacity otherwise).
// Rate: VIDIOC_S_PARM with 1/fps when the device has V4L2_CAP_TIMEPERFRAME;
// the rate it reports back is used (0 = unknown).
// Streaming: VIDIOC_REQBUFS of `buffers` MMAP buffers (the device may grant
// a different count; 2..kMaxBuffers is accepted), each mmap'ed and queued,
// VIDIOC_STREAMON. Each dequeued buffer is copied (converted) into one
// msg::Image allocated by start(), handed to the callback on the driver's
// thread, and queued again. No heap allocation in the read loop.
// Time: a buffer flagged V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC carries
// CLOCK_MONOTONIC; mission = monotonic + offset, the offset measured at every
// STREAMON by bracketing Clock::now_ns() between two monotonic readings
// (monotonic_to_mission() is the one conversion). Other stamps are counted
// (non_monotonic_stamps) and the arrival time on the mission clock is used,
// taken as an end-of-frame stamp. With exposure_ns set, the stamp moves to
// mid-exposure: +exposure/2 for a start-of-exposure stamp
// (V4L2_BUF_FLAG_TSTAMP_SRC_SOE), -exposure/2 for an end-of-frame one.
// Faults: a gap in the buffer sequence numbers counts as dropped frames (and
// advances frame_seq by as much, so the gap is visible downstream); frames
// flagged V4L2_BUF_FLAG_ERROR or shorter than the image are counted and not
// published. No buffer for stall_timeout_ms is a timeout and raises the
// fault "camera stopped streaming" (health().stalled) until a frame arrives;
// after restart_after_timeouts consecutive timeouts the stream is restarted
// (STREAMOFF, requeue, STREAMON). A vanished device (ENODEV, POLLERR/HUP, a
// failed ioctl in the loop) is closed and reopened every stall_timeout_ms.
// Everything is counted in CameraHealth.
#pragma once

#include <linux/videodev2.h>

#include <array>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/v4l2_camera/v4l2_device.hpp"
#include "image.h"
#include "platform/clock/clock.hpp"
#include "platform/config/config.hpp"
#include "platform/core/status.hpp"

namespace rivermap::drivers::v4l2_camera {

inline constexpr std::size_t kMaxBuffers = 32;

enum class PixelFormat : std::uint8_t { kSrggb8, kSbggr8, kGrey, kYuyv, kRgb24, kBgr24, kY16 };
inline constexpr std::size_t kPixelFormatCount = 7;

struct PixelFormatInfo {
  PixelFormat format;
  std::string_view name;           // the config spelling: "SRGGB8"
  std::uint32_t fourcc;            // V4L2_PIX_FMT_*
  std::uint32_t device_bytes_per_px;
  msg::PixelEncoding encoding;     // what the Image carries
  std::uint32_t image_bytes_per_px;
  std::uint32_t crop_px;           // removed on every side
};

const PixelFormatInfo& pixel_format_info(PixelFormat format);
const PixelFormatInfo* find_pixel_format(std::string_view name);
const PixelFormatInfo* find_pixel_format_fourcc(std::uint32_t fourcc);
// The fourcc as 4 characters ("YUYV", "Y16 "); unprintable bytes as '?'.
std::array<char, 5> fourcc_text(std::uint32_t fourcc);
// "mono8", "bayer_rggb8", ...
std::string_view encoding_name(msg::PixelEncoding encoding);

struct CameraConfig {
  std::string device = "/dev/video0";
  std::uint32_t width_px = 640;
  std::uint32_t height_px = 480;
  double fps = 15;                   // 0 = leave the device's rate
  std::uint32_t buffers = 4;
  std::vector<PixelFormat> preference = {PixelFormat::kSrggb8, PixelFormat::kSbggr8, PixelFormat::kGrey,
                                         PixelFormat::kYuyv,   PixelFormat::kRgb24,  PixelFormat::kBgr24,
                                         PixelFormat::kY16};
  msg::Frame camera_frame = msg::FRAME_CAMERA_LEFT;
  int stall_timeout_ms = 1000;
  int restart_after_timeouts = 3;    // 0 = never restart the stream
  std::int64_t exposure_ns = 0;      // 0 = stamps are not moved to mid-exposure; also Image exposure_us
};

// The config section "v4l2_camera" (units in the keys). frame_id "mono" is
// FRAME_CAMERA_LEFT: a single camera is the reference camera, and
// msg::Frame has no other camera frame.
inline constexpr std::array<config::ParamSpec, 10> kCameraParams{{
    {.key = "device", .type = config::ParamType::kString, .unit = "", .default_value = "/dev/video0",
     .description = "V4L2 capture node"},
    {.key = "width", .type = config::ParamType::kInt, .unit = "px", .default_value = "640", .min = 16, .max = 4096,
     .description = "Requested image width (the device may adjust it)"},
    {.key = "height", .type = config::ParamType::kInt, .unit = "px", .default_value = "480", .min = 16, .max = 4096,
     .description = "Requested image height (the device may adjust it)"},
    {.key = "fps", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "15", .min = 0, .max = 240,
     .description = "Requested frame rate; 0 keeps the device's"},
    {.key = "buffers", .type = config::ParamType::kInt, .unit = "1", .default_value = "4", .min = 2,
     .max = static_cast<double>(kMaxBuffers), .description = "MMAP buffers in the capture ring"},
    {.key = "pixel_format", .type = config::ParamType::kStringList, .unit = "",
     .default_value = "[SRGGB8, SBGGR8, GREY, YUYV, RGB24, BGR24, Y16]", .min_len = 1, .max_len = kPixelFormatCount,
     .choices = "SRGGB8|SBGGR8|GREY|YUYV|RGB24|BGR24|Y16",
     .description = "Pixel formats in order of preference; the first the device offers is used"},
    {.key = "frame_id", .type = config::ParamType::kEnum, .unit = "", .default_value = "left",
     .choices = "left|right|mono", .description = "camera_frame of the images (mono = FRAME_CAMERA_LEFT)"},
    {.key = "stall_timeout_ms", .type = config::ParamType::kInt, .unit = "ms", .default_value = "1000", .min = 20,
     .max = 60000, .description = "No frame for this long is a timeout (fault: camera stopped streaming)"},
    {.key = "restart_after_timeouts", .type = config::ParamType::kInt, .unit = "1", .default_value = "3", .min = 0,
     .max = 1000, .description = "Consecutive timeouts before STREAMOFF/STREAMON; 0 = never"},
    {.key = "exposure_ns", .type = config::ParamType::kInt, .unit = "ns", .default_value = "0", .min = 0, .max = 1e9,
     .description = "Exposure time; when set, stamps are moved to mid-exposure"},
}};

// "v4l2:///dev/video0[?width=W&height=H&fps=F&buffers=N]" over `base`: the
// path is the device, each key overrides its field (same ranges as
// kCameraParams). kInvalidArgument naming the scheme, the key or the value.
Result<CameraConfig> parse_uri(std::string_view uri, const CameraConfig& base = {});

// ---- time -----------------------------------------------------------------------------

std::int64_t timeval_ns(const timeval& tv);
// mission = monotonic + offset + shift, 0 if that would be negative.
TimeNs monotonic_to_mission(std::int64_t monotonic_ns, std::int64_t offset_ns, std::int64_t shift_ns);
// From the stamp the buffer flags describe to mid-exposure (0 if exposure_ns <= 0).
std::int64_t mid_exposure_shift_ns(std::uint32_t buffer_flags, std::int64_t exposure_ns);
// mission - monotonic: Clock::now_ns() against the device's monotonic clock,
// the tightest bracket of a few readings.
std::int64_t measure_clock_offset(const V4l2Device& device, const Clock& clock);

// ---- pixels ---------------------------------------------------------------------------

// Image size of a device frame in `info` (0 x 0 if the crop does not fit).
void image_size(const PixelFormatInfo& info, std::uint32_t width_px, std::uint32_t height_px,
                std::uint32_t* out_width_px, std::uint32_t* out_height_px);
// Copies (converts) a device frame into tightly packed image rows.
void convert_frame(const PixelFormatInfo& info, const std::uint8_t* src, std::size_t bytes_per_line,
                   std::uint32_t width_px, std::uint32_t height_px, std::uint8_t* dst);

// ---- driver ---------------------------------------------------------------------------

// What open() negotiated (and start() granted).
struct NegotiatedFormat {
  PixelFormat format = PixelFormat::kGrey;
  std::uint32_t fourcc = 0;
  std::uint32_t width_px = 0, height_px = 0;  // what the device set
  std::uint32_t requested_width_px = 0, requested_height_px = 0;
  std::uint32_t bytes_per_line = 0;
  std::uint32_t size_image = 0;
  bool size_adjusted = false;                 // differs from the requested size
  double fps = 0;                             // what the device set; 0 = unknown
  bool fps_settable = false;                  // V4L2_CAP_TIMEPERFRAME
  std::uint32_t buffers = 0;                  // granted by REQBUFS (after start())
  std::uint32_t image_width_px = 0, image_height_px = 0, image_stride_bytes = 0;
  msg::PixelEncoding encoding = msg::PIXEL_ENCODING_UNKNOWN;
  std::array<char, 17> driver{};
  std::array<char, 33> card{};
  std::array<char, 33> bus_info{};
};
// "SRGGB8 1280x960 (asked 1280x720), 15 Hz, 4 buffers -> bayer_rggb8 1280x960 stride 1280"
std::string describe(const NegotiatedFormat& f);

struct CameraHealth {
  std::uint64_t frames = 0;               // published
  std::uint64_t dropped = 0;              // sequence gaps
  std::uint64_t error_frames = 0;         // V4L2_BUF_FLAG_ERROR, not published
  std::uint64_t short_frames = 0;         // bytesused below the image, not published
  std::uint64_t timeouts = 0;             // stall_timeout_ms periods without a buffer
  std::uint64_t restarts = 0;             // STREAMOFF/STREAMON after timeouts
  std::uint64_t recoveries = 0;           // frames again after a stall
  std::uint64_t reconnects = 0;           // successful re-opens after the device vanished
  std::uint64_t start_failures = 0;       // failed (re)start attempts of poll_once()
  std::uint64_t non_monotonic_stamps = 0; // buffers stamped on another clock (arrival used)
  std::uint64_t io_errors = 0;            // poll/DQBUF/QBUF failures
  bool streaming = false;
  bool stalled = false;                   // fault "camera stopped streaming", cleared by the next frame
  bool device_lost = false;               // closed, reopen pending
  std::int64_t clock_offset_ns = 0;       // mission - monotonic, at the last STREAMON
  std::array<char, 256> last_error{};     // NUL-terminated
  std::string_view last_error_text() const { return std::string_view(last_error.data()); }
};

class V4l2Camera {
 public:
  using FrameCallback = std::function<void(const msg::Image&)>;

  // The device and clock must outlive the camera.
  V4l2Camera(CameraConfig config, V4l2Device& device, const Clock& clock, FrameCallback on_frame);
  ~V4l2Camera();
  V4l2Camera(const V4l2Camera&) = delete;
  V4l2Camera& operator=(const V4l2Camera&) = delete;

  // Reads config section "v4l2_camera" into a CameraConfig.
  static Result<CameraConfig> config_from(const config::Config& cfg);

  // Opens the node, checks the capabilities, negotiates format and rate.
  // A no-op when already open.
  Status open();
  // open() if needed, then buffers, the Image, STREAMON. A no-op when streaming.
  // On failure the device is closed again.
  Status start();
  // Waits at most timeout_ms for buffers and handles all that are ready;
  // counts a timeout when none came for stall_timeout_ms. While not
  // streaming (never started, or the device vanished) it (re)starts, at most
  // once per stall_timeout_ms. Returns false once request_stop() was called.
  bool poll_once(int timeout_ms);
  // poll_once until request_stop(), then stop().
  void run();
  void request_stop();  // any thread
  // STREAMOFF, unmap, free the buffers, close. Idempotent.
  void stop();

  CameraHealth health() const;  // any thread
  // The driver's thread (or before run()).
  const NegotiatedFormat& format() const { return format_; }
  bool streaming() const { return streaming_; }

 private:
  Status negotiate_format(const v4l2_capability& cap);
  Status set_rate();
  Status map_buffers();
  int queue_all();  // 0 or the errno of the first failing QBUF
  void release();
  void handle_buffer(const v4l2_buffer& b, TimeNs arrival_ns);
  bool drain();
  void on_silence(TimeNs now);
  bool restart_stream();
  void lose_device(const char* what, int err);
  [[gnu::format(printf, 2, 3)]] void set_error(const char* fmt, ...);
  bool wait_ms(int ms);

  struct Mapping {
    void* addr = nullptr;
    std::size_t length = 0;
  };

  CameraConfig config_;
  V4l2Device& device_;
  const Clock& clock_;
  FrameCallback on_frame_;

  NegotiatedFormat format_;
  const PixelFormatInfo* info_ = nullptr;
  std::array<Mapping, kMaxBuffers> maps_{};
  std::uint32_t buffer_count_ = 0;
  std::size_t min_frame_bytes_ = 0;  // bytes a complete frame covers in a buffer
  msg::Image image_;
  bool streaming_ = false;
  std::int64_t offset_ns_ = 0;
  std::uint32_t expected_seq_ = 0;
  std::uint32_t frame_seq_ = 0;
  TimeNs last_progress_ns_ = 0;
  int consecutive_timeouts_ = 0;
  TimeNs next_attempt_ns_ = 0;
  bool ever_started_ = false;

  mutable std::mutex health_mu_;
  CameraHealth health_;
  std::atomic<bool> stop_{false};
  std::mutex wait_mu_;
  std::condition_variable wait_cv_;
};

}  // namespace rivermap::drivers::v4l2_camera
