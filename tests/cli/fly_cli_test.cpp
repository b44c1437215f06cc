// `rivermap fly` end to end on this machine: the SCIP emulator plays the
// fixture mission's laser scans over 127.0.0.1 TCP, the motor emulator turns
// the sweep encoder, and the pose, IMU and GPS are replayed from the same
// recording in step (hardware in the loop). The modules run on their threads
// over loopback DDS for a few seconds.
#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "idl/topics.hpp"
#include "platform/record/recording.hpp"
#include "tests/cli/cli_support.hpp"
#include "velocity_limits.h"
#include "tools/rivermap/cli.hpp"
#include "tools/scip_emulator/scip_emulator.hpp"

namespace rivermap {
namespace {

namespace emu = tools::scip_emulator;
using test::CliRun;

const std::string kMission = RIVERMAP_TEST_MISSION;

std::string tmpdir() {
  static const std::string dir = test::temp_dir("fly_cli_test");
  return dir;
}

using test::json_number;
using test::module_entry;
using test::slurp;

// Each test flies on its own DDS domain: ctest runs tests in parallel, and
// a flight records every rt/... topic it hears on its domain.
constexpr int kDomainDrivers = 101, kDomainStereo = 102, kDomainStall = 103, kDomainFaults = 104;

std::string write_config(const std::string& name, const std::string& laser, const std::string& encoder,
                         double duration_s, int domain_id) {
  const std::string path = tmpdir() + "/" + name + ".yaml";
  std::ofstream f(path);
  f << "fly:\n"
    << "  laser: " << laser << "\n"
    << "  encoder: \"" << encoder << "\"\n"
    << "  replay: '" << kMission << "'\n"
    << "  replay_topics: [rt/gt/pose, rt/sensors/imu, rt/sensors/gps, rt/sensors/altimeter]\n"
    << "  duration_s: " << duration_s << "\n"
    << "dds:\n  domain_id: " << domain_id << "\n";
  return path;
}

std::unique_ptr<emu::Emulator> laser_emulator(std::uint32_t stall_after_scans = 0) {
  auto rec = emu::load_recorded_scans(kMission, 40 * 30);
  EXPECT_TRUE(rec.is_ok()) << rec.status().to_string();
  if (!rec.is_ok()) return nullptr;
  emu::EmulatorConfig cfg;
  cfg.pty = false;
  cfg.tcp = true;
  cfg.recording = *rec;
  cfg.faults.stall_after_scans = stall_after_scans;
  cfg.faults.stall_ms = 60'000;
  auto e = emu::Emulator::start(cfg);
  EXPECT_TRUE(e.is_ok()) << e.status().to_string();
  return e.is_ok() ? std::move(e.value()) : nullptr;
}

TEST(FlyCli, DriversFeedTheModulesOverDds) {
  auto e = laser_emulator();
  ASSERT_NE(e, nullptr);
  const std::string cfg = write_config("fly", "scip+tcp://127.0.0.1:" + std::to_string(e->tcp_port()),
                                       "gpiod+sim://?a=0&b=1&index=2&laser_sync=3&cpr=4096&rev_hz=1", 4.0, kDomainDrivers);
  const std::string out = tmpdir() + "/fly";
  const CliRun r = test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --config '" + cfg + "' --out '" + out + "'");
  ASSERT_EQ(r.code, 0) << r.out;
  const std::string json = slurp(out + "/summary.json");
  EXPECT_NE(json.find("\"mode\": \"fly\""), std::string::npos) << json;
  // ~160 scans in 4 s at 40 Hz reach the registration, which publishes a cloud per scan.
  const long scans = json_number(module_entry(json, "laser_registration"), "\"steps\": ");
  EXPECT_GE(scans, 100) << json;
  // Under a sanitizer on two cores the eight module threads cannot all keep
  // up at 1x and the recorder loses some best-effort clouds (54 of ~160 seen
  // under TSan).
#ifdef RIVERMAP_SLOW_TESTS
  constexpr long kMinClouds = 40;
#else
  constexpr long kMinClouds = 80;
#endif
  EXPECT_GE(json_number(json, "\"rt/perception/registered_cloud\": "), kMinClouds) << json;
  EXPECT_GE(json_number(json, "\"rt/safety/velocity_limits\": "), 20) << json;
  // The drivers' notes: scans from the laser, edges and sync pulses from the encoder.
  EXPECT_NE(json.find("laser scip+tcp://127.0.0.1:"), std::string::npos) << json;
#ifdef RIVERMAP_SLOW_TESTS
  // The motor emulator's thread, starved under a sanitizer or emulation, can pause for
  // the driver's 200 ms stall timeout (a CI run under TSan saw 1 stall); no
  // edge is lost.
  EXPECT_NE(json.find(" index pulses, 0 missed, "), std::string::npos) << json;
#else
  EXPECT_NE(json.find(" index pulses, 0 missed, 0 stalls"), std::string::npos) << json;
#endif
  EXPECT_NE(json.find("laser sync"), std::string::npos) << json;
}

TEST(FlyCli, AStereoPairOfFakeCamerasFeedsTheCameraModules) {
  // Two of Aravis' in-process fake cameras on one frame clock stand in for
  // the hardware-triggered pair; the pose comes from the replay.
  const std::string path = tmpdir() + "/stereo.yaml";
  std::ofstream(path) << "fly:\n"
                      << "  stereo_left: aravis://Fake_1\n"
                      << "  stereo_right: aravis://Fake_1\n"
                      << "  encoder: \"gpiod+sim://?a=0&b=1&index=2&camera_strobe=4&cpr=1024\"\n"
                      << "  replay: '" << kMission << "'\n"
                      << "  replay_topics: [rt/gt/pose]\n"
                      << "  duration_s: 3\n"
                      << "dds:\n  domain_id: " << kDomainStereo << "\n";
  const std::string out = tmpdir() + "/stereo";
  const CliRun r = test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --config '" + path + "' --out '" + out + "'");
  ASSERT_EQ(r.code, 0) << r.out;
  const std::string json = slurp(out + "/summary.json");
  const std::size_t at = json.find("stereo aravis://Fake_1 + aravis://Fake_1: ");
  ASSERT_NE(at, std::string::npos) << json;
  const long pairs = std::stol(json.substr(at + std::string("stereo aravis://Fake_1 + aravis://Fake_1: ").size()));
  EXPECT_GE(pairs, 10) << json;  // the driver's default 5 Hz for 3 s
  // The strobe line (15 Hz, not locked to the fake cameras' clock) re-stamps
  // the pairs it lies near; every pair is counted one way or the other.
  const std::size_t st = json.find("camera strobe: ");
  ASSERT_NE(st, std::string::npos) << json;
  const long restamped = std::stol(json.substr(st + 15));
  const std::size_t w = json.find(" frames re-stamped, ", st);
  ASSERT_NE(w, std::string::npos) << json;
  const long without = std::stol(json.substr(w + 20));
  EXPECT_EQ(restamped + without, pairs) << json;
  // The camera modules stepped on the pairs: every pair is a step or a
  // counted drop (one may still be in flight at shutdown). Under a sanitizer
  // on 2 cores the VO's bounded queue drops some; without one, none.
  const long vo_steps = json_number(module_entry(json, "stereo_vo"), "\"steps\": ");
  const long vo_dropped = json_number(module_entry(json, "stereo_vo"), "\"dropped\": ");
  EXPECT_GE(vo_steps + vo_dropped, pairs - 1) << json;
  EXPECT_GE(vo_steps, 1) << json;
#ifndef RIVERMAP_SLOW_TESTS
  EXPECT_GE(vo_steps, 10) << json;
#endif
  EXPECT_GE(json_number(module_entry(json, "river_segmentation"), "\"steps\": "), 5) << json;
}

TEST(FlyCli, TheExampleConfigForThePapersPayloadIsValid) {
  const CliRun r = test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --check --config '" RIVERMAP_SOURCE_DIR
                                     "/tools/rivermap/fly_example.yaml'");
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("config ok"), std::string::npos) << r.out;
  // A key no section claims is refused by --check too, naming it.
  const std::string typo = tmpdir() + "/typo.yaml";
  std::ofstream(typo) << "fly:\n  laser: scip+tcp://127.0.0.1:10940\nhokuyo:\n  intensty: true\n";
  const CliRun t = test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --check --config '" + typo + "'");
  EXPECT_EQ(t.code, cli::kExitConfig) << t.out;
  EXPECT_NE(t.out.find("intensty"), std::string::npos) << t.out;
}

