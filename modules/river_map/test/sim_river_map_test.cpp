// End to end against the simulator: a stretch of the smoke mission at 2 Hz,
// the river map built from the TRUE river masks (so that the figure measures
// the projection, the fusion and the products, not the segmentation) with
// ground-truth poses and the altimeter, graded as `rivermap eval` grades a run:
// map IoU and bank error against rt/gt/river_centerline, then the width
// product against the true widths.
#include <cstdlib>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <map>
#include <string>

#include "modules/river_map/river_map.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tools/eval/eval.hpp"
#include "tools/products/river/river_products.hpp"
#include "tools/sim/sim.hpp"

namespace rivermap::modules {
namespace {

constexpr std::uint64_t kSeed = 1;
constexpr double kDuration_s = 40.0;
constexpr double kCameraRate_hz = 2.0;

// Keeps the latest version of every published tile.
struct TileSink final : runtime::OutputSink {
  std::map<std::pair<std::int32_t, std::int32_t>, msg::RiverMapTile> latest;
  void on_output(const msgs::TopicInfo& topic, const void* m, std::span<const std::byte>) override {
    if (topic.id != msgs::TopicId::river_map_tile) return;
    const auto& t = *static_cast<const msg::RiverMapTile*>(m);
    latest[{t.tile_east(), t.tile_north()}] = t;
  }
};

TEST(SimRiverMap, TrueMasksGiveAnAccurateMapAndWidth) {
  const char* tmp = std::getenv("TMPDIR");
  const std::string path =
      std::string(tmp != nullptr ? tmp : "/tmp") + "/rivermap_river_map_sim_" + std::to_string(::getpid()) + ".mcap";
  ASSERT_TRUE(sim::simulate(sim::SimOptions{.mission = sim::Mission::kSmoke, .seed = kSeed,
                                            .duration_limit_s = kDuration_s, .camera_rate_hz = kCameraRate_hz},
                            path, nullptr)
                  .is_ok());
  const config::Config cfg = config::Config::empty();
  runtime::ReplayScheduler s(cfg);
  RiverMap map;
  TileSink sink;
  s.add_module(map);
  s.add_sink(sink);
  ASSERT_TRUE(s.configure().is_ok());
  record::McapInput in;
  ASSERT_TRUE(in.open(path).is_ok());
  runtime::InputSource::Item item{};
  msg::PoseEstimate pose;
  msg::CameraInfo info;
  msg::Altimeter alt;
  msg::GtRiverMask mask;
  msg::GtRiverCenterline gt_line;
  msg::RiverProbabilityImage prob;
  while (in.next(item)) {
    const msgs::TopicCodec& codec = *msgs::topic_info(item.topic).codec;
    void* target = nullptr;
    switch (item.topic) {
      case msgs::TopicId::gt_pose: target = &pose; break;
      case msgs::TopicId::camera_info_left: target = &info; break;
      case msgs::TopicId::altimeter: target = &alt; break;
      case msgs::TopicId::gt_river_mask: target = &mask; break;
      case msgs::TopicId::gt_river_centerline: target = &gt_line; break;
      default: continue;
    }
    ASSERT_TRUE(codec.deserialize(item.cdr, target).is_ok());
    if (item.topic == msgs::TopicId::gt_river_centerline) continue;
    if (item.topic != msgs::TopicId::gt_river_mask) {
      ASSERT_TRUE(s.inject(item.topic, target, item.log_time_ns).is_ok());
      continue;
    }
    // The segmentation's output format: 255 at and above the horizon, 254 water, 0 not.
    prob.timestamp_sample(mask.timestamp_sample());
    prob.camera_frame(mask.camera_frame());
    prob.width_px(mask.width_px());
    prob.height_px(mask.height_px());
    prob.probability().resize(mask.mask().size());
    const double c = 0.5 * (mask.width_px() - 1);
    for (int v = 0; v < mask.height_px(); ++v) {
      for (int u = 0; u < mask.width_px(); ++u) {
        const std::size_t i = static_cast<std::size_t>(v) * mask.width_px() + static_cast<std::size_t>(u);
        const bool sky = !std::isnan(mask.horizon_row_px()) && v <= mask.horizon_row_px() + mask.horizon_slope() * (u - c);
        prob.probability()[i] = sky ? 255 : mask.mask()[i] ? 254 : 0;
      }
    }
    ASSERT_TRUE(s.inject(msgs::TopicId::river_probability, &prob, item.log_time_ns).is_ok());
  }
  s.stop();
  std::remove(path.c_str());
  ASSERT_FALSE(sink.latest.empty());
  ASSERT_FALSE(gt_line.stations().empty());
  EXPECT_GT(map.counters().integrated, 60u);
  EXPECT_EQ(map.counters().no_pose, 0u);

  std::vector<eval::Station> stations;
  for (const msg::GtStation& g : gt_line.stations()) stations.push_back({g.station_m(), g.east_m(), g.north_m(), g.width_m()});
  const eval::Centerline centerline(stations);
  std::vector<eval::MapTile> tiles;
  std::vector<products::RiverTile> ptiles;
  for (const auto& [k, t] : sink.latest) {
    tiles.push_back({t.timestamp_sample(), t.tile_east(), t.tile_north(), t.resolution_m(), t.size_cells(), t.log_odds_scale(),
                     t.origin_east_m(), t.origin_north_m(), t.cells()});
    ptiles.push_back({t.timestamp_sample(), t.tile_east(), t.tile_north(), t.resolution_m(), t.size_cells(), t.log_odds_scale(),
                      t.origin_east_m(), t.origin_north_m(), t.cells()});
  }
  const eval::RiverMapResult r = eval::river_map_accuracy(tiles, centerline);
  ASSERT_TRUE(r.iou && r.bank_error_m);
  Result<products::RiverGrid> grid = products::mosaic(ptiles);
  ASSERT_TRUE(grid.is_ok());
  const products::CenterlineResult c = products::measure_width(*grid, products::RiverProductsOptions{});
  std::vector<eval::WidthRow> rows;
  for (const products::WidthStation& w : c.stations) rows.push_back({w.station_m, w.width_m, w.width_sigma_m, w.east_m, w.north_m});
  const eval::WidthResult wr = eval::width_error(rows, centerline);
  std::printf("sim river map (true masks, %.0f s): IoU %.3f, bank error %.2f m over %zu observed cells; width MAE %.2f m "
              "over %zu stations (%zu unobserved)\n",
              kDuration_s, *r.iou, *r.bank_error_m, r.observed_cells, wr.width_mae_m.value_or(NAN), wr.stations, wr.unobserved);
  EXPECT_GT(*r.iou, 0.85);
  EXPECT_LT(*r.bank_error_m, 1.5);
  ASSERT_TRUE(wr.width_mae_m);
  EXPECT_GE(wr.stations, 10u);
  EXPECT_LT(*wr.width_mae_m, 1.5);
}

}  // namespace
}  // namespace rivermap::modules
