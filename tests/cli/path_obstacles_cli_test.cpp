// Issue 4's stopping-distance check end to end: a short simulator flight with
// thick branches by the flight path (`rivermap sim --path-obstacles`), the
// safety graph over it, and `rivermap eval` grading when each branch entered
// the map against when the vehicle came within stopping distance of it.
#include <gtest/gtest.h>

#include <cstdlib>
#include <string>

#include "tests/cli/cli_support.hpp"

namespace rivermap {
namespace {

using rivermap::test::CliRun;
using rivermap::test::json_number;

// Smoke, seed 7, the first 14 s: one path branch (from the bank to 1.03 m
// beside the path at x = 36 m), passed at 11.1 s at 4.12 m/s.
constexpr const char* kSimArgs = "sim --mission smoke --seed 7 --duration 14 --camera-rate 0.5 --path-obstacles";

CliRun rivermap_cli(const std::string& args, bool merge_stderr = true) {
  return rivermap::test::run_command(RIVERMAP_CLI_PATH " " + args, merge_stderr);
}

double json_double(const std::string& json, const std::string& key) {
  const std::size_t at = json.find("\"" + key + "\": ");
  if (at == std::string::npos) return -1.0;
  return std::strtod(json.c_str() + at + key.size() + 4, nullptr);
}

TEST(PathObstaclesCli, ABranchByThePathIsMappedBeforeTheVehicleIsWithinStoppingDistance) {
  const std::string dir = rivermap::test::temp_dir("path_obstacles_cli_test");
  const CliRun sim = rivermap_cli(std::string(kSimArgs) + " --out " + dir + "/po.mcap");
  ASSERT_EQ(sim.code, 0) << sim.out;
  EXPECT_NE(sim.out.find("path:      branches by the flight path: 1"), std::string::npos) << sim.out;
  rivermap::test::write_file(dir + "/safety.yaml",
                             "graph:\n  modules: [sensor_watchdog, laser_registration, velocity_limits]\n");
  const CliRun run = rivermap_cli("run " + dir + "/po.mcap --no-dds --no-products --config " + dir + "/safety.yaml --out " +
                                  dir + "/run");
  ASSERT_EQ(run.code, 0) << run.out;
  const CliRun ev = rivermap_cli("eval " + dir + "/run --json", /*merge_stderr=*/false);
  ASSERT_EQ(ev.code, 0) << ev.out;
  EXPECT_EQ(json_number(ev.out, "\"thin_obstacles_reached\": "), 1) << ev.out;
  EXPECT_EQ(json_number(ev.out, "\"thin_obstacles_mapped_in_time\": "), 1) << ev.out;
  EXPECT_GT(json_double(ev.out, "thin_obstacle_min_lead_s"), 2.0) << ev.out;  // 6.27 s when written
  EXPECT_EQ(json_number(ev.out, "\"limit_violations\": "), 0) << ev.out;
  EXPECT_GT(json_number(ev.out, "\"limit_messages\": "), 0) << ev.out;
  if (!HasFailure()) {  // 20 MB; kept when the test fails
    EXPECT_EQ(std::system(("rm -rf '" + dir + "'").c_str()), 0) << dir;
  }
}

}  // namespace
}  // namespace rivermap
