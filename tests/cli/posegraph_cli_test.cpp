// `rivermap posegraph` end to end on g2o files written by the test: a
// noise-free circle with perturbed starts is solved to zero cost, a noisy one
// lowers its cost and the written graph re-reads at the final cost; bad files
// exit 3 naming the line, bad options exit 2.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <string>

#include "modules/state_estimator/g2o_io.hpp"
#include "modules/state_estimator/test/test_graphs.hpp"
#include "tests/cli/cli_support.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap {
namespace {

using test::CliRun;
namespace se = state_estimator;
namespace sg = state_estimator::test;

std::string tmpdir() {
  static const std::string dir = test::temp_dir("posegraph_cli_test");
  return dir;
}

CliRun posegraph(const std::string& args, bool merge_stderr = true) {
  return test::run_command(RIVERMAP_CLI_PATH " posegraph " + args, merge_stderr);
}

double json_value(const std::string& json, const std::string& key) {
  std::string quoted(1, '"');  // built piecewise: GCC 12's -Wrestrict misfires on "..." + key at -O3
  quoted.append(key).append("\": ");
  const std::size_t at = json.find(quoted);
  if (at == std::string::npos) return -1e30;
  return std::strtod(json.c_str() + at + quoted.size(), nullptr);
}

// 'path' for the shell (built piecewise: GCC 12's -Wrestrict misfires on "'" + s at -O3).
std::string quoted_path(const std::string& path) {
  std::string q(1, '\'');
  q.append(path).push_back('\'');
  return q;
}

std::string write_graph(const std::string& name, const se::PoseGraph& g) {
  const std::string path = tmpdir() + "/" + name + ".g2o";
  EXPECT_TRUE(se::write_g2o_file(path, g).is_ok());
  return path;
}

TEST(PosegraphCli, NoiseFreeCircleIsSolvedToZeroCost) {
  sg::SyntheticOptions o;
  const sg::SyntheticGraph s = sg::make_circle_graph(o);
  const std::string in = write_graph("circle", s.graph);
  const CliRun r = posegraph(quoted_path(in) + " --json", false);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_GT(json_value(r.out, "initial_cost"), 1.0) << r.out;
  EXPECT_LT(json_value(r.out, "final_cost"), 1e-12) << r.out;
  EXPECT_GT(json_value(r.out, "iterations"), 0) << r.out;
  EXPECT_GE(json_value(r.out, "seconds"), 0) << r.out;
  EXPECT_EQ(json_value(r.out, "vertices"), static_cast<double>(s.graph.vertices.size()));
}

TEST(PosegraphCli, NoisyGraphLowersItsCostAndTheWrittenGraphRereadsAtIt) {
  sg::SyntheticOptions o;
  o.meas_sigma_m = 0.05;
  o.meas_sigma_rad = 0.01;
  const sg::SyntheticGraph s = sg::make_circle_graph(o);
  const std::string in = write_graph("noisy", s.graph);
  const std::string out = tmpdir() + "/noisy_opt.g2o";
  const CliRun r = posegraph(quoted_path(in) + " --json --out " + quoted_path(out), false);
  ASSERT_EQ(r.code, 0) << r.out;
  const double initial = json_value(r.out, "initial_cost"), final_cost = json_value(r.out, "final_cost");
  EXPECT_LT(final_cost, initial / 10) << r.out;
  // Re-optimizing the written graph starts where the first run ended.
  const CliRun again = posegraph(quoted_path(out) + " --json", false);
  ASSERT_EQ(again.code, 0) << again.out;
  EXPECT_NEAR(json_value(again.out, "initial_cost"), final_cost, 1e-6 * (1 + final_cost)) << again.out;
  // The table form.
  const CliRun table = posegraph(quoted_path(in));
  ASSERT_EQ(table.code, 0) << table.out;
  EXPECT_NE(table.out.find("1 symbolic analysis"), std::string::npos) << table.out;
}

TEST(PosegraphCli, BadFilesExit3NamingTheLine) {
  EXPECT_EQ(posegraph(quoted_path(tmpdir() + "/missing.g2o")).code, cli::kExitInput);
  const std::string bad = tmpdir() + "/bad.g2o";
  std::ofstream(bad) << "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 1 0 0 0 0 0 1\n"
                     << "EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 -1 0 1\n";
  const CliRun r = posegraph(quoted_path(bad));  // one information entry negative: not positive definite
  EXPECT_EQ(r.code, cli::kExitInput) << r.out;
  EXPECT_NE(r.out.find("line 3"), std::string::npos) << r.out;
  std::ofstream(bad) << "VERTEX_SE3:QUAT 0 0 0 zero 0 0 0 1\n";
  const CliRun m = posegraph(quoted_path(bad));
  EXPECT_EQ(m.code, cli::kExitInput) << m.out;
  EXPECT_NE(m.out.find("line 1"), std::string::npos) << m.out;
}

TEST(PosegraphCli, BadOptionsExit2) {
  EXPECT_EQ(posegraph("").code, cli::kExitUsage);
  EXPECT_EQ(posegraph("x.g2o --max-iterations 0").code, cli::kExitUsage);
  EXPECT_EQ(posegraph("x.g2o --huber -1").code, cli::kExitUsage);
  EXPECT_EQ(posegraph("x.g2o --bogus").code, cli::kExitUsage);
  EXPECT_EQ(posegraph("--help").code, cli::kExitOk);
}

}  // namespace
}  // namespace rivermap
