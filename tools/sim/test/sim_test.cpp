#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <numbers>
#include <string>
#include <vector>

#include "platform/record/recording.hpp"
#include "tools/sim/laser_model.hpp"
#include "tools/sim/path_obstacles.hpp"
#include "tools/sim/sim.hpp"
#include "tools/sim/trajectory.hpp"
#include "tools/sim/world.hpp"

namespace rivermap::sim {
namespace {

constexpr double kPi = std::numbers::pi;

TEST(LaserModel, NominalMountSeesAllAroundWithBlindConesUpAndDown) {
  const LaserMount m = nominal_laser_mount();
  // base +x, the sweep axis, is body up (FRD -z).
  EXPECT_NEAR((m.q_body_base * Eigen::Vector3d::UnitX() - Eigen::Vector3d(0, 0, -1)).norm(), 0.0, 1e-12);
  double min_forward_rad = kPi, min_up_rad = kPi, min_down_rad = kPi, min_right_rad = kPi;
  for (double s = 0; s < 2 * kPi; s += kPi / 180) {
    for (double mir = -0.75 * kPi; mir <= 0.75 * kPi + 1e-9; mir += kPi / 720) {
      Eigen::Vector3d o, d;
      laser_beam_body(m, s, mir, o, d);
      min_forward_rad = std::min(min_forward_rad, std::acos(std::clamp(d.x(), -1.0, 1.0)));
      min_right_rad = std::min(min_right_rad, std::acos(std::clamp(d.y(), -1.0, 1.0)));
      min_up_rad = std::min(min_up_rad, std::acos(std::clamp(-d.z(), -1.0, 1.0)));
      min_down_rad = std::min(min_down_rad, std::acos(std::clamp(d.z(), -1.0, 1.0)));
    }
  }
  // Forward and sideways are scanned; no beam comes closer than 45 deg to
  // straight up (the tilt), or 60 deg to straight down (that side of the
  // scan plane falls in the 90 deg gap behind the 270 deg field). By hand:
  // the beam at mirror angle m makes cos = cos(m) cos(45 deg) with the axis,
  // at most 1/sqrt(2) (m = 0, 45 deg), and -cos(135 deg) cos(45 deg) = 1/2
  // toward the other pole (m = +-135 deg, 60 deg).
  EXPECT_LT(min_forward_rad, 1.0 * kPi / 180);
  EXPECT_LT(min_right_rad, 1.0 * kPi / 180);
  EXPECT_NEAR(min_up_rad, kPi / 4, 0.01);
  EXPECT_NEAR(min_down_rad, kPi / 3, 0.01);
}

TEST(LaserModel, BeamFollowsEquationOneForTheNominalMount) {
  // The laser-to-base part of the nominal mount, with the base along the body.
  LaserMount m = nominal_laser_mount();
  m.q_body_base = Eigen::Quaterniond::Identity();
  Eigen::Vector3d o, d;
  laser_beam_body(m, 0.0, 0.0, o, d);
  // T_m tilts the laser 45 deg about base y: mirror 0 points forward-down (FRD).
  EXPECT_NEAR(d.x(), std::sqrt(0.5), 1e-12);
  EXPECT_NEAR(d.y(), 0.0, 1e-12);
  EXPECT_NEAR(d.z(), -std::sqrt(0.5), 1e-12);
  EXPECT_NEAR((o - (m.t_body_base + m.t_m)).norm(), 0.0, 1e-12);
  // A quarter sweep about base +x: (c, 0, -s) -> (c, s, 0).
  laser_beam_body(m, kPi / 2, 0.0, o, d);
  EXPECT_NEAR(d.x(), std::sqrt(0.5), 1e-12);
  EXPECT_NEAR(d.y(), std::sqrt(0.5), 1e-12);
  EXPECT_NEAR(d.z(), 0.0, 1e-12);
  // The scan plane's normal stands 45 deg from the sweep axis.
  const Eigen::Vector3d normal = m.q_m * Eigen::Vector3d::UnitZ();
  EXPECT_NEAR(std::acos(normal.dot(Eigen::Vector3d::UnitX())), kPi / 4, 1e-12);
  // Mirror +90 deg: the laser's y axis, unchanged by the 45 deg tilt about y.
  laser_beam_body(m, 0.0, kPi / 2, o, d);
  EXPECT_NEAR((d - Eigen::Vector3d::UnitY()).norm(), 0.0, 1e-12);
}

double clear_x(const World& w) {
  for (double x = 20; x < w.length_m() - 20; x += 1.0) {
    bool clear = true;
    for (const Primitive& p : w.primitives()) {
      if (p.kind == msg::OBSTACLE_TRUNK || p.kind == msg::OBSTACLE_CANOPY) continue;
      if (p.max_x > x - 3 && p.min_x < x + 3) clear = false;
    }
    if (clear) return x;
  }
  return -1;
}

TEST(World, BeamOnTheWaterPlaneHasTheAnalyticRange) {
  World w(WorldParams{.length_m = 300, .seed = 7});
  const double x = clear_x(w);
  ASSERT_GT(x, 0);
  const Vec3 o(x, w.centerline_y(x), 4.0);
  const Hit down = w.raycast(o, Vec3(0, 0, -1), 30);
  EXPECT_EQ(down.surface, Surface::kWater);
  EXPECT_NEAR(down.range_m, 4.0, 1e-3);
  EXPECT_NEAR(down.normal.z(), 1.0, 1e-12);
  // 30 deg off vertical along the river: range h / cos(30 deg).
  const Vec3 d(std::sin(kPi / 6), 0, -std::cos(kPi / 6));
  const Hit slant = w.raycast(o, d, 30);
  EXPECT_EQ(slant.surface, Surface::kWater);
  EXPECT_NEAR(slant.range_m, 4.0 / std::cos(kPi / 6), 1e-3);
  // Straight up under open sky (no canopy stretch): nothing within 30 m.
  if (!w.canopy_closed(x)) {
    EXPECT_EQ(w.raycast(o, Vec3(0, 0, 1), 30).surface, Surface::kNone);
  }
}

TEST(World, RiverWidthStaysWithinEightToFortyMetresAndBanksRise) {
  for (std::uint64_t seed : {1u, 2u, 3u, 4u}) {
    World w(WorldParams{.length_m = 1000, .seed = seed});
    for (double x = 0; x <= 1000; x += 0.5) {
      ASSERT_GE(w.width_m(x), 8.0);
      ASSERT_LE(w.width_m(x), 40.0);
      const double c = w.centerline_y(x);
      EXPECT_EQ(w.terrain_height_m(x, c), 0.0);
      // 3 m beyond the water's edge, perpendicular to the course: on the bank.
      const double cd = w.centerline_dy(x), k = 1.0 / std::sqrt(1 + cd * cd);
      const double off = w.width_m(x) / 2 + 3.0;
      EXPECT_GT(w.terrain_height_m(x - cd * k * off, c + k * off), 1.0);
    }
  }
}

TEST(World, ThinObstaclesHaveThePapersSizesAndLeaveThePathClear) {
  World w(WorldParams{.length_m = 1000, .seed = 3});
  int branches = 0, vines = 0, bridges = 0, boats = 0, crowns_over_water = 0;
  for (const Primitive& p : w.primitives()) {
    if (p.kind == msg::OBSTACLE_BRANCH) {
      ++branches;
      EXPECT_GE(2 * p.radius_m, 0.02);
      EXPECT_LE(2 * p.radius_m, 0.05);
      EXPECT_LT(std::fabs(p.p0.z() - p.p1.z()), 1.01);  // horizontal within 0.5 m each way
    }
    if (p.kind == msg::OBSTACLE_VINE) {
      ++vines;
      EXPECT_NEAR(p.p0.x(), p.p1.x(), 1e-12);  // vertical
    }
    if (p.kind == msg::OBSTACLE_BRANCH || p.kind == msg::OBSTACLE_VINE) {
      EXPECT_GE(std::fabs(w.lateral_m(p.p1.x(), p.p1.y())), 1.99);  // the flight path stays clear
    }
    if (p.kind == msg::OBSTACLE_CANOPY && w.over_water(p.p0.x(), p.p0.y())) {
      ++crowns_over_water;
      EXPECT_GE(p.p0.z() - p.radius_m, 10.0 - 1e-9);  // the canopy closes 10-20 m above the water
      EXPECT_LE(p.p0.z() - p.radius_m, 20.0 + 1e-9);
    }
    bridges += p.kind == msg::OBSTACLE_BRIDGE;
    boats += p.kind == msg::OBSTACLE_BOAT;
  }
  EXPECT_GT(branches + vines, 20);
  EXPECT_EQ(bridges, 3);
  EXPECT_EQ(boats, 2);
  EXPECT_GT(crowns_over_water, 10);
  EXPECT_TRUE(w.gps_denied(w.bridge_x()));
}

// Distance from p to the segment a-b.
double segment_distance_m(const Vec3& p, const Vec3& a, const Vec3& b) {
  const double u = std::clamp((p - a).dot(b - a) / (b - a).squaredNorm(), 0.0, 1.0);
  return (p - (a + u * (b - a))).norm();
}

TEST(PathObstacles, ThickBranchesComeWithinAMetreAndAHalfOfTheFlightButClearIt) {
  World w(WorldParams{.length_m = 1000, .seed = 3});
  const Trajectory traj(w, /*out_and_back=*/true, 3);
  const std::vector<Primitive> before = w.primitives();
  const int n = add_path_obstacles(w, traj, 3);
  ASSERT_EQ(w.primitives().size(), before.size() + static_cast<std::size_t>(n));
  EXPECT_GE(n, 5);  // 940 m of river, one every 80-140 m, none by the bridge
  EXPECT_TRUE(std::is_sorted(w.primitives().begin(), w.primitives().end(),
                             [](const Primitive& a, const Primitive& b) { return a.min_x < b.min_x; }));
  auto same = [](const Primitive& a, const Primitive& b) { return a.p0 == b.p0 && a.p1 == b.p1 && a.radius_m == b.radius_m; };
  std::vector<Primitive> added;
  for (const Primitive& p : w.primitives()) {
    if (std::none_of(before.begin(), before.end(), [&](const Primitive& q) { return same(p, q); })) added.push_back(p);
  }
  ASSERT_EQ(added.size(), static_cast<std::size_t>(n));  // the world's own obstacles are all still there
  std::vector<Vec3> path;
  for (double t = 0; t <= traj.duration_s(); t += 0.01) {
    Vec3 p;
    Eigen::Quaterniond q;
    traj.pose(t, p, q);
    path.push_back(p);
  }
  int overhead = 0, side = 0;
  for (const Primitive& o : added) {
    EXPECT_EQ(o.kind, msg::OBSTACLE_BRANCH);
    EXPECT_GE(2 * o.radius_m, 0.05);
    EXPECT_LE(2 * o.radius_m, 0.10);
    double closest_m = 1e9;
    std::size_t at = 0;
    for (std::size_t i = 0; i < path.size(); ++i) {
      const double d = segment_distance_m(path[i], o.p0, o.p1) - o.radius_m;
      if (d < closest_m) closest_m = d, at = i;
    }
    EXPECT_GE(closest_m, 0.9 - 1e-9) << "x " << o.p0.x();  // more than a vehicle radius (0.5 m) clear
    EXPECT_LE(closest_m, 1.6 + 0.05) << "x " << o.p0.x();  // and close enough to stop for
    const double lat0 = w.lateral_m(o.p0.x(), o.p0.y()), lat1 = w.lateral_m(o.p1.x(), o.p1.y());
    if (lat0 * lat1 < 0) {
      ++overhead;  // across the centerline, above every pass
      EXPECT_NEAR(o.p0.z(), o.p1.z(), 1e-12);
      EXPECT_GT(o.p0.z(), path[at].z() + 0.9);
    } else {
      ++side;  // from the bank, its tip 0.9-1.4 m from the centerline
      EXPECT_GE(std::fabs(lat1) - o.radius_m, 0.9 - 0.01);
      EXPECT_LE(std::fabs(lat1) - o.radius_m, 1.4 + 0.01);
    }
    // The laser sees it: a ray from the flight, 10 m before its closest
    // point, to the branch's nearest point ends on it.
    const std::size_t from = at > 300 ? at - 300 : 0;  // 3 s at 1.5-4.5 m/s
    const Vec3 origin = path[from];
    const Vec3 ab = o.p1 - o.p0;
    const double u = std::clamp((origin - o.p0).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
    const Vec3 axis = o.p0 + u * ab;
    const double expect_m = (axis - origin).norm() - o.radius_m;
    const Hit hit = w.raycast(origin, (axis - origin).normalized(), 30.0);
    EXPECT_EQ(hit.surface, Surface::kObject);
    EXPECT_NEAR(hit.range_m, expect_m, 1e-6) << "x " << o.p0.x();
  }
  EXPECT_GE(overhead, 1);
  EXPECT_GE(side, 1);
  // Deterministic, and from its own stream: the same seed, the same branches.
  World w2(WorldParams{.length_m = 1000, .seed = 3});
  EXPECT_EQ(add_path_obstacles(w2, Trajectory(w2, true, 3), 3), n);
  ASSERT_EQ(w2.primitives().size(), w.primitives().size());
  for (std::size_t i = 0; i < w.primitives().size(); ++i) EXPECT_TRUE(same(w.primitives()[i], w2.primitives()[i]));
}

TEST(Trajectory, FlightIsWithinTheMissionEnvelopeAndSelfConsistent) {
  World w(WorldParams{.length_m = 1000, .seed = 5});
  Trajectory traj(w, true, 5);
  EXPECT_GT(traj.path_length_m(), 1980.0);  // 2 x 990 m of x, longer along the meanders
  EXPECT_LT(traj.path_length_m(), 2400.0);
  double vmax = 0;
  for (double t = 0; t < traj.duration_s(); t += 0.05) {
    const VehicleState s = traj.state(t);
    ASSERT_GE(s.p.z(), 2.0);
    ASSERT_LE(s.p.z(), 6.0);
    vmax = std::max(vmax, s.v.head<2>().norm());
    // Derivatives agree with finite differences of the position.
    const double h = 1e-3;
    Vec3 p0, p1;
    Eigen::Quaterniond q0, q1;
    traj.pose(t - h, p0, q0);
    traj.pose(t + h, p1, q1);
    ASSERT_NEAR(((p1 - p0) / (2 * h) - s.v).norm(), 0.0, 2e-2) << t;
  }
  EXPECT_LE(vmax, 4.5 + 1e-3);  // along-course speed 1.5-4.5 m/s
  EXPECT_GE(traj.state(30.0).v.head<2>().norm(), 1.5 - 1e-3);
  // Hovering at the start (only the slow height change accelerates it): level,
  // body z (FRD) points down and the specific force reads -(g + a_z) along it.
  const VehicleState hover = traj.state(1.0);
  const Vec3 f = hover.q.conjugate() * (hover.a + Vec3(0, 0, 9.80665));
  EXPECT_NEAR(f.z(), -(9.80665 + hover.a.z()), 1e-9);
  EXPECT_NEAR(f.head<2>().norm(), 0.0, 1e-9);
  EXPECT_NEAR((hover.q * Vec3::UnitZ()).z(), -1.0, 1e-9);
  EXPECT_NEAR(hover.w_body.norm(), 0.0, 1e-6);
  // Yaw along the course: body x follows the centerline's tangent.
  const VehicleState cruise = traj.state(30.0);
  const Vec3 fwd = cruise.q * Vec3::UnitX();
  EXPECT_NEAR(std::atan2(fwd.y(), fwd.x()), std::atan(w.centerline_dy(cruise.p.x())), 0.02);
}

// The calibration sway: in place (the hover point +- the amplitudes), tilted
// by the thrust to the designed roll and pitch, its velocity and acceleration
// the derivatives of its position, and the flight after it the same flight
// sway_s later.
TEST(Trajectory, CalibrationSwayTiltsInPlaceThenFliesTheSameMission) {
  World w(WorldParams{.length_m = 300, .seed = 4});
  const Trajectory plain(w, false, 4), swaying(w, false, 4, 20.0);
  EXPECT_NEAR(swaying.duration_s(), plain.duration_s() + 20.0, 1e-9);
  const VehicleState still = plain.state(1.0);
  double max_roll_deg = 0, max_pitch_deg = 0, max_offset_m = 0;
  for (double t = 0; t <= 24.0; t += 0.01) {
    const VehicleState s = swaying.state(t);
    const Vec3 up_body = s.q * Vec3(0, 0, -1);  // FRD -z in the world
    const Vec3 fwd = s.q * Vec3::UnitX();
    const Vec3 left = s.q * Vec3(0, -1, 0);
    max_pitch_deg = std::max(max_pitch_deg, std::fabs(std::asin(fwd.z())) * 180 / M_PI);
    max_roll_deg = std::max(max_roll_deg, std::fabs(std::asin(left.z())) * 180 / M_PI);
    if (t <= 22.0) max_offset_m = std::max(max_offset_m, (s.p - still.p).head<2>().norm());
    // Thrust along a + g: the tilt is the acceleration's.
    ASSERT_NEAR((up_body - (s.a + Vec3(0, 0, 9.80665)).normalized()).norm(), 0.0, 1e-9) << t;
    if (t > 22.0) continue;  // the legs' tabulated arc length has its own (coarser) derivative test above
    const double h = 1e-4;
    const VehicleState s0 = swaying.state(t - h), s1 = swaying.state(t + h);
    ASSERT_NEAR(((s1.p - s0.p) / (2 * h) - s.v).norm(), 0.0, 1e-6) << t;
    ASSERT_NEAR(((s1.v - s0.v) / (2 * h) - s.a).norm(), 0.0, 1e-4) << t;  // the jerk steps where the ramps end
  }
  // The design's 20 and 16 deg, plus what the envelope's own acceleration and
  // the other axis's tilt add at their peaks.
  std::printf("calibration sway: max roll %.3f deg, max pitch %.3f deg, max offset %.3f m\n", max_roll_deg,
              max_pitch_deg, max_offset_m);
  EXPECT_GT(max_roll_deg, 19.5);
  EXPECT_LT(max_roll_deg, 21.5);
  EXPECT_GT(max_pitch_deg, 15.5);
  EXPECT_LT(max_pitch_deg, 17.5);
  EXPECT_LE(max_offset_m, std::hypot(kSwayRollAmp_m, kSwayPitchAmp_m) + 1e-9);
  // Before the sway and after it: the plain mission's states, shifted by 20 s.
  EXPECT_NEAR((swaying.state(1.0).p - plain.state(1.0).p).norm(), 0.0, 1e-12);
  for (double t = 2.5; t < plain.duration_s(); t += 7.3) {
    const VehicleState a = plain.state(t), b = swaying.state(t + 20.0);
    // The height wave runs on mission time: only x, y and the heading carry over.
    EXPECT_NEAR((a.p.head<2>() - b.p.head<2>()).norm(), 0.0, 1e-9) << t;
    EXPECT_NEAR((a.q * Vec3::UnitX() - b.q * Vec3::UnitX()).head<2>().norm(), 0.0, 2e-2) << t;
  }
}

std::string temp_path(const std::string& name) {
  return "/tmp/rivermap_sim_test_" + std::to_string(::getpid()) + "_" + name;
}

std::string slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}

// Under a sanitizer the mission is 1 s (the camera dominates: 1024x768 pairs
// under ASan cost ~3 s each); the counts follow from the rates either way.
#ifdef RIVERMAP_SLOW_TESTS
constexpr std::uint64_t kSmokeSeconds = 1;
#else
constexpr std::uint64_t kSmokeSeconds = 3;
#endif

TEST(Simulate, ThreeSecondsOfSmokeHaveEverySensorAtItsRateAndAreDeterministic) {
  const std::string a = temp_path("a.mcap"), b = temp_path("b.mcap"), c = temp_path("c.mcap");
  const double duration_s = static_cast<double>(kSmokeSeconds);
  const std::uint64_t scans = 40 * kSmokeSeconds + 1;  // 40 Hz, both ends
  const std::uint64_t pairs_expected = 5 * kSmokeSeconds;  // 5 Hz; the pair shot at the end is published after it
  SimReport rep;
  ASSERT_TRUE(simulate(SimOptions{.mission = Mission::kSmoke, .seed = 11, .duration_limit_s = duration_s}, a, &rep).is_ok());
  EXPECT_EQ(rep.gt_pose, 200 * kSmokeSeconds + 1);    // 200 Hz, both ends
  EXPECT_EQ(rep.imu, 100 * kSmokeSeconds + 1);        // 100 Hz
  EXPECT_EQ(rep.laser_scans, scans);
  EXPECT_EQ(rep.encoder, 2 * scans);                  // start and end of each scan
  EXPECT_EQ(rep.altimeter, 20 * kSmokeSeconds + 1);   // 20 Hz
  EXPECT_EQ(rep.gps, 2 * kSmokeSeconds + 1);          // 2 Hz
  EXPECT_EQ(rep.camera_rate_hz, kDefaultCameraRate_hz);
  EXPECT_EQ(rep.camera_frames, pairs_expected);
  EXPECT_EQ(rep.sync, scans + pairs_expected + 1);    // laser 40 Hz, camera trigger 5 Hz
  EXPECT_EQ(rep.laser_returns + rep.laser_no_returns, scans * 1081u);
  EXPECT_GT(rep.laser_returns, scans * 1081u / 4);    // banks, trees and near water
  EXPECT_GT(rep.laser_no_returns, scans * 1081u / 20);  // sky and grazing water
  SimReport rep2;
  ASSERT_TRUE(simulate(SimOptions{.mission = Mission::kSmoke, .seed = 11, .duration_limit_s = duration_s}, b, &rep2).is_ok());
  // Another seed (camera at 1 Hz to keep the test short) gives another file.
  ASSERT_TRUE(simulate(SimOptions{.mission = Mission::kSmoke, .seed = 12, .duration_limit_s = duration_s, .camera_rate_hz = 1.0},
                       c, nullptr)
                  .is_ok());
  EXPECT_EQ(slurp(a), slurp(b));
  EXPECT_NE(slurp(a), slurp(c));

  // The recording replays as our topics, with the ground truth on rt/gt/*.
  record::McapInput in;
  ASSERT_TRUE(in.open(a).is_ok());
  EXPECT_TRUE(in.skipped_channels().empty());
  std::vector<std::string> topics;
  for (const mcap::ChannelInfo& ch : in.reader().channels()) topics.push_back(ch.topic);
  for (const char* t : {"rt/sensors/laser_scan", "rt/sensors/imu", "rt/sensors/gps", "rt/sensors/altimeter",
                        "rt/sensors/sweep_encoder", "rt/sensors/sync_pulse", "rt/gt/pose", "rt/gt/laser_mount",
                        "rt/gt/obstacles", "rt/gt/river_centerline", "rt/sensors/stereo/image",
                        "rt/sensors/stereo/left/camera_info", "rt/sensors/stereo/right/camera_info",
                        "rt/gt/river_mask", "rt/gt/canopy_grid"}) {
    EXPECT_NE(std::find(topics.begin(), topics.end(), t), topics.end()) << t;
  }
  runtime::InputSource::Item item{};
  msg::LaserMountTruth mount;
  bool saw_mount = false;
  msg::StereoImage stereo;
  msg::GtRiverMask mask;
  msg::CameraInfo info_right;
  std::uint64_t pairs = 0, masks = 0, water_px = 0;
  std::int64_t last_sample_ns = -1;
  while (in.next(item)) {
    const msgs::TopicCodec& codec = *msgs::topic_info(item.topic).codec;
    if (item.topic == msgs::TopicId::gt_laser_mount) {
      ASSERT_TRUE(codec.deserialize(item.cdr, &mount).is_ok());
      saw_mount = true;
    } else if (item.topic == msgs::TopicId::camera_info_right) {
      ASSERT_TRUE(codec.deserialize(item.cdr, &info_right).is_ok());
    } else if (item.topic == msgs::TopicId::stereo_image) {
      ASSERT_TRUE(codec.deserialize(item.cdr, &stereo).is_ok());
      EXPECT_EQ(stereo.frame_seq(), pairs);
      EXPECT_EQ(stereo.left().encoding(), msg::PIXEL_ENCODING_BAYER_RGGB8);
      EXPECT_EQ(stereo.left().width_px(), 1024);
      EXPECT_EQ(stereo.right().height_px(), 768);
      EXPECT_EQ(stereo.left().data().size(), 1024u * 768u);
      EXPECT_EQ(stereo.right().data().size(), 1024u * 768u);
      EXPECT_EQ(stereo.timestamp() - stereo.timestamp_sample(), 40'000'000u);
      EXPECT_GT(stereo.left().exposure_us(), 0.0f);
      EXPECT_NE(stereo.left().data(), stereo.right().data());
      last_sample_ns = static_cast<std::int64_t>(stereo.timestamp_sample());
      ++pairs;
    } else if (item.topic == msgs::TopicId::gt_river_mask) {
      ASSERT_TRUE(codec.deserialize(item.cdr, &mask).is_ok());
      // Written right after its pair, with the same capture time.
      EXPECT_EQ(static_cast<std::int64_t>(mask.timestamp_sample()), last_sample_ns);
      EXPECT_EQ(mask.frame_seq() + 1, pairs);
      ASSERT_EQ(mask.mask().size(), 1024u * 768u);
      ASSERT_FALSE(std::isnan(mask.horizon_row_px()));
      // Water is only ever seen below the true horizon.
      for (std::size_t v = 0; v < 768; ++v) {
        for (std::size_t u = 0; u < 1024; ++u) {
          if (mask.mask()[v * 1024 + u] == 0) continue;
          ++water_px;
          const double row = mask.horizon_row_px() + mask.horizon_slope() * (static_cast<double>(u) - 511.5);
          EXPECT_GT(static_cast<double>(v), row - 1.0) << "water above the horizon at " << u << "," << v;
          if (static_cast<double>(v) <= row - 1.0) break;
        }
      }
      ++masks;
    }
  }
  ASSERT_TRUE(saw_mount);
  EXPECT_EQ(pairs, pairs_expected);
  EXPECT_EQ(masks, pairs_expected);
  EXPECT_GT(water_px, pairs_expected * 1024u * 768u / 10);  // the river fills a good part of the view
  EXPECT_NEAR(info_right.p()[3], -info_right.k()[0] * 0.12, 1e-9);
  // The true T_m differs from the hand-measured one by the injected 0.8 deg / 8 mm.
  const Eigen::Quaterniond qt(mount.q_true()[0], mount.q_true()[1], mount.q_true()[2], mount.q_true()[3]);
  const Eigen::Quaterniond qn(mount.q_nominal()[0], mount.q_nominal()[1], mount.q_nominal()[2], mount.q_nominal()[3]);
  EXPECT_NEAR(qn.angularDistance(qt), 0.8 * kPi / 180, 1e-9);
  const Eigen::Vector3d dt(mount.t_true_m()[0] - mount.t_nominal_m()[0], mount.t_true_m()[1] - mount.t_nominal_m()[1],
                           mount.t_true_m()[2] - mount.t_nominal_m()[2]);
  EXPECT_NEAR(dt.norm(), 0.008, 1e-12);
  std::remove(a.c_str());
  std::remove(b.c_str());
  std::remove(c.c_str());
}

}  // namespace
}  // namespace rivermap::sim
