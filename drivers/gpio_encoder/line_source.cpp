#include "drivers/gpio_encoder/line_source.hpp"

#include <gpiod.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <ctime>

namespace rivermap::drivers::gpio_encoder {
namespace {

// v1 uAPI: the kernel keeps at most 16 events per line.
constexpr unsigned kKernelFifo = 16;
// Drain passes per read(): a pass that finds nothing new ends it earlier.
constexpr int kMaxDrainPasses = 4;

std::string errno_text(int err) { return err != 0 ? std::strerror(err) : "unknown error (errno not set)"; }

Status chip_error(ErrorCode code, const std::string& chip, const char* what, int err) {
  return Status(code, "gpio chip '" + chip + "': " + what + ": " + errno_text(err));
}

Status line_error(ErrorCode code, const std::string& chip, unsigned offset, const char* what, int err) {
  return Status(code, "gpio chip '" + chip + "' line " + std::to_string(offset) + ": " + what + ": " + errno_text(err));
}

std::uint64_t read_clock(clockid_t id) {
  timespec ts{};
  clock_gettime(id, &ts);
  return static_cast<std::uint64_t>(ts.tv_sec) * 1'000'000'000ULL + static_cast<std::uint64_t>(ts.tv_nsec);
}

std::uint64_t distance(std::uint64_t a, std::uint64_t b) { return a > b ? a - b : b - a; }

// Stable insertion sort by timestamp: batches are short and nearly sorted
// (one run per line), and std::stable_sort may allocate.
void sort_by_time(std::span<LineEvent> events) {
  for (std::size_t i = 1; i < events.size(); ++i) {
    const LineEvent e = events[i];
    std::size_t j = i;
    while (j > 0 && events[j - 1].timestamp_ns > e.timestamp_ns) {
      events[j] = events[j - 1];
      --j;
    }
    events[j] = e;
  }
}

Status check_offsets(std::span<const unsigned> offsets, const std::string& chip) {
  if (offsets.empty()) return Status(ErrorCode::kInvalidArgument, "gpio chip '" + chip + "': no lines to request");
  if (offsets.size() > LineSource::kMaxLines) {
    return Status(ErrorCode::kCapacity, "gpio chip '" + chip + "': " + std::to_string(offsets.size()) +
                                            " lines requested, at most " + std::to_string(LineSource::kMaxLines));
  }
  for (std::size_t i = 0; i < offsets.size(); ++i) {
    for (std::size_t j = 0; j < i; ++j) {
      if (offsets[i] == offsets[j]) {
        return Status(ErrorCode::kInvalidArgument,
                      "gpio chip '" + chip + "': line " + std::to_string(offsets[i]) + " requested twice");
      }
    }
  }
  return Status::ok();
}

}  // namespace

// ---- GpiodLineSource ----------------------------------------------------------------

GpiodLineSource::GpiodLineSource(std::string chip) : chip_name_(std::move(chip)) {}

GpiodLineSource::~GpiodLineSource() { close(); }

Status GpiodLineSource::open() {
  close();
  if (chip_name_.empty()) return Status(ErrorCode::kInvalidArgument, "gpio chip '': no chip named");
  errno = 0;
  chip_ = gpiod_chip_open_lookup(chip_name_.c_str());
  if (chip_ == nullptr) {
    const int err = errno;
    const ErrorCode code = (err == ENOENT || err == ENODEV) ? ErrorCode::kNotFound : ErrorCode::kUnavailable;
    Status st = chip_error(code, chip_name_, "open", err);
    if (err == EACCES || err == EPERM) {
      return Status(code, st.message() + " (needs read/write access to the chip's /dev/gpiochipN)");
    }
    if (err == ENOTTY) return Status(code, st.message() + " (not a GPIO chip)");
    return st;
  }
  return Status::ok();
}

void GpiodLineSource::release_lines() {
  for (std::size_t i = 0; i < line_count_; ++i) gpiod_line_release(lines_[i]);
  line_count_ = 0;
}

void GpiodLineSource::close() {
  release_lines();
  if (chip_ != nullptr) gpiod_chip_close(chip_);
  chip_ = nullptr;
}

Status GpiodLineSource::request(std::span<const unsigned> offsets, std::string_view consumer) {
  if (chip_ == nullptr) return Status(ErrorCode::kUnavailable, "gpio chip '" + chip_name_ + "': not open");
  if (Status st = check_offsets(offsets, chip_name_); !st) return st;
  release_lines();
  const std::string consumer_z(consumer);
  for (const unsigned offset : offsets) {
    errno = 0;
    gpiod_line* line = gpiod_chip_get_line(chip_, offset);
    if (line == nullptr) {
      const int err = errno;
      release_lines();
      return line_error(ErrorCode::kInvalidArgument, chip_name_, offset, "get line", err);
    }
    errno = 0;
    if (gpiod_line_request_both_edges_events(line, consumer_z.c_str()) != 0) {
      const int err = errno;
      release_lines();
      return line_error(ErrorCode::kUnavailable, chip_name_, offset, "request both-edge events", err);
    }
    lines_[line_count_] = line;
    offsets_[line_count_] = offset;
    ++line_count_;
  }
  return Status::ok();
}

gpiod_line* GpiodLineSource::find_line(unsigned offset) const {
  for (std::size_t i = 0; i < line_count_; ++i) {
    if (offsets_[i] == offset) return lines_[i];
  }
  return nullptr;
}

Result<WaitResult> GpiodLineSource::wait(int timeout_ms) {
  if (line_count_ == 0) return Status(ErrorCode::kUnavailable, "gpio chip '" + chip_name_ + "': no lines requested");
  gpiod_line_bulk bulk;
  gpiod_line_bulk_init(&bulk);
  for (std::size_t i = 0; i < line_count_; ++i) gpiod_line_bulk_add(&bulk, lines_[i]);
  timespec ts{};
  timespec* timeout = nullptr;
  if (timeout_ms >= 0) {
    ts.tv_sec = timeout_ms / 1000;
    ts.tv_nsec = static_cast<long>(timeout_ms % 1000) * 1'000'000L;
    timeout = &ts;
  }
  const int r = gpiod_line_event_wait_bulk(&bulk, timeout, nullptr);
  if (r > 0) return WaitResult::kReady;
  if (r == 0 || errno == EINTR) return WaitResult::kTimeout;
  return chip_error(ErrorCode::kIo, chip_name_, "wait for events", errno);
}

Result<std::size_t> GpiodLineSource::read(std::span<LineEvent> out) {
  if (line_count_ == 0) return Status(ErrorCode::kUnavailable, "gpio chip '" + chip_name_ + "': no lines requested");
  std::size_t n = 0;
  gpiod_line_event buf[kKernelFifo];
  for (int pass = 0; pass < kMaxDrainPasses && n < out.size(); ++pass) {
    gpiod_line_bulk all;
    gpiod_line_bulk ready;
    gpiod_line_bulk_init(&all);
    gpiod_line_bulk_init(&ready);
    for (std::size_t i = 0; i < line_count_; ++i) gpiod_line_bulk_add(&all, lines_[i]);
    timespec zero{};
    const int r = gpiod_line_event_wait_bulk(&all, &zero, &ready);
    if (r < 0 && errno == EINTR) continue;
    if (r < 0) return chip_error(ErrorCode::kIo, chip_name_, "poll events", errno);
    if (r == 0) break;
    for (unsigned k = 0; k < gpiod_line_bulk_num_lines(&ready) && n < out.size(); ++k) {
      gpiod_line* line = gpiod_line_bulk_get_line(&ready, k);
      const unsigned want = static_cast<unsigned>(std::min<std::size_t>(kKernelFifo, out.size() - n));
      const int got = gpiod_line_event_read_multiple(line, buf, want);
      if (got < 0) return line_error(ErrorCode::kIo, chip_name_, gpiod_line_offset(line), "read events", errno);
      for (int i = 0; i < got; ++i) {
        LineEvent& e = out[n++];
        e.offset = gpiod_line_offset(line);
        e.edge = buf[i].event_type == GPIOD_LINE_EVENT_RISING_EDGE ? Edge::kRising : Edge::kFalling;
        e.timestamp_ns = static_cast<std::uint64_t>(buf[i].ts.tv_sec) * 1'000'000'000ULL +
                         static_cast<std::uint64_t>(buf[i].ts.tv_nsec);
      }
    }
  }
  if (n > 0) {
    // Kernels before 5.7 stamp v1 events with CLOCK_REALTIME.
    const std::uint64_t mono = read_clock(CLOCK_MONOTONIC);
    const std::uint64_t real = read_clock(CLOCK_REALTIME);
    if (distance(out[0].timestamp_ns, real) < distance(out[0].timestamp_ns, mono)) {
      for (std::size_t i = 0; i < n; ++i) out[i].timestamp_ns -= real - mono;
    }
  }
  sort_by_time(out.first(n));
  return n;
}

Result<int> GpiodLineSource::level(unsigned offset) {
  gpiod_line* line = find_line(offset);
  if (line == nullptr) {
    return Status(ErrorCode::kInvalidArgument,
                  "gpio chip '" + chip_name_ + "' line " + std::to_string(offset) + ": not requested");
  }
  errno = 0;
  const int v = gpiod_line_get_value(line);
  if (v < 0) return line_error(ErrorCode::kIo, chip_name_, offset, "get value", errno);
  return v;
}

std::uint64_t GpiodLineSource::monotonic_now_ns() const { return read_clock(CLOCK_MONOTONIC); }

// ---- FakeLineSource -----------------------------------------------------------------

FakeLineSource::FakeLineSource(std::string name) : name_(std::move(name)) {}

Status FakeLineSource::open() {
  if (!open_failure_.is_ok()) return open_failure_;
  open_ = true;
  return Status::ok();
}

Status FakeLineSource::request(std::span<const unsigned> offsets, std::string_view consumer) {
  if (!open_) return Status(ErrorCode::kUnavailable, "gpio chip '" + name_ + "': not open");
  if (Status st = check_offsets(offsets, name_); !st) return st;
  requested_.assign(offsets.begin(), offsets.end());
  consumer_ = std::string(consumer);
  for (const unsigned offset : offsets) {
    const bool known = std::any_of(levels_.begin(), levels_.end(), [&](const Level& l) { return l.offset == offset; });
    if (!known) levels_.push_back({offset, 0});
  }
  return Status::ok();
}

void FakeLineSource::set_level(unsigned offset, int level) {
  for (Level& l : levels_) {
    if (l.offset == offset) {
      l.value = level;
      return;
    }
  }
  levels_.push_back({offset, level});
}

Result<WaitResult> FakeLineSource::wait(int /*timeout_ms*/) {
  ++wait_calls_;
  if (!wait_failure_.is_ok()) {
    Status st = std::move(wait_failure_);
    wait_failure_ = Status::ok();
    return st;
  }
  if (!open_) return Status(ErrorCode::kUnavailable, "gpio chip '" + name_ + "': not open");
  return pending() > 0 ? WaitResult::kReady : WaitResult::kTimeout;
}

Result<std::size_t> FakeLineSource::read(std::span<LineEvent> out) {
  if (!open_) return Status(ErrorCode::kUnavailable, "gpio chip '" + name_ + "': not open");
  const std::size_t n = std::min({out.size(), pending(), max_per_read_});
  for (std::size_t i = 0; i < n; ++i) {
    const LineEvent& e = events_[next_ + i];
    out[i] = e;
    for (Level& l : levels_) {
      if (l.offset == e.offset) l.value = e.edge == Edge::kRising ? 1 : 0;
    }
  }
  next_ += n;
  return n;
}

Result<int> FakeLineSource::level(unsigned offset) {
  if (std::find(requested_.begin(), requested_.end(), offset) == requested_.end()) {
    return Status(ErrorCode::kInvalidArgument,
                  "gpio chip '" + name_ + "' line " + std::to_string(offset) + ": not requested");
  }
  for (const Level& l : levels_) {
    if (l.offset == offset) return l.value;
  }
  return 0;
}

}  // namespace rivermap::drivers::gpio_encoder
