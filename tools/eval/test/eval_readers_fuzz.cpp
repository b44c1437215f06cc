// libFuzzer target: arbitrary bytes through the readers of `rivermap eval`
// and `rivermap products` (summary.json, river_width.csv,
// canopy_height.csv). Besides the sanitizers it checks their promises: no
// exception escapes, a rejection carries a message, and an accepted summary
// or table holds only what the text held.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "tools/eval/eval.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace rivermap;
  const std::string text(reinterpret_cast<const char*>(data), size);
  Result<eval::RunSummary> s = eval::parse_summary_json(text);
  if (!s && s.status().message().empty()) std::abort();
  if (s && s->modules.size() > size) std::abort();  // every module costs at least "{}" of text
  Result<std::vector<eval::WidthRow>> w = eval::parse_width_csv(text);
  if (!w && w.status().message().empty()) std::abort();
  if (w && w->size() > size) std::abort();
  Result<std::vector<eval::CanopyRow>> c = eval::parse_canopy_csv(text);
  if (!c && c.status().message().empty()) std::abort();
  if (c && c->size() > size) std::abort();
  return 0;
}
