// The module through the replay scheduler: horizon from pose and mounting,
// output at camera resolution, degenerate inputs, memory.
#include "modules/river_segmentation/river_segmentation.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "platform/runtime/replay_scheduler.hpp"
#include "tests/support/alloc_counter.hpp"
#include "tools/sim/camera_model.hpp"

namespace rivermap::modules {
namespace {

constexpr TimeNs kMs = kNsPerMs;
constexpr TimeNs kFramePeriod = 200 * kMs;  // 5 Hz, as the simulator
constexpr int kW = 1024, kH = 768;

double hash01(int x, int y, int salt) {
  SplitMix r(static_cast<std::uint64_t>(x) * 73856093u ^ static_cast<std::uint64_t>(y) * 19349663u ^
             static_cast<std::uint64_t>(salt) * 83492791u);
  return r.uniform();
}

class SegmentationModuleTest : public ::testing::Test {
 protected:
  void SetUp() override { configure(""); }
  void configure(const std::string& yaml) {
    Result<config::Config> c = config::Config::load_string(yaml, "test.yaml");
    ASSERT_TRUE(c.is_ok());
    cfg_ = *c;
    scheduler_ = std::make_unique<runtime::ReplayScheduler>(cfg_);
    module_ = std::make_unique<RiverSegmentation>();
    scheduler_->add_module(*module_);
    const Status st = scheduler_->configure();
    ASSERT_TRUE(st.is_ok()) << st.to_string();
    rig_ = sim::default_stereo_rig();
    info_.camera_frame(msg::FRAME_CAMERA_LEFT);
    info_.width_px(kW);
    info_.height_px(kH);
    const sim::PinholeCamera& c0 = rig_.cam;
    info_.k({c0.fx_px, 0, c0.cx_px, 0, c0.fy_px, c0.cy_px, 0, 0, 1});
    info_.t_body_camera_m({rig_.t_body_left_m.x(), rig_.t_body_left_m.y(), rig_.t_body_left_m.z()});
    info_.q_body_camera({rig_.q_body_cam.w(), rig_.q_body_cam.x(), rig_.q_body_cam.y(), rig_.q_body_cam.z()});
    // Flying east, level, 4 m up: FRD -> ENU is 180 deg about x.
    q_world_body_ = Eigen::Quaterniond(0, 1, 0, 0);
    pose_.frame(msg::FRAME_WORLD_ENU);
    pose_.orientation_q({q_world_body_.w(), q_world_body_.x(), q_world_body_.y(), q_world_body_.z()});
    pose_.position_m({0, 0, 4.0});
    image_.left().width_px(kW);
    image_.left().height_px(kH);
    image_.left().stride_bytes(kW);
    image_.left().encoding(msg::PIXEL_ENCODING_BAYER_RGGB8);
    image_.left().data().assign(kW * kH, 0);
    render();
  }
  // The true horizon from the simulator's camera model.
  Eigen::Vector3d horizon() const {
    Eigen::Vector3d l;
    EXPECT_TRUE(sim::horizon_line(rig_.cam, q_world_body_ * rig_.q_body_cam, l));
    return l;
  }
  bool below(const Eigen::Vector3d& l, int u, int v) const { return l.dot(Eigen::Vector3d(u, v, 1)) * (l.y() > 0 ? 1 : -1) > 0; }
  // Foliage above the horizon, blue-grey rippled water below, into an RGGB mosaic.
  void render(int dn_override = -1) {
    const Eigen::Vector3d l = horizon();
    truth_.assign(kW * kH, 0);
    for (int v = 0; v < kH; ++v) {
      for (int u = 0; u < kW; ++u) {
        const bool water = sim::below_horizon(rig_.cam, q_world_body_ * rig_.q_body_cam, u, v);
        truth_[static_cast<std::size_t>(v * kW + u)] = water ? 1 : 0;
        double rgb[3];
        if (water) {
          const double r = 8.0 * std::sin(0.6 * v) + 6.0 * hash01(u, v, 1);
          rgb[0] = 110 + r, rgb[1] = 130 + r, rgb[2] = 150 + r;
        } else {
          const double t = 70.0 * hash01(u / 3, v / 3, 2);
          rgb[0] = 50 + 0.5 * t, rgb[1] = 90 + t, rgb[2] = 30 + 0.3 * t;
        }
        const int ch = (v % 2 == 0) ? (u % 2 == 0 ? 0 : 1) : (u % 2 == 0 ? 1 : 2);  // RGGB
        const double dn = dn_override >= 0 ? dn_override : rgb[ch];
        image_.left().data()[static_cast<std::size_t>(v * kW + u)] = static_cast<std::uint8_t>(std::clamp(dn, 0.0, 255.0));
      }
    }
    (void)l;
  }
  void poses_until(TimeNs t) {
    for (; next_pose_ <= t; next_pose_ += 5 * kMs) {
      pose_.timestamp_sample(next_pose_);
      ASSERT_TRUE(scheduler_->inject(msgs::TopicId::gt_pose, &pose_, next_pose_).is_ok());
    }
  }
  void send_info(TimeNs t) { ASSERT_TRUE(scheduler_->inject(msgs::TopicId::camera_info_left, &info_, t).is_ok()); }
  void frame_at(TimeNs t, bool with_poses = true) {
    if (with_poses) poses_until(t + 40 * kMs);
    image_.timestamp_sample(t);
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::stereo_image, &image_, t + 40 * kMs).is_ok());
  }
  double error_pct() const {
    const msg::RiverProbabilityImage& o = module_->last_output();
    std::size_t err = 0;
    for (std::size_t i = 0; i < truth_.size(); ++i) {
      const std::uint8_t p = o.probability()[i];
      err += ((p >= 127 && p != 255) != (truth_[i] != 0)) ? 1u : 0u;
    }
    return 100.0 * static_cast<double>(err) / static_cast<double>(truth_.size());
  }
  const runtime::HealthState& health() const { return scheduler_->health(0); }

