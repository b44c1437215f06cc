// `rivermap eval` end to end: a hand-made recording with ground truth, a fake
// run directory whose outputs are the truth with known errors, and the
// figures the binary prints for them.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>

#include "platform/record/recording.hpp"
#include "tests/cli/cli_support.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap {
namespace {

constexpr std::uint64_t kNsPerS = 1'000'000'000;
constexpr std::uint64_t kPoseStepNs = kNsPerS / 10;
constexpr int kPoseSteps = 200;          // 20 s at 10 Hz, 1 m/s east
constexpr std::uint16_t kMaskW = 16, kMaskH = 12;
constexpr std::size_t kRiverFirstRow = 6;  // true river from this row down
constexpr std::size_t kShiftRows = 3;      // the prediction is the mask shifted down by this
constexpr int kMaskFrames = 2;

std::string tmpdir() {
  static const std::string dir = rivermap::test::temp_dir("eval_cli_test");
  return dir;
}

using rivermap::test::CliRun;

// stdout only when `merge_stderr` is false, so --json output parses cleanly.
CliRun rivermap_cli(const std::string& args, bool merge_stderr = true) {
  return rivermap::test::run_command(RIVERMAP_CLI_PATH " " + args, merge_stderr);
}

msg::PoseEstimate pose_at(int k, double east_offset_m) {
  msg::PoseEstimate p;
  p.timestamp_sample(static_cast<std::uint64_t>(k) * kPoseStepNs);
  p.timestamp(p.timestamp_sample());
  p.frame(msg::FRAME_WORLD_ENU);
  p.position_m({k * 0.1 + east_offset_m, 0.0, 3.0});
  p.orientation_q({0.0, 1.0, 0.0, 0.0});  // body FRD heading east, level
  p.velocity_m_s({1.0, 0.0, 0.0});
  return p;
}

std::uint64_t mask_time(int f) { return static_cast<std::uint64_t>(f + 1) * kNsPerS + kNsPerS / 2; }

// The recording: gt pose, centerline, two river masks.
void write_recording(const std::string& path) {
  record::TopicWriter w;
  ASSERT_TRUE(w.open(path, mcap::WriterOptions{}));
  msg::GtRiverCenterline cl;
  for (int e = -10; e <= 40; ++e) {
    msg::GtStation s;
    s.station_m(e + 10.0);
    s.east_m(e);
    s.north_m(0.0);
    s.width_m(10.0);
    cl.stations().push_back(s);
  }
  ASSERT_TRUE(w.write(msgs::topics::gt_river_centerline, cl));
  // Two thin branches beside the path, a foliage sphere it flies into, and a
  // thin branch across it.
  msg::GtObstacleList obs;
  auto add = [&](msg::ObstacleKind kind, std::array<double, 3> p0, std::array<double, 3> p1, double r) {
    msg::GtObstacle o;
    o.kind(kind);
    o.p0_m(p0);
    o.p1_m(p1);
    o.radius_m(r);
    obs.obstacles().push_back(o);
  };
  add(msg::OBSTACLE_BRANCH, {10, 3, 3}, {10, 6, 3}, 0.05);
  add(msg::OBSTACLE_BRANCH, {15, -3, 3}, {15, -6, 3}, 0.05);
  add(msg::OBSTACLE_CANOPY, {6.2, 0, 3}, {6.2, 0, 3}, 0.5);
  // Across the path near its end: at 1 m/s eq. 6 needs 0.5 + 0.1 + 0.2 =
  // 0.8 m, so it is reached at the first x > 17.15 m, t = 17.2 s.
  add(msg::OBSTACLE_BRANCH, {18, -1, 3}, {18, 1, 3}, 0.05);
  ASSERT_TRUE(w.write(msgs::topics::gt_obstacles, obs));
  int next_mask = 0;
  for (int k = 0; k <= kPoseSteps; ++k) {
    ASSERT_TRUE(w.write(msgs::topics::gt_pose, pose_at(k, 0.0)));
    if (next_mask < kMaskFrames && pose_at(k, 0.0).timestamp_sample() >= mask_time(next_mask)) {
      msg::GtRiverMask m;
      m.timestamp_sample(mask_time(next_mask));
      m.timestamp(m.timestamp_sample());
      m.camera_frame(msg::FRAME_CAMERA_LEFT);
      m.width_px(kMaskW);
      m.height_px(kMaskH);
      m.horizon_row_px(kRiverFirstRow - 0.5f);  // the baseline is exact on these frames
      m.horizon_slope(0.0f);
      m.mask().assign(std::size_t{kMaskW} * kMaskH, 0);
      for (std::size_t i = kRiverFirstRow * kMaskW; i < m.mask().size(); ++i) m.mask()[i] = 1;
      ASSERT_TRUE(w.write(msgs::topics::gt_river_mask, m));
      ++next_mask;
    }
  }
  ASSERT_TRUE(w.close());
}

// The run: poses 1 m east of the truth, masks shifted down by kShiftRows.
void write_run(const std::string& dir, const std::string& recording) {
  ASSERT_EQ(std::system(("mkdir -p '" + dir + "'").c_str()), 0);
  record::TopicWriter w;
  ASSERT_TRUE(w.open(dir + "/outputs.mcap", mcap::WriterOptions{}));
  for (int k = 0; k <= kPoseSteps; ++k) ASSERT_TRUE(w.write(msgs::topics::pose, pose_at(k, 1.0)));
  for (int f = 0; f < kMaskFrames; ++f) {
    msg::RiverProbabilityImage p;
    p.timestamp_sample(mask_time(f));
    p.timestamp(mask_time(f) + kNsPerS / 100);
    p.camera_frame(msg::FRAME_CAMERA_LEFT);
    p.width_px(kMaskW);
    p.height_px(kMaskH);
    p.probability().assign(std::size_t{kMaskW} * kMaskH, 20);
    for (std::size_t i = (kRiverFirstRow + kShiftRows) * kMaskW; i < p.probability().size(); ++i) p.probability()[i] = 240;
    ASSERT_TRUE(w.write(msgs::topics::river_probability, p));
  }
  // Two river map tiles: river predicted where |north| < 6 m, truth |north| < 5 m.
  for (int tn : {-1, 0}) {
    msg::RiverMapTile t;
    t.timestamp_sample(kNsPerS);
    t.timestamp(kNsPerS);
    t.tile_east(0);
    t.tile_north(tn);
    t.resolution_m(1.0f);
    t.size_cells(16);
    t.log_odds_scale(0.05f);
    t.origin_east_m(0.0);
    t.origin_north_m(16.0 * tn);
    for (int row = 0; row < 16; ++row) {
      const double n = 16.0 * tn + row + 0.5;
      for (int col = 0; col < 16; ++col) t.cells().push_back(std::abs(n) < 6.0 ? 200 : 60);
    }
    ASSERT_TRUE(w.write(msgs::topics::river_map_tile, t));
  }
  // A world-frame point on the first branch; a sweep-base one "on" the second is ignored.
  for (msg::Frame frame : {msg::FRAME_WORLD_ENU, msg::FRAME_SWEEP_BASE}) {
    msg::PointCloud c;
    c.timestamp_sample(2 * kNsPerS);
    c.timestamp(2 * kNsPerS);
    c.frame(frame);
    msg::CloudPoint p;
    const bool world = frame == msg::FRAME_WORLD_ENU;
    p.x_m(world ? 10.0f : 15.0f);
    p.y_m(world ? 4.0f : -4.0f);
    p.z_m(3.1f);
    c.points().push_back(p);
    if (world) {  // and one on the branch across the path, 15.2 s before it is reached
      p.x_m(17.95f);
      p.y_m(0.0f);
      p.z_m(3.0f);
      c.points().push_back(p);
    }
    ASSERT_TRUE(w.write(msgs::topics::registered_cloud, c));
  }
  // At 5 s the sphere is 0.7 m ahead (safe speed 0.78 m/s) while the vehicle
  // flies 1 m/s and the limit says 2: a violation. At 15 s it is behind.
  for (std::uint64_t t : {5 * kNsPerS, 15 * kNsPerS}) {
    msg::VelocityLimits l;
    l.timestamp_sample(t);
    l.timestamp(t);
    l.frame(msg::FRAME_BODY_FRD);
    std::array<float, 72> speeds{};
    speeds.fill(2.0f);
    l.max_speed_m_s(speeds);
    l.increment_deg(5.0f);
    l.max_speed_up_m_s(2.0f);
    l.max_speed_down_m_s(2.0f);
    ASSERT_TRUE(w.write(msgs::topics::velocity_limits, l));
  }
  ASSERT_TRUE(w.close());
  ASSERT_EQ(std::system(("mkdir -p '" + dir + "/products'").c_str()), 0);
  std::ofstream(dir + "/products/river_width.csv")
      << "station_m,width_m,width_sigma_m,east_m,north_m\n15,11,0.5,5,0.5\n16,unobserved,nan,6,0\n";
  std::ofstream s(dir + "/summary.json");
  s << "{\n  \"mode\": \"replay\",\n  \"input\": \"" << recording
    << "\",\n  \"modules\": [{\"name\": \"x\", \"deadline_misses\": 9}],\n  \"deadline_misses\": 4,\n"
       "  \"digest\": \"00\"\n}\n";
}

// The number after "key": in a flat JSON object; NaN when absent.
double json_number(const std::string& json, const std::string& key) {
  const std::string needle = "\"" + key + "\": ";
  const std::size_t at = json.find(needle);
  if (at == std::string::npos) return std::nan("");
  return std::strtod(json.c_str() + at + needle.size(), nullptr);
}

class EvalCli : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    write_recording(recording());
    write_run(run_dir(), recording());
  }
  static std::string recording() { return tmpdir() + "/truth.mcap"; }
  static std::string run_dir() { return tmpdir() + "/run"; }
};

