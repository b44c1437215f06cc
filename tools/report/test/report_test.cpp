// The report's pieces against known answers: the PLY parser (round trip and
// rejections), the plot geometry, summary.json, CPU time, and the HTML of a
// hand-made run directory with and without products.
#include "tools/report/report.hpp"

#include <dirent.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "platform/record/recording.hpp"

namespace rivermap::report {
namespace {

std::string temp_dir(const std::string& tag) {
  std::string tmpl = ::testing::TempDir() + "report_" + tag + "_XXXXXX";
  std::vector<char> buf(tmpl.begin(), tmpl.end());
  buf.push_back('\0');
  const char* d = ::mkdtemp(buf.data());
  EXPECT_NE(d, nullptr) << tmpl;
  return d != nullptr ? std::string(d) : tmpl;
}

bool exists(const std::string& p) {
  struct stat st {};
  return ::stat(p.c_str(), &st) == 0;
}

void put(const std::string& path, const std::string& bytes) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f << bytes;
  ASSERT_TRUE(f.good()) << path;
}

std::string slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}

std::vector<std::string> list_dir(const std::string& dir) {
  std::vector<std::string> names;
  DIR* d = ::opendir(dir.c_str());
  if (d == nullptr) return names;
  while (const dirent* e = ::readdir(d)) {
    const std::string n = e->d_name;
    if (n != "." && n != "..") names.push_back(n);
  }
  ::closedir(d);
  return names;
}

constexpr const char* kPlyHeaderStart = "ply\nformat binary_little_endian 1.0\ncomment hand-made\n";
constexpr const char* kPlyProps =
    "property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n";

std::string ply_record(float x, float y, float z, std::uint8_t r, std::uint8_t g, std::uint8_t b) {
  std::string rec(3 * sizeof(float) + 3, '\0');
  const float xyz[3] = {x, y, z};
  std::memcpy(rec.data(), xyz, sizeof xyz);
  rec[12] = static_cast<char>(r);
  rec[13] = static_cast<char>(g);
  rec[14] = static_cast<char>(b);
  return rec;
}

// Three points: red at (0, 0, 1), green at (10, 0, 2), blue at (0, 5, 3).
std::string three_point_body() {
  return ply_record(0.0f, 0.0f, 1.0f, 255, 0, 0) + ply_record(10.0f, 0.0f, 2.0f, 0, 255, 0) +
         ply_record(0.0f, 5.0f, 3.0f, 0, 0, 255);
}

std::string ply(std::size_t declared, const std::string& body) {
  return std::string(kPlyHeaderStart) + "element vertex " + std::to_string(declared) + "\n" + kPlyProps +
         "end_header\n" + body;
}

TEST(ReportPly, ThreePointRoundTrip) {
  const std::string dir = temp_dir("ply");
  put(dir + "/c.ply", ply(3, three_point_body()));
  Result<std::vector<PlyPoint>> pts = read_ply(dir + "/c.ply");
  ASSERT_TRUE(pts) << pts.status().to_string();
  ASSERT_EQ(pts->size(), 3u);
  EXPECT_FLOAT_EQ((*pts)[1].x_m, 10.0f);
  EXPECT_FLOAT_EQ((*pts)[2].y_m, 5.0f);
  EXPECT_FLOAT_EQ((*pts)[2].z_m, 3.0f);
  EXPECT_EQ((*pts)[0].red, 255);
  EXPECT_EQ((*pts)[1].green, 255);
  EXPECT_EQ((*pts)[2].blue, 255);
  EXPECT_EQ((*pts)[0].blue, 0);
}

