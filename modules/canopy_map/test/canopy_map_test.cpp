// The canopy_map module through the replay scheduler: tiles published on the
// period and on eviction, the water level, faults, config errors, memory.
#include "modules/canopy_map/canopy_map.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <map>

#include "modules/canopy_map/test/scene.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::modules {
namespace {

constexpr TimeNs kMs = kNsPerMs;
constexpr TimeNs kScanPeriod = 25 * kMs;
constexpr double kDz = 0.25;
constexpr double kEps = 1e-4;

// Keeps the latest tile per index (allocates: not used in the allocation test).
class TileSink final : public runtime::OutputSink {
 public:
  void on_output(const msgs::TopicInfo& topic, const void* m, std::span<const std::byte>) override {
    if (topic.id != msgs::TopicId::canopy_map_tile) return;
    const auto& t = *static_cast<const msg::CanopyMapTile*>(m);
    latest[{t.tile_east(), t.tile_north()}] = t;
    ++count;
    evicted += t.evicted();
  }
  std::map<std::pair<std::int32_t, std::int32_t>, msg::CanopyMapTile> latest;
  std::size_t count = 0, evicted = 0;
};

class CountingSink final : public runtime::OutputSink {
 public:
  void on_output(const msgs::TopicInfo& topic, const void*, std::span<const std::byte>) override {
    if (topic.id == msgs::TopicId::canopy_map_tile) ++count;
  }
  std::size_t count = 0;
};

class CanopyMapTest : public ::testing::Test {
 protected:
  void SetUp() override { configure(""); }
  void configure(const std::string& yaml) {
    Result<config::Config> c = config::Config::load_string(yaml, "test.yaml");
    ASSERT_TRUE(c.is_ok());
    cfg_ = *c;
    scheduler_ = std::make_unique<runtime::ReplayScheduler>(cfg_);
    module_ = std::make_unique<CanopyMap>();
    scheduler_->add_module(*module_);
    scheduler_->add_sink(sink_);
    scheduler_->add_sink(counter_);
    const Status st = scheduler_->configure();
    ASSERT_TRUE(st.is_ok()) << st.to_string();
    cloud_.frame(msg::FRAME_WORLD_ENU);
    cloud_.points().reserve(msg::POINT_CLOUD_MAX_POINTS);
  }
  // The scene's sweep from o, split into clouds of at most one scan's worth... of points.
  void sweep_at(const std::array<double, 3>& o, bool with_branch = true) {
    send_points(canopy::test::sweep(scene_, o, with_branch), o);
  }
  // As clouds of one scan's size each (no allocation: cloud_ is reserved).
  void send_points(const std::vector<canopy::GridPoint>& pts, const std::array<double, 3>& o) {
    constexpr std::size_t kPerCloud = 1081;
    for (std::size_t i = 0; i < pts.size(); i += kPerCloud) {
      cloud_.points().clear();
      for (std::size_t k = i; k < std::min(pts.size(), i + kPerCloud); ++k) {
        msg::CloudPoint p;
        p.x_m(pts[k].x_m), p.y_m(pts[k].y_m), p.z_m(pts[k].z_m);
        p.kind(static_cast<msg::PointKind>(pts[k].kind));
        cloud_.points().push_back(p);
      }
      send(o);
    }
  }
  void send(const std::array<double, 3>& o) {
    cloud_.sensor_origin_m(o);
    cloud_.timestamp_sample(t_);
    ASSERT_TRUE(scheduler_->inject(msgs::TopicId::registered_cloud, &cloud_, t_ + 5 * kMs).is_ok());
    t_ += kScanPeriod;
  }
  // The latest published summary of the cell holding (east, north).
  struct Cell {
    std::uint8_t state = 0;
    float canopy = NAN, clearance = NAN, corridor = NAN;
  };
  Cell cell(double east_m, double north_m) const {
    const double edge = module_->grid().tile_edge_m(), r = module_->grid().config().resolution_m;
    const auto te = static_cast<std::int32_t>(std::floor(east_m / edge));
    const auto tn = static_cast<std::int32_t>(std::floor(north_m / edge));
    auto it = sink_.latest.find({te, tn});
    if (it == sink_.latest.end()) return {};
    const int cx = static_cast<int>(std::floor((east_m - te * edge) / r));
    const int cy = static_cast<int>(std::floor((north_m - tn * edge) / r));
    const std::size_t i = static_cast<std::size_t>(cy * msg::CANOPY_TILE_SIZE_CELLS + cx);
    return {it->second.state()[i], it->second.canopy_top_m()[i], it->second.clearance_m()[i], it->second.corridor_m()[i]};
  }
  const runtime::HealthState& health() const { return scheduler_->health(0); }
  // Lets mission time pass (timers fire); later clouds follow it.
  void wait(TimeNs dt_ns) {
    t_ += dt_ns;
    scheduler_->run_until(t_);
  }

