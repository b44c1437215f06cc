// rivermap run: replay a recording through the module graph.
#include <array>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include "modules/registry.hpp"
#include "platform/clock/clock.hpp"
#include "platform/core/sha256.hpp"
#include "platform/dds/dds.hpp"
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
  --speed N        pace the replay at N x real time (default: as fast as possible)
  --realtime       pace at 1x real time (same as --speed 1)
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

std::string json_escape(std::string_view s) {
  std::string out;
  for (char c : s) {
    if (c == '"' || c == '\\') {
      out.push_back('\\');
      out.push_back(c);
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char buf[8];
      std::snprintf(buf, sizeof(buf), "\\u%04x", c);
      out += buf;
    } else {
      out.push_back(c);
    }
  }
  return out;
}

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

int cmd_run(const std::vector<std::string>& args) {
  std::string input_path;
  std::string out_dir = "./rivermap-out";
  std::string config_path;
  double speed = 0.0;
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
      speed = 1.0;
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
  runtime::ReplayScheduler scheduler(*cfg);
  for (auto& m : graph) scheduler.add_module(*m);

  if (Status st = make_dirs(out_dir); !st) return fail("run", st);
  record::TopicWriter out_writer;
  const std::string out_mcap = out_dir + "/outputs.mcap";
  if (Status st = out_writer.open(out_mcap, mcap::WriterOptions{}); !st) {
    return fail("run", Status(st.code(), out_mcap + ": " + st.message()));
  }
  record::RecorderSink recorder(out_writer);
  DigestSink digest;
  scheduler.add_sink(recorder);
  scheduler.add_sink(digest);
  std::unique_ptr<dds::Participant> participant;
  std::unique_ptr<DdsMirrorSink> mirror;
  if (use_dds) {
    dds_opts->participant_name = "rivermap_run";
    Result<std::unique_ptr<dds::Participant>> p = dds::Participant::create(*dds_opts);
    if (!p) return fail("run", p.status());
    participant = std::move(*p);
    mirror = std::make_unique<DdsMirrorSink>(*participant);
    scheduler.add_sink(*mirror);
  }

  if (Status st = scheduler.configure(); !st) return fail("run", st);
  if (Status st = cfg->check_unclaimed(); !st) return fail("run", st);

  const TimeNs span_ns = input.reader().end_time_ns() - input.reader().start_time_ns();
  const TimeNs t0 = input.reader().start_time_ns();
  auto progress = [&](TimeNs now) {
    if (!tty || span_ns == 0) return;
    std::fprintf(stderr, "\rreplay %5.1f / %5.1f s", static_cast<double>(now - t0) / 1e9,
                 static_cast<double>(span_ns) / 1e9);
  };
  PacedInput paced(input, speed > 0.0 ? speed : 1.0);
  runtime::InputSource& source = speed > 0.0 ? static_cast<runtime::InputSource&>(paced) : input;
  const Status run_status = scheduler.run(source, progress);
  if (tty) std::fputs("\n", stderr);
  scheduler.stop();
  const Status close_status = out_writer.close();
  const std::string digest_hex = digest.hex();

  // summary.json
  const runtime::ReplayStats& s = scheduler.stats();
  std::string json = "{\n";
  json += "  \"input\": \"" + json_escape(input_path) + "\",\n";
  json += "  \"input_truncated\": " + std::string(rec.truncated ? "true" : "false") + ",\n";
  json += "  \"input_chunks_lost\": " + std::to_string(rec.chunks_lost) + ",\n";
  json += "  \"inputs_delivered\": " + std::to_string(s.inputs_delivered) + ",\n";
  json += "  \"inputs_skipped\": " + std::to_string(s.inputs_skipped) + ",\n";
  json += "  \"inputs_corrupt\": " + std::to_string(s.inputs_corrupt) + ",\n";
  json += "  \"outputs\": " + std::to_string(s.outputs) + ",\n";
  json += "  \"steps\": " + std::to_string(s.steps) + ",\n";
  json += "  \"dropped\": " + std::to_string(s.dropped) + ",\n";
  json += "  \"mission_start_ns\": " + std::to_string(s.first_time_ns) + ",\n";
  json += "  \"mission_end_ns\": " + std::to_string(s.last_time_ns) + ",\n";
  json += "  \"output_topics\": {";
  bool first = true;
  for (const msgs::TopicInfo& t : msgs::all_topics()) {
    const std::uint64_t n = digest.counts()[static_cast<std::size_t>(t.id)];
    if (n == 0) continue;
    json += std::string(first ? "" : ",") + "\n    \"" + std::string(t.name) + "\": " + std::to_string(n);
    first = false;
  }
  json += "\n  },\n  \"modules\": [";
  std::uint64_t deadline_misses = 0;
  for (std::size_t i = 0; i < scheduler.module_count(); ++i) {
    const runtime::HealthState& h = scheduler.health(i);
    deadline_misses += h.deadline_misses;
    json += std::string(i == 0 ? "" : ",") + "\n    {\"name\": \"" + std::string(graph[i]->spec().name) +
            "\", \"state\": \"" + state_name(h.state) + "\", \"steps\": " + std::to_string(h.steps) +
            ", \"faults\": " + std::to_string(h.fault_count) + ", \"last_fault\": \"" + json_escape(h.fault_text) +
            "\", \"dropped\": " + std::to_string(h.dropped_messages) +
            ", \"memory_used_bytes\": " + std::to_string(h.memory_used_bytes) +
            ", \"memory_budget_bytes\": " + std::to_string(h.memory_budget_bytes) + "}";
  }
  json += "\n  ],\n  \"deadline_misses\": " + std::to_string(deadline_misses) + ",\n";
  json += "  \"digest\": \"" + digest_hex + "\"\n}\n";
  const std::string summary_path = out_dir + "/summary.json";
  std::ofstream summary(summary_path, std::ios::binary | std::ios::trunc);
  summary << json;
  summary.close();
  if (!summary) return fail("run", Status(ErrorCode::kIo, "cannot write " + summary_path));

  std::printf("input:    %s\n", input_path.c_str());
  std::printf("messages: %llu delivered, %llu skipped, %llu corrupt\n",
              static_cast<unsigned long long>(s.inputs_delivered), static_cast<unsigned long long>(s.inputs_skipped),
              static_cast<unsigned long long>(s.inputs_corrupt));
  std::printf("mission:  %.3f s\n", static_cast<double>(s.last_time_ns - s.first_time_ns) / 1e9);
  for (std::size_t i = 0; i < scheduler.module_count(); ++i) {
    const runtime::HealthState& h = scheduler.health(i);
    std::printf("module:   %-20s %-9s steps %llu faults %u%s%s\n", std::string(graph[i]->spec().name).c_str(),
                state_name(h.state), static_cast<unsigned long long>(h.steps), h.fault_count,
                h.fault_count > 0 ? " last: " : "", h.fault_text);
  }
  std::printf("outputs:  %llu messages -> %s\n", static_cast<unsigned long long>(s.outputs), out_mcap.c_str());
  if (mirror && mirror->failures() > 0) {
    std::printf("dds:      %llu publish failures\n", static_cast<unsigned long long>(mirror->failures()));
  }
  std::printf("digest: %s\n", digest_hex.c_str());
  std::fflush(stdout);

  if (!run_status) return fail("run", Status(run_status.code(), input_path + ": " + run_status.message()));
  if (!recorder.status()) return fail("run", recorder.status());
  if (!close_status) return fail("run", close_status);
  if (rec.truncated || rec.chunks_lost > 0) {
    // The readable part was replayed, but the run is not a full mission.
    return fail("run", Status(rec.truncated ? ErrorCode::kTruncated : ErrorCode::kCorrupt,
                              input_path + ": replayed only the readable part: " + rec.detail));
  }
  return kExitOk;
}

}  // namespace rivermap::cli