  config::Config cfg_ = config::Config::empty();
  std::unique_ptr<runtime::ReplayScheduler> scheduler_;
  std::unique_ptr<RiverSegmentation> module_;
  sim::StereoRig rig_;
  Eigen::Quaterniond q_world_body_;
  msg::CameraInfo info_;
  msg::PoseEstimate pose_;
  msg::StereoImage image_;
  std::vector<std::uint8_t> truth_;
  TimeNs next_pose_ = kNsPerSecond - 500 * kMs;
};

TEST_F(SegmentationModuleTest, SegmentsASyntheticFrameAtFullResolutionWithTheTrueHorizon) {
  send_info(kNsPerSecond - 600 * kMs);
  frame_at(kNsPerSecond);
  ASSERT_EQ(module_->counters().published, 1u);
  const msg::RiverProbabilityImage& o = module_->last_output();
  EXPECT_EQ(o.width_px(), kW);
  EXPECT_EQ(o.height_px(), kH);
  EXPECT_EQ(o.timestamp_sample(), static_cast<std::uint64_t>(kNsPerSecond));
  EXPECT_EQ(o.camera_frame(), msg::FRAME_CAMERA_LEFT);
  const Eigen::Vector3d l = horizon();
  EXPECT_NEAR(o.horizon_row_px(), sim::horizon_row_at(l, 0.5 * (kW - 1)), 0.01);
  EXPECT_NEAR(o.horizon_slope(), -l.x() / l.y(), 1e-5);
  const double e = error_pct();
  std::printf("synthetic full frame: error %.2f%%\n", e);
  EXPECT_LE(e, 3.0);
  EXPECT_EQ(o.probability()[0], 255);  // sky: not evaluated
  EXPECT_EQ(health().state, msg::MODULE_STATE_RUNNING);
}

TEST_F(SegmentationModuleTest, ProcessesAtTheConfiguredRate) {
  send_info(kNsPerSecond - 600 * kMs);
  for (int k = 0; k < 20; ++k) frame_at(kNsPerSecond + k * kFramePeriod);  // 4 s at 5 Hz
  EXPECT_EQ(module_->counters().processed, 8u);  // 2 Hz
  EXPECT_EQ(module_->counters().skipped, 12u);
}

TEST_F(SegmentationModuleTest, NoPoseYetIsAWarningAndAnUnevaluatedImage) {
  send_info(kNsPerSecond - 600 * kMs);
  frame_at(kNsPerSecond, false);
  ASSERT_EQ(module_->counters().published, 1u);
  EXPECT_EQ(module_->counters().no_pose, 1u);
  const msg::RiverProbabilityImage& o = module_->last_output();
  EXPECT_TRUE(std::isnan(o.horizon_row_px()));
  EXPECT_EQ(std::count(o.probability().begin(), o.probability().end(), 255), kW * kH);
  EXPECT_EQ(health().fault_code, RiverSegmentation::kFaultNoPose);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kWarning);
}

TEST_F(SegmentationModuleTest, CameraInfoMissingOrOfAnotherSizeIsAnError) {
  frame_at(kNsPerSecond);
  EXPECT_EQ(health().fault_code, RiverSegmentation::kFaultNoCalibration);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kError);
  info_.width_px(640);
  info_.height_px(480);
  send_info(kNsPerSecond + 100 * kMs);
  frame_at(kNsPerSecond + 1000 * kMs);
  EXPECT_EQ(module_->counters().no_calibration, 2u);
  EXPECT_EQ(module_->counters().published, 2u);
  const msg::RiverProbabilityImage& o = module_->last_output();
  EXPECT_EQ(std::count(o.probability().begin(), o.probability().end(), 255), kW * kH);
}

