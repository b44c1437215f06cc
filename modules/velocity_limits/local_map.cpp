#include "modules/velocity_limits/local_map.hpp"

#include <algorithm>
#include <bit>
#include <cassert>
#include <cmath>
#include <limits>

namespace rivermap::velocity_limits {
namespace {

constexpr unsigned kTreeDepth = 16;
constexpr unsigned kKeyCentre = 32768;
constexpr double kReanchorM = 2000.0;  // OctoMap keys at 0.1 m reach +-3276.8 m
constexpr double kClipEpsilonM = 1e-4;
constexpr std::uint64_t kKeyMask = (std::uint64_t{1} << 48) - 1;
// The coarse free ray stops this far before a return: more than the diagonal
// of a 0.4 m cell (0.69 m), so the cell holding the return is not marked by it.
constexpr double kCoarseMarginCells = 1.75;

std::uint64_t pack(const octomap::OcTreeKey& k) {
  return std::uint64_t{k[0]} | (std::uint64_t{k[1]} << 16) | (std::uint64_t{k[2]} << 32);
}

// OcTreeDataNode::children is protected and only OcTreeBaseImpl is a friend;
// the eviction has to free children arrays (OctoMap's deleteNode leaks them),
// so it reaches the member through a pointer-to-member of a derived class.
struct ChildrenAccess : octomap::OcTreeNode {
  static octomap::AbstractOcTreeNode**& of(octomap::OcTreeNode* n) { return n->*(&ChildrenAccess::children); }
};

}  // namespace

namespace detail {

KeySet::KeySet(std::size_t max_size) : max_size_(max_size) {
  std::size_t cap = 16;
  while (cap < 2 * max_size) cap <<= 1;  // load factor <= 0.5
  slots_.assign(cap, 0);
  mask_ = cap - 1;
  clear();
}

void KeySet::clear() {
  ++gen_;
  if (gen_ >= (std::uint64_t{1} << (64 - kGenShift))) {  // stamp wrapped: really clear, once per 65535 uses
    std::fill(slots_.begin(), slots_.end(), 0);
    gen_ = 1;
  }
  size_ = 0;
  full_ = false;
}

bool KeySet::insert(std::uint64_t key) {
  std::size_t h = slot_of(key);
  for (;;) {
    const std::uint64_t s = slots_[h];
    if ((s >> kGenShift) != gen_) {
      if (size_ >= max_size_) {
        full_ = true;
        return false;
      }
      slots_[h] = (gen_ << kGenShift) | key;
      ++size_;
      return true;
    }
    if ((s & kKeyMask) == key) return false;
    h = (h + 1) & mask_;
  }
}

CoarseFreeGrid::CoarseFreeGrid(double cell_m, const Eigen::Vector3d& max_extent_m) : cell_(cell_m) {
  for (int a = 0; a < 3; ++a) n_(a) = static_cast<int>(std::ceil(max_extent_m(a) / cell_m)) + 2;
  const std::size_t cells = static_cast<std::size_t>(n_.x()) * static_cast<std::size_t>(n_.y()) * static_cast<std::size_t>(n_.z());
  bits_.assign(cells / 64 + 1, 0);
}

void CoarseFreeGrid::clear() { std::fill(bits_.begin(), bits_.end(), 0); }

void CoarseFreeGrid::set_box(const Eigen::Vector3i& lo, const Eigen::Vector3i& hi_in) {
  const Eigen::Vector3i hi = hi_in.cwiseMin(lo + n_);  // never more cells than the ring holds
  const Eigen::Vector3i olo = lo_;
  const Eigen::Vector3i ohi = hi_;
  const auto in = [](int v, int l, int h) { return v >= l && v < h; };
  for (int x = olo.x(); x < ohi.x(); ++x) {
    const bool keep_x = in(x, lo.x(), hi.x());
    for (int y = olo.y(); y < ohi.y(); ++y) {
      if (keep_x && in(y, lo.y(), hi.y())) {  // only the z ranges leaving the box
        for (int z = olo.z(); z < std::min(ohi.z(), lo.z()); ++z) clear_cell({x, y, z});
        for (int z = std::max(olo.z(), hi.z()); z < ohi.z(); ++z) clear_cell({x, y, z});
      } else {
        for (int z = olo.z(); z < ohi.z(); ++z) clear_cell({x, y, z});
      }
    }
  }
  lo_ = lo;
  hi_ = hi;
  for (int a = 0; a < 3; ++a) lo_mod_(a) = ((lo(a) % n_(a)) + n_(a)) % n_(a);
}

CoarseFreeGrid::Walk::Walk(const CoarseFreeGrid& grid, const Eigen::Vector3d& a, const Eigen::Vector3d& d,
                           double t_scale, double min_component)
    : grid_(grid) {
  for (int i = 0; i < 3; ++i) {
    c_[i] = static_cast<int>(std::floor(a(i)));
    if (d(i) > min_component) {
      step_[i] = 1, t_delta_[i] = t_scale / d(i), t_max_[i] = (c_[i] + 1 - a(i)) * t_scale / d(i);
    } else if (d(i) < -min_component) {
      step_[i] = -1, t_delta_[i] = -t_scale / d(i), t_max_[i] = (c_[i] - a(i)) * t_scale / d(i);
    } else {
      step_[i] = 0, t_delta_[i] = std::numeric_limits<double>::infinity(),
      t_max_[i] = std::numeric_limits<double>::infinity();
    }
  }
  ax_ = next_axis(t_max_);
  inside_ = tracked_ = grid.in_box({c_[0], c_[1], c_[2]});
  if (!tracked_) return;
  // Ring coordinates and strides of index(): i = (m2 * n1 + m1) * n0 + m0.
  stride_ = {1, grid.n_.x(), static_cast<std::ptrdiff_t>(grid.n_.x()) * grid.n_.y()};
  for (int i = 0; i < 3; ++i) {
    m_[i] = c_[i] - grid.lo_(i) + grid.lo_mod_(i);
    if (m_[i] >= grid.n_(i)) m_[i] -= grid.n_(i);
    idx_ += m_[i] * stride_[i];
  }
}

bool CoarseFreeGrid::Walk::free() const {
  if (!tracked_) return grid_.free({c_[0], c_[1], c_[2]});
  if (!inside_) return false;
  const auto u = static_cast<std::size_t>(idx_);
  return (grid_.bits_[u >> 6] >> (u & 63)) & 1u;
}

bool CoarseFreeGrid::Walk::advance() {
  const int ax = ax_;
  c_[ax] += step_[ax];
  t_max_[ax] += t_delta_[ax];
  ax_ = next_axis(t_max_);
  if (!tracked_) return grid_.in_box({c_[0], c_[1], c_[2]});
  if (!inside_) return false;
  if (c_[ax] < grid_.lo_(ax) || c_[ax] >= grid_.hi_(ax)) {
    inside_ = false;
    return false;
  }
  const int n = grid_.n_(ax);
  if (step_[ax] > 0) {
    if (++m_[ax] == n) {
      m_[ax] = 0;
      idx_ -= (n - 1) * stride_[ax];
    } else {
      idx_ += stride_[ax];
    }
  } else if (m_[ax]-- == 0) {
    m_[ax] = n - 1;
    idx_ += (n - 1) * stride_[ax];
  } else {
    idx_ -= stride_[ax];
  }
  return true;
}

// The segment in cell units (t from 0 to 1), clipped to the box.
std::size_t CoarseFreeGrid::mark_segment(const Eigen::Vector3d& a_m, const Eigen::Vector3d& b_m) {
  const Eigen::Vector3d a = a_m / cell_;
  const Eigen::Vector3d d = b_m / cell_ - a;
  std::array<int, 3> last{};
  for (int i = 0; i < 3; ++i) last[i] = static_cast<int>(std::floor(a(i) + d(i)));
  Walk walk(*this, a, d, 1.0, 0.0);
  if (!walk.in_box()) return 0;
  std::size_t marked = 0;
  for (;;) {
    const std::size_t u = walk.index();
    bits_[u >> 6] |= std::uint64_t{1} << (u & 63);
    ++marked;
    if (walk.cell() == last || walk.t_exit() > 1.0 || !walk.advance()) break;
  }
  return marked;
}

// OcTree with the keep-occupied rule and an eviction that frees whole subtrees.
class MapTree final : public octomap::OcTree {
 public:
  MapTree(double resolution_m, bool keep_occupied) : OcTree(resolution_m), keep_occupied_(keep_occupied) {}

