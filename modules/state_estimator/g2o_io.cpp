// g2o SE(3) reader and writer (see g2o_io.hpp).
#include "modules/state_estimator/g2o_io.hpp"

#include <Eigen/Cholesky>
#include <array>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <sstream>
#include <unordered_map>
#include <vector>

namespace rivermap::state_estimator {

namespace {

constexpr std::string_view kVertexTag = "VERTEX_SE3:QUAT";
constexpr std::string_view kEdgeTag = "EDGE_SE3:QUAT";
constexpr int kPoseNumbers = 7;         // x y z qx qy qz qw
constexpr int kInformationNumbers = 21; // upper triangle of 6x6
constexpr int kVertexTokens = 1 + 1 + kPoseNumbers;
constexpr int kEdgeTokens = 1 + 2 + kPoseNumbers + kInformationNumbers;
constexpr int kMaxTokens = kEdgeTokens + 1;  // one more to detect extra tokens
constexpr int kDigits = 17;                  // round-trip precision of a double

bool is_space(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }

// Splits into at most kMaxTokens tokens; returns the count (kMaxTokens if more).
int tokenize(std::string_view line, std::array<std::string_view, kMaxTokens>& out) {
  int n = 0;
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && is_space(line[i])) ++i;
    if (i >= line.size()) break;
    std::size_t j = i;
    while (j < line.size() && !is_space(line[j])) ++j;
    if (n == kMaxTokens) return kMaxTokens;
    out[static_cast<std::size_t>(n++)] = line.substr(i, j - i);
    i = j;
  }
  return n;
}

Status line_error(ErrorCode code, std::size_t line_no, const std::string& what) {
  return Status(code, "g2o line " + std::to_string(line_no) + ": " + what);
}

bool parse_id(std::string_view s, int& out) {
  const char* end = s.data() + s.size();
  auto [ptr, ec] = std::from_chars(s.data(), end, out);
  return ec == std::errc() && ptr == end && out >= 0;
}

// A finite double; `finite` tells a parsed but non-finite number apart.
bool parse_double(std::string_view s, double& out, bool& finite) {
  const char* begin = s.data();
  const char* end = s.data() + s.size();
  if (begin != end && *begin == '+') ++begin;  // from_chars refuses a leading '+'
  auto [ptr, ec] = std::from_chars(begin, end, out);
  if (ec == std::errc::result_out_of_range) {
    finite = false;
    return true;
  }
  if (ec != std::errc() || ptr != end) return false;
  finite = std::isfinite(out);
  return true;
}

// Parses count numbers from tokens[first...]; error names the token.
Status parse_numbers(const std::array<std::string_view, kMaxTokens>& tokens, int first, int count, double* out,
                     std::size_t line_no) {
  for (int k = 0; k < count; ++k) {
    const std::string_view tok = tokens[static_cast<std::size_t>(first + k)];
    bool finite = true;
    if (!parse_double(tok, out[k], finite)) {
      return line_error(ErrorCode::kCorrupt, line_no, "malformed number '" + std::string(tok) + "'");
    }
    if (!finite) return line_error(ErrorCode::kCorrupt, line_no, "non-finite number '" + std::string(tok) + "'");
  }
  return Status::ok();
}

Status pose_from_numbers(const double* v, std::size_t line_no, Se3& out) {
  Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
  const double n2 = q.squaredNorm();
  if (!(n2 > 0.0) || !std::isfinite(n2)) return line_error(ErrorCode::kCorrupt, line_no, "zero quaternion");
  if (std::abs(n2 - 1.0) > kUnitNormTolerance) q.normalize();
  out.q = q;
  out.t_m = Eigen::Vector3d(v[0], v[1], v[2]);
  return Status::ok();
}

struct PendingEdge {
  PoseGraphEdge edge;
  std::size_t line_no;
};

}  // namespace

