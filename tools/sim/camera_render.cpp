#include "tools/sim/camera_render.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

#include "tools/sim/rng.hpp"

namespace rivermap::sim {

namespace {

using Vec3f = Eigen::Vector3d;  // colours: linear RGB radiance (1 ~ a bright sky)

constexpr double kPi = std::numbers::pi;
constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kDeg = kPi / 180.0;

// Terrain, as World::terrain_height_m builds it (the test checks the two agree).
constexpr double kBankSlope = 0.8;        // [1] rise per metre from the water's edge
constexpr double kBrushMax_m = 0.25;      // [m] highest brush bump (0.15 + 0.1)
constexpr double kHeightPerExcess = 1.05; // [1] h <= this * (distance beyond the edge)
constexpr double kLipExcess = 1.6;        // [1] |grad| of the distance beyond the edge (curved centerline)
constexpr double kLipHeight = 2.2;        // [1] |grad h|: bank slope, brush bumps
constexpr double kMinStep_m = 0.05;       // terrain march: smallest step near the camera
constexpr double kMinStepPerRange = 0.005;  // ... growing with range (a few pixel footprints)
constexpr double kMinStepReflected_m = 0.15;       // ... for reflected rays (only shading depends on them)
constexpr double kMinStepPerRangeReflected = 0.01;
constexpr int kMaxMarchSteps = 600;
constexpr int kRefineSteps = 2;           // false-position refinements of a terrain crossing
constexpr double kBoundPerExcess = kBankSlope + kBrushMax_m;  // [1] slope in excess of bank + brush-max bound
constexpr double kLipBrush = 0.75;        // [1] |grad| of the brush bumps (0.15 (1.73 + 2.40) + 0.1 * 1.10)
constexpr double kLutStep_m = 0.05;       // centerline table spacing (interpolation error ~1e-5 m)
constexpr double kLutMargin_m = 260.0;    // table reaches this far beyond both ends of the river

// Shadow map.
constexpr double kShadowCell_m = 0.25;
constexpr double kShadowMarginX_m = 50.0;
constexpr double kShadowMarginY_m = 60.0;
constexpr double kCrownDensity_per_m = 0.35;  // foliage extinction: a 8 m chord lets ~6% through

// Camera / binning.
constexpr double kNear_m = 1e-3;
constexpr int kRowBlock = 8;
constexpr double kTiltClamp = 2.0;        // ripple normal tilt clamped at this many RMS
constexpr double kOffAxisGain = 1.6;      // pixels per radian at the image corner / fx
constexpr double kMinReflectZ = 0.01;     // reflected rays stay above the water

// Lighting (linear radiance units; the sky near the zenith is ~0.5-1).
constexpr double kSunIrradiance = 3.2;
constexpr double kSunDiscCos = 0.99996;   // ~0.5 deg radius
constexpr double kSunDiscRadiance = 60.0;
constexpr double kSunGlow = 1.6;
constexpr double kSunGlowSharpness = 60.0;
constexpr double kCloudHeight_m = 1500.0;
constexpr double kFresnelF0 = 0.02;       // water, normal incidence
constexpr double kFoliageWrap = 0.35;     // wrap lighting: light through leaves
constexpr double kNyquist = 2.0;          // octave fades out below this many footprints per wavelength
const Vec3f kSunColour(1.0, 0.96, 0.88);
const Vec3f kAmbient(0.30, 0.36, 0.46);
const Vec3f kZenith(0.18, 0.32, 0.75);
const Vec3f kHorizon(0.70, 0.78, 0.88);

// Materials (albedo, linear).
const Vec3f kGrassA(0.07, 0.14, 0.035);
const Vec3f kGrassB(0.14, 0.19, 0.05);
const Vec3f kDryBrush(0.20, 0.16, 0.08);
const Vec3f kMud(0.11, 0.085, 0.06);
const Vec3f kLeafDark(0.035, 0.09, 0.025);
const Vec3f kLeafLight(0.11, 0.19, 0.04);
const Vec3f kBark(0.13, 0.10, 0.075);
const Vec3f kBranch(0.07, 0.05, 0.035);
const Vec3f kSteel(0.22, 0.23, 0.24);
const Vec3f kRust(0.28, 0.12, 0.05);
const Vec3f kWood(0.26, 0.17, 0.10);
const Vec3f kHullWhite(0.75, 0.75, 0.72);
const Vec3f kHullRed(0.55, 0.06, 0.05);
const Vec3f kDeck(0.35, 0.30, 0.24);

constexpr int kGammaLutBits = 16;
constexpr double kGamma = 2.2;
constexpr double kMinExposure_us = 20.0;
constexpr double kMaxGain_db = 12.0;
constexpr double kAeMaxStep = 4.0;         // AE never changes the exposure by more than this per frame

inline double clamp01(double v) { return std::clamp(v, 0.0, 1.0); }
inline double smoothstep(double a, double b, double x) {
  const double t = clamp01((x - a) / (b - a));
  return t * t * (3 - 2 * t);
}
inline Vec3f mix(const Vec3f& a, const Vec3f& b, double t) { return a + (b - a) * t; }

// Integer lattice hash (fixed in world coordinates).
inline std::uint32_t hash3(std::int32_t x, std::int32_t y, std::int32_t z, std::uint32_t seed) {
  std::uint32_t h = seed ^ (static_cast<std::uint32_t>(x) * 0x8da6b343u) ^ (static_cast<std::uint32_t>(y) * 0xd8163841u) ^
                    (static_cast<std::uint32_t>(z) * 0xcb1ab31fu);
  h ^= h >> 16;
  h *= 0x7feb352du;
  h ^= h >> 15;
  h *= 0x846ca68bu;
  h ^= h >> 16;
  return h;
}
inline double hashf(std::int32_t x, std::int32_t y, std::int32_t z, std::uint32_t seed) {
  return static_cast<double>(hash3(x, y, z, seed) >> 8) * (1.0 / 16777216.0);
}
inline std::uint64_t mix64(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

inline double fade(double t) { return t * t * (3 - 2 * t); }

// Value noise in [0, 1].
double vnoise2(double x, double y, std::uint32_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const auto ix = static_cast<std::int32_t>(fx), iy = static_cast<std::int32_t>(fy);
  const double tx = fade(x - fx), ty = fade(y - fy);
  const double a = hashf(ix, iy, 0, seed), b = hashf(ix + 1, iy, 0, seed);
  const double c = hashf(ix, iy + 1, 0, seed), d = hashf(ix + 1, iy + 1, 0, seed);
  return a + (b - a) * tx + (c - a) * ty + (a - b - c + d) * tx * ty;
}
double vnoise3(double x, double y, double z, std::uint32_t seed) {
  const double fx = std::floor(x), fy = std::floor(y), fz = std::floor(z);
  const auto ix = static_cast<std::int32_t>(fx), iy = static_cast<std::int32_t>(fy), iz = static_cast<std::int32_t>(fz);
  const double tx = fade(x - fx), ty = fade(y - fy), tz = fade(z - fz);
  double v[2];
  for (int k = 0; k < 2; ++k) {
    const double a = hashf(ix, iy, iz + k, seed), b = hashf(ix + 1, iy, iz + k, seed);
    const double c = hashf(ix, iy + 1, iz + k, seed), d = hashf(ix + 1, iy + 1, iz + k, seed);
    v[k] = a + (b - a) * tx + (c - a) * ty + (a - b - c + d) * tx * ty;
  }
  return v[0] + (v[1] - v[0]) * tz;
}

// Octave weight: 1 while the wavelength spans many pixel footprints, fading to
// 0 (the octave's mean) below kNyquist footprints, so distant texture does not shimmer.
inline double octave_weight(double wavelength_m, double footprint_m) {
  return clamp01(wavelength_m / (kNyquist * footprint_m) - 1.0);
}

// fbm in [0, 1] (mean 0.5) with footprint-faded octaves.
double fbm2(double x, double y, double freq, int octaves, double footprint_m, std::uint32_t seed) {
  double sum = 0, amp = 0.5;
  for (int i = 0; i < octaves; ++i) {
    const double w = octave_weight(1.0 / freq, footprint_m);
    if (w <= 0) break;
    sum += amp * w * (vnoise2(x * freq, y * freq, seed + i) - 0.5);
    freq *= 2.03;
    amp *= 0.5;
  }
  return 0.5 + sum * 1.6;
}
double fbm3(const Vec3& p, double freq, int octaves, double footprint_m, std::uint32_t seed) {
  double sum = 0, amp = 0.5;
  for (int i = 0; i < octaves; ++i) {
    const double w = octave_weight(1.0 / freq, footprint_m);
    if (w <= 0) break;
    sum += amp * w * (vnoise3(p.x() * freq, p.y() * freq, p.z() * freq, seed + i) - 0.5);
    freq *= 2.03;
    amp *= 0.5;
  }
  return 0.5 + sum * 1.6;
}

// Ray-primitive tests, the same geometry as World::raycast.
double ray_sphere(const Vec3& o, const Vec3& d, const Vec3& c, double r, Vec3& n) {
  const Vec3 oc = o - c;
  const double b = oc.dot(d);
  const double q = oc.squaredNorm() - r * r;
  const double disc = b * b - q;
  if (disc < 0) return kInf;
  const double s = std::sqrt(disc);
  double t = -b - s;
  if (t <= 1e-9) t = -b + s;
  if (t <= 1e-9) return kInf;
  n = (o + t * d - c) / r;
  return t;
}

double ray_capsule(const Vec3& o, const Vec3& d, const Vec3& a, const Vec3& b, double r, Vec3& n) {
  const Vec3 ba = b - a;
  const Vec3 oa = o - a;
  const double baba = ba.dot(ba);
  const double bard = ba.dot(d);
  const double baoa = ba.dot(oa);
  const double rdoa = d.dot(oa);
  const double oaoa = oa.dot(oa);
  const double qa = baba - bard * bard;
  const double qb = baba * rdoa - baoa * bard;
  const double qc = baba * oaoa - baoa * baoa - r * r * baba;
  double best = kInf;
  if (qa > 1e-12) {
    const double h = qb * qb - qa * qc;
    if (h < 0) return kInf;  // misses the infinite cylinder, hence the caps too
    const double t = (-qb - std::sqrt(h)) / qa;
    const double y = baoa + t * bard;
    if (t > 1e-9 && y > 0 && y < baba) {
      n = (o + t * d - (a + ba * (y / baba))) / r;
      return t;
    }
  }
  Vec3 nc;
  const double ta = ray_sphere(o, d, a, r, nc);
  if (ta < best) {
    best = ta;
    n = nc;
  }
  const double tb = ray_sphere(o, d, b, r, nc);
  if (tb < best) {
    best = tb;
    n = nc;
  }
  return best;
}

double ray_box(const Vec3& o, const Vec3& d, const Vec3& lo, const Vec3& hi, Vec3& n) {
  double t0 = -kInf, t1 = kInf;
  int axis = 0;
  double sign = 1.0;
  for (int i = 0; i < 3; ++i) {
    if (std::fabs(d[i]) < 1e-12) {
      if (o[i] < lo[i] || o[i] > hi[i]) return kInf;
      continue;
    }
    double a = (lo[i] - o[i]) / d[i];
    double b = (hi[i] - o[i]) / d[i];
    double s = -1.0;
    if (a > b) {
      std::swap(a, b);
      s = 1.0;
    }
    if (a > t0) {
      t0 = a;
      axis = i;
      sign = s;
    }
    t1 = std::min(t1, b);
    if (t0 > t1) return kInf;
  }
  if (t0 <= 1e-9) return kInf;
  n = Vec3::Zero();
  n[axis] = sign;
  return t0;
}

template <class P>
double intersect(const P& pr, const Vec3& o, const Vec3& d, Vec3& n) {
  switch (pr.kind) {
    case msg::OBSTACLE_CANOPY: return ray_sphere(o, d, pr.p0, pr.radius_m, n);
    case msg::OBSTACLE_BRIDGE:
    case msg::OBSTACLE_PIER:
    case msg::OBSTACLE_BOAT: return ray_box(o, d, pr.p0, pr.p1, n);
    default: return ray_capsule(o, d, pr.p0, pr.p1, pr.radius_m, n);
  }
}

// sin to ~4e-6 (range reduction to [-pi/2, pi/2], odd Taylor polynomial):
// the terrain march evaluates the brush bumps a lot.
inline double fast_sin(double x) {
  constexpr double kRound = 0x1.8p52;  // adding and subtracting rounds to the nearest integer (|x| << 2^51)
  const double k = (x * (1.0 / kPi) + kRound) - kRound;
  double r = x - k * kPi;  // [-pi/2, pi/2], sin(x) = (-1)^k sin(r)
  const double r2 = r * r;
  const double p =
      r * (1 + r2 * (-1.0 / 6 + r2 * (1.0 / 120 + r2 * (-1.0 / 5040 + r2 * (1.0 / 362880)))));
  return (static_cast<std::int64_t>(k) & 1) ? -p : p;
}
inline double fast_cos(double x) { return fast_sin(x + 0.5 * kPi); }

// The brush bumps of World::terrain_height_m and their gradient.
inline double brush_m(double x, double y, double* gx, double* gy) {
  const double a = 1.7 * x + 0.3 * y, b = 2.3 * y - 0.7 * x, c = 0.9 * x * 0.5 + y;
  const double sa = fast_sin(a), sb = fast_sin(b), sc = fast_sin(c);
  const double v = 0.15 * sa * sb + 0.1 * sc;
  if (gx != nullptr) {
    const double ca = fast_cos(a), cb = fast_cos(b), cc = fast_cos(c);
    *gx = 0.15 * (ca * 1.7 * sb + sa * cb * -0.7) + 0.1 * cc * 0.45;
    *gy = 0.15 * (ca * 0.3 * sb + sa * cb * 2.3) + 0.1 * cc;
  }
  return v;
}

// Corners of a primitive's bounding box, optionally mirrored about z = 0.
int prim_corners(const Primitive& p, bool mirror, Vec3* out) {
  Vec3 lo, hi;
  if (p.kind == msg::OBSTACLE_CANOPY) {
    lo = p.p0.array() - p.radius_m;
    hi = p.p0.array() + p.radius_m;
  } else if (p.kind == msg::OBSTACLE_BRIDGE || p.kind == msg::OBSTACLE_PIER || p.kind == msg::OBSTACLE_BOAT) {
    lo = p.p0;
    hi = p.p1;
  } else {
    lo = p.p0.cwiseMin(p.p1).array() - p.radius_m;
    hi = p.p0.cwiseMax(p.p1).array() + p.radius_m;
  }
  int n = 0;
  for (int i = 0; i < 8; ++i) {
    Vec3 c((i & 1) ? hi.x() : lo.x(), (i & 2) ? hi.y() : lo.y(), (i & 4) ? hi.z() : lo.z());
    if (mirror) c.z() = -c.z();
    out[n++] = c;
  }
  return n;
}

// Exact bounds of x/z and y/z over a sphere (centre c in the camera frame,
// radius r), from the tangent planes through the optical centre. Returns -1
// when the sphere is wholly behind the camera, 0 when it reaches the camera
// plane (no finite bound), 1 with the bounds.
int sphere_rect(const Vec3& c, double r, double& lo_x, double& hi_x, double& lo_y, double& hi_y) {
  if (c.z() + r <= kNear_m) return -1;
  // A tangent direction within 90 deg of the axis exists on both sides only when
  // the sphere is wholly in front: both in the xz and the yz plane.
  if (c.z() - r <= kNear_m) return 0;
  for (int axis = 0; axis < 2; ++axis) {
    const double a = c[axis], z = c.z();
    const double d2 = a * a + z * z;
    const double theta = std::atan2(a, z), alpha = std::asin(std::min(1.0, r / std::sqrt(d2)));
    if (theta - alpha <= -kPi / 2 + 1e-6 || theta + alpha >= kPi / 2 - 1e-6) return 0;
    (axis == 0 ? lo_x : lo_y) = std::tan(theta - alpha);
    (axis == 0 ? hi_x : hi_y) = std::tan(theta + alpha);
  }
  return 1;
}

}  // namespace

CameraRenderParams camera_render_params(std::uint64_t seed) {
  Rng rng(seed * 0x9E3779B97F4A7C15ULL + 0xCA3E7A);
  CameraRenderParams p;
  p.sun_azimuth_rad = rng.uniform(0, 2 * kPi);
  p.sun_elevation_rad = rng.uniform(25, 60) * kDeg;
  p.cloud_cover = rng.uniform(0.15, 0.6);
  p.ripple_slope_rad = rng.uniform(0.005, 0.009);
  p.ripple_wavelength_m = rng.uniform(0.6, 1.4);
  p.ripple_speed_mps = rng.uniform(0.25, 0.5);
  p.water_albedo = p.water_albedo * rng.uniform(0.8, 1.25);
  return p;
}

// The per-pixel work: tracing and shading, read-only on the renderer.
struct RenderKernel {
  const CameraRenderer& r;
  const CameraRenderer::Frame& f;

