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
  p.dense_reflections = false;
  p.gmm_positives = true;  // the paper's GMM examples: nothing here is mirrored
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
  p.dense_reflections = false;
  p.gmm_positives = true;  // the paper's GMM examples: nothing here is mirrored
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

// level_camera at 4 m, pitched 8 deg down (about camera x) and rolled 3 deg
// (about camera z); project_world maps a world point through it.
WaterGeometry tilted_camera() {
  WaterGeometry g = level_camera(4.0);
  const Eigen::Matrix3d pitch = Eigen::AngleAxisd(-8.0 * std::numbers::pi / 180, Eigen::Vector3d::UnitX()).toRotationMatrix();
  const Eigen::Matrix3d roll = Eigen::AngleAxisd(3.0 * std::numbers::pi / 180, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  g.r_world_cam = g.r_world_cam * pitch.transpose() * roll;
  return g;
}
Eigen::Vector2d project_world(const WaterGeometry& g, const Eigen::Vector3d& pw) {
  const Eigen::Vector3d pc = g.r_world_cam.transpose() * (pw - Eigen::Vector3d(0, 0, g.height_m));
  return (g.k * (pc / pc.z())).head<2>();
}

TEST(ReflectionGeometry, SearchSegmentContainsTheReflectionOfAPitchedRolledCamera) {
  const WaterGeometry g = tilted_camera();
  const auto project = [&](const Eigen::Vector3d& pw) { return project_world(g, pw); };
  for (const Eigen::Vector3d& p : {Eigen::Vector3d(-3, 15, 6), Eigen::Vector3d(5, 40, 9), Eigen::Vector3d(1, 8, 4.5)}) {
    const Eigen::Vector2d uv = project(p);
    const Eigen::Vector2d truth = project(Eigen::Vector3d(p.x(), p.y(), -p.z()));
    Eigen::Vector2d r;
    ASSERT_TRUE(reflection_pixel(g, uv.x(), uv.y(), (p - Eigen::Vector3d(0, 0, g.height_m)).norm(), r));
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

TEST(ReflectionGeometry, MirrorSourceSegmentByHandLevelCamera) {
  const WaterGeometry g = level_camera(3.0);
  // Water pixel (349.5, 359.5): camera ray (0.1, 0.4, 1), world (0.1, 1, -0.4);
  // it meets the water at W = (0.75, 7.5, 0) (scale 7.5 from the 3 m camera).
  // The mirrored ray (0.1, 1, 0.4) vanishes at (319.5 + 30, 239.5 - 120).
  Eigen::Vector2d near, far;
  ASSERT_TRUE(mirror_source_segment(g, 349.5, 359.5, 2.0, near, far));
  EXPECT_NEAR(far.x(), 349.5, 1e-9);
  EXPECT_NEAR(far.y(), 119.5, 1e-9);
  // 2 m along it from W: (0.9349, 9.3490, 0.7396), camera (0.9349, 2.2604,
  // 9.3490) -> (349.5, 239.5 + 300 * 0.24178) = (349.5, 312.03).
  EXPECT_NEAR(near.x(), 349.5, 1e-6);
  EXPECT_NEAR(near.y(), 312.03, 0.01);
  // The point (2, 20, 5) of MirroredPointByHandLevelCamera is W + 12.5 (0.1,
  // 1, 0.4): its direct image (349.5, 209.5) lies between the two ends.
  EXPECT_GT(209.5, far.y());
  EXPECT_LT(209.5, near.y());
  // Above the horizon a pixel is not on the water.
  EXPECT_FALSE(mirror_source_segment(g, 349.5, 200.0, 2.0, near, far));
}

TEST(ReflectionGeometry, MirrorSourceSegmentInvertsTheReflectionOfAPitchedRolledCamera) {
  const WaterGeometry g = tilted_camera();
  const auto project = [&](const Eigen::Vector3d& pw) { return project_world(g, pw); };
  for (const Eigen::Vector3d& p : {Eigen::Vector3d(-3, 15, 6), Eigen::Vector3d(5, 40, 9), Eigen::Vector3d(1, 8, 4.5)}) {
    const Eigen::Vector2d direct = project(p);
    const Eigen::Vector2d reflection = project(Eigen::Vector3d(p.x(), p.y(), -p.z()));
    Eigen::Vector2d a, b;
    ASSERT_TRUE(mirror_source_segment(g, reflection.x(), reflection.y(), 2.0, a, b));
    const Eigen::Vector2d ab = b - a;
    const double t = std::clamp((direct - a).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
    EXPECT_LT((a + t * ab - direct).norm(), 1e-6) << "point " << p.transpose();
    EXPECT_GT(t, 0.0);
    EXPECT_LT(t, 1.0);
  }
}

// The camera's own horizon (row 239.5 for level_camera): below it, water that
// mirrors the scene above (far away: exactly about the horizon row), beside a
// bank of the same colours and texture that mirrors nothing.
constexpr int kMirrorRow = 239;  // rows 0..239 above, 240..479 below; y mirrors to 479 - y
void mirrored_scene(std::vector<std::uint8_t>& bgr, int bank_x, bool flat_sky, std::vector<std::uint8_t>* truth) {
  bgr.assign(3 * kW * kH, 0);
  if (truth) truth->assign(kW * kH, 0);
  const auto above = [&](int x, int y, std::uint8_t* p) {
    if (flat_sky) {
      p[0] = 230, p[1] = 200, p[2] = 180;  // pale blue (BGR)
    } else {
      const double t = 90.0 * noise(x / 3, y / 3, 2);
      p[0] = clamp8(30 + 0.3 * t), p[1] = clamp8(80 + t), p[2] = clamp8(50 + 0.5 * t);
    }
  };
  for (int y = 0; y < kH; ++y) {
    for (int x = 0; x < kW; ++x) {
      std::uint8_t* p = &bgr[static_cast<std::size_t>(3 * (y * kW + x))];
      if (y <= kMirrorRow) {
        above(x, y, p);
      } else if (x >= bank_x) {
        above(x, 2 * kMirrorRow + 1 - y, p);  // the mirror image, 80 % as bright
        for (int c = 0; c < 3; ++c) p[c] = static_cast<std::uint8_t>(0.8 * p[c]);
        if (truth) (*truth)[static_cast<std::size_t>(y * kW + x)] = 1;
      } else if (flat_sky) {
        p[0] = 60, p[1] = 110, p[2] = 140;  // flat brown mud
      } else {
        const double t = 90.0 * noise(x / 3, y / 3, 7);  // the same texture, not mirrored
        p[0] = clamp8(30 + 0.3 * t), p[1] = clamp8(80 + t), p[2] = clamp8(50 + 0.5 * t);
      }
    }
  }
}

// Fractions of the patches wholly below the horizon and on the water / on the
// bank that are labelled reflection (3).
std::pair<double, double> reflection_fractions(const RiverSegmenter& s, int bank_x) {
  const int ps = s.params().patch_px;
  int water = 0, water_hits = 0, bank = 0, bank_hits = 0;
  for (int c = 0; c < s.patches_x() * s.patches_y(); ++c) {
    const int x0 = (c % s.patches_x()) * ps;
    if (s.patch_side()[static_cast<std::size_t>(c)] != 1) continue;
    const bool hit = s.patch_label()[static_cast<std::size_t>(c)] == 3;
    if (x0 >= bank_x) {
      ++water, water_hits += hit ? 1 : 0;
    } else if (x0 + ps <= bank_x) {
      ++bank, bank_hits += hit ? 1 : 0;
    }
  }
  return {static_cast<double>(water_hits) / std::max(water, 1), static_cast<double>(bank_hits) / std::max(bank, 1)};
}

TEST(RiverSegmenter, DenseReflectionsFindTheMirroredSceneAndNotTheBank) {
  SegmenterParams p;
  p.reflections = false;  // the corners' own matches would also label the water
  p.adaptive = false;
  p.dense_reflections = true;
  p.reflection_floor = 0.8;
  const WaterGeometry g = level_camera(3.0);
  const Eigen::Vector3d l = g.horizon();
  for (const bool flat : {false, true}) {
    RiverSegmenter s;
    ASSERT_TRUE(s.configure(p));
    std::vector<std::uint8_t> img, truth;
    mirrored_scene(img, 240, flat, &truth);
    SegmentStats st;
    s.segment(img.data(), l, g, st);
    const auto [water, bank] = reflection_fractions(s, 240);
    std::printf("%s: water patches matched %.3f, bank %.3f (ncc %d, colour %d)\n", flat ? "flat sky" : "textured",
                water, bank, st.dense_reflections, st.flat_reflections);
    EXPECT_GT(water, 0.95);
    EXPECT_LT(bank, 0.05);  // chance correlations of the unmirrored texture
    EXPECT_GT(flat ? st.flat_reflections : st.dense_reflections, 0);
    // The matched water is river whatever the SVM says (the floor).
    int low = 0;
    for (int c = 0; c < s.patches_x() * s.patches_y(); ++c)
      low += s.patch_label()[static_cast<std::size_t>(c)] == 3 && s.patch_probability()[static_cast<std::size_t>(c)] < 0.8f;
    EXPECT_EQ(low, 0);
  }
  // Without the dense search nothing is labelled a reflection.
  p.dense_reflections = false;
  RiverSegmenter s;
  ASSERT_TRUE(s.configure(p));
  std::vector<std::uint8_t> img;
  mirrored_scene(img, 240, false, nullptr);
  SegmentStats st;
  s.segment(img.data(), l, g, st);
  EXPECT_EQ(reflection_fractions(s, 240).first, 0.0);
}

TEST(RiverSegmenter, ARiverLookingRegionThatMirrorsNothingIsDropped) {
  // Water (x >= 240) mirrors the foliage above; a strip of bushes (160..239,
  // the foliage's own look) separates it from an island (x < 160) with the
  // water's colour and texture statistics (the mirror image of foliage 300 px
  // away), which mirrors nothing but a few chance matches of its texture.
  std::vector<std::uint8_t> img;
  mirrored_scene(img, 240, false, nullptr);
  for (int y = kMirrorRow + 1; y < kH; ++y) {
    for (int x = 0; x < 240; ++x) {
      std::uint8_t* p = &img[static_cast<std::size_t>(3 * (y * kW + x))];
      if (x < 160) {
        const std::uint8_t* src = &img[static_cast<std::size_t>(3 * (y * kW + x + 300))];
        std::copy_n(src, 3, p);
      } else {
        const double t = 90.0 * noise(x / 3, y / 3, 5);
        p[0] = clamp8(30 + 0.3 * t), p[1] = clamp8(80 + t), p[2] = clamp8(50 + 0.5 * t);
      }
    }
  }
  const WaterGeometry g = level_camera(3.0);
  const auto island_river_fraction = [&](const RiverSegmenter& s) {
    const int ps = s.params().patch_px;
    int n = 0, river = 0;
    for (int c = 0; c < s.patches_x() * s.patches_y(); ++c) {
      if (s.patch_side()[static_cast<std::size_t>(c)] != 1 || (c % s.patches_x()) * ps + ps > 160) continue;
      ++n, river += s.patch_probability()[static_cast<std::size_t>(c)] > 0.5f ? 1 : 0;
    }
    return static_cast<double>(river) / std::max(n, 1);
  };
  for (const bool filter : {false, true}) {
    RiverSegmenter s;
    SegmenterParams p;
    p.adaptive = false;
    p.river_needs_reflection = filter;
    ASSERT_TRUE(s.configure(p));
    SegmentStats st;
    ASSERT_TRUE(s.segment(img.data(), g.horizon(), g, st));
    const double island = island_river_fraction(s);
    std::printf("river_needs_reflection %d: island called river %.3f, dropped %d patches\n", filter, island,
                st.dropped_patches);
    if (filter) {
      EXPECT_EQ(island, 0.0);
      EXPECT_GT(st.dropped_patches, 0);
    } else {
      EXPECT_GT(island, 0.5);  // the SVM alone calls it river
      EXPECT_EQ(st.dropped_patches, 0);
    }
    EXPECT_GT(reflection_fractions(s, 240).first, 0.95);  // the water stays matched
  }
}

TEST(RiverSegmenter, AFrameWithoutReflectionsTakesTheGmmExamples) {
  // Nothing in synthetic() is mirrored: with reflection examples only, the
  // frame falls back to the GMM-confident patches, unless told not to.
  std::vector<std::uint8_t> img, truth;
  synthetic(img, 0, &truth);
  for (const int min_examples : {20, 0}) {
    RiverSegmenter s;
    SegmenterParams p;
    p.reflections = false;
    p.adaptive = false;
    p.min_reflection_examples = min_examples;
    ASSERT_TRUE(s.configure(p));
    SegmentStats st;
    const bool trained = s.segment(img.data(), kLevelHorizon, level_camera(3.0), st);
    EXPECT_EQ(st.dense_reflections + st.flat_reflections, 0);
    if (min_examples > 0) {
      EXPECT_TRUE(st.gmm_fallback);
      EXPECT_TRUE(trained);
      EXPECT_GT(st.positives, 100);
      EXPECT_LE(pixel_error_pct(s, truth), 3.0);
    } else {
      EXPECT_FALSE(st.gmm_fallback);
      EXPECT_FALSE(trained);  // no river example: no SVM
      EXPECT_EQ(st.positives, 0);
    }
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
