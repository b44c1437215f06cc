// RateGate: hand-worked sequences of a 5 Hz stream taken at 2 Hz.
#include "platform/runtime/rate_gate.hpp"

#include <gtest/gtest.h>

#include <vector>

namespace rivermap::runtime {
namespace {

constexpr TimeNs kFrame_ns = 200'000'000;   // 5 Hz
constexpr TimeNs kPeriod_ns = 500'000'000;  // 2 Hz

std::vector<int> taken(RateGate& g, const std::vector<TimeNs>& stamps) {
  std::vector<int> out;
  for (std::size_t i = 0; i < stamps.size(); ++i) {
    if (g.take(stamps[i])) out.push_back(static_cast<int>(i));
  }
  return out;
}

TEST(RateGate, KeepsThePhaseSoFramesAlternateTwoAndThreeApart) {
  RateGate g;
  g.set_period(kPeriod_ns);
  std::vector<TimeNs> t;
  for (int i = 0; i < 11; ++i) t.push_back(1'000'000'000 + i * kFrame_ns);
  // Due at 0, 0.5, 1.0, 1.5, 2.0 s after the first: frames 0, 3 (0.6), 5 (1.0), 8 (1.6), 10 (2.0).
  EXPECT_EQ(taken(g, t), (std::vector<int>{0, 3, 5, 8, 10}));
}

TEST(RateGate, AGapLongerThanAPeriodRestartsAtTheNextSample) {
  RateGate g;
  g.set_period(kPeriod_ns);
  // 0 taken, due 0.5; 0.2 skipped; then nothing until 2.3 s: taken, due 2.8
  // (not 2.5); 2.5 skipped; 2.8 taken.
  EXPECT_EQ(taken(g, {0, 200'000'000, 2'300'000'000, 2'500'000'000, 2'800'000'000}), (std::vector<int>{0, 2, 4}));
}

TEST(RateGate, AZeroPeriodTakesEverySample) {
  RateGate g;
  EXPECT_EQ(taken(g, {5, 5, 6, 100}), (std::vector<int>{0, 1, 2, 3}));
}

}  // namespace
}  // namespace rivermap::runtime
