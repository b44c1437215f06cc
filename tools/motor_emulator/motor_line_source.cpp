#include "tools/motor_emulator/motor_line_source.hpp"

#include <time.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <string>

namespace rivermap::tools::motor_emulator {

namespace {

constexpr double kNsPerS = 1e9;
constexpr double kTwoPi = 6.283185307179586;
constexpr double kMaxRevHz = 100.0;
constexpr double kMaxSyncHz = 1000.0;
constexpr std::uint64_t kMaxCpr = 1u << 24;
constexpr unsigned kMaxOffset = 65535;

std::uint64_t now_monotonic_ns() {
  timespec ts{};
  ::clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::uint64_t>(ts.tv_sec) * 1'000'000'000ULL + static_cast<std::uint64_t>(ts.tv_nsec);
}

void sleep_until_monotonic(std::uint64_t t_ns) {
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(t_ns / 1'000'000'000ULL);
  ts.tv_nsec = static_cast<long>(t_ns % 1'000'000'000ULL);
  while (::clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) != 0) {
  }
}

}  // namespace

Result<MotorConfig> parse_motor_uri(std::string_view uri) {
  constexpr std::string_view kScheme = "gpiod+sim://";
  if (uri.substr(0, kScheme.size()) != kScheme) {
    return Status(ErrorCode::kInvalidArgument, std::string(uri) + ": a motor emulator URI starts gpiod+sim://");
  }
  MotorConfig c;
  c.line_a = c.line_b = c.line_index = -1;
  const std::size_t q = uri.find('?');
  const std::string_view query = q == std::string_view::npos ? std::string_view() : uri.substr(q + 1);
  bool any_line = false;
  std::size_t at = 0;
  while (!query.empty() && at <= query.size()) {
    const std::size_t amp = std::min(query.find('&', at), query.size());
    const std::string kv(query.substr(at, amp - at));
    at = amp + 1;
    const std::size_t eq = kv.find('=');
    if (eq == std::string::npos || eq == 0 || eq + 1 == kv.size()) {
      return Status(ErrorCode::kInvalidArgument, std::string(uri) + ": '" + kv + "' is not key=value");
    }
    const std::string key = kv.substr(0, eq), value = kv.substr(eq + 1);
    char* end = nullptr;
    const double v = std::strtod(value.c_str(), &end);
    if (end == value.c_str() || *end != '\0' || !std::isfinite(v)) {
      return Status(ErrorCode::kInvalidArgument, std::string(uri) + ": " + key + " '" + value + "' is not a number");
    }
    auto line = [&](int& out) -> Status {
      if (v < 0 || v > kMaxOffset || v != std::floor(v)) {
        return Status(ErrorCode::kInvalidArgument, std::string(uri) + ": " + key + " is not a line offset");
      }
      out = static_cast<int>(v);
      any_line = true;
      return Status::ok();
    };
    Status st = Status::ok();
    if (key == "a") st = line(c.line_a);
    else if (key == "b") st = line(c.line_b);
    else if (key == "index") st = line(c.line_index);
    else if (key == "laser_sync") st = line(c.line_laser_sync);
    else if (key == "camera_strobe") st = line(c.line_camera_strobe);
    else if (key == "cpr") {
      if (v < 4 || v > static_cast<double>(kMaxCpr) || v != std::floor(v)) {
        return Status(ErrorCode::kInvalidArgument, std::string(uri) + ": cpr wants a count in [4, 2^24]");
      }
      c.counts_per_rev = static_cast<std::uint32_t>(v);
    } else if (key == "rev_hz") {
      if (!(v > 0) || v > kMaxRevHz) return Status(ErrorCode::kInvalidArgument, std::string(uri) + ": rev_hz wants (0, 100]");
      c.rev_hz = v;
    } else if (key == "laser_sync_hz" || key == "camera_strobe_hz") {
      if (!(v > 0) || v > kMaxSyncHz) {
        return Status(ErrorCode::kInvalidArgument, std::string(uri) + ": " + key + " wants (0, 1000]");
      }
      (key == "laser_sync_hz" ? c.laser_sync_hz : c.camera_strobe_hz) = v;
    } else if (key == "stall_after_s") {
      if (v < 0) return Status(ErrorCode::kInvalidArgument, std::string(uri) + ": stall_after_s wants >= 0");
      c.stall_after_s = v;
    } else {
      return Status(ErrorCode::kInvalidArgument, std::string(uri) + ": unknown key '" + key + "'");
    }
    if (!st) return st;
  }
  if (!any_line) {  // the defaults: A, B, index on 0, 1, 2
    c.line_a = 0;
    c.line_b = 1;
    c.line_index = 2;
  }
  return c;
}

gpio::DriverConfig driver_config(const MotorConfig& motor, const gpio::DriverConfig& base) {
  gpio::DriverConfig c = base;
  c.chip = "motor-emulator";
  c.line_a = motor.line_a;
  c.line_b = motor.line_b;
  c.line_index = motor.line_index;
  c.line_laser_sync = motor.line_laser_sync;
  c.line_camera_strobe = motor.line_camera_strobe;
  c.decoder.counts_per_rev = static_cast<std::int32_t>(motor.counts_per_rev);
  c.sync.laser_rate_hz = motor.laser_sync_hz;
  c.sync.camera_rate_hz = motor.camera_strobe_hz;
  return c;
}

MotorLineSource::MotorLineSource(const MotorConfig& config, std::string name)
    : config_(config), name_(std::move(name)) {
  count_period_ns_ = kNsPerS / (static_cast<double>(config_.counts_per_rev) * config_.rev_hz);
}

Status MotorLineSource::open() {
  open_ = true;
  t0_ns_ = now_monotonic_ns();
  stall_ns_ = config_.stall_after_s > 0 ? t0_ns_ + static_cast<std::uint64_t>(config_.stall_after_s * kNsPerS) : 0;
  quad_k_ = index_n_ = laser_n_ = camera_n_ = 0;
  levels_ = {};
  for (std::size_t g = 0; g < kGens; ++g) advance(static_cast<Gen>(g));
  return Status::ok();
}

Status MotorLineSource::request(std::span<const unsigned> offsets, std::string_view) {
  if (offsets.size() > kMaxLines) return Status(ErrorCode::kInvalidArgument, name_ + ": too many lines");
  req_count_ = 0;
  for (const unsigned o : offsets) req_[req_count_++] = static_cast<int>(o);
  for (std::size_t g = 0; g < kGens; ++g) advance(static_cast<Gen>(g));
  return Status::ok();
}

bool MotorLineSource::requested(int offset) const {
  if (offset < 0) return false;
  for (std::size_t i = 0; i < req_count_; ++i) {
    if (req_[i] == offset) return true;
  }
  return false;
}

// Computes next_[g] from the generator's counter (the counters advance in read()).
void MotorLineSource::advance(Gen g) {
  Next& n = next_[g];
  n.active = false;
  auto stalled = [&](std::uint64_t t) { return stall_ns_ != 0 && t >= stall_ns_; };
  switch (g) {
    case kQuad: {
      if (!requested(config_.line_a) || !requested(config_.line_b)) return;
      n.t_ns = t0_ns_ + static_cast<std::uint64_t>(static_cast<double>(quad_k_) * count_period_ns_);
      const std::uint64_t phase = quad_k_ % 4;
      n.offset = static_cast<unsigned>(phase % 2 == 0 ? config_.line_a : config_.line_b);
      n.edge = phase < 2 ? gpio::Edge::kRising : gpio::Edge::kFalling;
      n.active = !stalled(n.t_ns);
      return;
    }
    case kIndex: {
      if (!requested(config_.line_index)) return;
      const std::uint64_t rev = index_n_ / 2;
      const double t = static_cast<double>(rev) * config_.counts_per_rev * count_period_ns_ +
                       (index_n_ % 2 == 1 ? count_period_ns_ / 4 : 0.0);
      n.t_ns = t0_ns_ + static_cast<std::uint64_t>(t);
      n.offset = static_cast<unsigned>(config_.line_index);
      n.edge = index_n_ % 2 == 0 ? gpio::Edge::kRising : gpio::Edge::kFalling;
      n.active = !stalled(n.t_ns);
      return;
    }
    case kLaser:
    case kCamera: {
      const int line = g == kLaser ? config_.line_laser_sync : config_.line_camera_strobe;
      if (!requested(line)) return;
      const std::uint64_t k = g == kLaser ? laser_n_ : camera_n_;
      const double hz = g == kLaser ? config_.laser_sync_hz : config_.camera_strobe_hz;
      // The first pulse a period after start, so that every pulse has a predecessor.
      const double t = static_cast<double>(k / 2 + 1) * kNsPerS / hz + (k % 2 == 1 ? kPulseWidthNs : 0);
      n.t_ns = t0_ns_ + static_cast<std::uint64_t>(t);
      n.offset = static_cast<unsigned>(line);
      n.edge = k % 2 == 0 ? gpio::Edge::kRising : gpio::Edge::kFalling;
      n.active = true;
      return;
    }
    case kGens: return;
  }
}

std::size_t MotorLineSource::earliest() const {
  std::size_t best = kGens;
  for (std::size_t g = 0; g < kGens; ++g) {
    if (next_[g].active && (best == kGens || next_[g].t_ns < next_[best].t_ns)) best = g;
  }
  return best;
}

Result<gpio::WaitResult> MotorLineSource::wait(int timeout_ms) {
  if (!open_) return Status(ErrorCode::kUnavailable, name_ + ": not open");
  const std::uint64_t now = now_monotonic_ns();
  const std::uint64_t deadline = now + static_cast<std::uint64_t>(std::max(timeout_ms, 0)) * 1'000'000ULL;
  const std::size_t g = earliest();
  if (g != kGens && next_[g].t_ns <= now) return gpio::WaitResult::kReady;
  const std::uint64_t until = g == kGens ? deadline : std::min(deadline, next_[g].t_ns);
  sleep_until_monotonic(until);
  return g != kGens && next_[g].t_ns <= until ? gpio::WaitResult::kReady : gpio::WaitResult::kTimeout;
}

Result<std::size_t> MotorLineSource::read(std::span<gpio::LineEvent> out) {
  if (!open_) return Status(ErrorCode::kUnavailable, name_ + ": not open");
  const std::uint64_t now = now_monotonic_ns();
  std::size_t n = 0;
  while (n < out.size()) {
    const std::size_t g = earliest();
    if (g == kGens || next_[g].t_ns > now) break;
    const Next& e = next_[g];
    out[n++] = {e.offset, e.edge, e.t_ns};
    const int level = e.edge == gpio::Edge::kRising ? 1 : 0;
    switch (static_cast<Gen>(g)) {
      case kQuad:
        levels_[e.offset == static_cast<unsigned>(config_.line_a) ? 0 : 1] = level;
        ++quad_k_;
        break;
      case kIndex:
        levels_[2] = level;
        ++index_n_;
        break;
      case kLaser:
        levels_[3] = level;
        ++laser_n_;
        break;
      case kCamera:
        levels_[4] = level;
        ++camera_n_;
        break;
      case kGens: break;
    }
    advance(static_cast<Gen>(g));
  }
  return n;
}

Result<int> MotorLineSource::level(unsigned offset) {
  const int o = static_cast<int>(offset);
  if (!requested(o)) return Status(ErrorCode::kInvalidArgument, name_ + ": line " + std::to_string(offset) + " not requested");
  if (o == config_.line_a) return levels_[0];
  if (o == config_.line_b) return levels_[1];
  if (o == config_.line_index) return levels_[2];
  if (o == config_.line_laser_sync) return levels_[3];
  return levels_[4];
}

std::uint64_t MotorLineSource::monotonic_now_ns() const { return now_monotonic_ns(); }

double MotorLineSource::true_angle_rad(std::uint64_t monotonic_ns) const {
  std::uint64_t t = monotonic_ns < t0_ns_ ? t0_ns_ : monotonic_ns;
  if (stall_ns_ != 0) t = std::min(t, stall_ns_);
  const double revs = static_cast<double>(t - t0_ns_) * 1e-9 * config_.rev_hz;
  return kTwoPi * (revs - std::floor(revs));
}

}  // namespace rivermap::tools::motor_emulator
