// IEEE CRC-32 (reflected polynomial 0xEDB88320, init 0xFFFFFFFF, final xor
// 0xFFFFFFFF) as MCAP requires for chunk, data-section and summary CRCs.
// Slicing-by-16 table implementation; tables are built at compile time.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>

namespace rivermap::mcap {

// Incremental form: start with crc32_init(), feed with crc32_update(), finish
// with crc32_final().
constexpr uint32_t crc32_init() { return 0xFFFFFFFFu; }
uint32_t crc32_update(uint32_t state, const void* data, std::size_t size);
constexpr uint32_t crc32_final(uint32_t state) { return state ^ 0xFFFFFFFFu; }

// One-shot CRC-32 of `bytes`.
uint32_t crc32(std::span<const std::byte> bytes);

class Crc32 {
 public:
  void update(const void* data, std::size_t size) { state_ = crc32_update(state_, data, size); }
  void update(std::span<const std::byte> bytes) { update(bytes.data(), bytes.size()); }
  uint32_t value() const { return crc32_final(state_); }
  void reset() { state_ = crc32_init(); }

 private:
  uint32_t state_ = crc32_init();
};

}  // namespace rivermap::mcap
