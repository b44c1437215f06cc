#include "modules/velocity_limits/local_map.hpp"

#include <gtest/gtest.h>

#include <cstdio>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "modules/velocity_limits/test/scan_fixture.hpp"
#include "tests/support/alloc_counter.hpp"

namespace rivermap::velocity_limits {
namespace {

using Eigen::Vector3d;

LocalMapConfig small_config() {
  LocalMapConfig c;
  c.budget_bytes = 64u << 20;
  c.max_points_per_insert = 4096;
  return c;
}

// Nodes in the tree (walked) == 16-byte blocks in use; arrays == 64-byte blocks: no leak.
void expect_pool_matches_tree(const LocalMap& map) {
  std::size_t nodes = 0;
  std::size_t arrays = 0;
  const octomap::OcTree& t = map.tree();
  for (auto it = t.begin_tree(), end = t.end_tree(); it != end; ++it) {
    ++nodes;
    if (t.nodeHasChildren(&*it)) ++arrays;
  }
  EXPECT_EQ(nodes, map.pool().in_use(0));
  EXPECT_EQ(arrays, map.pool().in_use(2));
  EXPECT_EQ(nodes, map.node_count());
}

// The walk's stepped ring index reads what the grid's own lookup reads, for
// rays starting inside the box (stepped) and outside it (looked up), across
// the ring's wrap on every axis; each cell it reports is the one the ray
// is in between its entry and exit; once out of the box it stays out.
TEST(CoarseFreeGrid, WalkReadsEveryCellItCrossesAsTheGridDoes) {
  constexpr double kCell = 0.4;
  detail::CoarseFreeGrid grid(kCell, Vector3d(8.0, 6.0, 4.0));  // 22 x 17 x 12 cells
  // A box off the ring's origin: lo mod n != 0 on every axis, so the ring wraps inside it.
  const Eigen::Vector3i lo(7, -3, 5), hi(27, 12, 15);
  grid.set_box(lo, hi);
  std::uint64_t state = 0x9E3779B97F4A7C15ull;
  auto uniform = [&state](double a, double b) {
    state = state * 6364136223846793005ull + 1442695040888963407ull;
    return a + (b - a) * static_cast<double>(state >> 11) / 9007199254740992.0;
  };
  const Vector3d lo_m = lo.cast<double>() * kCell, hi_m = hi.cast<double>() * kCell;
  for (int i = 0; i < 300; ++i) {
    const Vector3d a(uniform(lo_m.x(), hi_m.x()), uniform(lo_m.y(), hi_m.y()), uniform(lo_m.z(), hi_m.z()));
    const Vector3d b(uniform(lo_m.x(), hi_m.x()), uniform(lo_m.y(), hi_m.y()), uniform(lo_m.z(), hi_m.z()));
    (void)grid.mark_segment(a, b);
  }
  std::size_t free_seen = 0, outside_starts = 0;
  for (int r = 0; r < 2000; ++r) {
    const Vector3d o(uniform(lo_m.x() - 2, hi_m.x() + 2), uniform(lo_m.y() - 2, hi_m.y() + 2),
                     uniform(lo_m.z() - 2, hi_m.z() + 2));
    Vector3d d(uniform(-1, 1), uniform(-1, 1), uniform(-1, 1));
    if (r % 10 == 0) d.z() = 0;  // parallel to an axis
    d.normalize();
    detail::CoarseFreeGrid::Walk walk(grid, o / kCell, d, kCell, 1e-12);
    const bool started_inside = walk.in_box();
    outside_starts += started_inside ? 0 : 1;
    bool left = false;
    double t_in = 0;
    for (int k = 0; k < 80; ++k) {
      const auto& c = walk.cell();
      const Eigen::Vector3i ci(c[0], c[1], c[2]);
      ASSERT_EQ(walk.free(), grid.free(ci)) << "ray " << r << " step " << k;
      if (started_inside) {
        ASSERT_EQ(walk.in_box(), grid.in_box(ci)) << "ray " << r << " step " << k;
        if (!grid.in_box(ci)) left = true;
        ASSERT_FALSE(left && grid.in_box(ci)) << "re-entered the box";
      }
      // The ray's point midway through the cell lies in it.
      const double t_out = walk.t_exit();
      ASSERT_GE(t_out, t_in);
      const Vector3d mid = (o + 0.5 * (t_in + t_out) * d) / kCell;
      for (int ax = 0; ax < 3; ++ax) {
        EXPECT_GE(mid(ax), c[ax] - 1e-9) << "ray " << r << " step " << k;
        EXPECT_LE(mid(ax), c[ax] + 1 + 1e-9) << "ray " << r << " step " << k;
      }
      free_seen += walk.free() ? 1 : 0;
      t_in = t_out;
      (void)walk.advance();
    }
  }
  EXPECT_GT(outside_starts, 100u);
  EXPECT_GT(free_seen, 1000u);  // marked cells were met, not only empty ones (5869 of 160000)
}

TEST(LocalMap, ReturnIsOccupiedRayIsFreeBeyondIsUnknown) {
  LocalMap map(small_config());
  const Vector3d o(0, 0, 0);
  std::vector<MapPoint> pts = {{5.0f, 0.05f, 0.05f, PointKind::kReturn}};
  const InsertStats st = map.insert_scan(o, pts);
  EXPECT_EQ(st.endpoints, 1u);
  EXPECT_EQ(map.state({5.0, 0.05, 0.05}), CellState::kOccupied);
  EXPECT_EQ(map.state({2.5, 0.05, 0.05}), CellState::kFree);
  EXPECT_EQ(map.state({6.0, 0.05, 0.05}), CellState::kUnknown);
  EXPECT_EQ(map.state({2.5, 3.0, 0.05}), CellState::kUnknown);
  expect_pool_matches_tree(map);
}

// The fine free cells of a ray are exactly the voxels its segment crosses
// (brute force: the segment sampled every 0.05 mm), the return's own voxel
// occupied, and no neighbour of them touched.
TEST(LocalMap, FineFreeCellsAreTheVoxelsTheRayCrosses) {
  LocalMapConfig c = small_config();
  c.fine_free_range_m = 3.0;  // the whole ray below is in the fine tree
  for (const Vector3d& end : {Vector3d(2.03, 1.51, 0.74), Vector3d(-1.27, 2.11, -0.93), Vector3d(0.35, -0.02, 2.41)}) {
    LocalMap map(c);
    map.recentre({0, 0, 0});  // the anchor: voxel faces at multiples of 0.1 m
    const Vector3d o(0.012, 0.047, 0.031);  // inside a voxel, not on a face (a ray from a corner touches neighbours at a point)
    std::vector<MapPoint> pts = {{static_cast<float>(end.x()), static_cast<float>(end.y()), static_cast<float>(end.z()), PointKind::kReturn}};
    map.insert_scan(o, pts);
    const double res = c.resolution_m;
    const auto voxel = [&](const Vector3d& p) {
      const Vector3d m = p - map.anchor();
      return Eigen::Vector3i(static_cast<int>(std::floor(m.x() / res)), static_cast<int>(std::floor(m.y() / res)),
                             static_cast<int>(std::floor(m.z() / res)));
    };
    const auto centre = [&](const Eigen::Vector3i& v) { return map.anchor() + (v.cast<double>() + Eigen::Vector3d::Constant(0.5)) * res; };
    std::vector<Eigen::Vector3i> crossed;
    const int samples = static_cast<int>((end - o).norm() / 5e-5);
    for (int i = 0; i <= samples; ++i) {
      const Eigen::Vector3i v = voxel(o + (end - o) * (static_cast<double>(i) / samples));
      if (crossed.empty() || crossed.back() != v) crossed.push_back(v);
    }
    const Eigen::Vector3i end_voxel = voxel(end);
    for (const Eigen::Vector3i& v : crossed) {
      EXPECT_EQ(map.fine_state(centre(v)), v == end_voxel ? CellState::kOccupied : CellState::kFree) << v.transpose();
    }
    std::size_t neighbours = 0;
    for (const Eigen::Vector3i& v : crossed)
      for (int dx = -1; dx <= 1; ++dx)
        for (int dy = -1; dy <= 1; ++dy)
          for (int dz = -1; dz <= 1; ++dz) {
            const Eigen::Vector3i n = v + Eigen::Vector3i(dx, dy, dz);
            if (std::find(crossed.begin(), crossed.end(), n) != crossed.end()) continue;
            ++neighbours;
            EXPECT_EQ(map.fine_state(centre(n)), CellState::kUnknown) << n.transpose();
          }
    EXPECT_GT(crossed.size(), 25u);
    EXPECT_GT(neighbours, 100u);
  }
}

TEST(LocalMap, WaterAndNoReturnOnlyClear) {
  LocalMap map(small_config());
  std::vector<MapPoint> pts = {{4.0f, 0.05f, -2.0f, PointKind::kWater}, {0.05f, 6.0f, 0.05f, PointKind::kNoReturn}};
  map.insert_scan({0, 0, 0}, pts);
  EXPECT_NE(map.state({4.0, 0.05, -2.0}), CellState::kOccupied);
  EXPECT_EQ(map.state({2.0, 0.05, -1.0}), CellState::kFree);
  EXPECT_EQ(map.state({0.05, 3.0, 0.05}), CellState::kFree);
  EXPECT_NE(map.state({0.05, 6.0, 0.05}), CellState::kOccupied);
}

TEST(LocalMap, FreeRaysAreTruncated) {
  LocalMapConfig c = small_config();
  c.free_range_m = 3.0;
  LocalMap map(c);
  std::vector<MapPoint> pts = {{10.0f, 0.05f, 0.05f, PointKind::kReturn}};
  map.insert_scan({0, 0, 0}, pts);
  EXPECT_EQ(map.state({2.0, 0.05, 0.05}), CellState::kFree);
  EXPECT_EQ(map.state({6.0, 0.05, 0.05}), CellState::kUnknown);
  EXPECT_EQ(map.state({10.0, 0.05, 0.05}), CellState::kOccupied);
}

TEST(LocalMap, ThinBranchSurvivesBeamsPassingNextToIt) {
  // A 3 cm vertical branch at x = 6.02, y in [0.03, 0.06] inside voxel
  // [6.0, 6.1) x [0.0, 0.1): a few beams hit it, the neighbours pass the same
  // voxel and end on a wall at 12 m, from several scans and origins.
  LocalMapConfig c = small_config();
  c.free_range_m = 20.0;
  LocalMap map(c);
  const Vector3d branch_voxel(6.05, 0.05, 0.05);
  for (int scan = 0; scan < 20; ++scan) {
    const Vector3d o(0.0, -0.3 + 0.03 * scan, 0.05);
    std::vector<MapPoint> pts;
    for (int b = -40; b <= 40; ++b) {
      const double ang = b * 0.25 * M_PI / 180.0;
      const Vector3d d(std::cos(ang), std::sin(ang), 0);
      const double t_branch = (6.02 - o.x()) / d.x();
      const double y_at = o.y() + t_branch * d.y();
      const bool hits = y_at >= 0.03 && y_at <= 0.06;
      const Vector3d p = hits ? Vector3d(o + t_branch * d) : Vector3d(o + (12.0 - o.x()) / d.x() * d);
      pts.push_back({static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z()), PointKind::kReturn});
    }
    map.insert_scan(o, pts);
    if (scan == 0) {
      EXPECT_EQ(map.state(branch_voxel), CellState::kOccupied);
    }
  }
  EXPECT_EQ(map.state(branch_voxel), CellState::kOccupied);
  EXPECT_EQ(map.state({3.0, 0.05, 0.05}), CellState::kFree);
}

TEST(LocalMap, RecentreEvictsOutsideTheWindowWithoutLeaks) {
  LocalMapConfig c = small_config();
  LocalMap map(c);
  test::World world;
  std::vector<MapPoint> scan;
  for (int i = 0; i < 40; ++i) {
    test::make_scan(world, {0, 0, 0}, i * M_PI / 40, scan);
    map.insert_scan({0, 0, 0}, scan);
  }
  const std::size_t before = map.node_count();
  EXPECT_EQ(map.state({0.5, 0.05, 0.05}), CellState::kFree);
  expect_pool_matches_tree(map);
  EXPECT_FALSE(map.recentre({3, 0, 0}));  // within shift_m
  EXPECT_TRUE(map.recentre({40, 0, 0}));
  EXPECT_GT(map.last_evicted_nodes(), 0u);
  EXPECT_LT(map.node_count(), before);
  EXPECT_EQ(map.state({0.5, 0.05, 0.05}), CellState::kUnknown);  // now outside the window
  expect_pool_matches_tree(map);
  map.recentre({200, 0, 0});
  // Nothing is left inside, more than one call's budget is outside: the
  // eviction goes on over the next calls, the tree consistent meanwhile.
  EXPECT_TRUE(map.eviction_pending());
  EXPECT_EQ(map.state({0.5, 0.05, 0.05}), CellState::kUnknown);
  expect_pool_matches_tree(map);
  map.finish_eviction();
  EXPECT_FALSE(map.eviction_pending());
  EXPECT_EQ(map.node_count(), 0u);
  expect_pool_matches_tree(map);
}

// An eviction spread over many scans ends in the map a one-shot eviction
// gives, and meanwhile the occupied distances are never farther.
TEST(LocalMap, EvictionInStepsEndsWhereOneShotEvictionDoes) {
  LocalMapConfig one_shot = small_config();
  one_shot.evict_nodes_per_call = std::size_t{1} << 40;
  LocalMapConfig steps = small_config();
  steps.evict_nodes_per_call = 100;
  LocalMap a(one_shot);
  LocalMap b(steps);
  test::World world;
  std::vector<MapPoint> scan;
  std::size_t pending_scans = 0;
  for (int i = 0; i < 200; ++i) {  // 20 m: four shifts of the window
    const Vector3d o(0.1 * i, 0, 0.05);
    test::make_scan(world, o, i * M_PI / 40, scan);
    for (LocalMap* m : {&a, &b}) {
      m->recentre(o);
      m->insert_scan(o, scan);
    }
    ASSERT_FALSE(a.eviction_pending());
    if (b.eviction_pending()) {
      ++pending_scans;
      expect_pool_matches_tree(b);
    }
    SectorDistances sa;
    SectorDistances sb;
    a.sector_distances(o, 30.0, sa);
    b.sector_distances(o, 30.0, sb);
    for (std::size_t s = 0; s < kSectorCount; ++s) {
      ASSERT_LE(sb.occupied_m[s], sa.occupied_m[s]) << "scan " << i;
      ASSERT_EQ(sb.unknown_m[s], sa.unknown_m[s]) << "scan " << i;  // the window bounds both
    }
  }
  EXPECT_GT(pending_scans, 3u);  // the budget did split evictions
  b.finish_eviction();
  EXPECT_EQ(b.node_count(), a.node_count());
  for (double x = -5; x < 45; x += 0.35)
    for (double y = -16; y < 16; y += 0.45) {
      const Vector3d p(x, y, 0.05);
      ASSERT_EQ(a.state(p), b.state(p)) << x << " " << y;
    }
}

TEST(LocalMap, SteadyStateInsertAndQueriesDoNotTouchTheHeap) {
  LocalMap map(small_config());
  test::World world;
  std::vector<MapPoint> scan;
  scan.reserve(test::kBeams);
  SectorDistances sectors;
  for (int i = 0; i < 80; ++i) {  // warm-up: two sweeps while moving
    const Vector3d o(0.1 * i, 0, 0);
    test::make_scan(world, o, i * M_PI / 40, scan);
    map.recentre(o);
    map.insert_scan(o, scan);
  }
  std::uint64_t heap = 0;
  for (int i = 80; i < 160; ++i) {
    const Vector3d o(0.1 * i, 0, 0);
    test::make_scan(world, o, i * M_PI / 40, scan);
    rivermap::test::AllocationScope count;
    map.recentre(o);
    const InsertStats st = map.insert_scan(o, scan);
    (void)map.state(o);
    map.sector_distances(o, 30.0, sectors);
    heap += count.allocations();
    EXPECT_NE(st.status, InsertStatus::kPoolOverflow);
  }
  EXPECT_EQ(heap, 0u);
  EXPECT_GT(map.pool().in_use(0), 0u);
  EXPECT_EQ(map.pool().overflow_count(), 0u);
}

// Within a scan every distinct cell gets one update and updates of distinct
// leaves commute, so the order of the points cannot change the tree. The
// leaf updates resume each descent from the previous key's path: in scan
// order neighbours share all but the last levels, shuffled they share few,
// so the two orders take every resume depth and must still agree, leaf for
// leaf, node for node, while the window moves and evicts. (Without the ray
// thinning, which reads the points' order as the beams'.)
TEST(LocalMap, PointOrderDoesNotChangeTheTree) {
  LocalMapConfig c = small_config();
  c.thin_free_rays = false;
  LocalMap in_order(c);
  LocalMap shuffled(c);
  test::World world;
  std::vector<MapPoint> scan;
  std::mt19937 rng(7);
  for (int i = 0; i < 120; ++i) {
    const Vector3d o(0.1 * i, 0.02 * i, 0);
    test::make_scan(world, o, i * M_PI / 40, scan);
    in_order.recentre(o);
    shuffled.recentre(o);
    (void)in_order.insert_scan(o, scan);
    std::shuffle(scan.begin(), scan.end(), rng);
    (void)shuffled.insert_scan(o, scan);
  }
  ASSERT_EQ(in_order.node_count(), shuffled.node_count());
  const octomap::OcTree& a = in_order.tree();
  const octomap::OcTree& b = shuffled.tree();
  std::size_t leaves = 0;
  for (auto it = a.begin_leafs(), end = a.end_leafs(); it != end; ++it) {
    const octomap::OcTreeNode* other = b.search(it.getKey(), it.getDepth());
    ASSERT_NE(other, nullptr) << it.getCoordinate();
    EXPECT_FALSE(b.nodeHasChildren(other)) << it.getCoordinate();
    EXPECT_EQ(other->getLogOdds(), it->getLogOdds()) << it.getCoordinate();
    ++leaves;
  }
  EXPECT_GT(leaves, 10000u);
  expect_pool_matches_tree(in_order);
  expect_pool_matches_tree(shuffled);
}

// sector_distances() starts from the last call's nearest leaves. That must
// not change a single distance: two maps built alike, one queried with its
// seeds and one with them forgotten before every query, agree exactly, over
// a flight whose window moves and evicts (seeds whose leaf was evicted,
// merged or split are dropped), and with a jump that leaves most of them
// behind. The seeds must also be used, or the test proves nothing.
TEST(LocalMap, SectorSeedsDoNotChangeTheDistances) {
  LocalMap seeded(small_config());
  LocalMap fresh(small_config());
  test::World world;
  std::vector<MapPoint> scan;
  std::size_t applied = 0, queries = 0;
  SectorDistances a, b;
  for (int i = 0; i < 160; ++i) {
    const Vector3d o = i < 100 ? Vector3d(0.1 * i, 0.02 * i, 0) : Vector3d(15.0 + 0.1 * i, -3.0, 0.5);
    test::make_scan(world, o, i * M_PI / 40, scan);
    for (LocalMap* m : {&seeded, &fresh}) {
      m->recentre(o);
      (void)m->insert_scan(o, scan);
    }
    // Queried from a little ahead, as the limits are between scans.
    const Vector3d q = o + Vector3d(0.05, 0.01, 0.0);
    seeded.sector_distances(q, 30.0, a);
    fresh.forget_sector_seeds();
    fresh.sector_distances(q, 30.0, b);
    EXPECT_EQ(fresh.last_sector_seeds_applied(), 0u);
    applied += seeded.last_sector_seeds_applied();
    ++queries;
    for (std::size_t s = 0; s < kSectorCount; ++s) {
      ASSERT_EQ(a.occupied_m[s], b.occupied_m[s]) << "scan " << i << " sector " << s;
      ASSERT_EQ(a.unknown_m[s], b.unknown_m[s]) << "scan " << i << " sector " << s;
    }
  }
  EXPECT_GT(applied, 10 * queries) << "seeds per query: " << static_cast<double>(applied) / static_cast<double>(queries);
}

// The ray thinning casts only parts of rays a full insert casts, and every
// hit is the same, so a cell it leaves free or occupied is free or occupied
// without it (leaf for leaf: the thinned map is a subset, occupied cells
// identical). It must keep nearly all of the free space of the unthinned map
// of the same flight, and save work.
TEST(LocalMap, ThinnedRaysKeepASubsetOfTheFreeSpace) {
  LocalMapConfig full_c = small_config();
  full_c.thin_free_rays = false;
  LocalMap thin(small_config());
  LocalMap full(full_c);
  test::World world;
  std::vector<MapPoint> scan;
  std::size_t thin_coarse = 0, full_coarse = 0;
  for (int i = 0; i < 80; ++i) {
    const Vector3d o(0.075 * i, 0.0, 0.0);
    test::make_scan(world, o, i * M_PI / 40, scan);
    for (LocalMap* m : {&thin, &full}) m->recentre(o);
    thin_coarse += thin.insert_scan(o, scan).coarse_cells;
    full_coarse += full.insert_scan(o, scan).coarse_cells;
  }
  std::size_t thin_free = 0, full_free = 0, occupied = 0;
  const octomap::OcTree& t = thin.tree();
  const octomap::OcTree& f = full.tree();
  for (auto it = f.begin_leafs(), end = f.end_leafs(); it != end; ++it) {
    const bool occ = f.isNodeOccupied(*it);
    const auto cells = std::size_t{1} << (3 * (16 - it.getDepth()));
    (occ ? occupied : full_free) += occ ? 1 : cells;
    const octomap::OcTreeNode* n = t.search(it.getKey(), it.getDepth());
    if (occ) {
      ASSERT_NE(n, nullptr) << it.getCoordinate();
      EXPECT_TRUE(t.isNodeOccupied(n)) << it.getCoordinate();
    }
  }
  for (auto it = t.begin_leafs(), end = t.end_leafs(); it != end; ++it) {
    const octomap::OcTreeNode* n = f.search(it.getKey(), it.getDepth());
    ASSERT_NE(n, nullptr) << "known only with thinning: " << it.getCoordinate();
    EXPECT_EQ(t.isNodeOccupied(*it), f.isNodeOccupied(n)) << it.getCoordinate();
    if (!t.isNodeOccupied(*it)) thin_free += std::size_t{1} << (3 * (16 - it.getDepth()));
  }
  // Every coarse cell free with thinning is free without it.
  const Vector3d lo = full.window_min(), hi = full.window_max();
  std::size_t thin_cf = 0, full_cf = 0;
  for (double x = lo.x() + 0.2; x < hi.x(); x += 0.4)
    for (double y = lo.y() + 0.2; y < hi.y(); y += 0.4)
      for (double z = lo.z() + 0.2; z < hi.z(); z += 0.4) {
        const bool a = thin.coarse_free({x, y, z}), b = full.coarse_free({x, y, z});
        ASSERT_TRUE(!a || b) << x << " " << y << " " << z;
        thin_cf += a ? 1 : 0;
        full_cf += b ? 1 : 0;
      }
  EXPECT_GT(occupied, 1000u);
  std::printf("fine free voxels %zu of %zu (%.4f); coarse free cells %zu of %zu (%.4f); coarse cells marked %zu of %zu\n",
              thin_free, full_free, static_cast<double>(thin_free) / static_cast<double>(full_free), thin_cf, full_cf,
              static_cast<double>(thin_cf) / static_cast<double>(full_cf), thin_coarse, full_coarse);
  EXPECT_GT(static_cast<double>(thin_free), 0.99 * static_cast<double>(full_free));  // 0.9967 measured
  EXPECT_GT(static_cast<double>(thin_cf), 0.99 * static_cast<double>(full_cf));  // 0.9982 measured
  EXPECT_LT(static_cast<double>(thin_coarse), 0.6 * static_cast<double>(full_coarse));  // it saves work: 0.5128 measured
}

TEST(LocalMap, BudgetShrinksTheWindowBeforeThePoolRunsOut) {
  LocalMapConfig c = small_config();
  c.budget_bytes = 1u << 20;  // ~24 k nodes
  c.free_range_m = 30.0;
  LocalMap map(c);
  test::World world;
  std::vector<MapPoint> scan;
  bool shrunk = false;
  for (int i = 0; i < 80; ++i) {
    test::make_scan(world, {0, 0, 0}, i * M_PI / 40, scan);
    const InsertStats st = map.insert_scan({0, 0, 0}, scan);
    shrunk = shrunk || st.status == InsertStatus::kWindowShrunk;
  }
  EXPECT_TRUE(shrunk);
  EXPECT_LT(map.half_extent_m(), c.half_extent_m);
  expect_pool_matches_tree(map);
}

TEST(LocalMap, SectorDistancesSeeTheWallAndTheUnknown) {
  LocalMapConfig c = small_config();
  c.free_range_m = 30.0;
  LocalMap map(c);
  // A wall at x = 8 m seen by a dense fan around +x; everything else unobserved.
  std::vector<MapPoint> pts;
  for (int b = -200; b <= 200; ++b)
    for (int e = -20; e <= 20; ++e) {
      const double az = b * 0.001;
      const double el = e * 0.01;
      pts.push_back({8.0f, static_cast<float>(8.0 * std::tan(az)), static_cast<float>(8.0 * std::tan(el) + 0.05), PointKind::kReturn});
    }
  map.insert_scan({0, 0, 0.05}, pts);
  SectorDistances s;
  map.sector_distances({0, 0, 0.05}, 30.0, s);
  EXPECT_NEAR(s.occupied_m[0], 8.0, 0.2);  // sector 0 = [0, 5) deg
  EXPECT_NEAR(s.occupied_m[kSectorCount - 1], 8.0, 0.2);
  EXPECT_FLOAT_EQ(s.occupied_m[36], 30.0f);  // behind: nothing seen
  EXPECT_LT(s.unknown_m[36], 0.2f);
}

// The limits go out before the scan is inserted (VelocityLimitsModule::
// on_cloud): the map so far plus the scan's returns must give the occupied
// distances of the map after the insert, and unknown distances no farther.
TEST(LocalMap, PendingReturnsGiveTheOccupiedDistancesOfTheInsertedScan) {
  LocalMap map(small_config());
  test::World world;
  std::vector<MapPoint> scan;
  const double cone_rad = 0.3;
  const double floor_z = world.water_z;
  std::size_t checked = 0;
  std::size_t nearer_unknown = 0;
  for (int i = 0; i < 120; ++i) {  // 3 sweeps while moving 12 m (the window moves twice)
    const Vector3d o(0.1 * i, 0.02 * i, 0.05);
    test::make_scan(world, o, i * M_PI / 40, scan);
    if (i > 0) {
      SectorDistances before;
      VerticalDistances vbefore;
      map.sector_distances(o, 30.0, before);
      map.vertical_distances(o, 30.0, cone_rad, floor_z, vbefore);
      map.add_pending_returns(o, scan, o, 30.0, cone_rad, before, vbefore);
      map.recentre(o);
      map.insert_scan(o, scan);
      SectorDistances after;
      VerticalDistances vafter;
      map.sector_distances(o, 30.0, after);
      map.vertical_distances(o, 30.0, cone_rad, floor_z, vafter);
      for (std::size_t s = 0; s < kSectorCount; ++s) {
        ASSERT_EQ(before.occupied_m[s], after.occupied_m[s]) << "scan " << i << " sector " << s;
        ASSERT_LE(before.unknown_m[s], after.unknown_m[s]) << "scan " << i << " sector " << s;
        nearer_unknown += before.unknown_m[s] < after.unknown_m[s] ? 1 : 0;
        ++checked;
      }
      ASSERT_EQ(vbefore.up_occupied_m, vafter.up_occupied_m);
      ASSERT_EQ(vbefore.down_occupied_m, vafter.down_occupied_m);
    } else {
      map.recentre(o);
      map.insert_scan(o, scan);
    }
  }
  EXPECT_EQ(checked, 119u * kSectorCount);
  // Not vacuous: the scan's free rays do reach the unknown distances later.
  EXPECT_GT(nearer_unknown, 0u);
  // And the occupied distances do come from the pending returns: without
  // them the first scan's trunks would be missing.
  LocalMap fresh(small_config());
  test::make_scan(world, {0, 0, 0.05}, 0.0, scan);
  fresh.recentre({0, 0, 0.05});
  SectorDistances none;
  VerticalDistances vnone;
  fresh.sector_distances({0, 0, 0.05}, 30.0, none);
  fresh.vertical_distances({0, 0, 0.05}, 30.0, cone_rad, floor_z, vnone);
  const SectorDistances empty = none;
  fresh.add_pending_returns({0, 0, 0.05}, scan, {0, 0, 0.05}, 30.0, cone_rad, none, vnone);
  std::size_t folded = 0;
  for (std::size_t s = 0; s < kSectorCount; ++s) folded += none.occupied_m[s] < empty.occupied_m[s] ? 1 : 0;
  EXPECT_GT(folded, 10u);
}

TEST(LocalMap, CoarseFreeSpaceReachesTheFreeRangeFineOnlyNearby) {
  LocalMap map(small_config());  // free_range_m 30, fine_free_range_m 3
  std::vector<MapPoint> pts = {{29.0f, 0.05f, 0.05f, PointKind::kNoReturn}, {0.05f, 20.0f, 0.05f, PointKind::kReturn}};
  map.insert_scan({0, 0, 0.05}, pts);
  EXPECT_EQ(map.state({1.0, 0.05, 0.05}), CellState::kFree);
  EXPECT_EQ(map.fine_state({1.0, 0.05, 0.05}), CellState::kFree);
  EXPECT_EQ(map.state({20.0, 0.05, 0.05}), CellState::kFree);  // coarse
  EXPECT_EQ(map.fine_state({20.0, 0.05, 0.05}), CellState::kUnknown);
  EXPECT_EQ(map.state({0.05, 15.0, 0.05}), CellState::kFree);
  EXPECT_EQ(map.state({0.05, 19.5, 0.05}), CellState::kFree);  // fine tail before the return
  EXPECT_EQ(map.state({0.05, 20.05, 0.05}), CellState::kOccupied);
  EXPECT_EQ(map.state({0.05, 20.5, 0.05}), CellState::kUnknown);
  EXPECT_FALSE(map.coarse_free({0.05, 20.05, 0.05}));  // the return's coarse cell is not claimed free
}

TEST(LocalMap, SectorDistancesSeeThinObstaclesBetweenRays) {
  LocalMap map(small_config());
  map.recentre({0, 0, 0}, true);
  // One 0.1 m voxel per sector at 10 m, at the sector's centre and near an edge.
  constexpr double kSector = 2 * M_PI / kSectorCount;
  for (const auto& [s, frac] : {std::pair{10, 0.5}, std::pair{20, 0.1}, std::pair{40, 0.9}}) {
    const double az = (s + frac) * kSector;
    map.set_cell({10.0 * std::cos(az), 10.0 * std::sin(az), 0.05}, true);
  }
  map.commit();
  SectorDistances d;
  map.sector_distances({0, 0, 0.05}, 30.0, d);
  EXPECT_NEAR(d.occupied_m[10], 10.0, 0.15);
  EXPECT_NEAR(d.occupied_m[20], 10.0, 0.15);
  EXPECT_NEAR(d.occupied_m[40], 10.0, 0.15);
  EXPECT_FLOAT_EQ(d.occupied_m[30], 30.0f);
  for (std::size_t s = 0; s < kSectorCount; ++s) EXPECT_LT(d.unknown_m[s], 0.2f) << s;  // nothing observed free
}

TEST(LocalMap, TinyBudgetNeverOverflowsThePool) {
  LocalMapConfig c = small_config();
  c.budget_bytes = 1u << 20;
  LocalMap map(c);
  test::World world;
  std::vector<MapPoint> scan;
  for (int i = 0; i < 40; ++i) {
    test::make_scan(world, {0.5 * i, 0, 0}, i * M_PI / 40, scan);
    map.recentre({0.5 * i, 0, 0});
    EXPECT_NE(map.insert_scan({0.5 * i, 0, 0}, scan).status, InsertStatus::kPoolOverflow);
  }
  EXPECT_EQ(map.pool().overflow_count(), 0u);
  expect_pool_matches_tree(map);
}

// Every occupied voxel limits the directions it lies in (velocity_limits.idl):
// one whose point is above the sector elevation is within the up cone's
// distance, below it the down cone's, else its azimuth's sector's. One return
// per map, at random directions and ranges (elevations up to 80 deg, within
// the window's height).
TEST(LocalMap, EveryOccupiedVoxelIsInItsSectorOrCone) {
  std::mt19937 rng(20261225);
  std::uniform_real_distribution<double> az(-M_PI, M_PI), el(-80.0 * M_PI / 180, 80.0 * M_PI / 180), range(1.0, 25.0);
  LocalMapConfig c = small_config();
  c.budget_bytes = 8u << 20;
  const Vector3d o(0, 0, 0.05);
  constexpr double kFloorZ = -100.0;  // no water within the range
  std::size_t up = 0, down = 0, level = 0;
  for (int trial = 0; trial < 150; ++trial) {
    const double a = az(rng), e = el(rng);
    double r = range(rng);
    while (std::abs(r * std::sin(e)) > c.z_above_m - 0.5) r = range(rng);  // inside the window's +-8 m
    const Vector3d p = o + r * Vector3d(std::cos(e) * std::cos(a), std::cos(e) * std::sin(a), std::sin(e));
    LocalMap map(c);
    map.recentre(Vector3d::Zero());  // voxel faces on multiples of the resolution
    const std::vector<MapPoint> pts{{static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z()), PointKind::kReturn}};
    map.insert_scan(o, pts);
    SectorDistances s;
    VerticalDistances v;
    map.sector_distances(o, 30.0, s);
    map.vertical_distances(o, 30.0, kVerticalConeHalfAngleRad, kFloorZ, v);
    const double d = (p - o).norm();  // the voxel's nearest point is no farther
    double got = 0;
    if (e > kSectorElevationRad) {
      got = v.up_occupied_m, ++up;
    } else if (e < -kSectorElevationRad) {
      got = v.down_occupied_m, ++down;
    } else {
      const int sector = static_cast<int>(std::floor((a < 0 ? a + 2 * M_PI : a) / (2 * M_PI / kSectorCount)));
      got = s.occupied_m[static_cast<std::size_t>(sector) % kSectorCount], ++level;
    }
    ASSERT_LE(got, d + 1e-4) << "trial " << trial << " az " << a << " el " << e << " r " << r;
    ASSERT_GE(got, d - std::sqrt(3.0) * c.resolution_m - 1e-4) << "trial " << trial;
  }
  // Each rule was exercised.
  EXPECT_GT(up, 20u);
  EXPECT_GT(down, 20u);
  EXPECT_GT(level, 5u);
}

