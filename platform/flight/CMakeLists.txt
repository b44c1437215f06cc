# Flight mode: modules on the static thread table, over DDS.
rivermap_library(rivermap_flight SOURCES flight_runtime.cpp DEPS rivermap_runtime rivermap_dds Threads::Threads)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(flight_test THREADED SOURCES test/flight_runtime_test.cpp DEPS rivermap_flight)
  # Holds a core at SCHED_FIFO for seconds: alone, so as not to starve a
  # test beside it.
  rivermap_test(flight_load_test THREADED SOURCES test/flight_load_test.cpp DEPS rivermap_flight
                PROPERTIES RUN_SERIAL TRUE TIMEOUT 120)
endif()
