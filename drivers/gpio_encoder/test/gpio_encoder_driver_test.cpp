// GpioEncoderDriver over FakeLineSource and a SimClock: line requests, the
// clock offset, EncoderAngle/SyncPulse publishing, health, stall, source
// errors and the allocation-free poll. GpiodLineSource against this
// machine's (absent) GPIO chips.
#include <gtest/gtest.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <memory>
#include <numbers>
#include <string>
#include <thread>
#include <vector>

#include "drivers/gpio_encoder/gpio_encoder_driver.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::drivers::gpio_encoder {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr TimeNs kUs = 1000;
constexpr TimeNs kMs = 1000 * kUs;
constexpr unsigned kLineA = 17, kLineB = 18, kLineIndex = 27, kLineLaser = 22, kLineCamera = 23;
constexpr std::uint64_t kMono0 = 5 * kNsPerSecond;    // the fake's CLOCK_MONOTONIC at start
constexpr TimeNs kMission0 = 1000 * kNsPerSecond;     // the mission clock at start
constexpr std::int64_t kOffset = 995'000'000'000;     // mission - monotonic

DriverConfig test_config() {
  DriverConfig c;
  c.chip = "fake";
  c.line_a = static_cast<int>(kLineA);
  c.line_b = static_cast<int>(kLineB);
  c.line_index = static_cast<int>(kLineIndex);
  c.line_laser_sync = static_cast<int>(kLineLaser);
  c.line_camera_strobe = static_cast<int>(kLineCamera);
  c.decoder.counts_per_rev = 8;
  c.decoder.stall_timeout_ns = 50 * static_cast<std::int64_t>(kMs);
  c.publish_every_edges = 0;
  c.publish_period_ns = 0;  // every edge
  return c;
}

// Queues the quadrature edges of a turning motor on the fake.
class Turner {
 public:
  explicit Turner(FakeLineSource& src) : src_(src) {}
  void step(int dir, std::uint64_t mono_ns) {
    const int phase = !a_ && !b_ ? 0 : (a_ && !b_ ? 1 : (a_ && b_ ? 2 : 3));
    const bool toggle_a = dir > 0 ? phase % 2 == 0 : phase % 2 == 1;
    bool& line = toggle_a ? a_ : b_;
    line = !line;
    src_.push(toggle_a ? kLineA : kLineB, line ? Edge::kRising : Edge::kFalling, mono_ns);
  }

 private:
  FakeLineSource& src_;
  bool a_ = false, b_ = false;
};

struct Harness {
  explicit Harness(const DriverConfig& config = test_config(), std::size_t keep = 64) {
    src.set_monotonic_now(kMono0);
    clock.set(kMission0);
    angles.reserve(keep);
    pulses.reserve(keep);
    driver = std::make_unique<GpioEncoderDriver>(
        config, src, clock,
        [this](const msg::EncoderAngle& m) {
          ++angle_calls;
          if (angles.size() < angles.capacity()) angles.push_back(m);
        },
        [this](const msg::SyncPulse& m) {
          ++pulse_calls;
          if (pulses.size() < pulses.capacity()) pulses.push_back(m);
        });
  }
  void poll_all() {
    while (src.pending() > 0) ASSERT_TRUE(driver->poll_once(0).is_ok());
  }

  FakeLineSource src;
  SimClock clock;
  std::vector<msg::EncoderAngle> angles;
  std::vector<msg::SyncPulse> pulses;
  std::size_t angle_calls = 0, pulse_calls = 0;
  std::unique_ptr<GpioEncoderDriver> driver;
};

TEST(MissionClock, OneConversionAndTheMeasuredOffset) {
  EXPECT_EQ(monotonic_to_mission_ns(kMono0, kOffset), kMission0);
  EXPECT_EQ(monotonic_to_mission_ns(10 * kNsPerSecond, -3 * static_cast<std::int64_t>(kNsPerSecond)),
            7 * kNsPerSecond);
  FakeLineSource src;
  src.set_monotonic_now(kMono0);
  SimClock clock;
  clock.set(kMission0);
  EXPECT_EQ(measure_clock_offset_ns(clock, src), kOffset);
  clock.set(1 * kNsPerSecond);  // mission behind monotonic
  EXPECT_EQ(measure_clock_offset_ns(clock, src), -4 * static_cast<std::int64_t>(kNsPerSecond));
}

