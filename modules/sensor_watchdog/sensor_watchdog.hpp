// sensor_watchdog: watches every raw sensor stream for silence, rate loss
// and bad time stamps, and reports each fault in its health with a severity.
//
// Inputs   rt/sensors/laser_scan, rt/sensors/sweep_encoder, rt/sensors/imu,
//          rt/sensors/gps, rt/sensors/altimeter (any subset may be absent
//          from a mission; a stream is watched once it has been seen).
// Outputs  none of its own: faults go out in rt/system/health (published by
//          the runtime for this module), which the safety module and the
//          operator read. Fault codes: see FaultCode below.
// Rate     check timer at check_rate_hz (default 10 Hz); input callbacks at
//          the sensors' rates.
// Frame    none (time only).
// Memory   fixed tables of kStreams entries; budget 128 KiB, counting
//          everything configure() requests: its config section and the
//          runtime's subscription rings (two laser scans of ~17 KB reserved,
//          plus a decode buffer per topic). Measured: 85,704 bytes.
//
// A stream is stale when no message arrived for stale_factor / rate_hz
// seconds of mission time; it is back when a message arrives. GPS is allowed
// longer gaps (outages under canopy are normal): it is reported as a warning,
// the others as errors. A timestamp_sample that goes backwards, or that lies
// ahead of the mission clock by more than future_tolerance_s, is a fault of
// that stream and the message is counted as bad.
#pragma once

#include <array>
#include <cstdint>

#include "platform/runtime/module.hpp"

namespace rivermap::modules {

class SensorWatchdog final : public runtime::Module {
 public:
  enum Stream : std::uint8_t { kLaser, kEncoder, kImu, kGps, kAltimeter, kStreams };
  // Fault codes: base + stream index.
  static constexpr std::uint16_t kFaultStale = 100;
  static constexpr std::uint16_t kFaultTimeBackwards = 200;
  static constexpr std::uint16_t kFaultTimeFuture = 300;
  static constexpr std::uint16_t fault_code(std::uint16_t base, Stream s) {
    return static_cast<std::uint16_t>(base + static_cast<std::uint16_t>(s));
  }

  static constexpr std::array<config::ParamSpec, 8> kParams{{
      {.key = "check_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "10",
       .min = 1, .max = 100, .description = "how often staleness is checked"},
      {.key = "stale_factor", .type = config::ParamType::kDouble, .unit = "1", .default_value = "5",
       .min = 1.5, .max = 100, .description = "a stream is stale after this many nominal periods of silence"},
      {.key = "laser_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "40",
       .min = 1, .max = 100, .description = "nominal laser scan rate"},
      {.key = "encoder_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "80",
       .min = 1, .max = 10000, .description = "nominal sweep encoder reading rate (start and end of each scan)"},
      {.key = "imu_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "100",
       .min = 1, .max = 2000, .description = "nominal IMU rate"},
      {.key = "gps_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "1",
       .min = 0.05, .max = 20, .description = "nominal GPS fix rate"},
      {.key = "altimeter_rate_hz", .type = config::ParamType::kDouble, .unit = "Hz", .default_value = "20",
       .min = 1, .max = 200, .description = "nominal altimeter rate"},
      {.key = "future_tolerance_s", .type = config::ParamType::kDouble, .unit = "s", .default_value = "0.05",
       .min = 0, .max = 10, .description = "how far a capture stamp may lead the mission clock"},
  }};

  struct StreamState {
    TimeNs stale_after_ns = 0;   // [ns] silence that makes the stream stale
    TimeNs last_sample_ns = 0;   // [ns] newest timestamp_sample
    TimeNs last_arrival_ns = 0;  // [ns] mission clock at the newest arrival; 0 = never seen
    std::uint64_t messages = 0;
    std::uint64_t bad_stamps = 0;
    bool stale = false;
  };

  runtime::ModuleSpec spec() const override {
    return {.name = "sensor_watchdog", .thread = runtime::ThreadClass::kSafety, .memory_budget_bytes = 128 * 1024};
  }
  Status configure(runtime::ModuleContext& ctx) override;

  const StreamState& stream(Stream s) const { return streams_[s]; }
  std::uint32_t stale_streams() const;

 private:
  void on_sample(Stream s, TimeNs sample_ns);
  void check(TimeNs now_ns);

  runtime::ModuleContext* ctx_ = nullptr;
  std::array<StreamState, kStreams> streams_{};
  TimeNs future_tolerance_ns_ = 0;
};

}  // namespace rivermap::modules
