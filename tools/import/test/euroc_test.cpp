// EuRoC import: a synthetic ASL folder written here (known extrinsics,
// intrinsics, stamps), its malformed variants, and the real V1_01 excerpt
// when it is present (RIVERMAP_EUROC_DIR, else ../shared/data/euroc_v101_micro).
#include "tools/import/euroc.hpp"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>

#include <opencv2/imgcodecs.hpp>

#include "platform/mcap/mcap.hpp"
#include "tools/import/rectify.hpp"

namespace rivermap::import {
namespace {

namespace fs = std::filesystem;

constexpr std::uint64_t kT0_ns = 1'403'715'273'262'142'976ULL;  // EuRoC-like epoch stamps
constexpr std::uint64_t kFramePeriod_ns = 50'000'000;           // 20 Hz
constexpr std::uint64_t kImuPeriod_ns = 5'000'000;              // 200 Hz
constexpr int kFrames = 4;
constexpr int kWidth_px = 32, kHeight_px = 24;
constexpr double kBaseline_m = 0.1;
constexpr std::uint64_t kNsPerS = 1'000'000'000ULL;
constexpr std::uint64_t kImuMargin_ns = 20'000'000;  // IMU rows before and after the frames: dropped

// cam x = body y, cam y = -body x, cam z = body z (EuRoC-like: x up, cameras look along +z).
constexpr const char* kRotation = "0.0, -1.0, 0.0, {tx},\n 1.0, 0.0, 0.0, {ty},\n 0.0, 0.0, 1.0, {tz},\n";

std::string replace_all(std::string s, const std::string& from, const std::string& to) {
  for (std::size_t p = s.find(from); p != std::string::npos; p = s.find(from, p + to.size())) s.replace(p, from.size(), to);
  return s;
}

std::string camera_yaml(double ty) {
  std::string t = replace_all(kRotation, "{tx}", "0.0");
  t = replace_all(t, "{ty}", std::to_string(ty));
  t = replace_all(t, "{tz}", "0.0");
  return "%YAML:1.0\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: [" + t +
         " 0.0, 0.0, 0.0, 1.0]\nrate_hz: 20\nresolution: [32, 24]\ncamera_model: pinhole\n"
         "intrinsics: [100.0, 100.0, 16.0, 12.0]\ndistortion_model: radial-tangential\n"
         "distortion_coefficients: [-0.1, 0.01, 0.0, 0.0]\n";
}

void write_file(const std::string& path, const std::string& text) {
  fs::create_directories(fs::path(path).parent_path());
  std::ofstream(path) << text;
}

// mav0 with 4 pairs, an extra cam1 row (no image), IMU beyond the frames, left-camera ground truth.
class SyntheticEuroc : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/rivermap_euroc_XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    root_ = tmpl;
    mav0_ = root_ + "/synthetic/mav0";
    write_file(mav0_ + "/cam0/sensor.yaml", camera_yaml(-0.05));
    write_file(mav0_ + "/cam1/sensor.yaml", camera_yaml(-0.05 + kBaseline_m));
    std::string c0 = "#timestamp [ns],filename\n", c1 = c0;
    fs::create_directories(mav0_ + "/cam0/data");
    fs::create_directories(mav0_ + "/cam1/data");
    cv::Mat img(kHeight_px, kWidth_px, CV_8UC1);
    for (int k = 0; k < kFrames; ++k) {
      const std::string name = std::to_string(kT0_ns + k * kFramePeriod_ns) + ".png";
      c0 += std::to_string(kT0_ns + k * kFramePeriod_ns) + "," + name + "\n";
      c1 += std::to_string(kT0_ns + k * kFramePeriod_ns) + "," + name + "\r\n";  // CRLF is tolerated
      img.setTo(cv::Scalar(10 * k));
      ASSERT_TRUE(cv::imwrite(mav0_ + "/cam0/data/" + name, img));
      ASSERT_TRUE(cv::imwrite(mav0_ + "/cam1/data/" + name, img));
    }
    c1 += std::to_string(kT0_ns + kFrames * kFramePeriod_ns) + ",unpaired.png\n";
    write_file(mav0_ + "/cam0/data.csv", c0);
    write_file(mav0_ + "/cam1/data.csv", c1);
    std::string imu = "#timestamp [ns],w_x,w_y,w_z,a_x,a_y,a_z\n";
    for (std::uint64_t t = kT0_ns - kImuMargin_ns; t <= kT0_ns + (kFrames - 1) * kFramePeriod_ns + kImuMargin_ns;
         t += kImuPeriod_ns) {
      imu += std::to_string(t) + ",0.01,0.02,0.03,9.81,0.0,0.0\n";  // +g along body x: x is up
    }
    write_file(mav0_ + "/imu0/data.csv", imu);
    write_file(mav0_ + "/imu0/sensor.yaml", "%YAML:1.0\nsensor_type: imu\nrate_hz: 200\n");
    // Left camera level, looking along world +x: R_WC columns = (0,-1,0), (0,0,-1), (1,0,0); stored as R_CW.
    Eigen::Matrix3d R_wc;
    R_wc << 0, 0, 1, -1, 0, 0, 0, -1, 0;
    const Eigen::Quaterniond q_cw(R_wc.transpose());
    std::string gt = "#timestamp [ns],p_x,p_y,p_z,q_w,q_x,q_y,q_z\n";
    for (int k = 1; k < kFrames; ++k) {
      char row[256];
      std::snprintf(row, sizeof row, "%llu.0000000000,1.0,2.0,%.3f,%.10f,%.10f,%.10f,%.10f\n",
                    static_cast<unsigned long long>(kT0_ns + k * kFramePeriod_ns), 1.0 + 0.001 * k, q_cw.w(),
                    q_cw.x(), q_cw.y(), q_cw.z());
      gt += row;
    }
    write_file(mav0_ + "/groundtruth_left_cam.csv", gt);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(root_, ec);
  }
  std::string root_, mav0_;
};