TEST(ReportPly, OtherTypesAndElementsAndNoColours) {
  // double coordinates, no colours, a scalar element after the vertices.
  std::string body;
  const double xyz[3] = {1.5, -2.5, 7.0};
  body.append(reinterpret_cast<const char*>(xyz), sizeof xyz);
  body += std::string(2, '\x01');  // two "face" records of one uchar each
  const std::string f = std::string(kPlyHeaderStart) +
                        "element vertex 1\nproperty double x\nproperty double y\nproperty double z\n"
                        "element face 2\nproperty uchar flag\nend_header\n" + body;
  Result<std::vector<PlyPoint>> pts = parse_ply(f);
  ASSERT_TRUE(pts) << pts.status().to_string();
  ASSERT_EQ(pts->size(), 1u);
  EXPECT_FLOAT_EQ((*pts)[0].y_m, -2.5f);
  EXPECT_EQ((*pts)[0].red, (*pts)[0].blue);  // grey without colours
}

TEST(ReportPly, RejectsTruncatedFile) {
  const std::string f = ply(3, three_point_body());
  Result<std::vector<PlyPoint>> pts = parse_ply(f.substr(0, f.size() - 5));
  ASSERT_FALSE(pts);
  EXPECT_EQ(pts.status().code(), ErrorCode::kTruncated);
  EXPECT_NE(pts.status().message().find("declares 3 records"), std::string::npos) << pts.status().message();
  // Cut inside the header.
  const Result<std::vector<PlyPoint>> cut = parse_ply(f.substr(0, 40));
  ASSERT_FALSE(cut);
  EXPECT_EQ(cut.status().code(), ErrorCode::kTruncated);
}

TEST(ReportPly, RejectsWrongCount) {
  const Result<std::vector<PlyPoint>> more = parse_ply(ply(4, three_point_body()));
  ASSERT_FALSE(more);
  EXPECT_EQ(more.status().code(), ErrorCode::kTruncated);
  const Result<std::vector<PlyPoint>> fewer = parse_ply(ply(2, three_point_body()));
  ASSERT_FALSE(fewer);
  EXPECT_EQ(fewer.status().code(), ErrorCode::kCorrupt);
  EXPECT_NE(fewer.status().message().find("15 bytes after"), std::string::npos) << fewer.status().message();
  // A count no file could hold is bounded by the size, not allocated.
  const Result<std::vector<PlyPoint>> huge = parse_ply(ply(18446744073709551615ull, three_point_body()));
  ASSERT_FALSE(huge);
  EXPECT_EQ(huge.status().code(), ErrorCode::kTruncated);
  const Result<std::vector<PlyPoint>> overflow =
      parse_ply(std::string(kPlyHeaderStart) + "element vertex 99999999999999999999999\n" + kPlyProps + "end_header\n");
  ASSERT_FALSE(overflow);
  EXPECT_EQ(overflow.status().code(), ErrorCode::kCorrupt);
}

TEST(ReportPly, RejectsAsciiAndOtherFormats) {
  const std::string ascii = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
                            "property float z\nend_header\n1 2 3\n";
  const Result<std::vector<PlyPoint>> a = parse_ply(ascii);
  ASSERT_FALSE(a);
  EXPECT_EQ(a.status().code(), ErrorCode::kUnsupported);
  EXPECT_NE(a.status().message().find("ascii"), std::string::npos);
  std::string big = ply(3, three_point_body());
  big.replace(big.find("binary_little_endian"), std::strlen("binary_little_endian"), "binary_big_endian");
  EXPECT_EQ(parse_ply(big).status().code(), ErrorCode::kUnsupported);
  EXPECT_EQ(parse_ply("not a ply\n").status().code(), ErrorCode::kCorrupt);
  EXPECT_EQ(parse_ply("").status().code(), ErrorCode::kCorrupt);
  // Lists, missing coordinates, no format line.
  EXPECT_EQ(parse_ply(std::string(kPlyHeaderStart) + "element face 0\nproperty list uchar int vertex_indices\nend_header\n")
                .status()
                .code(),
            ErrorCode::kUnsupported);
  EXPECT_FALSE(parse_ply(std::string(kPlyHeaderStart) + "element vertex 0\nproperty float x\nend_header\n"));
  EXPECT_FALSE(parse_ply("ply\nelement vertex 0\n" + std::string(kPlyProps) + "end_header\n"));
  // An empty cloud is well formed.
  const Result<std::vector<PlyPoint>> empty = parse_ply(ply(0, ""));
  ASSERT_TRUE(empty) << empty.status().to_string();
  EXPECT_TRUE(empty->empty());
}

