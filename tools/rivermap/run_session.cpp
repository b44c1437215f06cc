#include "tools/rivermap/run_session.hpp"

#include <pthread.h>
#include <sys/resource.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <fstream>
#include <mutex>
#include <semaphore>
#include <thread>

#include "platform/core/atomic_file.hpp"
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

std::string fmt(const char* f, double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), f, v);
  return buf;
}

std::string quantiles_json(const runtime::LatencyHistogram& h) {
  return "{\"p50\": " + std::to_string(h.quantile_ns(0.50)) + ", \"p99\": " + std::to_string(h.quantile_ns(0.99)) +
         ", \"max\": " + std::to_string(h.max_ns()) + "}";
}

double ms(std::uint64_t ns) { return static_cast<double>(ns) / 1e6; }

// CPU time (user + system) of the whole process [s], and its peak RSS.
void process_usage(double& cpu_s, std::uint64_t& peak_rss_bytes) {
  rusage u{};
  cpu_s = 0.0;
  peak_rss_bytes = 0;
  if (getrusage(RUSAGE_SELF, &u) != 0) return;
  cpu_s = static_cast<double>(u.ru_utime.tv_sec + u.ru_stime.tv_sec) +
          static_cast<double>(u.ru_utime.tv_usec + u.ru_stime.tv_usec) / 1e6;
  constexpr std::uint64_t kBytesPerKib = 1024;  // ru_maxrss is in KiB on Linux
  peak_rss_bytes = static_cast<std::uint64_t>(u.ru_maxrss) * kBytesPerKib;
}

// A mutex with priority inheritance: a thread holding it runs at the
// priority of the highest thread waiting for it, so a low-priority holder
// preempted by a middle one cannot hold a high-priority waiter back.
class PiMutex {
 public:
  PiMutex() {
    // These fail only on invalid arguments or, for the protocol, where the
    // system has no priority inheritance: the mutex is then a plain one.
    pthread_mutexattr_t a;
    (void)pthread_mutexattr_init(&a);
    (void)pthread_mutexattr_setprotocol(&a, PTHREAD_PRIO_INHERIT);
    (void)pthread_mutex_init(&m_, &a);
    (void)pthread_mutexattr_destroy(&a);
  }
  ~PiMutex() { (void)pthread_mutex_destroy(&m_); }
  PiMutex(const PiMutex&) = delete;
  PiMutex& operator=(const PiMutex&) = delete;
  void lock() { (void)pthread_mutex_lock(&m_); }      // fails only on a programming error (EINVAL, EDEADLK)
  void unlock() { (void)pthread_mutex_unlock(&m_); }

 private:
  pthread_mutex_t m_;
};

// Records and digests a flight session's outputs off the publishers'
// threads. DDS delivers in-process on the writer's thread, so recording in
// the DDS callback under one lock made every module thread, the safety
// thread too, wait for the MCAP writer (chunk compression, the disk) and for
// whichever module thread held that lock and was preempted meanwhile: the
// timing report caught the estimator held 1.6 s. Now a callback reserves a
// free slot of its topic's ring (a few index moves under the topic's PI
// mutex), serializes into it without a lock, and wakes the recorder thread,
// which writes the slots in the order they were filled. A full ring drops
// the message and counts it (the modules never wait for the recorder).
class OutputRecorder {
 public:
  static constexpr std::size_t kRingBytes = 16u << 20;  // per topic
  static constexpr std::size_t kMinSlots = 4, kMaxSlots = 64;

  OutputRecorder(const std::vector<msgs::TopicId>& topics, record::TopicWriter& writer) : writer_(writer) {
    for (msgs::TopicId id : topics) {
      auto ring = std::make_unique<Ring>();
      ring->info = &msgs::topic_info(id);
      const std::size_t size = ring->info->codec->max_serialized_size();
      const std::size_t slots = std::clamp(kRingBytes / std::max<std::size_t>(size, 1), kMinSlots, kMaxSlots);
      ring->bytes.assign(slots, std::vector<std::byte>(size));
      ring->length.assign(slots, 0);
      ring->stamp_ns.assign(slots, 0);
      ring->seq.assign(slots, 0);
      ring->ready.assign(slots, 0);
      for (std::size_t i = 0; i < slots; ++i) ring->free.push_back(static_cast<std::uint32_t>(slots - 1 - i));
      rings_[static_cast<std::size_t>(id)] = std::move(ring);
    }
    thread_ = std::thread([this] { run(); });
  }
  ~OutputRecorder() { (void)finish(); }