TEST_F(SyntheticEuroc, ImportsCountsStampsAndCameraInfo) {
  const std::string out = root_ + "/out.mcap";
  ImportReport rep;
  const Status st = import_euroc(root_ + "/synthetic", out, {}, &rep);
  ASSERT_TRUE(st) << st.to_string();
  EXPECT_EQ(rep.dataset, "synthetic");
  EXPECT_EQ(rep.stereo_pairs, static_cast<std::size_t>(kFrames));
  EXPECT_EQ(rep.unpaired_cam0, 0u);
  EXPECT_EQ(rep.unpaired_cam1, 1u);
  const std::size_t imu_in_span = (kFrames - 1) * kFramePeriod_ns / kImuPeriod_ns + 1;
  EXPECT_EQ(rep.imu_samples, imu_in_span);
  EXPECT_EQ(rep.imu_dropped, 2 * kImuMargin_ns / kImuPeriod_ns);
  EXPECT_NEAR(rep.imu_rate_hz, 200.0, 1e-6);
  EXPECT_EQ(rep.gt_source, GtSource::kLeftCam);
  EXPECT_EQ(rep.gt_samples, static_cast<std::size_t>(kFrames - 1));
  EXPECT_NEAR(rep.baseline_m, kBaseline_m, 1e-9);
  // The body stands level-ish with x up: the accelerometer's up (+x) is the ground truth's up.
  ASSERT_TRUE(rep.gravity.valid);
  EXPECT_LT(rep.gravity.angle_deg, 1e-6);
  EXPECT_LT(rep.gravity.angle_if_r_cw_deg, 1e-6);
  EXPECT_NEAR(rep.gravity.angle_if_r_wc_deg, 90.0, 1e-6);
  EXPECT_NEAR(rep.gravity.optical_elevation_if_r_cw_deg, 0.0, 1e-6);
  EXPECT_NEAR(rep.gravity.image_down_to_world_down_if_r_cw_deg, 0.0, 1e-6);
  EXPECT_NEAR(rep.gravity.image_down_to_world_down_if_r_wc_deg, 90.0, 1e-6);

  mcap::Reader reader;
  ASSERT_TRUE(reader.open(out));
  std::map<std::string, std::uint16_t> channel;
  for (const auto& c : reader.channels()) channel[c.topic] = c.id;
  ASSERT_EQ(channel.count("rt/sensors/stereo/image"), 1u);
  EXPECT_EQ(reader.message_count(channel["rt/sensors/stereo/image"]), static_cast<std::uint64_t>(kFrames));
  EXPECT_EQ(reader.message_count(channel["rt/sensors/imu"]), imu_in_span);
  EXPECT_EQ(reader.message_count(channel["rt/gt/pose"]), static_cast<std::uint64_t>(kFrames - 1));
  EXPECT_EQ(reader.message_count(channel["rt/sensors/stereo/left/camera_info"]), 1u);
  EXPECT_EQ(reader.message_count(channel["rt/sensors/stereo/right/camera_info"]), 1u);
  bool have_meta = false;
  for (const auto& m : reader.metadata()) {
    if (m.name != "rivermap.import") continue;
    have_meta = true;
    std::map<std::string, std::string> kv(m.entries.begin(), m.entries.end());
    EXPECT_EQ(kv["source"], "euroc");
    EXPECT_EQ(kv["stereo_pairs"], "4");
    EXPECT_EQ(kv["unpaired_cam1"].rfind("1 (", 0), 0u) << kv["unpaired_cam1"];
  }
  EXPECT_TRUE(have_meta);

  msg::StereoImage stereo;
  msg::CameraInfo right;
  msg::PoseEstimate pose;
  int frames = 0;
  bool have_pose = false, have_right = false;
  mcap::MessageView v;
  while (reader.next(v)) {
    if (v.channel_id == channel["rt/sensors/stereo/image"]) {
      ASSERT_TRUE(msgs::topic_info(msgs::TopicId::stereo_image).codec->deserialize(v.data, &stereo));
      // Mission clock: the first pair at 1 s, then the EuRoC spacing.
      EXPECT_EQ(stereo.timestamp_sample(), kNsPerS + static_cast<std::uint64_t>(frames) * kFramePeriod_ns);
      EXPECT_EQ(stereo.frame_seq(), static_cast<std::uint32_t>(frames));
      EXPECT_EQ(stereo.left().encoding(), msg::PIXEL_ENCODING_MONO8);
      EXPECT_EQ(stereo.left().width_px(), kWidth_px);
      ASSERT_EQ(stereo.right().data().size(), static_cast<std::size_t>(kWidth_px * kHeight_px));
      EXPECT_EQ(stereo.right().data()[0], 10 * frames);
      ++frames;
    } else if (v.channel_id == channel["rt/sensors/stereo/right/camera_info"]) {
      ASSERT_TRUE(msgs::topic_info(msgs::TopicId::camera_info_right).codec->deserialize(v.data, &right));
      have_right = true;
    } else if (v.channel_id == channel["rt/gt/pose"] && !have_pose) {
      ASSERT_TRUE(msgs::topic_info(msgs::TopicId::gt_pose).codec->deserialize(v.data, &pose));
      have_pose = true;
    }
  }
  EXPECT_EQ(frames, kFrames);
  ASSERT_TRUE(have_right);
  EXPECT_EQ(right.distortion_model(), msg::DISTORTION_RADTAN);
  EXPECT_DOUBLE_EQ(right.k()[0], 100.0);
  EXPECT_DOUBLE_EQ(right.d()[0], -0.1);
  EXPECT_NEAR(-right.p()[3] / right.p()[0], kBaseline_m, 1e-9);
  EXPECT_NEAR(right.t_body_camera_m()[1], -0.05 + kBaseline_m, 1e-12);
  // q body<-camera of the rotation above: 90 deg about body z.
  EXPECT_NEAR(std::abs(right.q_body_camera()[0]), std::sqrt(0.5), 1e-9);
  EXPECT_NEAR(std::abs(right.q_body_camera()[3]), std::sqrt(0.5), 1e-9);
  ASSERT_TRUE(have_pose);
  EXPECT_EQ(pose.source(), msg::POSE_SOURCE_GROUND_TRUTH);
  EXPECT_EQ(pose.timestamp_sample(), kNsPerS + kFramePeriod_ns);
  // p_WB = p_WC - R_WB * t_BC: R_WB maps body y to world -y, so the lever arm (0, -0.05, 0) is +0.05 in world y.
  EXPECT_NEAR(pose.position_m()[0], 1.0, 1e-9);
  EXPECT_NEAR(pose.position_m()[1], 2.0 - 0.05, 1e-9);
  EXPECT_NEAR(pose.position_m()[2], 1.001, 1e-9);
}

