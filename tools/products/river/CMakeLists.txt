# River products (issue 8): map PNG + world file, GeoJSON, centerline and width,
# from the RiverMapTiles of a run (river_products.hpp).
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
rivermap_library(rivermap_products_river SOURCES river_products.cpp DEPS rivermap_record ${OpenCV_LIBS})
target_include_directories(rivermap_products_river SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(river_products_test SOURCES test/river_products_test.cpp DEPS rivermap_products_river)
endif()
