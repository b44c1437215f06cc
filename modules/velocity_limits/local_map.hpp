// The rolling local occupancy map the velocity limits and the collision check
// read: an OctoMap (0.1 m leaves) over a window of +-half_extent_m around the
// vehicle horizontally and [z_below_m, z_above_m] around it vertically.
//
// Inputs   registered laser points in the world frame (ENU, m) with the laser
//          origin, one scan (1081 points) or more per insert_scan(); each point
//          has a kind: a solid return is occupied at the point and free along
//          the ray; water and no-return points only clear space along the ray.
// Window   recentre(position) moves the window when the vehicle is more than
//          shift_m from its centre (snapped to the coarse grid) and evicts
//          every node outside it, evict_nodes_per_call nodes per call: the
//          rest goes in the next insert_scan() calls (a 5 m shift takes a few
//          scans). Outside the window everything is unknown: state() and
//          the collision check clip to it, the unknown rays end at it, and
//          insert_scan() writes nothing there. Occupied nodes not yet evicted
//          may still count in sector_distances() within its range: cautious.
// Unknown  no node at a key = never observed. Queries report it as unknown;
//          the collision check treats it as occupied.
// Free     two resolutions. The fine tree gets the first fine_free_range_m of
//          every free ray and the last fine_tail_m before each return or water
//          point. A coarse free map (coarse_resolution_m cells, one bit each,
//          no pool nodes) gets every free ray up to free_range_m, stopped
//          kCoarseMarginM (> one coarse cell diagonal) short of the return, so
//          that the coarse cell holding a surface is never marked by its own
//          ray. A point is known-free if the fine tree says free, or the fine
//          tree has no node there and the coarse cell is free (state()). The
//          collision check uses the fine tree only (fine_state()); the coarse
//          map serves the unknown-space distances (sector_distances()). A
//          coarse cell crossed by one ray counts as free as a whole: the
//          coarse answer is optimistic by up to one coarse cell.
// Memory   every OctoMap node comes from a runtime::FixedPool sliced from
//          budget_bytes (the module's memory budget for the map):
//            an OcTreeNode is 16 B (children pointer + float log-odds), one
//            16-B pool block; an inner node also owns a children array of
//            8 pointers = 64 B, one 64-B block. With a fraction a of arrays
//            per node the cost is 16 + 64 a bytes per node. a is ~0.3 for
//            ray-carved maps (measured in bench_local_map: an inner node has
//            ~3 children), so the pool gets kArrayBlocksPerNode = 0.4 arrays
//            per node: 16 + 64 * 0.4 = 41.6 B per node, i.e.
//            max_nodes = 0.95 * budget_bytes / 41.6 (5 % go to scratch blocks
//            for the FCL query). 64 MiB -> ~1.53 M nodes (~1.2 M leaves, i.e.
//            12 000 m^2 of 0.1 m surface or an unpruned free volume of 1200 m^3).
//          Before the pool runs out (either class above kHighWaterFraction
//          after a scan) the window shrinks by shift_m and the farthest nodes
//          are evicted (InsertStatus::kWindowShrunk). Within a scan, updates
//          stop when a class has less than one worst-case update left
//          (kTreeDepth nodes and arrays): the rest is skipped (kBudgetFull),
//          so the pool does not overflow whatever one scan would create. The
//          coarse free map is taken from the budget first (1 bit per coarse
//          cell of the window: ~120 KB for +-30 m x 16 m at 0.4 m), with the
//          NearCube (1 bit per voxel within fine_free_range_m: 30 KB). The
//          window grows back once usage is below kLowWaterFraction. All of
//          this runs allocation-free after construction (the PoolScope is
//          taken inside each call).
// Cost     insert_scan: see bench_local_map (docs: ms per 1081-point scan).
//          An update that cannot change its leaf (clamped already, or an
//          occupied leaf under a free ray) is skipped with its branch: ~60 %
//          of a scan's free cells on the smoke mission (2181 of 5430 change;
//          counted once in a scratch build, 2026-12-24). The leaf lookups and
//          updates resume from the previous key's path (keys come ray by ray);
//          with that and the branch-free walk axis, the deterministic replay
//          of the smoke mission with graph [sensor_watchdog,
//          laser_registration, velocity_limits] took 0.9147 of the CPU time
//          before them (farm-bench, 4 pairs, min 0.8696, max 0.9693; outputs
//          bit-identical). The ray thinning (thin_free_rays, 2026-12-25)
//          halves the coarse cells marked and keeps 99.67 % of the fine and
//          99.82 % of the coarse free space (test ThinnedRaysKeepASubsetOf-
//          TheFreeSpace); recentre + insert_scan on the smoke replay, mean
//          CPU per scan, two runs: 2.876 / 2.469 ms thinned against 3.742 /
//          3.265 ms not; BM_InsertScan/30/1 1.61-1.79 ms against 2.46-2.91.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <vector>

