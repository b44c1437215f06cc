#include "platform/record/read_ahead.hpp"

#include <algorithm>
#include <cstring>
#include <string>

namespace rivermap::record {

ReadAheadInput::ReadAheadInput(runtime::InputSource& source, const std::array<bool, msgs::kTopicCount>& keep,
                               std::size_t capacity_bytes, std::size_t max_items)
    : source_(source), keep_(keep), bytes_(std::max<std::size_t>(1, capacity_bytes)), entries_(std::max<std::size_t>(1, max_items)) {
  thread_ = std::thread([this] { produce(); });
}

ReadAheadInput::~ReadAheadInput() { finish(); }

void ReadAheadInput::finish() {
  // The producer may wait for room: the end bit wakes it.
  popped_.fetch_or(kEndBit, std::memory_order_acq_rel);
  popped_.notify_one();
  if (thread_.joinable()) thread_.join();
}

bool ReadAheadInput::place(std::size_t size, std::uint64_t pushed, std::uint64_t popped, std::size_t& offset) const {
  if (pushed - popped >= entries_.size()) return false;
  if (pushed == popped) {  // empty: start over at the front
    offset = 0;
    return true;
  }
  // Live bytes run from the oldest held item's offset to write_pos_, around the end.
  const std::size_t oldest = entries_[popped % entries_.size()].offset;
  if (write_pos_ > oldest) {
    if (bytes_.size() - write_pos_ >= size) {
      offset = write_pos_;
      return true;
    }
    if (size < oldest) {  // wrap; strict, so that the write position never reaches the oldest item
      offset = 0;
      return true;
    }
    return false;
  }
  if (oldest - write_pos_ > size) {
    offset = write_pos_;
    return true;
  }
  return false;
}

void ReadAheadInput::produce() {
  Item item{};
  std::uint64_t pushed = 0;
  while (source_.next(item)) {
    if (!keep_[static_cast<std::size_t>(item.topic)]) {
      ++skipped_;
      continue;
    }
    if (item.cdr.size() > bytes_.size()) {
      status_ = Status(ErrorCode::kCapacity, "a recorded message of " + std::to_string(item.cdr.size()) +
                                                 " bytes exceeds the read-ahead ring (" +
                                                 std::to_string(bytes_.size()) + " bytes)");
      break;
    }
    std::size_t offset = 0;
    std::uint64_t popped = popped_.load(std::memory_order_acquire);
    while (!(popped & kEndBit) && !place(item.cdr.size(), pushed, popped, offset)) {
      popped_.wait(popped, std::memory_order_acquire);
      popped = popped_.load(std::memory_order_acquire);
    }
    if (popped & kEndBit) return;  // the consumer stopped
    if (!item.cdr.empty()) std::memcpy(bytes_.data() + offset, item.cdr.data(), item.cdr.size());
    entries_[pushed % entries_.size()] = Entry{item.topic, item.log_time_ns, offset, item.cdr.size()};
    write_pos_ = offset + item.cdr.size();
    ++pushed;
    high_water_ = std::max<std::size_t>(high_water_, static_cast<std::size_t>(pushed - popped));
    pushed_.store(pushed, std::memory_order_release);
    pushed_.notify_one();
  }
  if (status_.is_ok()) status_ = source_.status();
  pushed_.store(pushed | kEndBit, std::memory_order_release);
  pushed_.notify_one();
}

bool ReadAheadInput::next(Item& out) {
  std::uint64_t popped = popped_.load(std::memory_order_relaxed) & ~kEndBit;
  if (holding_) {  // the previous item's bytes go back to the producer
    holding_ = false;
    ++popped;
    popped_.store(popped, std::memory_order_release);
    popped_.notify_one();
  }
  std::uint64_t pushed = pushed_.load(std::memory_order_acquire);
  while ((pushed & ~kEndBit) == popped) {
    if (pushed & kEndBit) return false;
    pushed_.wait(pushed, std::memory_order_acquire);
    pushed = pushed_.load(std::memory_order_acquire);
  }
  const Entry& e = entries_[popped % entries_.size()];
  out.topic = e.topic;
  out.log_time_ns = e.log_time_ns;
  out.cdr = std::span<const std::byte>(bytes_.data() + e.offset, e.size);
  holding_ = true;
  return true;
}

Status ReadAheadInput::status() const { return status_; }

}  // namespace rivermap::record
