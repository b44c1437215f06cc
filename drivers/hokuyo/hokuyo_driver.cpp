#include "drivers/hokuyo/hokuyo_driver.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>

namespace rivermap::drivers::hokuyo {
namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;
constexpr double kAngleMin_rad = -135.0 * kDeg;  // step 0 (front = step 540)
constexpr double kAngleIncrement_rad = 360.0 / scip::kStepsPerRev * kDeg;
constexpr TimeNs kScanPeriod_ns = 25 * kNsPerMs;  // 2400 rpm
constexpr TimeNs kTimeIncrement_ns = kScanPeriod_ns / scip::kStepsPerRev;
constexpr float kRangeMin_m = 0.1f, kRangeMax_m = 30.0f;
constexpr std::uint32_t kSensorTimeUnknown = 0xFFFFFFFF;
constexpr std::int64_t kNsPerMsSigned = static_cast<std::int64_t>(kNsPerMs);
constexpr int kPollSliceMs = 20;  // longest single wait, so stop requests are seen

void copy_text(std::array<char, 64>& dst, std::string_view src) {
  const std::size_t n = std::min(src.size(), dst.size() - 1);
  std::memcpy(dst.data(), src.data(), n);
  dst[n] = '\0';
}

std::uint16_t status_number(std::string_view s) {
  auto hex = [](char c) -> unsigned {
    if (c >= '0' && c <= '9') return static_cast<unsigned>(c - '0');
    if (c >= 'A' && c <= 'Z') return static_cast<unsigned>(c - 'A' + 10);
    return 0;
  };
  return s.size() == 2 ? static_cast<std::uint16_t>(hex(s[0]) * 16 + hex(s[1])) : 0;
}

std::uint32_t to_u32(std::string_view s) {
  std::uint32_t v = 0;
  for (char c : s) {
    if (c < '0' || c > '9') break;
    v = v * 10 + static_cast<std::uint32_t>(c - '0');
  }
  return v;
}

}  // namespace

const char* error_kind_name(ErrorKind k) {
  switch (k) {
    case ErrorKind::kChecksum: return "checksum";
    case ErrorKind::kMalformed: return "malformed";
    case ErrorKind::kTruncated: return "truncated";
    case ErrorKind::kTimeout: return "timeout";
    case ErrorKind::kDisconnect: return "disconnect";
    case ErrorKind::kDevice: return "device status";
    case ErrorKind::kHandshake: return "handshake";
    case ErrorKind::kCount: break;
  }
  return "unknown";
}

// ---- ClockMapper -------------------------------------------------------------------

void ClockMapper::reset() { *this = ClockMapper(); }

std::int64_t ClockMapper::unwrap(std::uint32_t raw_ms) {
  const std::int64_t raw = static_cast<std::int64_t>(raw_ms & scip::kTimestampMask);
  if (!have_last_) {
    have_last_ = true;
    last_ms_ = raw;
    return raw;
  }
  std::int64_t d = (raw - (last_ms_ & (kWrapMs - 1))) & (kWrapMs - 1);
  if (d >= kWrapMs / 2) d -= kWrapMs;  // a step back: jitter or a re-sent scan, not a wrap
  const std::int64_t u = last_ms_ + d;
  if (d > 0 && (u / kWrapMs) != (last_ms_ / kWrapMs)) ++wraps_;
  last_ms_ = u;
  return u;
}

void ClockMapper::set_offset(std::int64_t offset_ns, std::int64_t at_ms) {
  offset_ns_ = offset_ns;
  ref_ms_ = at_ms;
  drift_ppm_ = 0;
  win_count_ = 0;
  cur_n_ = 0;
}

