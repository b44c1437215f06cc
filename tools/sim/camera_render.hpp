// Stereo camera renderer for the simulator: one raw Bumblebee2-like view
// (8-bit Bayer RGGB) and the true river mask for a camera pose in the
// procedural river world (world.hpp).
//
// Per-pixel ray casting, made fast by per-frame work: primitives are culled
// to the frustum and 200 m, sorted by their nearest possible distance, and
// binned into 16x16 screen tiles (a second binning of the primitives as seen
// by the camera mirrored about the water plane z = 0 serves the reflected
// rays). The terrain is intersected by a conservative sphere-tracing-like
// march over tabulated centerline/width functions (Lipschitz step bounds,
// cheaper above the brush and on the plateau, false-position refinement).
// Reflections are traced at half resolution (the even pixels that see the
// water, in a first pass) and interpolated bilinearly for the other water
// pixels: ripples blur them anyway. Sun shadows on the ground
// come from a 2D shadow map computed once per world. All textures are
// procedural and fixed in world coordinates (consistent across the stereo
// pair and across frames); all noise is counter-based, so the output does not
// depend on the thread count.
#pragma once

#include <Eigen/Geometry>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <mutex>
#include <span>
#include <thread>
#include <vector>

#include "tools/sim/camera_model.hpp"
#include "tools/sim/world.hpp"

namespace rivermap::sim {

struct CameraRenderParams {
  double sun_azimuth_rad = 0.8;     // [rad] ENU, from east (+x) towards north (+y)
  double sun_elevation_rad = 0.7;   // [rad] above the horizon, 25-60 deg
  double cloud_cover = 0.4;         // [1] fraction of the sky covered by procedural clouds
  double ripple_slope_rad = 0.007;  // [rad] RMS tilt of the water normal by ripples (0: a perfect mirror)
  double ripple_wavelength_m = 0.9; // [m] dominant ripple wavelength
  double ripple_speed_mps = 0.35;   // [m/s] phase speed of the ripples
  Eigen::Vector3d water_albedo{0.018, 0.024, 0.014};  // [1] linear RGB albedo of the water body (green-brown)
  double haze_distance_m = 700.0;   // [m] e-folding distance of the aerial perspective
  double full_well_e = 20000.0;     // [e-] sensor full well at 0 dB gain
  double quantum_rate_e_per_us = 10.0;  // [e-/us] electrons per us per unit scene radiance
  double read_noise_e = 12.0;       // [e-] read noise, RMS (about 0.15 DN at 0 dB; a few DN after gamma in the shadows)
  double vignetting = 0.25;         // [1] relative fall-off of the irradiance at the image corners
  double exposure_max_us = 8000.0;  // [us] auto-exposure ceiling (StereoRig::exposure_max_us)
  double ae_target_dn = 105.0;      // [DN] auto-exposure target mean of the 8-bit image
  double ae_fraction = 0.5;         // [1] fraction (in log space) of the AE correction applied per frame
};

// Scene and sensor parameters derived from the world seed (sun, clouds, ripples, water colour).
CameraRenderParams camera_render_params(std::uint64_t seed);

// Auto-exposure state shared by both cameras.
struct Exposure {
  double exposure_us;
  double gain_db;
};

class CameraRenderer {
 public:
  // Precomputes the per-world tables (centerline/width table, sun shadow map of
  // the ground) and allocates every buffer render() needs; starts threads-1
  // worker threads (the caller's thread renders too).
  CameraRenderer(const World& world, const PinholeCamera& cam, const CameraRenderParams& params, int threads);
  ~CameraRenderer();
  CameraRenderer(const CameraRenderer&) = delete;
  CameraRenderer& operator=(const CameraRenderer&) = delete;

  // Renders one view at mission time t_s (ripples move with time; global
  // shutter). Writes the 8-bit Bayer RGGB raw image (row-major, stride =
  // width; R at (even row, even col), B at (odd, odd)) into bayer (size
  // width*height) and the true river mask (1 = the first surface the pixel's
  // ray meets is the water, within 200 m) into mask (same size, or empty to
  // skip). noise_key must differ per frame and camera. No heap allocation.
  void render(const Eigen::Isometry3d& world_cam, double t_s, const Exposure& exposure, std::uint64_t noise_key,
              std::span<std::uint8_t> bayer, std::span<std::uint8_t> mask);

  // Next exposure from the last rendered image's mean brightness: a fraction of
  // the way to the AE target per frame, exposure clamped to [20 us, max], then
  // gain 0-12 dB for the rest.
  Exposure next_exposure(const Exposure& current) const;

