#include "modules/velocity_limits/limits.hpp"

#include <algorithm>
#include <cmath>

namespace rivermap::velocity_limits {

namespace {
constexpr double kSectorDeg = 360.0 / static_cast<double>(kSectorCount);
constexpr double kDegPerRad = 180.0 / M_PI;
}  // namespace

double braking_limit_m_s(double distance_m, double cspace_m, double delay_s, double accel_m_s2) {
  const double room = distance_m - cspace_m;
  if (!(room > 0.0)) return 0.0;
  // v^2 / a + T v - room = 0, the positive root.
  return 0.5 * accel_m_s2 * (-delay_s + std::sqrt(delay_s * delay_s + 4.0 * room / accel_m_s2));
}

Result<DetectionEnvelope> DetectionEnvelope::build(const DetectionParams& p, double step_m) {
  Result<DetectionModel> model = DetectionModel::create(p);
  if (!model) return model.status();
  if (!(step_m > 0.0) || p.max_range_m / step_m > static_cast<double>(kMaxTableEntries)) {
    return Status(ErrorCode::kConfig, "detection table step out of range");
  }
  DetectionEnvelope e;
  e.step_m_ = step_m;
  e.max_range_m_ = p.max_range_m;
  e.confidence_ = p.confidence;
  const auto n = static_cast<std::size_t>(std::floor(p.max_range_m / step_m)) + 1;
  e.v_m_s_.resize(n + 1);
  for (std::size_t i = 0; i < n; ++i) e.v_m_s_[i] = model->safe_velocity(static_cast<double>(i) * step_m).velocity_m_s;
  e.v_m_s_[n] = model->safe_velocity(p.max_range_m).velocity_m_s;  // the last entry at the range exactly
  return e;
}

double DetectionEnvelope::lookup_m_s(double distance_m) const noexcept {
  if (!(distance_m > 0.0)) return 0.0;
  const std::size_t last = v_m_s_.size() - 1;
  if (distance_m >= max_range_m_) return v_m_s_[last];
  const auto i = std::min(static_cast<std::size_t>(distance_m / step_m_), last - 1);
  return std::min(v_m_s_[i], v_m_s_[i + 1]);
}

std::size_t world_sectors_of_body_sector(double yaw_rad, std::size_t body_sector, std::array<std::size_t, 2>& out) {
  // World azimuth interval [lo, lo + 5) deg of the body sector.
  const double lo = yaw_rad * kDegPerRad - static_cast<double>(body_sector) * kSectorDeg - 0.5 * kSectorDeg;
  constexpr long n = static_cast<long>(kSectorCount);
  const auto wrap = [](long i) { return static_cast<std::size_t>(((i % n) + n) % n); };
  const long first = static_cast<long>(std::floor(lo / kSectorDeg));
  const long last = static_cast<long>(std::floor((lo + kSectorDeg) / kSectorDeg));
  out[0] = wrap(first);
  if (last == first) return 1;
  out[1] = wrap(last);
  return 2;
}

double yaw_of_rad(double w, double x, double y, double z) {
  // First column of the rotation matrix: body +x in the world.
  const double r00 = 1.0 - 2.0 * (y * y + z * z);
  const double r10 = 2.0 * (x * y + w * z);
  return std::atan2(r10, r00);
}

}  // namespace rivermap::velocity_limits
