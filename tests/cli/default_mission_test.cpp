// The default mission end to end: `rivermap run` with no input generates the
// smoke mission (fixed seed) on first use, caches it, replays it, and uses
// the cache on the next run; and a replay's digest is the same with and
// without DDS (on the 20 s fixture mission: a second replay of the default
// mission took 84 s). Heavy: generating the mission renders ~500 stereo
// pairs, so the sanitizer presets skip it (the fixture mission covers
// generation and replay there, in cli_test).
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <set>
#include <string>

#include "tests/cli/cli_support.hpp"

namespace {

using rivermap::test::CliRun;

std::string tmpdir() {
  static const std::string dir = rivermap::test::temp_dir("default_mission_test");
  return dir;
}

CliRun rivermap(const std::string& args, const std::string& cache_dir) {
  return rivermap::test::run_command("RIVERMAP_CACHE_DIR='" + cache_dir + "' " RIVERMAP_CLI_PATH " " + args);
}

std::string last_line(const std::string& s) {
  std::size_t end = s.find_last_not_of('\n');
  std::size_t start = s.rfind('\n', end);
  return s.substr(start == std::string::npos ? 0 : start + 1, end - (start == std::string::npos ? 0 : start + 1) + 1);
}

bool has_default_mission(const std::string& dir) {
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind("default-mission-", 0) == 0 && name.size() > 5 && name.substr(name.size() - 5) == ".mcap") return true;
  }
  return false;
}

// Its cache is shared by the build presets (RIVERMAP_SHARED_TEST_CACHE), so
// a developer's debug build reuses what the release run generated.
TEST(Cli, DefaultMissionIsGeneratedOnceCachedAndReplayed) {
  const std::string cache = RIVERMAP_SHARED_TEST_CACHE;
  const bool cached = has_default_mission(cache);
  std::set<std::string> before;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(cache, ec)) before.insert(e.path().filename().string());
  const CliRun a = rivermap("run --no-products --out '" + tmpdir() + "/a' --no-dds", cache);
  ASSERT_EQ(a.code, 0) << a.out;
  EXPECT_TRUE(has_default_mission(cache));
  ASSERT_EQ(last_line(a.out).rfind("digest: ", 0), 0u) << a.out;
  EXPECT_EQ(last_line(a.out).size(), std::string("digest: ").size() + 64);
  // The second run finds the cached file. Only the watchdog runs: the whole
  // graph again would spend 84 s on what the first run showed.
  rivermap::test::write_file(tmpdir() + "/watchdog.yaml", "graph:\n  modules: [sensor_watchdog]\n");
  const CliRun b = rivermap("run --no-products --config '" + tmpdir() + "/watchdog.yaml' --out '" + tmpdir() + "/b'", cache);
  ASSERT_EQ(b.code, 0) << b.out;
  ASSERT_EQ(last_line(b.out).rfind("digest: ", 0), 0u) << b.out;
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
  const CliRun info = rivermap("info '" + tmpdir() + "/a/outputs.mcap'", cache);
  ASSERT_EQ(info.code, 0) << info.out;
  EXPECT_NE(info.out.find("rt/system/health"), std::string::npos) << info.out;
}

// Publishing the outputs on loopback DDS changes nothing the modules compute.
TEST(Cli, DigestIsTheSameWithAndWithoutDds) {
  const std::string mission = std::string("'") + RIVERMAP_TEST_MISSION + "'";
  const std::string cache = tmpdir() + "/cache";
  const CliRun quiet = rivermap("run --no-products " + mission + " --no-dds --out '" + tmpdir() + "/quiet'", cache);
  ASSERT_EQ(quiet.code, 0) << quiet.out;
  const CliRun dds = rivermap("run --no-products " + mission + " --out '" + tmpdir() + "/dds'", cache);
  ASSERT_EQ(dds.code, 0) << dds.out;
  ASSERT_EQ(last_line(quiet.out).rfind("digest: ", 0), 0u) << quiet.out;
  EXPECT_EQ(last_line(quiet.out), last_line(dds.out));
}

}  // namespace
