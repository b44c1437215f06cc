// Deterministic replay: every module of the graph on one thread, messages
// delivered in timestamp order through an in-process bus.
//
// Ordering. Events are (time, sequence) pairs in one fixed-capacity heap:
// a message a module publishes at mission time t is delivered at t, after
// every event already queued for t; timers fire at multiples of their period
// from the start time; a recorded input is delivered at its log time, after
// the events queued for that same time. The clock jumps to each event's time.
// Nothing depends on wall time or thread timing, so replaying the same input
// twice gives bit-identical outputs (the digest test checks this).
//
// Memory. Subscription rings (depth messages each, sequences reserved to
// their bounds), serialization buffers and the event heap are allocated in
// configure(); dispatch never allocates. A full ring drops the new message
// and counts it in the subscriber's health.
//
// Replay is not timed: health messages carry zero cycle times here, so that
// outputs stay deterministic; timing runs use the flight runtime.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <vector>

#include "idl/topics.hpp"
#include "platform/clock/clock.hpp"
#include "platform/config/config.hpp"
#include "platform/runtime/health_state.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::runtime {

// Receives every message a module publishes (recorder, digest, DDS mirror).
class OutputSink {
 public:
  virtual ~OutputSink() = default;
  // cdr: the serialized message (with encapsulation), valid during the call.
  virtual void on_output(const msgs::TopicInfo& topic, const void* msg, std::span<const std::byte> cdr) = 0;
};

// Recorded input, in non-decreasing log time.
class InputSource {
 public:
  virtual ~InputSource() = default;
  struct Item {
    msgs::TopicId topic;
    TimeNs log_time_ns;
    std::span<const std::byte> cdr;  // valid until the next call
  };
  // false at the end; a read error ends the input and is reported by status().
  virtual bool next(Item& out) = 0;
  virtual Status status() const { return Status::ok(); }
};

struct ReplayOptions {
  std::size_t max_pending_events = 8192;
  TimeNs health_period_ns = kNsPerSecond;
};

struct ReplayStats {
  std::uint64_t inputs_delivered = 0;   // recorded messages taken into the graph
  std::uint64_t inputs_skipped = 0;     // recorded messages no module subscribes to, or that a module produces
  std::uint64_t inputs_corrupt = 0;     // recorded messages that failed to decode
  std::uint64_t outputs = 0;            // messages published by modules and the runtime
  std::uint64_t steps = 0;              // module callbacks run
  std::uint64_t dropped = 0;            // messages dropped on full rings
  TimeNs first_time_ns = 0;
  TimeNs last_time_ns = 0;
};

class ReplayScheduler {
 public:
  ReplayScheduler(const config::Config& config, ReplayOptions options = {});
  ~ReplayScheduler();
  ReplayScheduler(const ReplayScheduler&) = delete;
  ReplayScheduler& operator=(const ReplayScheduler&) = delete;

  // Modules must outlive the scheduler. Order of add = order of configure.
  void add_module(Module& module);
  void add_sink(OutputSink& sink);

  // Configures every module (checking each against its memory budget) and
  // allocates the bus. Fails on the first module that refuses.
  Status configure();

  // Delivers all input, then drains the queue (timers stop with the input).
  // progress(t_ns) is called about once per mission second.
  Status run(InputSource& input, const std::function<void(TimeNs)>& progress = {});

  // For tests: deliver one message as if recorded at log_time_ns (running
  // every event up to that time first, and what it triggers at that time).
  Status inject(msgs::TopicId topic, const void* msg, TimeNs log_time_ns);
  // Runs every event up to and including until_ns; the clock ends there.
  void run_until(TimeNs until_ns);

  // Calls every module's stop() once. Call it while the modules still exist;
  // the destructor does not touch them.
  void stop();
  const Clock& clock() const;
  const ReplayStats& stats() const;
  const HealthState& health(std::size_t module_index) const;
  std::size_t module_count() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace rivermap::runtime
