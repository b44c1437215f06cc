# Metrics of `rivermap eval`: pure functions over plain structs, and the
# summary.json / product CSV readers. MCAP reading lives in the CLI.
find_package(Eigen3 REQUIRED NO_MODULE)
rivermap_library(rivermap_eval SOURCES eval.cpp DEPS rivermap_core Eigen3::Eigen)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(eval_test SOURCES test/eval_test.cpp DEPS rivermap_eval)
endif()
