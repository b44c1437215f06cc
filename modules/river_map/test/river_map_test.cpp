// The river map through the replay scheduler: analytic projection, a straight
// river of known width, unobserved cells, tile eviction and republishing,
// faults, and no allocation in the steady state.
#include "modules/river_map/river_map.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>
#include <numbers>

#include "platform/runtime/replay_scheduler.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::modules {
namespace {

using river_map::CameraModel;
using river_map::CameraPose;

constexpr TimeNs kMs = kNsPerMs;
constexpr int kW = 640, kH = 480;
constexpr double kF_px = 400.0;
constexpr double kPitchDown_rad = 30.0 * std::numbers::pi / 180.0;
constexpr double kHeight_m = 4.0;
constexpr double kHalfWidth_m = 10.0;  // river |north| < 10 m: 20 m wide, along east
constexpr std::uint8_t kRiverByte = 230, kShoreByte = 20;
constexpr double kDeg = std::numbers::pi / 180.0;

// Camera looking forward (body x), pitched down: the simulator's construction.
Eigen::Quaterniond q_body_cam() {
  Eigen::Matrix3d r;
  r << 0, 0, 1, 1, 0, 0, 0, 1, 0;
  return Eigen::Quaterniond(Eigen::AngleAxisd(-kPitchDown_rad, Eigen::Vector3d::UnitY()).toRotationMatrix() * r);
}
// Flying east, level: FRD -> ENU is 180 deg about x.
const Eigen::Quaterniond kEastLevel(0, 1, 0, 0);

CameraModel camera() {
  CameraModel c;
  c.k << kF_px, 0, 0.5 * kW - 0.5, 0, kF_px, 0.5 * kH - 0.5, 0, 0, 1;
  c.width_px = kW;
  c.height_px = kH;
  river_map::set_view_limit(c);
  return c;
}

TEST(WaterProjection, PixelGroundPointsByHand) {
  const CameraModel cam = camera();
  CameraPose pose;
  pose.r_world_cam = (kEastLevel * q_body_cam()).toRotationMatrix();
  pose.p_world_m = Eigen::Vector3d(0, 0, kHeight_m);
  const double cx = 0.5 * kW - 0.5, cy = 0.5 * kH - 0.5;
  // Principal point: 30 deg below the horizontal, straight ahead (east).
  auto g = river_map::pixel_on_water(cam, pose, cx, cy, 0.0);
  ASSERT_TRUE(g);
  EXPECT_NEAR(g->x(), kHeight_m / std::tan(30 * kDeg), 1e-9);
  EXPECT_NEAR(g->y(), 0.0, 1e-9);
  EXPECT_NEAR(g->z(), 0.0, 1e-12);
  // 10 deg further down: 40 deg below the horizontal.
  g = river_map::pixel_on_water(cam, pose, cx, cy + kF_px * std::tan(10 * kDeg), 0.0);
  ASSERT_TRUE(g);
  EXPECT_NEAR(g->x(), kHeight_m / std::tan(40 * kDeg), 1e-9);
  // 100 px right on the principal row: slant range along the axis 8 m, 2 m to the right (south).
  g = river_map::pixel_on_water(cam, pose, cx + 100, cy, 0.0);
  ASSERT_TRUE(g);
  EXPECT_NEAR(g->x(), kHeight_m / std::tan(30 * kDeg), 1e-9);
  EXPECT_NEAR(g->y(), -8.0 * 100 / kF_px, 1e-9);
  // The top row looks 1.0 deg above the horizontal... (30 deg - atan(239.5 / 400) = -0.9 deg): no water.
  EXPECT_FALSE(river_map::pixel_on_water(cam, pose, cx, 0, 0.0));
  // Forward projection inverts it.
  const Eigen::Vector3d p_cam = pose.r_world_cam.transpose() * (Eigen::Vector3d(5.0, -3.0, 0.0) - pose.p_world_m);
  const auto uv = river_map::project_camera_point(cam, p_cam);
  ASSERT_TRUE(uv);
  g = river_map::pixel_on_water(cam, pose, uv->x(), uv->y(), 0.0);
  ASSERT_TRUE(g);
  EXPECT_NEAR(g->x(), 5.0, 1e-9);
  EXPECT_NEAR(g->y(), -3.0, 1e-9);
  // Behind the camera: nothing.
  EXPECT_FALSE(river_map::project_camera_point(cam, Eigen::Vector3d(0, 0, -1)));
}

TEST(WaterProjection, RadTanDistortionMovesOffAxisPixelsOnly) {
  CameraModel cam = camera();
  cam.distortion = river_map::Distortion::kRadTan;
  cam.d = {-0.2, 0.05, 0.0, 0.0, 0.0};
  const auto c = river_map::project_camera_point(cam, Eigen::Vector3d(0, 0, 5));
  ASSERT_TRUE(c);
  EXPECT_NEAR(c->x(), 0.5 * kW - 0.5, 1e-9);
  const auto off = river_map::project_camera_point(cam, Eigen::Vector3d(0.5, 0, 1));  // x = 0.5
  ASSERT_TRUE(off);
  const double radial = 1 - 0.2 * 0.25 + 0.05 * 0.0625;
  EXPECT_NEAR(off->x(), kF_px * 0.5 * radial + 0.5 * kW - 0.5, 1e-9);
  EXPECT_FALSE(river_map::project_camera_point(cam, Eigen::Vector3d(10, 0, 1)));  // far out of view: not folded in
}

// Collects the published tiles: the latest per index and a count per index.
class TileSink final : public runtime::OutputSink {
 public:
  void on_output(const msgs::TopicInfo& topic, const void* m, std::span<const std::byte>) override {
    if (topic.id != msgs::TopicId::river_map_tile) return;
    ++total;
    if (!keep) return;  // copying allocates: off while allocations are counted
    const auto& t = *static_cast<const msg::RiverMapTile*>(m);
    latest[{t.tile_east(), t.tile_north()}] = t;
    ++count[{t.tile_east(), t.tile_north()}];
  }
  bool keep = true;
  std::map<std::pair<std::int32_t, std::int32_t>, msg::RiverMapTile> latest;
  std::map<std::pair<std::int32_t, std::int32_t>, int> count;
  int total = 0;
};

class RiverMapTest : public ::testing::Test {
 protected:
  void SetUp() override { configure(""); }
  void configure(const std::string& yaml) {
    if (scheduler_) scheduler_->stop();
    Result<config::Config> c = config::Config::load_string(yaml, "test.yaml");
    ASSERT_TRUE(c.is_ok());
    cfg_ = *c;
    scheduler_ = std::make_unique<runtime::ReplayScheduler>(cfg_);
    module_ = std::make_unique<RiverMap>();
    sink_ = std::make_unique<TileSink>();
    scheduler_->add_module(*module_);
    scheduler_->add_sink(*sink_);
    const Status st = scheduler_->configure();
    ASSERT_TRUE(st.is_ok()) << st.to_string();
    cam_ = camera();
    info_.camera_frame(msg::FRAME_CAMERA_LEFT);
    info_.width_px(kW);
    info_.height_px(kH);
    info_.k({cam_.k(0, 0), 0, cam_.k(0, 2), 0, cam_.k(1, 1), cam_.k(1, 2), 0, 0, 1});
    info_.t_body_camera_m({0, 0, 0});
    const Eigen::Quaterniond q = q_body_cam();
    info_.q_body_camera({q.w(), q.x(), q.y(), q.z()});
    pose_.frame(msg::FRAME_WORLD_ENU);
    image_.camera_frame(msg::FRAME_CAMERA_LEFT);
    image_.width_px(kW);
    image_.height_px(kH);
    image_.probability().assign(kW * kH, 255);
    next_pose_ = 0;
  }
  // Body position at t: east at speed_ from start_east_, 4 m up.
  Eigen::Vector3d position(TimeNs t) const {
    return {start_east_ + speed_m_s_ * static_cast<double>(t) / kNsPerSecond + jump_east_m_, 0.0, kHeight_m};
  }
  void poses_until(TimeNs t) {
    for (; next_pose_ <= t; next_pose_ += 10 * kMs) {
      const Eigen::Vector3d p = position(next_pose_);
      pose_.timestamp_sample(next_pose_);
      pose_.position_m({p.x(), p.y(), p.z()});
      pose_.orientation_q({kEastLevel.w(), kEastLevel.x(), kEastLevel.y(), kEastLevel.z()});
      ASSERT_TRUE(scheduler_->inject(msgs::TopicId::gt_pose, &pose_, next_pose_).is_ok());
    }
  }
  void send_info(TimeNs t) { ASSERT_TRUE(scheduler_->inject(msgs::TopicId::camera_info_left, &info_, t).is_ok()); }
  // The straight river rendered by ray casting every pixel onto the water (no allocation).
  void render(TimeNs t) {
    CameraPose cp;
    cp.r_world_cam = (kEastLevel * q_body_cam()).toRotationMatrix();
    cp.p_world_m = position(t);
    std::uint8_t* o = image_.probability().data();
    for (int v = 0; v < kH; ++v) {
      for (int u = 0; u < kW; ++u) {
        const auto g = river_map::pixel_on_water(cam_, cp, u, v, 0.0);
        o[v * kW + u] = !g ? 255 : std::fabs(g->y()) < kHalfWidth_m ? kRiverByte : kShoreByte;
      }
    }
  }
  void frame_at(TimeNs t, bool draw = true) {
    poses_until(t + 50 * kMs);
    if (draw) render(t);
    image_.timestamp_sample(t);
    const auto t0 = std::chrono::steady_clock::now();
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::river_probability, &image_, t + 50 * kMs).is_ok());
    step_s_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
  const runtime::HealthState& health() const { return scheduler_->health(0); }

