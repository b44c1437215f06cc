#include "platform/runtime/health_state.hpp"

#include <algorithm>
#include <cstring>

namespace rivermap::runtime {

namespace {
template <std::size_t N>
void copy_text(std::string_view text, std::array<char, N>& out) {
  const std::size_t n = std::min(text.size(), N - 1);
  std::memcpy(out.data(), text.data(), n);
  std::fill(out.begin() + static_cast<std::ptrdiff_t>(n), out.end(), '\0');
}

msg::FaultSeverity to_msg(Severity s) {
  switch (s) {
    case Severity::kInfo: return msg::FAULT_SEVERITY_INFO;
    case Severity::kWarning: return msg::FAULT_SEVERITY_WARNING;
    case Severity::kError: return msg::FAULT_SEVERITY_ERROR;
    case Severity::kCritical: return msg::FAULT_SEVERITY_CRITICAL;
  }
  return msg::FAULT_SEVERITY_NONE;
}
}  // namespace

void HealthState::record_step(std::uint64_t cycle_ns) {
  ++steps;
  ++period_steps;
  period_cycle_sum_ns += cycle_ns;
  period_cycle_max_ns = std::max(period_cycle_max_ns, cycle_ns);
}

void HealthState::record_cpu(std::uint64_t cpu_ns) {
  cpu_total_ns += cpu_ns;
  cpu_max_ns = std::max(cpu_max_ns, cpu_ns);
}

void HealthState::record_fault(Severity severity, std::uint16_t code, std::string_view text,
                               TimeNs now_ns) {
  has_fault = true;
  fault_active = true;
  fault_severity = severity;
  fault_code = code;
  fault_time_ns = now_ns;
  ++fault_count;
  const std::size_t n = std::min(text.size(), sizeof(fault_text) - 1);
  std::memcpy(fault_text, text.data(), n);
  fault_text[n] = '\0';
  if (state == msg::MODULE_STATE_RUNNING && severity >= Severity::kError) {
    state = msg::MODULE_STATE_DEGRADED;
  }
  if (severity == Severity::kCritical) state = msg::MODULE_STATE_FAILED;
}

void HealthState::clear_fault() {
  fault_active = false;
  if (state == msg::MODULE_STATE_DEGRADED) state = msg::MODULE_STATE_RUNNING;
}

void HealthState::fill(std::string_view module_name, TimeNs now_ns, msg::ModuleHealth& out) {
  out.timestamp_sample(now_ns);
  copy_text(module_name, out.module_name());
  out.state(state);
  out.heartbeat(++heartbeat);
  out.steps(steps);
  out.deadline_misses(deadline_misses);
  out.cycle_time_max_ns(period_cycle_max_ns);
  out.cycle_time_mean_ns(period_steps == 0 ? 0 : period_cycle_sum_ns / period_steps);
  out.memory_budget_bytes(memory_budget_bytes);
  out.memory_used_bytes(memory_used_bytes);
  out.dropped_messages(dropped_messages);
  out.last_fault_severity(has_fault ? to_msg(fault_severity) : msg::FAULT_SEVERITY_NONE);
  out.last_fault_code(fault_code);
  out.last_fault_time(fault_time_ns);
  copy_text(std::string_view(fault_text), out.last_fault_text());
  out.fault_count(fault_count);
  period_cycle_max_ns = 0;
  period_cycle_sum_ns = 0;
  period_steps = 0;
}

}  // namespace rivermap::runtime
