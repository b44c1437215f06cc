#include "modules/river_map/river_map.hpp"

#include <algorithm>
#include <cmath>
#include <string>

namespace rivermap::modules {

namespace {
constexpr std::size_t kPoseDepth = 64;       // 200 Hz poses between two image steps
constexpr std::size_t kInfoDepth = 2;
constexpr std::size_t kAltimeterDepth = 16;  // 20 Hz samples between two image steps
constexpr double kMinQuatNorm = 0.5;         // a quaternion further from unit is garbage
constexpr double kJumpSlack_m = 0.05;        // pose noise allowed on top of max_speed * dt
constexpr double kJumpSlack_rad = 0.05;
constexpr double kProbScale = 254.0;

TimeNs seconds_to_ns(double s) { return static_cast<TimeNs>(std::llround(s * static_cast<double>(kNsPerSecond))); }
std::int64_t floor_div(std::int64_t a, std::int64_t b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }
bool finite3(const std::array<double, 3>& v) { return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]); }
// Tiles per axis a square of side `side_m` can touch.
std::int64_t tiles_across(double side_m, double tile_m) { return static_cast<std::int64_t>(std::ceil(side_m / tile_m)) + 1; }
}  // namespace

Status RiverMap::configure(runtime::ModuleContext& ctx) {
  ctx_ = &ctx;
  Result<config::Section> cfg = ctx.config().section(spec().name, kParams);
  if (!cfg) return cfg.status();
  resolution_m_ = cfg->get_double("resolution_m");
  tile_cells_ = static_cast<int>(cfg->get_int("tile_cells"));
  const std::size_t pool = static_cast<std::size_t>(cfg->get_int("tile_pool"));
  max_range_m_ = cfg->get_double("max_range_m");
  working_margin_m_ = cfg->get_double("working_margin_m");
  log_odds_max_ = cfg->get_double("log_odds_max");
  update_max_ = cfg->get_double("log_odds_update_max");
  prob_floor_ = cfg->get_double("prob_floor");
  water_level_m_ = cfg->get_double("water_level_m");
  use_altimeter_ = cfg->get_bool("use_altimeter");
  altimeter_max_age_ns_ = seconds_to_ns(cfg->get_double("altimeter_max_age_s"));
  altimeter_gate_m_ = cfg->get_double("altimeter_gate_m");
  min_height_m_ = cfg->get_double("min_height_m");
  max_speed_m_s_ = cfg->get_double("max_speed_m_s");
  max_turn_rate_rad_s_ = cfg->get_double("max_turn_rate_rad_s");
  holdoff_ns_ = seconds_to_ns(cfg->get_double("jump_holdoff_s"));
  pose_max_gap_ns_ = seconds_to_ns(cfg->get_double("pose_max_gap_s"));
  rate_.set_period(seconds_to_ns(1.0 / cfg->get_double("rate_hz")));
  const TimeNs publish_period_ns = seconds_to_ns(cfg->get_double("publish_period_s"));

  const double tile_m = tile_cells_ * resolution_m_;
  // One image touches at most across^2 tiles: fewer slots could never hold a frame.
  const std::int64_t across = tiles_across(2.0 * max_range_m_, tile_m);
  if (static_cast<std::int64_t>(pool) < across * across) {
    return Status(ErrorCode::kConfig, "river_map.tile_pool = " + std::to_string(pool) + " is below the " +
                                          std::to_string(across * across) +
                                          " tiles one image can touch (2 max_range_m over tile_cells * resolution_m)");
  }
  if (update_max_ > log_odds_max_) {
    return Status(ErrorCode::kConfig, "river_map.log_odds_update_max must not exceed log_odds_max");
  }
  const std::size_t cells = static_cast<std::size_t>(tile_cells_) * static_cast<std::size_t>(tile_cells_);
  const std::size_t bytes = pool * cells * sizeof(std::int16_t) + (kImageDepth + 1) * msg::RIVER_IMAGE_MAX_PIXELS +
                            msg::RIVER_TILE_MAX_CELLS + kSeenCapacity * sizeof(seen_[0]) + pool * sizeof(Tile);
  if (bytes > kMemoryBudgetBytes) {
    return Status(ErrorCode::kConfig, "river_map.tile_pool * tile_cells^2 needs " + std::to_string(bytes) +
                                          " bytes, over the module's budget of " + std::to_string(kMemoryBudgetBytes));
  }
  log_odds_scale_ = log_odds_max_ / kCellSteps;
  cell_max_ = static_cast<std::int16_t>(std::lround(log_odds_max_ * kFixedScale));
  for (int b = 0; b < kNotEvaluated; ++b) {
    const double p = std::clamp(b / kProbScale, prob_floor_, 1.0 - prob_floor_);
    const double l = std::clamp(std::log(p / (1.0 - p)), -update_max_, update_max_);
    increment_[static_cast<std::size_t>(b)] = static_cast<std::int16_t>(std::lround(l * kFixedScale));
  }
  cell_store_.assign(pool * cells, kCellEmpty);
  tiles_.assign(pool, Tile{});
  for (std::size_t i = 0; i < pool; ++i) tiles_[i].cells = &cell_store_[i * cells];
  seen_.reserve(kSeenCapacity);
  pending_.probability().reserve(msg::RIVER_IMAGE_MAX_PIXELS);
  out_.cells().reserve(msg::RIVER_TILE_MAX_CELLS);

  Result<runtime::Publisher<msg::RiverMapTile>> pub = ctx.advertise(msgs::topics::river_map_tile);
  if (!pub) return pub.status();
  pub_ = *pub;
  Status st = ctx.subscribe(msgs::topics::river_probability, kImageDepth,
                            [this](const msg::RiverProbabilityImage& m) { on_probability(m); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::camera_info_left, kInfoDepth, [this](const msg::CameraInfo& m) { on_info(m); });
  if (!st) return st;
  if (use_altimeter_) {
    st = ctx.subscribe(msgs::topics::altimeter, kAltimeterDepth, [this](const msg::Altimeter& m) { on_altimeter(m); });
    if (!st) return st;
  }
  const bool truth = cfg->get_string("pose_source") == "ground_truth";
  st = ctx.subscribe(truth ? msgs::topics::gt_pose : msgs::topics::pose, kPoseDepth,
                     [this](const msg::PoseEstimate& m) { on_pose(m); });
  if (!st) return st;
  return ctx.add_timer(publish_period_ns, [this](TimeNs) { publish_dirty(); });
}

void RiverMap::stop() {
  if (have_pending_) {
    have_pending_ = false;
    integrate(pending_);
  }
  publish_dirty();
}

void RiverMap::fault(runtime::Severity s, std::uint16_t code, const char* text) {
  ctx_->report_fault(s, code, text);
  fault_active_ = true;
}

void RiverMap::on_pose(const msg::PoseEstimate& m) {
  const auto& p = m.position_m();
  const auto& q = m.orientation_q();
  const Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
  if (!finite3(p) || !std::isfinite(quat.norm())) {
    ++counters_.nan_inputs;
    fault(runtime::Severity::kWarning, kFaultNanInput, "non-finite pose ignored");
    return;
  }
  const TimeNs t = static_cast<TimeNs>(m.timestamp_sample());
  const bool newer = poses_.empty() || t > poses_.newest().t_ns;
  if (quat.norm() < kMinQuatNorm || m.frame() != msg::FRAME_WORLD_ENU || !newer) {
    ++counters_.bad_poses;
    return;
  }
  const Pose pose{t, quat.normalized(), Eigen::Vector3d(p[0], p[1], p[2])};
  if (!poses_.empty()) {
    const Pose& last = poses_.newest();
    const double dt_s = static_cast<double>(t - last.t_ns) / static_cast<double>(kNsPerSecond);
    const double moved_m = (pose.p_m - last.p_m).norm();
    const double turned_rad = last.q.angularDistance(pose.q);
    if (moved_m > max_speed_m_s_ * dt_s + kJumpSlack_m || turned_rad > max_turn_rate_rad_s_ * dt_s + kJumpSlack_rad) {
      // A reset: nothing is interpolated across it, and the estimator settles first.
      ++counters_.pose_jumps;
      poses_.clear();
      holdoff_until_ns_ = t + holdoff_ns_;
      fault(runtime::Severity::kWarning, kFaultPoseJump, "pose jump: integration held off");
    }
  }
  const bool stored = poses_.push(pose);  // newer than the newest: checked above
  if (!stored) ++counters_.bad_poses;
  if (have_pending_ && t >= pending_.timestamp_sample()) {
    have_pending_ = false;
    integrate(pending_);
  }
}

void RiverMap::on_info(const msg::CameraInfo& m) {
  const auto& k = m.k();
  const auto& q = m.q_body_camera();
  const Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
  bool finite = std::isfinite(quat.norm()) && finite3(m.t_body_camera_m());
  for (double v : k) finite = finite && std::isfinite(v);
  for (double v : m.d()) finite = finite && std::isfinite(v);
  if (!finite) {
    ++counters_.nan_inputs;
    have_info_ = false;
    fault(runtime::Severity::kWarning, kFaultNanInput, "non-finite camera info ignored");
    return;
  }
  const bool ok = m.width_px() > 0 && m.height_px() > 0 && k[0] > 0 && k[4] > 0 && k[8] != 0.0 &&
                  quat.norm() > kMinQuatNorm &&
                  static_cast<std::size_t>(m.width_px()) * m.height_px() <= msg::RIVER_IMAGE_MAX_PIXELS;
  if (!ok) {
    have_info_ = false;
    ++counters_.no_calibration;
    fault(runtime::Severity::kError, kFaultNoCalibration, "camera info invalid");
    return;
  }
  cam_.k << k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8];
  cam_.distortion = m.distortion_model() == msg::DISTORTION_RADTAN       ? river_map::Distortion::kRadTan
                    : m.distortion_model() == msg::DISTORTION_EQUIDISTANT ? river_map::Distortion::kEquidistant
                                                                         : river_map::Distortion::kNone;
  std::copy(m.d().begin(), m.d().end(), cam_.d.begin());
  cam_.width_px = m.width_px();
  cam_.height_px = m.height_px();
  river_map::set_view_limit(cam_);
  t_body_cam_ = Eigen::Vector3d(m.t_body_camera_m()[0], m.t_body_camera_m()[1], m.t_body_camera_m()[2]);
  q_body_cam_ = quat.normalized();
  have_info_ = true;
}