// Each malformed input: a clear error naming the file (and line where there is one).
TEST_F(SyntheticEuroc, MalformedInputNamesTheFile) {
  const std::string dir = root_ + "/synthetic";
  auto expect_error = [&](const char* what, ErrorCode code, const std::string& needle) {
    const Result<EurocDataset> r = load_euroc(dir);
    ASSERT_FALSE(r) << what;
    EXPECT_EQ(r.status().code(), code) << what << ": " << r.status().to_string();
    EXPECT_NE(r.status().message().find(needle), std::string::npos) << what << ": " << r.status().message();
  };
  {
    const Result<EurocDataset> r = load_euroc(root_ + "/absent");
    ASSERT_FALSE(r);
    EXPECT_EQ(r.status().code(), ErrorCode::kNotFound);
    EXPECT_NE(r.status().message().find("/absent"), std::string::npos);
  }
  const std::string yaml1 = mav0_ + "/cam1/sensor.yaml";
  write_file(yaml1, "%YAML:1.0\nT_BS:\n  data: [1.0, 2.0\nresolution: [32, 24]\n");
  expect_error("bad yaml", ErrorCode::kCorrupt, "cam1/sensor.yaml:");
  write_file(yaml1, replace_all(camera_yaml(0.05), "intrinsics", "intrinsix"));
  expect_error("missing key", ErrorCode::kCorrupt, "'intrinsics'");
  write_file(yaml1, replace_all(camera_yaml(0.05), "radial-tangential", "equidistant"));
  expect_error("fisheye", ErrorCode::kUnsupported, "cam1/sensor.yaml");
  write_file(yaml1, replace_all(camera_yaml(0.05), "1.0, 0.0, 0.0, 0.0", "2.0, 0.0, 0.0, 0.0"));
  expect_error("non-rigid T_BS", ErrorCode::kCorrupt, "T_BS");
  write_file(yaml1, camera_yaml(0.05));

  const std::string imu = mav0_ + "/imu0/data.csv";
  write_file(imu, "#timestamp\n" + std::to_string(kT0_ns) + ",0,0,0,9.8,0,0\n" + std::to_string(kT0_ns + 1) +
                      ",0,0,zero,9.8,0,0\n");
  expect_error("bad number", ErrorCode::kCorrupt, "imu0/data.csv:3: field 4 'zero'");
  write_file(imu, "#timestamp\n" + std::to_string(kT0_ns + 5) + ",0,0,0,9.8,0,0\n" + std::to_string(kT0_ns) +
                      ",0,0,0,9.8,0,0\n");
  expect_error("time going back", ErrorCode::kCorrupt, "imu0/data.csv:3: timestamp");
  write_file(imu, "#timestamp\n" + std::to_string(kT0_ns) + ",0,0,0\n");
  expect_error("short row", ErrorCode::kCorrupt, "imu0/data.csv:2: 4 fields");

  const std::string c1 = mav0_ + "/cam1/data.csv";
  write_file(c1, "#timestamp [ns],filename\n1,a.png\n2,b.png\n");
  expect_error("no common stamp", ErrorCode::kCorrupt, "no stereo pair");
  fs::remove(mav0_ + "/cam0/data/" + std::to_string(kT0_ns) + ".png");
  write_file(c1, "#timestamp [ns],filename\n" + std::to_string(kT0_ns) + "," + std::to_string(kT0_ns) + ".png\n");
  expect_error("missing image", ErrorCode::kNotFound, "cam0/data/" + std::to_string(kT0_ns) + ".png");
  write_file(c1, "#timestamp [ns],filename\nnot-a-stamp,x.png\n");
  expect_error("bad stamp", ErrorCode::kCorrupt, "cam1/data.csv:2: bad timestamp");

  fs::remove_all(mav0_ + "/cam0");
  expect_error("no cam0", ErrorCode::kNotFound, "mav0/cam0");
}