  config::Config cfg_ = config::Config::empty();
  std::unique_ptr<runtime::ReplayScheduler> scheduler_;
  std::unique_ptr<RiverMap> module_;
  std::unique_ptr<TileSink> sink_;
  CameraModel cam_;
  msg::CameraInfo info_;
  msg::PoseEstimate pose_;
  msg::RiverProbabilityImage image_;
  TimeNs next_pose_ = 0;
  double step_s_ = 0.0;  // [s] wall time spent delivering probability images
  double start_east_ = 0.0, speed_m_s_ = 4.0, jump_east_m_ = 0.0;
};

TEST_F(RiverMapTest, OnePixelBlockLandsOnItsHandComputedGroundPoint) {
  speed_m_s_ = 0.0;
  send_info(0);
  // Only the block u in [280, 360], v in [230, 250] about the principal point is evaluated (river).
  for (int v = 230; v <= 250; ++v)
    for (int u = 280; u <= 360; ++u) image_.probability()[static_cast<std::size_t>(v * kW + u)] = 254;
  frame_at(kNsPerSecond, false);
  ASSERT_EQ(module_->counters().integrated, 1u);
  // The principal ray meets the water 4 / tan 30 = 6.93 m ahead. By hand, the cell
  // centres at 6.75 m and 7.25 m east project to rows 244.0 and 231.7 (6.25 m: 257.8,
  // 7.75 m: 220.6), and those at north +-0.25, +-0.75 to columns within +-38.2 px
  // (+-1.25: 63.7 px): 2 x 4 cells, each with one image's evidence.
  const double d = kHeight_m / std::tan(kPitchDown_rad);
  const auto l = module_->log_odds_at(d, 0.1);
  ASSERT_TRUE(l);
  EXPECT_NEAR(*l, 1.0, 1e-3);  // one image: log_odds_update_max
  EXPECT_EQ(module_->counters().cells_updated, 8u);
  for (double e : {6.75, 7.25})
    for (double n : {-0.75, -0.25, 0.25, 0.75}) EXPECT_TRUE(module_->log_odds_at(e, n)) << e << " " << n;
  EXPECT_FALSE(module_->log_odds_at(6.25, 0.25));
  EXPECT_FALSE(module_->log_odds_at(7.75, 0.25));
  EXPECT_FALSE(module_->log_odds_at(6.75, 1.25));
}