  config::Config cfg_ = config::Config::empty();
  std::unique_ptr<runtime::ReplayScheduler> scheduler_;
  std::unique_ptr<CanopyMap> module_;
  TileSink sink_;
  CountingSink counter_;
  msg::PointCloud cloud_;
  canopy::test::Scene scene_;
  TimeNs t_ = kNsPerSecond;
};

TEST_F(CanopyMapTest, PublishesTheCanopyAndClearanceOfTheSceneOnThePeriod) {
  std::vector<std::vector<canopy::GridPoint>> sweeps;
  for (double x = -6.0; x <= 6.0 + 1e-9; x += 1.0) sweeps.push_back(canopy::test::sweep(scene_, {x, 0.0, 2.0}));
  const auto t0 = std::chrono::steady_clock::now();
  for (std::size_t i = 0; i < sweeps.size(); ++i) send_points(sweeps[i], {-6.0 + static_cast<double>(i), 0.0, 2.0});
  const double us = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
  std::printf("canopy_map: %llu clouds, %llu points: %.0f us per 1081-point cloud\n",
              static_cast<unsigned long long>(module_->counters().clouds),
              static_cast<unsigned long long>(module_->counters().points),
              us / static_cast<double>(module_->counters().clouds));
  wait(2 * kNsPerSecond);
  ASSERT_GT(sink_.latest.size(), 0u);
  EXPECT_EQ(sink_.evicted, 0u);
  const Cell open = cell(-3.25, 2.25);
  EXPECT_EQ(open.state, msg::CANOPY_CELL_OCCUPIED);
  EXPECT_NEAR(open.canopy, 12.0, kDz + kEps);
  EXPECT_NEAR(open.clearance, 12.0, kDz + kEps);
  const Cell branch = cell(5.25, 0.25);
  EXPECT_NEAR(branch.clearance, 4.0, kDz + kEps);
  EXPECT_NEAR(branch.canopy, 12.0, kDz + kEps);
  EXPECT_LE(branch.corridor, branch.clearance + kEps);
  const Cell far = cell(45.25, 0.25);
  EXPECT_EQ(far.state, msg::CANOPY_CELL_UNOBSERVED);
  EXPECT_TRUE(std::isnan(far.canopy) && std::isnan(far.clearance) && std::isnan(far.corridor));
  const msg::CanopyMapTile& t = sink_.latest.begin()->second;
  EXPECT_EQ(t.size_cells(), msg::CANOPY_TILE_SIZE_CELLS);
  EXPECT_FLOAT_EQ(t.resolution_m(), 0.5f);
  EXPECT_DOUBLE_EQ(t.origin_east_m(), t.tile_east() * 16.0);
  EXPECT_GT(t.timestamp_sample(), 0u);
  EXPECT_GE(t.timestamp(), t.timestamp_sample());
  // Nothing changed: the next period publishes nothing.
  const std::size_t n = counter_.count;
  wait(5 * kNsPerSecond);
  EXPECT_EQ(counter_.count, n);
  EXPECT_FALSE(health().fault_active);
}

TEST_F(CanopyMapTest, StopPublishesWhatChangedSinceTheLastPeriod) {
  sweep_at({0.0, 0.0, 2.0});
  ASSERT_EQ(counter_.count, 0u);  // before the first period
  scheduler_->stop();             // the end of the run: the last version goes out
  EXPECT_GT(counter_.count, 0u);
  EXPECT_EQ(cell(-3.25, 2.25).state, msg::CANOPY_CELL_OCCUPIED);
}

TEST_F(CanopyMapTest, ATileLeavingTheWorkingAreaIsPublishedOnceAndItsSlotReused) {
  sweep_at({0.0, 0.0, 2.0});
  wait(2 * kNsPerSecond);
  const std::size_t first = sink_.latest.size();
  ASSERT_GT(first, 0u);
  // Far downstream, with the pool no larger than one window: the old tiles must go.
  sweep_at({400.0, 0.0, 2.0});
  EXPECT_EQ(sink_.evicted, first);
  EXPECT_EQ(module_->counters().tiles_evicted, first);
  EXPECT_EQ(module_->counters().dropped_voxels, 0u);
  EXPECT_EQ(sink_.latest.at({0, 0}).evicted(), 1);
  EXPECT_NEAR(cell(-3.25, 2.25).canopy, 12.0, kDz + kEps);  // the evicted version keeps the data
  wait(2 * kNsPerSecond);
  EXPECT_GT(sink_.latest.count({25, 0}), 0u);  // the new area (400 m / 16 m)
  EXPECT_FALSE(health().fault_active);
}

TEST_F(CanopyMapTest, TheWaterLevelIsTrackedFromWaterReturns) {
  configure("canopy_map:\n  water_min_samples: 50\n");
  EXPECT_DOUBLE_EQ(module_->water_level_m(), 0.0);
  scene_.water_z_m = 0.75;
  scene_.canopy_z_m = 12.75;
  sweep_at({0.0, 0.0, 2.75});
  EXPECT_NEAR(module_->water_level_m(), 0.75, 1e-3);
  // A new tile far away is anchored at the tracked level; heights are above it.
  sweep_at({400.0, 0.0, 2.75}, false);
  scene_.canopy_half_extent_m = 1000;
  sweep_at({400.0, 0.0, 2.75}, false);
  wait(2 * kNsPerSecond);
  const Cell c = cell(403.25, 2.25);
  EXPECT_NEAR(c.canopy, 12.0, kDz + kEps);
  EXPECT_FLOAT_EQ(sink_.latest.at({25, 0}).water_level_m(), 0.75f);
}

TEST_F(CanopyMapTest, BadCloudsAreFaultsAndNeverReachTheMap) {
  cloud_.points().clear();
  msg::CloudPoint p;
  p.x_m(3.0f), p.y_m(0.0f), p.z_m(NAN);
  cloud_.points().push_back(p);
  p.z_m(6.0f);
  cloud_.points().push_back(p);
  send({0, 0, 2});
  EXPECT_EQ(module_->counters().nan_points, 1u);
  EXPECT_EQ(health().fault_code, CanopyMap::kFaultNanPoints);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kWarning);
  cloud_.frame(msg::FRAME_SWEEP_BASE);
  send({0, 0, 2});
  EXPECT_EQ(module_->counters().wrong_frame, 1u);
  EXPECT_EQ(health().fault_code, CanopyMap::kFaultWrongFrame);
  EXPECT_EQ(health().fault_severity, runtime::Severity::kError);
  cloud_.frame(msg::FRAME_WORLD_ENU);
  send({NAN, 0, 2});
  EXPECT_EQ(module_->counters().bad_origin, 1u);
  EXPECT_EQ(module_->counters().points, 1u);  // only the finite point of the first cloud
  // A clean cloud clears the fault.
  cloud_.points().resize(1);
  cloud_.points()[0].z_m(6.0f);
  send({0, 0, 2});
  EXPECT_FALSE(health().fault_active);
}

