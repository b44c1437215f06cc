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

# The module around the window (state_estimator.hpp is its specification).
rivermap_library(rivermap_state_estimator SOURCES state_estimator.cpp
  DEPS rivermap_state_estimator_core rivermap_runtime)

if(RIVERMAP_BUILD_TESTS)
  rivermap_test(state_estimator_test
    SOURCES test/se3_test.cpp test/pose_graph_test.cpp test/sparse_lm_test.cpp test/g2o_io_test.cpp
            test/estimator_factors_test.cpp test/gyro_preintegration_test.cpp
    DEPS rivermap_state_estimator_core PROPERTIES TIMEOUT 60)
  rivermap_test(state_estimator_module_test
    SOURCES test/state_estimator_module_test.cpp
    DEPS rivermap_state_estimator PROPERTIES TIMEOUT 120)
  rivermap_test(sliding_window_test
    SOURCES test/sliding_window_test.cpp
    DEPS rivermap_state_estimator_core PROPERTIES TIMEOUT 120)
  # The EuRoC V1_01 excerpt through stereo_vo + state_estimator: the gravity
  # initialization and the stationary drift against the ground truth (skips
  # when ../shared/data/euroc_v101_micro is absent).
  rivermap_test(state_estimator_euroc_test SOURCES test/euroc_estimator_test.cpp
    DEPS rivermap_state_estimator rivermap_stereo_vo rivermap_import rivermap_record PROPERTIES TIMEOUT 300 HEAVY)
  target_compile_definitions(state_estimator_euroc_test PRIVATE
    RIVERMAP_EUROC_EXCERPT_DEFAULT="${PROJECT_SOURCE_DIR}/../shared/data/euroc_v101_micro")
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

# Benchmarks: the window update and the side-by-side with Ceres Solver.
# Ceres (Debian's libceres-dev, tools/setup.sh) is linked into this benchmark
# only, never into a module; without it the Ceres parts are left out.
if(RIVERMAP_BUILD_BENCHMARKS)
  rivermap_benchmark(bench_state_estimator SOURCES test/bench_state_estimator.cpp
                     DEPS rivermap_state_estimator_core)
  find_package(Ceres QUIET)
  if(Ceres_FOUND)
    target_link_libraries(bench_state_estimator PRIVATE Ceres::ceres)
    target_compile_definitions(bench_state_estimator PRIVATE RIVERMAP_HAVE_CERES=1)
  else()
    message(STATUS "Ceres not found: bench_state_estimator is built without the Ceres comparison")
  endif()
endif()