  void updateNodeLogOdds(octomap::OcTreeNode* node, const float& update) const override {
    // Strictly above the threshold: a node just created (log-odds 0) can still be cleared.
    if (keep_occupied_ && update < 0 && node->getLogOdds() > this->occ_prob_thres_log) return;
    OcTree::updateNodeLogOdds(node, update);
  }

  // OctoMap's search(key, depth) (the node at that depth on the key's path,
  // or the pruned leaf above it, or null), walking the children arrays
  // directly: it runs ~8000 times per scan, and OctoMap's spends most of its
  // ~285 instructions on per-level index arithmetic.
  octomap::OcTreeNode* find(const octomap::OcTreeKey& key, unsigned depth = kTreeDepth) const {
    octomap::OcTreeNode* n = root;
    if (n == nullptr) return nullptr;
    for (unsigned d = 0; d < depth; ++d) {
      octomap::OcTreeNode* found = nullptr;
      n = child_on_path(n, key, d, found);
      if (n == nullptr) return found;
    }
    return n;
  }
  // One level of find(): the child of n (at depth d) on key's path, or
  // nullptr when the search ends at n with `found` as its answer: n itself
  // when n is a leaf (pruned, or an array with no child, which OctoMap reads
  // as a leaf too), nullptr when only the key's child is missing.
  static octomap::OcTreeNode* child_on_path(octomap::OcTreeNode* n, const octomap::OcTreeKey& key, unsigned d,
                                            octomap::OcTreeNode*& found) {
    octomap::AbstractOcTreeNode** ch = ChildrenAccess::of(n);
    found = n;
    if (ch == nullptr) return nullptr;
    const unsigned bit = kTreeDepth - 1 - d;
    const unsigned pos = ((key[0] >> bit) & 1u) | (((key[1] >> bit) & 1u) << 1) | (((key[2] >> bit) & 1u) << 2);
    if (ch[pos] != nullptr) return static_cast<octomap::OcTreeNode*>(ch[pos]);
    for (int i = 0; i < 8; ++i)
      if (ch[i] != nullptr) found = nullptr;
    return nullptr;
  }
  octomap::OcTreeNode* find(const octomap::point3d& p) const {
    octomap::OcTreeKey key;
    return coordToKeyChecked(p, key) ? find(key) : nullptr;
  }
  // find(key, depth) that starts from the last descent's path where both
  // keys' paths agree, instead of from the root: the keys of one insert come
  // ray by ray, so neighbours share all but the last levels, and the deep
  // levels are the cache misses. The path holds pointers, so call
  // forget_path() before a pass whenever anything may have deleted a node
  // since the last one (pruning, eviction); creating nodes keeps it valid.
  octomap::OcTreeNode* find_on_path(const octomap::OcTreeKey& key, unsigned depth = kTreeDepth) {
    return find_on_path(own_, key, depth);
  }
  // The same with a caller's path: read-only queries (the unknown-space
  // marches sample along rays) keep one of their own.
  struct Path {
    // path[d] is the node at depth d on last_key's path for d <= depth (-1: no path).
    std::array<octomap::OcTreeNode*, kTreeDepth + 1> path{};
    octomap::OcTreeKey last_key;
    int depth = -1;
  };
  octomap::OcTreeNode* find_on_path(Path& p, const octomap::OcTreeKey& key, unsigned depth = kTreeDepth) const {
    if (root == nullptr) {
      p.depth = -1;
      return nullptr;
    }
    unsigned d = 0;
    if (p.depth < 0) {
      p.path[0] = root;
    } else {
      const unsigned diff = static_cast<unsigned>((key[0] ^ p.last_key[0]) | (key[1] ^ p.last_key[1]) | (key[2] ^ p.last_key[2]));
      const unsigned shared = kTreeDepth - static_cast<unsigned>(std::bit_width(diff));
      d = std::min({shared, static_cast<unsigned>(p.depth), depth});
    }
    p.last_key = key;
    octomap::OcTreeNode* n = p.path[d];
    for (; d < depth; ++d) {
      p.depth = static_cast<int>(d);
      octomap::OcTreeNode* found = nullptr;
      n = child_on_path(n, key, d, found);
      if (n == nullptr) return found;
      p.path[d + 1] = n;
    }
    p.depth = static_cast<int>(depth);
    return n;
  }
  void forget_path() { own_.depth = -1; }

  // updateNode(key, hit, lazy) for the key find_on_path() just looked up,
  // from the deepest node that lookup reached: OctoMap's updateNodeRecurs
  // step for step below it (a pruned leaf is expanded, a missing child
  // created), so the tree is the same as after updateNode.
  void update_leaf_on_path(const octomap::OcTreeKey& key, bool hit) {
    bool created = false;
    if (root == nullptr) {
      root = new octomap::OcTreeNode();
      ++tree_size;
      created = true;
      own_.path[0] = root;
      own_.depth = 0;
      own_.last_key = key;
    }
    assert(own_.depth >= 0 && own_.last_key == key);  // find_on_path(key) came just before
    auto d = static_cast<unsigned>(own_.depth);
    octomap::OcTreeNode* n = own_.path[d];
    for (; d < kTreeDepth; ++d) {
      const unsigned pos = octomap::computeChildIdx(key, static_cast<int>(kTreeDepth - 1 - d));
      bool created_child = false;
      if (!nodeChildExists(n, pos)) {
        if (!nodeHasChildren(n) && !created) {
          expandNode(n);
        } else {
          createNodeChild(n, pos);
          created_child = true;
        }
      }
      created = created_child;
      n = getNodeChild(n, pos);
      own_.path[d + 1] = n;
    }
    own_.depth = static_cast<int>(kTreeDepth);
    updateNodeLogOdds(n, hit ? prob_hit_log : prob_miss_log);
  }

  // Removes nodes whose cube is not inside [lo, hi) (map frame), deleting at
  // most about max_nodes (a node whose children are all gone always goes
  // too, so that no childless inner node is left to read as a pruned leaf).
  // Returns true when nothing outside is left; else call again (the next
  // call walks the boundary again and goes on where this one stopped).
  // removed += nodes deleted.
  bool evict_outside(const octomap::point3d& lo, const octomap::point3d& hi, std::size_t max_nodes, std::size_t& removed) {
    lo_ = lo;
    hi_ = hi;
    removed_ = 0;
    budget_ = std::max<std::size_t>(1, max_nodes);
    if (root == nullptr) return true;
    const std::array<unsigned, 3> k0 = {0, 0, 0};
    if (evict_recurs(root, k0, 1u << kTreeDepth)) {
      delete_subtree(root);  // childless now: goes whatever the budget
      root = nullptr;
    }
    tree_size -= removed_;
    size_changed = true;
    removed += removed_;
    return budget_ > 0;
  }

