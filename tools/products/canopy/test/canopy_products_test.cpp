// Canopy products on hand-made recordings: the PLY, the OctoMap read back,
// the CSV numbers, the merge of tile versions, the comparison with the truth
// worked by hand, atomic writes, and the offline recompute.
#include "tools/products/canopy/canopy_products.hpp"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <octomap/OcTree.h>

#include "modules/canopy_map/test/scene.hpp"
#include "platform/record/recording.hpp"

namespace rivermap::products {
namespace {

namespace fs = std::filesystem;
constexpr TimeNs kMs = kNsPerMs;

std::string read_all(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}

msg::CloudPoint point(float x, float y, float z, msg::PointKind k = msg::POINT_RETURN) {
  msg::CloudPoint p;
  p.x_m(x), p.y_m(y), p.z_m(z), p.kind(k);
  return p;
}

msg::CanopyMapTile empty_tile(std::int32_t te, std::int32_t tn) {
  msg::CanopyMapTile t;
  t.tile_east(te), t.tile_north(tn);
  t.resolution_m(0.5f), t.z_resolution_m(0.25f), t.size_cells(msg::CANOPY_TILE_SIZE_CELLS);
  t.origin_east_m(te * 16.0), t.origin_north_m(tn * 16.0);
  t.state().fill(msg::CANOPY_CELL_UNOBSERVED);
  t.canopy_top_m().fill(NAN), t.clearance_m().fill(NAN), t.corridor_m().fill(NAN);
  return t;
}

class CanopyProductsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("canopy_products_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    ASSERT_TRUE(writer_.open((dir_ / "outputs.mcap").string(), mcap::WriterOptions{}).is_ok());
  }
  void TearDown() override { fs::remove_all(dir_); }
  void write_cloud(const std::array<double, 3>& origin, const std::vector<msg::CloudPoint>& pts) {
    msg::PointCloud c;
    c.frame(msg::FRAME_WORLD_ENU);
    c.sensor_origin_m(origin);
    c.points(pts);
    c.timestamp_sample(t_);
    c.timestamp(t_ + 5 * kMs);
    t_ += 25 * kMs;
    ASSERT_TRUE(writer_.write(msgs::topics::registered_cloud, c).is_ok());
  }
  void write_tile(msg::CanopyMapTile t) {
    t.timestamp_sample(t_);
    t.timestamp(t_ + kMs);
    t_ += 25 * kMs;
    ASSERT_TRUE(writer_.write(msgs::topics::canopy_map_tile, t).is_ok());
  }
  Result<CanopyProductReport> run(const CanopyProductOptions& o = {}) {
    EXPECT_TRUE(writer_.close().is_ok());
    return write_canopy_products((dir_ / "outputs.mcap").string(), (dir_ / "products").string(), o);
  }
  fs::path dir_;
  record::TopicWriter writer_;
  TimeNs t_ = kNsPerSecond;
};

TEST_F(CanopyProductsTest, PlyHasItsHeaderAndOnePointPerVoxel) {
  // Three surfaces, one seen twice in the same 0.2 m voxel; water and no-return points never go in.
  write_cloud({0, 0, 2}, {point(5.01f, 0.01f, 2.01f), point(5.05f, 0.05f, 2.05f), point(0.1f, 5.1f, 3.1f),
                          point(3.0f, 3.0f, 0.0f, msg::POINT_WATER), point(0.0f, 0.0f, 30.0f, msg::POINT_NO_RETURN)});
  write_cloud({0, 0, 2}, {point(3.1f, 3.1f, 6.1f), point(NAN, 0.0f, 1.0f)});
  Result<CanopyProductReport> rep = run();
  ASSERT_TRUE(rep.is_ok()) << rep.status().to_string();
  EXPECT_EQ(rep->clouds, 2u);
  EXPECT_EQ(rep->return_points, 4u);
  EXPECT_EQ(rep->ply_points, 3u);
  const std::string ply = read_all(dir_ / "products" / "cloud.ply");
  const std::string end = "end_header\n";
  const std::size_t body = ply.find(end);
  ASSERT_NE(body, std::string::npos);
  const std::string header = ply.substr(0, body + end.size());
  EXPECT_EQ(header.rfind("ply\nformat binary_little_endian 1.0\n", 0), 0u) << header;
  EXPECT_NE(header.find("element vertex 3\n"), std::string::npos) << header;
  EXPECT_NE(header.find("property float x\nproperty float y\nproperty float z\nproperty uchar red\n"
                        "property uchar green\nproperty uchar blue\n"),
            std::string::npos);
  ASSERT_EQ(ply.size(), header.size() + 3 * 15);
  float xyz[3];
  std::memcpy(xyz, ply.data() + header.size(), sizeof xyz);
  EXPECT_FLOAT_EQ(xyz[0], 5.01f);
  EXPECT_FLOAT_EQ(xyz[1], 0.01f);
  EXPECT_FLOAT_EQ(xyz[2], 2.01f);
}

TEST_F(CanopyProductsTest, TheOctreeReadsBackWithTheOccupiedVoxels) {
  const std::vector<msg::CloudPoint> pts{point(5.1f, 0.1f, 2.1f), point(0.1f, 5.1f, 3.1f), point(3.1f, 3.1f, 6.1f),
                                         point(-4.1f, 0.1f, 0.0f, msg::POINT_WATER)};
  for (int k = 0; k < 3; ++k) write_cloud({0.05, 0.05, 2.05}, pts);
  Result<CanopyProductReport> rep = run();
  ASSERT_TRUE(rep.is_ok()) << rep.status().to_string();
  EXPECT_EQ(rep->octree_clouds, 3u);
  octomap::OcTree tree(0.1);
  ASSERT_TRUE(tree.readBinary((dir_ / "products" / "map.bt").string()));
  EXPECT_DOUBLE_EQ(tree.getResolution(), 0.2);
  std::size_t occupied = 0;
  for (auto it = tree.begin_leafs(), e = tree.end_leafs(); it != e; ++it) occupied += tree.isNodeOccupied(*it) ? 1 : 0;
  EXPECT_EQ(occupied, 3u);
  EXPECT_EQ(rep->octree_occupied_leaves, 3u);
  for (int i = 0; i < 3; ++i) {
    const octomap::OcTreeNode* n = tree.search(pts[i].x_m(), pts[i].y_m(), pts[i].z_m());
    ASSERT_NE(n, nullptr) << i;
    EXPECT_TRUE(tree.isNodeOccupied(n)) << i;
  }
  // Along a ray and at the water return: known free.
  const octomap::OcTreeNode* mid = tree.search(2.55, 0.05, 2.05);
  ASSERT_NE(mid, nullptr);
  EXPECT_FALSE(tree.isNodeOccupied(mid));
  const octomap::OcTreeNode* water = tree.search(-4.1, 0.1, 0.0);
  ASSERT_NE(water, nullptr);
  EXPECT_FALSE(tree.isNodeOccupied(water));
  EXPECT_EQ(tree.search(20.0, 20.0, 20.0), nullptr);  // never seen: unknown
}

TEST_F(CanopyProductsTest, TheCsvHoldsEveryCellOfTheTilesAndTheLaterVersionWinsWhereItObserved) {
  msg::CanopyMapTile a = empty_tile(0, 0);
  a.state()[0] = msg::CANOPY_CELL_OCCUPIED, a.canopy_top_m()[0] = 12.25f, a.clearance_m()[0] = 4.0f,
  a.corridor_m()[0] = 3.5f;
  a.state()[1] = msg::CANOPY_CELL_FREE, a.corridor_m()[1] = 11.0f;
  write_tile(a);
  // A later pass saw cell 2 only: cells 0 and 1 keep the first pass.
  msg::CanopyMapTile b = empty_tile(0, 0);
  b.state()[2] = msg::CANOPY_CELL_OCCUPIED, b.canopy_top_m()[2] = 8.0f, b.clearance_m()[2] = 8.0f,
  b.corridor_m()[2] = 0.0f;
  write_tile(b);
  write_tile(empty_tile(-1, 1));
  CanopyProductOptions o;
  o.write_cloud = o.write_octree = false;
  Result<CanopyProductReport> rep = run(o);
  ASSERT_TRUE(rep.is_ok()) << rep.status().to_string();
  EXPECT_EQ(rep->tile_messages, 3u);
  EXPECT_EQ(rep->tiles, 2u);
  EXPECT_FALSE(rep->recomputed);
  EXPECT_EQ(rep->cells_observed, 3u);
  EXPECT_EQ(rep->raster.width_cells, 64u);
  EXPECT_EQ(rep->raster.height_cells, 64u);
  EXPECT_DOUBLE_EQ(rep->raster.origin_east_m, -16.0);
  const std::vector<std::string> l = lines_of(read_all(dir_ / "products" / "canopy_height.csv"));
  ASSERT_EQ(l.size(), 1u + 2 * 1024);
  EXPECT_EQ(l[0], "east_m,north_m,canopy_top_m,clearance_m,corridor_m");
  // Rows of cells no tile covers are left out: the south half of the raster holds tile (0, 0) only.
  EXPECT_EQ(l[1], "0.250,0.250,12.250,4.000,3.500");
  EXPECT_EQ(l[2], "0.750,0.250,nan,nan,11.000");
  EXPECT_EQ(l[3], "1.250,0.250,8.000,8.000,0.000");
  EXPECT_EQ(l[4], "1.750,0.250,nan,nan,nan");
  EXPECT_EQ(l.back(), "-0.250,31.750,nan,nan,nan");
  EXPECT_TRUE(fs::exists(dir_ / "products" / "canopy_height.png"));
  EXPECT_TRUE(fs::exists(dir_ / "products" / "clearance.png"));
  EXPECT_FALSE(fs::exists(dir_ / "products" / "cloud.ply"));
}

TEST(CanopyMosaic, TilesFarApartAreRefusedNotAllocated) {
  CanopyMosaic m;
  m.add(empty_tile(0, 0));
  m.add(empty_tile(1, 1));
  EXPECT_EQ(m.raster_cells(), 4u * msg::CANOPY_TILE_SIZE_CELLS * msg::CANOPY_TILE_SIZE_CELLS);
  EXPECT_EQ(m.raster().width_cells, 2u * msg::CANOPY_TILE_SIZE_CELLS);
  m.add(empty_tile(-2'000'000'000, 2'000'000'000));  // a diverged pose: far beyond any mission
  EXPECT_GT(m.raster_cells(), CanopyMosaic::kMaxRasterCells);
  EXPECT_EQ(m.raster().width_cells, 0u);
}

TEST_F(CanopyProductsTest, AnUnwritableDirectoryIsAnErrorAndLeavesNoPartialFile) {
  write_cloud({0, 0, 2}, {point(5.0f, 0.0f, 2.0f)});
  ASSERT_TRUE(writer_.close().is_ok());
  // Under a regular file: cannot be created (also as root).
  { std::ofstream(dir_ / "plain") << "x"; }
  Result<CanopyProductReport> r =
      write_canopy_products((dir_ / "outputs.mcap").string(), (dir_ / "plain" / "products").string());
  ASSERT_FALSE(r.is_ok());
  EXPECT_NE(r.status().message().find("plain/products"), std::string::npos) << r.status().to_string();
  // A read-only directory (permissions do not bind root).
  if (::geteuid() != 0) {
    const fs::path ro = dir_ / "ro";
    fs::create_directories(ro);
    ::chmod(ro.c_str(), 0555);
    r = write_canopy_products((dir_ / "outputs.mcap").string(), ro.string());
    EXPECT_FALSE(r.is_ok());
    EXPECT_TRUE(fs::is_empty(ro));
    ::chmod(ro.c_str(), 0755);
  }
}

TEST_F(CanopyProductsTest, ARunWithoutCanopyTilesGetsThemFromItsClouds) {
  const canopy::test::Scene scene;
  for (double x = -2.0; x <= 2.0; x += 1.0) {
    const std::vector<canopy::GridPoint> pts = canopy::test::sweep(scene, {x, 0.0, 2.0});
    for (std::size_t i = 0; i < pts.size(); i += 1081) {
      std::vector<msg::CloudPoint> cloud;
      for (std::size_t k = i; k < std::min(pts.size(), i + 1081); ++k) {
        cloud.push_back(point(pts[k].x_m, pts[k].y_m, pts[k].z_m, static_cast<msg::PointKind>(pts[k].kind)));
      }
      write_cloud({x, 0.0, 2.0}, cloud);
    }
  }
  CanopyProductOptions o;
  o.octree_cloud_stride = 4;
  Result<CanopyProductReport> rep = run(o);
  ASSERT_TRUE(rep.is_ok()) << rep.status().to_string();
  EXPECT_TRUE(rep->recomputed);
  EXPECT_GT(rep->tiles, 0u);
  const CanopyRaster& r = rep->raster;
  const auto at = [&](double e, double n) {
    const auto x = static_cast<std::size_t>(std::floor((e - r.origin_east_m) / r.resolution_m));
    const auto y = static_cast<std::size_t>(std::floor((n - r.origin_north_m) / r.resolution_m));
    return y * r.width_cells + x;
  };
  EXPECT_NEAR(r.canopy_top_m[at(-3.25, 2.25)], 12.0, 0.25 + 1e-4);
  EXPECT_NEAR(r.clearance_m[at(5.25, 0.25)], 4.0, 0.25 + 1e-4);
  std::printf("recomputed: %zu tiles, %zu cells observed, %zu clouds, %zu PLY points, %zu octree leaves (%zu occupied)\n",
              rep->tiles, rep->cells_observed, rep->clouds, rep->ply_points, rep->octree_leaves,
              rep->octree_occupied_leaves);
  for (const char* f : {"canopy_height.csv", "canopy_height.png", "clearance.png", "cloud.ply", "map.bt"}) {
    EXPECT_TRUE(fs::exists(dir_ / "products" / f)) << f;
  }
}

}  // namespace
}  // namespace rivermap::products
