# Hokuyo UTM-30LX (SCIP 2.0): pure protocol, the transport seam, the driver.
rivermap_library(rivermap_hokuyo_scip SOURCES scip.cpp)
rivermap_library(rivermap_hokuyo
  SOURCES transport.cpp hokuyo_driver.cpp
  DEPS rivermap_hokuyo_scip rivermap_msgs rivermap_config rivermap_clock Threads::Threads)

if(RIVERMAP_BUILD_TESTS)
  rivermap_test(hokuyo_scip_test SOURCES test/scip_test.cpp DEPS rivermap_hokuyo_scip
    PROPERTIES TIMEOUT 20)
  rivermap_test(hokuyo_driver_test THREADED SOURCES test/hokuyo_driver_test.cpp
    DEPS rivermap_hokuyo rivermap_scip_emulator PROPERTIES TIMEOUT 60)
endif()

# libFuzzer target: arbitrary bytes through the line parser, the reply
# assembler and the MD/ME decoder. scip.cpp is compiled into the fuzzer so
# that it carries the fuzzer's instrumentation (as config_fuzz does).
if(RIVERMAP_BUILD_FUZZERS)
  set(_scip_fuzz_flags -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
  add_executable(scip_parser_fuzz test/scip_parser_fuzz.cpp scip.cpp)
  target_include_directories(scip_parser_fuzz PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_options(scip_parser_fuzz PRIVATE ${RIVERMAP_WARNINGS} -g ${_scip_fuzz_flags})
  target_link_options(scip_parser_fuzz PRIVATE ${_scip_fuzz_flags})
endif()
