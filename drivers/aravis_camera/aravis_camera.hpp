// The GenICam camera driver (GigE Vision / USB3 Vision through Aravis 0.8)
// for the stereo rig: one camera per AravisCameraDriver, two in a StereoPair
// (stereo_pair.hpp).
//
// Output: one msg::Image per complete buffer, filled as tools/sim fills its
// planes: width/height of the camera's region, encoding from the configured
// pixel_format (mono8, mono16, rgb8, bgr8, bayer_rggb8 = the camera's Mono8,
// Mono16, RGB8[Packed], BGR8[Packed], BayerRG8; nothing is converted),
// stride = width x bytes per pixel + the buffer's row padding, exposure_us and
// gain_db as the camera reports them after configuration, camera_frame from
// the config, frame_seq = images published since the driver was constructed,
// timestamp = mission clock when the driver handed it out. Handed to the
// callback on the driver's thread with a FrameMeta (the camera's frame id and
// raw timestamps). A pixel format the camera does not offer is refused at
// connect with a Status listing what it offers.
//
// Time: timestamp_sample is mid-exposure on the mission clock. Model: the
// fastest frame of a window reached the host right at the end of its
// exposure (it is late by the camera's minimum readout + transfer time, a
// constant of the camera and link). With a device timestamp the driver keeps
// offset = min(arrival - device_ts - exposure) over the first 8 frames after
// each connect and then over windows of 64 frames, and stamps
// device_ts + offset + exposure/2, which removes the arrival jitter. An
// offset that falls is followed at once; one that rises (a camera clock
// slower than the host's) at the end of a window, so crystal drift adds at
// most two windows of it (100 ppm at 10 Hz: 1.3 ms). Arrival is
// Aravis' system timestamp (taken by its stream thread) mapped onto the
// mission clock through the host-clock offset sampled on every frame. A
// camera without timestamps (device_ts 0) is stamped arrival - exposure/2 (the
// fallback, counted). A device clock that jumps back or stops (3 frames in a
// row more than 100 ms after the prediction) restarts the estimate (counted).
//
// Trigger: free (the camera's AcquisitionFrameRate = fps), software (one
// frame per software_trigger(); fps then only sets expectations) or line0
// (TriggerMode On, TriggerSource Line0, rising edge: the flight rig's shared
// trigger; fps is the expected pulse rate and is not written to the camera).
//
// Faults: a buffer that is not complete (any ArvBufferStatus but SUCCESS)
// is dropped and counted by status; the stream's own failure and underrun
// counters are mirrored into the health. No buffer for stall_timeout_ms
// (in software mode: after a trigger) raises the timeout fault (stalled,
// timeouts++) while the driver keeps polling; the next buffer clears it
// (recoveries++). A camera that stays silent for 3 stall timeouts, or whose
// transport reports it lost (the GigE heartbeat), is closed and reopened and
// reconfigured with exponential backoff (100 ms doubling to backoff_max_ms).
// Closing a GigE camera that is gone blocks ~10 s inside Aravis (see
// aravis_api.hpp): poll_once returns late then, it does not fail.
//
// Memory: connect() allocates the stream's buffers (buffers x payload) and
// the image (capacity = payload); the read loop (poll_once with a
// connected camera) allocates nothing in rivermap code. Aravis 0.8.26 itself
// does, on its own threads: measured over GigE, 0 malloc calls per frame on
// the polling thread (pop + push back), 2 per frame on its GigE stream thread
// (frame record and packet table) plus ~1 per second for the heartbeat
// (aravis_fake_test.cpp pins these figures).
#pragma once

#include <array>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <string_view>

#include "common.h"
#include "drivers/aravis_camera/camera_api.hpp"
#include "image.h"
#include "platform/clock/clock.hpp"
#include "platform/config/config.hpp"
#include "platform/core/status.hpp"

