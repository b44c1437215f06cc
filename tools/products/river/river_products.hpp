// River products (issue 8): what a hydrologist opens after a mission, made
// offline from the latest version of every RiverMapTile of a run
// (rt/maps/river_tile in DIR/outputs.mcap, modules/river_map).
//
// Files written into the products directory, each atomically (written to a
// hidden temporary name in the same directory, flushed, then renamed; on any
// error the temporary is removed, so a file that exists is complete):
//   river_map.png      one pixel per cell, north up: river (log-odds > 0) blue, shore
//                      (log-odds < 0) red, unobserved (and log-odds exactly 0) light
//                      green, as the paper's Figs. 5b and 11a.
//   river_map.pgw      its world file, local ENU [m]: cell size, 0, 0, -cell size, the
//                      centre of the upper-left pixel (east, north).
//   river_map.geojson  FeatureCollection: one Polygon per connected river region (outer
//                      ring counter-clockwise, holes clockwise, cell centres of the boundary
//                      cells), and a MultiLineString of the banks (boundary runs that border
//                      observed shore; river edges against unobserved cells are not banks).
//                      With an anchor: WGS84 [lon, lat] (RFC 7946); without: local ENU [m]
//                      and the collection's "properties" say {"crs": "local"}.
//   river_width.csv    station_m,width_m,width_sigma_m,east_m,north_m (the header
//                      `rivermap eval` reads); width_m = "unobserved" where a bank was not seen.
//   centerline.geojson the centerline (LineString) and one Point per station with
//                      station_m, width_m (null when unobserved), width_sigma_m, status.
//   width.png          width along the course (1-sigma band; unobserved stations as grey ticks).
//
// Centerline: the river class (log-odds > 0) is closed and opened by one cell,
// split into 8-connected regions; each region is thinned (Zhang-Suen) and its
// skeleton's longest geodesic path is its course, less the end stretches
// where the distance to the nearest non-river cell is under 0.8 of its median
// (the thinning's spurs into the corners of a region's end are not the
// river); the path is smoothed over
// +-max(kMinSmoothHalf_m, median half-width) and regions shorter than
// min_course_m are dropped. Regions are chained into one course, starting at
// the end nearest start_hint (else the westmost end), each next region from
// its end nearest the current one; station_m runs on across the gaps (a
// station in a gap has no river under it: "unobserved").
//
// Width, every station_spacing_m: from the station, perpendicular to the local
// tangent (over +-station_spacing_m / 2), both ways in steps of a quarter
// cell until the first non-river cell. A shore cell is the bank (half-way
// between the last river and the first shore sample); an unobserved cell, an
// undecided cell (log-odds 0) or the edge of the map makes the station
// "unobserved". width_sigma_m^2 = sum over both banks of
//   resolution^2 / 12                      (where in the cell the bank lies)
//   + resolution^2 (q_river + q_shore)      (the chance either cell is mislabelled,
//                                            q = 1 - P of its label from its log-odds)
//   + pose_sigma_m^2                        (optional: each bank seen from a pose with
//                                            independent horizontal error)
// and for unobserved stations the sigma of the bank that was found (0 if none).
//
// GPS anchor: the WGS84 position of one point of the local ENU frame (the first
// valid fix with the ENU position of the vehicle at its time, or the world origin
// of state_estimator.origin_* with east = north = up = 0). ENU -> WGS84 is the
// inverse of the estimator's equirectangular conversion about the anchor
// (R = 6378137 m), so map and estimate agree to the estimator's approximation.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "platform/core/status.hpp"

namespace rivermap::products {

struct RiverTile {  // one RiverMapTile
  std::uint64_t t_ns = 0;  // timestamp_sample: latest evidence
  std::int32_t tile_east = 0, tile_north = 0;
  double resolution_m = 0.0;
  int size_cells = 0;
  double log_odds_scale = 0.0;
  double origin_east_m = 0.0, origin_north_m = 0.0;  // south-west corner of cell (0, 0)
  std::vector<std::uint8_t> cells;  // row-major from the south row; 0 = unobserved, log-odds = (v - 128) * scale
};

struct GeoAnchor {
  double latitude_deg = 0.0, longitude_deg = 0.0, altitude_m = 0.0;  // WGS84
  double east_m = 0.0, north_m = 0.0, up_m = 0.0;                    // the same point in local ENU
};

struct RiverProductsOptions {
  double station_spacing_m = 5.0;
  double min_course_m = 10.0;                      // river regions with a shorter course are ignored
  std::optional<double> pose_sigma_m;              // horizontal 1-sigma of the poses the map was built on
  std::optional<std::array<double, 2>> start_hint_m;  // (east, north): the course starts at the end nearest
};

struct RiverProductsInput {
  std::vector<RiverTile> tiles;  // the latest version of each tile (read_latest_river_tiles)
  std::optional<GeoAnchor> anchor;
  RiverProductsOptions options;
};

// The mosaic of the tiles: row 0 = the south row.
struct RiverGrid {
  double origin_east_m = 0.0, origin_north_m = 0.0;  // south-west corner of cell (0, 0)
  double resolution_m = 0.0;
  int width = 0, height = 0;
  std::vector<float> log_odds;         // row-major
  std::vector<std::uint8_t> observed;  // 1 = observed
  std::size_t tiles_skipped = 0;       // size or resolution unlike the first tile's
  enum Class : std::uint8_t { kUnobserved, kRiver, kShore };
  Class at(int x, int y) const;        // outside the grid = unobserved; log-odds 0 = unobserved
};

struct WidthStation {
  double station_m = 0.0;
  double east_m = 0.0, north_m = 0.0;
  std::optional<double> width_m;  // nullopt = unobserved
  double width_sigma_m = 0.0;
};

struct CenterlineResult {
  std::vector<std::array<double, 2>> course_m;  // (east, north), ordered along the course
  std::vector<WidthStation> stations;
};

struct RiverProductsSummary {
  std::vector<std::string> files;  // paths written
  std::size_t river_cells = 0, shore_cells = 0, unobserved_cells = 0, tiles_skipped = 0;
  double course_length_m = 0.0;
  std::size_t stations = 0, stations_unobserved = 0;
};

// The latest version of every tile in a run's outputs (greatest timestamp_sample,
// the later message on a tie). kNotFound / kCorrupt with the path named.
Result<std::vector<RiverTile>> read_latest_river_tiles(const std::string& outputs_mcap);

// The anchor from a recording: its first valid GPS fix (fix_type >= 2D, finite)
// paired with the body position, at the fix time, of the first pose on
// pose_topic in pose_mcap within 0.5 s of it (rt/gt/pose in the recording,
// or rt/estimation/pose in the run's outputs; the GPS lever arm is neglected).
// nullopt when there is no such fix or pose.
Result<std::optional<GeoAnchor>> first_fix_anchor(const std::string& recording_mcap, const std::string& pose_mcap,
                                                  bool estimated_pose);

// Mosaic; kInvalidArgument without tiles or when the grid would exceed kMaxGridCells.
Result<RiverGrid> mosaic(const std::vector<RiverTile>& tiles);

// Centerline and widths over a mosaic (pure).
CenterlineResult measure_width(const RiverGrid& grid, const RiverProductsOptions& options);

// ENU -> (longitude, latitude) [deg] about the anchor.
std::array<double, 2> enu_to_lon_lat(const GeoAnchor& anchor, double east_m, double north_m);

// Writes every file above into dir (created if absent). On error no
// complete-looking partial file is left; files already renamed stay.
Result<RiverProductsSummary> write_river_products(const RiverProductsInput& input, const std::string& dir);

}  // namespace rivermap::products