#include "platform/runtime/alloc_hook.hpp"

#include <octomap/OcTree.h>  // a SYSTEM include (CMakeLists.txt): its headers warn

namespace rivermap::velocity_limits {

// Mirrors msg::PointKind (idl/msg/point_cloud.idl).
enum class PointKind : std::uint8_t { kReturn = 0, kWater = 1, kNoReturn = 2 };
enum class CellState : std::uint8_t { kUnknown, kFree, kOccupied };

struct MapPoint {
  float x_m = 0;  // world ENU
  float y_m = 0;
  float z_m = 0;
  PointKind kind = PointKind::kReturn;
};

struct LocalMapConfig {
  double resolution_m = 0.1;
  double half_extent_m = 30.0;      // horizontal window half width (the laser's range)
  double min_half_extent_m = 10.0;  // the window never shrinks below this
  double z_below_m = 8.0;           // window below the vehicle
  double z_above_m = 8.0;           // and above it
  double shift_m = 5.0;             // recentre once the vehicle is this far from the centre
  // Nodes an eviction deletes per call (recentre, then each insert_scan until
  // it is done): a 5 m shift evicts ~10^5 nodes, 20-50 ms in one go.
  std::size_t evict_nodes_per_call = 8192;
  double max_range_m = 30.0;        // returns beyond this are free rays only
  // Free space is kept at two resolutions (see "Free space" above):
  double free_range_m = 30.0;       // free rays (coarse map) are truncated at this length
  double fine_free_range_m = 3.0;   // the fine tree gets the first metres of every free ray
  double fine_tail_m = 0.8;         // and the last metres before each return / water point
  double coarse_resolution_m = 0.4; // coarse free map cell (4 fine voxels; must be res * 2^k)
  int free_ray_stride = 1;          // cast the free ray of every n-th point only
  // Every second ray's free part is cast only beyond where its two
  // neighbours' stop, when both are within thin_max_angle_rad of it: at the
  // laser's 0.25 deg step they pass within 0.25 deg x 30 m = 0.13 m of it,
  // under half a coarse cell and, within fine_free_range_m, under 0.02 m.
  // The cells only it would have marked (a corner its neighbours miss) stay
  // unknown: cautious. Its tail (fine_tail_m before a surface) is cast whole.
  // The points must come in beam order, as registration emits them.
  bool thin_free_rays = true;
  double thin_max_angle_rad = 0.3 * M_PI / 180.0;  // the UTM-30LX's step, 0.25 deg, and some deskew
  std::size_t max_points_per_insert = 43240;      // one sweep
  std::size_t max_free_voxels_per_insert = 65536;  // dedup'd free cells per insert
  std::size_t budget_bytes = 64u << 20;
  double prob_hit = 0.7;
  double prob_miss = 0.4;
  // clamp_min == prob_miss: one miss saturates a fine free cell, so a fully
  // observed block of 8 prunes at once (a hit still makes it occupied at
  // once: -0.41 + 0.85 > 0; occupied cells are never lowered, keep_occupied).
  double clamp_min = 0.4;
  double clamp_max = 0.97;
  // Free rays never lower a cell that is occupied: thin branches seen by a
  // few beams survive beams from later scans grazing their voxel. (Within a
  // scan, cells that are endpoints are never cleared regardless.)
  bool keep_occupied = true;
};

enum class InsertStatus : std::uint8_t {
  kOk,
  kWindowShrunk,    // the node budget forced a smaller window (health: warning)
  kPoolOverflow,    // nodes spilled to the heap (health: error)
  kFreeSetFull,     // more free cells than max_free_voxels_per_insert: some skipped
  kBudgetFull,      // the pool reached its reserve mid-scan: the rest of the updates were skipped
};

struct InsertStats {
  std::size_t endpoints = 0;    // distinct occupied cells updated
  std::size_t free_cells = 0;   // distinct free cells updated
  std::size_t free_rays = 0;
  std::size_t coarse_cells = 0;     // coarse free-map cells marked (with repeats)
  std::size_t skipped_updates = 0;  // fine updates dropped at the pool reserve (kBudgetFull)
  InsertStatus status = InsertStatus::kOk;
};

// Per-sector distances around the vehicle (72 sectors of 5 deg, sector i
// centred at azimuth (i + 0.5) * 5 deg from +x, counter-clockwise).
// The sector volume: azimuth within the sector, within max_range, and
// vertically |dz| <= kSectorHalfHeightM + horizontal distance * tan(kSectorElevationRad).
// kSectorElevationRad is velocity_limits.idl's VELOCITY_LIMITS_SECTOR_ELEVATION_RAD
// (velocity_limits_test checks that they agree).
inline constexpr std::size_t kSectorCount = 72;
inline constexpr double kSectorHalfHeightM = 0.5;
inline constexpr double kSectorElevationRad = 0.15;
// The up / down cones reach down (up) to the sectors' elevation, so that every
// point is in a sector volume or a cone: one with dz > kSectorHalfHeightM + h
// tan(kSectorElevationRad) is above that elevation. (With a 45 deg cone a
// branch 1 m up and 2 m ahead was in neither.)
inline constexpr double kVerticalConeHalfAngleRad = M_PI / 2 - kSectorElevationRad;
struct SectorDistances {
  // Nearest occupied voxel overlapping the sector volume (distance from the
  // origin to the voxel's nearest point); max_range if none. Guaranteed: no
  // occupied fine voxel overlapping the volume is nearer (no gaps between rays).
  std::array<float, kSectorCount> occupied_m{};
  // Nearest unknown point (neither fine-known nor coarse-free, or outside the
  // window) on the sector's two edge rays and centre ray, each at elevations
  // {-kSectorElevationRad, 0, +kSectorElevationRad}, up to the first occupied
  // voxel; max_range if none. Sampled, not guaranteed between the rays.
  std::array<float, kSectorCount> unknown_m{};
};

// Nearest occupied / unknown straight above and below the vehicle, within a
// cone of half angle cone_half_angle_rad about the world vertical (for the
// up and down velocity limits). Occupied: guaranteed like the sectors (every
// occupied voxel overlapping the cone counts; a voxel counts when its highest
// (lowest) corner is above (below) the cone surface at its nearest horizontal
// distance: conservative). Unknown: sampled on the axis and on kConeRings
// rings of 8 rays at 1/kConeRings .. 1 of the cone angle, up to the first
// occupied voxel; for the down
// cone a ray ends, not unknown, at floor_z_m (the water plane: below it is
// river, never an obstacle). max_range if none.
struct VerticalDistances {
  float up_occupied_m = 0;
  float up_unknown_m = 0;
  float down_occupied_m = 0;
  float down_unknown_m = 0;
};

// A leaf of the tree (its first key and its side in keys, a power of two;
// span 0: none): the nearest occupied one a sector had in the last query.
struct SectorSeed {
  std::array<unsigned, 3> k0{};
  unsigned span = 0;
};

namespace detail {
class MapTree;
// Open-addressing set of packed octree keys, cleared in O(1) by a generation stamp.
class KeySet {
 public:
  explicit KeySet(std::size_t max_size);
  void clear();
  // false if already present or full (full() then true).
  bool insert(std::uint64_t key);
  bool full() const { return full_; }

