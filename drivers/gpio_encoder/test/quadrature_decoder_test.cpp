// QuadratureDecoder against hand-computed sequences: a revolution forward
// and backward, index re-zero and drift, a missed edge, bounce, the
// interpolated angle at constant speed, and stall detection.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <numbers>

#include "drivers/gpio_encoder/quadrature_decoder.hpp"

namespace rivermap::drivers::gpio_encoder {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr TimeNs kUs = 1000;
constexpr TimeNs kMs = 1000 * kUs;
constexpr Channel A = Channel::kA;
constexpr Channel B = Channel::kB;

struct Edge8 {
  Channel ch;
  bool level;
};

// One x4 cycle forward from (A, B) = 00: 10, 11, 01, 00; twice = one turn at 8 counts/rev.
constexpr std::array<Edge8, 8> kForward{{{A, 1}, {B, 1}, {A, 0}, {B, 0}, {A, 1}, {B, 1}, {A, 0}, {B, 0}}};
// Backward from 00: 01, 11, 10, 00.
constexpr std::array<Edge8, 8> kBackward{{{B, 1}, {A, 1}, {B, 0}, {A, 0}, {B, 1}, {A, 1}, {B, 0}, {A, 0}}};

DecoderConfig config8() {
  DecoderConfig c;
  c.counts_per_rev = 8;
  c.debounce_ns = 5 * static_cast<std::int64_t>(kUs);
  c.stall_timeout_ns = 50 * static_cast<std::int64_t>(kMs);
  c.index_tolerance_counts = 1;
  return c;
}

// Drives the lines one step at a time in either direction.
class Turner {
 public:
  EdgeOutcome step(QuadratureDecoder& d, int dir, TimeNs t) {
    const int phase = !a_ && !b_ ? 0 : (a_ && !b_ ? 1 : (a_ && b_ ? 2 : 3));
    const bool toggle_a = dir > 0 ? phase % 2 == 0 : phase % 2 == 1;
    if (toggle_a) {
      a_ = !a_;
      return d.on_edge(A, a_, t);
    }
    b_ = !b_;
    return d.on_edge(B, b_, t);
  }

