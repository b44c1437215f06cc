#include "platform/clock/clock.hpp"

#include <cerrno>
#include <ctime>

namespace rivermap {

// The only place in rivermap that reads the OS clock.
TimeNs SteadyClock::now_ns() const {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<TimeNs>(ts.tv_sec) * kNsPerSecond + static_cast<TimeNs>(ts.tv_nsec);
}

void SteadyClock::sleep_until(TimeNs t_ns) const {
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(t_ns / kNsPerSecond);
  ts.tv_nsec = static_cast<long>(t_ns % kNsPerSecond);
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

}  // namespace rivermap
