// Grading a run against the simulator's ground truth (`rivermap eval`).
//
// The metric functions are pure: plain structs and vectors in, figures out,
// so each one is unit-tested on hand-made data. Reading MCAP, summary.json
// and product CSVs into these structs lives in the "Readers" section at the
// end and is the only part that touches files.
//
// Frames: every position is FRAME_WORLD_ENU [m] (the simulator's world frame,
// anchored at the GPS datum, which is also the estimator's world frame, so
// no alignment is applied unless a metric says so). Orientations are unit
// quaternions (w, x, y, z), world <- body FRD. Times are mission-clock [ns].
#pragma once

#include <array>
#include <cstdint>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <unordered_map>
#include <vector>

#include "platform/core/status.hpp"

namespace rivermap::eval {

using Vec3 = std::array<double, 3>;
using Quat = std::array<double, 4>;  // (w, x, y, z)

// One state sample (ground truth or estimate).
struct PoseSample {
  std::uint64_t t_ns = 0;  // timestamp_sample
  Vec3 position_m{};       // NaN = invalid
  Quat orientation_q{1.0, 0.0, 0.0, 0.0};
  Vec3 velocity_m_s{};     // world frame; NaN = unknown
};

// Ground truth state at t_ns: position and velocity linearly interpolated,
// rotation slerped between the two gt samples around t_ns. `gt` must be
// sorted by t_ns. nullopt when t_ns is outside [gt.front, gt.back] or gt is empty.
std::optional<PoseSample> interpolate(std::span<const PoseSample> gt, std::uint64_t t_ns);

// --- Trajectory -------------------------------------------------------------

// ate_m: sqrt(mean_k |p_est_k - p_gt(t_k)|^2) over estimates k with a finite
// position and t_k within the gt time span, p_gt interpolated as above. No
// alignment. ate_aligned_m: the same RMSE after the rigid transform (rotation
// + translation, no scale) that minimises it (Umeyama). pose_count = k's used.
struct AteResult {
  double ate_m = 0.0;
  double ate_aligned_m = 0.0;
  std::size_t pose_count = 0;
};
std::optional<AteResult> absolute_trajectory_error(std::span<const PoseSample> gt, std::span<const PoseSample> est);

// rpe_pct: over the same usable estimates, in time order. s(t) is the gt path
// length from the start (the polyline through the gt samples, linear in time
// between them). For each i, j is the first later estimate with
// s(t_j) - s(t_i) >= segment_m; with d_ij = s(t_j) - s(t_i) and R_gt_i the
// gt attitude at t_i (R_est_i the estimate's),
//   e_ij = | R_gt_i^T (p_gt_j - p_gt_i) - R_est_i^T (p_est_j - p_est_i) |,
//   rpe_pct = 100 * mean_ij(e_ij / d_ij).
// Dividing each pair by its own gt length (>= segment_m) keeps a uniformly
// scaled trajectory at exactly (scale - 1) * 100 on a straight path whatever
// the estimate spacing. pairs = number of (i, j).
struct RpeResult {
  double rpe_pct = 0.0;
  std::size_t pairs = 0;
};
std::optional<RpeResult> relative_pose_error(std::span<const PoseSample> gt, std::span<const PoseSample> est,
                                             double segment_m);

// --- Segmentation -----------------------------------------------------------

inline constexpr std::uint8_t kRiverProbabilityThreshold = 127;  // p >= 127/254 = 0.5 is river
inline constexpr std::uint8_t kRiverNotEvaluated = 255;

struct MaskFrame {  // a GtRiverMask
  std::uint64_t t_ns = 0;
  std::int32_t camera_frame = 0;
  std::uint16_t width_px = 0, height_px = 0;
  float horizon_row_px = 0.0f;  // at column (width - 1) / 2; NaN = not in view
  float horizon_slope = 0.0f;   // [px/px]
  std::vector<std::uint8_t> mask;  // 1 = water
};
struct ProbabilityFrame {  // a RiverProbabilityImage
  std::uint64_t t_ns = 0;
  std::int32_t camera_frame = 0;
  std::uint16_t width_px = 0, height_px = 0;
  std::vector<std::uint8_t> probability;
};

// Frames are matched on equal t_ns and camera_frame (and equal size; a size
// mismatch is not matched). Predicted river: value >= 127 and value != 255.
// seg_error_pct = 100 * (pixels where predicted != mask) / (all pixels of the
// matched frames). seg_error_baseline_pct: the same for the prediction
// "river iff v > horizon_row_px + horizon_slope * (u - (width - 1) / 2)",
// nothing river when horizon_row_px is NaN.
struct SegResult {
  double seg_error_pct = 0.0;
  double seg_error_baseline_pct = 0.0;
  std::size_t frames = 0;
};
std::optional<SegResult> segmentation_error(std::span<const MaskFrame> truth, std::span<const ProbabilityFrame> pred);
// The same sums one matched pair at a time, so that a reader need not hold
// every frame; add() returns false (and counts nothing) on a size mismatch.
class SegmentationAccumulator {
 public:
  bool add(const MaskFrame& truth, const ProbabilityFrame& pred);
  std::optional<SegResult> result() const;

