// Global allocation hook, linked into every rivermap program and test.
// operator new is replaced (a C++-sanctioned replacement point) and counts,
// per thread, the allocations and the bytes requested: the runtime checks a
// module's configure() against its memory budget with the byte count (exact
// and deterministic, unlike allocator statistics), and tests prove
// allocation-free steps with the allocation count. In test binaries the
// malloc family is counted too, by wrapping the glibc symbols with the
// linker's --wrap (RIVERMAP_WRAP_MALLOC); under ASan/TSan the sanitizer owns
// malloc, so only operator new is hooked there.
//
// A FixedPool made current on a thread by a PoolScope serves that thread's
// small operator new requests; operator delete finds pool blocks by address
// in a fixed registry (any thread, any scope) and frees everything else.
#include "platform/runtime/alloc_hook.hpp"

#include <cassert>

#include <cstdlib>
#include <cstring>
#include <new>

#if defined(__SANITIZE_ADDRESS__)
#include <sanitizer/asan_interface.h>
// Free pool blocks are poisoned so that ASan still sees use-after-free and
// double delete of pooled objects.
#define RIVERMAP_POISON(p, n) ASAN_POISON_MEMORY_REGION((p), (n))
#define RIVERMAP_UNPOISON(p, n) ASAN_UNPOISON_MEMORY_REGION((p), (n))
#else
#define RIVERMAP_POISON(p, n) ((void)(p), (void)(n))
#define RIVERMAP_UNPOISON(p, n) ((void)(p), (void)(n))
#endif

#if defined(RIVERMAP_WRAP_MALLOC)
extern "C" void* __real_malloc(std::size_t size);
#define RIVERMAP_RAW_MALLOC __real_malloc
#else
#define RIVERMAP_RAW_MALLOC std::malloc
#endif

namespace {
thread_local std::uint64_t g_thread_allocs = 0;
thread_local std::uint64_t g_thread_bytes = 0;
thread_local std::uint64_t g_runtime_bytes = 0;
thread_local int g_runtime_depth = 0;
thread_local std::uint64_t g_thread_pool_allocs = 0;
thread_local rivermap::runtime::FixedPool* g_pool = nullptr;

// The pool registry: address ranges are stored here (not read from the pool)
// so that a delete of a non-pool pointer never touches a pool object.
struct PoolSlot {
  std::atomic<std::uintptr_t> begin{0};
  std::atomic<std::uintptr_t> end{0};
  std::atomic<rivermap::runtime::FixedPool*> pool{nullptr};
};
PoolSlot g_pool_slots[rivermap::runtime::FixedPool::kMaxPools];
// Marks a slot whose pool died with blocks still out: the slot stays taken
// (never claimed again) and its slab is kept here, reachable, on purpose.
char g_orphan_tag;
rivermap::runtime::FixedPool* const kOrphan = reinterpret_cast<rivermap::runtime::FixedPool*>(&g_orphan_tag);
void* g_orphan_slabs[rivermap::runtime::FixedPool::kMaxPools];
std::atomic<int> g_pool_count{0};

// Returns true if p was a pool block (and gave it back).
bool release_to_pool(void* p) noexcept {
  if (p == nullptr || g_pool_count.load(std::memory_order_acquire) == 0) return false;
  const auto a = reinterpret_cast<std::uintptr_t>(p);
  for (PoolSlot& slot : g_pool_slots) {
    const std::uintptr_t b = slot.begin.load(std::memory_order_acquire);
    if (b == 0 || a < b) continue;
    if (a >= slot.end.load(std::memory_order_acquire)) continue;
    // An orphaned range (its pool died with blocks still out): the block is
    // dropped, the slab was leaked on purpose.
    if (rivermap::runtime::FixedPool* pool = slot.pool.load(std::memory_order_acquire); pool != kOrphan) {
      pool->deallocate(p);
    }
    return true;
  }
  return false;
}

void release(void* p) noexcept {
  if (!release_to_pool(p)) std::free(p);
}

std::size_t class_of(std::size_t size) {
  std::size_t cls = 0;
  while (rivermap::runtime::FixedPool::kClassBytes[cls] < size) ++cls;
  return cls;
}
}  // namespace

