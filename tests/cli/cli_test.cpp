// End-to-end tests of the rivermap binary: the default mission's digest,
// and an exit code for each kind of bad input.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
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

std::string last_line(const std::string& s) {
  std::size_t end = s.find_last_not_of('\n');
  std::size_t start = s.rfind('\n', end);
  return s.substr(start == std::string::npos ? 0 : start + 1, end - (start == std::string::npos ? 0 : start + 1) + 1);
}

void write_file(const std::string& path, const std::string& content) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f << content;
}

// The 20 s smoke slice the cli_mission_fixture test generated.
const std::string kMission = std::string("'") + RIVERMAP_TEST_MISSION + "'";

bool has_default_mission(const std::string& dir) {
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind("default-mission-", 0) == 0 && name.size() > 5 && name.substr(name.size() - 5) == ".mcap") return true;
  }
  return false;
}

// The one test that generates the full default mission (smoke, fixed seed)
// on first use, and replays it twice. Its cache is shared by the build
// presets (RIVERMAP_SHARED_TEST_CACHE): the release run generates the
// mission, and the sanitizer presets, where rendering it would take many
// minutes, replay it (the 20 s fixture mission covers generation there).
TEST(Cli, DefaultMissionDigestIsTheSameOnEveryRunAndOverDds) {
  const std::string cache = RIVERMAP_SHARED_TEST_CACHE;
  const bool cached = has_default_mission(cache);
  std::set<std::string> before;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(cache, ec)) before.insert(e.path().filename().string());
  const CliRun a = rivermap("run --out '" + tmpdir() + "/a' --no-dds", cache);
  ASSERT_EQ(a.code, 0) << a.out;
  EXPECT_TRUE(has_default_mission(cache));
  // outputs also published on loopback DDS
  const CliRun b = rivermap("run --out '" + tmpdir() + "/b'", cache);
  ASSERT_EQ(b.code, 0) << b.out;
  ASSERT_EQ(last_line(a.out).rfind("digest: ", 0), 0u) << a.out;
  EXPECT_EQ(last_line(a.out).size(), std::string("digest: ").size() + 64);
  EXPECT_EQ(last_line(a.out), last_line(b.out));
  // It generates exactly when its file was not cached (an older version's
  // file may lie beside it in a developer's tree).
  const std::size_t gen = a.out.find("generating the default mission");
  if (gen == std::string::npos) {
    EXPECT_TRUE(cached) << a.out;
  } else {
    const std::size_t into = a.out.find(" into ", gen);
    ASSERT_NE(into, std::string::npos) << a.out;
    const std::string path = a.out.substr(into + 6, a.out.find('\n', into) - into - 6);
    EXPECT_EQ(path.rfind(cache, 0), 0u) << path;
    EXPECT_FALSE(before.count(std::filesystem::path(path).filename().string())) << path << " was cached already";
  }
  EXPECT_EQ(b.out.find("generating the default mission"), std::string::npos) << "the second run uses the cache";
  // summary.json carries the same digest.
  std::ifstream f(tmpdir() + "/a/summary.json");
  const std::string json((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  EXPECT_NE(json.find("\"digest\": \"" + last_line(a.out).substr(8) + "\""), std::string::npos) << json;
  // The outputs file opens and lists the health topic.
  const CliRun info = rivermap("info '" + tmpdir() + "/a/outputs.mcap'");
  ASSERT_EQ(info.code, 0) << info.out;
  EXPECT_NE(info.out.find("rt/system/health"), std::string::npos) << info.out;
}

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
  const CliRun r = rivermap("run '" + tmpdir() + "/nope.mcap' --no-dds");
  EXPECT_EQ(r.code, rivermap::cli::kExitInput);
  EXPECT_NE(r.out.find("nope.mcap"), std::string::npos) << r.out;
  const CliRun i = rivermap("info '" + tmpdir() + "/nope.mcap'");
  EXPECT_EQ(i.code, rivermap::cli::kExitInput);
}

TEST(Cli, CorruptFileIsAnInputError) {
  write_file(tmpdir() + "/garbage.mcap", "this is not an mcap file at all");
  const CliRun r = rivermap("run '" + tmpdir() + "/garbage.mcap' --no-dds");
  EXPECT_EQ(r.code, rivermap::cli::kExitInput) << r.out;
  EXPECT_NE(r.out.find("garbage.mcap"), std::string::npos) << r.out;
}

