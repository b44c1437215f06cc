// The Hokuyo UTM-30LX driver (SCIP 2.0) for the spinning laser mount.
//
// Connect: open the transport, QT (stop any stream left running), SCIP2.0,
// VV/PP/II (the PP geometry must be the UTM-30LX's), clock sync (TM0, TM1 x
// N, TM2), then continuous MD (or ME with intensities).
// Output: one msg::LaserScan per scan, filled like tools/sim does (mirror
// angles -135..+135 deg in 0.25 deg, 25 ms/1440 per step, 25 ms period,
// 0.1/30 m limits, sweep angles NaN: the encoder stage fills them), handed
// to the callback on the driver's thread. No heap allocation in the read loop.
// Time: the scan's 24-bit ms counter is unwrapped and mapped to the mission
// clock: offset from TM (median of t_mid - laser_ts), drift from the
// minimum of (arrival - sensor time) over windows of the scan stream; with
// a GPIO sync pulse configured, the scan starts at the pulse nearest the
// predicted start.
// Recovery: checksum errors, malformed/truncated frames drop the scan and
// resync on the next reply; a read timeout or a vanished device closes the
// transport and reconnects with bounded exponential backoff; every case is
// counted in DriverHealth. stop() sends QT and RS.
#pragma once

#include <array>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string_view>

#include "drivers/hokuyo/scip.hpp"
#include "drivers/hokuyo/transport.hpp"
#include "laser_scan.h"
#include "platform/clock/clock.hpp"
#include "platform/config/config.hpp"
#include "platform/core/status.hpp"

namespace rivermap::drivers::hokuyo {

struct DriverConfig {
  bool intensity = false;              // ME instead of MD
  int read_timeout_ms = 250;           // no byte for this long while streaming = timeout (10 scans)
  int command_timeout_ms = 500;        // handshake reply deadline
  int backoff_initial_ms = 50;
  int backoff_max_ms = 2000;
  int tm_samples = 8;                  // TM1 requests per clock sync
  int tm_max_rtt_ms = 50;              // TM1 round trips longer than this are not used
  bool use_sync_pulse = false;         // take scan start times from set_sync_pulse()
  std::int64_t sync_pulse_offset_ns = 0;  // pulse time - scan start
  std::int64_t sync_pulse_tolerance_ns = 10 * static_cast<std::int64_t>(kNsPerMs);
  int drift_window_scans = 200;        // 5 s windows for the drift minimum
};

// The config section "hokuyo" (units in the keys).
inline constexpr std::array<config::ParamSpec, 6> kDriverParams{{
    {.key = "intensity", .type = config::ParamType::kBool, .unit = "", .default_value = "false",
     .description = "Stream ME (range + intensity) instead of MD"},
    {.key = "read_timeout_ms", .type = config::ParamType::kInt, .unit = "ms", .default_value = "250", .min = 30,
     .max = 10000, .description = "Silence while streaming that counts as a timeout and reconnects"},
    {.key = "command_timeout_ms", .type = config::ParamType::kInt, .unit = "ms", .default_value = "500", .min = 30,
     .max = 10000, .description = "Deadline of a handshake reply"},
    {.key = "backoff_max_ms", .type = config::ParamType::kInt, .unit = "ms", .default_value = "2000", .min = 10,
     .max = 60000, .description = "Longest wait between reconnect attempts"},
    {.key = "use_sync_pulse", .type = config::ParamType::kBool, .unit = "", .default_value = "false",
     .description = "Stamp scans with the GPIO sync pulse nearest the predicted start"},
    {.key = "sync_pulse_offset_ns", .type = config::ParamType::kInt, .unit = "ns", .default_value = "0", .min = -25e6,
     .max = 25e6, .description = "Sync pulse time minus scan start"},
}};

enum class ErrorKind : std::uint8_t { kChecksum, kMalformed, kTruncated, kTimeout, kDisconnect, kDevice, kHandshake, kCount };
const char* error_kind_name(ErrorKind k);

struct DriverHealth {
  std::uint64_t scans = 0;
  std::array<std::uint64_t, static_cast<std::size_t>(ErrorKind::kCount)> errors{};
  std::uint64_t connects = 0;          // successful handshakes
  std::uint64_t connect_failures = 0;
  std::uint64_t timestamp_wraps = 0;
  std::uint64_t sync_pulses_used = 0;
  std::uint64_t sync_pulses_missed = 0;
  std::uint16_t last_device_status = 0;  // 2-char status as a number ("0E" = 0x0E...), 0 = none
  double clock_offset_ms = 0;          // mission - sensor at the last sync
  double drift_ppm = 0;
  std::array<char, 200> last_error{};  // NUL-terminated
  std::uint64_t count(ErrorKind k) const { return errors[static_cast<std::size_t>(k)]; }
  std::string_view last_error_text() const { return std::string_view(last_error.data()); }
};

// Sensor ms counter -> mission clock. Pure: tests drive it directly.
class ClockMapper {
 public:
  static constexpr std::int64_t kWrapMs = std::int64_t{1} << 24;  // 4.66 h
  static constexpr double kMaxDriftPpm = 500;                     // beyond any crystal: reject
  static constexpr std::size_t kWindows = 16;

