// Per-thread heap accounting from the global operator new hook
// (alloc_hook.cpp, linked into every rivermap binary).
#pragma once

#include <cstdint>

namespace rivermap::runtime {

// Heap allocations made by the calling thread since it started.
std::uint64_t thread_allocation_count();
// Bytes those allocations requested (frees are not subtracted).
std::uint64_t thread_allocated_bytes();
// Of those, the bytes requested inside a RuntimeAllocationScope.
std::uint64_t thread_runtime_bytes();

// Marks allocations that the runtime makes for itself while a module
// configures (DDS readers and writers with their histories), so that they are
// not charged to the module's memory budget.
class RuntimeAllocationScope {
 public:
  RuntimeAllocationScope();
  ~RuntimeAllocationScope();
  RuntimeAllocationScope(const RuntimeAllocationScope&) = delete;
  RuntimeAllocationScope& operator=(const RuntimeAllocationScope&) = delete;

 private:
  std::uint64_t start_;
};

}  // namespace rivermap::runtime