void ClockMapper::observe(std::int64_t sensor_ms, TimeNs arrival_ns, int window_scans) {
  const std::int64_t d = static_cast<std::int64_t>(arrival_ns) - sensor_ms * kNsPerMsSigned;
  if (cur_n_ == 0 || d < cur_min_ns_) cur_min_ns_ = d;
  if (cur_n_ == 0) cur_first_ms_ = sensor_ms;
  if (++cur_n_ < window_scans) return;
  // Window done: the minimum is offset + the shortest latency; its slope is the drift.
  const std::size_t slot = win_count_ % kWindows;
  win_ms_[slot] = (cur_first_ms_ + sensor_ms) / 2;
  win_min_ns_[slot] = cur_min_ns_;
  ++win_count_;
  cur_n_ = 0;
  const std::size_t n = std::min(win_count_, kWindows);
  if (n < 3) return;
  double mx = 0, my = 0;
  for (std::size_t i = 0; i < n; ++i) {
    mx += static_cast<double>(win_ms_[i] - ref_ms_);
    my += static_cast<double>(win_min_ns_[i] - offset_ns_);
  }
  mx /= static_cast<double>(n);
  my /= static_cast<double>(n);
  double sxx = 0, sxy = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const double x = static_cast<double>(win_ms_[i] - ref_ms_) - mx;
    sxx += x * x;
    sxy += x * (static_cast<double>(win_min_ns_[i] - offset_ns_) - my);
  }
  if (sxx <= 0) return;
  const double ppm = sxy / sxx;  // ns per ms = ppm
  if (std::fabs(ppm) <= kMaxDriftPpm) drift_ppm_ = ppm;
}

TimeNs ClockMapper::to_mission(std::int64_t sensor_ms) const {
  const double drift_ns = drift_ppm_ * static_cast<double>(sensor_ms - ref_ms_);
  const std::int64_t t = sensor_ms * kNsPerMsSigned + offset_ns_ + static_cast<std::int64_t>(std::llround(drift_ns));
  return t > 0 ? static_cast<TimeNs>(t) : 0;
}

// ---- HokuyoDriver ------------------------------------------------------------------

HokuyoDriver::HokuyoDriver(const DriverConfig& config, Transport& transport, const Clock& clock, ScanCallback on_scan)
    : config_(config), transport_(transport), clock_(clock), on_scan_(std::move(on_scan)) {
  msg_.ranges_m().resize(scip::kMaxSteps);
  if (config_.intensity) {
    msg_.intensities().resize(scip::kMaxSteps);
  } else {
    msg_.intensities().clear();
  }
  msg_.angle_min_rad(static_cast<float>(kAngleMin_rad));
  msg_.angle_increment_rad(static_cast<float>(kAngleIncrement_rad));
  msg_.time_increment_ns(static_cast<std::uint32_t>(kTimeIncrement_ns));
  msg_.scan_period_ns(static_cast<std::uint32_t>(kScanPeriod_ns));
  msg_.range_min_m(kRangeMin_m);
  msg_.range_max_m(kRangeMax_m);
  msg_.sweep_angle_start_rad(std::numeric_limits<float>::quiet_NaN());
  msg_.sweep_angle_end_rad(std::numeric_limits<float>::quiet_NaN());
  msg_.sensor_time_ms(kSensorTimeUnknown);
  for (auto& p : pulses_) p.store(0, std::memory_order_relaxed);
}

HokuyoDriver::~HokuyoDriver() = default;

Result<DriverConfig> HokuyoDriver::config_from(const config::Config& cfg) {
  auto section = cfg.section("hokuyo", kDriverParams);
  if (!section) return section.status();
  DriverConfig c;
  c.intensity = section->get_bool("intensity");
  c.read_timeout_ms = static_cast<int>(section->get_int("read_timeout_ms"));
  c.command_timeout_ms = static_cast<int>(section->get_int("command_timeout_ms"));
  c.backoff_max_ms = static_cast<int>(section->get_int("backoff_max_ms"));
  c.use_sync_pulse = section->get_bool("use_sync_pulse");
  c.sync_pulse_offset_ns = section->get_int("sync_pulse_offset_ns");
  return c;
}

