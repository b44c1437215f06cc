// rivermap run: replay a recording through the module graph.
#include <array>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <mutex>
#include <algorithm>
#include <span>
#include <string>
#include <vector>

#include "modules/registry.hpp"
#include "platform/clock/clock.hpp"
#include "platform/dds/dds.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/insn_marker.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tools/rivermap/cli.hpp"
#include "tools/rivermap/run_session.hpp"

namespace rivermap::cli {

namespace {

constexpr const char* kRunHelp = R"(usage: rivermap run [FILE.mcap] [options]

Replays FILE (default: the bundled mission, generated and cached on first use)
through every module of the graph in the deterministic scheduler. Outputs are
published on the loopback DDS bus, written to DIR/outputs.mcap, summarised in
DIR/summary.json, and digested: the last line printed is `digest: <hex>`,
identical on every run of the same input and config.

options:
  --out DIR        output directory (default ./rivermap-out)
  --config FILE    YAML config (module sections, `dds`, `graph`); default: all
                   defaults. `graph: {modules: [stereo_vo, state_estimator]}`
                   runs only the listed modules (in graph order); recorded
                   topics that no listed module produces are then inputs
  --speed N        pace the deterministic replay at N x real time (default: as
                   fast as possible)
  --realtime       flight mode at 1x: every module on its thread of the static
                   thread table, inputs played onto DDS at their recorded times,
                   outputs recorded from DDS (not deterministic: the digest then
                   depends on thread timing)
  --timing FILE    with --realtime: write the timing report to FILE (JSON):
                   per module its steps, deadline misses, cycle time, CPU
                   time per mission-second, memory against budget, and per
                   output topic the latency from capture (timestamp_sample)
                   to publish as p50 / p99 / max; then the whole process's
                   CPU time and peak memory. summary.json carries the same
                   object as "timing"
  --no-dds         do not publish outputs on DDS
  --insn-markers   mark each module step for an instruction counter outside
                   the process (tools/aarch64/aarch64.sh insn; one getpid()
                   call per step start and end, see
                   platform/runtime/insn_marker.hpp)
  --no-products    do not write DIR/products (the river and canopy maps,
                   the cloud and the OctoMap: `rivermap products --help`)
  --help           this text
)";

class DdsMirrorSink final : public runtime::OutputSink {
 public:
  explicit DdsMirrorSink(dds::Participant& p) : participant_(p) {}
  void on_output(const msgs::TopicInfo& topic, const void* msg, std::span<const std::byte>) override {
    Status st = participant_.publish(topic.id, msg);
    if (!st) ++failures_;
  }
  std::uint64_t failures() const { return failures_; }

 private:
  dds::Participant& participant_;
  std::uint64_t failures_ = 0;
};

// Paces another input at `speed` x real time, against the steady clock.
class PacedInput final : public runtime::InputSource {
 public:
  PacedInput(runtime::InputSource& inner, double speed) : inner_(inner), speed_(speed) {}
  bool next(Item& out) override {
    if (!inner_.next(out)) return false;
    if (first_log_ns_ == 0) {
      first_log_ns_ = out.log_time_ns;
      wall_start_ns_ = clock_.now_ns();
    }
    const double rel = static_cast<double>(out.log_time_ns - first_log_ns_) / speed_;
    clock_.sleep_until(wall_start_ns_ + static_cast<TimeNs>(rel));
    return true;
  }
  Status status() const override { return inner_.status(); }

