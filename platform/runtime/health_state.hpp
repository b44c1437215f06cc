// Per-module health bookkeeping shared by the replay scheduler and the flight
// runtime: counters, the last fault, and conversion to the ModuleHealth topic.
#pragma once

#include <cstdint>
#include <string_view>

#include "idl/topics.hpp"
#include "platform/clock/clock.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::runtime {

struct HealthState {
  msg::ModuleState state = msg::MODULE_STATE_UNCONFIGURED;
  std::uint64_t heartbeat = 0;
  std::uint64_t steps = 0;
  std::uint64_t deadline_misses = 0;
  std::uint64_t dropped_messages = 0;
  std::uint64_t period_cycle_max_ns = 0;  // since the last health message
  std::uint64_t period_cycle_sum_ns = 0;
  std::uint64_t period_steps = 0;
  std::uint64_t memory_budget_bytes = 0;
  std::uint64_t memory_used_bytes = 0;
  // Thread CPU time of the steps over the whole run [ns] (summary.json, the
  // report). Never in the health message: in the deterministic replay the
  // message carries cycle 0, so that the output digest does not depend on timing.
  std::uint64_t cpu_total_ns = 0;
  std::uint64_t cpu_max_ns = 0;
  Severity fault_severity = Severity::kInfo;
  bool has_fault = false;
  bool fault_active = false;
  std::uint16_t fault_code = 0;
  TimeNs fault_time_ns = 0;
  std::uint32_t fault_count = 0;
  char fault_text[96] = {};

  void record_step(std::uint64_t cycle_ns);
  void record_cpu(std::uint64_t cpu_ns);
  void record_fault(Severity severity, std::uint16_t code, std::string_view text, TimeNs now_ns);
  void clear_fault();
  // Fills msg (no allocation) and resets the per-period figures.
  void fill(std::string_view module_name, TimeNs now_ns, msg::ModuleHealth& out);
};

}  // namespace rivermap::runtime
