// See malloc_count.hpp. Each entry point counts the call (a thread-local in
// the executable's static TLS, so it is usable from the first allocation of
// every thread) and forwards to glibc. free() is not replaced: every block
// still comes from glibc's allocator.
#include "drivers/aravis_camera/test/malloc_count.hpp"

#include <atomic>
#include <cerrno>
#include <cstddef>
#include <cstdlib>
#include <malloc.h>

extern "C" {
void* __libc_malloc(std::size_t size);
void* __libc_calloc(std::size_t n, std::size_t size);
void* __libc_realloc(void* p, std::size_t size);
void* __libc_memalign(std::size_t alignment, std::size_t size);
}

namespace {
__attribute__((tls_model("initial-exec"))) thread_local std::uint64_t t_calls = 0;
std::atomic<std::uint64_t> g_calls{0};

inline void count() {
  ++t_calls;
  g_calls.fetch_add(1, std::memory_order_relaxed);
}
}  // namespace

namespace rivermap::test {
LibraryMallocs library_mallocs() { return {t_calls, g_calls.load(std::memory_order_relaxed)}; }
}  // namespace rivermap::test

extern "C" {

void* malloc(std::size_t size) noexcept {
  count();
  return __libc_malloc(size);
}

void* calloc(std::size_t n, std::size_t size) noexcept {
  count();
  return __libc_calloc(n, size);
}

void* realloc(void* p, std::size_t size) noexcept {
  count();
  return __libc_realloc(p, size);
}

void* memalign(std::size_t alignment, std::size_t size) noexcept {
  count();
  return __libc_memalign(alignment, size);
}

void* aligned_alloc(std::size_t alignment, std::size_t size) noexcept {
  count();
  return __libc_memalign(alignment, size);
}

int posix_memalign(void** out, std::size_t alignment, std::size_t size) noexcept {
  if (alignment < sizeof(void*) || (alignment & (alignment - 1)) != 0) return EINVAL;
  count();
  void* p = __libc_memalign(alignment, size);
  if (p == nullptr && size != 0) return ENOMEM;
  *out = p;
  return 0;
}

}  // extern "C"
