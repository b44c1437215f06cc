#include "platform/record/recording.hpp"

namespace rivermap::record {

Status TopicWriter::open(const std::string& path, const mcap::WriterOptions& options) {
  channel_.fill(0);
  sequence_.fill(0);
  schema_ids_.clear();
  written_ = 0;
  std::size_t max_size = 0;
  for (const msgs::TopicInfo& t : msgs::all_topics()) max_size = std::max(max_size, t.codec->max_serialized_size());
  buffer_.resize(max_size);
  return writer_.open(path, options);
}

Result<std::uint16_t> TopicWriter::channel_for(const msgs::TopicInfo& topic) {
  std::uint16_t& ch = channel_[static_cast<std::size_t>(topic.id)];
  if (ch != 0) return ch;
  std::uint16_t schema_id = 0;
  for (const auto& [name, id] : schema_ids_) {
    if (name == topic.schema_name) schema_id = id;
  }
  if (schema_id == 0) {
    Result<std::uint16_t> sid =
        writer_.add_schema(topic.schema_name, "omgidl", msgs::idl_schema_text(topic.idl_file));
    if (!sid) return sid.status();
    schema_id = *sid;
    schema_ids_.emplace_back(std::string(topic.schema_name), schema_id);
  }
  Result<std::uint16_t> cid = writer_.add_channel(schema_id, topic.name, "cdr",
                                                  {{"dds_type", std::string(topic.type_name)}});
  if (!cid) return cid.status();
  ch = *cid;
  return ch;
}

Status TopicWriter::write_cdr(const msgs::TopicInfo& topic, std::span<const std::byte> cdr, TimeNs log_time_ns,
                              TimeNs publish_time_ns) {
  Result<std::uint16_t> ch = channel_for(topic);
  if (!ch) return ch.status();
  std::uint32_t& seq = sequence_[static_cast<std::size_t>(topic.id)];
  Status st = writer_.write(*ch, seq++, log_time_ns, publish_time_ns, cdr);
  if (st) ++written_;
  return st;
}

Status TopicWriter::write(const msgs::TopicInfo& topic, const void* msg) {
  Result<std::size_t> n = topic.codec->serialize(msg, buffer_);
  if (!n) return Status(n.status().code(), std::string(topic.name) + ": " + n.status().message());
  const TimeNs t = topic.codec->timestamp(msg);
  return write_cdr(topic, std::span<const std::byte>(buffer_.data(), *n), t, t);
}

Status TopicWriter::close() { return writer_.close(); }

Status McapInput::open(const std::string& path) {
  Status st = reader_.open(path);
  if (!st) return st;
  topic_of_channel_.clear();
  skipped_.clear();
  for (const mcap::ChannelInfo& ch : reader_.channels()) {
    if (ch.id >= topic_of_channel_.size()) topic_of_channel_.resize(ch.id + 1u, -1);
    const msgs::TopicInfo* t = msgs::find_topic(ch.topic);
    std::string schema_name;
    for (const mcap::SchemaInfo& s : reader_.schemas()) {
      if (s.id == ch.schema_id) schema_name = s.name;
    }
    if (t == nullptr || ch.message_encoding != "cdr" || schema_name != t->schema_name) {
      skipped_.push_back(ch.topic + " (" + (t == nullptr ? "unknown topic" : "type " + schema_name + " / encoding " + ch.message_encoding + " not " + std::string(t->schema_name) + " / cdr") + ")");
      continue;
    }
    topic_of_channel_[ch.id] = static_cast<std::int32_t>(t->id);
  }
  return Status::ok();
}

bool McapInput::next(Item& out) {
  mcap::MessageView view;
  while (reader_.next(view)) {
    if (view.channel_id >= topic_of_channel_.size() || topic_of_channel_[view.channel_id] < 0) continue;
    out.topic = static_cast<msgs::TopicId>(topic_of_channel_[view.channel_id]);
    out.log_time_ns = view.log_time_ns;
    out.cdr = view.data;
    return true;
  }
  return false;
}

Status McapInput::status() const { return reader_.last_status(); }

void RecorderSink::on_output(const msgs::TopicInfo& topic, const void* msg, std::span<const std::byte> cdr) {
  const TimeNs t = topic.codec->timestamp(msg);
  Status st = writer_.write_cdr(topic, cdr, t, t);
  if (!st && status_.is_ok()) status_ = st;
}

}  // namespace rivermap::record
