// Tells an instruction counter outside the process which module the calling
// thread is running: the runtimes mark each step's start and end. The counter
// is the QEMU plugin tools/aarch64/insn_count.c, which sees every system call
// of the emulated program; a mark is a getpid() whose otherwise ignored
// arguments carry a magic word, the module's index and, once, its name.
//
// Off unless enable() was called (rivermap --insn-markers): then a mark costs
// one system call. Modules never call it.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string_view>

namespace rivermap::runtime {

// "rivermap" in ASCII: a getpid() with this first argument is a mark.
inline constexpr std::uint64_t kInsnMarkerMagic = 0x7269'7665'726d'6170ULL;
enum class InsnMarkerOp : std::uint32_t { kDeclare = 1, kEnter = 2, kLeave = 3 };
// Bytes of a module name that a declaration carries (four arguments of 8).
inline constexpr std::size_t kInsnMarkerNameBytes = 32;

class InsnMarkers {
 public:
  static void enable() noexcept;
  static bool enabled() noexcept;
  // Once per module, before its first step; a longer name is cut.
  static void declare(std::uint32_t module_index, std::string_view name) noexcept;
  static void enter(std::uint32_t module_index) noexcept;
  static void leave(std::uint32_t module_index) noexcept;
};

}  // namespace rivermap::runtime
