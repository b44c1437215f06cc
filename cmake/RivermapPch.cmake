# Precompiled headers. A third of a test source's compile time here went to
# parsing the same std, Eigen and gtest headers (se3_test.cpp: 11.9 s, and
# 7.7 s with them precompiled), once per file and per build configuration;
# CI builds the tree in four GCC configurations. With GCC, every project
# target reads one precompiled header per kind of target instead.
#
# GCC rejects a precompiled header built with other code-generation flags
# (-fPIC against -fPIE, another -g level) or with macros the headers look at
# defined otherwise than in the user, and falls back to the header text:
# slow, and an error in a target without Eigen's include path. Hence one
# donor target per kind, each compiled exactly like its users:
#   rivermap_pch_library  static libraries (-fPIC): std and Eigen
#   rivermap_pch_program  test programs (-fPIE): std, Eigen, gtest
# Extra -D definitions on a user (e.g. RIVERMAP_CLI_PATH) do not invalidate
# them: no precompiled header mentions them. A missing one does: the
# benchmarks, which lack gtest's GTEST_HAS_PTHREAD, parse their headers: ten
# programs of one source each, built in the release preset only. A donor of
# their own (a donor's header took 12-18 s to compile in release builds
# here) was not tried.
#
# GCC 12 does not carry `#pragma GCC diagnostic` state through a
# precompiled header. libstdc++'s char_traits.h turns off three middle-end
# warnings around its inlined copies that way; without that, -O3
# std::string code trips them falsely (a vector<string>::push_back in
# replay_scheduler_test.cpp did: -Warray-bounds). Users of the precompiled
# headers turn them off instead, and so lose them for their own code too;
# the asan-ubsan preset checks bounds at run time.
#
# The headers are forced in ahead of every source, which hides a missing
# #include; `-DRIVERMAP_PCH=OFF` builds without them, and so does the clang
# fuzz preset (only GCC's rules above were worked out).
option(RIVERMAP_PCH "Precompile the common std, Eigen and gtest headers (GCC)" ON)

set(RIVERMAP_PCH_ACTIVE OFF)
if(RIVERMAP_PCH AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  set(RIVERMAP_PCH_ACTIVE ON)
endif()

# The std headers that at least ~10 project files include, and Eigen's dense
# module (Core, Geometry, Cholesky, LU, QR, SVD, Eigenvalues).
set(RIVERMAP_PCH_COMMON_HEADERS
  <algorithm> <array> <atomic> <chrono> <cmath> <cstddef> <cstdint> <cstdio>
  <cstdlib> <cstring> <functional> <limits> <map> <memory> <mutex> <numbers>
  <optional> <random> <span> <sstream> <string> <string_view> <thread>
  <utility> <vector>
  <Eigen/Dense>)

set(RIVERMAP_PCH_WARNINGS -Wno-array-bounds -Wno-stringop-overflow -Wno-stringop-overread)

# rivermap_pch_setup(): creates the donors; call once, after GTest is found.
function(rivermap_pch_setup)
  if(NOT RIVERMAP_PCH_ACTIVE)
    return()
  endif()
  find_package(Eigen3 REQUIRED NO_MODULE)
  set(anchor ${PROJECT_SOURCE_DIR}/cmake/pch_anchor.cpp)

  add_library(rivermap_pch_library STATIC ${anchor})
  target_compile_options(rivermap_pch_library PRIVATE ${RIVERMAP_WARNINGS} ${RIVERMAP_PCH_WARNINGS})
  target_link_libraries(rivermap_pch_library PRIVATE Eigen3::Eigen)
  target_precompile_headers(rivermap_pch_library PRIVATE ${RIVERMAP_PCH_COMMON_HEADERS})

  if(RIVERMAP_BUILD_TESTS)
    add_executable(rivermap_pch_program ${anchor})
    target_compile_options(rivermap_pch_program PRIVATE ${RIVERMAP_WARNINGS} ${RIVERMAP_PCH_WARNINGS})
    target_link_libraries(rivermap_pch_program PRIVATE Eigen3::Eigen GTest::gtest)
    target_precompile_headers(rivermap_pch_program PRIVATE ${RIVERMAP_PCH_COMMON_HEADERS} <gtest/gtest.h>)
  endif()
endfunction()

# rivermap_use_pch(TARGET library|program)
function(rivermap_use_pch target kind)
  if(RIVERMAP_PCH_ACTIVE)
    target_precompile_headers(${target} REUSE_FROM rivermap_pch_${kind})
    target_compile_options(${target} PRIVATE ${RIVERMAP_PCH_WARNINGS})
  endif()
endfunction()
