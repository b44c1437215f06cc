// Per-thread heap accounting from the global operator new hook
// (alloc_hook.cpp, linked into every rivermap binary).
#pragma once

#include <cstdint>

namespace rivermap::runtime {

// Heap allocations made by the calling thread since it started.
std::uint64_t thread_allocation_count();
// Bytes those allocations requested (frees are not subtracted).
std::uint64_t thread_allocated_bytes();

}  // namespace rivermap::runtime