void HokuyoDriver::count_error(ErrorKind kind, std::string_view text) {
  std::lock_guard lock(health_mu_);
  ++health_.errors[static_cast<std::size_t>(kind)];
  std::snprintf(health_.last_error.data(), health_.last_error.size(), "%s: %.*s", error_kind_name(kind),
                static_cast<int>(text.size()), text.data());
}

void HokuyoDriver::disconnect(ErrorKind kind, std::string_view text) {
  count_error(kind, text);
  transport_.close();
  streaming_ = false;
  backoff_ms_ = backoff_ms_ == 0 ? config_.backoff_initial_ms : std::min(backoff_ms_ * 2, config_.backoff_max_ms);
  next_attempt_ns_ = clock_.now_ns() + static_cast<TimeNs>(backoff_ms_) * kNsPerMs;
}

void HokuyoDriver::set_sync_pulse(TimeNs t_ns) {
  const std::size_t i = pulse_next_.fetch_add(1, std::memory_order_acq_rel) % kPulseRing;
  pulses_[i].store(t_ns, std::memory_order_release);
}

DriverHealth HokuyoDriver::health() const {
  std::lock_guard lock(health_mu_);
  return health_;
}

DeviceInfo HokuyoDriver::device_info() const {
  std::lock_guard lock(health_mu_);
  return info_;
}

void HokuyoDriver::handle_bytes(std::string_view bytes, TimeNs arrival_ns) {
  parser_.feed(bytes, [&](const scip::Line& line) {
    switch (assembler_.push(line)) {
      case scip::ReplyAssembler::Event::kReply:
        handle_reply(assembler_.reply(), arrival_ns);
        break;
      case scip::ReplyAssembler::Event::kError:
        // Only the stream's errors count; handshake noise is retried by its command.
        if (assembler_.error() == scip::ReplyError::kChecksum) {
          count_error(ErrorKind::kChecksum, "line with a wrong sum, reply dropped");
        } else {
          count_error(ErrorKind::kMalformed, "malformed line, reply dropped");
        }
        break;
      case scip::ReplyAssembler::Event::kNone:
        break;
    }
  });
}

void HokuyoDriver::handle_reply(const scip::Reply& reply, TimeNs arrival_ns) {
  if (want_reply_ && !got_reply_ && reply.echo == want_echo_) {
    got_status_ = {reply.status[0], reply.status[1]};
    got_line_count_ = std::min(reply.lines.size(), got_lines_.size());
    for (std::size_t i = 0; i < got_line_count_; ++i) {
      const std::size_t n = std::min(reply.lines[i].size(), got_lines_[i].size());
      std::memcpy(got_lines_[i].data(), reply.lines[i].data(), n);
      got_line_len_[i] = n;
    }
    got_reply_ = true;
    return;
  }
  const bool scan_echo = reply.echo.size() >= 2 && reply.echo[0] == 'M' && (reply.echo[1] == 'D' || reply.echo[1] == 'E');
  if (!scan_echo || !streaming_) return;  // stale replies from before this connection
  if (reply.status == scip::kStatusOk) return;  // the MD acknowledgement
  if (reply.status != scip::kStatusData) {
    {
      std::lock_guard lock(health_mu_);
      health_.last_device_status = status_number(reply.status);
    }
    count_error(ErrorKind::kDevice, reply.status);
    return;
  }
  const scip::ScanError e = scip::decode_scan(reply, scan_data_);
  if (e != scip::ScanError::kNone) {
    count_error(e == scip::ScanError::kTruncated ? ErrorKind::kTruncated : ErrorKind::kMalformed, scip::scan_error_name(e));
    return;
  }
  if (scan_data_.steps != scip::kMaxSteps || scan_data_.has_intensity != config_.intensity) {
    count_error(ErrorKind::kMalformed, "scan of another request");
    return;
  }
  const std::uint64_t wraps_before = clock_map_.wraps();
  const std::int64_t sensor_ms = clock_map_.unwrap(scan_data_.timestamp_ms);
  clock_map_.observe(sensor_ms, arrival_ns, config_.drift_window_scans);

  std::copy(scan_data_.ranges_m.begin(), scan_data_.ranges_m.end(), msg_.ranges_m().begin());
  if (config_.intensity) std::copy(scan_data_.intensities.begin(), scan_data_.intensities.end(), msg_.intensities().begin());
  msg_.timestamp_sample(stamp(sensor_ms));
  msg_.timestamp(arrival_ns);
  msg_.scan_seq(scan_seq_++);
  msg_.sensor_time_ms(scan_data_.timestamp_ms);
  msg_.status(0);
  {
    std::lock_guard lock(health_mu_);
    ++health_.scans;
    health_.timestamp_wraps += clock_map_.wraps() - wraps_before;
    health_.drift_ppm = clock_map_.drift_ppm();
  }
  if (on_scan_) on_scan_(msg_);
}

