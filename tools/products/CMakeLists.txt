# Mission products (issue 8): files a hydrologist or ecologist opens, made
# from a run's outputs. river/: the 2D river map and width; canopy/: canopy
# height, clearance, the cloud and the OctoMap.
add_subdirectory(river)
add_subdirectory(canopy)

# Both parts into RUN_DIR/products with products.json (`rivermap run`, `rivermap products`).
rivermap_library(rivermap_products SOURCES products.cpp DEPS rivermap_products_river rivermap_products_canopy)
