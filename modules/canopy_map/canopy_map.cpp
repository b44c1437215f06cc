#include "modules/canopy_map/canopy_map.hpp"

#include <algorithm>
#include <cmath>
#include <string>

namespace rivermap::modules {

namespace {
constexpr std::size_t kCloudDepth = 4;  // scans waiting for the mapping thread (~1 MB each, reserved)
static_assert(canopy::CanopyGrid::kTileCells == msg::CANOPY_TILE_SIZE_CELLS);
static_assert(canopy::CanopyGrid::kColumns == msg::CANOPY_TILE_CELLS);

TimeNs seconds_to_ns(double s) { return static_cast<TimeNs>(std::llround(s * static_cast<double>(kNsPerSecond))); }

bool kind_of(msg::PointKind k, canopy::PointKind& out) {
  switch (k) {
    case msg::POINT_RETURN: out = canopy::PointKind::kReturn; return true;
    case msg::POINT_WATER: out = canopy::PointKind::kWater; return true;
    case msg::POINT_NO_RETURN: out = canopy::PointKind::kNoReturn; return true;
  }
  return false;
}
}  // namespace

Status CanopyMap::configure(runtime::ModuleContext& ctx) {
  ctx_ = &ctx;
  Result<config::Section> cfg = ctx.config().section(spec().name, kParams);
  if (!cfg) return cfg.status();
  canopy::GridConfig g;
  g.resolution_m = cfg->get_double("resolution_m");
  g.z_resolution_m = cfg->get_double("z_resolution_m");
  g.max_height_m = cfg->get_double("max_height_m");
  g.below_water_m = cfg->get_double("below_water_m");
  g.water_margin_m = cfg->get_double("water_margin_m");
  g.max_ray_m = cfg->get_double("max_ray_m");
  g.hit_guard_m = cfg->get_double("hit_guard_m");
  g.hit_log_odds = cfg->get_double("hit_log_odds");
  g.miss_log_odds = cfg->get_double("miss_log_odds");
  g.min_log_odds = cfg->get_double("min_log_odds");
  g.max_log_odds = cfg->get_double("max_log_odds");
  g.working_half_extent_m = cfg->get_double("working_half_extent_m");
  g.pool_tiles = static_cast<std::size_t>(cfg->get_int("pool_tiles"));
  if (g.max_ray_m > g.working_half_extent_m) {
    return Status(ErrorCode::kConfig,
                  "canopy_map.max_ray_m must not exceed canopy_map.working_half_extent_m (rays stay in the window)");
  }
  if (canopy::CanopyGrid::bytes_for(g) > kBudgetBytes / 2) {
    return Status(ErrorCode::kConfig, "canopy_map.pool_tiles: " + std::to_string(g.pool_tiles) + " tiles of " +
                                          std::to_string(canopy::CanopyGrid::bins_for(g)) +
                                          " bins (canopy_map.max_height_m, z_resolution_m) do not fit the " +
                                          std::to_string(kBudgetBytes / 2) + "-byte pool budget");
  }
  // The spec's ranges hold every other key; what is left is the quantized log-odds range.
  if (!grid_.configure(g)) {
    return Status(ErrorCode::kConfig,
                  "canopy_map.min_log_odds / canopy_map.max_log_odds: outside the grid's byte range of log-odds");
  }
  grid_.set_water_level(cfg->get_double("water_level_m"));
  water_min_samples_ = static_cast<std::uint64_t>(cfg->get_int("water_min_samples"));
  water_quantile_ = cfg->get_double("water_quantile");
  const auto window = static_cast<std::size_t>(cfg->get_int("water_window"));
  water_ring_.assign(window, 0.0f);
  water_scratch_.assign(window, 0.0f);
  summary_.assign(canopy::CanopyGrid::kColumns, canopy::ColumnSummary{});
  points_.reserve(msg::POINT_CLOUD_MAX_POINTS);
  evict_ = [this](const canopy::CanopyGrid::Tile& t) {
    // A failed publish is counted in publish_errors; the slot is reused anyway (the pool is fixed).
    static_cast<void>(publish(t, true));
    ++counters_.tiles_evicted;
  };

  Result<runtime::Publisher<msg::CanopyMapTile>> pub = ctx.advertise(msgs::topics::canopy_map_tile);
  if (!pub) return pub.status();
  pub_ = *pub;
  Status st = ctx.subscribe(msgs::topics::registered_cloud, kCloudDepth, [this](const msg::PointCloud& m) { on_cloud(m); });
  if (!st) return st;
  return ctx.add_timer(seconds_to_ns(cfg->get_double("publish_period_s")), [this](TimeNs) { on_tick(); });
}

void CanopyMap::track_water() {
  if (water_seen_ < water_min_samples_ || water_count_ == 0) return;
  std::copy_n(water_ring_.begin(), water_count_, water_scratch_.begin());
  const auto nth = static_cast<std::size_t>(std::lround(water_quantile_ * static_cast<double>(water_count_ - 1)));
  std::nth_element(water_scratch_.begin(), water_scratch_.begin() + static_cast<std::ptrdiff_t>(nth),
                   water_scratch_.begin() + static_cast<std::ptrdiff_t>(water_count_));
  grid_.set_water_level(water_scratch_[nth]);
}

void CanopyMap::on_cloud(const msg::PointCloud& m) {
  ++counters_.clouds;
  if (m.frame() != msg::FRAME_WORLD_ENU) {
    ++counters_.wrong_frame;
    ctx_->report_fault(runtime::Severity::kError, kFaultWrongFrame, "registered cloud not in FRAME_WORLD_ENU: dropped");
    fault_active_ = true;
    return;
  }
  const std::array<double, 3>& o = m.sensor_origin_m();
  if (!std::isfinite(o[0]) || !std::isfinite(o[1]) || !std::isfinite(o[2])) {
    ++counters_.bad_origin;
    ctx_->report_fault(runtime::Severity::kWarning, kFaultNanPoints, "registered cloud with a non-finite origin: dropped");
    fault_active_ = true;
    return;
  }
  points_.clear();
  std::uint64_t nan_points = 0;
  for (const msg::CloudPoint& p : m.points()) {
    canopy::PointKind kind{};
    if (!std::isfinite(p.x_m()) || !std::isfinite(p.y_m()) || !std::isfinite(p.z_m()) || !kind_of(p.kind(), kind)) {
      ++nan_points;
      continue;
    }
    if (kind == canopy::PointKind::kWater) {
      water_ring_[water_head_] = p.z_m();
      water_head_ = (water_head_ + 1) % water_ring_.size();
      water_count_ = std::min(water_count_ + 1, water_ring_.size());
      ++water_seen_;
      ++counters_.water_points;
    }
    points_.push_back({p.x_m(), p.y_m(), p.z_m(), kind});
  }
  counters_.points += points_.size();
  counters_.nan_points += nan_points;
  track_water();
  grid_.recentre(o[0], o[1], evict_);
  const canopy::CanopyGrid::InsertStats s = grid_.insert(o, points_, m.timestamp_sample());
  counters_.dropped_voxels += s.dropped_voxels;
  if (nan_points > 0) {
    ctx_->report_fault(runtime::Severity::kWarning, kFaultNanPoints, "non-finite points dropped");
    fault_active_ = true;
  } else if (s.dropped_voxels > 0) {
    ctx_->report_fault(runtime::Severity::kWarning, kFaultPoolExhausted, "tile pool exhausted: voxel updates dropped");
    fault_active_ = true;
  } else if (fault_active_) {
    ctx_->clear_fault();
    fault_active_ = false;
  }
}

void CanopyMap::on_tick() {
  for (canopy::CanopyGrid::Tile& t : grid_.tiles()) {
    if (!t.active || !t.dirty) continue;
    if (publish(t, false)) t.dirty = false;  // a failed publish is retried on the next tick
  }
}

void fill_canopy_tile(const canopy::CanopyGrid& grid, const canopy::CanopyGrid::Tile& t,
                      std::span<canopy::ColumnSummary> scratch, bool evicted, msg::CanopyMapTile& out) {
  grid.summarize(t, scratch);
  const double edge = grid.tile_edge_m();
  out.timestamp_sample(t.t_sample_ns);
  out.tile_east(t.te);
  out.tile_north(t.tn);
  out.resolution_m(static_cast<float>(grid.config().resolution_m));
  out.z_resolution_m(static_cast<float>(grid.config().z_resolution_m));
  out.size_cells(msg::CANOPY_TILE_SIZE_CELLS);
  out.origin_east_m(t.te * edge);
  out.origin_north_m(t.tn * edge);
  out.water_level_m(t.water_level_m);
  out.evicted(evicted ? 1 : 0);
  for (std::size_t c = 0; c < canopy::CanopyGrid::kColumns && c < scratch.size(); ++c) {
    const canopy::ColumnSummary& s = scratch[c];
    out.state()[c] = static_cast<std::uint8_t>(s.state);
    out.canopy_top_m()[c] = s.canopy_top_m;
    out.clearance_m()[c] = s.clearance_m;
    out.corridor_m()[c] = s.corridor_m;
  }
}

bool CanopyMap::publish(const canopy::CanopyGrid::Tile& t, bool evicted) {
  fill_canopy_tile(grid_, t, summary_, evicted, out_);
  if (Status st = pub_.publish(out_); !st) {
    ++counters_.publish_errors;
    ctx_->report_fault(runtime::Severity::kError, kFaultPublish, "canopy tile publish failed");
    fault_active_ = true;
    return false;
  }
  ++counters_.tiles_published;
  return true;
}

}  // namespace rivermap::modules