 private:
  static constexpr int kGenShift = 48;
  // The hash of the key's 4x4x4-voxel block picks a run of 64 slots (8 cache
  // lines) and the voxel's place in the block its slot there, so that the
  // consecutive voxels of a ray mostly share cache lines (a hash of the whole
  // key sent each voxel to its own line of the 2 MiB table: 4.2x the D1
  // misses in BM_InsertScan).
  std::size_t slot_of(std::uint64_t key) const {
    constexpr std::uint64_t kInBlock = 0x0003'0003'0003ull;  // the 2 low bits of each 16-bit axis
    const std::uint64_t block = key & ~kInBlock;
    const std::uint64_t in_block = (key & 0x3u) | ((key >> 14) & 0xCu) | ((key >> 28) & 0x30u);
    return static_cast<std::size_t>((((block * 0x9E3779B97F4A7C15ull) >> 20) << 6) | in_block) & mask_;
  }
  std::vector<std::uint64_t> slots_;
  std::size_t mask_ = 0;
  std::size_t size_ = 0;
  std::size_t max_size_ = 0;
  std::uint64_t gen_ = 0;
  bool full_ = false;
};

// One bit per fine voxel of the cube of +-half_keys voxels around the scan
// origin's voxel: the dedup set for the cells near the origin, where every
// ray of a scan passes (the first fine_free_range_m of all 1081 rays fall in
// a few thousand voxels). Cheaper than hashing them; cleared per scan.
class NearCube {
 public:
  explicit NearCube(int half_keys) : half_(half_keys), side_(2 * half_keys) {
    const auto n = static_cast<std::size_t>(side_) * static_cast<std::size_t>(side_) * static_cast<std::size_t>(side_);
    bits_.assign(n / 64 + 1, 0);
  }
  void reset(const octomap::OcTreeKey& centre) {
    std::fill(bits_.begin(), bits_.end(), 0);
    for (int a = 0; a < 3; ++a) lo_[a] = static_cast<int>(centre[a]) - half_;
  }
  // Bit of key, or -1 outside the cube.
  int bit_of(const octomap::OcTreeKey& k) const {
    const int x = static_cast<int>(k[0]) - lo_[0];
    const int y = static_cast<int>(k[1]) - lo_[1];
    const int z = static_cast<int>(k[2]) - lo_[2];
    if (static_cast<unsigned>(x) >= static_cast<unsigned>(side_) || static_cast<unsigned>(y) >= static_cast<unsigned>(side_) ||
        static_cast<unsigned>(z) >= static_cast<unsigned>(side_))
      return -1;
    return (z * side_ + y) * side_ + x;
  }
  // Sets the bit; returns whether it was set before.
  bool test_and_set(int bit) {
    std::uint64_t& w = bits_[static_cast<std::size_t>(bit) >> 6];
    const std::uint64_t m = std::uint64_t{1} << (bit & 63);
    const bool was = (w & m) != 0;
    w |= m;
    return was;
  }
  std::size_t bytes() const { return bits_.size() * sizeof(std::uint64_t); }

