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
#include <string>
#include <vector>

#include "modules/registry.hpp"
#include "platform/clock/clock.hpp"
#include "platform/core/sha256.hpp"
#include "platform/dds/dds.hpp"
#include "platform/flight/flight_runtime.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/replay_scheduler.hpp"
#include "tools/rivermap/cli.hpp"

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
  --config FILE    YAML config (module sections, `dds`); default: all defaults
  --speed N        pace the deterministic replay at N x real time (default: as
                   fast as possible)
  --realtime       flight mode at 1x: every module on its thread of the static
                   thread table, inputs played onto DDS at their recorded times,
                   outputs recorded from DDS (not deterministic: the digest then
                   depends on thread timing)
  --no-dds         do not publish outputs on DDS
  --help           this text
)";

// SHA-256 over every output in delivery order: topic name, length, CDR bytes.
class DigestSink final : public runtime::OutputSink {
 public:
  void on_output(const msgs::TopicInfo& topic, const void*, std::span<const std::byte> cdr) override {
    sha_.update(topic.name.data(), topic.name.size());
    const std::uint64_t n = cdr.size();
    sha_.update(&n, sizeof(n));
    sha_.update(cdr);
    ++counts_[static_cast<std::size_t>(topic.id)];
  }
  std::string hex() { return Sha256::hex(sha_.finish()); }
  const std::array<std::uint64_t, msgs::kTopicCount>& counts() const { return counts_; }

 private:
  Sha256 sha_;
  std::array<std::uint64_t, msgs::kTopicCount> counts_{};
};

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


const char* state_name(msg::ModuleState s) {
  switch (s) {
    case msg::MODULE_STATE_UNCONFIGURED: return "unconfigured";
    case msg::MODULE_STATE_RUNNING: return "running";
    case msg::MODULE_STATE_DEGRADED: return "degraded";
    case msg::MODULE_STATE_FAILED: return "failed";
    case msg::MODULE_STATE_STOPPED: return "stopped";
  }
  return "unknown";
}

}  // namespace

