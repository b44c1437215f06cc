rivermap_library(rivermap_sensor_watchdog SOURCES sensor_watchdog.cpp DEPS rivermap_runtime)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(sensor_watchdog_test SOURCES test/sensor_watchdog_test.cpp DEPS rivermap_sensor_watchdog)
endif()
