#include "platform/record/recording.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

namespace rivermap::record {
namespace {

std::string temp_path(const std::string& name) {
  const char* dir = std::getenv("TMPDIR");
  return std::string(dir != nullptr ? dir : "/tmp") + "/rivermap_record_test_" + std::to_string(::getpid()) + "_" + name;
}

// A default message of topic t with a unique publish timestamp, serialized;
// the LaserScan written after these covers sequence content.
std::vector<std::byte> sample_cdr(const msgs::TopicInfo& t, std::uint64_t stamp) {
  void* m = t.codec->create();
  t.codec->set_timestamp(m, stamp);
  std::vector<std::byte> buf(t.codec->max_serialized_size());
  Result<std::size_t> n = t.codec->serialize(m, buf);
  EXPECT_TRUE(n.is_ok()) << t.name;
  buf.resize(n.is_ok() ? *n : 0);
  t.codec->destroy(m);
  return buf;
}

class RoundTrip : public ::testing::TestWithParam<mcap::Compression> {};

TEST_P(RoundTrip, EveryTopicTypeComesBackByteForByte) {
  const std::string path = temp_path("all_" + std::string(mcap::compression_name(GetParam())) + ".mcap");
  TopicWriter w;
  ASSERT_TRUE(w.open(path, mcap::WriterOptions{.compression = GetParam(), .chunk_size_bytes = 4096}).is_ok());
  std::vector<std::vector<std::byte>> written;
  std::uint64_t t = 1000;
  for (int rep = 0; rep < 3; ++rep) {
    for (const msgs::TopicInfo& topic : msgs::all_topics()) {
      written.push_back(sample_cdr(topic, ++t));
      ASSERT_TRUE(w.write_cdr(topic, written.back(), t, t).is_ok()) << topic.name;
    }
  }
  // A LaserScan with real content, through the typed path.
  msg::LaserScan scan;
  scan.timestamp(++t);
  scan.timestamp_sample(t - 5);
  for (std::size_t i = 0; i < msg::LASER_SCAN_MAX_STEPS; ++i) scan.ranges_m().push_back(0.01f * static_cast<float>(i));
  scan.ranges_m()[7] = NAN;
  scan.sweep_angle_start_rad(1.25f);
  ASSERT_TRUE(w.write(msgs::topics::laser_scan, scan).is_ok());
  ASSERT_TRUE(w.close().is_ok());

  McapInput in;
  ASSERT_TRUE(in.open(path).is_ok());
  EXPECT_TRUE(in.skipped_channels().empty());
  EXPECT_FALSE(in.reader().recovery().truncated);
  runtime::InputSource::Item item{};
  std::size_t i = 0;
  while (in.next(item) && i < written.size()) {
    const msgs::TopicInfo& topic = msgs::topic_info(item.topic);
    ASSERT_EQ(item.cdr.size(), written[i].size()) << topic.name;
    EXPECT_TRUE(std::equal(item.cdr.begin(), item.cdr.end(), written[i].begin())) << topic.name;
    // Decodes as its type, and re-encodes to the same bytes.
    void* m = topic.codec->create();
    ASSERT_TRUE(topic.codec->deserialize(item.cdr, m).is_ok()) << topic.name;
    std::vector<std::byte> again(topic.codec->max_serialized_size());
    Result<std::size_t> n = topic.codec->serialize(m, again);
    ASSERT_TRUE(n.is_ok());
    again.resize(*n);
    EXPECT_EQ(again, written[i]) << topic.name;
    topic.codec->destroy(m);
    ++i;
  }
  EXPECT_EQ(i, written.size());
  ASSERT_EQ(item.topic, msgs::TopicId::laser_scan);
  msg::LaserScan back;
  ASSERT_TRUE(msgs::topic_info(msgs::TopicId::laser_scan).codec->deserialize(item.cdr, &back).is_ok());
  EXPECT_EQ(back.timestamp_sample(), t - 5);
  ASSERT_EQ(back.ranges_m().size(), msg::LASER_SCAN_MAX_STEPS);
  EXPECT_TRUE(std::isnan(back.ranges_m()[7]));
  EXPECT_FLOAT_EQ(back.ranges_m()[1080], 10.80f);
  EXPECT_FLOAT_EQ(back.sweep_angle_start_rad(), 1.25f);
  EXPECT_FALSE(in.next(item));
  // Every channel carries its omgidl schema with the type's definition in it.
  for (const mcap::ChannelInfo& ch : in.reader().channels()) {
    const msgs::TopicInfo* topic = msgs::find_topic(ch.topic);
    ASSERT_NE(topic, nullptr);
    for (const mcap::SchemaInfo& s : in.reader().schemas()) {
      if (s.id != ch.schema_id) continue;
      EXPECT_EQ(s.encoding, "omgidl");
      EXPECT_EQ(s.name, topic->schema_name);
      const std::string type = std::string(topic->schema_name.substr(topic->schema_name.rfind(':') + 1));
      EXPECT_NE(s.data.find("struct " + type + " {"), std::string::npos) << s.name;
      EXPECT_EQ(s.data.find("#include"), std::string::npos);
    }
  }
  std::remove(path.c_str());
}

INSTANTIATE_TEST_SUITE_P(Compression, RoundTrip,
                         ::testing::Values(mcap::Compression::kNone, mcap::Compression::kZstd, mcap::Compression::kLz4));

TEST(Recording, TruncatedFileReplaysItsCompleteChunksAndSaysWhatWasLost) {
  const std::string path = temp_path("trunc.mcap");
  TopicWriter w;
  ASSERT_TRUE(w.open(path, mcap::WriterOptions{.compression = mcap::Compression::kZstd, .chunk_size_bytes = 2048}).is_ok());
  msg::Imu imu;
  for (int i = 0; i < 400; ++i) {
    imu.timestamp(1000 + i);
    imu.sample_seq(i);
    ASSERT_TRUE(w.write(msgs::topics::imu, imu).is_ok());
  }
  ASSERT_TRUE(w.close().is_ok());
  std::ifstream f(path, std::ios::binary);
  std::vector<char> bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  f.close();
  const std::string cut = temp_path("trunc_cut.mcap");
  std::ofstream o(cut, std::ios::binary | std::ios::trunc);
  o.write(bytes.data(), static_cast<std::streamsize>(bytes.size() / 2));
  o.close();

  McapInput in;
  ASSERT_TRUE(in.open(cut).is_ok());
  EXPECT_TRUE(in.reader().recovery().truncated);
  EXPECT_FALSE(in.reader().recovery().detail.empty());
  runtime::InputSource::Item item{};
  std::uint32_t n = 0;
  msg::Imu back;
  while (in.next(item)) {
    ASSERT_TRUE(msgs::topic_info(item.topic).codec->deserialize(item.cdr, &back).is_ok());
    EXPECT_EQ(back.sample_seq(), n);  // a prefix, in order, nothing invented
    ++n;
  }
  EXPECT_GT(n, 0u);
  EXPECT_LT(n, 400u);
  EXPECT_EQ(n, in.reader().readable_message_count());
  std::remove(path.c_str());
  std::remove(cut.c_str());
}

TEST(Recording, UnknownTopicChannelIsSkippedAndNamed) {
  const std::string path = temp_path("unknown.mcap");
  mcap::Writer w;
  ASSERT_TRUE(w.open(path, mcap::WriterOptions{}).is_ok());
  Result<std::uint16_t> sid = w.add_schema("other::Thing", "omgidl", "struct Thing { long a; };");
  ASSERT_TRUE(sid.is_ok());
  Result<std::uint16_t> cid = w.add_channel(*sid, "rt/not/ours", "cdr");
  ASSERT_TRUE(cid.is_ok());
  const std::byte payload[8] = {};
  ASSERT_TRUE(w.write(*cid, 0, 5, 5, payload).is_ok());
  ASSERT_TRUE(w.close().is_ok());
  McapInput in;
  ASSERT_TRUE(in.open(path).is_ok());
  ASSERT_EQ(in.skipped_channels().size(), 1u);
  EXPECT_NE(in.skipped_channels()[0].find("rt/not/ours"), std::string::npos);
  runtime::InputSource::Item item{};
  EXPECT_FALSE(in.next(item));
  std::remove(path.c_str());
}

}  // namespace
}  // namespace rivermap::record
