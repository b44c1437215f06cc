// SCIP 2.0 protocol functions against the specification's worked examples
// (Hokuyo "Communication Protocol Specification For SCIP2.0 Standard",
// C-42-03320B) and hand-built byte streams.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "drivers/hokuyo/scip.hpp"

namespace rivermap::drivers::hokuyo::scip {
namespace {

// Sec. 6.1, Figs. 2-3: 1,234 mm = 010011 010010 -> "CB".
TEST(ScipEncoding, TwoCharSpecExample) {
  EXPECT_EQ(decode("CB"), 1234u);
  std::array<char, 2> out{};
  ASSERT_TRUE(encode(1234, out));
  EXPECT_EQ(std::string(out.data(), 2), "CB");
}

// Sec. 6.2, Figs. 4-5: 5,432 mm = 000001 010100 111000 -> "1Dh".
TEST(ScipEncoding, ThreeCharSpecExample) {
  EXPECT_EQ(decode("1Dh"), 5432u);
  std::array<char, 3> out{};
  ASSERT_TRUE(encode(5432, out));
  EXPECT_EQ(std::string(out.data(), 3), "1Dh");
}

// Sec. 6.3, Figs. 6-7: 16,000,000 ms = 111101 000010 010000 000000 -> "m2@0".
TEST(ScipEncoding, FourCharSpecExample) {
  EXPECT_EQ(decode("m2@0"), 16'000'000u);
  std::array<char, 4> out{};
  ASSERT_TRUE(encode(16'000'000, out));
  EXPECT_EQ(std::string(out.data(), 4), "m2@0");
}

TEST(ScipEncoding, RejectsOutOfAlphabetAndOverflow) {
  EXPECT_FALSE(decode("C/").has_value());  // '/' < 0x30
  EXPECT_FALSE(decode("Cp").has_value());  // 'p' > 0x6F
  EXPECT_FALSE(decode("").has_value());
  EXPECT_FALSE(decode("00000").has_value());
  std::array<char, 2> two{};
  EXPECT_FALSE(encode(4096, two));  // 12 bits max
  EXPECT_TRUE(encode(4095, two));
  EXPECT_EQ(std::string(two.data(), 2), "oo");
}

// Sec. 7/8.1 reply figures: status "00" carries sum 'P' ("0 0 P") and the
// scan status "99" carries 'b' ("9 9 b"): ('0'+'0') & 0x3F + 0x30 = 'P'.
TEST(ScipChecksum, SpecStatusLines) {
  EXPECT_EQ(checksum("00"), 'P');
  EXPECT_EQ(checksum("99"), 'b');
  EXPECT_TRUE(checksum_ok("00P"));
  EXPECT_TRUE(checksum_ok("99b"));
  EXPECT_FALSE(checksum_ok("00Q"));
  // "0E" (undefined command): 0x30 + 0x45 = 0x75, & 0x3F = 0x35, + 0x30 = 'e'.
  EXPECT_EQ(checksum("0E"), 'e');
}

TEST(ScipChecksum, KeyValueLinesAcceptBothConventions) {
  const std::string kv = "MODL:UTM-30LX";
  EXPECT_TRUE(kv_checksum_ok(kv + ";" + checksum(kv)));
  EXPECT_TRUE(kv_checksum_ok(kv + ";" + checksum(kv + ";")));
  EXPECT_FALSE(kv_checksum_ok(kv + ";" + static_cast<char>(checksum(kv) == 'o' ? '0' : checksum(kv) + 1)));
}

TEST(ScipLineParser, SplitsAcrossFeedsDropsCrAndFlagsOverlong) {
  LineParser p(8);
  std::vector<std::pair<std::string, bool>> lines;
  auto sink = [&](const Line& l) { lines.emplace_back(std::string(l.text), l.overflowed); };
  p.feed("ab", sink);
  p.feed("c\r\nd", sink);
  p.feed("\n0123456789\n\n", sink);
  ASSERT_EQ(lines.size(), 4u);
  EXPECT_EQ(lines[0], std::make_pair(std::string("abc"), false));
  EXPECT_EQ(lines[1], std::make_pair(std::string("d"), false));
  EXPECT_EQ(lines[2], std::make_pair(std::string("01234567"), true));
  EXPECT_EQ(lines[3], std::make_pair(std::string(""), false));
}

// A complete MD exchange typed in by hand: the acknowledgement, then one scan
// of steps 0..2 = 1,234 mm ("0CB"), 5,432 mm ("1Dh") and error code 10 ("00:").
// Timestamp "m2@0" = 16,000,000 ms, its sum: (109+50+64+48) & 63 + 48 = '?'.
// Data sum: (48+67+66+49+68+104+48+48+58 = 556) & 63 + 48 = '\'.
TEST(ScipScan, HandBuiltMdExchange) {
  const std::string stream =
      "MD0000000201000\n00P\n\n"
      "MD0000000201000\n99b\nm2@0?\n0CB1Dh00:\\\n\n";
  LineParser parser;
  ReplyAssembler asm_;
  ScanData scan;
  int acks = 0, scans = 0;
  parser.feed(stream, [&](const Line& l) {
    const auto ev = asm_.push(l);
    ASSERT_NE(ev, ReplyAssembler::Event::kError);
    if (ev != ReplyAssembler::Event::kReply) return;
    if (asm_.reply().status == kStatusOk) {
      ++acks;
      return;
    }
    ASSERT_EQ(decode_scan(asm_.reply(), scan), ScanError::kNone);
    ++scans;
  });
  EXPECT_EQ(acks, 1);
  ASSERT_EQ(scans, 1);
  EXPECT_EQ(scan.timestamp_ms, 16'000'000u);
  ASSERT_EQ(scan.steps, 3u);
  EXPECT_FLOAT_EQ(scan.ranges_m[0], 1.234f);
  EXPECT_FLOAT_EQ(scan.ranges_m[1], 5.432f);
  EXPECT_TRUE(std::isnan(scan.ranges_m[2]));
  EXPECT_EQ(scan.raw_mm[2], 10u);
}

std::string full_scan(bool intensity, std::uint32_t ts, std::vector<std::uint32_t>& ranges) {
  ranges.resize(kMaxSteps);
  std::vector<std::uint32_t> inten(kMaxSteps);
  for (std::uint32_t i = 0; i < kMaxSteps; ++i) {
    ranges[i] = i % 97 == 0 ? 7 : i % 89 == 0 ? kNoObjectInRangeCode : 100 + i * 27;
    inten[i] = 3000 + i;
  }
  ScanRequest req;
  req.intensity = intensity;
  std::array<char, 16> echo{};
  const std::size_t n = format_scan_request(req, echo);
  std::vector<char> buf(16384);
  ReplyWriter w(buf);
  w.echo(std::string_view(echo.data(), n));
  w.status(kStatusData);
  w.scan_body(ts, ranges, intensity ? std::span<const std::uint32_t>(inten) : std::span<const std::uint32_t>());
  EXPECT_TRUE(w.ok());
  return std::string(w.view());
}

TEST(ScipScan, FullMeScanRoundTripInRandomChunks) {
  std::vector<std::uint32_t> ranges;
  const std::string s = full_scan(true, 0xFFFFFE, ranges);
  EXPECT_TRUE(s.starts_with("ME0000108001000\n99b\n"));
  std::mt19937 rng(7);
  LineParser parser;
  ReplyAssembler asm_;
  ScanData scan;
  int got = 0;
  for (std::size_t pos = 0; pos < s.size();) {
    const std::size_t n = std::min<std::size_t>(1 + rng() % 90, s.size() - pos);
    parser.feed(std::string_view(s).substr(pos, n), [&](const Line& l) {
      if (asm_.push(l) == ReplyAssembler::Event::kReply) {
        ASSERT_EQ(decode_scan(asm_.reply(), scan), ScanError::kNone);
        ++got;
      }
    });
    pos += n;
  }
  ASSERT_EQ(got, 1);
  EXPECT_EQ(scan.timestamp_ms, 0xFFFFFEu);
  ASSERT_TRUE(scan.has_intensity);
  for (std::size_t i = 0; i < kMaxSteps; ++i) {
    if (ranges[i] == kNoObjectInRangeCode) {
      EXPECT_TRUE(std::isinf(scan.ranges_m[i]) && scan.ranges_m[i] > 0) << i;  // no echo: free
      EXPECT_TRUE(std::isnan(scan.intensities[i])) << i;
    } else if (ranges[i] < kMinValidRangeMm) {
      EXPECT_TRUE(std::isnan(scan.ranges_m[i])) << i;
    } else {
      EXPECT_FLOAT_EQ(scan.ranges_m[i], static_cast<float>(ranges[i]) / 1000.0f) << i;
      EXPECT_FLOAT_EQ(scan.intensities[i], static_cast<float>(3000 + i)) << i;
    }
  }
}

TEST(ScipScan, ChecksumErrorResyncsOnNextReply) {
  std::vector<std::uint32_t> ranges;
  std::string bad = full_scan(false, 100, ranges);
  bad[bad.find('\n', 25) - 1] ^= 1;  // the sum of the timestamp line or first data line
  const std::string good = full_scan(false, 125, ranges);
  LineParser parser;
  ReplyAssembler asm_;
  ScanData scan;
  int errors = 0, scans = 0;
  parser.feed(bad + good, [&](const Line& l) {
    const auto ev = asm_.push(l);
    if (ev == ReplyAssembler::Event::kError) {
      EXPECT_EQ(asm_.error(), ReplyError::kChecksum);
      ++errors;
    } else if (ev == ReplyAssembler::Event::kReply) {
      ASSERT_EQ(decode_scan(asm_.reply(), scan), ScanError::kNone);
      ++scans;
    }
  });
  EXPECT_EQ(errors, 1);
  EXPECT_EQ(scans, 1);
  EXPECT_EQ(scan.timestamp_ms, 125u);
}

TEST(ScipScan, TruncatedScanIsReported) {
  std::vector<std::uint32_t> ranges;
  std::string s = full_scan(false, 100, ranges);
  // Keep echo, status, timestamp and 3 data lines, then end the reply.
  std::size_t pos = 0;
  for (int i = 0; i < 6; ++i) pos = s.find('\n', pos) + 1;
  s.resize(pos);
  s += "\n";
  LineParser parser;
  ReplyAssembler asm_;
  ScanData scan;
  ScanError e = ScanError::kNone;
  parser.feed(s, [&](const Line& l) {
    if (asm_.push(l) == ReplyAssembler::Event::kReply) e = decode_scan(asm_.reply(), scan);
  });
  EXPECT_EQ(e, ScanError::kTruncated);
}

TEST(ScipKeyValue, ParsesPpReply) {
  std::array<char, 256> buf{};
  ReplyWriter w(buf);
  w.echo("PP");
  w.status(kStatusOk);
  w.kv_line("AMIN", "0");
  w.kv_line("AMAX", "1080");
  w.end();
  LineParser parser;
  ReplyAssembler asm_;
  bool done = false;
  parser.feed(w.view(), [&](const Line& l) {
    if (asm_.push(l) != ReplyAssembler::Event::kReply) return;
    EXPECT_EQ(find_value(asm_.reply(), "AMAX"), "1080");
    EXPECT_EQ(find_value(asm_.reply(), "AMIN"), "0");
    EXPECT_FALSE(find_value(asm_.reply(), "ARES").has_value());
    done = true;
  });
  EXPECT_TRUE(done);
}

TEST(ScipRequest, FormatsAndParsesMdCommand) {
  ScanRequest r;
  r.start_step = 44;
  r.end_step = 725;
  r.cluster = 1;
  r.interval = 0;
  r.scans = 1;
  std::array<char, 16> out{};
  const std::size_t n = format_scan_request(r, out);
  EXPECT_EQ(std::string(out.data(), n), "MD0044072501001");
  const auto p = parse_scan_request("MD0044072501001;abc");
  ASSERT_TRUE(p.has_value());
  EXPECT_EQ(p->start_step, 44u);
  EXPECT_EQ(p->end_step, 725u);
  EXPECT_EQ(p->steps(), 682u);
  EXPECT_FALSE(parse_scan_request("MD00440725010").has_value());
  EXPECT_FALSE(parse_scan_request("MD004407250100x").has_value());
}

}  // namespace
}  // namespace rivermap::drivers::hokuyo::scip
