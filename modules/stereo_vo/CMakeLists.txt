# stereo_vo: Section V's visual odometry (stereo_odometry.cpp: the algorithm,
# reusable by tools and benchmarks) and the module around it.
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(OpenCV REQUIRED COMPONENTS core imgproc calib3d imgcodecs)
rivermap_library(rivermap_stereo_odometry SOURCES stereo_odometry.cpp DEPS Eigen3::Eigen)
rivermap_library(rivermap_stereo_vo SOURCES stereo_vo.cpp DEPS rivermap_stereo_odometry rivermap_runtime opencv_core opencv_imgproc opencv_calib3d)
target_include_directories(rivermap_stereo_vo SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(stereo_vo_test SOURCES test/geometry_test.cpp test/synthetic_test.cpp test/stereo_vo_test.cpp
                DEPS rivermap_stereo_vo rivermap_sim)
  # The SIMD twins of the image kernels (simd.hpp), native against portable:
  # a program of its own, light enough for the aarch64 subset that CI runs
  # under QEMU (tools/aarch64/aarch64.sh ci).
  rivermap_test(stereo_vo_simd_test SOURCES test/simd_test.cpp DEPS rivermap_stereo_odometry
                PROPERTIES TIMEOUT 600)
  # End to end against the simulator (10 s of the smoke mission, rendered once per rate).
  rivermap_test(stereo_vo_sim_test SOURCES test/sim_vo_test.cpp
                DEPS rivermap_stereo_vo rivermap_sim rivermap_record PROPERTIES TIMEOUT 600 HEAVY)
  # The EuRoC V1_01 excerpt (skips when ../shared/data/euroc_v101_micro is absent).
  rivermap_test(stereo_vo_euroc_test SOURCES test/euroc_vo_test.cpp
                DEPS rivermap_stereo_vo PkgConfig::YAMLCPP opencv_imgcodecs PROPERTIES TIMEOUT 300 HEAVY)
  target_compile_definitions(stereo_vo_euroc_test PRIVATE
    RIVERMAP_EUROC_EXCERPT_DEFAULT="${PROJECT_SOURCE_DIR}/../shared/data/euroc_v101_micro")
endif()
rivermap_benchmark(bench_stereo_vo SOURCES test/bench_stereo_vo.cpp DEPS rivermap_stereo_vo)
