// Bytes the process currently holds on the heap, for checking a module's
// configure-time allocations against its declared memory budget.
#pragma once

#include <cstddef>

namespace rivermap::runtime {

// glibc's mallinfo2 (all arenas), or the sanitizer allocator's count when
// built with ASan/TSan (which replace malloc).
std::size_t heap_bytes_in_use();

}  // namespace rivermap::runtime