TEST_F(RiverMapTest, StraightRiverOfKnownWidthWithinOneCell) {
  send_info(0);
  for (int k = 0; k < 30; ++k) frame_at(kNsPerSecond + k * 500 * kMs);  // 60 m east at 4 m/s, 2 Hz
  EXPECT_EQ(module_->counters().integrated, 30u);
  const double res = module_->resolution_m();
  std::size_t observed = 0, wrong = 0, far_wrong = 0;
  for (double e = 20.25; e < 55.0; e += res) {
    for (double n = -14.75; n < 15.0; n += res) {
      const auto l = module_->log_odds_at(e, n);
      if (!l) {
        // Everything within the river and a few metres of shore is seen.
        EXPECT_GT(std::fabs(n), 13.0) << "unobserved at " << e << ", " << n;
        continue;
      }
      ++observed;
      const bool river = *l > 0.0, truth = std::fabs(n) < kHalfWidth_m;
      if (river != truth) {
        ++wrong;
        if (std::fabs(std::fabs(n) - kHalfWidth_m) > res) ++far_wrong;
      }
    }
  }
  std::printf("straight river: %zu observed cells, %zu wrong (all within a cell of a bank: %s); %.3f ms per image\n",
              observed, wrong, far_wrong == 0 ? "yes" : "no", 1e3 * step_s_ / 30);
  EXPECT_GT(observed, 3000u);
  EXPECT_EQ(far_wrong, 0u);
  EXPECT_EQ(health().state, msg::MODULE_STATE_RUNNING);
}

