// The GPIO encoder driver of the spinning laser mount: the sweep motor's
// quadrature encoder (A, B, index) and the time-sync lines (the Hokuyo's
// 40 Hz sync output, the camera's 15 Hz strobe), all on one gpiochip.
//
// Lines: each configured line is requested for both-edge events through a
// LineSource (libgpiod 1.6 in flight, FakeLineSource in tests). Offsets of
// -1 are unused lines; A and B come together, the index needs them, and at
// least one line must be used.
// Output:
//  - msg::EncoderAngle, filled like tools/sim does: count since the last
//    index (x4), angle of that count in [0, 2pi) (NaN before the first
//    index), counts_per_rev, revolutions (index pulses seen), indexed, and
//    the angular velocity from the edge times (NaN while unknown, 0 while
//    stalled). timestamp_sample is the kernel time of the edge, timestamp
//    the publish time. Published at an accepted edge when publish_every_edges
//    edges have passed since the last message or publish_period_ms of edge
//    time has (either rule may be 0 = off; both 0 = every edge), at every
//    index edge, and once at the poll that detects a stall (stamped then).
//  - msg::SyncPulse per rising edge of the sync lines (SyncStamper).
//  - angle_at(t): the interpolated sweep angle at mission time t, for the
//    laser pipeline's LaserScan sweep angles (any thread).
// Time: kernel event times are CLOCK_MONOTONIC; mission = monotonic +
// offset, the offset read at start() as Clock::now_ns() against the
// source's monotonic clock (monotonic_to_mission_ns is the one conversion).
// Faults: bounces, missed edges, index errors, stalls and sync glitches are
// counted in DriverHealth (see QuadratureDecoder and SyncStamper); a stall
// or a failed poll sets fault and last_error. Source errors come back from
// poll_once() as the source's Status.
// Memory: everything is allocated in the constructor and start();
// poll_once() reads into a fixed buffer of kEventBuffer events and does not
// allocate (its error path builds a Status, which may).
// Threads: start(), poll_once()/run() and stop() on one thread (or stop()
// after run() returned); angle_at(), health(), clock_offset_ns(),
// set_expect_rotation() and request_stop() from any. Callbacks run on the
// polling thread, outside the driver's lock.
#pragma once

#include <array>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <string_view>

#include "drivers/gpio_encoder/line_source.hpp"
#include "drivers/gpio_encoder/quadrature_decoder.hpp"
#include "drivers/gpio_encoder/sync_stamper.hpp"
#include "encoder.h"
#include "platform/clock/clock.hpp"
#include "platform/config/config.hpp"
#include "platform/core/status.hpp"