TEST(ReportPlot, FrameMapsMetresToPixels) {
  // 10 m x 5 m into 100 x 100 px, equal aspect: 10 px/m, the y span centred.
  const PlotFrame f = PlotFrame::fit(0.0, 10.0, 0.0, 5.0, 0, 0, 100, 100, true);
  EXPECT_DOUBLE_EQ(f.units_per_px_x(), 0.1);
  EXPECT_DOUBLE_EQ(f.units_per_px_y(), 0.1);
  EXPECT_DOUBLE_EQ(f.px_x(0.0), 0.0);
  EXPECT_DOUBLE_EQ(f.px_x(10.0), 100.0);
  EXPECT_DOUBLE_EQ(f.px_y(0.0), 75.0);  // y up: 2.5 m of slack below
  EXPECT_DOUBLE_EQ(f.px_y(5.0), 25.0);
  // Without equal aspect each axis fills its side.
  const PlotFrame g = PlotFrame::fit(0.0, 10.0, 0.0, 5.0, 10, 20, 110, 70, false);
  EXPECT_DOUBLE_EQ(g.px_x(5.0), 60.0);
  EXPECT_DOUBLE_EQ(g.px_y(5.0), 20.0);
  EXPECT_DOUBLE_EQ(g.px_y(0.0), 70.0);
  // A single point still gets a frame.
  const PlotFrame h = PlotFrame::fit(3.0, 3.0, 4.0, 4.0, 0, 0, 10, 10, true);
  EXPECT_NEAR(h.px_x(3.0), 5.0, 1e-9);
  EXPECT_NEAR(h.px_y(4.0), 5.0, 1e-9);
}

TEST(ReportPlot, NiceTick) {
  EXPECT_DOUBLE_EQ(nice_tick(100.0, 8), 20.0);
  EXPECT_DOUBLE_EQ(nice_tick(1.0, 8), 0.2);
  EXPECT_DOUBLE_EQ(nice_tick(20.0, 8), 2.5);
  EXPECT_DOUBLE_EQ(nice_tick(40.0, 8), 5.0);
}

cv::Mat decode(const std::string& png) {
  return cv::imdecode(cv::Mat(1, static_cast<int>(png.size()), CV_8UC1, const_cast<char*>(png.data())), cv::IMREAD_COLOR);
}

TEST(ReportPlot, MarkerLandsOnItsMetreCoordinate) {
  Plot p;
  p.title = "t";
  p.x_label = "east [m]";
  p.y_label = "north [m]";
  p.equal_aspect = true;
  p.width_px = 400;
  p.height_px = 300;
  // Two markers far apart; the one at (80, 40) m is not under the legend.
  p.series.push_back({"fixes", {{0.0, 0.0}, {80.0, 40.0}}, {10, 200, 30}, true});
  PlotFrame f;
  Result<std::string> png = render_plot_png(p, &f);
  ASSERT_TRUE(png) << png.status().to_string();
  const cv::Mat img = decode(*png);
  ASSERT_EQ(img.cols, 400);
  ASSERT_EQ(img.rows, 300);
  const cv::Vec3b c = img.at<cv::Vec3b>(static_cast<int>(std::lround(f.px_y(40.0))), static_cast<int>(std::lround(f.px_x(80.0))));
  EXPECT_EQ(c, cv::Vec3b(10, 200, 30));
  // Equal aspect: one metre is as many pixels across as up.
  EXPECT_DOUBLE_EQ(f.units_per_px_x(), f.units_per_px_y());
  // A metre away from the marker (more than its radius) is not the marker.
  const double one_m_px = 1.0 / f.units_per_px_x();
  ASSERT_GT(one_m_px, 0.0);
  const cv::Vec3b off = img.at<cv::Vec3b>(static_cast<int>(std::lround(f.px_y(40.0) + 8)), static_cast<int>(std::lround(f.px_x(80.0))));
  EXPECT_NE(off, cv::Vec3b(10, 200, 30));
  Plot empty = p;
  empty.series.clear();
  EXPECT_FALSE(render_plot_png(empty));
}