// The case the wide cones are for: a branch 1 m up and 2 m ahead (26.6 deg)
// is above every sector's band (0.5 + 2 x tan(0.15) = 0.80 m at 2 m); the up
// cone holds it. A 45 deg cone, as before, held it neither.
TEST(LocalMap, ABranchOneMetreUpTwoAheadLimitsTheUpCone) {
  LocalMap map(small_config());
  const Vector3d o(0, 0, 0.05);
  map.recentre(Vector3d::Zero());  // voxel faces on multiples of the resolution
  const std::vector<MapPoint> pts{{2.05f, 0.05f, 1.05f, PointKind::kReturn}};  // the voxel [2, 2.1] x [0, 0.1] x [1, 1.1]
  map.insert_scan(o, pts);
  SectorDistances s;
  VerticalDistances v, v45;
  map.sector_distances(o, 30.0, s);
  map.vertical_distances(o, 30.0, kVerticalConeHalfAngleRad, -100.0, v);
  map.vertical_distances(o, 30.0, M_PI / 4, -100.0, v45);
  const double nearest = std::hypot(2.0, 1.0 - 0.05);  // to the voxel's corner (2, 0, 1)
  EXPECT_NEAR(v.up_occupied_m, nearest, 1e-5);
  EXPECT_FLOAT_EQ(v45.up_occupied_m, 30.0f);
  for (std::size_t k = 0; k < kSectorCount; ++k) EXPECT_FLOAT_EQ(s.occupied_m[k], 30.0f) << k;
}

}  // namespace
}  // namespace rivermap::velocity_limits
