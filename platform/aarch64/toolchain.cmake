# Cross-compiles rivermap for the flight board: 64-bit ARM (aarch64) Linux,
# with Debian 12's crossbuild-essential-arm64 and a sysroot unpacked from
# Debian's arm64 packages by tools/aarch64/aarch64.sh (see the README).
#
#   cmake -S . -B build/aarch64 -G Ninja \
#     -DCMAKE_TOOLCHAIN_FILE=platform/aarch64/toolchain.cmake \
#     -DRIVERMAP_AARCH64_SYSROOT=/path/to/sysroot
#
# Tests run under user-mode QEMU, which loads the sysroot's dynamic loader and
# libraries (-L): ctest runs every test program through it.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)

set(RIVERMAP_AARCH64_SYSROOT "$ENV{RIVERMAP_AARCH64_SYSROOT}" CACHE PATH
    "Root of the unpacked Debian arm64 packages")
if(NOT RIVERMAP_AARCH64_SYSROOT OR NOT EXISTS "${RIVERMAP_AARCH64_SYSROOT}/usr/include")
  message(FATAL_ERROR "RIVERMAP_AARCH64_SYSROOT='${RIVERMAP_AARCH64_SYSROOT}' is not a sysroot; "
                      "make one with: tools/aarch64/aarch64.sh sysroot")
endif()
# try_compile projects see only what is forwarded.
list(APPEND CMAKE_TRY_COMPILE_PLATFORM_VARIABLES RIVERMAP_AARCH64_SYSROOT)

set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)
set(CMAKE_SYSROOT "${RIVERMAP_AARCH64_SYSROOT}")
set(CMAKE_FIND_ROOT_PATH "${RIVERMAP_AARCH64_SYSROOT}")
# Programs run on the build machine (fastddsgen, java); everything linked or
# included comes from the sysroot.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
set(CMAKE_LIBRARY_ARCHITECTURE aarch64-linux-gnu)

# pkg-config must read the arm64 .pc files and prefix their paths.
set(ENV{PKG_CONFIG_DIR} "")
set(ENV{PKG_CONFIG_LIBDIR}
    "${RIVERMAP_AARCH64_SYSROOT}/usr/lib/aarch64-linux-gnu/pkgconfig:${RIVERMAP_AARCH64_SYSROOT}/usr/share/pkgconfig")
set(ENV{PKG_CONFIG_SYSROOT_DIR} "${RIVERMAP_AARCH64_SYSROOT}")

# The linker must find the libraries that the sysroot's libraries need in turn.
set(_rivermap_rpath_link
    "-Wl,-rpath-link,${RIVERMAP_AARCH64_SYSROOT}/usr/lib/aarch64-linux-gnu:${RIVERMAP_AARCH64_SYSROOT}/lib/aarch64-linux-gnu")
set(CMAKE_EXE_LINKER_FLAGS_INIT "${_rivermap_rpath_link}")
set(CMAKE_SHARED_LINKER_FLAGS_INIT "${_rivermap_rpath_link}")

find_program(RIVERMAP_QEMU_AARCH64 NAMES qemu-aarch64-static qemu-aarch64)
if(RIVERMAP_QEMU_AARCH64)
  # The shim works around a socket option QEMU 7.2 lacks
  # (tools/aarch64/qemu_socket_shim.c); tools/aarch64 builds it to this path.
  set(CMAKE_CROSSCOMPILING_EMULATOR
      "${RIVERMAP_QEMU_AARCH64};-L;${RIVERMAP_AARCH64_SYSROOT};-E;LD_PRELOAD=${CMAKE_BINARY_DIR}/aarch64/librivermap_qemu_socket_shim.so")
endif()
