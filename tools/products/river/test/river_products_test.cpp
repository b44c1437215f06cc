// River products on hand-made tiles: widths of a straight river, unobserved
// banks, the files (GeoJSON parsed back, the world file by hand, PNG colours),
// atomic writing, and reading the latest tiles from an MCAP.
#include "tools/products/river/river_products.hpp"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <opencv2/imgcodecs.hpp>
#include <sstream>

#include "platform/record/recording.hpp"

namespace rivermap::products {
namespace {

namespace fs = std::filesystem;

constexpr double kRes_m = 0.5;
constexpr int kTileCells = 64;                  // 32 m tiles
constexpr double kScale = 4.0 / 127.0;          // the module's default log_odds_scale
constexpr int kSteps = 60;                      // |log-odds| = 60 steps = 1.89
constexpr std::uint8_t kRiver = 128 + kSteps, kShore = 128 - kSteps, kUnobserved = 0;

// Tiles over east [0, 128) x north [-32, 32) filled by value(e, n) at cell centres.
std::vector<RiverTile> make_tiles(const std::function<std::uint8_t(double, double)>& value) {
  std::vector<RiverTile> tiles;
  for (int tn = -1; tn <= 0; ++tn) {
    for (int te = 0; te < 4; ++te) {
      RiverTile t;
      t.tile_east = te, t.tile_north = tn;
      t.resolution_m = kRes_m;
      t.size_cells = kTileCells;
      t.log_odds_scale = kScale;
      t.origin_east_m = te * kTileCells * kRes_m;
      t.origin_north_m = tn * kTileCells * kRes_m;
      t.cells.resize(kTileCells * kTileCells);
      for (int y = 0; y < kTileCells; ++y)
        for (int x = 0; x < kTileCells; ++x)
          t.cells[static_cast<std::size_t>(y * kTileCells + x)] =
              value(t.origin_east_m + (x + 0.5) * kRes_m, t.origin_north_m + (y + 0.5) * kRes_m);
      tiles.push_back(std::move(t));
    }
  }
  return tiles;
}

// A straight river along east, 20 m wide (|north| < 10), seen over east [4, 124] and |north| < 20.
std::uint8_t straight(double e, double n) {
  if (e < 4.0 || e > 124.0 || std::fabs(n) > 20.0) return kUnobserved;
  return std::fabs(n) < 10.0 ? kRiver : kShore;
}

TEST(RiverWidth, StraightRiverIsTwentyMetresAtEveryStation) {
  Result<RiverGrid> g = mosaic(make_tiles(straight));
  ASSERT_TRUE(g.is_ok()) << g.status().to_string();
  const CenterlineResult c = measure_width(*g, RiverProductsOptions{});
  ASSERT_GE(c.stations.size(), 16u);  // 120 m minus the trimmed ends, every 5 m
  // Per bank: res^2 / 12 + res^2 (2 (1 - sigmoid(1.89))); both banks.
  const double q = 1.0 - 1.0 / (1.0 + std::exp(-kSteps * kScale));
  const double sigma = std::sqrt(2.0 * (kRes_m * kRes_m / 12.0 + kRes_m * kRes_m * 2.0 * q));
  for (const WidthStation& w : c.stations) {
    ASSERT_TRUE(w.width_m) << "station " << w.station_m;
    EXPECT_NEAR(*w.width_m, 20.0, kRes_m) << "station " << w.station_m;
    EXPECT_NEAR(w.width_sigma_m, sigma, 1e-6);
    EXPECT_NEAR(w.north_m, 0.0, kRes_m);
  }
  EXPECT_NEAR(c.stations[1].station_m - c.stations[0].station_m, 5.0, 1e-9);
  EXPECT_LT(c.course_m.front()[0], c.course_m.back()[0]);  // from the west end
  std::printf("straight river: %zu stations, width %.3f m, sigma %.3f m\n", c.stations.size(), *c.stations[3].width_m,
              c.stations[3].width_sigma_m);
  // The pose sigma adds to each bank.
  RiverProductsOptions o;
  o.pose_sigma_m = 0.5;
  const CenterlineResult cp = measure_width(*g, o);
  EXPECT_NEAR(cp.stations[0].width_sigma_m, std::sqrt(sigma * sigma + 2 * 0.25), 1e-6);
}

TEST(RiverWidth, ABankOutsideTheObservedAreaIsUnobserved) {
  // North bank seen only for east < 60; beyond, the map ends at north 5 (inside the river).
  const auto one_bank = [](double e, double n) -> std::uint8_t {
    if (e >= 60.0 && n > 5.0) return kUnobserved;
    return straight(e, n);
  };
  Result<RiverGrid> g = mosaic(make_tiles(one_bank));
  ASSERT_TRUE(g.is_ok());
  const CenterlineResult c = measure_width(*g, RiverProductsOptions{});
  ASSERT_FALSE(c.stations.empty());
  std::size_t seen = 0, unseen = 0;
  for (const WidthStation& w : c.stations) {
    if (w.east_m > 64.0) {
      EXPECT_FALSE(w.width_m) << "east " << w.east_m;  // its north bank was never observed
    }
    if (w.east_m < 50.0 && w.width_m) {
      EXPECT_NEAR(*w.width_m, 20.0, kRes_m);
    }
    (w.width_m ? seen : unseen)++;
  }
  std::printf("one bank unobserved: %zu stations with a width, %zu unobserved\n", seen, unseen);
  EXPECT_GT(seen, 0u);
  EXPECT_GT(unseen, 0u);
}

// A minimal JSON syntax checker (RFC 8259 values), for the GeoJSON files.
class JsonCheck {
 public:
  explicit JsonCheck(const std::string& s) : s_(s) {}
  bool ok() {
    ws();
    if (!value()) return false;
    ws();
    return i_ == s_.size();
  }

