// libFuzzer: arbitrary bytes through the g2o reader. Whatever parses must
// format and re-parse to the same graph (the writer's 17 significant digits
// round-trip every double), and must never crash.
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "modules/state_estimator/g2o_io.hpp"

namespace se = rivermap::state_estimator;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view bytes(reinterpret_cast<const char*>(data), size);
  const rivermap::Result<se::PoseGraph> g = se::parse_g2o(bytes);
  if (!g.is_ok()) {
    if (g.status().message().empty()) __builtin_trap();
    return 0;
  }
  const std::string text = se::format_g2o(*g);
  const rivermap::Result<se::PoseGraph> again = se::parse_g2o(text);
  if (!again.is_ok()) __builtin_trap();
  if (again->vertices.size() != g->vertices.size() || again->edges.size() != g->edges.size()) __builtin_trap();
  if (se::format_g2o(*again) != text) __builtin_trap();
  return 0;
}