TEST(Cli, TruncatedFileReplaysWhatIsReadableAndExitsWithAnInputError) {
  std::ifstream f(RIVERMAP_TEST_MISSION, std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  ASSERT_GT(bytes.size(), 1000u);
  write_file(tmpdir() + "/cut.mcap", bytes.substr(0, bytes.size() / 2));
  const CliRun r = rivermap("run '" + tmpdir() + "/cut.mcap' --out '" + tmpdir() + "/e' --no-dds");
  EXPECT_EQ(r.code, rivermap::cli::kExitInput) << r.out;
  EXPECT_NE(r.out.find("damaged"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("digest: "), std::string::npos) << r.out;  // the readable half was replayed
}

TEST(Cli, BadConfigNamesTheKeyAndExitsWithAConfigError) {
  write_file(tmpdir() + "/bad.yaml", "sensor_watchdog:\n  imu_rate_hz: -3\n");
  const CliRun r = rivermap("run " + kMission + " --config '" + tmpdir() + "/bad.yaml' --out '" + tmpdir() + "/f' --no-dds");
  EXPECT_EQ(r.code, rivermap::cli::kExitConfig) << r.out;
  EXPECT_NE(r.out.find("sensor_watchdog.imu_rate_hz"), std::string::npos) << r.out;
  write_file(tmpdir() + "/typo.yaml", "sensor_watchdg:\n  imu_rate_hz: 100\n");
  const CliRun t = rivermap("run " + kMission + " --config '" + tmpdir() + "/typo.yaml' --out '" + tmpdir() + "/g' --no-dds");
  EXPECT_EQ(t.code, rivermap::cli::kExitConfig) << t.out;
  EXPECT_NE(t.out.find("sensor_watchdg"), std::string::npos) << t.out;
  const CliRun m = rivermap("run " + kMission + " --config '" + tmpdir() + "/none.yaml' --no-dds");
  EXPECT_EQ(m.code, rivermap::cli::kExitInput) << m.out;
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

long json_number(const std::string& json, const std::string& key) {
  const std::size_t at = json.find(key);
  if (at == std::string::npos) return -1;
  return std::stol(json.substr(at + key.size()));
}

std::string slurp(const std::string& path) {
  std::ifstream f(path);
  return std::string((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}

TEST(Cli, RealtimeRunsTheModulesOnTheirThreadsOverDds) {
  // What the deterministic replay delivers from this file is the reference.
  ASSERT_EQ(rivermap("run " + kMission + " --no-dds --out '" + tmpdir() + "/ref'").code, 0);
  const long expected = json_number(slurp(tmpdir() + "/ref/summary.json"), "\"inputs_delivered\": ");
  ASSERT_GT(expected, 4000);
  const CliRun r = rivermap("run " + kMission + " --realtime --out '" + tmpdir() + "/rt'");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("mode:     realtime (not deterministic)"), std::string::npos) << r.out;
  const std::string json = slurp(tmpdir() + "/rt/summary.json");
  EXPECT_NE(json.find("\"mode\": \"realtime\""), std::string::npos) << json;
  // The player put every input the watchdog consumes on DDS...
  EXPECT_EQ(json_number(json, "\"inputs_delivered\": "), expected) << json;
  EXPECT_NE(json.find("rt/system/health"), std::string::npos) << json;
  // ...and the watchdog, on its thread, stepped once per message it takes
  // (laser, encoder, IMU, GPS, altimeter) plus its 10 Hz checks over ~21.5 s,
  // as in the deterministic replay. Best-effort sensor topics may lose a few
  // samples on a loaded machine (sanitizers).
  const std::string watchdog = "\"sensor_watchdog\", \"state\": \"stopped\", \"steps\": ";
  const long ref_steps = json_number(slurp(tmpdir() + "/ref/summary.json"), watchdog);
  ASSERT_GT(ref_steps, 4000);
  const long steps = json_number(json, watchdog);
  EXPECT_GE(steps, ref_steps * 98 / 100) << json;
  EXPECT_LE(steps, ref_steps + 20) << json;
  EXPECT_EQ(rivermap("run --realtime --no-dds").code, rivermap::cli::kExitUsage);
  EXPECT_EQ(rivermap("run --realtime --speed 2").code, rivermap::cli::kExitUsage);
}

TEST(Cli, RecordCapturesLiveTopicsFromARun) {
  // A bounded recorder in the background, then a paced replay publishing on DDS.
  const std::string rec = tmpdir() + "/live.mcap";
  const std::string cmd = RIVERMAP_CLI_PATH " record --topic rt/system/health --duration 8 --out '" + rec +
                          "' >/dev/null 2>&1 &";
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  ::sleep(2);  // let the recorder discover
  const CliRun r = rivermap("run " + kMission + " --speed 10 --out '" + tmpdir() + "/i'");
  ASSERT_EQ(r.code, 0) << r.out;
  ::sleep(5);  // the recorder stops itself at 8 s
  const CliRun info = rivermap("info '" + rec + "'");
  ASSERT_EQ(info.code, 0) << info.out;
  EXPECT_NE(info.out.find("rt/system/health"), std::string::npos) << info.out;
}

}  // namespace
