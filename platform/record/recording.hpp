// Recording and replay of rivermap topics in MCAP: CDR payloads (with their
// encapsulation header), one omgidl schema per message type embedded from
// idl/, one channel per topic. Used by the simulator (writing sensors), the
// CLI (outputs.mcap, `record`) and replay (reading).
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "idl/topics.hpp"
#include "platform/mcap/mcap.hpp"
#include "platform/runtime/replay_scheduler.hpp"

namespace rivermap::record {

// Writes typed messages; a channel (and its schema) is added on first use.
class TopicWriter {
 public:
  Status open(const std::string& path, const mcap::WriterOptions& options);
  // log time = the message's `timestamp` (publish time); publish time likewise.
  Status write(const msgs::TopicInfo& topic, const void* msg);
  Status write_cdr(const msgs::TopicInfo& topic, std::span<const std::byte> cdr, TimeNs log_time_ns,
                   TimeNs publish_time_ns);
  template <typename T>
  Status write(msgs::Topic<T> topic, const T& msg) {
    return write(msgs::topic_info(topic.id), &msg);
  }
  // An MCAP Metadata record (e.g. run parameters); see mcap::Writer::add_metadata.
  Status add_metadata(const std::string& name, const std::vector<std::pair<std::string, std::string>>& entries) {
    return writer_.add_metadata(name, entries);
  }
  Status close();
  std::uint64_t messages_written() const { return written_; }

 private:
  Result<std::uint16_t> channel_for(const msgs::TopicInfo& topic);
  mcap::Writer writer_;
  std::array<std::uint16_t, msgs::kTopicCount> channel_{};  // 0 = not yet added
  std::array<std::uint32_t, msgs::kTopicCount> sequence_{};
  std::vector<std::pair<std::string, std::uint16_t>> schema_ids_;  // schema name -> id
  std::vector<std::byte> buffer_;
  std::uint64_t written_ = 0;
};

// Replay input from a recording: every message on a topic rivermap knows, in
// log-time order. Channels of unknown topics, or of known topics with another
// encoding or schema, are skipped and listed in skipped_channels().
class McapInput final : public runtime::InputSource {
 public:
  Status open(const std::string& path);
  bool next(Item& out) override;
  Status status() const override;
  const mcap::Reader& reader() const { return reader_; }
  const std::vector<std::string>& skipped_channels() const { return skipped_; }

 private:
  mcap::Reader reader_;
  std::vector<std::int32_t> topic_of_channel_;  // channel id -> TopicId, -1 = skip
  std::vector<std::string> skipped_;
};

// Output sink that records every output message.
class RecorderSink final : public runtime::OutputSink {
 public:
  explicit RecorderSink(TopicWriter& writer) : writer_(writer) {}
  void on_output(const msgs::TopicInfo& topic, const void* msg, std::span<const std::byte> cdr) override;
  const Status& status() const { return status_; }

 private:
  TopicWriter& writer_;
  Status status_;
};

}  // namespace rivermap::record
