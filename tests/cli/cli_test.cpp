// End-to-end tests of the rivermap binary: the default mission's digest,
// and an exit code for each kind of bad input.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "tools/rivermap/cli.hpp"

namespace {

std::string tmpdir() {
  static const std::string dir = [] {
    const char* base = std::getenv("TMPDIR");
    std::string d = std::string(base != nullptr ? base : "/tmp") + "/rivermap_cli_test_" + std::to_string(::getpid());
    std::string cmd = "mkdir -p '" + d + "'";
    EXPECT_EQ(std::system(cmd.c_str()), 0);
    return d;
  }();
  return dir;
}

struct CliRun {
  int code;
  std::string out;
};

// Runs the CLI with RIVERMAP_CACHE_DIR inside the test's temp dir, DDS off
// unless asked; captures stdout+stderr.
CliRun rivermap(const std::string& args) {
  const std::string cmd = "RIVERMAP_CACHE_DIR='" + tmpdir() + "/cache' " RIVERMAP_CLI_PATH " " + args + " 2>&1";
  FILE* p = popen(cmd.c_str(), "r");
  EXPECT_NE(p, nullptr);
  std::string out;
  std::array<char, 4096> buf{};
  while (p != nullptr && std::fgets(buf.data(), buf.size(), p) != nullptr) out += buf.data();
  const int status = p != nullptr ? pclose(p) : -1;
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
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

TEST(Cli, DefaultMissionDigestIsTheSameOnEveryRunAndOverDds) {
  const CliRun a = rivermap("run --out '" + tmpdir() + "/a' --no-dds");
  ASSERT_EQ(a.code, 0) << a.out;
  const CliRun b = rivermap("run --out '" + tmpdir() + "/b'");  // outputs also published on loopback DDS
  ASSERT_EQ(b.code, 0) << b.out;
  ASSERT_EQ(last_line(a.out).rfind("digest: ", 0), 0u) << a.out;
  EXPECT_EQ(last_line(a.out).size(), std::string("digest: ").size() + 64);
  EXPECT_EQ(last_line(a.out), last_line(b.out));
  // summary.json carries the same digest; the watchdog saw the GPS outage.
  std::ifstream f(tmpdir() + "/a/summary.json");
  const std::string json((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  EXPECT_NE(json.find("\"digest\": \"" + last_line(a.out).substr(8) + "\""), std::string::npos) << json;
  EXPECT_NE(json.find("\"last_fault\": \"gps\""), std::string::npos) << json;
  // The outputs file opens and lists the health topic.
  const CliRun info = rivermap("info '" + tmpdir() + "/a/outputs.mcap'");
  ASSERT_EQ(info.code, 0) << info.out;
  EXPECT_NE(info.out.find("rt/system/health"), std::string::npos) << info.out;
}

TEST(Cli, InfoShowsEverySensorAtItsRate) {
  const CliRun run = rivermap("run --out '" + tmpdir() + "/c' --no-dds");
  ASSERT_EQ(run.code, 0) << run.out;
  const std::string mission = tmpdir() + "/cache/default-mission-demo-v2-seed20121.mcap";
  const CliRun info = rivermap("info '" + mission + "'");
  ASSERT_EQ(info.code, 0) << info.out;
  EXPECT_NE(info.out.find("rt/sensors/laser_scan"), std::string::npos);
  EXPECT_NE(info.out.find("40.00"), std::string::npos) << info.out;   // laser
  EXPECT_NE(info.out.find("100.00"), std::string::npos) << info.out;  // IMU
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
  ASSERT_EQ(rivermap("run --out '" + tmpdir() + "/d' --no-dds").code, 0);
  const std::string mission = tmpdir() + "/cache/default-mission-demo-v2-seed20121.mcap";
  std::ifstream f(mission, std::ios::binary);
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
  const CliRun r = rivermap("run --config '" + tmpdir() + "/bad.yaml' --out '" + tmpdir() + "/f' --no-dds");
  EXPECT_EQ(r.code, rivermap::cli::kExitConfig) << r.out;
  EXPECT_NE(r.out.find("sensor_watchdog.imu_rate_hz"), std::string::npos) << r.out;
  write_file(tmpdir() + "/typo.yaml", "sensor_watchdg:\n  imu_rate_hz: 100\n");
  const CliRun t = rivermap("run --config '" + tmpdir() + "/typo.yaml' --out '" + tmpdir() + "/g' --no-dds");
  EXPECT_EQ(t.code, rivermap::cli::kExitConfig) << t.out;
  EXPECT_NE(t.out.find("sensor_watchdg"), std::string::npos) << t.out;
  const CliRun m = rivermap("run --config '" + tmpdir() + "/none.yaml' --no-dds");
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
  for (const char* cmd : {"run", "info", "record"}) {
    const CliRun h = rivermap(std::string(cmd) + " --help");
    EXPECT_EQ(h.code, 0) << cmd;
    EXPECT_NE(h.out.find("usage: rivermap"), std::string::npos) << cmd;
  }
}

TEST(Cli, RealtimeRunsTheModulesOnTheirThreadsOverDds) {
  const CliRun r = rivermap("run --realtime --out '" + tmpdir() + "/rt'");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("mode:     realtime (not deterministic)"), std::string::npos) << r.out;
  std::ifstream f(tmpdir() + "/rt/summary.json");
  const std::string json((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  EXPECT_NE(json.find("\"mode\": \"realtime\""), std::string::npos) << json;
  // Every IMU, laser, encoder, GPS and altimeter message reached the watchdog
  // through DDS: 2000 + 800 + 1600 + 26 + 400 = 4826, plus its 10 Hz checks.
  EXPECT_NE(json.find("\"inputs_delivered\": 4826"), std::string::npos) << json;
  EXPECT_NE(json.find("rt/system/health"), std::string::npos) << json;
  const std::string key = "\"sensor_watchdog\", \"state\": \"stopped\", \"steps\": ";
  const std::size_t at = json.find(key);
  ASSERT_NE(at, std::string::npos) << json;
  const long module_steps = std::stol(json.substr(at + key.size()));
  // One step per message plus ~215 checks at 10 Hz over 21.5 s; best-effort
  // sensor topics may lose a few samples on a loaded machine (sanitizers).
  EXPECT_GE(module_steps, 4826 * 98 / 100) << "one step per message plus the 10 Hz checks";
  EXPECT_LE(module_steps, 4826 + 220);
  EXPECT_EQ(rivermap("run --realtime --no-dds").code, rivermap::cli::kExitUsage);
  EXPECT_EQ(rivermap("run --realtime --speed 2").code, rivermap::cli::kExitUsage);
}

TEST(Cli, RecordCapturesLiveTopicsFromARun) {
  // A bounded recorder in the background, then a paced replay publishing on DDS.
  const std::string rec = tmpdir() + "/live.mcap";
  ASSERT_EQ(rivermap("run --out '" + tmpdir() + "/h' --no-dds").code, 0);  // mission cached
  const std::string cmd = "RIVERMAP_CACHE_DIR='" + tmpdir() + "/cache' " RIVERMAP_CLI_PATH
                          " record --topic rt/system/health --duration 8 --out '" + rec + "' >/dev/null 2>&1 &";
  ASSERT_EQ(std::system(cmd.c_str()), 0);
  ::sleep(2);  // let the recorder discover
  const CliRun r = rivermap("run --speed 10 --out '" + tmpdir() + "/i'");
  ASSERT_EQ(r.code, 0) << r.out;
  ::sleep(7);  // the recorder stops itself at 8 s
  const CliRun info = rivermap("info '" + rec + "'");
  ASSERT_EQ(info.code, 0) << info.out;
  EXPECT_NE(info.out.find("rt/system/health"), std::string::npos) << info.out;
}

}  // namespace
