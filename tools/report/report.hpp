// The mission report (`rivermap report RUN_DIR --out DIR`): one self-contained
// report.html (inline CSS, no script, no network) with its figures as PNG
// files next to it, made from a run directory of `rivermap run`:
//
//   header     input recording, mission duration, digest (summary.json)
//   1 trajectory.png   rt/estimation/pose (outputs.mcap) over rt/gt/pose of the
//                      input recording, else over its rt/sensors/gps fixes in
//                      world ENU (the estimator's equirectangular conversion
//                      about its default origin); metres, equal aspect
//   2 river_map.png    copied from products/
//   3 cloud_top.png    products/cloud.ply seen from above, highest point per
//                      pixel, in the PLY's colours (height above the water)
//   4 width.png        copied; stations / unobserved stations of river_width.csv
//   5 canopy_height.png, clearance.png   copied
//   6 safe_velocity.png  the detection model's safe velocity per obstacle length
//                      for D_0 = 10, 20, 30 m (paper Fig. 8 defaults)
//   7 per-module table: summary.json's counters and CPU time (cpu_total_ns,
//                      cpu_max_ns); for a summary without them, from the
//                      rt/system/health messages (sum of mean cycle x steps of
//                      each period, and the longest cycle)
//
// Any product may be missing; its section then says "not produced: <why>".
// Every file is written atomically (temporary in the same directory, then
// rename; the temporary is removed on error) and report.html last, so a
// failed report leaves no report.html.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "platform/core/status.hpp"
#include "tools/report/ply.hpp"

namespace rivermap::report {

// ---- summary.json ----

struct ModuleSummary {
  std::string name, state, last_fault;
  std::uint64_t steps = 0, deadline_misses = 0, faults = 0, dropped = 0;
  std::uint64_t memory_used_bytes = 0, memory_budget_bytes = 0;
  bool has_cpu = false;  // summary.json has cpu_total_ns / cpu_max_ns (thread CPU time of the steps)
  std::uint64_t cpu_total_ns = 0, cpu_max_ns = 0;
};

// A flight run's latency from capture to publish, per module and output
// topic (summary.json "timing").
struct OutputLatency {
  std::string module, topic;
  std::uint64_t count = 0, p50_ns = 0, p99_ns = 0, max_ns = 0;
};

struct RunSummary {
  std::string input;
  std::uint64_t mission_start_ns = 0, mission_end_ns = 0, deadline_misses = 0;
  std::string digest;
  std::vector<ModuleSummary> modules;
  bool has_timing = false;                 // a --realtime or fly run: summary.json has "timing"
  std::vector<OutputLatency> latencies;
  std::string process_cpu_per_mission_s;   // its text as written ("" when absent)
};

// kCorrupt with the reason when the text is not JSON or lacks "input".
Result<RunSummary> parse_summary(std::string_view json);

// ---- CPU time per module from the health messages ----

struct HealthSample {
  std::string module;
  std::uint64_t steps = 0;               // cumulative
  std::uint64_t cycle_time_mean_ns = 0;  // over the reporting period
  std::uint64_t cycle_time_max_ns = 0;
};

struct ModuleCpu {
  std::uint64_t messages = 0;
  double cpu_time_s = 0.0;  // sum over periods of mean cycle x steps in the period
  std::uint64_t cycle_time_max_ns = 0;
};

// Samples in time order; a module's steps falling (a restart) count from 0.
std::vector<std::pair<std::string, ModuleCpu>> accumulate_cpu(const std::vector<HealthSample>& samples);

// ---- plots ----

// Maps a world rectangle into a pixel rectangle (y up in the world, down in
// the image), optionally with one scale on both axes (centred).
class PlotFrame {
 public:
  // lo/hi: the data extent (hi > lo is enforced by widening); the plot area
  // is [left_px, right_px] x [top_px, bottom_px].
  static PlotFrame fit(double x_lo, double x_hi, double y_lo, double y_hi, int left_px, int top_px, int right_px,
                       int bottom_px, bool equal_aspect);
  double px_x(double x) const { return left_px_ + (x - x_lo_) * sx_; }
  double px_y(double y) const { return bottom_px_ - (y - y_lo_) * sy_; }
  double x_lo() const { return x_lo_; }
  double x_hi() const { return x_lo_ + (right_px_ - left_px_) / sx_; }
  double y_lo() const { return y_lo_; }
  double y_hi() const { return y_lo_ + (bottom_px_ - top_px_) / sy_; }
  double units_per_px_x() const { return 1.0 / sx_; }
  double units_per_px_y() const { return 1.0 / sy_; }
  int left_px() const { return left_px_; }
  int right_px() const { return right_px_; }
  int top_px() const { return top_px_; }
  int bottom_px() const { return bottom_px_; }