namespace rivermap::runtime {
std::uint64_t thread_allocation_count() { return g_thread_allocs; }
std::uint64_t thread_allocated_bytes() { return g_thread_bytes; }
std::uint64_t thread_runtime_bytes() { return g_runtime_bytes; }
RuntimeAllocationScope::RuntimeAllocationScope() : start_(g_thread_bytes) { ++g_runtime_depth; }
RuntimeAllocationScope::~RuntimeAllocationScope() {
  if (--g_runtime_depth == 0) g_runtime_bytes += g_thread_bytes - start_;  // nested scopes count once
}
std::uint64_t thread_pool_allocation_count() { return g_thread_pool_allocs; }

std::size_t FixedPool::slab_bytes(const std::array<std::size_t, kClassCount>& blocks_per_class) {
  std::size_t bytes = 0;
  for (std::size_t c = 0; c < kClassCount; ++c) bytes += blocks_per_class[c] * kClassBytes[c];
  return bytes;
}

FixedPool::FixedPool(const std::array<std::size_t, kClassCount>& blocks_per_class) {
  pthread_mutexattr_t attr;
  pthread_mutexattr_init(&attr);
  priority_inheritance_ = pthread_mutexattr_setprotocol(&attr, PTHREAD_PRIO_INHERIT) == 0;
  if (pthread_mutex_init(&mutex_, &attr) != 0) {
    // Only a refused protocol can fail here: fall back to a default mutex.
    priority_inheritance_ = false;
    pthread_mutex_init(&mutex_, nullptr);
  }
  pthread_mutexattr_destroy(&attr);
  slab_size_ = slab_bytes(blocks_per_class);
  // Through the counting operator new: the slab is charged to the caller's budget.
  // Never from another pool: the request is always larger than a block.
  slab_ = static_cast<std::byte*>(::operator new(slab_size_ > kMaxBlockBytes ? slab_size_ : kMaxBlockBytes + 1));
  begin_ = reinterpret_cast<std::uintptr_t>(slab_);
  end_ = begin_ + slab_size_;
  std::uintptr_t at = begin_;
  for (std::size_t c = 0; c < kClassCount; ++c) {
    class_begin_[c] = at;
    capacity_[c] = blocks_per_class[c];
    at += capacity_[c] * kClassBytes[c];
  }
  RIVERMAP_POISON(slab_, slab_size_);
  if (slab_size_ == 0) return;
  for (int i = 0; i < static_cast<int>(kMaxPools); ++i) {
    FixedPool* expected = nullptr;
    if (g_pool_slots[i].pool.compare_exchange_strong(expected, this, std::memory_order_acq_rel)) {
      g_pool_slots[i].end.store(end_, std::memory_order_release);
      g_pool_slots[i].begin.store(begin_, std::memory_order_release);
      g_pool_count.fetch_add(1, std::memory_order_acq_rel);
      slot_ = i;
      break;
    }
  }
}

FixedPool::~FixedPool() {
  bool blocks_out = false;
  for (std::size_t c = 0; c < kClassCount; ++c) blocks_out = blocks_out || in_use(c) > 0;
  if (slot_ >= 0 && blocks_out) {
    // Someone still holds blocks (e.g. a library that allocated inside a
    // PoolScope and frees at exit): keep the range registered so that those
    // deletes are recognised and dropped, and leak the slab rather than let
    // free() see a pointer malloc never returned.
    g_orphan_slabs[slot_] = slab_;
    g_pool_slots[slot_].pool.store(kOrphan, std::memory_order_release);
    pthread_mutex_destroy(&mutex_);
    return;
  }
  if (slot_ >= 0) {
    g_pool_slots[slot_].begin.store(0, std::memory_order_release);
    g_pool_slots[slot_].end.store(0, std::memory_order_release);
    g_pool_count.fetch_sub(1, std::memory_order_acq_rel);
    g_pool_slots[slot_].pool.store(nullptr, std::memory_order_release);
  }
  RIVERMAP_UNPOISON(slab_, slab_size_);
  ::operator delete(slab_);
  pthread_mutex_destroy(&mutex_);
}

void FixedPool::lock() const noexcept {
  // Cannot fail on a valid, non-recursive mutex that this thread does not hold
  // (the pool never calls out while holding it).
  [[maybe_unused]] const int rc = pthread_mutex_lock(&mutex_);
  assert(rc == 0);
}
void FixedPool::unlock() const noexcept {
  [[maybe_unused]] const int rc = pthread_mutex_unlock(&mutex_);
  assert(rc == 0);
}

void* FixedPool::allocate(std::size_t size) noexcept {
  if (size > kMaxBlockBytes) return nullptr;
  const std::size_t cls = class_of(size);
  const std::size_t block = kClassBytes[cls];
  lock();
  void* p = nullptr;
  if (free_[cls] != nullptr) {
    FreeBlock* b = free_[cls];
    RIVERMAP_UNPOISON(b, block);
    free_[cls] = b->next;
    p = b;
  } else if (bumped_[cls] < capacity_[cls]) {
    p = reinterpret_cast<void*>(class_begin_[cls] + bumped_[cls] * block);
    ++bumped_[cls];
    RIVERMAP_UNPOISON(p, block);
  }
  if (p != nullptr) {
    const std::size_t used = in_use_[cls].load(std::memory_order_relaxed) + 1;
    in_use_[cls].store(used, std::memory_order_relaxed);
    if (used > high_water_[cls].load(std::memory_order_relaxed)) high_water_[cls].store(used, std::memory_order_relaxed);
  }
  unlock();
  if (p == nullptr) overflows_.fetch_add(1, std::memory_order_relaxed);
  return p;
}

void FixedPool::deallocate(void* p) noexcept {
  const auto a = reinterpret_cast<std::uintptr_t>(p);
  std::size_t cls = kClassCount - 1;
  while (cls > 0 && a < class_begin_[cls]) --cls;
  auto* b = static_cast<FreeBlock*>(p);
  lock();
  b->next = free_[cls];
  free_[cls] = b;
  in_use_[cls].store(in_use_[cls].load(std::memory_order_relaxed) - 1, std::memory_order_relaxed);
  RIVERMAP_POISON(b, kClassBytes[cls]);
  unlock();
}

PoolScope::PoolScope(FixedPool& pool) : previous_(g_pool) {
  if (pool.registered()) g_pool = &pool;  // an unregistered pool's blocks could not be found by delete
}
PoolScope::~PoolScope() { g_pool = previous_; }
}  // namespace rivermap::runtime