 private:
  runtime::InputSource& inner_;
  double speed_;
  SteadyClock clock_;
  TimeNs first_log_ns_ = 0;
  TimeNs wall_start_ns_ = 0;
};


// The `graph` section: which modules of make_module_graph() to run.
constexpr std::array<config::ParamSpec, 1> kGraphParams{{
    {.key = "modules", .type = config::ParamType::kStringList, .unit = "", .default_value = "[]",
     .description = "module names (ModuleSpec::name) to run, in graph order; absent: every module"},
}};

// Keeps the modules the `graph` section lists (all when it has no `modules`);
// an unknown, repeated or empty list is a config error naming it.
Status select_modules(const config::Config& cfg, std::vector<std::unique_ptr<runtime::Module>>& graph) {
  Result<config::Section> s = cfg.section("graph", kGraphParams);
  if (!s) return s.status();
  if (!s->is_set("modules")) return Status::ok();
  const std::span<const std::string> names = s->get_strings("modules");
  std::string known;
  for (const auto& m : graph) {
    if (!known.empty()) known += ", ";
    known += m->spec().name;
  }
  if (names.empty()) {
    return Status(ErrorCode::kConfig, cfg.origin() + ": graph.modules is empty; leave it out to run every module (" +
                                          known + ")");
  }
  std::vector<bool> keep(graph.size(), false);
  for (const std::string& name : names) {
    std::size_t i = 0;
    while (i < graph.size() && graph[i]->spec().name != name) ++i;
    std::string quoted = "'";
    quoted += name;
    quoted += "'";
    if (i == graph.size()) {
      return Status(ErrorCode::kConfig,
                    cfg.origin() + ": graph.modules: unknown module " + quoted + " (modules: " + known + ")");
    }
    if (keep[i]) return Status(ErrorCode::kConfig, cfg.origin() + ": graph.modules: " + quoted + " is listed twice");
    keep[i] = true;
  }
  std::vector<std::unique_ptr<runtime::Module>> kept;
  for (std::size_t i = 0; i < graph.size(); ++i) {
    if (keep[i]) kept.push_back(std::move(graph[i]));
  }
  graph = std::move(kept);
  return Status::ok();
}

struct RunContext {
  const config::Config& cfg;
  record::McapInput& input;
  const std::string& input_path;
  const std::string& out_dir;
  bool tty;
  const std::string& timing_path;
};

void progress_line(const RunContext& rc, TimeNs now) {
  const TimeNs t0 = rc.input.reader().start_time_ns();
  const TimeNs span_ns = rc.input.reader().end_time_ns() - t0;
  if (!rc.tty || span_ns == 0) return;
  std::fprintf(stderr, "\rreplay %5.1f / %5.1f s", static_cast<double>(now - t0) / 1e9,
               static_cast<double>(span_ns) / 1e9);
}

// Deterministic replay in the single-threaded scheduler.
int run_replay(const RunContext& rc, std::vector<std::unique_ptr<runtime::Module>>& graph,
               const dds::DdsOptions* dds_opts, double speed) {
  runtime::ReplayScheduler scheduler(rc.cfg);
  for (auto& m : graph) scheduler.add_module(*m);
  record::TopicWriter out_writer;
  const std::string out_mcap = rc.out_dir + "/outputs.mcap";
  if (Status st = out_writer.open(out_mcap, mcap::WriterOptions{}); !st) {
    return fail("run", Status(st.code(), out_mcap + ": " + st.message()));
  }
  record::RecorderSink recorder(out_writer);
  DigestSink digest;
  scheduler.add_sink(recorder);
  scheduler.add_sink(digest);
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<DdsMirrorSink> mirror;
  if (dds_opts != nullptr) {
    dds::DdsOptions o = *dds_opts;
    o.participant_name = "rivermap_run";
    Result<std::unique_ptr<dds::Participant>> p = dds::Participant::create(o);
    if (!p) return fail("run", p.status());
    participant = std::move(*p);
    mirror = std::make_unique<DdsMirrorSink>(*participant);
    scheduler.add_sink(*mirror);
  }
  if (Status st = scheduler.configure(); !st) return fail("run", st);
  if (Status st = rc.cfg.check_unclaimed(); !st) return fail("run", st);

  PacedInput paced(rc.input, speed > 0.0 ? speed : 1.0);
  runtime::InputSource& source = speed > 0.0 ? static_cast<runtime::InputSource&>(paced) : rc.input;
  const Status run_status = scheduler.run(source, [&](TimeNs now) { progress_line(rc, now); });
  if (rc.tty) std::fputs("\n", stderr);
  scheduler.stop();
  Status output_status = out_writer.close();
  if (!recorder.status()) output_status = recorder.status();

  RunReport r;
  r.mode = "replay";
  const runtime::ReplayStats& s = scheduler.stats();
  r.inputs_delivered = s.inputs_delivered;
  r.inputs_skipped = s.inputs_skipped;
  r.inputs_corrupt = s.inputs_corrupt;
  r.outputs = s.outputs;
  r.steps = s.steps;
  r.dropped = s.dropped;
  r.mission_start_ns = s.first_time_ns;
  r.mission_end_ns = s.last_time_ns;
  r.output_counts = digest.counts();
  for (std::size_t i = 0; i < scheduler.module_count(); ++i) {
    r.modules.push_back({std::string(graph[i]->spec().name), scheduler.health(i), false, {}});
  }
  if (mirror && mirror->failures() > 0) r.notes.push_back(std::to_string(mirror->failures()) + " DDS publish failures");
  r.digest = digest.hex();
  return finish_run("run", rc.out_dir, ReportSource{rc.input_path, &rc.input.reader().recovery()}, r, run_status,
                    output_status);
}

// Flight mode at 1x: the recording is played onto DDS at its log times on the
// mission clock, which starts at the recording's first log time so recorded
// stamps and the clock agree.
int run_flight(const RunContext& rc, std::vector<std::unique_ptr<runtime::Module>>& graph,
               const dds::DdsOptions& dds_opts) {
  RecordingFeed feed(rc.input, rc.tty);
  RunReport r;
  r.mode = "realtime";
  Status run_status, output_status;
  if (Status st = run_flight_session(rc.cfg, graph, dds_opts, "rivermap_flight", rc.input.reader().start_time_ns(),
                                     rc.out_dir, feed, r, run_status, output_status);
      !st) {
    return fail("run", st);
  }
  return finish_run("run", rc.out_dir, ReportSource{rc.input_path, &rc.input.reader().recovery()}, r, run_status,
                    output_status, rc.timing_path);
}

}  // namespace