Result<PoseGraph> parse_g2o(std::string_view text) {
  PoseGraph graph;
  std::vector<PendingEdge> edges;
  std::unordered_map<int, std::size_t> vertex_line;
  std::array<std::string_view, kMaxTokens> tokens{};
  std::size_t line_no = 0;
  std::size_t pos = 0;
  while (pos < text.size()) {
    std::size_t eol = text.find('\n', pos);
    if (eol == std::string_view::npos) eol = text.size();
    const std::string_view line = text.substr(pos, eol - pos);
    pos = eol + 1;
    ++line_no;
    if (line.size() > kMaxG2oLineBytes) return line_error(ErrorCode::kCorrupt, line_no, "line too long");
    const int n = tokenize(line, tokens);
    if (n == 0 || tokens[0].front() == '#') continue;
    const std::string_view tag = tokens[0];
    if (tag == kVertexTag) {
      if (n != kVertexTokens) {
        return line_error(ErrorCode::kCorrupt, line_no,
                          "malformed VERTEX_SE3:QUAT: expected " + std::to_string(kVertexTokens - 1) + " fields");
      }
      PoseGraphVertex v;
      if (!parse_id(tokens[1], v.id)) {
        return line_error(ErrorCode::kCorrupt, line_no, "malformed vertex id '" + std::string(tokens[1]) + "'");
      }
      std::array<double, kPoseNumbers> num{};
      if (Status st = parse_numbers(tokens, 2, kPoseNumbers, num.data(), line_no); !st) return st;
      if (Status st = pose_from_numbers(num.data(), line_no, v.pose); !st) return st;
      const auto [it, inserted] = vertex_line.emplace(v.id, line_no);
      if (!inserted) {
        return line_error(ErrorCode::kCorrupt, line_no,
                          "duplicate vertex id " + std::to_string(v.id) + " (first on line " +
                              std::to_string(it->second) + ")");
      }
      graph.vertices.push_back(v);
    } else if (tag == kEdgeTag) {
      if (n != kEdgeTokens) {
        return line_error(ErrorCode::kCorrupt, line_no,
                          "malformed EDGE_SE3:QUAT: expected " + std::to_string(kEdgeTokens - 1) + " fields");
      }
      PendingEdge pe;
      pe.line_no = line_no;
      if (!parse_id(tokens[1], pe.edge.from_id) || !parse_id(tokens[2], pe.edge.to_id)) {
        return line_error(ErrorCode::kCorrupt, line_no, "malformed vertex id in edge");
      }
      if (pe.edge.from_id == pe.edge.to_id) {
        return line_error(ErrorCode::kCorrupt, line_no, "edge joins vertex " + std::to_string(pe.edge.from_id) +
                                                            " to itself");
      }
      std::array<double, kPoseNumbers + kInformationNumbers> num{};
      if (Status st = parse_numbers(tokens, 3, kPoseNumbers + kInformationNumbers, num.data(), line_no); !st) {
        return st;
      }
      if (Status st = pose_from_numbers(num.data(), line_no, pe.edge.measurement); !st) return st;
      int k = kPoseNumbers;
      for (int r = 0; r < 6; ++r) {
        for (int c = r; c < 6; ++c) {
          pe.edge.information(r, c) = num[static_cast<std::size_t>(k)];
          pe.edge.information(c, r) = num[static_cast<std::size_t>(k)];
          ++k;
        }
      }
      const Eigen::LLT<Matrix6d> llt(pe.edge.information);
      if (llt.info() != Eigen::Success) {
        return line_error(ErrorCode::kCorrupt, line_no, "information matrix is not positive definite");
      }
      edges.push_back(pe);
    } else {
      return line_error(ErrorCode::kUnsupported, line_no, "unsupported tag '" + std::string(tag) + "'");
    }
  }
  for (const PendingEdge& pe : edges) {
    for (const int id : {pe.edge.from_id, pe.edge.to_id}) {
      if (vertex_line.find(id) == vertex_line.end()) {
        return line_error(ErrorCode::kCorrupt, pe.line_no, "edge names unknown vertex id " + std::to_string(id));
      }
    }
    graph.edges.push_back(pe.edge);
  }
  if (graph.vertices.empty()) return Status(ErrorCode::kCorrupt, "g2o: no VERTEX_SE3:QUAT line");
  return graph;
}

Result<PoseGraph> read_g2o_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return Status(ErrorCode::kNotFound, "cannot open " + path);
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) return Status(ErrorCode::kIo, "read error on " + path);
  Result<PoseGraph> g = parse_g2o(ss.str());
  if (!g) return Status(g.status().code(), path + ": " + g.status().message());
  return g;
}

namespace {
void append_number(std::string& out, double v) {
  std::array<char, 32> buf{};
  const int n = std::snprintf(buf.data(), buf.size(), " %.*g", kDigits, v);
  out.append(buf.data(), static_cast<std::size_t>(n));
}
void append_pose(std::string& out, const Se3& t) {
  for (double v : {t.t_m.x(), t.t_m.y(), t.t_m.z(), t.q.x(), t.q.y(), t.q.z(), t.q.w()}) append_number(out, v);
}
}  // namespace

std::string format_g2o(const PoseGraph& graph) {
  std::string out;
  for (const PoseGraphVertex& v : graph.vertices) {
    out += kVertexTag;
    out += ' ';
    out += std::to_string(v.id);
    append_pose(out, v.pose);
    out += '\n';
  }
  for (const PoseGraphEdge& e : graph.edges) {
    out += kEdgeTag;
    out += ' ';
    out += std::to_string(e.from_id);
    out += ' ';
    out += std::to_string(e.to_id);
    append_pose(out, e.measurement);
    for (int r = 0; r < 6; ++r) {
      for (int c = r; c < 6; ++c) append_number(out, e.information(r, c));
    }
    out += '\n';
  }
  return out;
}

Status write_g2o_file(const std::string& path, const PoseGraph& graph) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return Status(ErrorCode::kIo, "cannot create " + path);
  const std::string text = format_g2o(graph);
  out.write(text.data(), static_cast<std::streamsize>(text.size()));
  out.close();
  if (!out) return Status(ErrorCode::kIo, "write error on " + path);
  return Status::ok();
}

}  // namespace rivermap::state_estimator