TEST_F(EvalCli, GradesKnownErrorsExactly) {
  const CliRun r = rivermap_cli("eval '" + run_dir() + "' --json", /*merge_stderr=*/false);
  ASSERT_EQ(r.code, 0) << r.out;
  // Exactly one JSON object.
  ASSERT_FALSE(r.out.empty());
  EXPECT_EQ(r.out.front(), '{') << r.out;
  EXPECT_EQ(r.out.find('}'), r.out.size() - 2) << r.out;
  EXPECT_NEAR(json_number(r.out, "ate_m"), 1.0, 1e-6) << r.out;
  EXPECT_NEAR(json_number(r.out, "ate_aligned_m"), 0.0, 1e-6) << r.out;
  EXPECT_EQ(json_number(r.out, "pose_count"), kPoseSteps + 1) << r.out;
  EXPECT_NEAR(json_number(r.out, "rpe_pct"), 0.0, 1e-6) << r.out;
  // kShiftRows rows of every frame are wrong: 3 * 16 / (16 * 12) = 25 %.
  const double expected_seg = 100.0 * kShiftRows * kMaskW / (kMaskW * kMaskH);
  EXPECT_NEAR(json_number(r.out, "seg_error_pct"), expected_seg, 1e-6) << r.out;
  EXPECT_NEAR(json_number(r.out, "seg_error_baseline_pct"), 0.0, 1e-9) << r.out;
  EXPECT_EQ(json_number(r.out, "seg_frames"), kMaskFrames) << r.out;
  EXPECT_EQ(json_number(r.out, "deadline_misses"), 4) << "the top-level count, not a module's: " << r.out;
  EXPECT_NE(r.out.find("\"input\": \"" + recording() + "\""), std::string::npos) << r.out;
  // 16 columns: 10 true river rows over 12 predicted; bank rows at +-5.5 m.
  EXPECT_NEAR(json_number(r.out, "river_map_iou"), 10.0 / 12.0, 1e-6) << r.out;
  EXPECT_NEAR(json_number(r.out, "bank_error_m"), 0.5, 1e-6) << r.out;
  EXPECT_NEAR(json_number(r.out, "width_mae_m"), 1.0, 1e-9) << r.out;
  EXPECT_EQ(json_number(r.out, "width_stations"), 1) << r.out;
  EXPECT_EQ(json_number(r.out, "width_stations_unobserved"), 1) << r.out;
  EXPECT_EQ(json_number(r.out, "thin_obstacles_detected"), 2) << r.out;
  EXPECT_EQ(json_number(r.out, "thin_obstacles_total"), 3) << r.out;
  EXPECT_EQ(json_number(r.out, "thin_obstacles_reached"), 1) << r.out;
  EXPECT_EQ(json_number(r.out, "thin_obstacles_mapped_in_time"), 1) << r.out;
  EXPECT_NEAR(json_number(r.out, "thin_obstacle_min_lead_s"), 15.2, 1e-6) << r.out;
  // At 2 s the vehicle is at (2, 0, 3): the first branch's axis end (10, 3, 3)
  // is hypot(8, 3) away, its surface 0.05 m nearer; the crossing one's 15.95 m.
  EXPECT_NEAR(json_number(r.out, "thin_obstacle_min_detect_distance_m"), std::hypot(8.0, 3.0) - 0.05, 1e-6) << r.out;
  EXPECT_EQ(json_number(r.out, "limit_violations"), 1) << r.out;
  EXPECT_EQ(json_number(r.out, "limit_messages"), 2) << r.out;
  EXPECT_NEAR(json_number(r.out, "limit_mean_along_track_m_s"), 2.0, 1e-6) << "every sector says 2 m/s: " << r.out;
  // Outputs the run did not produce, or without ground truth, are left out.
  EXPECT_EQ(r.out.find("canopy"), std::string::npos) << r.out;
}