 private:
  // Cube of keys [k0, k0 + span) per axis, in map coordinates.
  bool outside(const std::array<unsigned, 3>& k0, unsigned span) const {
    for (int a = 0; a < 3; ++a) {
      const double mn = (static_cast<double>(k0[a]) - kKeyCentre) * resolution;
      const double mx = mn + span * resolution;
      if (mx <= lo_(a) || mn >= hi_(a)) return true;
    }
    return false;
  }
  bool inside(const std::array<unsigned, 3>& k0, unsigned span) const {
    for (int a = 0; a < 3; ++a) {
      const double mn = (static_cast<double>(k0[a]) - kKeyCentre) * resolution;
      const double mx = mn + span * resolution;
      if (mn < lo_(a) || mx > hi_(a)) return false;
    }
    return true;
  }
  // Deletes n's subtree bottom-up while the budget lasts. Returns true if n
  // itself went (then the caller clears its pointer); a node keeps only the
  // children not reached, so it is never left childless.
  bool delete_subtree(octomap::OcTreeNode* n) {
    octomap::AbstractOcTreeNode**& ch = ChildrenAccess::of(n);
    if (ch != nullptr) {
      bool any = false;
      for (int i = 0; i < 8; ++i) {
        if (ch[i] == nullptr) continue;
        if (budget_ > 0 && delete_subtree(static_cast<octomap::OcTreeNode*>(ch[i]))) {
          ch[i] = nullptr;
        } else {
          any = true;
        }
      }
      if (any) return false;
      delete[] ch;
      ch = nullptr;
    }
    delete n;
    ++removed_;
    if (budget_ > 0) --budget_;
    return true;
  }
  // Returns true if node lost all its children (the caller deletes it).
  bool evict_recurs(octomap::OcTreeNode* node, const std::array<unsigned, 3>& k0, unsigned span) {
    if (!nodeHasChildren(node)) {
      if (span == 1) return false;
      expandNode(node);  // a pruned leaf across the boundary: split it
    }
    octomap::AbstractOcTreeNode** ch = ChildrenAccess::of(node);
    const unsigned half = span / 2;
    bool any = false;
    for (unsigned i = 0; i < 8; ++i) {
      if (ch[i] == nullptr) continue;
      const std::array<unsigned, 3> c = {k0[0] + ((i & 1) ? half : 0), k0[1] + ((i & 2) ? half : 0), k0[2] + ((i & 4) ? half : 0)};
      auto* child = static_cast<octomap::OcTreeNode*>(ch[i]);
      bool gone = false;
      if (budget_ > 0 && !inside(c, half)) {
        // Outside: delete what the budget allows. Across the boundary:
        // recurse; a child left without children goes whatever the budget.
        gone = outside(c, half) ? delete_subtree(child) : (evict_recurs(child, c, half) && delete_subtree(child));
      }
      if (gone) {
        ch[i] = nullptr;
      } else {
        any = true;
      }
    }
    if (!any) {
      delete[] ChildrenAccess::of(node);
      ChildrenAccess::of(node) = nullptr;
      return true;
    }
    node->updateOccupancyChildren();
    return false;
  }