  // On a publisher's thread (the DDS callback).
  void on_sample(msgs::TopicId id, const void* m) {
    Ring& r = *rings_[static_cast<std::size_t>(id)];
    std::uint32_t slot = 0;
    {
      std::lock_guard<PiMutex> lock(r.mutex);
      if (r.free.empty()) {
        dropped_.fetch_add(1, std::memory_order_relaxed);
        return;
      }
      slot = r.free.back();
      r.free.pop_back();
    }
    Result<std::size_t> n = r.info->codec->serialize(m, r.bytes[slot]);
    {
      std::lock_guard<PiMutex> lock(r.mutex);
      if (!n) {
        r.free.push_back(slot);
        if (r.error.is_ok()) r.error = Status(n.status().code(), std::string(r.info->name) + ": " + n.status().message());
        return;
      }
      r.length[slot] = *n;
      r.stamp_ns[slot] = r.info->codec->timestamp(m);
      r.seq[slot] = next_seq_.fetch_add(1, std::memory_order_relaxed);
      r.ready[(r.ready_head + r.ready_count) % r.ready.size()] = slot;
      ++r.ready_count;
    }
    items_.release();
  }

  // After the last callback: writes what is left, ends the thread.
  Status finish() {
    if (thread_.joinable()) {
      stop_.store(true);
      items_.release();
      thread_.join();
    }
    Status st = write_status_;
    for (const auto& r : rings_) {
      if (r && st.is_ok() && !r->error.is_ok()) st = r->error;
    }
    return st;
  }

  std::uint64_t written() const { return written_; }   // after finish()
  std::uint64_t dropped() const { return dropped_.load(); }
  DigestSink& digest() { return digest_; }            // after finish()

 private:
  struct Ring {
    const msgs::TopicInfo* info = nullptr;
    PiMutex mutex;
    std::vector<std::vector<std::byte>> bytes;
    std::vector<std::size_t> length;
    std::vector<TimeNs> stamp_ns;
    std::vector<std::uint64_t> seq;
    std::vector<std::uint32_t> free;    // capacity = slots
    std::vector<std::uint32_t> ready;   // FIFO of filled slots
    std::size_t ready_head = 0, ready_count = 0;
    Status error;
  };

  void run() {
    for (;;) {
      items_.acquire();
      // The ring whose oldest filled slot was filled first.
      Ring* pick = nullptr;
      std::uint64_t best = 0;
      for (const auto& r : rings_) {
        if (!r) continue;
        std::lock_guard<PiMutex> lock(r->mutex);
        if (r->ready_count == 0) continue;
        const std::uint64_t s = r->seq[r->ready[r->ready_head]];
        if (pick == nullptr || s < best) {
          pick = r.get();
          best = s;
        }
      }
      if (pick == nullptr) {
        if (stop_.load()) return;
        continue;
      }
      std::uint32_t slot = 0;
      {
        std::lock_guard<PiMutex> lock(pick->mutex);
        slot = pick->ready[pick->ready_head];
        pick->ready_head = (pick->ready_head + 1) % pick->ready.size();
        --pick->ready_count;
      }
      const std::span<const std::byte> cdr(pick->bytes[slot].data(), pick->length[slot]);
      Status ws = writer_.write_cdr(*pick->info, cdr, pick->stamp_ns[slot], pick->stamp_ns[slot]);
      if (!ws && write_status_.is_ok()) write_status_ = ws;
      digest_.on_output(*pick->info, nullptr, cdr);
      ++written_;
      std::lock_guard<PiMutex> lock(pick->mutex);
      pick->free.push_back(slot);
    }
  }

  record::TopicWriter& writer_;
  std::array<std::unique_ptr<Ring>, msgs::kTopicCount> rings_{};
  std::counting_semaphore<> items_{0};
  std::atomic<bool> stop_{false};
  std::atomic<std::uint64_t> next_seq_{0}, dropped_{0};
  std::uint64_t written_ = 0;  // recorder thread, then finish()'s caller
  Status write_status_;        // same
  DigestSink digest_;          // same
  std::thread thread_;
};

}  // namespace

