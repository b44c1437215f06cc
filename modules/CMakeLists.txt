# modules/: one folder per module (header = specification, source, tests).
add_subdirectory(sensor_watchdog)
add_subdirectory(velocity_limits)
add_subdirectory(laser_registration)
add_subdirectory(river_segmentation)
add_subdirectory(stereo_vo)
add_subdirectory(state_estimator)
add_subdirectory(river_map)
add_subdirectory(canopy_map)

# The module graph that `rivermap run` builds, in configure order.
rivermap_library(rivermap_modules SOURCES registry.cpp DEPS rivermap_sensor_watchdog rivermap_laser_registration rivermap_velocity_limits rivermap_river_segmentation rivermap_stereo_vo rivermap_state_estimator rivermap_canopy_map rivermap_river_map)