TEST(ReportCloud, TopViewHighestPointWins) {
  Result<std::vector<PlyPoint>> pts = parse_ply(ply(3, three_point_body()));
  ASSERT_TRUE(pts);
  // A lower white point under the red one must not show.
  pts->push_back({0.0f, 0.0f, 0.5f, 255, 255, 255});
  PlotFrame f;
  Result<std::string> png = render_cloud_top_png(*pts, 201, &f);
  ASSERT_TRUE(png) << png.status().to_string();
  const cv::Mat img = decode(*png);
  ASSERT_EQ(img.cols, 201);  // 10 m east
  ASSERT_EQ(img.rows, 101);  // 5 m north
  EXPECT_EQ(img.at<cv::Vec3b>(100, 0), cv::Vec3b(0, 0, 255));   // red, BGR, at (0, 0) m: bottom left
  EXPECT_EQ(img.at<cv::Vec3b>(100, 200), cv::Vec3b(0, 255, 0)); // green at (10, 0) m
  EXPECT_EQ(img.at<cv::Vec3b>(0, 0), cv::Vec3b(255, 0, 0));     // blue at (0, 5) m: top left
  EXPECT_DOUBLE_EQ(f.px_x(10.0), 200.0);
  EXPECT_DOUBLE_EQ(f.px_y(5.0), 0.0);
  EXPECT_FALSE(render_cloud_top_png({}, 100));
}

constexpr const char* kSummary = R"({
  "mode": "replay",
  "input": "/data/mission \"a\".mcap",
  "mission_start_ns": 1000000000,
  "mission_end_ns": 21500000000,
  "output_topics": {"rt/estimation/pose": 3},
  "modules": [
    {"name": "stereo_vo", "state": "RUNNING", "steps": 100, "deadline_misses": 2, "faults": 1, "last_fault": "vo <lost>", "dropped": 0, "memory_used_bytes": 512, "memory_budget_bytes": 2048},
    {"name": "state_estimator", "state": "DEGRADED", "steps": 50, "deadline_misses": 0, "faults": 0, "last_fault": "", "dropped": 3, "memory_used_bytes": 0, "memory_budget_bytes": 0}
  ],
  "notes": [],
  "deadline_misses": 2,
  "digest": "abc123"
}
)";

