// The GPIO seam under the encoder driver: a set of input lines on one chip,
// each requested for both-edge events, and the kernel's edge events with
// their timestamps. The real source is libgpiod 1.6 (character device, v1
// uAPI); tests use FakeLineSource, which replays a scripted edge sequence.
// Every OS error comes back as a Status naming the chip (and the line) and
// the errno text; nothing throws.
//
// Contract of every LineSource:
//   open()        opens the chip; a missing chip is kNotFound, a chip that
//                 cannot be opened (permission denied, not a gpiochip) is
//                 kUnavailable.
//   request()     requests both-edge events on these offsets (at most
//                 kMaxLines, distinct), releasing any earlier request.
//   wait()        blocks at most timeout_ms (< 0: no limit) for an event on a
//                 requested line.
//   read()        copies pending events into `out` without blocking, in
//                 timestamp order, and returns how many (0 = none pending).
//   level()       the current level (0/1) of a requested line.
//   monotonic_now_ns()  now on the clock of the event timestamps
//                 (CLOCK_MONOTONIC for the real source, scripted in the fake).
// wait() and read() do not allocate.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "platform/core/status.hpp"

struct gpiod_chip;
struct gpiod_line;

namespace rivermap::drivers::gpio_encoder {

enum class Edge : std::uint8_t { kRising, kFalling };

struct LineEvent {
  unsigned offset = 0;            // line offset on the chip
  Edge edge = Edge::kRising;
  std::uint64_t timestamp_ns = 0;  // [ns] kernel edge time, CLOCK_MONOTONIC
};

enum class WaitResult : std::uint8_t { kTimeout, kReady };

class LineSource {
 public:
  static constexpr std::size_t kMaxLines = 8;

  virtual ~LineSource() = default;
  virtual Status open() = 0;
  virtual Status request(std::span<const unsigned> offsets, std::string_view consumer) = 0;
  virtual Result<WaitResult> wait(int timeout_ms) = 0;
  virtual Result<std::size_t> read(std::span<LineEvent> out) = 0;
  virtual Result<int> level(unsigned offset) = 0;
  virtual std::uint64_t monotonic_now_ns() const = 0;
  virtual void close() = 0;
  virtual bool is_open() const = 0;
  virtual const std::string& name() const = 0;
};

// libgpiod 1.6. `chip` is anything gpiod_chip_open_lookup() takes: a name
// ("gpiochip0"), a number ("0"), a label or a path ("/dev/gpiochip0").
// Kernel v1 events carry CLOCK_MONOTONIC since Linux 5.7 (CLOCK_REALTIME
// before); read() detects a REALTIME stamp (nearer to the realtime clock
// than to the monotonic one) and moves it onto CLOCK_MONOTONIC.
// One event fd per line: read() drains every ready line until a pass finds
// nothing new and then sorts the batch by timestamp, so that A and B edges
// come in their true order.
class GpiodLineSource final : public LineSource {
 public:
  explicit GpiodLineSource(std::string chip);
  ~GpiodLineSource() override;
  GpiodLineSource(const GpiodLineSource&) = delete;
  GpiodLineSource& operator=(const GpiodLineSource&) = delete;

  Status open() override;
  Status request(std::span<const unsigned> offsets, std::string_view consumer) override;
  Result<WaitResult> wait(int timeout_ms) override;
  Result<std::size_t> read(std::span<LineEvent> out) override;
  Result<int> level(unsigned offset) override;
  std::uint64_t monotonic_now_ns() const override;
  void close() override;
  bool is_open() const override { return chip_ != nullptr; }
  const std::string& name() const override { return chip_name_; }

 private:
  void release_lines();
  gpiod_line* find_line(unsigned offset) const;

  std::string chip_name_;
  gpiod_chip* chip_ = nullptr;
  std::array<gpiod_line*, kMaxLines> lines_{};
  std::array<unsigned, kMaxLines> offsets_{};
  std::size_t line_count_ = 0;
};

// Scripted source for tests: events queued with push() are handed out by
// read() in queue order (at most max_per_read per call), wait() reports
// kReady while any are queued and kTimeout (without sleeping) otherwise.
// Levels start at set_level() values (0 by default) and follow the events.
// Queue before the code under test runs: read() and wait() do not allocate.
class FakeLineSource final : public LineSource {
 public:
  explicit FakeLineSource(std::string name = "fake-gpiochip");

  Status open() override;
  Status request(std::span<const unsigned> offsets, std::string_view consumer) override;
  Result<WaitResult> wait(int timeout_ms) override;
  Result<std::size_t> read(std::span<LineEvent> out) override;
  Result<int> level(unsigned offset) override;
  std::uint64_t monotonic_now_ns() const override { return monotonic_now_ns_; }
  void close() override { open_ = false; }
  bool is_open() const override { return open_; }
  const std::string& name() const override { return name_; }

  // Script.
  void reserve(std::size_t events) { events_.reserve(events); }
  void push(const LineEvent& e) { events_.push_back(e); }
  void push(unsigned offset, Edge edge, std::uint64_t t_ns) { events_.push_back({offset, edge, t_ns}); }
  void set_level(unsigned offset, int level);
  void set_monotonic_now(std::uint64_t t_ns) { monotonic_now_ns_ = t_ns; }
  void set_max_per_read(std::size_t n) { max_per_read_ = n; }
  // open() fails with this until fail_open(Status::ok()).
  void fail_open(Status status) { open_failure_ = std::move(status); }
  // The next wait() returns this error (once).
  void fail_next_wait(Status status) { wait_failure_ = std::move(status); }

  // Inspection.
  std::span<const unsigned> requested() const { return {requested_.data(), requested_.size()}; }
  const std::string& consumer() const { return consumer_; }
  std::size_t pending() const { return events_.size() - next_; }
  int wait_calls() const { return wait_calls_; }

 private:
  std::string name_;
  bool open_ = false;
  Status open_failure_;
  Status wait_failure_;
  std::vector<unsigned> requested_;
  std::string consumer_;
  std::vector<LineEvent> events_;
  std::size_t next_ = 0;
  std::size_t max_per_read_ = static_cast<std::size_t>(-1);
  std::uint64_t monotonic_now_ns_ = 0;
  struct Level {
    unsigned offset;
    int value;
  };
  std::vector<Level> levels_;
  int wait_calls_ = 0;
};

}  // namespace rivermap::drivers::gpio_encoder
