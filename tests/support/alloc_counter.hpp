// Counts heap allocations made by the current thread, through a global
// operator new / malloc hook linked into every test binary. Modules use it to
// prove that their steady-state step never touches the heap:
//
//   rivermap::test::AllocationScope scope;
//   module.step(...);
//   EXPECT_EQ(scope.allocations(), 0u);
#pragma once

#include <cstddef>
#include <cstdint>

namespace rivermap::test {

// Allocations (operator new, new[], malloc, calloc, realloc, aligned forms)
// on this thread since the process started.
std::uint64_t thread_allocation_count();

class AllocationScope {
 public:
  AllocationScope() : start_(thread_allocation_count()) {}
  std::uint64_t allocations() const { return thread_allocation_count() - start_; }

 private:
  std::uint64_t start_;
};

}  // namespace rivermap::test