TEST_F(RiverMapTest, UnobservedStaysUnobserved) {
  send_info(0);
  for (int k = 0; k < 10; ++k) frame_at(kNsPerSecond + k * 500 * kMs);
  EXPECT_FALSE(module_->log_odds_at(-5.0, 0.0));   // behind the start
  EXPECT_FALSE(module_->log_odds_at(10.0, 25.0));  // outside the frustum
  EXPECT_FALSE(module_->log_odds_at(60.0, 0.0));   // beyond max_range_m of the last camera (22 m)
  EXPECT_TRUE(module_->log_odds_at(30.0, 0.0));
  // An image evaluated nowhere adds nothing.
  const std::uint64_t cells = module_->counters().cells_updated;
  image_.probability().assign(kW * kH, 255);
  frame_at(kNsPerSecond + 10 * 500 * kMs, false);
  EXPECT_EQ(module_->counters().cells_updated, cells);
  // Published tiles keep 0 for unobserved cells.
  module_->publish_dirty();
  ASSERT_FALSE(sink_->latest.empty());
  const msg::RiverMapTile& t = sink_->latest.begin()->second;
  const std::size_t zeros = static_cast<std::size_t>(std::count(t.cells().begin(), t.cells().end(), 0));
  EXPECT_GT(zeros, 0u);
  EXPECT_LT(zeros, t.cells().size());
}