TEST(GpioEncoderDriver, StartRequestsTheLinesAndMeasuresTheClockOffset) {
  Harness h;
  h.src.set_level(kLineA, 1);  // the motor stopped with A high
  ASSERT_TRUE(h.driver->start().is_ok());
  EXPECT_TRUE(h.driver->started());
  const std::vector<unsigned> want{kLineA, kLineB, kLineIndex, kLineLaser, kLineCamera};
  EXPECT_EQ(std::vector<unsigned>(h.src.requested().begin(), h.src.requested().end()), want);
  EXPECT_EQ(h.src.consumer(), "rivermap");
  EXPECT_EQ(h.driver->clock_offset_ns(), kOffset);
  EXPECT_EQ(h.driver->health().clock_offset_ns, kOffset);
  // Starting from A high: B rising is the next step forward (10 -> 11).
  h.src.push(kLineB, Edge::kRising, kMono0 + 100 * kUs);
  h.poll_all();
  ASSERT_EQ(h.angles.size(), 1u);
  EXPECT_EQ(h.angles[0].count(), 1);
}

TEST(GpioEncoderDriver, StartFailureComesBackAndIsRecorded) {
  Harness h;
  h.src.fail_open(Status(ErrorCode::kNotFound, "gpio chip 'fake': open: No such file or directory"));
  const Status st = h.driver->start();
  EXPECT_EQ(st.code(), ErrorCode::kNotFound);
  EXPECT_FALSE(h.driver->started());
  const DriverHealth hl = h.driver->health();
  EXPECT_TRUE(hl.fault);
  EXPECT_EQ(hl.last_error_text(), "gpio chip 'fake': open: No such file or directory");
  EXPECT_EQ(h.driver->poll_once(0).code(), ErrorCode::kUnavailable);
}

TEST(GpioEncoderDriver, RevolutionPublishesEncoderAnglesOnTheMissionClock) {
  Harness h;
  ASSERT_TRUE(h.driver->start().is_ok());
  Turner m(h.src);
  h.src.push(kLineIndex, Edge::kRising, kMono0 + 50 * kUs);
  h.src.push(kLineIndex, Edge::kFalling, kMono0 + 60 * kUs);
  for (int i = 1; i <= 8; ++i) m.step(+1, kMono0 + static_cast<std::uint64_t>(i) * 100 * kUs);
  h.src.push(kLineIndex, Edge::kRising, kMono0 + 850 * kUs);
  h.clock.set(kMission0 + 2 * kMs);
  h.poll_all();

  // Every edge publishes (both rates 0), and so does each index edge.
  ASSERT_EQ(h.angles.size(), 10u);
  const msg::EncoderAngle& first = h.angles[0];
  EXPECT_EQ(first.timestamp_sample(), kMission0 + 50 * kUs);
  EXPECT_EQ(first.timestamp(), kMission0 + 2 * kMs);
  EXPECT_EQ(first.count(), 0);
  EXPECT_TRUE(first.indexed());
  EXPECT_EQ(first.revolutions(), 1u);
  EXPECT_EQ(first.counts_per_rev(), 8u);
  EXPECT_EQ(first.angle_rad(), 0.0f);
  EXPECT_TRUE(std::isnan(first.angular_velocity_rad_s()));
  for (int i = 1; i <= 8; ++i) {
    const msg::EncoderAngle& a = h.angles[static_cast<std::size_t>(i)];
    EXPECT_EQ(a.timestamp_sample(), kMission0 + static_cast<TimeNs>(i) * 100 * kUs);
    EXPECT_EQ(a.count(), i);
    EXPECT_FLOAT_EQ(a.angle_rad(), static_cast<float>(i % 8 * kPi / 4));
    if (i >= 2) {
      EXPECT_NEAR(a.angular_velocity_rad_s(), 2500 * kPi, 1e-2);
    }
  }
  const msg::EncoderAngle& last = h.angles[9];
  EXPECT_EQ(last.timestamp_sample(), kMission0 + 850 * kUs);
  EXPECT_EQ(last.count(), 0);
  EXPECT_EQ(last.revolutions(), 2u);
  // Sweep angles for the laser pipeline, between edges.
  EXPECT_NEAR(h.driver->angle_at(kMission0 + 650 * kUs), 2 * kPi * 6.5 / 8, 1e-9);
  EXPECT_TRUE(std::isnan(h.driver->angle_at(kMission0 + 10 * kUs)));  // before the first index
  const DriverHealth hl = h.driver->health();
  EXPECT_EQ(hl.events, 11u);
  EXPECT_EQ(hl.edges, 8u);
  EXPECT_EQ(hl.steps, 8u);
  EXPECT_EQ(hl.index_pulses, 2u);
  EXPECT_EQ(hl.index_errors, 0u);
  EXPECT_EQ(hl.angles_published, 10u);
  EXPECT_FALSE(hl.fault);
}