  enum Kind { kSky, kWater, kTerrain, kPrim };
  struct TraceHit {
    double t;
    Kind kind;
    const CameraRenderer::FramePrim* prim;
    Vec3 n;
  };

  void lut(double x, double& c, double& k, double& hw) const {
    const double fi = std::clamp((x - r.lut_x0_m_) * (1.0 / kLutStep_m), 0.0, r.lut_max_i_);
    const auto i = static_cast<std::size_t>(fi);
    const double a = fi - static_cast<double>(i);
    const CameraRenderer::LutEntry& e = r.lut_[i];
    c = e.c + a * e.dc;
    k = e.k + a * e.dk;
    hw = e.hw + a * e.dhw;
  }
  // Distance beyond the water's edge (< 0 over the water).
  double excess(double x, double y) const {
    double c, k, hw;
    lut(x, c, k, hw);
    return std::fabs((y - c) * k) - hw;
  }
  double height(double x, double y, double ex) const {
    if (ex <= 0) return 0.0;
    return std::min(r.bank_top_m_, kBankSlope * ex) + std::max(0.0, brush_m(x, y, nullptr, nullptr)) * std::min(1.0, ex);
  }

  // Terrain/water along o + t d, t in (0, t_end): kWater, kTerrain or kSky (none).
  // A conservative march (steps bounded by Lipschitz constants of the terrain,
  // never below the pixel-footprint minimum step); a crossing is refined by
  // false position (the terrain is smooth at the scale of a step).
  // min_step_m / min_step_per_range: the step floor (coarser for reflected rays).
  Kind march(const Vec3& o, const Vec3& d, double t_end, double min_step_m, double min_step_per_range,
             double& t_hit) const {
    double ta = 0, tb = t_end, t_zero = kInf;
    const double dz = d.z();
    if (dz < 0) {
      if (o.z() > r.hmax_m_) ta = (o.z() - r.hmax_m_) / -dz;
      t_zero = o.z() / -dz;
      tb = std::min(tb, t_zero);
    } else {
      if (o.z() >= r.hmax_m_) return kSky;
      if (dz > 0) tb = std::min(tb, (r.hmax_m_ - o.z()) / dz);
    }
    if (ta >= tb) return kSky;
    const bool reaches_water = t_zero <= t_end;
    const double dxy = std::sqrt(d.x() * d.x() + d.y() * d.y());
    const double adz = std::fabs(dz);
    const double inv_rate_g = 1.0 / (adz + kHeightPerExcess * kLipExcess * dxy);
    const double inv_rate_h = 1.0 / (adz + kLipHeight * dxy);
    const double inv_rate_b = 1.0 / (adz + kBoundPerExcess * kLipExcess * dxy);
    const double inv_rate_p = 1.0 / (adz + kLipBrush * dxy);
    const double inv_exit_p = dxy > 0 ? 1.0 / (kLipExcess * dxy) : kInf;
    const double bank_top = r.bank_top_m_, ex_plateau = r.ex_plateau_m_;
    double t = ta, prev = ta, gap_prev = o.z() + ta * dz;
    for (int it = 0; it < kMaxMarchSteps; ++it) {
      const double px = o.x() + t * d.x(), py = o.y() + t * d.y(), pz = o.z() + t * dz;
      double c, k, hw;
      lut(px, c, k, hw);
      const double ex = std::fabs((py - c) * k) - hw;
      // Conservative bound: below the terrain needs z < 1.05 * excess.
      double step = (pz - kHeightPerExcess * ex) * inv_rate_g;
      double gap = pz;
      if (ex > 0) {
        const double base = std::min(bank_top, kBankSlope * ex);
        const double m = std::min(1.0, ex);
        // Cheap upper bound of the terrain (the brush at its highest): far
        // above it the brush need not be evaluated.
        const double gap_b = pz - base - kBrushMax_m * m;
        if (gap_b > kBrushMax_m) {
          gap = gap_b;
          step = std::max(step, gap_b * inv_rate_b);
        } else {
          gap = pz - base - std::max(0.0, brush_m(px, py, nullptr, nullptr)) * m;
          if (gap < 0) {
            t_hit = refine(o, d, prev, gap_prev, t, gap);
            return kTerrain;
          }
          step = std::max(step, gap * inv_rate_h);
          // On the plateau (bank top reached, full brush) only the brush varies.
          if (ex > ex_plateau) step = std::max(step, std::min(gap * inv_rate_p, (ex - ex_plateau) * inv_exit_p));
        }
      } else if (t >= tb && reaches_water) {
        t_hit = t_zero;
        return kWater;
      }
      if (t >= tb) break;
      // The step bounds certify [t, t + step]: at the end of the interval the
      // ray is above the terrain, or over the water if it is at z = 0.
      if (t + step >= tb) {
        if (!reaches_water) break;
        t_hit = t_zero;
        return kWater;
      }
      prev = t;
      gap_prev = gap;
      t = std::min(tb, t + std::max(step, std::max(min_step_m, min_step_per_range * t)));
    }
    return kSky;
  }

