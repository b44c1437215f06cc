# tools/import: EuRoC ASL folders into rivermap topics (`rivermap import euroc`).
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs calib3d video)
rivermap_library(rivermap_import SOURCES euroc.cpp rectify.cpp
  DEPS rivermap_record PkgConfig::YAMLCPP Eigen3::Eigen ${OpenCV_LIBS})
target_include_directories(rivermap_import SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(import_test SOURCES test/euroc_test.cpp DEPS rivermap_import
    PROPERTIES TIMEOUT 300)
  # The real excerpt lives outside the repo; tests skip when it is absent.
  target_compile_definitions(import_test PRIVATE
    RIVERMAP_EUROC_EXCERPT_DEFAULT="${PROJECT_SOURCE_DIR}/../shared/data/euroc_v101_micro")
endif()