 private:
  std::uint64_t pixels_ = 0, errors_ = 0, baseline_errors_ = 0;
  std::size_t frames_ = 0;
};

// --- River map --------------------------------------------------------------

struct Station {  // a GtStation
  double station_m = 0.0, east_m = 0.0, north_m = 0.0, width_m = 0.0;
};

// The gt centerline polyline with a bucket grid over its segments, so that
// the distance query is cheap for the ~10^6 cells of a long map.
class Centerline {
 public:
  explicit Centerline(std::vector<Station> stations);
  struct Nearest {
    double distance_m;    // perpendicular (closest-point) distance to the polyline
    double half_width_m;  // width_m / 2 of the station nearest to the closest point
  };
  // nullopt without stations.
  std::optional<Nearest> nearest(double east_m, double north_m) const;
  // Index of the station whose point is nearest (east, north), with its distance.
  std::optional<std::pair<std::size_t, double>> nearest_station(double east_m, double north_m) const;
  const std::vector<Station>& stations() const { return stations_; }

 private:
  Nearest segment_distance(std::size_t seg, double e, double n) const;
  std::int64_t key(std::int64_t bx, std::int64_t by) const { return (bx << 32) ^ (by & 0xffffffff); }
  std::vector<Station> stations_;
  std::unordered_map<std::int64_t, std::vector<std::uint32_t>> buckets_;  // bucket -> segment indices
};

struct MapTile {  // a RiverMapTile
  std::uint64_t t_ns = 0;
  std::int32_t tile_east = 0, tile_north = 0;
  float resolution_m = 0.0f;
  std::uint16_t size_cells = 0;
  float log_odds_scale = 0.0f;
  double origin_east_m = 0.0, origin_north_m = 0.0;
  std::vector<std::uint8_t> cells;  // row-major from the south row
};

inline constexpr std::uint8_t kCellUnobserved = 0;
inline constexpr int kCellLogOddsOffset = 128;  // log_odds = (value - 128) * scale

// Latest message per (tile_east, tile_north): the greatest t_ns, the later one in
// `tiles` on a tie.
std::vector<MapTile> latest_tiles(std::span<const MapTile> tiles);
// The same rule applied as messages arrive.
class LatestTiles {
 public:
  void add(MapTile tile);
  std::vector<MapTile> tiles() const;
  bool empty() const { return latest_.empty(); }