 private:
  int half_;
  int side_;
  std::array<int, 3> lo_{};
  std::vector<std::uint64_t> bits_;
};

// The axis of a voxel walk's next step: the smallest t_max, the lower axis on
// a tie. Written as selects rather than branches, because along a ray the
// next axis is hard to predict.
inline int next_axis(const std::array<double, 3>& t_max) {
  const int a01 = t_max[1] < t_max[0] ? 1 : 0;
  return t_max[2] < t_max[a01] ? 2 : a01;
}

// The coarse free map: one bit per coarse cell (set = observed free) over the
// window's coarse-cell box, addressed as a ring buffer so that moving the
// window only clears the cells that leave it. Cell index c = floor(map / cres).
class CoarseFreeGrid {
 public:
  CoarseFreeGrid(double cell_m, const Eigen::Vector3d& max_extent_m);
  double cell_m() const { return cell_; }
  // Sets the box of cells kept ([lo, hi) per axis); clears the cells leaving it.
  void set_box(const Eigen::Vector3i& lo, const Eigen::Vector3i& hi);
  void clear();
  bool in_box(const Eigen::Vector3i& c) const { return (c.array() >= lo_.array()).all() && (c.array() < hi_.array()).all(); }
  bool free(const Eigen::Vector3i& c) const {
    if (!in_box(c)) return false;
    const std::size_t i = index(c);
    return (bits_[i >> 6] >> (i & 63)) & 1u;
  }
  Eigen::Vector3i cell_of(const Eigen::Vector3d& map_m) const {
    return {static_cast<int>(std::floor(map_m.x() / cell_)), static_cast<int>(std::floor(map_m.y() / cell_)),
            static_cast<int>(std::floor(map_m.z() / cell_))};
  }
  // Marks every cell the segment a -> b (map frame) crosses; returns cells marked.
  std::size_t mark_segment(const Eigen::Vector3d& a, const Eigen::Vector3d& b);

