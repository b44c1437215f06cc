// Global allocation hook. operator new is replaced (a C++-sanctioned
// replacement point); malloc-family calls are counted by wrapping the glibc
// symbols through the linker's --wrap, so both C and C++ allocations count.
// Under ASan/TSan the sanitizer owns malloc, so only operator new is hooked
// there; the operator new path is where all C++ containers allocate.
#include "tests/support/alloc_counter.hpp"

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
}

namespace rivermap::test {
std::uint64_t thread_allocation_count() { return g_thread_allocs; }
}  // namespace rivermap::test

namespace {
void* counted_alloc(std::size_t size) {
  ++g_thread_allocs;
  void* p = RIVERMAP_RAW_MALLOC(size == 0 ? 1 : size);
  if (p == nullptr) throw std::bad_alloc();
  return p;
}
void* counted_aligned_alloc(std::size_t size, std::align_val_t align) {
  ++g_thread_allocs;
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
  return RIVERMAP_RAW_MALLOC(size == 0 ? 1 : size);
}
void* operator new[](std::size_t size, const std::nothrow_t&) noexcept {
  ++g_thread_allocs;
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
