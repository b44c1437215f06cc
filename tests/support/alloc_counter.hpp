// Counts heap allocations made by the current thread, through the global
// operator new / malloc hook (platform/runtime/alloc_hook.cpp). Modules use
// it to prove that their steady-state step never touches the heap:
//
//   rivermap::test::AllocationScope scope;
//   module.step(...);
//   EXPECT_EQ(scope.allocations(), 0u);
#pragma once

#include <cstdint>

#include "platform/runtime/alloc_hook.hpp"

namespace rivermap::test {

class AllocationScope {
 public:
  AllocationScope() : start_(runtime::thread_allocation_count()) {}
  std::uint64_t allocations() const { return runtime::thread_allocation_count() - start_; }

 private:
  std::uint64_t start_;
};

}  // namespace rivermap::test
