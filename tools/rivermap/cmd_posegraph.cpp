// rivermap posegraph: optimize a g2o SE3 pose graph with the estimator's
// Levenberg-Marquardt / CHOLMOD core (modules/state_estimator), so that the
// solver can be checked on the public benchmark graphs.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "modules/state_estimator/g2o_io.hpp"
#include "modules/state_estimator/pose_graph.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {

constexpr const char* kPosegraphHelp = R"(usage: rivermap posegraph IN.g2o [--out OUT.g2o] [--json] [options]

Reads VERTEX_SE3:QUAT and EDGE_SE3:QUAT lines (the 21 upper-triangular
entries of each edge's 6x6 information, translation first), holds the vertex
with the lowest id fixed, and minimises 1/2 sum r^T Omega r with
r = [translation of E; 2 vec(q_E)], E = Z^-1 (T_i^-1 T_j), q_E with w >= 0,
by Levenberg-Marquardt with a sparse Cholesky (CHOLMOD, symbolic
factorization analysed once).
options:
  --out OUT.g2o        write the optimized graph
  --json               one JSON object: initial_cost, final_cost, iterations,
                       seconds, stop_reason, vertices, edges
  --max-iterations N   (default 100)
  --huber D | --cauchy D   a robust loss on every edge, scale D in whitened units
Exit 3 when the file is missing or a line is malformed (the message names the
line), or an information matrix is not positive definite; 1 when the solver
fails numerically.
)";

constexpr int kMaxIterationsLimit = 100000;

bool parse_double(const std::string& s, double& out) {
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return end != s.c_str() && *end == '\0';
}

}  // namespace

int cmd_posegraph(const std::vector<std::string>& args) {
  using namespace state_estimator;
  std::string in_path, out_path;
  bool json = false;
  LmOptions opt;
  RobustLoss loss;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&](std::string& out) {
      if (i + 1 >= args.size()) return false;
      out = args[++i];
      return true;
    };
    std::string v;
    double d = 0;
    if (a == "--help" || a == "-h") {
      std::fputs(kPosegraphHelp, stdout);
      return kExitOk;
    } else if (a == "--json") {
      json = true;
    } else if (a == "--out") {
      if (!value(out_path)) return fail("posegraph", Status(ErrorCode::kInvalidArgument, "--out wants a file"));
    } else if (a == "--max-iterations") {
      if (!value(v) || !parse_double(v, d) || d < 1 || d > kMaxIterationsLimit || d != static_cast<int>(d)) {
        return fail("posegraph", Status(ErrorCode::kInvalidArgument, "--max-iterations wants a whole number in [1, 100000]"));
      }
      opt.max_iterations = static_cast<int>(d);
    } else if (a == "--huber" || a == "--cauchy") {
      if (!value(v) || !parse_double(v, d) || !(d > 0)) {
        return fail("posegraph", Status(ErrorCode::kInvalidArgument, a + " wants a scale > 0"));
      }
      loss.kind = a == "--huber" ? LossKind::kHuber : LossKind::kCauchy;
      loss.scale = d;
    } else if (!a.empty() && a[0] == '-') {
      return fail("posegraph", Status(ErrorCode::kInvalidArgument, "unknown option " + a));
    } else if (in_path.empty()) {
      in_path = a;
    } else {
      return fail("posegraph", Status(ErrorCode::kInvalidArgument, "one input file only"));
    }
  }
  if (in_path.empty()) {
    std::fputs(kPosegraphHelp, stderr);
    return kExitUsage;
  }
  Result<PoseGraph> g = read_g2o_file(in_path);
  if (!g) {
    const ErrorCode c = g.status().code() == ErrorCode::kInvalidArgument ? ErrorCode::kCorrupt : g.status().code();
    return fail("posegraph", Status(c, in_path + ": " + g.status().message()));
  }
  g->edge_loss = loss;
  const auto start = std::chrono::steady_clock::now();
  Result<PoseGraphResult> r = optimize_pose_graph(*g, opt);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (!r) {
    const ErrorCode c = r.status().code() == ErrorCode::kInvalidArgument ? ErrorCode::kCorrupt : r.status().code();
    return fail("posegraph", Status(c, in_path + ": " + r.status().message()));
  }
  if (!out_path.empty()) {
    if (Status st = write_g2o_file(out_path, r->optimized); !st) return fail("posegraph", Status(ErrorCode::kIo, st.message()));
  }
  const LmReport& rep = r->report;
  if (json) {
    std::printf("{\"initial_cost\": %.17g, \"final_cost\": %.17g, \"iterations\": %d, \"seconds\": %.6f, "
                "\"stop_reason\": \"%s\", \"vertices\": %zu, \"edges\": %zu, \"fixed_vertex\": %d}\n",
                rep.initial_cost, rep.final_cost, rep.iterations, seconds, stop_reason_name(rep.reason),
                g->vertices.size(), g->edges.size(), r->fixed_vertex_id);
  } else {
    std::printf("graph:      %s: %zu vertices, %zu edges, vertex %d fixed\n", in_path.c_str(), g->vertices.size(),
                g->edges.size(), r->fixed_vertex_id);
    std::printf("cost:       %.9g -> %.9g\n", rep.initial_cost, rep.final_cost);
    std::printf("iterations: %d (%d accepted), stop: %s, max |g| %.3g\n", rep.iterations, rep.accepted_steps,
                stop_reason_name(rep.reason), rep.gradient_max_norm);
    std::printf("time:       %.3f s (%d symbolic analysis, %d factorizations)\n", seconds, rep.analyze_calls,
                rep.factorize_calls);
    if (!out_path.empty()) std::printf("wrote:      %s\n", out_path.c_str());
  }
  if (rep.reason == StopReason::kNumericalFailure) {
    return fail("posegraph", Status(ErrorCode::kInternal, in_path + ": the solver failed numerically"));
  }
  return kExitOk;
}

}  // namespace rivermap::cli
