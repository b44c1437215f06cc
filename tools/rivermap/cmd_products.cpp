// rivermap products: (re)write a run's mission products; also the step
// `rivermap run` takes after the replay.
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "tools/eval/eval.hpp"
#include "tools/products/products.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {

constexpr const char* kProductsHelp = R"(usage: rivermap products RUN_DIR [--input FILE.mcap] [--no-cloud] [--no-octree]

Writes the mission products of the run in RUN_DIR (what `rivermap run` writes
after the replay) into RUN_DIR/products:
  river_map.png/.pgw/.geojson, river_width.csv, centerline.geojson, width.png
                     the 2D river map (blue river, red shore, light green
                     unobserved), its world file (local ENU), the river polygon
                     and banks, the centerline with the width every 5 m
  canopy_height.csv/.png, clearance.png, cloud.ply, map.bt
                     canopy top and clearance above the water, the flight
                     corridor, the registered cloud and the OctoMap
  products.json      what was made, what was not and why, and the frame
Coordinates are WGS84 from the first GPS fix of the input recording (RUN_DIR's
summary.json "input", or --input); without a fix they stay in the local ENU
frame and products.json says "crs": "local". A run without camera frames has
no river products, one without the laser no canopy products: products.json
says so. Every file is written atomically.
options:
  --input FILE.mcap  the recording the run replayed (default: summary.json "input")
  --no-cloud         skip cloud.ply
  --no-octree        skip map.bt (the slowest and largest product)
exit codes: 0 ok, 1 a product could not be written, 2 usage, 3 RUN_DIR or its files missing or corrupt
)";

std::string joined(const std::vector<std::string>& files) {
  std::string s;
  for (const std::string& f : files) {
    if (!s.empty()) s += ' ';
    s += std::filesystem::path(f).filename().string();
  }
  return s;
}

}  // namespace

int write_products_step(const char* command, const std::string& run_dir, const std::string& input_mcap,
                        bool write_cloud, bool write_octree) {
  products::RunProductsOptions o;
  o.input_mcap = input_mcap;
  o.write_cloud = write_cloud;
  o.write_octree = write_octree;
  Result<products::RunProductsReport> r = products::write_run_products(run_dir, o);
  if (!r) {
    const ErrorCode c = r.status().code();
    const bool input_fault = c == ErrorCode::kNotFound || c == ErrorCode::kCorrupt || c == ErrorCode::kTruncated;
    std::fprintf(stderr, "rivermap %s: products: %s\n", command, r.status().to_string().c_str());
    return input_fault ? kExitInput : kExitFailure;
  }
  std::fprintf(stderr, "rivermap %s: products in %s (%s frame): %s\n", command, r->dir.c_str(),
               r->local_frame ? "local ENU, no GPS fix" : "WGS84", joined(r->files).c_str());
  if (!r->river) std::fprintf(stderr, "rivermap %s: products: no river map: %s\n", command, r->river_missing.c_str());
  if (!r->canopy) std::fprintf(stderr, "rivermap %s: products: no canopy map: %s\n", command, r->canopy_missing.c_str());
  return kExitOk;
}

int cmd_products(const std::vector<std::string>& args) {
  std::string run_dir, input;
  bool cloud = true, octree = true;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (a == "--help" || a == "-h") {
      std::fputs(kProductsHelp, stdout);
      return kExitOk;
    } else if (a == "--input" && i + 1 < args.size()) {
      input = args[++i];
    } else if (a == "--no-cloud") {
      cloud = false;
    } else if (a == "--no-octree") {
      octree = false;
    } else if (!a.empty() && a[0] != '-' && run_dir.empty()) {
      run_dir = a;
    } else {
      std::fprintf(stderr, "rivermap products: unexpected argument '%s'\n%s", a.c_str(), kProductsHelp);
      return kExitUsage;
    }
  }
  if (run_dir.empty()) {
    std::fputs(kProductsHelp, stderr);
    return kExitUsage;
  }
  if (input.empty()) {
    const std::string summary_path = run_dir + "/summary.json";
    std::FILE* f = std::fopen(summary_path.c_str(), "rb");
    if (f == nullptr) return fail("products", Status(ErrorCode::kNotFound, summary_path + ": cannot open"));
    std::string text;
    char buf[4096];
    std::size_t n = 0;
    while ((n = std::fread(buf, 1, sizeof(buf), f)) > 0) text.append(buf, n);
    const bool read_error = std::ferror(f) != 0;
    std::fclose(f);
    if (read_error) return fail("products", Status(ErrorCode::kIo, summary_path + ": read error"));
    Result<eval::RunSummary> s = eval::parse_summary_json(text);
    if (!s) return fail("products", Status(s.status().code(), summary_path + ": " + s.status().message()));
    input = s->input;
  }
  if (!std::filesystem::is_regular_file(input)) {
    std::fprintf(stderr, "rivermap products: warning: %s is not readable: no GPS anchor, products in the local frame\n",
                 input.c_str());
    input.clear();
  }
  return write_products_step("products", run_dir, input, cloud, octree);
}

}  // namespace rivermap::cli
