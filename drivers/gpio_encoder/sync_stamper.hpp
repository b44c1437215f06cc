// Sync pulses from the laser's sync output (40 Hz) and the camera's strobe
// (15 Hz) on GPIO lines, as msg::SyncPulse. Pure: edges in, messages out.
//
// A pulse is a rising edge; falling edges are ignored. pulse_seq counts the
// pulses of that line since start (the first is 0, as tools/sim numbers
// them). A pulse whose interval from the previous one on its line differs
// from the expected period by more than tolerance x period (early: noise;
// late: a lost pulse), or does not advance in time, is a glitch: counted,
// and still published (consumers pick pulses by time; the count says how
// trustworthy the line is). A rate of 0 disables the check.
#pragma once

#include <array>
#include <cstdint>
#include <mutex>

#include "encoder.h"
#include "platform/clock/clock.hpp"

namespace rivermap::drivers::gpio_encoder {

struct SyncConfig {
  double laser_rate_hz = 40.0;   // [Hz] expected laser sync rate; 0 = unchecked
  double camera_rate_hz = 15.0;  // [Hz] expected camera strobe rate; 0 = unchecked
  double tolerance = 0.25;       // [1] allowed |interval - period| / period
};

struct SyncCounters {
  std::uint64_t pulses = 0;
  std::uint64_t glitches = 0;
  std::uint64_t last_interval_ns = 0;  // [ns] between the last two pulses
};

class SyncStamper {
 public:
  explicit SyncStamper(const SyncConfig& config);

  // Forgets the previous pulses and restarts the sequence numbers.
  void reset();
  // An edge on the line of `source` (SYNC_SOURCE_LASER or _CAMERA) at
  // mission time t_ns. On a pulse fills `out` (publish time publish_ns) and
  // returns true.
  bool on_edge(msg::SyncSource source, bool rising, TimeNs t_ns, TimeNs publish_ns, msg::SyncPulse& out);

  const SyncCounters& counters(msg::SyncSource source) const;
  std::uint64_t glitches() const { return lines_[0].counters.glitches + lines_[1].counters.glitches; }

 private:
  struct Line {
    std::uint64_t period_ns = 0;   // 0 = unchecked
    std::uint64_t allowed_ns = 0;  // |interval - period| above this = glitch
    bool have_last = false;
    TimeNs last_ns = 0;
    std::uint32_t seq = 0;
    SyncCounters counters;
  };
  static int slot(msg::SyncSource source);

  std::array<Line, 2> lines_{};
  SyncCounters none_{};
};

// Re-stamps a capture from the sync line of its sensor: the camera's strobe
// marks the exposure (the paper's microcontroller did this), so a frame
// whose driver stamp lies within `tolerance_ns` of a strobe (+ the fixed
// offset strobe -> mid-exposure) takes the strobe's time; otherwise it keeps
// its stamp and the miss is counted. Pulses arrive on the GPIO thread and
// frames on the camera's: the ring is guarded. Fixed memory (kRing pulses).
class PulseMatcher {
 public:
  static constexpr std::size_t kRing = 16;
  PulseMatcher(std::int64_t offset_ns, std::int64_t tolerance_ns) : offset_ns_(offset_ns), tolerance_ns_(tolerance_ns) {}
  void on_pulse(TimeNs t_ns);
  // The corrected stamp of a capture stamped `t_ns` by its driver.
  TimeNs correct(TimeNs t_ns);
  std::uint64_t matched() const;
  std::uint64_t missed() const;

 private:
  mutable std::mutex mu_;
  std::array<TimeNs, kRing> ring_{};
  std::size_t count_ = 0, next_ = 0;
  std::int64_t offset_ns_, tolerance_ns_;
  std::uint64_t matched_ = 0, missed_ = 0;
};

}  // namespace rivermap::drivers::gpio_encoder
