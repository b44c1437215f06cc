// detection_confidence: the spinning laser's obstacle-detection confidence
// and the safe velocity it allows (Chambers et al., "Perception for a River
// Mapping Robot", Section III, eq. 2-6; Fig. 8 plots safe_velocity()).
//
// Obstacles are thin floating objects (a vine, a branch) defined by their
// length alone, lying directly in the path. The paper's two assumptions hold
// here: a scan line that falls on the obstacle detects it, and the hatched
// scan pattern's rotation varies randomly from sweep to sweep, so sweeps are
// independent trials.
//
//   eq. 2  theta_u = sqrt(2) * 2 pi lambda_w / lambda_s   widest unseen angle
//                                                          (square diagonal)
//   eq. 3  theta_o(r) = 2 atan(l / (2 r))                  obstacle's angle
//   eq. 4  P_k = 1 - prod_{i=1..k} (1 - min(theta_o(r_i) / theta_u, 1))
//   eq. 5  r_i = D_0 - (i - 1) v / lambda_w                range at sweep i
//   eq. 6  D_0 - L_C >= (k / lambda_w + t_a) v + v^2 / a
//
// Eq. 4 is printed with a single r raised to the k-th power; with eq. 5 the
// range shrinks every sweep, so the product over the sweeps' ranges is what
// the paper computes. Eq. 6 is used EXACTLY AS PRINTED: the braking term is
// v^2 / a, not the kinematic v^2 / (2a) - the paper's margin, twice the
// stopping distance at full deceleration, is kept so that Fig. 8 reproduces.
//
// k is the fewest sweeps with P_k >= confidence while every r_i > 0 (the
// vehicle must not have reached the obstacle); when no such k exists the
// velocity is not safe. The safe velocity is the largest v on a 0.01 m/s grid
// such that every grid velocity from 0.01 up to v is safe (0 when 0.01 is
// not): k falls as v rises, so eq. 6 alone is not monotone in v and the first
// unsafe grid velocity ends the search.
//
// Cost: sweeps_to_confidence() is O(k) (one atan per sweep), safe_velocity()
// O(v_max / 0.01 * k) - about 0.1 ms for Fig. 8's parameters. Nothing here
// allocates except SafeVelocityTable::build(); its lookup() is O(1) and
// allocation-free, for callers on a control-rate path.
#pragma once

#include <cstddef>
#include <vector>

#include "platform/core/status.hpp"

namespace rivermap::velocity_limits {

// The velocity grid of the safe-velocity search.
inline constexpr double kVelocityStep_m_s = 0.01;
// Bound on the sweeps one detection may take; beyond it the confidence
// counts as not reached. Fig. 8's worst case (0.1 m at 30 m) needs 56.
inline constexpr int kMaxSweeps = 1'000'000;
// Bound on SafeVelocityTable entries (max_range_m / range_step_m).
inline constexpr std::size_t kMaxTableEntries = 100'000;

// Defaults are the paper's Fig. 8 parameters (obstacle length and range are
// the plot's axes; 0.1 m and 30 m are one point of it).
struct DetectionParams {
  double obstacle_length_m = 0.1;  // l
  double max_range_m = 30.0;       // D_0: the maximum laser range
  double confidence = 0.95;        // required P_k, in (0, 1)
  double cspace_m = 0.5;           // L_C: C-space expansion
  double reaction_s = 0.1;         // t_a: reaction time
  double accel_m_s2 = 5.0;         // a: maximum vehicle acceleration
  double scan_rate_hz = 40.0;      // lambda_s: laser line scans per second
  double sweep_rate_hz = 1.0;      // lambda_w: sweep motor revolutions per second
};

// Every field > 0 (and finite), confidence in (0, 1); the error names the field.
Status validate(const DetectionParams& p);

// Eq. 2 [rad]: the widest angular gap between scan lines after one sweep.
double unseen_angle_rad(double scan_rate_hz, double sweep_rate_hz);
// Eq. 3 [rad]: the angle an obstacle of length_m subtends at range_m.
double obstacle_angle_rad(double length_m, double range_m);

// A safe velocity and the k (sweeps to confidence) at it; sweeps = 0 with
// velocity 0 when not even the first grid velocity is safe.
struct SafeVelocity {
  double velocity_m_s = 0.0;
  int sweeps = 0;
};

// The model for one validated parameter set. Every query has a form with an
// explicit start distance (the obstacle's current range, standing in for D_0
// in eq. 4-6) for the online velocity-limits module; the short forms use
// max_range_m, as Fig. 8 does.
class DetectionModel {
 public:
  static Result<DetectionModel> create(const DetectionParams& p);

