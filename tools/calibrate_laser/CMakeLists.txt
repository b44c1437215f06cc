# tools/calibrate_laser: T_m self-calibration (`rivermap calibrate-laser`).
find_package(Eigen3 REQUIRED NO_MODULE)
rivermap_library(rivermap_calibrate_laser SOURCES calibrate_laser.cpp
                 DEPS rivermap_laser_geometry rivermap_record Eigen3::Eigen)
if(RIVERMAP_BUILD_TESTS)
  # On simulator recordings generated in the test (two seeds).
  rivermap_test(calibrate_laser_test SOURCES test/calibrate_laser_test.cpp
                DEPS rivermap_calibrate_laser rivermap_sim PROPERTIES TIMEOUT 600 HEAVY)
endif()