TEST(GpioEncoderDriver, PublishEveryNEdgesOrPerPeriod) {
  {
    DriverConfig c = test_config();
    c.publish_every_edges = 4;
    Harness h(c);
    ASSERT_TRUE(h.driver->start().is_ok());
    Turner m(h.src);
    for (int i = 1; i <= 12; ++i) m.step(+1, kMono0 + static_cast<std::uint64_t>(i) * 100 * kUs);
    h.poll_all();
    ASSERT_EQ(h.angles.size(), 3u);
    EXPECT_EQ(h.angles[0].count(), 4);
    EXPECT_EQ(h.angles[1].count(), 8);
    EXPECT_EQ(h.angles[2].count(), 12);
    EXPECT_FALSE(h.angles[2].indexed());
    EXPECT_TRUE(std::isnan(h.angles[2].angle_rad()));  // never indexed
  }
  {
    DriverConfig c = test_config();
    c.publish_period_ns = 1 * static_cast<std::int64_t>(kMs);
    Harness h(c);
    ASSERT_TRUE(h.driver->start().is_ok());
    Turner m(h.src);
    for (int i = 1; i <= 12; ++i) m.step(+1, kMono0 + static_cast<std::uint64_t>(i) * 300 * kUs);
    h.poll_all();
    // Edges at 0.3, 0.6, ... 3.6 ms: published at 0.3, 1.5 (>= 1.3), 2.7 (>= 2.5).
    ASSERT_EQ(h.angles.size(), 3u);
    EXPECT_EQ(h.angles[0].timestamp_sample(), kMission0 + 300 * kUs);
    EXPECT_EQ(h.angles[1].timestamp_sample(), kMission0 + 1500 * kUs);
    EXPECT_EQ(h.angles[2].timestamp_sample(), kMission0 + 2700 * kUs);
  }
}

TEST(GpioEncoderDriver, SyncPulsesAreStampedNumberedAndGlitchesCounted) {
  Harness h;
  ASSERT_TRUE(h.driver->start().is_ok());
  for (std::uint64_t i = 0; i < 4; ++i) {
    h.src.push(kLineLaser, Edge::kRising, kMono0 + i * 25 * kMs);
    h.src.push(kLineLaser, Edge::kFalling, kMono0 + i * 25 * kMs + 1 * kMs);
  }
  h.src.push(kLineLaser, Edge::kRising, kMono0 + 3 * 25 * kMs + 4 * kMs);  // a glitch
  h.src.push(kLineCamera, Edge::kRising, kMono0 + 10 * kMs);
  h.src.push(kLineCamera, Edge::kRising, kMono0 + 10 * kMs + 66'666'667);
  h.src.push(99, Edge::kRising, kMono0 + 90 * kMs);  // a line nobody configured
  h.clock.set(kMission0 + 200 * kMs);
  h.poll_all();

  ASSERT_EQ(h.pulses.size(), 7u);
  std::uint32_t laser_seq = 0, camera_seq = 0;
  for (const msg::SyncPulse& p : h.pulses) {
    EXPECT_EQ(p.timestamp(), kMission0 + 200 * kMs);
    if (p.source() == msg::SYNC_SOURCE_LASER) {
      EXPECT_EQ(p.pulse_seq(), laser_seq++);
    } else {
      ASSERT_EQ(p.source(), msg::SYNC_SOURCE_CAMERA);
      EXPECT_EQ(p.pulse_seq(), camera_seq++);
    }
  }
  EXPECT_EQ(laser_seq, 5u);
  EXPECT_EQ(camera_seq, 2u);
  EXPECT_EQ(h.pulses[0].timestamp_sample(), kMission0);
  EXPECT_EQ(h.pulses[1].timestamp_sample(), kMission0 + 25 * kMs);
  const DriverHealth hl = h.driver->health();
  EXPECT_EQ(hl.laser_pulses, 5u);
  EXPECT_EQ(hl.camera_pulses, 2u);
  EXPECT_EQ(hl.laser_glitches, 1u);
  EXPECT_EQ(hl.camera_glitches, 0u);
  EXPECT_EQ(hl.glitches, 1u);
  EXPECT_EQ(hl.foreign_events, 1u);
  EXPECT_EQ(hl.events, 12u);  // 8 laser edges + 1 + 2 camera + 1 foreign
}

