// `rivermap run` writes the mission products; `rivermap products` rewrites
// them; the bad inputs of issue 8 (no GPS, no camera frames, an unwritable
// products directory) on the 20 s smoke slice of the cli_mission fixture.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "tests/cli/cli_support.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap {
namespace {

namespace fs = std::filesystem;
using test::CliRun;

const std::string kMission = std::string("'") + RIVERMAP_TEST_MISSION + "'";

std::string tmpdir() { return test::temp_dir("products"); }

CliRun rivermap(const std::string& args) { return test::run_command(std::string("'") + RIVERMAP_CLI_PATH + "' " + args); }

std::string read(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

const char* const kRiverFiles[] = {"river_map.png", "river_map.pgw", "river_map.geojson",
                                   "river_width.csv", "centerline.geojson", "width.png"};
const char* const kCanopyFiles[] = {"canopy_height.csv", "canopy_height.png", "clearance.png", "cloud.ply", "map.bt"};

// One full run shared by the tests and with report_cli_test (the replay takes most of the time).
const std::string& full_run() {
  static const std::string dir = test::shared_mission_run(RIVERMAP_SHARED_RUN_DIR, RIVERMAP_CLI_PATH, RIVERMAP_TEST_MISSION);
  return dir;
}

TEST(Products, ARunWritesEveryProductInWgs84FromTheFirstFix) {
  const std::string p = full_run() + "/products";
  for (const char* f : kRiverFiles) EXPECT_TRUE(fs::is_regular_file(p + "/" + f)) << f;
  for (const char* f : kCanopyFiles) EXPECT_TRUE(fs::is_regular_file(p + "/" + f)) << f;
  const std::string j = read(p + "/products.json");
  EXPECT_NE(j.find("\"crs\": \"WGS84\""), std::string::npos) << j;
  EXPECT_NE(j.find("\"latitude_deg\": 40.44"), std::string::npos) << j;  // the simulator's world origin
  EXPECT_EQ(j.find("not_produced"), std::string::npos) << j;
  const std::string geo = read(p + "/river_map.geojson");
  EXPECT_EQ(geo.find("\"local\""), std::string::npos);
  EXPECT_EQ(read(p + "/river_width.csv").rfind("station_m,width_m,width_sigma_m,east_m,north_m\n", 0), 0u);
  // No temporary is left beside the products.
  for (const fs::directory_entry& e : fs::directory_iterator(p)) {
    EXPECT_NE(e.path().filename().string()[0], '.') << e.path();
  }
  // eval grades the products (each figure has a value, not n/a).
  const CliRun e = rivermap("eval '" + full_run() + "' --json");
  ASSERT_EQ(e.code, 0) << e.out;
  for (const char* key : {"\"river_map_iou\"", "\"bank_error_m\"", "\"width_mae_m\"", "\"canopy_height_mae_m\"",
                          "\"clearance_mae_m\"", "\"river_map_memory_budget_pct\"", "\"canopy_map_memory_budget_pct\""}) {
    EXPECT_NE(e.out.find(key), std::string::npos) << key << "\n" << e.out;
  }
}

TEST(Products, WithoutAGpsFixTheProductsStayInTheLocalFrameAndSaySo) {
  // The run's own outputs.mcap holds no rt/sensors/gps: a recording without a fix.
  const std::string d = tmpdir() + "/nogps";
  fs::remove_all(d);
  fs::create_directories(d);
  fs::copy_file(full_run() + "/outputs.mcap", d + "/outputs.mcap");
  fs::copy_file(full_run() + "/summary.json", d + "/summary.json");
  fs::copy(full_run() + "/products", d + "/products");  // an earlier run's products, map.bt among them
  ASSERT_TRUE(fs::exists(d + "/products/map.bt"));
  const CliRun r = rivermap("products '" + d + "' --input '" + d + "/outputs.mcap' --no-octree");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("local ENU, no GPS fix"), std::string::npos) << r.out;
  const std::string j = read(d + "/products/products.json");
  EXPECT_NE(j.find("\"crs\": \"local\""), std::string::npos) << j;
  EXPECT_NE(j.find("\"anchor\": null"), std::string::npos) << j;
  EXPECT_NE(read(d + "/products/river_map.geojson").find("\"local\""), std::string::npos);
  EXPECT_FALSE(fs::exists(d + "/products/map.bt"));  // not made this time: the earlier one is gone
}

TEST(Products, WithoutCameraFramesThereIsNoRiverMapAndTheRunSaysWhy) {
  // The graph without the segmentation: river_map never gets a frame.
  const std::string d = tmpdir() + "/nocam";
  const std::string cfg = tmpdir() + "/nocam.yaml";
  std::ofstream(cfg) << "graph:\n  modules: [laser_registration, river_map, canopy_map]\n";
  const CliRun r = rivermap("run " + kMission + " --no-dds --config '" + cfg + "' --out '" + d + "'");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("no river map: no rt/maps/river_tile"), std::string::npos) << r.out;
  for (const char* f : kRiverFiles) EXPECT_FALSE(fs::exists(d + "/products/" + f)) << f;
  EXPECT_TRUE(fs::is_regular_file(d + "/products/canopy_height.csv"));
  const std::string j = read(d + "/products/products.json");
  EXPECT_NE(j.find("\"river\": {\"not_produced\""), std::string::npos) << j;
  const CliRun e = rivermap("eval '" + d + "'");
  EXPECT_NE(e.out.find("n/a (no products/river_width.csv)"), std::string::npos) << e.out;
}

TEST(Products, AnUnwritableProductsDirectoryIsAWriteErrorAndLeavesNoCompleteLookingFile) {
  const std::string d = tmpdir() + "/blocked";
  fs::remove_all(d);
  fs::create_directories(d);
  fs::copy_file(full_run() + "/outputs.mcap", d + "/outputs.mcap");
  fs::copy_file(full_run() + "/summary.json", d + "/summary.json");
  std::ofstream(d + "/products") << "a file where the directory should be\n";  // root ignores permissions; this it cannot
  const CliRun r = rivermap("products '" + d + "'");
  EXPECT_EQ(r.code, cli::kExitFailure) << r.out;
  EXPECT_NE(r.out.find("cannot create the products directory"), std::string::npos) << r.out;
  EXPECT_TRUE(fs::is_regular_file(d + "/products"));
}

TEST(Products, AMissingRunIsAnInputError) {
  const CliRun r = rivermap("products '" + tmpdir() + "/nope'");
  EXPECT_EQ(r.code, cli::kExitInput) << r.out;
  EXPECT_NE(r.out.find("summary.json"), std::string::npos) << r.out;
  EXPECT_EQ(rivermap("products").code, cli::kExitUsage);
  EXPECT_EQ(rivermap("run --no-products --bogus").code, cli::kExitUsage);
}

}  // namespace
}  // namespace rivermap
