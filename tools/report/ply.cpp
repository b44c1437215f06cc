// The PLY reader of the report (ply.hpp). Kept apart from the rest of the
// report so that the fuzz target links it alone.
#include "tools/report/ply.hpp"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <sstream>

namespace rivermap::report {

bool parse_count(std::string_view s, std::uint64_t& out) {
  if (s.empty()) return false;
  std::uint64_t v = 0;
  for (const char c : s) {
    if (c < '0' || c > '9') return false;
    const auto d = static_cast<std::uint64_t>(c - '0');
    if (v > (std::numeric_limits<std::uint64_t>::max() - d) / 10) return false;
    v = v * 10 + d;
  }
  out = v;
  return true;
}

namespace {

// Longest header accepted: a real one is a few hundred bytes.
constexpr std::size_t kMaxPlyHeaderBytes = 64 * 1024;
constexpr std::uint8_t kPlyDefaultGrey = 128;
// Floating-point colours are 0..1 by convention; ours are 0..255.
constexpr double kFloatColourScale = 255.0;
constexpr double kMaxColour = 255.0;

struct PlyProperty {
  std::string name;
  std::size_t size = 0;  // bytes
  char kind = 'f';       // 'i' signed, 'u' unsigned, 'f' floating
};

struct PlyElement {
  std::string name;
  std::uint64_t count = 0;
  std::vector<PlyProperty> props;
  std::size_t record_bytes() const {
    std::size_t n = 0;
    for (const PlyProperty& p : props) n += p.size;
    return n;
  }
};

bool ply_type(std::string_view t, PlyProperty& p) {
  struct T {
    std::string_view a, b;
    std::size_t size;
    char kind;
  };
  static constexpr T kTypes[] = {{"char", "int8", 1, 'i'},    {"uchar", "uint8", 1, 'u'}, {"short", "int16", 2, 'i'},
                                 {"ushort", "uint16", 2, 'u'}, {"int", "int32", 4, 'i'},   {"uint", "uint32", 4, 'u'},
                                 {"float", "float32", 4, 'f'}, {"double", "float64", 8, 'f'}};
  for (const T& x : kTypes) {
    if (t == x.a || t == x.b) {
      p.size = x.size;
      p.kind = x.kind;
      return true;
    }
  }
  return false;
}

std::vector<std::string_view> split_words(std::string_view line) {
  std::vector<std::string_view> w;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t' || line[i] == '\r')) ++i;
    const std::size_t start = i;
    while (i < line.size() && line[i] != ' ' && line[i] != '\t' && line[i] != '\r') ++i;
    if (i > start) w.push_back(line.substr(start, i - start));
  }
  return w;
}


// The little-endian scalar at p as a double.
double read_scalar(const char* p, const PlyProperty& prop) {
  static_assert(std::endian::native == std::endian::little, "PLY binary_little_endian read in host order");
  switch (prop.kind) {
    case 'f':
      if (prop.size == sizeof(float)) {
        float f = 0.0f;
        std::memcpy(&f, p, sizeof f);
        return f;
      } else {
        double d = 0.0;
        std::memcpy(&d, p, sizeof d);
        return d;
      }
    case 'u': {
      std::uint64_t u = 0;
      std::memcpy(&u, p, prop.size);
      return static_cast<double>(u);
    }
    default: {
      std::int64_t v = 0;
      std::memcpy(&v, p, prop.size);
      const int shift = static_cast<int>(64 - 8 * prop.size);  // sign-extend
      return static_cast<double>((v << shift) >> shift);
    }
  }
}

}  // namespace