 private:
  std::map<std::pair<std::int32_t, std::int32_t>, MapTile> latest_;
};

// Over the observed cells (value != 0) of `tiles` (already the latest per
// index): predicted river = log-odds > 0; true river = the cell centre's
// distance to the centerline < half the width of the nearest station.
// river_map_iou = |pred ∧ true| / |pred ∨ true| (nullopt when the union is
// empty). bank_error_m = mean over predicted bank cells (predicted river with
// at least one observed, predicted-shore 4-neighbour, across tile edges too)
// of |distance - half_width|; nullopt without bank cells. Cells are indexed
// globally as tile * size_cells + cell; tiles whose size or resolution
// differs from the first tile's are skipped (tiles_skipped).
struct RiverMapResult {
  std::optional<double> iou;
  std::optional<double> bank_error_m;
  std::size_t observed_cells = 0;
  std::size_t bank_cells = 0;
  std::size_t tiles_skipped = 0;
};
RiverMapResult river_map_accuracy(std::span<const MapTile> tiles, const Centerline& centerline);

// --- Products ---------------------------------------------------------------

inline constexpr double kWidthMatchRadiusM = 5.0;

struct WidthRow {  // one line of products/river_width.csv
  double station_m = 0.0;
  std::optional<double> width_m;  // nullopt = "unobserved"
  double width_sigma_m = 0.0;
  double east_m = 0.0, north_m = 0.0;
};
// width_mae_m = mean |width_m - gt width| over observed rows matched to the gt
// station nearest (east_m, north_m) within kWidthMatchRadiusM; width_stations =
// rows used; unobserved rows and rows with no station in range are counted apart.
struct WidthResult {
  std::optional<double> width_mae_m;
  std::size_t stations = 0;
  std::size_t unobserved = 0;
  std::size_t unmatched = 0;
};
WidthResult width_error(std::span<const WidthRow> rows, const Centerline& centerline);

struct CanopyGrid {  // a GtCanopyGrid
  double origin_east_m = 0.0, origin_north_m = 0.0;
  double resolution_m = 0.0;
  std::uint32_t width_cells = 0, height_cells = 0;
  std::vector<float> canopy_top_m;  // row-major from the south row; NaN = none
  std::vector<float> clearance_m;   // lowest object above the ground; NaN = none (empty: not graded)
  std::vector<float> ground_m;      // terrain height, 0 on water (empty: clearance not graded)
};
// A truth cell is water when its ground is at most this high: only there are
// the two clearances the same quantity (on a bank the map's lowest occupied
// bin above the water is the terrain itself, the truth's the lowest object
// above the terrain).
inline constexpr double kWaterGroundM = 0.01;
struct CanopyRow {  // one line of products/canopy_height.csv (corridor_m is not graded)
  double east_m = 0.0, north_m = 0.0, canopy_top_m = 0.0, clearance_m = 0.0;
};
// For each row inside the grid, the truth cell holding (east, north):
//   canopy_height_mae_m / _bias_m  mean |row - truth| / mean (row - truth) of
//                                  canopy_top_m where both are finite (cells);
//   clearance_mae_m / _bias_m      the same of clearance_m where both are finite
//                                  and the truth cell is water (clearance_cells).
// Bias < 0: seen too low. From under the canopy the laser sees the crowns'
// undersides and sides, not their tops, so canopy height is biased low.
struct CanopyResult {
  std::optional<double> canopy_height_mae_m, canopy_height_bias_m;
  std::optional<double> clearance_mae_m, clearance_bias_m;
  std::size_t cells = 0, clearance_cells = 0;
};
CanopyResult canopy_error(std::span<const CanopyRow> rows, const CanopyGrid& grid);

// --- Obstacles and safety ---------------------------------------------------

enum class ObstacleKind : std::uint8_t { kTrunk, kBranch, kVine, kCanopy, kBridge, kPier, kBoat };
struct Obstacle {  // a GtObstacle
  ObstacleKind kind = ObstacleKind::kTrunk;
  Vec3 p0_m{}, p1_m{};  // capsule segment; sphere centre p0; box min p0, max p1
  double radius_m = 0.0;
};
struct SurfacePoint {
  double distance_m;  // point to the surface, <= 0 inside
  Vec3 nearest_m;     // nearest point on the surface (the point itself when inside a box)
};
SurfacePoint distance_to_surface(const Obstacle& o, const Vec3& p);
bool is_thin(ObstacleKind k);

// Eq. 6's parameters (the vehicle's margin L_C, reaction time and braking).
struct SafetyParams {
  double margin_m = 0.5;       // L_C
  double reaction_s = 0.1;     // t_a
  double accel_m_s2 = 5.0;     // a
  double range_m = 30.0;       // obstacles farther than this are ignored
};

// thin_obstacles_total: branch and vine capsules whose surface the gt
// trajectory came within range_m of (over every gt sample).
// thin_obstacles_detected: of those, the ones with at least one registered
// point within tolerance_m of the solid capsule (distance_to_surface <= tol).
// Points are streamed in with add_points() so that clouds need not be kept;
// the first such point's capture time is kept per obstacle (the local map
// inserts a registered return as occupied in the step that receives it).
// Issue 4's "in the map before the vehicle is within stopping distance of
// it", for those of them at least min_thickness_m thick (2 r):
// an obstacle is reached at the first gt sample where the vehicle can no
// longer stop short of it by eq. 6 (the limit_violations rule: D <= L_C, or
// v_toward > safe_speed(D), D = distance_to_surface, v_toward the velocity
// towards its nearest surface point). thin_obstacles_reached counts those
// reached; thin_obstacles_mapped_in_time, those of them detected at a capture
// time before it; thin_obstacle_min_lead_s, the least (reach time - first
// detection) over the detected reached ones, nullopt if none. Not vacuous
// when none is reached: thin_obstacle_min_detect_distance_m, the least
// distance from the vehicle (gt, interpolated) to an obstacle's surface at
// its first detection, over every detected one of that thickness.
struct StoppingResult {
  std::size_t reached = 0;
  std::size_t mapped_in_time = 0;
  std::optional<double> min_lead_s;
  std::optional<double> min_detect_distance_m;
};
class ThinObstacleDetector {
 public:
  ThinObstacleDetector(std::span<const Obstacle> obstacles, std::span<const PoseSample> gt, double range_m,
                       double tolerance_m);
  void add_points(std::span<const Vec3> points_m, std::uint64_t t_ns);
  std::size_t total() const { return candidates_.size(); }
  std::size_t detected() const;
  StoppingResult mapped_before_stopping(std::span<const PoseSample> gt, const SafetyParams& p,
                                        double min_thickness_m) const;

