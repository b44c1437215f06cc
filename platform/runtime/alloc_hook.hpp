// Per-thread heap accounting from the global operator new hook
// (alloc_hook.cpp, linked into every rivermap binary).
#pragma once

#include <pthread.h>

#include <array>
#include <atomic>
#include <cstddef>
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

// Of the calling thread's operator new calls, those served from a FixedPool
// (not counted by thread_allocation_count(): they do not touch the heap).
std::uint64_t thread_pool_allocation_count();

// A fixed-memory pool for small objects (OctoMap nodes and their children
// arrays): one slab allocated at construction (counted like any heap
// allocation, so it is charged to the configuring module's budget), cut into
// fixed size classes with one free list each. allocate/deallocate are O(1).
// A priority-inheritance mutex guards the free lists, so a block may be freed
// on any thread (e.g. a tree destroyed off its stepping thread). It is
// uncontended in the intended use (one tree, one thread) and then costs one
// atomic exchange each way; it is not a spinlock because under SCHED_FIFO a
// high-priority thread spinning on a lock held by a preempted lower-priority
// one would never let it run (priority inversion): with PTHREAD_PRIO_INHERIT
// the holder runs at the waiter's priority until it unlocks. The pool registers itself in a
// small fixed global registry (kMaxPools) so that operator delete returns its
// blocks to it whatever scope is active. The pool must outlive its blocks.
class FixedPool {
 public:
  static constexpr std::size_t kClassCount = 4;
  // Block sizes; all multiples of 16, so every block is 16-byte aligned like malloc's.
  static constexpr std::array<std::size_t, kClassCount> kClassBytes = {16, 32, 64, 128};
  static constexpr std::size_t kMaxBlockBytes = 128;
  static constexpr std::size_t kMaxPools = 8;

  // blocks_per_class[i] blocks of kClassBytes[i]. If the registry is full the
  // pool still works through allocate/deallocate but PoolScope will not use it
  // (registered() is false).
  explicit FixedPool(const std::array<std::size_t, kClassCount>& blocks_per_class);
  ~FixedPool();
  FixedPool(const FixedPool&) = delete;
  FixedPool& operator=(const FixedPool&) = delete;

  // Slab bytes for a class mix (what the constructor allocates).
  static std::size_t slab_bytes(const std::array<std::size_t, kClassCount>& blocks_per_class);

  // A block of the smallest class >= size, or nullptr if size > kMaxBlockBytes
  // or that class is exhausted (then overflow_count() is incremented).
  void* allocate(std::size_t size) noexcept;
  // p must satisfy owns(p).
  void deallocate(void* p) noexcept;
  bool owns(const void* p) const noexcept {
    const auto a = reinterpret_cast<std::uintptr_t>(p);
    return a >= begin_ && a < end_;
  }
  bool registered() const { return slot_ >= 0; }

  std::size_t capacity(std::size_t cls) const { return capacity_[cls]; }
  std::size_t in_use(std::size_t cls) const { return in_use_[cls].load(std::memory_order_relaxed); }
  std::size_t high_water(std::size_t cls) const { return high_water_[cls].load(std::memory_order_relaxed); }
  // Requests that found their class exhausted (served by the heap instead).
  std::uint64_t overflow_count() const { return overflows_.load(std::memory_order_relaxed); }
  // True when the free-list mutex inherits priority (false only where the
  // C library refuses PTHREAD_PRIO_INHERIT; the pool then uses a plain mutex).
  bool priority_inheritance() const { return priority_inheritance_; }

 private:
  struct FreeBlock {
    FreeBlock* next;
  };
  void lock() const noexcept;
  void unlock() const noexcept;

  std::byte* slab_ = nullptr;
  std::size_t slab_size_ = 0;
  std::uintptr_t begin_ = 0;
  std::uintptr_t end_ = 0;
  std::array<std::uintptr_t, kClassCount> class_begin_{};
  std::array<std::size_t, kClassCount> capacity_{};
  std::array<std::size_t, kClassCount> bumped_{};  // never-used blocks handed out so far
  std::array<FreeBlock*, kClassCount> free_{};
  std::array<std::atomic<std::size_t>, kClassCount> in_use_{};
  std::array<std::atomic<std::size_t>, kClassCount> high_water_{};
  std::atomic<std::uint64_t> overflows_{0};
  mutable pthread_mutex_t mutex_;  // PTHREAD_PRIO_INHERIT (see the class comment)
  bool priority_inheritance_ = false;
  int slot_ = -1;
};

// While alive on a thread, operator new of sizes <= FixedPool::kMaxBlockBytes
// on that thread is served from `pool` (counted by
// thread_pool_allocation_count(), not as a heap allocation). When the size
// class is exhausted the request goes to the heap and counts as a heap
// allocation, so allocation-free tests catch it. Larger requests (vector
// growth) always go to the heap. Scopes nest; the innermost pool wins.
class PoolScope {
 public:
  explicit PoolScope(FixedPool& pool);
  ~PoolScope();
  PoolScope(const PoolScope&) = delete;
  PoolScope& operator=(const PoolScope&) = delete;

 private:
  FixedPool* previous_;
};

}  // namespace rivermap::runtime