  // Terrain crossing between lo (above, gap_lo >= 0) and hi (below, gap_hi < 0):
  // Illinois false position on the gap z - h.
  double refine(const Vec3& o, const Vec3& d, double lo, double gap_lo, double hi, double gap_hi) const {
    int side = 0;
    for (int i = 0; i < kRefineSteps; ++i) {
      const double mid = lo + (hi - lo) * gap_lo / (gap_lo - gap_hi);
      if (!(mid > lo && mid < hi)) break;
      const double qx = o.x() + mid * d.x(), qy = o.y() + mid * d.y();
      const double g = o.z() + mid * d.z() - height(qx, qy, excess(qx, qy));
      if (g < 0) {
        hi = mid;
        gap_hi = g;
        if (side == -1) gap_lo *= 0.5;
        side = -1;
      } else {
        lo = mid;
        gap_lo = g;
        if (side == 1) gap_hi *= 0.5;
        side = 1;
      }
    }
    return hi;
  }

  TraceHit trace(const Vec3& o, const Vec3& d, double t_max, const std::uint32_t* items, std::uint32_t n_items,
                 const CameraRenderer::FramePrim* prims, double near_offset_m, int u, int v) const {
    TraceHit h{t_max, kSky, nullptr, Vec3::UnitZ()};
    Vec3 n;
    for (std::uint32_t j = 0; j < n_items; ++j) {
      const CameraRenderer::FramePrim& p = prims[items[j]];
      if (p.near_m - near_offset_m >= h.t) break;  // sorted by near_m: nothing nearer follows
      if (u < p.u0 || u > p.u1 || v < p.v0 || v > p.v1) continue;
      const double t = intersect(p, o, d, n);
      if (t < h.t) {
        h.t = t;
        h.kind = kPrim;
        h.prim = &p;
        h.n = n;
      }
    }
    double t_ground;
    const bool reflected = near_offset_m > 0;
    const Kind g = march(o, d, h.t, reflected ? kMinStepReflected_m : kMinStep_m,
                         reflected ? kMinStepPerRangeReflected : kMinStepPerRange, t_ground);
    if (g != kSky) {
      h.t = t_ground;
      h.kind = g;
      h.prim = nullptr;
    }
    return h;
  }

