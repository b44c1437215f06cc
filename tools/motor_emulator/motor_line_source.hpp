// A device emulator for the GPIO seam: the sweep motor of the spinning mount
// turning at a constant rate, as edges on its encoder lines (A, B, index),
// plus the laser's 40 Hz sync output and the camera's 15 Hz strobe, all on
// CLOCK_MONOTONIC in real time. It stands in for the gpiochip when
// `rivermap fly` or a demo runs on a machine without one (URI
// gpiod+sim://...), as the SCIP emulator stands in for the Hokuyo.
//
// Quadrature, forward (A leads B): count k (x4) is at t0 + k / (cpr * rev_hz);
// k % 4 == 0 A rises, 1 B rises, 2 A falls, 3 B falls. The index rises at
// every count that is a multiple of cpr and falls a quarter count later.
// Sync lines rise at t0 + n / rate and fall kPulseWidthNs later.
// stall_after_s > 0: the motor stops then (no more encoder edges; the sync
// lines go on), for the stall fault.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>

#include "drivers/gpio_encoder/gpio_encoder_driver.hpp"
#include "drivers/gpio_encoder/line_source.hpp"

namespace rivermap::tools::motor_emulator {

namespace gpio = drivers::gpio_encoder;

struct MotorConfig {
  int line_a = 0, line_b = 1, line_index = 2;  // -1 = absent
  int line_laser_sync = -1, line_camera_strobe = -1;
  std::uint32_t counts_per_rev = 4096;         // [ticks] x4
  double rev_hz = 1.0;                         // [Hz] sweep rate (the paper's mount: 1 Hz)
  double laser_sync_hz = 40.0;                 // [Hz]
  double camera_strobe_hz = 15.0;              // [Hz]
  double stall_after_s = 0.0;                  // [s] 0 = never
};

// gpiod+sim://?a=N&b=N&index=N&laser_sync=N&camera_strobe=N&cpr=N&rev_hz=F&stall_after_s=F
// (every key optional; the defaults above). kInvalidArgument naming the key.
Result<MotorConfig> parse_motor_uri(std::string_view uri);

// The encoder driver's config for these lines (other keys at their defaults, or from base).
gpio::DriverConfig driver_config(const MotorConfig& motor, const gpio::DriverConfig& base = {});

class MotorLineSource final : public gpio::LineSource {
 public:
  static constexpr std::uint64_t kPulseWidthNs = 1'000'000;  // sync pulses: 1 ms high

  explicit MotorLineSource(const MotorConfig& config, std::string name = "motor-emulator");

  Status open() override;
  Status request(std::span<const unsigned> offsets, std::string_view consumer) override;
  Result<gpio::WaitResult> wait(int timeout_ms) override;
  Result<std::size_t> read(std::span<gpio::LineEvent> out) override;
  Result<int> level(unsigned offset) override;
  std::uint64_t monotonic_now_ns() const override;
  void close() override { open_ = false; }
  bool is_open() const override { return open_; }
  const std::string& name() const override { return name_; }

  // The true sweep angle [rad, [0, 2pi)) at a CLOCK_MONOTONIC time (for tests).
  double true_angle_rad(std::uint64_t monotonic_ns) const;
  std::uint64_t epoch_ns() const { return t0_ns_; }

 private:
  // One generator per line kind: the time of its next event and what it is.
  enum Gen : std::size_t { kQuad, kIndex, kLaser, kCamera, kGens };
  struct Next {
    std::uint64_t t_ns = 0;
    unsigned offset = 0;
    gpio::Edge edge = gpio::Edge::kRising;
    bool active = false;
  };
  void advance(Gen g);
  bool requested(int offset) const;
  std::size_t earliest() const;

  MotorConfig config_;
  std::string name_;
  bool open_ = false;
  std::uint64_t t0_ns_ = 0;
  double count_period_ns_ = 0;
  std::uint64_t stall_ns_ = 0;  // absolute; 0 = never
  std::array<Next, kGens> next_{};
  std::uint64_t quad_k_ = 0, index_n_ = 0, laser_n_ = 0, camera_n_ = 0;
  std::array<int, gpio::LineSource::kMaxLines> req_{};
  std::size_t req_count_ = 0;
  std::array<int, 5> levels_{};  // a, b, index, laser, camera
};

}  // namespace rivermap::tools::motor_emulator
