// Eight int16 lanes for the VO's image kernels (feature filters, non-maximum
// suppression, Sobel bytes, descriptor SAD in stereo_odometry.cpp) and the
// bilinear rectification remap (stereo_vo.cpp), in three twins with the same
// arithmetic bit for bit:
//   Sse2     x86-64 (SSE2 is part of the architecture),
//   Neon     aarch64 (Advanced SIMD is part of the architecture),
//   Portable plain C++, for any other target and as the reference.
// Native is the build's own. Additions and subtractions wrap modulo 2^16, as
// the instructions do; the kernels' sums stay far inside int16 anyway.
// Tests (test/simd_test.cpp) compare Native and Portable on random data, and
// the whole VO run with each (StereoOdometry::use_portable_kernels).
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>

#if defined(__SSE2__)
#include <emmintrin.h>
#include <tmmintrin.h>  // SSSE3, used only under a target attribute after a CPU check
#endif
#if defined(__ARM_NEON)
#include <arm_neon.h>
#endif

namespace rivermap::vo::simd {

// The remap's fixed-point maps are OpenCV's (initUndistortRectifyMap, CV_16SC2
// + CV_16UC1): per output pixel an int32 offset of the top-left source pixel
// of its 2x2 block (< 0: the block leaves the image; the output is 0) and a
// fraction word ay << kRemapFracBits | ax in 1/32 px. Output = (top (32 - ay)
// + bottom ay + 512) >> 10 with top = p00 (32 - ax) + p01 ax (likewise the
// bottom row), within 1 DN of the exact bilinear value at the 1/32 px grid
// point. remap_bilinear() computes n outputs from src (src_bytes bytes, row
// stride stride bytes); fractions must be below 1024, as OpenCV's are.
// The SIMD twins take eight outputs a step. In a rectification map the
// source advances about a pixel per output, and a tilted row steps to the next
// or previous source row now and then. So each block of eight is tried
// against two windows of kRemapWindow + 1 bytes: A starts at the first
// output's block, B ends at the last one's. Where every output's block starts
// in A or in B (64 % of EuRoC's blocks in A alone, 36 % across a row step),
// each row's byte pairs come from one 16-byte load per window and a byte
// shuffle (SSSE3's pshufb, chosen at run time on x86-64, whose baseline is
// SSE2; NEON's tbl); other blocks are gathered pair by pair.
inline constexpr int kRemapFracBits = 5;
inline constexpr int kRemapFracOne = 1 << kRemapFracBits;      // 32
inline constexpr int kRemapFracMask = kRemapFracOne - 1;
inline constexpr int kRemapShift = 2 * kRemapFracBits;         // 10
inline constexpr int kRemapRound = 1 << (kRemapShift - 1);     // 512
inline constexpr std::size_t kRemapBlock = 8;                  // outputs per SIMD step
inline constexpr std::int32_t kRemapWindow = 15;               // a pair's first byte, within one 16-byte load

// The first and second bytes of the two rows of a block, or zeros for an
// invalid offset; shared by the twins' gathers.
inline void remap_gather(const std::uint8_t* src, std::ptrdiff_t stride, std::int32_t o, std::uint16_t& top,
                         std::uint16_t& bottom) {
  if (o < 0) {
    top = bottom = 0;
    return;
  }
  std::memcpy(&top, src + o, sizeof(top));  // bytes in memory order, whatever the endianness
  std::memcpy(&bottom, src + o + stride, sizeof(bottom));
}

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
  static std::uint8_t remap_pixel(const std::uint8_t* src, std::ptrdiff_t stride, std::int32_t o, std::uint16_t f) {
    if (o < 0) return 0;
    const int ax = f & kRemapFracMask, ay = f >> kRemapFracBits;
    const std::uint8_t* p = src + o;
    const int top = p[0] * (kRemapFracOne - ax) + p[1] * ax;
    const int bottom = p[stride] * (kRemapFracOne - ax) + p[stride + 1] * ax;
    return static_cast<std::uint8_t>((top * (kRemapFracOne - ay) + bottom * ay + kRemapRound) >> kRemapShift);
  }
  static void remap_bilinear(const std::uint8_t* src, std::size_t /*src_bytes*/, std::ptrdiff_t stride,
                             const std::int32_t* ofs, const std::uint16_t* frac, std::size_t n, std::uint8_t* dst) {
    for (std::size_t i = 0; i < n; ++i) dst[i] = remap_pixel(src, stride, ofs[i], frac[i]);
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
  // The interpolation of eight outputs from their rows' byte pairs (p00 p01
  // per output, in output order): each step one pmaddwd against (1 - a, a)
  // weight pairs (the row sums stay below 2^15: 255 * 32 = 8160).
  static void remap_interpolate(__m128i top_pairs, __m128i bottom_pairs, const std::uint16_t* frac, std::uint8_t* dst) {
    const __m128i zero = _mm_setzero_si128();
    const __m128i one = _mm_set1_epi16(static_cast<std::int16_t>(kRemapFracOne));
    const __m128i f = _mm_loadu_si128(reinterpret_cast<const __m128i*>(frac));
    const __m128i ax = _mm_and_si128(f, _mm_set1_epi16(static_cast<std::int16_t>(kRemapFracMask)));
    const __m128i ay = _mm_srli_epi16(f, kRemapFracBits);
    const __m128i wx_lo = _mm_unpacklo_epi16(_mm_sub_epi16(one, ax), ax);
    const __m128i wx_hi = _mm_unpackhi_epi16(_mm_sub_epi16(one, ax), ax);
    const __m128i top = _mm_packs_epi32(_mm_madd_epi16(_mm_unpacklo_epi8(top_pairs, zero), wx_lo),
                                        _mm_madd_epi16(_mm_unpackhi_epi8(top_pairs, zero), wx_hi));
    const __m128i bottom = _mm_packs_epi32(_mm_madd_epi16(_mm_unpacklo_epi8(bottom_pairs, zero), wx_lo),
                                           _mm_madd_epi16(_mm_unpackhi_epi8(bottom_pairs, zero), wx_hi));
    const __m128i wy_lo = _mm_unpacklo_epi16(_mm_sub_epi16(one, ay), ay);
    const __m128i wy_hi = _mm_unpackhi_epi16(_mm_sub_epi16(one, ay), ay);
    const __m128i round = _mm_set1_epi32(kRemapRound);
    const __m128i v_lo = _mm_srai_epi32(_mm_add_epi32(_mm_madd_epi16(_mm_unpacklo_epi16(top, bottom), wy_lo), round), kRemapShift);
    const __m128i v_hi = _mm_srai_epi32(_mm_add_epi32(_mm_madd_epi16(_mm_unpackhi_epi16(top, bottom), wy_hi), round), kRemapShift);
    const __m128i v = _mm_packs_epi32(v_lo, v_hi);
    _mm_storel_epi64(reinterpret_cast<__m128i*>(dst), _mm_packus_epi16(v, v));
  }
  static void remap_gather8(const std::uint8_t* src, std::ptrdiff_t stride, const std::int32_t* ofs, __m128i& top_pairs,
                            __m128i& bottom_pairs) {
    std::uint16_t t[kRemapBlock], b[kRemapBlock];
    for (std::size_t k = 0; k < kRemapBlock; ++k) remap_gather(src, stride, ofs[k], t[k], b[k]);
    top_pairs = _mm_set_epi16(static_cast<std::int16_t>(t[7]), static_cast<std::int16_t>(t[6]),
                              static_cast<std::int16_t>(t[5]), static_cast<std::int16_t>(t[4]),
                              static_cast<std::int16_t>(t[3]), static_cast<std::int16_t>(t[2]),
                              static_cast<std::int16_t>(t[1]), static_cast<std::int16_t>(t[0]));
    bottom_pairs = _mm_set_epi16(static_cast<std::int16_t>(b[7]), static_cast<std::int16_t>(b[6]),
                                 static_cast<std::int16_t>(b[5]), static_cast<std::int16_t>(b[4]),
                                 static_cast<std::int16_t>(b[3]), static_cast<std::int16_t>(b[2]),
                                 static_cast<std::int16_t>(b[1]), static_cast<std::int16_t>(b[0]));
  }
  // The two windows of a block (see kRemapWindow): per output its offset in
  // window A (at ofs[0]) and in window B (ending at ofs[7]), as int16 lanes,
  // and which one holds it (in_b: all ones). False if an output is in
  // neither, or a window's two rows would leave src.
  static bool remap_windows(std::size_t src_bytes, std::ptrdiff_t stride, const std::int32_t* ofs, __m128i& d_a,
                            __m128i& d_b, __m128i& in_b, std::int32_t& base_b) {
    const std::int32_t base_a = ofs[0];
    base_b = ofs[kRemapBlock - 1] - (kRemapWindow - 1);
    const std::size_t last = src_bytes - static_cast<std::size_t>(stride) - 16;  // a row pair's last start
    if (src_bytes < static_cast<std::size_t>(stride) + 16 || base_a < 0 || base_b < 0 ||
        static_cast<std::size_t>(base_a) > last || static_cast<std::size_t>(base_b) > last)
      return false;
    const __m128i o_lo = _mm_loadu_si128(reinterpret_cast<const __m128i*>(ofs));
    const __m128i o_hi = _mm_loadu_si128(reinterpret_cast<const __m128i*>(ofs + 4));
    const __m128i lo = _mm_set1_epi32(-1), hi = _mm_set1_epi32(kRemapWindow);
    const auto in = [&](__m128i d) { return _mm_and_si128(_mm_cmpgt_epi32(d, lo), _mm_cmplt_epi32(d, hi)); };
    const __m128i a_lo = _mm_sub_epi32(o_lo, _mm_set1_epi32(base_a)), a_hi = _mm_sub_epi32(o_hi, _mm_set1_epi32(base_a));
    const __m128i b_lo = _mm_sub_epi32(o_lo, _mm_set1_epi32(base_b)), b_hi = _mm_sub_epi32(o_hi, _mm_set1_epi32(base_b));
    const __m128i in_a16 = _mm_packs_epi32(in(a_lo), in(a_hi)), in_b16 = _mm_packs_epi32(in(b_lo), in(b_hi));
    if (_mm_movemask_epi8(_mm_or_si128(in_a16, in_b16)) != 0xffff) return false;
    d_a = _mm_packs_epi32(a_lo, a_hi);  // lanes not in A saturate; they are not used
    d_b = _mm_packs_epi32(b_lo, b_hi);
    in_b = _mm_andnot_si128(in_a16, in_b16);
    return true;
  }
  // Without SSSE3: only blocks exactly one source pixel apart avoid the
  // gather (four 8-byte loads; a third of EuRoC's blocks).
  static void remap_bilinear_sse2(const std::uint8_t* src, std::size_t src_bytes, std::ptrdiff_t stride,
                                  const std::int32_t* ofs, const std::uint16_t* frac, std::size_t n, std::uint8_t* dst) {
    const __m128i unit = _mm_set_epi16(7, 6, 5, 4, 3, 2, 1, 0);
    std::size_t i = 0;
    for (; i + kRemapBlock <= n; i += kRemapBlock) {
      __m128i top_pairs, bottom_pairs, d_a, d_b, in_b;
      std::int32_t base_b = 0;
      if (remap_windows(src_bytes, stride, ofs + i, d_a, d_b, in_b, base_b) &&
          _mm_movemask_epi8(_mm_cmpeq_epi16(d_a, unit)) == 0xffff) {
        const std::uint8_t* p = src + ofs[i];
        top_pairs = _mm_unpacklo_epi8(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(p)),
                                      _mm_loadl_epi64(reinterpret_cast<const __m128i*>(p + 1)));
        bottom_pairs = _mm_unpacklo_epi8(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(p + stride)),
                                         _mm_loadl_epi64(reinterpret_cast<const __m128i*>(p + stride + 1)));
      } else {
        remap_gather8(src, stride, ofs + i, top_pairs, bottom_pairs);
      }
      remap_interpolate(top_pairs, bottom_pairs, frac + i, dst + i);
    }
    Portable::remap_bilinear(src, src_bytes, stride, ofs + i, frac + i, n - i, dst + i);
  }
  // With SSSE3: pshufb picks both bytes of each pair from one load per row
  // and window; its control bytes are (d, d + 1) per output.
  __attribute__((target("ssse3"))) static __m128i remap_pick(const std::uint8_t* p, __m128i control) {
    return _mm_shuffle_epi8(_mm_loadu_si128(reinterpret_cast<const __m128i*>(p)), control);
  }
  __attribute__((target("ssse3"))) static void remap_bilinear_ssse3(const std::uint8_t* src, std::size_t src_bytes,
                                                                    std::ptrdiff_t stride, const std::int32_t* ofs,
                                                                    const std::uint16_t* frac, std::size_t n,
                                                                    std::uint8_t* dst) {
    const __m128i one = _mm_set1_epi16(1);
    const auto control = [&](__m128i d) { return _mm_or_si128(d, _mm_slli_epi16(_mm_add_epi16(d, one), 8)); };
    std::size_t i = 0;
    for (; i + kRemapBlock <= n; i += kRemapBlock) {
      __m128i top_pairs, bottom_pairs, d_a, d_b, in_b;
      std::int32_t base_b = 0;
      if (remap_windows(src_bytes, stride, ofs + i, d_a, d_b, in_b, base_b)) {
        const __m128i c_a = control(d_a);
        const std::uint8_t* p = src + ofs[i];
        top_pairs = remap_pick(p, c_a);
        bottom_pairs = remap_pick(p + stride, c_a);
        // Blended whether or not a row step is in the block: a third of them
        // have one, at no predictable place.
        const __m128i c_b = control(d_b);
        const std::uint8_t* q = src + base_b;
        top_pairs = _mm_or_si128(_mm_andnot_si128(in_b, top_pairs), _mm_and_si128(in_b, remap_pick(q, c_b)));
        bottom_pairs = _mm_or_si128(_mm_andnot_si128(in_b, bottom_pairs), _mm_and_si128(in_b, remap_pick(q + stride, c_b)));
      } else {
        remap_gather8(src, stride, ofs + i, top_pairs, bottom_pairs);
      }
      remap_interpolate(top_pairs, bottom_pairs, frac + i, dst + i);
    }
    Portable::remap_bilinear(src, src_bytes, stride, ofs + i, frac + i, n - i, dst + i);
  }
  static bool has_ssse3() {
    static const bool kHas = __builtin_cpu_supports("ssse3") != 0;
    return kHas;
  }
  static void remap_bilinear(const std::uint8_t* src, std::size_t src_bytes, std::ptrdiff_t stride,
                             const std::int32_t* ofs, const std::uint16_t* frac, std::size_t n, std::uint8_t* dst) {
    if (has_ssse3()) {
      remap_bilinear_ssse3(src, src_bytes, stride, ofs, frac, n, dst);
    } else {
      remap_bilinear_sse2(src, src_bytes, stride, ofs, frac, n, dst);
    }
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
  // Eight outputs a step: the rows' byte pairs (p00 p01 per output) from one
  // 16-byte load per row and window (kRemapWindow) and a two-register tbl, or
  // gathered; each row interpolated in uint16 (at most 255 * 32), the columns
  // in uint32, and vrshrn's rounding narrow is the + 512 >> 10.
  static void remap_bilinear(const std::uint8_t* src, std::size_t src_bytes, std::ptrdiff_t stride,
                             const std::int32_t* ofs, const std::uint16_t* frac, std::size_t n, std::uint8_t* dst) {
    const uint16x8_t one = vdupq_n_u16(static_cast<std::uint16_t>(kRemapFracOne));
    const uint16x8_t mask = vdupq_n_u16(static_cast<std::uint16_t>(kRemapFracMask));
    const uint32x4_t window = vdupq_n_u32(static_cast<std::uint32_t>(kRemapWindow));
    const uint16x8_t table_b = vdupq_n_u16(static_cast<std::uint16_t>(kRemapWindow + 1));  // B's bytes follow A's
    const bool fits = src_bytes >= static_cast<std::size_t>(stride) + 16;
    const std::size_t last = fits ? src_bytes - static_cast<std::size_t>(stride) - 16 : 0;  // a row pair's last start
    std::size_t i = 0;
    for (; i + kRemapBlock <= n; i += kRemapBlock) {
      uint8x16_t top_pairs, bottom_pairs;
      const std::int32_t base_a = ofs[i], base_b = ofs[i + kRemapBlock - 1] - (kRemapWindow - 1);
      bool shuffled = false;
      if (fits && base_a >= 0 && base_b >= 0 && static_cast<std::size_t>(base_a) <= last &&
          static_cast<std::size_t>(base_b) <= last) {
        // Unsigned differences: an offset before a window's start wraps to a large value.
        const int32x4_t o_lo = vld1q_s32(ofs + i), o_hi = vld1q_s32(ofs + i + 4);
        const uint32x4_t a_lo = vreinterpretq_u32_s32(vsubq_s32(o_lo, vdupq_n_s32(base_a)));
        const uint32x4_t a_hi = vreinterpretq_u32_s32(vsubq_s32(o_hi, vdupq_n_s32(base_a)));
        const uint32x4_t b_lo = vreinterpretq_u32_s32(vsubq_s32(o_lo, vdupq_n_s32(base_b)));
        const uint32x4_t b_hi = vreinterpretq_u32_s32(vsubq_s32(o_hi, vdupq_n_s32(base_b)));
        const uint16x8_t in_a = vcombine_u16(vmovn_u32(vcltq_u32(a_lo, window)), vmovn_u32(vcltq_u32(a_hi, window)));
        const uint16x8_t in_b = vcombine_u16(vmovn_u32(vcltq_u32(b_lo, window)), vmovn_u32(vcltq_u32(b_hi, window)));
        if (vminvq_u16(vorrq_u16(in_a, in_b)) != 0) {
          // Index into {A, B}: d in A, or 16 + d in B.
          const uint16x8_t d = vbslq_u16(in_a, vcombine_u16(vmovn_u32(a_lo), vmovn_u32(a_hi)),
                                         vaddq_u16(vcombine_u16(vmovn_u32(b_lo), vmovn_u32(b_hi)), table_b));
          const uint8x16_t control = vreinterpretq_u8_u16(vorrq_u16(d, vshlq_n_u16(vaddq_u16(d, vdupq_n_u16(1)), 8)));
          const uint8x16x2_t top_rows = {{vld1q_u8(src + base_a), vld1q_u8(src + base_b)}};
          const uint8x16x2_t bottom_rows = {{vld1q_u8(src + base_a + stride), vld1q_u8(src + base_b + stride)}};
          top_pairs = vqtbl2q_u8(top_rows, control);
          bottom_pairs = vqtbl2q_u8(bottom_rows, control);
          shuffled = true;
        }
      }
      if (!shuffled) {
        std::uint16_t t[kRemapBlock], b[kRemapBlock];
        for (std::size_t k = 0; k < kRemapBlock; ++k) remap_gather(src, stride, ofs[i + k], t[k], b[k]);
        std::uint8_t tb[2 * kRemapBlock], bb[2 * kRemapBlock];
        std::memcpy(tb, t, sizeof(tb));
        std::memcpy(bb, b, sizeof(bb));
        top_pairs = vld1q_u8(tb);
        bottom_pairs = vld1q_u8(bb);
      }
      // Split each pair into its first and second bytes.
      const uint8x8x2_t tp = vuzp_u8(vget_low_u8(top_pairs), vget_high_u8(top_pairs));
      const uint8x8x2_t bp = vuzp_u8(vget_low_u8(bottom_pairs), vget_high_u8(bottom_pairs));
      const uint16x8_t f = vld1q_u16(frac + i);
      const uint16x8_t ax = vandq_u16(f, mask), ay = vshrq_n_u16(f, kRemapFracBits);
      const uint16x8_t wx0 = vsubq_u16(one, ax), wy0 = vsubq_u16(one, ay);
      const uint16x8_t top = vmlaq_u16(vmulq_u16(vmovl_u8(tp.val[0]), wx0), vmovl_u8(tp.val[1]), ax);
      const uint16x8_t bottom = vmlaq_u16(vmulq_u16(vmovl_u8(bp.val[0]), wx0), vmovl_u8(bp.val[1]), ax);
      const uint32x4_t v_lo = vmlal_u16(vmull_u16(vget_low_u16(top), vget_low_u16(wy0)), vget_low_u16(bottom), vget_low_u16(ay));
      const uint32x4_t v_hi = vmlal_high_u16(vmull_high_u16(top, wy0), bottom, ay);
      const uint16x8_t v = vcombine_u16(vrshrn_n_u32(v_lo, kRemapShift), vrshrn_n_u32(v_hi, kRemapShift));
      vst1_u8(dst + i, vmovn_u16(v));
    }
    Portable::remap_bilinear(src, src_bytes, stride, ofs + i, frac + i, n - i, dst + i);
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
