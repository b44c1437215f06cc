#include "platform/clock/clock.hpp"

#include <cerrno>
#include <ctime>

namespace rivermap {

namespace {
// The only place in rivermap that reads the OS clock.
TimeNs monotonic_ns() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<TimeNs>(ts.tv_sec) * kNsPerSecond + static_cast<TimeNs>(ts.tv_nsec);
}
}  // namespace

SteadyClock::SteadyClock(TimeNs mission_now_ns) : offset_ns_(mission_now_ns - monotonic_ns()) {}

void SteadyClock::reset(TimeNs mission_now_ns) { offset_ns_ = mission_now_ns - monotonic_ns(); }

TimeNs SteadyClock::now_ns() const { return monotonic_ns() + offset_ns_; }

void SteadyClock::sleep_until(TimeNs t_ns) const {
  const TimeNs mono = to_monotonic_ns(t_ns);
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(mono / kNsPerSecond);
  ts.tv_nsec = static_cast<long>(mono % kNsPerSecond);
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

}  // namespace rivermap