void RiverMap::on_altimeter(const msg::Altimeter& m) {
  const float h = m.height_above_water_m();
  if (std::isnan(h)) return;  // no echo: the IDL's invalid value, not a fault
  if (!std::isfinite(h) || h < 0.0f) {
    ++counters_.nan_inputs;
    fault(runtime::Severity::kWarning, kFaultNanInput, "altimeter sample not finite or negative");
    return;
  }
  alt_t_ns_ = static_cast<TimeNs>(m.timestamp_sample());
  alt_height_m_ = h;
  have_alt_ = true;
}

double RiverMap::water_z_at(TimeNs t, const Pose& body) {
  if (!use_altimeter_ || !have_alt_) return water_level_m_;
  const TimeNs age = t > alt_t_ns_ ? t - alt_t_ns_ : alt_t_ns_ - t;
  if (age > altimeter_max_age_ns_) return water_level_m_;
  const double z = body.p_m.z() - alt_height_m_;
  if (std::fabs(z - water_level_m_) > altimeter_gate_m_) {
    ++counters_.altimeter_rejected;
    return water_level_m_;
  }
  ++counters_.altimeter_used;
  return z;
}

RiverMap::Tile* RiverMap::find(std::int32_t te, std::int32_t tn) {
  for (Tile& t : tiles_) {
    if (t.in_use && t.tile_east == te && t.tile_north == tn) return &t;
  }
  return nullptr;
}

