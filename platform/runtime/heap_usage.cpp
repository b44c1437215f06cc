#include "platform/runtime/heap_usage.hpp"

#include <malloc.h>

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#include <sanitizer/allocator_interface.h>
#define RIVERMAP_SANITIZER_HEAP 1
#endif

namespace rivermap::runtime {

std::size_t heap_bytes_in_use() {
#if defined(RIVERMAP_SANITIZER_HEAP)
  return __sanitizer_get_current_allocated_bytes();
#else
  const struct mallinfo2 info = mallinfo2();
  return info.uordblks + info.hblkhd;  // arena chunks in use + mmapped chunks
#endif
}

}  // namespace rivermap::runtime
