// The module through the replay scheduler: relative body motion against the
// rendered truth, the message contract (chaining, covariance, no NaN), the
// faults (blank, frozen, featureless, no calibration), the rectification path
// and the memory contract (budget, zero allocations per steady-state frame).
#include "modules/stereo_vo/stereo_vo.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <memory>
#include <vector>

#include "modules/stereo_vo/test/synthetic_scene.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tests/support/alloc_counter.hpp"
#include "tools/sim/camera_model.hpp"

namespace rivermap::modules {
namespace {

constexpr int kW = 640, kH = 480;
constexpr TimeNs kPeriod_ns = 200 * kNsPerMs;  // 5 Hz
constexpr int kFrames = 8;
constexpr double kStep_m = 0.5;               // forward per frame (2.5 m/s)
constexpr double kYawStep_rad = 0.01;

struct Frames {
  vo::Intrinsics k = vo::test::sim_like_camera(kW, kH);
  std::vector<vo::Rigid> world_cam;
  std::vector<std::vector<std::uint8_t>> left, right;
};

const Frames& frames() {
  static const Frames f = [] {
    Frames out;
    vo::test::Scene scene;
    for (int i = 0; i < kFrames; ++i) {
      out.world_cam.push_back(vo::test::camera_pose({0.02 * i, 0, -6.0 + kStep_m * i}, kYawStep_rad * i));
      out.left.emplace_back(static_cast<std::size_t>(kW * kH));
      out.right.emplace_back(static_cast<std::size_t>(kW * kH));
      scene.render(out.k, out.world_cam.back(), out.left.back().data(), out.right.back().data());
    }
    return out;
  }();
  return f;
}

bool all_finite(const msg::VisualOdometry& o) {
  bool ok = true;
  for (double v : o.translation_m()) ok = ok && std::isfinite(v);
  for (double v : o.rotation_q()) ok = ok && std::isfinite(v);
  for (double v : o.covariance()) ok = ok && std::isfinite(v);
  for (double v : o.accumulated_position_m()) ok = ok && std::isfinite(v);
  return ok;
}

class StereoVoModule : public ::testing::Test {
 protected:
  void SetUp() override { configure(""); }
  void configure(const std::string& yaml) {
    Result<config::Config> c = config::Config::load_string(yaml, "test.yaml");
    ASSERT_TRUE(c.is_ok());
    cfg_ = *c;
    scheduler_ = std::make_unique<runtime::ReplayScheduler>(cfg_);
    module_ = std::make_unique<StereoVo>();
    scheduler_->add_module(*module_);
    const Status st = scheduler_->configure();
    ASSERT_TRUE(st.is_ok()) << st.to_string();
    rig_ = sim::default_stereo_rig();
    const vo::Intrinsics& k = frames().k;
    for (int side = 0; side < 2; ++side) {
      msg::CameraInfo& info = info_[side];
      info.camera_frame(side == 0 ? msg::FRAME_CAMERA_LEFT : msg::FRAME_CAMERA_RIGHT);
      info.width_px(kW);
      info.height_px(kH);
      info.distortion_model(msg::DISTORTION_NONE);
      info.k({k.fx_px, 0, k.cx_px, 0, k.fy_px, k.cy_px, 0, 0, 1});
      info.d().fill(0.0);
      info.r({1, 0, 0, 0, 1, 0, 0, 0, 1});
      info.p({k.fx_px, 0, k.cx_px, side == 0 ? 0.0 : -k.fx_px * k.baseline_m, 0, k.fy_px, k.cy_px, 0, 0, 0, 1, 0});
      const Eigen::Vector3d t = side == 0 ? rig_.t_body_left_m : rig_.t_body_right_m();
      info.t_body_camera_m({t.x(), t.y(), t.z()});
      info.q_body_camera({rig_.q_body_cam.w(), rig_.q_body_cam.x(), rig_.q_body_cam.y(), rig_.q_body_cam.z()});
    }
    for (msg::ImagePlane* p : {&image_.left(), &image_.right()}) {
      p->width_px(kW);
      p->height_px(kH);
      p->stride_bytes(kW);
      p->encoding(msg::PIXEL_ENCODING_MONO8);
      p->data().assign(static_cast<std::size_t>(kW * kH), 0);
    }
  }
  void send_info(TimeNs t) {
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::camera_info_left, &info_[0], t).is_ok());
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::camera_info_right, &info_[1], t).is_ok());
  }
  void frame(int i, TimeNs t) {
    std::copy(frames().left[static_cast<std::size_t>(i)].begin(), frames().left[static_cast<std::size_t>(i)].end(),
              image_.left().data().begin());
    std::copy(frames().right[static_cast<std::size_t>(i)].begin(), frames().right[static_cast<std::size_t>(i)].end(),
              image_.right().data().begin());
    send(t);
  }
  void send(TimeNs t) {
    image_.timestamp_sample(t);
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::stereo_image, &image_, t + 30 * kNsPerMs).is_ok());
  }
  // True body_prev <- body_cur between frames a and b.
  vo::Rigid truth(int a, int b) const {
    const vo::Rigid body_cam{rig_.q_body_cam.toRotationMatrix(), rig_.t_body_left_m};
    const vo::Rigid cam = frames().world_cam[static_cast<std::size_t>(a)].inverse() * frames().world_cam[static_cast<std::size_t>(b)];
    return body_cam * cam * body_cam.inverse();
  }
  void expect_motion(const msg::VisualOdometry& o, const vo::Rigid& t, double tol_m, const char* what) {
    const Eigen::Vector3d p(o.translation_m()[0], o.translation_m()[1], o.translation_m()[2]);
    const Eigen::Quaterniond q(o.rotation_q()[0], o.rotation_q()[1], o.rotation_q()[2], o.rotation_q()[3]);
    EXPECT_LT((p - t.t).norm(), tol_m) << what << ": " << p.transpose() << " vs " << t.t.transpose();
    EXPECT_LT(vo::so3_log(q.toRotationMatrix() * t.r.transpose()).norm(), 2e-3) << what;
  }
  const runtime::HealthState& health() const { return scheduler_->health(0); }

  config::Config cfg_ = config::Config::empty();
  std::unique_ptr<runtime::ReplayScheduler> scheduler_;
  std::unique_ptr<StereoVo> module_;
  sim::StereoRig rig_;
  std::array<msg::CameraInfo, 2> info_;
  msg::StereoImage image_;
};