TEST_F(RiverMapTest, TilesLeaveTheWorkingAreaArePublishedAndReused) {
  configure("river_map: {tile_cells: 32, tile_pool: 16, max_range_m: 12, working_margin_m: 4, publish_period_s: 1000}");
  send_info(0);
  for (int k = 0; k < 50; ++k) frame_at(kNsPerSecond + k * 500 * kMs);  // 100 m east, 16 m tiles
  const RiverMap::Counters& c = module_->counters();
  std::printf("eviction: %llu evicted, %llu published, %zu tiles in the log\n",
              static_cast<unsigned long long>(c.tiles_evicted), static_cast<unsigned long long>(c.tiles_published),
              sink_->latest.size());
  EXPECT_GT(c.tiles_evicted, 0u);
  EXPECT_EQ(c.pool_exhausted, 0u);
  EXPECT_GT(c.slots_reused, 0u);  // more tiles than slots
  EXPECT_GE(sink_->latest.size(), 8u);
  // Round trip: the tile of (10, 5) left the working area; its message decodes to the evidence.
  const auto& t = sink_->latest.at({0, 0});
  EXPECT_EQ(t.size_cells(), 32);
  EXPECT_FLOAT_EQ(t.resolution_m(), 0.5f);
  EXPECT_DOUBLE_EQ(t.origin_east_m(), 0.0);
  const std::uint8_t v = t.cells()[static_cast<std::size_t>(10 * 32 + 20)];  // cell (20, 10): (10.25, 5.25)
  ASSERT_NE(v, 0);
  EXPECT_GT(v, 128);  // river
  // A tile still in the pool: what is published equals the grid within half a step.
  module_->publish_dirty();
  const double e = 95.25, n = -3.25;
  const auto l = module_->log_odds_at(e, n);
  ASSERT_TRUE(l);
  const auto& last = sink_->latest.at({5, -1});
  const int gx = static_cast<int>(std::floor(e / 0.5)), gy = static_cast<int>(std::floor(n / 0.5));
  const std::uint8_t qq = last.cells()[static_cast<std::size_t>((gy + 32) * 32 + (gx - 5 * 32))];
  ASSERT_NE(qq, 0);
  EXPECT_NEAR((qq - 128) * last.log_odds_scale(), *l, 0.5 * last.log_odds_scale() + 1e-6);
}

TEST_F(RiverMapTest, DirtyTilesAreRepublishedPeriodicallyAndAtStop) {
  configure("river_map: {publish_period_s: 2}");
  speed_m_s_ = 0.5;
  send_info(0);
  for (int k = 0; k < 20; ++k) frame_at(kNsPerSecond + k * 500 * kMs);  // 10 s hovering forward
  ASSERT_FALSE(sink_->count.empty());
  EXPECT_GE(sink_->count.begin()->second, 4);  // every 2 s while dirty
  const int before = sink_->total;
  scheduler_->stop();  // the last version goes out at stop
  EXPECT_GT(sink_->total, before);
  const int after = sink_->total;
  module_->publish_dirty();  // nothing left dirty
  EXPECT_EQ(sink_->total, after);
}

TEST_F(RiverMapTest, SmallPoolIsExhaustedAndSaysSo) {
  // Flying 40 m east touches 2 x 5 tiles of 16 m, all kept in the working area by the margin.
  configure("river_map: {tile_cells: 32, tile_pool: 9, max_range_m: 10, working_margin_m: 100}");
  send_info(0);
  for (int k = 0; k < 20; ++k) frame_at(kNsPerSecond + k * 500 * kMs);
  EXPECT_GT(module_->counters().pool_exhausted, 0u);
  EXPECT_EQ(health().fault_code, RiverMap::kFaultPoolExhausted);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kError);
}

TEST_F(RiverMapTest, ConfigErrorsNameTheKey) {
  Result<config::Config> c = config::Config::load_string("river_map: {tile_cells: 16, tile_pool: 4}", "t.yaml");
  ASSERT_TRUE(c.is_ok());
  runtime::ReplayScheduler s(*c);
  RiverMap m;
  s.add_module(m);
  const Status st = s.configure();
  EXPECT_FALSE(st.is_ok());
  EXPECT_NE(st.message().find("river_map.tile_pool"), std::string::npos) << st.message();
}

