// Configures one module and holds it to its memory budget: the bytes
// requested on the calling thread during configure() (the allocation hook's
// exact count, which includes the subscription rings the runtime allocates on
// the module's behalf, but not the DDS entities the flight runtime creates
// inside a RuntimeAllocationScope) must not exceed spec.memory_budget_bytes,
// so a module's figure is the same in replay and in flight. Shared by
// the replay scheduler and the flight runtime.
#pragma once

#include "platform/runtime/health_state.hpp"
#include "platform/runtime/module.hpp"

namespace rivermap::runtime {

Status configure_module(Module& module, const ModuleSpec& spec, ModuleContext& ctx, HealthState& health);

}  // namespace rivermap::runtime
