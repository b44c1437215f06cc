# The mission report of `rivermap report RUN_DIR --out DIR` (report.hpp):
# report.html and its figures from a run directory.
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
# The PLY reader alone (core only), for the fuzz target.
rivermap_library(rivermap_report_ply SOURCES ply.cpp DEPS rivermap_core)
rivermap_library(rivermap_report SOURCES report.cpp
                 DEPS rivermap_report_ply rivermap_record rivermap_eval rivermap_detection_confidence
                      rivermap_state_estimator ${OpenCV_LIBS})
target_include_directories(rivermap_report SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(report_test SOURCES test/report_test.cpp DEPS rivermap_report)
endif()

# libFuzzer target: arbitrary bytes through parse_ply (the fuzz preset
# instruments the libraries, so the parser gives coverage).
if(RIVERMAP_BUILD_FUZZERS)
  add_executable(report_ply_fuzz test/ply_fuzz.cpp)
  target_compile_options(report_ply_fuzz PRIVATE ${RIVERMAP_WARNINGS} -fsanitize=fuzzer,address,undefined)
  target_link_options(report_ply_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(report_ply_fuzz PRIVATE rivermap_report_ply)
endif()