TEST_F(RiverMapTest, BadInputsAreFaultsAndAddNothing) {
  frame_at(kNsPerSecond);  // no calibration yet
  EXPECT_EQ(health().fault_code, RiverMap::kFaultNoCalibration);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kError);
  send_info(kNsPerSecond + 100 * kMs);
  image_.width_px(320);  // size disagrees with the camera info
  frame_at(2 * kNsPerSecond);
  EXPECT_EQ(health().fault_code, RiverMap::kFaultBadImage);
  image_.width_px(kW);
  image_.probability().resize(kW * kH - 1);  // size disagrees with width * height
  frame_at(3 * kNsPerSecond, false);
  EXPECT_EQ(module_->counters().bad_image, 2u);
  image_.probability().assign(kW * kH, 255);
  // NaN pose: ignored, reported.
  pose_.timestamp_sample(next_pose_);
  pose_.position_m({std::nan(""), 0, 4});
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::gt_pose, &pose_, next_pose_).is_ok());
  EXPECT_EQ(health().fault_code, RiverMap::kFaultNanInput);
  EXPECT_EQ(module_->counters().nan_inputs, 1u);
  // No pose near the image time.
  image_.timestamp_sample(next_pose_ + 5 * kNsPerSecond);
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::river_probability, &image_, next_pose_ + 5 * kNsPerSecond).is_ok());
  EXPECT_EQ(health().fault_code, RiverMap::kFaultNoPose);
  EXPECT_EQ(module_->counters().cells_updated, 0u);
  // NaN camera info: ignored, calibration withdrawn.
  info_.k({std::nan(""), 0, 0, 0, 1, 0, 0, 0, 1});
  send_info(next_pose_ + 5 * kNsPerSecond);
  EXPECT_EQ(health().fault_code, RiverMap::kFaultNanInput);
  // Recovers on good input.
  info_.k({cam_.k(0, 0), 0, cam_.k(0, 2), 0, cam_.k(1, 1), cam_.k(1, 2), 0, 0, 1});
  next_pose_ = 9 * kNsPerSecond;
  send_info(9 * kNsPerSecond);
  frame_at(10 * kNsPerSecond);
  EXPECT_EQ(module_->counters().integrated, 1u);
  EXPECT_FALSE(health().fault_active);
}

TEST_F(RiverMapTest, PoseJumpDoesNotPoisonTheMap) {
  send_info(0);
  for (int k = 0; k < 6; ++k) frame_at(kNsPerSecond + k * 500 * kMs);
  const std::uint64_t integrated = module_->counters().integrated;
  const auto before = module_->log_odds_at(15.0, 0.25);
  ASSERT_TRUE(before);
  // The estimator re-anchors 40 m north: the next images must not be integrated with a smeared pose.
  jump_east_m_ = 0.0;
  pose_.frame(msg::FRAME_WORLD_ENU);
  const TimeNs t_jump = kNsPerSecond + 6 * 500 * kMs;
  poses_until(t_jump - 10 * kMs);
  pose_.timestamp_sample(next_pose_);
  const Eigen::Vector3d p = position(next_pose_);
  pose_.position_m({p.x(), p.y() + 40.0, p.z()});
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::gt_pose, &pose_, next_pose_).is_ok());
  next_pose_ += 10 * kMs;
  EXPECT_EQ(module_->counters().pose_jumps, 1u);
  EXPECT_EQ(health().fault_code, RiverMap::kFaultPoseJump);
  // (poses_until continues on the old track: a second jump back, also caught.)
  for (int k = 0; k < 3; ++k) frame_at(t_jump + k * 500 * kMs);  // within jump_holdoff_s
  EXPECT_EQ(module_->counters().integrated, integrated);
  EXPECT_GE(module_->counters().no_pose, 3u);
  const auto after = module_->log_odds_at(15.0, 0.25);
  ASSERT_TRUE(after);
  EXPECT_EQ(*before, *after);
  // After the hold-off integration resumes.
  for (int k = 6; k < 9; ++k) frame_at(t_jump + k * 500 * kMs);
  EXPECT_GT(module_->counters().integrated, integrated);
}

