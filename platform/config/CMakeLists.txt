# rivermap_config: the one config format (YAML, declared and range-checked parameters).
rivermap_library(rivermap_config SOURCES config.cpp DEPS rivermap_core PkgConfig::YAMLCPP)

if(RIVERMAP_BUILD_TESTS)
  rivermap_test(config_test SOURCES test/config_test.cpp DEPS rivermap_config)
endif()

# libFuzzer target: arbitrary bytes through the parser and the validator.
# config.cpp is compiled into the fuzzer itself so that it carries the
# coverage and sanitizer instrumentation without affecting rivermap_config.
if(RIVERMAP_BUILD_FUZZERS)
  set(_config_fuzz_flags -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
  add_executable(config_fuzz test/config_fuzz.cpp config.cpp)
  target_include_directories(config_fuzz PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_options(config_fuzz PRIVATE ${RIVERMAP_WARNINGS} -g ${_config_fuzz_flags})
  target_link_options(config_fuzz PRIVATE ${_config_fuzz_flags})
  target_link_libraries(config_fuzz PRIVATE rivermap_core PkgConfig::YAMLCPP)
endif()
