# tools/sim: the river mission simulator (`rivermap sim`).
find_package(Eigen3 REQUIRED NO_MODULE)
rivermap_library(rivermap_sim SOURCES world.cpp trajectory.cpp path_obstacles.cpp canopy_grid.cpp sim.cpp camera_render.cpp DEPS rivermap_record Eigen3::Eigen)
if(RIVERMAP_BUILD_TESTS)
  # Generation with its render threads: one short mission in sim_threads_test
  # (the tsan preset's), the rest in sim_test.
  rivermap_test(sim_test SOURCES test/sim_test.cpp DEPS rivermap_sim PROPERTIES TIMEOUT 300)
  rivermap_test(sim_threads_test THREADED SOURCES test/sim_threads_test.cpp DEPS rivermap_sim)
  find_package(OpenCV REQUIRED COMPONENTS core imgproc)
  rivermap_test(camera_render_test SOURCES test/camera_render_test.cpp DEPS rivermap_sim ${OpenCV_LIBS})
  rivermap_test(camera_render_threads_test THREADED SOURCES test/camera_render_threads_test.cpp DEPS rivermap_sim)
  rivermap_test(sim_geometry_test SOURCES test/geometry_test.cpp DEPS rivermap_sim)
endif()
rivermap_benchmark(bench_camera_render SOURCES test/bench_camera_render.cpp DEPS rivermap_sim)

# Docs tool: one laser sweep as PNG (OpenCV for the image).
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
add_executable(render_sweep render_sweep.cpp $<TARGET_OBJECTS:rivermap_alloc_hook>)
target_compile_options(render_sweep PRIVATE ${RIVERMAP_WARNINGS})
target_include_directories(render_sweep PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(render_sweep PRIVATE rivermap_sim ${OpenCV_LIBS})

# Docs tool: one rendered stereo frame (left, right, river mask) as PNG.
add_executable(render_frame render_frame.cpp $<TARGET_OBJECTS:rivermap_alloc_hook>)
target_compile_options(render_frame PRIVATE ${RIVERMAP_WARNINGS})
target_include_directories(render_frame PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(render_frame PRIVATE rivermap_sim ${OpenCV_LIBS})
