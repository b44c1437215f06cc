// SCIP 2.0 (Hokuyo "Communication Protocol Specification For SCIP2.0
// Standard", C-42-03320B) as pure functions over bytes: no I/O, no clock, no
// allocation after construction. The driver and the emulator share it.
//
// Wire format. Every line ends with LF. A reply is the command echo, a status
// line (2 chars + sum), data lines (payload + 1 sum char) and an empty line.
// The sum of a line is (byte sum of the payload & 0x3F) + 0x30. Values are
// sent in 2/3/4-char encodings: each char - 0x30 gives 6 bits, big-endian.
// MD/ME scan replies: echo, "99b", a timestamp line (4-char ms, 24 bits),
// then the encoded ranges (3 chars each; ME: range,intensity pairs 3+3)
// split into 64-byte blocks, each followed by its sum char.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string_view>

namespace rivermap::drivers::hokuyo::scip {

inline constexpr char kLf = '\n';
inline constexpr char kCr = '\r';
inline constexpr char kEncodingOffset = 0x30;
inline constexpr unsigned kBitsPerChar = 6;
inline constexpr std::size_t kDataBlockBytes = 64;  // payload bytes per data line of MD/ME
inline constexpr std::size_t kRangeChars = 3;       // MD/ME 3-char encoding
inline constexpr std::size_t kTimestampChars = 4;
inline constexpr std::uint32_t kTimestampMask = 0xFFFFFF;  // 24-bit ms counter

// UTM-30LX geometry (its PP reply).
inline constexpr std::uint32_t kFirstStep = 0;
inline constexpr std::uint32_t kLastStep = 1080;
inline constexpr std::uint32_t kFrontStep = 540;
inline constexpr std::uint32_t kStepsPerRev = 1440;
inline constexpr std::size_t kMaxSteps = kLastStep - kFirstStep + 1;  // 1081
inline constexpr std::uint32_t kMinValidRangeMm = 20;  // smaller values are error codes
// UTM-30LX error code 1, "no object in the range": no echo within the 30 m
// (60 m) reach, which the scan carries as +inf (free space along the beam);
// every other code (object too near, interference, other) becomes NaN.
inline constexpr std::uint32_t kNoObjectInRangeCode = 1;

// Longest line we accept: VV/PP/II lines are < 80 chars, data blocks 65, an
// MD echo with its 16-char string 32.
inline constexpr std::size_t kMaxLineBytes = 128;

// Status codes (2 chars) this driver distinguishes.
inline constexpr std::string_view kStatusOk = "00";
inline constexpr std::string_view kStatusData = "99";  // MD/ME scan reply
inline constexpr std::string_view kStatusUndefinedCommand = "0E";  // also SCIP2.0 when already in 2.0

// ---- checksum and encodings -------------------------------------------------

// The SCIP sum char of `payload`.
constexpr char checksum(std::string_view payload) {
  unsigned sum = 0;
  for (char c : payload) sum += static_cast<unsigned char>(c);
  return static_cast<char>((sum & 0x3F) + kEncodingOffset);
}

// True when the last char of `line` is the sum of the chars before it.
bool checksum_ok(std::string_view line);
// VV/PP/II lines "KEY:value;S": the spec sums "KEY:value" (without ';'); some
// firmware sums the ';' too, so both are accepted.
bool kv_checksum_ok(std::string_view line);

// Decodes 1..4 chars (each in [0x30, 0x6F]); nullopt for a bad char or length.
std::optional<std::uint32_t> decode(std::string_view chars);
// Encodes `value` into out.size() (1..4) chars; false when it does not fit.
bool encode(std::uint32_t value, std::span<char> out);

// ---- line parser -------------------------------------------------------------

// One line without its LF (a trailing CR is dropped). `overflowed` = the line
// was longer than the parser's limit; `text` is then its first bytes.
struct Line {
  std::string_view text;
  bool overflowed = false;
};

// Bytes in, complete lines out. The line buffer is fixed at construction.
class LineParser {
 public:
  explicit LineParser(std::size_t max_line_bytes = kMaxLineBytes);

  // Calls on_line(const Line&) for every complete line in `bytes`; a partial
  // line is kept for the next call. The view is valid during the call only.
  template <typename OnLine>
  void feed(std::string_view bytes, OnLine&& on_line) {
    for (char c : bytes) {
      if (c == kLf) {
        std::size_t n = len_;
        if (n > 0 && buf_[n - 1] == kCr) --n;
        const Line line{std::string_view(buf_.data(), n), overflowed_};
        len_ = 0;
        overflowed_ = false;
        on_line(line);
      } else if (len_ < max_) {
        buf_[len_++] = c;
      } else {
        overflowed_ = true;  // keep the head, drop the rest until LF
      }
    }
  }
  void reset() {
    len_ = 0;
    overflowed_ = false;
  }
  std::size_t pending_bytes() const { return len_; }

