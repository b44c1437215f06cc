// End-to-end tests of the rivermap binary on the 20 s fixture mission, and an
// exit code for each kind of bad input (the default mission:
// default_mission_test; the realtime runtime and the recorder: cli_threads_test).
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "tests/cli/cli_support.hpp"
#include "tools/rivermap/cli.hpp"

namespace {

std::string tmpdir() {
  static const std::string dir = rivermap::test::temp_dir("cli_test");
  return dir;
}

using rivermap::test::CliRun;

// Runs the CLI with RIVERMAP_CACHE_DIR inside the test's temp dir, DDS off
// unless asked; captures stdout+stderr.
CliRun rivermap(const std::string& args, const std::string& cache_dir = tmpdir() + "/cache") {
  return rivermap::test::run_command("RIVERMAP_CACHE_DIR='" + cache_dir + "' " RIVERMAP_CLI_PATH " " + args);
}

using rivermap::test::write_file;

// The 20 s smoke slice the cli_mission_fixture test generated.
const std::string kMission = std::string("'") + RIVERMAP_TEST_MISSION + "'";

// The line of `rivermap info` for a topic.
std::string info_line(const std::string& info, const std::string& topic) {
  const std::size_t at = info.find(topic + " ");
  if (at == std::string::npos) return {};
  return info.substr(at, info.find('\n', at) - at);
}

TEST(Cli, InfoShowsEverySensorAtItsRate) {
  const CliRun info = rivermap("info " + kMission);
  ASSERT_EQ(info.code, 0) << info.out;
  EXPECT_NE(info_line(info.out, "rt/sensors/laser_scan").find(" 40.00 "), std::string::npos) << info.out;
  EXPECT_NE(info_line(info.out, "rt/sensors/imu").find(" 100.00 "), std::string::npos) << info.out;
  // Two readings per scan, 18.75 ms apart: 1602 over 20.02 s = 79.98 Hz.
  EXPECT_NE(info_line(info.out, "rt/sensors/sweep_encoder").find(" 79.98 "), std::string::npos) << info.out;
  EXPECT_NE(info_line(info.out, "rt/sensors/altimeter").find(" 20.00 "), std::string::npos) << info.out;
  EXPECT_NE(info_line(info.out, "rt/sensors/gps").find(" 2.00 "), std::string::npos) << info.out;
  EXPECT_NE(info_line(info.out, "rt/gt/pose").find(" 200.00 "), std::string::npos) << info.out;
  EXPECT_FALSE(info_line(info.out, "rt/sensors/sync_pulse").empty()) << info.out;
  EXPECT_FALSE(info_line(info.out, "rt/gt/laser_mount").empty()) << info.out;
  // The fixture renders the camera at 1 Hz (--camera-rate 1), and the file says so.
  EXPECT_NE(info_line(info.out, "rt/sensors/stereo/image").find(" 1.00 "), std::string::npos) << info.out;
  EXPECT_NE(info_line(info.out, "rt/gt/river_mask").find(" 1.00 "), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("metadata:  rivermap.sim"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("camera_rate_hz: 1\n"), std::string::npos) << info.out;
  EXPECT_NE(info.out.find("below the Bumblebee2's 15 Hz"), std::string::npos) << info.out;
  // GPS outages under the canopy and at the bridge are counted.
  EXPECT_NE(info.out.find(" outages, longest "), std::string::npos) << info.out;
  EXPECT_FALSE(info_line(info.out, "rt/sensors/stereo/left/camera_info").empty()) << info.out;
  EXPECT_FALSE(info_line(info.out, "rt/gt/canopy_grid").empty()) << info.out;
}

TEST(Cli, MissingFileIsAnInputErrorNamingTheFile) {
  const CliRun r = rivermap("run --no-products '" + tmpdir() + "/nope.mcap' --no-dds");
  EXPECT_EQ(r.code, rivermap::cli::kExitInput);
  EXPECT_NE(r.out.find("nope.mcap"), std::string::npos) << r.out;
  const CliRun i = rivermap("info '" + tmpdir() + "/nope.mcap'");
  EXPECT_EQ(i.code, rivermap::cli::kExitInput);
}

TEST(Cli, CorruptFileIsAnInputError) {
  write_file(tmpdir() + "/garbage.mcap", "this is not an mcap file at all");
  const CliRun r = rivermap("run --no-products '" + tmpdir() + "/garbage.mcap' --no-dds");
  EXPECT_EQ(r.code, rivermap::cli::kExitInput) << r.out;
  EXPECT_NE(r.out.find("garbage.mcap"), std::string::npos) << r.out;
}

TEST(Cli, TruncatedFileReplaysWhatIsReadableAndExitsWithAnInputError) {
  std::ifstream f(RIVERMAP_TEST_MISSION, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  ASSERT_GT(bytes.size(), 1000u);
  write_file(tmpdir() + "/cut.mcap", bytes.substr(0, bytes.size() / 2));
  const CliRun r = rivermap("run --no-products '" + tmpdir() + "/cut.mcap' --out '" + tmpdir() + "/e' --no-dds");
  EXPECT_EQ(r.code, rivermap::cli::kExitInput) << r.out;
  EXPECT_NE(r.out.find("damaged"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("digest: "), std::string::npos) << r.out;  // the readable half was replayed
}

TEST(Cli, BadConfigNamesTheKeyAndExitsWithAConfigError) {
  write_file(tmpdir() + "/bad.yaml", "sensor_watchdog:\n  imu_rate_hz: -3\n");
  const CliRun r = rivermap("run --no-products " + kMission + " --config '" + tmpdir() + "/bad.yaml' --out '" + tmpdir() + "/f' --no-dds");
  EXPECT_EQ(r.code, rivermap::cli::kExitConfig) << r.out;
  EXPECT_NE(r.out.find("sensor_watchdog.imu_rate_hz"), std::string::npos) << r.out;
  write_file(tmpdir() + "/typo.yaml", "sensor_watchdg:\n  imu_rate_hz: 100\n");
  const CliRun t = rivermap("run --no-products " + kMission + " --config '" + tmpdir() + "/typo.yaml' --out '" + tmpdir() + "/g' --no-dds");
  EXPECT_EQ(t.code, rivermap::cli::kExitConfig) << t.out;
  EXPECT_NE(t.out.find("sensor_watchdg"), std::string::npos) << t.out;
  const CliRun m = rivermap("run --no-products " + kMission + " --config '" + tmpdir() + "/none.yaml' --no-dds");
  EXPECT_EQ(m.code, rivermap::cli::kExitInput) << m.out;
}

TEST(Cli, GraphModulesRunsOnlyTheListedModules) {
  // Only the watchdog: the summary lists it alone, and no module's outputs but its health.
  write_file(tmpdir() + "/graph.yaml", "graph:\n  modules: [sensor_watchdog]\n");
  const std::string dir = tmpdir() + "/graph";
  const CliRun r = rivermap("run --no-products " + kMission + " --config '" + tmpdir() + "/graph.yaml' --out '" + dir + "' --no-dds");
  ASSERT_EQ(r.code, 0) << r.out;
  std::ifstream f(dir + "/summary.json");
  const std::string summary((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  EXPECT_NE(summary.find("\"name\": \"sensor_watchdog\""), std::string::npos) << summary;
  for (const char* absent : {"laser_registration", "velocity_limits", "river_segmentation", "stereo_vo",
                             "state_estimator", "rt/estimation/pose", "rt/perception/registered_cloud"}) {
    EXPECT_EQ(summary.find(absent), std::string::npos) << absent << "\n" << summary;
  }
  // An unknown name is a config error naming it (and the modules there are).
  write_file(tmpdir() + "/graph_bad.yaml", "graph:\n  modules: [stereo_vo, warp_drive]\n");
  const CliRun u = rivermap("run --no-products " + kMission + " --config '" + tmpdir() + "/graph_bad.yaml' --out '" + dir +
                            "_bad' --no-dds");
  EXPECT_EQ(u.code, rivermap::cli::kExitConfig) << u.out;
  EXPECT_NE(u.out.find("warp_drive"), std::string::npos) << u.out;
  EXPECT_NE(u.out.find("state_estimator"), std::string::npos) << u.out;
  // So are an empty list, a name given twice and an unknown key of the section.
  for (const char* yaml : {"graph:\n  modules: []\n", "graph:\n  modules: [stereo_vo, stereo_vo]\n",
                           "graph:\n  modulez: [stereo_vo]\n"}) {
    write_file(tmpdir() + "/graph_bad.yaml", yaml);
    const CliRun e = rivermap("run --no-products " + kMission + " --config '" + tmpdir() + "/graph_bad.yaml' --out '" + dir +
                              "_bad' --no-dds");
    EXPECT_EQ(e.code, rivermap::cli::kExitConfig) << yaml << e.out;
    EXPECT_NE(e.out.find("graph.modul"), std::string::npos) << yaml << e.out;
  }
}

TEST(Cli, UsageErrors) {
  EXPECT_EQ(rivermap("").code, rivermap::cli::kExitUsage);
  EXPECT_EQ(rivermap("fly-to-the-moon").code, rivermap::cli::kExitUsage);
  EXPECT_EQ(rivermap("run --bogus").code, rivermap::cli::kExitUsage);
  EXPECT_EQ(rivermap("run --speed -1").code, rivermap::cli::kExitUsage);
  const CliRun unknown = rivermap("record --topic rt/not/a/topic --out x.mcap");
  EXPECT_EQ(unknown.code, rivermap::cli::kExitUsage);
  EXPECT_NE(unknown.out.find("rt/not/a/topic"), std::string::npos);
  EXPECT_EQ(rivermap("sim --mission nowhere --out x.mcap").code, rivermap::cli::kExitUsage);
  EXPECT_EQ(rivermap("sim --mission smoke").code, rivermap::cli::kExitUsage);
  EXPECT_EQ(rivermap("sim --mission smoke --seed -2 --out x.mcap").code, rivermap::cli::kExitUsage);
  for (const char* cmd : {"run", "info", "record", "sim"}) {
    const CliRun h = rivermap(std::string(cmd) + " --help");
    EXPECT_EQ(h.code, 0) << cmd;
    EXPECT_NE(h.out.find("usage: rivermap"), std::string::npos) << cmd;
  }
}

}  // namespace
