// libFuzzer: arbitrary bytes through the SCIP line parser, the reply
// assembler and the MD/ME decoder, split at a byte the input chooses so that
// lines straddling reads are exercised too.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "drivers/hokuyo/scip.hpp"

namespace scip = rivermap::drivers::hokuyo::scip;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  static scip::ScanData scan;  // 17 KiB: not on the fuzzer's stack
  if (size == 0) return 0;
  const std::size_t split = data[0] % size;
  const std::string_view bytes(reinterpret_cast<const char*>(data) + 1, size - 1);
  scip::LineParser parser;
  scip::ReplyAssembler assembler;
  auto on_line = [&](const scip::Line& line) {
    if (assembler.push(line) != scip::ReplyAssembler::Event::kReply) return;
    const scip::Reply& r = assembler.reply();
    if (scip::decode_scan(r, scan) == scip::ScanError::kNone && scan.steps > scip::kMaxSteps) __builtin_trap();
    (void)scip::find_value(r, "MODL");
  };
  parser.feed(bytes.substr(0, split), on_line);
  parser.feed(bytes.substr(split), on_line);
  return 0;
}
