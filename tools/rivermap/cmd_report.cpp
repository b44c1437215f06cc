// rivermap report: the mission report of a run directory (tools/report).
#include <cstdio>
#include <string>
#include <vector>

#include "tools/report/report.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {

constexpr const char* kReportHelp = R"(usage: rivermap report RUN_DIR --out DIR [--input FILE.mcap]

Writes DIR/report.html, a self-contained page (inline CSS, no script, no
network) with its figures as PNG files next to it, from the run directory of
`rivermap run` (summary.json, outputs.mcap, products/):
  header             input recording, mission duration, deadline misses, digest
  1 trajectory.png   rt/estimation/pose over rt/gt/pose of the input recording
                     (else over its GPS fixes in world ENU), metres, equal aspect
  2 river_map.png    products/river_map.png
  3 cloud_top.png    products/cloud.ply seen from above, in its height colours
  4 width.png        products/width.png and the stations of river_width.csv
  5 canopy_height.png, clearance.png   from products/
  6 safe_velocity.png  the laser detection model's safe velocity (Fig. 8 defaults)
  7 per-module table: steps, deadline misses, faults, memory used vs budget,
                     CPU time from the rt/system/health messages
A product the run did not make gets a "not produced: <why>" line. Every file
is written atomically, report.html last.
  --out DIR          the report directory (created)
  --input FILE.mcap  the recording with the ground truth (default: summary.json "input")
Exit 3 if RUN_DIR or its summary.json is missing or unreadable; 1 if DIR
cannot be written.
)";

}  // namespace

int cmd_report(const std::vector<std::string>& args) {
  report::Options o;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has_value = i + 1 < args.size();
    if (a == "--help" || a == "-h") {
      std::fputs(kReportHelp, stdout);
      return kExitOk;
    } else if (a == "--out" && has_value) {
      o.out_dir = args[++i];
    } else if (a == "--input" && has_value) {
      o.input_override = args[++i];
    } else if (!a.empty() && a[0] == '-') {
      std::fprintf(stderr, "rivermap report: bad or incomplete option '%s'\n%s", a.c_str(), kReportHelp);
      return kExitUsage;
    } else if (o.run_dir.empty()) {
      o.run_dir = a;
    } else {
      std::fprintf(stderr, "rivermap report: one RUN_DIR only\n");
      return kExitUsage;
    }
  }
  if (o.run_dir.empty() || o.out_dir.empty()) {
    std::fprintf(stderr, "rivermap report: RUN_DIR and --out DIR are required\n%s", kReportHelp);
    return kExitUsage;
  }

  Result<report::Inputs> inputs = report::load(o);
  // A missing or unreadable run directory is kNotFound / kCorrupt: exit 3.
  if (!inputs) return fail("report", inputs.status());
  for (const std::string& w : inputs->warnings) std::fprintf(stderr, "rivermap report: warning: %s\n", w.c_str());
  Result<std::string> html = report::write(*inputs);
  if (!html) {
    fail("report", html.status());
    return kExitFailure;  // a write error, not a bad input
  }
  std::printf("wrote %s\n", html->c_str());
  return kExitOk;
}

}  // namespace rivermap::cli
