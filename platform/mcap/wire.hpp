// Internal: MCAP opcodes and little-endian (de)serialisation helpers shared by
// writer.cpp and reader.cpp. Not part of the public API.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <string_view>
#include <vector>

namespace rivermap::mcap::wire {

inline constexpr std::byte kMagic[8] = {std::byte{0x89}, std::byte{'M'}, std::byte{'C'},  std::byte{'A'},
                                        std::byte{'P'},  std::byte{'0'}, std::byte{'\r'}, std::byte{'\n'}};
inline constexpr std::size_t kMagicSize = 8;
inline constexpr std::size_t kRecordPrefix = 9;  // opcode u8 + content length u64
inline constexpr std::size_t kFooterContent = 8 + 8 + 4;

enum Op : uint8_t {
  kHeader = 0x01,
  kFooter = 0x02,
  kSchema = 0x03,
  kChannel = 0x04,
  kMessage = 0x05,
  kChunk = 0x06,
  kMessageIndex = 0x07,
  kChunkIndex = 0x08,
  kAttachment = 0x09,
  kAttachmentIndex = 0x0A,
  kStatistics = 0x0B,
  kMetadata = 0x0C,
  kMetadataIndex = 0x0D,
  kSummaryOffset = 0x0E,
  kDataEnd = 0x0F,
};

// Appends little-endian fields to a byte vector.
class Out {
 public:
  explicit Out(std::vector<std::byte>& buf) : buf_(buf) {}
  void u8(uint8_t v) { buf_.push_back(std::byte{v}); }
  void u16(uint16_t v) { le(v, 2); }
  void u32(uint32_t v) { le(v, 4); }
  void u64(uint64_t v) { le(v, 8); }
  void raw(const void* p, std::size_t n) {
    if (n == 0) return;
    const std::size_t at = buf_.size();
    buf_.resize(at + n);
    std::memcpy(buf_.data() + at, p, n);
  }
  void str(std::string_view s) {
    u32(static_cast<uint32_t>(s.size()));
    raw(s.data(), s.size());
  }
  // Starts a record: the opcode and a zero length that end_record() patches; returns its position.
  std::size_t begin_record(uint8_t op) {
    u8(op);
    const std::size_t at = buf_.size();
    u64(0);
    return at;
  }
  void end_record(std::size_t handle) { patch_u64(handle, buf_.size() - handle - 8); }
  // Starts a uint32 byte-length-prefixed array/map.
  std::size_t begin_u32_block() {
    const std::size_t at = buf_.size();
    u32(0);
    return at;
  }
  void end_u32_block(std::size_t handle) {
    const uint64_t n = buf_.size() - handle - 4;
    for (int i = 0; i < 4; ++i) buf_[handle + static_cast<std::size_t>(i)] = std::byte(static_cast<uint8_t>(n >> (8 * i)));
  }
  void patch_u64(std::size_t at, uint64_t v) {
    for (int i = 0; i < 8; ++i) buf_[at + static_cast<std::size_t>(i)] = std::byte(static_cast<uint8_t>(v >> (8 * i)));
  }
  std::size_t size() const { return buf_.size(); }

 private:
  void le(uint64_t v, int n) {
    std::byte b[8];
    for (int i = 0; i < n; ++i) b[i] = std::byte(static_cast<uint8_t>(v >> (8 * i)));
    raw(b, static_cast<std::size_t>(n));
  }
  std::vector<std::byte>& buf_;
};

// Bounded little-endian reader over a byte span. Every getter returns false
// (and leaves the output untouched) when the span has too few bytes left.
class In {
 public:
  In() = default;
  explicit In(std::span<const std::byte> s) : s_(s) {}
  std::size_t remaining() const { return s_.size() - pos_; }
  std::size_t pos() const { return pos_; }
  bool empty() const { return remaining() == 0; }

  bool u8(uint8_t& v) {
    if (remaining() < 1) return false;
    v = static_cast<uint8_t>(s_[pos_++]);
    return true;
  }
  bool u16(uint16_t& v) { return le(v); }
  bool u32(uint32_t& v) { return le(v); }
  bool u64(uint64_t& v) { return le(v); }
  bool bytes(std::size_t n, std::span<const std::byte>& out) {
    if (remaining() < n) return false;
    out = s_.subspan(pos_, n);
    pos_ += n;
    return true;
  }
  bool skip(uint64_t n) {
    if (remaining() < n) return false;
    pos_ += static_cast<std::size_t>(n);
    return true;
  }
  bool str(std::string& out) {
    uint32_t n = 0;
    std::span<const std::byte> b;
    const std::size_t save = pos_;
    if (!u32(n) || !bytes(n, b)) {
      pos_ = save;
      return false;
    }
    out.assign(reinterpret_cast<const char*>(b.data()), b.size());
    return true;
  }
  // A uint32 byte-length-prefixed block (array or map) as a sub-reader.
  bool u32_block(In& out) {
    uint32_t n = 0;
    std::span<const std::byte> b;
    const std::size_t save = pos_;
    if (!u32(n) || !bytes(n, b)) {
      pos_ = save;
      return false;
    }
    out = In(b);
    return true;
  }
  std::span<const std::byte> rest() const { return s_.subspan(pos_); }

 private:
  template <typename T>
  bool le(T& v) {
    if (remaining() < sizeof(T)) return false;
    uint64_t acc = 0;
    for (std::size_t i = 0; i < sizeof(T); ++i) acc |= uint64_t{static_cast<uint8_t>(s_[pos_ + i])} << (8 * i);
    v = static_cast<T>(acc);
    pos_ += sizeof(T);
    return true;
  }
  std::span<const std::byte> s_;
  std::size_t pos_ = 0;
};

}  // namespace rivermap::mcap::wire
