# rivermap_mcap: MCAP writer/reader (spec: mcap.hpp header comment).
rivermap_library(rivermap_mcap
  SOURCES crc32.cpp writer.cpp reader.cpp
  DEPS rivermap_core PkgConfig::ZSTD PkgConfig::LZ4)

if(RIVERMAP_BUILD_TESTS)
  rivermap_test(mcap_test SOURCES test/mcap_test.cpp DEPS rivermap_mcap)
endif()

if(RIVERMAP_BUILD_FUZZERS)
  add_executable(mcap_reader_fuzz test/mcap_reader_fuzz.cpp)
  target_compile_options(mcap_reader_fuzz PRIVATE ${RIVERMAP_WARNINGS} -fsanitize=fuzzer,address,undefined)
  target_link_options(mcap_reader_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(mcap_reader_fuzz PRIVATE rivermap_mcap)
  # The fuzz preset instruments every library (-fsanitize=fuzzer-no-link),
  # so libFuzzer gets coverage from the reader itself.
endif()

rivermap_benchmark(bench_mcap SOURCES test/bench_mcap.cpp DEPS rivermap_mcap)
