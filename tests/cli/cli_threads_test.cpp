// The CLI's threaded paths on the 20 s fixture mission: the realtime runtime
// (every module on its thread, DDS in between) and the live recorder, label
// `threads`: release and asan-ubsan run them, the tsan build leaves the CLI
// out (NO_TSAN, tests/CMakeLists.txt). The deterministic runs are in cli_test.
#include <gtest/gtest.h>

#include <string>

#include "tests/cli/cli_support.hpp"
#include "tools/rivermap/cli.hpp"

namespace {

using rivermap::test::CliRun;
using rivermap::test::json_number;
using rivermap::test::slurp;
using rivermap::test::write_file;

std::string tmpdir() {
  static const std::string dir = rivermap::test::temp_dir("cli_threads_test");
  return dir;
}

CliRun rivermap(const std::string& args) {
  return rivermap::test::run_command("RIVERMAP_CACHE_DIR='" + tmpdir() + "/cache' " RIVERMAP_CLI_PATH " " + args);
}

// The 20 s smoke slice the cli_mission_fixture test generated.
const std::string kMission = std::string("'") + RIVERMAP_TEST_MISSION + "'";

TEST(Cli, RealtimeRunsTheModulesOnTheirThreadsOverDds) {
  // What the deterministic replay delivers from this file is the reference.
  ASSERT_EQ(rivermap("run --no-products " + kMission + " --no-dds --out '" + tmpdir() + "/ref'").code, 0);
  const long expected = json_number(slurp(tmpdir() + "/ref/summary.json"), "\"inputs_delivered\": ");
  ASSERT_GT(expected, 4000);
  const CliRun r = rivermap("run --no-products " + kMission + " --realtime --out '" + tmpdir() + "/rt' --timing '" +
                            tmpdir() + "/rt-timing.json'");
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
  // On a loaded machine (a sanitizer; other tests or a render on the two
  // cores) the watchdog's thread falls behind at 1x and its bounded queue
  // drops: every message is still accounted for, as a step or a counted drop.
  const long dropped = json_number(json.substr(json.find(watchdog)), "\"dropped\": ");
  ASSERT_GE(dropped, 0) << json;
  // A late 10 Hz check runs once and skips the ticks it was late past (an
  // asan-ubsan run stepped 4740 times, dropped 195 and had skipped ticks
  // unaccounted for: 4935 of 5046).
  const long skipped = json_number(json.substr(json.find(watchdog)), "\"ticks_skipped\": ");
  ASSERT_GE(skipped, 0) << json;
  const long accounted = steps + dropped + skipped;
#ifndef RIVERMAP_SLOW_TESTS
  EXPECT_LE(dropped, ref_steps / 10) << json;  // release: the queue keeps up but for a burst
#endif
  EXPECT_GE(accounted, ref_steps * 98 / 100) << json;
  EXPECT_LE(accounted, ref_steps * 102 / 100) << json;
  EXPECT_EQ(rivermap("run --realtime --no-dds").code, rivermap::cli::kExitUsage);
  EXPECT_EQ(rivermap("run --realtime --speed 2").code, rivermap::cli::kExitUsage);

  // The timing report: the file, the same object in summary.json, and the
  // latency lines printed.
  const std::string timing = slurp(tmpdir() + "/rt-timing.json");
  ASSERT_FALSE(timing.empty());
  EXPECT_NE(json.find("\"timing\": {"), std::string::npos) << json;
  for (const char* name : {"sensor_watchdog", "laser_registration", "velocity_limits", "stereo_vo", "state_estimator",
                           "river_map"}) {
    EXPECT_NE(timing.find(std::string("{\"name\": \"") + name + "\""), std::string::npos) << name << "\n" << timing;
  }
  // Scan in, limits out: every limits message was stamped from its scan, and
  // its latency quantiles are ordered and positive.
  const std::size_t limits = timing.find("{\"topic\": \"rt/safety/velocity_limits\"");
  ASSERT_NE(limits, std::string::npos) << timing;
  const std::string entry = timing.substr(limits, timing.find('}', timing.find("\"latency_ns\"", limits)) - limits);
  EXPECT_GT(json_number(entry, "\"count\": "), 100) << entry;
  EXPECT_EQ(json_number(entry, "\"unstamped\": "), 0) << entry;
  const long p50 = json_number(entry, "\"p50\": "), p99 = json_number(entry, "\"p99\": "),
             max = json_number(entry, "\"max\": ");
  EXPECT_GT(p50, 0) << entry;
  EXPECT_LE(p50, p99) << entry;
  EXPECT_LE(p99, max) << entry;
  EXPECT_GT(std::stod(timing.substr(timing.find("\"process_cpu_per_mission_s\": ") + 29)), 0.0) << timing;
  EXPECT_NE(r.out.find("latency:  velocity_limits"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("core-s per mission-second"), std::string::npos) << r.out;
  // Only a flight run is timed.
  EXPECT_EQ(rivermap("run " + kMission + " --timing '" + tmpdir() + "/x.json'").code, rivermap::cli::kExitUsage);
}

TEST(Cli, RecordCapturesLiveTopicsFromARun) {
  // A bounded recorder and a paced replay publishing on DDS, started together
  // in one shell that waits for both: the replay publishes for 10 s
  // (20 s of mission at 2x), and the recorder listens for 15 s from its start,
  // so its discovery (seconds under a sanitizer) cannot miss the whole replay.
  const std::string rec = tmpdir() + "/live.mcap";
  // The watchdog alone: its health is what is recorded, and the whole graph's
  // configure under a sanitizer on two cores took longer than the replay.
  write_file(tmpdir() + "/watchdog.yaml", "graph:\n  modules: [sensor_watchdog]\n");
  const std::string both = "RIVERMAP_CACHE_DIR='" + tmpdir() + "/cache' " RIVERMAP_CLI_PATH
                           " record --topic rt/system/health --duration 15 --out '" + rec + "' >'" + tmpdir() +
                           "/record.log' 2>&1 & rec=$!; RIVERMAP_CACHE_DIR='" + tmpdir() + "/cache' " RIVERMAP_CLI_PATH
                           " run --no-products " + kMission + " --config '" + tmpdir() + "/watchdog.yaml' --speed 2 --out '" +
                           tmpdir() + "/i'; run=$?; wait $rec; r=$?; [ $run -eq 0 ] && [ $r -eq 0 ]";
  const CliRun r = rivermap::test::run_command(both);
  ASSERT_EQ(r.code, 0) << r.out << rivermap::test::slurp(tmpdir() + "/record.log");
  const CliRun info = rivermap("info '" + rec + "'");
  ASSERT_EQ(info.code, 0) << info.out;
  EXPECT_NE(info.out.find("rt/system/health"), std::string::npos) << info.out;
}

}  // namespace
