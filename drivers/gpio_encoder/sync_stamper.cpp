#include "drivers/gpio_encoder/sync_stamper.hpp"

#include <cmath>

namespace rivermap::drivers::gpio_encoder {
namespace {

std::uint64_t period_ns(double rate_hz) {
  if (!(rate_hz > 0) || !std::isfinite(rate_hz)) return 0;
  return static_cast<std::uint64_t>(std::llround(1e9 / rate_hz));
}

}  // namespace

SyncStamper::SyncStamper(const SyncConfig& config) {
  const double tol = std::isfinite(config.tolerance) && config.tolerance > 0 ? config.tolerance : 0.0;
  lines_[0].period_ns = period_ns(config.laser_rate_hz);
  lines_[1].period_ns = period_ns(config.camera_rate_hz);
  for (Line& l : lines_) l.allowed_ns = static_cast<std::uint64_t>(std::llround(tol * static_cast<double>(l.period_ns)));
}

int SyncStamper::slot(msg::SyncSource source) {
  switch (source) {
    case msg::SYNC_SOURCE_LASER: return 0;
    case msg::SYNC_SOURCE_CAMERA: return 1;
    default: return -1;
  }
}

void SyncStamper::reset() {
  for (Line& l : lines_) {
    l.have_last = false;
    l.last_ns = 0;
    l.seq = 0;
  }
}

bool SyncStamper::on_edge(msg::SyncSource source, bool rising, TimeNs t_ns, TimeNs publish_ns, msg::SyncPulse& out) {
  const int s = slot(source);
  if (s < 0 || !rising) return false;
  Line& l = lines_[static_cast<std::size_t>(s)];
  if (l.have_last) {
    if (t_ns <= l.last_ns) {
      l.counters.last_interval_ns = 0;
      ++l.counters.glitches;
    } else {
      const std::uint64_t interval = t_ns - l.last_ns;
      l.counters.last_interval_ns = interval;
      const std::uint64_t off = interval > l.period_ns ? interval - l.period_ns : l.period_ns - interval;
      if (l.period_ns > 0 && off > l.allowed_ns) ++l.counters.glitches;
    }
  }
  l.have_last = true;
  if (t_ns > l.last_ns) l.last_ns = t_ns;
  ++l.counters.pulses;
  out.timestamp_sample(t_ns);
  out.timestamp(publish_ns);
  out.source(source);
  out.pulse_seq(l.seq++);
  return true;
}

const SyncCounters& SyncStamper::counters(msg::SyncSource source) const {
  const int s = slot(source);
  return s < 0 ? none_ : lines_[static_cast<std::size_t>(s)].counters;
}

void PulseMatcher::on_pulse(TimeNs t_ns) {
  std::lock_guard lock(mu_);
  ring_[next_] = t_ns;
  next_ = (next_ + 1) % kRing;
  count_ = count_ < kRing ? count_ + 1 : kRing;
}

TimeNs PulseMatcher::correct(TimeNs t_ns) {
  std::lock_guard lock(mu_);
  std::int64_t best = tolerance_ns_ + 1;
  TimeNs best_t = t_ns;
  for (std::size_t k = 0; k < count_; ++k) {
    const TimeNs cand = ring_[k] + static_cast<TimeNs>(offset_ns_);  // wrap-around add, as the clock's
    const auto d = static_cast<std::int64_t>(t_ns - cand);
    const std::int64_t ad = d < 0 ? -d : d;
    if (ad < best) {
      best = ad;
      best_t = cand;
    }
  }
  if (best <= tolerance_ns_) {
    ++matched_;
    return best_t;
  }
  ++missed_;
  return t_ns;
}

std::uint64_t PulseMatcher::matched() const {
  std::lock_guard lock(mu_);
  return matched_;
}

std::uint64_t PulseMatcher::missed() const {
  std::lock_guard lock(mu_);
  return missed_;
}

}  // namespace rivermap::drivers::gpio_encoder
