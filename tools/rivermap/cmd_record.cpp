// rivermap record: live DDS topics into an MCAP file.
#include <atomic>
#include <chrono>
#include <csignal>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "platform/clock/clock.hpp"
#include "platform/dds/dds.hpp"
#include "platform/record/recording.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {
constexpr const char* kRecordHelp = R"(usage: rivermap record --topic T [--topic T ...] --out FILE.mcap [options]

Subscribes to the named topics on DDS (loopback unless the config's `dds`
section says otherwise) and writes every sample to FILE until --duration
seconds have passed or SIGINT/SIGTERM arrives.

options:
  --topic T        a topic name, e.g. rt/sensors/imu; `all` records every topic
  --out FILE       output MCAP file
  --duration S     stop after S seconds (default 10; at most 86400)
  --config FILE    YAML config (its `dds` section)
  --help           this text
)";

std::atomic<bool> g_stop{false};
void on_signal(int) { g_stop.store(true); }
constexpr double kMaxDuration_s = 86400.0;
constexpr TimeNs kPoll_ns = 50 * kNsPerMs;
}  // namespace

int cmd_record(const std::vector<std::string>& args) {
  std::vector<const msgs::TopicInfo*> topics;
  std::string out_path, config_path;
  double duration_s = 10.0;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has_value = i + 1 < args.size();
    if (a == "--help" || a == "-h") {
      std::fputs(kRecordHelp, stdout);
      return kExitOk;
    } else if (a == "--topic" && has_value) {
      const std::string& name = args[++i];
      if (name == "all") {
        for (const msgs::TopicInfo& t : msgs::all_topics()) topics.push_back(&t);
        continue;
      }
      const msgs::TopicInfo* t = msgs::find_topic(name);
      if (t == nullptr) {
        std::fprintf(stderr, "rivermap record: unknown topic '%s'; known topics:\n", name.c_str());
        for (const msgs::TopicInfo& k : msgs::all_topics()) std::fprintf(stderr, "  %.*s\n", static_cast<int>(k.name.size()), k.name.data());
        return kExitUsage;
      }
      topics.push_back(t);
    } else if (a == "--out" && has_value) {
      out_path = args[++i];
    } else if (a == "--config" && has_value) {
      config_path = args[++i];
    } else if (a == "--duration" && has_value) {
      const std::string& v = args[++i];
      char* end = nullptr;
      duration_s = std::strtod(v.c_str(), &end);
      if (end == v.c_str() || *end != '\0' || !(duration_s > 0.0) || duration_s > kMaxDuration_s) {
        std::fprintf(stderr, "rivermap record: --duration wants seconds in (0, %.0f], got '%s'\n", kMaxDuration_s, v.c_str());
        return kExitUsage;
      }
    } else {
      std::fprintf(stderr, "rivermap record: unknown or incomplete option '%s'\n%s", a.c_str(), kRecordHelp);
      return kExitUsage;
    }
  }
  if (topics.empty() || out_path.empty()) {
    std::fprintf(stderr, "rivermap record: needs at least one --topic and --out\n%s", kRecordHelp);
    return kExitUsage;
  }
  Result<config::Config> cfg = config_path.empty() ? Result<config::Config>(config::Config::empty())
                                                   : config::Config::load_file(config_path);
  if (!cfg) return fail("record", cfg.status());
  Result<dds::DdsOptions> opts = dds::options_from_config(*cfg);
  if (!opts) return fail("record", opts.status());
  opts->participant_name = "rivermap_record";

  record::TopicWriter writer;
  if (Status st = writer.open(out_path, mcap::WriterOptions{}); !st) {
    return fail("record", Status(st.code(), out_path + ": " + st.message()));
  }
  std::mutex mutex;
  Status write_status;
  Result<std::unique_ptr<dds::Participant>> participant = dds::Participant::create(*opts);
  if (!participant) return fail("record", participant.status());
  for (const msgs::TopicInfo* t : topics) {
    Status st = (*participant)->subscribe(t->id, [&, t](const void* m) {
      std::lock_guard<std::mutex> lock(mutex);
      Status ws = writer.write(*t, m);
      if (!ws && write_status.is_ok()) write_status = ws;
    });
    if (!st) return fail("record", st);
  }
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  SteadyClock clock;
  const TimeNs end = clock.now_ns() + static_cast<TimeNs>(duration_s * 1e9);
  const bool tty = stderr_is_terminal();
  while (!g_stop.load() && clock.now_ns() < end) {
    clock.sleep_until(std::min(end, clock.now_ns() + kPoll_ns));
    if (tty) {
      std::lock_guard<std::mutex> lock(mutex);
      std::fprintf(stderr, "\rrecorded %llu messages", static_cast<unsigned long long>(writer.messages_written()));
    }
  }
  participant->reset();  // no more callbacks after this
  if (tty) std::fputs("\n", stderr);
  const Status closed = writer.close();
  std::printf("recorded %llu messages to %s\n", static_cast<unsigned long long>(writer.messages_written()), out_path.c_str());
  if (!write_status) return fail("record", write_status);
  if (!closed) return fail("record", closed);
  return kExitOk;
}

}  // namespace rivermap::cli