TEST_F(RiverMapTest, AnImageAheadOfItsPoseWaitsForIt) {
  send_info(0);
  const TimeNs t = 2 * kNsPerSecond;
  poses_until(t - 100 * kMs);  // the estimator has not published the image's node yet
  render(t);
  image_.timestamp_sample(t);
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::river_probability, &image_, t).is_ok());
  EXPECT_EQ(module_->counters().deferred, 1u);
  EXPECT_EQ(module_->counters().integrated, 0u);
  poses_until(t + 20 * kMs);  // the pose arrives: integrated at the interpolated pose
  EXPECT_EQ(module_->counters().integrated, 1u);
  EXPECT_EQ(module_->counters().no_pose, 0u);
  // Same grid as an image that had its pose in time.
  const auto l = module_->log_odds_at(20.25, 0.25);
  ASSERT_TRUE(l);
  EXPECT_GT(*l, 0.0);
  const auto shore = module_->log_odds_at(28.25, 12.25);  // 20 m ahead of the camera at east 8 m
  ASSERT_TRUE(shore);
  EXPECT_LT(*shore, 0.0);
}

TEST_F(RiverMapTest, AltimeterSetsTheWaterPlaneWithinItsGate) {
  send_info(0);
  msg::Altimeter alt;
  alt.timestamp_sample(kNsPerSecond);
  alt.height_above_water_m(static_cast<float>(kHeight_m - 0.5));  // water 0.5 m above water_level_m
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::altimeter, &alt, kNsPerSecond).is_ok());
  frame_at(kNsPerSecond);
  EXPECT_EQ(module_->counters().altimeter_used, 1u);
  alt.timestamp_sample(kNsPerSecond + 500 * kMs);
  alt.height_above_water_m(static_cast<float>(kHeight_m - 3.0));  // a branch: outside the 2 m gate
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::altimeter, &alt, kNsPerSecond + 500 * kMs).is_ok());
  frame_at(kNsPerSecond + 500 * kMs);
  EXPECT_EQ(module_->counters().altimeter_rejected, 1u);
  EXPECT_EQ(module_->counters().integrated, 2u);
}

TEST_F(RiverMapTest, SteadyStateDoesNotAllocateAndStaysInBudget) {
  configure("river_map: {tile_cells: 32, tile_pool: 16, max_range_m: 12, working_margin_m: 4, publish_period_s: 1}");
  std::printf("river_map configure: %llu bytes of budget %llu\n",
              static_cast<unsigned long long>(health().memory_used_bytes),
              static_cast<unsigned long long>(health().memory_budget_bytes));
  EXPECT_LE(health().memory_used_bytes, health().memory_budget_bytes);
  send_info(0);
  for (int k = 0; k < 10; ++k) frame_at(kNsPerSecond + k * 500 * kMs);
  const std::uint64_t evicted = module_->counters().tiles_evicted;
  const std::uint64_t published = module_->counters().tiles_published;
  sink_->keep = false;
  test::AllocationScope scope;
  for (int k = 10; k < 50; ++k) frame_at(kNsPerSecond + k * 500 * kMs);  // eviction, slot reuse, timer
  const TimeNs t = kNsPerSecond + 50 * 500 * kMs;  // an image ahead of its pose
  poses_until(t - 100 * kMs);
  image_.timestamp_sample(t);
  ASSERT_TRUE(scheduler_->inject(msgs::TopicId::river_probability, &image_, t).is_ok());
  poses_until(t + 20 * kMs);
  image_.width_px(320);
  frame_at(kNsPerSecond + 51 * 500 * kMs, false);  // a bad path too
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_GT(module_->counters().tiles_evicted, evicted);
  EXPECT_GT(module_->counters().tiles_published, published);
  EXPECT_EQ(module_->counters().deferred, 1u);
}

TEST(RiverMapDefaults, DefaultConfigFitsTheBudget) {
  const config::Config cfg = config::Config::empty();
  runtime::ReplayScheduler s(cfg);
  RiverMap m;
  s.add_module(m);
  ASSERT_TRUE(s.configure().is_ok());
  std::printf("river_map default configure: %llu bytes of budget %llu\n",
              static_cast<unsigned long long>(s.health(0).memory_used_bytes),
              static_cast<unsigned long long>(s.health(0).memory_budget_bytes));
  EXPECT_LE(s.health(0).memory_used_bytes, s.health(0).memory_budget_bytes);
  s.stop();
}

}  // namespace
}  // namespace rivermap::modules