 private:
  static constexpr std::uint64_t kNever = ~std::uint64_t{0};
  std::int64_t voxel_key(std::int64_t x, std::int64_t y, std::int64_t z) const;
  std::vector<Obstacle> candidates_;
  std::vector<std::uint64_t> first_seen_ns_;  // kNever: not detected
  std::unordered_map<std::int64_t, std::vector<std::uint32_t>> voxels_;  // voxel -> candidate indices
  double tolerance_m_;
};

inline constexpr std::size_t kLimitSectors = 72;
struct LimitSample {  // a VelocityLimits
  std::uint64_t t_ns = 0;
  std::array<float, kLimitSectors> max_speed_m_s{};
  float increment_deg = 0.0f, angle_offset_deg = 0.0f;
  float max_speed_up_m_s = 0.0f, max_speed_down_m_s = 0.0f;
  bool fail_safe = false;
};
// Largest v with margin + reaction * v + v^2 / accel <= distance (eq. 6, known
// obstacle); 0 when distance <= margin.
double safe_speed_m_s(double distance_m, const SafetyParams& p);
// velocity_limits.idl's VELOCITY_LIMITS_SECTOR_ELEVATION_RAD (eval links no
// messages; velocity_limits_test checks that the two agree).
inline constexpr double kLimitSectorElevationRad = 0.15;
// The published limit in world direction u (unit, ENU) at attitude q, by the
// message's rule: elevation above the world horizontal > kLimitSectorElevationRad
// -> the up limit, < -kLimitSectorElevationRad -> the down limit, else the
// sector whose centre angle_offset + i * increment is nearest the azimuth of
// u in body FRD. A fail-safe or NaN-holding message limits to 0.
double published_limit_m_s(const LimitSample& l, const Quat& q_world_body, const Vec3& u_world);
// For each limit message inside the gt span: the true state at t_ns; for each
// obstacle with 0 < D <= range_m (D = distance_to_surface), u = unit vector to
// the nearest surface point, v_toward = v . u. A violation: v_toward >
// safe_speed(D) and published_limit(u) >= v_toward. limit_violations = messages
// with at least one violating obstacle; limit_messages = messages evaluated.
// With D <= 0 (inside) the direction is undefined and the obstacle is skipped.
// limit_mean_along_track_m_s: the mean published limit in the direction of
// the true velocity, over the messages whose true speed is at least
// kAlongTrackMinSpeedMS (how much speed the limits leave the vehicle; with
// the violations it shows whether they are safe and how cautious).
inline constexpr double kAlongTrackMinSpeedMS = 0.5;
struct LimitResult {
  std::size_t violations = 0;
  std::size_t messages = 0;
  std::optional<double> mean_along_track_m_s;
};
LimitResult limit_violations(std::span<const PoseSample> gt, std::span<const Obstacle> obstacles,
                             std::span<const LimitSample> limits, const SafetyParams& p);

// --- Readers ----------------------------------------------------------------

// What `rivermap eval` needs of summary.json: two top-level keys and, per
// module, its memory against its budget (the top-level deadline_misses is the
// sum of the modules').
struct ModuleMemory {
  std::string name;
  std::uint64_t used_bytes = 0, budget_bytes = 0;
};
struct RunSummary {
  std::string input;
  std::uint64_t deadline_misses = 0;
  std::vector<ModuleMemory> modules;
};
Result<RunSummary> parse_summary_json(const std::string& text);

// products/river_width.csv and products/canopy_height.csv (header line required).
Result<std::vector<WidthRow>> parse_width_csv(const std::string& text);
Result<std::vector<CanopyRow>> parse_canopy_csv(const std::string& text);

}  // namespace rivermap::eval
