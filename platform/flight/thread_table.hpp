// The static thread table of flight mode: one deterministic thread per
// thread class, with its period, SCHED_FIFO priority, CPU and stack.
//
// Priorities: safety > estimation > system > perception > mapping, so that
// the path that feeds velocity limits to the autopilot preempts everything
// else. The system thread (health, a few small messages a second) sits above
// perception and mapping, the two that may overrun: below them, a mapping
// thread busy step after step starved it on their shared core, and since it
// was inside a DDS write at the time, everything that then needed that
// writer's lock waited too (FlightRuntime.SafetyLatencyHoldsWhileTheMapping-
// ThreadIsLoaded found it: the runtime's stop hung). Above them all, at
// kDriverFifoPriority (flight_runtime.hpp), run the sensor drivers.
//
// CPUs are chosen for the 2-core target board: the safety and estimation
// threads share core 1, the rest core 0 (taken modulo the number of cores
// present).
#pragma once

#include <array>
#include <cstddef>
#include <string_view>

#include "platform/clock/clock.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::flight {

struct ThreadEntry {
  runtime::ThreadClass thread;
  std::string_view name;
  TimeNs period_ns;          // [ns] timers tick no faster; a step longer than this is a deadline miss
  int fifo_priority;         // SCHED_FIFO priority, 1..99
  int cpu;                   // preferred core
  std::size_t stack_bytes;   // [bytes] allocated when the thread starts, before any step
};

inline constexpr std::size_t kStackBytes = 512 * 1024;

inline constexpr std::array<ThreadEntry, 5> kThreadTable{{
    {runtime::ThreadClass::kSafety, "rm_safety", 25 * kNsPerMs, 80, 1, kStackBytes},        // laser scan period
    {runtime::ThreadClass::kEstimation, "rm_estimation", 67 * kNsPerMs, 70, 1, kStackBytes},  // camera frame
    {runtime::ThreadClass::kPerception, "rm_perception", 67 * kNsPerMs, 50, 0, kStackBytes},  // camera frame
    {runtime::ThreadClass::kMapping, "rm_mapping", 500 * kNsPerMs, 40, 0, kStackBytes},       // 2 Hz river map
    {runtime::ThreadClass::kSystem, "rm_system", kNsPerSecond, 60, 0, kStackBytes},          // health
}};

const ThreadEntry& thread_entry(runtime::ThreadClass thread);

}  // namespace rivermap::flight
