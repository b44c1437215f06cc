#include "platform/mcap/crc32.hpp"

#include <array>
#include <cstring>

namespace rivermap::mcap {
namespace {

using Tables = std::array<std::array<uint32_t, 256>, 16>;

constexpr Tables make_tables() {
  Tables t{};
  for (uint32_t i = 0; i < 256; ++i) {
    uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1u) ? (0xEDB88320u ^ (c >> 1)) : (c >> 1);
    t[0][i] = c;
  }
  for (uint32_t i = 0; i < 256; ++i) {
    for (std::size_t s = 1; s < 16; ++s) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xFFu];
  }
  return t;
}

constexpr Tables kTables = make_tables();
static_assert(kTables[0][1] == 0x77073096u, "CRC-32 table");

}  // namespace

uint32_t crc32_update(uint32_t state, const void* data, std::size_t size) {
  const auto* p = static_cast<const unsigned char*>(data);
  uint32_t c = state;
  auto word = [](const unsigned char* q) {
    return uint32_t{q[0]} | uint32_t{q[1]} << 8 | uint32_t{q[2]} << 16 | uint32_t{q[3]} << 24;
  };
  // Slicing-by-16: 16 input bytes per step through 16 tables. Words are
  // assembled byte by byte: no alignment or host byte-order assumptions.
  while (size >= 16) {
    const uint32_t a = c ^ word(p);
    const uint32_t b = word(p + 4);
    const uint32_t d = word(p + 8);
    const uint32_t e = word(p + 12);
    c = kTables[15][a & 0xFFu] ^ kTables[14][(a >> 8) & 0xFFu] ^ kTables[13][(a >> 16) & 0xFFu] ^
        kTables[12][a >> 24] ^ kTables[11][b & 0xFFu] ^ kTables[10][(b >> 8) & 0xFFu] ^
        kTables[9][(b >> 16) & 0xFFu] ^ kTables[8][b >> 24] ^ kTables[7][d & 0xFFu] ^
        kTables[6][(d >> 8) & 0xFFu] ^ kTables[5][(d >> 16) & 0xFFu] ^ kTables[4][d >> 24] ^
        kTables[3][e & 0xFFu] ^ kTables[2][(e >> 8) & 0xFFu] ^ kTables[1][(e >> 16) & 0xFFu] ^ kTables[0][e >> 24];
    p += 16;
    size -= 16;
  }
  while (size-- > 0) c = kTables[0][(c ^ *p++) & 0xFFu] ^ (c >> 8);
  return c;
}

uint32_t crc32(std::span<const std::byte> bytes) {
  return crc32_final(crc32_update(crc32_init(), bytes.data(), bytes.size()));
}

}  // namespace rivermap::mcap
