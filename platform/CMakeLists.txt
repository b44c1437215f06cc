# platform/: the runtime every module plugs into. Each subfolder is one
# library with its tests in test/ beside it.
rivermap_library(rivermap_core SOURCES core/status.cpp core/sha256.cpp core/atomic_file.cpp)
rivermap_library(rivermap_clock SOURCES clock/clock.cpp)

add_subdirectory(mcap)
add_subdirectory(config)

# The allocation hook: an object library so that its operator new
# replacement is always linked (a static archive member could be skipped).
add_library(rivermap_alloc_hook OBJECT runtime/alloc_hook.cpp)
target_compile_options(rivermap_alloc_hook PRIVATE ${RIVERMAP_WARNINGS})
target_include_directories(rivermap_alloc_hook PUBLIC ${PROJECT_SOURCE_DIR})
# Variant for test binaries: also counts malloc/calloc/realloc.
add_library(rivermap_alloc_hook_test OBJECT runtime/alloc_hook.cpp)
target_compile_options(rivermap_alloc_hook_test PRIVATE ${RIVERMAP_WARNINGS})
target_include_directories(rivermap_alloc_hook_test PUBLIC ${PROJECT_SOURCE_DIR})
if(NOT CMAKE_CXX_FLAGS MATCHES "sanitize")
  target_compile_definitions(rivermap_alloc_hook_test PRIVATE RIVERMAP_WRAP_MALLOC)
endif()

rivermap_library(rivermap_runtime
  SOURCES runtime/replay_scheduler.cpp runtime/health_state.cpp runtime/configure_module.cpp
          runtime/insn_marker.cpp
  DEPS rivermap_msgs rivermap_config rivermap_clock)
rivermap_library(rivermap_record SOURCES record/recording.cpp record/read_ahead.cpp DEPS rivermap_mcap rivermap_runtime)
add_subdirectory(dds)
add_subdirectory(flight)

if(RIVERMAP_BUILD_TESTS)
  rivermap_test(atomic_file_test SOURCES core/test/atomic_file_test.cpp DEPS rivermap_core)
  rivermap_test(runtime_test SOURCES runtime/test/replay_scheduler_test.cpp runtime/test/rate_gate_test.cpp
                runtime/test/latency_histogram_test.cpp DEPS rivermap_runtime)
  rivermap_test(fixed_pool_test THREADED SOURCES runtime/test/fixed_pool_test.cpp DEPS rivermap_runtime)
  rivermap_test(record_test SOURCES record/test/recording_test.cpp DEPS rivermap_record)
  rivermap_test(read_ahead_test THREADED SOURCES record/test/read_ahead_test.cpp DEPS rivermap_record)
endif()