std::string timing_json(const RunReport& r, const std::string& in) {
  // The process is measured over the whole session, the modules until the
  // last input (FlightRuntime::end_timing).
  const double mission_s = static_cast<double>(r.mission_end_ns - r.mission_start_ns) / 1e9;
  const double per = mission_s > 0.0 ? 1.0 / mission_s : 0.0;
  const double per_timed = r.process.timed_s > 0.0 ? 1.0 / r.process.timed_s : 0.0;
  std::uint64_t misses = 0;
  double modules_cpu_s = 0.0;
  std::string j = "{\n" + in + "  \"mission_s\": " + fmt("%.3f", mission_s) + ",\n";
  j += in + "  \"timed_s\": " + fmt("%.3f", r.process.timed_s) + ",\n";
  j += in + "  \"modules\": [";
  bool first = true;
  for (const ModuleReport& m : r.modules) {
    if (!m.has_timing) continue;
    const flight::ModuleTiming& t = m.timing;
    const runtime::HealthState& h = m.health;
    const double cpu_s = static_cast<double>(t.cpu_ns) / 1e9;
    misses += h.deadline_misses;
    modules_cpu_s += cpu_s;
    j += std::string(first ? "" : ",") + "\n" + in + "    {\"name\": \"" + m.name + "\", \"thread\": \"" +
         std::string(t.thread.name) + "\", \"period_ns\": " + std::to_string(t.thread.period_ns) +
         ", \"fifo_priority\": " + std::to_string(t.thread.fifo_priority) + ", \"steps\": " +
         std::to_string(t.cycle.count()) + ", \"deadline_misses\": " + std::to_string(h.deadline_misses) +
         ",\n" + in + "     \"cycle_ns\": " + quantiles_json(t.cycle) + ", \"cpu_s\": " + fmt("%.6f", cpu_s) +
         ", \"cpu_per_mission_s\": " + fmt("%.6f", cpu_s * per_timed) +
         ",\n" + in + "     \"memory_used_bytes\": " + std::to_string(h.memory_used_bytes) +
         ", \"memory_budget_bytes\": " + std::to_string(h.memory_budget_bytes) + ",\n" + in + "     \"outputs\": [";
    for (std::size_t k = 0; k < t.output_count; ++k) {
      const flight::OutputTiming& o = t.outputs[k];
      j += std::string(k == 0 ? "" : ",") + "\n" + in + "       {\"topic\": \"" +
           std::string(msgs::topic_info(o.topic).name) + "\", \"count\": " + std::to_string(o.latency.count()) +
           ", \"unstamped\": " + std::to_string(o.unstamped) + ", \"latency_ns\": " + quantiles_json(o.latency) +
           "}";
    }
    j += "]}";
    first = false;
  }
  j += "\n" + in + "  ],\n";
  j += in + "  \"feed_lateness_ns\": " + quantiles_json(r.feed_lateness) + ",\n";
  j += in + "  \"deadline_misses\": " + std::to_string(misses) + ",\n";
  j += in + "  \"modules_cpu_s\": " + fmt("%.6f", modules_cpu_s) + ",\n";
  j += in + "  \"modules_cpu_per_mission_s\": " + fmt("%.6f", modules_cpu_s * per_timed) + ",\n";
  j += in + "  \"process_cpu_s\": " + fmt("%.6f", r.process.cpu_s) + ",\n";
  j += in + "  \"process_cpu_per_mission_s\": " + fmt("%.6f", r.process.cpu_s * per) + ",\n";
  j += in + "  \"process_wall_s\": " + fmt("%.3f", r.process.wall_s) + ",\n";
  j += in + "  \"process_peak_rss_bytes\": " + std::to_string(r.process.peak_rss_bytes) + "\n" + in + "}";
  return j;
}

void DigestSink::on_output(const msgs::TopicInfo& topic, const void*, std::span<const std::byte> cdr) {
  sha_.update(topic.name.data(), topic.name.size());
  const std::uint64_t n = cdr.size();
  sha_.update(&n, sizeof(n));
  sha_.update(cdr);
  ++counts_[static_cast<std::size_t>(topic.id)];
}