// ---- the real V1_01 excerpt -------------------------------------------------

std::string excerpt_dir() {
  const char* env = std::getenv("RIVERMAP_EUROC_DIR");
  return env != nullptr && *env != '\0' ? env : RIVERMAP_EUROC_EXCERPT_DEFAULT;
}

class EurocExcerpt : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (!fs::is_directory(excerpt_dir() + "/mav0")) return;
    out_ = fs::temp_directory_path().string() + "/rivermap_euroc_excerpt_" + std::to_string(getpid()) + ".mcap";
    status_ = import_euroc(excerpt_dir(), out_, {}, &report_);
  }
  static void TearDownTestSuite() {
    if (!out_.empty()) std::remove(out_.c_str());
  }
  void SetUp() override {
    if (!fs::is_directory(excerpt_dir() + "/mav0")) {
      GTEST_SKIP() << "EuRoC excerpt not found at " << excerpt_dir() << " (set RIVERMAP_EUROC_DIR)";
    }
    ASSERT_TRUE(status_) << status_.to_string();
  }
  static inline std::string out_;
  static inline Status status_;
  static inline ImportReport report_;
};

TEST_F(EurocExcerpt, StationaryChecks) {
  const ImportReport& r = report_;
  const GravityCheck& g = r.gravity;
  std::printf("[excerpt] pairs %zu, unpaired cam0 %zu cam1 %zu; imu %zu at %.3f Hz (%zu outside the frames dropped)\n",
              r.stereo_pairs, r.unpaired_cam0, r.unpaired_cam1, r.imu_samples, r.imu_rate_hz, r.imu_dropped);
  std::printf("[excerpt] gt %s: %zu samples, max displacement %.2f mm, path %.2f mm, rotation %.3f deg\n",
              gt_source_name(r.gt_source), r.gt_samples, 1e3 * r.gt_max_displacement_m, 1e3 * r.gt_path_length_m,
              r.gt_rotation_deg);
  std::printf("[excerpt] gravity: |mean accel| %.4f m/s^2, angle to gt up %.3f deg (R_CW %.3f deg, R_WC %.3f deg)\n",
              g.mean_accel_norm_m_s2, g.angle_deg, g.angle_if_r_cw_deg, g.angle_if_r_wc_deg);
  std::printf("[excerpt] optical axis elevation R_CW %.2f deg / R_WC %.2f deg; image down vs world down R_CW %.2f / "
              "R_WC %.2f deg; baseline %.4f m\n",
              g.optical_elevation_if_r_cw_deg, g.optical_elevation_if_r_wc_deg, g.image_down_to_world_down_if_r_cw_deg,
              g.image_down_to_world_down_if_r_wc_deg, r.baseline_m);
  EXPECT_EQ(r.stereo_pairs, 95u);
  EXPECT_NEAR(r.imu_rate_hz, 200.0, 1.0);
  EXPECT_EQ(r.gt_source, GtSource::kLeftCam);
  EXPECT_EQ(r.gt_samples, 74u);
  EXPECT_NEAR(r.baseline_m, 0.11, 0.005);
  // R_CW is the reading under which the IMU's gravity and the images (floor at the bottom) agree.
  EXPECT_LT(g.angle_if_r_cw_deg, 5.0);
  EXPECT_GT(g.angle_if_r_wc_deg, 45.0);
  EXPECT_LT(g.image_down_to_world_down_if_r_cw_deg, 45.0);
  EXPECT_LT(r.gt_max_displacement_m, 0.03);  // standing on the ground
}

