# river_map: Section VI of the paper, the global 2D river evidence grid.
find_package(Eigen3 REQUIRED NO_MODULE)
rivermap_library(rivermap_river_map SOURCES river_map.cpp water_projection.cpp DEPS Eigen3::Eigen rivermap_runtime)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(river_map_test SOURCES test/river_map_test.cpp DEPS rivermap_river_map)
endif()
if(RIVERMAP_BUILD_TESTS)
  # End to end against the simulator (the true river masks): map IoU, bank and width error.
  rivermap_test(river_map_sim_test SOURCES test/sim_river_map_test.cpp
                DEPS rivermap_river_map rivermap_sim rivermap_record rivermap_eval rivermap_products_river
                PROPERTIES TIMEOUT 300 HEAVY)
endif()
