// End-to-end tests of `rivermap safe-velocity`: the Fig. 8 CSV against the
// library, option errors, the PNG.
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>
#include <string>
#include <vector>

#include "modules/velocity_limits/detection_confidence.hpp"
#include "tests/cli/cli_support.hpp"

namespace {

namespace vl = rivermap::velocity_limits;

struct CliRun {
  int code;
  std::string out;  // stdout only
  std::string all;  // stdout + stderr
};

CliRun run_cli(const std::string& args) {
  const std::string cmd = std::string(RIVERMAP_CLI_PATH " safe-velocity ") + args;
  const rivermap::test::CliRun out = rivermap::test::run_command(cmd, false);
  const rivermap::test::CliRun all = rivermap::test::run_command(cmd, true);
  EXPECT_EQ(out.code, all.code);
  return CliRun{out.code, out.out, all.out};
}

std::vector<std::string> lines(const std::string& s) {
  std::vector<std::string> out;
  std::istringstream in(s);
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}

TEST(SafeVelocityCli, CsvIsTheFig8TableOfTheLibrary) {
  const CliRun r = run_cli("--csv");
  ASSERT_EQ(r.code, 0) << r.all;
  const std::vector<std::string> rows = lines(r.out);
  ASSERT_EQ(rows.size(), 1u + 19u * 3u) << r.out;
  EXPECT_EQ(rows[0], "obstacle_length_m,max_range_m,max_velocity_mps");
  constexpr double kRanges_m[] = {10.0, 20.0, 30.0};
  for (std::size_t i = 1; i < rows.size(); ++i) {
    double l = 0, d = 0, v = 0;
    ASSERT_EQ(std::sscanf(rows[i].c_str(), "%lf,%lf,%lf", &l, &d, &v), 3) << rows[i];
    const std::size_t j = (i - 1) / 3;
    EXPECT_NEAR(l, 0.1 + 0.05 * static_cast<double>(j), 1e-9) << rows[i];
    EXPECT_EQ(d, kRanges_m[(i - 1) % 3]) << rows[i];
    vl::DetectionParams p;  // defaults are Fig. 8's
    p.obstacle_length_m = 0.1 + 0.05 * static_cast<double>(j);
    p.max_range_m = d;
    const double lib = vl::DetectionModel::create(p).value().safe_velocity().velocity_m_s;
    EXPECT_NEAR(v, lib, 1e-9) << rows[i];
  }
  // The last length is 1.0 exactly (inclusive end despite rounding).
  EXPECT_EQ(rows.back().rfind("1,30,", 0), 0u) << rows.back();
}

TEST(SafeVelocityCli, OptionsChangeTheModel) {
  const CliRun r = run_cli("--lengths 0.5 --ranges 10 --confidence 0.95 --cspace 0.5 --reaction 0.1 --accel 5 "
                           "--scan-rate 40 --sweep-rate 1 --csv");
  ASSERT_EQ(r.code, 0) << r.all;
  EXPECT_EQ(lines(r.out).at(1), "0.5,10,1.48");  // the hand-checked point of detection_confidence_test
  const CliRun harder = run_cli("--lengths 0.5 --ranges 10 --confidence 0.99 --csv");
  ASSERT_EQ(harder.code, 0) << harder.all;
  vl::DetectionParams p;
  p.obstacle_length_m = 0.5;
  p.max_range_m = 10.0;
  p.confidence = 0.99;
  char expect[64];
  std::snprintf(expect, sizeof expect, "0.5,10,%.2f", vl::DetectionModel::create(p).value().safe_velocity().velocity_m_s);
  EXPECT_EQ(lines(harder.out).at(1), expect);
  // The readable table names its columns.
  const CliRun table = run_cli("");
  ASSERT_EQ(table.code, 0) << table.all;
  EXPECT_NE(table.out.find("D0=30m"), std::string::npos) << table.out;
}

TEST(SafeVelocityCli, BadOptionsExit2NamingTheOption) {
  for (const char* bad : {"--confidence 1.5", "--confidence 0", "--accel -1", "--sweep-rate x", "--lengths 1:0.1:0.1",
                          "--ranges 10,,20", "--scan-rate", "--bogus"}) {
    const CliRun r = run_cli(bad);
    EXPECT_EQ(r.code, 2) << bad << "\n" << r.all;
    const std::string option = std::string(bad).substr(0, std::string(bad).find(' '));
    EXPECT_NE(r.all.find(option), std::string::npos) << bad << "\n" << r.all;
  }
}

TEST(SafeVelocityCli, PngIsWritten) {
  const char* base = std::getenv("TMPDIR");
  const std::string path = std::string(base != nullptr ? base : "/tmp") + "/rivermap_safe_velocity_test_" +
                           std::to_string(::getpid()) + "/fig8.png";
  const CliRun r = run_cli("--png '" + path + "'");
  ASSERT_EQ(r.code, 0) << r.all;
  struct stat st {};
  ASSERT_EQ(::stat(path.c_str(), &st), 0) << path;
  EXPECT_GT(st.st_size, 10'000) << "a plot, not an empty image";
  FILE* f = std::fopen(path.c_str(), "rb");
  ASSERT_NE(f, nullptr);
  std::array<unsigned char, 8> magic{};
  EXPECT_EQ(std::fread(magic.data(), 1, magic.size(), f), magic.size());
  std::fclose(f);
  EXPECT_EQ(magic[1], 'P');
  EXPECT_EQ(magic[2], 'N');
  EXPECT_EQ(magic[3], 'G');
  std::remove(path.c_str());
  // An unwritable path is a job failure, exit 1.
  const CliRun bad = run_cli("--png /proc/rivermap_no/fig8.png");
  EXPECT_EQ(bad.code, 1) << bad.all;
}

}  // namespace
