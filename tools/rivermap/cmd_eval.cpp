// rivermap eval: grade a run directory against the ground truth of the
// recording it replayed. The metrics are tools/eval; this file only reads
// MCAP, summary.json and the product CSVs into their structs and prints.
#include <sys/stat.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "platform/record/recording.hpp"
#include "tools/eval/eval.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {

constexpr double kPercent = 100.0;

constexpr const char* kEvalHelp = R"(usage: rivermap eval RUN_DIR [--json] [--input FILE.mcap] [options]

Grades the outputs of `rivermap run` in RUN_DIR (outputs.mcap, summary.json,
products/*.csv) against the ground truth (rt/gt/*) of the recording the run
replayed (summary.json "input", or --input). A figure whose output or ground
truth is absent is reported as n/a (and left out of the JSON).
  ate_m, ate_aligned_m, pose_count   rt/estimation/pose vs rt/gt/pose (RMSE; aligned: rigid Umeyama)
  rpe_pct                            relative translation error per --rpe-segment-m of gt path
  seg_error_pct, seg_error_baseline_pct, seg_frames
                                     rt/perception/river_probability vs rt/gt/river_mask
  river_map_iou, bank_error_m        rt/maps/river_tile vs rt/gt/river_centerline
  width_mae_m, width_stations, width_stations_unobserved   products/river_width.csv
  canopy_height_mae_m, canopy_height_bias_m, canopy_cells
                                     products/canopy_height.csv vs rt/gt/canopy_grid
  clearance_mae_m, clearance_bias_m, clearance_cells
                                     the same over water cells (gt ground 0): the
                                     lowest occupied height vs the lowest object
  thin_obstacles_detected, thin_obstacles_total   rt/perception/registered_cloud vs rt/gt/obstacles
  thin_obstacles_reached, thin_obstacles_mapped_in_time, thin_obstacle_min_lead_s,
  thin_obstacle_min_detect_distance_m
                                     of those at least --thin-min-thickness-m thick: the ones the
                                     vehicle came within stopping distance of (eq. 6, the
                                     --safety-* values), those of them with a registered return
                                     captured before that, the least time between the two, and
                                     the least distance to one at its first registered return
  limit_violations, limit_messages   rt/safety/velocity_limits vs true state and rt/gt/obstacles
  limit_mean_along_track_m_s         the mean limit in the direction of the true velocity (speed >= 0.5 m/s)
  deadline_misses                    from summary.json
  river_map_memory_bytes, river_map_memory_budget_pct, canopy_map_memory_bytes,
  canopy_map_memory_budget_pct       summary.json: the map modules' memory and its share of their budget
options:
  --json                    one JSON object on stdout instead of the table
  --input FILE.mcap         the recording with the ground truth (default: summary.json "input")
  --rpe-segment-m M         RPE segment of gt path length (default 10)
  --thin-range-m M          thin obstacles count when the true path came this close (default 30)
  --detect-tolerance-m M    a point this close to a thin obstacle detects it (default 0.15)
  --thin-min-thickness-m M  thinnest obstacle the stopping-distance check covers (default 0.05)
  --safety-margin-m M       L_C of eq. 6 (default 0.5)
  --safety-reaction-s S     t_a of eq. 6 (default 0.1)
  --safety-accel-m-s2 A     a of eq. 6 (default 5)
Exit 3 if RUN_DIR, its files or the recording are missing or unreadable, or
the recording holds no ground truth.
)";

constexpr double kDefaultRpeSegmentM = 10.0;
constexpr double kDefaultThinRangeM = 30.0;
constexpr double kDefaultDetectToleranceM = 0.15;
constexpr double kDefaultThinMinThicknessM = 0.05;  // issue 4: obstacles >= 5 cm thick

struct Options {
  std::string run_dir;
  std::string input_override;
  bool json = false;
  double rpe_segment_m = kDefaultRpeSegmentM;
  double thin_range_m = kDefaultThinRangeM;
  double detect_tolerance_m = kDefaultDetectToleranceM;
  double thin_min_thickness_m = kDefaultThinMinThicknessM;
  eval::SafetyParams safety;
};

bool parse_positive(const std::string& s, double& out) {
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return end != s.c_str() && *end == '\0' && std::isfinite(out) && out > 0.0;
}

Result<std::string> read_text(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return Status(ErrorCode::kNotFound, path + ": cannot open");
  std::ostringstream s;
  s << f.rdbuf();
  if (f.bad()) return Status(ErrorCode::kIo, path + ": read error");
  return s.str();
}


std::string format_g(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%g", v);
  return buf;
}

bool file_exists(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0;
}

// eval::ObstacleKind mirrors msg::ObstacleKind so that a cast converts it.
static_assert(static_cast<int>(eval::ObstacleKind::kTrunk) == msg::OBSTACLE_TRUNK &&
              static_cast<int>(eval::ObstacleKind::kBranch) == msg::OBSTACLE_BRANCH &&
              static_cast<int>(eval::ObstacleKind::kVine) == msg::OBSTACLE_VINE &&
              static_cast<int>(eval::ObstacleKind::kCanopy) == msg::OBSTACLE_CANOPY &&
              static_cast<int>(eval::ObstacleKind::kBoat) == msg::OBSTACLE_BOAT);

eval::PoseSample to_sample(const msg::PoseEstimate& m) {
  return {m.timestamp_sample(), m.position_m(), m.orientation_q(), m.velocity_m_s()};
}

// Everything the recording's ground truth gives the metrics.
struct Truth {
  std::vector<eval::PoseSample> pose;
  std::optional<std::vector<eval::Obstacle>> obstacles;
  std::optional<std::vector<eval::Station>> stations;
  std::optional<eval::CanopyGrid> canopy;
  // Masks run-length coded (a 1024x768 mask is a few kB this way, 786 kB
  // raw): a long mission has thousands of them.
  struct CompactMask {
    eval::MaskFrame header;          // everything but the pixels
    std::vector<std::uint32_t> runs;  // alternating run lengths, starting with a run of 0s
  };
  std::vector<CompactMask> masks;
  std::uint64_t messages = 0;
};

Truth::CompactMask compact(const msg::GtRiverMask& m) {
  Truth::CompactMask c;
  c.header = {m.timestamp_sample(), static_cast<std::int32_t>(m.camera_frame()), m.width_px(), m.height_px(),
              m.horizon_row_px(),   m.horizon_slope(),                           {}};
  std::uint8_t value = 0;
  std::uint32_t run = 0;
  for (const std::uint8_t px : m.mask()) {
    const std::uint8_t v = px != 0 ? 1 : 0;
    if (v != value) {
      c.runs.push_back(run);
      value = v;
      run = 0;
    }
    ++run;
  }
  c.runs.push_back(run);
  return c;
}

void expand(const Truth::CompactMask& c, eval::MaskFrame& out) {
  std::vector<std::uint8_t> pixels = std::move(out.mask);  // reuse the capacity
  pixels.clear();
  std::uint8_t value = 0;
  for (const std::uint32_t run : c.runs) {
    pixels.insert(pixels.end(), run, value);
    value ^= 1u;
  }
  out = c.header;
  out.mask = std::move(pixels);
}

Status read_truth(const std::string& path, Truth& t) {
  record::McapInput in;
  if (Status st = in.open(path); !st) return Status(st.code(), path + ": " + st.message());
  msg::PoseEstimate pose;
  msg::GtObstacleList obstacles;
  msg::GtRiverCenterline centerline;
  msg::GtRiverMask mask;
  msg::GtCanopyGrid canopy;
  runtime::InputSource::Item item{};
  while (in.next(item)) {
    const msgs::TopicInfo& info = msgs::topic_info(item.topic);
    auto decode = [&](void* m) {
      Status st = info.codec->deserialize(item.cdr, m);
      if (!st) return Status(st.code(), path + ": " + std::string(info.name) + ": " + st.message());
      ++t.messages;
      return Status::ok();
    };
    if (item.topic == msgs::TopicId::gt_pose) {
      if (Status st = decode(&pose); !st) return st;
      t.pose.push_back(to_sample(pose));
    } else if (item.topic == msgs::TopicId::gt_obstacles) {
      if (Status st = decode(&obstacles); !st) return st;
      std::vector<eval::Obstacle> list;
      for (const msg::GtObstacle& o : obstacles.obstacles()) {
        list.push_back({static_cast<eval::ObstacleKind>(o.kind()), o.p0_m(), o.p1_m(), o.radius_m()});
      }
      t.obstacles = std::move(list);  // latched: the latest list wins
    } else if (item.topic == msgs::TopicId::gt_river_centerline) {
      if (Status st = decode(&centerline); !st) return st;
      std::vector<eval::Station> list;
      for (const msg::GtStation& s : centerline.stations()) {
        list.push_back({s.station_m(), s.east_m(), s.north_m(), s.width_m()});
      }
      t.stations = std::move(list);
    } else if (item.topic == msgs::TopicId::gt_river_mask) {
      if (Status st = decode(&mask); !st) return st;
      t.masks.push_back(compact(mask));
    } else if (item.topic == msgs::TopicId::gt_canopy_grid) {
      if (Status st = decode(&canopy); !st) return st;
      t.canopy = eval::CanopyGrid{canopy.origin_east_m(), canopy.origin_north_m(), canopy.resolution_m(),
                                  canopy.width_cells(),   canopy.height_cells(),   canopy.canopy_top_m(),
                                  canopy.clearance_m(),   canopy.ground_m()};
    }
  }
  if (Status st = in.status(); !st) return Status(st.code(), path + ": " + st.message());
  std::stable_sort(t.pose.begin(), t.pose.end(),
                   [](const eval::PoseSample& a, const eval::PoseSample& b) { return a.t_ns < b.t_ns; });
  return Status::ok();
}

// One line of the report: a value, or why there is none.
struct Figure {
  std::string key;
  std::optional<double> value;
  bool integer = false;
  std::string missing;  // "no <topic>" when value is absent
};

}  // namespace

int cmd_eval(const std::vector<std::string>& args) {
  Options o;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has_value = i + 1 < args.size();
    double v = 0.0;
    auto number_flag = [&](const char* name, double& out) {
      if (a != name || !has_value || !parse_positive(args[i + 1], v)) return false;
      out = v;
      ++i;
      return true;
    };
    if (a == "--help" || a == "-h") {
      std::fputs(kEvalHelp, stdout);
      return kExitOk;
    } else if (a == "--json") {
      o.json = true;
    } else if (a == "--input" && has_value) {
      o.input_override = args[++i];
    } else if (number_flag("--rpe-segment-m", o.rpe_segment_m) || number_flag("--thin-range-m", o.thin_range_m) ||
               number_flag("--detect-tolerance-m", o.detect_tolerance_m) ||
               number_flag("--thin-min-thickness-m", o.thin_min_thickness_m) ||
               number_flag("--safety-margin-m", o.safety.margin_m) ||
               number_flag("--safety-reaction-s", o.safety.reaction_s) ||
               number_flag("--safety-accel-m-s2", o.safety.accel_m_s2)) {
    } else if (!a.empty() && a[0] == '-') {
      std::fprintf(stderr, "rivermap eval: bad or incomplete option '%s'\n%s", a.c_str(), kEvalHelp);
      return kExitUsage;
    } else if (o.run_dir.empty()) {
      o.run_dir = a;
    } else {
      std::fprintf(stderr, "rivermap eval: one RUN_DIR only\n");
      return kExitUsage;
    }
  }
  if (o.run_dir.empty()) {
    std::fputs(kEvalHelp, stderr);
    return kExitUsage;
  }

  // Inputs, in the order a user would fix them.
  if (!file_exists(o.run_dir)) return fail("eval", Status(ErrorCode::kNotFound, o.run_dir + ": no such run directory"));
  const std::string summary_path = o.run_dir + "/summary.json";
  Result<std::string> summary_text = read_text(summary_path);
  if (!summary_text) return fail("eval", summary_text.status());
  Result<eval::RunSummary> summary = eval::parse_summary_json(*summary_text);
  if (!summary) return fail("eval", Status(summary.status().code(), summary_path + ": " + summary.status().message()));
  const std::string outputs_path = o.run_dir + "/outputs.mcap";
  if (!file_exists(outputs_path)) return fail("eval", Status(ErrorCode::kNotFound, outputs_path + ": no such file"));
  const std::string input_path = o.input_override.empty() ? summary->input : o.input_override;
  if (!file_exists(input_path)) {
    return fail("eval", Status(ErrorCode::kNotFound, input_path + ": no such file (the recording the run replayed)"));
  }

  Truth truth;
  if (Status st = read_truth(input_path, truth); !st) return fail("eval", st);
  if (truth.messages == 0) {
    return fail("eval", Status(ErrorCode::kNotFound,
                               input_path + ": no ground truth (rt/gt/*) in the recording; eval needs a simulated mission"));
  }

  // The run's outputs, streamed; clouds go straight into the detector.
  std::optional<eval::ThinObstacleDetector> detector;
  if (truth.obstacles && !truth.pose.empty()) {
    detector.emplace(*truth.obstacles, truth.pose, o.thin_range_m, o.detect_tolerance_m);
  }
  std::map<std::pair<std::uint64_t, std::int32_t>, const Truth::CompactMask*> mask_of;
  for (const Truth::CompactMask& m : truth.masks) mask_of[{m.header.t_ns, m.header.camera_frame}] = &m;
  eval::MaskFrame mask_frame;
  std::vector<eval::PoseSample> est;
  std::vector<eval::LimitSample> limits;
  eval::LatestTiles tiles;
  eval::SegmentationAccumulator seg;
  std::uint64_t probability_frames = 0, clouds = 0;
  {
    record::McapInput in;
    if (Status st = in.open(outputs_path); !st) return fail("eval", Status(st.code(), outputs_path + ": " + st.message()));
    msg::PoseEstimate pose;
    msg::RiverProbabilityImage prob;
    msg::RiverMapTile tile;
    msg::PointCloud cloud;
    msg::VelocityLimits vl;
    std::vector<eval::Vec3> points;
    eval::ProbabilityFrame frame;
    runtime::InputSource::Item item{};
    while (in.next(item)) {
      const msgs::TopicInfo& info = msgs::topic_info(item.topic);
      void* target = nullptr;
      switch (item.topic) {
        case msgs::TopicId::pose: target = &pose; break;
        case msgs::TopicId::river_probability: target = &prob; break;
        case msgs::TopicId::river_map_tile: target = &tile; break;
        case msgs::TopicId::registered_cloud: target = &cloud; break;
        case msgs::TopicId::velocity_limits: target = &vl; break;
        default: continue;
      }
      if (Status st = info.codec->deserialize(item.cdr, target); !st) {
        return fail("eval", Status(st.code(), outputs_path + ": " + std::string(info.name) + ": " + st.message()));
      }
      if (item.topic == msgs::TopicId::pose) {
        if (pose.frame() == msg::FRAME_WORLD_ENU) est.push_back(to_sample(pose));
      } else if (item.topic == msgs::TopicId::river_probability) {
        ++probability_frames;
        auto it = mask_of.find({prob.timestamp_sample(), static_cast<std::int32_t>(prob.camera_frame())});
        if (it == mask_of.end()) continue;
        frame.t_ns = prob.timestamp_sample();
        frame.camera_frame = static_cast<std::int32_t>(prob.camera_frame());
        frame.width_px = prob.width_px();
        frame.height_px = prob.height_px();
        frame.probability.assign(prob.probability().begin(), prob.probability().end());
        expand(*it->second, mask_frame);
        static_cast<void>(seg.add(mask_frame, frame));  // a size mismatch is not a match
      } else if (item.topic == msgs::TopicId::river_map_tile) {
        tiles.add({tile.timestamp_sample(), tile.tile_east(), tile.tile_north(), tile.resolution_m(), tile.size_cells(),
                   tile.log_odds_scale(), tile.origin_east_m(), tile.origin_north_m(), tile.cells()});
      } else if (item.topic == msgs::TopicId::registered_cloud) {
        ++clouds;
        if (!detector || cloud.frame() != msg::FRAME_WORLD_ENU) continue;
        points.clear();
        for (const msg::CloudPoint& p : cloud.points()) {
          if (p.kind() == msg::POINT_RETURN) points.push_back({p.x_m(), p.y_m(), p.z_m()});  // not free-space rays
        }
        detector->add_points(points, cloud.timestamp_sample());
      } else {
        eval::LimitSample l;
        l.t_ns = vl.timestamp_sample();
        l.max_speed_m_s = vl.max_speed_m_s();
        l.increment_deg = vl.increment_deg();
        l.angle_offset_deg = vl.angle_offset_deg();
        l.max_speed_up_m_s = vl.max_speed_up_m_s();
        l.max_speed_down_m_s = vl.max_speed_down_m_s();
        l.fail_safe = vl.fail_safe();
        limits.push_back(l);
      }
    }
    if (Status st = in.status(); !st) return fail("eval", Status(st.code(), outputs_path + ": " + st.message()));
  }

  // Products (optional files).
  std::optional<std::vector<eval::WidthRow>> width_rows;
  std::optional<std::vector<eval::CanopyRow>> canopy_rows;
  const std::string width_path = o.run_dir + "/products/river_width.csv";
  const std::string canopy_path = o.run_dir + "/products/canopy_height.csv";
  if (file_exists(width_path)) {
    Result<std::string> text = read_text(width_path);
    if (!text) return fail("eval", text.status());
    Result<std::vector<eval::WidthRow>> rows = eval::parse_width_csv(*text);
    if (!rows) return fail("eval", Status(rows.status().code(), width_path + ": " + rows.status().message()));
    width_rows = std::move(*rows);
  }
  if (file_exists(canopy_path)) {
    Result<std::string> text = read_text(canopy_path);
    if (!text) return fail("eval", text.status());
    Result<std::vector<eval::CanopyRow>> rows = eval::parse_canopy_csv(*text);
    if (!rows) return fail("eval", Status(rows.status().code(), canopy_path + ": " + rows.status().message()));
    canopy_rows = std::move(*rows);
  }

  // The figures, each with the reason it may be missing.
  std::vector<Figure> figs;
  auto add = [&](const std::string& key, std::optional<double> v, const std::string& missing, bool integer = false) {
    figs.push_back({key, v, integer, missing});
  };
  auto count = [](std::size_t n) { return std::optional<double>(static_cast<double>(n)); };
  const std::string no_gt_pose = "no rt/gt/pose";
  {
    const std::string why = truth.pose.empty() ? no_gt_pose : est.empty() ? "no rt/estimation/pose" : "no estimate in the gt time span";
    const std::optional<eval::AteResult> ate = truth.pose.empty() ? std::nullopt : eval::absolute_trajectory_error(truth.pose, est);
    add("ate_m", ate ? std::optional(ate->ate_m) : std::nullopt, why);
    add("ate_aligned_m", ate ? std::optional(ate->ate_aligned_m) : std::nullopt, why);
    add("pose_count", ate ? count(ate->pose_count) : std::nullopt, why, true);
    const std::optional<eval::RpeResult> rpe =
        ate ? eval::relative_pose_error(truth.pose, est, o.rpe_segment_m) : std::nullopt;
    add("rpe_pct", rpe ? std::optional(rpe->rpe_pct) : std::nullopt,
        ate ? "no estimate pair " + format_g(o.rpe_segment_m) + " m of gt path apart" : why);
  }
  {
    const std::string why = probability_frames == 0 ? "no rt/perception/river_probability"
                            : truth.masks.empty()  ? "no rt/gt/river_mask"
                                                   : "no river_probability frame matched to a rt/gt/river_mask";
    const std::optional<eval::SegResult> s = seg.result();
    add("seg_error_pct", s ? std::optional(s->seg_error_pct) : std::nullopt, why);
    add("seg_error_baseline_pct", s ? std::optional(s->seg_error_baseline_pct) : std::nullopt, why);
    add("seg_frames", s ? count(s->frames) : std::nullopt, why, true);
  }
  const std::optional<eval::Centerline> centerline =
      truth.stations && !truth.stations->empty() ? std::optional<eval::Centerline>(eval::Centerline(*truth.stations))
                                                 : std::nullopt;
  {
    const std::string why = tiles.empty() ? "no rt/maps/river_tile" : !centerline ? "no rt/gt/river_centerline" : "";
    std::optional<eval::RiverMapResult> m;
    if (!tiles.empty() && centerline) m = eval::river_map_accuracy(tiles.tiles(), *centerline);
    add("river_map_iou", m ? m->iou : std::nullopt, why.empty() ? "no river cell observed" : why);
    add("bank_error_m", m ? m->bank_error_m : std::nullopt, why.empty() ? "no bank cell" : why);
  }
  {
    const std::string why = !width_rows ? "no products/river_width.csv" : !centerline ? "no rt/gt/river_centerline" : "";
    std::optional<eval::WidthResult> w;
    if (width_rows && centerline) w = eval::width_error(*width_rows, *centerline);
    add("width_mae_m", w ? w->width_mae_m : std::nullopt, why.empty() ? "no width row matched to a gt station" : why);
    add("width_stations", w ? count(w->stations) : std::nullopt, why, true);
    add("width_stations_unobserved", w ? count(w->unobserved) : std::nullopt, why, true);
  }
  {
    const std::string why = !canopy_rows ? "no products/canopy_height.csv" : !truth.canopy ? "no rt/gt/canopy_grid" : "";
    std::optional<eval::CanopyResult> c;
    if (canopy_rows && truth.canopy) c = eval::canopy_error(*canopy_rows, *truth.canopy);
    add("canopy_height_mae_m", c ? c->canopy_height_mae_m : std::nullopt,
        why.empty() ? "no canopy cell with both heights" : why);
    add("canopy_height_bias_m", c ? c->canopy_height_bias_m : std::nullopt,
        why.empty() ? "no canopy cell with both heights" : why);
    add("canopy_cells", c ? count(c->cells) : std::nullopt, why, true);
    add("clearance_mae_m", c ? c->clearance_mae_m : std::nullopt,
        why.empty() ? "no water cell with both clearances" : why);
    add("clearance_bias_m", c ? c->clearance_bias_m : std::nullopt,
        why.empty() ? "no water cell with both clearances" : why);
    add("clearance_cells", c ? count(c->clearance_cells) : std::nullopt, why, true);
  }
  {
    const std::string why = clouds == 0             ? "no rt/perception/registered_cloud"
                            : !truth.obstacles      ? "no rt/gt/obstacles"
                                                    : no_gt_pose;
    const bool ok = clouds > 0 && detector.has_value();
    add("thin_obstacles_detected", ok ? count(detector->detected()) : std::nullopt, why, true);
    add("thin_obstacles_total", ok ? count(detector->total()) : std::nullopt, why, true);
    const std::optional<eval::StoppingResult> st =
        ok ? std::optional(detector->mapped_before_stopping(truth.pose, o.safety, o.thin_min_thickness_m)) : std::nullopt;
    add("thin_obstacles_reached", st ? count(st->reached) : std::nullopt, why, true);
    add("thin_obstacles_mapped_in_time", st ? count(st->mapped_in_time) : std::nullopt, why, true);
    add("thin_obstacle_min_lead_s", st ? st->min_lead_s : std::nullopt,
        ok ? "no thin obstacle reached and detected before" : why);
    add("thin_obstacle_min_detect_distance_m", st ? st->min_detect_distance_m : std::nullopt,
        ok ? "no thin obstacle detected" : why);
  }
  {
    const std::string why = limits.empty()     ? "no rt/safety/velocity_limits"
                            : !truth.obstacles ? "no rt/gt/obstacles"
                                               : no_gt_pose;
    const bool ok = !limits.empty() && truth.obstacles && !truth.pose.empty();
    std::optional<eval::LimitResult> l;
    if (ok) l = eval::limit_violations(truth.pose, *truth.obstacles, limits, o.safety);
    add("limit_violations", l ? count(l->violations) : std::nullopt, why, true);
    add("limit_messages", l ? count(l->messages) : std::nullopt, why, true);
    add("limit_mean_along_track_m_s", l ? l->mean_along_track_m_s : std::nullopt,
        l ? "the vehicle never moved at 0.5 m/s or more" : why);
  }
  add("deadline_misses", count(summary->deadline_misses), "", true);
  // The map modules' memory: allocated in configure, so the peak is what they hold.
  for (const char* name : {"river_map", "canopy_map"}) {
    const auto m = std::find_if(summary->modules.begin(), summary->modules.end(),
                                [&](const eval::ModuleMemory& mm) { return mm.name == name; });
    const bool have = m != summary->modules.end() && m->budget_bytes > 0;
    const std::string why = std::string(name) + " not in the run's graph";
    add(std::string(name) + "_memory_bytes", have ? count(m->used_bytes) : std::nullopt, why, true);
    add(std::string(name) + "_memory_budget_pct",
        have ? std::optional(kPercent * static_cast<double>(m->used_bytes) / static_cast<double>(m->budget_bytes))
             : std::nullopt,
        why);
  }

  auto format = [](const Figure& f) {
    char buf[64];
    if (f.integer) {
      std::snprintf(buf, sizeof(buf), "%llu", static_cast<unsigned long long>(*f.value));
    } else {
      std::snprintf(buf, sizeof(buf), "%.9g", *f.value);
    }
    return std::string(buf);
  };
  if (o.json) {
    std::string json = "{\"run_dir\": \"" + json_escape(o.run_dir) + "\", \"input\": \"" + json_escape(input_path) + "\"";
    for (const Figure& f : figs) {
      if (f.value && std::isfinite(*f.value)) json += ", \"" + f.key + "\": " + format(f);
    }
    json += "}\n";
    std::fputs(json.c_str(), stdout);
  } else {
    std::printf("%-28s %s\n", "run_dir", o.run_dir.c_str());
    std::printf("%-28s %s\n", "input", input_path.c_str());
    for (const Figure& f : figs) {
      const std::string v = f.value && std::isfinite(*f.value) ? format(f) : "n/a (" + f.missing + ")";
      std::printf("%-28s %s\n", f.key.c_str(), v.c_str());
    }
  }
  return kExitOk;
}

}  // namespace rivermap::cli