 private:
  std::array<char, kMaxLineBytes> buf_{};
  std::size_t max_;
  std::size_t len_ = 0;
  bool overflowed_ = false;
};

// ---- replies -----------------------------------------------------------------

enum class ReplyError : std::uint8_t {
  kNone = 0,
  kChecksum,    // a status or data line with a wrong sum
  kMalformed,   // a line that cannot be what the reply needs (no status, overlong line, bad echo)
  kOverflow,    // the reply's data does not fit the assembler
};

// A complete reply: echo, status and checksum-verified data lines (sums
// stripped). Views point into the assembler and stay valid until its next feed.
struct Reply {
  std::string_view echo;
  std::string_view status;  // 2 chars
  std::span<const std::string_view> lines;
};

// Assembles lines into replies. Fixed storage: kMaxReplyBytes of data and
// kMaxReplyLines lines (an ME scan of 1081 steps is 6,486 bytes in 102 lines).
class ReplyAssembler {
 public:
  static constexpr std::size_t kMaxReplyBytes = 8192;
  static constexpr std::size_t kMaxReplyLines = 128;
  static constexpr std::size_t kMaxEchoBytes = 64;

  enum class Event : std::uint8_t { kNone, kReply, kError };

  // Feeds one line. kReply: reply() is complete. kError: error() says why;
  // the partial reply is dropped and the assembler waits for the empty line
  // that ends the broken reply, then for the next echo (resync).
  Event push(const Line& line);
  const Reply& reply() const { return reply_; }
  ReplyError error() const { return error_; }
  void reset();

 private:
  enum class State : std::uint8_t { kEcho, kStatus, kData, kSkip };
  Event fail(ReplyError e);

  State state_ = State::kEcho;
  bool kv_sums_ = false;  // VV/PP/II key:value lines
  std::array<char, kMaxEchoBytes> echo_{};
  std::array<char, 2> status_{};
  std::array<char, kMaxReplyBytes> data_{};
  std::array<std::string_view, kMaxReplyLines> lines_{};
  std::size_t data_len_ = 0;
  std::size_t line_count_ = 0;
  Reply reply_;
  ReplyError error_ = ReplyError::kNone;
};

// ---- MD/ME -------------------------------------------------------------------

// The parameters of an MD/ME command and of its echo.
struct ScanRequest {
  bool intensity = false;  // ME instead of MD
  std::uint32_t start_step = kFirstStep;
  std::uint32_t end_step = kLastStep;
  std::uint32_t cluster = 1;
  std::uint32_t interval = 0;  // scans skipped between sent ones
  std::uint32_t scans = 0;     // 0 = continuous; in a scan echo: remaining scans
  std::size_t steps() const { return cluster == 0 || end_step < start_step ? 0 : (end_step - start_step) / cluster + 1; }
};

// "MDsssseeeeccsnn" (15 chars, no LF) into out; returns the length, 0 on a
// value out of its field.
std::size_t format_scan_request(const ScanRequest& req, std::span<char> out);
// Parses an MD/ME echo (the string part after ';' is ignored).
std::optional<ScanRequest> parse_scan_request(std::string_view echo);

// A decoded scan, fixed capacity.
struct ScanData {
  std::uint32_t timestamp_ms = 0;  // 24-bit sensor counter
  std::size_t steps = 0;
  std::array<float, kMaxSteps> ranges_m{};     // +inf for code 1 (no echo), NaN for the other error codes (< 20 mm)
  std::array<std::uint32_t, kMaxSteps> raw_mm{};
  std::array<float, kMaxSteps> intensities{};  // ME only
  bool has_intensity = false;
};

enum class ScanError : std::uint8_t {
  kNone = 0,
  kNotScan,       // not an MD/ME reply with status 99
  kBadEcho,       // echo parameters unparsable or outside the UTM-30LX
  kNoTimestamp,
  kTruncated,     // fewer data bytes than the echo asks for
  kTooLong,       // more data bytes than the echo asks for
  kBadEncoding,   // a char outside the encoding alphabet
};
const char* scan_error_name(ScanError e);

// Decodes a complete MD/ME scan reply (status 99) into `out`.
ScanError decode_scan(const Reply& reply, ScanData& out);

// ---- VV/PP/II ----------------------------------------------------------------

// Splits "KEY:value" (sum and ';' already stripped by the assembler);
// nullopt without ':'.
struct KeyValue {
  std::string_view key;
  std::string_view value;
};
std::optional<KeyValue> parse_key_value(std::string_view line);
// The value of `key` in a VV/PP/II reply, or nullopt.
std::optional<std::string_view> find_value(const Reply& reply, std::string_view key);

// ---- encoders (for the emulator and tests) -------------------------------------

// Appends bytes to a caller-owned fixed buffer; `ok()` false once it overflowed.
class ReplyWriter {
 public:
  explicit ReplyWriter(std::span<char> out) : out_(out) {}
  void raw(std::string_view bytes);
  void echo(std::string_view command) { line(command); }
  void line(std::string_view payload);             // payload LF
  void summed_line(std::string_view payload);      // payload sum LF
  void kv_line(std::string_view key, std::string_view value);  // KEY:value;sum LF (sum without ';')
  void status(std::string_view code) { summed_line(code); }
  void end() { raw("\n"); }
  // Timestamp line plus data blocks of the ranges (mm) and, for ME, intensities.
  void scan_body(std::uint32_t timestamp_ms, std::span<const std::uint32_t> ranges_mm,
                 std::span<const std::uint32_t> intensities);
  std::size_t size() const { return len_; }
  bool ok() const { return ok_; }
  std::string_view view() const { return {out_.data(), len_}; }

 private:
  std::span<char> out_;
  std::size_t len_ = 0;
  bool ok_ = true;
};

}  // namespace rivermap::drivers::hokuyo::scip
