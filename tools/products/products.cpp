#include "tools/products/products.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <system_error>

#include "platform/core/atomic_file.hpp"

namespace rivermap::products {

namespace {

namespace fs = std::filesystem;

std::string json_string(const std::string& s) {
  std::string out = "\"";
  for (const char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char buf[8];
      std::snprintf(buf, sizeof(buf), "\\u%04x", static_cast<unsigned>(static_cast<unsigned char>(c)));
      out += buf;
    } else {
      out += c;
    }
  }
  return out + "\"";
}

std::string json_number(double v) {
  if (!std::isfinite(v)) return "null";
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.9g", v);
  return buf;
}

// Every file a run's products may hold: those of an earlier run go first, so
// that what the directory holds is this run's (a part not made now is absent).
constexpr const char* kProductFiles[] = {"river_map.png",     "river_map.pgw",     "river_map.geojson", "river_width.csv",
                                         "centerline.geojson", "width.png",        "canopy_height.csv", "canopy_height.png",
                                         "clearance.png",      "cloud.ply",        "map.bt",            "products.json"};

Status remove_earlier_products(const std::string& dir) {
  for (const char* name : kProductFiles) {
    std::error_code ec;
    fs::remove(fs::path(dir) / name, ec);
    if (ec) return Status(ErrorCode::kIo, "cannot remove " + (fs::path(dir) / name).string() + ": " + ec.message());
  }
  return Status::ok();
}

bool any_observed(const std::vector<RiverTile>& tiles) {
  return std::any_of(tiles.begin(), tiles.end(), [](const RiverTile& t) {
    return std::any_of(t.cells.begin(), t.cells.end(), [](std::uint8_t v) { return v != 0; });
  });
}

// The anchor: the ground truth's pose at the first fix, else the estimate's.
Result<std::optional<GeoAnchor>> find_anchor(const std::string& input_mcap, const std::string& outputs_mcap) {
  Result<std::optional<GeoAnchor>> truth = first_fix_anchor(input_mcap, input_mcap, false);
  if (!truth) return truth.status();
  if (*truth) return truth;
  return first_fix_anchor(input_mcap, outputs_mcap, true);
}

std::string products_json(const RunProductsReport& r) {
  std::string j = "{\n  \"crs\": " + json_string(r.local_frame ? "local" : "WGS84") + ",\n";
  if (r.anchor) {
    j += "  \"anchor\": {\"latitude_deg\": " + json_number(r.anchor->latitude_deg) +
         ", \"longitude_deg\": " + json_number(r.anchor->longitude_deg) +
         ", \"altitude_m\": " + json_number(r.anchor->altitude_m) + ", \"east_m\": " + json_number(r.anchor->east_m) +
         ", \"north_m\": " + json_number(r.anchor->north_m) + ", \"up_m\": " + json_number(r.anchor->up_m) + "},\n";
  } else {
    j += "  \"anchor\": null,\n  \"local_frame_note\": \"no GPS fix in the input: coordinates are local ENU metres\",\n";
  }
  if (r.river) {
    j += "  \"river\": {\"river_cells\": " + std::to_string(r.river->river_cells) +
         ", \"shore_cells\": " + std::to_string(r.river->shore_cells) +
         ", \"unobserved_cells\": " + std::to_string(r.river->unobserved_cells) +
         ", \"course_length_m\": " + json_number(r.river->course_length_m) +
         ", \"stations\": " + std::to_string(r.river->stations) +
         ", \"stations_unobserved\": " + std::to_string(r.river->stations_unobserved) + "},\n";
  } else {
    j += "  \"river\": {\"not_produced\": " + json_string(r.river_missing) + "},\n";
  }
  if (r.canopy) {
    j += "  \"canopy\": {\"tiles\": " + std::to_string(r.canopy->tiles) +
         ", \"cells_observed\": " + std::to_string(r.canopy->cells_observed) +
         ", \"recomputed\": " + (r.canopy->recomputed ? "true" : "false") +
         ", \"clouds\": " + std::to_string(r.canopy->clouds) + ", \"ply_points\": " + std::to_string(r.canopy->ply_points) +
         ", \"octree_leaves\": " + std::to_string(r.canopy->octree_leaves) +
         ", \"water_level_m\": " + json_number(r.canopy->water_level_m) + "},\n";
  } else {
    j += "  \"canopy\": {\"not_produced\": " + json_string(r.canopy_missing) + "},\n";
  }
  j += "  \"files\": [";
  for (std::size_t i = 0; i < r.files.size(); ++i) {
    j += std::string(i == 0 ? "" : ", ") + json_string(fs::path(r.files[i]).filename().string());
  }
  return j + "]\n}\n";
}

}  // namespace

Result<RunProductsReport> write_run_products(const std::string& run_dir, const RunProductsOptions& options) {
  const std::string outputs = (fs::path(run_dir) / "outputs.mcap").string();
  if (!fs::is_regular_file(outputs)) return Status(ErrorCode::kNotFound, outputs + ": no such file");
  RunProductsReport r;
  r.dir = (fs::path(run_dir) / "products").string();
  std::error_code ec;
  fs::create_directories(r.dir, ec);
  if (!fs::is_directory(r.dir)) {
    return Status(ErrorCode::kIo, "cannot create the products directory " + r.dir + (ec ? ": " + ec.message() : ""));
  }
  if (Status st = remove_earlier_products(r.dir); !st) return st;

  if (!options.input_mcap.empty()) {
    Result<std::optional<GeoAnchor>> a = find_anchor(options.input_mcap, outputs);
    if (!a) return a.status();
    r.anchor = *a;
  }
  r.local_frame = !r.anchor.has_value();

  Result<std::vector<RiverTile>> tiles = read_latest_river_tiles(outputs);
  if (!tiles) return tiles.status();
  if (tiles->empty()) {
    r.river_missing = "no rt/maps/river_tile in the run's outputs (no camera frames, or river_map not in the graph)";
  } else if (!any_observed(*tiles)) {
    r.river_missing = "no river map cell was observed";
  } else {
    RiverProductsInput in;
    in.tiles = std::move(*tiles);
    in.anchor = r.anchor;
    Result<RiverProductsSummary> s = write_river_products(in, r.dir);
    if (!s && s.status().code() == ErrorCode::kInvalidArgument) {
      r.river_missing = s.status().message();  // e.g. a map too large to mosaic: the canopy part still goes ahead
    } else if (!s) {
      return s.status();
    } else {
      r.files.insert(r.files.end(), s->files.begin(), s->files.end());
      r.river = std::move(*s);
    }
  }

  CanopyProductOptions copt;
  copt.write_cloud = options.write_cloud;
  copt.write_octree = options.write_octree;
  Result<CanopyProductReport> c = write_canopy_products(outputs, r.dir, copt);
  if (!c && c.status().code() == ErrorCode::kInvalidArgument) {
    r.canopy_missing = c.status().message();
  } else if (!c) {
    return c.status();
  } else if (c->tiles == 0 && c->clouds == 0) {
    r.canopy_missing = "no rt/maps/canopy_tile and no rt/perception/registered_cloud in the run's outputs";
  } else {
    r.files.insert(r.files.end(), c->files.begin(), c->files.end());
    c->raster = {};  // the report keeps the counts, not the grid
    r.canopy = std::move(*c);
  }

  r.files.push_back((fs::path(r.dir) / "products.json").string());
  if (Status st = write_file_atomic(r.dir + "/products.json", products_json(r)); !st) return st;
  return r;
}

}  // namespace rivermap::products