  Vec3f sky(const Vec3& d) const {
    const double up = std::max(0.0, d.z());
    Vec3f c = mix(kHorizon, kZenith, std::sqrt(up));
    const double cs = d.dot(r.sun_);
    if (up > 0.02 && r.params_.cloud_cover > 0) {
      const double s = kCloudHeight_m / d.z();
      const double u = d.x() * s, v = d.y() * s;
      const double n = fbm2(u, v, 1.0 / 900.0, 4, s * 1e-3, 0xC10D);
      const double cover = smoothstep(1.0 - r.params_.cloud_cover, 1.0 - r.params_.cloud_cover + 0.25, n) *
                           smoothstep(0.02, 0.15, up);
      const double lit = 0.8 + 0.2 * vnoise2(u * (1.0 / 500.0), v * (1.0 / 500.0), 0xC10E);
      c = mix(c, Vec3f(0.95, 0.95, 0.97) * lit, cover * 0.9);
    }
    c += kSunColour * (kSunGlow * std::exp((cs - 1.0) * kSunGlowSharpness));
    if (cs > kSunDiscCos) c += kSunColour * kSunDiscRadiance;
    return c;
  }

  Vec3f lit(const Vec3f& albedo, const Vec3& n, double sun_vis, double ambient_occ) const {
    const double ns = std::max(0.0, n.dot(r.sun_));
    return albedo.cwiseProduct(kSunColour * (kSunIrradiance * ns * sun_vis) +
                               kAmbient * ((0.6 + 0.4 * n.z()) * ambient_occ));
  }

  Vec3f terrain(const Vec3& p, const Vec3& d, double range_m) const {
    double c, k, hw;
    lut(p.x(), c, k, hw);
    const double lat = (p.y() - c) * k;
    const double ex = std::fabs(lat) - hw;
    double bgx = 0, bgy = 0;
    const double br = brush_m(p.x(), p.y(), &bgx, &bgy);
    constexpr double e = 0.05;
    const double ex_gx = (excess(p.x() + e, p.y()) - excess(p.x() - e, p.y())) / (2 * e);
    const double ex_gy = (std::fabs((p.y() + e - c) * k) - std::fabs((p.y() - e - c) * k)) / (2 * e);
    double gx = 0, gy = 0;
    if (kBankSlope * ex < r.bank_top_m_) {
      gx += kBankSlope * ex_gx;
      gy += kBankSlope * ex_gy;
    }
    if (br > 0) {
      const double m = std::min(1.0, ex);
      gx += bgx * m + (ex < 1 ? br * ex_gx : 0.0);
      gy += bgy * m + (ex < 1 ? br * ex_gy : 0.0);
    }
    const Vec3 n = Vec3(-gx, -gy, 1.0).normalized();
    const double h = std::min(r.bank_top_m_, kBankSlope * ex) + std::max(0.0, br) * std::min(1.0, ex);
    const double fp = range_m / r.cam_.fx_px / std::max(0.15, std::fabs(n.dot(d)));

    // Grass and brush: patches of greens and browns, clumps, fine blades.
    const double patch = fbm2(p.x(), p.y(), 0.25, 2, fp, 11);
    const double dry = smoothstep(0.55, 0.75, fbm2(p.x(), p.y(), 0.6, 2, fp, 23));
    Vec3f a = mix(mix(kGrassA, kGrassB, patch), kDryBrush, dry);
    const double clump = fbm2(p.x(), p.y(), 2.2, 4, fp, 37);
    a *= 0.45 + 1.1 * clump;
    // Mud and wet earth on the bank slope near the water.
    const double mud_w = 1.0 - smoothstep(0.25, 0.9 + 0.4 * patch, h);
    if (mud_w > 0) {
      const Vec3f mud = kMud * ((0.6 + 0.8 * fbm2(p.x(), p.y(), 3.0, 2, fp, 41)) * (h < 0.1 ? 0.6 : 1.0));
      a = mix(a, mud, mud_w);
    }
    const double vis = r.sun_visibility(p.x(), p.y());
    return lit(a, n, vis, 0.45 + 0.55 * vis);
  }

  Vec3f object(const CameraRenderer::FramePrim& pr, const Vec3& p, const Vec3& n, const Vec3& d, double range_m) const {
    const double fp = range_m / r.cam_.fx_px / std::max(0.15, std::fabs(n.dot(d)));
    switch (pr.kind) {
      case msg::OBSTACLE_CANOPY: {
        // Leaf clumps with dark gaps (the interior), lighter and darker trees.
        const double leaf = fbm3(p, 1.6, 4, fp, 101 + pr.index);
        const double clump = smoothstep(0.32, 0.68, leaf);
        const Vec3f a = mix(kLeafDark, kLeafLight, vnoise3(p.x() * 0.25, p.y() * 0.25, p.z() * 0.25, 7 + pr.index)) *
                        (0.2 + 0.9 * clump);
        const double wrap = std::max(0.0, (n.dot(r.sun_) + kFoliageWrap) / (1 + kFoliageWrap));
        return a.cwiseProduct(kSunColour * (kSunIrradiance * wrap * (0.35 + 0.65 * clump)) +
                              kAmbient * (0.55 + 0.45 * n.z()));
      }
      case msg::OBSTACLE_TRUNK: {
        const double bark = fbm3(Vec3(p.x() * 6.0, p.y() * 6.0, p.z() * 0.7), 1.0, 4, fp * 6.0, 203);
        const Vec3f a = kBark * (0.45 + 0.9 * bark);
        return lit(a, n, r.sun_visibility(p.x(), p.y()), 0.7);
      }
      case msg::OBSTACLE_BRIDGE: {
        const double rust = smoothstep(0.55, 0.8, fbm3(p, 0.8, 5, fp, 307));
        Vec3f a = mix(kSteel, kRust, rust) * (0.8 + 0.4 * fbm3(p, 6.0, 3, fp, 311));
        // Stiffeners every metre across the river and rivet lines.
        const double sy = p.y() - std::floor(p.y());
        if (sy < 0.08) a *= 0.45;
        const double sz = std::fmod(p.z() + 100.0, 0.3);
        if (sz < 0.03 && std::fabs(n.z()) < 0.5) a *= 0.6;
        return lit(a, n, 1.0, 0.8);
      }
      case msg::OBSTACLE_PIER: {
        const double plank = std::floor(p.y() / 0.22);
        const double tone = hashf(static_cast<std::int32_t>(plank), 0, 0, 409);
        const double grain = fbm2(p.x() * 1.0, p.y() * 12.0, 3.0, 3, fp, 419);
        Vec3f a = kWood * ((0.6 + 0.6 * tone) * (0.7 + 0.6 * grain));
        if (p.y() / 0.22 - plank < 0.1) a *= 0.35;  // gaps between planks
        return lit(a, n, r.sun_visibility(p.x(), p.y()), 0.8);
      }
      case msg::OBSTACLE_BOAT: {
        const bool red = (pr.index & 1u) != 0;
        const Vec3f hull = red ? kHullRed : kHullWhite;
        const Vec3f stripe = red ? kHullWhite : kHullRed;
        Vec3f a = hull;
        if (n.z() > 0.5) a = kDeck * (0.7 + 0.6 * fbm2(p.x(), p.y(), 2.0, 3, fp, 503));
        else if (p.z() > pr.p1.z() - 0.15) a = stripe;
        else if (p.z() < 0.12) a *= 0.5;  // waterline grime
        return lit(a, n, r.sun_visibility(p.x(), p.y()), 0.8);
      }
      default: {  // branches and vines
        const Vec3f a = kBranch * (0.7 + 0.6 * fbm3(p, 8.0, 2, fp, 601));
        return lit(a, n, 1.0, 0.8);
      }
    }
  }