 private:
  bool a_ = false, b_ = false;
};

TEST(QuadratureDecoder, FullRevolutionForwardThenBackwardGivesExactCountsAndAngles) {
  QuadratureDecoder d(config8());
  d.reset(false, false, false, 0);
  EXPECT_FALSE(d.indexed());
  EXPECT_TRUE(std::isnan(d.angle_rad()));
  EXPECT_TRUE(std::isnan(d.angle_at(10 * kUs)));

  // Index (rising, no step yet = forward) inside state 0.
  EXPECT_EQ(d.on_index(true, 50 * kUs), IndexOutcome::kZeroed);
  EXPECT_EQ(d.on_index(false, 60 * kUs), IndexOutcome::kIgnored);
  EXPECT_TRUE(d.indexed());
  EXPECT_EQ(d.revolutions(), 1u);
  EXPECT_EQ(d.count(), 0);
  EXPECT_EQ(d.angle_rad(), 0.0);

  const std::array<double, 8> fwd_angle{kPi / 4, kPi / 2, 3 * kPi / 4, kPi, 5 * kPi / 4, 3 * kPi / 2, 7 * kPi / 4, 0};
  for (std::size_t i = 0; i < kForward.size(); ++i) {
    EXPECT_EQ(d.on_edge(kForward[i].ch, kForward[i].level, (100 + 100 * i) * kUs), EdgeOutcome::kStep);
    EXPECT_EQ(d.count(), static_cast<int>(i) + 1);
    EXPECT_DOUBLE_EQ(d.angle_rad(), fwd_angle[i]) << "step " << i + 1;
  }
  EXPECT_EQ(d.direction(), 1);
  // 1 count / 100 us = 10000 counts/s, 8 counts/rev: 2500 pi rad/s.
  EXPECT_NEAR(d.angular_velocity_rad_s(), 2500 * kPi, 1e-6);

  // The index again, a full turn later: exactly cpr counts, no error.
  EXPECT_EQ(d.on_index(true, 850 * kUs), IndexOutcome::kZeroed);
  EXPECT_EQ(d.counters().last_index_error, 0);
  EXPECT_EQ(d.revolutions(), 2u);
  EXPECT_EQ(d.count(), 0);
  EXPECT_EQ(d.on_index(false, 860 * kUs), IndexOutcome::kIgnored);

  const std::array<double, 8> back_angle{7 * kPi / 4, 3 * kPi / 2, 5 * kPi / 4, kPi, 3 * kPi / 4, kPi / 2, kPi / 4, 0};
  for (std::size_t i = 0; i < kBackward.size(); ++i) {
    EXPECT_EQ(d.on_edge(kBackward[i].ch, kBackward[i].level, (900 + 100 * i) * kUs), EdgeOutcome::kStep);
    EXPECT_EQ(d.count(), -static_cast<int>(i) - 1);
    EXPECT_DOUBLE_EQ(d.angle_rad(), back_angle[i]) << "step " << i + 1;
  }
  EXPECT_EQ(d.direction(), -1);
  EXPECT_NEAR(d.angular_velocity_rad_s(), -2500 * kPi, 1e-6);

  // Turning backward the index edge is the falling one: -cpr counts, no error.
  EXPECT_EQ(d.on_index(true, 1650 * kUs), IndexOutcome::kIgnored);
  EXPECT_EQ(d.on_index(false, 1660 * kUs), IndexOutcome::kZeroed);
  EXPECT_EQ(d.counters().last_index_error, 0);
  EXPECT_EQ(d.revolutions(), 3u);
  EXPECT_EQ(d.count(), 0);
  EXPECT_EQ(d.position(), 0);
  EXPECT_EQ(d.counters().steps, 16u);
  EXPECT_EQ(d.counters().index_pulses, 3u);
  EXPECT_EQ(d.counters().index_errors, 0u);
  EXPECT_EQ(d.counters().illegal_transitions, 0u);
  EXPECT_EQ(d.counters().bounces_filtered, 0u);
}

TEST(QuadratureDecoder, InvertDirectionCountsTheForwardSequenceBackward) {
  DecoderConfig c = config8();
  c.invert_direction = true;
  QuadratureDecoder d(c);
  d.reset(false, false, false, 0);
  for (std::size_t i = 0; i < 3; ++i) d.on_edge(kForward[i].ch, kForward[i].level, (100 + 100 * i) * kUs);
  EXPECT_EQ(d.count(), -3);
  EXPECT_EQ(d.direction(), -1);
}

TEST(QuadratureDecoder, IndexReZeroesAndCountsDrift) {
  QuadratureDecoder d(config8());
  d.reset(false, false, false, 0);
  Turner m;
  TimeNs t = 0;
  for (int i = 0; i < 3; ++i) m.step(d, +1, t += 100 * kUs);
  EXPECT_EQ(d.count(), 3);  // since start: not indexed yet
  EXPECT_FALSE(d.indexed());
  EXPECT_TRUE(std::isnan(d.angle_rad()));

  EXPECT_EQ(d.on_index(true, t += 10 * kUs), IndexOutcome::kZeroed);  // first index: zero, no error
  d.on_index(false, t += 10 * kUs);
  EXPECT_TRUE(d.indexed());
  EXPECT_EQ(d.count(), 0);
  EXPECT_EQ(d.position(), 3);
  EXPECT_EQ(d.counters().index_errors, 0u);

  for (int i = 0; i < 9; ++i) m.step(d, +1, t += 100 * kUs);  // one count too many: within tolerance
  d.on_index(true, t += 10 * kUs);
  d.on_index(false, t += 10 * kUs);
  EXPECT_EQ(d.counters().last_index_error, 1);
  EXPECT_EQ(d.counters().index_errors, 0u);
  EXPECT_EQ(d.count(), 0);

  for (int i = 0; i < 10; ++i) m.step(d, +1, t += 100 * kUs);  // two too many: an index error
  d.on_index(true, t += 10 * kUs);
  d.on_index(false, t += 10 * kUs);
  EXPECT_EQ(d.counters().last_index_error, 2);
  EXPECT_EQ(d.counters().index_errors, 1u);

  for (int i = 0; i < 6; ++i) m.step(d, +1, t += 100 * kUs);  // two short
  d.on_index(true, t += 10 * kUs);
  d.on_index(false, t += 10 * kUs);
  EXPECT_EQ(d.counters().last_index_error, 2);
  EXPECT_EQ(d.counters().index_errors, 2u);
  EXPECT_EQ(d.revolutions(), 4u);

  // A reversal back through the index: 0 counts is a multiple of cpr too.
  m.step(d, +1, t += 100 * kUs);
  m.step(d, -1, t += 100 * kUs);
  EXPECT_EQ(d.on_index(true, t += 10 * kUs), IndexOutcome::kIgnored);  // backward: rising is not the edge
  EXPECT_EQ(d.on_index(false, t += 10 * kUs), IndexOutcome::kZeroed);
  EXPECT_EQ(d.counters().last_index_error, 0);
  EXPECT_EQ(d.counters().index_errors, 2u);
  EXPECT_EQ(d.revolutions(), 5u);
}

TEST(QuadratureDecoder, MissedEdgeWhileTurningIsCountedAndRepaired) {
  QuadratureDecoder d(config8());
  d.reset(false, false, false, 0);
  d.on_index(true, 50 * kUs);
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_EQ(d.on_edge(kForward[i].ch, kForward[i].level, (100 + 100 * i) * kUs), EdgeOutcome::kStep);
  }
  EXPECT_EQ(d.count(), 5);
  // Step 6 (B rising at 600 us) is lost. A falling at 700 us reads as a step back...
  EXPECT_EQ(d.on_edge(A, false, 700 * kUs), EdgeOutcome::kStep);
  EXPECT_EQ(d.count(), 4);
  // ... until B falls at 800 us while the decoder has B low already.
  EXPECT_EQ(d.on_edge(B, false, 800 * kUs), EdgeOutcome::kMissedEdge);
  EXPECT_EQ(d.counters().illegal_transitions, 1u);
  EXPECT_EQ(d.counters().corrected_cycles, 1u);
  EXPECT_EQ(d.count(), 8);
  EXPECT_EQ(d.direction(), 1);
  EXPECT_EQ(d.on_edge(A, true, 900 * kUs), EdgeOutcome::kStep);
  EXPECT_EQ(d.count(), 9);
  // The history spans the gap: at 650 us the motor was at 6.5 counts.
  EXPECT_NEAR(d.angle_at(650 * kUs), 2 * kPi * 6.5 / 8, 1e-12);
  EXPECT_NEAR(d.angular_velocity_rad_s(), 2500 * kPi, 1e-6);
  // And the next index finds a full turn.
  for (std::size_t i = 1; i < 8; ++i) d.on_edge(kForward[i].ch, kForward[i].level, (900 + 100 * i) * kUs);
  EXPECT_EQ(d.count(), 16);
  d.on_index(false, 1605 * kUs);
  EXPECT_EQ(d.on_index(true, 1610 * kUs), IndexOutcome::kZeroed);
  EXPECT_EQ(d.counters().last_index_error, 0);
}

