# motor_emulator: the sweep motor's encoder and the sync lines as a LineSource
# in real time (gpiod+sim://), for `rivermap fly` and demos without a gpiochip.
rivermap_library(rivermap_motor_emulator SOURCES motor_line_source.cpp DEPS rivermap_gpio_encoder)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(motor_emulator_test SOURCES test/motor_emulator_test.cpp DEPS rivermap_motor_emulator
    PROPERTIES TIMEOUT 60)
endif()