  Vec3f haze(const Vec3f& c, double range_m) const {
    const double tr = std::exp(-range_m / r.params_.haze_distance_m);
    return c * tr + kHorizon * (1 - tr);
  }

  // Radiance of a non-water hit (or the sky) at total path length range_m.
  Vec3f surface(const TraceHit& h, const Vec3& o, const Vec3& d, double range_before_m) const {
    if (h.kind == kSky) return sky(Vec3(d.x(), d.y(), std::max(d.z(), 0.0)).normalized());
    const Vec3 p = o + h.t * d;
    const double range = range_before_m + h.t;
    if (h.kind == kTerrain) return haze(terrain(p, d, range), range);
    return haze(object(*h.prim, p, h.n, d, range), range);
  }

  // Ripple normal at a water point (waves moving with time, faded by footprint).
  Vec3 ripple_normal(const Vec3& p, double footprint_m) const {
    const CameraRenderParams& q = r.params_;
    if (q.ripple_slope_rad <= 0) return Vec3::UnitZ();
    constexpr int kWaves = 4;
    constexpr double kDir[kWaves][2] = {{0.96, 0.28}, {0.42, -0.91}, {-0.70, 0.71}, {0.05, 1.0}};
    constexpr double kLen[kWaves] = {1.0, 0.62, 0.41, 1.7};
    double sx = 0, sy = 0;
    const double amp = q.ripple_slope_rad * std::sqrt(2.0 / kWaves);
    for (int i = 0; i < kWaves; ++i) {
      const double lambda = q.ripple_wavelength_m * kLen[i];
      const double w = octave_weight(lambda, footprint_m);
      if (w <= 0) continue;
      const double kk = 2 * kPi / lambda;
      const double ph = kk * (kDir[i][0] * p.x() + kDir[i][1] * p.y()) - kk * q.ripple_speed_mps * std::sqrt(kLen[i]) * f.t_s;
      const double s = amp * w * fast_cos(ph);
      sx += s * kDir[i][0];
      sy += s * kDir[i][1];
    }
    const double tilt = std::sqrt(sx * sx + sy * sy), lim = kTiltClamp * q.ripple_slope_rad;
    if (tilt > lim) {
      sx *= lim / tilt;
      sy *= lim / tilt;
    }
    return Vec3(-sx, -sy, 1.0).normalized();
  }

  double water_footprint(const Vec3& d, double range_m) const {
    return range_m / r.cam_.fx_px / std::max(0.02, -d.z());
  }

  // Radiance reflected by the water at p (ripple normal n) towards the camera, before the Fresnel factor.
  Vec3f reflection(const Vec3& p, const Vec3& d, const Vec3& n, double range_m, int tile, int u, int v) const {
    Vec3 rd = d - 2 * d.dot(n) * n;
    if (rd.z() < kMinReflectZ) {
      rd.z() = kMinReflectZ;
      rd.normalize();
    }
    const std::uint32_t s0 = r.tile_start_mirror_[tile], s1 = r.tile_start_mirror_[tile + 1];
    const double slack = range_m * 2 * kTiltClamp * r.params_.ripple_slope_rad;
    const Vec3 o = Vec3(p.x(), p.y(), 0.0);
    const TraceHit h = trace(o, rd, CameraRenderer::kMaxRange_m, r.tile_items_mirror_.data() + s0, s1 - s0,
                             r.prims_mirror_.data(), range_m + slack, u, v);
    return surface(h, o, rd, range_m);
  }