TEST(GpioEncoderDriver, MissedEdgeAndBounceShowInHealth) {
  Harness h;
  ASSERT_TRUE(h.driver->start().is_ok());
  const std::uint64_t t = kMono0;
  h.src.push(kLineA, Edge::kRising, t + 100 * kUs);           // 1
  h.src.push(kLineB, Edge::kRising, t + 200 * kUs);           // 2
  h.src.push(kLineB, Edge::kFalling, t + 200 * kUs + 1000);   // bounce
  h.src.push(kLineB, Edge::kRising, t + 200 * kUs + 2000);    // 2 again
  h.src.push(kLineA, Edge::kFalling, t + 300 * kUs);          // 3
  h.src.push(kLineB, Edge::kFalling, t + 400 * kUs);          // 4
  h.src.push(kLineA, Edge::kRising, t + 500 * kUs);           // 5; B rising (6) lost
  h.src.push(kLineA, Edge::kFalling, t + 700 * kUs);          // 7, read as 4
  h.src.push(kLineB, Edge::kFalling, t + 800 * kUs);          // 8: missed edge, repaired
  h.poll_all();
  const DriverHealth hl = h.driver->health();
  EXPECT_EQ(hl.edges, 9u);
  EXPECT_EQ(hl.bounces_filtered, 1u);
  EXPECT_EQ(hl.illegal_transitions, 1u);
  EXPECT_EQ(hl.corrected_cycles, 1u);
  ASSERT_FALSE(h.angles.empty());
  EXPECT_EQ(h.angles.back().count(), 8);
  EXPECT_EQ(h.angles.back().timestamp_sample(), kMission0 + 800 * kUs);
}

TEST(GpioEncoderDriver, StalledMotorIsAFaultUntilEdgesResume) {
  Harness h;
  ASSERT_TRUE(h.driver->start().is_ok());
  Turner m(h.src);
  m.step(+1, kMono0 + 1 * kMs);
  m.step(+1, kMono0 + 2 * kMs);
  h.clock.set(kMission0 + 3 * kMs);
  h.poll_all();
  EXPECT_FALSE(h.driver->health().stalled);
  const std::size_t before = h.angles.size();

  h.clock.set(kMission0 + 40 * kMs);
  ASSERT_TRUE(h.driver->poll_once(0).is_ok());
  EXPECT_FALSE(h.driver->health().stalled);  // 38 ms without motion: not yet
  h.clock.set(kMission0 + 53 * kMs);
  ASSERT_TRUE(h.driver->poll_once(0).is_ok());
  DriverHealth hl = h.driver->health();
  EXPECT_TRUE(hl.stalled);
  EXPECT_TRUE(hl.fault);
  EXPECT_EQ(hl.stalls, 1u);
  EXPECT_NE(hl.last_error_text().find("stalled"), std::string_view::npos) << hl.last_error_text();
  ASSERT_EQ(h.angles.size(), before + 1);  // one reading at the stall
  EXPECT_EQ(h.angles.back().timestamp_sample(), kMission0 + 53 * kMs);
  EXPECT_EQ(h.angles.back().angular_velocity_rad_s(), 0.0f);
  EXPECT_EQ(h.angles.back().count(), 2);
  ASSERT_TRUE(h.driver->poll_once(0).is_ok());
  EXPECT_EQ(h.driver->health().stalls, 1u);  // counted once

  m.step(+1, kMono0 + 60 * kMs);
  m.step(+1, kMono0 + 61 * kMs);
  h.clock.set(kMission0 + 62 * kMs);
  h.poll_all();
  hl = h.driver->health();
  EXPECT_FALSE(hl.stalled);
  EXPECT_FALSE(hl.fault);

  // Motor commanded off: silence is no stall.
  h.driver->set_expect_rotation(false);
  h.clock.set(kMission0 + 500 * kMs);
  ASSERT_TRUE(h.driver->poll_once(0).is_ok());
  EXPECT_FALSE(h.driver->health().stalled);
  EXPECT_EQ(h.driver->health().stalls, 1u);
}

