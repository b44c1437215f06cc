# Canopy products (issue 8): canopy_height.csv/.png, clearance.png, cloud.ply
# and map.bt from a run's outputs.mcap; the comparison with rt/gt/canopy_grid.
find_package(octomap REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
rivermap_library(rivermap_products_canopy SOURCES canopy_products.cpp
                 DEPS rivermap_canopy_map rivermap_record ${OCTOMAP_LIBRARIES} ${OpenCV_LIBS})
target_include_directories(rivermap_products_canopy SYSTEM PUBLIC ${OCTOMAP_INCLUDE_DIRS} ${OpenCV_INCLUDE_DIRS})
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(canopy_products_test SOURCES test/canopy_products_test.cpp DEPS rivermap_products_canopy)
endif()
