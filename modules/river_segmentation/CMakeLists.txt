# river_segmentation: Section IV of the paper (segmenter.cpp: the algorithm,
# reusable by tools) and the module around it.
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(OpenCV REQUIRED COMPONENTS core imgproc)
rivermap_library(rivermap_river_segmenter SOURCES segmenter.cpp DEPS Eigen3::Eigen ${OpenCV_LIBS})
target_include_directories(rivermap_river_segmenter SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
rivermap_library(rivermap_river_segmentation SOURCES river_segmentation.cpp DEPS rivermap_river_segmenter rivermap_runtime)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(river_segmentation_test SOURCES test/segmenter_test.cpp test/river_segmentation_test.cpp
                DEPS rivermap_river_segmentation)
  # End to end against the simulator (a few seconds of the smoke mission, rendered once).
  # (imgcodecs: its RIVERSEG_DUMP tuning aid writes PNGs.)
  find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
  rivermap_test(river_segmentation_sim_test SOURCES test/sim_segmentation_test.cpp
                DEPS rivermap_river_segmentation rivermap_sim rivermap_record ${OpenCV_LIBS} PROPERTIES TIMEOUT 300 HEAVY)
endif()
rivermap_benchmark(bench_river_segmentation SOURCES test/bench_segmentation.cpp DEPS rivermap_river_segmentation rivermap_sim)
