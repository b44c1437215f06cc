// g2o reader / writer: exact round trip, normalization, and every bad-input
// case returns an error naming its line.
#include "modules/state_estimator/g2o_io.hpp"

#include <gtest/gtest.h>

#include <filesystem>
#include <string>

#include "modules/state_estimator/test/test_graphs.hpp"

namespace rivermap::state_estimator {
namespace {

constexpr const char* kEdgeTail =
    " 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 400";  // 21 entries, diagonal PD

std::string vertex(int id, const char* pose = "0 0 0 0 0 0 1") {
  return "VERTEX_SE3:QUAT " + std::to_string(id) + " " + pose + "\n";
}
std::string edge(int i, int j, const char* pose = "1 0 0 0 0 0 1", const char* info = kEdgeTail) {
  return "EDGE_SE3:QUAT " + std::to_string(i) + " " + std::to_string(j) + " " + pose + info + "\n";
}

void expect_graphs_equal(const PoseGraph& a, const PoseGraph& b) {
  ASSERT_EQ(a.vertices.size(), b.vertices.size());
  ASSERT_EQ(a.edges.size(), b.edges.size());
  for (std::size_t k = 0; k < a.vertices.size(); ++k) {
    EXPECT_EQ(a.vertices[k].id, b.vertices[k].id);
    EXPECT_EQ(a.vertices[k].pose.t_m, b.vertices[k].pose.t_m);
    EXPECT_EQ(a.vertices[k].pose.q.coeffs(), b.vertices[k].pose.q.coeffs());
  }
  for (std::size_t k = 0; k < a.edges.size(); ++k) {
    EXPECT_EQ(a.edges[k].from_id, b.edges[k].from_id);
    EXPECT_EQ(a.edges[k].to_id, b.edges[k].to_id);
    EXPECT_EQ(a.edges[k].measurement.t_m, b.edges[k].measurement.t_m);
    EXPECT_EQ(a.edges[k].measurement.q.coeffs(), b.edges[k].measurement.q.coeffs());
    EXPECT_EQ(a.edges[k].information, b.edges[k].information);
  }
}

TEST(G2o, ParsesVerticesEdgesCommentsAndBlankLines) {
  const std::string text = "# a comment\n\n" + vertex(0) + vertex(1, "1 2 3 0 0 0.7071067811865476 0.7071067811865476") +
                           "  \t\r\n" + edge(0, 1, "1 2 3 0 0 0.7071067811865476 0.7071067811865476");
  Result<PoseGraph> g = parse_g2o(text);
  ASSERT_TRUE(g.is_ok()) << g.status().to_string();
  ASSERT_EQ(g->vertices.size(), 2u);
  ASSERT_EQ(g->edges.size(), 1u);
  EXPECT_EQ(g->vertices[1].pose.t_m, Eigen::Vector3d(1, 2, 3));
  EXPECT_DOUBLE_EQ(g->vertices[1].pose.q.z(), 0.7071067811865476);
  EXPECT_EQ(g->edges[0].information(0, 0), 100.0);
  EXPECT_EQ(g->edges[0].information(3, 3), 400.0);
  EXPECT_EQ(g->edges[0].information(0, 3), 0.0);
}

TEST(G2o, NormalizesQuaternionsAndFillsTheSymmetricInformation) {
  const std::string text = vertex(0, "0 0 0 0 0 2 2") + vertex(1) +
                           edge(0, 1, "0 0 0 0 0 0 3",
                                " 10 1 2 3 4 5 20 6 7 8 9 30 1 2 3 40 4 5 50 6 60");
  Result<PoseGraph> g = parse_g2o(text);
  ASSERT_TRUE(g.is_ok()) << g.status().to_string();
  EXPECT_NEAR(g->vertices[0].pose.q.norm(), 1.0, 1e-15);
  EXPECT_NEAR(g->vertices[0].pose.q.z(), std::sqrt(0.5), 1e-15);
  EXPECT_EQ(g->edges[0].measurement.q.w(), 1.0);
  const Matrix6d& info = g->edges[0].information;
  EXPECT_EQ(info(0, 1), 1.0);
  EXPECT_EQ(info(1, 0), 1.0);
  EXPECT_EQ(info(1, 1), 20.0);
  EXPECT_EQ(info(1, 5), 9.0);
  EXPECT_EQ(info(5, 1), 9.0);
  EXPECT_EQ(info(2, 5), 3.0);
  EXPECT_EQ(info(5, 2), 3.0);
  EXPECT_EQ(info(5, 5), 60.0);
}

TEST(G2o, WriteThenReadGivesTheSameNumbers) {
  test::SyntheticOptions so;
  so.meas_sigma_m = 0.1;
  so.meas_sigma_rad = 0.05;
  test::SyntheticGraph s = test::make_circle_graph(so);
  // Off-diagonal information and awkward numbers.
  s.graph.edges[3].information(0, 4) = s.graph.edges[3].information(4, 0) = 1.0 / 3.0;
  s.graph.vertices[2].pose.t_m.x() = 1e-300;
  s.graph.vertices[3].pose.t_m.y() = -123456789.123456789;
  const std::string text = format_g2o(s.graph);
  Result<PoseGraph> back = parse_g2o(text);
  ASSERT_TRUE(back.is_ok()) << back.status().to_string();
  expect_graphs_equal(s.graph, *back);
  // Through a file too, and the text is a fixed point.
  const std::string path = (std::filesystem::temp_directory_path() / "rivermap_g2o_roundtrip_test.g2o").string();
  ASSERT_TRUE(write_g2o_file(path, *back).is_ok());
  Result<PoseGraph> file = read_g2o_file(path);
  ASSERT_TRUE(file.is_ok()) << file.status().to_string();
  expect_graphs_equal(s.graph, *file);
  EXPECT_EQ(format_g2o(*file), text);
  std::filesystem::remove(path);
}

TEST(G2o, OptimizedGraphWritesBackAndReoptimizesToTheSameCost) {
  test::SyntheticOptions so;
  so.meas_sigma_m = 0.05;
  so.meas_sigma_rad = 0.01;
  const test::SyntheticGraph s = test::make_circle_graph(so);
  Result<PoseGraph> g = parse_g2o(format_g2o(s.graph));
  ASSERT_TRUE(g.is_ok());
  Result<PoseGraphResult> r = optimize_pose_graph(*g, LmOptions{});
  ASSERT_TRUE(r.is_ok());
  Result<PoseGraph> again = parse_g2o(format_g2o(r->optimized));
  ASSERT_TRUE(again.is_ok());
  Result<PoseGraphResult> r2 = optimize_pose_graph(*again, LmOptions{});
  ASSERT_TRUE(r2.is_ok());
  EXPECT_NEAR(r2->report.initial_cost, r->report.final_cost, 1e-9 * r->report.final_cost);
  EXPECT_LE(r2->report.iterations, 2);
}

struct BadCase {
  const char* name;
  std::string text;
  int line;
  ErrorCode code;
  const char* what;  // substring of the message
};

TEST(G2o, BadInputsNameTheLine) {
  const std::string v01 = vertex(0) + vertex(1);
  const BadCase cases[] = {
      {"missing field", v01 + "VERTEX_SE3:QUAT 2 0 0 0 0 0 1\n", 3, ErrorCode::kCorrupt, "malformed VERTEX"},
      {"extra field", vertex(0) + "VERTEX_SE3:QUAT 1 0 0 0 0 0 0 1 9\n", 2, ErrorCode::kCorrupt, "malformed VERTEX"},
      {"edge missing info", v01 + "EDGE_SE3:QUAT 0 1 0 0 0 0 0 0 1 1 0 0\n", 3, ErrorCode::kCorrupt, "malformed EDGE"},
      {"bad number", v01 + "VERTEX_SE3:QUAT 2 0 zero 0 0 0 0 1\n", 3, ErrorCode::kCorrupt, "malformed number 'zero'"},
      {"trailing garbage", v01 + "VERTEX_SE3:QUAT 2 0 0.5x 0 0 0 0 1\n", 3, ErrorCode::kCorrupt, "malformed number"},
      {"bad id", v01 + "VERTEX_SE3:QUAT -2 0 0 0 0 0 0 1\n", 3, ErrorCode::kCorrupt, "malformed vertex id"},
      {"nan", v01 + "VERTEX_SE3:QUAT 2 nan 0 0 0 0 0 1\n", 3, ErrorCode::kCorrupt, "non-finite"},
      {"inf", v01 + edge(0, 1, "0 inf 0 0 0 0 1"), 3, ErrorCode::kCorrupt, "non-finite"},
      {"overflow", v01 + edge(0, 1, "0 1e400 0 0 0 0 1"), 3, ErrorCode::kCorrupt, "non-finite"},
      {"zero quaternion", v01 + "VERTEX_SE3:QUAT 2 0 0 0 0 0 0 0\n", 3, ErrorCode::kCorrupt, "zero quaternion"},
      {"duplicate vertex", v01 + "# c\n" + vertex(1), 4, ErrorCode::kCorrupt, "duplicate vertex id 1 (first on line 2)"},
      {"unknown vertex", v01 + edge(0, 1) + edge(1, 7), 4, ErrorCode::kCorrupt, "unknown vertex id 7"},
      {"self edge", v01 + edge(1, 1), 3, ErrorCode::kCorrupt, "to itself"},
      {"info not PD", v01 + edge(0, 1, "1 0 0 0 0 0 1", " 100 0 0 0 0 0 100 0 0 0 0 100 0 0 0 400 0 0 400 0 -1"), 3,
       ErrorCode::kCorrupt, "not positive definite"},
      {"info zero", v01 + edge(0, 1, "1 0 0 0 0 0 1", " 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0"), 3,
       ErrorCode::kCorrupt, "not positive definite"},
      {"unknown tag", v01 + "VERTEX_SE2 2 0 0 0\n", 3, ErrorCode::kUnsupported, "unsupported tag 'VERTEX_SE2'"},
      {"fix", v01 + "FIX 0\n", 3, ErrorCode::kUnsupported, "unsupported tag 'FIX'"},
      {"no vertices", "# only a comment\n", 0, ErrorCode::kCorrupt, "no VERTEX"},
  };
  for (const BadCase& c : cases) {
    const Result<PoseGraph> g = parse_g2o(c.text);
    ASSERT_FALSE(g.is_ok()) << c.name;
    EXPECT_EQ(g.status().code(), c.code) << c.name << ": " << g.status().to_string();
    if (c.line > 0) {
      EXPECT_NE(g.status().message().find("line " + std::to_string(c.line) + ":"), std::string::npos)
          << c.name << ": " << g.status().message();
    }
    EXPECT_NE(g.status().message().find(c.what), std::string::npos) << c.name << ": " << g.status().message();
  }
}

TEST(G2o, MissingFileIsNotFound) {
  const Result<PoseGraph> g = read_g2o_file("/nonexistent/dir/graph.g2o");
  ASSERT_FALSE(g.is_ok());
  EXPECT_EQ(g.status().code(), ErrorCode::kNotFound);
}

}  // namespace
}  // namespace rivermap::state_estimator