  // Mean 8-bit value of the last rendered image.
  double last_mean_dn() const { return last_mean_dn_; }

  // The terrain height as the renderer computes it (tabulated centerline and
  // width); equals World::terrain_height_m to < 1 mm. Exposed for the tests.
  double terrain_height_m(double x, double y) const;
  // Sun transmission of the ground at (x, y) from the shadow map, 0-1.
  double sun_visibility(double x, double y) const;

  static constexpr int kTile_px = 16;
  static constexpr double kMaxRange_m = 200.0;

  // A primitive culled for the current frame, with a copy of its geometry.
  struct FramePrim {
    Eigen::Vector3d p0, p1;  // as in Primitive
    double radius_m;
    double near_m;           // [m] no ray from the (mirrored) camera meets it nearer
    std::uint32_t index;     // into World::primitives()
    msg::ObstacleKind kind;
    int u0, u1, v0, v1;      // pixel rectangle covered (inclusive)
    int tx0, tx1, ty0, ty1;  // tile rectangle covered (inclusive)
  };
  // Per-frame state shared by the threads.
  struct Frame {
    Eigen::Matrix3d r_world_cam;
    Eigen::Vector3d o, o_mirror;
    double t_s;
    double exposure_gain;  // [e- -> full scale] exposure_us * gain / full well
    double exposure_us;
    std::uint64_t noise_key;
    std::uint8_t* bayer;
    std::uint8_t* mask;
    std::uint32_t n_direct, n_mirror;
    int ripple_margin_px;
    int phase;  // 0: reflections at half resolution, 1: the pixels
  };

 private:
  friend struct RenderKernel;
  void worker_loop();
  void render_rows(const Frame& f);
  void bin(Frame& f, bool mirror);

  const World& world_;
  PinholeCamera cam_;
  CameraRenderParams params_;
  Eigen::Vector3d sun_;  // unit vector towards the sun, ENU
  double hmax_m_;        // highest terrain point
  double bank_top_m_;
  double ex_plateau_m_;  // [m] beyond the edge by this much the terrain is bank top + full brush

  // Centerline table: y = c(x), 1/sqrt(1+c'^2), half width, every kLutStep,
  // each with the difference to the next entry (one cache line per lookup).
  struct alignas(64) LutEntry {
    double c, dc, k, dk, hw, dhw, pad0, pad1;
  };
  double lut_x0_m_ = 0.0;
  double lut_max_i_ = 0.0;  // last index a lookup may interpolate from
  std::vector<LutEntry> lut_;

  // Sun shadow map of the ground, 255 = fully lit.
  double sm_x0_m_ = 0.0, sm_y0_m_ = 0.0;
  int sm_nx_ = 0, sm_ny_ = 0;
  std::vector<std::uint8_t> shadow_;

  // Bounding spheres of World::primitives().
  std::vector<Eigen::Vector3d> bound_c_;
  std::vector<double> bound_r_;
  std::vector<std::uint8_t> gamma_lut_;  // linear signal (16 bit) -> 8-bit DN

  // Per-frame buffers (sized in the constructor).
  int tiles_x_ = 0, tiles_y_ = 0;
  std::vector<FramePrim> prims_direct_, prims_mirror_;
  std::vector<std::uint32_t> tile_start_direct_, tile_start_mirror_;  // tiles+1 offsets
  std::vector<std::uint32_t> tile_items_direct_, tile_items_mirror_;
  std::vector<std::uint32_t> tile_fill_;
  std::vector<double> row_sum_dn_;
  // Reflected radiance (linear RGB) at the even pixels (2i, 2j) that see the water, and which do.
  int refl_nx_ = 0, refl_ny_ = 0;
  std::vector<float> refl_;
  std::vector<std::uint8_t> refl_ok_;
  // The direct hits of those pixels, reused by the second phase.
  struct CachedHit {
    double t;
    Eigen::Vector3d n;
    const FramePrim* prim;
    std::uint8_t kind;
  };
  std::vector<CachedHit> hit_cache_;
  double last_mean_dn_ = 0.0;

  // Worker pool: the caller and threads-1 workers take row blocks from next_block_.
  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable cv_start_, cv_done_;
  std::uint64_t generation_ = 0;
  int pending_ = 0;
  bool stop_ = false;
  std::atomic<int> next_block_{0};
  Frame frame_{};
};

}  // namespace rivermap::sim
