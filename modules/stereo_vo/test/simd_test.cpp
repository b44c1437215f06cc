// The VO's SIMD twins (simd.hpp): the build's native one (SSE2 on x86-64,
// NEON on aarch64, run under QEMU by tools/aarch64/aarch64.sh) against the
// portable one and against each operation's definition, on random and edge
// values; then the whole odometry on rendered pairs with each, which must give
// the same features and the same motion bit for bit.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "modules/stereo_vo/simd.hpp"
#include "modules/stereo_vo/stereo_odometry.hpp"
#include "modules/stereo_vo/test/synthetic_scene.hpp"

namespace rivermap::vo {
namespace {

constexpr int kLanes = 8;
constexpr int kRounds = 2000;
constexpr std::int16_t kMin16 = std::numeric_limits<std::int16_t>::min();
constexpr std::int16_t kMax16 = std::numeric_limits<std::int16_t>::max();

template <class B>
void out(typename B::V v, std::int16_t* lanes) {
  B::store(lanes, v);
}

// Lanes drawn mostly at random, sometimes at the int16 edges, sometimes equal
// across the two inputs (the masks' equality).
void draw(std::mt19937& rng, std::int16_t* a, std::int16_t* b) {
  std::uniform_int_distribution<int> any(kMin16, kMax16), kind(0, 9);
  for (int i = 0; i < kLanes; ++i) {
    const int k = kind(rng);
    a[i] = static_cast<std::int16_t>(k == 0 ? kMin16 : (k == 1 ? kMax16 : any(rng)));
    b[i] = k == 2 ? a[i] : static_cast<std::int16_t>(k == 3 ? kMin16 : any(rng));
  }
}

template <class B>
void check_against_definitions(const char* name) {
  SCOPED_TRACE(name);
  std::mt19937 rng(7);
  std::int16_t a[kLanes], b[kLanes], t[kLanes], r[kLanes];
  for (int round = 0; round < kRounds; ++round) {
    draw(rng, a, b);
    draw(rng, t, r);
    const typename B::V va = B::load(a), vb = B::load(b), vt = B::load(t);
    std::int16_t got[kLanes];
    out<B>(B::add(va, vb), got);
    for (int i = 0; i < kLanes; ++i) ASSERT_EQ(got[i], static_cast<std::int16_t>(a[i] + b[i])) << "add lane " << i;
    out<B>(B::sub(va, vb), got);
    for (int i = 0; i < kLanes; ++i) ASSERT_EQ(got[i], static_cast<std::int16_t>(a[i] - b[i])) << "sub lane " << i;
    out<B>(B::max(va, vb), got);
    for (int i = 0; i < kLanes; ++i) ASSERT_EQ(got[i], std::max(a[i], b[i])) << "max lane " << i;
    out<B>(B::min(va, vb), got);
    for (int i = 0; i < kLanes; ++i) ASSERT_EQ(got[i], std::min(a[i], b[i])) << "min lane " << i;
    out<B>(B::template shift_left<3>(va), got);
    for (int i = 0; i < kLanes; ++i) ASSERT_EQ(got[i], static_cast<std::int16_t>(a[i] * 8)) << "shl lane " << i;
    out<B>(B::template shift_right_arithmetic<3>(va), got);
    for (int i = 0; i < kLanes; ++i) {
      // Floor division by 8, also for negatives.
      const int want = a[i] >= 0 ? a[i] / 8 : -((-a[i] + 7) / 8);
      ASSERT_EQ(got[i], want) << "sra lane " << i << " of " << a[i];
    }
    out<B>(B::set1(a[0]), got);
    for (int i = 0; i < kLanes; ++i) ASSERT_EQ(got[i], a[0]);
    unsigned gt = 0, lt = 0;
    for (int i = 0; i < kLanes; ++i) {
      gt |= (a[i] == b[i] && a[i] > t[i]) ? 1u << i : 0u;
      lt |= (a[i] == b[i] && a[i] < t[i]) ? 1u << i : 0u;
    }
    ASSERT_EQ(B::equal_and_greater(va, vb, vt), gt);
    ASSERT_EQ(B::equal_and_less(va, vb, vt), lt);
    std::uint8_t bytes[kLanes];
    B::store_u8_saturated(bytes, va);
    for (int i = 0; i < kLanes; ++i) ASSERT_EQ(int{bytes[i]}, std::clamp(int{a[i]}, 0, 255)) << "pack lane " << i;
  }
  std::uniform_int_distribution<int> byte(0, 255);
  std::uint8_t p[kLanes + 3], q[32], s[32];
  for (int round = 0; round < kRounds; ++round) {
    for (std::uint8_t& x : p) x = static_cast<std::uint8_t>(byte(rng));
    const int offset = round % 4;  // unaligned loads
    std::int16_t got[kLanes];
    out<B>(B::load_u8(p + offset), got);
    for (int i = 0; i < kLanes; ++i) ASSERT_EQ(got[i], p[offset + i]);
    for (int i = 0; i < 32; ++i) {
      q[i] = static_cast<std::uint8_t>(round % 7 == 0 ? 255 * (i % 2) : byte(rng));
      s[i] = static_cast<std::uint8_t>(round % 7 == 0 ? 255 * ((i + 1) % 2) : byte(rng));
    }
    int want = 0;
    for (int i = 0; i < 32; ++i) want += std::abs(int{q[i]} - int{s[i]});
    ASSERT_EQ(B::sad32(q, s), want);
  }
}

TEST(VoSimd, PortableMeetsTheDefinitions) { check_against_definitions<simd::Portable>(simd::Portable::kName); }

TEST(VoSimd, NativeMeetsTheDefinitions) {
  // On x86-64 and aarch64 Native is a real SIMD twin; elsewhere it is the
  // portable one again, and this test says so.
  if (std::strcmp(simd::Native::kName, simd::Portable::kName) == 0) {
    GTEST_SKIP() << "this target has no SIMD twin: Native is the portable code";
  }
  check_against_definitions<simd::Native>(simd::Native::kName);
}

TEST(VoSimd, WholeOdometryIsBitIdenticalOnEitherTwin) {
  const Intrinsics k = test::sim_like_camera(752, 480);
  test::Scene scene;
  Params p;
  p.kalman = false;
  StereoOdometry native, portable;
  ASSERT_TRUE(native.configure(p, k.width_px, k.height_px));
  ASSERT_TRUE(portable.configure(p, k.width_px, k.height_px));
  ASSERT_TRUE(native.set_camera(k));
  ASSERT_TRUE(portable.set_camera(k));
  portable.use_portable_kernels(true);
  EXPECT_STREQ(portable.kernels(), "portable");
  EXPECT_STREQ(native.kernels(), simd::Native::kName);
  constexpr int kFrames = 3;  // each processed twice; about 45 s under QEMU
  constexpr std::int64_t kFrame_ns = 200'000'000;
  constexpr double kStep_m = 0.15, kYawStep_rad = 0.01;
  int ok_frames = 0;
  for (int f = 0; f < kFrames; ++f) {
    const Rigid pose = test::camera_pose(Eigen::Vector3d(0.0, 0.0, kStep_m * f), kYawStep_rad * f);
    scene.render(k, pose, native.input_left(), native.input_right());
    scene.render(k, pose, portable.input_left(), portable.input_right());
    const FrameResult& a = native.process(f * kFrame_ns);
    const FrameResult& b = portable.process(f * kFrame_ns);
    SCOPED_TRACE("frame " + std::to_string(f));
    ASSERT_EQ(a.status, b.status);
    EXPECT_EQ(a.features_left, b.features_left);
    EXPECT_EQ(a.features_right, b.features_right);
    EXPECT_EQ(a.matches, b.matches);
    EXPECT_EQ(a.inliers, b.inliers);
    EXPECT_EQ(a.rms_px, b.rms_px);
    EXPECT_TRUE(a.prev_cur.t == b.prev_cur.t) << a.prev_cur.t.transpose() << " vs " << b.prev_cur.t.transpose();
    EXPECT_TRUE(a.prev_cur.r == b.prev_cur.r);
    if (a.status == FrameStatus::kOk) ++ok_frames;
    EXPECT_GT(a.features_left, 100);  // the comparison is not of empty sets
  }
  EXPECT_EQ(ok_frames, kFrames - 1);  // every pair after the first is tracked
}

// The remap kernel, against the exact bilinear value at the map's 1/32 px
// grid point (within 1 DN: two integer roundings) and bit for bit against the
// portable loop; invalid offsets give 0. The offsets come in runs like a
// rectification map's (one source pixel per output, or 0-2 with steps back
// and to the next or previous row, within and beyond the SIMD twins' 16-byte window), at random, and near the
// end of the source, where the window's loads would leave it; the lengths are
// not multiples of the SIMD step (the tail is the portable loop's).
using RemapFn = void (*)(const std::uint8_t*, std::size_t, std::ptrdiff_t, const std::int32_t*, const std::uint16_t*,
                         std::size_t, std::uint8_t*);

void check_remap(const char* name, RemapFn remap) {
  SCOPED_TRACE(name);
  constexpr int kW = 37, kH = 23;  // odd sizes: rows do not start on a step
  std::mt19937 rng(11);
  std::uniform_int_distribution<int> byte(0, 255), frac(0, simd::kRemapFracOne - 1), kind(0, 9), run_kind(0, 5);
  std::uniform_int_distribution<int> col(0, kW - 2), row(0, kH - 2), small_step(0, 2), back(-3, 0);
  std::vector<std::uint8_t> src(kW * kH);
  int windowed = 0;  // blocks of eight within the window (the shuffle's case)
  for (int round = 0; round < 400; ++round) {
    for (std::uint8_t& x : src) x = static_cast<std::uint8_t>(round % 5 == 0 ? 255 * (byte(rng) & 1) : byte(rng));
    const std::size_t n = static_cast<std::size_t>(1 + round % 67);
    std::vector<std::int32_t> ofs(n);
    std::vector<std::uint16_t> fr(n);
    std::vector<std::uint8_t> got(n, 7), ref(n, 9);
    const int rk = run_kind(rng);
    int x = col(rng), y = rk == 5 ? kH - 2 : row(rng);  // kind 5: the last row, next to the end
    for (std::size_t i = 0; i < n; ++i) {
      if (rk == 0) {
        x = col(rng), y = row(rng);
      } else {
        x += rk == 1 ? 1 : (kind(rng) == 0 ? back(rng) : small_step(rng));
        x = std::clamp(x, 0, kW - 2);
        if (rk == 4 && kind(rng) == 0) y = std::clamp(y + (kind(rng) < 5 ? 1 : -1), 0, kH - 2);  // a tilted row
      }
      ofs[i] = (rk != 1 && kind(rng) == 0) ? -1 : y * kW + x;
      const int ax = kind(rng) == 1 ? 0 : frac(rng), ay = kind(rng) == 1 ? simd::kRemapFracMask : frac(rng);
      fr[i] = static_cast<std::uint16_t>(ay << simd::kRemapFracBits | ax);
    }
    for (std::size_t i = 0; i + simd::kRemapBlock <= n; i += simd::kRemapBlock) {
      bool in = ofs[i] >= 0;
      for (std::size_t k = 1; k < simd::kRemapBlock; ++k)
        in = in && ofs[i + k] >= ofs[i] && ofs[i + k] - ofs[i] < simd::kRemapWindow;
      windowed += in ? 1 : 0;
    }
    remap(src.data(), src.size(), kW, ofs.data(), fr.data(), n, got.data());
    simd::Portable::remap_bilinear(src.data(), src.size(), kW, ofs.data(), fr.data(), n, ref.data());
    for (std::size_t i = 0; i < n; ++i) {
      ASSERT_EQ(got[i], ref[i]) << "output " << i << " of " << n << ", run kind " << rk;
      if (ofs[i] < 0) {
        ASSERT_EQ(got[i], 0);
        continue;
      }
      const double ax = (fr[i] & simd::kRemapFracMask) / double{simd::kRemapFracOne};
      const double ay = (fr[i] >> simd::kRemapFracBits) / double{simd::kRemapFracOne};
      const std::uint8_t* p = src.data() + ofs[i];
      const double exact = (1 - ay) * ((1 - ax) * p[0] + ax * p[1]) + ay * ((1 - ax) * p[kW] + ax * p[kW + 1]);
      ASSERT_LE(std::abs(got[i] - exact), 1.0) << "output " << i;
    }
  }
  EXPECT_GT(windowed, 300);  // the shuffle path was taken, not only the gather
}

TEST(VoSimd, PortableRemapIsBilinear) { check_remap(simd::Portable::kName, &simd::Portable::remap_bilinear); }

#if defined(__SSE2__)
TEST(VoSimd, Sse2RemapMatchesPortable) { check_remap("sse2", &simd::Sse2::remap_bilinear_sse2); }

TEST(VoSimd, Ssse3RemapMatchesPortable) {
  if (!simd::Sse2::has_ssse3()) GTEST_SKIP() << "this CPU has no SSSE3: the remap runs the SSE2 loop";
  check_remap("ssse3", &simd::Sse2::remap_bilinear_ssse3);
}
#endif

#if defined(__ARM_NEON)
TEST(VoSimd, NeonRemapMatchesPortable) { check_remap(simd::Neon::kName, &simd::Neon::remap_bilinear); }
#endif

}  // namespace
}  // namespace rivermap::vo