TEST(ReportSummary, ParsesTheRunSummary) {
  Result<RunSummary> s = parse_summary(kSummary);
  ASSERT_TRUE(s) << s.status().to_string();
  EXPECT_EQ(s->input, "/data/mission \"a\".mcap");
  EXPECT_EQ(s->mission_start_ns, 1'000'000'000u);
  EXPECT_EQ(s->mission_end_ns, 21'500'000'000u);
  EXPECT_EQ(s->deadline_misses, 2u);
  EXPECT_EQ(s->digest, "abc123");
  ASSERT_EQ(s->modules.size(), 2u);
  EXPECT_EQ(s->modules[0].name, "stereo_vo");
  EXPECT_EQ(s->modules[0].last_fault, "vo <lost>");
  EXPECT_EQ(s->modules[0].memory_budget_bytes, 2048u);
  EXPECT_EQ(s->modules[1].dropped, 3u);
  EXPECT_FALSE(parse_summary("{\"input\": \"x\""));
  EXPECT_FALSE(parse_summary("{\"digest\": \"x\"}"));
  EXPECT_FALSE(parse_summary("{\"input\": \"x\", \"mission_end_ns\": -4}"));
  EXPECT_FALSE(parse_summary(std::string(100, '[') + std::string(100, ']')));
}

TEST(ReportSummary, ReadsTheFlightTimingLatencies) {
  const std::string with_timing = R"({"input": "x", "modules": [], "timing": {"mission_s": 2.000,
    "modules": [{"name": "velocity_limits", "thread": "rm_safety", "outputs": [
      {"topic": "rt/safety/velocity_limits", "count": 80, "unstamped": 0, "latency_ns": {"p50": 1200000, "p99": 4100000, "max": 5000000}},
      {"topic": "rt/safety/obstacles", "count": 0, "unstamped": 0, "latency_ns": {"p50": 0, "p99": 0, "max": 0}}]}],
    "process_cpu_per_mission_s": 0.612000}})";
  Result<RunSummary> s = parse_summary(with_timing);
  ASSERT_TRUE(s) << s.status().to_string();
  EXPECT_TRUE(s->has_timing);
  ASSERT_EQ(s->latencies.size(), 2u);
  EXPECT_EQ(s->latencies[0].module, "velocity_limits");
  EXPECT_EQ(s->latencies[0].topic, "rt/safety/velocity_limits");
  EXPECT_EQ(s->latencies[0].count, 80u);
  EXPECT_EQ(s->latencies[0].p50_ns, 1'200'000u);
  EXPECT_EQ(s->latencies[0].p99_ns, 4'100'000u);
  EXPECT_EQ(s->latencies[0].max_ns, 5'000'000u);
  EXPECT_EQ(s->process_cpu_per_mission_s, "0.612000");
  Result<RunSummary> replay = parse_summary(kSummary);
  ASSERT_TRUE(replay);
  EXPECT_FALSE(replay->has_timing);
  // A malformed timing object is named, not skipped.
  Result<RunSummary> bad = parse_summary(R"({"input": "x", "timing": {"modules": [{"name": "a", "outputs": [{"count": -1}]}]}})");
  ASSERT_FALSE(bad);
  EXPECT_NE(bad.status().message().find("\"a\""), std::string::npos) << bad.status().message();
  EXPECT_FALSE(parse_summary(R"({"input": "x", "timing": []})"));
}

TEST(ReportCpu, SumsMeanTimesStepsPerPeriod) {
  // Periods of 10 and 30 steps at 2 ms and 1 ms: 0.05 s; a restart counts anew.
  const std::vector<HealthSample> h = {{"a", 10, 2'000'000, 5'000'000},
                                       {"b", 4, 1'000'000, 1'000'000},
                                       {"a", 40, 1'000'000, 3'000'000},
                                       {"b", 2, 1'000'000, 7'000'000}};
  const auto cpu = accumulate_cpu(h);
  ASSERT_EQ(cpu.size(), 2u);
  EXPECT_EQ(cpu[0].first, "a");
  EXPECT_NEAR(cpu[0].second.cpu_time_s, 0.05, 1e-12);
  EXPECT_EQ(cpu[0].second.cycle_time_max_ns, 5'000'000u);
  EXPECT_EQ(cpu[0].second.messages, 2u);
  EXPECT_NEAR(cpu[1].second.cpu_time_s, 0.006, 1e-12);
  EXPECT_EQ(cpu[1].second.cycle_time_max_ns, 7'000'000u);
}

const char* const kSectionIds[] = {"trajectory", "river_map", "cloud", "width", "canopy", "safe_velocity", "modules"};

