# State estimator core: sparse Levenberg-Marquardt over manifold variables
# (CHOLMOD), SE(3) pose-graph factors, the g2o reader and writer.
find_package(Eigen3 REQUIRED NO_MODULE)
find_path(CHOLMOD_INCLUDE_DIR suitesparse/cholmod.h REQUIRED)
find_library(CHOLMOD_LIBRARY cholmod REQUIRED)
find_library(SUITESPARSECONFIG_LIBRARY suitesparseconfig REQUIRED)

rivermap_library(rivermap_state_estimator_core
  SOURCES sparse_lm.cpp pose_graph.cpp g2o_io.cpp estimator_factors.cpp gyro_preintegration.cpp
          sliding_window.cpp
  DEPS rivermap_core Eigen3::Eigen ${CHOLMOD_LIBRARY} ${SUITESPARSECONFIG_LIBRARY})
target_include_directories(rivermap_state_estimator_core PUBLIC ${CHOLMOD_INCLUDE_DIR})

if(RIVERMAP_BUILD_TESTS)
  rivermap_test(state_estimator_test
    SOURCES test/se3_test.cpp test/pose_graph_test.cpp test/sparse_lm_test.cpp test/g2o_io_test.cpp
            test/estimator_factors_test.cpp test/gyro_preintegration_test.cpp
    DEPS rivermap_state_estimator_core PROPERTIES TIMEOUT 60)
  rivermap_test(sliding_window_test
    SOURCES test/sliding_window_test.cpp
    DEPS rivermap_state_estimator_core PROPERTIES TIMEOUT 120)
endif()

# libFuzzer target: arbitrary bytes through the g2o reader (and, when they
# parse, the writer and a re-read). g2o_io.cpp is compiled into the fuzzer so
# that it carries the fuzzer's instrumentation (as scip_parser_fuzz does).
if(RIVERMAP_BUILD_FUZZERS)
  set(_g2o_fuzz_flags -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
  add_executable(g2o_reader_fuzz test/g2o_reader_fuzz.cpp g2o_io.cpp)
  target_include_directories(g2o_reader_fuzz PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(g2o_reader_fuzz PRIVATE rivermap_core Eigen3::Eigen)
  target_compile_options(g2o_reader_fuzz PRIVATE ${RIVERMAP_WARNINGS} -g ${_g2o_fuzz_flags})
  target_link_options(g2o_reader_fuzz PRIVATE ${_g2o_fuzz_flags})
endif()
