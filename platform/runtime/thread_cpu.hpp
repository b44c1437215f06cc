// The calling thread's CPU time, for the runtimes' step accounting (summary
// and timing report only): what a step cost apart from the time it was
// preempted. Modules never read it.
#pragma once

#include <time.h>

#include <cstdint>

#include "platform/clock/clock.hpp"

namespace rivermap::runtime {

// [ns]; 0 if the clock cannot be read.
inline std::uint64_t thread_cpu_ns() {
  timespec ts{};
  if (::clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts) != 0) return 0;
  return static_cast<std::uint64_t>(ts.tv_sec) * static_cast<std::uint64_t>(kNsPerSecond) +
         static_cast<std::uint64_t>(ts.tv_nsec);
}

}  // namespace rivermap::runtime
