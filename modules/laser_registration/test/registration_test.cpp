// The geometry library against hand-computed answers and the simulator's eq. 1.
#include "modules/laser_registration/registration.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "tools/sim/laser_model.hpp"

namespace rivermap::modules {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180.0;
constexpr TimeNs kT0 = 5 * kNsPerSecond;
constexpr std::uint32_t kStepNs = 17361;  // 25 ms / 1440
constexpr std::size_t kSteps = msg::LASER_SCAN_MAX_STEPS;

const RegistrationFilter kKeepAll{.min_range_m = 0.0, .max_range_m = 100.0, .drop_water = false, .free_rays = false};

msg::LaserScan make_scan(std::size_t steps, double angle_min, double angle_inc, double sweep0, double sweep1, float r) {
  msg::LaserScan s;
  s.timestamp_sample(kT0);
  s.scan_seq(7);
  s.angle_min_rad(static_cast<float>(angle_min));
  s.angle_increment_rad(static_cast<float>(angle_inc));
  s.time_increment_ns(kStepNs);
  s.range_min_m(0.1f);
  s.range_max_m(30.0f);
  s.ranges_m().assign(steps, r);
  s.intensities().assign(steps, 1000.0f);
  s.sweep_angle_start_rad(static_cast<float>(sweep0));
  s.sweep_angle_end_rad(static_cast<float>(sweep1));
  return s;
}

Eigen::Vector3d point(const msg::PointCloud& c, std::size_t i) {
  const msg::CloudPoint& p = c.points().at(i);
  return Eigen::Vector3d(p.x_m(), p.y_m(), p.z_m());
}

// Static pose: body at (10, 20, 5), axes aligned with the world.
const Eigen::Vector3d kBodyAt(10.0, 20.0, 5.0);
const auto static_pose = [](TimeNs, Eigen::Vector3d& p, Eigen::Quaterniond& q) {
  p = kBodyAt;
  q = Eigen::Quaterniond::Identity();
  return true;
};

struct Case {
  double mirror_rad, sweep_rad;
  Eigen::Vector3d body;  // expected point in the body
};

TEST(Registration, SingleReturnLandsAtTheHandComputedPoint) {
  // Nominal mount: base at (0.15, 0, -0.10), laser at (0.02, 0, 0.04) in the
  // base, rotated 45 deg about y: laser x -> (c, 0, -c), laser y -> (0, 1, 0).
  const LaserGeometry g;
  const double r = 2.0, c = std::sqrt(0.5);
  const Case cases[] = {
      // m = 0: base point (0.02 + rc, 0, 0.04 - rc); s = 90 deg maps (x, y, z) -> (x, -z, y).
      {0.0, 0.0, {0.17 + r * c, 0.0, -0.06 - r * c}},
      {0.0, 90 * kDeg, {0.17 + r * c, r * c - 0.04, -0.10}},
      // m = 90 deg: base point (0.02, r, 0.04).
      {90 * kDeg, 0.0, {0.17, r, -0.06}},
      {90 * kDeg, 90 * kDeg, {0.17, -0.04, r - 0.10}},
  };
  for (const Case& k : cases) {
    const msg::LaserScan scan = make_scan(1, k.mirror_rad, 0.25 * kDeg, k.sweep_rad, k.sweep_rad, static_cast<float>(r));
    msg::PointCloud cloud;
    RegistrationCounts counts;
    ASSERT_EQ(register_scan(scan, g, scan.sweep_angle_start_rad(), scan.sweep_angle_end_rad(), static_pose, kKeepAll,
                            cloud, counts),
              RegisterResult::kOk);
    ASSERT_EQ(counts.registered, 1u);
    EXPECT_LT((point(cloud, 0) - (kBodyAt + k.body)).norm(), 2e-6) << "m " << k.mirror_rad << " s " << k.sweep_rad;
    // Sensor origin: the laser at sweep s, i.e. base + R_x(s) t_m.
    const Eigen::Vector3d o = kBodyAt + g.t_body_base_m + Eigen::AngleAxisd(k.sweep_rad, Eigen::Vector3d::UnitX()) * g.t_base_laser_m;
    EXPECT_LT((Eigen::Vector3d(cloud.sensor_origin_m()[0], cloud.sensor_origin_m()[1], cloud.sensor_origin_m()[2]) - o).norm(), 1e-6);
    EXPECT_EQ(cloud.frame(), msg::FRAME_WORLD_ENU);
    EXPECT_EQ(cloud.scan_seq(), 7u);
    EXPECT_EQ(cloud.timestamp_sample(), kT0);
  }
}

TEST(Registration, AgreesWithTheSimulatorsEquationOne) {
  const sim::LaserMount m = sim::nominal_laser_mount();
  const LaserGeometry g{.t_body_base_m = m.t_body_base, .q_body_base = m.q_body_base, .t_base_laser_m = m.t_m,
                        .q_base_laser = m.q_m};
  for (double s : {0.0, 0.7, 2.9, 5.5}) {
    for (double mirror : {-135 * kDeg, -10 * kDeg, 33 * kDeg, 135 * kDeg}) {
      Eigen::Vector3d o1, d1, o2, d2;
      sim::laser_beam_body(m, s, mirror, o1, d1);
      laser_beam_body(g, s, mirror, o2, d2);
      EXPECT_LT((o1 - o2).norm(), 1e-12);
      EXPECT_LT((d1 - d2).norm(), 1e-12);
    }
  }
}

// Step i of a scan from sweep0 to sweep1 must sit at sweep0 + i / (N - 1) * span.
void expect_sweep_interpolated(double sweep0, double sweep1, double span) {
  const LaserGeometry g;
  // Mirror fixed at 90 deg (tiny increment) so that only the sweep moves the point.
  const float r = 3.0f;
  const msg::LaserScan scan = make_scan(kSteps, 90 * kDeg, 1e-9, sweep0, sweep1, r);
  msg::PointCloud cloud;
  cloud.points().reserve(kSteps);
  RegistrationCounts counts;
  ASSERT_EQ(register_scan(scan, g, scan.sweep_angle_start_rad(), scan.sweep_angle_end_rad(), static_pose, kKeepAll,
                          cloud, counts),
            RegisterResult::kOk);
  ASSERT_EQ(counts.registered, kSteps);
  for (std::size_t i : {std::size_t{0}, std::size_t{1}, std::size_t{540}, std::size_t{1000}, kSteps - 1}) {
    const double s = static_cast<double>(scan.sweep_angle_start_rad()) + static_cast<double>(i) / (kSteps - 1) * span;
    Eigen::Vector3d o, d;
    laser_beam_body(g, s, 90 * kDeg, o, d);
    EXPECT_LT((point(cloud, i) - (kBodyAt + o + r * d)).norm(), 2e-5) << "step " << i;
    EXPECT_EQ(cloud.points()[i].dt_ns(), static_cast<std::int32_t>(i * kStepNs));
  }
}

TEST(Registration, SweepAngleIsLinearBetweenStartAndEnd) { expect_sweep_interpolated(0.0, 0.1, 0.1f); }

TEST(Registration, SweepAngleUnwrapsAcrossTwoPi) {
  EXPECT_NEAR(unwrap_sweep_end(6.2, 0.02), 0.02 + 2 * kPi, 1e-12);
  EXPECT_EQ(unwrap_sweep_end(1.0, 1.1), 1.1);
  // Span of the float angles as the scan carries them, unwrapped.
  expect_sweep_interpolated(6.2, 0.02, (0.02f + 2 * kPi) - 6.2f);
}

TEST(Registration, DeskewPutsAMovingVehiclesWallAtItsTruePosition) {
  // Body flies +x at 4 m/s, level; a wall at x = 12 m. Ranges are what the
  // laser measures at each step's own time and sweep angle.
  constexpr double kSpeed_m_s = 4.0, kWallX_m = 12.0;
  const LaserGeometry g;
  const double sweep0 = 1.0, sweep1 = 1.0 + 2 * kPi * 0.01875;  // 1 Hz sweep over the scan
  msg::LaserScan scan = make_scan(kSteps, -135 * kDeg, 0.25 * kDeg, sweep0, sweep1, NAN);
  const auto body_at = [&](TimeNs t) {
    return Eigen::Vector3d(kSpeed_m_s * static_cast<double>(t - kT0) / 1e9, 0.0, 3.0);
  };
  const double s0 = scan.sweep_angle_start_rad();
  const double span = unwrap_sweep_end(s0, scan.sweep_angle_end_rad()) - s0;
  std::size_t hits = 0;
  for (std::size_t i = 0; i < kSteps; ++i) {
    const TimeNs t = kT0 + i * kStepNs;
    Eigen::Vector3d o, d;
    laser_beam_body(g, s0 + span * static_cast<double>(i) / (kSteps - 1),
                    static_cast<double>(scan.angle_min_rad()) + static_cast<double>(i) * scan.angle_increment_rad(), o, d);
    o += body_at(t);
    const double r = (kWallX_m - o.x()) / d.x();
    if (d.x() > 0.0 && r < 29.0) {  // within the scan's range_max_m
      scan.ranges_m()[i] = static_cast<float>(r);
      ++hits;
    }
  }
  ASSERT_GT(hits, 300u);
  PoseRing ring;
  ring.reserve(64);
  for (TimeNs t = kT0 - 20 * kNsPerMs; t <= kT0 + 40 * kNsPerMs; t += 5 * kNsPerMs) {
    ASSERT_TRUE(ring.push(BodyPose{.t_ns = t, .p_m = body_at(t), .q = Eigen::Quaterniond::Identity()}));
  }
  msg::PointCloud cloud, naive;
  cloud.points().reserve(kSteps);
  naive.points().reserve(kSteps);
  RegistrationCounts counts;
  ASSERT_EQ(register_scan(scan, g, scan.sweep_angle_start_rad(), scan.sweep_angle_end_rad(), ring, kKeepAll, cloud, counts),
            RegisterResult::kOk);
  ASSERT_EQ(counts.registered, hits);
  // Naive: every step at the pose of the first step.
  const auto frozen = [&](TimeNs, Eigen::Vector3d& p, Eigen::Quaterniond& q) {
    p = body_at(kT0);
    q = Eigen::Quaterniond::Identity();
    return true;
  };
  ASSERT_EQ(register_scan(scan, g, scan.sweep_angle_start_rad(), scan.sweep_angle_end_rad(), frozen, kKeepAll, naive, counts),
            RegisterResult::kOk);
  double worst_deskewed = 0.0, worst_naive = 0.0;
  for (std::size_t k = 0; k < cloud.points().size(); ++k) {
    const double dt_s = cloud.points()[k].dt_ns() / 1e9;
    worst_deskewed = std::max(worst_deskewed, std::fabs(cloud.points()[k].x_m() - kWallX_m));
    // Without deskew the wall point is off by exactly v * dt.
    EXPECT_NEAR(naive.points()[k].x_m(), kWallX_m - kSpeed_m_s * dt_s, 1e-4);
    worst_naive = std::max(worst_naive, std::fabs(naive.points()[k].x_m() - kWallX_m));
  }
  EXPECT_LT(worst_deskewed, 1e-4);
  EXPECT_GT(worst_naive, 0.04);  // v * dt of the last step that sees the wall (up to 7.5 cm)
}

TEST(Registration, FiltersCountEveryDroppedStep) {
  const LaserGeometry g;
  // Mirror straight along laser x; at sweep 0 the beam points 45 deg down-forward.
  msg::LaserScan scan = make_scan(6, 0.0, 1e-9, 0.0, 0.0, 1.0f);
  scan.ranges_m() = {INFINITY, 0.05f, 31.0f, 1.0f, 6.95f, 7.2f};
  // Body at z = 5: world z of step i = 5 - 0.06 - r c. r = 6.95 -> z = 0.025 (water band); r = 7.2 -> z < 0 water.
  const auto high = [](TimeNs, Eigen::Vector3d& p, Eigen::Quaterniond& q) {
    p = Eigen::Vector3d(0, 0, 5);
    q = Eigen::Quaterniond::Identity();
    return true;
  };
  msg::PointCloud cloud;
  RegistrationCounts counts;
  const RegistrationFilter f{.min_range_m = 0.1, .max_range_m = 30.0, .drop_water = true, .water_plane_z_m = 0.0,
                             .water_band_m = 0.15, .free_rays = false};
  ASSERT_EQ(register_scan(scan, g, 0.0, 0.0, high, f, cloud, counts), RegisterResult::kOk);
  EXPECT_EQ(counts.no_return, 1u);
  EXPECT_EQ(counts.too_near, 1u);
  EXPECT_EQ(counts.too_far, 1u);
  EXPECT_EQ(counts.water, 2u);
  EXPECT_EQ(counts.registered, 1u);
  EXPECT_EQ(cloud.points().size(), 1u);
  EXPECT_EQ(cloud.points()[0].dt_ns(), static_cast<std::int32_t>(3 * kStepNs));
  // The config minimum wins when larger than the scan's.
  RegistrationFilter f2 = f;
  f2.min_range_m = 1.5;
  ASSERT_EQ(register_scan(scan, g, 0.0, 0.0, high, f2, cloud, counts), RegisterResult::kOk);
  EXPECT_EQ(counts.too_near, 2u);
}

TEST(Registration, WaterAndNoReturnBeamsBecomeFreeRaysOnly) {
  const LaserGeometry g;
  msg::LaserScan scan = make_scan(6, 0.0, 1e-9, 0.0, 0.0, 1.0f);
  scan.ranges_m() = {INFINITY, 0.05f, 31.0f, 1.0f, 6.95f, 7.2f};
  const auto high = [](TimeNs, Eigen::Vector3d& p, Eigen::Quaterniond& q) {
    p = Eigen::Vector3d(0, 0, 5);
    q = Eigen::Quaterniond::Identity();
    return true;
  };
  msg::PointCloud cloud;
  RegistrationCounts counts;
  const RegistrationFilter f{.water_band_m = 0.15, .free_rays = true, .no_return_free_m = 10.0};
  ASSERT_EQ(register_scan(scan, g, 0.0, 0.0, high, f, cloud, counts), RegisterResult::kOk);
  EXPECT_EQ(counts.registered, 1u);
  EXPECT_EQ(counts.free_points, 3u);
  ASSERT_EQ(cloud.points().size(), 4u);
  // Step 0 (no echo) at 10 m along its beam, steps 4 and 5 off the water.
  EXPECT_EQ(cloud.points()[0].kind(), msg::POINT_NO_RETURN);
  const Eigen::Vector3d o(cloud.sensor_origin_m()[0], cloud.sensor_origin_m()[1], cloud.sensor_origin_m()[2]);
  const Eigen::Vector3d p0(cloud.points()[0].x_m(), cloud.points()[0].y_m(), cloud.points()[0].z_m());
  EXPECT_NEAR((p0 - o).norm(), 10.0, 1e-5);
  EXPECT_EQ(cloud.points()[1].kind(), msg::POINT_RETURN);
  EXPECT_EQ(cloud.points()[2].kind(), msg::POINT_WATER);
  EXPECT_EQ(cloud.points()[3].kind(), msg::POINT_WATER);
  EXPECT_LT(cloud.points()[3].z_m(), 0.15f);
  // A NaN (an error code: too close, glare) is no measurement: no point at
  // all, so it can never clear space in front of an obstacle.
  scan.ranges_m()[0] = NAN;
  ASSERT_EQ(register_scan(scan, g, 0.0, 0.0, high, f, cloud, counts), RegisterResult::kOk);
  EXPECT_EQ(counts.errors, 1u);
  EXPECT_EQ(counts.no_return, 0u);
  EXPECT_EQ(cloud.points().size(), 3u);
  for (const msg::CloudPoint& p : cloud.points()) EXPECT_NE(p.kind(), msg::POINT_NO_RETURN);
}

TEST(Registration, MalformedScansAreRejected) {
  msg::LaserScan ok = make_scan(10, 0.0, 0.01, 0.0, 0.1, 1.0f);
  EXPECT_EQ(check_scan(ok), ScanCheck::kOk);
  msg::LaserScan s = ok;
  s.angle_increment_rad(0.0f);
  EXPECT_EQ(check_scan(s), ScanCheck::kZeroAngleIncrement);
  s = ok;
  s.time_increment_ns(0);
  EXPECT_EQ(check_scan(s), ScanCheck::kZeroTimeIncrement);
  s = ok;
  s.intensities().resize(3);
  EXPECT_EQ(check_scan(s), ScanCheck::kSizeMismatch);
  s = ok;
  s.sweep_angle_end_rad(NAN);
  EXPECT_EQ(check_scan(s), ScanCheck::kBadSweepAngle);
  s = ok;
  s.ranges_m().clear();
  s.intensities().clear();
  EXPECT_EQ(check_scan(s), ScanCheck::kEmpty);
  msg::PointCloud cloud;
  RegistrationCounts counts;
  s = ok;
  s.time_increment_ns(0);
  EXPECT_EQ(register_scan(s, LaserGeometry{}, 0.0, 0.1, static_pose, kKeepAll, cloud, counts), RegisterResult::kBadScan);
}

TEST(PoseRing, InterpolatesLinearlyAndSlerpsAndOverwritesTheOldest) {
  PoseRing ring;
  ring.reserve(3);
  const Eigen::Quaterniond q0 = Eigen::Quaterniond::Identity();
  const Eigen::Quaterniond q1(Eigen::AngleAxisd(0.4, Eigen::Vector3d::UnitZ()));
  ASSERT_TRUE(ring.push({.t_ns = 100, .p_m = Eigen::Vector3d(0, 0, 0), .q = q0}));
  ASSERT_TRUE(ring.push({.t_ns = 200, .p_m = Eigen::Vector3d(10, 0, 0), .q = q1}));
  EXPECT_FALSE(ring.push({.t_ns = 200, .p_m = Eigen::Vector3d(0, 0, 0), .q = q0}));  // not newer
  Eigen::Vector3d p;
  Eigen::Quaterniond q;
  ASSERT_TRUE(ring.at(125, p, q));
  EXPECT_NEAR(p.x(), 2.5, 1e-12);
  EXPECT_NEAR(Eigen::AngleAxisd(q).angle(), 0.1, 1e-12);
  EXPECT_FALSE(ring.at(99, p, q));
  EXPECT_FALSE(ring.at(201, p, q));
  ASSERT_TRUE(ring.push({.t_ns = 300, .p_m = Eigen::Vector3d(20, 0, 0), .q = q1}));
  ASSERT_TRUE(ring.push({.t_ns = 400, .p_m = Eigen::Vector3d(30, 0, 0), .q = q1}));
  EXPECT_EQ(ring.size(), 3u);
  EXPECT_EQ(ring.oldest_ns(), 200u);
  EXPECT_FALSE(ring.at(150, p, q));
  ASSERT_TRUE(ring.at(350, p, q));
  EXPECT_NEAR(p.x(), 25.0, 1e-12);
}

}  // namespace
}  // namespace rivermap::modules
