// The one mission clock. Every timestamp in rivermap is nanoseconds on it.
// Modules get a Clock& from their context and never read the OS clock: in
// flight the runtime gives them SteadyClock, in replay and tests the
// scheduler's SimClock, so the same module code runs in both.
#pragma once

#include <atomic>
#include <cstdint>

namespace rivermap {

using TimeNs = std::uint64_t;  // [ns] on the mission clock

inline constexpr TimeNs kNsPerSecond = 1'000'000'000ULL;
inline constexpr TimeNs kNsPerMs = 1'000'000ULL;

class Clock {
 public:
  virtual ~Clock() = default;
  virtual TimeNs now_ns() const = 0;
};

// Flight clock: CLOCK_MONOTONIC, shifted by a fixed offset. By default it
// reads CLOCK_MONOTONIC itself; a real-time replay starts it at the
// recording's first log time, so recorded stamps and the clock agree.
// Drivers map sensor clocks onto this one.
class SteadyClock final : public Clock {
 public:
  SteadyClock() = default;
  // The clock reads mission_now_ns at construction and then advances with
  // CLOCK_MONOTONIC.
  explicit SteadyClock(TimeNs mission_now_ns);
  // Reads mission_now_ns from now on. Only while no other thread reads the
  // clock: a flight session sets it after configuring (which can take
  // seconds), just before the module threads start.
  void reset(TimeNs mission_now_ns);
  TimeNs now_ns() const override;
  // Blocks the calling thread until the clock reads at least t_ns.
  void sleep_until(TimeNs t_ns) const;
  // The CLOCK_MONOTONIC reading at which this clock reads t_ns.
  TimeNs to_monotonic_ns(TimeNs t_ns) const { return t_ns - offset_ns_; }

 private:
  TimeNs offset_ns_ = 0;  // mission = monotonic + offset (unsigned wrap-around arithmetic)
};

// Replay and test clock: time moves only when the scheduler sets it.
class SimClock final : public Clock {
 public:
  TimeNs now_ns() const override { return now_.load(std::memory_order_acquire); }
  void set(TimeNs t_ns) { now_.store(t_ns, std::memory_order_release); }

 private:
  std::atomic<TimeNs> now_{0};
};

}  // namespace rivermap
