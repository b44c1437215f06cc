// Eight int16 lanes for the VO's image kernels (feature filters, non-maximum
// suppression, Sobel bytes, descriptor SAD in stereo_odometry.cpp), in three
// twins with the same arithmetic bit for bit:
//   Sse2     x86-64 (SSE2 is part of the architecture),
//   Neon     aarch64 (Advanced SIMD is part of the architecture),
//   Portable plain C++, for any other target and as the reference.
// Native is the build's own. Additions and subtractions wrap modulo 2^16, as
// the instructions do; the kernels' sums stay far inside int16 anyway.
// Tests (test/simd_test.cpp) compare Native and Portable on random data, and
// the whole VO run with each (StereoOdometry::use_portable_kernels).
#pragma once

#include <cstdint>
#include <cstdlib>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#if defined(__ARM_NEON)
#include <arm_neon.h>
#endif

namespace rivermap::vo::simd {

struct Portable {
  static constexpr const char* kName = "portable";
  struct V {
    std::int16_t lane[8];
  };
  static V set1(std::int16_t x) {
    V r{};
    for (std::int16_t& l : r.lane) l = x;
    return r;
  }
  // img[0..7] widened to int16.
  static V load_u8(const std::uint8_t* p) {
    V r{};
    for (int i = 0; i < 8; ++i) r.lane[i] = static_cast<std::int16_t>(p[i]);
    return r;
  }
  static V load(const std::int16_t* p) {
    V r{};
    for (int i = 0; i < 8; ++i) r.lane[i] = p[i];
    return r;
  }
  static void store(std::int16_t* p, V a) {
    for (int i = 0; i < 8; ++i) p[i] = a.lane[i];
  }
  // The eight lanes saturated to 0..255, to p[0..7].
  static void store_u8_saturated(std::uint8_t* p, V a) {
    for (int i = 0; i < 8; ++i) {
      const int x = a.lane[i];
      p[i] = static_cast<std::uint8_t>(x < 0 ? 0 : (x > 255 ? 255 : x));
    }
  }
  template <typename F>
  static V map2(V a, V b, F f) {
    V r{};
    for (int i = 0; i < 8; ++i) r.lane[i] = static_cast<std::int16_t>(f(int{a.lane[i]}, int{b.lane[i]}));
    return r;
  }
  static V add(V a, V b) { return map2(a, b, [](int x, int y) { return x + y; }); }
  static V sub(V a, V b) { return map2(a, b, [](int x, int y) { return x - y; }); }
  static V max(V a, V b) { return map2(a, b, [](int x, int y) { return x > y ? x : y; }); }
  static V min(V a, V b) { return map2(a, b, [](int x, int y) { return x < y ? x : y; }); }
  template <int N>
  static V shift_left(V a) {
    return map2(a, a, [](int x, int) { return x * (1 << N); });
  }
  template <int N>
  static V shift_right_arithmetic(V a) {
    return map2(a, a, [](int x, int) { return x >> N; });
  }
  // Bit i set where lane i of r equals lane i of m and exceeds t.
  static unsigned equal_and_greater(V r, V m, V t) {
    unsigned bits = 0;
    for (int i = 0; i < 8; ++i) bits |= (r.lane[i] == m.lane[i] && r.lane[i] > t.lane[i]) ? 1u << i : 0u;
    return bits;
  }
  static unsigned equal_and_less(V r, V m, V t) {
    unsigned bits = 0;
    for (int i = 0; i < 8; ++i) bits |= (r.lane[i] == m.lane[i] && r.lane[i] < t.lane[i]) ? 1u << i : 0u;
    return bits;
  }
  // Sum of absolute differences of a[0..31] and b[0..31].
  static int sad32(const std::uint8_t* a, const std::uint8_t* b) {
    int s = 0;
    for (int i = 0; i < 32; ++i) s += std::abs(int{a[i]} - int{b[i]});
    return s;
  }
};

#if defined(__SSE2__)
struct Sse2 {
  static constexpr const char* kName = "sse2";
  using V = __m128i;
  static V set1(std::int16_t x) { return _mm_set1_epi16(x); }
  static V load_u8(const std::uint8_t* p) {
    return _mm_unpacklo_epi8(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(p)), _mm_setzero_si128());
  }
  static V load(const std::int16_t* p) { return _mm_loadu_si128(reinterpret_cast<const __m128i*>(p)); }
  static void store(std::int16_t* p, V a) { _mm_storeu_si128(reinterpret_cast<__m128i*>(p), a); }
  static void store_u8_saturated(std::uint8_t* p, V a) {
    _mm_storel_epi64(reinterpret_cast<__m128i*>(p), _mm_packus_epi16(a, a));
  }
  static V add(V a, V b) { return _mm_add_epi16(a, b); }
  static V sub(V a, V b) { return _mm_sub_epi16(a, b); }
  static V max(V a, V b) { return _mm_max_epi16(a, b); }
  static V min(V a, V b) { return _mm_min_epi16(a, b); }
  template <int N>
  static V shift_left(V a) {
    return _mm_slli_epi16(a, N);
  }
  template <int N>
  static V shift_right_arithmetic(V a) {
    return _mm_srai_epi16(a, N);
  }
  // All-ones lanes to bit i of lane i: pack the 16-bit lanes to bytes
  // (-1 stays -1), then one movemask bit per byte.
  static unsigned lane_bits(V m) {
    return static_cast<unsigned>(_mm_movemask_epi8(_mm_packs_epi16(m, _mm_setzero_si128())));
  }
  static unsigned equal_and_greater(V r, V m, V t) {
    return lane_bits(_mm_and_si128(_mm_cmpeq_epi16(r, m), _mm_cmpgt_epi16(r, t)));
  }
  static unsigned equal_and_less(V r, V m, V t) {
    return lane_bits(_mm_and_si128(_mm_cmpeq_epi16(r, m), _mm_cmplt_epi16(r, t)));
  }
  static int sad32(const std::uint8_t* a, const std::uint8_t* b) {
    const __m128i a0 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(a));
    const __m128i a1 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(a + 16));
    const __m128i b0 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(b));
    const __m128i b1 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(b + 16));
    const __m128i s = _mm_add_epi64(_mm_sad_epu8(a0, b0), _mm_sad_epu8(a1, b1));
    return _mm_cvtsi128_si32(s) + _mm_extract_epi16(s, 4);
  }
};
#endif