  // Amanatides-Woo traversal of the cells along a + t d (a in cell units,
  // the cell boundaries at t = (boundary - a) * t_scale / d per axis, so t is
  // in the caller's unit), the ring index stepped with the cell instead of
  // recomputed (three divisions' worth per cell otherwise: the walks run
  // ~50k cells per scan). A component with |d| <= min_component is parallel.
  // Started inside the box, the walk leaves it for good (a box is convex)
  // and reads not-free from then on; started outside, it looks every cell up.
  class Walk {
   public:
    Walk(const CoarseFreeGrid& grid, const Eigen::Vector3d& a, const Eigen::Vector3d& d, double t_scale,
         double min_component);
    // The walk started inside the box and has not left it.
    bool in_box() const { return inside_; }
    // Whether the current cell was seen free.
    bool free() const;
    // t at which the walk leaves the current cell.
    double t_exit() const { return t_max_[ax_]; }
    // Steps into the next cell; false if that cell is outside the box.
    bool advance();
    const std::array<int, 3>& cell() const { return c_; }
    std::size_t index() const { return static_cast<std::size_t>(idx_); }

   private:
    const CoarseFreeGrid& grid_;
    std::array<int, 3> c_{};
    std::array<int, 3> step_{};
    std::array<double, 3> t_max_{};
    std::array<double, 3> t_delta_{};
    std::array<int, 3> m_{};               // ring coordinates of c_
    std::array<std::ptrdiff_t, 3> stride_{};
    std::ptrdiff_t idx_ = 0;
    int ax_ = 0;                           // the axis of the next step
    bool tracked_ = false;                 // started inside: idx_ is stepped
    bool inside_ = false;
  };
  std::size_t bytes() const { return bits_.size() * sizeof(std::uint64_t); }

