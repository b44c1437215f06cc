// Read-ahead for a recorded input: a background thread pulls items from an
// InputSource (for McapInput: reading, CRC checks and chunk decompression)
// into a fixed byte ring, so that the consumer, the realtime player at the
// drivers' priority, only copies a message out and publishes it.
//
// Why: reading in the player put each chunk's decompression (an image chunk
// holds at least one stereo pair, 2 x 1024 x 768 bytes of raw Bayer) in
// front of the next message's publication: the laser scans
// reached the safety thread up to 12.9 ms late (p99 3.3 ms) on the smoke
// mission, and a player at the drivers' priority that decompresses on the
// safety core also holds the safety thread off.
//
// Memory. The ring (capacity_bytes) and its entry table (max_items) are
// allocated in the constructor; nothing is allocated per item. An item
// larger than the ring ends the input with kCapacity (status()).
//
// Threads. One producer (the thread the constructor starts: it inherits the
// constructing thread's scheduling class) and one consumer (next()). The two
// share only the ring's two counters (atomics; each side waits on the
// other's counter when the ring is empty or full), so a consumer at a high
// priority never waits for a lock held by the producer.
// Only topics in `keep` are copied; the others are counted in skipped() and
// dropped by the producer.
#pragma once

#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <thread>
#include <vector>

#include "idl/topics.hpp"
#include "platform/runtime/replay_scheduler.hpp"

namespace rivermap::record {

class ReadAheadInput final : public runtime::InputSource {
 public:
  static constexpr std::size_t kDefaultCapacityBytes = 32u << 20;  // 32 MiB: ~2.7 s of the smoke mission's inputs
  static constexpr std::size_t kDefaultMaxItems = 4096;            // ~8 s of them at ~500 messages/s

  // Starts the producer thread, at the calling thread's scheduling class and
  // affinity. source outlives this object; only the producer reads it, until
  // the end of the input or finish().
  ReadAheadInput(runtime::InputSource& source, const std::array<bool, msgs::kTopicCount>& keep,
                 std::size_t capacity_bytes = kDefaultCapacityBytes, std::size_t max_items = kDefaultMaxItems);
  ~ReadAheadInput() override;
  ReadAheadInput(const ReadAheadInput&) = delete;
  ReadAheadInput& operator=(const ReadAheadInput&) = delete;

  // Stops the producer thread and waits for it (the destructor does too);
  // status() and skipped() are then valid, also after an early stop.
  void finish();
  // Consumer side. The item's cdr stays valid until the next call. Blocks
  // while the ring is empty and the producer has not reached the end.
  bool next(Item& out) override;
  // The source's status, or kCapacity for an item larger than the ring; valid
  // once next() has returned false or after finish().
  Status status() const override;
  // Items of topics not kept; valid once next() has returned false or after finish().
  std::uint64_t skipped() const { return skipped_; }
  // Largest number of items held at once (how far ahead the producer got).
  std::size_t high_water_items() const { return high_water_; }

 private:
  struct Entry {
    msgs::TopicId topic;
    TimeNs log_time_ns;
    std::size_t offset;  // into bytes_
    std::size_t size;
  };
  // The counters' top bit marks the end: the producer's (no more items) and
  // the consumer's (stop producing). Setting it changes the value, which
  // wakes a waiter.
  static constexpr std::uint64_t kEndBit = std::uint64_t{1} << 63;

  void produce();
  // Where an item of `size` bytes fits, or false while the ring is full.
  bool place(std::size_t size, std::uint64_t pushed, std::uint64_t popped, std::size_t& offset) const;

  runtime::InputSource& source_;
  std::array<bool, msgs::kTopicCount> keep_;
  std::vector<std::byte> bytes_;
  std::vector<Entry> entries_;
  std::atomic<std::uint64_t> pushed_{0};  // items written (producer), | kEndBit at the end
  std::atomic<std::uint64_t> popped_{0};  // items released (consumer), | kEndBit to stop the producer
  std::size_t write_pos_ = 0;             // producer only
  bool holding_ = false;                  // consumer only: the last item returned is still in the ring
  std::uint64_t skipped_ = 0;             // producer; read after the end
  std::size_t high_water_ = 0;            // producer; read after the end
  Status status_;                         // producer; read after the end
  std::thread thread_;
};

}  // namespace rivermap::record
