// The VO's SIMD twins (simd.hpp): the build's native one (SSE2 on x86-64,
// NEON on aarch64, run under QEMU by tools/aarch64/aarch64.sh) against the
// portable one and against each operation's definition, on random and edge
// values; then the whole odometry on rendered pairs with each, which must give
// the same features and the same motion bit for bit.
#include <gtest/gtest.h>

#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <random>
#include <string>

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

}  // namespace
}  // namespace rivermap::vo