const RiverMap::Tile* RiverMap::find(std::int32_t te, std::int32_t tn) const {
  for (const Tile& t : tiles_) {
    if (t.in_use && t.tile_east == te && t.tile_north == tn) return &t;
  }
  return nullptr;
}

RiverMap::Tile* RiverMap::acquire(std::int32_t te, std::int32_t tn) {
  if (Tile* t = find(te, tn)) {
    t->working = true;
    return t;
  }
  Tile* slot = nullptr;
  for (Tile& t : tiles_) {
    if (!t.in_use) {
      slot = &t;
      break;
    }
  }
  if (slot == nullptr) {  // least recently used tile outside the working area, already flushed
    for (Tile& t : tiles_) {
      if (t.working || t.dirty) continue;
      if (slot == nullptr || t.last_used < slot->last_used) slot = &t;
    }
  }
  if (slot == nullptr) return nullptr;
  if (slot->in_use) ++counters_.slots_reused;
  const auto key = std::make_pair(te, tn);
  if (std::find(seen_.begin(), seen_.end(), key) != seen_.end()) {
    ++counters_.tiles_restarted;
  } else if (seen_.size() < kSeenCapacity) {
    seen_.push_back(key);  // within the reserve
  }
  std::fill(slot->cells, slot->cells + static_cast<std::size_t>(tile_cells_) * tile_cells_, kCellEmpty);
  slot->in_use = true;
  slot->working = true;
  slot->dirty = false;
  slot->ever_published = false;
  slot->tile_east = te;
  slot->tile_north = tn;
  slot->latest_evidence_ns = 0;
  slot->last_used = sequence_;
  return slot;
}

