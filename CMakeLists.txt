cmake_minimum_required(VERSION 3.25)
project(rivermap VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)

option(RIVERMAP_BUILD_TESTS "Build the test suite" ON)
option(RIVERMAP_BUILD_BENCHMARKS "Build the Google Benchmark programs" ON)
option(RIVERMAP_BUILD_FUZZERS "Build libFuzzer targets (needs clang)" OFF)
option(RIVERMAP_USE_GOLD "Link with binutils' gold when the compiler takes -fuse-ld=gold" ON)

# gold links our ~60 test programs several times faster than ld.bfd (the
# rivermap binary: 0.19 s against 0.98 s), which is minutes of CI over the
# three build presets. It is part of binutils, so nothing is added.
if(RIVERMAP_USE_GOLD)
  include(CheckLinkerFlag)
  check_linker_flag(CXX "-fuse-ld=gold" RIVERMAP_HAS_GOLD)
  if(RIVERMAP_HAS_GOLD)
    add_link_options(-fuse-ld=gold)
  endif()
endif()

include(cmake/RivermapTargets.cmake)

find_package(fastcdr REQUIRED)
find_package(fastrtps REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(YAMLCPP REQUIRED IMPORTED_TARGET yaml-cpp)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET libzstd)
pkg_check_modules(LZ4 REQUIRED IMPORTED_TARGET liblz4)
find_package(Threads REQUIRED)

if(RIVERMAP_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
  add_subdirectory(tests/support)
endif()
if(RIVERMAP_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED)
endif()
rivermap_pch_setup()

add_subdirectory(idl)
add_subdirectory(platform)
add_subdirectory(modules)
add_subdirectory(drivers)
add_subdirectory(tools)
if(RIVERMAP_BUILD_TESTS)
  add_subdirectory(tests)
endif()

