// The algorithm alone: synthetic images with a known answer, reflection
// geometry by hand, novelty on known Gaussians, lambda^k retention.
#include "modules/river_segmentation/segmenter.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <vector>

#include "tests/support/alloc_counter.hpp"

namespace rivermap::modules {
namespace {

constexpr int kW = 640, kH = 480;
constexpr int kHorizonRow = 200;  // synthetic horizon (level line)

// A level camera looking north: optical x = east, y = down, z = north.
WaterGeometry level_camera(double height_m) {
  WaterGeometry g;
  g.k << 300, 0, 319.5, 0, 300, 239.5, 0, 0, 1;
  g.r_world_cam << 1, 0, 0,  //
      0, 0, 1,               //
      0, -1, 0;
  g.height_m = height_m;
  return g;
}

// Hash noise in [0, 1).
double noise(int x, int y, int salt) {
  SplitMix r(static_cast<std::uint64_t>(x) * 73856093u ^ static_cast<std::uint64_t>(y) * 19349663u ^
             static_cast<std::uint64_t>(salt) * 83492791u);
  return r.uniform();
}

std::uint8_t clamp8(double v) { return static_cast<std::uint8_t>(std::clamp(v, 0.0, 255.0)); }

// Upper part: green, strongly textured foliage. Lower: blue-grey water with fine
// ripples, except a green bank (x < bank_x below the horizon) when bank_x > 0.
void synthetic(std::vector<std::uint8_t>& bgr, int bank_x, std::vector<std::uint8_t>* truth) {
  bgr.assign(3 * kW * kH, 0);
  if (truth) truth->assign(kW * kH, 0);
  for (int y = 0; y < kH; ++y) {
    for (int x = 0; x < kW; ++x) {
      std::uint8_t* p = &bgr[static_cast<std::size_t>(3 * (y * kW + x))];
      const bool water = y > kHorizonRow && x >= bank_x;
      if (water) {
        const double r = 8.0 * std::sin(0.9 * y + 0.3 * std::sin(0.05 * x)) + 6.0 * noise(x, y, 1);
        p[0] = clamp8(150 + r), p[1] = clamp8(130 + r), p[2] = clamp8(110 + r);
      } else {
        const double t = 70.0 * noise(x / 2, y / 2, 2);
        p[0] = clamp8(30 + 0.3 * t), p[1] = clamp8(90 + t), p[2] = clamp8(50 + 0.5 * t);
      }
      if (truth) (*truth)[static_cast<std::size_t>(y * kW + x)] = water ? 1 : 0;
    }
  }
}

// Per-pixel error of patch probabilities (nearest patch) against the truth, in %.
double pixel_error_pct(const RiverSegmenter& s, const std::vector<std::uint8_t>& truth) {
  const int ps = s.params().patch_px;
  std::size_t err = 0;
  for (int y = 0; y < kH; ++y) {
    for (int x = 0; x < kW; ++x) {
      const int c = std::min(y / ps, s.patches_y() - 1) * s.patches_x() + std::min(x / ps, s.patches_x() - 1);
      const bool river = y > kHorizonRow && s.patch_probability()[static_cast<std::size_t>(c)] >= 0.5f;
      err += river != (truth[static_cast<std::size_t>(y * kW + x)] != 0) ? 1u : 0u;
    }
  }
  return 100.0 * static_cast<double>(err) / (kW * kH);
}

const Eigen::Vector3d kLevelHorizon(0.0, -1.0, kHorizonRow);  // l . x < 0 below row 200

TEST(RiverSegmenter, SyntheticWaterBelowFoliageAboveIsSegmented) {
  RiverSegmenter s;
  SegmenterParams p;
  p.reflections = false;
  p.adaptive = false;
  ASSERT_TRUE(s.configure(p));
  std::vector<std::uint8_t> img, truth;
  synthetic(img, 0, &truth);
  SegmentStats st;
  ASSERT_TRUE(s.segment(img.data(), kLevelHorizon, level_camera(3.0), st));
  const double e = pixel_error_pct(s, truth);
  std::printf("synthetic, all water below: error %.2f%% (positives %d negatives %d)\n", e, st.positives, st.negatives);
  EXPECT_LE(e, 3.0);
  EXPECT_GT(st.positives, 100);
  EXPECT_GT(st.negatives, 100);
}

TEST(RiverSegmenter, BankBelowTheHorizonLooksLikeTheNonRiverModel) {
  RiverSegmenter s;
  SegmenterParams p;
  p.reflections = false;
  p.adaptive = false;
  ASSERT_TRUE(s.configure(p));
  std::vector<std::uint8_t> img, truth;
  synthetic(img, 160, &truth);  // a quarter of the lower part is bank
  SegmentStats st;
  ASSERT_TRUE(s.segment(img.data(), kLevelHorizon, level_camera(3.0), st));
  const double e = pixel_error_pct(s, truth);
  std::printf("synthetic, bank below the horizon: error %.2f%%\n", e);
  EXPECT_LE(e, 3.0);
}

TEST(RiverSegmenter, SteadyStateSegmentDoesNotAllocate) {
  RiverSegmenter s;
  SegmenterParams p;
  p.use_lbp = true;
  ASSERT_TRUE(s.configure(p));
  std::vector<std::uint8_t> img;
  synthetic(img, 100, nullptr);
  SegmentStats st;
  for (int i = 0; i < 3; ++i) s.segment(img.data(), kLevelHorizon, level_camera(3.0), st);
  test::AllocationScope scope;
  for (int i = 0; i < 5; ++i) s.segment(img.data(), kLevelHorizon, level_camera(3.0), st);
  EXPECT_EQ(scope.allocations(), 0u);
  EXPECT_GT(s.reservoir().size(), 0);
}

TEST(ReflectionGeometry, MirroredPointByHandLevelCamera) {
  const WaterGeometry g = level_camera(3.0);
  // Point 2 m east, 20 m north, 5 m above the water; camera at 3 m.
  // Camera frame: (2, -2, 20) -> (319.5 + 30, 239.5 - 30) = (349.5, 209.5).
  // Mirror (2, 20, -5): relative (2, 20, -8) -> camera (2, 8, 20) -> (349.5, 359.5).
  const double depth = std::sqrt(4.0 + 400.0 + 4.0);
  Eigen::Vector2d r;
  ASSERT_TRUE(reflection_pixel(g, 349.5, 209.5, depth, r));
  EXPECT_NEAR(r.x(), 349.5, 1e-9);
  EXPECT_NEAR(r.y(), 359.5, 1e-9);
  // Below the horizon: no reflection of a water pixel.
  EXPECT_FALSE(reflection_pixel(g, 349.5, 300.0, 10.0, r));
}

TEST(ReflectionGeometry, SearchSegmentContainsTheReflectionOfAPitchedRolledCamera) {
  WaterGeometry g = level_camera(4.0);
  // Pitch 8 deg down (about camera x), roll 3 deg (about camera z).
  const Eigen::Matrix3d pitch = Eigen::AngleAxisd(-8.0 * std::numbers::pi / 180, Eigen::Vector3d::UnitX()).toRotationMatrix();
  const Eigen::Matrix3d roll = Eigen::AngleAxisd(3.0 * std::numbers::pi / 180, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  g.r_world_cam = g.r_world_cam * pitch.transpose() * roll;
  const Eigen::Vector3d cam(0, 0, 4.0);
  const auto project = [&](const Eigen::Vector3d& pw) {
    const Eigen::Vector3d pc = g.r_world_cam.transpose() * (pw - cam);
    return Eigen::Vector2d((g.k * (pc / pc.z())).head<2>());
  };
  for (const Eigen::Vector3d& p : {Eigen::Vector3d(-3, 15, 6), Eigen::Vector3d(5, 40, 9), Eigen::Vector3d(1, 8, 4.5)}) {
    const Eigen::Vector2d uv = project(p);
    const Eigen::Vector2d truth = project(Eigen::Vector3d(p.x(), p.y(), -p.z()));
    Eigen::Vector2d r;
    ASSERT_TRUE(reflection_pixel(g, uv.x(), uv.y(), (p - cam).norm(), r));
    EXPECT_NEAR((r - truth).norm(), 0.0, 1e-6);
    Eigen::Vector2d a, b;
    ASSERT_TRUE(reflection_segment(g, uv.x(), uv.y(), 2.0, 200.0, a, b));
    // Distance of the true reflection from the segment a-b.
    const Eigen::Vector2d ab = b - a;
    const double t = std::clamp((truth - a).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
    EXPECT_LT((a + t * ab - truth).norm(), 1e-6) << "point " << p.transpose();
    // And the truth is below the horizon.
    EXPECT_LT(g.horizon().dot(Eigen::Vector3d(truth.x(), truth.y(), 1.0)), 0.0);
  }
}

TEST(Novelty, LogRatioOfTwoKnownGaussians) {
  constexpr int kDim = 2;
  DiagGmm cur, old;
  cur.reserve(10, kDim, 1);
  old.reserve(10, kDim, 1);
  const std::array<double, kDim> m1{1.0, 2.0}, v1{0.5, 2.0}, m2{0.0, 0.0}, v2{1.0, 1.0};
  cur.set_single(m1, v1);
  old.set_single(m2, v2);
  const float x[kDim] = {0.5f, 1.0f};
  // log N(x; m, v) = -0.5 sum (log 2 pi v + (x - m)^2 / v)
  const auto logn = [&](const std::array<double, kDim>& m, const std::array<double, kDim>& v) {
    double s = 0;
    for (int d = 0; d < kDim; ++d) s += std::log(2 * std::numbers::pi * v[d]) + (x[d] - m[d]) * (x[d] - m[d]) / v[d];
    return -0.5 * s;
  };
  const double eta = cur.log_density(x) - old.log_density(x);
  // By hand: cur -0.5(log(pi) + 0.25/0.5 + log(4 pi) + 1/2) ; old -0.5(2 log(2 pi) + 0.25 + 1)
  const double by_hand = -0.5 * (std::log(std::numbers::pi) + 0.5 + std::log(4 * std::numbers::pi) + 0.5) +
                         0.5 * (2 * std::log(2 * std::numbers::pi) + 1.25);
  EXPECT_NEAR(eta, logn(m1, v1) - logn(m2, v2), 1e-9);
  EXPECT_NEAR(eta, by_hand, 1e-9);
}

TEST(DiagGmm, EmRecoversTwoSeparatedClusters) {
  constexpr int kN = 400;
  std::vector<float> x(2 * kN);
  SplitMix r(3);
  for (int i = 0; i < kN; ++i) {
    const double u1 = std::max(r.uniform(), 1e-12), u2 = r.uniform();
    const double g = std::sqrt(-2 * std::log(u1)) * std::cos(2 * std::numbers::pi * u2);
    const bool a = i % 4 == 0;  // 25 % in cluster a
    x[2 * i] = static_cast<float>((a ? 5.0 : -1.0) + 0.3 * g);
    x[2 * i + 1] = static_cast<float>(0.5 * g);
  }
  DiagGmm m;
  m.reserve(kN, 2, 2);
  ASSERT_TRUE(m.fit(x.data(), kN, 30, 1e-4));
  const float at_a[2] = {5.0f, 0.0f}, at_b[2] = {-1.0f, 0.0f}, between[2] = {2.0f, 0.0f};
  // Peak densities: w / (2 pi sa sb): a 0.25 / (2 pi 0.3 0.5), b 0.75 / (2 pi 0.3 0.5).
  EXPECT_NEAR(std::exp(m.log_density(at_a)), 0.25 / (2 * std::numbers::pi * 0.15), 0.05);
  EXPECT_NEAR(std::exp(m.log_density(at_b)), 0.75 / (2 * std::numbers::pi * 0.15), 0.15);
  EXPECT_LT(m.log_density(between), m.log_density(at_a) - 10);
}

TEST(PatchReservoir, KeptFractionByAgeIsLambdaToTheK) {
  constexpr double kLambda = 0.7;
  constexpr int kPerFrame = 2000, kFrames = 30;
  PatchReservoir r;
  r.reserve(kPerFrame * 8, 1);
  SplitMix rng(11);
  for (int f = 0; f < kFrames; ++f) {
    for (int i = 0; i < kPerFrame; ++i) {
      const float v = 0.0f;
      ASSERT_TRUE(r.add(&v, static_cast<std::uint32_t>(f)));
    }
    r.age(kLambda, rng);
  }
  // Seen from the next frame (kFrames), frame kFrames - k is k frames back.
  for (int k = 1; k <= 8; ++k) {
    int kept = 0;
    for (int i = 0; i < r.size(); ++i) kept += r.frame_of(i) == static_cast<std::uint32_t>(kFrames - k) ? 1 : 0;
    const double p = std::pow(kLambda, k);
    const double sigma = std::sqrt(p * (1 - p) / kPerFrame);
    EXPECT_NEAR(static_cast<double>(kept) / kPerFrame, p, 4 * sigma + 1e-9) << "age " << k;
  }
  EXPECT_EQ(r.overflows(), 0u);
}

TEST(LinearSvm, SeparatesTwoClasses) {
  constexpr int kN = 200;
  std::vector<float> x(2 * kN);
  std::vector<std::int8_t> y(kN);
  SplitMix r(5);
  for (int i = 0; i < kN; ++i) {
    y[i] = i % 2 ? 1 : -1;
    x[2 * i] = static_cast<float>(r.uniform() + (y[i] > 0 ? 0.6 : -0.6));
    x[2 * i + 1] = static_cast<float>(r.uniform() - 0.5);
  }
  LinearSvm svm;
  svm.reserve(kN, 2);
  SplitMix order(1);
  ASSERT_TRUE(svm.train(x.data(), y.data(), kN, 1.0, 30, order));
  int wrong = 0;
  for (int i = 0; i < kN; ++i) wrong += (svm.score(&x[2 * i]) > 0) != (y[i] > 0) ? 1 : 0;
  EXPECT_EQ(wrong, 0);
  const std::int8_t same[2] = {1, 1};
  EXPECT_FALSE(svm.train(x.data(), same, 2, 1.0, 3, order));  // one class only
}

}  // namespace
}  // namespace rivermap::modules
