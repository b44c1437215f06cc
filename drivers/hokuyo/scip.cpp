#include "drivers/hokuyo/scip.hpp"

#include <cmath>
#include <cstring>
#include <limits>

namespace rivermap::drivers::hokuyo::scip {
namespace {

constexpr char kMaxEncodedChar = kEncodingOffset + 0x3F;  // 'o'
constexpr std::size_t kScanEchoChars = 15;                 // "MDsssseeeeccsnn"
constexpr float kMmPerM = 1000.0f;

bool is_scan_command(std::string_view echo) {
  return echo.size() >= 2 && echo[0] == 'M' && (echo[1] == 'D' || echo[1] == 'E');
}

bool is_kv_command(std::string_view echo) {
  return echo.starts_with("VV") || echo.starts_with("PP") || echo.starts_with("II");
}

// A decimal field of fixed width (MD parameters are decimal ASCII, not encoded).
std::optional<std::uint32_t> parse_decimal(std::string_view s) {
  if (s.empty()) return std::nullopt;
  std::uint32_t v = 0;
  for (char c : s) {
    if (c < '0' || c > '9') return std::nullopt;
    v = v * 10 + static_cast<std::uint32_t>(c - '0');
  }
  return v;
}

bool put_decimal(std::uint32_t v, std::span<char> out) {
  for (std::size_t i = out.size(); i-- > 0;) {
    out[i] = static_cast<char>('0' + v % 10);
    v /= 10;
  }
  return v == 0;
}

}  // namespace

bool checksum_ok(std::string_view line) {
  return line.size() >= 2 && checksum(line.substr(0, line.size() - 1)) == line.back();
}

bool kv_checksum_ok(std::string_view line) {
  if (line.size() < 3 || line[line.size() - 2] != ';') return false;
  return checksum(line.substr(0, line.size() - 2)) == line.back() || checksum_ok(line);
}

std::optional<std::uint32_t> decode(std::string_view chars) {
  if (chars.empty() || chars.size() > 4) return std::nullopt;
  std::uint32_t v = 0;
  for (char c : chars) {
    if (c < kEncodingOffset || c > kMaxEncodedChar) return std::nullopt;
    v = (v << kBitsPerChar) | static_cast<std::uint32_t>(c - kEncodingOffset);
  }
  return v;
}

bool encode(std::uint32_t value, std::span<char> out) {
  if (out.empty() || out.size() > 4) return false;
  const unsigned bits = static_cast<unsigned>(out.size()) * kBitsPerChar;
  if (bits < 32 && (value >> bits) != 0) return false;
  for (std::size_t i = out.size(); i-- > 0;) {
    out[i] = static_cast<char>(kEncodingOffset + (value & 0x3F));
    value >>= kBitsPerChar;
  }
  return true;
}

LineParser::LineParser(std::size_t max_line_bytes)
    : max_(max_line_bytes < kMaxLineBytes ? max_line_bytes : kMaxLineBytes) {}

// ---- ReplyAssembler -----------------------------------------------------------

void ReplyAssembler::reset() {
  state_ = State::kEcho;
  data_len_ = 0;
  line_count_ = 0;
  error_ = ReplyError::kNone;
}

ReplyAssembler::Event ReplyAssembler::fail(ReplyError e) {
  error_ = e;
  state_ = State::kSkip;
  data_len_ = 0;
  line_count_ = 0;
  return Event::kError;
}

ReplyAssembler::Event ReplyAssembler::push(const Line& line) {
  const std::string_view t = line.text;
  switch (state_) {
    case State::kSkip:
      // Resync: the empty line ends the broken reply.
      if (t.empty() && !line.overflowed) state_ = State::kEcho;
      return Event::kNone;
    case State::kEcho: {
      if (t.empty()) return Event::kNone;  // stray terminator
      if (line.overflowed || t.size() > kMaxEchoBytes) return fail(ReplyError::kMalformed);
      std::memcpy(echo_.data(), t.data(), t.size());
      reply_.echo = std::string_view(echo_.data(), t.size());
      kv_sums_ = is_kv_command(reply_.echo);
      data_len_ = 0;
      line_count_ = 0;
      state_ = State::kStatus;
      return Event::kNone;
    }
    case State::kStatus: {
      // "SCIP2.0" replies in SCIP 1.1 mode carry a bare status; SCIP 2.0 adds the sum.
      if (line.overflowed || t.size() != 3) return fail(ReplyError::kMalformed);
      if (!checksum_ok(t)) return fail(ReplyError::kChecksum);
      status_ = {t[0], t[1]};
      reply_.status = std::string_view(status_.data(), 2);
      state_ = State::kData;
      return Event::kNone;
    }
    case State::kData: {
      if (line.overflowed) return fail(ReplyError::kMalformed);
      if (t.empty()) {
        reply_.lines = std::span<const std::string_view>(lines_.data(), line_count_);
        state_ = State::kEcho;
        return Event::kReply;
      }
      const bool ok = kv_sums_ ? kv_checksum_ok(t) : checksum_ok(t);
      if (!ok) return fail(ReplyError::kChecksum);
      // Strip the sum, and for key:value lines the ';' too.
      const std::size_t n = t.size() - (kv_sums_ ? 2 : 1);
      if (line_count_ >= kMaxReplyLines || data_len_ + n > kMaxReplyBytes) return fail(ReplyError::kOverflow);
      std::memcpy(data_.data() + data_len_, t.data(), n);
      lines_[line_count_++] = std::string_view(data_.data() + data_len_, n);
      data_len_ += n;
      return Event::kNone;
    }
  }
  return Event::kNone;
}

// ---- MD/ME -----------------------------------------------------------------------

std::size_t format_scan_request(const ScanRequest& req, std::span<char> out) {
  if (out.size() < kScanEchoChars) return 0;
  out[0] = 'M';
  out[1] = req.intensity ? 'E' : 'D';
  const bool ok = put_decimal(req.start_step, out.subspan(2, 4)) && put_decimal(req.end_step, out.subspan(6, 4)) &&
                  put_decimal(req.cluster, out.subspan(10, 2)) && put_decimal(req.interval, out.subspan(12, 1)) &&
                  put_decimal(req.scans, out.subspan(13, 2));
  return ok ? kScanEchoChars : 0;
}

std::optional<ScanRequest> parse_scan_request(std::string_view echo) {
  if (echo.size() < kScanEchoChars || !is_scan_command(echo)) return std::nullopt;
  if (echo.size() > kScanEchoChars && echo[kScanEchoChars] != ';') return std::nullopt;
  const auto start = parse_decimal(echo.substr(2, 4));
  const auto end = parse_decimal(echo.substr(6, 4));
  const auto cluster = parse_decimal(echo.substr(10, 2));
  const auto interval = parse_decimal(echo.substr(12, 1));
  const auto scans = parse_decimal(echo.substr(13, 2));
  if (!start || !end || !cluster || !interval || !scans) return std::nullopt;
  ScanRequest r;
  r.intensity = echo[1] == 'E';
  r.start_step = *start;
  r.end_step = *end;
  r.cluster = *cluster == 0 ? 1 : *cluster;  // the spec reads cluster 00 as 1
  r.interval = *interval;
  r.scans = *scans;
  return r;
}

const char* scan_error_name(ScanError e) {
  switch (e) {
    case ScanError::kNone: return "none";
    case ScanError::kNotScan: return "not a scan reply";
    case ScanError::kBadEcho: return "bad scan echo";
    case ScanError::kNoTimestamp: return "missing timestamp";
    case ScanError::kTruncated: return "truncated scan";
    case ScanError::kTooLong: return "scan longer than requested";
    case ScanError::kBadEncoding: return "bad encoding";
  }
  return "unknown";
}

ScanError decode_scan(const Reply& reply, ScanData& out) {
  if (!is_scan_command(reply.echo) || reply.status != kStatusData) return ScanError::kNotScan;
  const auto req = parse_scan_request(reply.echo);
  if (!req || req->end_step > kLastStep || req->start_step > req->end_step) return ScanError::kBadEcho;
  const std::size_t steps = req->steps();
  if (steps == 0 || steps > kMaxSteps) return ScanError::kBadEcho;
  if (reply.lines.empty() || reply.lines[0].size() != kTimestampChars) return ScanError::kNoTimestamp;
  const auto ts = decode(reply.lines[0]);
  if (!ts) return ScanError::kBadEncoding;

  const std::size_t chars_per_step = req->intensity ? 2 * kRangeChars : kRangeChars;
  const std::size_t expected = steps * chars_per_step;
  std::size_t total = 0;
  for (std::size_t i = 1; i < reply.lines.size(); ++i) total += reply.lines[i].size();
  if (total < expected) return ScanError::kTruncated;
  if (total > expected) return ScanError::kTooLong;

  // Values straddle the 64-byte block boundaries: gather 3 chars at a time.
  std::size_t line = 1, pos = 0;
  auto next3 = [&](std::array<char, kRangeChars>& v) {
    for (char& c : v) {
      while (pos >= reply.lines[line].size()) {
        ++line;
        pos = 0;
      }
      c = reply.lines[line][pos++];
    }
  };
  constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
  std::array<char, kRangeChars> v{};
  for (std::size_t s = 0; s < steps; ++s) {
    next3(v);
    const auto mm = decode(std::string_view(v.data(), v.size()));
    if (!mm) return ScanError::kBadEncoding;
    out.raw_mm[s] = *mm;
    out.ranges_m[s] = *mm >= kMinValidRangeMm     ? static_cast<float>(*mm) / kMmPerM
                      : *mm == kNoObjectInRangeCode ? std::numeric_limits<float>::infinity()
                                                    : kNaN;
    if (req->intensity) {
      next3(v);
      const auto in = decode(std::string_view(v.data(), v.size()));
      if (!in) return ScanError::kBadEncoding;
      out.intensities[s] = *mm < kMinValidRangeMm ? kNaN : static_cast<float>(*in);
    }
  }
  out.timestamp_ms = *ts & kTimestampMask;
  out.steps = steps;
  out.has_intensity = req->intensity;
  return ScanError::kNone;
}

// ---- VV/PP/II -----------------------------------------------------------------------

std::optional<KeyValue> parse_key_value(std::string_view line) {
  const std::size_t colon = line.find(':');
  if (colon == std::string_view::npos || colon == 0) return std::nullopt;
  return KeyValue{line.substr(0, colon), line.substr(colon + 1)};
}

std::optional<std::string_view> find_value(const Reply& reply, std::string_view key) {
  for (std::string_view l : reply.lines) {
    const auto kv = parse_key_value(l);
    if (kv && kv->key == key) return kv->value;
  }
  return std::nullopt;
}

// ---- ReplyWriter ------------------------------------------------------------------------

void ReplyWriter::raw(std::string_view bytes) {
  if (!ok_ || len_ + bytes.size() > out_.size()) {
    ok_ = false;
    return;
  }
  std::memcpy(out_.data() + len_, bytes.data(), bytes.size());
  len_ += bytes.size();
}

void ReplyWriter::line(std::string_view payload) {
  raw(payload);
  raw("\n");
}

void ReplyWriter::summed_line(std::string_view payload) {
  const char sum[2] = {checksum(payload), kLf};
  raw(payload);
  raw(std::string_view(sum, 2));
}

void ReplyWriter::kv_line(std::string_view key, std::string_view value) {
  const std::size_t start = len_;
  raw(key);
  raw(":");
  raw(value);
  if (!ok_) return;
  const char sum = checksum(std::string_view(out_.data() + start, len_ - start));
  const char tail[3] = {';', sum, kLf};
  raw(std::string_view(tail, 3));
}

void ReplyWriter::scan_body(std::uint32_t timestamp_ms, std::span<const std::uint32_t> ranges_mm,
                            std::span<const std::uint32_t> intensities) {
  std::array<char, kTimestampChars> ts{};
  if (!encode(timestamp_ms & kTimestampMask, ts)) ok_ = false;
  summed_line(std::string_view(ts.data(), ts.size()));
  std::array<char, kDataBlockBytes> block{};
  std::size_t n = 0;
  auto put = [&](std::uint32_t v) {
    std::array<char, kRangeChars> c{};
    if (!encode(v, c)) ok_ = false;
    for (char ch : c) {
      block[n++] = ch;
      if (n == kDataBlockBytes) {
        summed_line(std::string_view(block.data(), n));
        n = 0;
      }
    }
  };
  const bool with_intensity = !intensities.empty();
  for (std::size_t i = 0; i < ranges_mm.size(); ++i) {
    put(ranges_mm[i]);
    if (with_intensity) put(i < intensities.size() ? intensities[i] : 0);
  }
  if (n > 0) summed_line(std::string_view(block.data(), n));
  end();
}

}  // namespace rivermap::drivers::hokuyo::scip