namespace {

constexpr TimeNs kFlightDrainNs = 1500 * kNsPerMs;

struct RunContext {
  const config::Config& cfg;
  record::McapInput& input;
  const std::string& input_path;
  const std::string& out_dir;
  bool tty;
};

struct ModuleReport {
  std::string name;
  runtime::HealthState health;
};

// What both modes report: summary.json, the printed summary, the exit code.
struct RunReport {
  std::string mode;  // "replay" or "realtime"
  bool deterministic = true;
  std::uint64_t inputs_delivered = 0, inputs_skipped = 0, inputs_corrupt = 0, outputs = 0, steps = 0, dropped = 0;
  TimeNs mission_start_ns = 0, mission_end_ns = 0;
  std::array<std::uint64_t, msgs::kTopicCount> output_counts{};
  std::vector<ModuleReport> modules;
  std::vector<std::string> notes;
  std::string digest;
};

int finish_run(const RunContext& rc, const RunReport& r, Status run_status, Status output_status) {
  const mcap::RecoveryReport& rec = rc.input.reader().recovery();
  std::uint64_t deadline_misses = 0;
  std::string json = "{\n";
  json += "  \"mode\": \"" + r.mode + "\",\n";
  json += "  \"deterministic\": " + std::string(r.deterministic ? "true" : "false") + ",\n";
  json += "  \"input\": \"" + json_escape(rc.input_path) + "\",\n";
  json += "  \"input_truncated\": " + std::string(rec.truncated ? "true" : "false") + ",\n";
  json += "  \"input_chunks_lost\": " + std::to_string(rec.chunks_lost) + ",\n";
  json += "  \"inputs_delivered\": " + std::to_string(r.inputs_delivered) + ",\n";
  json += "  \"inputs_skipped\": " + std::to_string(r.inputs_skipped) + ",\n";
  json += "  \"inputs_corrupt\": " + std::to_string(r.inputs_corrupt) + ",\n";
  json += "  \"outputs\": " + std::to_string(r.outputs) + ",\n";
  json += "  \"steps\": " + std::to_string(r.steps) + ",\n";
  json += "  \"dropped\": " + std::to_string(r.dropped) + ",\n";
  json += "  \"mission_start_ns\": " + std::to_string(r.mission_start_ns) + ",\n";
  json += "  \"mission_end_ns\": " + std::to_string(r.mission_end_ns) + ",\n";
  json += "  \"output_topics\": {";
  bool first = true;
  for (const msgs::TopicInfo& t : msgs::all_topics()) {
    const std::uint64_t n = r.output_counts[static_cast<std::size_t>(t.id)];
    if (n == 0) continue;
    json += std::string(first ? "" : ",") + "\n    \"" + std::string(t.name) + "\": " + std::to_string(n);
    first = false;
  }
  json += "\n  },\n  \"modules\": [";
  for (std::size_t i = 0; i < r.modules.size(); ++i) {
    const runtime::HealthState& h = r.modules[i].health;
    deadline_misses += h.deadline_misses;
    json += std::string(i == 0 ? "" : ",") + "\n    {\"name\": \"" + r.modules[i].name + "\", \"state\": \"" +
            state_name(h.state) + "\", \"steps\": " + std::to_string(h.steps) +
            ", \"deadline_misses\": " + std::to_string(h.deadline_misses) +
            ", \"faults\": " + std::to_string(h.fault_count) + ", \"last_fault\": \"" + json_escape(h.fault_text) +
            "\", \"dropped\": " + std::to_string(h.dropped_messages) +
            ", \"memory_used_bytes\": " + std::to_string(h.memory_used_bytes) +
            ", \"memory_budget_bytes\": " + std::to_string(h.memory_budget_bytes) + "}";
  }
  json += "\n  ],\n  \"notes\": [";
  for (std::size_t i = 0; i < r.notes.size(); ++i) {
    json += std::string(i == 0 ? "" : ", ") + "\"" + json_escape(r.notes[i]) + "\"";
  }
  json += "],\n  \"deadline_misses\": " + std::to_string(deadline_misses) + ",\n";
  json += "  \"digest\": \"" + r.digest + "\"\n}\n";
  const std::string summary_path = rc.out_dir + "/summary.json";
  std::ofstream summary(summary_path, std::ios::binary | std::ios::trunc);
  summary << json;
  summary.close();
  if (!summary) return fail("run", Status(ErrorCode::kIo, "cannot write " + summary_path));

  std::printf("input:    %s\n", rc.input_path.c_str());
  std::printf("mode:     %s%s\n", r.mode.c_str(), r.deterministic ? " (deterministic)" : " (not deterministic)");
  std::printf("messages: %llu delivered, %llu skipped, %llu corrupt\n",
              static_cast<unsigned long long>(r.inputs_delivered), static_cast<unsigned long long>(r.inputs_skipped),
              static_cast<unsigned long long>(r.inputs_corrupt));
  std::printf("mission:  %.3f s\n", static_cast<double>(r.mission_end_ns - r.mission_start_ns) / 1e9);
  for (const ModuleReport& m : r.modules) {
    const runtime::HealthState& h = m.health;
    std::printf("module:   %-20s %-9s steps %llu misses %llu faults %u%s%s\n", m.name.c_str(), state_name(h.state),
                static_cast<unsigned long long>(h.steps), static_cast<unsigned long long>(h.deadline_misses),
                h.fault_count, h.fault_count > 0 ? " last: " : "", h.fault_text);
  }
  for (const std::string& n : r.notes) std::printf("note:     %s\n", n.c_str());
  std::printf("outputs:  %llu messages -> %s/outputs.mcap\n", static_cast<unsigned long long>(r.outputs),
              rc.out_dir.c_str());
  std::printf("digest: %s\n", r.digest.c_str());
  std::fflush(stdout);

  if (!run_status) return fail("run", Status(run_status.code(), rc.input_path + ": " + run_status.message()));
  if (!output_status) return fail("run", output_status);
  if (rec.truncated || rec.chunks_lost > 0) {
    // The readable part was replayed, but the run is not a full mission.
    return fail("run", Status(rec.truncated ? ErrorCode::kTruncated : ErrorCode::kCorrupt,
                              rc.input_path + ": replayed only the readable part: " + rec.detail));
  }
  return kExitOk;
}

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
    r.modules.push_back({std::string(graph[i]->spec().name), scheduler.health(i)});
  }
  if (mirror && mirror->failures() > 0) r.notes.push_back(std::to_string(mirror->failures()) + " DDS publish failures");
  r.digest = digest.hex();
  return finish_run(rc, r, run_status, output_status);
}