  std::size_t budget_ = 0;
  bool keep_occupied_;
  Path own_;  // find_on_path() and update_leaf_on_path()'s
  octomap::point3d lo_;
  octomap::point3d hi_;
  std::size_t removed_ = 0;
};

}  // namespace detail

namespace {
std::array<std::size_t, runtime::FixedPool::kClassCount> pool_classes(std::size_t budget_bytes) {
  const std::size_t nodes = LocalMap::max_nodes(budget_bytes);
  const auto arrays = static_cast<std::size_t>(static_cast<double>(nodes) * LocalMap::kArrayBlocksPerNode);
  // Scratch for small allocations made under the scope by others (FCL, libccd): 32- and 128-byte blocks.
  const auto scratch = static_cast<std::size_t>(LocalMap::kScratchFraction * static_cast<double>(budget_bytes));
  return {nodes, scratch / 2 / 32, arrays, scratch / 2 / 128};
}

Eigen::Vector3d window_extent(const LocalMapConfig& c) { return {2 * c.half_extent_m, 2 * c.half_extent_m, c.z_below_m + c.z_above_m}; }
// What CoarseFreeGrid allocates for the window (charged to the budget).
std::size_t coarse_bytes(const LocalMapConfig& c) {
  std::size_t cells = 1;
  for (int a = 0; a < 3; ++a) cells *= static_cast<std::size_t>(std::ceil(window_extent(c)(a) / c.coarse_resolution_m)) + 2;
  return (cells / 64 + 1) * sizeof(std::uint64_t);
}
int near_half_keys(const LocalMapConfig& c) { return static_cast<int>(std::ceil(std::max(c.fine_free_range_m, 0.0) / c.resolution_m)) + 1; }
// What the coarse map and the near cube take from the budget before the pool.
std::size_t grid_bytes(const LocalMapConfig& c) {
  const auto side = static_cast<std::size_t>(2 * near_half_keys(c));
  return coarse_bytes(c) + (side * side * side / 64 + 1) * sizeof(std::uint64_t);
}
}  // namespace

LocalMap::LocalMap(const LocalMapConfig& config)
    : config_(config),
      pool_(std::make_unique<runtime::FixedPool>(pool_classes(config.budget_bytes - std::min(config.budget_bytes / 2, grid_bytes(config))))),
      coarse_(config.coarse_resolution_m, window_extent(config)),
      near_(near_half_keys(config)),
      scan_keys_(config.max_free_voxels_per_insert + config.max_points_per_insert) {
  {
    runtime::PoolScope scope(*pool_);
    tree_ = std::make_unique<detail::MapTree>(config_.resolution_m, config_.keep_occupied);
  }
  tree_->setProbHit(config_.prob_hit);
  tree_->setProbMiss(config_.prob_miss);
  tree_->setClampingThresMin(config_.clamp_min);
  tree_->setClampingThresMax(config_.clamp_max);
  tree_->setOccupancyThres(0.5);
  // Non-owning: the FCL geometry shares the tree this map owns.
  shared_ = std::shared_ptr<const octomap::OcTree>(tree_.get(), [](const octomap::OcTree*) {});
  half_extent_ = config_.half_extent_m;
  endpoints_.reserve(config_.max_points_per_insert);
  free_cells_.reserve(config_.max_free_voxels_per_insert);
  level_a_.reserve(config_.max_free_voxels_per_insert + config_.max_points_per_insert);
  level_b_.reserve(config_.max_free_voxels_per_insert + config_.max_points_per_insert);
}

LocalMap::~LocalMap() {
  shared_.reset();
  tree_.reset();  // nodes go back to the pool before it is destroyed
}

const octomap::OcTree& LocalMap::tree() const { return *tree_; }
std::shared_ptr<const octomap::OcTree> LocalMap::shared_tree() const { return shared_; }
std::size_t LocalMap::node_count() const { return tree_->size(); }

octomap::point3d LocalMap::to_map(const Eigen::Vector3d& p) const {
  const Eigen::Vector3d m = p - anchor_;
  return {static_cast<float>(m.x()), static_cast<float>(m.y()), static_cast<float>(m.z())};
}

Eigen::Vector3d LocalMap::window_min() const {
  return {centre_.x() - half_extent_, centre_.y() - half_extent_, centre_.z() - config_.z_below_m};
}
Eigen::Vector3d LocalMap::window_max() const {
  return {centre_.x() + half_extent_, centre_.y() + half_extent_, centre_.z() + config_.z_above_m};
}

bool LocalMap::in_window(const Eigen::Vector3d& p) const {
  const Eigen::Vector3d lo = window_min();
  const Eigen::Vector3d hi = window_max();
  return (p.array() >= lo.array()).all() && (p.array() < hi.array()).all();
}

bool LocalMap::pool_high() const {
  for (std::size_t c : {std::size_t{0}, std::size_t{2}})
    if (static_cast<double>(pool_->in_use(c)) > kHighWaterFraction * static_cast<double>(pool_->capacity(c))) return true;
  return false;
}
bool LocalMap::pool_low() const {
  for (std::size_t c : {std::size_t{0}, std::size_t{2}})
    if (static_cast<double>(pool_->in_use(c)) > kLowWaterFraction * static_cast<double>(pool_->capacity(c))) return false;
  return true;
}

void LocalMap::update_coarse_box() {
  const Eigen::Vector3d lo = (window_min() - anchor_) / coarse_.cell_m();
  const Eigen::Vector3d hi = (window_max() - anchor_) / coarse_.cell_m();
  coarse_.set_box({static_cast<int>(std::floor(lo.x())), static_cast<int>(std::floor(lo.y())), static_cast<int>(std::floor(lo.z()))},
                  {static_cast<int>(std::ceil(hi.x())), static_cast<int>(std::ceil(hi.y())), static_cast<int>(std::ceil(hi.z()))});
}

void LocalMap::evict_outside() {
  update_coarse_box();  // the coarse ring is addressed by the window: it moves at once
  evict_pending_ = true;
  last_evicted_ = 0;
  continue_eviction();
}

void LocalMap::continue_eviction() {
  if (!evict_pending_) return;
  const Eigen::Vector3d lo = window_min() - anchor_;
  const Eigen::Vector3d hi = window_max() - anchor_;
  evict_pending_ = !tree_->evict_outside(octomap::point3d(static_cast<float>(lo.x()), static_cast<float>(lo.y()), static_cast<float>(lo.z())),
                                         octomap::point3d(static_cast<float>(hi.x()), static_cast<float>(hi.y()), static_cast<float>(hi.z())),
                                         config_.evict_nodes_per_call, last_evicted_);
}

void LocalMap::finish_eviction() {
  runtime::PoolScope scope(*pool_);
  while (evict_pending_) continue_eviction();
}

bool LocalMap::recentre(const Eigen::Vector3d& position_m, bool force) {
  runtime::PoolScope scope(*pool_);
  if (!anchored_) {
    anchor_ = position_m;
    centre_ = position_m;
    anchored_ = true;
    update_coarse_box();
    return true;
  }
  const double horizontal_m = (position_m - centre_).head<2>().norm();
  const double vertical_m = std::abs(position_m.z() - centre_.z());
  if (!force && horizontal_m <= config_.shift_m && vertical_m <= config_.shift_m) {
    if (half_extent_ < config_.half_extent_m && pool_low()) {
      half_extent_ = std::min(config_.half_extent_m, half_extent_ + config_.shift_m);
      update_coarse_box();  // grows: nothing to clear
    }
    return false;
  }
  // On the coarse grid, so that the window's faces are faces of coarse cells
  // and of octree nodes of that size (res * 2^k): the eviction then splits no
  // node smaller than a coarse cell along them.
  const double snap_m = coarse_.cell_m();
  centre_ = anchor_ + ((position_m - anchor_) / snap_m).array().round().matrix() * snap_m;
  if ((position_m - anchor_).norm() > kReanchorM) {  // rare: start a fresh tree around here
    tree_->clear();
    evict_pending_ = false;
    coarse_.clear();
    anchor_ = position_m;
    centre_ = position_m;
    coarse_.set_box(Eigen::Vector3i::Zero(), Eigen::Vector3i::Zero());
    update_coarse_box();
    return true;
  }
  evict_outside();
  return true;
}

bool LocalMap::pool_headroom() const {
  // One updateNode creates at most kTreeDepth nodes and kTreeDepth children arrays.
  return pool_->capacity(0) - pool_->in_use(0) > kTreeDepth && pool_->capacity(2) - pool_->in_use(2) > kTreeDepth;
}

InsertStats LocalMap::insert_scan(const Eigen::Vector3d& origin_m, std::span<const MapPoint> points) {
  runtime::PoolScope scope(*pool_);
  InsertStats stats;
  if (!anchored_ || !in_window(origin_m)) recentre(origin_m, true);
  const std::uint64_t overflows_before = pool_->overflow_count();
  continue_eviction();
  const octomap::point3d o = to_map(origin_m);
  // More points than one batch holds: in batches, all of them.
  const std::size_t batch = std::max<std::size_t>(1, config_.max_points_per_insert);
  for (std::size_t i = 0; i < points.size(); i += batch) insert_chunk(o, points.subspan(i, std::min(batch, points.size() - i)), stats);
  if (!evict_pending_ && pool_high() && half_extent_ > config_.min_half_extent_m) {
    half_extent_ = std::max(config_.min_half_extent_m, half_extent_ - config_.shift_m);
    evict_outside();  // the farthest ring goes first
    stats.status = InsertStatus::kWindowShrunk;
  }
  if (pool_->overflow_count() != overflows_before) stats.status = InsertStatus::kPoolOverflow;
  return stats;
}

// The voxels the segment a -> b crosses, b's own voxel excluded (as
// OctoMap's computeRayKeys, whose key ray and per-key bookkeeping cost about
// as much as the traversal): Amanatides-Woo in key space, t in [0, 1] along
// the segment, each new voxel deduplicated (near cube, else scan_keys_).
void LocalMap::add_fine_segment(const octomap::point3d& a, const octomap::point3d& b, InsertStats& stats) {
  if (free_cells_.size() >= config_.max_free_voxels_per_insert) return;
  octomap::OcTreeKey key;
  octomap::OcTreeKey end;
  if (!tree_->coordToKeyChecked(a, key) || !tree_->coordToKeyChecked(b, end) || key == end) return;
  const double res = config_.resolution_m;
  std::array<int, 3> step{};
  std::array<double, 3> t_max{};
  std::array<double, 3> t_delta{};
  int steps_left = 0;  // voxels between the two: the traversal never takes more
  for (int i = 0; i < 3; ++i) {
    const double d = static_cast<double>(b(i)) - static_cast<double>(a(i));
    steps_left += std::abs(static_cast<int>(end[i]) - static_cast<int>(key[i]));
    if (d > 0) {
      step[i] = 1;
      t_max[i] = ((static_cast<double>(key[i]) - kKeyCentre + 1) * res - a(i)) / d;
      t_delta[i] = res / d;
    } else if (d < 0) {
      step[i] = -1;
      t_max[i] = ((static_cast<double>(key[i]) - kKeyCentre) * res - a(i)) / d;
      t_delta[i] = -res / d;
    } else {
      t_max[i] = t_delta[i] = std::numeric_limits<double>::infinity();
    }
  }
  for (;;) {
    const int near = near_.bit_of(key);
    if (near >= 0 ? !near_.test_and_set(near) : scan_keys_.insert(pack(key))) {
      free_cells_.push_back(key);
      if (free_cells_.size() >= config_.max_free_voxels_per_insert) {
        if (stats.status == InsertStatus::kOk) stats.status = InsertStatus::kFreeSetFull;
        return;
      }
    }
    const int ax = detail::next_axis(t_max);
    if (t_max[ax] > 1.0 || steps_left-- <= 0) return;
    key[ax] = static_cast<octomap::key_type>(static_cast<int>(key[ax]) + step[ax]);
    t_max[ax] += t_delta[ax];
    if (key == end) return;
  }
}

void LocalMap::insert_chunk(const octomap::point3d& o, std::span<const MapPoint> points, InsertStats& stats) {
  scan_keys_.clear();
  endpoints_.clear();
  free_cells_.clear();
  octomap::OcTreeKey origin_key;
  if (!tree_->coordToKeyChecked(o, origin_key)) return;  // recentre() keeps the origin well inside the key range
  near_.reset(origin_key);
  const Eigen::Vector3d lo_w = window_min() - anchor_;
  const Eigen::Vector3d hi_w = window_max() - anchor_;
  const double max_range_sq = config_.max_range_m * config_.max_range_m;
  const double coarse_margin = kCoarseMarginCells * config_.coarse_resolution_m;
  const Eigen::Vector3d oe(o.x(), o.y(), o.z());
  const auto map_point = [&](const MapPoint& p) {
    return octomap::point3d(static_cast<float>(p.x_m - anchor_.x()), static_cast<float>(p.y_m - anchor_.y()), static_cast<float>(p.z_m - anchor_.z()));
  };
  const auto inside = [&](const octomap::point3d& p) {
    for (int a = 0; a < 3; ++a)
      if (p(a) < lo_w(a) || p(a) >= hi_w(a)) return false;
    return true;
  };

  // Occupied endpoints first, so that free rays of the same scan skip them.
  for (const MapPoint& mp : points) {
    if (mp.kind != PointKind::kReturn) continue;
    const octomap::point3d p = map_point(mp);
    if ((p - o).norm_sq() > max_range_sq || !inside(p)) continue;
    octomap::OcTreeKey key;
    if (!tree_->coordToKeyChecked(p, key)) continue;
    if (const int near = near_.bit_of(key); near >= 0 ? !near_.test_and_set(near) : scan_keys_.insert(pack(key))) endpoints_.push_back(key);
  }

  // The free part of each ray (see LocalMapConfig::thin_free_rays): rays in
  // order, every second one (B) cast only where its two neighbours (A, cast
  // whole) stop short of it, when both lie within thin_max_angle_rad of it.
  struct Ray {
    octomap::point3d d;   // origin -> point, map frame
    Eigen::Vector3d de;   // unit
    double len = 0;
    double free_len = 0;
    double coarse_len = 0;
    double near_len = 0;
    bool surface = false;
  };
  const auto make_ray = [&](const MapPoint& mp, Ray& r) {
    r.d = map_point(mp) - o;
    r.len = r.d.norm();
    if (r.len < config_.resolution_m) return false;
    double t = std::min(r.len, config_.free_range_m) / r.len;
    // Clip to the window box (slab test from an origin inside it).
    for (int a = 0; a < 3; ++a) {
      if (r.d(a) > 0) t = std::min(t, (hi_w(a) - kClipEpsilonM - o(a)) / r.d(a));
      if (r.d(a) < 0) t = std::min(t, (lo_w(a) + kClipEpsilonM - o(a)) / r.d(a));
    }
    if (t <= 0) return false;
    r.free_len = t * r.len;
    // A surface (return or water) at the end of the free part: stop the coarse
    // ray short of it and carve its last metres in the fine tree.
    r.surface = mp.kind != PointKind::kNoReturn && r.len <= config_.max_range_m && r.free_len >= r.len - 1e-6;
    r.de = Eigen::Vector3d(r.d.x() / r.len, r.d.y() / r.len, r.d.z() / r.len);
    r.coarse_len = r.surface ? r.free_len - coarse_margin : r.free_len;
    r.near_len = std::min(r.free_len, config_.fine_free_range_m);
    return true;
  };
  // Casts ray r's coarse part from coarse_from and its near part from
  // near_from (0, 0: whole), and its tail.
  const auto cast = [&](const Ray& r, double coarse_from, double near_from) {
    ++stats.free_rays;
    if (r.coarse_len > coarse_from) {
      stats.coarse_cells += coarse_.mark_segment(oe + coarse_from * r.de, oe + r.coarse_len * r.de);
    }
    const auto at = [&](double s) { return o + r.d * static_cast<float>(s / r.len); };
    if (r.near_len > near_from) add_fine_segment(near_from > 0 ? at(near_from) : o, at(r.near_len), stats);
    if (r.surface) {
      const double tail_start = std::max(r.near_len, r.free_len - config_.fine_tail_m);
      if (tail_start < r.free_len) add_fine_segment(at(tail_start), at(r.free_len), stats);
    }
  };
  const double thin_cos = std::cos(config_.thin_max_angle_rad);
  const std::size_t stride = static_cast<std::size_t>(std::max(1, config_.free_ray_stride));
  // The last A (cast) and the B after it (pending until the next A).
  Ray a, b;
  bool have_a = false, have_b = false;
  const auto flush_b = [&](const Ray* after) {
    // Cast b where neither a nor `after` (the next A) reaches, if both are
    // its angular neighbours; else whole.
    const bool covered = config_.thin_free_rays && after != nullptr && a.de.dot(b.de) >= thin_cos &&
                         after->de.dot(b.de) >= thin_cos;
    if (covered) {
      cast(b, std::min(a.coarse_len, after->coarse_len), std::min(a.near_len, after->near_len));
    } else {
      cast(b, 0, 0);
    }
  };
  for (std::size_t i = 0; i < points.size(); i += stride) {
    Ray r;
    if (!make_ray(points[i], r)) continue;
    if (have_a && !have_b) {  // a B: wait for the ray after it
      b = r;
      have_b = true;
      continue;
    }
    cast(r, 0, 0);  // an A: the first ray, or the one after a B
    if (have_b) flush_b(&r);
    a = r;
    have_a = true;
    have_b = false;
  }
  if (have_b) flush_b(nullptr);

  // Endpoints, then free cells, while the pool has room for a worst-case update.
  // An update that cannot change the leaf (already clamped in its direction,
  // or an occupied leaf a free ray may not lower) is skipped, and its branch
  // is left out of the inner-node pass: most free cells of a scan were
  // already free (OctoMap's own early exit does the same search but still
  // leaves the branch to be revisited).
  const float clamp_min = tree_->getClampingThresMinLog();
  const float clamp_max = tree_->getClampingThresMaxLog();
  const float occupied = tree_->getOccupancyThresLog();
  tree_->forget_path();
  const auto no_op = [&](const octomap::OcTreeKey& key, bool hit) {
    const octomap::OcTreeNode* leaf = tree_->find_on_path(key);
    if (leaf == nullptr) return false;
    const float l = leaf->getLogOdds();
    return hit ? l >= clamp_max : (l <= clamp_min || (config_.keep_occupied && l > occupied));
  };
  std::size_t applied_endpoints = 0;
  std::size_t applied_free = 0;
  std::size_t changed_endpoints = 0;
  for (const octomap::OcTreeKey& key : endpoints_) {
    if (!pool_headroom()) break;
    ++applied_endpoints;
    if (no_op(key, true)) continue;
    tree_->update_leaf_on_path(key, true);
    endpoints_[changed_endpoints++] = key;
  }
  std::size_t changed_free = 0;
  if (applied_endpoints == endpoints_.size()) {
    for (const octomap::OcTreeKey& key : free_cells_) {
      if (!pool_headroom()) break;
      ++applied_free;
      if (no_op(key, false)) continue;
      tree_->update_leaf_on_path(key, false);
      free_cells_[changed_free++] = key;
    }
  }
  const std::size_t skipped = (endpoints_.size() - applied_endpoints) + (free_cells_.size() - applied_free);
  if (skipped > 0) {
    stats.skipped_updates += skipped;
    stats.status = InsertStatus::kBudgetFull;
  }
  endpoints_.resize(changed_endpoints);
  free_cells_.resize(changed_free);
  update_inner_nodes();
  stats.endpoints += applied_endpoints;
  stats.free_cells += applied_free;
}

// The leaf updates ran lazily; fix the inner nodes (max of children, which the
// FCL traversal relies on) once per insert, bottom-up over the touched
// branches only, pruning collapsible ones on the way.
void LocalMap::update_inner_nodes() {
  level_a_.clear();
  level_a_.insert(level_a_.end(), free_cells_.begin(), free_cells_.end());
  level_a_.insert(level_a_.end(), endpoints_.begin(), endpoints_.end());
  for (unsigned depth = kTreeDepth - 1; depth >= 1; --depth) {
    const auto mask = static_cast<octomap::key_type>(~((1u << (kTreeDepth - depth)) - 1u));
    scan_keys_.clear();
    level_b_.clear();
    for (const octomap::OcTreeKey& k : level_a_) {
      const octomap::OcTreeKey parent(k[0] & mask, k[1] & mask, k[2] & mask);
      if (scan_keys_.insert(pack(parent))) level_b_.push_back(parent);
    }
    tree_->forget_path();  // the last level pruned nodes
    for (const octomap::OcTreeKey& k : level_b_) {
      octomap::OcTreeNode* node = tree_->find_on_path(k, depth);
      if (node == nullptr || !tree_->nodeHasChildren(node)) continue;
      if (!tree_->pruneNode(node)) node->updateOccupancyChildren();
    }
    std::swap(level_a_, level_b_);
  }
  octomap::OcTreeNode* root = tree_->getRoot();
  if (root != nullptr && tree_->nodeHasChildren(root)) root->updateOccupancyChildren();
}

void LocalMap::set_cell(const Eigen::Vector3d& point_m, bool occupied) {
  runtime::PoolScope scope(*pool_);
  if (!anchored_) recentre(point_m, true);
  octomap::OcTreeKey key;
  if (!in_window(point_m) || !tree_->coordToKeyChecked(to_map(point_m), key)) return;
  tree_->setNodeValue(key, occupied ? tree_->getClampingThresMaxLog() : tree_->getClampingThresMinLog(), true);
  if (free_cells_.size() < config_.max_free_voxels_per_insert) free_cells_.push_back(key);
  if (free_cells_.size() == config_.max_free_voxels_per_insert) commit();
}

void LocalMap::commit() {
  runtime::PoolScope scope(*pool_);
  endpoints_.clear();
  update_inner_nodes();
  free_cells_.clear();
}

CellState LocalMap::fine_state(const Eigen::Vector3d& point_m) const {
  if (!anchored_ || !in_window(point_m)) return CellState::kUnknown;
  const octomap::OcTreeNode* node = tree_->find(to_map(point_m));
  if (node == nullptr) return CellState::kUnknown;
  return tree_->isNodeOccupied(node) ? CellState::kOccupied : CellState::kFree;
}

bool LocalMap::coarse_free(const Eigen::Vector3d& point_m) const {
  return anchored_ && in_window(point_m) && coarse_.free(coarse_.cell_of(point_m - anchor_));
}

CellState LocalMap::state(const Eigen::Vector3d& point_m) const {
  const CellState fine = fine_state(point_m);
  if (fine != CellState::kUnknown) return fine;
  return coarse_free(point_m) ? CellState::kFree : CellState::kUnknown;
}

namespace {
constexpr double kSectorRad = 2.0 * M_PI / kSectorCount;
constexpr double kFastAtanPadRad = 1e-4;      // > the error of fast_atan2 (~1e-5 rad): spans are padded by it
constexpr double kParallelComponent = 1e-12;  // a unit ray's component below this: parallel to that axis

// atan2 to ~1e-5 rad (odd minimax polynomial on [0, 1] plus octant folding).
double fast_atan2(double y, double x) {
  const double ax = std::abs(x);
  const double ay = std::abs(y);
  const double mx = std::max(ax, ay);
  if (mx == 0) return 0;
  const double a = std::min(ax, ay) / mx;
  const double s = a * a;
  double r = ((((-0.0117212 * s + 0.05265332) * s - 0.11643287) * s + 0.19354346) * s - 0.33262347) * s * a + 0.99997726 * a;
  if (ay > ax) r = M_PI_2 - r;
  if (x < 0) r = M_PI - r;
  return y < 0 ? -r : r;
}

// Where o + t d (map frame) leaves the window box [lo, hi], at most max_t;
// 0 if o is outside it.
double window_exit(const Eigen::Vector3d& o, const Eigen::Vector3d& d, const Eigen::Vector3d& lo,
                   const Eigen::Vector3d& hi, double max_t) {
  for (int a = 0; a < 3; ++a) {
    if (d(a) > kParallelComponent) max_t = std::min(max_t, (hi(a) - o(a)) / d(a));
    if (d(a) < -kParallelComponent) max_t = std::min(max_t, (lo(a) - o(a)) / d(a));
  }
  return std::max(0.0, max_t);
}

// Nearest unknown point along o + t d (map frame, d a unit vector) before
// t_stop_m, or unknown_end_m (the window edge when nearer than the range,
// else the range) when every sample up to t_stop_m is known. Stops at the
// first occupied voxel. The coarse map's cells are walked; in a cell that is
// not free, the fine tree is sampled every res.
double march_unknown(const detail::MapTree& tree, const detail::CoarseFreeGrid& coarse, double res,
                     const Eigen::Vector3d& o, const Eigen::Vector3d& d, double t_stop_m, double unknown_end_m) {
  const double cell = coarse.cell_m();
  detail::CoarseFreeGrid::Walk walk(coarse, o / cell, d, cell, kParallelComponent);
  detail::MapTree::Path path;  // the samples along the ray share all but their last levels
  double t_in = 0;
  while (t_in < t_stop_m) {
    const double t_out = std::min(walk.t_exit(), t_stop_m);
    if (!walk.free()) {
      for (double t = t_in + 0.5 * std::min(res, t_out - t_in); t < t_out; t += res) {
        const Eigen::Vector3d p = o + t * d;
        octomap::OcTreeKey key;
        const octomap::OcTreeNode* node =
            tree.coordToKeyChecked(octomap::point3d(static_cast<float>(p.x()), static_cast<float>(p.y()), static_cast<float>(p.z())), key)
                ? tree.find_on_path(path, key)
                : nullptr;
        if (node == nullptr) return std::max(0.0, t - 0.5 * res);
        if (tree.isNodeOccupied(node)) return unknown_end_m;  // blocked: beyond does not count
      }
    }
    t_in = t_out;
    // Beyond the box every cell reads not free, and the fine tree is sampled.
    (void)walk.advance();
  }
  return unknown_end_m;
}

// Branch-and-bound over the occupied branches (inner nodes hold the max of
// their children, so a non-occupied inner node has no occupied leaf below).
struct SectorSearch {
  const octomap::OcTree* tree;
  Eigen::Vector3d o;  // map frame
  double res;
  double range;
  double band_tan;
  std::array<float, kSectorCount>* best;
  // Where each sector's best came from, for the next query's seeds (null:
  // not recorded).
  std::array<SectorSeed, kSectorCount>* seeds = nullptr;