TEST_F(EvalCli, TableSaysWhatIsMissing) {
  const CliRun r = rivermap_cli("eval '" + run_dir() + "'");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("seg_error_pct"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("n/a (no products/canopy_height.csv)"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("n/a (no rt/maps/river_tile)"), std::string::npos) << r.out;
}

TEST_F(EvalCli, InputErrorsNameTheFile) {
  const CliRun missing = rivermap_cli("eval '" + tmpdir() + "/nowhere'");
  EXPECT_EQ(missing.code, cli::kExitInput) << missing.out;
  EXPECT_NE(missing.out.find("nowhere"), std::string::npos) << missing.out;
  ASSERT_EQ(std::system(("mkdir -p '" + tmpdir() + "/empty'").c_str()), 0);
  const CliRun no_summary = rivermap_cli("eval '" + tmpdir() + "/empty'");
  EXPECT_EQ(no_summary.code, cli::kExitInput) << no_summary.out;
  EXPECT_NE(no_summary.out.find("summary.json"), std::string::npos) << no_summary.out;
  const CliRun no_recording = rivermap_cli("eval '" + run_dir() + "' --input '" + tmpdir() + "/gone.mcap'");
  EXPECT_EQ(no_recording.code, cli::kExitInput) << no_recording.out;
  EXPECT_NE(no_recording.out.find("gone.mcap"), std::string::npos) << no_recording.out;
  // The outputs file has no rt/gt/* topic.
  const CliRun no_truth = rivermap_cli("eval '" + run_dir() + "' --input '" + run_dir() + "/outputs.mcap'");
  EXPECT_EQ(no_truth.code, cli::kExitInput) << no_truth.out;
  EXPECT_NE(no_truth.out.find("no ground truth"), std::string::npos) << no_truth.out;
}

TEST_F(EvalCli, UsageErrors) {
  EXPECT_EQ(rivermap_cli("eval '" + run_dir() + "' --bogus").code, cli::kExitUsage);
  EXPECT_EQ(rivermap_cli("eval").code, cli::kExitUsage);
  EXPECT_EQ(rivermap_cli("eval '" + run_dir() + "' --rpe-segment-m -1").code, cli::kExitUsage);
  const CliRun h = rivermap_cli("eval --help");
  EXPECT_EQ(h.code, 0);
  EXPECT_NE(h.out.find("usage: rivermap eval"), std::string::npos);
}

}  // namespace
}  // namespace rivermap
