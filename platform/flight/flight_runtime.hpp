// Flight mode: every module of the graph on its thread of the static thread
// table (thread_table.hpp), talking over DDS.
//
// Per thread, an executor owns an inbox (a fixed ring of message slots per
// subscription, allocated in configure) and the modules' timers. DDS reader
// threads copy each sample into a free slot and wake the executor; a full
// ring drops the sample and counts it in the subscriber's health. The
// executor runs one step at a time: a message callback, or a timer that is
// due. Every step is timed on the steady clock; a step longer than the
// thread's period, or a timer that fires more than one period late, is a
// deadline miss, counted in health and logged at most once per
// kMissLogInterval per module. The runtime also times every step (wall and
// thread CPU time) and every publication's latency (ModuleTiming).
//
// Real-time setup, each attempted and, where the OS refuses (no
// CAP_SYS_NICE / CAP_IPC_LOCK), reported once in notes() and on stderr:
// mlockall(MCL_CURRENT | MCL_FUTURE), SCHED_FIFO at the table's priority,
// CPU affinity. Stacks are sized and committed when the thread starts.
//
// Health: the system thread publishes every module's ModuleHealth on
// rt/system/health each health period.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "platform/clock/clock.hpp"
#include "platform/config/config.hpp"
#include "platform/dds/dds.hpp"
#include "platform/flight/thread_table.hpp"
#include "platform/runtime/health_state.hpp"
#include "platform/runtime/latency_histogram.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::flight {

inline constexpr TimeNs kMissLogInterval = 5 * kNsPerSecond;

// Timing of one module over the run (the timing report, `rivermap run
// --realtime --timing`): its steps' cycle time and thread CPU time, and per
// output topic the latency from the message's timestamp_sample (the capture
// time of the data it was made from) to its publication, both on the mission
// clock. A message whose timestamp_sample is 0 (invalid) or later than its
// publication is counted apart, not in the latency.
inline constexpr std::size_t kMaxTimedOutputs = 8;

struct OutputTiming {
  msgs::TopicId topic{};
  runtime::LatencyHistogram latency;
  std::uint64_t unstamped = 0;  // messages without a usable timestamp_sample
};

struct ModuleTiming {
  ThreadEntry thread{};
  runtime::LatencyHistogram cycle;  // wall time of each step [ns]
  std::uint64_t cpu_ns = 0;         // thread CPU time of the steps [ns]
  // Timer ticks not run because the thread was late past them (a late
  // fixed-rate timer runs once and skips the rest; counted for the whole run,
  // so that steps + dropped messages + skipped ticks account for every input
  // and every tick).
  std::uint64_t ticks_skipped = 0;
  std::array<OutputTiming, kMaxTimedOutputs> outputs{};
  std::size_t output_count = 0;
};

struct FlightOptions {
  bool realtime = true;                     // try mlockall / SCHED_FIFO / affinity
  TimeNs health_period_ns = kNsPerSecond;
};

// The sensor drivers' threads, and the recording's player standing in for
// them: SCHED_FIFO at kDriverFifoPriority, above every module thread, on any
// core. A driver's work per message is a read and a copy into its
// subscribers' inboxes (DDS delivers in-process on the writer's thread);
// below a module thread it would wait out that module's step with the sample
// in hand, and the safety thread with it. Returns false where the OS refuses
// (the runtime's own note says why); the thread then keeps its priority.
inline constexpr int kDriverFifoPriority = 90;
bool enter_driver_priority();
// Back to SCHED_OTHER (the player's thread goes on to write the products).
void leave_driver_priority();

class FlightRuntime {
 public:
  // clock: the mission clock for every module (outlives the runtime).
  FlightRuntime(const config::Config& config, dds::Participant& participant, const SteadyClock& clock,
                FlightOptions options = {});
  ~FlightRuntime();
  FlightRuntime(const FlightRuntime&) = delete;
  FlightRuntime& operator=(const FlightRuntime&) = delete;

  void add_module(runtime::Module& module);
  // Configures every module on the calling thread, within its budget.
  Status configure();
  // mlockall(MCL_CURRENT | MCL_FUTURE) when options.realtime (refusal noted
  // once). With a large heap it takes a while, so a session calls it before
  // it starts its clock; start() calls it if nobody has. Idempotent.
  void lock_memory();
  // Starts one thread per thread class that has a module.
  Status start();
  // Ends the timing (ModuleTiming) while the threads go on: a session calls
  // it when its inputs end, so that the drain after them (stale-input
  // fail-safe messages stamped with the last scan) is not counted as latency.
  void end_timing();
  // Joins the threads, then calls each module's stop(). Idempotent.
  void stop();

  std::size_t module_count() const;
  // A consistent copy of a module's health (taken under its executor's lock).
  runtime::HealthState health(std::size_t module_index) const;
  // A consistent copy of a module's timing (same lock).
  ModuleTiming timing(std::size_t module_index) const;
  // What the real-time setup could not do, one line each.
  std::vector<std::string> notes() const;
  // Topics the modules publish (for recording outputs).
  std::vector<msgs::TopicId> produced_topics() const;
  // Topics the modules subscribe to.
  std::vector<msgs::TopicId> consumed_topics() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace rivermap::flight