TimeNs HokuyoDriver::stamp(std::int64_t sensor_ms) {
  const TimeNs predicted = clock_map_.to_mission(sensor_ms);
  if (!config_.use_sync_pulse) return predicted;
  const std::int64_t want = static_cast<std::int64_t>(predicted) + config_.sync_pulse_offset_ns;
  std::int64_t best = 0, best_err = std::numeric_limits<std::int64_t>::max();
  for (const auto& p : pulses_) {
    const std::int64_t t = static_cast<std::int64_t>(p.load(std::memory_order_acquire));
    if (t == 0) continue;
    const std::int64_t err = t > want ? t - want : want - t;
    if (err < best_err) {
      best_err = err;
      best = t;
    }
  }
  std::lock_guard lock(health_mu_);
  if (best_err > config_.sync_pulse_tolerance_ns) {
    ++health_.sync_pulses_missed;
    return predicted;
  }
  ++health_.sync_pulses_used;
  return static_cast<TimeNs>(best - config_.sync_pulse_offset_ns);
}

Status HokuyoDriver::command(std::string_view cmd, TimeNs* t_done) {
  std::array<char, 40> line{};
  if (cmd.size() + 1 > line.size()) return Status(ErrorCode::kInternal, "command too long");
  std::memcpy(line.data(), cmd.data(), cmd.size());
  line[cmd.size()] = scip::kLf;
  want_echo_ = cmd;
  want_reply_ = true;
  got_reply_ = false;
  if (Status st = transport_.write(std::string_view(line.data(), cmd.size() + 1), config_.command_timeout_ms); !st) {
    want_reply_ = false;
    return st;
  }
  const TimeNs deadline = clock_.now_ns() + static_cast<TimeNs>(config_.command_timeout_ms) * kNsPerMs;
  while (!got_reply_) {
    const TimeNs now = clock_.now_ns();
    if (now >= deadline || stop_.load(std::memory_order_acquire)) {
      want_reply_ = false;
      return Status(ErrorCode::kTimeout, transport_.name() + ": no reply to " + std::string(cmd));
    }
    const int wait_ms = static_cast<int>(std::min<TimeNs>((deadline - now) / kNsPerMs + 1, kPollSliceMs));
    auto n = transport_.read(read_buf_, wait_ms);
    if (!n) {
      want_reply_ = false;
      return n.status();
    }
    if (*n > 0) handle_bytes(std::string_view(read_buf_.data(), *n), clock_.now_ns());
  }
  want_reply_ = false;
  if (t_done) *t_done = clock_.now_ns();
  return Status::ok();
}