void RiverMap::update_working_area(const Eigen::Vector3d& cam_m) {
  const double tile_m = tile_cells_ * resolution_m_;
  const double half_m = max_range_m_ + working_margin_m_;
  for (Tile& t : tiles_) {
    if (!t.in_use || !t.working) continue;
    const double e0 = t.tile_east * tile_m, n0 = t.tile_north * tile_m;
    const bool inside = e0 < cam_m.x() + half_m && e0 + tile_m > cam_m.x() - half_m && n0 < cam_m.y() + half_m &&
                        n0 + tile_m > cam_m.y() - half_m;
    if (inside) continue;
    t.working = false;
    ++counters_.tiles_evicted;
    if (t.dirty) publish_tile(t);  // flushed to the log; the slot may now be reused
  }
}

bool RiverMap::publish_tile(Tile& t) {
  const std::size_t n = static_cast<std::size_t>(tile_cells_) * tile_cells_;
  const double tile_m = tile_cells_ * resolution_m_;
  out_.timestamp_sample(t.latest_evidence_ns);
  out_.tile_east(t.tile_east);
  out_.tile_north(t.tile_north);
  out_.resolution_m(static_cast<float>(resolution_m_));
  out_.size_cells(static_cast<std::uint16_t>(tile_cells_));
  out_.log_odds_scale(static_cast<float>(log_odds_scale_));
  out_.origin_east_m(t.tile_east * tile_m);
  out_.origin_north_m(t.tile_north * tile_m);
  out_.cells().resize(n);  // within the reserve
  const double to_steps = 1.0 / (kFixedScale * log_odds_scale_);
  std::uint8_t* o = out_.cells().data();
  for (std::size_t i = 0; i < n; ++i) {
    const std::int16_t c = t.cells[i];
    o[i] = c == kCellEmpty ? kCellUnobserved
                           : static_cast<std::uint8_t>(std::clamp<long>(kCellOffset + std::lround(c * to_steps), 1, 255));
  }
  if (const Status st = pub_.publish(out_); !st) {
    ++counters_.publish_failures;
    fault(runtime::Severity::kError, kFaultPublish, "river tile publish failed");
    return false;
  }
  t.dirty = false;
  t.ever_published = true;
  ++counters_.tiles_published;
  return true;
}

void RiverMap::publish_dirty() {
  for (Tile& t : tiles_) {
    if (t.in_use && t.dirty) publish_tile(t);
  }
}

std::optional<double> RiverMap::log_odds_at(double east_m, double north_m) const {
  const std::int64_t gx = static_cast<std::int64_t>(std::floor(east_m / resolution_m_));
  const std::int64_t gy = static_cast<std::int64_t>(std::floor(north_m / resolution_m_));
  const std::int64_t te = floor_div(gx, tile_cells_), tn = floor_div(gy, tile_cells_);
  const Tile* t = find(static_cast<std::int32_t>(te), static_cast<std::int32_t>(tn));
  if (t == nullptr) return std::nullopt;
  const std::int16_t c = t->cells[static_cast<std::size_t>((gy - tn * tile_cells_) * tile_cells_ + (gx - te * tile_cells_))];
  if (c == kCellEmpty) return std::nullopt;
  return c / kFixedScale;
}

void RiverMap::on_probability(const msg::RiverProbabilityImage& m) {
  ++counters_.images;
  const TimeNs t = static_cast<TimeNs>(m.timestamp_sample());
  if (!rate_.take(t)) {
    ++counters_.skipped;
    return;
  }
  ++counters_.processed;
  if (have_pending_) {  // its pose never came: integrate it with the newest pose (within the gap)
    have_pending_ = false;
    integrate(pending_);
  }
  // The pose of the image time may still be on its way (the estimator publishes a node
  // after the segmentation published its image): wait for it rather than extrapolate.
  if (!poses_.empty()) {
    const TimeNs newest = poses_.newest().t_ns;
    if (newest < t && t - newest <= pose_max_gap_ns_ &&
        m.probability().size() <= pending_.probability().capacity()) {
      pending_ = m;  // within the reserve
      have_pending_ = true;
      ++counters_.deferred;
      return;
    }
  }
  integrate(m);
}

