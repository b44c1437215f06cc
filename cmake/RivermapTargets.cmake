# Project-wide target helpers. Project code builds with strict warnings as
# errors; generated code (fastddsgen output) is compiled without them.

set(RIVERMAP_WARNINGS -Wall -Wextra -Wpedantic -Werror)
include(${CMAKE_CURRENT_LIST_DIR}/RivermapPch.cmake)

# rivermap_library(NAME SOURCES... [DEPS ...] [NO_PCH]) - NO_PCH: a library
# whose dependencies change how the std headers compile (Aravis's pkg-config
# flags carry -pthread, which defines _REENTRANT) cannot use the precompiled
# headers (cmake/RivermapPch.cmake).
function(rivermap_library name)
  cmake_parse_arguments(ARG "NO_PCH" "" "SOURCES;DEPS" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_compile_options(${name} PRIVATE ${RIVERMAP_WARNINGS})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(${name} PUBLIC ${ARG_DEPS})
  if(NOT ARG_NO_PCH)
    rivermap_use_pch(${name} library)
  endif()
endfunction()

# Sanitizer builds (asan-ubsan, tsan) run 5-50x slower; tests learn it from
# RIVERMAP_SANITIZED (timing-dependent expectations relax) and the sanitizer
# test presets skip the label `heavy` (see rivermap_test).
if(CMAKE_CXX_FLAGS MATCHES "-fsanitize=(address|thread)")
  set(RIVERMAP_SANITIZED ON)
else()
  set(RIVERMAP_SANITIZED OFF)
endif()
# Tests learn from RIVERMAP_SLOW_TESTS that everything runs several times
# slower than natively: under a sanitizer, or emulated (an aarch64 build's
# tests under QEMU, platform/aarch64/toolchain.cmake). Timing-dependent
# expectations relax; what a run must compute does not.
if(CMAKE_CROSSCOMPILING AND CMAKE_CROSSCOMPILING_EMULATOR)
  set(RIVERMAP_EMULATED ON)
else()
  set(RIVERMAP_EMULATED OFF)
endif()
if(RIVERMAP_SANITIZED OR RIVERMAP_EMULATED)
  set(RIVERMAP_SLOW_TESTS ON)
else()
  set(RIVERMAP_SLOW_TESTS OFF)
endif()
# Emulated, every test's TIMEOUT is this many times its native one (QEMU
# ran the VO twin test 10.7x slower than natively here, and ctest runs two at once).
if(RIVERMAP_EMULATED)
  set(RIVERMAP_TIMEOUT_SCALE 10)
else()
  set(RIVERMAP_TIMEOUT_SCALE 1)
endif()

# rivermap_scale_timeouts(LIST_VAR): multiplies the value after each TIMEOUT
# in a test-property list by RIVERMAP_TIMEOUT_SCALE.
function(rivermap_scale_timeouts var)
  set(out "")
  set(next_is_timeout OFF)
  foreach(item IN LISTS ${var})
    if(next_is_timeout)
      math(EXPR item "${item} * ${RIVERMAP_TIMEOUT_SCALE}")
      set(next_is_timeout OFF)
    elseif(item STREQUAL "TIMEOUT")
      set(next_is_timeout ON)
    endif()
    list(APPEND out "${item}")
  endforeach()
  set(${var} "${out}" PARENT_SCOPE)
endfunction()

# The tests with threads of their own (THREADED below), and what they run:
# the tsan preset builds and runs only these (`tools/dev`); TSan has nothing
# to say about single-threaded code, and the whole tree under it would take a
# quarter of the CI budget.
add_custom_target(rivermap_threaded_tests)
# Every test program but the heavy ones: what the asan-ubsan preset builds.
add_custom_target(rivermap_sanitized_tests)

# rivermap_test(NAME SOURCES... [DEPS ...] [PROPERTIES ...] [HEAVY] [THREADED [NO_TSAN]]) - one
# gtest binary, registered with ctest (each test 120 s at most unless
# PROPERTIES says otherwise). HEAVY marks end-to-end runs over minutes of
# simulated mission: they carry the ctest label `heavy`, which the release
# preset runs and the sanitizer presets exclude (their code paths are covered
# there by the short unit and fixture tests; a full mission under TSan takes
# longer than the CI budget). THREADED marks tests of code that runs threads
# (the flight runtime, DDS, drivers, the realtime CLI, the renderer): label
# `threads`, the tsan preset's selection. NO_TSAN keeps such a program out of
# the tsan build: the CLI tests, which run the rivermap binary and so the
# whole tree (under TSan that build and its fixture mission took 6 of the
# CI's 45 minutes); the threads they run are the flight runtime's, DDS's and
# the drivers', each under TSan in its own tests. The others are labelled
# `unit`. The sanitizer presets select by label: for a program a preset did
# not build, gtest_discover_tests registers a test `NAME_NOT_BUILT` that
# fails and has no label, so the selection leaves it out.
#
# CI (`tools/dev test`): release runs every test (the allocation counts see
# malloc only there: the sanitizers own it), asan-ubsan runs `unit` and
# `threads`, tsan runs `threads`.
function(rivermap_test name)
  cmake_parse_arguments(ARG "HEAVY;THREADED;NO_TSAN" "" "SOURCES;DEPS;PROPERTIES" ${ARGN})
  if(NOT ARG_PROPERTIES)
    set(ARG_PROPERTIES TIMEOUT 120)
  endif()
  rivermap_scale_timeouts(ARG_PROPERTIES)
  # One label per test (a list value would not survive gtest_discover_tests'
  # PROPERTIES); a heavy test runs in no sanitizer preset anyway.
  if(ARG_HEAVY)
    # A high COST makes ctest start the long tests first, also on a fresh
    # clone that has no timing history, so they do not end the run alone.
    list(APPEND ARG_PROPERTIES LABELS heavy COST 1000)
  elseif(ARG_THREADED)
    list(APPEND ARG_PROPERTIES LABELS threads)
  else()
    list(APPEND ARG_PROPERTIES LABELS unit)
  endif()
  add_executable(${name} ${ARG_SOURCES} $<TARGET_OBJECTS:rivermap_alloc_hook_test>)
  target_compile_options(${name} PRIVATE ${RIVERMAP_WARNINGS})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} rivermap_test_support GTest::gtest GTest::gmock GTest::gtest_main)
  rivermap_use_pch(${name} program)
  if(RIVERMAP_SANITIZED)
    target_compile_definitions(${name} PRIVATE RIVERMAP_SANITIZED=1)
  endif()
  if(RIVERMAP_SLOW_TESTS)
    target_compile_definitions(${name} PRIVATE RIVERMAP_SLOW_TESTS=1)
  endif()
  if(RIVERMAP_EMULATED)
    target_compile_definitions(${name} PRIVATE RIVERMAP_EMULATED=1)
    # Test discovery runs the program under the emulator, which preloads the
    # socket shim (platform/aarch64/toolchain.cmake): build the shim first.
    if(CMAKE_SYSTEM_PROCESSOR STREQUAL "aarch64")
      add_dependencies(${name} rivermap_qemu_socket_shim)
    endif()
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES ${ARG_PROPERTIES})
  if(ARG_THREADED AND NOT ARG_NO_TSAN)
    add_dependencies(rivermap_threaded_tests ${name})
  endif()
  if(NOT ARG_HEAVY)
    add_dependencies(rivermap_sanitized_tests ${name})
  endif()
endfunction()

# rivermap_benchmark(NAME SOURCES... [DEPS ...])
function(rivermap_benchmark name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  if(NOT RIVERMAP_BUILD_BENCHMARKS)
    return()
  endif()
  add_executable(${name} ${ARG_SOURCES} $<TARGET_OBJECTS:rivermap_alloc_hook>)
  target_compile_options(${name} PRIVATE ${RIVERMAP_WARNINGS})
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} benchmark::benchmark)
endfunction()
