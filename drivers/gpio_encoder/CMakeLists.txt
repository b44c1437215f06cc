# GPIO encoder: the sweep motor's quadrature encoder (A/B/index) and the
# laser-sync and camera-strobe lines over libgpiod 1.6; the pure decoder and
# sync stamper, the LineSource seam (libgpiod and a scripted fake), the driver.
find_package(PkgConfig REQUIRED)
pkg_check_modules(GPIOD REQUIRED IMPORTED_TARGET libgpiod)

rivermap_library(rivermap_gpio_encoder
  SOURCES line_source.cpp quadrature_decoder.cpp sync_stamper.cpp gpio_encoder_driver.cpp
  DEPS rivermap_msgs rivermap_config rivermap_clock PkgConfig::GPIOD Threads::Threads)

if(RIVERMAP_BUILD_TESTS)
  rivermap_test(gpio_encoder_decoder_test
    SOURCES test/quadrature_decoder_test.cpp test/sync_stamper_test.cpp
    DEPS rivermap_gpio_encoder PROPERTIES TIMEOUT 30)
  rivermap_test(gpio_encoder_driver_test THREADED
    SOURCES test/gpio_encoder_driver_test.cpp test/gpiod_uri_test.cpp
    DEPS rivermap_gpio_encoder PROPERTIES TIMEOUT 30)
endif()
