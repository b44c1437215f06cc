// The canopy grid on the synthetic scene: heights in the right cells, free
// rays against noise, unknown stays unknown, the window and the pool.
#include "modules/canopy_map/canopy_grid.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "modules/canopy_map/test/scene.hpp"

namespace rivermap::canopy {
namespace {

constexpr double kDz = 0.25;
constexpr double kEps = 1e-4;

// Summary of the column holding (east, north); state unobserved when no tile holds it.
ColumnSummary column_at(const CanopyGrid& g, double east_m, double north_m) {
  const double edge = g.tile_edge_m();
  const auto te = static_cast<std::int32_t>(std::floor(east_m / edge));
  const auto tn = static_cast<std::int32_t>(std::floor(north_m / edge));
  for (const CanopyGrid::Tile& t : g.tiles()) {
    if (!t.active || t.te != te || t.tn != tn) continue;
    std::vector<ColumnSummary> s(CanopyGrid::kColumns);
    g.summarize(t, s);
    const int cx = static_cast<int>(std::floor((east_m - te * edge) / g.config().resolution_m));
    const int cy = static_cast<int>(std::floor((north_m - tn * edge) / g.config().resolution_m));
    return s[static_cast<std::size_t>(cy * CanopyGrid::kTileCells + cx)];
  }
  return ColumnSummary{ColumnState::kUnobserved, NAN, NAN, NAN};
}

class CanopyGridTest : public ::testing::Test {
 protected:
  void SetUp() override { ASSERT_TRUE(grid_.configure(cfg_)); }
  // The vehicle flies east along y = 0 at 2 m, one sweep per metre.
  void fly(bool with_branch = true) {
    for (double x = -6.0; x <= 6.0 + 1e-9; x += 1.0) {
      const std::array<double, 3> o{x, 0.0, 2.0};
      grid_.recentre(o[0], o[1], {});
      const std::vector<GridPoint> pts = test::sweep(scene_, o, with_branch);
      const CanopyGrid::InsertStats s = grid_.insert(o, pts, 1);
      EXPECT_EQ(s.dropped_voxels, 0u);
    }
  }
  GridConfig cfg_;
  CanopyGrid grid_;
  test::Scene scene_;
};

TEST_F(CanopyGridTest, FlatCanopyAndABranchGiveCanopyAndClearanceInTheRightCells) {
  fly();
  // Open canopy cells beside the path: canopy = clearance = 12 m.
  for (const auto& [e, n] : {std::pair{-3.25, 2.25}, std::pair{0.25, -4.75}, std::pair{2.75, 6.25}}) {
    const ColumnSummary c = column_at(grid_, e, n);
    ASSERT_EQ(c.state, ColumnState::kOccupied) << e << "," << n;
    EXPECT_NEAR(c.canopy_top_m, 12.0, kDz + kEps) << e << "," << n;
    EXPECT_NEAR(c.clearance_m, 12.0, kDz + kEps) << e << "," << n;
    EXPECT_GT(c.corridor_m, 1.0) << e << "," << n;
    EXPECT_LE(c.corridor_m, c.clearance_m + kEps);
  }
  // Under the branch: clearance 4 m, canopy still 12 m above it.
  for (const double n : {-2.25, 0.25, 2.75}) {
    const ColumnSummary c = column_at(grid_, 5.25, n);
    ASSERT_EQ(c.state, ColumnState::kOccupied) << n;
    EXPECT_NEAR(c.clearance_m, 4.0, kDz + kEps) << n;
    EXPECT_NEAR(c.canopy_top_m, 12.0, kDz + kEps) << n;
    EXPECT_LE(c.corridor_m, c.clearance_m + kEps);
  }
  // Next to the branch the clearance is the canopy's again.
  EXPECT_NEAR(column_at(grid_, 6.25, 0.25).clearance_m, 12.0, kDz + kEps);
  EXPECT_NEAR(column_at(grid_, 5.25, 4.25).clearance_m, 12.0, kDz + kEps);
}

TEST_F(CanopyGridTest, TheCorridorOfAColumnSeenStraightUpReachesTheCanopyLessTheGuard) {
  // Vertical beams from 0.6 m (inside the first bin above the margin) to the canopy.
  const std::array<double, 3> o{3.1, 0.1, 0.6};
  grid_.recentre(o[0], o[1], {});
  const std::vector<GridPoint> up{{3.1f, 0.1f, 12.1f, PointKind::kReturn}};
  grid_.insert(o, up, 1);
  const ColumnSummary c = column_at(grid_, 3.1, 0.1);
  ASSERT_EQ(c.state, ColumnState::kOccupied);
  EXPECT_NEAR(c.clearance_m, 12.0, kEps);
  EXPECT_NEAR(c.canopy_top_m, 12.25, kEps);
  // Free from the margin up to the guard below the return, then unknown.
  EXPECT_GE(c.corridor_m, 12.1 - cfg_.hit_guard_m - kDz - kEps);
  EXPECT_LT(c.corridor_m, c.clearance_m);
}

TEST_F(CanopyGridTest, FreeRaysRemoveASpuriousHit) {
  const std::array<double, 3> o0{0.0, 0.0, 2.0};
  grid_.recentre(0, 0, {});
  const std::vector<GridPoint> noise{{3.1f, 0.1f, 6.1f, PointKind::kReturn}};
  grid_.insert(o0, noise, 1);
  const std::vector<GridPoint> canopy{{3.1f, 0.1f, 12.1f, PointKind::kReturn}};
  const std::array<double, 3> below{3.1, 0.1, 1.0};
  grid_.insert(below, canopy, 2);
  EXPECT_NEAR(column_at(grid_, 3.1, 0.1).clearance_m, 6.0, kEps);  // one hit against one miss: still occupied
  EXPECT_GT(grid_.log_odds_at(3.1, 0.1, 6.1), 0.0);
  for (int k = 0; k < 2; ++k) grid_.insert(below, canopy, 3 + k);
  EXPECT_LT(grid_.log_odds_at(3.1, 0.1, 6.1), 0.0);
  const ColumnSummary c = column_at(grid_, 3.1, 0.1);
  EXPECT_NEAR(c.clearance_m, 12.0, kEps);
  EXPECT_NEAR(c.canopy_top_m, 12.25, kEps);
}

TEST_F(CanopyGridTest, WaterAndNoReturnPointsNeverOccupy) {
  const std::array<double, 3> o{0.0, 0.0, 2.0};
  grid_.recentre(0, 0, {});
  const std::vector<GridPoint> pts{{4.0f, 0.0f, 0.0f, PointKind::kWater}, {0.0f, 4.0f, 8.0f, PointKind::kNoReturn}};
  const CanopyGrid::InsertStats s = grid_.insert(o, pts, 1);
  EXPECT_EQ(s.voxels_hit, 0u);
  EXPECT_GT(s.voxels_missed, 0u);
  EXPECT_EQ(column_at(grid_, 0.1, 3.9).state, ColumnState::kFree);
  EXPECT_TRUE(std::isnan(column_at(grid_, 0.1, 3.9).canopy_top_m));
}

TEST_F(CanopyGridTest, UnobservedColumnsStayNaN) {
  fly();
  // In an active tile but beyond every beam (30 m from x = 6 reaches x = 36).
  const ColumnSummary far = column_at(grid_, 45.25, 0.25);
  EXPECT_EQ(far.state, ColumnState::kUnobserved);
  EXPECT_TRUE(std::isnan(far.canopy_top_m));
  EXPECT_TRUE(std::isnan(far.clearance_m));
  EXPECT_TRUE(std::isnan(far.corridor_m));
  EXPECT_TRUE(std::isnan(grid_.log_odds_at(45.25, 0.25, 12.0)));
  // No tile at all.
  EXPECT_EQ(column_at(grid_, 500.0, 500.0).state, ColumnState::kUnobserved);
}

TEST_F(CanopyGridTest, TilesLeavingTheWindowAreHandedOutAndTheirSlotsReused) {
  fly();
  const std::size_t before = grid_.active_tiles();
  std::printf("tiles after the flight: %zu of %zu (bins %zu, pool %zu bytes)\n", before, cfg_.pool_tiles,
              grid_.bins(), CanopyGrid::bytes_for(cfg_));
  EXPECT_LE(before, 49u);
  std::size_t evicted = 0;
  grid_.recentre(1000.0, 0.0, [&](const CanopyGrid::Tile& t) {
    EXPECT_TRUE(t.active);
    ++evicted;
  });
  EXPECT_EQ(evicted, before);
  EXPECT_EQ(grid_.active_tiles(), 0u);
  const std::array<double, 3> o{1000.0, 0.0, 2.0};
  const std::vector<GridPoint> pts{{1003.1f, 0.1f, 6.1f, PointKind::kReturn}};
  EXPECT_EQ(grid_.insert(o, pts, 5).dropped_voxels, 0u);
  EXPECT_GT(grid_.active_tiles(), 0u);
}

TEST_F(CanopyGridTest, AFullPoolDropsAndCountsVoxels) {
  cfg_.pool_tiles = 1;
  ASSERT_TRUE(grid_.configure(cfg_));
  const std::array<double, 3> o{15.9, 0.1, 2.0};  // near the east edge of tile 0
  grid_.recentre(o[0], o[1], {});
  const std::vector<GridPoint> pts{{25.0f, 0.1f, 6.0f, PointKind::kReturn}};
  const CanopyGrid::InsertStats s = grid_.insert(o, pts, 1);
  EXPECT_GT(s.dropped_voxels, 0u);
  EXPECT_GT(s.voxels_missed, 0u);
}

TEST_F(CanopyGridTest, InconsistentConfigsAreRefused) {
  GridConfig c = cfg_;
  c.max_ray_m = c.working_half_extent_m + 1.0;
  EXPECT_FALSE(grid_.configure(c));
  c = cfg_;
  c.max_log_odds = 10.0;  // beyond the byte
  EXPECT_FALSE(grid_.configure(c));
  c = cfg_;
  c.resolution_m = 0.0;
  EXPECT_FALSE(grid_.configure(c));
}

}  // namespace
}  // namespace rivermap::canopy