TEST(Report, WithoutProductsSaysWhyForEachSection) {
  const std::string run = temp_dir("bare");
  put(run + "/summary.json", kSummary);
  Result<Inputs> in = load({run, run + "/report", ""});
  ASSERT_TRUE(in) << in.status().to_string();
  const std::string html = render_html(*in);
  for (const char* id : kSectionIds) EXPECT_NE(html.find(std::string("<section id=\"") + id + "\""), std::string::npos) << id;
  EXPECT_NE(html.find("/data/mission &quot;a&quot;.mcap"), std::string::npos);
  EXPECT_NE(html.find("20.500 s"), std::string::npos);
  EXPECT_NE(html.find("abc123"), std::string::npos);
  EXPECT_NE(html.find("not produced: trajectory.png: nothing to plot"), std::string::npos) << html;
  EXPECT_NE(html.find("not produced: river_map.png: no outputs.mcap"), std::string::npos);
  EXPECT_NE(html.find("not produced: cloud.ply: no outputs.mcap"), std::string::npos);
  EXPECT_NE(html.find("not produced: width.png"), std::string::npos);
  EXPECT_NE(html.find("not produced: river_width.csv"), std::string::npos);
  EXPECT_NE(html.find("not produced: canopy_height.png"), std::string::npos);
  EXPECT_NE(html.find("not produced: clearance.png"), std::string::npos);
  // Safe velocity needs nothing from the run; modules come from summary.json.
  EXPECT_NE(html.find("<img src=\"safe_velocity.png\""), std::string::npos);
  EXPECT_EQ(html.find("<img src=\"trajectory.png\""), std::string::npos);
  EXPECT_NE(html.find("vo &lt;lost&gt;"), std::string::npos);
  EXPECT_NE(html.find("<td>25.0</td>"), std::string::npos);  // 512 of 2048 bytes
  EXPECT_NE(html.find("none in this run, so n/a"), std::string::npos);
  EXPECT_EQ(html.find("<script"), std::string::npos);
  EXPECT_EQ(html.find("http"), std::string::npos);

  Result<std::string> path = write(*in);
  ASSERT_TRUE(path) << path.status().to_string();
  EXPECT_EQ(*path, run + "/report/report.html");
  EXPECT_EQ(slurp(*path), html);
  const cv::Mat sv = cv::imread(run + "/report/safe_velocity.png");
  ASSERT_FALSE(sv.empty());
  EXPECT_EQ(sv.cols, 900);
  for (const std::string& n : list_dir(run + "/report")) EXPECT_EQ(n.find(".tmp"), std::string::npos) << n;
}

std::string png_of(int w, int h, cv::Scalar bgr) {
  std::vector<unsigned char> buf;
  EXPECT_TRUE(cv::imencode(".png", cv::Mat(h, w, CV_8UC3, bgr), buf));
  return std::string(buf.begin(), buf.end());
}

TEST(Report, WithProductsShowsThem) {
  const std::string run = temp_dir("products");
  put(run + "/summary.json", kSummary);
  ASSERT_EQ(::mkdir((run + "/products").c_str(), 0755), 0);
  put(run + "/products/river_map.png", png_of(20, 10, {255, 0, 0}));
  put(run + "/products/width.png", png_of(30, 10, {0, 0, 255}));
  put(run + "/products/canopy_height.png", "not a png at all");
  put(run + "/products/cloud.ply", ply(3, three_point_body()));
  put(run + "/products/river_width.csv",
      "station_m,width_m,width_sigma_m,east_m,north_m\n0,10,0.5,0,0\n5,unobserved,0,5,0\n10,14,0.5,10,0\n");
  Result<Inputs> in = load({run, run + "/out", ""});
  ASSERT_TRUE(in) << in.status().to_string();
  const std::string html = render_html(*in);
  EXPECT_NE(html.find("<img src=\"river_map.png\""), std::string::npos);
  EXPECT_NE(html.find("<img src=\"width.png\""), std::string::npos);
  EXPECT_NE(html.find("<img src=\"cloud_top.png\""), std::string::npos);
  EXPECT_NE(html.find("3 points of products/cloud.ply"), std::string::npos);
  EXPECT_NE(html.find("<td>3</td><td>1</td><td>10.00 / 12.00 / 14.00</td>"), std::string::npos) << html;
  EXPECT_NE(html.find("not produced: canopy_height.png: " + run + "/products/canopy_height.png is not a PNG file"),
            std::string::npos);
  EXPECT_NE(html.find("not produced: clearance.png"), std::string::npos);
  EXPECT_EQ(html.find("not produced: river_map.png"), std::string::npos);
  ASSERT_TRUE(write(*in));
  EXPECT_EQ(slurp(run + "/out/river_map.png"), slurp(run + "/products/river_map.png"));
  const cv::Mat top = cv::imread(run + "/out/cloud_top.png");
  ASSERT_FALSE(top.empty());
  EXPECT_EQ(top.cols, 1200);

  // A malformed cloud is named, not fatal.
  put(run + "/products/cloud.ply", ply(4, three_point_body()));
  Result<Inputs> bad = load({run, run + "/out", ""});
  ASSERT_TRUE(bad);
  EXPECT_NE(render_html(*bad).find("not produced: cloud_top.png: " + run + "/products/cloud.ply: PLY element"),
            std::string::npos);
}

