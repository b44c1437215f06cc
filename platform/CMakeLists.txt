# platform/: the runtime every module plugs into. Each subfolder is one
# library with its tests in test/ beside it.
rivermap_library(rivermap_core SOURCES core/status.cpp core/sha256.cpp)
rivermap_library(rivermap_clock SOURCES clock/clock.cpp)

add_subdirectory(mcap)
add_subdirectory(config)

rivermap_library(rivermap_runtime
  SOURCES runtime/replay_scheduler.cpp runtime/health_state.cpp runtime/heap_usage.cpp
  DEPS rivermap_msgs rivermap_config rivermap_clock)
rivermap_library(rivermap_record SOURCES record/recording.cpp DEPS rivermap_mcap rivermap_runtime)
rivermap_library(rivermap_dds SOURCES dds/dds.cpp DEPS rivermap_msgs rivermap_config fastrtps)