constexpr TimeNs kT0 = kNsPerSecond;

TEST_F(StereoVoModule, PublishesTheBodyMotionWithItsCovarianceAndChains) {
  send_info(kT0 - 500 * kNsPerMs);
  frame(0, kT0);
  EXPECT_EQ(module_->counters().published, 0u);  // the first pair has nothing to relate to
  std::uint64_t prev_t = static_cast<std::uint64_t>(kT0);
  for (int i = 1; i < kFrames; ++i) {
    frame(i, kT0 + i * kPeriod_ns);
    ASSERT_EQ(module_->counters().published, static_cast<std::uint64_t>(i));
    const msg::VisualOdometry& o = module_->last_output();
    EXPECT_EQ(o.status(), msg::VO_STATUS_OK) << i;
    EXPECT_EQ(o.timestamp_sample(), static_cast<std::uint64_t>(kT0 + i * kPeriod_ns));
    EXPECT_EQ(o.timestamp_sample_prev_ns(), prev_t);
    prev_t = o.timestamp_sample();
    EXPECT_GT(o.inlier_count(), 100u);
    EXPECT_TRUE(all_finite(o));
    // The filter needs a few frames to learn the velocity; its output lags at first.
    expect_motion(o, truth(i - 1, i), i < 3 ? 0.06 : 0.02, "relative");
    Eigen::Map<const Eigen::Matrix<double, 6, 6, Eigen::RowMajor>> cov(o.covariance().data());
    EXPECT_LT((cov - cov.transpose()).norm(), 1e-12);
    EXPECT_GT(cov.llt().info() == Eigen::Success ? 1 : 0, 0) << "covariance not positive definite";
    EXPECT_LT(std::sqrt(cov(0, 0)), 0.05);
  }
  const msg::VisualOdometry& o = module_->last_output();
  const vo::Rigid acc = truth(0, kFrames - 1);
  const Eigen::Vector3d p(o.accumulated_position_m()[0], o.accumulated_position_m()[1], o.accumulated_position_m()[2]);
  std::printf("accumulated %.3f m vs %.3f m true, error %.1f mm\n", p.norm(), acc.t.norm(), 1e3 * (p - acc.t).norm());
  EXPECT_LT((p - acc.t).norm(), 0.05 * acc.t.norm());
  EXPECT_EQ(health().state, msg::MODULE_STATE_RUNNING);
  EXPECT_FALSE(health().fault_active);
}