TEST(Report, MissingRunDirOrSummaryIsNamed) {
  const std::string run = temp_dir("missing");
  Result<Inputs> none = load({run + "/nope", run + "/out", ""});
  ASSERT_FALSE(none);
  EXPECT_EQ(none.status().code(), ErrorCode::kNotFound);
  EXPECT_NE(none.status().message().find(run + "/nope"), std::string::npos);
  Result<Inputs> no_summary = load({run, run + "/out", ""});
  ASSERT_FALSE(no_summary);
  EXPECT_EQ(no_summary.status().code(), ErrorCode::kNotFound);
  EXPECT_NE(no_summary.status().message().find(run + "/summary.json"), std::string::npos);
  put(run + "/summary.json", "{not json");
  Result<Inputs> corrupt = load({run, run + "/out", ""});
  ASSERT_FALSE(corrupt);
  EXPECT_EQ(corrupt.status().code(), ErrorCode::kCorrupt);
}

TEST(Report, UnwritableOutputIsAnErrorAndLeavesNoReport) {
  const std::string run = temp_dir("unwritable");
  put(run + "/summary.json", kSummary);
  put(run + "/blocker", "a file where a directory should be");
  // A regular file as a parent stops even root.
  Result<Inputs> in = load({run, run + "/blocker/report", ""});
  ASSERT_TRUE(in);
  Result<std::string> r = write(*in);
  ASSERT_FALSE(r);
  EXPECT_NE(r.status().message().find(run + "/blocker"), std::string::npos) << r.status().message();
  EXPECT_FALSE(exists(run + "/blocker/report/report.html"));

  // report.html itself unwritable (a directory in its place): figures may be
  // written, the error names report.html, no temporary is left.
  const std::string out = run + "/out";
  ASSERT_EQ(::mkdir(out.c_str(), 0755), 0);
  ASSERT_EQ(::mkdir((out + "/report.html").c_str(), 0755), 0);
  in->options.out_dir = out;
  Result<std::string> r2 = write(*in);
  ASSERT_FALSE(r2);
  EXPECT_NE(r2.status().message().find(out + "/report.html"), std::string::npos) << r2.status().message();
  for (const std::string& n : list_dir(out)) EXPECT_EQ(n.find(".tmp"), std::string::npos) << n;
}

TEST(ReportGps, EquirectangularAboutTheEstimatorOrigin) {
  // The estimator's default origin (40.4433 N, 79.9436 W) is (0, 0); 0.001 deg
  // of latitude is R * 0.001 * pi / 180 = 111.319 m north; of longitude that
  // times cos(40.4433 deg) = 84.7195 m east.
  const Point2 o = gps_to_enu(40.4433, -79.9436);
  EXPECT_NEAR(o[0], 0.0, 1e-9);
  EXPECT_NEAR(o[1], 0.0, 1e-9);
  const Point2 n = gps_to_enu(40.4443, -79.9436);
  EXPECT_NEAR(n[0], 0.0, 1e-9);
  EXPECT_NEAR(n[1], 111.3195, 1e-3);
  const Point2 e = gps_to_enu(40.4433, -79.9426);
  EXPECT_NEAR(e[0], 84.7195, 1e-3);
}