TEST(GpioEncoderDriver, SourceErrorsComeBackFromPollOnce) {
  Harness h;
  ASSERT_TRUE(h.driver->start().is_ok());
  h.src.fail_next_wait(Status(ErrorCode::kIo, "gpio chip 'fake': wait for events: Input/output error"));
  const Status st = h.driver->poll_once(10);
  EXPECT_EQ(st.code(), ErrorCode::kIo);
  DriverHealth hl = h.driver->health();
  EXPECT_EQ(hl.source_errors, 1u);
  EXPECT_TRUE(hl.fault);
  EXPECT_EQ(hl.last_error_text(), "gpio chip 'fake': wait for events: Input/output error");
  ASSERT_TRUE(h.driver->poll_once(10).is_ok());
  EXPECT_FALSE(h.driver->health().fault);
}

TEST(GpioEncoderDriver, PollOnceDoesNotAllocate) {
  DriverConfig c = test_config();
  c.decoder.counts_per_rev = 64;
  c.publish_every_edges = 8;
  c.publish_period_ns = static_cast<std::int64_t>(kMs);
  constexpr int kSteps = 6000;
  Harness h(c, 2 * kSteps);
  h.src.reserve(2 * kSteps);
  h.src.set_max_per_read(50);
  Turner m(h.src);
  std::uint64_t t = kMono0;
  for (int i = 0; i < kSteps; ++i) {
    t += 200 * kUs;
    m.step(i % 500 < 480 ? +1 : -1, t);  // mostly forward, with reversals
    if (i % 64 == 10) {
      h.src.push(kLineIndex, Edge::kRising, t + 10 * kUs);
      h.src.push(kLineIndex, Edge::kFalling, t + 20 * kUs);
    }
    if (i % 125 == 0) h.src.push(kLineLaser, Edge::kRising, t + 30 * kUs);
    if (i % 333 == 0) h.src.push(kLineCamera, Edge::kRising, t + 40 * kUs);
    if (i % 997 == 0) h.src.push(kLineB, h.src.pending() % 2 ? Edge::kRising : Edge::kFalling, t + 50 * kUs);
  }
  ASSERT_TRUE(h.driver->start().is_ok());
  ASSERT_TRUE(h.driver->poll_once(0).is_ok());  // warm-up
  std::uint64_t allocations = 0;
  {
    test::AllocationScope scope;
    while (h.src.pending() > 0) {
      h.clock.set(monotonic_to_mission_ns(t, kOffset));
      if (!h.driver->poll_once(0).is_ok()) break;
    }
    h.clock.set(monotonic_to_mission_ns(t, kOffset) + 100 * kMs);
    (void)h.driver->poll_once(0);  // the stall path too
    (void)h.driver->angle_at(monotonic_to_mission_ns(t, kOffset) - 3 * kMs);
    allocations = scope.allocations();
  }
  EXPECT_EQ(allocations, 0u);
  EXPECT_EQ(h.src.pending(), 0u);
  const DriverHealth hl = h.driver->health();
  EXPECT_GE(hl.edges, static_cast<std::uint64_t>(kSteps));
  EXPECT_GT(h.angle_calls, 100u);
  EXPECT_GT(h.pulse_calls, 50u);
  EXPECT_TRUE(hl.stalled);
}

TEST(GpioEncoderDriver, AngleAtAndHealthFromAnotherThreadWhileRunning) {
  Harness h(test_config(), 4096);
  Turner m(h.src);
  h.src.push(kLineIndex, Edge::kRising, kMono0 + 50 * kUs);
  for (int i = 1; i <= 4000; ++i) m.step(+1, kMono0 + static_cast<std::uint64_t>(i) * 100 * kUs);
  h.src.set_max_per_read(16);
  ASSERT_TRUE(h.driver->start().is_ok());
  std::thread runner([&] { h.driver->run(); });
  double sum = 0;
  std::uint64_t edges = 0;
  while (edges < 4000) {
    const double a = h.driver->angle_at(kMission0 + 150 * kUs);
    if (std::isfinite(a)) sum += a;
    edges = h.driver->health().edges;
    (void)h.driver->clock_offset_ns();
  }
  h.driver->request_stop();
  runner.join();
  EXPECT_FALSE(h.src.is_open());  // run() closes the source when it stops
  EXPECT_EQ(h.driver->health().steps, 4000u);
  EXPECT_EQ(h.angle_calls, 4001u);
  EXPECT_GE(sum, 0.0);
}

