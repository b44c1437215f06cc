#include "platform/runtime/latency_histogram.hpp"

#include <gtest/gtest.h>

#include <cstdint>

namespace rivermap::runtime {
namespace {

TEST(LatencyHistogram, BucketsTileTheValuesWithinOneSubBucket) {
  // Every value lies in exactly one bucket: above the previous bucket's edge,
  // at or below its own, and the bucket is at most 1/kSub of its edge wide.
  for (std::uint64_t v = 0; v < (std::uint64_t{1} << 39); v = v < 4096 ? v + 1 : v + v / 7 + 1) {
    const std::size_t i = LatencyHistogram::index(v);
    ASSERT_LT(i, LatencyHistogram::kBuckets);
    EXPECT_GE(LatencyHistogram::upper_edge(i), v) << v;
    if (i > 0) {
      EXPECT_LT(LatencyHistogram::upper_edge(i - 1), v) << v;
      const double width = static_cast<double>(LatencyHistogram::upper_edge(i) - LatencyHistogram::upper_edge(i - 1));
      EXPECT_LE(width, static_cast<double>(LatencyHistogram::upper_edge(i)) / static_cast<double>(LatencyHistogram::kSub) + 1.0) << v;
    }
  }
  EXPECT_EQ(LatencyHistogram::index(std::uint64_t{1} << 50), LatencyHistogram::kBuckets - 1);
}

TEST(LatencyHistogram, AFiveMillisecondGoalIsResolvedTo33Microseconds) {
  // 5 ms lies in the octave [2^22, 2^23) ns, whose buckets are 2^15 ns wide:
  // it falls in sub-bucket 24, (4,980,735, 5,013,503] ns.
  const std::size_t i = LatencyHistogram::index(5'000'000);
  EXPECT_EQ(LatencyHistogram::upper_edge(i), 4'194'304u + 25u * 32'768u - 1u);
  EXPECT_EQ(LatencyHistogram::upper_edge(i - 1), 4'194'304u + 24u * 32'768u - 1u);
  LatencyHistogram h;
  for (int k = 0; k < 99; ++k) h.add(4'900'000);
  h.add(9'000'000);
  EXPECT_LT(h.quantile_ns(0.99), 5'000'000u);  // the p99 of these is shown under 5 ms
  // And one just over the goal is reported just over it: 5.010 ms reads as
  // 5.0135 ms (with 16 sub-buckets it read 5.2429 ms: 4.86 % over the goal).
  // (One slow sample keeps the quantile off the clamp to the maximum.)
  LatencyHistogram over;
  for (int k = 0; k < 99; ++k) over.add(5'010'000);
  over.add(9'000'000);
  EXPECT_EQ(over.quantile_ns(0.5), 5'013'503u);
  EXPECT_GT(over.quantile_ns(0.99), 5'000'000u);
}

TEST(LatencyHistogram, QuantilesOfOneToAThousand) {
  LatencyHistogram h;
  EXPECT_EQ(h.quantile_ns(0.5), 0u);
  for (std::uint64_t v = 1; v <= 1000; ++v) h.add(v);
  EXPECT_EQ(h.count(), 1000u);
  EXPECT_EQ(h.max_ns(), 1000u);
  EXPECT_DOUBLE_EQ(h.mean_ns(), 500.5);
  // The true p50 is 500 and p99 990: reported at their bucket's upper edge,
  // never below, at most 1/kSub above.
  EXPECT_GE(h.quantile_ns(0.5), 500u);
  EXPECT_LE(h.quantile_ns(0.5), 500u + 500u / LatencyHistogram::kSub);
  EXPECT_GE(h.quantile_ns(0.99), 990u);
  EXPECT_LE(h.quantile_ns(0.99), 1000u);  // clamped to the maximum
  EXPECT_EQ(h.quantile_ns(1.0), 1000u);
  EXPECT_EQ(h.quantile_ns(0.0), 1u);
}

TEST(LatencyHistogram, SmallValuesAreExactAndMergeAdds) {
  LatencyHistogram a, b;
  a.add(3);
  a.add(3);
  b.add(7);
  b.add(2'000'000'000);  // 2 s
  a.merge(b);
  EXPECT_EQ(a.count(), 4u);
  EXPECT_EQ(a.quantile_ns(0.5), 3u);
  EXPECT_EQ(a.quantile_ns(0.75), 7u);
  EXPECT_EQ(a.max_ns(), 2'000'000'000u);
  EXPECT_EQ(a.quantile_ns(0.99), 2'000'000'000u);
}

}  // namespace
}  // namespace rivermap::runtime
