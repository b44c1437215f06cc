// The river segmentation algorithm of Chambers et al. Section IV, without the
// runtime around it (the module is river_segmentation.hpp): patch
// descriptors, two diagonal GMMs learned from the current image (above /
// below the horizon), a linear SVM trained on confident river patches and on
// above-horizon patches, reflections of Harris corners (IV-A) as extra river
// examples, and the adaptive appearance model (IV-B): a reservoir of river
// patches from earlier frames (age k kept with probability lambda^k), its
// GMM P_old, and the novelty eta = log(P_cur / P_old) that turns piers and
// boats below the horizon into non-river examples. Beyond the paper (the
// defaults, measured in docs/benchmarks.md): every below-horizon patch is
// matched against the scene it would mirror (dense reflections), the matches
// are the river examples instead of the GMM-confident patches, and a region
// called river with too few matches in it is dropped.
//
// Everything is sized in configure(); segment() never allocates. Images are
// at the working resolution; the horizon is a line l with l . (u, v, 1) < 0
// below it (the water side), in working pixels.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <span>
#include <vector>

namespace rivermap::modules {

// Deterministic generator (splitmix64): reservoir decay and SVM order.
class SplitMix {
 public:
  explicit SplitMix(std::uint64_t seed = 1) : s_(seed) {}
  std::uint64_t next() {
    std::uint64_t z = (s_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }  // [0, 1)

 private:
  std::uint64_t s_;
};

// Gaussian mixture with diagonal covariances, fitted by EM on preallocated buffers.
class DiagGmm {
 public:
  static constexpr int kMaxComponents = 8;
  void reserve(int max_samples, int dim, int components);
  // Fits to n rows of dim floats (row stride = dim). False when n < 2 (model invalid).
  bool fit(const float* x, int n, int iterations, double var_floor);
  // Sets one component by hand (tests): mean and variance of dim entries.
  void set_single(std::span<const double> mean, std::span<const double> var);
  double log_density(const float* x) const;
  bool valid() const { return k_ > 0; }
  int components() const { return k_; }

 private:
  double component_log(int j, const float* x) const;
  int dim_ = 0, max_k_ = 0, max_n_ = 0, k_ = 0;
  std::array<double, kMaxComponents> log_w_{}, log_norm_{};
  std::vector<double> mean_, inv_var_, var_;  // k * dim
  std::vector<double> resp_;                  // n * k
  std::vector<double> min_d_;                 // n: init distances
};

// Linear SVM, hinge loss, dual coordinate descent (Hsieh et al. 2008), bias as
// an extra constant feature; class-balanced C.
class LinearSvm {
 public:
  void reserve(int max_samples, int dim);
  // x: n rows of dim floats, y: +1/-1. Returns false without both classes.
  bool train(const float* x, const std::int8_t* y, int n, double c, int epochs, SplitMix& rng);
  double score(const float* x) const;
  bool valid() const { return valid_; }

 private:
  int dim_ = 0;
  bool valid_ = false;
  std::vector<double> w_;  // dim + 1 (bias last)
  std::vector<double> alpha_, qii_, cw_;
  std::vector<int> order_;
};

// A fixed-capacity store of river descriptors from earlier frames. Each frame
// every stored patch survives with probability lambda, so a patch from the
// k-th previous frame is still in the store with probability lambda^k.
class PatchReservoir {
 public:
  void reserve(int capacity, int dim);
  void age(double lambda, SplitMix& rng);  // one frame passes
  // Adds a descriptor of the current frame; false (and counted) when full.
  bool add(const float* x, std::uint32_t frame);
  int size() const { return n_; }
  const float* data() const { return x_.data(); }
  std::uint32_t frame_of(int i) const { return frame_[static_cast<std::size_t>(i)]; }
  std::uint64_t overflows() const { return overflows_; }
  void clear() { n_ = 0; }