Status HokuyoDriver::handshake() {
  // A stream left running by a previous connection: stop it; no reply is fine.
  if (Status st = command("QT"); !st && st.code() != ErrorCode::kTimeout) return st;
  if (Status st = command("SCIP2.0"); !st) return st;
  const std::string_view s20(got_status_.data(), 2);
  if (s20 != scip::kStatusOk && s20 != scip::kStatusUndefinedCommand) {
    return Status(ErrorCode::kUnsupported, transport_.name() + ": SCIP2.0 refused, status " + std::string(s20));
  }
  auto value = [&](std::string_view key) -> std::string_view {
    for (std::size_t i = 0; i < got_line_count_; ++i) {
      const auto kv = scip::parse_key_value(std::string_view(got_lines_[i].data(), got_line_len_[i]));
      if (kv && kv->key == key) return kv->value;
    }
    return {};
  };
  auto expect_ok = [&](std::string_view cmd) -> Status {
    if (Status st = command(cmd); !st) return st;
    const std::string_view s(got_status_.data(), 2);
    if (s != scip::kStatusOk) {
      return Status(ErrorCode::kUnavailable, transport_.name() + ": " + std::string(cmd) + " status " + std::string(s));
    }
    return Status::ok();
  };
  DeviceInfo info;
  if (Status st = expect_ok("VV"); !st) return st;
  copy_text(info.vendor, value("VEND"));
  copy_text(info.product, value("PROD"));
  copy_text(info.firmware, value("FIRM"));
  copy_text(info.protocol, value("PROT"));
  copy_text(info.serial, value("SERI"));
  if (Status st = expect_ok("PP"); !st) return st;
  info.amin = to_u32(value("AMIN"));
  info.amax = to_u32(value("AMAX"));
  info.ares = to_u32(value("ARES"));
  info.afrt = to_u32(value("AFRT"));
  info.scan_rpm = to_u32(value("SCAN"));
  if (info.amin != scip::kFirstStep || info.amax != scip::kLastStep || info.ares != scip::kStepsPerRev ||
      info.afrt != scip::kFrontStep) {
    return Status(ErrorCode::kUnsupported, transport_.name() + ": not a UTM-30LX (PP AMIN/AMAX/ARES/AFRT " +
                                               std::to_string(info.amin) + "/" + std::to_string(info.amax) + "/" +
                                               std::to_string(info.ares) + "/" + std::to_string(info.afrt) + ")");
  }
  if (Status st = expect_ok("II"); !st) return st;
  std::lock_guard lock(health_mu_);
  info_ = info;
  return Status::ok();
}

Status HokuyoDriver::sync_clock() {
  if (Status st = command("TM0"); !st) return st;
  // "02": already in adjust mode (a previous connection died inside TM).
  const std::string_view s0(got_status_.data(), 2);
  if (s0 != scip::kStatusOk && s0 != "02") return Status(ErrorCode::kUnavailable, transport_.name() + ": TM0 status " + std::string(s0));
  constexpr int kMaxSamples = 32;
  std::array<std::int64_t, kMaxSamples> offsets{};
  int n = 0;
  std::int64_t last_ms = 0;
  for (int i = 0; i < std::min(config_.tm_samples, kMaxSamples); ++i) {
    const TimeNs t_req = clock_.now_ns();
    TimeNs t_resp = 0;
    if (Status st = command("TM1", &t_resp); !st) return st;
    if (got_line_count_ < 1 || got_line_len_[0] != scip::kTimestampChars) continue;
    const auto ts = scip::decode(std::string_view(got_lines_[0].data(), got_line_len_[0]));
    if (!ts) continue;
    last_ms = clock_map_.unwrap(*ts);
    if (t_resp - t_req > static_cast<TimeNs>(config_.tm_max_rtt_ms) * kNsPerMs) continue;
    const std::int64_t mid = static_cast<std::int64_t>(t_req + (t_resp - t_req) / 2);
    offsets[static_cast<std::size_t>(n++)] = mid - last_ms * kNsPerMsSigned;
  }
  if (Status st = command("TM2"); !st) return st;
  if (n == 0) return Status(ErrorCode::kUnavailable, transport_.name() + ": no usable TM1 reply");
  std::sort(offsets.begin(), offsets.begin() + n);
  const std::int64_t median = offsets[static_cast<std::size_t>(n / 2)];
  clock_map_.set_offset(median, last_ms);
  std::lock_guard lock(health_mu_);
  health_.clock_offset_ms = static_cast<double>(median) / 1e6;
  return Status::ok();
}

