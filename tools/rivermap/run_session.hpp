// What `rivermap run` (replay and --realtime) and `rivermap fly` share: the
// run report (summary.json and the printed summary), the output digest, and
// the flight session that runs the module graph on its threads over DDS while
// a feed (a recording's player, or the drivers) publishes the inputs.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "idl/topics.hpp"
#include "platform/clock/clock.hpp"
#include "platform/config/config.hpp"
#include "platform/core/sha256.hpp"
#include "platform/dds/dds.hpp"
#include "platform/flight/flight_runtime.hpp"
#include "platform/mcap/mcap.hpp"
#include "platform/record/read_ahead.hpp"
#include "platform/record/recording.hpp"
#include "platform/runtime/health_state.hpp"
#include "platform/runtime/module.hpp"
#include "platform/runtime/replay_scheduler.hpp"

namespace rivermap::cli {

// SHA-256 over every output in delivery order: topic name, length, CDR bytes.
class DigestSink final : public runtime::OutputSink {
 public:
  void on_output(const msgs::TopicInfo& topic, const void*, std::span<const std::byte> cdr) override;
  std::string hex() { return Sha256::hex(sha_.finish()); }
  const std::array<std::uint64_t, msgs::kTopicCount>& counts() const { return counts_; }

 private:
  Sha256 sha_;
  std::array<std::uint64_t, msgs::kTopicCount> counts_{};
};

struct ModuleReport {
  std::string name;
  runtime::HealthState health;
  bool has_timing = false;       // flight mode: the runtime timed its steps and outputs
  flight::ModuleTiming timing;
};

// The whole process over a flight session: every thread (the modules', the
// DDS middleware's, the feed's and the recorder's).
struct ProcessTiming {
  bool measured = false;
  double cpu_s = 0.0;            // user + system CPU time during the session
  double wall_s = 0.0;
  double timed_s = 0.0;          // mission time from the clock's start to the last input: the modules' timed span
  std::uint64_t peak_rss_bytes = 0;
};

// What every mode reports.
struct RunReport {
  std::string mode;  // "replay", "realtime" or "fly"
  bool deterministic = true;
  std::uint64_t inputs_delivered = 0, inputs_skipped = 0, inputs_corrupt = 0, outputs = 0, steps = 0, dropped = 0;
  TimeNs mission_start_ns = 0, mission_end_ns = 0;
  std::array<std::uint64_t, msgs::kTopicCount> output_counts{};
  std::vector<ModuleReport> modules;
  std::vector<std::string> notes;
  std::string digest;
  ProcessTiming process;
  // How late each input reached DDS after its recorded log time (a
  // recording's player; empty for the drivers of `fly`).
  runtime::LatencyHistogram feed_lateness;
};

// The timing report of a flight session as a JSON object (summary.json
// "timing", and `rivermap run --realtime --timing OUT.json`): per module its
// thread, steps, deadline misses, cycle time and per output topic the
// latency from capture to publish (p50 / p99 / max, ns), CPU time per
// mission-second and memory against budget; then the player's lateness
// (feed_lateness_ns) and the process totals.
std::string timing_json(const RunReport& r, const std::string& indent);

// Where the inputs came from, for the summary.
struct ReportSource {
  std::string label;                                // the recording's path, or the fly config
  const mcap::RecoveryReport* recovery = nullptr;   // the recording's damage, if any
};

// Writes out_dir/summary.json, prints the summary, returns the exit code
// (run_status and output_status failures, then a damaged recording).
// timing_path: where to write timing_json too (empty: nowhere).
int finish_run(const char* command, const std::string& out_dir, const ReportSource& source, const RunReport& r,
               Status run_status, Status output_status, const std::string& timing_path = {});

// Feeds a flight session: publishes inputs onto DDS on the mission clock.
class FlightFeed {
 public:
  virtual ~FlightFeed() = default;
  // Called once the graph is configured, with the topics its modules consume
  // (minus those they produce): create the DDS writers here.
  virtual Status prepare(dds::Participant& participant, const std::vector<msgs::TopicId>& inputs) = 0;
  // Publishes until the feed is done; counts into r.inputs_*. A failure here
  // fails the run after the session has stopped cleanly.
  virtual Status pump(dds::Participant& participant, const SteadyClock& clock, RunReport& r) = 0;
};

// Plays a recording onto DDS at its log times on the session clock (which
// should start at the recording's first log time, so that recorded stamps
// and the clock agree). `only`: the topics to play (empty: every input of the
// graph); other channels are counted as skipped.
class RecordingFeed final : public FlightFeed {
 public:
  RecordingFeed(record::McapInput& input, bool show_progress, std::vector<msgs::TopicId> only = {});
  ~RecordingFeed() override;
  RecordingFeed(const RecordingFeed&) = delete;
  RecordingFeed& operator=(const RecordingFeed&) = delete;
  Status prepare(dds::Participant& participant, const std::vector<msgs::TopicId>& inputs) override;
  Status pump(dds::Participant& participant, const SteadyClock& clock, RunReport& r) override;
  // Makes pump return at its next message (any thread).
  void request_stop() { stop_.store(true); }

 private:
  record::McapInput& input_;
  bool show_progress_;
  std::vector<msgs::TopicId> only_;
  std::array<void*, msgs::kTopicCount> scratch_{};
  std::unique_ptr<record::ReadAheadInput> ahead_;  // from prepare()
  std::atomic<bool> stop_{false};
};

// Runs the graph on the flight runtime's threads over DDS: outputs are
// recorded from DDS into out_dir/outputs.mcap and digested as they arrive;
// the feed publishes inputs; then the session drains and stops.
// Fills r (mode, counters, module health, digest) and the two statuses;
// returns an error only when the session could not start.
Status run_flight_session(const config::Config& cfg, std::vector<std::unique_ptr<runtime::Module>>& graph,
                          dds::DdsOptions dds_opts, const char* participant_name, TimeNs mission_start_ns,
                          const std::string& out_dir, FlightFeed& feed, RunReport& r, Status& run_status,
                          Status& output_status);

}  // namespace rivermap::cli
