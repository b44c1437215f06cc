// T_m self-calibration on simulator recordings generated here: from the
// hand-measured start (0.8 deg / 8 mm off), the estimate must land within
// 0.1 deg and 3 mm of the as-built mount, and the crispness objective must be
// lowest at the truth. One TEST per recording: ctest runs each TEST in its own
// process, so a shared fixture would simulate again for every TEST anyway.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <numbers>
#include <string>

#include "tools/calibrate_laser/calibrate_laser.hpp"
#include "tools/sim/sim.hpp"

namespace rivermap::calibrate {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
// 30 s: 2 s hover, then ~25 s of flight; shorter stretches leave the weak
// translation along the sweep axis (only heading changes reveal it) above 3 mm.
constexpr double kSimDuration_s = 30.0;
constexpr double kSimCameraRate_hz = 0.5;     // the camera is not used: render as little as allowed
constexpr double kCalibrationSway_s = 20.0;   // `rivermap sim --calibration-sway 20`
constexpr double kMaxRotationError_deg = 0.1;
constexpr double kMaxTranslationError_mm = 3.0;
constexpr double kMisalignRot_deg = 0.8;      // the simulator's injected misalignment
constexpr double kMisalignTrans_mm = 8.0;
constexpr double kPerturbRot_deg = 0.2;
constexpr double kPerturbTrans_m = 0.005;
constexpr double kObjectiveRadius_m = SolveOptions{}.radius_final_m;
constexpr double kObjectiveDelta_m = 0.02;    // fixed Huber scale: costs comparable across mounts
constexpr std::size_t kObjectivePlanes = 50000; // per evaluation: 13 of them, kept short
constexpr double kMaxModelGap_m = 1e-4;       // float cloud coordinates, per-16-step pose interpolation

std::string make_recording(std::uint64_t seed, double sway_s = 0.0) {
  const std::string path = "/tmp/rivermap_calibrate_laser_" + std::to_string(::getpid()) + "_" + std::to_string(seed) + ".mcap";
  sim::SimReport rep;
  const Status st = sim::simulate(sim::SimOptions{.mission = sim::Mission::kSmoke, .seed = seed,
                                                  .duration_limit_s = kSimDuration_s, .camera_rate_hz = kSimCameraRate_hz,
                                                  .calibration_sway_s = sway_s},
                                  path, &rep);
  EXPECT_TRUE(st.is_ok()) << st.to_string();
  return path;
}

void load(const std::string& path, Dataset& data) {
  const Status st = load_recording(path, LoadOptions{}, data);
  ASSERT_TRUE(st.is_ok()) << st.to_string();
  std::remove(path.c_str());
  ASSERT_TRUE(data.truth.has_value());
  ASSERT_GT(data.samples.size(), 10000u);
}

Calibration check_recovery(std::uint64_t seed, const Dataset& data) {
  const MountError e0 = mount_error(data.start, *data.truth);
  EXPECT_NEAR(e0.rotation_deg, kMisalignRot_deg, 1e-6);
  EXPECT_NEAR(e0.translation_mm, kMisalignTrans_mm, 1e-6);
  const Calibration cal = calibrate(data, data.start);
  const MountError e = mount_error(cal.estimate, *data.truth);
  const MountError eb = mount_error(cal.estimate, absorb_encoder_bias(*data.truth, data.encoder_counts_per_rev));
  std::printf("seed %llu: error %.4f deg %.2f mm (vs bias-absorbed truth %.4f deg %.2f mm); "
              "jackknife sigma tau %.2f %.2f %.2f mm phi %.4f %.4f %.4f deg; rms %.2f -> %.2f mm\n",
              static_cast<unsigned long long>(seed), e.rotation_deg, e.translation_mm, eb.rotation_deg, eb.translation_mm,
              std::sqrt(cal.covariance(3, 3)) * 1e3, std::sqrt(cal.covariance(4, 4)) * 1e3,
              std::sqrt(cal.covariance(5, 5)) * 1e3, std::sqrt(cal.covariance(0, 0)) / kDeg,
              std::sqrt(cal.covariance(1, 1)) / kDeg, std::sqrt(cal.covariance(2, 2)) / kDeg, cal.before.rms_m * 1e3,
              cal.after.rms_m * 1e3);
  EXPECT_LE(e.rotation_deg, kMaxRotationError_deg);
  EXPECT_LT(cal.after.rms_m, cal.before.rms_m);
  if (!cal.axis_translation_held) {
    EXPECT_LE(e.translation_mm, kMaxTranslationError_mm);
    for (int k = 0; k < 6; ++k) EXPECT_GT(cal.covariance(k, k), 0.0);
    // The weak direction is the translation along the sweep axis (base x).
    EXPECT_GT(std::fabs(cal.weakest(3)), 0.9);
  } else {
    // A sweep axis along body up (tools/sim/laser_model.hpp): tau_x is only
    // seen through roll and pitch, too little in this stretch, so it keeps
    // the hand-measured value; the rest must still meet the target.
    std::printf("seed %llu: translation along the sweep axis held (formal sigma %.2f mm when free): error along it "
                "%.2f mm (the start's), across it %.2f mm\n",
                static_cast<unsigned long long>(seed), cal.axis_sigma_free_m * 1e3, e.axis_mm, e.perpendicular_mm);
    EXPECT_LE(e.perpendicular_mm, kMaxTranslationError_mm);
    EXPECT_NEAR(e.axis_mm, mount_error(data.start, *data.truth).axis_mm, 1e-9);
  }
  return cal;
}

Mount perturbed(const Mount& m, const Eigen::Vector3d& rot_axis, double rot_rad, const Eigen::Vector3d& dt_m) {
  return Mount{m.t_m + dt_m, (Eigen::Quaterniond(Eigen::AngleAxisd(rot_rad, rot_axis)) * m.q).normalized()};
}

TEST(CalibrateLaser, Seed1RecoversMountAndObjectiveIsMinimalAtTruth) {
  Dataset data;
  load(make_recording(1), data);
  // The per-sample model reproduces register_scan() at the start mount.
  EXPECT_LT(data.max_model_gap_m, kMaxModelGap_m);
  const Calibration cal = check_recovery(1, data);

  // Crispness at the truth (the encoder floor's half-count absorbed: that is
  // the mount that registers the recorded angles best) against 0.2 deg and
  // 5 mm perturbations along each base axis, both signs.
  const Mount truth = absorb_encoder_bias(*data.truth, data.encoder_counts_per_rev);
  const double at_truth = evaluate(data, truth, kObjectiveRadius_m, kObjectiveDelta_m, kObjectivePlanes).huber_cost;
  for (int axis = 0; axis < 3; ++axis) {
    for (double sign : {-1.0, 1.0}) {
      const Eigen::Vector3d u = sign * Eigen::Vector3d::Unit(axis);
      const double rot = evaluate(data, perturbed(truth, u, kPerturbRot_deg * kDeg, Eigen::Vector3d::Zero()),
                                  kObjectiveRadius_m, kObjectiveDelta_m, kObjectivePlanes).huber_cost;
      const double trans = evaluate(data, perturbed(truth, Eigen::Vector3d::UnitX(), 0.0, kPerturbTrans_m * u),
                                    kObjectiveRadius_m, kObjectiveDelta_m, kObjectivePlanes).huber_cost;
      EXPECT_GT(rot, at_truth) << "rotation about base axis " << axis << " sign " << sign;
      // Along the sweep axis only when this stretch observes it (see check_recovery()).
      if (axis != 0 || !cal.axis_translation_held) {
        EXPECT_GT(trans, at_truth) << "translation along base axis " << axis << " sign " << sign;
      }
      std::printf("axis %d sign %+.0f: cost at truth %.4e, rotated %.4e (%+.2f%%), translated %.4e (%+.2f%%)\n", axis,
                  sign, at_truth, rot, 100 * (rot / at_truth - 1), trans, 100 * (trans / at_truth - 1));
    }
  }
}

TEST(CalibrateLaser, Seed2RecoversMount) {
  Dataset data;
  load(make_recording(2), data);
  check_recovery(2, data);
}

// With the calibration sway (20 s of +-20 deg roll, +-16 deg pitch after the
// first hover; the 25 s stretch from where it starts) the translation along
// the sweep axis is observable and estimated: within 3 mm like the rest (the
// level flight of Seed1* holds it, 6.79 mm off).
TEST(CalibrateLaser, Seed1WithTheCalibrationSwayRecoversTheAxisTranslationToo) {
  Dataset data;
  load(make_recording(1, kCalibrationSway_s), data);
  const Calibration cal = check_recovery(1, data);
  EXPECT_FALSE(cal.axis_translation_held);
  EXPECT_LE(mount_error(cal.estimate, *data.truth).axis_mm, kMaxTranslationError_mm);
}

}  // namespace
}  // namespace rivermap::calibrate
