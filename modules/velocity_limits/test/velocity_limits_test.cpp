#include "modules/velocity_limits/velocity_limits.hpp"

#include <gtest/gtest.h>

#include <cstdio>

#include "modules/velocity_limits/test/vl_fixture.hpp"
#include "tests/support/alloc_counter.hpp"
#include "tools/eval/eval.hpp"

namespace rivermap::modules {
namespace {

using namespace vltest;
namespace vl = velocity_limits;

constexpr TimeNs kT0 = kNsPerSecond;
const Eigen::Vector3d kVehicle(0.0, 0.0, 3.0);
constexpr double kWallX_m = 6.05;  // mid-voxel: the nearest voxel face is at 6.0 m
// A big obstacle, a fast sweep and 50 % confidence: the detection term is
// k = 1 sweep = 0.05 s, so that data age can make the braking term bind.
const std::string kFastDetection =
    "velocity_limits:\n  min_obstacle_length_m: 5\n  confidence: 0.5\n  sweep_rate_hz: 20\n";

// eq. 6 physics by hand: D - L_C = T v + v^2 / a.
double hand_braking(double d, double t) {
  const double room = d - 0.5, a = 5.0;
  return room <= 0 ? 0.0 : 0.5 * a * (-t + std::sqrt(t * t + 4 * room / a));
}
double detection(const std::string& which, double d) {
  vl::DetectionParams p{.obstacle_length_m = 0.05, .max_range_m = 30.0};
  if (which == "fast") p.obstacle_length_m = 5, p.confidence = 0.5, p.sweep_rate_hz = 20;
  const vl::DetectionModel m = *vl::DetectionModel::create(p);
  if (d >= 30.0) return m.safe_velocity(30.0).velocity_m_s;
  const double lo = std::floor(d / 0.02) * 0.02;
  return std::min(m.safe_velocity(lo).velocity_m_s, m.safe_velocity(lo + 0.02).velocity_m_s);
}

// Feeds fresh laser, encoder and pose at t and the wall cloud (forward 270 deg).
void observe_wall(Harness& h, TimeNs t, TimeNs sample_t, double yaw_rad) {
  h.pose(t, kVehicle, yaw_rad);
  h.scan(t);
  h.cloud_fan(t, sample_t, kVehicle, wall_world(kWallX_m), -135, 135, 0.25, -80, 80, 0.25);
}

TEST(VelocityLimits, WallAheadIsTheBrakingSolutionWithDataAge) {
  Harness h(kFastDetection);
  ASSERT_TRUE(h.status().is_ok()) << h.status().to_string();
  observe_wall(h, kT0, kT0 - 300 * kMs, 0.0);  // data 0.3 s old: T = 0.4 s
  ASSERT_TRUE(h.status().is_ok()) << h.status().to_string();
  const msg::VelocityLimits& l = h.module().last_limits();
  ASSERT_FALSE(l.fail_safe());
  vl::SectorDistances sd;
  h.module().map().sector_distances(kVehicle, 30.0, sd);
  const double d_occ = std::min(sd.occupied_m[0], sd.occupied_m[71]);  // body sector 0 spans world 71 and 0
  EXPECT_GE(d_occ, kWallX_m - 0.1 - 1e-4);
  EXPECT_LE(d_occ, kWallX_m);
  const double expect = std::min(hand_braking(d_occ, 0.4), detection("fast", d_occ));
  std::printf("wall at %.2f m: D_occ %.3f, braking %.3f, detection %.3f, published %.4f m/s\n", kWallX_m, d_occ,
              hand_braking(d_occ, 0.4), detection("fast", d_occ), l.max_speed_m_s()[0]);
  // Densely observed: the unknown boundary ahead is at the wall (it does not bind).
  EXPECT_GE(std::min(sd.unknown_m[0], sd.unknown_m[71]), d_occ - 0.05);
  EXPECT_NEAR(l.max_speed_m_s()[0], expect, 1e-4);
  EXPECT_LT(hand_braking(d_occ, 0.4), detection("fast", d_occ));  // the braking term binds here
  EXPECT_EQ(l.reason(), msg::LIMIT_REASON_OBSTACLE);
  EXPECT_EQ(h.sink().distance.distances_cm()[0], static_cast<std::uint16_t>(std::lround(d_occ * 100)));

  // Fresh data (age 0): the eq. 6 detection term (k / lambda_w = 0.05 s) binds.
  observe_wall(h, kT0 + 25 * kMs, kT0 + 25 * kMs, 0.0);
  h.module().map().sector_distances(kVehicle, 30.0, sd);
  const double d2 = std::min(sd.occupied_m[0], sd.occupied_m[71]);
  EXPECT_NEAR(h.module().last_limits().max_speed_m_s()[0], std::min(hand_braking(d2, 0.1), detection("fast", d2)), 1e-4);
  EXPECT_EQ(h.module().last_limits().reason(), msg::LIMIT_REASON_DETECTION);

  // Right (body 90 deg = world south): no return beyond 10 m -> the unknown
  // boundary bounds it; detection at D_0 = 30 m.
  const msg::VelocityLimits& l2 = h.module().last_limits();
  const double unk = std::min(sd.unknown_m[53], sd.unknown_m[54]);  // world -90 deg: sectors 53 (265-270) and 54
  EXPECT_GT(unk, 8.0);
  const double right = std::min({5.0, hand_braking(unk, 0.1), detection("fast", 30.0)});
  EXPECT_NEAR(l2.max_speed_m_s()[18], right, 1e-3);
  EXPECT_GT(l2.max_speed_m_s()[18], l2.max_speed_m_s()[0]);
  // Behind (world west, never observed): the unknown boundary is within one
  // coarse cell (0.4 m) of the vehicle's observed surroundings.
  EXPECT_LE(std::min(sd.unknown_m[35], sd.unknown_m[36]), 1.2f);
  EXPECT_LE(l2.max_speed_m_s()[36], hand_braking(1.2, 0.1));
  EXPECT_EQ(h.sink().distance.distances_cm()[36], msg::OBSTACLE_DISTANCE_UNKNOWN);
  // Down: water 3 m below, never an obstacle: at most the height bound (the
  // cone also reaches the unobserved space behind).
  EXPECT_LE(l2.max_speed_down_m_s(), std::min(hand_braking(3.0, 0.1), detection("fast", 3.0)) + 1e-4);
  EXPECT_GT(l2.max_speed_down_m_s(), 0.5f);
  EXPECT_EQ(l2.increment_deg(), 5.0f);
  EXPECT_FLOAT_EQ(l2.detection_confidence(), 0.5f);
  EXPECT_FLOAT_EQ(l2.obstacle_length_m(), 5.0f);
}

TEST(VelocityLimits, DefaultFiveCentimetreDetectionLimitInFreeSpace) {
  Harness h;
  ASSERT_TRUE(h.status().is_ok()) << h.status().to_string();
  observe_wall(h, kT0, kT0, 0.0);
  const msg::VelocityLimits& l = h.module().last_limits();
  const double det30 = detection("default", 30.0);
  std::printf("eq. 2-6 for l = 5 cm at D_0 = 30 m: %.2f m/s; right sector %.3f, forward %.3f\n", det30,
              l.max_speed_m_s()[18], l.max_speed_m_s()[0]);
  EXPECT_NEAR(l.max_speed_m_s()[18], det30, 1e-4);
  EXPECT_EQ(l.reason(), msg::LIMIT_REASON_DETECTION);
  EXPECT_LE(l.max_speed_m_s()[0], l.max_speed_m_s()[18]);
}

TEST(VelocityLimits, YawNinetyDegreesMovesTheWallToTheRightSector) {
  Harness h(kFastDetection);
  ASSERT_TRUE(h.status().is_ok());
  observe_wall(h, kT0, kT0, M_PI / 2);  // facing north: the wall (east) is on the right
  const msg::VelocityLimits& l = h.module().last_limits();
  vl::SectorDistances sd;
  h.module().map().sector_distances(kVehicle, 30.0, sd);
  const double d_occ = std::min(sd.occupied_m[0], sd.occupied_m[71]);
  EXPECT_NEAR(l.max_speed_m_s()[18], std::min(hand_braking(d_occ, 0.1), detection("fast", d_occ)), 1e-4);
  EXPECT_GT(l.max_speed_m_s()[0], l.max_speed_m_s()[18] + 0.3f);   // north: free to the unknown boundary
  EXPECT_LE(l.max_speed_m_s()[18 + 36], hand_braking(1.2, 0.1));    // left = west: never observed
  EXPECT_EQ(h.sink().distance.distances_cm()[18], static_cast<std::uint16_t>(std::lround(d_occ * 100)));
}

// Steady inputs at 40 Hz from kT0; `stop` silences one input from t_stop to t_resume.
enum class Stop { kLaser, kEncoder, kPose, kFreeze };
void run_fail_safe(Stop stop, VelocityLimitsModule::Cause cause) {
  Harness h;
  ASSERT_TRUE(h.status().is_ok());
  const TimeNs t_stop = kT0 + 2 * kNsPerSecond, t_resume = kT0 + 4 * kNsPerSecond, t_end = kT0 + 5 * kNsPerSecond;
  TimeNs first_zero = 0, recovered = 0;
  for (TimeNs t = kT0; t <= t_end; t += kScanPeriod_ns) {
    const bool off = t >= t_stop && t < t_resume;
    if (!(off && stop == Stop::kPose)) h.pose(t, kVehicle, 0.0);
    h.scan(t, !(off && stop == Stop::kLaser), !(off && stop == Stop::kEncoder), off && stop == Stop::kFreeze);
    h.cloud_scan(t, kVehicle, wall_world(kWallX_m), 0.3 * static_cast<double>((t - kT0) / kScanPeriod_ns));
    const msg::VelocityLimits& l = h.module().last_limits();
    if (t > kT0 + kNsPerSecond && t < t_stop) {
      ASSERT_FALSE(l.fail_safe()) << "before the stop at " << t;
    }
    if (t >= t_stop && t < t_resume && first_zero == 0 && l.fail_safe()) first_zero = t;
    if (t >= t_resume && recovered == 0 && !l.fail_safe()) recovered = t;
  }
  ASSERT_TRUE(h.status().is_ok()) << h.status().to_string();
  ASSERT_NE(first_zero, 0);
  // Every limit message from first_zero to t_resume is all zero.
  for (std::size_t i = 0; i < h.sink().limits.size(); ++i) {
    const TimeNs t = h.sink().limit_times[i];
    if (t < first_zero || t >= t_resume) continue;
    const msg::VelocityLimits& l = h.sink().limits[i];
    ASSERT_TRUE(l.fail_safe());
    EXPECT_EQ(l.reason(), msg::LIMIT_REASON_STALE_INPUT);
    for (float v : l.max_speed_m_s()) ASSERT_EQ(v, 0.0f);
    ASSERT_EQ(l.max_speed_up_m_s(), 0.0f);
    ASSERT_EQ(l.max_speed_down_m_s(), 0.0f);
  }
  const double delay_s = static_cast<double>(first_zero - t_stop) / 1e9;
  std::printf("cause %d: zero after %.3f s, recovered %.3f s after resume, fault code %u\n", static_cast<int>(cause),
              delay_s, static_cast<double>(recovered - t_resume) / 1e9, h.health().fault_code);
  EXPECT_LE(delay_s, 0.5);
  if (stop != Stop::kFreeze) {
    EXPECT_GT(delay_s, 0.3);  // no hair trigger (a freeze: 5 readings)
  }
  EXPECT_NE(recovered, 0);
  EXPECT_LE(recovered - t_resume, 100 * kMs);
  EXPECT_EQ(h.health().fault_code, VelocityLimitsModule::fault_code(cause));
  EXPECT_EQ(h.health().fault_severity, runtime::Severity::kError);
  EXPECT_FALSE(h.health().fault_active);  // cleared on recovery
  EXPECT_FALSE(h.module().last_limits().fail_safe());
}

TEST(VelocityLimitsFailSafe, LaserStops) { run_fail_safe(Stop::kLaser, VelocityLimitsModule::kLaser); }
TEST(VelocityLimitsFailSafe, EncoderStops) { run_fail_safe(Stop::kEncoder, VelocityLimitsModule::kEncoder); }
TEST(VelocityLimitsFailSafe, PoseStops) { run_fail_safe(Stop::kPose, VelocityLimitsModule::kPose); }
TEST(VelocityLimitsFailSafe, SweepFreezes) { run_fail_safe(Stop::kFreeze, VelocityLimitsModule::kSweepStall); }

TEST(VelocityLimitsFailSafe, TimerZeroesLimitsWhenEverythingStops) {
  Harness h;
  for (TimeNs t = kT0; t <= kT0 + kNsPerSecond; t += kScanPeriod_ns) {
    h.pose(t, kVehicle, 0.0);
    h.scan(t);
    h.cloud_scan(t, kVehicle, wall_world(kWallX_m), 0.3 * static_cast<double>((t - kT0) / kScanPeriod_ns));
  }
  ASSERT_FALSE(h.module().last_limits().fail_safe());
  const std::size_t before = h.sink().limits.size();
  h.scheduler().run_until(kT0 + kNsPerSecond + 500 * kMs);
  EXPECT_TRUE(h.module().last_limits().fail_safe());
  EXPECT_GE(h.sink().limits.size() - before, 9u);  // >= 10 Hz without clouds (20 Hz timer)
}

TEST(VelocityLimitsCollision, QueriesOverTheTopic) {
  Harness h;
  observe_wall(h, kT0, kT0, 0.0);
  observe_wall(h, kT0 + 25 * kMs, kT0 + 25 * kMs, 0.0);
  const auto ask = [&](std::uint32_t id, msg::CollisionShape shape, Eigen::Vector3d a, Eigen::Vector3d b, bool unknown_occ,
                       msg::Frame frame = msg::FRAME_WORLD_ENU) {
    msg::CollisionQuery q;
    q.query_id(id);
    q.frame(frame);
    q.shape(shape);
    q.start_m({a.x(), a.y(), a.z()});
    q.end_m({b.x(), b.y(), b.z()});
    q.radius_m(0.3);
    q.unknown_is_occupied(unknown_occ);
    h.query(kT0 + 30 * kMs, q);
    EXPECT_EQ(h.sink().answers.back().query_id(), id);
    return h.sink().answers.back();
  };
  using V = Eigen::Vector3d;
  const msg::CollisionAnswer through = ask(1, msg::COLLISION_SHAPE_CAPSULE, V(4.5, 0, 3), V(7.5, 0, 3), true);
  EXPECT_EQ(through.result(), msg::COLLISION_RESULT_COLLISION);
  EXPECT_EQ(through.min_distance_m(), 0.0);
  const msg::CollisionAnswer free = ask(2, msg::COLLISION_SHAPE_SPHERE, V(1.5, 0, 3), V(1.5, 0, 3), true);
  EXPECT_EQ(free.result(), msg::COLLISION_RESULT_FREE);
  const msg::CollisionAnswer free_seg = ask(3, msg::COLLISION_SHAPE_CAPSULE, V(0.5, 0, 3), V(2.0, 0.5, 3), true);
  EXPECT_EQ(free_seg.result(), msg::COLLISION_RESULT_FREE);
  std::printf("free segment min distance %.3f m\n", free_seg.min_distance_m());
  const msg::CollisionAnswer behind = ask(4, msg::COLLISION_SHAPE_SPHERE, V(-3, 0, 3), V(-3, 0, 3), true);
  EXPECT_EQ(behind.result(), msg::COLLISION_RESULT_COLLISION);  // unknown = occupied
  const msg::CollisionAnswer behind_u = ask(5, msg::COLLISION_SHAPE_SPHERE, V(-3, 0, 3), V(-3, 0, 3), false);
  EXPECT_EQ(behind_u.result(), msg::COLLISION_RESULT_UNKNOWN);
  // Body frame: 1.5 m ahead of the vehicle = world (1.5, 0, 3).
  const msg::CollisionAnswer body = ask(6, msg::COLLISION_SHAPE_SPHERE, V(1.5, 0, 0), V(1.5, 0, 0), true, msg::FRAME_BODY_FRD);
  EXPECT_EQ(body.result(), msg::COLLISION_RESULT_FREE);
  msg::CollisionQuery bad;
  bad.query_id(7);
  bad.frame(msg::FRAME_WORLD_ENU);
  bad.shape(msg::COLLISION_SHAPE_SPHERE);
  bad.radius_m(0.0);
  h.query(kT0 + 30 * kMs, bad);
  EXPECT_EQ(h.sink().answers.back().result(), msg::COLLISION_RESULT_INVALID);
}

TEST(VelocityLimits, SteadyStateDoesNotAllocateAndStaysInBudget) {
  Harness h;
  ASSERT_TRUE(h.status().is_ok());
  h.sink().keep = false;
  const auto world = wall_world(40.0, 50.0, 10.0);
  const auto step = [&](int i) {
    const TimeNs t = kT0 + i * kScanPeriod_ns;
    const Eigen::Vector3d p = kVehicle + Eigen::Vector3d(0.05 * i, 0, 0);  // 2 m/s: recentres every 5 m
    h.pose(t, p, 0.0);
    h.scan(t);
    h.cloud_scan(t, p, world, 0.157 * i);
  };
  for (int i = 0; i < 80; ++i) step(i);
  constexpr int kScans = 400;  // 10 s, 20 m: several recentres and evictions
  test::AllocationScope scope;
  for (int i = 80; i < 80 + kScans; ++i) step(i);
  EXPECT_EQ(scope.allocations(), 0u) << "over " << kScans << " scans";
  ASSERT_TRUE(h.status().is_ok());
  EXPECT_FALSE(h.module().last_limits().fail_safe());
  EXPECT_EQ(h.module().counters().clouds, 80u + kScans);
  std::printf("memory used in configure: %llu of %llu bytes; map nodes %zu\n",
              static_cast<unsigned long long>(h.health().memory_used_bytes),
              static_cast<unsigned long long>(h.health().memory_budget_bytes), h.module().map().node_count());
  EXPECT_LE(h.health().memory_used_bytes, VelocityLimitsModule::kBudgetBytes);
}

TEST(VelocityLimitsConfig, OutOfRangeIsRefused) {
  Harness h("velocity_limits:\n  publish_rate_hz: 5\n");
  EXPECT_FALSE(h.status().is_ok());
  // The cones are no longer configurable: a narrower one would leave a gap
  // between them and the sectors.
  Harness cone("velocity_limits:\n  vertical_cone_deg: 45\n");
  EXPECT_FALSE(cone.status().is_ok());
}

// One rule splits the directions between sectors and up / down: the
// message's, the map's and the eval's.
TEST(VelocityLimits, TheSectorElevationIsTheMessagesEverywhere) {
  EXPECT_EQ(vl::kSectorElevationRad, msg::VELOCITY_LIMITS_SECTOR_ELEVATION_RAD);
  EXPECT_EQ(eval::kLimitSectorElevationRad, msg::VELOCITY_LIMITS_SECTOR_ELEVATION_RAD);
  EXPECT_DOUBLE_EQ(vl::kVerticalConeHalfAngleRad + vl::kSectorElevationRad, M_PI / 2);
}

TEST(Limits, WorldSectorsOfBodySector) {
  std::array<std::size_t, 2> w{};
  // yaw 0: body sector 0 spans world [-2.5, 2.5) deg: world sectors 71 and 0.
  ASSERT_EQ(vl::world_sectors_of_body_sector(0.0, 0, w), 2u);
  EXPECT_EQ(w[0], 71u);
  EXPECT_EQ(w[1], 0u);
  // Body sector 18 (right, 90 deg CW) at yaw 0 = world -90 deg: sectors 53, 54.
  ASSERT_EQ(vl::world_sectors_of_body_sector(0.0, 18, w), 2u);
  EXPECT_EQ(w[0], 53u);
  EXPECT_EQ(w[1], 54u);
  // yaw 2.5 deg: body sector 0 = world [0, 5) exactly; the touching edge counts too.
  EXPECT_EQ(vl::world_sectors_of_body_sector(2.5 * M_PI / 180 + 1e-9, 0, w), 2u);
  EXPECT_EQ(w[0], 0u);
  EXPECT_EQ(vl::world_sectors_of_body_sector(3.0 * M_PI / 180, 0, w), 2u);
  EXPECT_EQ(w[1], 1u);
  EXPECT_NEAR(vl::yaw_of_rad(level_q(1.0).w(), level_q(1.0).x(), level_q(1.0).y(), level_q(1.0).z()), 1.0, 1e-12);
  EXPECT_EQ(vl::braking_limit_m_s(0.4, 0.5, 0.1, 5), 0.0);
  EXPECT_NEAR(vl::braking_limit_m_s(3.0, 0.5, 0.1, 5), hand_braking(3.0, 0.1), 1e-12);
}

}  // namespace
}  // namespace rivermap::modules
