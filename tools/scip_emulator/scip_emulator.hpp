// A Hokuyo UTM-30LX emulator speaking SCIP 2.0 over a pty (posix_openpt)
// and/or TCP on 127.0.0.1, for the driver's tests and for bench work without
// the sensor. Scans come from a synthetic room (room_range_mm), so decoded
// values are known exactly, or from a recording (the simulator's or a real
// one): its laser scans are played in order, looping, one per 25 ms. Its clock is CLOCK_MONOTONIC: the 24-bit ms
// counter reads start_time_ms at epoch_ns().
//
// Fault injection (each counted from the start of streaming on a link):
//   bad_checksum_every_n_lines  every Nth summed line of a scan reply gets a wrong sum
//   truncate_every_n_scans      every Nth scan ends (empty line) after kTruncatedDataLines data lines
//   stall_after_scans/stall_ms  once, after N scans, the device freezes (no reads, no writes) for T ms
//   disconnect_after_scans      once, after N scans, the TCP client is closed (pty: not applied)
//   timestamp_wrap              the counter starts kWrapLeadMs before 2^24
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "drivers/hokuyo/scip.hpp"
#include "platform/core/status.hpp"

namespace rivermap::tools::scip_emulator {

using TimeNs = std::uint64_t;  // [ns] CLOCK_MONOTONIC

inline constexpr TimeNs kScanPeriodNs = 25'000'000;  // 40 Hz
inline constexpr std::uint32_t kWrapLeadMs = 500;
inline constexpr std::size_t kTruncatedDataLines = 10;

struct Faults {
  std::uint32_t bad_checksum_every_n_lines = 0;
  std::uint32_t truncate_every_n_scans = 0;
  std::uint32_t stall_after_scans = 0;
  std::uint32_t stall_ms = 0;
  std::uint32_t disconnect_after_scans = 0;
  bool timestamp_wrap = false;
};

// Laser scans of a recording in the wire's units: per step, mm or an
// error code (+inf = code 1 "no object in the range", NaN = code 5 "other").
struct RecordedScans {
  std::vector<std::array<std::uint32_t, drivers::hokuyo::scip::kMaxSteps>> ranges_mm;
  std::vector<std::array<std::uint32_t, drivers::hokuyo::scip::kMaxSteps>> intensities;  // 0 where not recorded
};
inline constexpr std::uint32_t kOtherErrorCode = 5;
inline constexpr std::uint32_t kMaxRangeCodeMm = 65'000;  // beyond the UTM-30LX's 60 m reach: clamped
// A scan's range [m] on the wire.
std::uint32_t range_code_mm(float range_m);
// Reads up to max_scans laser scans (rt/sensors/laser_scan) of an MCAP file.
Result<std::shared_ptr<const RecordedScans>> load_recorded_scans(const std::string& mcap_path, std::size_t max_scans);

struct EmulatorConfig {
  bool pty = true;
  bool tcp = false;
  std::uint16_t tcp_port = 0;  // 0 = ephemeral
  std::uint32_t start_time_ms = 0;
  Faults faults;
  std::shared_ptr<const RecordedScans> recording;  // null = the synthetic room
};

// The synthetic room: the sensor at (0.5, 0.25) m in an 8 x 6 m box centred
// on the origin, step 540 looking along +x; steps 1000..1009 see an open
// window (error code 1: no return).
std::uint32_t room_range_mm(std::uint32_t step);
std::uint32_t room_intensity(std::uint32_t step);

TimeNs monotonic_ns();

// The protocol engine of one link: host bytes in, reply bytes out.
class ScipDevice {
 public:
  ScipDevice(const Faults& faults, TimeNs epoch_ns, std::uint32_t start_time_ms,
             std::shared_ptr<const RecordedScans> recording = nullptr);
  void input(std::string_view bytes, TimeNs now, std::string& out);
  // Appends the scans completed by `now` while streaming.
  void tick(TimeNs now, std::string& out);
  // A new host: streaming and adjust mode end.
  void reset_session();
  std::uint32_t sensor_ms(TimeNs now) const;
  bool stalled(TimeNs now) const { return now < stall_until_ns_; }
  bool take_disconnect() { return std::exchange(disconnect_now_, false); }
  std::uint64_t scans_sent() const { return scans_sent_; }

 private:
  void command(std::string_view line, TimeNs now, std::string& out);
  void scan(TimeNs start_ns, std::string& out);

  Faults faults_;
  std::shared_ptr<const RecordedScans> recording_;
  TimeNs epoch_ns_;
  std::uint32_t start_time_ms_;
  drivers::hokuyo::scip::LineParser parser_;
  bool adjust_mode_ = false;
  bool streaming_ = false;
  drivers::hokuyo::scip::ScanRequest request_;
  std::string request_tail_;  // ";string" of the MD command, echoed back
  std::uint32_t remaining_ = 0;
  TimeNs next_scan_start_ns_ = 0;
  std::uint64_t scans_sent_ = 0;
  std::uint64_t summed_lines_ = 0;
  bool stall_done_ = false, disconnect_done_ = false, disconnect_now_ = false;
  TimeNs stall_until_ns_ = 0;
};

class Emulator {
 public:
  static Result<std::unique_ptr<Emulator>> start(const EmulatorConfig& config);
  ~Emulator();
  void stop();
  const std::string& pty_path() const { return pty_path_; }
  std::uint16_t tcp_port() const { return tcp_port_; }
  // CLOCK_MONOTONIC at which the sensor counter read start_time_ms().
  TimeNs epoch_ns() const { return epoch_ns_; }
  std::uint32_t start_time_ms() const { return start_time_ms_; }
  std::uint64_t scans_sent() const { return scans_sent_.load(); }
  std::uint64_t tcp_connections() const { return tcp_connections_.load(); }

 private:
  Emulator() = default;
  void loop();

  EmulatorConfig config_;
  TimeNs epoch_ns_ = 0;
  std::uint32_t start_time_ms_ = 0;
  std::string pty_path_;
  std::uint16_t tcp_port_ = 0;
  int pty_master_ = -1, pty_keep_slave_ = -1, listen_fd_ = -1;
  std::atomic<bool> stop_{false};
  std::atomic<std::uint64_t> scans_sent_{0}, tcp_connections_{0};
  std::thread thread_;
};

}  // namespace rivermap::tools::scip_emulator
