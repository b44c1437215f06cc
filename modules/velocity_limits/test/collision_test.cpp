#include "modules/velocity_limits/collision.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "tests/support/alloc_counter.hpp"

namespace rivermap::velocity_limits {
namespace {

using Eigen::Vector3d;
constexpr double kRes = 0.1;
constexpr double kMaxDistanceM = 1.0;
// Both answers are exact for the voxel map; FCL's GJK adds ~1e-6 m.
constexpr double kToleranceM = 1e-4;

LocalMapConfig config() {
  LocalMapConfig c;
  c.budget_bytes = 16u << 20;
  c.max_points_per_insert = 4096;
  c.half_extent_m = 6.0;
  c.z_below_m = 3.0;
  c.z_above_m = 3.0;
  return c;
}

// Brute force: every occupied or unknown voxel of the window within the
// query box, plus the window's outside.
double brute_force(const LocalMap& map, const Vector3d& a, const Vector3d& b, double r) {
  const Vector3d lo_w = map.window_min();
  const Vector3d hi_w = map.window_max();
  double best = kMaxDistanceM;
  for (const Vector3d& p : {a, b}) {
    const double inside = std::min((p - lo_w).minCoeff(), (hi_w - p).minCoeff());
    best = std::min(best, std::max(0.0, inside) - r);
  }
  const Vector3d lo = (a.cwiseMin(b).array() - (r + kMaxDistanceM + kRes)).matrix().cwiseMax(lo_w);
  const Vector3d hi = (a.cwiseMax(b).array() + (r + kMaxDistanceM + kRes)).matrix().cwiseMin(hi_w);
  const Vector3d anchor = map.anchor();
  for (double x = std::floor((lo.x() - anchor.x()) / kRes) * kRes + anchor.x(); x < hi.x(); x += kRes)
    for (double y = std::floor((lo.y() - anchor.y()) / kRes) * kRes + anchor.y(); y < hi.y(); y += kRes)
      for (double z = std::floor((lo.z() - anchor.z()) / kRes) * kRes + anchor.z(); z < hi.z(); z += kRes) {
        const Vector3d vlo(x, y, z);
        const Vector3d c = vlo + Vector3d::Constant(kRes / 2);
        if (!map.in_window(c) || map.state(c) == CellState::kFree) continue;
        best = std::min(best, segment_box_distance(a, b, vlo, vlo + Vector3d::Constant(kRes)) - r);
      }
  return best;
}

TEST(Collision, SegmentBoxDistanceMatchesSampling) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-2, 2);
  const Vector3d lo(-0.3, -0.2, -0.1);
  const Vector3d hi(0.4, 0.1, 0.5);
  for (int i = 0; i < 200; ++i) {
    const Vector3d a(u(rng), u(rng), u(rng));
    const Vector3d b(u(rng), u(rng), u(rng));
    double sampled = 1e9;
    for (int k = 0; k <= 20000; ++k) sampled = std::min(sampled, point_box_distance(a + (b - a) * (k / 20000.0), lo, hi));
    const double exact = segment_box_distance(a, b, lo, hi);
    EXPECT_LE(exact, sampled + 1e-12);
    EXPECT_NEAR(exact, sampled, 5e-4);
  }
}

// A random map: a known free block with random occupied voxels, unknown around it.
class RandomMap : public ::testing::Test {
 protected:
  void SetUp() override {
    map_.recentre({0, 0, 0}, true);
    std::mt19937 rng(7);
    std::uniform_real_distribution<double> u(0, 1);
    for (double x = -3; x < 3; x += kRes)
      for (double y = -3; y < 3; y += kRes)
        for (double z = -1.5; z < 1.5; z += kRes) {
          const Vector3d c(x + kRes / 2, y + kRes / 2, z + kRes / 2);
          const double p = u(rng);
          if (p < 0.002) map_.set_cell(c, true);
          else if (p < 0.998) map_.set_cell(c, false);  // 0.2 % left unknown inside too
        }
    map_.commit();
  }
  LocalMap map_{config()};
};