 private:
  int dim_ = 0, cap_ = 0, n_ = 0;
  std::vector<float> x_;
  std::vector<std::uint32_t> frame_;
  std::uint64_t overflows_ = 0;
};

// Camera and water plane for one frame, at the working resolution.
struct WaterGeometry {
  Eigen::Matrix3d k;            // [px] intrinsics
  Eigen::Matrix3d r_world_cam;  // world ENU <- optical
  double height_m = 0.0;        // [m] camera centre above the water plane
  // Horizon l: l . (u, v, 1) = 0; l . x < 0 below (rays that reach the water).
  Eigen::Vector3d horizon() const;
};

// Where the mirror image (about the water plane) of the scene point seen at
// pixel (u, v) at range depth_m from the camera appears. False when that pixel
// is not above the horizon or the mirrored point is behind the camera.
bool reflection_pixel(const WaterGeometry& g, double u_px, double v_px, double depth_m, Eigen::Vector2d& out);

// The image segment on which the reflection of the corner at (u, v) lies for
// depths in [min_depth_m, max_depth_m]: the mirrored points form a 3D line, so
// its image is a line segment between the two ends. False when either end fails.
bool reflection_segment(const WaterGeometry& g, double u_px, double v_px, double min_depth_m, double max_depth_m,
                        Eigen::Vector2d& near_px, Eigen::Vector2d& far_px);

// The inverse search: for a pixel (u, v) below the horizon (a point on the
// water), the image segment on which the scene point it mirrors lies, for
// object distances from the water point in [min_depth_m, infinity): far_px is
// the vanishing point of the mirrored ray (depth infinity: the sky), near_px
// the point at min_depth_m. False when the pixel is not below the horizon or
// either end is behind the camera.
bool mirror_source_segment(const WaterGeometry& g, double u_px, double v_px, double min_depth_m,
                           Eigen::Vector2d& near_px, Eigen::Vector2d& far_px);

struct SegmenterParams {
  int width_px = 640, height_px = 480;  // working resolution
  int patch_px = 16;
  bool use_gradient = false;            // texture: gradient energy
  bool use_lbp = true;                   // texture: rotation-invariant uniform LBP histogram
  int gmm_components = 3;
  int gmm_iterations = 12;
  double gmm_var_floor = 0.01;
  // Positive (river) examples: the paper's GMM-confident below-horizon
  // patches plus the reflection matches, or the reflection matches alone
  // (on the simulator the GMM calls most of a wide bank confident river).
  bool gmm_positives = false;
  int min_reflection_examples = 20;     // fewer matches in a frame: it uses the GMM examples
  double river_confidence = 0.9;        // P(river) from the GMMs for a positive example
  double svm_c = 0.001;
  int svm_epochs = 15;
  double svm_prob_scale = 2.0;          // P = sigmoid(scale * score)
  bool reflections = true;
  int max_corners = 48;
  double harris_k = 0.04;
  double harris_rel_threshold = 0.01;   // of the frame's strongest response
  int ncc_half_px = 5;                  // NCC window (2h+1)^2
  double ncc_threshold = 0.8;
  double reflection_min_depth_m = 2.0, reflection_max_depth_m = 200.0;
  int reflection_band_px = 2;           // searched either side of the curve
  // Dense reflections (beyond the paper's corners): every patch below the
  // horizon is matched, vertically flipped, along the segment where the scene
  // it would mirror lies (mirror_source_segment); a match makes it a river
  // example and exempts it from the novelty negatives.
  bool dense_reflections = true;
  double dense_ncc_threshold = 0.6;
  double dense_min_depth_m = 5.0;       // nearest mirrored object searched [m from the water point]
  int dense_max_steps = 96;             // samples along the segment
  double dense_min_std_dn = 4.0;        // [DN] flatter windows (sky, calm water) do not match by NCC
  // Where the patch or its candidate source is flat (grey std below
  // dense_min_std_dn: the sky, or a rippled mirror image of it) they match by
  // colour instead: Lab chroma within dense_flat_chroma_dn of the source's
  // and lightness dense_flat_min_ratio..dense_flat_max_ratio of it (water
  // reflects a fraction of what it mirrors).
  double dense_flat_chroma_dn = 10.0;
  double dense_flat_min_ratio = 0.55, dense_flat_max_ratio = 1.1;
  // An NCC match also needs its chroma within this of the source's and its
  // lightness at most dense_flat_max_ratio of it.
  double dense_ncc_chroma_dn = 8.0;
  // A connected region called river with no reflection match in it, or
  // fewer than this fraction of its patches, is dropped (P = 0): a bank the
  // SVM calls river mirrors nothing, but for chance matches of its texture.
  // Only when the river examples are the matches (not the GMM's).
  bool river_needs_reflection = true;
  double river_min_reflected_fraction = 0.05;
  // A matched patch's P(river) is at least this (0: the match only trains).
  double reflection_floor = 0.8;
  bool adaptive = true;
  double lambda = 0.8;
  int reservoir_capacity = 2048;
  int reservoir_per_frame = 300;
  int reservoir_min = 100;              // P_old used from this many patches
  double novelty_threshold = 8.0;       // eta [nats] above it: novel (non-river) below the horizon
  std::uint64_t seed = 1;
  bool operator==(const SegmenterParams&) const = default;
};

// Per-frame diagnostics.
struct SegmentStats {
  int patches_above = 0, patches_below = 0;
  int positives = 0, negatives = 0;
  int corners = 0, reflections = 0, novel = 0;
  int dense_reflections = 0;            // below-horizon patches matched to their mirror source (NCC)
  int flat_reflections = 0;             // ... by colour (flat patches)
  bool gmm_fallback = false;            // too few matches: GMM-confident patches were the examples
  int dropped_patches = 0;              // river patches of regions without a reflection match
  int reservoir = 0;
  bool svm = false;  // false: fell back (no SVM this frame)
};

class RiverSegmenter {
 public:
  static constexpr int kMaxDim = 18;  // 6 colour + 2 gradient + 10 LBP
  bool configure(const SegmenterParams& p);  // allocates everything; false on bad params
  const SegmenterParams& params() const { return p_; }
  int dim() const { return dim_; }
  int patches_x() const { return nx_; }
  int patches_y() const { return ny_; }

