// The eval metrics on synthetic data with hand-computed answers.
#include "tools/eval/eval.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

namespace rivermap::eval {
namespace {

constexpr double kNan = std::numeric_limits<double>::quiet_NaN();
constexpr std::uint64_t kNsPerS = 1'000'000'000;
constexpr std::uint64_t kStepNs = kNsPerS / 10;

// Body FRD -> world ENU for a vehicle heading east, level: 180 deg about x.
constexpr Quat kHeadingEast{0.0, 1.0, 0.0, 0.0};

// Straight flight at 1 m/s along a 30 deg heading (from east), 10 Hz, 60 s.
std::vector<PoseSample> straight_gt() {
  std::vector<PoseSample> gt;
  const double c = std::cos(M_PI / 6), s = std::sin(M_PI / 6);
  const double half = M_PI / 12;  // yaw 30 deg, as (w, 0, 0, z)
  for (std::uint64_t k = 0; k <= 600; ++k) {
    const double d = static_cast<double>(k) * 0.1;
    gt.push_back({k * kStepNs, {10.0 + c * d, -5.0 + s * d, 3.0}, {std::cos(half), 0.0, 0.0, std::sin(half)}, {c, s, 0.0}});
  }
  return gt;
}

TEST(EvalInterpolate, LinearPositionAndSlerpRotationBetweenSamples) {
  std::vector<PoseSample> gt{{0, {0, 0, 0}, {1, 0, 0, 0}, {1, 0, 0}}, {kNsPerS, {2, 4, 0}, {0, 0, 0, 1}, {3, 0, 0}}};
  const auto p = interpolate(gt, kNsPerS / 2);
  ASSERT_TRUE(p);
  EXPECT_DOUBLE_EQ(p->position_m[0], 1.0);
  EXPECT_DOUBLE_EQ(p->position_m[1], 2.0);
  EXPECT_DOUBLE_EQ(p->velocity_m_s[0], 2.0);
  // Half of a 180 deg yaw: 90 deg.
  EXPECT_NEAR(p->orientation_q[0], std::sqrt(0.5), 1e-12);
  EXPECT_NEAR(p->orientation_q[3], std::sqrt(0.5), 1e-12);
  EXPECT_FALSE(interpolate(gt, kNsPerS + 1));
}

TEST(EvalAte, OffsetByOneMetreGivesExactlyOneAndAlignsToZero) {
  const std::vector<PoseSample> gt = straight_gt();
  std::vector<PoseSample> est;
  for (std::size_t k = 0; k + 1 < gt.size(); k += 3) {
    // Between gt samples, so interpolation matters.
    PoseSample e = *interpolate(gt, gt[k].t_ns + kStepNs / 2);
    e.position_m[0] += 1.0;  // 1 m east
    est.push_back(e);
  }
  const std::size_t good = est.size();
  PoseSample nan = est.front();
  nan.position_m[1] = kNan;
  est.push_back(nan);
  PoseSample late = est.front();
  late.t_ns = gt.back().t_ns + 1;
  est.push_back(late);
  const auto r = absolute_trajectory_error(gt, est);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->pose_count, good);
  EXPECT_NEAR(r->ate_m, 1.0, 1e-9);
  EXPECT_NEAR(r->ate_aligned_m, 0.0, 1e-6);
}

TEST(EvalAte, RotatedTrajectoryAlignsButDoesNotPassUnaligned) {
  const std::vector<PoseSample> gt = straight_gt();
  std::vector<PoseSample> est = gt;
  // 10 deg yaw about the origin: a rigid error only alignment removes.
  const double a = 10.0 * M_PI / 180.0;
  for (PoseSample& e : est) {
    const double x = e.position_m[0], y = e.position_m[1];
    e.position_m = {std::cos(a) * x - std::sin(a) * y, std::sin(a) * x + std::cos(a) * y, e.position_m[2]};
  }
  const auto r = absolute_trajectory_error(gt, est);
  ASSERT_TRUE(r);
  EXPECT_GT(r->ate_m, 1.0);
  EXPECT_NEAR(r->ate_aligned_m, 0.0, 1e-6);
}

TEST(EvalRpe, ConstantOffsetIsZeroAndScaleIsTenPercent) {
  const std::vector<PoseSample> gt = straight_gt();
  std::vector<PoseSample> offset = gt, scaled = gt;
  for (PoseSample& e : offset) e.position_m = {e.position_m[0] + 1.0, e.position_m[1] - 2.0, e.position_m[2] + 0.5};
  for (PoseSample& e : scaled) {
    for (int k = 0; k < 3; ++k) e.position_m[k] = gt[0].position_m[k] + 1.1 * (e.position_m[k] - gt[0].position_m[k]);
  }
  const auto z = relative_pose_error(gt, offset, 10.0);
  ASSERT_TRUE(z);
  EXPECT_NEAR(z->rpe_pct, 0.0, 1e-9);
  // 60 m of path, 10 m segments, 0.1 m spacing: every i with 10 m after it.
  EXPECT_GE(z->pairs, 490u);
  EXPECT_LE(z->pairs, 501u);
  const auto s = relative_pose_error(gt, scaled, 10.0);
  ASSERT_TRUE(s);
  EXPECT_NEAR(s->rpe_pct, 10.0, 1e-6);
  EXPECT_FALSE(relative_pose_error(gt, scaled, 100.0));  // no 100 m pair in 60 m
}

// An 8 x 6 frame: river from row 3 down.
MaskFrame mask_frame(std::uint64_t t, float horizon_row, float slope) {
  MaskFrame m{t, 5, 8, 6, horizon_row, slope, std::vector<std::uint8_t>(48, 0)};
  for (std::size_t v = 3; v < 6; ++v) {
    for (std::size_t u = 0; u < 8; ++u) m.mask[v * 8 + u] = 1;
  }
  return m;
}

ProbabilityFrame shifted_prediction(const MaskFrame& m, std::size_t shift_rows) {
  ProbabilityFrame p{m.t_ns, m.camera_frame, m.width_px, m.height_px, std::vector<std::uint8_t>(48, 0)};
  for (std::size_t v = shift_rows; v < 6; ++v) {
    for (std::size_t u = 0; u < 8; ++u) p.probability[v * 8 + u] = m.mask[(v - shift_rows) * 8 + u] ? 254 : 10;
  }
  p.probability[1] = kRiverNotEvaluated;  // 255 is "not river": correct on a shore pixel
  return p;
}

TEST(EvalSegmentation, ShiftedMaskErrorIsTheShiftedRowsAndBaselineIsHandCounted) {
  // Horizon at 2.5 in the centre column (u = 3.5), slope 0.5: below from
  // row 1 at u = 0, 2 at u = 1..2, 3 at 3..4, 4 at 5..6, 5 at 7; truth is
  // row 3: 2 + 1 + 1 + 0 + 0 + 1 + 1 + 2 = 8 baseline errors.
  const MaskFrame m = mask_frame(100, 2.5f, 0.5f);
  constexpr std::size_t kShift = 2;
  const ProbabilityFrame p = shifted_prediction(m, kShift);
  const auto r = segmentation_error(std::vector<MaskFrame>{m}, std::vector<ProbabilityFrame>{p});
  ASSERT_TRUE(r);
  EXPECT_EQ(r->frames, 1u);
  EXPECT_DOUBLE_EQ(r->seg_error_pct, 100.0 * kShift * 8 / 48.0);
  EXPECT_DOUBLE_EQ(r->seg_error_baseline_pct, 100.0 * 8 / 48.0);

  // A second frame predicted exactly, with no horizon in view (baseline:
  // nothing is river, 24 errors), and one prediction with no mask.
  const MaskFrame m2 = mask_frame(200, std::numeric_limits<float>::quiet_NaN(), 0.0f);
  const ProbabilityFrame p2 = shifted_prediction(m2, 0);
  ProbabilityFrame stray = p2;
  stray.t_ns = 300;
  ProbabilityFrame other_camera = p2;
  other_camera.camera_frame = 6;
  const auto r2 = segmentation_error(std::vector<MaskFrame>{m, m2}, std::vector<ProbabilityFrame>{p, p2, stray, other_camera});
  ASSERT_TRUE(r2);
  EXPECT_EQ(r2->frames, 2u);
  EXPECT_DOUBLE_EQ(r2->seg_error_pct, 100.0 * 16 / 96.0);
  EXPECT_DOUBLE_EQ(r2->seg_error_baseline_pct, 100.0 * (8 + 24) / 96.0);
  EXPECT_FALSE(segmentation_error(std::vector<MaskFrame>{m}, std::vector<ProbabilityFrame>{stray}));
  // A pixel exactly on the horizon line is not below it: horizon at row 3
  // makes row 3 (8 true river pixels) a baseline error.
  const MaskFrame on_line = mask_frame(400, 3.0f, 0.0f);
  const auto r3 = segmentation_error(std::vector<MaskFrame>{on_line},
                                     std::vector<ProbabilityFrame>{shifted_prediction(on_line, 0)});
  ASSERT_TRUE(r3);
  EXPECT_DOUBLE_EQ(r3->seg_error_pct, 0.0);
  EXPECT_DOUBLE_EQ(r3->seg_error_baseline_pct, 100.0 * 8 / 48.0);
}

// A straight river along east at north = 0, 10 m wide.
Centerline straight_river() {
  std::vector<Station> st;
  for (int e = -50; e <= 50; ++e) st.push_back({static_cast<double>(e + 50), static_cast<double>(e), 0.0, 10.0});
  return Centerline(std::move(st));
}

constexpr std::uint8_t kRiverCell = 200, kShoreCell = 60;

// 16 x 16 cells of 1 m; river predicted where |north| < 6 m (cell centres
// within +-5.5), truth is |north| < 5 m (centres within +-4.5).
MapTile tile(std::int32_t tn, std::uint64_t t) {
  MapTile m{t, 0, tn, 1.0f, 16, 0.05f, 0.0, 16.0 * tn, std::vector<std::uint8_t>(256, kShoreCell)};
  for (std::size_t row = 0; row < 16; ++row) {
    const double n = m.origin_north_m + row + 0.5;
    for (std::size_t col = 0; col < 16; ++col) m.cells[row * 16 + col] = std::abs(n) < 6.0 ? kRiverCell : kShoreCell;
  }
  return m;
}

TEST(EvalRiverMap, IouAndBankErrorOnAStraightRiver) {
  const Centerline river = straight_river();
  MapTile south = tile(-1, 10);
  MapTile north = tile(0, 10);
  north.cells[0 * 16 + 3] = kCellUnobserved;  // true and predicted river at (3.5, 0.5): ignored
  MapTile stale = tile(0, 5);
  std::fill(stale.cells.begin(), stale.cells.end(), kShoreCell);  // older: replaced by `north`
  const std::vector<MapTile> all{stale, south, north};
  const std::vector<MapTile> latest = latest_tiles(all);
  ASSERT_EQ(latest.size(), 2u);
  const RiverMapResult r = river_map_accuracy(latest, river);
  EXPECT_EQ(r.observed_cells, 511u);
  // 16 columns x 10 true rows minus the unobserved cell, over 16 x 12 predicted minus it.
  ASSERT_TRUE(r.iou);
  EXPECT_DOUBLE_EQ(*r.iou, 159.0 / 191.0);
  // Bank cells: the rows at +-5.5 m, |5.5 - 5| = 0.5 m each.
  EXPECT_EQ(r.bank_cells, 32u);
  ASSERT_TRUE(r.bank_error_m);
  EXPECT_NEAR(*r.bank_error_m, 0.5, 1e-12);
  EXPECT_FALSE(river_map_accuracy(std::vector<MapTile>{}, river).iou);
}

TEST(EvalRiverMap, CentrelineDistanceFarFromTheRiverFallsBackToTheFullScan) {
  const Centerline river = straight_river();
  const auto far = river.nearest(0.0, 900.0);
  ASSERT_TRUE(far);
  EXPECT_DOUBLE_EQ(far->distance_m, 900.0);
  const auto near = river.nearest(70.0, 3.0);  // past the last station at east 50
  ASSERT_TRUE(near);
  EXPECT_DOUBLE_EQ(near->distance_m, std::hypot(20.0, 3.0));
  EXPECT_DOUBLE_EQ(near->half_width_m, 5.0);
}

TEST(EvalWidth, MaeOverMatchedObservedStations) {
  const Centerline river = straight_river();
  const auto rows = parse_width_csv(
      "station_m,width_m,width_sigma_m,east_m,north_m\n"
      "53,11,0.5,3,1\n"
      "60,8.5,0.5,10,-2\n"
      "61,unobserved,nan,11,0\n"
      "53,10,0.5,3,20\n");
  ASSERT_TRUE(rows) << rows.status().to_string();
  ASSERT_EQ(rows->size(), 4u);
  const WidthResult r = width_error(*rows, river);
  ASSERT_TRUE(r.width_mae_m);
  EXPECT_DOUBLE_EQ(*r.width_mae_m, (1.0 + 1.5) / 2);
  EXPECT_EQ(r.stations, 2u);
  EXPECT_EQ(r.unobserved, 1u);
  EXPECT_EQ(r.unmatched, 1u);
  EXPECT_FALSE(parse_width_csv("station,width\n1,2\n"));
  EXPECT_FALSE(parse_width_csv("station_m,width_m,width_sigma_m,east_m,north_m\n1,2,3\n"));
}

TEST(EvalCanopy, MaeOverCellsWhereBothAreFinite) {
  const float nanf = std::numeric_limits<float>::quiet_NaN();
  const CanopyGrid grid{0.0, 0.0, 2.0, 3, 2, {1, 2, 3, 4, 5, nanf}, {}, {}};
  const auto rows = parse_canopy_csv(
      "east_m,north_m,canopy_top_m,clearance_m,corridor_m\n"
      "1,1,1.5,nan,nan\n"  // cell (0, 0) = 1: +0.5
      "5,3,3,1,1\n"        // cell (2, 1): no canopy, skipped
      "3,3,6,nan,2\n"      // cell (1, 1) = 5: +1.0
      "1,1,nan,nan,nan\n"  // no estimate, skipped
      "100,1,2,1,1\n");    // outside the grid, skipped
  ASSERT_TRUE(rows) << rows.status().to_string();
  const CanopyResult r = canopy_error(*rows, grid);
  ASSERT_TRUE(r.canopy_height_mae_m);
  EXPECT_DOUBLE_EQ(*r.canopy_height_mae_m, 0.75);
  EXPECT_DOUBLE_EQ(*r.canopy_height_bias_m, 0.75);
  EXPECT_EQ(r.cells, 2u);
  // A grid without clearance and ground grades no clearance.
  EXPECT_FALSE(r.clearance_mae_m);
  EXPECT_EQ(r.clearance_cells, 0u);
}

TEST(EvalCanopy, ClearanceIsGradedOnWaterCellsOnlyAndTheBiasKeepsItsSign) {
  const float nanf = std::numeric_limits<float>::quiet_NaN();
  // 2 x 2 cells of 1 m; cell (1, 1) is a bank 1.5 m high.
  const CanopyGrid grid{0.0, 0.0, 1.0, 2, 2, {12, nanf, 10, 8}, {4, nanf, 5, 2}, {0, 0, 0, 1.5}};
  const auto rows = parse_canopy_csv(
      "east_m,north_m,canopy_top_m,clearance_m,corridor_m\n"
      "0.5,0.5,12.25,4,nan\n"  // (0, 0): top +0.25, clearance 0
      "1.5,0.5,9,9,nan\n"      // (1, 0): no truth of either
      "0.5,1.5,11,6,nan\n"     // (0, 1): top +1, clearance +1
      "1.5,1.5,7,1,nan\n"      // (1, 1): top -1; a bank cell: clearance not graded
      "0.5,0.5,nan,3,nan\n");  // (0, 0) again without a top: clearance -1
  ASSERT_TRUE(rows) << rows.status().to_string();
  const CanopyResult r = canopy_error(*rows, grid);
  ASSERT_TRUE(r.canopy_height_mae_m && r.clearance_mae_m);
  EXPECT_EQ(r.cells, 3u);
  EXPECT_NEAR(*r.canopy_height_mae_m, (0.25 + 1.0 + 1.0) / 3.0, 1e-12);
  EXPECT_NEAR(*r.canopy_height_bias_m, (0.25 + 1.0 - 1.0) / 3.0, 1e-12);
  EXPECT_EQ(r.clearance_cells, 3u);
  EXPECT_NEAR(*r.clearance_mae_m, (0.0 + 1.0 + 1.0) / 3.0, 1e-12);
  EXPECT_NEAR(*r.clearance_bias_m, (0.0 + 1.0 - 1.0) / 3.0, 1e-12);
  // An injected +0.5 m error on every clearance moves the bias by exactly that.
  std::vector<CanopyRow> shifted = *rows;
  for (CanopyRow& row : shifted) row.clearance_m += 0.5;
  const CanopyResult s = canopy_error(shifted, grid);
  ASSERT_TRUE(s.clearance_bias_m);
  EXPECT_NEAR(*s.clearance_bias_m, *r.clearance_bias_m + 0.5, 1e-12);
  EXPECT_NEAR(*s.clearance_mae_m, (0.5 + 1.5 + 0.5) / 3.0, 1e-12);
  // A truth grid whose clearance layer has the wrong size grades the canopy only.
  CanopyGrid bad = grid;
  bad.clearance_m.pop_back();
  const CanopyResult b = canopy_error(*rows, bad);
  EXPECT_TRUE(b.canopy_height_mae_m);
  EXPECT_FALSE(b.clearance_mae_m);
}

TEST(EvalThinObstacles, CountsPassedThinObstaclesAndThoseWithAPointNearTheSurface) {
  std::vector<PoseSample> gt;
  for (int e = 0; e <= 100; ++e) gt.push_back({static_cast<std::uint64_t>(e) * kNsPerS, {static_cast<double>(e), 0.0, 3.0}});
  const std::vector<Obstacle> obstacles{
      {ObstacleKind::kBranch, {50, 5, 4}, {50, 10, 4}, 0.05},   // passed at 5 m, hit by a point
      {ObstacleKind::kVine, {50, 40, 0}, {50, 40, 8}, 0.05},    // never within 30 m
      {ObstacleKind::kBranch, {80, -3, 4}, {80, -6, 4}, 0.1},   // passed, only a point 0.3 m away
      {ObstacleKind::kTrunk, {20, 4, 0}, {20, 4, 10}, 0.3},     // not thin
  };
  ThinObstacleDetector d(obstacles, gt, 30.0, 0.15);
  EXPECT_EQ(d.total(), 2u);
  const std::vector<Vec3> points{{50, 7, 4.1}, {80, -4, 4.4}, {20, 3.6, 5}};
  d.add_points(points, 10 * kNsPerS);
  EXPECT_EQ(d.detected(), 1u);
  // A point 0.1 m off the second branch's surface detects it too.
  d.add_points(std::vector<Vec3>{{80, -4, 4.2}}, 11 * kNsPerS);
  EXPECT_EQ(d.detected(), 2u);
}

// Flying +x at 2 m/s: with eq. 6's defaults (L_C 0.5 m, t_a 0.1 s, a 5 m/s^2)
// the vehicle can stop short of an obstacle ahead while D > 0.5 + 0.2 + 0.8 =
// 1.5 m. Branch A (surface at x = 39.95) is reached at the first gt sample
// with x > 38.45, t = 19.3 s; branch B (x = 59.95) at t = 29.3 s.
TEST(EvalThinObstacles, MappedBeforeTheVehicleIsWithinStoppingDistance) {
  constexpr double kSpeed = 2.0;
  constexpr std::uint64_t kSampleNs = kNsPerS / 10;
  std::vector<PoseSample> gt;
  for (std::uint64_t k = 0; k <= 500; ++k) {
    const double t = static_cast<double>(k) / 10.0;
    gt.push_back({k * kSampleNs, {kSpeed * t, 0.0, 3.0}, kHeadingEast, {kSpeed, 0.0, 0.0}});
  }
  const std::vector<Obstacle> obstacles{
      {ObstacleKind::kBranch, {40, -2, 3}, {40, 2, 3}, 0.05},  // A: across the path, seen at 10 s
      {ObstacleKind::kBranch, {60, -2, 3}, {60, 2, 3}, 0.05},  // B: across the path, seen at 29.5 s: late
      {ObstacleKind::kVine, {50, 5, 0}, {50, 5, 8}, 0.05},     // beside the path at 5 m: never reached
      {ObstacleKind::kVine, {80, -2, 3}, {80, 2, 3}, 0.01},    // 2 cm thick: below the 5 cm the check covers
  };
  ThinObstacleDetector d(obstacles, gt, 30.0, 0.15);
  ASSERT_EQ(d.total(), 4u);
  d.add_points(std::vector<Vec3>{{39.7, 0, 3}}, 5 * kNsPerS);        // 0.25 m off A: no detection
  d.add_points(std::vector<Vec3>{{39.95, 0.5, 3}}, 10 * kNsPerS);    // on A's surface
  d.add_points(std::vector<Vec3>{{39.95, -0.5, 3}}, 15 * kNsPerS);   // later: the first one counts
  d.add_points(std::vector<Vec3>{{59.9, 0, 3}}, 29 * kNsPerS + 5 * kSampleNs);
  d.add_points(std::vector<Vec3>{{50, 4.96, 4}}, 20 * kNsPerS);
  const SafetyParams p;
  const StoppingResult r = d.mapped_before_stopping(gt, p, 0.05);
  EXPECT_EQ(r.reached, 2u);
  EXPECT_EQ(r.mapped_in_time, 1u);
  ASSERT_TRUE(r.min_lead_s.has_value());
  EXPECT_NEAR(*r.min_lead_s, 19.3 - 10.0, 1e-9);
  // First detections: A at 10 s (x = 20: 19.95 m), B at 29.5 s (x = 59:
  // 0.95 m), the side vine at 20 s (x = 40: 10 m ahead, 4.95 m aside).
  ASSERT_TRUE(r.min_detect_distance_m.has_value());
  EXPECT_NEAR(*r.min_detect_distance_m, 0.95, 1e-9);
  // Counting thinner obstacles too adds the 2 cm vine, reached and never seen.
  const StoppingResult all = d.mapped_before_stopping(gt, p, 0.0);
  EXPECT_EQ(all.reached, 3u);
  EXPECT_EQ(all.mapped_in_time, 1u);
  // A gentler brake (a = 1 m/s^2: stop within 0.5 + 0.2 + 4 = 4.7 m) reaches
  // A at the first x > 35.25, t = 17.7 s.
  SafetyParams soft;
  soft.accel_m_s2 = 1.0;
  const StoppingResult s = d.mapped_before_stopping(gt, soft, 0.05);
  ASSERT_TRUE(s.min_lead_s.has_value());
  EXPECT_NEAR(*s.min_lead_s, 17.7 - 10.0, 1e-9);
}

LimitSample uniform_limits(float speed) {
  LimitSample l;
  l.t_ns = kNsPerS;
  l.max_speed_m_s.fill(speed);
  l.increment_deg = 5.0f;
  l.angle_offset_deg = 0.0f;
  l.max_speed_up_m_s = speed;
  l.max_speed_down_m_s = speed;
  return l;
}

std::vector<PoseSample> hover_at_origin(const Vec3& v) {
  return {{0, {0, 0, 0}, kHeadingEast, v}, {2 * kNsPerS, {0, 0, 0}, kHeadingEast, v}};
}

TEST(EvalSafety, SafeSpeedSolvesEquationSix) {
  const SafetyParams p;
  // 2 m - 0.5 m = 0.1 v + v^2 / 5  ->  v = 2.5 m/s.
  EXPECT_NEAR(safe_speed_m_s(2.0, p), 2.5, 1e-12);
  EXPECT_EQ(safe_speed_m_s(0.4, p), 0.0);
}

TEST(EvalSafety, ObstacleTwoMetresAheadAtThreeMetresPerSecond) {
  // A 0.5 m sphere centred 2.5 m east: its surface is 2 m ahead; v_phys = 2.5 m/s.
  const std::vector<Obstacle> ahead{{ObstacleKind::kCanopy, {2.5, 0, 0}, {2.5, 0, 0}, 0.5}};
  const SafetyParams p;
  const auto toward = hover_at_origin({3, 0, 0});
  EXPECT_EQ(limit_violations(toward, ahead, std::vector<LimitSample>{uniform_limits(4.0f)}, p).violations, 1u);
  EXPECT_EQ(limit_violations(toward, ahead, std::vector<LimitSample>{uniform_limits(1.0f)}, p).violations, 0u);
  const LimitResult away = limit_violations(hover_at_origin({-3, 0, 0}), ahead, std::vector<LimitSample>{uniform_limits(4.0f)}, p);
  EXPECT_EQ(away.violations, 0u);
  EXPECT_EQ(away.messages, 1u);
  // Fail-safe and NaN messages limit to zero.
  LimitSample fs = uniform_limits(4.0f);
  fs.fail_safe = true;
  LimitSample nan = uniform_limits(4.0f);
  nan.max_speed_m_s[40] = std::numeric_limits<float>::quiet_NaN();
  EXPECT_EQ(limit_violations(toward, ahead, std::vector<LimitSample>{fs, nan}, p).violations, 0u);
  // Too far away to matter.
  const std::vector<Obstacle> far{{ObstacleKind::kCanopy, {40, 0, 0}, {40, 0, 0}, 0.5}};
  EXPECT_EQ(limit_violations(hover_at_origin({30, 0, 0}), far, std::vector<LimitSample>{uniform_limits(40.0f)}, p).violations, 0u);
}

TEST(EvalSafety, TheLimitIsReadFromTheSectorFacingTheObstacle) {
  const SafetyParams p;
  // Heading east, an obstacle to the south is on the right: sector 18 (90 deg).
  const std::vector<Obstacle> right{{ObstacleKind::kCanopy, {0, -2.5, 0}, {0, -2.5, 0}, 0.5}};
  LimitSample only_right = uniform_limits(1.0f);
  only_right.max_speed_m_s[18] = 4.0f;
  LimitSample only_forward = uniform_limits(1.0f);
  only_forward.max_speed_m_s[0] = 4.0f;
  const auto toward = hover_at_origin({0, -3, 0});
  EXPECT_EQ(limit_violations(toward, right, std::vector<LimitSample>{only_right}, p).violations, 1u);
  EXPECT_EQ(limit_violations(toward, right, std::vector<LimitSample>{only_forward}, p).violations, 0u);
  // A box 2 m above: the up limit (body -z).
  const std::vector<Obstacle> above{{ObstacleKind::kBridge, {-5, -5, 2}, {5, 5, 3}, 0.0}};
  LimitSample up = uniform_limits(1.0f);
  up.max_speed_up_m_s = 4.0f;
  LimitSample down = uniform_limits(1.0f);
  down.max_speed_down_m_s = 4.0f;
  const auto climbing = hover_at_origin({0, 0, 3});
  EXPECT_EQ(limit_violations(climbing, above, std::vector<LimitSample>{up, down}, p).violations, 1u);
  EXPECT_EQ(limit_violations(climbing, above, std::vector<LimitSample>{down}, p).violations, 0u);
}

// The message's rule: above the sector elevation (0.15 rad) a direction takes
// the up limit. A branch 1 m up and 2 m ahead (26.6 deg up, 5 cm radius):
// D = sqrt(5) - 0.05 = 2.186 m, eq. 6 allows 2.664 m/s; climbing at (3, 0,
// 1.5) m/s the speed toward it is 7.5 / sqrt(5) = 3.354 m/s.
TEST(EvalSafety, ABranchAboveTheSectorElevationIsReadFromTheUpLimit) {
  const SafetyParams p;
  const std::vector<Obstacle> branch{{ObstacleKind::kCanopy, {2, 0, 1}, {2, 0, 1}, 0.05}};
  const auto climbing = hover_at_origin({3, 0, 1.5});
  LimitSample up_open = uniform_limits(1.0f);
  up_open.max_speed_up_m_s = 4.0f;
  LimitSample forward_open = uniform_limits(1.0f);
  forward_open.max_speed_m_s[0] = 4.0f;
  EXPECT_EQ(limit_violations(climbing, branch, std::vector<LimitSample>{up_open}, p).violations, 1u);
  EXPECT_EQ(limit_violations(climbing, branch, std::vector<LimitSample>{forward_open}, p).violations, 0u);
  // 0.1 m up over 2 m (2.9 deg): the forward sector's.
  const std::vector<Obstacle> level{{ObstacleKind::kCanopy, {2, 0, 0.1}, {2, 0, 0.1}, 0.05}};
  const auto flying = hover_at_origin({3, 0, 0.15});
  EXPECT_EQ(limit_violations(flying, level, std::vector<LimitSample>{forward_open}, p).violations, 1u);
  EXPECT_EQ(limit_violations(flying, level, std::vector<LimitSample>{up_open}, p).violations, 0u);
}

// The mean limit along the true velocity: flying east (sector 0 = forward
// FRD), 1.5 and 2.5 m/s ahead give 2.0; the sideways limits do not count, and
// neither does a message while the vehicle is slower than 0.5 m/s.
TEST(EvalSafety, MeanLimitAlongTrackReadsTheSectorOfTheVelocity) {
  const SafetyParams p;
  const std::vector<Obstacle> none;
  LimitSample a = uniform_limits(9.0f), b = uniform_limits(9.0f), slow = uniform_limits(9.0f);
  a.max_speed_m_s[0] = 1.5f;
  b.max_speed_m_s[0] = 2.5f;
  b.t_ns = kNsPerS / 2;
  slow.max_speed_m_s[0] = 7.0f;
  const LimitResult moving = limit_violations(hover_at_origin({3, 0, 0}), none, std::vector<LimitSample>{a, b}, p);
  ASSERT_TRUE(moving.mean_along_track_m_s.has_value());
  EXPECT_NEAR(*moving.mean_along_track_m_s, 2.0, 1e-6);
  const LimitResult hovering = limit_violations(hover_at_origin({0.2, 0, 0}), none, std::vector<LimitSample>{slow}, p);
  EXPECT_EQ(hovering.messages, 1u);
  EXPECT_FALSE(hovering.mean_along_track_m_s.has_value());
}

TEST(EvalSummary, ReadsTopLevelInputAndDeadlineMisses) {
  const auto s = parse_summary_json(
      "{\n  \"mode\": \"replay\",\n  \"input\": \"/tmp/a \\\"b\\\".mcap\",\n  \"output_topics\": {\"rt/x\": 3},\n"
      "  \"modules\": [{\"name\": \"m\", \"deadline_misses\": 7, \"ok\": true}],\n  \"notes\": [],\n"
      "  \"deadline_misses\": 12,\n  \"digest\": \"ab\"\n}\n");
  ASSERT_TRUE(s) << s.status().to_string();
  EXPECT_EQ(s->input, "/tmp/a \"b\".mcap");
  EXPECT_EQ(s->deadline_misses, 12u);
  EXPECT_FALSE(parse_summary_json("{\"input\": \"x\"}"));
  EXPECT_FALSE(parse_summary_json("not json"));
}

}  // namespace
}  // namespace rivermap::eval
