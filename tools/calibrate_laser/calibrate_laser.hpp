// Self-calibration of the spinning laser's mount T_m (paper eq. 1; the
// paper's future work, refs [16] Sheehan et al. and [17]).
//
// Method: point-cloud crispness as cross-view point-to-plane consistency.
// Every return of a stretch of flight is registered into the world with the
// (fixed) pose at its own time and the mount under test. A wrong T_m maps the
// same surface to different places depending on the sweep angle it is seen
// at, because each sweep angle looks through a different part of T_m. So for
// a query point we take its neighbours seen at a sweep angle at least
// kMinViewSeparation away (other "views"), fit a local plane to them, and
// penalise the point's distance to that plane. Both the point and the
// neighbours' centroid move with T_m (the residual's Jacobian has both
// terms), so the objective is the consistency of the whole cloud, not a fit
// to a frozen reference. Minimisation: Levenberg-Marquardt over the 6 mount
// parameters with analytic Jacobians and a Huber loss (scale from the MAD),
// inside an ICP-like loop that re-finds neighbours and planes with a
// shrinking radius as the cloud sharpens.
//
// Why this rather than Sheehan's Rényi crispness or primitive fitting: it
// needs no scene model (trunks, banks, bridges, water all qualify as long as
// they are locally planar at the radius), it is a least-squares problem (so
// Gauss-Newton converges in a few steps and its Hessian gives the
// uncertainty, with a block jackknife for the correlations it ignores), and
// with the cross-view rule it only rewards what T_m actually changes. The entropy objective of [16] has the same minimum but
// needs O(N^2) kernel sums and gives no covariance.
//
// Parameters: T_m = (exp([phi]) R_0, t_0 + tau), phi a rotation vector in
// FRAME_SWEEP_BASE (so phi_x is the rotation about the sweep axis), tau the
// translation in the base. Observability: phi and tau_y, tau_z turn with the
// sweep and are seen every revolution. tau_x (along the sweep axis) moves the
// whole cloud by a constant offset in the body frame, which only attitude
// changes reveal: with the axis along body forward, heading changes in the
// river's bends do (weakly); with the axis along body up (the simulator's
// current base, tools/sim/laser_model.hpp), only roll and pitch do, a few
// degrees in level flight, too little in 25 s. So tau_x is estimated only when
// its formal sigma is <= 2 mm, else held at the hand-measured value
// (AxisTranslation). A calibration manoeuvre makes it observable: swaying in
// place, +-20 deg of roll and +-16 deg of pitch for 20 s (`rivermap sim
// --calibration-sway 20`; formal sigma 0.23-0.32 mm, so it is estimated).
// phi_x is exactly an encoder zero offset: the encoder floors its angles (mean
// bias half a count), which the estimate absorbs about base x
// (absorb_encoder_bias()).
//
// Measured (smoke mission, 30 s recordings, default options: the 25 s from
// the start of motion, every 2nd step, <= 150k planes, 5-10 s CPU), from the
// 0.8 deg / 8 mm start:
// - sweep axis along body forward (q_body_base = identity), seeds 1-6: error
//   0.026-0.047 deg and 1.0-2.0 mm (rms 1.6 mm), nearly all of it along the
//   axis; the rotation error is nearly all the encoder's half-count (pi/4096
//   rad = 0.044 deg) about base x: 0.001-0.003 deg against the bias-absorbed
//   truth. Formal sigma of tau_x ~1 mm (half the observed spread), block
//   jackknife ~4-5 mm (2.5x it).
// - sweep axis along body up, seeds 1-2: tau_x formal sigma 3.4-3.7 mm, so
//   held: 0.044 deg; across the axis 0.03-0.11 mm; along it the start's own
//   error (6.8 and 4.4 mm, the injected misalignment's axis component).
// - the same with the 20 s calibration sway, seeds 1-6: 0.0404-0.0457 deg,
//   0.52-2.46 mm, nearly all along the axis (block jackknife sigma of tau_x
//   0.60-1.35 mm), 6.0-10.3 s CPU. (At +-10 / 8 deg: 0.41-3.08 mm; a 40 s
//   sway at that tilt, seeds 1 and 5: 2.68 and 2.43 mm.)
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "modules/laser_registration/registration.hpp"
#include "platform/core/status.hpp"

