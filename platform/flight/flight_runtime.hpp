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
// kMissLogInterval per module.
//
// Real-time setup, each attempted and, where the OS refuses (no
// CAP_SYS_NICE / CAP_IPC_LOCK), reported once in notes() and on stderr:
// mlockall(MCL_CURRENT | MCL_FUTURE), SCHED_FIFO at the table's priority,
// CPU affinity. Stacks are sized and committed when the thread starts.
//
// Health: the system thread publishes every module's ModuleHealth on
// rt/system/health each health period.
#pragma once

#include <cstddef>
#include <memory>
#include <string>
#include <vector>

#include "platform/clock/clock.hpp"
#include "platform/config/config.hpp"
#include "platform/dds/dds.hpp"
#include "platform/flight/thread_table.hpp"
#include "platform/runtime/health_state.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::flight {

inline constexpr TimeNs kMissLogInterval = 5 * kNsPerSecond;

struct FlightOptions {
  bool realtime = true;                     // try mlockall / SCHED_FIFO / affinity
  TimeNs health_period_ns = kNsPerSecond;
};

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
  // Starts one thread per thread class that has a module.
  Status start();
  // Joins the threads, then calls each module's stop(). Idempotent.
  void stop();

  std::size_t module_count() const;
  // A consistent copy of a module's health (taken under its executor's lock).
  runtime::HealthState health(std::size_t module_index) const;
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