void RiverMap::integrate(const msg::RiverProbabilityImage& m) {
  const TimeNs t = static_cast<TimeNs>(m.timestamp_sample());
  if (!have_info_) {
    ++counters_.no_calibration;
    fault(runtime::Severity::kError, kFaultNoCalibration, "no valid camera info");
    return;
  }
  const int w = m.width_px(), h = m.height_px();
  if (w != cam_.width_px || h != cam_.height_px ||
      m.probability().size() != static_cast<std::size_t>(w) * static_cast<std::size_t>(h)) {
    ++counters_.bad_image;
    fault(runtime::Severity::kError, kFaultBadImage, "probability image size does not match the camera info");
    return;
  }
  Pose body;
  if (t < holdoff_until_ns_ || !pose_at(t, body)) {
    ++counters_.no_pose;
    fault(runtime::Severity::kWarning, kFaultNoPose, "no pose at the image time");
    return;
  }
  const Eigen::Matrix3d r_cam_world = (body.q * q_body_cam_).toRotationMatrix().transpose();
  const Eigen::Vector3d cam_m = body.p_m + body.q * t_body_cam_;
  const double water_z = water_z_at(t, body);
  if (cam_m.z() - water_z < min_height_m_) {
    ++counters_.too_low;
    return;
  }
  ++sequence_;
  update_working_area(cam_m);

  const double res = resolution_m_;
  const std::int64_t n = tile_cells_;
  const std::int64_t gx0 = static_cast<std::int64_t>(std::floor((cam_m.x() - max_range_m_) / res));
  const std::int64_t gx1 = static_cast<std::int64_t>(std::floor((cam_m.x() + max_range_m_) / res));
  const std::int64_t gy0 = static_cast<std::int64_t>(std::floor((cam_m.y() - max_range_m_) / res));
  const std::int64_t gy1 = static_cast<std::int64_t>(std::floor((cam_m.y() + max_range_m_) / res));
  const double range2 = max_range_m_ * max_range_m_;
  const std::uint8_t* prob = m.probability().data();
  bool exhausted = false;
  std::uint64_t updated = 0;
  for (std::int64_t tn = floor_div(gy0, n); tn <= floor_div(gy1, n); ++tn) {
    for (std::int64_t te = floor_div(gx0, n); te <= floor_div(gx1, n); ++te) {
      Tile* tile = acquire(static_cast<std::int32_t>(te), static_cast<std::int32_t>(tn));
      if (tile == nullptr) {
        exhausted = true;
        continue;
      }
      const std::int64_t x0 = std::max(gx0, te * n), x1 = std::min(gx1, te * n + n - 1);
      const std::int64_t y0 = std::max(gy0, tn * n), y1 = std::min(gy1, tn * n + n - 1);
      bool touched = false;
      for (std::int64_t gy = y0; gy <= y1; ++gy) {
        const double north = (static_cast<double>(gy) + 0.5) * res;
        const double dn = north - cam_m.y();
        std::int16_t* row = tile->cells + (gy - tn * n) * n;
        for (std::int64_t gx = x0; gx <= x1; ++gx) {
          const double east = (static_cast<double>(gx) + 0.5) * res;
          const double de = east - cam_m.x();
          if (de * de + dn * dn > range2) continue;
          const Eigen::Vector3d p_cam = r_cam_world * Eigen::Vector3d(de, dn, water_z - cam_m.z());
          const std::optional<Eigen::Vector2d> uv = river_map::project_camera_point(cam_, p_cam);
          if (!uv) continue;
          const double u = std::floor(uv->x() + 0.5), v = std::floor(uv->y() + 0.5);
          if (!(u >= 0.0 && v >= 0.0 && u < w && v < h)) continue;  // also NaN
          const std::uint8_t b = prob[static_cast<std::size_t>(v) * static_cast<std::size_t>(w) + static_cast<std::size_t>(u)];
          if (b == kNotEvaluated) continue;
          std::int16_t& c = row[gx - te * n];
          const int base = c == kCellEmpty ? 0 : c;
          c = static_cast<std::int16_t>(std::clamp<int>(base + increment_[b], -cell_max_, cell_max_));
          touched = true;
          ++updated;
        }
      }
      if (touched) {
        tile->dirty = true;
        tile->last_used = sequence_;
        tile->latest_evidence_ns = std::max(tile->latest_evidence_ns, t);
      }
    }
  }
  counters_.cells_updated += updated;
  ++counters_.integrated;
  if (exhausted) {
    ++counters_.pool_exhausted;
    fault(runtime::Severity::kError, kFaultPoolExhausted, "tile pool exhausted: evidence dropped");
  } else if (fault_active_) {
    ctx_->clear_fault();
    fault_active_ = false;
  }
}

}  // namespace rivermap::modules
