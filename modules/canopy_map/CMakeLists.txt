# canopy_map: canopy height, clearance and flight corridor from the laser
# (paper Sec. VI-B). canopy_grid.cpp is the grid itself (no runtime), reused offline.
rivermap_library(rivermap_canopy_grid SOURCES canopy_grid.cpp DEPS rivermap_core)
rivermap_library(rivermap_canopy_map SOURCES canopy_map.cpp DEPS rivermap_canopy_grid rivermap_runtime)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(canopy_map_test SOURCES test/canopy_grid_test.cpp test/canopy_map_test.cpp DEPS rivermap_canopy_map)
endif()
