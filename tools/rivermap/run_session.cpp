#include "tools/rivermap/run_session.hpp"

#include <algorithm>
#include <cstdio>
#include <fstream>
#include <mutex>

#include "platform/flight/flight_runtime.hpp"
#include "platform/record/recording.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {

// Let the last inputs and one more health period through before stopping.
constexpr TimeNs kFlightDrainNs = 1500 * kNsPerMs;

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

void DigestSink::on_output(const msgs::TopicInfo& topic, const void*, std::span<const std::byte> cdr) {
  sha_.update(topic.name.data(), topic.name.size());
  const std::uint64_t n = cdr.size();
  sha_.update(&n, sizeof(n));
  sha_.update(cdr);
  ++counts_[static_cast<std::size_t>(topic.id)];
}

int finish_run(const char* command, const std::string& out_dir, const ReportSource& source, const RunReport& r,
               Status run_status, Status output_status) {
  const mcap::RecoveryReport none{};
  const mcap::RecoveryReport& rec = source.recovery != nullptr ? *source.recovery : none;
  std::uint64_t deadline_misses = 0;
  std::string json = "{\n";
  json += "  \"mode\": \"" + r.mode + "\",\n";
  json += "  \"deterministic\": " + std::string(r.deterministic ? "true" : "false") + ",\n";
  json += "  \"input\": \"" + json_escape(source.label) + "\",\n";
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
            ", \"memory_budget_bytes\": " + std::to_string(h.memory_budget_bytes) +
            ", \"cpu_total_ns\": " + std::to_string(h.cpu_total_ns) + ", \"cpu_max_ns\": " + std::to_string(h.cpu_max_ns) +
            "}";
  }
  json += "\n  ],\n  \"notes\": [";
  for (std::size_t i = 0; i < r.notes.size(); ++i) {
    json += std::string(i == 0 ? "" : ", ") + "\"" + json_escape(r.notes[i]) + "\"";
  }
  json += "],\n  \"deadline_misses\": " + std::to_string(deadline_misses) + ",\n";
  json += "  \"digest\": \"" + r.digest + "\"\n}\n";
  const std::string summary_path = out_dir + "/summary.json";
  std::ofstream summary(summary_path, std::ios::binary | std::ios::trunc);
  summary << json;
  summary.close();
  if (!summary) return fail(command, Status(ErrorCode::kIo, "cannot write " + summary_path));

  std::printf("input:    %s\n", source.label.c_str());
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
              out_dir.c_str());
  std::printf("digest: %s\n", r.digest.c_str());
  std::fflush(stdout);

  if (!run_status) return fail(command, Status(run_status.code(), source.label + ": " + run_status.message()));
  if (!output_status) return fail(command, output_status);
  if (rec.truncated || rec.chunks_lost > 0) {
    // The readable part was replayed, but the run is not a full mission.
    return fail(command, Status(rec.truncated ? ErrorCode::kTruncated : ErrorCode::kCorrupt,
                                source.label + ": replayed only the readable part: " + rec.detail));
  }
  return kExitOk;
}

RecordingFeed::RecordingFeed(record::McapInput& input, bool show_progress, std::vector<msgs::TopicId> only)
    : input_(input), show_progress_(show_progress), only_(std::move(only)) {}

RecordingFeed::~RecordingFeed() {
  for (std::size_t i = 0; i < scratch_.size(); ++i) {
    if (scratch_[i] != nullptr) msgs::all_topics()[i].codec->destroy(scratch_[i]);
  }
}

Status RecordingFeed::prepare(dds::Participant& participant, const std::vector<msgs::TopicId>& inputs) {
  for (msgs::TopicId id : only_.empty() ? inputs : only_) {
    if (scratch_[static_cast<std::size_t>(id)] != nullptr) continue;
    const msgs::TopicCodec& codec = *msgs::topic_info(id).codec;
    scratch_[static_cast<std::size_t>(id)] = codec.create();
    codec.reserve(scratch_[static_cast<std::size_t>(id)]);
    if (Status st = participant.ensure_writer(id); !st) return st;
  }
  return Status::ok();
}

Status RecordingFeed::pump(dds::Participant& participant, const SteadyClock& clock, RunReport& r) {
  const TimeNs t0 = input_.reader().start_time_ns();
  const TimeNs span_ns = input_.reader().end_time_ns() - t0;
  runtime::InputSource::Item item{};
  TimeNs next_progress = 0;
  Status run_status;
  while (!stop_.load() && input_.next(item)) {
    void* msg = scratch_[static_cast<std::size_t>(item.topic)];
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
    if (show_progress_ && span_ns > 0 && clock.now_ns() >= next_progress) {
      std::fprintf(stderr, "\rreplay %5.1f / %5.1f s", static_cast<double>(clock.now_ns() - t0) / 1e9,
                   static_cast<double>(span_ns) / 1e9);
      next_progress = clock.now_ns() + kNsPerSecond;
    }
  }
  if (Status st = input_.status(); !st) run_status = st;
  if (show_progress_) std::fputs("\n", stderr);
  return run_status;
}

Status run_flight_session(const config::Config& cfg, std::vector<std::unique_ptr<runtime::Module>>& graph,
                          dds::DdsOptions dds_opts, const char* participant_name, TimeNs mission_start_ns,
                          const std::string& out_dir, FlightFeed& feed, RunReport& r, Status& run_status,
                          Status& output_status) {
  dds_opts.participant_name = participant_name;
  Result<std::unique_ptr<dds::Participant>> p = dds::Participant::create(dds_opts);
  if (!p) return p.status();
  dds::Participant& participant = **p;
  const SteadyClock clock(mission_start_ns);
  flight::FlightRuntime rt(cfg, participant, clock);
  for (auto& m : graph) rt.add_module(*m);
  if (Status st = rt.configure(); !st) return st;
  if (Status st = cfg.check_unclaimed(); !st) return st;

  record::TopicWriter out_writer;
  const std::string out_mcap = out_dir + "/outputs.mcap";
  if (Status st = out_writer.open(out_mcap, mcap::WriterOptions{}); !st) {
    return Status(st.code(), out_mcap + ": " + st.message());
  }
  // Outputs, recorded and digested as they arrive from DDS.
  std::mutex out_mutex;
  DigestSink digest;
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
    if (!st) return st;
    out_readers.push_back(reader);
  }

  // The feed publishes every topic a module consumes and none produces.
  std::vector<msgs::TopicId> inputs;
  for (msgs::TopicId id : rt.consumed_topics()) {
    if (std::find(produced.begin(), produced.end(), id) == produced.end()) inputs.push_back(id);
  }
  if (Status st = feed.prepare(participant, inputs); !st) return st;
  r.deterministic = false;
  if (Status st = rt.start(); !st) return st;
  if (Status st = feed.pump(participant, clock, r); !st && run_status.is_ok()) run_status = st;
  clock.sleep_until(clock.now_ns() + kFlightDrainNs);
  rt.stop();
  for (std::uint32_t id : out_readers) {
    Status st = participant.unsubscribe(id);
    if (!st && output_status.is_ok()) output_status = st;
  }
  if (Status st = out_writer.close(); !st && output_status.is_ok()) output_status = st;

  r.outputs = outputs;
  r.mission_start_ns = mission_start_ns;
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
  return Status::ok();
}

}  // namespace rivermap::cli