Status HokuyoDriver::connect() {
  transport_.close();
  streaming_ = false;
  parser_.reset();
  assembler_.reset();
  clock_map_.reset();  // the device may have reset: its counter is a new epoch
  if (Status st = transport_.open(); !st) return st;
  Status st = handshake();
  if (st) st = sync_clock();
  if (st) {
    scip::ScanRequest req;
    req.intensity = config_.intensity;
    std::array<char, 16> md{};
    const std::size_t n = scip::format_scan_request(req, md);
    streaming_ = true;  // scans in the same read as the acknowledgement are kept
    st = command(std::string_view(md.data(), n));
    if (st && std::string_view(got_status_.data(), 2) != scip::kStatusOk) {
      st = Status(ErrorCode::kUnavailable, transport_.name() + ": MD status " + std::string(got_status_.data(), 2));
    }
  }
  if (!st) {
    streaming_ = false;
    transport_.close();
    return st;
  }
  last_byte_ns_ = clock_.now_ns();
  backoff_ms_ = 0;
  std::lock_guard lock(health_mu_);
  ++health_.connects;
  return Status::ok();
}

bool HokuyoDriver::backoff_wait(int ms) {
  std::unique_lock lock(wait_mu_);
  return !wait_cv_.wait_for(lock, std::chrono::milliseconds(ms), [&] { return stop_.load(std::memory_order_acquire); });
}

bool HokuyoDriver::poll_once(int timeout_ms) {
  if (stop_.load(std::memory_order_acquire)) return false;
  if (!streaming_) {
    const TimeNs now = clock_.now_ns();
    if (now < next_attempt_ns_) {
      const int wait_ms = static_cast<int>(std::min<TimeNs>((next_attempt_ns_ - now) / kNsPerMs + 1, static_cast<TimeNs>(timeout_ms)));
      return backoff_wait(wait_ms);
    }
    if (Status st = connect(); !st) {
      {
        std::lock_guard lock(health_mu_);
        ++health_.connect_failures;
      }
      disconnect(ErrorKind::kHandshake, st.message());
    }
    return !stop_.load(std::memory_order_acquire);
  }
  auto n = transport_.read(read_buf_, std::min(timeout_ms, config_.read_timeout_ms));
  const TimeNs now = clock_.now_ns();
  if (!n) {
    disconnect(ErrorKind::kDisconnect, n.status().message());
    return !stop_.load(std::memory_order_acquire);
  }
  if (*n == 0) {
    if (now - last_byte_ns_ > static_cast<TimeNs>(config_.read_timeout_ms) * kNsPerMs) {
      disconnect(ErrorKind::kTimeout, "no data while streaming");
    }
    return !stop_.load(std::memory_order_acquire);
  }
  last_byte_ns_ = now;
  handle_bytes(std::string_view(read_buf_.data(), *n), now);
  return !stop_.load(std::memory_order_acquire);
}

void HokuyoDriver::run() {
  while (poll_once(kPollSliceMs * 5)) {
  }
  stop();
}

void HokuyoDriver::request_stop() {
  {
    std::lock_guard lock(wait_mu_);
    stop_.store(true, std::memory_order_release);
  }
  wait_cv_.notify_all();
}

void HokuyoDriver::stop() {
  if (transport_.is_open()) {
    const bool was_stopping = stop_.exchange(false);  // command() bails out while stop_ is set
    // Best effort: the device may already be gone, which is not an error here.
    if (Status st = command("QT"); !st) count_error(ErrorKind::kHandshake, st.message());
    if (Status st = command("RS"); !st) count_error(ErrorKind::kHandshake, st.message());
    stop_.store(was_stopping);
  }
  streaming_ = false;
  transport_.close();
}

}  // namespace rivermap::drivers::hokuyo