// A recording without ground truth (GPS only) and an outputs.mcap with poses
// and timed health messages.
TEST(Report, GpsFallbackAndCpuTimeFromHandMadeRecordings) {
  const std::string run = temp_dir("mcap");
  const std::string rec = run + "/input.mcap";
  {
    record::TopicWriter w;
    ASSERT_TRUE(w.open(rec, mcap::WriterOptions{}));
    for (int k = 0; k < 3; ++k) {
      msg::GpsFix f;
      f.timestamp_sample(static_cast<std::uint64_t>(k + 1) * 1'000'000'000u);
      f.timestamp(f.timestamp_sample());
      f.fix_type(k == 2 ? msg::GPS_FIX_NONE : msg::GPS_FIX_3D);  // the third has no position
      f.latitude_deg(40.4433 + 0.001 * k);
      f.longitude_deg(-79.9436);
      f.altitude_m(220.0);
      ASSERT_TRUE(w.write(msgs::topics::gps, f));
    }
    ASSERT_TRUE(w.close());
  }
  {
    record::TopicWriter w;
    ASSERT_TRUE(w.open(run + "/outputs.mcap", mcap::WriterOptions{}));
    for (int k = 0; k < 4; ++k) {
      msg::PoseEstimate p;
      p.timestamp_sample(static_cast<std::uint64_t>(k + 1) * 500'000'000u);
      p.timestamp(p.timestamp_sample());
      p.frame(msg::FRAME_WORLD_ENU);
      p.position_m({0.0, 30.0 * k, 2.0});
      ASSERT_TRUE(w.write(msgs::topics::pose, p));
    }
    for (int k = 0; k < 2; ++k) {
      msg::ModuleHealth h;
      h.timestamp_sample(static_cast<std::uint64_t>(k + 1) * 1'000'000'000u);
      h.timestamp(h.timestamp_sample());
      const char name[] = "stereo_vo";
      std::copy(std::begin(name), std::end(name), h.module_name().begin());
      h.steps(static_cast<std::uint64_t>(50 * (k + 1)));  // 50 steps a period
      h.cycle_time_mean_ns(4'000'000u);                   // 4 ms each: 0.2 s a period
      h.cycle_time_max_ns(k == 0 ? 9'000'000u : 6'000'000u);
      ASSERT_TRUE(w.write(msgs::topics::health, h));
    }
    ASSERT_TRUE(w.close());
  }
  std::string summary = kSummary;
  summary.replace(summary.find("/data/mission \\\"a\\\".mcap"), std::strlen("/data/mission \\\"a\\\".mcap"), rec);
  put(run + "/summary.json", summary);
  Result<Inputs> in = load({run, run + "/out", ""});
  ASSERT_TRUE(in) << in.status().to_string();
  const std::string html = render_html(*in);
  EXPECT_NE(html.find("<img src=\"trajectory.png\""), std::string::npos) << html;
  EXPECT_NE(html.find("No ground truth in the recording: GPS fixes (2)"), std::string::npos) << html;
  EXPECT_NE(html.find("Estimate: 4 poses"), std::string::npos) << html;
  // stereo_vo: 0.4 s over the two periods, longest cycle 9 ms; the other
  // module sent no health: n/a.
  EXPECT_NE(html.find("<td>0.400</td><td>9.000</td>"), std::string::npos) << html;
  EXPECT_NE(html.find("<td>n/a</td><td>n/a</td></tr>"), std::string::npos) << html;
  // --input overrides summary.json's recording.
  Result<Inputs> missing = load({run, run + "/out", run + "/other.mcap"});
  ASSERT_TRUE(missing);
  const std::string h2 = render_html(*missing);
  EXPECT_NE(h2.find(run + "/other.mcap: no such file"), std::string::npos) << h2;
  EXPECT_NE(h2.find("<img src=\"trajectory.png\""), std::string::npos);  // the estimate alone
}

}  // namespace
}  // namespace rivermap::report
