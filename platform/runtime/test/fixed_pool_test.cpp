#include <gtest/gtest.h>

#include <memory>
#include <thread>
#include <vector>

#include "platform/runtime/alloc_hook.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::runtime {
namespace {

struct Small {
  double a = 0;
  double b = 0;
};
static_assert(sizeof(Small) == 16);

constexpr std::size_t kBlocks = 8;

// Allocates through the replaced operator new (not elidable: the pointer escapes).
Small* make_small() { return new Small(); }

TEST(FixedPool, AllocationsInScopeArePooledAndNotCounted) {
  FixedPool pool({kBlocks, kBlocks, kBlocks, kBlocks});
  ASSERT_TRUE(pool.registered());
  std::vector<Small*> got;
  got.reserve(kBlocks);
  const std::uint64_t pooled_before = thread_pool_allocation_count();
  test::AllocationScope heap;
  {
    PoolScope scope(pool);
    for (std::size_t i = 0; i < kBlocks; ++i) got.push_back(make_small());
  }
  EXPECT_EQ(heap.allocations(), 0u);
  EXPECT_EQ(thread_pool_allocation_count() - pooled_before, kBlocks);
  EXPECT_EQ(pool.in_use(0), kBlocks);
  for (Small* s : got) EXPECT_TRUE(pool.owns(s));
  for (Small* s : got) delete s;
  EXPECT_EQ(pool.in_use(0), 0u);
  EXPECT_EQ(pool.high_water(0), kBlocks);
  EXPECT_EQ(pool.overflow_count(), 0u);
}

TEST(FixedPool, SizeClassesAndArrays) {
  FixedPool pool({1, 1, 1, 1});
  PoolScope scope(pool);
  void** children = new void*[8];  // OctoMap's children array: 64 bytes
  auto* big = new char[100];       // -> 128-byte class
  EXPECT_TRUE(pool.owns(children));
  EXPECT_TRUE(pool.owns(big));
  EXPECT_EQ(pool.in_use(2), 1u);
  EXPECT_EQ(pool.in_use(3), 1u);
  delete[] children;
  delete[] big;
  EXPECT_EQ(pool.in_use(2), 0u);
  EXPECT_EQ(pool.in_use(3), 0u);
}

TEST(FixedPool, ExhaustionFallsBackToTheHeapAndIsCounted) {
  FixedPool pool({2, 0, 0, 0});
  std::vector<Small*> got;
  got.reserve(4);
  test::AllocationScope heap;
  {
    PoolScope scope(pool);
    for (int i = 0; i < 4; ++i) got.push_back(make_small());
  }
  EXPECT_EQ(heap.allocations(), 2u);
  EXPECT_EQ(pool.overflow_count(), 2u);
  EXPECT_TRUE(pool.owns(got[0]));
  EXPECT_TRUE(pool.owns(got[1]));
  EXPECT_FALSE(pool.owns(got[2]));
  for (Small* s : got) delete s;  // heap ones to free(), pool ones to the pool
  EXPECT_EQ(pool.in_use(0), 0u);
}

TEST(FixedPool, FreedBlocksAreReused) {
  FixedPool pool({1, 0, 0, 0});
  PoolScope scope(pool);
  test::AllocationScope heap;
  for (int i = 0; i < 100; ++i) delete make_small();
  EXPECT_EQ(heap.allocations(), 0u);
  EXPECT_EQ(pool.overflow_count(), 0u);
}

TEST(FixedPool, DeletesOutsideTheScopeAndOnOtherThreadsReturnBlocks) {
  FixedPool pool({kBlocks, 0, 0, 0});
  std::vector<Small*> got;
  got.reserve(kBlocks);
  {
    PoolScope scope(pool);
    for (std::size_t i = 0; i < kBlocks; ++i) got.push_back(make_small());
  }
  delete got[0];  // no scope active
  EXPECT_EQ(pool.in_use(0), kBlocks - 1);
  std::thread other([&] {
    for (std::size_t i = 1; i < kBlocks; ++i) delete got[i];
  });
  other.join();
  EXPECT_EQ(pool.in_use(0), 0u);
  // Another pool's scope does not matter either.
  FixedPool second({kBlocks, 0, 0, 0});
  Small* s = nullptr;
  {
    PoolScope scope(pool);
    s = make_small();
  }
  {
    PoolScope scope(second);
    delete s;
  }
  EXPECT_EQ(pool.in_use(0), 0u);
  EXPECT_EQ(second.in_use(0), 0u);
}

TEST(FixedPool, ConcurrentAllocateAndFreeFromTwoThreads) {
  FixedPool pool({64, 0, 0, 0});
  auto work = [&] {
    PoolScope scope(pool);
    for (int i = 0; i < 2000; ++i) delete make_small();
  };
  std::thread a(work);
  std::thread b(work);
  a.join();
  b.join();
  EXPECT_EQ(pool.in_use(0), 0u);
  // The free lists' lock is a priority-inheritance mutex, not a spinlock: a
  // SCHED_FIFO module thread waiting on it lifts a preempted holder.
  EXPECT_TRUE(pool.priority_inheritance());
}

TEST(FixedPool, LargeAllocationsStillGoToTheHeap) {
  FixedPool pool({kBlocks, kBlocks, kBlocks, kBlocks});
  PoolScope scope(pool);
  test::AllocationScope heap;
  std::vector<double> v;
  for (int i = 0; i < 1000; ++i) v.push_back(i);  // growth: 8, 16, ... 1024 doubles
  EXPECT_FALSE(pool.owns(v.data()));
  // The first capacities (1, 2, 4, 8, 16 doubles <= 128 bytes) come from the pool.
  EXPECT_GT(heap.allocations(), 0u);
  EXPECT_EQ(pool.overflow_count(), 0u);
}

TEST(FixedPool, NestedScopesAndRegistryLimit) {
  FixedPool outer({1, 0, 0, 0});
  FixedPool inner({1, 0, 0, 0});
  PoolScope a(outer);
  Small* x = nullptr;
  {
    PoolScope b(inner);
    x = make_small();
  }
  Small* y = make_small();
  EXPECT_TRUE(inner.owns(x));
  EXPECT_TRUE(outer.owns(y));
  delete x;
  delete y;
  std::vector<std::unique_ptr<FixedPool>> many;
  for (std::size_t i = 0; i < FixedPool::kMaxPools; ++i) many.push_back(std::make_unique<FixedPool>(std::array<std::size_t, 4>{1, 0, 0, 0}));
  EXPECT_FALSE(many.back()->registered());  // 2 + kMaxPools > kMaxPools
  PoolScope c(*many.back());               // ignored: its blocks could not be found by delete
  Small* z = make_small();
  EXPECT_TRUE(outer.owns(z));
  delete z;
}

// A library that allocated inside a scope may free at exit, after the pool
// (the module) is gone: that delete must neither crash nor reach free().
TEST(FixedPool, BlocksFreedAfterThePoolDiesAreDropped) {
  Small* late = nullptr;
  {
    auto pool = std::make_unique<FixedPool>(std::array<std::size_t, 4>{1, 0, 0, 0});
    PoolScope scope(*pool);
    late = make_small();
    ASSERT_TRUE(pool->owns(late));
  }  // scope, then pool, end here with the block still out
  const std::uint64_t heap_before = thread_allocation_count();
  delete late;  // recognised by address and dropped
  EXPECT_EQ(thread_allocation_count(), heap_before);
  // A pool destroyed with nothing out frees its registry slot for new pools.
  { FixedPool clean({1, 0, 0, 0}); EXPECT_TRUE(clean.registered()); }
  FixedPool next({1, 0, 0, 0});
  EXPECT_TRUE(next.registered());
}

}  // namespace
}  // namespace rivermap::runtime