namespace rivermap::drivers::aravis_camera {

struct CameraConfig {
  std::string device = "127.0.0.1";  // IPv4 address (GigE, unicast) or Aravis device id (discovery)
  msg::PixelEncoding encoding = msg::PIXEL_ENCODING_BAYER_RGGB8;
  double exposure_us = 5000;
  double gain_db = 0;
  double fps = 5;
  int buffers = 4;
  TriggerMode trigger = TriggerMode::kFree;
  int stall_timeout_ms = 1000;
  int backoff_max_ms = 5000;
  msg::Frame camera_frame = msg::FRAME_CAMERA_LEFT;
};

// The config section "aravis_camera"; the URI query takes the same keys
// (except device, which is the URI's host part) with the same ranges.
inline constexpr std::array<config::ParamSpec, 10> kParams{{
    {.key = "device", .type = config::ParamType::kString, .unit = "", .default_value = "127.0.0.1",
     .description = "Camera: IPv4 address (GigE, no discovery) or Aravis device id (e.g. Basler-21234567)"},
    {.key = "pixel_format", .type = config::ParamType::kEnum, .unit = "", .default_value = "bayer_rggb8",
     .choices = kEncodingChoices, .description = "Published encoding; the camera must offer it natively"},
    {.key = "exposure_us", .type = config::ParamType::kDouble, .unit = "us", .default_value = "5000", .min = 1,
     .max = 1e6, .description = "Exposure time (auto exposure off)"},
    {.key = "gain_db", .type = config::ParamType::kDouble, .unit = "dB", .default_value = "0", .min = 0,
     .max = 48, .description = "Analog gain (auto gain off); raw units on GainRaw-only cameras"},
    {.key = "fps", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "5", .min = 0.1,
     .max = 200, .description = "Frame rate (free), or the expected trigger rate (software, line0)"},
    {.key = "buffers", .type = config::ParamType::kInt, .unit = "1", .default_value = "4", .min = 2, .max = 64,
     .description = "Stream buffers allocated at connect"},
    {.key = "trigger", .type = config::ParamType::kEnum, .unit = "", .default_value = "free",
     .choices = "free|software|line0", .description = "Free running, software trigger, or hardware trigger on Line0"},
    {.key = "stall_timeout_ms", .type = config::ParamType::kInt, .unit = "ms", .default_value = "1000", .min = 10,
     .max = 60000, .description = "No frame for this long raises the timeout fault (x3: reconnect)"},
    {.key = "backoff_max_ms", .type = config::ParamType::kInt, .unit = "ms", .default_value = "5000", .min = 100,
     .max = 60000, .description = "Longest wait between reconnect attempts"},
    {.key = "frame_id", .type = config::ParamType::kEnum, .unit = "", .default_value = "camera_left",
     .choices = "camera_left|camera_right", .description = "camera_frame of the published images"},
}};

// "aravis://127.0.0.1" or "aravis://DEVICE-ID[?key=value&...]" over `base`:
// query keys are kParams' (not device), values checked against its types
// and ranges; %XX escapes are decoded. A bad URI, unknown or repeated key or
// bad value is kInvalidArgument naming the URI and the key.
Result<CameraConfig> parse_uri(std::string_view uri, const CameraConfig& base = {});

// Device timestamps (or arrivals) -> mid-exposure on the mission clock; the
// model is in the header comment above. Pure: tests drive it directly.
class TimestampMapper {
 public:
  static constexpr int kStartFrames = 8;
  static constexpr int kWindowFrames = 64;
  static constexpr std::int64_t kJumpNs = 100'000'000;
  static constexpr int kJumpFrames = 3;

  struct Stamp {
    TimeNs sample_ns = 0;
    bool from_device = false;
  };

  void reset();  // a new stream: forget the device offset
  // mission = host + offset for Aravis' system timestamps.
  void set_host_offset(std::int64_t mission_minus_host_ns) { host_offset_ns_ = mission_minus_host_ns; }
  TimeNs host_to_mission(std::uint64_t host_ns) const;
  // One frame. arrival_fallback_ns: mission time of the pop, used when the
  // frame has no system timestamp.
  Stamp stamp(std::uint64_t device_ns, std::uint64_t system_ns, TimeNs arrival_fallback_ns, std::uint64_t exposure_ns);

  bool device_offset_valid() const { return valid_; }
  std::int64_t device_offset_ns() const { return offset_ns_; }
  std::uint64_t resyncs() const { return resyncs_; }

