# laser_registration: eq. 1 registration + deskew (registration.cpp, reusable
# by the calibration tool) and the module around it.
find_package(Eigen3 REQUIRED NO_MODULE)
rivermap_library(rivermap_laser_geometry SOURCES registration.cpp DEPS rivermap_msgs rivermap_clock Eigen3::Eigen)
rivermap_library(rivermap_laser_registration SOURCES laser_registration.cpp DEPS rivermap_laser_geometry rivermap_runtime)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(laser_registration_test SOURCES test/registration_test.cpp test/laser_registration_test.cpp
                DEPS rivermap_laser_registration)
  # End to end against the simulator (3 s of the smoke mission, rendered once).
  rivermap_test(laser_registration_sim_test SOURCES test/sim_registration_test.cpp
                DEPS rivermap_laser_registration rivermap_sim rivermap_record PROPERTIES TIMEOUT 300)
endif()
rivermap_benchmark(bench_laser_registration SOURCES test/bench_registration.cpp DEPS rivermap_laser_geometry)
