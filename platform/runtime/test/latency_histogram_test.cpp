#include "platform/runtime/latency_histogram.hpp"

#include <gtest/gtest.h>

#include <cstdint>

namespace rivermap::runtime {
namespace {

TEST(LatencyHistogram, BucketsTileTheValuesWithinOneSixteenth) {
  // Every value lies in exactly one bucket: above the previous bucket's edge,
  // at or below its own, and the bucket is at most 1/16 of its edge wide.
  for (std::uint64_t v = 0; v < (std::uint64_t{1} << 39); v = v < 4096 ? v + 1 : v + v / 7 + 1) {
    const std::size_t i = LatencyHistogram::index(v);
    ASSERT_LT(i, LatencyHistogram::kBuckets);
    EXPECT_GE(LatencyHistogram::upper_edge(i), v) << v;
    if (i > 0) {
      EXPECT_LT(LatencyHistogram::upper_edge(i - 1), v) << v;
      const double width = static_cast<double>(LatencyHistogram::upper_edge(i) - LatencyHistogram::upper_edge(i - 1));
      EXPECT_LE(width, static_cast<double>(LatencyHistogram::upper_edge(i)) / 16.0 + 1.0) << v;
    }
  }
  EXPECT_EQ(LatencyHistogram::index(std::uint64_t{1} << 50), LatencyHistogram::kBuckets - 1);
}

TEST(LatencyHistogram, QuantilesOfOneToAThousand) {
  LatencyHistogram h;
  EXPECT_EQ(h.quantile_ns(0.5), 0u);
  for (std::uint64_t v = 1; v <= 1000; ++v) h.add(v);
  EXPECT_EQ(h.count(), 1000u);
  EXPECT_EQ(h.max_ns(), 1000u);
  EXPECT_DOUBLE_EQ(h.mean_ns(), 500.5);
  // The true p50 is 500 and p99 990: reported at their bucket's upper edge,
  // never below, at most 1/16 above.
  EXPECT_GE(h.quantile_ns(0.5), 500u);
  EXPECT_LE(h.quantile_ns(0.5), 500u + 500u / 16u);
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