 private:
  std::int64_t host_offset_ns_ = 0;
  bool valid_ = false;
  std::int64_t offset_ns_ = 0;
  int start_n_ = 0;
  int window_n_ = 0;
  std::int64_t window_min_ns_ = 0;
  int late_run_ = 0;
  std::uint64_t last_device_ns_ = 0;
  std::uint64_t resyncs_ = 0;
};

struct CameraHealth {
  std::uint64_t frames = 0;  // images published
  std::array<std::uint64_t, static_cast<std::size_t>(FrameStatus::kCount)> buffers{};  // popped, by status
  std::uint64_t incomplete = 0;         // popped with a status other than ok
  std::uint64_t format_mismatches = 0;  // complete but not the configured format/geometry
  std::uint64_t stream_completed = 0;   // arv_stream_get_statistics, summed over streams
  std::uint64_t stream_failed = 0;
  std::uint64_t stream_underruns = 0;
  std::uint64_t timeouts = 0;           // stall episodes (the timeout fault raised)
  std::uint64_t devices_lost = 0;
  std::uint64_t connects = 0;
  std::uint64_t connect_failures = 0;
  std::uint64_t recoveries = 0;         // stalls ended by a buffer
  std::uint64_t fallback_stamps = 0;    // frames stamped from their arrival
  std::uint64_t clock_resyncs = 0;
  bool stalled = false;                 // the timeout fault is active
  bool streaming = false;
  double clock_offset_ms = 0;           // mission - device (the offset above)
  std::array<char, 200> last_error{};   // NUL-terminated
  std::uint64_t count(FrameStatus s) const { return buffers[static_cast<std::size_t>(s)]; }
  std::string_view last_error_text() const { return std::string_view(last_error.data()); }
};

// What the camera said about a frame, beside the image.
struct FrameMeta {
  std::uint64_t device_frame_id = 0;
  std::uint64_t device_timestamp_ns = 0;
  std::uint64_t system_timestamp_ns = 0;
  bool stamped_from_device = false;
};

class AravisCameraDriver {
 public:
  using ImageCallback = std::function<void(const msg::Image&, const FrameMeta&)>;

  // The api and clock must outlive the driver.
  AravisCameraDriver(const CameraConfig& config, CameraApi& api, const Clock& clock, ImageCallback on_image);
  ~AravisCameraDriver();
  AravisCameraDriver(const AravisCameraDriver&) = delete;
  AravisCameraDriver& operator=(const AravisCameraDriver&) = delete;

  // Reads config section "aravis_camera".
  static Result<CameraConfig> config_from(const config::Config& cfg);

  // Open, configure, read back, allocate, start streaming (one attempt).
  Status connect();
  // One pop (at most timeout_ms, capped at stall_timeout_ms) and its frame;
  // while disconnected one reconnect attempt once the backoff has elapsed.
  // Returns false when stop was requested.
  bool poll_once(int timeout_ms);
  // Loops poll_once until request_stop(); then stop().
  void run();
  void request_stop();
  // Stops the stream and closes the camera (driver thread, or after run()).
  void stop();
  // TriggerSoftware (trigger: software); any thread.
  Status software_trigger();

  CameraHealth health() const;
  CameraSettings settings() const;  // as read back at the last connect
  bool streaming() const { return streaming_.load(std::memory_order_acquire); }
  const CameraConfig& config() const { return config_; }

 private:
  Status configure_locked();
  void handle_frame(const StreamFrame& f, TimeNs now);
  void check_stall(TimeNs now);
  void disconnect(std::string_view why);
  void set_error(std::string_view text);  // health_mu_ held
  void fold_statistics();                 // health_mu_ held
  bool backoff_wait(int ms);

  CameraConfig config_;
  CameraApi& api_;
  const Clock& clock_;
  ImageCallback on_image_;
  const PixelFormatInfo* format_;

  mutable std::mutex api_mu_;  // open/close/configure vs software_trigger
  CameraSettings settings_;
  std::uint64_t exposure_ns_ = 0;
  msg::Image msg_;
  FrameMeta meta_;
  TimestampMapper mapper_;
  std::uint32_t seq_ = 0;
  std::atomic<bool> streaming_{false};
  TimeNs last_buffer_ns_ = 0;
  std::atomic<TimeNs> trigger_pending_since_ns_{0};
  int backoff_ms_ = 0;
  TimeNs next_attempt_ns_ = 0;

  mutable std::mutex health_mu_;
  CameraHealth health_;
  StreamStatistics stats_base_;  // totals of the streams before the current one
  StreamStatistics stats_now_;
  std::atomic<bool> stop_{false};
  std::mutex wait_mu_;
  std::condition_variable wait_cv_;
};

}  // namespace rivermap::drivers::aravis_camera