  const DetectionParams& params() const { return p_; }
  double unseen_angle_rad() const { return unseen_rad_; }

  // Eq. 4/5: P_k approaching at velocity_m_s from distance_m. A sweep taken
  // at r_i <= 0 (past the obstacle) sees nothing. k <= 0 gives 0.
  double detection_probability(int k, double velocity_m_s, double distance_m) const;
  double detection_probability(int k, double velocity_m_s) const {
    return detection_probability(k, velocity_m_s, p_.max_range_m);
  }

  // The fewest sweeps with P_k >= confidence and every r_i > 0; 0 if none
  // (also for velocity_m_s <= 0 or distance_m <= 0: no approach to judge).
  int sweeps_to_confidence(double velocity_m_s, double distance_m) const;
  int sweeps_to_confidence(double velocity_m_s) const { return sweeps_to_confidence(velocity_m_s, p_.max_range_m); }

  // Eq. 6 as printed, with k = sweeps_to_confidence(); false when k = 0.
  bool is_safe(double velocity_m_s, double distance_m) const;
  bool is_safe(double velocity_m_s) const { return is_safe(velocity_m_s, p_.max_range_m); }

  // The largest grid velocity below which every grid velocity is safe.
  SafeVelocity safe_velocity(double distance_m) const;
  SafeVelocity safe_velocity() const { return safe_velocity(p_.max_range_m); }

 private:
  DetectionModel(const DetectionParams& p, double unseen_rad) : p_(p), unseen_rad_(unseen_rad) {}
  DetectionParams p_;
  double unseen_rad_;
};

// The grid velocity n * kVelocityStep_m_s (n >= 1), computed one way everywhere.
double grid_velocity_m_s(int n);

// safe_velocity(distance) precomputed at range_step_m spacing over
// [0, max_range_m] (the last entry at max_range_m exactly), built once at
// configure. The grid points are exact; lookup() rounds the distance DOWN to
// the grid. That is NOT a bound between grid points: the model is not
// monotone in range at fine scale, because k is an integer (l = 1 m: 2.79 m/s
// at 16.3 m but 2.41 m/s at 16.4 m), so a caller that needs a bound must
// build an envelope over the entries it cares about (size(), at()).
class SafeVelocityTable {
 public:
  static Result<SafeVelocityTable> build(const DetectionParams& p, double range_step_m);

  // [m/s] 0 for a distance <= 0 or NaN; distances beyond max_range_m use
  // max_range_m (the laser sees no further). No allocation.
  double lookup_m_s(double distance_m) const noexcept;

  double range_step_m() const { return step_m_; }
  double max_range_m() const { return max_range_m_; }
  std::size_t size() const { return velocity_m_s_.size(); }
  // The range of entry i: i * range_step_m, the last one max_range_m.
  double range_at_m(std::size_t i) const;
  // [m/s] entry i.
  double at(std::size_t i) const { return velocity_m_s_[i]; }

 private:
  SafeVelocityTable() = default;
  double step_m_ = 0.0;
  double max_range_m_ = 0.0;
  std::vector<double> velocity_m_s_;
};

}  // namespace rivermap::velocity_limits
