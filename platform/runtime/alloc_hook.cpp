// Global allocation hook, linked into every rivermap program and test.
// operator new is replaced (a C++-sanctioned replacement point) and counts,
// per thread, the allocations and the bytes requested: the runtime checks a
// module's configure() against its memory budget with the byte count (exact
// and deterministic, unlike allocator statistics), and tests prove
// allocation-free steps with the allocation count. In test binaries the
// malloc family is counted too, by wrapping the glibc symbols with the
// linker's --wrap (RIVERMAP_WRAP_MALLOC); under ASan/TSan the sanitizer owns
// malloc, so only operator new is hooked there.
#include "platform/runtime/alloc_hook.hpp"

#include <cstdlib>
#include <new>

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
}  // namespace

namespace rivermap::runtime {
std::uint64_t thread_allocation_count() { return g_thread_allocs; }
std::uint64_t thread_allocated_bytes() { return g_thread_bytes; }
std::uint64_t thread_runtime_bytes() { return g_runtime_bytes; }
RuntimeAllocationScope::RuntimeAllocationScope() : start_(g_thread_bytes) { ++g_runtime_depth; }
RuntimeAllocationScope::~RuntimeAllocationScope() {
  if (--g_runtime_depth == 0) g_runtime_bytes += g_thread_bytes - start_;  // nested scopes count once
}
}  // namespace rivermap::runtime

namespace {
void* counted_alloc(std::size_t size) {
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
  ++g_thread_allocs;
  g_thread_bytes += size;
  return RIVERMAP_RAW_MALLOC(size == 0 ? 1 : size);
}
void* operator new[](std::size_t size, const std::nothrow_t&) noexcept {
  ++g_thread_allocs;
  g_thread_bytes += size;
  return RIVERMAP_RAW_MALLOC(size == 0 ? 1 : size);
}
void* operator new(std::size_t size, std::align_val_t align) { return counted_aligned_alloc(size, align); }
void* operator new[](std::size_t size, std::align_val_t align) { return counted_aligned_alloc(size, align); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }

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