  static int sector_of(double az) {
    int s = static_cast<int>(std::floor(az / kSectorRad));
    s %= static_cast<int>(kSectorCount);
    return s < 0 ? s + static_cast<int>(kSectorCount) : s;
  }
  // Sectors the box's footprint covers: [first, first + count) mod 72.
  void sector_span(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, int& first, int& count) const {
    const double x0 = lo.x() - o.x(), x1 = hi.x() - o.x(), y0 = lo.y() - o.y(), y1 = hi.y() - o.y();
    if (x0 <= 0 && x1 >= 0 && y0 <= 0 && y1 >= 0) {
      first = 0;
      count = static_cast<int>(kSectorCount);
      return;
    }
    // The footprint's angular extent runs counter-clockwise from one corner
    // to another; which two follows from where the box lies around the
    // origin (its corners' angles are never computed for the other two).
    double xs = x0, ys = y0, xe = x0, ye = y1;  // right of the origin, across the +x axis
    if (x0 > 0) {
      if (y0 > 0) xs = x1, ys = y0, xe = x0, ye = y1;
      else if (y1 < 0) xs = x0, ys = y0, xe = x1, ye = y1;
    } else if (x1 < 0) {
      if (y0 > 0) xs = x1, ys = y1, xe = x0, ye = y0;
      else if (y1 < 0) xs = x0, ys = y1, xe = x1, ye = y0;
      else xs = x1, ys = y1, xe = x1, ye = y0;  // across the -x axis
    } else if (y0 > 0) {
      xs = x1, ys = y0, xe = x0, ye = y0;  // across the +y axis
    } else {
      xs = x0, ys = y1, xe = x1, ye = y1;  // across the -y axis
    }
    first = sector_of(fast_atan2(ys, xs) - kFastAtanPadRad);
    const int last = sector_of(fast_atan2(ye, xe) + kFastAtanPadRad);
    count = (last - first + static_cast<int>(kSectorCount)) % static_cast<int>(kSectorCount) + 1;
  }
  // The box's sectors, or false if it is outside every sector's vertical band
  // (taken at the box's farthest horizontal distance: conservative).
  bool sectors_of(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, int& first, int& count) const {
    const double hx = std::max(std::abs(lo.x() - o.x()), std::abs(hi.x() - o.x()));
    const double hy = std::max(std::abs(lo.y() - o.y()), std::abs(hi.y() - o.y()));
    const double band = kSectorHalfHeightM + std::sqrt(hx * hx + hy * hy) * band_tan;
    if (lo.z() - o.z() > band || hi.z() - o.z() < -band) return false;
    sector_span(lo, hi, first, count);
    return true;
  }
  // Sectors [first, first + count) have an occupied voxel at dist: the
  // tree's leaf at (k0, span) when recording seeds.
  void mark(int first, int count, double dist, const std::array<unsigned, 3>& k0 = {}, unsigned span = 0) {
    const auto d = static_cast<float>(dist);
    for (int k = 0; k < count; ++k) {
      const auto s = static_cast<std::size_t>((first + k) % static_cast<int>(kSectorCount));
      float& b = (*best)[s];
      if (!(d < b)) continue;
      b = d;
      if (seeds != nullptr) (*seeds)[s] = {k0, span};
    }
  }
  // An occupied voxel [lo, hi) at distance dist from the origin.
  void add_voxel(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double dist) {
    int first = 0;
    int count = 0;
    if (dist < range && sectors_of(lo, hi, first, count)) mark(first, count, dist);
  }
  // The leaf at (k0, span) marked as visit() marks it, with the same
  // arithmetic (its box for the distance built from its parent's corner, as
  // the parent's child loop builds it; its sectors from its own corner), so
  // that a seed gives the very floats the search would.
  void seed(const std::array<unsigned, 3>& k0, unsigned span) {
    const unsigned parent_span = 2 * span;
    Eigen::Vector3d plo, clo, lo;
    for (int i = 0; i < 3; ++i) {
      const unsigned kp = k0[static_cast<std::size_t>(i)] & ~(parent_span - 1);
      plo(i) = (static_cast<double>(kp) - kKeyCentre) * res;
      clo(i) = plo(i) + (k0[static_cast<std::size_t>(i)] != kp ? span * res : 0.0);
      lo(i) = (static_cast<double>(k0[static_cast<std::size_t>(i)]) - kKeyCentre) * res;
    }
    const Eigen::Vector3d chi = clo + Eigen::Vector3d::Constant(span * res);
    const double dist = (o - o.cwiseMax(clo).cwiseMin(chi)).norm();
    if (dist >= range) return;
    const Eigen::Vector3d hi = lo + Eigen::Vector3d::Constant(span * res);
    int first = 0;
    int count = 0;
    if (sectors_of(lo, hi, first, count)) mark(first, count, dist, k0, span);
  }
  void visit(const octomap::OcTreeNode* node, const std::array<unsigned, 3>& k0, unsigned span, double dist) {
    if (node->getLogOdds() <= tree->getOccupancyThresLog()) return;  // no occupied leaf below
    Eigen::Vector3d lo;
    for (int i = 0; i < 3; ++i) lo(i) = (static_cast<double>(k0[i]) - kKeyCentre) * res;
    const Eigen::Vector3d hi = lo + Eigen::Vector3d::Constant(span * res);
    int first = 0;
    int count = 0;
    if (!sectors_of(lo, hi, first, count)) return;
    float worst = 0;
    for (int k = 0; k < count; ++k) worst = std::max(worst, (*best)[(first + k) % kSectorCount]);
    if (dist >= worst) return;
    if (!tree->nodeHasChildren(node)) {
      mark(first, count, dist, k0, span);
      return;
    }
    const unsigned half = span / 2;
    std::array<std::pair<double, unsigned>, 8> order{};
    std::size_t n = 0;
    for (unsigned i = 0; i < 8; ++i) {
      if (!tree->nodeChildExists(node, i)) continue;
      if (tree->getNodeChild(node, i)->getLogOdds() <= tree->getOccupancyThresLog()) continue;  // visit() would return at once
      Eigen::Vector3d clo;
      for (int ax = 0; ax < 3; ++ax) clo(ax) = lo(ax) + (((i >> ax) & 1u) ? half * res : 0.0);
      const Eigen::Vector3d chi = clo + Eigen::Vector3d::Constant(half * res);
      const double d = (o - o.cwiseMax(clo).cwiseMin(chi)).norm();
      if (d >= range) continue;
      order[n++] = {d, i};
    }
    for (std::size_t i = 1; i < n; ++i)
      for (std::size_t j = i; j > 0 && order[j - 1].first > order[j].first; --j) std::swap(order[j - 1], order[j]);
    for (std::size_t k = 0; k < n; ++k) {
      const unsigned i = order[k].second;
      const std::array<unsigned, 3> c = {k0[0] + ((i & 1u) ? half : 0), k0[1] + ((i & 2u) ? half : 0), k0[2] + ((i & 4u) ? half : 0)};
      visit(tree->getNodeChild(node, i), c, half, order[k].first);
    }
  }
};

// The leaf of the tree at (k0, span), if it is one now (not split, merged or
// deleted since) and occupied; else null.
const octomap::OcTreeNode* occupied_leaf_at(const detail::MapTree& tree, const std::array<unsigned, 3>& k0, unsigned span) {
  const octomap::OcTreeNode* n = tree.getRoot();
  if (n == nullptr || span == 0 || span >= (1u << kTreeDepth) || !std::has_single_bit(span)) return nullptr;
  const auto depth = static_cast<unsigned>(kTreeDepth - std::countr_zero(span));
  const octomap::OcTreeKey key(static_cast<octomap::key_type>(k0[0]), static_cast<octomap::key_type>(k0[1]),
                               static_cast<octomap::key_type>(k0[2]));
  for (unsigned d = 0; d < depth && n != nullptr; ++d) {
    octomap::OcTreeNode* found = nullptr;
    n = detail::MapTree::child_on_path(const_cast<octomap::OcTreeNode*>(n), key, d, found);
  }
  if (n == nullptr || tree.nodeHasChildren(n) || n->getLogOdds() <= tree.getOccupancyThresLog()) return nullptr;
  return n;
}
}  // namespace

void LocalMap::sector_distances(const Eigen::Vector3d& origin_m, double max_range_m, SectorDistances& out) const {
  const auto range = static_cast<float>(max_range_m);
  out.occupied_m.fill(range);
  out.unknown_m.fill(range);
  if (!anchored_) {
    out.unknown_m.fill(0.0f);
    return;
  }
  const Eigen::Vector3d o = origin_m - anchor_;
  const Eigen::Vector3d lo_w = window_min() - anchor_;
  const Eigen::Vector3d hi_w = window_max() - anchor_;

  // Occupied: every occupied leaf overlapping a sector's volume, once. The
  // leaves that were nearest in the last query, where still occupied leaves,
  // go first: the vehicle has moved a few cm, so they are near-best bounds
  // and the branch-and-bound prunes more from the start (0.77 of the
  // unseeded CPU on the smoke replay: sectors with nothing in range still
  // search their whole band). The result is the same (a seed is one of the
  // leaves the search takes the minimum over).
  if (const octomap::OcTreeNode* root = tree_->getRoot()) {
    SectorSearch search{tree_.get(), o, config_.resolution_m, max_range_m, std::tan(kSectorElevationRad), &out.occupied_m};
    search.seeds = &sector_seeds_;
    last_seeds_applied_ = 0;
    for (std::size_t s = 0; s < kSectorCount; ++s) {
      const SectorSeed seed = sector_seeds_[s];
      if (seed.span == 0 || occupied_leaf_at(*tree_, seed.k0, seed.span) == nullptr) continue;
      search.seed(seed.k0, seed.span);
      ++last_seeds_applied_;
    }
    search.visit(root, {0, 0, 0}, 1u << kTreeDepth, 0.0);
  }

  // Unknown: edge and centre rays marched over the coarse map, to the window.
  const double res = config_.resolution_m;
  for (std::size_t e = 0; e < 2 * kSectorCount; ++e) {
    const double az = 0.5 * static_cast<double>(e) * kSectorRad;  // even e: an edge, odd: a centre
    for (const double el : kUnknownRayElevationsRad) {
      const Eigen::Vector3d d(std::cos(el) * std::cos(az), std::cos(el) * std::sin(az), std::sin(el));
      const double t_end = window_exit(o, d, lo_w, hi_w, max_range_m);  // outside is unknown
      const double unknown = march_unknown(*tree_, coarse_, res, o, d, t_end, t_end);
      const auto u = static_cast<float>(unknown);
      // Edge ray e/2 bounds sectors e/2 - 1 and e/2; a centre ray its own sector.
      const std::size_t s = e / 2;
      out.unknown_m[s] = std::min(out.unknown_m[s], u);
      if (e % 2 == 0) {
        const std::size_t prev = (s + kSectorCount - 1) % kSectorCount;
        out.unknown_m[prev] = std::min(out.unknown_m[prev], u);
      }
    }
  }
}

}  // namespace rivermap::velocity_limits