 private:
  // Ring index of a cell inside the box: (c - lo) + (lo mod n), one wrap at most.
  std::size_t index(const Eigen::Vector3i& c) const {
    std::size_t i = 0;
    for (int a = 2; a >= 0; --a) {
      int m = c(a) - lo_(a) + lo_mod_(a);
      if (m >= n_(a)) m -= n_(a);
      i = i * static_cast<std::size_t>(n_(a)) + static_cast<std::size_t>(m);
    }
    return i;
  }
  void clear_cell(const Eigen::Vector3i& c) {
    const std::size_t i = index(c);
    bits_[i >> 6] &= ~(std::uint64_t{1} << (i & 63));
  }
  double cell_;
  Eigen::Vector3i n_;
  Eigen::Vector3i lo_ = Eigen::Vector3i::Zero();
  Eigen::Vector3i hi_ = Eigen::Vector3i::Zero();
  Eigen::Vector3i lo_mod_ = Eigen::Vector3i::Zero();  // lo_ mod n_, in [0, n_)
  std::vector<std::uint64_t> bits_;
};
}  // namespace detail

class LocalMap {
 public:
  static constexpr std::size_t kNodeBytes = 16;          // sizeof(octomap::OcTreeNode)
  static constexpr std::size_t kChildrenArrayBytes = 64;  // 8 pointers
  static constexpr double kArrayBlocksPerNode = 0.4;
  static constexpr double kScratchFraction = 0.05;
  static constexpr double kHighWaterFraction = 0.9;
  static constexpr double kLowWaterFraction = 0.5;
  static constexpr double bytes_per_node() { return kNodeBytes + kChildrenArrayBytes * kArrayBlocksPerNode; }
  static std::size_t max_nodes(std::size_t budget_bytes) {
    return static_cast<std::size_t>((1.0 - kScratchFraction) * static_cast<double>(budget_bytes) / bytes_per_node());
  }

  explicit LocalMap(const LocalMapConfig& config);
  ~LocalMap();
  LocalMap(const LocalMap&) = delete;
  LocalMap& operator=(const LocalMap&) = delete;

  // Moves the window when the vehicle is > shift_m from its centre (or
  // always if force) and evicts what falls outside. Returns true if it moved.
  bool recentre(const Eigen::Vector3d& position_m, bool force = false);
  InsertStats insert_scan(const Eigen::Vector3d& origin_m, std::span<const MapPoint> points);

  // Sets one cell (clamped occupied or free), for tests and tools; commit()
  // then fixes the inner nodes. Not for the flight path.
  void set_cell(const Eigen::Vector3d& point_m, bool occupied);
  void commit();

  CellState state(const Eigen::Vector3d& point_m) const;
  bool in_window(const Eigen::Vector3d& point_m) const;
  // Fine state only (no coarse free map): what the collision check sees.
  CellState fine_state(const Eigen::Vector3d& point_m) const;
  // Coarse free map: true if the coarse cell containing point_m was seen free.
  bool coarse_free(const Eigen::Vector3d& point_m) const;
  const detail::CoarseFreeGrid& coarse() const { return coarse_; }
  // See SectorDistances. Occupied: one branch-and-bound pass over the occupied
  // branches of the tree; unknown: 3 x 3 rays marched over the coarse map.
  // The occupied pass starts from the leaves that were nearest per sector in
  // the last call (see sector_seeds_), which changes its cost, not its answer.
  void sector_distances(const Eigen::Vector3d& origin_m, double max_range_m, SectorDistances& out) const;
  void forget_sector_seeds() const { sector_seeds_.fill(SectorSeed{}); }
  // Seeds the last call found still valid (tests).
  std::size_t last_sector_seeds_applied() const { return last_seeds_applied_; }
  static constexpr std::array<double, 3> kUnknownRayElevationsRad = {-kSectorElevationRad, 0.0, kSectorElevationRad};
  // See VerticalDistances (same cost class as sector_distances: one pruned
  // descent and 2 x (1 + 8 kConeRings) rays). Four rings keep the rays of the
  // wide cone (kVerticalConeHalfAngleRad) about 20 deg apart in polar angle.
  static constexpr int kConeRings = 4;
  static constexpr int kConeRingRays = 8;
  void vertical_distances(const Eigen::Vector3d& origin_m, double max_range_m, double cone_half_angle_rad,
                          double floor_z_m, VerticalDistances& out) const;