namespace {
void* pooled(std::size_t size) noexcept {
  if (g_pool == nullptr || size > rivermap::runtime::FixedPool::kMaxBlockBytes) return nullptr;
  void* p = g_pool->allocate(size);
  if (p != nullptr) ++g_thread_pool_allocs;
  return p;  // nullptr on exhaustion: the caller falls back to the (counted) heap
}
void* counted_alloc(std::size_t size) {
  if (void* p = pooled(size)) return p;
  ++g_thread_allocs;
  g_thread_bytes += size;
  void* p = RIVERMAP_RAW_MALLOC(size == 0 ? 1 : size);
  if (p == nullptr) throw std::bad_alloc();
  return p;
}
void* counted_aligned_alloc(std::size_t size, std::align_val_t align) {
  ++g_thread_allocs;
  g_thread_bytes += size;
  const std::size_t a = static_cast<std::size_t>(align);
  const std::size_t rounded = ((size == 0 ? 1 : size) + a - 1) / a * a;
  void* p = std::aligned_alloc(a, rounded);
  if (p == nullptr) throw std::bad_alloc();
  return p;
}
}  // namespace

void* operator new(std::size_t size) { return counted_alloc(size); }
void* operator new[](std::size_t size) { return counted_alloc(size); }
void* operator new(std::size_t size, const std::nothrow_t&) noexcept {
  if (void* p = pooled(size)) return p;
  ++g_thread_allocs;
  g_thread_bytes += size;
  return RIVERMAP_RAW_MALLOC(size == 0 ? 1 : size);
}
void* operator new[](std::size_t size, const std::nothrow_t&) noexcept {
  if (void* p = pooled(size)) return p;
  ++g_thread_allocs;
  g_thread_bytes += size;
  return RIVERMAP_RAW_MALLOC(size == 0 ? 1 : size);
}
void* operator new(std::size_t size, std::align_val_t align) { return counted_aligned_alloc(size, align); }
void* operator new[](std::size_t size, std::align_val_t align) { return counted_aligned_alloc(size, align); }
// Aligned new never uses a pool, but every delete checks: a pool block may be
// freed through any overload.
void operator delete(void* p) noexcept { release(p); }
void operator delete[](void* p) noexcept { release(p); }
void operator delete(void* p, std::size_t) noexcept { release(p); }
void operator delete[](void* p, std::size_t) noexcept { release(p); }
void operator delete(void* p, std::align_val_t) noexcept { release(p); }
void operator delete[](void* p, std::align_val_t) noexcept { release(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { release(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { release(p); }

#if defined(RIVERMAP_WRAP_MALLOC)
extern "C" {
void* __real_calloc(std::size_t n, std::size_t size);
void* __real_realloc(void* p, std::size_t size);
void* __wrap_malloc(std::size_t size) {
  ++g_thread_allocs;
  return __real_malloc(size);
}
void* __wrap_calloc(std::size_t n, std::size_t size) {
  ++g_thread_allocs;
  return __real_calloc(n, size);
}
void* __wrap_realloc(void* p, std::size_t size) {
  ++g_thread_allocs;
  return __real_realloc(p, size);
}
}
#endif
