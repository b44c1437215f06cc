// libFuzzer target: arbitrary bytes through Reader::open_memory and a full
// iteration. The reader must never crash, read out of bounds or throw.
#include <cstddef>
#include <cstdint>
#include <span>

#include "platform/mcap/mcap.hpp"

namespace {
volatile uint64_t g_sink = 0;  // keeps the data reads from being optimised away
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  rivermap::mcap::ReaderOptions opts;
  opts.max_chunk_uncompressed_bytes = uint64_t{8} << 20;  // keep allocations small under the fuzzer
  rivermap::mcap::Reader reader(opts);
  const auto bytes = std::span<const std::byte>(reinterpret_cast<const std::byte*>(data), size);
  if (!reader.open_memory(bytes)) return 0;
  rivermap::mcap::MessageView m;
  uint64_t sum = 0;
  while (reader.next(m)) {
    for (std::byte b : m.data) sum += static_cast<uint8_t>(b);
  }
  if (!reader.rewind()) return 0;
  while (reader.next(m)) sum += m.data.size();
  (void)reader.message_count();
  (void)reader.recovery();
  g_sink = sum;
  return 0;
}