namespace rivermap::drivers::gpio_encoder {

struct DriverConfig {
  std::string chip = "gpiochip0";  // gpiod_chip_open_lookup(): name, number, label or /dev path
  int line_a = -1;                 // line offsets on the chip; -1 = unused
  int line_b = -1;
  int line_index = -1;
  int line_laser_sync = -1;
  int line_camera_strobe = -1;
  DecoderConfig decoder;
  SyncConfig sync;
  int publish_every_edges = 0;                               // 0 = off
  std::int64_t publish_period_ns = 10 * static_cast<std::int64_t>(kNsPerMs);  // of edge time; 0 = off
  std::string consumer = "rivermap";                         // label of the line request
};

// The config section "gpio_encoder" (units in the keys). `uri`, when given,
// sets chip, lines and counts_per_rev (then those keys must not be given).
inline constexpr std::array<config::ParamSpec, 18> kDriverParams{{
    {.key = "uri", .type = config::ParamType::kString, .unit = "", .default_value = "",
     .description = "gpiod://CHIP?a=N&b=N&index=N&laser_sync=N&camera_strobe=N&cpr=N (instead of the keys below)"},
    {.key = "chip", .type = config::ParamType::kString, .unit = "", .default_value = "gpiochip0",
     .description = "GPIO chip: name, number, label or /dev path"},
    {.key = "line_a", .type = config::ParamType::kInt, .unit = "1", .default_value = "-1", .min = -1, .max = 65535,
     .description = "Encoder channel A line offset (-1 = unused)"},
    {.key = "line_b", .type = config::ParamType::kInt, .unit = "1", .default_value = "-1", .min = -1, .max = 65535,
     .description = "Encoder channel B line offset (-1 = unused)"},
    {.key = "line_index", .type = config::ParamType::kInt, .unit = "1", .default_value = "-1", .min = -1,
     .max = 65535, .description = "Encoder index line offset (-1 = unused)"},
    {.key = "line_laser_sync", .type = config::ParamType::kInt, .unit = "1", .default_value = "-1", .min = -1,
     .max = 65535, .description = "Laser sync output line offset (-1 = unused)"},
    {.key = "line_camera_strobe", .type = config::ParamType::kInt, .unit = "1", .default_value = "-1", .min = -1,
     .max = 65535, .description = "Camera strobe line offset (-1 = unused)"},
    {.key = "counts_per_rev", .type = config::ParamType::kInt, .unit = "ticks", .default_value = "4096", .min = 4,
     .max = 16777216, .description = "x4 quadrature counts per sweep revolution"},
    {.key = "debounce_ns", .type = config::ParamType::kInt, .unit = "ns", .default_value = "5000", .min = 0,
     .max = 10e6, .description = "A reversal edge within this of the edge it reverses is contact bounce"},
    {.key = "stall_timeout_ms", .type = config::ParamType::kInt, .unit = "ms", .default_value = "200", .min = 1,
     .max = 60000, .description = "No encoder motion for this long while rotation is expected = stalled"},
    {.key = "index_tolerance_counts", .type = config::ParamType::kInt, .unit = "ticks", .default_value = "1",
     .min = 0, .max = 1024, .description = "Count error at an index pulse above this is an index error"},
    {.key = "invert_direction", .type = config::ParamType::kBool, .unit = "", .default_value = "false",
     .description = "Forward is B leading A"},
    {.key = "expect_rotation", .type = config::ParamType::kBool, .unit = "", .default_value = "true",
     .description = "The sweep motor runs from start (arms stall detection)"},
    {.key = "publish_every_edges", .type = config::ParamType::kInt, .unit = "1", .default_value = "0", .min = 0,
     .max = 1e6, .description = "Publish an EncoderAngle every N accepted edges (0 = off)"},
    {.key = "publish_period_ms", .type = config::ParamType::kInt, .unit = "ms", .default_value = "10", .min = 0,
     .max = 1000, .description = "Publish an EncoderAngle at the first edge this long after the last (0 = off)"},
    {.key = "laser_sync_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "40",
     .min = 0, .max = 1000, .description = "Expected laser sync rate, for glitch counting (0 = unchecked)"},
    {.key = "camera_strobe_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "15",
     .min = 0, .max = 1000, .description = "Expected camera strobe rate, for glitch counting (0 = unchecked)"},
    {.key = "sync_tolerance", .type = config::ParamType::kDouble, .unit = "1", .default_value = "0.25",
     .min = 0.01, .max = 0.99, .description = "A sync interval off the period by more than this fraction is a glitch"},
}};

// Parses gpiod://CHIP?a=N&b=N[&index=N][&laser_sync=N][&camera_strobe=N][&cpr=N]
// onto `base`: chip and the lines come from the URI (lines it leaves out are
// unused), cpr when given. Errors are kConfig naming the key: unknown keys,
// keys given twice or without a value, values that are not a line offset
// (0..65535) or a count (4..16777216), a without b, index without a/b, two
// keys on one line, no line at all.
Result<DriverConfig> parse_gpiod_uri(std::string_view uri, const DriverConfig& base = {});

// Checks the line set of a config (kConfig naming the gpio_encoder.* key).
Status validate_config(const DriverConfig& config);

// mission = monotonic + offset (wrap-around arithmetic, as SteadyClock): the
// one conversion of kernel edge times onto the mission clock.
constexpr TimeNs monotonic_to_mission_ns(std::uint64_t monotonic_ns, std::int64_t offset_ns) {
  return monotonic_ns + static_cast<TimeNs>(offset_ns);
}
// offset = mission - monotonic: the mission clock read between two readings
// of the source's monotonic clock, against their midpoint.
std::int64_t measure_clock_offset_ns(const Clock& mission, const LineSource& source);

struct DriverHealth {
  std::uint64_t events = 0;               // line events read
  std::uint64_t edges = 0;                // of those, on A or B
  std::uint64_t steps = 0;                // legal single-line transitions (bounce pairs included)
  std::uint64_t illegal_transitions = 0;  // missed edges
  std::uint64_t corrected_cycles = 0;     // missed edges repaired by +-4 counts
  std::uint64_t bounces_filtered = 0;
  std::uint64_t index_pulses = 0;
  std::uint64_t index_errors = 0;
  std::int32_t last_index_error_counts = 0;
  std::uint64_t stalls = 0;
  bool stalled = false;
  std::uint64_t laser_pulses = 0;
  std::uint64_t camera_pulses = 0;
  std::uint64_t laser_glitches = 0;
  std::uint64_t camera_glitches = 0;
  std::uint64_t glitches = 0;             // laser + camera
  std::uint64_t angles_published = 0;
  std::uint64_t foreign_events = 0;       // on a line the config does not use
  std::uint64_t full_reads = 0;           // reads that filled the event buffer (more were pending)
  std::uint64_t source_errors = 0;
  std::int64_t clock_offset_ns = 0;       // mission - monotonic
  bool fault = false;                     // stalled, or the last poll failed
  std::array<char, 200> last_error{};     // NUL-terminated
  std::string_view last_error_text() const { return std::string_view(last_error.data()); }
};

class GpioEncoderDriver {
 public:
  static constexpr std::size_t kEventBuffer = 256;
  using AngleCallback = std::function<void(const msg::EncoderAngle&)>;
  using SyncCallback = std::function<void(const msg::SyncPulse&)>;

