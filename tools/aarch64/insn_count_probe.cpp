// The instruction counter's known answer (insn_count_test.sh): two marked
// "modules" run loops of a known instruction count, written in assembly so the
// compiler cannot change them. Run under QEMU with the plugin, module
// probe_a must have executed 2 * kLoopsA instructions plus the marks' own few,
// and probe_b 2 * kLoopsB plus those, each in kSteps steps.
#include <cstdint>
#include <cstdio>

#include "platform/runtime/insn_marker.hpp"

namespace {

constexpr std::uint64_t kLoopsA = 1000000;  // 2 instructions per iteration
constexpr std::uint64_t kLoopsB = 3000000;
constexpr int kSteps = 4;

void spin(std::uint64_t iterations) {
  std::uint64_t n = iterations / kSteps;
  asm volatile(
      "1: subs %0, %0, #1\n"
      "   b.ne 1b\n"
      : "+r"(n)
      :
      : "cc");
}

}  // namespace

int main() {
  using rivermap::runtime::InsnMarkers;
  InsnMarkers::enable();
  InsnMarkers::declare(0, "probe_a");
  InsnMarkers::declare(1, "probe_b");
  for (int s = 0; s < kSteps; ++s) {
    InsnMarkers::enter(0);
    spin(kLoopsA);
    InsnMarkers::leave(0);
    InsnMarkers::enter(1);
    spin(kLoopsB);
    InsnMarkers::leave(1);
  }
  std::printf("probe_a %llu probe_b %llu steps %d\n", static_cast<unsigned long long>(2 * kLoopsA),
              static_cast<unsigned long long>(2 * kLoopsB), kSteps);
  return 0;
}