namespace rivermap::calibrate {

// T_m: laser in FRAME_SWEEP_BASE at sweep angle 0.
struct Mount {
  Eigen::Vector3d t_m = Eigen::Vector3d::Zero();           // [m] laser origin in the base
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();   // base <- laser, unit
};

struct LoadOptions {
  std::string pose_topic;     // empty: rt/gt/pose when present, else rt/estimation/pose_highrate
  double start_s = -1.0;      // [s] from the recording's first message; < 0: where the vehicle starts moving
  double duration_s = 25.0;   // [s] of laser scans from start
  int step_stride = 2;        // keep every n-th step of a scan (phase moves by one per scan)
  double min_range_m = 0.5;   // [m] near returns have little leverage on the rotation
  double max_range_m = 30.0;  // [m] the sensor's limit: far returns carry the most rotation information
  bool use_water = false;     // keep water-surface returns (a perfect plane in the simulator only)
};

// One laser return with everything except T_m resolved:
//   P_world = o_m + m * (t_m + R_m * p_laser_m)
struct Sample {
  Eigen::Matrix3d m;          // world <- base at the step's sweep angle (pose q * T_bb * T_w)
  Eigen::Vector3d o_m;        // [m] base origin in the world at the step's time
  Eigen::Vector3d p_laser_m;  // [m] T_s P_r: the return in the laser frame
  double t_s = 0.0;           // [s] since the stretch's start
  double sweep_rad = 0.0;     // [rad] interpolated encoder angle (view identity)
};

struct Dataset {
  std::vector<Sample> samples;
  modules::LaserGeometry geometry;  // base in the body; t/q_base_laser = the start (hand-measured) mount
  Mount start;                      // the hand-measured T_m (rt/gt/laser_mount's nominal, else the defaults)
  std::optional<Mount> truth;       // rt/gt/laser_mount's as-built T_m, when recorded
  std::uint32_t encoder_counts_per_rev = 0;  // from rt/sensors/sweep_encoder; 0 = unknown
  std::string pose_topic;
  double start_s = 0.0, duration_s = 0.0;  // [s] the stretch used
  std::size_t scans = 0;
  double max_model_gap_m = 0.0;  // self-check: |Sample model - register_scan()| over all samples at the start mount
};

// Reads the stretch's scans and poses. kNotFound when the file is missing, it
// has no laser scans or no poses (on the topic asked for); kInvalidArgument
// for a bad option.
Status load_recording(const std::string& path, const LoadOptions& options, Dataset& out);

// The translation along the sweep axis (tau_x): see the observability note.
enum class AxisTranslation : std::uint8_t {
  kAuto,   // estimated, unless its formal sigma exceeds max_axis_sigma_m: then held at the start
  kFree,   // always estimated
  kHeld,   // always held at the start (hand-measured) value
};

struct SolveOptions {
  double radius_start_m = 0.6;   // [m] first neighbourhood radius: > the start's misregistration
  double radius_final_m = 0.3;   // [m] final radius: small against the scene's curvature
  double radius_shrink = 0.8;    // per outer iteration
  int max_outer = 14;
  int max_inner = 6;             // LM steps per correspondence set
  std::size_t max_queries = 150000;  // query points (local planes) per round
  double huber_k = 1.5;          // Huber threshold in robust sigmas (1.4826 MAD)
  AxisTranslation axis_translation = AxisTranslation::kAuto;
  double max_axis_sigma_m = 0.002;  // [m] kAuto: formal sigma of tau_x above this = not observed
};

struct Residuals {
  std::size_t count = 0;
  double rms_m = 0.0;            // [m] of the inliers (|r| < kInlierCut_m)
  double median_abs_m = 0.0;     // [m]
  double huber_cost = 0.0;       // mean Huber loss at huber_delta_m [m^2]
  double huber_delta_m = 0.0;
};

struct Calibration {
  Mount estimate;
  // Covariance of (phi [rad], tau [m]) in the base. Formal: sigma^2 H^-1, the
  // Gauss-Newton Hessian scaled by the weighted residual variance; it treats
  // residuals that share neighbours and scan-wise encoder steps as
  // independent, so it is optimistic. `covariance` is a delete-a-block
  // jackknife over time blocks of the stretch (one GN step per block left
  // out), which keeps those correlations inside each block.
  Eigen::Matrix<double, 6, 6> covariance = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 6> covariance_formal = Eigen::Matrix<double, 6, 6>::Zero();
  Eigen::Matrix<double, 6, 1> weakest = Eigen::Matrix<double, 6, 1>::Zero();  // unit, in (deg, mm) units
  double weakest_sigma = 0.0;    // 1-sigma along `weakest`, in (deg, mm) units
  Residuals before, after;       // at the final radius, at the start and at the estimate
  int outer_iterations = 0;
  std::size_t residual_count = 0;
  bool axis_translation_held = false;  // tau_x kept at the start value (its covariance entries 0)
  double axis_sigma_free_m = 0.0;      // [m] kAuto when held: the formal sigma of tau_x that made it so
};

// Crispness objective at a mount: neighbours and planes found at `radius_m`
// with that mount, Huber loss at delta_m. Lower is crisper.
Residuals evaluate(const Dataset& data, const Mount& mount, double radius_m, double delta_m,
                   std::size_t max_queries = SolveOptions{}.max_queries);

Calibration calibrate(const Dataset& data, const Mount& start, const SolveOptions& options = {});

struct MountError {
  double rotation_deg = 0.0;     // angle of R_a^T R_b
  double translation_mm = 0.0;   // |t_a - t_b|
  double axis_mm = 0.0;          // |t_a - t_b| along the sweep axis (base x)
  double perpendicular_mm = 0.0; // |t_a - t_b| across it (base y, z)
};
MountError mount_error(const Mount& a, const Mount& b);

// The mount that registers floored encoder angles best: the encoder reports
// floor(angle) (mean bias half a count), i.e. T_w(s_true) = T_w(s_read) R_x(bias),
// so the estimate converges towards R_x(bias) T_m (rotation and translation).
Mount absorb_encoder_bias(const Mount& truth, std::uint32_t counts_per_rev);

// Roll, pitch, yaw [deg] of q (q = Rz(yaw) Ry(pitch) Rx(roll)).
Eigen::Vector3d rpy_deg(const Eigen::Quaterniond& q);

}  // namespace rivermap::calibrate