TEST_F(StereoVoModule, RawEstimateWithoutTheFilterIsExactOnEveryFrame) {
  configure("stereo_vo:\n  kalman: false\n");
  send_info(kT0 - 500 * kNsPerMs);
  for (int i = 0; i < 4; ++i) {
    frame(i, kT0 + i * kPeriod_ns);
    if (i > 0) expect_motion(module_->last_output(), truth(i - 1, i), 0.006, "raw");
  }
}

TEST_F(StereoVoModule, FaultsGiveAStatusAHealthEventAndNoNaN) {
  send_info(kT0 - 500 * kNsPerMs);
  frame(0, kT0);
  frame(1, kT0 + kPeriod_ns);
  frame(2, kT0 + 2 * kPeriod_ns);
  ASSERT_EQ(module_->last_output().status(), msg::VO_STATUS_OK);
  // Frozen: the same bytes again.
  send(kT0 + 3 * kPeriod_ns);
  EXPECT_EQ(module_->last_output().status(), msg::VO_STATUS_FROZEN_IMAGE);
  EXPECT_EQ(health().fault_code, StereoVo::kFaultFrozen);
  EXPECT_TRUE(all_finite(module_->last_output()));
  // The reference was kept: the prediction spans the two periods.
  EXPECT_EQ(module_->last_output().timestamp_sample_prev_ns(), static_cast<std::uint64_t>(kT0 + 2 * kPeriod_ns));
  const double cov_ok = module_->last_output().covariance()[0];
  // Blank.
  std::fill(image_.left().data().begin(), image_.left().data().end(), 0);
  std::fill(image_.right().data().begin(), image_.right().data().end(), 0);
  send(kT0 + 4 * kPeriod_ns);
  EXPECT_EQ(module_->last_output().status(), msg::VO_STATUS_BLANK_IMAGE);
  EXPECT_EQ(health().fault_code, StereoVo::kFaultBlank);
  EXPECT_TRUE(all_finite(module_->last_output()));
  EXPECT_GT(module_->last_output().covariance()[0], cov_ok);  // the prediction grows
  // Featureless: a smooth ramp (contrast, but no blob or corner).
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x) {
      image_.left().data()[static_cast<std::size_t>(y * kW + x)] = static_cast<std::uint8_t>(x * 200 / kW + 20);
      image_.right().data()[static_cast<std::size_t>(y * kW + x)] = static_cast<std::uint8_t>(x * 200 / kW + 20);
    }
  send(kT0 + 5 * kPeriod_ns);
  EXPECT_EQ(module_->last_output().status(), msg::VO_STATUS_FAILED_FEW_FEATURES);
  EXPECT_EQ(health().fault_code, StereoVo::kFaultFewFeatures);
  EXPECT_TRUE(all_finite(module_->last_output()));
  // Recovers: frame 3 relates to the kept reference (frame 2) across the gap.
  frame(3, kT0 + 6 * kPeriod_ns);
  EXPECT_EQ(module_->last_output().status(), msg::VO_STATUS_OK);
  EXPECT_EQ(module_->last_output().timestamp_sample_prev_ns(), static_cast<std::uint64_t>(kT0 + 2 * kPeriod_ns));
  expect_motion(module_->last_output(), truth(2, 3), 0.03, "after the faults");
  EXPECT_FALSE(health().fault_active);
  EXPECT_GE(health().fault_count, 3u);
  EXPECT_EQ(module_->counters().frozen, 1u);
  EXPECT_EQ(module_->counters().blank, 1u);
  EXPECT_EQ(module_->counters().few_features, 1u);
}