TEST(QuadratureDecoder, MissedEdgeWithoutTheTurningSignatureIsCountedNotRepaired) {
  QuadratureDecoder d(config8());
  d.reset(false, false, false, 0);
  EXPECT_EQ(d.on_edge(A, true, 100 * kUs), EdgeOutcome::kStep);
  // A rises again 100 us later: A fell in between unseen (a reversal and back).
  EXPECT_EQ(d.on_edge(A, true, 200 * kUs), EdgeOutcome::kMissedEdge);
  EXPECT_EQ(d.count(), 1);  // as the levels say
  EXPECT_EQ(d.counters().illegal_transitions, 1u);
  EXPECT_EQ(d.counters().corrected_cycles, 0u);
  EXPECT_TRUE(std::isnan(d.angular_velocity_rad_s()));  // the edge history restarted
}

TEST(QuadratureDecoder, ContactBounceIsFiltered) {
  QuadratureDecoder d(config8());
  d.reset(false, false, false, 0);
  d.on_index(true, 50 * kUs);
  EXPECT_EQ(d.on_edge(A, true, 100 * kUs), EdgeOutcome::kStep);
  EXPECT_EQ(d.on_edge(B, true, 200 * kUs), EdgeOutcome::kStep);
  // B bounces back 2 us later (within the 5 us debounce): the pair cancels.
  EXPECT_EQ(d.on_edge(B, false, 200 * kUs + 2000), EdgeOutcome::kBounce);
  EXPECT_EQ(d.count(), 1);
  EXPECT_EQ(d.direction(), 1);  // not a reversal
  // B settles high 1 us later: the step, at its settled time.
  EXPECT_EQ(d.on_edge(B, true, 200 * kUs + 3000), EdgeOutcome::kStep);
  EXPECT_EQ(d.count(), 2);
  // A late level read after a bounce on A: a repeated level within debounce.
  EXPECT_EQ(d.on_edge(A, false, 300 * kUs), EdgeOutcome::kStep);
  EXPECT_EQ(d.on_edge(A, false, 300 * kUs + 1000), EdgeOutcome::kBounce);
  EXPECT_EQ(d.on_edge(B, false, 400 * kUs), EdgeOutcome::kStep);
  EXPECT_EQ(d.count(), 4);
  EXPECT_EQ(d.counters().bounces_filtered, 2u);
  EXPECT_EQ(d.counters().illegal_transitions, 0u);
  // The history has the accepted edges only: 3 counts over 300 us.
  EXPECT_NEAR(d.angular_velocity_rad_s(), 2500 * kPi, 1e-6);
  // A real reversal (slower than the debounce) is not bounce.
  EXPECT_EQ(d.on_edge(B, true, 500 * kUs), EdgeOutcome::kStep);
  EXPECT_EQ(d.count(), 3);
  EXPECT_EQ(d.direction(), -1);
  EXPECT_EQ(d.counters().bounces_filtered, 2u);
}

