# Flight mode: modules on the static thread table, over DDS.
rivermap_library(rivermap_flight SOURCES flight_runtime.cpp DEPS rivermap_runtime rivermap_dds Threads::Threads)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(flight_test THREADED SOURCES test/flight_runtime_test.cpp DEPS rivermap_flight)
endif()
