// `rivermap report` end to end: `rivermap run` on the 20 s fixture mission,
// then the report of that run; its exit codes; and the page as a browser
// renders it (headless Chromium, skipped when it is not installed).
#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "tests/cli/cli_support.hpp"

namespace {

using rivermap::test::CliRun;

const std::string kMission = RIVERMAP_TEST_MISSION;
// The run is shared by the tests of this binary (each ctest test is its own
// process): made once under a lock, reused while the binary and the mission
// are unchanged.
const std::string kSharedRun = RIVERMAP_REPORT_TEST_DIR;

std::string tmpdir() {
  static const std::string dir = rivermap::test::temp_dir("report_cli");
  return dir;
}

CliRun rivermap(const std::string& args) {
  return rivermap::test::run_command(std::string(RIVERMAP_CLI_PATH) + " " + args);
}

bool exists(const std::string& p) {
  struct stat st {};
  return ::stat(p.c_str(), &st) == 0;
}

using rivermap::test::slurp;

std::string shared_run() { return rivermap::test::shared_mission_run(kSharedRun, RIVERMAP_CLI_PATH, kMission); }

// The relative src="..." of every <img>.
std::vector<std::string> image_sources(const std::string& html) {
  // A plain scan: std::regex trips GCC 12's -Wmaybe-uninitialized at -O1 (the sanitizer presets).
  std::vector<std::string> out;
  const std::string open = "<img src=\"";
  for (std::size_t at = html.find(open); at != std::string::npos; at = html.find(open, at)) {
    at += open.size();
    const std::size_t end = html.find('"', at);
    if (end == std::string::npos) break;
    out.push_back(html.substr(at, end - at));
    at = end;
  }
  return out;
}

TEST(ReportCli, RunThenReportReferencesFilesThatExist) {
  const std::string run = shared_run();
  ASSERT_FALSE(run.empty());
  const std::string out = tmpdir() + "/report";
  const CliRun r = rivermap("report '" + run + "' --out '" + out + "'");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("wrote " + out + "/report.html"), std::string::npos) << r.out;
  const std::string html = slurp(out + "/report.html");
  ASSERT_FALSE(html.empty());
  for (const char* id : {"trajectory", "river_map", "cloud", "width", "canopy", "safe_velocity", "modules"}) {
    EXPECT_NE(html.find(std::string("<section id=\"") + id + "\""), std::string::npos) << id;
  }
  const std::vector<std::string> srcs = image_sources(html);
  // The fixture has ground truth, a laser and a camera: the figures we draw
  // are always there, and every reference resolves next to report.html.
  for (const char* drawn : {"trajectory.png", "safe_velocity.png"}) {
    EXPECT_NE(std::find(srcs.begin(), srcs.end(), drawn), srcs.end()) << drawn << "\n" << html;
  }
  for (const std::string& s : srcs) {
    EXPECT_EQ(s.find('/'), std::string::npos) << s;  // relative, next to the page
    EXPECT_TRUE(exists(out + "/" + s)) << s;
    const cv::Mat img = cv::imread(out + "/" + s);
    EXPECT_FALSE(img.empty()) << s;
  }
  // Products the run made are shown, those it did not are explained.
  for (const char* product : {"river_map.png", "width.png", "canopy_height.png", "clearance.png"}) {
    const bool made = exists(run + "/products/" + product);
    EXPECT_EQ(std::find(srcs.begin(), srcs.end(), product) != srcs.end(), made) << product;
    EXPECT_EQ(html.find(std::string("not produced: ") + product) != std::string::npos, !made) << product;
  }
  EXPECT_EQ(std::find(srcs.begin(), srcs.end(), "cloud_top.png") != srcs.end(), exists(run + "/products/cloud.ply"));
  // The header and the module table come from summary.json.
  const std::string summary = slurp(run + "/summary.json");
  const std::size_t d = summary.find("\"digest\": \"");
  ASSERT_NE(d, std::string::npos);
  EXPECT_NE(html.find(summary.substr(d + 11, 64)), std::string::npos);
  EXPECT_NE(html.find(kMission), std::string::npos);
  EXPECT_NE(html.find("<td>state_estimator</td>"), std::string::npos);
  EXPECT_EQ(html.find("<script"), std::string::npos);
  // No temporary left behind.
  const CliRun ls = rivermap::test::run_command("ls -A '" + out + "'");
  EXPECT_EQ(ls.out.find(".tmp"), std::string::npos) << ls.out;
}

