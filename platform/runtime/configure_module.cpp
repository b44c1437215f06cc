#include "platform/runtime/configure_module.hpp"

#include <string>

#include "platform/runtime/alloc_hook.hpp"

namespace rivermap::runtime {

Status configure_module(Module& module, const ModuleSpec& spec, ModuleContext& ctx, HealthState& health) {
  const std::uint64_t before = thread_allocated_bytes();
  const std::uint64_t runtime_before = thread_runtime_bytes();
  const Status st = module.configure(ctx);
  const std::uint64_t used = (thread_allocated_bytes() - before) - (thread_runtime_bytes() - runtime_before);
  if (!st) return Status(st.code(), std::string(spec.name) + ": " + st.message());
  health.memory_budget_bytes = spec.memory_budget_bytes;
  health.memory_used_bytes = used;
  if (used > spec.memory_budget_bytes) {
    return Status(ErrorCode::kCapacity, std::string(spec.name) + ": configure allocated " + std::to_string(used) +
                                            " bytes, over its budget of " +
                                            std::to_string(spec.memory_budget_bytes) + " bytes");
  }
  health.state = msg::MODULE_STATE_RUNNING;
  return Status::ok();
}

}  // namespace rivermap::runtime
