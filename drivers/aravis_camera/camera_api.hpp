// The camera seam under the Aravis driver: what the driver needs from one
// GenICam camera (GigE Vision or USB3 Vision) and nothing more. The real
// implementation is AravisCameraApi (aravis_api.hpp, the only code that sees
// the Aravis C API); ScriptedCamera (scripted_camera.hpp) replays frames and
// faults for the driver's unit tests.
//
// Contract shared by every implementation:
// - Configuration calls (open, set_*, read_settings, start_stream) may
//   allocate and block (a GigE register write to a dead camera takes 2.5 s in
//   Aravis 0.8.26: 5 tries x 500 ms); they return a Status naming the device
//   and the library's error text. Nothing throws.
// - pop()/release()/statistics() are the read loop: they never allocate in
//   our code. pop() hands out one filled buffer; the view stays valid until
//   release(), which gives the buffer back to the stream. At most one buffer
//   is out at a time.
// - device_lost() becomes true when the transport says the camera is gone
//   (Aravis' "control-lost" signal: the GigE heartbeat failed); open() clears it.
// - One thread drives a camera; software_trigger() may be called from
//   another thread only while the caller serialises it with open/close (the
//   driver does, see AravisCameraDriver).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "image.h"
#include "platform/core/status.hpp"

namespace rivermap::drivers::aravis_camera {

enum class TriggerMode : std::uint8_t {
  kFree,      // free running at the configured frame rate
  kSoftware,  // one frame per software_trigger() (tests, bench)
  kLine0,     // one frame per rising edge on the camera's Line0 (the flight rig's shared trigger)
};
const char* trigger_mode_name(TriggerMode m);  // "free", "software", "line0"

// GenICam PFNC codes of the formats rivermap publishes.
inline constexpr std::uint32_t kPfncMono8 = 0x01080001u;
inline constexpr std::uint32_t kPfncMono16 = 0x01100007u;
inline constexpr std::uint32_t kPfncRgb8 = 0x02180014u;     // "RGB8" = "RGB8Packed"
inline constexpr std::uint32_t kPfncBgr8 = 0x02180015u;     // "BGR8" = "BGR8Packed"
inline constexpr std::uint32_t kPfncBayerRg8 = 0x01080009u;

// One encoding of msg::ImagePlane and the camera pixel formats that deliver
// it byte for byte (no conversion anywhere in the driver).
struct PixelFormatInfo {
  std::string_view encoding_name;           // the config/URI spelling: "bayer_rggb8"
  msg::PixelEncoding encoding;
  std::uint32_t bytes_per_pixel;
  std::uint32_t pfnc;                       // PFNC code the camera reports in its buffers
  std::array<std::string_view, 2> names;    // GenICam PixelFormat entries, preferred first ("" = none)
};

inline constexpr std::array<PixelFormatInfo, 5> kPixelFormats{{
    {"mono8", msg::PIXEL_ENCODING_MONO8, 1, kPfncMono8, {"Mono8", ""}},
    {"mono16", msg::PIXEL_ENCODING_MONO16, 2, kPfncMono16, {"Mono16", ""}},
    {"rgb8", msg::PIXEL_ENCODING_RGB8, 3, kPfncRgb8, {"RGB8", "RGB8Packed"}},
    {"bgr8", msg::PIXEL_ENCODING_BGR8, 3, kPfncBgr8, {"BGR8", "BGR8Packed"}},
    {"bayer_rggb8", msg::PIXEL_ENCODING_BAYER_RGGB8, 1, kPfncBayerRg8, {"BayerRG8", ""}},
}};
// The config choices, in kPixelFormats order.
inline constexpr std::string_view kEncodingChoices = "mono8|mono16|rgb8|bgr8|bayer_rggb8";

const PixelFormatInfo* find_encoding(std::string_view encoding_name);
const PixelFormatInfo* find_encoding(msg::PixelEncoding encoding);
const PixelFormatInfo* find_pfnc(std::uint32_t pfnc);
// The GenICam entry to select for `info` among what the camera offers, or
// nullptr: then the Status of choose_pixel_format says what is offered.
const std::string* match_pixel_format(const PixelFormatInfo& info, const std::vector<std::string>& offered);
// Picks the camera entry for an encoding; kUnsupported lists the camera's
// formats and which of them rivermap could use.
Result<std::string> choose_pixel_format(std::string_view device, const PixelFormatInfo& info,
                                        const std::vector<std::string>& offered);

enum class FrameStatus : std::uint8_t {
  kOk,              // complete image
  kTimeout,         // the stream gave up on missing packets (ARV_BUFFER_STATUS_TIMEOUT)
  kMissingPackets,  // packets lost, not resent in time
  kWrongPacketId,
  kSizeMismatch,    // the image did not fit the buffer
  kAborted,         // acquisition stopped while filling
  kNotImage,        // complete but not an image payload (chunk-only, JPEG...)
  kOther,           // cleared / filling / unknown
  kCount
};
const char* frame_status_name(FrameStatus s);

// One popped buffer. Pointers are valid until release().
struct StreamFrame {
  FrameStatus status = FrameStatus::kOther;
  const std::uint8_t* data = nullptr;     // first pixel of the image (kOk only)
  std::size_t size = 0;                   // [bytes] of image data
  std::uint32_t width = 0, height = 0;    // [px] (kOk only)
  std::uint32_t x_padding = 0;            // [bytes] at the end of each row
  std::uint32_t pfnc = 0;                 // pixel format of this buffer
  std::uint64_t frame_id = 0;             // the camera's frame counter (GigE: 16-bit block id unless extended ids)
  std::uint64_t device_timestamp_ns = 0;  // [ns] camera clock, 0 = the camera gives none
  std::uint64_t system_timestamp_ns = 0;  // [ns] host_time_ns() clock at reception, 0 = none
};

// Totals since start_stream, as the stream counts them.
struct StreamStatistics {
  std::uint64_t completed = 0;
  std::uint64_t failed = 0;    // buffers closed with a status other than success
  std::uint64_t underrun = 0;  // frames dropped because no input buffer was free
};

// What the camera reports back after configuration (fixed size: the health
// and settings structs are copied across threads).
struct CameraSettings {
  std::array<char, 64> vendor{}, model{}, serial{}, device_id{};
  std::array<char, 32> pixel_format{};    // GenICam entry in use, e.g. "BayerRG8"
  std::array<char, 16> trigger_source{};  // "" in free mode
  std::uint32_t pfnc = 0;
  std::uint32_t width = 0, height = 0;    // [px]
  std::uint32_t payload_bytes = 0;        // [bytes] one buffer
  double exposure_us = 0;                 // [us]
  double gain = 0;                        // [dB] (or the camera's raw units when it only has GainRaw)
  double frame_rate_hz = 0;               // [Hz] 0 = not available
  bool trigger_on = false;
};

class CameraApi {
 public:
  virtual ~CameraApi() = default;