 private:
  double x_lo_ = 0.0, y_lo_ = 0.0, sx_ = 1.0, sy_ = 1.0;
  int left_px_ = 0, top_px_ = 0, right_px_ = 1, bottom_px_ = 1;
};

// A tick spacing of 1, 2, 2.5 or 5 x 10^n giving about target_ticks ticks.
double nice_tick(double span, int target_ticks);

using Point2 = std::array<double, 2>;

struct Series {
  std::string label;
  std::vector<Point2> points;
  std::array<std::uint8_t, 3> bgr{0, 0, 0};
  bool markers = false;  // dots instead of a line (GPS fixes)
};

struct Plot {
  std::string title, x_label, y_label;
  std::vector<Series> series;
  bool equal_aspect = false;
  bool y_from_zero = false;
  int width_px = 0, height_px = 0;
};

// The PNG bytes of the plot: axes with ticks and labels, a legend; the data
// area is PlotFrame::fit over every series (frame_out gets it, for tests).
Result<std::string> render_plot_png(const Plot& plot, PlotFrame* frame_out = nullptr);

// The top view of a cloud: each pixel the colour of its highest point, about
// max_side_px on the longer side; background white. frame_out: east/north -> px.
Result<std::string> render_cloud_top_png(const std::vector<PlyPoint>& points, int max_side_px,
                                         PlotFrame* frame_out = nullptr);

// ---- GPS ----

// A fix in world ENU [m] (east, north) as the state estimator converts it:
// equirectangular about its default origin_latitude_deg / origin_longitude_deg
// (state_estimator.hpp), Earth radius 6378137 m.
Point2 gps_to_enu(double latitude_deg, double longitude_deg);

// ---- the report ----

struct Options {
  std::string run_dir;
  std::string out_dir;
  std::string input_override;  // the recording; default summary.json "input"
};

// A section's state, shown in the HTML.
struct Section {
  std::string id, title;
  std::vector<std::string> figures;  // file names in out_dir
  std::string missing;               // "not produced: ..." lines (one per absent piece)
  std::string body_html;             // tables, captions
};

// Everything read from the run directory, ready to be written.
struct Inputs {
  Options options;
  RunSummary summary;
  std::vector<std::string> warnings;  // printed to stderr by the CLI
  std::vector<Section> sections;
  // Figure files to write: name in out_dir and the PNG bytes (products copied).
  struct Figure {
    std::string name;
    std::string png;
  };
  std::vector<Figure> figures;
};

// Reads RUN_DIR: kNotFound naming the path when RUN_DIR or summary.json is
// missing, kCorrupt when summary.json is not a run summary. Missing or
// malformed products and recordings become "not produced" lines, not errors.
Result<Inputs> load(const Options& options);

// Writes the figures then report.html into options.out_dir (created); the
// error names the path that could not be written. Returns report.html's path.
Result<std::string> write(const Inputs& inputs);

// The report.html text (the figures are referenced by name).
std::string render_html(const Inputs& inputs);

}  // namespace rivermap::report
