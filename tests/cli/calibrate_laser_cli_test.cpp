// `rivermap calibrate-laser` end to end: exit codes and the JSON keys on a
// short simulator recording (generated here with `rivermap sim`) and on
// hand-made recordings that lack scans or poses.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "platform/record/recording.hpp"
#include "tests/cli/cli_support.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap {
namespace {

constexpr const char* kSimDuration_s = "8";       // 2 s hover + 6 s of flight: enough to run, not to converge
constexpr std::uint64_t kT0_ns = 1'000'000'000;
constexpr std::uint64_t kPoseStep_ns = 5'000'000;  // 200 Hz

std::string tmpdir() {
  static const std::string dir = rivermap::test::temp_dir("calibrate_cli_test");
  return dir;
}

using rivermap::test::CliRun;

// stdout only when `merge_stderr` is false, so --json output parses cleanly.
CliRun rivermap_cli(const std::string& args, bool merge_stderr = true) {
  return rivermap::test::run_command(RIVERMAP_CLI_PATH " " + args, merge_stderr);
}

void write_poses_only(const std::string& path) {
  record::TopicWriter w;
  ASSERT_TRUE(w.open(path, mcap::WriterOptions{}).is_ok());
  for (std::uint64_t k = 0; k < 100; ++k) {
    msg::PoseEstimate p;
    p.timestamp_sample(kT0_ns + k * kPoseStep_ns);
    p.timestamp(p.timestamp_sample());
    p.frame(msg::FRAME_WORLD_ENU);
    p.position_m({0.0, 0.0, 3.0});
    p.orientation_q({1.0, 0.0, 0.0, 0.0});
    ASSERT_TRUE(w.write(msgs::topics::gt_pose, p).is_ok());
  }
  ASSERT_TRUE(w.close().is_ok());
}

void write_scan_only(const std::string& path) {
  record::TopicWriter w;
  ASSERT_TRUE(w.open(path, mcap::WriterOptions{}).is_ok());
  msg::LaserScan s;
  s.timestamp_sample(kT0_ns);
  s.timestamp(kT0_ns);
  s.angle_min_rad(-2.0f);
  s.angle_increment_rad(0.01f);
  s.time_increment_ns(17361);
  s.range_min_m(0.1f);
  s.range_max_m(30.0f);
  s.ranges_m().assign(10, 5.0f);
  ASSERT_TRUE(w.write(msgs::topics::laser_scan, s).is_ok());
  ASSERT_TRUE(w.close().is_ok());
}

TEST(CalibrateLaserCli, ExitCodes) {
  EXPECT_EQ(rivermap_cli("calibrate-laser").code, cli::kExitUsage);
  EXPECT_EQ(rivermap_cli("calibrate-laser x.mcap --bogus").code, cli::kExitUsage);
  EXPECT_EQ(rivermap_cli("calibrate-laser x.mcap --duration -1").code, cli::kExitUsage);
  EXPECT_EQ(rivermap_cli("calibrate-laser x.mcap --pose-topic rt/sensors/imu").code, cli::kExitUsage);
  EXPECT_EQ(rivermap_cli("calibrate-laser --help").code, cli::kExitOk);
  const CliRun missing = rivermap_cli("calibrate-laser '" + tmpdir() + "/missing.mcap'");
  EXPECT_EQ(missing.code, cli::kExitInput) << missing.out;
  const std::string poses = tmpdir() + "/poses_only.mcap", scan = tmpdir() + "/scan_only.mcap";
  write_poses_only(poses);
  write_scan_only(scan);
  const CliRun no_scans = rivermap_cli("calibrate-laser '" + poses + "'");
  EXPECT_EQ(no_scans.code, cli::kExitInput) << no_scans.out;
  EXPECT_NE(no_scans.out.find("no laser scans"), std::string::npos) << no_scans.out;
  const CliRun no_poses = rivermap_cli("calibrate-laser '" + scan + "'");
  EXPECT_EQ(no_poses.code, cli::kExitInput) << no_poses.out;
  EXPECT_NE(no_poses.out.find("no poses"), std::string::npos) << no_poses.out;
}

TEST(CalibrateLaserCli, JsonOnSimulatorRecording) {
  const std::string rec = tmpdir() + "/sim.mcap";
  const CliRun sim = rivermap_cli(std::string("sim --mission smoke --seed 4 --duration ") + kSimDuration_s +
                                  " --camera-rate 0.5 --out '" + rec + "'");
  ASSERT_EQ(sim.code, cli::kExitOk) << sim.out;
  // The simulator records no estimator poses.
  const CliRun est = rivermap_cli("calibrate-laser '" + rec + "' --pose-topic rt/estimation/pose_highrate");
  EXPECT_EQ(est.code, cli::kExitInput) << est.out;

  const CliRun run = rivermap_cli("calibrate-laser '" + rec + "' --json --planes 20000", false);
  ASSERT_EQ(run.code, cli::kExitOk) << run.out;
  ASSERT_FALSE(run.out.empty());
  EXPECT_EQ(run.out.front(), '{');
  EXPECT_EQ(run.out.find('\n'), run.out.size() - 1) << "one JSON object on one line";
  for (const char* key : {"\"file\"", "\"pose_topic\": \"rt/gt/pose\"", "\"estimate\"", "\"translation_m\"",
                          "\"rotation_q\"", "\"rpy_deg\"", "\"sigma\"", "\"sigma_formal\"", "\"translation_mm\"",
                          "\"rotation_deg\"", "\"weakest_direction\"", "\"residual_before\"", "\"residual_after\"",
                          "\"rms_m\"", "\"axis_translation_held\"", "\"axis_mm\"", "\"truth\"", "\"error\"", "\"start_error\"", "\"error_vs_encoder_bias_absorbed\"",
                          "\"config\"", "mount_translation_m", "mount_rotation_q", "\"runtime_s\""}) {
    EXPECT_NE(run.out.find(key), std::string::npos) << key << " missing in " << run.out;
  }
  // The start is the simulator's hand-measured mount: 0.8 deg and 8 mm off.
  EXPECT_NE(run.out.find("\"start_error\": {\"rotation_deg\": 0.8, \"translation_mm\": 8,"), std::string::npos)
      << run.out;

  const CliRun text = rivermap_cli("calibrate-laser '" + rec + "' --planes 20000 --start 2 --duration 5");
  EXPECT_EQ(text.code, cli::kExitOk) << text.out;
  EXPECT_NE(text.out.find("1-sigma:"), std::string::npos) << text.out;
  EXPECT_NE(text.out.find("mount_rotation_q:"), std::string::npos) << text.out;
  std::remove(rec.c_str());
}

}  // namespace
}  // namespace rivermap