TEST_F(CanopyMapTest, AnExhaustedPoolIsAWarning) {
  configure("canopy_map:\n  pool_tiles: 2\n");
  sweep_at({0.0, 0.0, 2.0});
  EXPECT_GT(module_->counters().dropped_voxels, 0u);
  EXPECT_EQ(health().fault_code, CanopyMap::kFaultPoolExhausted);
  EXPECT_EQ(module_->grid().active_tiles(), 2u);
}

TEST_F(CanopyMapTest, ConfigErrorsNameTheKey) {
  const auto refused = [](const std::string& yaml) {
    Result<config::Config> c = config::Config::load_string(yaml, "test.yaml");
    EXPECT_TRUE(c.is_ok());
    runtime::ReplayScheduler s(*c);
    CanopyMap m;
    s.add_module(m);
    const Status st = s.configure();
    EXPECT_FALSE(st.is_ok());
    return st.to_string();
  };
  EXPECT_NE(refused("canopy_map:\n  max_ray_m: 50\n").find("canopy_map.max_ray_m"), std::string::npos);
  EXPECT_NE(refused("canopy_map:\n  pool_tiles: 4000\n").find("canopy_map.pool_tiles"), std::string::npos);
  EXPECT_NE(refused("canopy_map:\n  resolution_m: -1\n").find("canopy_map.resolution_m"), std::string::npos);
  EXPECT_NE(refused("canopy_map:\n  z_resolution: 1\n").find("canopy_map.z_resolution_m"), std::string::npos);
}

TEST_F(CanopyMapTest, SteadyStateDoesNotAllocateAndStaysInBudget) {
  std::printf("canopy_map configure: %llu bytes of budget %llu\n",
              static_cast<unsigned long long>(health().memory_used_bytes),
              static_cast<unsigned long long>(health().memory_budget_bytes));
  EXPECT_LE(health().memory_used_bytes, health().memory_budget_bytes);
  // A separate scheduler whose only sink does not allocate.
  scheduler_ = std::make_unique<runtime::ReplayScheduler>(cfg_);
  module_ = std::make_unique<CanopyMap>();
  scheduler_->add_module(*module_);
  scheduler_->add_sink(counter_);
  ASSERT_TRUE(scheduler_->configure().is_ok());
  std::vector<std::vector<canopy::GridPoint>> sweeps;
  const std::array<std::array<double, 3>, 6> origins{{{1, 0, 2}, {2, 0, 2}, {3, 0, 2}, {4, 0, 2}, {400, 0, 2}, {401, 0, 2}}};
  for (const auto& o : origins) sweeps.push_back(canopy::test::sweep(scene_, o));
  sweep_at({0.0, 0.0, 2.0});
  wait(2 * kNsPerSecond);
  const std::size_t before = counter_.count;
  test::AllocationScope scope;
  for (std::size_t i = 0; i < 4; ++i) send_points(sweeps[i], origins[i]);
  wait(3 * kNsPerSecond);  // periodic publication
  for (std::size_t i = 4; i < 6; ++i) send_points(sweeps[i], origins[i]);  // evictions
  cloud_.frame(msg::FRAME_SWEEP_BASE);
  send({0, 0, 2});  // a fault
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_GT(counter_.count, before);
  EXPECT_GT(module_->counters().tiles_evicted, 0u);
}

}  // namespace
}  // namespace rivermap::modules