TEST_F(SegmentationModuleTest, BlackAndSaturatedFramesAreNotSegmented) {
  send_info(kNsPerSecond - 600 * kMs);
  render(0);
  frame_at(kNsPerSecond);
  EXPECT_EQ(health().fault_code, RiverSegmentation::kFaultExposure);
  render(255);
  frame_at(kNsPerSecond + 1000 * kMs);
  EXPECT_EQ(module_->counters().exposure, 2u);
  const msg::RiverProbabilityImage& o = module_->last_output();
  EXPECT_EQ(std::count(o.probability().begin(), o.probability().end(), 255), kW * kH);
  EXPECT_FALSE(std::isnan(o.horizon_row_px()));
  // Recovers on a good frame.
  render();
  frame_at(kNsPerSecond + 2000 * kMs);
  EXPECT_FALSE(health().fault_active);
  EXPECT_LE(error_pct(), 3.0);
}

TEST_F(SegmentationModuleTest, HorizonOutsideTheImage) {
  send_info(kNsPerSecond - 600 * kMs);
  // Pitched 80 deg up (nose up is negative about world y when flying east): all sky.
  q_world_body_ = Eigen::Quaterniond(Eigen::AngleAxisd(-80.0 * std::numbers::pi / 180, Eigen::Vector3d::UnitY())) *
                  Eigen::Quaterniond(0, 1, 0, 0);
  pose_.orientation_q({q_world_body_.w(), q_world_body_.x(), q_world_body_.y(), q_world_body_.z()});
  render();
  frame_at(kNsPerSecond);
  EXPECT_EQ(module_->counters().all_sky, 1u);
  EXPECT_EQ(health().fault_code, RiverSegmentation::kFaultAllSky);
  const msg::RiverProbabilityImage& sky = module_->last_output();
  EXPECT_EQ(std::count(sky.probability().begin(), sky.probability().end(), 255), kW * kH);
  // Pitched 80 deg down: all water; no non-river examples, defined output, no NaN.
  q_world_body_ = Eigen::Quaterniond(Eigen::AngleAxisd(80.0 * std::numbers::pi / 180, Eigen::Vector3d::UnitY())) *
                  Eigen::Quaterniond(0, 1, 0, 0);
  pose_.orientation_q({q_world_body_.w(), q_world_body_.x(), q_world_body_.y(), q_world_body_.z()});
  render();
  frame_at(kNsPerSecond + 1000 * kMs);
  EXPECT_EQ(module_->counters().all_water, 1u);
  EXPECT_EQ(health().fault_code, RiverSegmentation::kFaultAllWater);
  EXPECT_EQ(module_->counters().published, 2u);
  EXPECT_LE(error_pct(), 3.0);  // the whole frame is water and is called river
}

TEST_F(SegmentationModuleTest, BadEncodingIsAnError) {
  send_info(kNsPerSecond - 600 * kMs);
  image_.left().encoding(msg::PIXEL_ENCODING_RGB8);
  frame_at(kNsPerSecond);
  EXPECT_EQ(module_->counters().bad_image, 1u);
  EXPECT_EQ(health().fault_code, RiverSegmentation::kFaultBadImage);
}

TEST_F(SegmentationModuleTest, SteadyStateDoesNotAllocateAndStaysInBudget) {
  std::printf("river_segmentation configure: %llu bytes of budget %llu\n",
              static_cast<unsigned long long>(health().memory_used_bytes),
              static_cast<unsigned long long>(health().memory_budget_bytes));
  EXPECT_LE(health().memory_used_bytes, health().memory_budget_bytes);
  send_info(kNsPerSecond - 600 * kMs);
  for (int k = 0; k < 10; ++k) frame_at(kNsPerSecond + k * kFramePeriod);
  const std::uint64_t before = module_->counters().processed;
  test::AllocationScope scope;
  for (int k = 10; k < 30; ++k) frame_at(kNsPerSecond + k * kFramePeriod);
  render(0);  // degenerate paths too
  frame_at(kNsPerSecond + 31 * kFramePeriod);
  frame_at(kNsPerSecond + 40 * kFramePeriod, false);
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_GE(module_->counters().processed - before, 9u);
}

// `rivermap segment` runs the segmenter with SegmenterParams' own defaults:
// they must be the module's.
TEST_F(SegmentationModuleTest, DefaultConfigIsTheSegmentersDefaults) {
  EXPECT_TRUE(module_->segmenter().params() == SegmenterParams{});
}

TEST(SegmentationModuleConfig, ReflectionExamplesWithoutAnyReflectionSearchNameTheKey) {
  Result<config::Config> c = config::Config::load_string(
      "river_segmentation:\n  reflections: false\n  dense_reflections: false\n", "test.yaml");
  ASSERT_TRUE(c.is_ok());
  runtime::ReplayScheduler scheduler(*c);
  RiverSegmentation module;
  scheduler.add_module(module);
  const Status st = scheduler.configure();
  ASSERT_FALSE(st.is_ok());
  EXPECT_NE(st.to_string().find("river_segmentation.positives"), std::string::npos) << st.to_string();
}

}  // namespace
}  // namespace rivermap::modules