Result<std::vector<PlyPoint>> parse_ply(std::string_view bytes) {
  const std::size_t header_limit = std::min(bytes.size(), kMaxPlyHeaderBytes);
  if (bytes.substr(0, 4) != "ply\n" && bytes.substr(0, 5) != "ply\r\n") {
    return Status(ErrorCode::kCorrupt, "not a PLY file (no 'ply' magic line)");
  }
  std::size_t pos = 0;
  bool have_format = false, ended = false;
  std::vector<PlyElement> elements;
  while (pos < header_limit) {
    const std::size_t nl = bytes.find('\n', pos);
    if (nl == std::string_view::npos || nl >= header_limit) break;
    const std::string_view line = bytes.substr(pos, nl - pos);
    pos = nl + 1;
    const std::vector<std::string_view> w = split_words(line);
    if (w.empty() || w[0] == "ply" || w[0] == "comment" || w[0] == "obj_info") continue;
    if (w[0] == "end_header") {
      ended = true;
      break;
    }
    if (w[0] == "format") {
      if (w.size() != 3) return Status(ErrorCode::kCorrupt, "malformed PLY format line");
      if (w[1] != "binary_little_endian") {
        return Status(ErrorCode::kUnsupported, "PLY format '" + std::string(w[1]) + "' not supported (binary_little_endian only)");
      }
      if (w[2] != "1.0") return Status(ErrorCode::kUnsupported, "PLY version " + std::string(w[2]) + " not supported");
      have_format = true;
    } else if (w[0] == "element") {
      PlyElement e;
      if (w.size() != 3 || !parse_count(w[2], e.count)) {
        return Status(ErrorCode::kCorrupt, "malformed PLY element line '" + std::string(line) + "'");
      }
      e.name = std::string(w[1]);
      elements.push_back(std::move(e));
    } else if (w[0] == "property") {
      if (elements.empty()) return Status(ErrorCode::kCorrupt, "PLY property before any element");
      if (w.size() >= 2 && w[1] == "list") {
        return Status(ErrorCode::kUnsupported, "PLY list property in element '" + elements.back().name + "' not supported");
      }
      PlyProperty p;
      if (w.size() != 3 || !ply_type(w[1], p)) {
        return Status(ErrorCode::kCorrupt, "malformed PLY property line '" + std::string(line) + "'");
      }
      p.name = std::string(w[2]);
      elements.back().props.push_back(std::move(p));
    } else {
      return Status(ErrorCode::kCorrupt, "unknown PLY header line '" + std::string(line.substr(0, 40)) + "'");
    }
  }
  if (!ended) {
    return Status(bytes.size() < kMaxPlyHeaderBytes ? ErrorCode::kTruncated : ErrorCode::kCorrupt,
                  "PLY header has no end_header line");
  }
  if (!have_format) return Status(ErrorCode::kCorrupt, "PLY header has no format line");

  // Every element's data must fit in what follows the header, exactly.
  std::uint64_t remaining = bytes.size() - pos;
  const PlyElement* vertex = nullptr;
  std::size_t vertex_offset = 0;
  std::uint64_t offset = pos;
  for (const PlyElement& e : elements) {
    const std::uint64_t rec = e.record_bytes();
    if (rec != 0 && e.count > remaining / rec) {
      return Status(ErrorCode::kTruncated, "PLY element '" + e.name + "' declares " + std::to_string(e.count) +
                                               " records of " + std::to_string(rec) + " bytes but only " +
                                               std::to_string(remaining) + " bytes remain");
    }
    if (e.name == "vertex" && vertex == nullptr) {
      vertex = &e;
      vertex_offset = static_cast<std::size_t>(offset);
    }
    remaining -= e.count * rec;
    offset += e.count * rec;
  }
  if (remaining != 0) {
    return Status(ErrorCode::kCorrupt, std::to_string(remaining) + " bytes after the last PLY element (wrong count?)");
  }
  if (vertex == nullptr) return Status(ErrorCode::kCorrupt, "PLY file has no vertex element");
  // Byte offsets of the properties we use; npos = absent.
  constexpr std::size_t kAbsent = std::numeric_limits<std::size_t>::max();
  const char* names[] = {"x", "y", "z", "red", "green", "blue"};
  std::array<std::size_t, 6> at{};
  std::array<const PlyProperty*, 6> prop{};
  for (std::size_t k = 0; k < at.size(); ++k) {
    at[k] = kAbsent;
    std::size_t off = 0;
    for (const PlyProperty& p : vertex->props) {
      if (p.name == names[k]) {
        at[k] = off;
        prop[k] = &p;
        break;
      }
      off += p.size;
    }
  }
  for (std::size_t k = 0; k < 3; ++k) {
    if (at[k] == kAbsent) return Status(ErrorCode::kCorrupt, std::string("PLY vertex has no '") + names[k] + "' property");
  }
  const std::size_t rec = vertex->record_bytes();
  std::vector<PlyPoint> out;
  out.reserve(static_cast<std::size_t>(vertex->count));
  const char* base = bytes.data() + vertex_offset;
  for (std::uint64_t i = 0; i < vertex->count; ++i) {
    const char* r = base + i * rec;
    PlyPoint p;
    p.x_m = static_cast<float>(read_scalar(r + at[0], *prop[0]));
    p.y_m = static_cast<float>(read_scalar(r + at[1], *prop[1]));
    p.z_m = static_cast<float>(read_scalar(r + at[2], *prop[2]));
    std::uint8_t* rgb[] = {&p.red, &p.green, &p.blue};
    for (std::size_t k = 0; k < 3; ++k) {
      const std::size_t idx = 3 + k;
      if (at[idx] == kAbsent) {
        *rgb[k] = kPlyDefaultGrey;
      } else {
        const double v = read_scalar(r + at[idx], *prop[idx]);
        const double scaled = prop[idx]->kind == 'f' ? v * kFloatColourScale : v;
        *rgb[k] = static_cast<std::uint8_t>(std::clamp(std::isfinite(scaled) ? scaled : 0.0, 0.0, kMaxColour));
      }
    }
    out.push_back(p);
  }
  return out;
}

Result<std::vector<PlyPoint>> read_ply(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return Status(ErrorCode::kNotFound, path + ": cannot open");
  std::ostringstream bytes;
  bytes << f.rdbuf();
  if (f.bad()) return Status(ErrorCode::kIo, path + ": read error");
  Result<std::vector<PlyPoint>> pts = parse_ply(bytes.str());
  if (!pts) return Status(pts.status().code(), path + ": " + pts.status().message());
  return pts;
}

}  // namespace rivermap::report
