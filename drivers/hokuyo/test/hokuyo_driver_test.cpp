// The driver against the SCIP emulator over a pty and over 127.0.0.1 TCP:
// handshake, scans with known values, clock offset, every injected fault,
// and the allocation-free read loop.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "drivers/hokuyo/hokuyo_driver.hpp"
#include "idl/topics.hpp"
#include "laser_scan.h"
#include "platform/record/recording.hpp"
#include "tests/support/alloc_counter.hpp"
#include "tools/scip_emulator/scip_emulator.hpp"

namespace rivermap::drivers::hokuyo {
namespace {

namespace emu = tools::scip_emulator;

constexpr std::int64_t kMs = 1'000'000;
constexpr std::size_t kMaxKept = 400;

struct Kept {
  TimeNs t_sample;
  std::uint32_t sensor_ms;
  std::uint32_t seq;
};

// Runs a driver on its thread and keeps what the scans say.
class Harness {
 public:
  Harness(const emu::EmulatorConfig& ecfg, bool tcp, DriverConfig dcfg = {}) {
    auto e = emu::Emulator::start(ecfg);
    EXPECT_TRUE(e.is_ok()) << e.status().to_string();
    emulator = std::move(e.value());
    if (tcp) {
      transport = std::make_unique<TcpTransport>("127.0.0.1:" + std::to_string(emulator->tcp_port()));
    } else {
      transport = std::make_unique<SerialTransport>(emulator->pty_path());
    }
    kept.reserve(kMaxKept);
    driver = std::make_unique<HokuyoDriver>(dcfg, *transport, clock, [this](const msg::LaserScan& s) { on_scan(s); });
  }
  ~Harness() {
    driver->request_stop();
    if (thread.joinable()) thread.join();
  }
  void start() { thread = std::thread([this] { driver->run(); }); }
  bool wait_scans(std::size_t n, int timeout_ms) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
    while (std::chrono::steady_clock::now() < end) {
      {
        std::lock_guard lock(mu);
        if (kept.size() >= n) return true;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    return false;
  }
  void on_scan(const msg::LaserScan& s) {
    std::lock_guard lock(mu);
    if (kept.size() < kMaxKept) kept.push_back({s.timestamp_sample(), s.sensor_time_ms(), s.scan_seq()});
    bool ok = s.ranges_m().size() == scip::kMaxSteps && s.sweep_angle_start_rad() != s.sweep_angle_start_rad();
    for (std::uint32_t i = 0; ok && i < scip::kMaxSteps; ++i) {
      const std::uint32_t mm = emu::room_range_mm(i);
      const float r = s.ranges_m()[i];
      ok = mm == scip::kNoObjectInRangeCode ? std::isinf(r) && r > 0
           : mm < scip::kMinValidRangeMm    ? std::isnan(r)
                                            : r == static_cast<float>(mm) / 1000.0f;
      if (ok && !s.intensities().empty()) ok = !std::isfinite(r) || s.intensities()[i] == static_cast<float>(emu::room_intensity(i));
    }
    if (!ok) ++wrong_values;
  }
  // True scan start: the emulator counter read sensor_ms then (1 ms resolution).
  TimeNs true_start(std::uint32_t sensor_ms) const {
    const std::uint32_t d = (sensor_ms - emulator->start_time_ms()) & scip::kTimestampMask;
    return emulator->epoch_ns() + static_cast<TimeNs>(d) * kNsPerMs;
  }
  std::vector<Kept> snapshot() {
    std::lock_guard lock(mu);
    return kept;
  }

  SteadyClock clock;  // CLOCK_MONOTONIC, like the emulator
  std::unique_ptr<emu::Emulator> emulator;
  std::unique_ptr<Transport> transport;
  std::unique_ptr<HokuyoDriver> driver;
  std::thread thread;
  std::mutex mu;
  std::vector<Kept> kept;
  int wrong_values = 0;
};

void expect_steady_stream(Harness& h, const std::vector<Kept>& k, std::int64_t max_offset_err_ms) {
  ASSERT_GE(k.size(), 2u);
  for (std::size_t i = 1; i < k.size(); ++i) {
    EXPECT_EQ(k[i].seq, k[i - 1].seq + 1);
    const std::int64_t dt = static_cast<std::int64_t>(k[i].t_sample - k[i - 1].t_sample);
    EXPECT_GT(dt, 0) << "mission times must increase, scan " << i;
    if (((k[i].sensor_ms - k[i - 1].sensor_ms) & scip::kTimestampMask) == 25) {
      EXPECT_NEAR(dt, 25 * kMs, kMs / 2) << i;
    }
  }
  for (const Kept& s : k) {
    const std::int64_t err = static_cast<std::int64_t>(s.t_sample) - static_cast<std::int64_t>(h.true_start(s.sensor_ms));
    EXPECT_LT(std::llabs(err), max_offset_err_ms * kMs) << "clock offset error " << err / 1e6 << " ms";
  }
}

TEST(HokuyoDriver, StreamsOverPty) {
  emu::EmulatorConfig ecfg;
  Harness h(ecfg, /*tcp=*/false);
  h.start();
  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_TRUE(h.wait_scans(40, 5000));
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_LT(s, 3.0);
  const auto k = h.snapshot();
  EXPECT_EQ(h.wrong_values, 0);
  expect_steady_stream(h, k, 3);
  // 40 Hz: 39 periods of 25 ms between the first and the 40th scan.
  EXPECT_NEAR(static_cast<double>(k[39].t_sample - k[0].t_sample) / 1e6, 39 * 25.0, 1.0);
  const DriverHealth hl = h.driver->health();
  EXPECT_EQ(hl.connects, 1u);
  EXPECT_EQ(hl.count(ErrorKind::kChecksum), 0u);
  EXPECT_EQ(std::string(h.driver->device_info().serial.data()), "H0000000");
  EXPECT_EQ(h.driver->device_info().ares, 1440u);
}

TEST(HokuyoDriver, StreamsMeWithIntensityOverTcp) {
  emu::EmulatorConfig ecfg;
  ecfg.pty = false;
  ecfg.tcp = true;
  ecfg.start_time_ms = 1'234'567;
  DriverConfig dcfg;
  dcfg.intensity = true;
  Harness h(ecfg, /*tcp=*/true, dcfg);
  h.start();
  ASSERT_TRUE(h.wait_scans(40, 5000));
  EXPECT_EQ(h.wrong_values, 0);
  expect_steady_stream(h, h.snapshot(), 3);
  EXPECT_EQ(h.driver->health().connects, 1u);
}

TEST(HokuyoDriver, BadChecksumDropsScanAndContinues) {
  emu::EmulatorConfig ecfg;
  ecfg.pty = false;
  ecfg.tcp = true;
  ecfg.faults.bad_checksum_every_n_lines = 200;  // about one scan in 4
  Harness h(ecfg, true);
  h.start();
  ASSERT_TRUE(h.wait_scans(30, 5000));
  const DriverHealth hl = h.driver->health();
  EXPECT_GT(hl.count(ErrorKind::kChecksum), 3u);
  EXPECT_EQ(hl.connects, 1u);  // a bad line is not a reason to reconnect
  EXPECT_EQ(h.wrong_values, 0);
  EXPECT_NE(hl.last_error_text().find("checksum"), std::string_view::npos);
}

TEST(HokuyoDriver, TruncatedFrameIsCounted) {
  emu::EmulatorConfig ecfg;
  ecfg.pty = false;
  ecfg.tcp = true;
  ecfg.faults.truncate_every_n_scans = 5;
  Harness h(ecfg, true);
  h.start();
  ASSERT_TRUE(h.wait_scans(24, 5000));
  const DriverHealth hl = h.driver->health();
  EXPECT_GE(hl.count(ErrorKind::kTruncated), 4u);
  EXPECT_EQ(hl.connects, 1u);
  EXPECT_EQ(h.wrong_values, 0);
}

TEST(HokuyoDriver, StallTimesOutAndReconnectsOverPty) {
  emu::EmulatorConfig ecfg;
  ecfg.faults.stall_after_scans = 10;
  ecfg.faults.stall_ms = 400;
  DriverConfig dcfg;
  dcfg.read_timeout_ms = 100;
  dcfg.command_timeout_ms = 150;
  Harness h(ecfg, false, dcfg);
  h.start();
  ASSERT_TRUE(h.wait_scans(30, 8000));
  const DriverHealth hl = h.driver->health();
  EXPECT_GE(hl.count(ErrorKind::kTimeout), 1u);
  EXPECT_GE(hl.connects, 2u);
  EXPECT_EQ(h.wrong_values, 0);
  expect_steady_stream(h, h.snapshot(), 3);
}

TEST(HokuyoDriver, StallTimesOutAndReconnectsOverTcp) {
  emu::EmulatorConfig ecfg;
  ecfg.pty = false;
  ecfg.tcp = true;
  ecfg.faults.stall_after_scans = 10;
  ecfg.faults.stall_ms = 400;
  DriverConfig dcfg;
  dcfg.read_timeout_ms = 100;
  dcfg.command_timeout_ms = 150;
  Harness h(ecfg, true, dcfg);
  h.start();
  ASSERT_TRUE(h.wait_scans(30, 8000));
  const DriverHealth hl = h.driver->health();
  EXPECT_GE(hl.count(ErrorKind::kTimeout), 1u);
  EXPECT_GE(hl.connects, 2u);
  EXPECT_EQ(h.wrong_values, 0);
}

TEST(HokuyoDriver, DisconnectReconnectsWithBackoff) {
  emu::EmulatorConfig ecfg;
  ecfg.pty = false;
  ecfg.tcp = true;
  ecfg.faults.disconnect_after_scans = 10;
  Harness h(ecfg, true);
  h.start();
  ASSERT_TRUE(h.wait_scans(30, 8000));
  const DriverHealth hl = h.driver->health();
  EXPECT_GE(hl.count(ErrorKind::kDisconnect), 1u);
  EXPECT_GE(hl.connects, 2u);
  EXPECT_GE(h.emulator->tcp_connections(), 2u);
  EXPECT_EQ(h.wrong_values, 0);
  expect_steady_stream(h, h.snapshot(), 3);
}

TEST(HokuyoDriver, TimestampWrapKeepsMissionTimeMonotonic) {
  emu::EmulatorConfig ecfg;
  ecfg.pty = false;
  ecfg.tcp = true;
  ecfg.faults.timestamp_wrap = true;  // 500 ms before 2^24
  Harness h(ecfg, true);
  h.start();
  ASSERT_TRUE(h.wait_scans(60, 8000));
  const auto k = h.snapshot();
  bool wrapped = false;
  for (std::size_t i = 1; i < k.size(); ++i) wrapped |= k[i].sensor_ms < k[i - 1].sensor_ms;
  EXPECT_TRUE(wrapped) << "the counter should have wrapped during the test";
  expect_steady_stream(h, k, 3);
  EXPECT_EQ(h.driver->health().timestamp_wraps, 1u);
}

TEST(HokuyoDriver, SyncPulseStampsScans) {
  emu::EmulatorConfig ecfg;
  ecfg.pty = false;
  ecfg.tcp = true;
  DriverConfig dcfg;
  dcfg.use_sync_pulse = true;
  dcfg.sync_pulse_offset_ns = 180'000;  // the pulse follows the scan start, as in tools/sim
  Harness h(ecfg, true, dcfg);
  // GPIO stand-in: a pulse 180 us after every 25 ms mirror start.
  std::atomic<bool> done{false};
  std::thread gpio([&] {
    TimeNs next = h.emulator->epoch_ns() + 180'000;
    while (!done.load()) {
      const TimeNs now = h.clock.now_ns();
      while (next <= now) {
        h.driver->set_sync_pulse(next);
        next += 25 * kNsPerMs;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
  });
  h.start();
  const bool got = h.wait_scans(20, 5000);
  done.store(true);
  gpio.join();
  ASSERT_TRUE(got);
  for (const Kept& s : h.snapshot()) {
    EXPECT_EQ((s.t_sample - h.emulator->epoch_ns()) % (25 * kNsPerMs), 0u) << "stamped by the pulse";
  }
  EXPECT_GE(h.driver->health().sync_pulses_used, 20u);
}

TEST(HokuyoDriver, ReadLoopDoesNotAllocate) {
  emu::EmulatorConfig ecfg;
  ecfg.pty = false;
  ecfg.tcp = true;
  auto e = emu::Emulator::start(ecfg);
  ASSERT_TRUE(e.is_ok());
  TcpTransport transport("127.0.0.1:" + std::to_string((*e)->tcp_port()));
  SteadyClock clock;
  std::uint64_t scans = 0;
  HokuyoDriver driver({}, transport, clock, [&](const msg::LaserScan&) { ++scans; });
  ASSERT_TRUE(driver.connect().is_ok());
  while (scans < 5) ASSERT_TRUE(driver.poll_once(50));  // warm-up
  std::uint64_t allocations = 0;
  {
    test::AllocationScope scope;
    while (scans < 45) {
      if (!driver.poll_once(50)) break;
    }
    allocations = scope.allocations();
  }
  EXPECT_EQ(scans, 45u);
  EXPECT_EQ(allocations, 0u);
  EXPECT_EQ(driver.health().connects, 1u);
  driver.stop();
}

// An unplugged device: open fails; attempts are spaced 10, 20, 40, 40 ms
// (doubling, bounded by backoff_max_ms) and the errno text is kept.
TEST(HokuyoDriver, UnpluggedDeviceBacksOffBounded) {
  FakeTransport fake("/dev/ttyACM0");
  fake.fail_next_open(1000);
  SteadyClock clock;
  DriverConfig dcfg;
  dcfg.backoff_initial_ms = 10;
  dcfg.backoff_max_ms = 40;
  HokuyoDriver driver(dcfg, fake, clock, nullptr);
  const auto t0 = std::chrono::steady_clock::now();
  while (fake.open_count() < 5 && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(2)) {
    ASSERT_TRUE(driver.poll_once(20));
  }
  const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_EQ(fake.open_count(), 5);
  EXPECT_GE(ms, 10 + 20 + 40 - 5);
  EXPECT_LT(ms, 10 + 20 + 40 + 40 + 100);
  const DriverHealth hl = driver.health();
  EXPECT_EQ(hl.connect_failures, 5u);
  EXPECT_EQ(hl.connects, 0u);
  EXPECT_NE(hl.last_error_text().find("/dev/ttyACM0: open: No such device"), std::string_view::npos);
}

TEST(ClockMapper, UnwrapsAcross2To24AndIgnoresJitter) {
  ClockMapper m;
  EXPECT_EQ(m.unwrap(0xFFFFF0), 0xFFFFF0);
  EXPECT_EQ(m.unwrap(0xFFFFFF), 0xFFFFFF);
  EXPECT_EQ(m.unwrap(5), (std::int64_t{1} << 24) + 5);
  EXPECT_EQ(m.wraps(), 1u);
  EXPECT_EQ(m.unwrap(3), (std::int64_t{1} << 24) + 3);  // a step back, not a wrap
  EXPECT_EQ(m.wraps(), 1u);
}

TEST(ClockMapper, EstimatesDriftFromArrivalMinima) {
  ClockMapper m;
  constexpr double kDriftPpm = 80;
  m.set_offset(5 * kMs, 0);
  for (std::int64_t k = 0; k < 4000; ++k) {
    const std::int64_t ms = k * 25;
    const double drift_ns = kDriftPpm * static_cast<double>(ms);
    const std::int64_t latency = 26 * kMs + (k % 7) * kMs / 2;  // transfer jitter >= 0
    m.observe(ms, static_cast<TimeNs>(ms * kMs + 5 * kMs + static_cast<std::int64_t>(drift_ns) + latency), 200);
  }
  EXPECT_NEAR(m.drift_ppm(), kDriftPpm, 2.0);
}

// The emulator plays a recording's scans: ranges come back as recorded
// (to the mm), no echo as +inf, an unmeasurable step as NaN.
TEST(HokuyoDriver, PlaysARecordingsScansThroughTheWire) {
  const std::string path = ::testing::TempDir() + "/hokuyo_recording_" + std::to_string(::getpid()) + ".mcap";
  constexpr std::size_t kScans = 3;
  auto recorded_m = [](std::size_t k, std::size_t i) -> float {
    if (i % 50 == 7) return std::numeric_limits<float>::infinity();   // sky
    if (i % 50 == 9) return std::numeric_limits<float>::quiet_NaN();  // glare
    if (i % 50 == 11) return 0.005f;                                  // too near: an error code
    return 0.5f + 0.001f * static_cast<float>((i * 7 + k * 131) % 20000);
  };
  {
    record::TopicWriter w;
    ASSERT_TRUE(w.open(path, mcap::WriterOptions{}).is_ok());
    for (std::size_t k = 0; k < kScans; ++k) {
      msg::LaserScan s;
      s.timestamp_sample(1'000'000'000ULL + k * 25 * kMs);
      s.timestamp(s.timestamp_sample() + kMs);
      s.ranges_m().resize(scip::kMaxSteps);
      for (std::size_t i = 0; i < scip::kMaxSteps; ++i) s.ranges_m()[i] = recorded_m(k, i);
      ASSERT_TRUE(w.write(msgs::topic_info(msgs::TopicId::laser_scan), &s).is_ok());
    }
    ASSERT_TRUE(w.close().is_ok());
  }
  auto rec = emu::load_recorded_scans(path, 100);
  ASSERT_TRUE(rec.is_ok()) << rec.status().to_string();
  ASSERT_EQ((*rec)->ranges_mm.size(), kScans);
  EXPECT_EQ((*rec)->ranges_mm[0][7], scip::kNoObjectInRangeCode);
  EXPECT_FALSE(emu::load_recorded_scans(path + ".missing", 100).is_ok());

  emu::EmulatorConfig ecfg;
  ecfg.recording = *rec;
  auto e = emu::Emulator::start(ecfg);
  ASSERT_TRUE(e.is_ok()) << e.status().to_string();
  SerialTransport transport((*e)->pty_path());
  SteadyClock clock;
  std::mutex mu;
  std::vector<std::vector<float>> got;
  HokuyoDriver driver(DriverConfig{}, transport, clock, [&](const msg::LaserScan& s) {
    std::lock_guard lock(mu);
    if (got.size() < 2 * kScans) got.emplace_back(s.ranges_m().begin(), s.ranges_m().end());
  });
  std::thread t([&] { driver.run(); });
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (std::chrono::steady_clock::now() < end) {
    {
      std::lock_guard lock(mu);
      if (got.size() >= 2 * kScans) break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  driver.request_stop();
  t.join();
  std::lock_guard lock(mu);
  ASSERT_EQ(got.size(), 2 * kScans);
  // The scans arrive in the recording's order, looping: find the phase.
  std::size_t phase = kScans;
  for (std::size_t k = 0; k < kScans; ++k) {
    if (std::fabs(got[0][0] - recorded_m(k, 0)) < 1e-3f) phase = k;
  }
  ASSERT_LT(phase, kScans);
  for (std::size_t j = 0; j < got.size(); ++j) {
    const std::size_t k = (phase + j) % kScans;
    for (std::size_t i = 0; i < scip::kMaxSteps; ++i) {
      const float want = recorded_m(k, i), r = got[j][i];
      if (std::isinf(want)) {
        ASSERT_TRUE(std::isinf(r) && r > 0) << j << " " << i;
      } else if (std::isnan(want) || want < 0.02f) {
        ASSERT_TRUE(std::isnan(r)) << j << " " << i;
      } else {
        ASSERT_NEAR(r, want, 0.0006f) << j << " " << i;
      }
    }
  }
  std::remove(path.c_str());
}

}  // namespace
}  // namespace rivermap::drivers::hokuyo
