#include "modules/velocity_limits/detection_confidence.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <string>

namespace rivermap::velocity_limits {

namespace {

// The widest gap sits on the diagonal of the hatched square (eq. 2).
constexpr double kDiagonalFactor = std::numbers::sqrt2;

Status positive(const char* field, double value) {
  if (std::isfinite(value) && value > 0.0) return Status::ok();
  return Status(ErrorCode::kInvalidArgument, std::string(field) + " must be > 0 and finite, got " + std::to_string(value));
}

}  // namespace

Status validate(const DetectionParams& p) {
  const struct {
    const char* field;
    double value;
  } fields[] = {
      {"obstacle_length_m", p.obstacle_length_m}, {"max_range_m", p.max_range_m},
      {"cspace_m", p.cspace_m},                   {"reaction_s", p.reaction_s},
      {"accel_m_s2", p.accel_m_s2},               {"scan_rate_hz", p.scan_rate_hz},
      {"sweep_rate_hz", p.sweep_rate_hz},
  };
  for (const auto& f : fields) {
    if (Status st = positive(f.field, f.value); !st) return st;
  }
  // 0 is met by any k, 1 only by a sweep that cannot miss.
  if (!(p.confidence > 0.0 && p.confidence < 1.0)) {
    return Status(ErrorCode::kInvalidArgument, "confidence must be in (0, 1), got " + std::to_string(p.confidence));
  }
  return Status::ok();
}

double unseen_angle_rad(double scan_rate_hz, double sweep_rate_hz) {
  return kDiagonalFactor * 2.0 * std::numbers::pi * sweep_rate_hz / scan_rate_hz;
}

double obstacle_angle_rad(double length_m, double range_m) { return 2.0 * std::atan(length_m / (2.0 * range_m)); }

double grid_velocity_m_s(int n) { return static_cast<double>(n) * kVelocityStep_m_s; }

Result<DetectionModel> DetectionModel::create(const DetectionParams& p) {
  if (Status st = validate(p); !st) return st;
  return DetectionModel(p, velocity_limits::unseen_angle_rad(p.scan_rate_hz, p.sweep_rate_hz));
}

double DetectionModel::detection_probability(int k, double velocity_m_s, double distance_m) const {
  const double advance_m = velocity_m_s / p_.sweep_rate_hz;  // eq. 5: range lost per sweep
  double miss = 1.0;
  for (int i = 1; i <= k; ++i) {
    const double r_m = distance_m - static_cast<double>(i - 1) * advance_m;
    if (r_m <= 0.0) break;  // past the obstacle: later sweeps cannot help
    miss *= 1.0 - std::min(obstacle_angle_rad(p_.obstacle_length_m, r_m) / unseen_rad_, 1.0);
  }
  return 1.0 - miss;
}

int DetectionModel::sweeps_to_confidence(double velocity_m_s, double distance_m) const {
  if (!(velocity_m_s > 0.0) || !(distance_m > 0.0)) return 0;
  // Same product as detection_probability(), stopped at the first k that
  // reaches the confidence so the whole search stays O(k).
  const double advance_m = velocity_m_s / p_.sweep_rate_hz;
  double miss = 1.0;
  for (int i = 1; i <= kMaxSweeps; ++i) {
    const double r_m = distance_m - static_cast<double>(i - 1) * advance_m;
    if (r_m <= 0.0) return 0;
    miss *= 1.0 - std::min(obstacle_angle_rad(p_.obstacle_length_m, r_m) / unseen_rad_, 1.0);
    if (1.0 - miss >= p_.confidence) return i;
  }
  return 0;
}

bool DetectionModel::is_safe(double velocity_m_s, double distance_m) const {
  const int k = sweeps_to_confidence(velocity_m_s, distance_m);
  if (k == 0) return false;
  // Eq. 6 exactly as printed: v^2 / a, not v^2 / (2a).
  const double needed_m = (static_cast<double>(k) / p_.sweep_rate_hz + p_.reaction_s) * velocity_m_s +
                          velocity_m_s * velocity_m_s / p_.accel_m_s2;
  return distance_m - p_.cspace_m >= needed_m;
}

SafeVelocity DetectionModel::safe_velocity(double distance_m) const {
  SafeVelocity best;
  // Terminates: past sqrt(a (D_0 - L_C)) the braking term alone fails eq. 6.
  for (int n = 1;; ++n) {
    const double v_m_s = grid_velocity_m_s(n);
    const int k = sweeps_to_confidence(v_m_s, distance_m);
    if (k == 0) return best;
    const double needed_m =
        (static_cast<double>(k) / p_.sweep_rate_hz + p_.reaction_s) * v_m_s + v_m_s * v_m_s / p_.accel_m_s2;
    if (!(distance_m - p_.cspace_m >= needed_m)) return best;
    best = {v_m_s, k};
  }
}

Result<SafeVelocityTable> SafeVelocityTable::build(const DetectionParams& p, double range_step_m) {
  Result<DetectionModel> model = DetectionModel::create(p);
  if (!model) return model.status();
  if (Status st = positive("range_step_m", range_step_m); !st) return st;
  if (p.max_range_m / range_step_m > static_cast<double>(kMaxTableEntries)) {
    return Status(ErrorCode::kInvalidArgument, "range_step_m " + std::to_string(range_step_m) + " gives more than " +
                                                   std::to_string(kMaxTableEntries) + " entries");
  }
  SafeVelocityTable t;
  t.step_m_ = range_step_m;
  t.max_range_m_ = p.max_range_m;
  // Entries on the step grid strictly below max_range_m, then max_range_m
  // itself; counted, not divided, so rounding cannot add a point past it.
  std::size_t below = 0;
  while (static_cast<double>(below) * range_step_m < p.max_range_m) ++below;
  t.velocity_m_s_.resize(below + 1);
  for (std::size_t i = 0; i < t.velocity_m_s_.size(); ++i) {
    t.velocity_m_s_[i] = model->safe_velocity(t.range_at_m(i)).velocity_m_s;
  }
  return t;
}

double SafeVelocityTable::range_at_m(std::size_t i) const {
  return i + 1 >= velocity_m_s_.size() ? max_range_m_ : static_cast<double>(i) * step_m_;
}

double SafeVelocityTable::lookup_m_s(double distance_m) const noexcept {
  if (!(distance_m > 0.0)) return 0.0;  // also NaN
  if (distance_m >= max_range_m_) return velocity_m_s_.back();
  // Entries 0 .. size()-2 are i * step_m_ < max_range_m_; the division may
  // round up onto the next grid point, so step back when it overshoots.
  auto i = std::min(static_cast<std::size_t>(distance_m / step_m_), velocity_m_s_.size() - 2);
  if (i > 0 && static_cast<double>(i) * step_m_ > distance_m) --i;
  return velocity_m_s_[i];
}

}  // namespace rivermap::velocity_limits