TEST_F(RandomMap, SpheresAndCapsulesAgreeWithBruteForce) {
  CollisionChecker fcl_check(map_, kMaxDistanceM, CollisionChecker::Occupied::kFcl);
  CollisionChecker own_check(map_, kMaxDistanceM, CollisionChecker::Occupied::kOwnTraversal);
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-2.5, 2.5);
  std::uniform_real_distribution<double> ur(0.05, 0.3);
  std::uniform_real_distribution<double> ul(-0.8, 0.8);
  int collisions = 0;
  for (int i = 0; i < 150; ++i) {
    const Vector3d a(u(rng), u(rng), u(rng) * 0.5);
    const Vector3d b = (i % 2 == 0) ? a : Vector3d(a + Vector3d(ul(rng), ul(rng), ul(rng)));
    const double r = ur(rng);
    const double truth = brute_force(map_, a, b, r);
    const CollisionResult f = fcl_check.segment(a, b, r);
    const CollisionResult o = own_check.segment(a, b, r);
    SCOPED_TRACE(::testing::Message() << "query " << i << " a=" << a.transpose() << " b=" << b.transpose() << " r=" << r);
    EXPECT_EQ(f.collides, truth <= 0);
    EXPECT_EQ(o.collides, truth <= 0);
    EXPECT_NEAR(f.distance_m, std::clamp(truth, 0.0, kMaxDistanceM), kToleranceM);
    EXPECT_NEAR(o.distance_m, std::clamp(truth, 0.0, kMaxDistanceM), kToleranceM);
    collisions += truth <= 0;
  }
  EXPECT_GT(collisions, 10);
  EXPECT_LT(collisions, 140);
}

TEST_F(RandomMap, SteadyStateQueriesDoNotTouchTheHeap) {
  CollisionChecker check(map_, kMaxDistanceM);
  std::vector<Vector3d> path = {{-1, 0, 0}, {-0.5, 0.2, 0}, {0, 0.3, 0.1}};
  for (int i = 0; i < 10; ++i) (void)check.trajectory(path, 0.2);
  rivermap::test::AllocationScope count;
  for (int i = 0; i < 100; ++i) {
    runtime::PoolScope scope(const_cast<LocalMap&>(map_).pool());
    (void)check.sphere({0.1 * (i % 10), 0, 0}, 0.3);
    (void)check.trajectory(path, 0.05 + 0.002 * i);
  }
  EXPECT_EQ(count.allocations(), 0u);
}

// A box corridor: free for |y| < 0.5 m, |z| < 1.5 m, |x| < 4 m; walls of occupied cells around it.
TEST(CollisionCorridor, SphereCollidesIffRadiusExceedsHalfWidth) {
  LocalMap map(config());
  map.recentre({0, 0, 0}, true);
  for (double x = -4.1; x < 4.1; x += kRes)
    for (double y = -0.6; y < 0.6; y += kRes)
      for (double z = -1.6; z < 1.6; z += kRes) {
        const Vector3d c(x + kRes / 2, y + kRes / 2, z + kRes / 2);
        const bool inside = std::abs(c.x()) < 4.0 && std::abs(c.y()) < 0.5 && std::abs(c.z()) < 1.5;
        map.set_cell(c, !inside);
      }
  map.commit();
  CollisionChecker check(map, 2.0);
  for (double r : {0.2, 0.4, 0.49, 0.51, 0.6}) {
    const CollisionResult res = check.sphere({0, 0, 0}, r);
    EXPECT_EQ(res.collides, r > 0.5) << r;
    if (r < 0.5) {
      EXPECT_NEAR(res.distance_m, 0.5 - r, 1e-6) << r;
    }
    // Swept along the corridor: same half width.
    EXPECT_EQ(check.segment({-3, 0, 0}, {3, 0, 0}, r).collides, r > 0.5) << r;
  }
  // Off-centre by 0.1 m: the near wall is 0.4 m away.
  EXPECT_NEAR(check.sphere({0, 0.1, 0}, 0.3).distance_m, 0.1, 1e-6);
}

TEST(CollisionUnknown, UnobservedSpaceIsOccupied) {
  LocalMap map(config());
  map.recentre({0, 0, 0}, true);
  CollisionChecker check(map, 2.0);
  // An empty map: everything unknown.
  EXPECT_TRUE(check.sphere({1, 1, 0}, 0.1).collides);
  // A free block, unknown around it: distance to the unknown faces.
  for (double x = -1; x < 1; x += kRes)
    for (double y = -1; y < 1; y += kRes)
      for (double z = -1; z < 1; z += kRes) map.set_cell({x + kRes / 2, y + kRes / 2, z + kRes / 2}, false);
  map.commit();
  const CollisionResult in_free = check.sphere({0, 0, 0}, 0.3);
  EXPECT_FALSE(in_free.collides);
  EXPECT_NEAR(in_free.distance_m, 0.7, 1e-6);
  EXPECT_TRUE(check.sphere({0.9, 0, 0}, 0.3).collides);
  EXPECT_TRUE(check.segment({0, 0, 0}, {3, 0, 0}, 0.1).collides);  // runs into the unobserved
  EXPECT_TRUE(check.sphere({1.5, 0, 0}, 0.1).collides);
  // FCL alone sees nothing here (unknown is free to it).
  EXPECT_GT(check.occupied_distance_fcl({1.5, 0, 0}, {1.5, 0, 0}, 0.1), 1.0);
}

}  // namespace
}  // namespace rivermap::velocity_limits
