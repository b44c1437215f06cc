// rivermap info: what a recording holds.
#include <cstdio>
#include <string>
#include <vector>

#include <algorithm>

#include "idl/topics.hpp"
#include "platform/mcap/mcap.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {
constexpr const char* kInfoHelp = R"(usage: rivermap info FILE.mcap

Prints each channel's topic, type, message count, mean rate and time span,
each metadata record with its key: value entries, and what was lost if the
file is damaged. Exit 3 if FILE is missing or not an MCAP file.
)";
}  // namespace

int cmd_info(const std::vector<std::string>& args) {
  std::string path;
  for (const std::string& a : args) {
    if (a == "--help" || a == "-h") {
      std::fputs(kInfoHelp, stdout);
      return kExitOk;
    }
    if (!a.empty() && a[0] == '-') {
      std::fprintf(stderr, "rivermap info: unknown option '%s'\n%s", a.c_str(), kInfoHelp);
      return kExitUsage;
    }
    if (!path.empty()) {
      std::fprintf(stderr, "rivermap info: one file only\n");
      return kExitUsage;
    }
    path = a;
  }
  if (path.empty()) {
    std::fputs(kInfoHelp, stderr);
    return kExitUsage;
  }
  mcap::Reader reader;
  if (Status st = reader.open(path); !st) return fail("info", Status(st.code(), path + ": " + st.message()));

  // Per-channel first/last time and count, from a pass over the messages.
  struct Span {
    std::uint64_t count = 0, first = 0, last = 0;
  };
  std::vector<Span> spans;
  // GPS outages: the receiver keeps reporting, with fix type NONE.
  std::uint16_t gps_channel = 0;
  for (const mcap::ChannelInfo& ch : reader.channels()) {
    if (ch.topic == msgs::topic_info(msgs::TopicId::gps).name) gps_channel = ch.id;
  }
  struct Outages {
    std::uint64_t no_fix = 0, spans = 0, first_ns = 0, last_ns = 0, longest_ns = 0;
    bool in_outage = false;
  } gps;
  msg::GpsFix fix;
  mcap::MessageView m;
  while (reader.next(m)) {
    if (gps_channel != 0 && m.channel_id == gps_channel &&
        msgs::topic_info(msgs::TopicId::gps).codec->deserialize(m.data, &fix).is_ok()) {
      const bool none = fix.fix_type() == msg::GPS_FIX_NONE;
      if (none) ++gps.no_fix;
      if (none && !gps.in_outage) {
        ++gps.spans;
        gps.first_ns = m.log_time_ns;
      } else if (!none && gps.in_outage) {
        gps.longest_ns = std::max(gps.longest_ns, m.log_time_ns - gps.first_ns);
      }
      gps.in_outage = none;
      gps.last_ns = m.log_time_ns;
    }
    if (m.channel_id >= spans.size()) spans.resize(m.channel_id + 1u);
    Span& s = spans[m.channel_id];
    if (s.count == 0) s.first = m.log_time_ns;
    s.last = m.log_time_ns;
    ++s.count;
  }
  if (!reader.last_status()) return fail("info", Status(reader.last_status().code(), path + ": " + reader.last_status().message()));

  const double span_s = static_cast<double>(reader.end_time_ns() - reader.start_time_ns()) / 1e9;
  std::printf("file:      %s\n", path.c_str());
  std::printf("library:   %s\n", reader.library().c_str());
  std::printf("messages:  %llu readable\n", static_cast<unsigned long long>(reader.readable_message_count()));
  std::printf("time span: %.3f s (%llu .. %llu ns)\n", span_s, static_cast<unsigned long long>(reader.start_time_ns()),
              static_cast<unsigned long long>(reader.end_time_ns()));
  const mcap::RecoveryReport& rec = reader.recovery();
  if (rec.truncated || rec.chunks_lost > 0 || rec.data_crc_mismatch) {
    std::printf("damage:    %s\n", rec.detail.c_str());
  }
  std::printf("%-40s %-36s %10s %10s %10s\n", "topic", "type", "messages", "rate_hz", "span_s");
  for (const mcap::ChannelInfo& ch : reader.channels()) {
    std::string type;
    for (const mcap::SchemaInfo& s : reader.schemas()) {
      if (s.id == ch.schema_id) type = s.name;
    }
    const Span s = ch.id < spans.size() ? spans[ch.id] : Span{};
    const double ch_span = static_cast<double>(s.last - s.first) / 1e9;
    const double rate = s.count > 1 && ch_span > 0 ? static_cast<double>(s.count - 1) / ch_span : 0.0;
    std::printf("%-40s %-36s %10llu %10.2f %10.3f\n", ch.topic.c_str(), type.c_str(),
                static_cast<unsigned long long>(s.count), rate, ch_span);
  }
  for (const mcap::MetadataRecord& md : reader.metadata()) {
    std::printf("metadata:  %s\n", md.name.c_str());
    for (const auto& [key, value] : md.entries) std::printf("  %s: %s\n", key.c_str(), value.c_str());
  }
  if (gps_channel != 0) {
    if (gps.in_outage) gps.longest_ns = std::max(gps.longest_ns, gps.last_ns - gps.first_ns);
    std::printf("gps:       %llu of the fixes without a position (fix type NONE) in %llu outages, longest %.1f s%s\n",
                static_cast<unsigned long long>(gps.no_fix), static_cast<unsigned long long>(gps.spans),
                static_cast<double>(gps.longest_ns) / 1e9, gps.in_outage ? " (the last one lasts to the end)" : "");
  }
  return kExitOk;
}

}  // namespace rivermap::cli
