# tools/sim: the river mission simulator (`rivermap sim`).
find_package(Eigen3 REQUIRED NO_MODULE)
rivermap_library(rivermap_sim SOURCES world.cpp trajectory.cpp sim.cpp DEPS rivermap_record Eigen3::Eigen)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(sim_test SOURCES test/sim_test.cpp DEPS rivermap_sim)
endif()
