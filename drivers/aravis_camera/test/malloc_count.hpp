// Counts every malloc-family call of the process, including those made
// inside shared libraries (GLib, Aravis), which the project's allocation
// hook cannot see: its --wrap=malloc only redirects the test binary's own
// references. malloc_count.cpp defines malloc, calloc, realloc,
// posix_memalign, memalign and aligned_alloc in the test executable; the
// dynamic linker binds the libraries' calls to them and they forward to
// glibc's __libc_* entry points. The hook's __real_malloc resolves to this
// malloc too, so these counts include rivermap's own calls: Aravis' share
// is library_mallocs() minus test::AllocationScope's count.
// Built only outside sanitizer builds (ASan/TSan own malloc).
#pragma once

#include <cstdint>

namespace rivermap::test {

struct LibraryMallocs {
  std::uint64_t thread = 0;   // calls made by the calling thread
  std::uint64_t process = 0;  // calls made by every thread
};
LibraryMallocs library_mallocs();

}  // namespace rivermap::test
