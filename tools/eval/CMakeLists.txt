# Metrics of `rivermap eval`: pure functions over plain structs, and the
# summary.json / product CSV readers. MCAP reading lives in the CLI.
find_package(Eigen3 REQUIRED NO_MODULE)
rivermap_library(rivermap_eval SOURCES eval.cpp DEPS rivermap_core Eigen3::Eigen)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(eval_test SOURCES test/eval_test.cpp DEPS rivermap_eval)
endif()
if(RIVERMAP_BUILD_FUZZERS)
  set(_eval_fuzz_flags -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
  add_executable(eval_readers_fuzz test/eval_readers_fuzz.cpp)
  target_compile_options(eval_readers_fuzz PRIVATE ${RIVERMAP_WARNINGS} -g ${_eval_fuzz_flags})
  target_link_options(eval_readers_fuzz PRIVATE ${_eval_fuzz_flags})
  target_link_libraries(eval_readers_fuzz PRIVATE rivermap_eval)
endif()
