#include "drivers/gpio_encoder/quadrature_decoder.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

namespace rivermap::drivers::gpio_encoder {
namespace {

constexpr double kTwoPi = 2.0 * std::numbers::pi;

// Position of (A, B) in the forward cycle 00 -> 10 -> 11 -> 01.
int phase(bool a, bool b) {
  if (!a && !b) return 0;
  if (a && !b) return 1;
  if (a && b) return 2;
  return 3;
}

double wrap_angle(double a) {
  a = std::fmod(a, kTwoPi);
  if (a < 0) a += kTwoPi;
  if (a >= kTwoPi) a -= kTwoPi;  // -tiny + 2pi rounding up
  return a;
}

std::int64_t mod_floor(std::int64_t a, std::int64_t m) {
  const std::int64_t r = a % m;
  return r < 0 ? r + m : r;
}

}  // namespace

QuadratureDecoder::QuadratureDecoder(const DecoderConfig& config)
    : config_(config), expect_rotation_(config.expect_rotation) {
  if (config_.counts_per_rev < 1) config_.counts_per_rev = 1;  // validated upstream; never divide by zero
  if (config_.debounce_ns < 0) config_.debounce_ns = 0;
}

void QuadratureDecoder::reset(bool a, bool b, bool index, TimeNs t_ns) {
  a_ = a;
  b_ = b;
  index_level_ = index;
  position_ = 0;
  index_position_ = 0;
  indexed_ = false;
  first_index_ns_ = 0;
  revolutions_ = 0;
  direction_ = 0;
  last_edge_ns_ = t_ns;
  line_t_ns_.fill(t_ns);
  line_position_.fill(0);
  line_step_.fill(0);
  line_seen_.fill(false);
  saved_line_position_.fill(0);
  saved_line_step_.fill(0);
  other_steps_since_.fill(0);
  saved_other_steps_.fill(0);
  ring_head_ = 0;
  ring_size_ = 0;
  stalled_ = false;
  motion_anchor_ = 0;
  motion_anchor_ns_ = t_ns;
}

int QuadratureDecoder::step_for(Channel ch, bool level) const {
  const int before = phase(a_, b_);
  const int after = ch == Channel::kA ? phase(level, b_) : phase(a_, level);
  const int step = ((after - before + 4) % 4) == 1 ? 1 : -1;
  return config_.invert_direction ? -step : step;
}

void QuadratureDecoder::ring_push(const EdgeRecord& r) {
  if (ring_size_ < kRingSize) {
    ring_[(ring_head_ + ring_size_) % kRingSize] = r;
    ++ring_size_;
  } else {
    ring_[ring_head_] = r;
    ring_head_ = (ring_head_ + 1) % kRingSize;
  }
}

void QuadratureDecoder::ring_pop_back() {
  if (ring_size_ > 0) --ring_size_;
}

void QuadratureDecoder::note_motion(TimeNs t_ns) {
  const std::int64_t moved = position_ - motion_anchor_;
  if (moved >= kStallDitherCounts || moved <= -kStallDitherCounts) {
    motion_anchor_ = position_;
    motion_anchor_ns_ = t_ns;
    stalled_ = false;
  }
}

EdgeOutcome QuadratureDecoder::on_edge(Channel ch, bool level, TimeNs t_ns) {
  const TimeNs t = std::max(t_ns, last_edge_ns_);
  const auto c = static_cast<std::size_t>(ch);
  bool& current = ch == Channel::kA ? a_ : b_;
  const auto debounce = static_cast<TimeNs>(config_.debounce_ns);
  last_edge_ns_ = t;

  if (level == current) {
    // The line already had this level: an edge of it was lost, or the
    // kernel read the level late after a bounce.
    if (line_seen_[c] && t - line_t_ns_[c] < debounce) {
      line_t_ns_[c] = t;
      ++counters_.bounces_filtered;
      return EdgeOutcome::kBounce;
    }
    ++counters_.illegal_transitions;
    const int d = line_step_[c];
    if (line_seen_[c] && d != 0 && other_steps_since_[c] == 2 && position_ == line_position_[c]) {
      // Turning in d, edges alternate: this line (d), other (d), [this line,
      // lost], other (read as -d), this line. Three steps of d where one
      // forward and one back were seen: add the lost cycle's 4 counts. The
      // other line's second edge was recorded as a reversal: drop it.
      position_ += 4 * d;
      ++counters_.corrected_cycles;
      const std::size_t o = 1 - c;  // its last edge was really a step of d, 4 counts further
      line_position_[o] += 4 * d;
      line_step_[o] = d;
      other_steps_since_[o] = 1;
      direction_ = d;
      if (ring_size_ > 0 && ring_back().ch != ch) ring_pop_back();
      ring_push({t, d > 0 ? position_ : position_ + 1, static_cast<std::int8_t>(d), ch});
      note_motion(t);
    } else {
      // Not the signature of a lost edge while turning: the count stays as
      // the levels give it; the edge history is no longer trusted.
      ring_size_ = 0;
      line_step_[c] = 0;
    }
    line_t_ns_[c] = t;
    line_position_[c] = position_;
    line_seen_[c] = true;
    other_steps_since_[c] = 0;
    return EdgeOutcome::kMissedEdge;
  }

  const int step = step_for(ch, level);
  current = level;
  ++counters_.steps;
  if (ring_size_ > 0 && ring_back().ch == ch && t - ring_back().t_ns < debounce) {
    // Toggles back the line of the last accepted step: bounce. The pair
    // cancels; this line's history is what it was before the pair.
    position_ += step;
    ring_pop_back();
    direction_ = ring_size_ > 0 ? ring_back().step : 0;
    line_t_ns_[c] = t;
    line_position_[c] = saved_line_position_[c];
    line_step_[c] = saved_line_step_[c];
    other_steps_since_[c] = saved_other_steps_[c];
    if (other_steps_since_[1 - c] > 0) --other_steps_since_[1 - c];
    ++counters_.bounces_filtered;
    return EdgeOutcome::kBounce;
  }
  saved_line_position_[c] = line_position_[c];
  saved_line_step_[c] = line_step_[c];
  saved_other_steps_[c] = other_steps_since_[c];
  other_steps_since_[c] = 0;
  ++other_steps_since_[1 - c];
  position_ += step;
  direction_ = step;
  ring_push({t, step > 0 ? position_ : position_ + 1, static_cast<std::int8_t>(step), ch});
  line_t_ns_[c] = t;
  line_position_[c] = position_;
  line_step_[c] = step;
  line_seen_[c] = true;
  note_motion(t);
  return EdgeOutcome::kStep;
}

IndexOutcome QuadratureDecoder::on_index(bool level, TimeNs t_ns) {
  if (level == index_level_) return IndexOutcome::kIgnored;
  index_level_ = level;
  const bool forward = direction_ >= 0;
  if (level != forward) return IndexOutcome::kIgnored;  // rising forward, falling backward
  ++revolutions_;
  ++counters_.index_pulses;
  if (indexed_) {
    const std::int64_t cpr = config_.counts_per_rev;
    const std::int64_t r = mod_floor(position_ - index_position_, cpr);
    const std::int64_t err = std::min(r, cpr - r);
    counters_.last_index_error = static_cast<std::int32_t>(err);
    if (err > config_.index_tolerance_counts) ++counters_.index_errors;
  } else {
    indexed_ = true;
    first_index_ns_ = t_ns;
    counters_.last_index_error = 0;
  }
  index_position_ = position_;
  return IndexOutcome::kZeroed;
}

bool QuadratureDecoder::update_stall(TimeNs now_ns) {
  if (!expect_rotation_ || stalled_ || now_ns <= motion_anchor_ns_) return false;
  if (now_ns - motion_anchor_ns_ <= static_cast<TimeNs>(config_.stall_timeout_ns)) return false;
  stalled_ = true;
  ++counters_.stalls;
  return true;
}

void QuadratureDecoder::set_expect_rotation(bool expect, TimeNs now_ns) {
  expect_rotation_ = expect;
  if (expect) {
    motion_anchor_ = position_;
    motion_anchor_ns_ = now_ns;
  } else {
    stalled_ = false;
  }
}

double QuadratureDecoder::angle_rad() const {
  if (!indexed_) return std::numeric_limits<double>::quiet_NaN();
  const std::int64_t cpr = config_.counts_per_rev;
  return kTwoPi * static_cast<double>(mod_floor(position_ - index_position_, cpr)) / static_cast<double>(cpr);
}

bool QuadratureDecoder::velocity_counts_per_ns(double& v) const {
  // The newest edges in the newest direction: a mean across a reversal says
  // nothing about the speed now.
  if (ring_size_ < 2) return false;
  const EdgeRecord& last = ring_back();
  std::size_t n = 1;
  while (n < kVelocityEdges && n < ring_size_ && ring_at(ring_size_ - 1 - n).step == last.step) ++n;
  if (n < 2) return false;
  const EdgeRecord& first = ring_at(ring_size_ - n);
  if (last.t_ns <= first.t_ns) return false;
  v = static_cast<double>(last.boundary - first.boundary) / static_cast<double>(last.t_ns - first.t_ns);
  return true;
}

double QuadratureDecoder::angular_velocity_rad_s() const {
  if (stalled_) return 0.0;
  double v = 0;
  if (!velocity_counts_per_ns(v)) return std::numeric_limits<double>::quiet_NaN();
  return v * 1e9 * kTwoPi / static_cast<double>(config_.counts_per_rev);
}

double QuadratureDecoder::position_at(TimeNs t_ns) const {
  if (ring_size_ == 0) return static_cast<double>(position_);
  double v = 0;
  const bool have_v = velocity_counts_per_ns(v);
  const EdgeRecord& last = ring_back();
  if (t_ns >= last.t_ns) {
    // Past the last edge: not beyond the next one, which has not come.
    double d = have_v ? v * static_cast<double>(t_ns - last.t_ns) : 0.0;
    d = last.step > 0 ? std::clamp(d, 0.0, 1.0) : std::clamp(d, -1.0, 0.0);
    return static_cast<double>(last.boundary) + d;
  }
  const EdgeRecord& first = ring_at(0);
  if (t_ns <= first.t_ns) {
    const double d = have_v ? v * static_cast<double>(first.t_ns - t_ns) : 0.0;
    return static_cast<double>(first.boundary) - d;
  }
  // ring_at(lo).t <= t < ring_at(hi).t
  std::size_t lo = 0, hi = ring_size_ - 1;
  while (hi - lo > 1) {
    const std::size_t mid = lo + (hi - lo) / 2;
    if (ring_at(mid).t_ns <= t_ns) {
      lo = mid;
    } else {
      hi = mid;
    }
  }
  const EdgeRecord& e0 = ring_at(lo);
  const EdgeRecord& e1 = ring_at(hi);
  const double f = static_cast<double>(t_ns - e0.t_ns) / static_cast<double>(e1.t_ns - e0.t_ns);
  return static_cast<double>(e0.boundary) + static_cast<double>(e1.boundary - e0.boundary) * f;
}

double QuadratureDecoder::angle_at(TimeNs t_ns) const {
  if (!indexed_ || t_ns < first_index_ns_) return std::numeric_limits<double>::quiet_NaN();
  const double counts = position_at(t_ns) - static_cast<double>(index_position_);
  return wrap_angle(kTwoPi * counts / static_cast<double>(config_.counts_per_rev));
}

}  // namespace rivermap::drivers::gpio_encoder