  // device: a dotted IPv4 address (GigE, opened by unicast, no discovery) or
  // an Aravis device id ("Aravis-Fake-GV01", "Basler-21234567", "Fake_1").
  virtual Status open(const std::string& device) = 0;
  virtual void close() = 0;  // stops a running stream first; safe when closed
  virtual bool is_open() const = 0;

  virtual Result<std::vector<std::string>> available_pixel_formats() = 0;
  virtual Status set_pixel_format(const std::string& genicam_name) = 0;
  virtual Status set_exposure_us(double exposure_us) = 0;  // turns auto exposure off
  virtual Status set_gain_db(double gain_db) = 0;          // turns auto gain off
  virtual Status set_frame_rate(double fps) = 0;
  virtual Status set_trigger(TriggerMode mode) = 0;
  virtual Result<CameraSettings> read_settings() = 0;

  // Allocates `buffers` buffers of the current payload size, queues them
  // and starts continuous acquisition.
  virtual Status start_stream(std::size_t buffers) = 0;
  virtual void stop_stream() = 0;

  // Waits up to timeout_ms for a filled buffer; false on timeout.
  virtual bool pop(StreamFrame& out, int timeout_ms) = 0;
  virtual void release() = 0;
  virtual StreamStatistics statistics() const = 0;
  virtual Status software_trigger() = 0;
  virtual bool device_lost() const = 0;
  // The clock of StreamFrame::system_timestamp_ns, read now (Aravis:
  // CLOCK_REALTIME in microseconds x 1000).
  virtual std::uint64_t host_time_ns() const = 0;
  virtual const std::string& name() const = 0;
};

}  // namespace rivermap::drivers::aravis_camera
