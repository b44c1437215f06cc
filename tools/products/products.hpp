// The mission products of one run (issue 8): what `rivermap run` writes into
// RUN_DIR/products after the replay, and `rivermap products` rewrites.
//
//   river_*.{png,pgw,geojson,csv}, centerline.geojson, width.png
//       tools/products/river/river_products.hpp, from the latest version of
//       every rt/maps/river_tile in RUN_DIR/outputs.mcap
//   canopy_height.{csv,png}, clearance.png, cloud.ply, map.bt
//       tools/products/canopy/canopy_products.hpp, from rt/maps/canopy_tile
//       and rt/perception/registered_cloud
//   products.json
//       what was made and what was not, and why; the coordinate frame
//
// GPS anchor (WGS84 output): the first valid fix of the input recording,
// paired with the pose at its time: the recording's rt/gt/pose when it has
// one (the maps' default pose_source), else the run's rt/estimation/pose.
// Without a fix (a run without GPS) every product stays in the local ENU
// frame and products.json says "crs": "local".
//
// A part with nothing to map is not an error: a run without camera frames
// (no river tile observed anything), or a graph without the laser (no
// clouds), leaves that part out and products.json says why. Input errors
// (a missing or corrupt outputs.mcap) and write errors (an unwritable
// directory) are errors; every file is written atomically, so a file that
// exists is complete, and the product files of an earlier run in the same
// directory are removed first, so every file there is this run's.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "platform/core/status.hpp"
#include "tools/products/canopy/canopy_products.hpp"
#include "tools/products/river/river_products.hpp"

namespace rivermap::products {

struct RunProductsOptions {
  std::string input_mcap;   // the run's input recording (GPS anchor, ground truth); empty: no anchor
  bool write_cloud = true;  // cloud.ply
  bool write_octree = true; // map.bt
};

struct RunProductsReport {
  std::string dir;                          // RUN_DIR/products
  bool local_frame = true;                  // no GPS anchor
  std::optional<GeoAnchor> anchor;
  std::optional<RiverProductsSummary> river;
  std::string river_missing;                // why there is no river product ("" when there is)
  std::optional<CanopyProductReport> canopy;
  std::string canopy_missing;
  std::vector<std::string> files;           // every file written, products.json last
};

Result<RunProductsReport> write_run_products(const std::string& run_dir, const RunProductsOptions& options);

}  // namespace rivermap::products