  // Folds the returns of a scan not yet inserted (those insert_scan() would
  // mark occupied, window aside) into distances computed from the map before
  // it: each return's voxel counts as an occupied leaf. The occupied
  // distances are then never farther than if computed after the insert, and
  // equal with the defaults (keep_occupied: free rays never lower an occupied
  // cell; one hit makes a free cell occupied). The unknown distances stay as
  // they were: the scan's free rays are not in yet, and without its returns a
  // ray may march past them into unknown space, so they can only be nearer.
  // This lets the limits go out before the slower insert. One key per return.
  void add_pending_returns(const Eigen::Vector3d& scan_origin_m, std::span<const MapPoint> points,
                           const Eigen::Vector3d& origin_m, double max_range_m, double cone_half_angle_rad,
                           SectorDistances& sectors, VerticalDistances& vertical) const;

  const LocalMapConfig& config() const { return config_; }
  const Eigen::Vector3d& window_centre() const { return centre_; }
  double half_extent_m() const { return half_extent_; }
  // Window box (world frame).
  Eigen::Vector3d window_min() const;
  Eigen::Vector3d window_max() const;
  // The tree lives in map coordinates = world - anchor (keeps keys well inside OctoMap's +-3.2 km).
  const Eigen::Vector3d& anchor() const { return anchor_; }
  const octomap::OcTree& tree() const;
  std::shared_ptr<const octomap::OcTree> shared_tree() const;
  const runtime::FixedPool& pool() const { return *pool_; }
  runtime::FixedPool& pool() { return *pool_; }
  // For readers (the collision check) that take a PoolScope for FCL's scratch.
  runtime::FixedPool& scratch_pool() const { return *pool_; }
  std::size_t node_count() const;
  // The nodes the last eviction removed so far.
  std::size_t last_evicted_nodes() const { return last_evicted_; }
  // An eviction still has nodes outside the window to delete (they are
  // ignored meanwhile: see "Window").
  bool eviction_pending() const { return evict_pending_; }
  // Deletes the rest of a pending eviction now (tests, tools).
  void finish_eviction();

 private:
  octomap::point3d to_map(const Eigen::Vector3d& p) const;
  void evict_outside();
  void continue_eviction();
  void update_inner_nodes();
  void insert_chunk(const octomap::point3d& o, std::span<const MapPoint> points, InsertStats& stats);
  void add_fine_segment(const octomap::point3d& a, const octomap::point3d& b, InsertStats& stats);
  bool pool_headroom() const;
  void update_coarse_box();
  bool pool_high() const;
  bool pool_low() const;

  LocalMapConfig config_;
  std::unique_ptr<runtime::FixedPool> pool_;  // before tree_: destroyed after it
  std::unique_ptr<detail::MapTree> tree_;
  std::shared_ptr<const octomap::OcTree> shared_;
  Eigen::Vector3d anchor_ = Eigen::Vector3d::Zero();
  Eigen::Vector3d centre_ = Eigen::Vector3d::Zero();
  bool anchored_ = false;
  double half_extent_ = 0;
  detail::CoarseFreeGrid coarse_;
  detail::NearCube near_;
  // The cells one insert updates, endpoints first (so a free ray skips a
  // cell the scan hit), outside the near cube; then the inner-node pass's
  // parents, level by level.
  detail::KeySet scan_keys_;
  std::vector<octomap::OcTreeKey> endpoints_;
  std::vector<octomap::OcTreeKey> free_cells_;
  std::vector<octomap::OcTreeKey> level_a_;
  std::vector<octomap::OcTreeKey> level_b_;
  bool evict_pending_ = false;
  std::size_t last_evicted_ = 0;
  // Per sector, the leaf nearest in the last sector_distances(): its next
  // call's first bounds. A query's cache, hence mutable (the map is used from
  // its module's thread only).
  mutable std::array<SectorSeed, kSectorCount> sector_seeds_{};
  mutable std::size_t last_seeds_applied_ = 0;
};

}  // namespace rivermap::velocity_limits
