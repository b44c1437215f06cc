// The PLY reader of `rivermap report` (products/cloud.ply, written by
// tools/products/canopy): binary little-endian only, the header parsed line
// by line, every count bounded by the bytes that follow it, so a malformed or
// hostile file is an error, never an out-of-bounds read or a huge allocation
// (test/ply_fuzz.cpp).
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "platform/core/status.hpp"

namespace rivermap::report {

struct PlyPoint {
  float x_m = 0.0f, y_m = 0.0f, z_m = 0.0f;
  std::uint8_t red = 0, green = 0, blue = 0;
};

// The vertex element of a PLY file: x y z required (any scalar type), red
// green blue optional (grey without them). Other elements are allowed if all
// their properties are scalars. ASCII and big-endian files, list properties,
// a count that does not match the bytes (short or trailing data) are errors
// (kUnsupported, kTruncated, kCorrupt) whose message says what is wrong.
Result<std::vector<PlyPoint>> parse_ply(std::string_view bytes);
// parse_ply of a file; the error message starts with the path.
Result<std::vector<PlyPoint>> read_ply(const std::string& path);

// A strict decimal count (digits only, no overflow); shared with the
// summary.json reader.
bool parse_count(std::string_view s, std::uint64_t& out);

}  // namespace rivermap::report