int cmd_run(const std::vector<std::string>& args) {
  std::string input_path;
  std::string out_dir = "./rivermap-out";
  std::string config_path;
  std::string timing_path;
  double speed = 0.0;
  bool realtime = false;
  bool use_dds = true;
  bool products = true;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    auto value = [&](const char* name) -> const std::string* {
      if (i + 1 >= args.size()) {
        std::fprintf(stderr, "rivermap run: %s needs a value\n", name);
        return nullptr;
      }
      return &args[++i];
    };
    if (a == "--help" || a == "-h") {
      std::fputs(kRunHelp, stdout);
      return kExitOk;
    } else if (a == "--out") {
      const std::string* v = value("--out");
      if (v == nullptr) return kExitUsage;
      out_dir = *v;
    } else if (a == "--config") {
      const std::string* v = value("--config");
      if (v == nullptr) return kExitUsage;
      config_path = *v;
    } else if (a == "--speed") {
      const std::string* v = value("--speed");
      if (v == nullptr) return kExitUsage;
      char* end = nullptr;
      speed = std::strtod(v->c_str(), &end);
      if (end == v->c_str() || *end != '\0' || !(speed > 0.0) || !std::isfinite(speed)) {
        std::fprintf(stderr, "rivermap run: --speed wants a number > 0, got '%s'\n", v->c_str());
        return kExitUsage;
      }
    } else if (a == "--realtime") {
      realtime = true;
    } else if (a == "--timing") {
      const std::string* v = value("--timing");
      if (v == nullptr) return kExitUsage;
      timing_path = *v;
    } else if (a == "--no-dds") {
      use_dds = false;
    } else if (a == "--insn-markers") {
      runtime::InsnMarkers::enable();
    } else if (a == "--no-products") {
      products = false;
    } else if (!a.empty() && a[0] == '-') {
      std::fprintf(stderr, "rivermap run: unknown option '%s'\n%s", a.c_str(), kRunHelp);
      return kExitUsage;
    } else if (input_path.empty()) {
      input_path = a;
    } else {
      std::fprintf(stderr, "rivermap run: one input file only (got '%s' and '%s')\n", input_path.c_str(), a.c_str());
      return kExitUsage;
    }
  }
  const bool tty = stderr_is_terminal();
  // Usage errors before any work (the default mission may have to be generated).
  if (realtime && !use_dds) {
    std::fprintf(stderr, "rivermap run: --realtime runs the modules over DDS; it cannot take --no-dds\n");
    return kExitUsage;
  }
  if (!timing_path.empty() && !realtime) {
    std::fprintf(stderr,
                 "rivermap run: --timing needs --realtime (the deterministic replay does not run on the mission "
                 "clock, so it has no latency to time)\n");
    return kExitUsage;
  }
  if (realtime && speed > 0.0) {
    std::fprintf(stderr, "rivermap run: --realtime runs at 1x; it cannot take --speed\n");
    return kExitUsage;
  }

  Result<config::Config> cfg = config_path.empty() ? Result<config::Config>(config::Config::empty())
                                                   : config::Config::load_file(config_path);
  if (!cfg) return fail("run", cfg.status());
  std::vector<std::unique_ptr<runtime::Module>> graph = modules::make_module_graph();
  if (Status st = select_modules(*cfg, graph); !st) return fail("run", st);

  if (input_path.empty()) {
    Result<std::string> p = default_mission_path(true);
    if (!p) return fail("run", p.status());
    input_path = *p;
  }
  record::McapInput input;
  if (Status st = input.open(input_path); !st) {
    return fail("run", Status(st.code(), input_path + ": " + st.message()));
  }
  const mcap::RecoveryReport& rec = input.reader().recovery();
  if (rec.truncated || rec.chunks_lost > 0) {
    std::fprintf(stderr, "rivermap run: warning: %s is damaged: %s; replaying the %llu readable messages\n",
                 input_path.c_str(), rec.detail.c_str(),
                 static_cast<unsigned long long>(input.reader().readable_message_count()));
  }
  for (const std::string& s : input.skipped_channels()) {
    std::fprintf(stderr, "rivermap run: skipping channel %s\n", s.c_str());
  }

  Result<dds::DdsOptions> dds_opts = dds::options_from_config(*cfg);
  if (!dds_opts) return fail("run", dds_opts.status());

  if (Status st = make_dirs(out_dir); !st) return fail("run", st);
  RunContext rc{*cfg, input, input_path, out_dir, tty, timing_path};
  const int code = realtime ? run_flight(rc, graph, *dds_opts) : run_replay(rc, graph, use_dds ? &*dds_opts : nullptr, speed);
  if (code != kExitOk || !products) return code;
  return write_products_step("run", out_dir, input_path, true, true);
}

}  // namespace rivermap::cli
