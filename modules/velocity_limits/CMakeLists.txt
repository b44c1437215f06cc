# The laser's detection-confidence / safe-velocity model (paper eq. 2-6).
rivermap_library(rivermap_detection_confidence SOURCES detection_confidence.cpp DEPS rivermap_core)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(detection_confidence_test SOURCES test/detection_confidence_test.cpp DEPS rivermap_detection_confidence)
endif()

# The rolling local OctoMap and the FCL collision check (unknown = occupied).
find_package(octomap REQUIRED)
find_package(fcl REQUIRED)
find_package(Eigen3 REQUIRED NO_MODULE)
rivermap_library(rivermap_local_map SOURCES local_map.cpp collision.cpp DEPS rivermap_core ${OCTOMAP_LIBRARIES} fcl Eigen3::Eigen)
target_include_directories(rivermap_local_map SYSTEM PUBLIC ${OCTOMAP_INCLUDE_DIRS})
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(local_map_test SOURCES test/local_map_test.cpp DEPS rivermap_local_map)
  rivermap_test(collision_test SOURCES test/collision_test.cpp DEPS rivermap_local_map)
endif()
rivermap_benchmark(bench_local_map SOURCES test/bench_local_map.cpp DEPS rivermap_local_map)

# The velocity_limits module: limits per direction, obstacle distances, fail-safe, collision answers.
rivermap_library(rivermap_velocity_limits SOURCES limits.cpp velocity_limits.cpp
                 DEPS rivermap_local_map rivermap_detection_confidence rivermap_runtime)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(velocity_limits_test SOURCES test/velocity_limits_test.cpp DEPS rivermap_velocity_limits rivermap_eval)
  # End to end on the simulator (10 s of the smoke mission through laser_registration and this module).
  rivermap_test(velocity_limits_sim_test SOURCES test/sim_velocity_limits_test.cpp
                DEPS rivermap_velocity_limits rivermap_laser_registration rivermap_sim rivermap_record rivermap_eval
                PROPERTIES TIMEOUT 600)
endif()
rivermap_benchmark(bench_velocity_limits SOURCES test/bench_velocity_limits.cpp DEPS rivermap_velocity_limits)
