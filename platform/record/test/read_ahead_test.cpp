// ReadAheadInput: every kept item arrives once, in order, byte for byte,
// through a ring small enough to wrap and fill many times; a held item's
// bytes stay intact while the producer runs; an item larger than the ring,
// and a source's own error, end the input with their status; an early
// finish() returns while the producer waits for room.
#include "platform/record/read_ahead.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <cstdint>
#include <thread>
#include <vector>

namespace rivermap::record {
namespace {

using runtime::InputSource;

// Item i: topic from a fixed cycle, log time i, size from a fixed cycle of
// primes (1..113 bytes), byte k = (i * 31 + k) mod 251.
constexpr std::size_t kSizes[] = {17, 1, 113, 64, 3, 97, 41, 8, 29, 71};
constexpr msgs::TopicId kTopics[] = {msgs::TopicId::laser_scan, msgs::TopicId::imu, msgs::TopicId::gt_pose,
                                     msgs::TopicId::laser_scan, msgs::TopicId::stereo_image};

std::byte expected_byte(std::uint64_t i, std::size_t k) { return static_cast<std::byte>((i * 31 + k) % 251); }

class FakeSource final : public InputSource {
 public:
  FakeSource(std::uint64_t items, std::size_t oversized_at = SIZE_MAX, Status end = Status::ok())
      : items_(items), oversized_at_(oversized_at), end_(std::move(end)) {}
  bool next(Item& out) override {
    if (i_ == items_) return false;
    const std::size_t size = i_ == oversized_at_ ? kOversized : kSizes[i_ % std::size(kSizes)];
    buf_.resize(size);
    for (std::size_t k = 0; k < size; ++k) buf_[k] = expected_byte(i_, k);
    out.topic = kTopics[i_ % std::size(kTopics)];
    out.log_time_ns = static_cast<TimeNs>(i_);
    out.cdr = buf_;
    ++i_;
    return true;
  }
  Status status() const override { return end_; }
  static constexpr std::size_t kOversized = 300;

 private:
  std::uint64_t items_, i_ = 0;
  std::size_t oversized_at_;
  Status end_;
  std::vector<std::byte> buf_;
};

std::array<bool, msgs::kTopicCount> keep_all_but_images() {
  std::array<bool, msgs::kTopicCount> keep{};
  keep.fill(true);
  keep[static_cast<std::size_t>(msgs::TopicId::stereo_image)] = false;
  return keep;
}

bool item_is(const InputSource::Item& item, std::uint64_t i) {
  if (item.topic != kTopics[i % std::size(kTopics)] || item.log_time_ns != static_cast<TimeNs>(i)) return false;
  if (item.cdr.size() != kSizes[i % std::size(kSizes)]) return false;
  for (std::size_t k = 0; k < item.cdr.size(); ++k) {
    if (item.cdr[k] != expected_byte(i, k)) return false;
  }
  return true;
}

// The index of the next kept item at or after i.
std::uint64_t next_kept(std::uint64_t i) {
  while (kTopics[i % std::size(kTopics)] == msgs::TopicId::stereo_image) ++i;
  return i;
}

TEST(ReadAhead, EveryKeptItemArrivesInOrderThroughAWrappingRing) {
  constexpr std::uint64_t kItems = 20000;
  FakeSource source(kItems);
  // 256 bytes hold 2 to 10 items; 5 entries bound them too.
  ReadAheadInput ahead(source, keep_all_but_images(), 256, 5);
  InputSource::Item item{};
  std::uint64_t i = 0, delivered = 0;
  while (ahead.next(item)) {
    i = next_kept(i);
    ASSERT_TRUE(item_is(item, i)) << "item " << i;
    ++i;
    ++delivered;
  }
  EXPECT_TRUE(ahead.status().is_ok()) << ahead.status().message();
  EXPECT_EQ(delivered, kItems - kItems / std::size(kTopics));
  EXPECT_EQ(ahead.skipped(), kItems / std::size(kTopics));
  EXPECT_GE(ahead.high_water_items(), 1u);
  EXPECT_LE(ahead.high_water_items(), 5u);  // never more than the entry table
  EXPECT_FALSE(ahead.next(item));            // and stays at the end
}

TEST(ReadAhead, AHeldItemIsNotOverwrittenWhileTheProducerRuns) {
  FakeSource source(400);
  ReadAheadInput ahead(source, keep_all_but_images(), 256, 64);
  InputSource::Item item{};
  std::uint64_t i = 0;
  for (int n = 0; n < 40 && ahead.next(item); ++n) {
    i = next_kept(i);
    ASSERT_TRUE(item_is(item, i));
    // The producer fills every byte it may meanwhile.
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
    ASSERT_TRUE(item_is(item, i)) << "item " << i << " changed while held";
    ++i;
  }
}

TEST(ReadAhead, AnItemLargerThanTheRingEndsTheInputWithCapacity) {
  FakeSource source(100, 12);  // item 12 is 300 bytes
  ReadAheadInput ahead(source, keep_all_but_images(), FakeSource::kOversized - 1, 8);
  InputSource::Item item{};
  std::uint64_t i = 0;
  while (ahead.next(item)) {
    i = next_kept(i);
    ASSERT_TRUE(item_is(item, i));
    ++i;
  }
  EXPECT_EQ(i, 12u);  // items 0..11 (10 kept, 2 images skipped)
  EXPECT_EQ(ahead.status().code(), ErrorCode::kCapacity);
  EXPECT_NE(ahead.status().message().find("300 bytes"), std::string::npos) << ahead.status().message();
}

TEST(ReadAhead, TheSourcesErrorIsTheStatusAtTheEnd) {
  FakeSource source(30, SIZE_MAX, Status(ErrorCode::kCorrupt, "chunk 3: bad CRC"));
  ReadAheadInput ahead(source, keep_all_but_images(), 1024, 16);
  InputSource::Item item{};
  std::uint64_t delivered = 0;
  while (ahead.next(item)) ++delivered;
  EXPECT_EQ(delivered, 24u);
  EXPECT_EQ(ahead.status().code(), ErrorCode::kCorrupt);
  EXPECT_EQ(ahead.status().message(), "chunk 3: bad CRC");
}

TEST(ReadAhead, FinishEndsAProducerThatWaitsForRoom) {
  FakeSource source(1000000);
  ReadAheadInput ahead(source, keep_all_but_images(), 256, 4);
  InputSource::Item item{};
  ASSERT_TRUE(ahead.next(item));
  EXPECT_TRUE(item_is(item, 0));
  // Give the producer time to fill the ring and wait.
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  ahead.finish();
  EXPECT_LT(ahead.skipped(), 1000000u / std::size(kTopics));  // it stopped early
  EXPECT_TRUE(ahead.status().is_ok());
}

}  // namespace
}  // namespace rivermap::record