TEST_F(StereoVoModule, UnrelatedImagesFailRansacOrMatchingWithoutNaN) {
  send_info(kT0 - 500 * kNsPerMs);
  frame(0, kT0);
  frame(1, kT0 + kPeriod_ns);
  // A different scene: random noise pairs with no consistent geometry.
  std::uint64_t s = 5;
  for (auto& v : image_.left().data()) v = static_cast<std::uint8_t>((s = s * 6364136223846793005ull + 1) >> 56);
  for (auto& v : image_.right().data()) v = static_cast<std::uint8_t>((s = s * 6364136223846793005ull + 1) >> 56);
  send(kT0 + 2 * kPeriod_ns);
  const msg::VoStatus st = module_->last_output().status();
  EXPECT_TRUE(st == msg::VO_STATUS_FAILED_RANSAC || st == msg::VO_STATUS_FAILED_FEW_FEATURES) << st;
  EXPECT_TRUE(all_finite(module_->last_output()));
  EXPECT_TRUE(health().fault_active);
}

TEST_F(StereoVoModule, NoCalibrationOrWrongSizeIsReported) {
  frame(0, kT0);
  EXPECT_EQ(module_->last_output().status(), msg::VO_STATUS_NO_CALIBRATION);
  EXPECT_EQ(health().fault_code, StereoVo::kFaultNoCalibration);
  send_info(kT0 + 100 * kNsPerMs);
  image_.right().width_px(kW - 2);
  send(kT0 + kPeriod_ns);
  EXPECT_EQ(module_->last_output().status(), msg::VO_STATUS_NO_CALIBRATION);
  EXPECT_EQ(health().fault_code, StereoVo::kFaultBadImage);
  EXPECT_TRUE(all_finite(module_->last_output()));
}

TEST_F(StereoVoModule, RectifiesWhenTheCameraInfoSaysSo) {
  // A tiny radial term forces the remap path; the motion stays right.
  for (auto& info : info_) info.distortion_model(msg::DISTORTION_RADTAN), info.d()[0] = 1e-7;
  send_info(kT0 - 500 * kNsPerMs);
  for (int i = 0; i < 4; ++i) frame(i, kT0 + i * kPeriod_ns);
  EXPECT_EQ(module_->counters().remapped, 4u);
  EXPECT_EQ(module_->last_output().status(), msg::VO_STATUS_OK);
  expect_motion(module_->last_output(), truth(2, 3), 0.03, "remapped");
  test::AllocationScope scope;
  for (int i = 4; i < kFrames; ++i) frame(i, kT0 + i * kPeriod_ns);
  EXPECT_EQ(scope.allocations(), 0u);
}

TEST_F(StereoVoModule, SteadyStateDoesNotAllocateAndStaysInBudget) {
  std::printf("stereo_vo configure: %llu bytes of budget %llu\n", static_cast<unsigned long long>(health().memory_used_bytes),
              static_cast<unsigned long long>(health().memory_budget_bytes));
  EXPECT_LE(health().memory_used_bytes, health().memory_budget_bytes);
  send_info(kT0 - 500 * kNsPerMs);
  for (int i = 0; i < 3; ++i) frame(i, kT0 + i * kPeriod_ns);
  test::AllocationScope scope;
  for (int i = 3; i < kFrames; ++i) frame(i, kT0 + i * kPeriod_ns);
  send(kT0 + kFrames * kPeriod_ns);  // frozen path
  std::fill(image_.left().data().begin(), image_.left().data().end(), 0);
  send(kT0 + (kFrames + 1) * kPeriod_ns);  // blank path
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_EQ(module_->counters().ok, static_cast<std::uint64_t>(kFrames - 1));
}

TEST_F(StereoVoModule, BayerFramesAreDemosaickedWithoutAllocating) {
  // A grey scene is its own RGGB mosaic (all channels equal): the simulator's encoding.
  image_.left().encoding(msg::PIXEL_ENCODING_BAYER_RGGB8);
  image_.right().encoding(msg::PIXEL_ENCODING_BAYER_RGGB8);
  send_info(kT0 - 500 * kNsPerMs);
  for (int i = 0; i < 3; ++i) frame(i, kT0 + i * kPeriod_ns);
  test::AllocationScope scope;
  for (int i = 3; i < kFrames; ++i) frame(i, kT0 + i * kPeriod_ns);
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_EQ(module_->counters().ok, static_cast<std::uint64_t>(kFrames - 1));
  expect_motion(module_->last_output(), truth(kFrames - 2, kFrames - 1), 0.03, "bayer");
}

}  // namespace
}  // namespace rivermap::modules
