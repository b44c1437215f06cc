#include "drivers/gpio_encoder/gpio_encoder_driver.hpp"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numbers>

namespace rivermap::drivers::gpio_encoder {
namespace {

constexpr int kPollSliceMs = 20;      // longest single wait in run(), so stop requests are seen
constexpr int kErrorBackoffMs = 100;  // wait after a failed poll in run()
constexpr int kMaxLineOffset = 65535;
constexpr std::int64_t kMinCpr = 4, kMaxCpr = 16777216;
constexpr std::size_t kLineCount = 5;  // a, b, index, laser_sync, camera_strobe
constexpr std::string_view kUriScheme = "gpiod://";

std::array<int, kLineCount> lines_of(const DriverConfig& c) {
  return {c.line_a, c.line_b, c.line_index, c.line_laser_sync, c.line_camera_strobe};
}

// The line rules, with the lines named in the caller's vocabulary (config
// keys or URI keys); `prefix` starts every message.
Status check_lines(const DriverConfig& c, const std::array<std::string_view, kLineCount>& names,
                   const std::string& prefix) {
  auto err = [&](std::string text) { return Status(ErrorCode::kConfig, prefix + text); };
  const auto lines = lines_of(c);
  auto name = [&](std::size_t i) { return std::string(names[i]); };
  for (std::size_t i = 0; i < kLineCount; ++i) {
    if (lines[i] < -1 || lines[i] > kMaxLineOffset) {
      return err(name(i) + " = " + std::to_string(lines[i]) + " is not a line offset (0.." +
                 std::to_string(kMaxLineOffset) + ", -1 = unused)");
    }
  }
  if ((c.line_a >= 0) != (c.line_b >= 0)) {
    const std::size_t missing = c.line_a >= 0 ? 1 : 0;
    return err(name(missing) + " is missing: the quadrature lines come together (" + name(1 - missing) + " is set)");
  }
  if (c.line_index >= 0 && c.line_a < 0) return err(name(2) + " needs " + name(0) + " and " + name(1));
  bool any = false;
  for (std::size_t i = 0; i < kLineCount; ++i) {
    if (lines[i] < 0) continue;
    any = true;
    for (std::size_t j = 0; j < i; ++j) {
      if (lines[j] == lines[i]) {
        return err(name(i) + " = " + std::to_string(lines[i]) + " is the same line as " + name(j));
      }
    }
  }
  if (!any) return err("no line in use: give " + name(0) + " and " + name(1) + ", or a sync line");
  return Status::ok();
}

bool parse_decimal(std::string_view s, std::int64_t& out) {
  if (s.empty() || s.size() > 12) return false;
  std::int64_t v = 0;
  for (char ch : s) {
    if (ch < '0' || ch > '9') return false;
    v = v * 10 + (ch - '0');
  }
  out = v;
  return true;
}

float to_float_angle(double a) {
  if (!std::isfinite(a)) return std::numeric_limits<float>::quiet_NaN();
  constexpr float kTwoPiF = static_cast<float>(2.0 * std::numbers::pi);  // rounds up: above 2pi
  const float f = static_cast<float>(a);
  return f >= kTwoPiF ? std::nextafter(kTwoPiF, 0.0f) : f;
}

}  // namespace

// ---- config -------------------------------------------------------------------------

Status validate_config(const DriverConfig& config) {
  if (config.chip.empty()) return Status(ErrorCode::kConfig, "gpio_encoder.chip: empty (name a gpiochip)");
  if (config.decoder.counts_per_rev < kMinCpr || config.decoder.counts_per_rev > kMaxCpr) {
    return Status(ErrorCode::kConfig, "gpio_encoder.counts_per_rev = " + std::to_string(config.decoder.counts_per_rev) +
                                          " is outside [4, 16777216] ticks");
  }
  return check_lines(config,
                     {"gpio_encoder.line_a", "gpio_encoder.line_b", "gpio_encoder.line_index",
                      "gpio_encoder.line_laser_sync", "gpio_encoder.line_camera_strobe"},
                     "");
}

Result<DriverConfig> parse_gpiod_uri(std::string_view uri, const DriverConfig& base) {
  const std::string prefix = "gpiod URI '" + std::string(uri) + "': ";
  auto err = [&](std::string text) { return Status(ErrorCode::kConfig, prefix + text); };
  if (uri.substr(0, kUriScheme.size()) != kUriScheme) return err("must start with gpiod://");
  std::string_view rest = uri.substr(kUriScheme.size());
  const std::size_t q = rest.find('?');
  const std::string_view chip = rest.substr(0, q);
  if (chip.empty()) return err("no chip (gpiod://gpiochip0?...)");
  for (char ch : chip) {
    if (ch <= ' ' || ch == '&' || ch == '=' || ch == '#') return err("chip '" + std::string(chip) + "' has a bad character");
  }

  constexpr std::array<std::string_view, 6> kKeys = {"a", "b", "index", "laser_sync", "camera_strobe", "cpr"};
  std::array<bool, kKeys.size()> given{};
  std::array<std::int64_t, kKeys.size()> value{};
  std::string_view query = q == std::string_view::npos ? std::string_view() : rest.substr(q + 1);
  if (q != std::string_view::npos && query.empty()) return err("empty query after '?'");
  while (!query.empty()) {
    const std::size_t amp = query.find('&');
    const std::string_view item = query.substr(0, amp);
    query = amp == std::string_view::npos ? std::string_view() : query.substr(amp + 1);
    if (item.empty() || (amp != std::string_view::npos && query.empty())) return err("empty parameter (stray '&')");
    const std::size_t eq = item.find('=');
    const std::string_view key = item.substr(0, eq);
    std::size_t k = 0;
    while (k < kKeys.size() && kKeys[k] != key) ++k;
    if (k == kKeys.size()) {
      return err("unknown key '" + std::string(key) + "' (known: a, b, index, laser_sync, camera_strobe, cpr)");
    }
    if (eq == std::string_view::npos || eq + 1 == item.size()) return err("key '" + std::string(key) + "' has no value");
    if (given[k]) return err("key '" + std::string(key) + "' given twice");
    const std::string_view text = item.substr(eq + 1);
    std::int64_t v = 0;
    const bool is_cpr = k == 5;
    const bool ok = parse_decimal(text, v) && (is_cpr ? (v >= kMinCpr && v <= kMaxCpr) : v <= kMaxLineOffset);
    if (!ok) {
      return err("key '" + std::string(key) + "' = '" + std::string(text) + "' is not " +
                 (is_cpr ? "a count per revolution (4..16777216)" : "a line offset (0..65535)"));
    }
    given[k] = true;
    value[k] = v;
  }

  DriverConfig c = base;
  c.chip = std::string(chip);
  auto line = [&](std::size_t k) { return given[k] ? static_cast<int>(value[k]) : -1; };
  c.line_a = line(0);
  c.line_b = line(1);
  c.line_index = line(2);
  c.line_laser_sync = line(3);
  c.line_camera_strobe = line(4);
  if (given[5]) c.decoder.counts_per_rev = static_cast<std::int32_t>(value[5]);
  if (Status st = check_lines(c, {"key 'a'", "key 'b'", "key 'index'", "key 'laser_sync'", "key 'camera_strobe'"},
                              prefix);
      !st) {
    return st;
  }
  return c;
}

Result<DriverConfig> GpioEncoderDriver::config_from(const config::Config& cfg, bool lines_required) {
  auto section = cfg.section("gpio_encoder", kDriverParams);
  if (!section) return section.status();
  const config::Section& s = *section;
  DriverConfig c;
  c.chip = s.get_string("chip");
  c.line_a = static_cast<int>(s.get_int("line_a"));
  c.line_b = static_cast<int>(s.get_int("line_b"));
  c.line_index = static_cast<int>(s.get_int("line_index"));
  c.line_laser_sync = static_cast<int>(s.get_int("line_laser_sync"));
  c.line_camera_strobe = static_cast<int>(s.get_int("line_camera_strobe"));
  c.decoder.counts_per_rev = static_cast<std::int32_t>(s.get_int("counts_per_rev"));
  c.decoder.debounce_ns = s.get_int("debounce_ns");
  c.decoder.stall_timeout_ns = s.get_int("stall_timeout_ms") * static_cast<std::int64_t>(kNsPerMs);
  c.decoder.index_tolerance_counts = static_cast<std::int32_t>(s.get_int("index_tolerance_counts"));
  c.decoder.invert_direction = s.get_bool("invert_direction");
  c.decoder.expect_rotation = s.get_bool("expect_rotation");
  c.publish_every_edges = static_cast<int>(s.get_int("publish_every_edges"));
  c.publish_period_ns = s.get_int("publish_period_ms") * static_cast<std::int64_t>(kNsPerMs);
  c.sync.laser_rate_hz = s.get_double("laser_sync_rate_hz");
  c.sync.camera_rate_hz = s.get_double("camera_strobe_rate_hz");
  c.sync.tolerance = s.get_double("sync_tolerance");
  const std::string& uri = s.get_string("uri");
  if (!uri.empty()) {
    for (std::string_view key : {"chip", "line_a", "line_b", "line_index", "line_laser_sync", "line_camera_strobe",
                                 "counts_per_rev"}) {
      if (s.is_set(key)) {
        return Status(ErrorCode::kConfig, "gpio_encoder.uri and gpio_encoder." + std::string(key) +
                                              " are both given: the URI sets chip, lines and counts_per_rev");
      }
    }
    auto parsed = parse_gpiod_uri(uri, c);
    if (!parsed) return Status(ErrorCode::kConfig, "gpio_encoder.uri: " + parsed.status().message());
    c = std::move(parsed.value());
  }
  if (!lines_required && uri.empty()) return c;
  if (Status st = validate_config(c); !st) return st;
  return c;
}

std::int64_t measure_clock_offset_ns(const Clock& mission, const LineSource& source) {
  const std::uint64_t m0 = source.monotonic_now_ns();
  const TimeNs t = mission.now_ns();
  const std::uint64_t m1 = source.monotonic_now_ns();
  const std::uint64_t mid = m0 + (m1 - m0) / 2;
  return static_cast<std::int64_t>(t - mid);  // wrap-around difference
}

// ---- GpioEncoderDriver --------------------------------------------------------------

GpioEncoderDriver::GpioEncoderDriver(const DriverConfig& config, LineSource& source, const Clock& clock,
                                     AngleCallback on_angle, SyncCallback on_sync)
    : config_(config),
      source_(source),
      clock_(clock),
      on_angle_(std::move(on_angle)),
      on_sync_(std::move(on_sync)),
      decoder_(config.decoder),
      stamper_(config.sync) {
  for (int line : lines_of(config_)) {
    if (line >= 0 && offset_count_ < offsets_.size()) offsets_[offset_count_++] = static_cast<unsigned>(line);
  }
  angle_msg_.counts_per_rev(static_cast<std::uint32_t>(decoder_.counts_per_rev()));
  angle_msg_.angle_rad(std::numeric_limits<float>::quiet_NaN());
  angle_msg_.angular_velocity_rad_s(std::numeric_limits<float>::quiet_NaN());
}

GpioEncoderDriver::~GpioEncoderDriver() { stop(); }

void GpioEncoderDriver::set_error(std::string_view text) {
  std::snprintf(health_.last_error.data(), health_.last_error.size(), "%.*s", static_cast<int>(text.size()),
                text.data());
}

Status GpioEncoderDriver::start() {
  stop();
  stop_.store(false);
  auto fail = [&](const Status& st) {
    std::lock_guard lock(mu_);
    ++health_.source_errors;
    health_.fault = true;
    set_error(st.message());
    source_.close();
    return st;
  };
  if (Status st = validate_config(config_); !st) return fail(st);
  if (Status st = source_.open(); !st) return fail(st);
  if (Status st = source_.request({offsets_.data(), offset_count_}, config_.consumer); !st) return fail(st);
  bool a = false, b = false, index = false;
  auto level = [&](int line, bool& out) -> Status {
    if (line < 0) return Status::ok();
    auto v = source_.level(static_cast<unsigned>(line));
    if (!v) return v.status();
    out = *v != 0;
    return Status::ok();
  };
  if (Status st = level(config_.line_a, a); !st) return fail(st);
  if (Status st = level(config_.line_b, b); !st) return fail(st);
  if (Status st = level(config_.line_index, index); !st) return fail(st);

  std::lock_guard lock(mu_);
  offset_ns_ = measure_clock_offset_ns(clock_, source_);
  health_.clock_offset_ns = offset_ns_;
  health_.fault = false;
  decoder_.reset(a, b, index, clock_.now_ns());
  stamper_.reset();
  edges_since_publish_ = 0;
  published_ = false;
  started_ = true;
  return Status::ok();
}

void GpioEncoderDriver::stop() {
  if (started_) source_.close();
  started_ = false;
}

void GpioEncoderDriver::request_stop() {
  {
    std::lock_guard lock(wait_mu_);
    stop_.store(true);
  }
  wait_cv_.notify_all();
}

void GpioEncoderDriver::run() {
  while (!stop_.load()) {
    if (poll_once(kPollSliceMs)) continue;
    std::unique_lock lock(wait_mu_);
    wait_cv_.wait_for(lock, std::chrono::milliseconds(kErrorBackoffMs), [&] { return stop_.load(); });
  }
  stop();
}

void GpioEncoderDriver::fill_angle(TimeNs t_sample_ns) {
  angle_msg_.timestamp_sample(t_sample_ns);
  angle_msg_.angle_rad(to_float_angle(decoder_.angle_rad()));
  angle_msg_.angular_velocity_rad_s(static_cast<float>(decoder_.angular_velocity_rad_s()));
  angle_msg_.count(decoder_.count());
  angle_msg_.revolutions(decoder_.revolutions());
  angle_msg_.indexed(decoder_.indexed());
  edges_since_publish_ = 0;
  published_ = true;
  last_publish_sample_ns_ = t_sample_ns;
  ++health_.angles_published;
}

void GpioEncoderDriver::handle(const LineEvent& e, bool& angle_due, bool& sync_due) {
  const TimeNs t = monotonic_to_mission_ns(e.timestamp_ns, offset_ns_);
  const bool rising = e.edge == Edge::kRising;
  const int line = static_cast<int>(e.offset);
  ++health_.events;
  bool moved = false;
  bool zeroed = false;
  if (line == config_.line_a || line == config_.line_b) {
    ++health_.edges;
    const EdgeOutcome o = decoder_.on_edge(line == config_.line_a ? Channel::kA : Channel::kB, rising, t);
    moved = o != EdgeOutcome::kBounce;
  } else if (line == config_.line_index) {
    zeroed = decoder_.on_index(rising, t) == IndexOutcome::kZeroed;
  } else if (line == config_.line_laser_sync || line == config_.line_camera_strobe) {
    const msg::SyncSource src = line == config_.line_laser_sync ? msg::SYNC_SOURCE_LASER : msg::SYNC_SOURCE_CAMERA;
    sync_due = stamper_.on_edge(src, rising, t, clock_.now_ns(), sync_msg_);
    return;
  } else {
    ++health_.foreign_events;
    return;
  }
  if (!moved && !zeroed) return;
  if (moved) ++edges_since_publish_;
  const TimeNs sample = decoder_.last_edge_ns();  // t, unless the batch was out of order
  const bool every_edge = config_.publish_every_edges <= 0 && config_.publish_period_ns <= 0;
  const bool by_count = config_.publish_every_edges > 0 &&
                        edges_since_publish_ >= static_cast<std::uint64_t>(config_.publish_every_edges);
  const bool by_time = config_.publish_period_ns > 0 &&
                       (!published_ || sample - last_publish_sample_ns_ >= static_cast<TimeNs>(config_.publish_period_ns));
  if (zeroed || every_edge || by_count || by_time) {
    fill_angle(zeroed ? t : sample);
    angle_due = true;
  }
}

Status GpioEncoderDriver::poll_once(int timeout_ms) {
  if (!started_) return Status(ErrorCode::kUnavailable, "gpio_encoder: not started");
  auto fail = [&](const Status& st) {
    std::lock_guard lock(mu_);
    ++health_.source_errors;
    health_.fault = true;
    set_error(st.message());
    return st;
  };
  const Result<WaitResult> w = source_.wait(timeout_ms);
  if (!w) return fail(w.status());
  if (*w == WaitResult::kReady) {
    const Result<std::size_t> n = source_.read(events_);
    if (!n) return fail(n.status());
    if (*n == events_.size()) {
      std::lock_guard lock(mu_);
      ++health_.full_reads;
    }
    for (std::size_t i = 0; i < *n; ++i) {
      bool angle_due = false, sync_due = false;
      {
        std::lock_guard lock(mu_);
        handle(events_[i], angle_due, sync_due);
        if (angle_due) angle_msg_.timestamp(clock_.now_ns());
      }
      // The messages are only written by this thread, so reading them unlocked is safe.
      if (angle_due && on_angle_) on_angle_(angle_msg_);
      if (sync_due && on_sync_) on_sync_(sync_msg_);
    }
  }
  bool stall_due = false;
  {
    std::lock_guard lock(mu_);
    const TimeNs now = clock_.now_ns();
    if (decoder_.update_stall(now)) {
      std::snprintf(health_.last_error.data(), health_.last_error.size(),
                    "stalled: no sweep encoder motion for %lld ms while rotation is expected",
                    static_cast<long long>(config_.decoder.stall_timeout_ns / static_cast<std::int64_t>(kNsPerMs)));
      fill_angle(now);
      angle_msg_.timestamp(now);
      stall_due = true;
    }
    health_.fault = decoder_.stalled();
  }
  if (stall_due && on_angle_) on_angle_(angle_msg_);
  return Status::ok();
}

std::int64_t GpioEncoderDriver::clock_offset_ns() const {
  std::lock_guard lock(mu_);
  return offset_ns_;
}

double GpioEncoderDriver::angle_at(TimeNs t_ns) const {
  std::lock_guard lock(mu_);
  return decoder_.angle_at(t_ns);
}

void GpioEncoderDriver::set_expect_rotation(bool expect) {
  std::lock_guard lock(mu_);
  decoder_.set_expect_rotation(expect, clock_.now_ns());
}

DriverHealth GpioEncoderDriver::health() const {
  std::lock_guard lock(mu_);
  DriverHealth h = health_;
  const DecoderCounters& d = decoder_.counters();
  h.steps = d.steps;
  h.illegal_transitions = d.illegal_transitions;
  h.corrected_cycles = d.corrected_cycles;
  h.bounces_filtered = d.bounces_filtered;
  h.index_pulses = d.index_pulses;
  h.index_errors = d.index_errors;
  h.last_index_error_counts = d.last_index_error;
  h.stalls = d.stalls;
  h.stalled = decoder_.stalled();
  const SyncCounters& laser = stamper_.counters(msg::SYNC_SOURCE_LASER);
  const SyncCounters& camera = stamper_.counters(msg::SYNC_SOURCE_CAMERA);
  h.laser_pulses = laser.pulses;
  h.camera_pulses = camera.pulses;
  h.laser_glitches = laser.glitches;
  h.camera_glitches = camera.glitches;
  h.glitches = laser.glitches + camera.glitches;
  return h;
}

}  // namespace rivermap::drivers::gpio_encoder
