// libFuzzer target: arbitrary bytes through the report's PLY parser. It must
// never crash, read out of bounds or allocate beyond what the input holds.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "tools/report/ply.hpp"

namespace {
volatile float g_sink = 0.0f;  // keeps the parsed values from being optimised away
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view bytes(reinterpret_cast<const char*>(data), size);
  const rivermap::Result<std::vector<rivermap::report::PlyPoint>> pts = rivermap::report::parse_ply(bytes);
  if (!pts) return 0;
  float sum = 0.0f;
  for (const rivermap::report::PlyPoint& p : *pts) sum += p.x_m + p.y_m + p.z_m + static_cast<float>(p.red);
  g_sink = sum;
  return 0;
}
