// A fixed-size log-linear histogram of durations [ns], for the timing report
// (latency from capture to publish, step cycle time). No allocation: 128
// linear sub-buckets per power of two, so a quantile is reported as the upper
// edge of its bucket, at most 1/128 = 0.78 % above the true value (never
// below it), clamped to the exact maximum. (16 sub-buckets put 4.98-5.24 ms
// in one bucket, too coarse to tell a 5 ms p99 goal; now 4.981-5.014 ms.)
// Values below 128 ns are exact; values from 2^kMaxExponent ns (~550 s) on
// share the last bucket. 4352 counters: 17 KB.
#pragma once

#include <array>
#include <bit>
#include <cstddef>
#include <cstdint>

namespace rivermap::runtime {

class LatencyHistogram {
 public:
  static constexpr unsigned kSubBits = 7;                  // 128 sub-buckets per octave
  static constexpr std::uint64_t kSub = 1u << kSubBits;
  static constexpr unsigned kMaxExponent = 39;              // 2^39 ns = 549.8 s
  static constexpr std::size_t kBuckets = (kMaxExponent - kSubBits + 2) * kSub;

  void add(std::uint64_t ns) {
    ++counts_[index(ns)];
    ++count_;
    if (ns > max_ns_) max_ns_ = ns;
    sum_ns_ += ns;
  }
  void merge(const LatencyHistogram& o) {
    for (std::size_t i = 0; i < kBuckets; ++i) counts_[i] += o.counts_[i];
    count_ += o.count_;
    sum_ns_ += o.sum_ns_;
    if (o.max_ns_ > max_ns_) max_ns_ = o.max_ns_;
  }

  std::uint64_t count() const { return count_; }
  std::uint64_t max_ns() const { return max_ns_; }
  double mean_ns() const { return count_ == 0 ? 0.0 : static_cast<double>(sum_ns_) / static_cast<double>(count_); }

  // The smallest bucket edge at or above the q-quantile (q in [0, 1]): the
  // value that at least ceil(q * count) samples do not exceed. 0 when empty.
  std::uint64_t quantile_ns(double q) const {
    if (count_ == 0) return 0;
    if (q < 0.0) q = 0.0;
    if (q > 1.0) q = 1.0;
    std::uint64_t rank = static_cast<std::uint64_t>(q * static_cast<double>(count_) + 0.999999);
    if (rank == 0) rank = 1;
    std::uint64_t seen = 0;
    for (std::size_t i = 0; i < kBuckets; ++i) {
      seen += counts_[i];
      if (seen >= rank) {
        const std::uint64_t edge = upper_edge(i);
        return edge < max_ns_ ? edge : max_ns_;
      }
    }
    return max_ns_;
  }

  // Bucket of a value, and the largest value that falls in a bucket.
  static std::size_t index(std::uint64_t ns) {
    if (ns < kSub) return static_cast<std::size_t>(ns);
    const unsigned e = static_cast<unsigned>(std::bit_width(ns)) - 1;  // ns in [2^e, 2^(e+1))
    if (e > kMaxExponent) return kBuckets - 1;
    const std::uint64_t sub = (ns >> (e - kSubBits)) & (kSub - 1);
    return static_cast<std::size_t>((e - kSubBits + 1) * kSub + sub);
  }
  static std::uint64_t upper_edge(std::size_t i) {
    if (i < kSub) return i;
    const unsigned e = static_cast<unsigned>(i / kSub) + kSubBits - 1;
    const std::uint64_t sub = i % kSub;
    return ((kSub + sub + 1) << (e - kSubBits)) - 1;
  }

 private:
  std::array<std::uint32_t, kBuckets> counts_{};
  std::uint64_t count_ = 0;
  std::uint64_t max_ns_ = 0;
  std::uint64_t sum_ns_ = 0;
};

}  // namespace rivermap::runtime