int finish_run(const char* command, const std::string& out_dir, const ReportSource& source, const RunReport& r,
               Status run_status, Status output_status, const std::string& timing_path) {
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
            (r.modules[i].has_timing ? ", \"ticks_skipped\": " + std::to_string(r.modules[i].timing.ticks_skipped)
                                     : std::string()) +
            "}";
  }
  json += "\n  ],\n  \"notes\": [";
  for (std::size_t i = 0; i < r.notes.size(); ++i) {
    json += std::string(i == 0 ? "" : ", ") + "\"" + json_escape(r.notes[i]) + "\"";
  }
  json += "],\n  \"deadline_misses\": " + std::to_string(deadline_misses) + ",\n";
  const std::string timing = r.process.measured ? timing_json(r, "  ") : std::string();
  if (!timing.empty()) json += "  \"timing\": " + timing + ",\n";
  json += "  \"digest\": \"" + r.digest + "\"\n}\n";
  const std::string summary_path = out_dir + "/summary.json";
  std::ofstream summary(summary_path, std::ios::binary | std::ios::trunc);
  summary << json;
  summary.close();
  if (!summary) return fail(command, Status(ErrorCode::kIo, "cannot write " + summary_path));
  if (!timing_path.empty()) {
    if (timing.empty()) {
      return fail(command, Status(ErrorCode::kInternal, "no timing was measured for " + timing_path));
    }
    if (Status st = write_file_atomic(timing_path, timing + "\n"); !st) {
      return fail(command, Status(st.code(), timing_path + ": " + st.message()));
    }
  }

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
  for (const ModuleReport& m : r.modules) {
    if (!m.has_timing) continue;
    for (std::size_t k = 0; k < m.timing.output_count; ++k) {
      const flight::OutputTiming& o = m.timing.outputs[k];
      if (o.latency.count() == 0) continue;
      std::printf("latency:  %-20s %-32s p50 %.3f ms  p99 %.3f ms  max %.3f ms  (%llu)\n", m.name.c_str(),
                  std::string(msgs::topic_info(o.topic).name).c_str(), ms(o.latency.quantile_ns(0.50)),
                  ms(o.latency.quantile_ns(0.99)), ms(o.latency.max_ns()),
                  static_cast<unsigned long long>(o.latency.count()));
    }
  }
  if (r.process.measured && r.mission_end_ns > r.mission_start_ns) {
    const double mission_s = static_cast<double>(r.mission_end_ns - r.mission_start_ns) / 1e9;
    std::printf("cpu:      %.3f core-s over %.3f s of mission: %.3f core-s per mission-second (whole process)\n",
                r.process.cpu_s, mission_s, r.process.cpu_s / mission_s);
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
  // The file is read and its chunks decompressed ahead (why: read_ahead.hpp),
  // on a thread at this thread's normal priority, from now on: the ring is
  // allocated here and fills before the clock starts.
  std::array<bool, msgs::kTopicCount> keep{};
  for (std::size_t i = 0; i < scratch_.size(); ++i) keep[i] = scratch_[i] != nullptr;
  ahead_ = std::make_unique<record::ReadAheadInput>(input_, keep);
  return Status::ok();
}