  // Unwraps a 24-bit reading relative to the previous one (a step back of
  // less than half the range is jitter, not a wrap).
  std::int64_t unwrap(std::uint32_t raw_ms);
  // Sets mission = sensor_ms * 1e6 + offset_ns at sensor time `at_ms`; clears the drift estimate.
  void set_offset(std::int64_t offset_ns, std::int64_t at_ms);
  // Feeds (sensor start, arrival) of a scan for the drift estimate.
  void observe(std::int64_t sensor_ms, TimeNs arrival_ns, int window_scans);
  TimeNs to_mission(std::int64_t sensor_ms) const;
  void reset();
  double drift_ppm() const { return drift_ppm_; }
  std::int64_t offset_ns() const { return offset_ns_; }
  std::uint64_t wraps() const { return wraps_; }

 private:
  bool have_last_ = false;
  std::int64_t last_ms_ = 0;
  std::uint64_t wraps_ = 0;
  std::int64_t offset_ns_ = 0;
  std::int64_t ref_ms_ = 0;
  double drift_ppm_ = 0;
  // Window minima of (arrival - sensor_ms * 1e6).
  std::array<std::int64_t, kWindows> win_ms_{};
  std::array<std::int64_t, kWindows> win_min_ns_{};
  std::size_t win_count_ = 0;
  std::int64_t cur_min_ns_ = 0;
  std::int64_t cur_first_ms_ = 0;
  int cur_n_ = 0;
};

// What the handshake learned.
struct DeviceInfo {
  std::array<char, 64> vendor{}, product{}, firmware{}, protocol{}, serial{};
  std::uint32_t amin = 0, amax = 0, ares = 0, afrt = 0, scan_rpm = 0;
};

class HokuyoDriver {
 public:
  using ScanCallback = std::function<void(const msg::LaserScan&)>;

  // The transport and clock must outlive the driver. Allocates everything here.
  HokuyoDriver(const DriverConfig& config, Transport& transport, const Clock& clock, ScanCallback on_scan);
  ~HokuyoDriver();
  HokuyoDriver(const HokuyoDriver&) = delete;
  HokuyoDriver& operator=(const HokuyoDriver&) = delete;

  // Reads config section "hokuyo" into a DriverConfig.
  static Result<DriverConfig> config_from(const config::Config& cfg);

  // Open + handshake + clock sync + start streaming (one attempt).
  Status connect();
  // One read and everything it completes, at most timeout_ms of waiting.
  // While disconnected: one reconnect attempt once the backoff has elapsed.
  // Returns false when stop was requested.
  bool poll_once(int timeout_ms);
  // Loops poll_once until request_stop(); then QT, RS and close.
  void run();
  void request_stop();
  // QT + RS and close (from the driver's thread, or after run() returned).
  void stop();

  // GPIO sync pulse on the mission clock (any thread).
  void set_sync_pulse(TimeNs t_ns);

  DriverHealth health() const;
  DeviceInfo device_info() const;
  bool connected() const { return streaming_; }

 private:
  struct Exchange;
  Status command(std::string_view cmd, TimeNs* t_done = nullptr);
  Status handshake();
  Status sync_clock();
  void handle_bytes(std::string_view bytes, TimeNs arrival_ns);
  void handle_reply(const scip::Reply& reply, TimeNs arrival_ns);
  void count_error(ErrorKind kind, std::string_view text);
  void disconnect(ErrorKind kind, std::string_view text);
  TimeNs stamp(std::int64_t sensor_ms);
  bool backoff_wait(int ms);

  DriverConfig config_;
  Transport& transport_;
  const Clock& clock_;
  ScanCallback on_scan_;

  scip::LineParser parser_;
  scip::ReplyAssembler assembler_;
  scip::ScanData scan_data_;
  msg::LaserScan msg_;
  std::array<char, 4096> read_buf_{};
  ClockMapper clock_map_;
  DeviceInfo info_;
  std::uint32_t scan_seq_ = 0;
  bool streaming_ = false;
  TimeNs last_byte_ns_ = 0;
  int backoff_ms_ = 0;
  TimeNs next_attempt_ns_ = 0;

  // Handshake replies: a copy of the last reply matching the command.
  bool want_reply_ = false;
  std::string_view want_echo_;
  bool got_reply_ = false;
  std::array<char, 2> got_status_{};
  std::array<std::array<char, scip::kMaxLineBytes>, 16> got_lines_{};
  std::array<std::size_t, 16> got_line_len_{};
  std::size_t got_line_count_ = 0;

  static constexpr std::size_t kPulseRing = 8;
  std::array<std::atomic<TimeNs>, kPulseRing> pulses_{};
  std::atomic<std::size_t> pulse_next_{0};

  mutable std::mutex health_mu_;
  DriverHealth health_;
  std::atomic<bool> stop_{false};
  std::mutex wait_mu_;
  std::condition_variable wait_cv_;
};

}  // namespace rivermap::drivers::hokuyo