// ---- the real libgpiod source -------------------------------------------------------

TEST(GpiodLineSource, OpeningAMissingChipNamesItAndTheErrno) {
  const std::string chip = "gpiochip-rivermap-absent";
  GpiodLineSource src(chip);
  const Status st = src.open();
  ASSERT_FALSE(st.is_ok());
  EXPECT_EQ(st.code(), ErrorCode::kNotFound) << st.to_string();
  EXPECT_NE(st.message().find(chip), std::string::npos) << st.message();
  EXPECT_NE(st.message().find(std::strerror(ENOENT)), std::string::npos) << st.message();
  EXPECT_FALSE(src.is_open());
  // Nothing else works without a chip, and says so.
  const unsigned lines[] = {17, 18};
  EXPECT_EQ(src.request(lines, "test").code(), ErrorCode::kUnavailable);
  EXPECT_FALSE(src.wait(0).is_ok());
}

TEST(GpiodLineSource, AbsentDeviceNodeAndNonGpioDevice) {
  const std::string path = "/dev/gpiochip-rivermap-absent";
  GpiodLineSource absent(path);
  const Status st = absent.open();
  ASSERT_FALSE(st.is_ok());
  EXPECT_EQ(st.code(), ErrorCode::kNotFound) << st.to_string();
  EXPECT_NE(st.message().find(path), std::string::npos) << st.message();

  GpiodLineSource not_gpio("/dev/null");  // exists, but is no gpiochip
  const Status st2 = not_gpio.open();
  ASSERT_FALSE(st2.is_ok());
  EXPECT_NE(st2.message().find("/dev/null"), std::string::npos) << st2.message();
  EXPECT_NE(st2.message().find(": open: "), std::string::npos) << st2.message();
}

TEST(GpiodLineSource, DriverStartOnAMissingChipFailsCleanly) {
  DriverConfig c = test_config();
  c.chip = "gpiochip-rivermap-absent";
  GpiodLineSource src(c.chip);
  SimClock clock;
  GpioEncoderDriver driver(c, src, clock, {}, {});
  const Status st = driver.start();
  ASSERT_FALSE(st.is_ok());
  EXPECT_EQ(st.code(), ErrorCode::kNotFound);
  EXPECT_NE(driver.health().last_error_text().find("gpiochip-rivermap-absent"), std::string_view::npos);
  EXPECT_FALSE(driver.started());
}

// Real hardware: RIVERMAP_GPIOD_TEST_URI=gpiod://gpiochip0?a=17&b=18[&index=27...]
// names free input lines on a chip this user may open.
TEST(GpiodLineSource, RealChipRequestsLinesAndWaits) {
  const char* uri = std::getenv("RIVERMAP_GPIOD_TEST_URI");
  if (uri == nullptr || *uri == '\0') {
    const bool any_chip = std::filesystem::exists("/dev/gpiochip0");
    GTEST_SKIP() << "needs a real GPIO chip: set RIVERMAP_GPIOD_TEST_URI=gpiod://CHIP?a=N&b=N to free input lines"
                 << (any_chip ? "" : " (this machine has no /dev/gpiochip*)");
  }
  auto cfg = parse_gpiod_uri(uri, test_config());
  ASSERT_TRUE(cfg.is_ok()) << cfg.status().to_string();
  GpiodLineSource src(cfg->chip);
  SteadyClock clock;
  GpioEncoderDriver driver(*cfg, src, clock, {}, {});
  const Status st = driver.start();
  ASSERT_TRUE(st.is_ok()) << st.to_string();
  EXPECT_TRUE(driver.poll_once(20).is_ok());
  EXPECT_EQ(driver.health().source_errors, 0u);
  driver.stop();
}

}  // namespace
}  // namespace rivermap::drivers::gpio_encoder
