// rivermap::state_estimator — reading and writing SE(3) pose graphs in the
// g2o text format.
//
// Lines (whitespace separated; blank lines and lines starting with '#' are
// skipped):
//   VERTEX_SE3:QUAT id x y z qx qy qz qw
//   EDGE_SE3:QUAT i j x y z qx qy qz qw  I11 I12 I13 I14 I15 I16 I22 ... I66
// positions in m, the quaternion in (x, y, z, w) order, the 21 entries the
// row-major upper triangle of the 6x6 information matrix (translation
// first). Ids are non-negative 32-bit integers.
//
// Reading:
//   - Quaternions are normalized (a zero-norm quaternion is an error). A
//     quaternion whose squared norm is already within kUnitNormTolerance of 1
//     is kept bit for bit, so that write-then-read is exact.
//   - Every other tag (FIX, VERTEX_SE2, EDGE_SE3:QUAT with a different arity,
//     ...) is an error kUnsupported naming the line and the tag: a graph with
//     unknown content is refused rather than silently changed.
//   - Errors (kCorrupt unless said) name the 1-based line number: malformed
//     line (missing / extra / unparsable tokens), non-finite number, duplicate
//     vertex id, an edge naming a vertex id that no VERTEX line defines
//     (vertices may come after the edges that use them), an information matrix
//     that is not positive definite (Eigen LLT), an empty graph (no vertices).
//   - The fixed vertex is chosen by optimize_pose_graph (the lowest id), not
//     stored: any FIX line is refused as unsupported.
// Writing: vertices then edges in the graph's order, numbers with 17
// significant digits (exact round trip of doubles).
#pragma once

#include <cstddef>
#include <string>
#include <string_view>

#include "modules/state_estimator/pose_graph.hpp"
#include "platform/core/status.hpp"

namespace rivermap::state_estimator {

inline constexpr double kUnitNormTolerance = 1e-14;
// Longest accepted line [bytes] (a full EDGE line is ~700 bytes at 17 digits).
inline constexpr std::size_t kMaxG2oLineBytes = 4096;

Result<PoseGraph> parse_g2o(std::string_view text);
Result<PoseGraph> read_g2o_file(const std::string& path);  // kNotFound / kIo, then parse_g2o's errors

std::string format_g2o(const PoseGraph& graph);
Status write_g2o_file(const std::string& path, const PoseGraph& graph);

}  // namespace rivermap::state_estimator