TEST(FlyCli, AStalledSweepMotorZeroesTheLimits) {
  auto e = laser_emulator();
  ASSERT_NE(e, nullptr);
  const std::string cfg =
      write_config("stall", "scip+tcp://127.0.0.1:" + std::to_string(e->tcp_port()),
                   "gpiod+sim://?a=0&b=1&index=2&cpr=4096&rev_hz=1&stall_after_s=1.5", 5.0, kDomainStall);
  const std::string out = tmpdir() + "/stall";
  const CliRun r = test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --config '" + cfg + "' --out '" + out + "'");
  ASSERT_EQ(r.code, 0) << r.out;
  const std::string json = slurp(out + "/summary.json");
  EXPECT_NE(json.find(" 1 stalls"), std::string::npos) << json;  // the encoder driver saw it
  // The motor stopped 3.5 s before the end of the flight: the last limits the
  // safety module published in flight are fail-safe zeros (a loaded machine
  // may delay when the fault is raised, not whether).
  const long end_ns = json_number(json, "\"mission_end_ns\": ");
  constexpr long kDrainNs = 1'500'000'000;  // the session's drain after the drivers stop
  const auto flight_end_ns = static_cast<std::uint64_t>(end_ns - kDrainNs);
  record::McapInput in;
  ASSERT_TRUE(in.open(out + "/outputs.mcap").is_ok());
  runtime::InputSource::Item item{};
  msg::VelocityLimits lim;
  constexpr std::size_t kLast = 10;
  std::vector<bool> zero;  // per limits message up to the flight's end, in order
  while (in.next(item)) {
    if (item.topic != msgs::TopicId::velocity_limits) continue;
    ASSERT_TRUE(msgs::topic_info(item.topic).codec->deserialize(item.cdr, &lim).is_ok());
    if (lim.timestamp_sample() > flight_end_ns) continue;
    bool z = lim.fail_safe();
    for (const float v : lim.max_speed_m_s()) z = z && v == 0.0f;
    zero.push_back(z);
  }
  ASSERT_GE(zero.size(), kLast) << json;
  std::size_t late = 0, late_zero = 0;
  for (std::size_t i = zero.size() - kLast; i < zero.size(); ++i) {
    ++late;
    late_zero += zero[i] ? 1 : 0;
  }
  EXPECT_EQ(late_zero, late) << json;
}