TEST(ReportCli, ExitCodes) {
  const CliRun help = rivermap("report --help");
  EXPECT_EQ(help.code, 0);
  EXPECT_NE(help.out.find("usage: rivermap report"), std::string::npos);
  EXPECT_EQ(rivermap("report").code, 2);
  EXPECT_EQ(rivermap("report '" + tmpdir() + "' --bogus x").code, 2);
  EXPECT_EQ(rivermap("report '" + tmpdir() + "'").code, 2);  // no --out

  const CliRun none = rivermap("report '" + tmpdir() + "/nope' --out '" + tmpdir() + "/o1'");
  EXPECT_EQ(none.code, 3) << none.out;
  EXPECT_NE(none.out.find(tmpdir() + "/nope"), std::string::npos) << none.out;
  const std::string empty = tmpdir() + "/empty_run";
  ASSERT_EQ(std::system(("mkdir -p '" + empty + "'").c_str()), 0);
  const CliRun no_summary = rivermap("report '" + empty + "' --out '" + tmpdir() + "/o2'");
  EXPECT_EQ(no_summary.code, 3) << no_summary.out;
  EXPECT_NE(no_summary.out.find(empty + "/summary.json"), std::string::npos) << no_summary.out;

  // An unwritable --out (a file where its parent directory should be: root
  // is refused too): exit 1, the path named, no report.html.
  const std::string run = tmpdir() + "/tiny_run";
  ASSERT_EQ(std::system(("mkdir -p '" + run + "'").c_str()), 0);
  std::ofstream(run + "/summary.json") << R"({"input": "/nowhere.mcap", "mission_start_ns": 0, "mission_end_ns": 5000000000,
    "modules": [], "deadline_misses": 0, "digest": "d"})";
  std::ofstream(tmpdir() + "/blocker") << "file";
  const CliRun blocked = rivermap("report '" + run + "' --out '" + tmpdir() + "/blocker/report'");
  EXPECT_EQ(blocked.code, 1) << blocked.out;
  EXPECT_NE(blocked.out.find(tmpdir() + "/blocker"), std::string::npos) << blocked.out;
  EXPECT_FALSE(exists(tmpdir() + "/blocker/report/report.html"));
  // The same run dir with a writable --out: a report of "not produced" lines.
  const CliRun ok = rivermap("report '" + run + "' --out '" + tmpdir() + "/o3'");
  EXPECT_EQ(ok.code, 0) << ok.out;
  EXPECT_NE(slurp(tmpdir() + "/o3/report.html").find("not produced: river_map.png"), std::string::npos);
}

TEST(ReportCli, RendersInHeadlessChromium) {
  if (std::system("command -v chromium >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "chromium is not on PATH: the browser rendering of report.html is not checked";
  }
  const std::string run = shared_run();
  ASSERT_FALSE(run.empty());
  const std::string out = tmpdir() + "/browser";
  const CliRun r = rivermap("report '" + run + "' --out '" + out + "'");
  ASSERT_EQ(r.code, 0) << r.out;
  const std::string shot = tmpdir() + "/screenshot.png";
  // A private profile, and a hard time limit: a browser that hangs fails the test.
  const CliRun c = rivermap::test::run_command("timeout 90 chromium --headless --no-sandbox --disable-gpu "
                                               "--user-data-dir='" + tmpdir() + "/chromium_profile' --screenshot='" +
                                               shot + "' --window-size=1280,2400 'file://" + out + "/report.html'");
  ASSERT_EQ(c.code, 0) << c.out;
  ASSERT_TRUE(exists(shot)) << c.out;
  const cv::Mat img = cv::imread(shot, cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty()) << shot;
  EXPECT_EQ(img.cols, 1280);
  EXPECT_EQ(img.rows, 2400);
  // Not one colour: the text, tables and figures rendered.
  cv::Scalar mean, stddev;
  cv::meanStdDev(img, mean, stddev);
  EXPECT_GT(stddev[0] + stddev[1] + stddev[2], 10.0) << "screenshot is (almost) uniform";
  std::vector<cv::Mat> ch;
  cv::split(img, ch);
  double lo = 0.0, hi = 0.0;
  cv::minMaxLoc(ch[1], &lo, &hi);
  EXPECT_LT(lo, hi);
}

}  // namespace
