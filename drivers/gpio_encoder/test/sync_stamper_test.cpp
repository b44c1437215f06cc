// SyncStamper: rising edges become SyncPulses with per-line sequence
// numbers; intervals far off the expected period are glitches.
#include <gtest/gtest.h>

#include "drivers/gpio_encoder/sync_stamper.hpp"

namespace rivermap::drivers::gpio_encoder {
namespace {

constexpr TimeNs kMs = 1'000'000;

TEST(SyncStamper, RisingEdgesBecomePulsesWithSequenceNumbers) {
  SyncStamper s(SyncConfig{});
  msg::SyncPulse p;
  const TimeNs t0 = 1000 * kMs;
  for (std::uint32_t i = 0; i < 5; ++i) {
    const TimeNs t = t0 + i * 25 * kMs;
    ASSERT_TRUE(s.on_edge(msg::SYNC_SOURCE_LASER, true, t, t + 7, p));
    EXPECT_EQ(p.timestamp_sample(), t);
    EXPECT_EQ(p.timestamp(), t + 7);
    EXPECT_EQ(p.source(), msg::SYNC_SOURCE_LASER);
    EXPECT_EQ(p.pulse_seq(), i);
    EXPECT_FALSE(s.on_edge(msg::SYNC_SOURCE_LASER, false, t + 1 * kMs, t + 1 * kMs, p));  // falling: ignored
  }
  // The camera line numbers its own pulses.
  ASSERT_TRUE(s.on_edge(msg::SYNC_SOURCE_CAMERA, true, t0 + 3 * kMs, t0 + 3 * kMs, p));
  EXPECT_EQ(p.source(), msg::SYNC_SOURCE_CAMERA);
  EXPECT_EQ(p.pulse_seq(), 0u);
  ASSERT_TRUE(s.on_edge(msg::SYNC_SOURCE_CAMERA, true, t0 + 3 * kMs + 66'666'667, 0, p));
  EXPECT_EQ(p.pulse_seq(), 1u);
  EXPECT_EQ(s.counters(msg::SYNC_SOURCE_LASER).pulses, 5u);
  EXPECT_EQ(s.counters(msg::SYNC_SOURCE_LASER).last_interval_ns, 25 * kMs);
  EXPECT_EQ(s.counters(msg::SYNC_SOURCE_CAMERA).pulses, 2u);
  EXPECT_EQ(s.glitches(), 0u);
  EXPECT_FALSE(s.on_edge(msg::SYNC_SOURCE_UNKNOWN, true, t0, t0, p));
}

TEST(SyncStamper, PulsesFarOffThePeriodAreGlitches) {
  SyncStamper s(SyncConfig{});  // 40 Hz and 15 Hz, 25 % tolerance
  msg::SyncPulse p;
  TimeNs t = 1000 * kMs;
  TimeNs c = 2000 * kMs;
  auto laser_after = [&](TimeNs dt) {
    t += dt;
    return s.on_edge(msg::SYNC_SOURCE_LASER, true, t, t, p);
  };
  auto camera_after = [&](TimeNs dt) {
    c += dt;
    return s.on_edge(msg::SYNC_SOURCE_CAMERA, true, c, c, p);
  };
  ASSERT_TRUE(s.on_edge(msg::SYNC_SOURCE_LASER, true, t, t, p));
  ASSERT_TRUE(laser_after(31 * kMs));  // 6 ms late: within 6.25 ms
  EXPECT_EQ(s.glitches(), 0u);
  ASSERT_TRUE(laser_after(3 * kMs));  // noise 3 ms after a pulse
  EXPECT_EQ(s.counters(msg::SYNC_SOURCE_LASER).glitches, 1u);
  EXPECT_EQ(p.pulse_seq(), 2u);  // still published and numbered
  ASSERT_TRUE(laser_after(22 * kMs));  // back on the grid
  EXPECT_EQ(s.counters(msg::SYNC_SOURCE_LASER).glitches, 1u);
  ASSERT_TRUE(laser_after(50 * kMs));  // one pulse lost
  EXPECT_EQ(s.counters(msg::SYNC_SOURCE_LASER).glitches, 2u);
  ASSERT_TRUE(s.on_edge(msg::SYNC_SOURCE_LASER, true, t, t, p));  // no time advance
  EXPECT_EQ(s.counters(msg::SYNC_SOURCE_LASER).glitches, 3u);

  // Camera at 15 Hz: 66.7 ms +- 16.7 ms.
  ASSERT_TRUE(s.on_edge(msg::SYNC_SOURCE_CAMERA, true, c, c, p));
  ASSERT_TRUE(camera_after(80 * kMs));
  EXPECT_EQ(s.counters(msg::SYNC_SOURCE_CAMERA).glitches, 0u);
  ASSERT_TRUE(camera_after(25 * kMs));  // a laser-rate pulse here: wrong
  EXPECT_EQ(s.counters(msg::SYNC_SOURCE_CAMERA).glitches, 1u);
  EXPECT_EQ(s.glitches(), 4u);

  // reset() restarts the numbering, keeps the counters.
  s.reset();
  ASSERT_TRUE(s.on_edge(msg::SYNC_SOURCE_LASER, true, 5000 * kMs, 0, p));
  EXPECT_EQ(p.pulse_seq(), 0u);
  EXPECT_EQ(s.glitches(), 4u);
}

TEST(SyncStamper, RateZeroIsUnchecked) {
  SyncConfig c;
  c.laser_rate_hz = 0;
  SyncStamper s(c);
  msg::SyncPulse p;
  for (TimeNs t : {1 * kMs, 2 * kMs, 500 * kMs, 501 * kMs}) ASSERT_TRUE(s.on_edge(msg::SYNC_SOURCE_LASER, true, t, t, p));
  EXPECT_EQ(s.glitches(), 0u);
  EXPECT_EQ(p.pulse_seq(), 3u);
}

TEST(PulseMatcher, AFrameTakesTheStrobeNearestItsStampWithinTheTolerance) {
  constexpr std::int64_t kOffset = 2'000'000;      // strobe -> mid-exposure: 2 ms
  constexpr std::int64_t kTolerance = 10'000'000;  // 10 ms
  PulseMatcher m(kOffset, kTolerance);
  // No pulse yet: the stamp stays, a miss.
  EXPECT_EQ(m.correct(5'000'000'000ULL), 5'000'000'000ULL);
  // Strobes at 15 Hz from 1 s.
  for (int k = 0; k < 30; ++k) m.on_pulse(1'000'000'000ULL + static_cast<TimeNs>(k) * 66'666'667ULL);
  // A frame stamped 7 ms after strobe 20's mid-exposure takes it exactly.
  const TimeNs strobe20 = 1'000'000'000ULL + 20ULL * 66'666'667ULL + kOffset;
  EXPECT_EQ(m.correct(strobe20 + 7'000'000), strobe20);
  EXPECT_EQ(m.correct(strobe20 - 9'000'000), strobe20);
  // 30 ms from every strobe (half-way between two): no match, the stamp stays.
  const TimeNs between = strobe20 + 33'000'000;
  EXPECT_EQ(m.correct(between), between);
  // Only the last kRing pulses are kept: strobe 0 is gone.
  const TimeNs strobe0 = 1'000'000'000ULL + kOffset;
  EXPECT_EQ(m.correct(strobe0), strobe0);  // kept its own stamp: counted as a miss
  EXPECT_EQ(m.matched(), 2u);
  EXPECT_EQ(m.missed(), 3u);
}

}  // namespace
}  // namespace rivermap::drivers::gpio_encoder