TEST(FlyCli, ALaserThatIsNotThereExits5AndBadConfigsExit4) {
  const std::string cfg = write_config("nolaser", "scip+tcp://127.0.0.1:1", "gpiod+sim://", 1.0, kDomainFaults);
  const CliRun r = test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --config '" + cfg + "' --out '" +
                                     tmpdir() + "/nolaser'");
  EXPECT_EQ(r.code, cli::kExitDevice) << r.out;
  EXPECT_NE(r.out.find("127.0.0.1:1"), std::string::npos) << r.out;
  // A gpiochip that is not there (this machine has none).
  const std::string chip = write_config("nochip", "scip+tcp://127.0.0.1:1", "gpiod://gpiochip9?a=1&b=2", 1.0, kDomainFaults);
  const CliRun c = test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --config '" + chip + "' --out '" +
                                     tmpdir() + "/nochip'");
  EXPECT_EQ(c.code, cli::kExitDevice) << c.out;
  EXPECT_NE(c.out.find("gpiochip9"), std::string::npos) << c.out;
  // Config errors name the key.
  const std::string bad = tmpdir() + "/bad.yaml";
  std::ofstream(bad) << "fly:\n  laser: ftp://x\n";
  const CliRun b = test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --config '" + bad + "'");
  EXPECT_EQ(b.code, cli::kExitConfig) << b.out;
  EXPECT_NE(b.out.find("fly.laser"), std::string::npos) << b.out;
  std::ofstream(bad) << "fly:\n  replay_topics: [rt/nope]\n  replay: x.mcap\n";
  const CliRun t = test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --config '" + bad + "'");
  EXPECT_EQ(t.code, cli::kExitConfig) << t.out;
  EXPECT_NE(t.out.find("rt/nope"), std::string::npos) << t.out;
  EXPECT_EQ(test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly").code, cli::kExitUsage);
  EXPECT_EQ(test::run_command(std::string(RIVERMAP_CLI_PATH) + " fly --config x --duration -1").code, cli::kExitUsage);
}

}  // namespace
}  // namespace rivermap