namespace rivermap::velocity_limits {

namespace {
// Branch-and-bound over the occupied branches for the nearest occupied voxel
// in the cone above (up) or below the origin (see VerticalDistances).
struct ConeSearch {
  const octomap::OcTree* tree;
  Eigen::Vector3d o;  // map frame
  double res;
  double range;
  double cot_half;  // 1 / tan(cone half angle)
  bool up;
  float best;

  bool overlaps(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) const {
    const double hx = std::max({lo.x() - o.x(), o.x() - hi.x(), 0.0});
    const double hy = std::max({lo.y() - o.y(), o.y() - hi.y(), 0.0});
    const double h = std::hypot(hx, hy);  // nearest horizontal distance of the footprint
    const double dz = up ? hi.z() - o.z() : o.z() - lo.z();
    return dz >= 0 && dz >= h * cot_half;
  }
  void add_voxel(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, double dist) {
    if (dist < range && dist < best && overlaps(lo, hi)) best = static_cast<float>(dist);
  }
  void visit(const octomap::OcTreeNode* node, const std::array<unsigned, 3>& k0, unsigned span, double dist) {
    if (node->getLogOdds() <= tree->getOccupancyThresLog()) return;
    if (dist >= best) return;
    Eigen::Vector3d lo;
    for (int i = 0; i < 3; ++i) lo(i) = (static_cast<double>(k0[i]) - kKeyCentre) * res;
    const Eigen::Vector3d hi = lo + Eigen::Vector3d::Constant(span * res);
    if (!overlaps(lo, hi)) return;
    if (!tree->nodeHasChildren(node)) {
      best = std::min(best, static_cast<float>(dist));
      return;
    }
    const unsigned half = span / 2;
    std::array<std::pair<double, unsigned>, 8> order{};
    std::size_t n = 0;
    for (unsigned i = 0; i < 8; ++i) {
      if (!tree->nodeChildExists(node, i)) continue;
      if (tree->getNodeChild(node, i)->getLogOdds() <= tree->getOccupancyThresLog()) continue;  // visit() would return at once
      Eigen::Vector3d clo;
      for (int ax = 0; ax < 3; ++ax) clo(ax) = lo(ax) + (((i >> ax) & 1u) ? half * res : 0.0);
      const Eigen::Vector3d chi = clo + Eigen::Vector3d::Constant(half * res);
      const double d = (o - o.cwiseMax(clo).cwiseMin(chi)).norm();
      if (d >= range) continue;
      order[n++] = {d, i};
    }
    for (std::size_t i = 1; i < n; ++i)
      for (std::size_t j = i; j > 0 && order[j - 1].first > order[j].first; --j) std::swap(order[j - 1], order[j]);
    for (std::size_t k = 0; k < n; ++k) {
      const unsigned i = order[k].second;
      const std::array<unsigned, 3> c = {k0[0] + ((i & 1u) ? half : 0), k0[1] + ((i & 2u) ? half : 0), k0[2] + ((i & 4u) ? half : 0)};
      visit(tree->getNodeChild(node, i), c, half, order[k].first);
    }
  }
};

}  // namespace

void LocalMap::vertical_distances(const Eigen::Vector3d& origin_m, double max_range_m, double cone_half_angle_rad,
                                  double floor_z_m, VerticalDistances& out) const {
  const auto range = static_cast<float>(max_range_m);
  out = VerticalDistances{range, range, range, range};
  if (!anchored_) {
    out.up_unknown_m = out.down_unknown_m = 0.0f;
    return;
  }
  const Eigen::Vector3d o = origin_m - anchor_;
  const double cot_half = 1.0 / std::tan(cone_half_angle_rad);
  if (const octomap::OcTreeNode* root = tree_->getRoot()) {
    for (const bool up : {true, false}) {
      ConeSearch search{tree_.get(), o, config_.resolution_m, max_range_m, cot_half, up, range};
      search.visit(root, {0, 0, 0}, 1u << kTreeDepth, 0.0);
      (up ? out.up_occupied_m : out.down_occupied_m) = search.best;
    }
  }
  const Eigen::Vector3d lo_w = window_min() - anchor_;
  const Eigen::Vector3d hi_w = window_max() - anchor_;
  const double floor_map_z = floor_z_m - anchor_.z();
  for (const bool up : {true, false}) {
    float& best = up ? out.up_unknown_m : out.down_unknown_m;
    for (int ring = 0; ring <= kConeRings; ++ring) {
      const double polar = cone_half_angle_rad * ring / kConeRings;
      for (int k = 0; k < (ring == 0 ? 1 : kConeRingRays); ++k) {
        const double az = 2 * M_PI * k / kConeRingRays;
        const Eigen::Vector3d d(std::sin(polar) * std::cos(az), std::sin(polar) * std::sin(az), (up ? 1 : -1) * std::cos(polar));
        const double t_window = window_exit(o, d, lo_w, hi_w, max_range_m);
        double t_stop = t_window;
        double unknown_end = t_window;  // the window edge (or the range) is unknown
        if (!up && o.z() > floor_map_z) {
          const double t_floor = (o.z() - floor_map_z) / -d.z();
          if (t_floor < t_stop) t_stop = t_floor, unknown_end = max_range_m;  // the water: not unknown
        } else if (!up) {
          t_stop = 0, unknown_end = max_range_m;  // at or below the floor: nothing below counts
        }
        const double u = march_unknown(*tree_, coarse_, config_.resolution_m, o, d, t_stop, unknown_end);
        best = std::min(best, static_cast<float>(u));
      }
    }
  }
}

void LocalMap::add_pending_returns(const Eigen::Vector3d& scan_origin_m, std::span<const MapPoint> points,
                                   const Eigen::Vector3d& origin_m, double max_range_m, double cone_half_angle_rad,
                                   SectorDistances& sectors, VerticalDistances& vertical) const {
  if (!anchored_) return;  // no map yet: the unknown distances are 0 anyway
  const Eigen::Vector3d o = origin_m - anchor_;
  const double res = config_.resolution_m;
  const double max_range_sq = config_.max_range_m * config_.max_range_m;
  SectorSearch sector{tree_.get(), o, res, max_range_m, std::tan(kSectorElevationRad), &sectors.occupied_m};
  const double cot_half = 1.0 / std::tan(cone_half_angle_rad);
  ConeSearch up{tree_.get(), o, res, max_range_m, cot_half, true, vertical.up_occupied_m};
  ConeSearch down{tree_.get(), o, res, max_range_m, cot_half, false, vertical.down_occupied_m};
  for (const MapPoint& mp : points) {
    // The returns insert_scan() will mark occupied (its range rule; the window
    // is not applied: a return beyond it is no less an obstacle).
    if (mp.kind != PointKind::kReturn) continue;
    const Eigen::Vector3d p(mp.x_m, mp.y_m, mp.z_m);
    if ((p - scan_origin_m).squaredNorm() > max_range_sq) continue;
    octomap::OcTreeKey key;
    if (!tree_->coordToKeyChecked(to_map(p), key)) continue;
    Eigen::Vector3d lo;
    for (int i = 0; i < 3; ++i) lo(i) = (static_cast<double>(key[i]) - kKeyCentre) * res;
    const Eigen::Vector3d hi = lo + Eigen::Vector3d::Constant(res);
    const double dist = (o - o.cwiseMax(lo).cwiseMin(hi)).norm();
    sector.add_voxel(lo, hi, dist);
    up.add_voxel(lo, hi, dist);
    down.add_voxel(lo, hi, dist);
  }
  vertical.up_occupied_m = up.best;
  vertical.down_occupied_m = down.best;
}

}  // namespace rivermap::velocity_limits
