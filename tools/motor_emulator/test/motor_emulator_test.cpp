// The motor emulator through the real encoder driver: the decoded sweep angle
// follows the emulated motor, sync pulses come at their rates, a stall is
// detected, and bad URIs name their key.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <thread>

#include "drivers/gpio_encoder/gpio_encoder_driver.hpp"
#include "platform/clock/clock.hpp"
#include "tools/motor_emulator/motor_line_source.hpp"

namespace rivermap::tools::motor_emulator {
namespace {

constexpr double kTwoPi = 6.283185307179586;

double wrap_diff(double a, double b) {
  double d = std::fmod(a - b, kTwoPi);
  if (d > kTwoPi / 2) d -= kTwoPi;
  if (d < -kTwoPi / 2) d += kTwoPi;
  return d;
}

struct Rig {
  explicit Rig(const MotorConfig& mc) : motor(mc) {
    gpio::DriverConfig dc;
    dc.chip = "sim";
    dc.line_a = mc.line_a;
    dc.line_b = mc.line_b;
    dc.line_index = mc.line_index;
    dc.line_laser_sync = mc.line_laser_sync;
    dc.line_camera_strobe = mc.line_camera_strobe;
    dc.decoder.counts_per_rev = static_cast<std::int32_t>(mc.counts_per_rev);
    driver = std::make_unique<gpio::GpioEncoderDriver>(dc, motor, clock, nullptr, nullptr);
  }
  // Polls for `seconds` of wall time (bounded).
  void run_for(double seconds) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
    while (std::chrono::steady_clock::now() < end) ASSERT_TRUE(driver->poll_once(10).is_ok());
  }
  MotorLineSource motor;
  SteadyClock clock{1'000'000'000};
  std::unique_ptr<gpio::GpioEncoderDriver> driver;
};

TEST(MotorEmulator, TheDriverDecodesTheEmulatedSweep) {
  MotorConfig mc;
  mc.counts_per_rev = 1024;
  mc.rev_hz = 2.0;
  mc.line_laser_sync = 3;
  mc.line_camera_strobe = 4;
  Rig rig(mc);
  ASSERT_TRUE(rig.driver->start().is_ok());
  rig.run_for(1.3);
  const gpio::DriverHealth h = rig.driver->health();
  EXPECT_GE(h.index_pulses, 2u);            // 2.6 revolutions
  EXPECT_EQ(h.illegal_transitions, 0u);
  EXPECT_EQ(h.index_errors, 0u);
  EXPECT_FALSE(h.stalled);
  EXPECT_NEAR(static_cast<double>(h.laser_pulses), 1.3 * 40, 3.0);
  EXPECT_NEAR(static_cast<double>(h.camera_pulses), 1.3 * 15, 2.0);
  EXPECT_EQ(h.glitches, 0u);
  // The decoded angle now against the motor's true angle: within a few counts.
  const TimeNs now = rig.clock.now_ns();
  const double got = rig.driver->angle_at(now);
  const double want = rig.motor.true_angle_rad(rig.clock.to_monotonic_ns(now));
  EXPECT_LT(std::fabs(wrap_diff(got, want)), 4 * kTwoPi / mc.counts_per_rev) << got << " vs " << want;
}

TEST(MotorEmulator, AStalledMotorIsAFault) {
  MotorConfig mc;
  mc.counts_per_rev = 512;
  mc.rev_hz = 2.0;
  mc.stall_after_s = 0.3;
  Rig rig(mc);
  ASSERT_TRUE(rig.driver->start().is_ok());
  rig.run_for(0.9);  // 0.3 s turning, then 0.6 s still (stall timeout 200 ms)
  const gpio::DriverHealth h = rig.driver->health();
  EXPECT_TRUE(h.stalled);
  EXPECT_GE(h.stalls, 1u);
  EXPECT_TRUE(h.fault);
}

TEST(MotorEmulator, UriKeysAreCheckedByName) {
  auto c = parse_motor_uri("gpiod+sim://?a=5&b=6&index=7&cpr=2048&rev_hz=1.5&laser_sync=8&stall_after_s=2");
  ASSERT_TRUE(c.is_ok()) << c.status().to_string();
  EXPECT_EQ(c->line_a, 5);
  EXPECT_EQ(c->line_index, 7);
  EXPECT_EQ(c->counts_per_rev, 2048u);
  EXPECT_DOUBLE_EQ(c->rev_hz, 1.5);
  EXPECT_EQ(c->line_laser_sync, 8);
  EXPECT_EQ(c->line_camera_strobe, -1);
  auto d = parse_motor_uri("gpiod+sim://");
  ASSERT_TRUE(d.is_ok());
  EXPECT_EQ(d->line_b, 1);  // defaults: a=0 b=1 index=2
  for (const char* bad : {"gpiod://x", "gpiod+sim://?speed=3", "gpiod+sim://?a=x", "gpiod+sim://?cpr=3",
                          "gpiod+sim://?rev_hz=0", "gpiod+sim://?a"}) {
    auto r = parse_motor_uri(bad);
    EXPECT_FALSE(r.is_ok()) << bad;
  }
  auto k = parse_motor_uri("gpiod+sim://?speed=3");
  EXPECT_NE(k.status().message().find("'speed'"), std::string::npos) << k.status().message();
}

}  // namespace
}  // namespace rivermap::tools::motor_emulator