 private:
  void ws() {
    while (i_ < s_.size() && std::isspace(static_cast<unsigned char>(s_[i_]))) ++i_;
  }
  bool lit(const char* w) {
    const std::size_t n = std::strlen(w);
    if (s_.compare(i_, n, w) != 0) return false;
    i_ += n;
    return true;
  }
  bool string() {
    if (s_[i_] != '"') return false;
    for (++i_; i_ < s_.size(); ++i_) {
      if (s_[i_] == '\\') {
        ++i_;
      } else if (s_[i_] == '"') {
        ++i_;
        return true;
      } else if (static_cast<unsigned char>(s_[i_]) < 0x20) {
        return false;
      }
    }
    return false;
  }
  bool number() {
    const char* b = s_.c_str() + i_;
    char* e = nullptr;
    std::strtod(b, &e);
    if (e == b || *b == '+' || *b == '.' || !std::isfinite(std::strtod(b, nullptr))) return false;
    i_ += static_cast<std::size_t>(e - b);
    return true;
  }
  bool value() {
    if (i_ >= s_.size()) return false;
    const char c = s_[i_];
    if (c == '{') {
      ++i_;
      ws();
      if (s_[i_] == '}') return ++i_, true;
      while (true) {
        ws();
        if (!string()) return false;
        ws();
        if (s_[i_++] != ':') return false;
        ws();
        if (!value()) return false;
        ws();
        if (s_[i_] == ',') {
          ++i_;
          continue;
        }
        return s_[i_++] == '}';
      }
    }
    if (c == '[') {
      ++i_;
      ws();
      if (s_[i_] == ']') return ++i_, true;
      while (true) {
        ws();
        if (!value()) return false;
        ws();
        if (s_[i_] == ',') {
          ++i_;
          continue;
        }
        return s_[i_++] == ']';
      }
    }
    if (c == '"') return string();
    if (lit("true") || lit("false") || lit("null")) return true;
    return number();
  }
  const std::string& s_;
  std::size_t i_ = 0;
};

std::string slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

class ProductsDir : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("river_products_" + std::to_string(::getpid()) + "_" +
                                        ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::permissions(dir_, fs::perms::owner_all, ec);
    fs::remove_all(dir_, ec);
  }
  fs::path dir_;
};

TEST_F(ProductsDir, WritesEveryFileAndTheyParse) {
  RiverProductsInput in;
  in.tiles = make_tiles(straight);
  Result<RiverProductsSummary> s = write_river_products(in, dir_.string());
  ASSERT_TRUE(s.is_ok()) << s.status().to_string();
  EXPECT_EQ(s->files.size(), 6u);
  for (const char* f : {"river_map.png", "river_map.pgw", "river_map.geojson", "river_width.csv", "centerline.geojson",
                        "width.png"}) {
    EXPECT_TRUE(fs::exists(dir_ / f)) << f;
  }
  std::size_t entries = 0;
  for (const auto& e : fs::directory_iterator(dir_)) entries += e.is_regular_file() ? 1 : 0;
  EXPECT_EQ(entries, 6u);  // no temporaries left
  EXPECT_EQ(s->river_cells, 240u * 40u);  // 120 m x 20 m at 0.5 m
  std::printf("products: %zu river, %zu shore cells, course %.1f m, %zu stations (%zu unobserved)\n", s->river_cells,
              s->shore_cells, s->course_length_m, s->stations, s->stations_unobserved);
  for (const char* f : {"river_map.geojson", "centerline.geojson"}) {
    const std::string text = slurp((dir_ / f).string());
    EXPECT_TRUE(JsonCheck(text).ok()) << f;
    EXPECT_NE(text.find(R"("crs":"local")"), std::string::npos) << f;
  }
  const std::string map = slurp((dir_ / "river_map.geojson").string());
  EXPECT_NE(map.find(R"("type":"Polygon")"), std::string::npos);
  EXPECT_NE(map.find(R"("type":"MultiLineString")"), std::string::npos);
  // CSV: the header eval reads, one row per station.
  const std::string csv = slurp((dir_ / "river_width.csv").string());
  EXPECT_EQ(csv.rfind("station_m,width_m,width_sigma_m,east_m,north_m\n", 0), 0u);
  EXPECT_EQ(static_cast<std::size_t>(std::count(csv.begin(), csv.end(), '\n')), s->stations + 1);
  // PNG colours at known cells (north up; the grid has one empty cell of padding).
  const cv::Mat img = cv::imread((dir_ / "river_map.png").string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 240 + 2);
  EXPECT_EQ(img.rows, 80 + 2);
  const auto pixel = [&](double e, double n) {
    const int x = static_cast<int>(std::floor((e - 3.5) / kRes_m)), y = static_cast<int>(std::floor((20.5 - n) / kRes_m));
    return img.at<cv::Vec3b>(y, x);
  };
  EXPECT_GT(pixel(50, 0)[0], pixel(50, 0)[2]);     // river: blue
  EXPECT_GT(pixel(50, 15)[2], pixel(50, 15)[0]);   // shore: red
  const cv::Vec3b pad = img.at<cv::Vec3b>(0, 0);   // unobserved: light green
  EXPECT_GT(pad[1], pad[0]);
  EXPECT_GT(pad[1], pad[2]);
  EXPECT_GT(pad[1], 200);
  // Python's json, when it is there.
  if (std::system("python3 -c 'import json' >/dev/null 2>&1") == 0) {
    for (const char* f : {"river_map.geojson", "centerline.geojson"}) {
      const std::string cmd = "python3 -c 'import json,sys; json.load(open(sys.argv[1]))' " + (dir_ / f).string();
      EXPECT_EQ(std::system(cmd.c_str()), 0) << f;
    }
  }
}

TEST_F(ProductsDir, WorldFileByHand) {
  RiverProductsInput in;
  in.tiles = make_tiles(straight);
  ASSERT_TRUE(write_river_products(in, dir_.string()).is_ok());
  std::istringstream pgw(slurp((dir_ / "river_map.pgw").string()));
  double v[6];
  for (double& x : v) ASSERT_TRUE(pgw >> x);
  // Observed cells span east [4, 124], north [-20, 20]; one padding cell each side:
  // the upper-left pixel is the cell east [3.5, 4], north [20, 20.5], centre (3.75, 20.25).
  EXPECT_DOUBLE_EQ(v[0], 0.5);
  EXPECT_DOUBLE_EQ(v[1], 0.0);
  EXPECT_DOUBLE_EQ(v[2], 0.0);
  EXPECT_DOUBLE_EQ(v[3], -0.5);
  EXPECT_DOUBLE_EQ(v[4], 3.75);
  EXPECT_DOUBLE_EQ(v[5], 20.25);
}

TEST_F(ProductsDir, AnchorGivesWgs84) {
  RiverProductsInput in;
  in.tiles = make_tiles(straight);
  in.anchor = GeoAnchor{.latitude_deg = 40.4433, .longitude_deg = -79.9436, .altitude_m = 220.0};
  ASSERT_TRUE(write_river_products(in, dir_.string()).is_ok());
  const std::string text = slurp((dir_ / "centerline.geojson").string());
  EXPECT_TRUE(JsonCheck(text).ok());
  EXPECT_NE(text.find(R"("crs":"WGS84")"), std::string::npos);
  EXPECT_NE(text.find("[-79.94"), std::string::npos);
  // 1 km north is 1000 / R rad of latitude; 1 km east 1000 / (R cos lat) of longitude.
  const auto ll = enu_to_lon_lat(*in.anchor, 1000.0, 1000.0);
  EXPECT_NEAR(ll[1] - 40.4433, 1000.0 / 6378137.0 * 180.0 / M_PI, 1e-12);
  EXPECT_NEAR(ll[0] + 79.9436, 1000.0 / (6378137.0 * std::cos(40.4433 * M_PI / 180.0)) * 180.0 / M_PI, 1e-12);
}

TEST_F(ProductsDir, UnwritableDirectoryIsAnErrorAndLeavesNoFile) {
  RiverProductsInput in;
  in.tiles = make_tiles(straight);
  // The "directory" is a regular file: nothing can be created under it (also as root).
  { std::ofstream(dir_.string()) << "x"; }
  Result<RiverProductsSummary> s = write_river_products(in, dir_.string());
  EXPECT_FALSE(s.is_ok());
  EXPECT_EQ(s.status().code(), ErrorCode::kIo);
  EXPECT_NE(s.status().message().find(dir_.string()), std::string::npos) << s.status().message();
  fs::remove(dir_);
  // A read-only directory (permissions do not bind root: then only the first case runs).
  fs::create_directories(dir_);
  fs::permissions(dir_, fs::perms::owner_read | fs::perms::owner_exec);
  if (::geteuid() != 0) {
    s = write_river_products(in, dir_.string());
    EXPECT_FALSE(s.is_ok());
    EXPECT_NE(s.status().message().find("river_map.png"), std::string::npos) << s.status().message();
    EXPECT_TRUE(fs::is_empty(dir_));
  }
  fs::permissions(dir_, fs::perms::owner_all);  // for the fixture's cleanup
}

TEST(RiverProducts, NoTilesOrNothingObservedIsAnError) {
  EXPECT_FALSE(mosaic({}).is_ok());
  EXPECT_FALSE(mosaic(make_tiles([](double, double) { return kUnobserved; })).is_ok());
}

TEST(RiverProducts, ReadsTheLatestVersionOfEveryTileFromMcap) {
  const std::string path = (fs::temp_directory_path() / ("river_tiles_" + std::to_string(::getpid()) + ".mcap")).string();
  {
    record::TopicWriter w;
    ASSERT_TRUE(w.open(path, mcap::WriterOptions{}).is_ok());
    msg::RiverMapTile t;
    t.resolution_m(0.5f);
    t.size_cells(8);
    t.log_odds_scale(static_cast<float>(kScale));
    const auto put = [&](std::int32_t te, std::uint64_t ts, std::uint8_t v) {
      t.tile_east(te);
      t.tile_north(0);
      t.origin_east_m(te * 4.0);
      t.origin_north_m(0.0);
      t.timestamp_sample(ts);
      t.timestamp(ts + 1);
      t.cells().assign(64, v);
      ASSERT_TRUE(w.write(msgs::topics::river_map_tile, t).is_ok());
    };
    put(0, 100, 130);
    put(1, 150, 140);
    put(0, 200, 200);  // the later version of tile 0
    ASSERT_TRUE(w.close().is_ok());
  }
  Result<std::vector<RiverTile>> tiles = read_latest_river_tiles(path);
  ASSERT_TRUE(tiles.is_ok()) << tiles.status().to_string();
  ASSERT_EQ(tiles->size(), 2u);
  EXPECT_EQ((*tiles)[0].tile_east, 0);
  EXPECT_EQ((*tiles)[0].t_ns, 200u);
  EXPECT_EQ((*tiles)[0].cells[5], 200);
  EXPECT_EQ((*tiles)[1].cells[5], 140);
  fs::remove(path);
  EXPECT_FALSE(read_latest_river_tiles(path).is_ok());
}

}  // namespace
}  // namespace rivermap::products