  // Water radiance from the reflected radiance refl: Fresnel mix with the body colour, haze.
  Vec3f water(const Vec3& p, const Vec3& d, const Vec3& n, double range_m, const Vec3f& refl) const {
    const double cos_i = std::max(0.0, -d.dot(n));
    const double m = 1 - cos_i, m2 = m * m;
    const double fres = kFresnelF0 + (1 - kFresnelF0) * m2 * m2 * m;  // Schlick
    const double vis = r.sun_visibility(p.x(), p.y());
    const Vec3f body = r.params_.water_albedo.cwiseProduct(kSunColour * (kSunIrradiance * r.sun_.z() * vis) +
                                                          kAmbient * (0.4 + 0.6 * vis));
    return haze(refl * fres + body * (1 - fres), range_m);
  }
};

CameraRenderer::CameraRenderer(const World& world, const PinholeCamera& cam, const CameraRenderParams& params,
                               int threads)
    : world_(world), cam_(cam), params_(params) {
  sun_ = Vec3(std::cos(params.sun_elevation_rad) * std::cos(params.sun_azimuth_rad),
              std::cos(params.sun_elevation_rad) * std::sin(params.sun_azimuth_rad), std::sin(params.sun_elevation_rad));
  bank_top_m_ = world.bank_top_m();
  hmax_m_ = bank_top_m_ + kBrushMax_m;
  ex_plateau_m_ = std::max(1.0, bank_top_m_ / kBankSlope);

  // Centerline table.
  lut_x0_m_ = -kLutMargin_m;
  const auto n_lut = static_cast<std::size_t>((world.length_m() + 2 * kLutMargin_m) / kLutStep_m) + 2;
  std::vector<double> lut_c(n_lut), lut_k(n_lut), lut_hw(n_lut);
  double y_min = kInf, y_max = -kInf;
  for (std::size_t i = 0; i < n_lut; ++i) {
    const double x = lut_x0_m_ + static_cast<double>(i) * kLutStep_m;
    const double dy = world.centerline_dy(x);
    lut_c[i] = world.centerline_y(x);
    lut_k[i] = 1.0 / std::sqrt(1.0 + dy * dy);
    lut_hw[i] = world.width_m(x) / 2;
    if (x >= -kShadowMarginX_m && x <= world.length_m() + kShadowMarginX_m) {
      y_min = std::min(y_min, lut_c[i]);
      y_max = std::max(y_max, lut_c[i]);
    }
  }
  lut_.resize(n_lut);
  for (std::size_t i = 0; i + 1 < n_lut; ++i)
    lut_[i] = LutEntry{lut_c[i], lut_c[i + 1] - lut_c[i], lut_k[i], lut_k[i + 1] - lut_k[i], lut_hw[i], lut_hw[i + 1] - lut_hw[i], 0, 0};
  lut_[n_lut - 1] = LutEntry{lut_c[n_lut - 1], 0, lut_k[n_lut - 1], 0, lut_hw[n_lut - 1], 0, 0, 0};
  lut_max_i_ = static_cast<double>(n_lut - 2);

  // Sun shadow map: for each primitive, the ground cells its shadow can
  // reach, each tested with a ray towards the sun. Foliage lets some light
  // through (dappled by noise); everything else is opaque.
  sm_x0_m_ = -kShadowMarginX_m;
  sm_y0_m_ = y_min - kShadowMarginY_m;
  sm_nx_ = static_cast<int>((world.length_m() + 2 * kShadowMarginX_m) / kShadowCell_m) + 1;
  sm_ny_ = static_cast<int>((y_max - y_min + 2 * kShadowMarginY_m) / kShadowCell_m) + 1;
  std::vector<float> trans(static_cast<std::size_t>(sm_nx_) * sm_ny_, 1.0f);
  const Frame dummy{};
  const RenderKernel k{*this, dummy};
  const auto& prims = world.primitives();
  for (const Primitive& pr : prims) {
    Vec3 corners[8];
    prim_corners(pr, false, corners);
    double x0 = kInf, x1 = -kInf, y0 = kInf, y1 = -kInf;
    for (const Vec3& c : corners) {
      for (double zg : {0.0, hmax_m_}) {
        const double s = (c.z() - zg) / sun_.z();
        x0 = std::min(x0, c.x() - s * sun_.x());
        x1 = std::max(x1, c.x() - s * sun_.x());
        y0 = std::min(y0, c.y() - s * sun_.y());
        y1 = std::max(y1, c.y() - s * sun_.y());
      }
    }
    const int i0 = std::max(0, static_cast<int>(std::floor((x0 - sm_x0_m_) / kShadowCell_m)));
    const int i1 = std::min(sm_nx_ - 1, static_cast<int>(std::ceil((x1 - sm_x0_m_) / kShadowCell_m)));
    const int j0 = std::max(0, static_cast<int>(std::floor((y0 - sm_y0_m_) / kShadowCell_m)));
    const int j1 = std::min(sm_ny_ - 1, static_cast<int>(std::ceil((y1 - sm_y0_m_) / kShadowCell_m)));
    for (int j = j0; j <= j1; ++j) {
      for (int i = i0; i <= i1; ++i) {
        const double x = sm_x0_m_ + i * kShadowCell_m, y = sm_y0_m_ + j * kShadowCell_m;
        const Vec3 g(x, y, k.height(x, y, k.excess(x, y)));
        Vec3 n;
        if (pr.kind == msg::OBSTACLE_CANOPY) {
          const Vec3 oc = g - pr.p0;
          const double b = oc.dot(sun_);
          const double disc = b * b - (oc.squaredNorm() - pr.radius_m * pr.radius_m);
          if (disc <= 0 || -b + std::sqrt(disc) <= 0) continue;
          const double chord = 2 * std::sqrt(disc);
          const double dapple = 0.3 + 1.4 * vnoise2(x * 1.5, y * 1.5, 0x5AD);
          trans[static_cast<std::size_t>(j) * sm_nx_ + i] *= static_cast<float>(std::exp(-kCrownDensity_per_m * chord * dapple));
        } else if (intersect(pr, g, sun_, n) < kInf) {
          trans[static_cast<std::size_t>(j) * sm_nx_ + i] = 0.0f;
        }
      }
    }
  }
  shadow_.resize(trans.size());
  for (std::size_t i = 0; i < trans.size(); ++i) shadow_[i] = static_cast<std::uint8_t>(std::lround(255.0 * trans[i]));

  // Bounding spheres, and the most primitives any 2*kMaxRange window of x can hold.
  bound_c_.resize(prims.size());
  bound_r_.resize(prims.size());
  for (std::size_t i = 0; i < prims.size(); ++i) {
    const Primitive& p = prims[i];
    if (p.kind == msg::OBSTACLE_CANOPY) {
      bound_c_[i] = p.p0;
      bound_r_[i] = p.radius_m;
    } else if (p.kind == msg::OBSTACLE_BRIDGE || p.kind == msg::OBSTACLE_PIER || p.kind == msg::OBSTACLE_BOAT) {
      bound_c_[i] = 0.5 * (p.p0 + p.p1);
      bound_r_[i] = 0.5 * (p.p1 - p.p0).norm();
    } else {
      bound_c_[i] = 0.5 * (p.p0 + p.p1);
      bound_r_[i] = 0.5 * (p.p1 - p.p0).norm() + p.radius_m;
    }
  }
  std::size_t max_window = 0;
  for (std::size_t i = 0, j = 0; i < prims.size(); ++i) {
    while (j < prims.size() && prims[j].min_x <= prims[i].min_x + 2 * kMaxRange_m + 2 * bound_r_[i] + 100.0) ++j;
    max_window = std::max(max_window, j - i);
  }
  // The window bound is loose for huge primitives; a primitive list never exceeds all of them.
  const std::size_t cap = std::min(prims.size(), max_window * 2 + 16);

  tiles_x_ = (cam_.width_px + kTile_px - 1) / kTile_px;
  tiles_y_ = (cam_.height_px + kTile_px - 1) / kTile_px;
  const std::size_t tiles = static_cast<std::size_t>(tiles_x_) * tiles_y_;
  prims_direct_.resize(std::max<std::size_t>(cap, 1));
  prims_mirror_.resize(std::max<std::size_t>(cap, 1));
  tile_start_direct_.resize(tiles + 1);
  tile_start_mirror_.resize(tiles + 1);
  tile_fill_.resize(tiles);
  tile_items_direct_.resize(std::max<std::size_t>(cap * tiles, 1));
  tile_items_mirror_.resize(std::max<std::size_t>(cap * tiles, 1));
  row_sum_dn_.resize(static_cast<std::size_t>(cam_.height_px));
  refl_nx_ = (cam_.width_px + 1) / 2;
  refl_ny_ = (cam_.height_px + 1) / 2;
  refl_.resize(3 * static_cast<std::size_t>(refl_nx_) * refl_ny_);
  refl_ok_.resize(static_cast<std::size_t>(refl_nx_) * refl_ny_);
  hit_cache_.resize(static_cast<std::size_t>(refl_nx_) * refl_ny_);
  gamma_lut_.resize(std::size_t{1} << kGammaLutBits);
  for (std::size_t i = 0; i < gamma_lut_.size(); ++i) {
    const double s = static_cast<double>(i) / static_cast<double>(gamma_lut_.size() - 1);
    gamma_lut_[i] = static_cast<std::uint8_t>(std::lround(255.0 * std::pow(s, 1.0 / kGamma)));
  }

  for (int i = 1; i < std::max(1, threads); ++i) workers_.emplace_back([this] { worker_loop(); });
}

CameraRenderer::~CameraRenderer() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  cv_start_.notify_all();
  for (std::thread& t : workers_) t.join();
}

double CameraRenderer::terrain_height_m(double x, double y) const {
  const Frame dummy{};
  const RenderKernel k{*this, dummy};
  return k.height(x, y, k.excess(x, y));
}

double CameraRenderer::sun_visibility(double x, double y) const {
  const double fx = (x - sm_x0_m_) / kShadowCell_m, fy = (y - sm_y0_m_) / kShadowCell_m;
  if (!(fx >= 0 && fy >= 0 && fx < sm_nx_ - 1 && fy < sm_ny_ - 1)) return 1.0;
  const int i = static_cast<int>(fx), j = static_cast<int>(fy);
  const double a = fx - i, b = fy - j;
  const std::uint8_t* s = shadow_.data() + static_cast<std::size_t>(j) * sm_nx_ + i;
  const double v = (s[0] * (1 - a) + s[1] * a) * (1 - b) + (s[sm_nx_] * (1 - a) + s[sm_nx_ + 1] * a) * b;
  return v * (1.0 / 255.0);
}

void CameraRenderer::bin(Frame& f, bool mirror) {
  const auto& prims = world_.primitives();
  const Vec3 o = mirror ? f.o_mirror : f.o;
  const Eigen::Matrix3d rt = f.r_world_cam.transpose();
  std::vector<FramePrim>& out = mirror ? prims_mirror_ : prims_direct_;
  const int margin = mirror ? f.ripple_margin_px : 1;
  std::uint32_t n = 0;
  for (std::size_t i = 0; i < prims.size() && n < out.size(); ++i) {
    const Primitive& p = prims[i];
    if (p.min_x > o.x() + kMaxRange_m) break;
    if (p.max_x < o.x() - kMaxRange_m) continue;
    const double near = (bound_c_[i] - o).norm() - bound_r_[i];
    if (near > kMaxRange_m) continue;
    double u0 = 0, u1 = cam_.width_px - 1, v0 = 0, v1 = cam_.height_px - 1;
    if (p.kind == msg::OBSTACLE_BRIDGE || p.kind == msg::OBSTACLE_PIER || p.kind == msg::OBSTACLE_BOAT) {
      Vec3 corners[8];
      const int nc = prim_corners(p, mirror, corners);
      Vec3 lo = Vec3::Constant(kInf), hi = Vec3::Constant(-kInf);
      for (int c = 0; c < nc; ++c) {
        const Vec3 pc = rt * (corners[c] - f.o);
        lo = lo.cwiseMin(pc);
        hi = hi.cwiseMax(pc);
      }
      if (hi.z() <= kNear_m) continue;
      if (lo.z() > kNear_m) {  // all corners in front: the corners bound the projection
        u0 = kInf, u1 = -kInf, v0 = kInf, v1 = -kInf;
        for (int c = 0; c < nc; ++c) {
          const Vec3 pc = rt * (corners[c] - f.o);
          const double u = cam_.fx_px * pc.x() / pc.z() + cam_.cx_px, v = cam_.fy_px * pc.y() / pc.z() + cam_.cy_px;
          u0 = std::min(u0, u);
          u1 = std::max(u1, u);
          v0 = std::min(v0, v);
          v1 = std::max(v1, v);
        }
      }
    } else {
      // Spheres and capsules: the union of the end spheres' exact screen
      // rectangles bounds the projection (the capsule is their convex hull).
      bool behind = true, full = false;
      u0 = kInf, u1 = -kInf, v0 = kInf, v1 = -kInf;
      for (const Vec3& e : {p.p0, p.p1}) {
        const Vec3 em(e.x(), e.y(), mirror ? -e.z() : e.z());
        const Vec3 pc = rt * (em - f.o);
        double lo_u, hi_u, lo_v, hi_v;
        const int res = sphere_rect(pc, p.radius_m, lo_u, hi_u, lo_v, hi_v);
        if (res < 0) continue;  // behind the camera
        behind = false;
        if (res == 0) {
          full = true;
          continue;
        }
        u0 = std::min(u0, cam_.fx_px * lo_u + cam_.cx_px);
        u1 = std::max(u1, cam_.fx_px * hi_u + cam_.cx_px);
        v0 = std::min(v0, cam_.fy_px * lo_v + cam_.cy_px);
        v1 = std::max(v1, cam_.fy_px * hi_v + cam_.cy_px);
      }
      if (behind) continue;
      if (full) u0 = 0, u1 = cam_.width_px - 1, v0 = 0, v1 = cam_.height_px - 1;
    }
    u0 -= margin;
    u1 += margin;
    v0 -= margin;
    v1 += margin;
    if (u1 < 0 || v1 < 0 || u0 > cam_.width_px - 1 || v0 > cam_.height_px - 1) continue;
    FramePrim& fp = out[n++];
    fp.p0 = p.p0;
    fp.p1 = p.p1;
    fp.radius_m = p.radius_m;
    fp.near_m = std::max(0.0, near);
    fp.index = static_cast<std::uint32_t>(i);
    fp.kind = p.kind;
    fp.u0 = static_cast<int>(std::floor(std::max(-1.0, u0)));
    fp.u1 = static_cast<int>(std::ceil(std::min<double>(cam_.width_px, u1)));
    fp.v0 = static_cast<int>(std::floor(std::max(-1.0, v0)));
    fp.v1 = static_cast<int>(std::ceil(std::min<double>(cam_.height_px, v1)));
    fp.tx0 = std::max(0, static_cast<int>(u0 + 0.5) / kTile_px);
    fp.tx1 = std::min(tiles_x_ - 1, static_cast<int>(std::max(0.0, u1 + 0.5)) / kTile_px);
    fp.ty0 = std::max(0, static_cast<int>(v0 + 0.5) / kTile_px);
    fp.ty1 = std::min(tiles_y_ - 1, static_cast<int>(std::max(0.0, v1 + 0.5)) / kTile_px);
  }
  std::sort(out.begin(), out.begin() + n, [](const FramePrim& a, const FramePrim& b) { return a.near_m < b.near_m; });
  std::vector<std::uint32_t>& start = mirror ? tile_start_mirror_ : tile_start_direct_;
  std::vector<std::uint32_t>& items = mirror ? tile_items_mirror_ : tile_items_direct_;
  std::fill(tile_fill_.begin(), tile_fill_.end(), 0u);
  for (std::uint32_t i = 0; i < n; ++i) {
    const FramePrim& fp = out[i];
    for (int ty = fp.ty0; ty <= fp.ty1; ++ty)
      for (int tx = fp.tx0; tx <= fp.tx1; ++tx) ++tile_fill_[static_cast<std::size_t>(ty) * tiles_x_ + tx];
  }
  start[0] = 0;
  for (std::size_t t = 0; t < tile_fill_.size(); ++t) {
    start[t + 1] = start[t] + tile_fill_[t];
    tile_fill_[t] = start[t];
  }
  for (std::uint32_t i = 0; i < n; ++i) {
    const FramePrim& fp = out[i];
    for (int ty = fp.ty0; ty <= fp.ty1; ++ty)
      for (int tx = fp.tx0; tx <= fp.tx1; ++tx) items[tile_fill_[static_cast<std::size_t>(ty) * tiles_x_ + tx]++] = i;
  }
  (mirror ? f.n_mirror : f.n_direct) = n;
}

void CameraRenderer::render(const Eigen::Isometry3d& world_cam, double t_s, const Exposure& exposure,
                            std::uint64_t noise_key, std::span<std::uint8_t> bayer, std::span<std::uint8_t> mask) {
  const std::size_t pixels = static_cast<std::size_t>(cam_.width_px) * cam_.height_px;
  if (bayer.size() < pixels || (!mask.empty() && mask.size() < pixels)) return;
  Frame& f = frame_;
  f.r_world_cam = world_cam.linear();
  f.o = world_cam.translation();
  f.o_mirror = Vec3(f.o.x(), f.o.y(), -f.o.z());
  f.t_s = t_s;
  f.exposure_us = exposure.exposure_us;
  f.exposure_gain = std::pow(10.0, exposure.gain_db / 20.0) / params_.full_well_e;
  f.noise_key = noise_key;
  f.bayer = bayer.data();
  f.mask = mask.empty() ? nullptr : mask.data();
  f.ripple_margin_px =
      static_cast<int>(std::ceil(2 * kTiltClamp * params_.ripple_slope_rad * cam_.fx_px * kOffAxisGain)) + 1;
  bin(f, false);
  bin(f, true);

  for (int phase = 0; phase < 2; ++phase) {  // reflections at half resolution, then the pixels
    f.phase = phase;
    next_block_.store(0);
    {
      std::lock_guard<std::mutex> lock(mutex_);
      pending_ = static_cast<int>(workers_.size());
      ++generation_;
    }
    cv_start_.notify_all();
    render_rows(f);
    {
      std::unique_lock<std::mutex> lock(mutex_);
      cv_done_.wait(lock, [this] { return pending_ == 0; });
    }
  }
  double sum = 0;
  for (double s : row_sum_dn_) sum += s;
  last_mean_dn_ = sum / static_cast<double>(pixels);
}

void CameraRenderer::worker_loop() {
  std::uint64_t seen = 0;
  for (;;) {
    {
      std::unique_lock<std::mutex> lock(mutex_);
      cv_start_.wait(lock, [&] { return stop_ || generation_ != seen; });
      if (stop_) return;
      seen = generation_;
    }
    render_rows(frame_);
    {
      std::lock_guard<std::mutex> lock(mutex_);
      --pending_;
    }
    cv_done_.notify_one();
  }
}

void CameraRenderer::render_rows(const Frame& f) {
  const RenderKernel k{*this, f};
  const int w = cam_.width_px, h = cam_.height_px;
  const auto pixel_ray = [&](int u, int v) {
    const Vec3 dc((u - cam_.cx_px) / cam_.fx_px, (v - cam_.cy_px) / cam_.fy_px, 1.0);
    return Vec3((f.r_world_cam * dc).normalized());
  };
  const auto direct = [&](int u, int v, const Vec3& d) {
    const int tile = (v / kTile_px) * tiles_x_ + u / kTile_px;
    const std::uint32_t s0 = tile_start_direct_[tile], s1 = tile_start_direct_[tile + 1];
    return k.trace(f.o, d, kMaxRange_m, tile_items_direct_.data() + s0, s1 - s0, prims_direct_.data(), 0.0, u, v);
  };

  if (f.phase == 0) {
    // Reflections at the even pixels (2i, 2j) that see the water; the other
    // water pixels interpolate them (ripples blur the reflections anyway).
    const int blocks = (refl_ny_ + kRowBlock - 1) / kRowBlock;
    for (int b = next_block_.fetch_add(1); b < blocks; b = next_block_.fetch_add(1)) {
      for (int j = b * kRowBlock; j < std::min(refl_ny_, (b + 1) * kRowBlock); ++j) {
        for (int i = 0; i < refl_nx_; ++i) {
          const int u = 2 * i, v = 2 * j;
          const std::size_t idx = static_cast<std::size_t>(j) * refl_nx_ + i;
          const Vec3 d = pixel_ray(u, v);
          const RenderKernel::TraceHit hit = direct(u, v, d);
          hit_cache_[idx] = CachedHit{hit.t, hit.n, hit.prim, static_cast<std::uint8_t>(hit.kind)};
          refl_ok_[idx] = hit.kind == RenderKernel::kWater ? 1 : 0;
          if (hit.kind != RenderKernel::kWater) continue;
          const Vec3 p = f.o + hit.t * d;
          const Vec3 n = k.ripple_normal(p, k.water_footprint(d, hit.t));
          const Vec3f c = k.reflection(p, d, n, hit.t, (v / kTile_px) * tiles_x_ + u / kTile_px, u, v);
          for (int ch = 0; ch < 3; ++ch) refl_[3 * idx + ch] = static_cast<float>(c[ch]);
        }
      }
    }
    return;
  }

  const int blocks = (h + kRowBlock - 1) / kRowBlock;
  const double corner2 = cam_.cx_px * cam_.cx_px + cam_.cy_px * cam_.cy_px;
  for (int b = next_block_.fetch_add(1); b < blocks; b = next_block_.fetch_add(1)) {
    for (int v = b * kRowBlock; v < std::min(h, (b + 1) * kRowBlock); ++v) {
      double row_sum = 0;
      const int j0 = v / 2, j1 = std::min(j0 + 1, refl_ny_ - 1);
      const double bv = (v & 1) ? 0.5 : 0.0;
      for (int u = 0; u < w; ++u) {
        const Vec3 d = pixel_ray(u, v);
        RenderKernel::TraceHit hit;
        if (((u | v) & 1) == 0) {  // traced in phase 0
          const CachedHit& c = hit_cache_[static_cast<std::size_t>(v / 2) * refl_nx_ + u / 2];
          hit = RenderKernel::TraceHit{c.t, static_cast<RenderKernel::Kind>(c.kind), c.prim, c.n};
        } else {
          hit = direct(u, v, d);
        }
        Vec3f rad;
        if (hit.kind == RenderKernel::kWater) {
          const Vec3 p = f.o + hit.t * d;
          const Vec3 n = k.ripple_normal(p, k.water_footprint(d, hit.t));
          // Bilinear interpolation over the neighbouring reflection samples that see the water.
          const int i0 = u / 2, i1 = std::min(i0 + 1, refl_nx_ - 1);
          const double bu = (u & 1) ? 0.5 : 0.0;
          const int is[4] = {i0, i1, i0, i1}, js[4] = {j0, j0, j1, j1};
          const double ws[4] = {(1 - bu) * (1 - bv), bu * (1 - bv), (1 - bu) * bv, bu * bv};
          double wsum = 0;
          float acc[3] = {0, 0, 0};
          for (int q = 0; q < 4; ++q) {
            const std::size_t idx = static_cast<std::size_t>(js[q]) * refl_nx_ + is[q];
            if (ws[q] <= 0 || refl_ok_[idx] == 0) continue;
            wsum += ws[q];
            for (int ch = 0; ch < 3; ++ch) acc[ch] += static_cast<float>(ws[q]) * refl_[3 * idx + ch];
          }
          Vec3f refl;
          if (wsum > 0) {
            refl = Vec3f(acc[0], acc[1], acc[2]) / wsum;
          } else {
            refl = k.reflection(p, d, n, hit.t, (v / kTile_px) * tiles_x_ + u / kTile_px, u, v);
          }
          rad = k.water(p, d, n, hit.t, refl);
        } else {
          rad = k.surface(hit, f.o, d, 0.0);
        }
        const std::size_t idx = static_cast<std::size_t>(v) * w + u;
        if (f.mask != nullptr) f.mask[idx] = hit.kind == RenderKernel::kWater ? 1 : 0;

        // Sensor: Bayer channel, vignetting, shot + read noise, gain, gamma, 8 bit.
        const int ch = (v & 1) + (u & 1);  // 0 R, 1 G, 2 B
        const double du = u - cam_.cx_px, dv = v - cam_.cy_px;
        const double vig = 1.0 - params_.vignetting * (du * du + dv * dv) / corner2;
        double e = std::min(params_.full_well_e, std::max(0.0, rad[ch]) * vig * f.exposure_us * params_.quantum_rate_e_per_us);
        const std::uint64_t hs = mix64(f.noise_key * 0x9E3779B97F4A7C15ULL + idx);
        // Irwin-Hall: four 16-bit uniforms -> a unit gaussian to within a few percent.
        const double g = (static_cast<double>((hs & 0xFFFF) + ((hs >> 16) & 0xFFFF) + ((hs >> 32) & 0xFFFF) + (hs >> 48)) /
                              65536.0 -
                          2.0) *
                         std::numbers::sqrt3;
        e += g * std::sqrt(e + params_.read_noise_e * params_.read_noise_e);
        const double s = clamp01(e * f.exposure_gain);
        const std::uint8_t dn = gamma_lut_[static_cast<std::size_t>(s * static_cast<double>(gamma_lut_.size() - 1) + 0.5)];
        f.bayer[idx] = dn;
        row_sum += dn;
      }
      row_sum_dn_[static_cast<std::size_t>(v)] = row_sum;
    }
  }
}

Exposure CameraRenderer::next_exposure(const Exposure& current) const {
  const double mean = std::max(1.0, last_mean_dn_);
  // DN ~ signal^(1/gamma): the signal must change by (target/mean)^gamma.
  const double full = std::pow(params_.ae_target_dn / mean, kGamma);
  const double step = std::clamp(std::pow(full, params_.ae_fraction), 1.0 / kAeMaxStep, kAeMaxStep);
  const double total = current.exposure_us * std::pow(10.0, current.gain_db / 20.0) * step;
  Exposure e;
  e.exposure_us = std::clamp(total, kMinExposure_us, params_.exposure_max_us);
  e.gain_db = std::clamp(20.0 * std::log10(total / e.exposure_us), 0.0, kMaxGain_db);
  return e;
}

}  // namespace rivermap::sim