// Flight mode at 1x: modules on their threads over DDS; the recording is
// played onto DDS at its log times on the mission clock, which starts at the
// recording's first log time so recorded stamps and the clock agree.
int run_flight(const RunContext& rc, std::vector<std::unique_ptr<runtime::Module>>& graph,
               dds::DdsOptions dds_opts) {
  dds_opts.participant_name = "rivermap_flight";
  Result<std::unique_ptr<dds::Participant>> p = dds::Participant::create(dds_opts);
  if (!p) return fail("run", p.status());
  dds::Participant& participant = **p;
  const SteadyClock clock(rc.input.reader().start_time_ns());
  flight::FlightRuntime rt(rc.cfg, participant, clock);
  for (auto& m : graph) rt.add_module(*m);
  if (Status st = rt.configure(); !st) return fail("run", st);
  if (Status st = rc.cfg.check_unclaimed(); !st) return fail("run", st);

  record::TopicWriter out_writer;
  const std::string out_mcap = rc.out_dir + "/outputs.mcap";
  if (Status st = out_writer.open(out_mcap, mcap::WriterOptions{}); !st) {
    return fail("run", Status(st.code(), out_mcap + ": " + st.message()));
  }
  // Outputs, recorded and digested as they arrive from DDS.
  std::mutex out_mutex;
  DigestSink digest;
  Status output_status;
  std::uint64_t outputs = 0;
  std::size_t max_size = 0;
  for (const msgs::TopicInfo& t : msgs::all_topics()) max_size = std::max(max_size, t.codec->max_serialized_size());
  std::vector<std::byte> out_buf(max_size);
  std::vector<msgs::TopicId> produced = rt.produced_topics();
  produced.push_back(msgs::TopicId::health);
  std::vector<std::uint32_t> out_readers;
  for (msgs::TopicId id : produced) {
    const msgs::TopicInfo& info = msgs::topic_info(id);
    std::uint32_t reader = 0;
    Status st = participant.subscribe(id, [&, &info = info](const void* m) {
      std::lock_guard<std::mutex> lock(out_mutex);
      Result<std::size_t> n = info.codec->serialize(m, out_buf);
      if (!n) {
        if (output_status.is_ok()) output_status = n.status();
        return;
      }
      const std::span<const std::byte> cdr(out_buf.data(), *n);
      const TimeNs t = info.codec->timestamp(m);
      Status ws = out_writer.write_cdr(info, cdr, t, t);
      if (!ws && output_status.is_ok()) output_status = ws;
      digest.on_output(info, m, cdr);
      ++outputs;
    }, &reader);
    if (!st) return fail("run", st);
    out_readers.push_back(reader);
  }

  // The player: every recorded topic a module consumes and none produces.
  std::array<void*, msgs::kTopicCount> scratch{};
  const std::vector<msgs::TopicId> consumed = rt.consumed_topics();
  for (msgs::TopicId id : consumed) {
    if (std::find(produced.begin(), produced.end(), id) != produced.end()) continue;
    const msgs::TopicCodec& codec = *msgs::topic_info(id).codec;
    scratch[static_cast<std::size_t>(id)] = codec.create();
    codec.reserve(scratch[static_cast<std::size_t>(id)]);
    if (Status st = participant.ensure_writer(id); !st) return fail("run", st);
  }
  RunReport r;
  r.mode = "realtime";
  r.deterministic = false;
  if (Status st = rt.start(); !st) return fail("run", st);
  runtime::InputSource::Item item{};
  TimeNs next_progress = 0;
  Status run_status;
  while (rc.input.next(item)) {
    void* msg = scratch[static_cast<std::size_t>(item.topic)];
    if (msg == nullptr) {
      ++r.inputs_skipped;
      continue;
    }
    const msgs::TopicInfo& info = msgs::topic_info(item.topic);
    if (Status st = info.codec->deserialize(item.cdr, msg); !st) {
      ++r.inputs_corrupt;
      if (run_status.is_ok()) run_status = Status(st.code(), std::string(info.name) + ": " + st.message());
      continue;
    }
    clock.sleep_until(item.log_time_ns);
    if (Status st = participant.publish(item.topic, msg); !st && run_status.is_ok()) run_status = st;
    ++r.inputs_delivered;
    if (clock.now_ns() >= next_progress) {
      progress_line(rc, clock.now_ns());
      next_progress = clock.now_ns() + kNsPerSecond;
    }
  }
  if (Status st = rc.input.status(); !st) run_status = st;
  if (rc.tty) std::fputs("\n", stderr);
  // Let the last inputs and one more health period through.
  clock.sleep_until(clock.now_ns() + kFlightDrainNs);
  rt.stop();
  for (std::uint32_t id : out_readers) {
    Status st = participant.unsubscribe(id);
    if (!st && output_status.is_ok()) output_status = st;
  }
  for (std::size_t i = 0; i < scratch.size(); ++i) {
    if (scratch[i] != nullptr) msgs::all_topics()[i].codec->destroy(scratch[i]);
  }
  if (Status st = out_writer.close(); !st && output_status.is_ok()) output_status = st;

  r.outputs = outputs;
  r.mission_start_ns = rc.input.reader().start_time_ns();
  r.mission_end_ns = clock.now_ns();
  r.output_counts = digest.counts();
  for (std::size_t i = 0; i < rt.module_count(); ++i) {
    runtime::HealthState h = rt.health(i);
    r.steps += h.steps;
    r.dropped += h.dropped_messages;
    r.modules.push_back({std::string(graph[i]->spec().name), h});
  }
  r.notes = rt.notes();
  r.digest = digest.hex();
  return finish_run(rc, r, run_status, output_status);
}

}  // namespace

int cmd_run(const std::vector<std::string>& args) {
  std::string input_path;
  std::string out_dir = "./rivermap-out";
  std::string config_path;
  double speed = 0.0;
  bool realtime = false;
  bool use_dds = true;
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
    } else if (a == "--no-dds") {
      use_dds = false;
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
  if (realtime && speed > 0.0) {
    std::fprintf(stderr, "rivermap run: --realtime runs at 1x; it cannot take --speed\n");
    return kExitUsage;
  }

  Result<config::Config> cfg = config_path.empty() ? Result<config::Config>(config::Config::empty())
                                                   : config::Config::load_file(config_path);
  if (!cfg) return fail("run", cfg.status());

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

  std::vector<std::unique_ptr<runtime::Module>> graph = modules::make_module_graph();
  if (Status st = make_dirs(out_dir); !st) return fail("run", st);
  RunContext rc{*cfg, input, input_path, out_dir, tty};
  if (realtime) return run_flight(rc, graph, *dds_opts);
  return run_replay(rc, graph, use_dds ? &*dds_opts : nullptr, speed);
}

}  // namespace rivermap::cli