  // bgr: width_px x height_px 8-bit BGR, row-major, stride 3 * width_px.
  // Fills patch_probability() (nx * ny, 0 where the patch is above the horizon).
  // geometry is used for reflections only. Returns false when no SVM could be
  // trained (patch_probability() then holds the fallback: the last SVM if any,
  // else GMM posteriors).
  bool segment(const std::uint8_t* bgr, const Eigen::Vector3d& horizon, const WaterGeometry& geometry,
               SegmentStats& stats);
  std::span<const float> patch_probability() const { return prob_; }
  // Per patch: 0 above, 1 below, 2 straddling the horizon (last frame).
  std::span<const std::uint8_t> patch_side() const { return side_; }
  std::span<const std::uint8_t> patch_label() const { return label_; }  // 0 none, 1 pos, 2 neg, 3 reflection, 4 novel
  const PatchReservoir& reservoir() const { return reservoir_; }
  std::span<const float> descriptors() const { return feat_; }
  // Descriptor of one patch at top-left (x0, y0) of the last frame's planes (tests).
  void describe(int x0, int y0, float* out) const;

 private:
  void compute_planes(const std::uint8_t* bgr);
  void find_reflections(const Eigen::Vector3d& horizon, const WaterGeometry& g, SegmentStats& stats);
  void drop_unreflected_components(SegmentStats& stats);
  void find_dense_reflections(const Eigen::Vector3d& horizon, const WaterGeometry& g, SegmentStats& stats);
  // The searches' window arithmetic over (2 hw + 1)^2 windows centred at
  // (cu, cv): sums, variance [DN^2] and mean Lab from the integral images
  // (build_integrals, once per frame), the vertically flipped grey window as
  // a template (returns its mean), and the zero-mean cross sum of a template
  // with a window (the NCC's numerator).
  void build_integrals();
  template <typename T>
  double box_sum(const std::vector<T>& sum, int cu, int cv, int hw, std::size_t stride, std::size_t c) const;
  double window_var(int cu, int cv, int hw) const;
  void window_lab(int cu, int cv, int hw, double* out) const;
  double flipped_template(int cu, int cv, int hw, std::uint8_t* out) const;
  double correlate(const std::uint8_t* t, double t_mean, int cu, int cv, int hw) const;

  SegmenterParams p_;
  int dim_ = 0, nx_ = 0, ny_ = 0, np_ = 0;
  std::uint32_t frame_ = 0;
  SplitMix rng_;
  std::vector<std::uint8_t> lab_, grey_, lbp_;
  std::vector<std::int16_t> gx_, gy_;
  std::vector<float> sxx_, syy_, sxy_, tmp_, harris_;
  std::vector<float> feat_, zfeat_, train_x_, gmm_x_;
  std::vector<std::int8_t> train_y_;
  std::vector<float> prob_, feat_mean_, feat_std_;
  std::vector<std::uint8_t> side_, label_;
  std::vector<std::uint8_t> component_;  // visited (drop_unreflected_components)
  std::vector<int> queue_;
  // (w + 1) x (h + 1) integral images (reflection searches): lab_ (x 3), grey_, grey_^2.
  std::vector<std::int32_t> lab_sum_, grey_sum_;
  std::vector<std::int64_t> grey_sq_sum_;
  std::vector<std::uint8_t> template_;  // one search template
  std::vector<int> corner_cell_;
  std::vector<float> corner_resp_;
  DiagGmm above_, below_, old_;
  LinearSvm svm_;
  bool svm_ready_ = false;  // a previous SVM exists (fallback)
  std::vector<float> svm_mean_, svm_std_;  // standardization of that SVM
  PatchReservoir reservoir_;
};

}  // namespace rivermap::modules
