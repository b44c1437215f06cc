#include "modules/sensor_watchdog/sensor_watchdog.hpp"

#include <cmath>

namespace rivermap::modules {

namespace {
constexpr std::array<const char*, SensorWatchdog::kStreams> kStreamNames = {"laser", "encoder", "imu", "gps",
                                                                           "altimeter"};
constexpr std::size_t kSmallDepth = 8;  // small sensor messages waiting for this module
constexpr std::size_t kLaserDepth = 2;

TimeNs seconds_to_ns(double s) { return static_cast<TimeNs>(std::llround(s * static_cast<double>(kNsPerSecond))); }
}  // namespace

Status SensorWatchdog::configure(runtime::ModuleContext& ctx) {
  ctx_ = &ctx;
  Result<config::Section> cfg = ctx.config().section(spec().name, kParams);
  if (!cfg) return cfg.status();
  const double factor = cfg->get_double("stale_factor");
  const std::array<double, kStreams> rates = {cfg->get_double("laser_rate_hz"), cfg->get_double("encoder_rate_hz"),
                                              cfg->get_double("imu_rate_hz"), cfg->get_double("gps_rate_hz"),
                                              cfg->get_double("altimeter_rate_hz")};
  for (std::size_t i = 0; i < kStreams; ++i) streams_[i] = StreamState{.stale_after_ns = seconds_to_ns(factor / rates[i])};
  future_tolerance_ns_ = seconds_to_ns(cfg->get_double("future_tolerance_s"));

  Status st = ctx.subscribe(msgs::topics::laser_scan, kLaserDepth,
                            [this](const msg::LaserScan& m) { on_sample(kLaser, m.timestamp_sample()); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::sweep_encoder, kSmallDepth,
                     [this](const msg::EncoderAngle& m) { on_sample(kEncoder, m.timestamp_sample()); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::imu, kSmallDepth, [this](const msg::Imu& m) { on_sample(kImu, m.timestamp_sample()); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::gps, kSmallDepth, [this](const msg::GpsFix& m) { on_sample(kGps, m.timestamp_sample()); });
  if (!st) return st;
  st = ctx.subscribe(msgs::topics::altimeter, kSmallDepth,
                     [this](const msg::Altimeter& m) { on_sample(kAltimeter, m.timestamp_sample()); });
  if (!st) return st;
  return ctx.add_timer(seconds_to_ns(1.0 / cfg->get_double("check_rate_hz")), [this](TimeNs now) { check(now); });
}

void SensorWatchdog::on_sample(Stream s, TimeNs sample_ns) {
  StreamState& st = streams_[s];
  const TimeNs now = ctx_->clock().now_ns();
  ++st.messages;
  if (st.last_arrival_ns != 0 && sample_ns < st.last_sample_ns) {
    ++st.bad_stamps;
    ctx_->report_fault(runtime::Severity::kError, fault_code(kFaultTimeBackwards, s),
                       kStreamNames[s]);
  } else if (sample_ns > now + future_tolerance_ns_) {
    ++st.bad_stamps;
    ctx_->report_fault(runtime::Severity::kError, fault_code(kFaultTimeFuture, s), kStreamNames[s]);
  } else {
    st.last_sample_ns = sample_ns;
  }
  st.last_arrival_ns = now;
  if (st.stale) {
    st.stale = false;
    if (stale_streams() == 0) ctx_->clear_fault();
  }
}

void SensorWatchdog::check(TimeNs now_ns) {
  for (std::size_t i = 0; i < kStreams; ++i) {
    StreamState& st = streams_[i];
    if (st.last_arrival_ns == 0 || st.stale) continue;
    if (now_ns - st.last_arrival_ns > st.stale_after_ns) {
      st.stale = true;
      const runtime::Severity sev = i == kGps ? runtime::Severity::kWarning : runtime::Severity::kError;
      ctx_->report_fault(sev, fault_code(kFaultStale, static_cast<Stream>(i)), kStreamNames[i]);
    }
  }
}

std::uint32_t SensorWatchdog::stale_streams() const {
  std::uint32_t n = 0;
  for (const StreamState& s : streams_) n += s.stale ? 1u : 0u;
  return n;
}

}  // namespace rivermap::modules