namespace rivermap::products {
namespace {

TEST_F(ProductsDir, MeanderingRiverWidthAlongTheCourse) {
  // Centerline n = 8 sin(2 pi e / 100), 16 m wide perpendicular to it (|distance| < 8 m).
  const auto meander = [](double e, double n) -> std::uint8_t {
    if (e < 4.0 || e > 124.0 || std::fabs(n) > 30.0) return kUnobserved;
    double best = 1e9;
    for (double s = e - 20.0; s <= e + 20.0; s += 0.05) {
      const double c = 8.0 * std::sin(2.0 * M_PI * s / 100.0);
      best = std::min(best, std::hypot(e - s, n - c));
    }
    return best < 8.0 ? kRiver : kShore;
  };
  std::vector<RiverTile> tiles;
  for (int tn = -1; tn <= 0; ++tn)
    for (int te = 0; te < 4; ++te) {
      RiverTile t;
      t.tile_east = te, t.tile_north = tn, t.resolution_m = kRes_m, t.size_cells = kTileCells, t.log_odds_scale = kScale;
      t.origin_east_m = te * kTileCells * kRes_m, t.origin_north_m = tn * kTileCells * kRes_m;
      t.cells.resize(kTileCells * kTileCells);
      for (int y = 0; y < kTileCells; ++y)
        for (int x = 0; x < kTileCells; ++x)
          t.cells[static_cast<std::size_t>(y * kTileCells + x)] =
              meander(t.origin_east_m + (x + 0.5) * kRes_m, t.origin_north_m + (y + 0.5) * kRes_m);
      tiles.push_back(std::move(t));
    }
  Result<RiverGrid> g = mosaic(tiles);
  ASSERT_TRUE(g.is_ok());
  const CenterlineResult c = measure_width(*g, RiverProductsOptions{});
  ASSERT_GE(c.stations.size(), 20u);
  double worst = 0.0;
  for (const WidthStation& w : c.stations) {
    ASSERT_TRUE(w.width_m) << "station " << w.station_m;
    worst = std::max(worst, std::fabs(*w.width_m - 16.0));
    // On the true centerline within a cell or two.
    EXPECT_NEAR(w.north_m, 8.0 * std::sin(2.0 * M_PI * w.east_m / 100.0), 2 * kRes_m) << "station " << w.station_m;
  }
  std::printf("meander: %zu stations, worst width error %.3f m\n", c.stations.size(), worst);
  EXPECT_LE(worst, 2 * kRes_m);
  RiverProductsInput in;
  in.tiles = tiles;
  ASSERT_TRUE(write_river_products(in, dir_.string()).is_ok());
  if (const char* keep = std::getenv("RIVER_PRODUCTS_KEEP")) fs::copy(dir_, keep, fs::copy_options::recursive | fs::copy_options::overwrite_existing);
}

}  // namespace
}  // namespace rivermap::products