Status RecordingFeed::pump(dds::Participant& participant, const SteadyClock& clock, RunReport& r) {
  const TimeNs t0 = input_.reader().start_time_ns();
  const TimeNs span_ns = input_.reader().end_time_ns() - t0;
  runtime::InputSource::Item item{};
  TimeNs next_progress = 0;
  Status run_status;
  if (ahead_ == nullptr) return Status(ErrorCode::kInternal, "recording feed: pump() before prepare()");
  record::ReadAheadInput& ahead = *ahead_;
  // The player stands in for the drivers, at their priority: it takes the
  // messages read ahead (prepare()), deserializes them (a camera driver's
  // frame copy) and publishes.
  const bool driver_priority = flight::enter_driver_priority();
  while (!stop_.load() && ahead.next(item)) {
    void* msg = scratch_[static_cast<std::size_t>(item.topic)];
    const msgs::TopicInfo& info = msgs::topic_info(item.topic);
    if (Status st = info.codec->deserialize(item.cdr, msg); !st) {
      ++r.inputs_corrupt;
      if (run_status.is_ok()) run_status = Status(st.code(), std::string(info.name) + ": " + st.message());
      continue;
    }
    clock.sleep_until(item.log_time_ns);
    const TimeNs late_ns = clock.now_ns() - item.log_time_ns;
    r.feed_lateness.add(late_ns > 0 ? static_cast<std::uint64_t>(late_ns) : 0);
    if (Status st = participant.publish(item.topic, msg); !st && run_status.is_ok()) run_status = st;
    ++r.inputs_delivered;
    if (show_progress_ && span_ns > 0 && clock.now_ns() >= next_progress) {
      std::fprintf(stderr, "\rreplay %5.1f / %5.1f s", static_cast<double>(clock.now_ns() - t0) / 1e9,
                   static_cast<double>(span_ns) / 1e9);
      next_progress = clock.now_ns() + kNsPerSecond;
    }
  }
  if (driver_priority) flight::leave_driver_priority();
  ahead.finish();
  r.inputs_skipped += ahead.skipped();
  if (Status st = ahead.status(); !st) run_status = st;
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
  SteadyClock clock(mission_start_ns);
  flight::FlightRuntime rt(cfg, participant, clock);
  for (auto& m : graph) rt.add_module(*m);
  if (Status st = rt.configure(); !st) return st;
  if (Status st = cfg.check_unclaimed(); !st) return st;

  record::TopicWriter out_writer;
  const std::string out_mcap = out_dir + "/outputs.mcap";
  if (Status st = out_writer.open(out_mcap, mcap::WriterOptions{}); !st) {
    return Status(st.code(), out_mcap + ": " + st.message());
  }
  // Outputs, recorded and digested off the publishers' threads.
  std::vector<msgs::TopicId> produced = rt.produced_topics();
  produced.push_back(msgs::TopicId::health);
  OutputRecorder recorder(produced, out_writer);
  std::vector<std::uint32_t> out_readers;
  for (msgs::TopicId id : produced) {
    std::uint32_t reader = 0;
    Status st = participant.subscribe(id, [&recorder, id](const void* m) { recorder.on_sample(id, m); }, &reader);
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
  // The mission clock starts with the threads: configuring and locking a
  // large heap take seconds, which the player would otherwise start behind by
  // and then rush through.
  rt.lock_memory();
  clock.reset(mission_start_ns);
  double cpu0_s = 0.0;
  std::uint64_t rss_bytes = 0;
  process_usage(cpu0_s, rss_bytes);
  const TimeNs wall0_ns = clock.now_ns();
  if (Status st = rt.start(); !st) return st;
  if (Status st = feed.pump(participant, clock, r); !st && run_status.is_ok()) run_status = st;
  rt.end_timing();
  const TimeNs timed_end_ns = clock.now_ns();
  clock.sleep_until(clock.now_ns() + kFlightDrainNs);
  rt.stop();
  double cpu1_s = 0.0;
  process_usage(cpu1_s, rss_bytes);
  r.process = ProcessTiming{.measured = true, .cpu_s = cpu1_s - cpu0_s,
                            .wall_s = static_cast<double>(clock.now_ns() - wall0_ns) / 1e9,
                            .timed_s = static_cast<double>(timed_end_ns - mission_start_ns) / 1e9,
                            .peak_rss_bytes = rss_bytes};
  for (std::uint32_t id : out_readers) {
    Status st = participant.unsubscribe(id);
    if (!st && output_status.is_ok()) output_status = st;
  }
  if (Status st = recorder.finish(); !st && output_status.is_ok()) output_status = st;
  if (Status st = out_writer.close(); !st && output_status.is_ok()) output_status = st;
  DigestSink& digest = recorder.digest();

  r.outputs = recorder.written();
  r.mission_start_ns = mission_start_ns;
  r.mission_end_ns = clock.now_ns();
  r.output_counts = digest.counts();
  for (std::size_t i = 0; i < rt.module_count(); ++i) {
    runtime::HealthState h = rt.health(i);
    r.steps += h.steps;
    r.dropped += h.dropped_messages;
    r.modules.push_back({std::string(graph[i]->spec().name), h, true, rt.timing(i)});
  }
  r.notes = rt.notes();
  if (recorder.dropped() > 0) {
    r.notes.push_back("the output recorder fell behind and dropped " + std::to_string(recorder.dropped()) +
                      " messages (outputs.mcap lacks them; the modules did not wait)");
  }
  r.digest = digest.hex();
  return Status::ok();
}

}  // namespace rivermap::cli