TEST_F(EurocExcerpt, RectifiedPairsShareRows) {
  mcap::Reader reader;
  ASSERT_TRUE(reader.open(out_));
  msg::CameraInfo left_info, right_info;
  msg::StereoImage stereo;
  std::vector<double> raw_dy, rect_dy;
  std::size_t raw_matches = 0, rect_matches = 0;
  Result<RectifyMaps> lmap = Status(ErrorCode::kNotFound, "no camera info");
  Result<RectifyMaps> rmap = lmap;
  constexpr int kEveryNth = 5;  // frames sampled across the excerpt
  std::map<std::uint16_t, std::string> topic_of;
  for (const auto& c : reader.channels()) topic_of[c.id] = c.topic;
  int k = 0;
  mcap::MessageView v;
  while (reader.next(v)) {
    const std::string& topic = topic_of[v.channel_id];
    if (topic == "rt/sensors/stereo/left/camera_info") {
      ASSERT_TRUE(msgs::topic_info(msgs::TopicId::camera_info_left).codec->deserialize(v.data, &left_info));
      lmap = rectify_maps(left_info);
    } else if (topic == "rt/sensors/stereo/right/camera_info") {
      ASSERT_TRUE(msgs::topic_info(msgs::TopicId::camera_info_right).codec->deserialize(v.data, &right_info));
      rmap = rectify_maps(right_info);
    } else if (topic == "rt/sensors/stereo/image" && k++ % kEveryNth == 0) {
      ASSERT_TRUE(lmap && rmap);
      ASSERT_TRUE(msgs::topic_info(msgs::TopicId::stereo_image).codec->deserialize(v.data, &stereo));
      const Result<cv::Mat> l = plane_view(stereo.left()), r = plane_view(stereo.right());
      ASSERT_TRUE(l && r);
      const RowError raw = stereo_row_error(*l, *r);
      const RowError rect = stereo_row_error(rectify(*l, *lmap), rectify(*r, *rmap));
      raw_dy.push_back(raw.median_abs_dy_px);
      rect_dy.push_back(rect.median_abs_dy_px);
      raw_matches += raw.matches;
      rect_matches += rect.matches;
    }
  }
  ASSERT_FALSE(rect_dy.empty());
  auto median = [](std::vector<double> x) {
    std::nth_element(x.begin(), x.begin() + static_cast<std::ptrdiff_t>(x.size() / 2), x.end());
    return x[x.size() / 2];
  };
  const double raw_med = median(raw_dy), rect_med = median(rect_dy);
  std::printf("[excerpt] %zu pairs checked: median |dy| raw %.3f px (%zu matches), rectified %.3f px (%zu matches)\n",
              rect_dy.size(), raw_med, raw_matches, rect_med, rect_matches);
  EXPECT_LT(rect_med, 0.5);
  EXPECT_GT(raw_med, rect_med);
  EXPECT_GT(rect_matches, 50u * rect_dy.size());
}

}  // namespace
}  // namespace rivermap::import
