// Tests for rivermap::mcap: round trips, exact byte layout, truncation and
// corruption recovery, and (when installed) cross-checks against the
// reference Python reader.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "platform/mcap/crc32.hpp"
#include "platform/mcap/mcap.hpp"
#include "platform/runtime/alloc_hook.hpp"

namespace rivermap::mcap {
namespace {

using Bytes = std::vector<std::byte>;

std::string temp_path(const std::string& name) {
  return ::testing::TempDir() + "rivermap_mcap_" + std::to_string(::getpid()) + "_" + name + ".mcap";
}

Bytes read_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::string s((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  Bytes b(s.size());
  if (!s.empty()) std::memcpy(b.data(), s.data(), s.size());
  return b;
}

void write_bytes(const std::string& path, std::span<const std::byte> b) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

uint64_t le(const Bytes& b, std::size_t at, int n) {
  uint64_t v = 0;
  for (int i = 0; i < n; ++i) v |= uint64_t{static_cast<uint8_t>(b.at(at + static_cast<std::size_t>(i)))} << (8 * i);
  return v;
}

Bytes payload(uint32_t i, std::size_t size) {
  Bytes p(size);
  uint32_t x = i * 2654435761u + 12345u;
  for (std::size_t k = 0; k < size; ++k) {
    // Half structured, half noise: compressible but not trivially so.
    x = x * 1103515245u + 12345u;
    p[k] = std::byte(static_cast<uint8_t>((k % 2 == 0) ? (k / 7 + i) : (x >> 24)));
  }
  return p;
}

struct Expected {
  uint16_t channel;
  uint32_t sequence;
  uint64_t log_time, publish_time;
  Bytes data;
  std::size_t order;  // write order
};

struct Written {
  std::vector<Expected> messages;  // in write order
  std::vector<uint16_t> channel_ids;
  std::vector<uint16_t> schema_ids;
};

const char* kTopics[] = {"/lidar/scan", "/imu", "/camera/image"};

// Writes `n` messages round-robin over three channels (two with schemas, one
// without). Log times jitter so that the file order is not the time order,
// and some times repeat.
Written write_sample(const std::string& path, const WriterOptions& opts, uint32_t n, std::size_t msg_size = 100) {
  Written w;
  Writer writer;
  EXPECT_TRUE(writer.open(path, opts).is_ok());
  auto s1 = writer.add_schema("sensor_msgs/msg/LaserScan", "ros2msg", "float32[] ranges");
  auto s2 = writer.add_schema("sensor_msgs/msg/Imu", "ros2msg", "float64 x");
  EXPECT_TRUE(s1.is_ok() && s2.is_ok());
  w.schema_ids = {*s1, *s2};
  auto c1 = writer.add_channel(*s1, kTopics[0], "cdr", {{"offered_qos_profiles", "reliable"}});
  auto c2 = writer.add_channel(*s2, kTopics[1], "cdr");
  auto c3 = writer.add_channel(0, kTopics[2], "raw");
  EXPECT_TRUE(c1.is_ok() && c2.is_ok() && c3.is_ok());
  w.channel_ids = {*c1, *c2, *c3};
  for (uint32_t i = 0; i < n; ++i) {
    Expected e;
    e.channel = w.channel_ids[i % 3];
    e.sequence = i;
    e.log_time = 1'000'000 + uint64_t{i} * 1000 + ((i % 4 == 1) ? 1500 : 0) - ((i % 5 == 3) ? 1000 : 0);
    e.publish_time = e.log_time - 7;
    e.data = payload(i, msg_size + (i % 13));
    e.order = i;
    EXPECT_TRUE(writer.write(e.channel, e.sequence, e.log_time, e.publish_time, e.data).is_ok());
    w.messages.push_back(std::move(e));
  }
  EXPECT_TRUE(writer.close().is_ok());
  return w;
}

std::vector<Expected> read_all(Reader& r) {
  std::vector<Expected> out;
  MessageView m;
  while (r.next(m)) {
    Expected e;
    e.channel = m.channel_id;
    e.sequence = m.sequence;
    e.log_time = m.log_time_ns;
    e.publish_time = m.publish_time_ns;
    e.data.assign(m.data.begin(), m.data.end());
    e.order = out.size();
    out.push_back(std::move(e));
  }
  EXPECT_TRUE(r.last_status().is_ok()) << r.last_status().to_string();
  return out;
}

// What the reader must deliver: the written messages in (log_time, write order).
std::vector<Expected> time_ordered(std::vector<Expected> v) {
  std::stable_sort(v.begin(), v.end(), [](const Expected& a, const Expected& b) { return a.log_time < b.log_time; });
  return v;
}

void expect_same(const std::vector<Expected>& got, const std::vector<Expected>& want) {
  ASSERT_EQ(got.size(), want.size());
  for (std::size_t i = 0; i < got.size(); ++i) {
    ASSERT_EQ(got[i].channel, want[i].channel) << i;
    ASSERT_EQ(got[i].sequence, want[i].sequence) << i;
    ASSERT_EQ(got[i].log_time, want[i].log_time) << i;
    ASSERT_EQ(got[i].publish_time, want[i].publish_time) << i;
    ASSERT_EQ(got[i].data, want[i].data) << i;
  }
}

// ---- an independent walk of the top-level records, for the tests' own answers

struct TopRecord {
  uint8_t op;
  std::size_t start, end;  // [start, end) including opcode and length
};

std::vector<TopRecord> top_records(const Bytes& f) {
  std::vector<TopRecord> out;
  std::size_t pos = 8;
  while (pos + 9 <= f.size() - 8) {
    const uint8_t op = static_cast<uint8_t>(f[pos]);
    const std::size_t len = le(f, pos + 1, 8);
    out.push_back({op, pos, pos + 9 + len});
    pos += 9 + len;
    if (op == 0x02) break;
  }
  return out;
}

struct ChunkAnswer {
  std::size_t start, end;  // chunk record extent
  std::size_t messages;    // from the MessageIndex records following it
  std::size_t records_offset, records_size;
};

std::vector<ChunkAnswer> chunk_answers(const Bytes& f) {
  std::vector<ChunkAnswer> out;
  for (const TopRecord& r : top_records(f)) {
    if (r.op == 0x06) {
      const std::size_t comp_len = le(f, r.start + 9 + 28, 4);
      const std::size_t rec_len_at = r.start + 9 + 32 + comp_len;
      out.push_back({r.start, r.end, 0, rec_len_at + 8, static_cast<std::size_t>(le(f, rec_len_at, 8))});
    } else if (r.op == 0x07 && !out.empty()) {
      out.back().messages += le(f, r.start + 9 + 2, 4) / 16;
    }
  }
  return out;
}

// ---- tests -----------------------------------------------------------------

TEST(Crc32, KnownAnswers) {
  const char* s = "123456789";
  EXPECT_EQ(crc32(std::as_bytes(std::span(s, 9))), 0xCBF43926u);
  EXPECT_EQ(crc32({}), 0u);
  // Incremental equals one-shot at every split point.
  const Bytes p = payload(3, 1000);
  const uint32_t whole = crc32(p);
  for (std::size_t split : {0u, 1u, 7u, 8u, 9u, 500u, 999u, 1000u}) {
    Crc32 c;
    c.update(std::span(p).subspan(0, split));
    c.update(std::span(p).subspan(split));
    EXPECT_EQ(c.value(), whole) << split;
  }
}

struct RoundTripCase {
  const char* name;
  Compression compression;
  bool chunks;
};

class RoundTrip : public ::testing::TestWithParam<RoundTripCase> {};

TEST_P(RoundTrip, EveryMessageComesBackInTimeOrder) {
  const auto& pc = GetParam();
  WriterOptions opts;
  opts.profile = "ros2";
  opts.compression = pc.compression;
  opts.use_chunks = pc.chunks;
  opts.chunk_size_bytes = 4096;
  const std::string path = temp_path(std::string("rt_") + pc.name);
  const Written w = write_sample(path, opts, 600);

  Reader r;
  ASSERT_TRUE(r.open(path).is_ok());
  EXPECT_TRUE(r.recovery().summary_present);
  EXPECT_FALSE(r.recovery().truncated);
  EXPECT_FALSE(r.recovery().data_crc_mismatch);
  EXPECT_EQ(r.recovery().chunks_lost, 0u);
  EXPECT_EQ(r.recovery().bytes_unreadable, 0u);
  EXPECT_EQ(r.recovery().detail, "");
  EXPECT_EQ(r.profile(), "ros2");
  EXPECT_EQ(r.library(), "rivermap");

  ASSERT_EQ(r.schemas().size(), 2u);
  EXPECT_EQ(r.schemas()[0].id, 1u);
  EXPECT_EQ(r.schemas()[0].name, "sensor_msgs/msg/LaserScan");
  EXPECT_EQ(r.schemas()[0].encoding, "ros2msg");
  EXPECT_EQ(r.schemas()[0].data, "float32[] ranges");
  EXPECT_EQ(r.schemas()[1].id, 2u);
  ASSERT_EQ(r.channels().size(), 3u);
  for (int i = 0; i < 3; ++i) {
    EXPECT_EQ(r.channels()[static_cast<std::size_t>(i)].id, w.channel_ids[static_cast<std::size_t>(i)]);
    EXPECT_EQ(r.channels()[static_cast<std::size_t>(i)].topic, kTopics[i]);
  }
  EXPECT_EQ(r.channels()[0].schema_id, 1u);
  EXPECT_EQ(r.channels()[2].schema_id, 0u);
  EXPECT_EQ(r.channels()[2].message_encoding, "raw");
  ASSERT_EQ(r.channels()[0].metadata.size(), 1u);
  EXPECT_EQ(r.channels()[0].metadata[0].first, "offered_qos_profiles");
  EXPECT_EQ(r.channels()[0].metadata[0].second, "reliable");

  EXPECT_EQ(r.message_count(), 600u);
  EXPECT_EQ(r.readable_message_count(), 600u);
  for (uint16_t ch : w.channel_ids) EXPECT_EQ(r.message_count(ch), 200u);
  EXPECT_EQ(r.message_count(uint16_t{99}), 0u);
  uint64_t lo = UINT64_MAX, hi = 0;
  for (const auto& e : w.messages) {
    lo = std::min(lo, e.log_time);
    hi = std::max(hi, e.log_time);
  }
  EXPECT_EQ(r.start_time_ns(), lo);
  EXPECT_EQ(r.end_time_ns(), hi);

  const auto got = read_all(r);
  expect_same(got, time_ordered(w.messages));
  for (std::size_t i = 1; i < got.size(); ++i) ASSERT_LE(got[i - 1].log_time, got[i].log_time);

  if (pc.chunks) {
    EXPECT_GT(chunk_answers(read_file(path)).size(), 5u);
  }

  ASSERT_TRUE(r.rewind().is_ok());
  EXPECT_EQ(read_all(r).size(), 600u);
  std::remove(path.c_str());
}

INSTANTIATE_TEST_SUITE_P(Compressions, RoundTrip,
                         ::testing::Values(RoundTripCase{"none", Compression::kNone, true},
                                           RoundTripCase{"zstd", Compression::kZstd, true},
                                           RoundTripCase{"lz4", Compression::kLz4, true},
                                           RoundTripCase{"unchunked", Compression::kZstd, false}),
                         [](const auto& info) { return std::string(info.param.name); });

TEST(RoundTrip, LargeMessagesEachInTheirOwnChunk) {
  for (Compression c : {Compression::kNone, Compression::kZstd, Compression::kLz4}) {
    WriterOptions opts;
    opts.compression = c;
    const std::string path = temp_path("large");
    const Written w = write_sample(path, opts, 6, 1 << 20);
    Reader r;
    ASSERT_TRUE(r.open(path).is_ok());
    EXPECT_EQ(chunk_answers(read_file(path)).size(), 6u);
    expect_same(read_all(r), time_ordered(w.messages));
    std::remove(path.c_str());
  }
}

TEST(RoundTrip, EmptyFileAndResidencyBudget) {
  const std::string path = temp_path("empty");
  {
    Writer w;
    ASSERT_TRUE(w.open(path, {}).is_ok());
    ASSERT_TRUE(w.close().is_ok());
  }
  Reader r;
  ASSERT_TRUE(r.open(path).is_ok());
  EXPECT_EQ(r.message_count(), 0u);
  EXPECT_TRUE(r.recovery().summary_present);
  MessageView m;
  EXPECT_FALSE(r.next(m));
  EXPECT_TRUE(r.last_status().is_ok());

  // A zero residency budget forces every chunk to be decompressed again on read.
  WriterOptions opts;
  opts.chunk_size_bytes = 2000;
  const Written w = write_sample(path, opts, 300);
  ReaderOptions ro;
  ro.resident_decompressed_budget_bytes = 0;
  Reader r2(ro);
  ASSERT_TRUE(r2.open(path).is_ok());
  expect_same(read_all(r2), time_ordered(w.messages));
  std::remove(path.c_str());
}

TEST(Writer, RejectsUnknownIdsAndUseWhenClosed) {
  const std::string path = temp_path("errors");
  Writer w;
  EXPECT_EQ(w.write(1, 0, 0, 0, {}).code(), ErrorCode::kInvalidArgument);
  ASSERT_TRUE(w.open(path, {}).is_ok());
  EXPECT_EQ(w.add_channel(5, "/x", "raw").status().code(), ErrorCode::kInvalidArgument);
  auto ch = w.add_channel(0, "/x", "raw");
  ASSERT_TRUE(ch.is_ok());
  EXPECT_EQ(*ch, 1u);
  EXPECT_EQ(w.write(2, 0, 0, 0, {}).code(), ErrorCode::kInvalidArgument);
  EXPECT_EQ(w.write(0, 0, 0, 0, {}).code(), ErrorCode::kInvalidArgument);
  EXPECT_TRUE(w.write(1, 0, 0, 0, {}).is_ok());
  ASSERT_TRUE(w.close().is_ok());
  EXPECT_EQ(w.close().code(), ErrorCode::kInvalidArgument);
  EXPECT_EQ(Writer().open("/nonexistent-dir-rivermap/x.mcap", {}).code(), ErrorCode::kNotFound);
  std::remove(path.c_str());
}

// Exact bytes of a tiny unchunked file, computed by hand from the spec.
TEST(Layout, TinyUnchunkedFileBytes) {
  const std::string path = temp_path("layout");
  {
    WriterOptions opts;
    opts.use_chunks = false;
    opts.profile = "";
    opts.library = "rivermap";
    Writer w;
    ASSERT_TRUE(w.open(path, opts).is_ok());
    auto s = w.add_schema("S", "e", "d");
    ASSERT_TRUE(s.is_ok());
    EXPECT_EQ(*s, 1u);
    auto c = w.add_channel(*s, "/t", "raw");
    ASSERT_TRUE(c.is_ok());
    const std::byte data[] = {std::byte{0xAA}, std::byte{0xBB}};
    ASSERT_TRUE(w.write(*c, 7, 100, 99, data).is_ok());
    ASSERT_TRUE(w.close().is_ok());
  }
  const Bytes f = read_file(path);
  const std::vector<int> expected = {
      // magic
      0x89, 'M', 'C', 'A', 'P', '0', '\r', '\n',
      // Header: op 0x01, length 16, profile "" , library "rivermap"
      0x01, 16, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 8, 0, 0, 0, 'r', 'i', 'v', 'e', 'r', 'm', 'a', 'p',
      // Schema: op 0x03, length 17, id 1, name "S", encoding "e", data "d"
      0x03, 17, 0, 0, 0, 0, 0, 0, 0, 1, 0, 1, 0, 0, 0, 'S', 1, 0, 0, 0, 'e', 1, 0, 0, 0, 'd',
      // Channel: op 0x04, length 21, id 1, schema 1, topic "/t", encoding "raw", metadata {}
      0x04, 21, 0, 0, 0, 0, 0, 0, 0, 1, 0, 1, 0, 2, 0, 0, 0, '/', 't', 3, 0, 0, 0, 'r', 'a', 'w', 0, 0, 0, 0,
      // Message: op 0x05, length 24, channel 1, sequence 7, log_time 100, publish_time 99, data AA BB
      0x05, 24, 0, 0, 0, 0, 0, 0, 0, 1, 0, 7, 0, 0, 0, 100, 0, 0, 0, 0, 0, 0, 0, 99, 0, 0, 0, 0, 0, 0, 0, 0xAA,
      0xBB};
  ASSERT_GT(f.size(), expected.size());
  for (std::size_t i = 0; i < expected.size(); ++i)
    ASSERT_EQ(static_cast<int>(f[i]), expected[i]) << "byte " << i;

  // DataEnd follows, carrying the CRC of every preceding byte.
  const std::size_t data_end = expected.size();
  EXPECT_EQ(static_cast<int>(f[data_end]), 0x0F);
  EXPECT_EQ(le(f, data_end + 1, 8), 4u);
  EXPECT_EQ(le(f, data_end + 9, 4), crc32(std::span(f).subspan(0, data_end)));

  // Closing magic and footer.
  ASSERT_TRUE(std::equal(f.end() - 8, f.end(), f.begin()));
  const std::size_t footer = f.size() - 8 - 29;
  EXPECT_EQ(static_cast<int>(f[footer]), 0x02);
  EXPECT_EQ(le(f, footer + 1, 8), 20u);
  const std::size_t summary_start = le(f, footer + 9, 8);
  const std::size_t summary_offset_start = le(f, footer + 17, 8);
  EXPECT_EQ(summary_start, data_end + 13);  // right after DataEnd
  EXPECT_EQ(static_cast<int>(f[summary_start]), 0x03);  // first group: Schema
  EXPECT_EQ(static_cast<int>(f[summary_offset_start]), 0x0E);
  EXPECT_EQ(le(f, footer + 25, 4), crc32(std::span(f).subspan(summary_start, footer + 25 - summary_start)));

  // Summary offsets: Schema, Channel, Statistics groups, each pointing at its records.
  std::vector<int> groups;
  for (std::size_t p = summary_offset_start; p < footer; p += 9 + 17) {
    ASSERT_EQ(static_cast<int>(f[p]), 0x0E);
    ASSERT_EQ(le(f, p + 1, 8), 17u);
    const int op = static_cast<int>(f[p + 9]);
    const std::size_t start = le(f, p + 10, 8), length = le(f, p + 18, 8);
    groups.push_back(op);
    EXPECT_EQ(static_cast<int>(f[start]), op);
    EXPECT_EQ(start + 9 + le(f, start + 1, 8), start + length);  // one record per group here
  }
  EXPECT_EQ(groups, (std::vector<int>{0x03, 0x04, 0x0B}));
  // Summary Schema record duplicates the data-section one byte for byte.
  EXPECT_TRUE(std::equal(f.begin() + 33, f.begin() + 33 + 26, f.begin() + static_cast<std::ptrdiff_t>(summary_start)));

  Reader r;
  ASSERT_TRUE(r.open(path).is_ok());
  EXPECT_EQ(r.message_count(), 1u);
  MessageView m;
  ASSERT_TRUE(r.next(m));
  EXPECT_EQ(m.sequence, 7u);
  EXPECT_EQ(m.log_time_ns, 100u);
  EXPECT_EQ(m.publish_time_ns, 99u);
  ASSERT_EQ(m.data.size(), 2u);
  EXPECT_EQ(m.data[1], std::byte{0xBB});
  std::remove(path.c_str());
}

TEST(Layout, ChunkedFileChunkIndexesPointAtChunks) {
  WriterOptions opts;
  opts.compression = Compression::kLz4;
  opts.chunk_size_bytes = 3000;
  const std::string path = temp_path("chunkindex");
  (void)write_sample(path, opts, 200);
  const Bytes f = read_file(path);
  const auto chunks = chunk_answers(f);
  std::size_t total = 0;
  for (const auto& c : chunks) total += c.messages;
  EXPECT_EQ(total, 200u);
  // Walk the summary's ChunkIndex records.
  const std::size_t footer = f.size() - 8 - 29;
  std::size_t p = le(f, footer + 9, 8);
  std::size_t seen = 0;
  while (p < le(f, footer + 17, 8)) {
    if (static_cast<int>(f[p]) == 0x08) {
      ASSERT_LT(seen, chunks.size());
      EXPECT_EQ(le(f, p + 9 + 16, 8), chunks[seen].start);
      EXPECT_EQ(le(f, p + 9 + 24, 8), chunks[seen].end - chunks[seen].start);
      ++seen;
    }
    p += 9 + le(f, p + 1, 8);
  }
  EXPECT_EQ(seen, chunks.size());
  std::remove(path.c_str());
}

class Damage : public ::testing::TestWithParam<Compression> {};

TEST_P(Damage, TruncatedFileRecoversEveryCompleteChunk) {
  WriterOptions opts;
  opts.compression = GetParam();
  opts.chunk_size_bytes = 2500;
  const std::string path = temp_path("trunc");
  const Written w = write_sample(path, opts, 400);
  const Bytes f = read_file(path);
  const auto chunks = chunk_answers(f);
  ASSERT_GE(chunks.size(), 10u);
  const std::size_t footer = f.size() - 8 - 29;
  const std::size_t summary_start = le(f, footer + 9, 8);

  struct Cut {
    std::size_t at;
    std::size_t expect_messages;
    uint64_t expect_lost;
  };
  std::vector<Cut> cuts;
  auto complete_before = [&](std::size_t at) {
    std::size_t n = 0;
    for (const auto& c : chunks)
      if (c.end <= at) n += c.messages;
    return n;
  };
  for (std::size_t k : {std::size_t{0}, std::size_t{3}, chunks.size() / 2, chunks.size() - 1}) {
    const std::size_t mid = (chunks[k].start + chunks[k].end) / 2;
    cuts.push_back({mid, complete_before(mid), 1});
    cuts.push_back({chunks[k].start + 5, complete_before(chunks[k].start), 1});  // inside the record header
    cuts.push_back({chunks[k].end, complete_before(chunks[k].end), 0});          // exactly after the chunk
    cuts.push_back({chunks[k].end + 7, complete_before(chunks[k].end), 0});      // inside its message index
  }
  cuts.push_back({summary_start + 10, 400, 0});  // mid-summary
  cuts.push_back({footer + 3, 400, 0});          // mid-footer
  cuts.push_back({f.size() - 1, 400, 0});        // inside the closing magic
  cuts.push_back({8, 0, 0});                     // just the magic
  cuts.push_back({20, 0, 0});                    // inside the header

  for (const Cut& c : cuts) {
    SCOPED_TRACE("cut at " + std::to_string(c.at) + " of " + std::to_string(f.size()));
    Reader r;
    ASSERT_TRUE(r.open_memory(std::span(f).subspan(0, c.at)).is_ok());
    EXPECT_TRUE(r.recovery().truncated);
    EXPECT_FALSE(r.recovery().summary_present);
    EXPECT_EQ(r.recovery().chunks_lost, c.expect_lost);
    EXPECT_FALSE(r.recovery().detail.empty());
    EXPECT_EQ(r.message_count(), c.expect_messages);
    EXPECT_EQ(r.readable_message_count(), c.expect_messages);
    const auto got = read_all(r);
    ASSERT_EQ(got.size(), c.expect_messages);
    // Exactly the messages written into the complete chunks: the first N in write order.
    std::vector<Expected> want(w.messages.begin(), w.messages.begin() + static_cast<std::ptrdiff_t>(c.expect_messages));
    expect_same(got, time_ordered(want));
  }
  // A cut chunk's bytes are the unreadable part.
  {
    const auto& k = chunks[3];
    const std::size_t mid = (k.start + k.end) / 2;
    Reader r;
    ASSERT_TRUE(r.open_memory(std::span(f).subspan(0, mid)).is_ok());
    EXPECT_EQ(r.recovery().bytes_unreadable, mid - k.start);
  }
  // Through the file path too.
  const std::string cut_path = temp_path("trunc_file");
  write_bytes(cut_path, std::span(f).subspan(0, chunks[5].end + 3));
  Reader r;
  ASSERT_TRUE(r.open(cut_path).is_ok());
  EXPECT_TRUE(r.recovery().truncated);
  EXPECT_EQ(read_all(r).size(), complete_before(chunks[5].end));

  // Shorter than the magic: an error, not a crash.
  for (std::size_t n : {0u, 1u, 5u, 7u}) {
    Reader s;
    const Status st = s.open_memory(std::span(f).subspan(0, n));
    EXPECT_FALSE(st.is_ok());
    EXPECT_TRUE(st.code() == ErrorCode::kTruncated || st.code() == ErrorCode::kCorrupt) << st.to_string();
  }
  write_bytes(cut_path, std::span(f).subspan(0, 0));
  EXPECT_EQ(r.open(cut_path).code(), ErrorCode::kTruncated);
  std::remove(cut_path.c_str());
  std::remove(path.c_str());
}

TEST_P(Damage, FlippedByteInChunkLosesOnlyThatChunk) {
  WriterOptions opts;
  opts.compression = GetParam();
  opts.chunk_size_bytes = 2500;
  const std::string path = temp_path("flip");
  const Written w = write_sample(path, opts, 400);
  Bytes f = read_file(path);
  const auto chunks = chunk_answers(f);
  ASSERT_GE(chunks.size(), 6u);
  const std::size_t k = 4;
  f[chunks[k].records_offset + chunks[k].records_size / 2] ^= std::byte{0x5A};

  Reader r;
  ASSERT_TRUE(r.open_memory(f).is_ok());
  EXPECT_EQ(r.recovery().chunks_lost, 1u);
  EXPECT_FALSE(r.recovery().truncated);
  EXPECT_TRUE(r.recovery().summary_present);  // the summary does not cover chunk bytes
  EXPECT_TRUE(r.recovery().data_crc_mismatch);
  EXPECT_NE(r.recovery().detail.find("offset " + std::to_string(chunks[k].start)), std::string::npos)
      << r.recovery().detail;
  EXPECT_EQ(r.message_count(), 400u);  // Statistics from the intact summary
  EXPECT_EQ(r.readable_message_count(), 400u - chunks[k].messages);
  // Every message except those of chunk k.
  std::size_t first = 0;
  for (std::size_t i = 0; i < k; ++i) first += chunks[i].messages;
  std::vector<Expected> want;
  for (std::size_t i = 0; i < w.messages.size(); ++i)
    if (i < first || i >= first + chunks[k].messages) want.push_back(w.messages[i]);
  expect_same(read_all(r), time_ordered(want));
  std::remove(path.c_str());
}

TEST_P(Damage, CorruptSummaryFallsBackToScan) {
  WriterOptions opts;
  opts.compression = GetParam();
  opts.chunk_size_bytes = 2500;
  const std::string path = temp_path("badsummary");
  const Written w = write_sample(path, opts, 300);
  Bytes f = read_file(path);
  const std::size_t footer = f.size() - 8 - 29;
  f[le(f, footer + 9, 8) + 20] ^= std::byte{0x01};
  Reader r;
  ASSERT_TRUE(r.open_memory(f).is_ok());
  EXPECT_FALSE(r.recovery().summary_present);
  EXPECT_FALSE(r.recovery().truncated);
  EXPECT_EQ(r.recovery().chunks_lost, 0u);
  EXPECT_NE(r.recovery().detail.find("summary CRC mismatch"), std::string::npos) << r.recovery().detail;
  EXPECT_EQ(r.message_count(), 300u);
  EXPECT_EQ(r.channels().size(), 3u);
  expect_same(read_all(r), time_ordered(w.messages));
  std::remove(path.c_str());
}

TEST_P(Damage, RandomMutationsNeverCrash) {
  WriterOptions opts;
  opts.compression = GetParam();
  opts.chunk_size_bytes = 1500;
  const std::string path = temp_path("mutate");
  (void)write_sample(path, opts, 120);
  const Bytes original = read_file(path);
  std::mt19937 rng(1234);
  for (int iter = 0; iter < 300; ++iter) {
    Bytes f = original;
    const int flips = 1 + static_cast<int>(rng() % 8);
    for (int i = 0; i < flips; ++i) f[rng() % f.size()] = std::byte(static_cast<uint8_t>(rng()));
    if (iter % 3 == 0) f.resize(rng() % f.size());
    Reader r;
    if (!r.open_memory(f).is_ok()) continue;
    MessageView m;
    uint64_t n = 0;
    while (r.next(m)) ++n;
    EXPECT_EQ(n, r.readable_message_count());
  }
  std::remove(path.c_str());
}

// open() reads the file through a window with pread; open_memory() has the
// bytes. Both must see the same file in every state of damage. The window is
// 61 bytes so that records straddle reads, and the resident budget keeps some
// chunks and re-reads the others.
TEST_P(Damage, FileAndMemoryReadTheSameDamage) {
  WriterOptions opts;
  opts.compression = GetParam();
  opts.chunk_size_bytes = 2500;
  const std::string path = temp_path("agree");
  (void)write_sample(path, opts, 300);
  const Bytes original = read_file(path);
  std::vector<Bytes> files{original};
  for (std::size_t k = 1; k < 40; ++k) files.emplace_back(original.begin(), original.begin() + static_cast<std::ptrdiff_t>(original.size() * k / 40));
  std::mt19937 rng(99);
  for (int i = 0; i < 60; ++i) {
    Bytes f = original;
    const int flips = 1 + static_cast<int>(rng() % 4);
    for (int j = 0; j < flips; ++j) f[rng() % f.size()] ^= std::byte(static_cast<uint8_t>(1 + rng() % 255));
    files.push_back(std::move(f));
  }
  ReaderOptions ro;
  ro.read_window_bytes = 61;
  ro.resident_decompressed_budget_bytes = 20000;
  const std::string damaged = temp_path("agree_damaged");
  // The variants cover each kind of loss.
  int crc_mismatches = 0, cuts = 0, lost_chunks = 0, no_summary = 0, errors = 0;
  for (std::size_t i = 0; i < files.size(); ++i) {
    SCOPED_TRACE("variant " + std::to_string(i) + " of " + std::to_string(files[i].size()) + " bytes");
    write_bytes(damaged, files[i]);
    Reader mem(ro);
    Reader file(ro);
    const Status ms = mem.open_memory(files[i]);
    const Status fs = file.open(damaged);
    ASSERT_EQ(ms.code(), fs.code()) << ms.to_string() << " / " << fs.to_string();
    errors += ms.is_ok() ? 0 : 1;
    if (!ms.is_ok()) continue;
    const RecoveryReport& a = mem.recovery();
    const RecoveryReport& b = file.recovery();
    crc_mismatches += a.data_crc_mismatch ? 1 : 0;
    cuts += a.truncated ? 1 : 0;
    lost_chunks += a.chunks_lost > 0 ? 1 : 0;
    no_summary += a.summary_present ? 0 : 1;
    EXPECT_EQ(a.summary_present, b.summary_present);
    EXPECT_EQ(a.truncated, b.truncated);
    EXPECT_EQ(a.data_crc_mismatch, b.data_crc_mismatch);
    EXPECT_EQ(a.bytes_unreadable, b.bytes_unreadable);
    EXPECT_EQ(a.chunks_lost, b.chunks_lost);
    EXPECT_EQ(a.detail, b.detail);
    EXPECT_EQ(mem.message_count(), file.message_count());
    EXPECT_EQ(mem.channels().size(), file.channels().size());
    EXPECT_EQ(mem.metadata().size(), file.metadata().size());
    const auto want = read_all(mem);
    EXPECT_TRUE(mem.last_status().is_ok());
    expect_same(read_all(file), want);
    EXPECT_TRUE(file.last_status().is_ok()) << file.last_status().to_string();
    // A second pass, after rewind, reads the non-resident chunks again.
    ASSERT_TRUE(file.rewind().is_ok());
    expect_same(read_all(file), want);
  }
  EXPECT_GT(crc_mismatches, 0);
  EXPECT_GT(cuts, 0);
  EXPECT_GT(lost_chunks, 0);
  EXPECT_GT(no_summary, 0);
  std::printf("variants %zu: crc mismatch %d, cut %d, chunk lost %d, no summary %d, open error %d\n", files.size(),
              crc_mismatches, cuts, lost_chunks, no_summary, errors);
  std::remove(damaged.c_str());
  std::remove(path.c_str());
}

INSTANTIATE_TEST_SUITE_P(Compressions, Damage,
                         ::testing::Values(Compression::kNone, Compression::kZstd, Compression::kLz4),
                         [](const auto& info) { return std::string(info.param == Compression::kNone ? "none" :
                                                                   info.param == Compression::kZstd ? "zstd" : "lz4"); });

// A recording larger than any buffer: open() reads it a record at a time,
// so what the reader allocates and holds stays a few chunks, not the file.
TEST(Reader, FileMemoryDoesNotGrowWithTheFile) {
  constexpr uint32_t kMessages = 64;
  constexpr std::size_t kMessageBytes = std::size_t{1} << 20;
  WriterOptions opts;
  opts.compression = Compression::kNone;
  const std::string path = temp_path("large");
  {
    Writer w;
    ASSERT_TRUE(w.open(path, opts).is_ok());
    auto ch = w.add_channel(0, "/camera/image", "raw");
    ASSERT_TRUE(ch.is_ok());
    Bytes data(kMessageBytes);
    for (uint32_t i = 0; i < kMessages; ++i) {
      std::fill(data.begin(), data.end(), std::byte(static_cast<uint8_t>(i)));
      ASSERT_TRUE(w.write(*ch, i, 1000 + i, 1000 + i, data).is_ok());
    }
    ASSERT_TRUE(w.close().is_ok());
  }
  const uint64_t file_bytes = kMessages * kMessageBytes;
  ReaderOptions ro;
  ro.resident_decompressed_budget_bytes = 0;
  const uint64_t allocated_before = runtime::thread_allocated_bytes();
  Reader r(ro);
  ASSERT_TRUE(r.open(path).is_ok());
  MessageView m;
  uint32_t n = 0;
  while (r.next(m)) {
    ASSERT_EQ(m.data.size(), kMessageBytes);
    EXPECT_EQ(m.data.front(), std::byte(static_cast<uint8_t>(n)));
    EXPECT_EQ(m.data.back(), std::byte(static_cast<uint8_t>(n)));
    ++n;
  }
  EXPECT_TRUE(r.last_status().is_ok());
  EXPECT_EQ(n, kMessages);
  EXPECT_FALSE(r.recovery().truncated);
  EXPECT_FALSE(r.recovery().data_crc_mismatch);
  // The window and the chunk buffers (4 slots): a chunk holds one message.
  EXPECT_LT(r.buffered_bytes(), 8 * kMessageBytes);
  // Everything the reader asked for on the way, frees not subtracted.
  EXPECT_LT(runtime::thread_allocated_bytes() - allocated_before, file_bytes / 4);
  // open_memory() holds the copy.
  Reader whole(ro);
  ASSERT_TRUE(whole.open_memory(read_file(path)).is_ok());
  EXPECT_GE(whole.buffered_bytes(), file_bytes);
  std::remove(path.c_str());
}

TEST(Reader, MissingFileIsNotFoundWithPath) {
  Reader r;
  const std::string path = "/nonexistent-rivermap-dir/missing.mcap";
  const Status s = r.open(path);
  EXPECT_EQ(s.code(), ErrorCode::kNotFound);
  EXPECT_NE(s.message().find(path), std::string::npos) << s.message();
}

TEST(Reader, BadMagicIsCorrupt) {
  Bytes b(64, std::byte{0});
  Reader r;
  EXPECT_EQ(r.open_memory(b).code(), ErrorCode::kCorrupt);
}

// ---- cross-check with the reference Python implementation -------------------

bool python_has(const std::string& modules) {
  const std::string cmd = "python3 -c 'import " + modules + "' >/dev/null 2>&1";
  return std::system(cmd.c_str()) == 0;
}

std::string run(const std::string& cmd) {
  std::string out;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (p == nullptr) return out;
  char buf[4096];
  std::size_t n = 0;
  while ((n = std::fread(buf, 1, sizeof(buf), p)) > 0) out.append(buf, n);
  const int rc = ::pclose(p);
  if (rc != 0) out += "\nEXIT " + std::to_string(rc);
  return out;
}

TEST(Python, ReferenceReaderAgrees) {
  if (!python_has("mcap")) GTEST_SKIP() << "python3 module 'mcap' not installed (pip install mcap)";
  const std::string script = temp_path("check") + ".py";
  {
    std::ofstream s(script);
    s << "import sys\n"
         "from mcap.reader import make_reader\n"
         "from mcap.stream_reader import StreamReader\n"
         "from mcap.records import Message\n"
         "counts = {}\n"
         "with open(sys.argv[1], 'rb') as f:\n"
         "    reader = make_reader(f, validate_crcs=True)\n"
         "    last = -1\n"
         "    for schema, channel, message in reader.iter_messages(log_time_order=True):\n"
         "        counts[channel.topic] = counts.get(channel.topic, 0) + 1\n"
         "        assert message.log_time >= last\n"
         "        last = message.log_time\n"
         "    summary = reader.get_summary()\n"
         "    print('stats', summary.statistics.message_count, len(summary.chunk_indexes))\n"
         "stream = StreamReader(sys.argv[1], validate_crcs=True)\n"
         "print('stream', sum(1 for r in stream.records if isinstance(r, Message)))\n"
         "for t in sorted(counts):\n"
         "    print('topic', t, counts[t])\n";
  }
  struct Case {
    Compression c;
    bool chunks;
    const char* module;
  };
  int checked = 0;
  for (const Case& k : {Case{Compression::kNone, true, "mcap"}, Case{Compression::kZstd, true, "zstandard"},
                        Case{Compression::kLz4, true, "lz4.frame"}, Case{Compression::kNone, false, "mcap"}}) {
    if (!python_has(k.module)) {
      std::printf("python module %s missing: %s skipped\n", k.module, std::string(compression_name(k.c)).c_str());
      continue;
    }
    WriterOptions opts;
    opts.compression = k.c;
    opts.use_chunks = k.chunks;
    opts.chunk_size_bytes = 4096;
    const std::string path = temp_path("py");
    (void)write_sample(path, opts, 300);
    const std::string out = run("python3 " + script + " " + path + " 2>&1");
    std::istringstream in(out);
    std::map<std::string, int> topics;
    std::string word;
    long stats = -1, stream = -1;
    while (in >> word) {
      if (word == "stats") {
        long chunks = 0;
        in >> stats >> chunks;
      } else if (word == "stream") {
        in >> stream;
      } else if (word == "topic") {
        std::string t;
        int n = 0;
        in >> t >> n;
        topics[t] = n;
      }
    }
    EXPECT_EQ(stats, 300) << out;
    EXPECT_EQ(stream, 300) << out;
    EXPECT_EQ(topics.size(), 3u) << out;
    for (const char* t : kTopics) EXPECT_EQ(topics[t], 100) << t << "\n" << out;
    ++checked;
    std::remove(path.c_str());
  }
  std::remove(script.c_str());
  EXPECT_GT(checked, 0);
}

// ---- Metadata records and the Metadata Index -------------------------------

using Entries = std::vector<std::pair<std::string, std::string>>;

const Entries kRunEntries = {{"robot", "rivermap-1"},
                             {"empty", ""},
                             {"place", "Z\u00fcrich \u2013 \u65e5\u672c \U0001F680"},
                             {"", "empty key"}};
const Entries kCalibEntries = {{"z", "3"}, {"a", "1"}, {"m", "2"}};

// Messages, "run" metadata, more messages, "calibration" metadata, more
// messages: both records sit in the middle of the data section.
Written write_with_metadata(const std::string& path, const WriterOptions& opts) {
  Written w;
  Writer writer;
  EXPECT_TRUE(writer.open(path, opts).is_ok());
  auto s = writer.add_schema("S", "e", "d");
  EXPECT_TRUE(s.is_ok());
  auto c = writer.add_channel(*s, "/t", "raw");
  EXPECT_TRUE(c.is_ok());
  w.channel_ids = {*c};
  auto put = [&](uint32_t from, uint32_t to) {
    for (uint32_t i = from; i < to; ++i) {
      Expected e{*c, i, 1000 + uint64_t{i}, 1000 + uint64_t{i}, payload(i, 80), i};
      EXPECT_TRUE(writer.write(e.channel, e.sequence, e.log_time, e.publish_time, e.data).is_ok());
      w.messages.push_back(std::move(e));
    }
  };
  put(0, 50);
  EXPECT_TRUE(writer.add_metadata("run", kRunEntries).is_ok());
  put(50, 100);
  EXPECT_TRUE(writer.add_metadata("calibration", kCalibEntries).is_ok());
  put(100, 200);
  EXPECT_TRUE(writer.close().is_ok());
  return w;
}

void expect_both_metadata(const Reader& r) {
  ASSERT_EQ(r.metadata().size(), 2u);
  EXPECT_EQ(r.metadata()[0].name, "run");
  EXPECT_EQ(r.metadata()[0].entries, kRunEntries);
  EXPECT_EQ(r.metadata()[1].name, "calibration");
  EXPECT_EQ(r.metadata()[1].entries, kCalibEntries);
}

class MetadataRecords : public ::testing::TestWithParam<RoundTripCase> {};

TEST_P(MetadataRecords, RoundTripLayoutAndTruncation) {
  const auto& pc = GetParam();
  WriterOptions opts;
  opts.compression = pc.compression;
  opts.use_chunks = pc.chunks;
  opts.chunk_size_bytes = 2000;
  const std::string path = temp_path(std::string("meta_") + pc.name);
  const Written w = write_with_metadata(path, opts);

  Reader r;
  ASSERT_TRUE(r.open(path).is_ok());
  EXPECT_TRUE(r.recovery().summary_present);
  EXPECT_EQ(r.recovery().detail, "");
  expect_both_metadata(r);
  expect_same(read_all(r), time_ordered(w.messages));

  // Layout: both records at top level of the data section (never inside a
  // chunk), a MetadataIndex for each in the summary, a 0x0D summary group and
  // Statistics.metadata_count == 2.
  const Bytes f = read_file(path);
  std::vector<TopRecord> meta;
  std::size_t data_end = 0;
  for (const TopRecord& t : top_records(f)) {
    if (t.op == 0x0C) meta.push_back(t);
    if (t.op == 0x0F) data_end = t.start;
  }
  ASSERT_EQ(meta.size(), 2u);
  ASSERT_GT(data_end, meta[1].end);
  const std::size_t footer = f.size() - 8 - 29;
  const std::size_t summary_start = le(f, footer + 9, 8);
  const std::size_t summary_offset_start = le(f, footer + 17, 8);
  std::vector<std::pair<std::size_t, std::size_t>> indexes;  // (offset, length)
  std::vector<std::string> index_names;
  std::size_t group_start = 0, group_length = 0;
  uint64_t stats_metadata = 99;
  for (std::size_t p = summary_start; p < footer; p += 9 + le(f, p + 1, 8)) {
    const int op = static_cast<int>(f[p]);
    if (op == 0x0D) {
      ASSERT_LT(p, summary_offset_start);
      indexes.emplace_back(le(f, p + 9, 8), le(f, p + 17, 8));
      const std::size_t n = le(f, p + 25, 4);
      index_names.emplace_back(reinterpret_cast<const char*>(f.data() + p + 29), n);
    } else if (op == 0x0B) {
      stats_metadata = le(f, p + 9 + 8 + 2 + 4 + 4, 4);
    } else if (op == 0x0E && static_cast<int>(f[p + 9]) == 0x0D) {
      group_start = le(f, p + 10, 8);
      group_length = le(f, p + 18, 8);
    }
  }
  ASSERT_EQ(indexes.size(), 2u);
  EXPECT_EQ(indexes[0], (std::pair<std::size_t, std::size_t>{meta[0].start, meta[0].end - meta[0].start}));
  EXPECT_EQ(indexes[1], (std::pair<std::size_t, std::size_t>{meta[1].start, meta[1].end - meta[1].start}));
  EXPECT_EQ(index_names, (std::vector<std::string>{"run", "calibration"}));
  EXPECT_EQ(stats_metadata, 2u);
  ASSERT_GT(group_length, 0u);
  EXPECT_EQ(static_cast<int>(f[group_start]), 0x0D);
  EXPECT_EQ(group_length, 2 * (9 + 8 + 8 + 4) + 3 + 11);  // "run" and "calibration"

  // Truncation in the middle of the data section after both records: both survive.
  const std::size_t after = (meta[1].end + data_end) / 2;
  {
    Reader t;
    ASSERT_TRUE(t.open_memory(std::span(f).subspan(0, after)).is_ok());
    EXPECT_TRUE(t.recovery().truncated);
    EXPECT_FALSE(t.recovery().summary_present);
    expect_both_metadata(t);
    EXPECT_GE(t.readable_message_count(), 100u);
  }
  // Cut right after the second record, between them, and inside each.
  const std::vector<std::pair<std::size_t, std::size_t>> cuts = {
      {meta[1].end, 2}, {meta[1].end - 1, 1}, {meta[1].start + 4, 1}, {(meta[0].end + meta[1].start) / 2, 1},
      {meta[0].end, 1}, {meta[0].start + 20, 0}, {meta[0].start, 0}};
  for (const auto& [at, n] : cuts) {
    SCOPED_TRACE("cut at " + std::to_string(at));
    Reader t;
    ASSERT_TRUE(t.open_memory(std::span(f).subspan(0, at)).is_ok());
    EXPECT_TRUE(t.recovery().truncated);
    ASSERT_EQ(t.metadata().size(), n);
    if (n >= 1) {
      EXPECT_EQ(t.metadata()[0].entries, kRunEntries);
    }
  }
  // Through the file path, and a full summary-less read of a file cut mid-summary.
  const std::string cut_path = temp_path(std::string("meta_cut_") + pc.name);
  write_bytes(cut_path, std::span(f).subspan(0, summary_start + 10));
  Reader t;
  ASSERT_TRUE(t.open(cut_path).is_ok());
  EXPECT_FALSE(t.recovery().summary_present);
  expect_both_metadata(t);
  EXPECT_EQ(read_all(t).size(), 200u);
  std::remove(cut_path.c_str());
  std::remove(path.c_str());
}

INSTANTIATE_TEST_SUITE_P(Compressions, MetadataRecords,
                         ::testing::Values(RoundTripCase{"none", Compression::kNone, true},
                                           RoundTripCase{"zstd", Compression::kZstd, true},
                                           RoundTripCase{"lz4", Compression::kLz4, true},
                                           RoundTripCase{"unchunked", Compression::kZstd, false}),
                         [](const auto& info) { return std::string(info.param.name); });

TEST(MetadataRecords, EmptyRecordAndOpenChunkClosedFirst) {
  const std::string path = temp_path("meta_empty");
  WriterOptions opts;
  opts.compression = Compression::kNone;
  Writer w;
  ASSERT_TRUE(w.open(path, opts).is_ok());
  auto c = w.add_channel(0, "/t", "raw");
  ASSERT_TRUE(c.is_ok());
  ASSERT_TRUE(w.write(*c, 0, 5, 5, payload(0, 10)).is_ok());
  ASSERT_TRUE(w.add_metadata("", {}).is_ok());  // closes the chunk holding message 0
  ASSERT_TRUE(w.write(*c, 1, 6, 6, payload(1, 10)).is_ok());
  ASSERT_TRUE(w.close().is_ok());
  EXPECT_EQ(w.add_metadata("x", {}).code(), ErrorCode::kInvalidArgument);  // closed

  const Bytes f = read_file(path);
  std::vector<int> ops;
  for (const TopRecord& t : top_records(f))
    if (t.op == 0x06 || t.op == 0x0C) ops.push_back(t.op);
  EXPECT_EQ(ops, (std::vector<int>{0x06, 0x0C, 0x06}));
  Reader r;
  ASSERT_TRUE(r.open(path).is_ok());
  ASSERT_EQ(r.metadata().size(), 1u);
  EXPECT_EQ(r.metadata()[0].name, "");
  EXPECT_TRUE(r.metadata()[0].entries.empty());
  EXPECT_EQ(read_all(r).size(), 2u);
  std::remove(path.c_str());
}

TEST(MetadataRecords, MalformedLengthsAreBoundsChecked) {
  WriterOptions opts;
  opts.compression = Compression::kZstd;
  opts.chunk_size_bytes = 2000;
  const std::string path = temp_path("meta_bad");
  const Written w = write_with_metadata(path, opts);
  const Bytes original = read_file(path);
  std::vector<TopRecord> meta;
  for (const TopRecord& t : top_records(original))
    if (t.op == 0x0C) meta.push_back(t);
  ASSERT_EQ(meta.size(), 2u);
  auto put_le = [](Bytes& b, std::size_t at, uint64_t v, int n) {
    for (int i = 0; i < n; ++i) b[at + static_cast<std::size_t>(i)] = std::byte(static_cast<uint8_t>(v >> (8 * i)));
  };
  const std::size_t name_len_at = meta[0].start + 9;
  const std::size_t map_len_at = name_len_at + 4 + 3;  // after "run"

  // Map length beyond the record: that record is dropped (and noted), the rest is intact.
  for (uint64_t bad : {uint64_t{0xFFFFFFFF}, uint64_t{meta[0].end - map_len_at - 3}, uint64_t{1}}) {
    SCOPED_TRACE("map length " + std::to_string(bad));
    Bytes f = original;
    put_le(f, map_len_at, bad, 4);
    Reader r;
    ASSERT_TRUE(r.open_memory(f).is_ok());
    EXPECT_TRUE(r.recovery().summary_present);
    EXPECT_NE(r.recovery().detail.find("malformed Metadata record"), std::string::npos) << r.recovery().detail;
    ASSERT_EQ(r.metadata().size(), 1u);
    EXPECT_EQ(r.metadata()[0].name, "calibration");
    expect_same(read_all(r), time_ordered(w.messages));
  }
  // Name length beyond the record.
  {
    Bytes f = original;
    put_le(f, name_len_at, 0x7FFFFFFF, 4);
    Reader r;
    ASSERT_TRUE(r.open_memory(f).is_ok());
    ASSERT_EQ(r.metadata().size(), 1u);
    EXPECT_EQ(r.metadata()[0].name, "calibration");
  }
  // A record length overrunning everything stops the scan there; the intact
  // summary's MetadataIndex still finds the second record, and rejects the
  // first (its length no longer matches).
  {
    Bytes f = original;
    put_le(f, meta[0].start + 1, uint64_t{1} << 62, 8);
    Reader r;
    ASSERT_TRUE(r.open_memory(f).is_ok());
    EXPECT_TRUE(r.recovery().summary_present);
    EXPECT_NE(r.recovery().detail.find("MetadataIndex 'run'"), std::string::npos) << r.recovery().detail;
    ASSERT_EQ(r.metadata().size(), 1u);
    EXPECT_EQ(r.metadata()[0].name, "calibration");
    EXPECT_EQ(r.metadata()[0].entries, kCalibEntries);
  }
  // Same damage in a truncated file (no summary): only what precedes it.
  {
    Bytes f = original;
    put_le(f, meta[1].start + 1, uint64_t{1} << 40, 8);
    f.resize(f.size() - 30);
    Reader r;
    ASSERT_TRUE(r.open_memory(f).is_ok());
    EXPECT_TRUE(r.recovery().truncated);
    ASSERT_EQ(r.metadata().size(), 1u);
    EXPECT_EQ(r.metadata()[0].name, "run");
  }
  // Random mutations around the metadata records never crash.
  std::mt19937 rng(99);
  for (int iter = 0; iter < 400; ++iter) {
    Bytes f = original;
    const std::size_t lo = meta[0].start, hi = meta[1].end;
    for (int i = 0; i < 1 + static_cast<int>(rng() % 4); ++i)
      f[lo + rng() % (hi - lo)] = std::byte(static_cast<uint8_t>(rng()));
    if (iter % 4 == 0) f.resize(lo + rng() % (f.size() - lo));
    Reader r;
    if (!r.open_memory(f).is_ok()) continue;
    std::size_t entries = 0;
    for (const MetadataRecord& md : r.metadata()) entries += md.entries.size();
    (void)entries;
    MessageView m;
    uint64_t n = 0;
    while (r.next(m)) ++n;
    EXPECT_EQ(n, r.readable_message_count());
  }
  std::remove(path.c_str());
}

TEST(Python, ReferenceReaderReadsMetadata) {
  if (!python_has("mcap")) GTEST_SKIP() << "python3 module 'mcap' not installed (pip install mcap)";
  const std::string script = temp_path("check_meta") + ".py";
  {
    std::ofstream s(script);
    s << "import sys\n"
         "from mcap.reader import make_reader\n"
         "from mcap.stream_reader import StreamReader\n"
         "from mcap.records import Metadata, Message\n"
         "def show(tag, m):\n"
         "    print(tag, m.name.encode().hex(), len(m.metadata))\n"
         "    for k, v in m.metadata.items():\n"
         "        print('kv', k.encode().hex() or '-', v.encode().hex() or '-')\n"
         "with open(sys.argv[1], 'rb') as f:\n"
         "    reader = make_reader(f, validate_crcs=True)\n"
         "    n = sum(1 for _ in reader.iter_messages())\n"
         "    summary = reader.get_summary()\n"
         "    print('stats', summary.statistics.message_count, summary.statistics.metadata_count,\n"
         "          len(summary.metadata_indexes), n)\n"
         "    for m in reader.iter_metadata():\n"
         "        show('meta', m)\n"
         "stream = StreamReader(sys.argv[1], validate_crcs=True)\n"
         "for r in stream.records:\n"
         "    if isinstance(r, Metadata):\n"
         "        show('stream', r)\n";
  }
  auto hex = [](const std::string& v) {
    static const char* d = "0123456789abcdef";
    std::string out;
    for (unsigned char ch : v) {
      out += d[ch >> 4];
      out += d[ch & 15];
    }
    return out.empty() ? std::string("-") : out;
  };
  auto expected_lines = [&](const std::string& tag) {
    std::string out;
    for (const auto& [name, entries] : {std::pair{std::string("run"), kRunEntries},
                                        std::pair{std::string("calibration"), kCalibEntries}}) {
      out += tag + " " + (name.empty() ? std::string() : hex(name)) + " " + std::to_string(entries.size()) + "\n";
      for (const auto& [k, v] : entries) out += "kv " + hex(k) + " " + hex(v) + "\n";
    }
    return out;
  };
  int checked = 0;
  for (const auto& [c, chunks, module] : {std::tuple{Compression::kNone, true, "mcap"},
                                          std::tuple{Compression::kZstd, true, "zstandard"},
                                          std::tuple{Compression::kNone, false, "mcap"}}) {
    if (!python_has(module)) continue;
    WriterOptions opts;
    opts.compression = c;
    opts.use_chunks = chunks;
    opts.chunk_size_bytes = 2000;
    const std::string path = temp_path("py_meta");
    (void)write_with_metadata(path, opts);
    const std::string out = run("python3 " + script + " " + path + " 2>&1");
    EXPECT_NE(out.find("stats 200 2 2 200\n"), std::string::npos) << out;
    EXPECT_NE(out.find(expected_lines("meta")), std::string::npos) << out;
    EXPECT_NE(out.find(expected_lines("stream")), std::string::npos) << out;
    EXPECT_EQ(out.find("EXIT"), std::string::npos) << out;
    ++checked;
    std::remove(path.c_str());
  }
  std::remove(script.c_str());
  EXPECT_GT(checked, 0);
}

}  // namespace
}  // namespace rivermap::mcap

int main(int argc, char** argv) {
  ::testing::InitGoogleTest(&argc, argv);
  return RUN_ALL_TESTS();
}