TEST(QuadratureDecoder, InterpolatedAngleMatchesConstantSpeed) {
  DecoderConfig c;
  c.counts_per_rev = 4096;
  QuadratureDecoder d(c);
  d.reset(false, false, false, 0);
  d.on_index(true, 10 * kUs);  // inside state 0
  // Constant speed: boundary k at k * 250 us (4000 counts/s).
  constexpr TimeNs kDt = 250 * kUs;
  constexpr int kSteps = 1000;
  Turner m;
  for (int k = 1; k <= kSteps; ++k) ASSERT_EQ(m.step(d, +1, static_cast<TimeNs>(k) * kDt), EdgeOutcome::kStep);
  auto analytic = [&](double t_ns) {
    const double counts = t_ns / static_cast<double>(kDt);
    return std::fmod(2 * kPi * counts / 4096.0, 2 * kPi);
  };
  const double omega = 2 * kPi * 4000.0 / 4096.0;
  EXPECT_NEAR(d.angular_velocity_rad_s(), omega, 1e-9);
  // Between edges inside the history.
  for (const TimeNs t : {990 * kDt + 97 * kUs, 999 * kDt + 1, 800 * kDt + 125 * kUs}) {
    EXPECT_NEAR(d.angle_at(t), analytic(static_cast<double>(t)), 1e-12) << t;
  }
  // On an edge: the boundary.
  EXPECT_NEAR(d.angle_at(995 * kDt), 2 * kPi * 995 / 4096, 1e-12);
  // After the last edge: extrapolated with the velocity...
  EXPECT_NEAR(d.angle_at(kSteps * kDt + 100 * kUs), analytic(static_cast<double>(kSteps * kDt + 100 * kUs)), 1e-9);
  // ... but never past the next edge, which has not come.
  EXPECT_NEAR(d.angle_at(kSteps * kDt + 400 * kUs), 2 * kPi * (kSteps + 1) / 4096, 1e-12);
  // Older than the kept history: extrapolated back from its oldest edge.
  const TimeNs old_t = (kSteps - 300) * kDt + 60 * kUs;
  EXPECT_NEAR(d.angle_at(old_t), analytic(static_cast<double>(old_t)), 1e-9);
  // Before the first index: unknown.
  EXPECT_TRUE(std::isnan(d.angle_at(5 * kUs)));
  // Past a full turn the angle wraps into [0, 2pi).
  for (int k = kSteps + 1; k <= 5000; ++k) m.step(d, +1, static_cast<TimeNs>(k) * kDt);
  const TimeNs t_wrap = 4500 * kDt + 50 * kUs;
  EXPECT_NEAR(d.angle_at(t_wrap), 2 * kPi * (4500.2 - 4096) / 4096, 1e-9);
  EXPECT_GE(d.angle_at(t_wrap), 0.0);
  EXPECT_LT(d.angle_at(t_wrap), 2 * kPi);
}

TEST(QuadratureDecoder, StalledMotorFlaggedAfterTimeoutAndClearedWhenEdgesResume) {
  QuadratureDecoder d(config8());  // 50 ms stall timeout
  d.reset(false, false, false, 0);
  Turner m;
  EXPECT_FALSE(d.update_stall(49 * kMs));
  EXPECT_FALSE(d.stalled());
  EXPECT_TRUE(d.update_stall(51 * kMs));
  EXPECT_TRUE(d.stalled());
  EXPECT_FALSE(d.update_stall(52 * kMs));  // counted once
  EXPECT_EQ(d.counters().stalls, 1u);
  EXPECT_EQ(d.angular_velocity_rad_s(), 0.0);

  // Dithering by a count is not motion.
  m.step(d, +1, 60 * kMs);
  m.step(d, -1, 61 * kMs);
  EXPECT_TRUE(d.stalled());
  // Turning again clears it.
  m.step(d, +1, 70 * kMs);
  m.step(d, +1, 70 * kMs + 500 * kUs);
  EXPECT_FALSE(d.stalled());
  EXPECT_FALSE(d.update_stall(100 * kMs));
  EXPECT_TRUE(d.update_stall(121 * kMs));
  EXPECT_EQ(d.counters().stalls, 2u);

  // Motor commanded off: no stall; on again: the timeout restarts.
  d.set_expect_rotation(false, 130 * kMs);
  EXPECT_FALSE(d.stalled());
  EXPECT_FALSE(d.update_stall(1000 * kMs));
  d.set_expect_rotation(true, 1000 * kMs);
  EXPECT_FALSE(d.update_stall(1040 * kMs));
  EXPECT_TRUE(d.update_stall(1051 * kMs));
  EXPECT_EQ(d.counters().stalls, 3u);
}

}  // namespace
}  // namespace rivermap::drivers::gpio_encoder
