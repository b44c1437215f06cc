# fig9_paths: the top view and path figures of tools/fig9.sh (paper Fig. 9).
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(Eigen3 REQUIRED NO_MODULE)
add_executable(fig9_paths fig9_paths.cpp $<TARGET_OBJECTS:rivermap_alloc_hook>)
target_compile_options(fig9_paths PRIVATE ${RIVERMAP_WARNINGS})
target_include_directories(fig9_paths SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(fig9_paths PRIVATE rivermap_record Eigen3::Eigen ${OpenCV_LIBS})
