// The one module interface: configure -> step -> stop.
//
// A module is a class deriving from Module. In configure() it validates its
// config section, allocates everything it will ever need (within its declared
// memory budget), and declares its publishers, subscriptions and timers on the
// ModuleContext. After configure() returns, the module never allocates: its
// steps run from subscription callbacks and timers, and the tests of every
// module prove zero heap allocations per step with tests/support/alloc_counter.
//
// A module does not know whether it flies (its own thread, DDS) or replays
// (deterministic single-threaded scheduler): both give it the same context.
// It reads time only from ctx.clock().
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <string_view>
#include <utility>

#include "idl/topics.hpp"
#include "platform/clock/clock.hpp"
#include "platform/config/config.hpp"
#include "platform/core/status.hpp"

namespace rivermap::runtime {

// Which thread of the static thread table a module runs on in flight
// (platform/runtime/thread_table.hpp). Priorities: safety > estimation >
// perception > mapping > io.
enum class ThreadClass : std::uint8_t { kSafety, kEstimation, kPerception, kMapping, kSystem };

struct ModuleSpec {
  std::string_view name;             // unique; also the module's config section
  ThreadClass thread;
  std::size_t memory_budget_bytes;   // [bytes] heap the module may allocate in configure
};

enum class Severity : std::uint8_t { kInfo = 1, kWarning = 2, kError = 3, kCritical = 4 };

// What the runtime offers a module for its publications (implemented by the
// replay scheduler and by the flight runtime).
class PublisherPort {
 public:
  virtual ~PublisherPort() = default;
  // Stamps msg.timestamp with the mission clock and delivers it.
  virtual Status publish(void* msg) = 0;
};

template <typename T>
class Publisher {
 public:
  Publisher() = default;
  explicit Publisher(PublisherPort* port) : port_(port) {}
  // Sets msg.timestamp (publish time); the module sets timestamp_sample.
  Status publish(T& msg) { return port_->publish(&msg); }
  bool valid() const { return port_ != nullptr; }

 private:
  PublisherPort* port_ = nullptr;
};

using ErasedHandler = std::function<void(const void* msg)>;
using TimerHandler = std::function<void(TimeNs now_ns)>;

// Implemented by the execution environment (replay scheduler, flight runtime).
class ModuleHost {
 public:
  virtual ~ModuleHost() = default;
  virtual const Clock& clock() const = 0;
  virtual Result<PublisherPort*> advertise(msgs::TopicId topic) = 0;
  // depth: messages that may wait for this module before new ones are dropped.
  virtual Status subscribe(msgs::TopicId topic, std::size_t depth, ErasedHandler handler) = 0;
  virtual Status add_timer(TimeNs period_ns, TimerHandler handler) = 0;
  virtual void report_fault(Severity severity, std::uint16_t code, std::string_view text) = 0;
  virtual void clear_fault() = 0;
};

class ModuleContext {
 public:
  ModuleContext(ModuleHost& host, const config::Config& config) : host_(host), config_(config) {}

  const Clock& clock() const { return host_.clock(); }
  const config::Config& config() const { return config_; }

  template <typename T>
  Result<Publisher<T>> advertise(msgs::Topic<T> topic) {
    Result<PublisherPort*> port = host_.advertise(topic.id);
    if (!port) return port.status();
    return Publisher<T>(*port);
  }

  // on_message(const T&) runs as a step of this module.
  template <typename T, typename F>
  Status subscribe(msgs::Topic<T> topic, std::size_t depth, F&& on_message) {
    return host_.subscribe(topic.id, depth,
                           [fn = std::forward<F>(on_message)](const void* m) { fn(*static_cast<const T*>(m)); });
  }

  // on_tick(now_ns) runs as a step of this module every period_ns.
  template <typename F>
  Status add_timer(TimeNs period_ns, F&& on_tick) {
    return host_.add_timer(period_ns, TimerHandler(std::forward<F>(on_tick)));
  }

  // Sensor, operator and file faults: published in the module's health with
  // their severity. The module also puts its outputs in their safe state.
  void report_fault(Severity severity, std::uint16_t code, std::string_view text) {
    host_.report_fault(severity, code, text);
  }
  void clear_fault() { host_.clear_fault(); }

 private:
  ModuleHost& host_;
  const config::Config& config_;
};

class Module {
 public:
  virtual ~Module() = default;
  virtual ModuleSpec spec() const = 0;
  // Validate config, allocate, declare I/O. A non-ok Status refuses to start.
  virtual Status configure(ModuleContext& ctx) = 0;
  // Called once after the last step; releases devices, flushes files.
  virtual void stop() {}
};

}  // namespace rivermap::runtime