#if defined(__ARM_NEON)
struct Neon {
  static constexpr const char* kName = "neon";
  using V = int16x8_t;
  static V set1(std::int16_t x) { return vdupq_n_s16(x); }
  static V load_u8(const std::uint8_t* p) { return vreinterpretq_s16_u16(vmovl_u8(vld1_u8(p))); }
  static V load(const std::int16_t* p) { return vld1q_s16(p); }
  static void store(std::int16_t* p, V a) { vst1q_s16(p, a); }
  static void store_u8_saturated(std::uint8_t* p, V a) { vst1_u8(p, vqmovun_s16(a)); }
  static V add(V a, V b) { return vaddq_s16(a, b); }
  static V sub(V a, V b) { return vsubq_s16(a, b); }
  static V max(V a, V b) { return vmaxq_s16(a, b); }
  static V min(V a, V b) { return vminq_s16(a, b); }
  template <int N>
  static V shift_left(V a) {
    return vshlq_n_s16(a, N);
  }
  template <int N>
  static V shift_right_arithmetic(V a) {
    return vshrq_n_s16(a, N);
  }
  // All-ones lanes to bit i of lane i: weight each lane, then add across.
  static unsigned lane_bits(uint16x8_t m) {
    static const std::uint16_t kWeights[8] = {1, 2, 4, 8, 16, 32, 64, 128};
    return vaddvq_u16(vandq_u16(m, vld1q_u16(kWeights)));
  }
  static unsigned equal_and_greater(V r, V m, V t) { return lane_bits(vandq_u16(vceqq_s16(r, m), vcgtq_s16(r, t))); }
  static unsigned equal_and_less(V r, V m, V t) { return lane_bits(vandq_u16(vceqq_s16(r, m), vcltq_s16(r, t))); }
  static int sad32(const std::uint8_t* a, const std::uint8_t* b) {
    const uint8x16_t d0 = vabdq_u8(vld1q_u8(a), vld1q_u8(b));
    const uint8x16_t d1 = vabdq_u8(vld1q_u8(a + 16), vld1q_u8(b + 16));
    return static_cast<int>(vaddlvq_u8(d0)) + static_cast<int>(vaddlvq_u8(d1));
  }
};
#endif

#if defined(__SSE2__)
using Native = Sse2;
#elif defined(__ARM_NEON)
using Native = Neon;
#else
using Native = Portable;
#endif

}  // namespace rivermap::vo::simd
