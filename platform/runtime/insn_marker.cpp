#include "platform/runtime/insn_marker.hpp"

#include <sys/syscall.h>
#include <unistd.h>

#include <atomic>
#include <cstring>

namespace rivermap::runtime {
namespace {

std::atomic<bool> g_enabled{false};

void mark(InsnMarkerOp op, std::uint32_t module_index, const std::uint64_t (&words)[4]) noexcept {
  const std::uint64_t op_index =
      (static_cast<std::uint64_t>(op) << 32) | static_cast<std::uint64_t>(module_index);
  // getpid takes no arguments and cannot fail: the kernel (or QEMU) ignores
  // the six, and the counter reads them. The pid is not needed.
  static_cast<void>(::syscall(SYS_getpid, kInsnMarkerMagic, op_index, words[0], words[1], words[2], words[3]));
}

}  // namespace

void InsnMarkers::enable() noexcept { g_enabled.store(true, std::memory_order_relaxed); }
bool InsnMarkers::enabled() noexcept { return g_enabled.load(std::memory_order_relaxed); }

void InsnMarkers::declare(std::uint32_t module_index, std::string_view name) noexcept {
  if (!enabled()) return;
  std::uint64_t words[4] = {0, 0, 0, 0};
  std::memcpy(words, name.data(), name.size() < kInsnMarkerNameBytes ? name.size() : kInsnMarkerNameBytes);
  mark(InsnMarkerOp::kDeclare, module_index, words);
}

void InsnMarkers::enter(std::uint32_t module_index) noexcept {
  if (!enabled()) return;
  mark(InsnMarkerOp::kEnter, module_index, {0, 0, 0, 0});
}

void InsnMarkers::leave(std::uint32_t module_index) noexcept {
  if (!enabled()) return;
  mark(InsnMarkerOp::kLeave, module_index, {0, 0, 0, 0});
}

}  // namespace rivermap::runtime