  // The source and clock must outlive the driver. Callbacks may be empty.
  GpioEncoderDriver(const DriverConfig& config, LineSource& source, const Clock& clock, AngleCallback on_angle,
                    SyncCallback on_sync);
  ~GpioEncoderDriver();
  GpioEncoderDriver(const GpioEncoderDriver&) = delete;
  GpioEncoderDriver& operator=(const GpioEncoderDriver&) = delete;

  // Reads config section "gpio_encoder" into a DriverConfig (validated).
  // lines_required = false: the lines come from elsewhere (`rivermap fly`'s
  // fly.encoder URI), so a section that names none is accepted.
  static Result<DriverConfig> config_from(const config::Config& cfg, bool lines_required = true);

  // Opens the chip, requests the lines, reads their levels, measures the
  // clock offset and starts the decoder.
  Status start();
  // Waits at most timeout_ms for events and handles all that are pending
  // (up to kEventBuffer), then checks for a stall. No allocation.
  Status poll_once(int timeout_ms);
  // Loops poll_once until request_stop() (after a failed poll it waits
  // 100 ms), then closes the source.
  void run();
  void request_stop();
  void stop();

  // The sweep angle at mission time t_ns in [0, 2pi), NaN before the first index.
  double angle_at(TimeNs t_ns) const;
  // The motor commanded on/off: arms/disarms stall detection.
  void set_expect_rotation(bool expect);

  DriverHealth health() const;
  bool started() const { return started_.load(); }
  std::int64_t clock_offset_ns() const;
  const DriverConfig& config() const { return config_; }

 private:
  void handle(const LineEvent& e, bool& angle_due, bool& sync_due);
  void fill_angle(TimeNs t_sample_ns);
  void set_error(std::string_view text);

  DriverConfig config_;
  LineSource& source_;
  const Clock& clock_;
  AngleCallback on_angle_;
  SyncCallback on_sync_;

  std::array<LineEvent, kEventBuffer> events_{};
  std::array<unsigned, LineSource::kMaxLines> offsets_{};
  std::size_t offset_count_ = 0;
  std::int64_t offset_ns_ = 0;
  std::atomic<bool> started_{false};

  mutable std::mutex mu_;  // decoder, stamper, health
  QuadratureDecoder decoder_;
  SyncStamper stamper_;
  msg::EncoderAngle angle_msg_;
  msg::SyncPulse sync_msg_;
  std::uint64_t edges_since_publish_ = 0;
  bool published_ = false;
  TimeNs last_publish_sample_ns_ = 0;
  DriverHealth health_;

  std::atomic<bool> stop_{false};
  std::mutex wait_mu_;
  std::condition_variable wait_cv_;
};

}  // namespace rivermap::drivers::gpio_encoder
