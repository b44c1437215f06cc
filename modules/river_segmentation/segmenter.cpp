#include "modules/river_segmentation/segmenter.hpp"

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <numbers>
#include <opencv2/imgproc.hpp>

namespace rivermap::modules {

namespace {
constexpr double kLog2Pi = 1.8378770664093453;  // log(2 pi)
// Descriptor scales: put every feature at roughly unit spread so that one
// variance floor and one set of EM/SVM constants fit all of them.
constexpr float kColourMeanScale = 1.0f / 32.0f;  // 8-bit Lab means
constexpr float kColourStdScale = 1.0f / 16.0f;   // 8-bit Lab standard deviations
constexpr float kGradientScale = 1.0f / 16.0f;    // mean |central difference| [DN/2px]
constexpr float kLbpScale = 4.0f;                 // histogram fractions
constexpr int kLbpBins = 10;                      // riu2, 8 neighbours: 0..8 uniform + 1 non-uniform
constexpr int kHarrisHalf = 2;                    // 5x5 structure-tensor window
constexpr double kMinNccVariance = 1.0;           // [DN^2] flatter corner-search windows do not match
constexpr int kMinGmmSamples = 8;                 // fewer patches: no model on that side
constexpr int kSamplesPerComponent = 10;
// OpenCV's 8-bit Lab: L = L* 255 / 100, a = a* + 128, b = b* + 128.
constexpr double kLabLightnessPerDn = 100.0 / 255.0;
constexpr double kLabLightnessOffset = 16.0;  // L* + 16 = 116 f(Y)
constexpr double kLabChromaZeroDn = 128.0;

// Rotation-invariant uniform LBP bin of each 8-bit pattern: the number of set
// bits when the circular pattern has at most 2 transitions, else kLbpBins - 1
// (a table: the per-pixel popcounts were a library call on the x86-64 baseline).
constexpr std::array<std::uint8_t, 256> make_lbp_bins() {
  std::array<std::uint8_t, 256> t{};
  for (unsigned bits = 0; bits < 256; ++bits) {
    const unsigned rot = ((bits >> 1) | (bits << 7)) & 0xFFu;
    t[bits] = static_cast<std::uint8_t>(std::popcount(bits ^ rot) <= 2 ? std::popcount(bits) : kLbpBins - 1);
  }
  return t;
}
constexpr std::array<std::uint8_t, 256> kLbpBin = make_lbp_bins();

// Nearest integer pixel of a coordinate >= -0.5; below that the result is
// off by one, and every caller rejects it as outside the image anyway (std::lround
// is a library call here, in the searches' inner loops).
inline int nearest_px(double x) { return static_cast<int>(x + 0.5); }

double log_sum_exp(const double* v, int n) {
  double m = -std::numeric_limits<double>::infinity();
  for (int i = 0; i < n; ++i) m = std::max(m, v[i]);
  if (!std::isfinite(m)) return m;
  double s = 0.0;
  for (int i = 0; i < n; ++i) s += std::exp(v[i] - m);
  return m + std::log(s);
}
}  // namespace

// ---------------------------------------------------------------- DiagGmm

void DiagGmm::reserve(int max_samples, int dim, int components) {
  dim_ = dim;
  max_k_ = std::clamp(components, 1, kMaxComponents);
  max_n_ = max_samples;
  mean_.assign(static_cast<std::size_t>(max_k_ * dim), 0.0);
  var_.assign(mean_.size(), 1.0);
  inv_var_.assign(mean_.size(), 1.0);
  resp_.assign(static_cast<std::size_t>(max_samples * max_k_), 0.0);
  min_d_.assign(static_cast<std::size_t>(max_samples), 0.0);
}

void DiagGmm::set_single(std::span<const double> mean, std::span<const double> var) {
  k_ = 1;
  log_w_[0] = 0.0;
  log_norm_[0] = 0.0;
  for (int d = 0; d < dim_; ++d) {
    mean_[static_cast<std::size_t>(d)] = mean[static_cast<std::size_t>(d)];
    var_[static_cast<std::size_t>(d)] = var[static_cast<std::size_t>(d)];
    inv_var_[static_cast<std::size_t>(d)] = 1.0 / var[static_cast<std::size_t>(d)];
    log_norm_[0] -= 0.5 * (kLog2Pi + std::log(var[static_cast<std::size_t>(d)]));
  }
}

double DiagGmm::component_log(int j, const float* x) const {
  const double* m = &mean_[static_cast<std::size_t>(j * dim_)];
  const double* iv = &inv_var_[static_cast<std::size_t>(j * dim_)];
  double q = 0.0;
  for (int d = 0; d < dim_; ++d) {
    const double e = x[d] - m[d];
    q += e * e * iv[d];
  }
  return log_norm_[static_cast<std::size_t>(j)] - 0.5 * q;
}

double DiagGmm::log_density(const float* x) const {
  std::array<double, kMaxComponents> v{};
  for (int j = 0; j < k_; ++j) v[static_cast<std::size_t>(j)] = log_w_[static_cast<std::size_t>(j)] + component_log(j, x);
  return log_sum_exp(v.data(), k_);
}

bool DiagGmm::fit(const float* x, int n, int iterations, double var_floor) {
  n = std::min(n, max_n_);
  if (n < 2) {
    k_ = 0;
    return false;
  }
  const int k = std::clamp(n / kSamplesPerComponent, 1, max_k_);
  const std::size_t dim = static_cast<std::size_t>(dim_);
  // Global moments: initial variances and the metric of the initialisation.
  std::array<double, 32> gm{}, gv{};
  for (int i = 0; i < n; ++i)
    for (std::size_t d = 0; d < dim; ++d) gm[d] += x[static_cast<std::size_t>(i) * dim + d];
  for (std::size_t d = 0; d < dim; ++d) gm[d] /= n;
  for (int i = 0; i < n; ++i)
    for (std::size_t d = 0; d < dim; ++d) {
      const double e = x[static_cast<std::size_t>(i) * dim + d] - gm[d];
      gv[d] += e * e;
    }
  for (std::size_t d = 0; d < dim; ++d) gv[d] = std::max(gv[d] / n, var_floor);
  const auto dist = [&](int i, const double* c) {
    double s = 0.0;
    for (std::size_t d = 0; d < dim; ++d) {
      const double e = x[static_cast<std::size_t>(i) * dim + d] - c[d];
      s += e * e / gv[d];
    }
    return s;
  };
  // Deterministic farthest-point initialisation from the sample nearest the mean.
  int first = 0;
  double best = std::numeric_limits<double>::infinity();
  for (int i = 0; i < n; ++i) {
    const double di = dist(i, gm.data());
    if (di < best) best = di, first = i;
  }
  for (int j = 0; j < k; ++j) {
    int pick = first;
    if (j > 0) {
      double far = -1.0;
      for (int i = 0; i < n; ++i)
        if (min_d_[static_cast<std::size_t>(i)] > far) far = min_d_[static_cast<std::size_t>(i)], pick = i;
    }
    double* m = &mean_[static_cast<std::size_t>(j) * dim];
    for (std::size_t d = 0; d < dim; ++d) m[d] = x[static_cast<std::size_t>(pick) * dim + d];
    for (int i = 0; i < n; ++i) {
      const double di = dist(i, m);
      min_d_[static_cast<std::size_t>(i)] = j == 0 ? di : std::min(min_d_[static_cast<std::size_t>(i)], di);
    }
  }
  k_ = k;
  for (int j = 0; j < k; ++j) {
    log_w_[static_cast<std::size_t>(j)] = -std::log(static_cast<double>(k));
    log_norm_[static_cast<std::size_t>(j)] = 0.0;
    for (std::size_t d = 0; d < dim; ++d) {
      const std::size_t o = static_cast<std::size_t>(j) * dim + d;
      var_[o] = gv[d];
      inv_var_[o] = 1.0 / gv[d];
      log_norm_[static_cast<std::size_t>(j)] -= 0.5 * (kLog2Pi + std::log(gv[d]));
    }
  }
  for (int it = 0; it < iterations; ++it) {
    // E step: responsibilities.
    for (int i = 0; i < n; ++i) {
      double* r = &resp_[static_cast<std::size_t>(i * max_k_)];
      for (int j = 0; j < k; ++j) r[j] = log_w_[static_cast<std::size_t>(j)] + component_log(j, x + static_cast<std::size_t>(i) * dim);
      const double lse = log_sum_exp(r, k);
      for (int j = 0; j < k; ++j) r[j] = std::exp(r[j] - lse);
    }
    // M step.
    for (int j = 0; j < k; ++j) {
      double nk = 0.0;
      for (int i = 0; i < n; ++i) nk += resp_[static_cast<std::size_t>(i * max_k_ + j)];
      if (nk < 1e-3) {  // an empty component keeps its parameters with a negligible weight
        log_w_[static_cast<std::size_t>(j)] = std::log(1e-6);
        continue;
      }
      double* m = &mean_[static_cast<std::size_t>(j) * dim];
      double* v = &var_[static_cast<std::size_t>(j) * dim];
      for (std::size_t d = 0; d < dim; ++d) m[d] = 0.0, v[d] = 0.0;
      for (int i = 0; i < n; ++i) {
        const double r = resp_[static_cast<std::size_t>(i * max_k_ + j)];
        for (std::size_t d = 0; d < dim; ++d) m[d] += r * x[static_cast<std::size_t>(i) * dim + d];
      }
      for (std::size_t d = 0; d < dim; ++d) m[d] /= nk;
      for (int i = 0; i < n; ++i) {
        const double r = resp_[static_cast<std::size_t>(i * max_k_ + j)];
        for (std::size_t d = 0; d < dim; ++d) {
          const double e = x[static_cast<std::size_t>(i) * dim + d] - m[d];
          v[d] += r * e * e;
        }
      }
      log_w_[static_cast<std::size_t>(j)] = std::log(nk / n);
      log_norm_[static_cast<std::size_t>(j)] = 0.0;
      for (std::size_t d = 0; d < dim; ++d) {
        v[d] = std::max(v[d] / nk, var_floor);
        inv_var_[static_cast<std::size_t>(j) * dim + d] = 1.0 / v[d];
        log_norm_[static_cast<std::size_t>(j)] -= 0.5 * (kLog2Pi + std::log(v[d]));
      }
    }
  }
  return true;
}

// ---------------------------------------------------------------- LinearSvm

void LinearSvm::reserve(int max_samples, int dim) {
  dim_ = dim;
  w_.assign(static_cast<std::size_t>(dim + 1), 0.0);
  alpha_.assign(static_cast<std::size_t>(max_samples), 0.0);
  qii_.assign(alpha_.size(), 0.0);
  cw_.assign(alpha_.size(), 0.0);
  order_.assign(alpha_.size(), 0);
}

bool LinearSvm::train(const float* x, const std::int8_t* y, int n, double c, int epochs, SplitMix& rng) {
  n = std::min(n, static_cast<int>(alpha_.size()));
  int npos = 0;
  for (int i = 0; i < n; ++i) npos += y[i] > 0 ? 1 : 0;
  const int nneg = n - npos;
  if (npos == 0 || nneg == 0) return false;
  const std::size_t dim = static_cast<std::size_t>(dim_);
  std::fill(w_.begin(), w_.end(), 0.0);
  for (int i = 0; i < n; ++i) {
    const float* xi = x + static_cast<std::size_t>(i) * dim;
    double q = 1.0;  // the bias feature
    for (std::size_t d = 0; d < dim; ++d) q += static_cast<double>(xi[d]) * xi[d];
    qii_[static_cast<std::size_t>(i)] = q;
    alpha_[static_cast<std::size_t>(i)] = 0.0;
    // Class-balanced C: both classes weigh the same in the objective.
    cw_[static_cast<std::size_t>(i)] = c * n / (2.0 * (y[i] > 0 ? npos : nneg));
    order_[static_cast<std::size_t>(i)] = i;
  }
  for (int e = 0; e < epochs; ++e) {
    for (int i = n - 1; i > 0; --i) std::swap(order_[static_cast<std::size_t>(i)], order_[rng.next() % static_cast<std::uint64_t>(i + 1)]);
    for (int oi = 0; oi < n; ++oi) {
      const int i = order_[static_cast<std::size_t>(oi)];
      const float* xi = x + static_cast<std::size_t>(i) * dim;
      double s = w_[dim];
      for (std::size_t d = 0; d < dim; ++d) s += w_[d] * xi[d];
      const double yi = y[i] > 0 ? 1.0 : -1.0;
      const double g = yi * s - 1.0;
      double& a = alpha_[static_cast<std::size_t>(i)];
      const double u = cw_[static_cast<std::size_t>(i)];
      const double pg = a <= 0.0 ? std::min(g, 0.0) : (a >= u ? std::max(g, 0.0) : g);
      if (std::fabs(pg) < 1e-12) continue;
      const double a_new = std::clamp(a - g / qii_[static_cast<std::size_t>(i)], 0.0, u);
      const double step = (a_new - a) * yi;
      a = a_new;
      for (std::size_t d = 0; d < dim; ++d) w_[d] += step * xi[d];
      w_[dim] += step;
    }
  }
  valid_ = true;
  return true;
}

double LinearSvm::score(const float* x) const {
  const std::size_t dim = static_cast<std::size_t>(dim_);
  double s = w_[dim];
  for (std::size_t d = 0; d < dim; ++d) s += w_[d] * x[d];
  return s;
}

// ---------------------------------------------------------------- PatchReservoir

void PatchReservoir::reserve(int capacity, int dim) {
  dim_ = dim;
  cap_ = capacity;
  x_.assign(static_cast<std::size_t>(capacity * dim), 0.0f);
  frame_.assign(static_cast<std::size_t>(capacity), 0);
  n_ = 0;
}

void PatchReservoir::age(double lambda, SplitMix& rng) {
  int w = 0;
  const std::size_t dim = static_cast<std::size_t>(dim_);
  for (int i = 0; i < n_; ++i) {
    if (rng.uniform() >= lambda) continue;  // dropped: survives each frame with probability lambda
    if (w != i) {
      std::copy_n(&x_[static_cast<std::size_t>(i) * dim], dim, &x_[static_cast<std::size_t>(w) * dim]);
      frame_[static_cast<std::size_t>(w)] = frame_[static_cast<std::size_t>(i)];
    }
    ++w;
  }
  n_ = w;
}

bool PatchReservoir::add(const float* x, std::uint32_t frame) {
  if (n_ >= cap_) {
    ++overflows_;
    return false;
  }
  std::copy_n(x, static_cast<std::size_t>(dim_), &x_[static_cast<std::size_t>(n_ * dim_)]);
  frame_[static_cast<std::size_t>(n_)] = frame;
  ++n_;
  return true;
}

// ---------------------------------------------------------------- geometry

Eigen::Vector3d WaterGeometry::horizon() const {
  const Eigen::Vector3d n = r_world_cam.transpose() * Eigen::Vector3d::UnitZ();  // world up in the camera
  return k.inverse().transpose() * n;
}

bool reflection_pixel(const WaterGeometry& g, double u_px, double v_px, double depth_m, Eigen::Vector2d& out) {
  const Eigen::Vector3d d_cam = (g.k.inverse() * Eigen::Vector3d(u_px, v_px, 1.0)).normalized();
  const Eigen::Vector3d d = g.r_world_cam * d_cam;
  if (d.z() <= 0.0 || g.height_m <= 0.0) return false;
  // The point is C + t d with C at height h; its mirror about z = 0, relative to C.
  const Eigen::Vector3d rel(depth_m * d.x(), depth_m * d.y(), -2.0 * g.height_m - depth_m * d.z());
  const Eigen::Vector3d pc = g.r_world_cam.transpose() * rel;
  if (pc.z() <= 1e-3) return false;
  const Eigen::Vector3d uv = g.k * (pc / pc.z());
  out = uv.head<2>();
  return true;
}

bool reflection_segment(const WaterGeometry& g, double u_px, double v_px, double min_depth_m, double max_depth_m,
                        Eigen::Vector2d& near_px, Eigen::Vector2d& far_px) {
  return reflection_pixel(g, u_px, v_px, min_depth_m, near_px) && reflection_pixel(g, u_px, v_px, max_depth_m, far_px);
}

bool mirror_source_segment(const WaterGeometry& g, double u_px, double v_px, double min_depth_m,
                           Eigen::Vector2d& near_px, Eigen::Vector2d& far_px) {
  const Eigen::Vector3d d = g.r_world_cam * (g.k.inverse() * Eigen::Vector3d(u_px, v_px, 1.0)).normalized();
  if (d.z() >= 0.0 || g.height_m <= 0.0) return false;
  // The water point W = C + t d (z = 0), the mirrored ray m from it; the
  // object at distance D along m is C + t d + D m.
  const double t = g.height_m / -d.z();
  const Eigen::Vector3d m(d.x(), d.y(), -d.z());
  const Eigen::Vector3d far_c = g.r_world_cam.transpose() * m;
  const Eigen::Vector3d near_c = g.r_world_cam.transpose() * (t * d + min_depth_m * m);
  if (far_c.z() <= 1e-6 || near_c.z() <= 1e-3) return false;
  far_px = (g.k * (far_c / far_c.z())).head<2>();
  near_px = (g.k * (near_c / near_c.z())).head<2>();
  return true;
}

// ---------------------------------------------------------------- RiverSegmenter

bool RiverSegmenter::configure(const SegmenterParams& p) {
  if (p.width_px < 2 * p.patch_px || p.height_px < 2 * p.patch_px || p.patch_px < 4) return false;
  p_ = p;
  dim_ = 6 + (p.use_gradient ? 2 : 0) + (p.use_lbp ? kLbpBins : 0);
  nx_ = p.width_px / p.patch_px;
  ny_ = p.height_px / p.patch_px;
  np_ = nx_ * ny_;
  rng_ = SplitMix(p.seed);
  const std::size_t px = static_cast<std::size_t>(p.width_px * p.height_px);
  lab_.assign(3 * px, 0);
  grey_.assign(px, 0);
  lbp_.assign(p.use_lbp ? px : 0, 0);
  gx_.assign(px, 0);
  gy_.assign(px, 0);
  const std::size_t hpx = p.reflections ? px : 0;
  sxx_.assign(hpx, 0.f), syy_.assign(hpx, 0.f), sxy_.assign(hpx, 0.f), tmp_.assign(hpx * 3, 0.f), harris_.assign(hpx, 0.f);
  const std::size_t nf = static_cast<std::size_t>(np_ * dim_);
  feat_.assign(nf, 0.f), zfeat_.assign(nf, 0.f), train_x_.assign(nf, 0.f), gmm_x_.assign(nf, 0.f);
  train_y_.assign(static_cast<std::size_t>(np_), 0);
  prob_.assign(static_cast<std::size_t>(np_), 0.f);
  side_.assign(static_cast<std::size_t>(np_), 0);
  label_.assign(static_cast<std::size_t>(np_), 0);
  component_.assign(static_cast<std::size_t>(np_), 0);
  queue_.assign(static_cast<std::size_t>(np_), 0);
  const std::size_t integral =
      p.reflections || p.dense_reflections ? static_cast<std::size_t>((p.width_px + 1) * (p.height_px + 1)) : 0;
  lab_sum_.assign(3 * integral, 0);
  grey_sum_.assign(integral, 0);
  grey_sq_sum_.assign(integral, 0);
  const int template_side = 2 * std::max(p.ncc_half_px, p.patch_px / 2 - 1) + 1;
  template_.assign(static_cast<std::size_t>(template_side * template_side), 0);
  feat_mean_.assign(static_cast<std::size_t>(dim_), 0.f), feat_std_.assign(static_cast<std::size_t>(dim_), 1.f);
  svm_mean_ = feat_mean_, svm_std_ = feat_std_;
  corner_cell_.assign(static_cast<std::size_t>(std::max(p.max_corners, 1)), 0);
  corner_resp_.assign(corner_cell_.size(), 0.f);
  above_.reserve(np_, dim_, p.gmm_components);
  below_.reserve(np_, dim_, p.gmm_components);
  old_.reserve(p.reservoir_capacity, dim_, p.gmm_components);
  svm_.reserve(np_, dim_);
  reservoir_.reserve(p.adaptive ? p.reservoir_capacity : 0, dim_);
  svm_ready_ = false;
  frame_ = 0;
  return true;
}

void RiverSegmenter::compute_planes(const std::uint8_t* bgr) {
  const int w = p_.width_px, h = p_.height_px;
  // Headers over our own buffers: OpenCV writes into them without reallocating.
  const cv::Mat src(h, w, CV_8UC3, const_cast<std::uint8_t*>(bgr));
  cv::Mat lab(h, w, CV_8UC3, lab_.data()), grey(h, w, CV_8UC1, grey_.data());
  cv::cvtColor(src, lab, cv::COLOR_BGR2Lab);
  cv::cvtColor(src, grey, cv::COLOR_BGR2GRAY);
  const std::uint8_t* g = grey_.data();
  for (int y = 1; y + 1 < h; ++y) {
    for (int x = 1; x + 1 < w; ++x) {
      const int i = y * w + x;
      gx_[static_cast<std::size_t>(i)] = static_cast<std::int16_t>(g[i + 1] - g[i - 1]);
      gy_[static_cast<std::size_t>(i)] = static_cast<std::int16_t>(g[i + w] - g[i - w]);
    }
  }
  if (p_.use_lbp) {
    for (int y = 1; y + 1 < h; ++y) {
      for (int x = 1; x + 1 < w; ++x) {
        const int i = y * w + x;
        const int c = g[i];
        // The 8 neighbours clockwise from the top-left, one bit each (written
        // out: GCC's sanitizer builds warn on a loop over a local array here).
        const auto ge = [c](int v) { return v >= c ? 1u : 0u; };
        const unsigned bits = ge(g[i - w - 1]) | ge(g[i - w]) << 1 | ge(g[i - w + 1]) << 2 | ge(g[i + 1]) << 3 |
                              ge(g[i + w + 1]) << 4 | ge(g[i + w]) << 5 | ge(g[i + w - 1]) << 6 | ge(g[i - 1]) << 7;
        lbp_[static_cast<std::size_t>(i)] = kLbpBin[bits];
      }
    }
  }
  if (p_.reflections) {
    // Harris: structure tensor summed over a 5x5 window (separable running sums).
    const std::size_t n = static_cast<std::size_t>(w * h);
    float* txx = tmp_.data();
    float* tyy = txx + n;
    float* txy = tyy + n;
    for (int y = 0; y < h; ++y) {
      for (int x = kHarrisHalf; x + kHarrisHalf < w; ++x) {
        float a = 0, b = 0, c = 0;
        for (int dx = -kHarrisHalf; dx <= kHarrisHalf; ++dx) {
          const std::size_t i = static_cast<std::size_t>(y * w + x + dx);
          const float fx = gx_[i], fy = gy_[i];
          a += fx * fx, b += fy * fy, c += fx * fy;
        }
        const std::size_t o = static_cast<std::size_t>(y * w + x);
        txx[o] = a, tyy[o] = b, txy[o] = c;
      }
    }
    const float k = static_cast<float>(p_.harris_k);
    for (int y = kHarrisHalf; y + kHarrisHalf < h; ++y) {
      for (int x = kHarrisHalf; x + kHarrisHalf < w; ++x) {
        float a = 0, b = 0, c = 0;
        for (int dy = -kHarrisHalf; dy <= kHarrisHalf; ++dy) {
          const std::size_t i = static_cast<std::size_t>((y + dy) * w + x);
          a += txx[i], b += tyy[i], c += txy[i];
        }
        harris_[static_cast<std::size_t>(y * w + x)] = a * b - c * c - k * (a + b) * (a + b);
      }
    }
  }
}

void RiverSegmenter::describe(int x0, int y0, float* out) const {
  const int w = p_.width_px, ps = p_.patch_px;
  double s[3] = {0, 0, 0}, ss[3] = {0, 0, 0}, gxs = 0, gys = 0;
  std::array<int, kLbpBins> hist{};
  for (int y = y0; y < y0 + ps; ++y) {
    for (int x = x0; x < x0 + ps; ++x) {
      const std::size_t i = static_cast<std::size_t>(y * w + x);
      for (int c = 0; c < 3; ++c) {
        const double v = lab_[3 * i + static_cast<std::size_t>(c)];
        s[c] += v, ss[c] += v * v;
      }
      gxs += std::abs(gx_[i]), gys += std::abs(gy_[i]);
      if (p_.use_lbp) ++hist[lbp_[i]];
    }
  }
  const double n = ps * ps;
  int o = 0;
  for (int c = 0; c < 3; ++c) out[o++] = static_cast<float>(s[c] / n) * kColourMeanScale;
  for (int c = 0; c < 3; ++c) {
    const double m = s[c] / n;
    out[o++] = static_cast<float>(std::sqrt(std::max(ss[c] / n - m * m, 0.0))) * kColourStdScale;
  }
  if (p_.use_gradient) {
    out[o++] = static_cast<float>(gxs / n) * kGradientScale;
    out[o++] = static_cast<float>(gys / n) * kGradientScale;
  }
  if (p_.use_lbp) {
    for (int b = 0; b < kLbpBins; ++b) out[o++] = static_cast<float>(hist[static_cast<std::size_t>(b)] / n) * kLbpScale;
  }
}

void RiverSegmenter::build_integrals() {
  const int w = p_.width_px, h = p_.height_px;
  const std::size_t row = static_cast<std::size_t>(w + 1);
  for (int y = 0; y < h; ++y) {
    std::int32_t acc[4] = {0, 0, 0, 0};
    std::int64_t acc2 = 0;
    for (int x = 0; x < w; ++x) {
      const std::size_t i = static_cast<std::size_t>(y * w + x);
      const std::size_t o = static_cast<std::size_t>(y + 1) * row + static_cast<std::size_t>(x + 1);
      for (std::size_t c = 0; c < 3; ++c) {
        acc[c] += lab_[3 * i + c];
        lab_sum_[3 * o + c] = lab_sum_[3 * (o - row) + c] + acc[c];
      }
      const std::int32_t v = grey_[i];
      acc[3] += v, acc2 += v * v;
      grey_sum_[o] = grey_sum_[o - row] + acc[3];
      grey_sq_sum_[o] = grey_sq_sum_[o - row] + acc2;
    }
  }
}

template <typename T>
double RiverSegmenter::box_sum(const std::vector<T>& sum, int cu, int cv, int hw, std::size_t stride, std::size_t c) const {
  const std::size_t row = static_cast<std::size_t>(p_.width_px + 1) * stride;
  const std::size_t x0 = static_cast<std::size_t>(cu - hw) * stride + c, x1 = static_cast<std::size_t>(cu + hw + 1) * stride + c;
  const std::size_t y0 = static_cast<std::size_t>(cv - hw) * row, y1 = static_cast<std::size_t>(cv + hw + 1) * row;
  return static_cast<double>(sum[y1 + x1] - sum[y1 + x0] - sum[y0 + x1] + sum[y0 + x0]);
}

double RiverSegmenter::window_var(int cu, int cv, int hw) const {
  const double n = (2 * hw + 1) * (2 * hw + 1);
  const double m = box_sum(grey_sum_, cu, cv, hw, 1, 0) / n;
  return box_sum(grey_sq_sum_, cu, cv, hw, 1, 0) / n - m * m;
}

void RiverSegmenter::window_lab(int cu, int cv, int hw, double* out) const {
  const double n = (2 * hw + 1) * (2 * hw + 1);
  for (std::size_t c = 0; c < 3; ++c) out[c] = box_sum(lab_sum_, cu, cv, hw, 3, c) / n;
}

double RiverSegmenter::flipped_template(int cu, int cv, int hw, std::uint8_t* out) const {
  const int w = p_.width_px, side = 2 * hw + 1;
  for (int j = -hw; j <= hw; ++j)
    std::copy_n(&grey_[static_cast<std::size_t>((cv - j) * w + cu - hw)], side, out + static_cast<std::size_t>((j + hw) * side));
  return box_sum(grey_sum_, cu, cv, hw, 1, 0) / (side * side);
}

double RiverSegmenter::correlate(const std::uint8_t* t, double t_mean, int cu, int cv, int hw) const {
  const int w = p_.width_px, side = 2 * hw + 1;
  // Integer products: exact, and the compiler may reorder (vectorize) them.
  std::int32_t cross = 0;
  for (int j = -hw; j <= hw; ++j) {
    const std::uint8_t* row = &grey_[static_cast<std::size_t>((cv + j) * w + cu - hw)];
    const std::uint8_t* tr = t + static_cast<std::size_t>((j + hw) * side);
    for (int i = 0; i < side; ++i) cross += static_cast<std::int32_t>(tr[i]) * row[i];
  }
  // sum (t - mean_t) s = sum t s - n mean_t mean_s
  return cross - t_mean * box_sum(grey_sum_, cu, cv, hw, 1, 0);
}

void RiverSegmenter::find_reflections(const Eigen::Vector3d& l, const WaterGeometry& g, SegmentStats& stats) {
  const int w = p_.width_px, h = p_.height_px, ps = p_.patch_px;
  const int margin = p_.ncc_half_px + p_.reflection_band_px + 1;
  // Strongest response per above-horizon patch; keep the max_corners best.
  float peak = 0.0f;
  for (float r : harris_) peak = std::max(peak, r);
  if (peak <= 0.0f) return;
  const float thr = static_cast<float>(p_.harris_rel_threshold) * peak;
  int nc = 0;
  const int cap = static_cast<int>(corner_cell_.size());
  for (int c = 0; c < np_; ++c) {
    if (side_[static_cast<std::size_t>(c)] != 0) continue;
    const int x0 = (c % nx_) * ps, y0 = (c / nx_) * ps;
    float best = thr;
    int best_i = -1;
    for (int y = std::max(y0, margin); y < std::min(y0 + ps, h - margin); ++y) {
      for (int x = std::max(x0, margin); x < std::min(x0 + ps, w - margin); ++x) {
        const float r = harris_[static_cast<std::size_t>(y * w + x)];
        if (r > best) best = r, best_i = y * w + x;
      }
    }
    if (best_i < 0) continue;
    // Insert into the top list (sorted by response, descending).
    int pos = nc < cap ? nc++ : cap;
    if (pos == cap && best <= corner_resp_[static_cast<std::size_t>(cap - 1)]) continue;
    if (pos == cap) pos = cap - 1;
    while (pos > 0 && corner_resp_[static_cast<std::size_t>(pos - 1)] < best) {
      corner_resp_[static_cast<std::size_t>(pos)] = corner_resp_[static_cast<std::size_t>(pos - 1)];
      corner_cell_[static_cast<std::size_t>(pos)] = corner_cell_[static_cast<std::size_t>(pos - 1)];
      --pos;
    }
    corner_resp_[static_cast<std::size_t>(pos)] = best;
    corner_cell_[static_cast<std::size_t>(pos)] = best_i;
  }
  stats.corners = nc;
  const int band = p_.reflection_band_px;
  const int max_steps = 2 * (w + h);
  const int hw = p_.ncc_half_px;
  const double n = (2 * hw + 1) * (2 * hw + 1);
  std::uint8_t* tmpl = template_.data();
  for (int c = 0; c < nc; ++c) {
    const int cu = corner_cell_[static_cast<std::size_t>(c)] % w, cv = corner_cell_[static_cast<std::size_t>(c)] / w;
    const double var_c = window_var(cu, cv, hw);
    if (var_c < kMinNccVariance) continue;  // flat windows do not match
    const double mean_c = flipped_template(cu, cv, hw, tmpl);
    double best = p_.ncc_threshold;
    int bu = -1, bv = -1;
    // Unknown depth: the mirrored points form a 3D line, so the reflection lies
    // on an image segment (nearest to farthest depth); walk it in 1 px steps.
    Eigen::Vector2d a, b;
    if (!reflection_segment(g, cu, cv, p_.reflection_min_depth_m, p_.reflection_max_depth_m, a, b)) continue;
    const Eigen::Vector2d ab = b - a;
    const int steps = std::min(static_cast<int>(std::ceil(ab.norm())), max_steps);
    const Eigen::Vector2d perp = ab.norm() > 1e-9 ? Eigen::Vector2d(-ab.y(), ab.x()) / ab.norm() : Eigen::Vector2d(1, 0);
    for (int s = 0; s <= steps; ++s) {
      const Eigen::Vector2d q = steps > 0 ? a + ab * (static_cast<double>(s) / steps) : a;
      for (int o = -band; o <= band; ++o) {
        const int ru = nearest_px(q.x() + o * perp.x());
        const int rv = nearest_px(q.y() + o * perp.y());
        if (ru < margin || ru >= w - margin || rv < margin || rv >= h - margin) continue;
        if (l.dot(Eigen::Vector3d(ru, rv, 1.0)) >= 0.0) continue;  // must be below the horizon
        const double var_r = window_var(ru, rv, hw);
        if (var_r < kMinNccVariance) continue;
        const double score = correlate(tmpl, mean_c, ru, rv, hw) / (n * std::sqrt(var_c * var_r));
        if (score > best) best = score, bu = ru, bv = rv;
      }
    }
    if (bu < 0) continue;
    const int cell = std::min(bv / ps, ny_ - 1) * nx_ + std::min(bu / ps, nx_ - 1);
    if (side_[static_cast<std::size_t>(cell)] == 0) continue;
    label_[static_cast<std::size_t>(cell)] = 3;
    ++stats.reflections;
  }
}

void RiverSegmenter::find_dense_reflections(const Eigen::Vector3d& l, const WaterGeometry& g, SegmentStats& stats) {
  const int w = p_.width_px, h = p_.height_px, ps = p_.patch_px;
  const int hw = ps / 2 - 1;  // the patch's own window, odd-sized about its centre
  const double n = (2 * hw + 1) * (2 * hw + 1);
  const double min_var = p_.dense_min_std_dn * p_.dense_min_std_dn;
  // A reflection has about its source's chroma and at most about its
  // lightness. Scaling a colour by k scales L* + 16, a* and b* alike (by k^1/3
  // in CIE Lab's cube-root range), so the water's chroma is compared at the
  // source's lightness: a dimmer mirror image of the same colour matches.
  const auto consistent = [&](const double* water, const double* src, double chroma_dn, double min_ratio) {
    const double lw = water[0] * kLabLightnessPerDn + kLabLightnessOffset;
    const double ls = src[0] * kLabLightnessPerDn + kLabLightnessOffset;
    const double k = ls / lw;
    const double da = (water[1] - kLabChromaZeroDn) * k - (src[1] - kLabChromaZeroDn);
    const double db = (water[2] - kLabChromaZeroDn) * k - (src[2] - kLabChromaZeroDn);
    const double ratio = water[0] / std::max(src[0], 1.0);
    return da * da + db * db < chroma_dn * chroma_dn && ratio >= min_ratio && ratio <= p_.dense_flat_max_ratio;
  };
  std::uint8_t* tmpl = template_.data();  // the water window, flipped
  for (int c = 0; c < np_; ++c) {
    if (side_[static_cast<std::size_t>(c)] != 1) continue;
    const int ru = (c % nx_) * ps + ps / 2, rv = (c / nx_) * ps + ps / 2;
    Eigen::Vector2d a, b;
    if (!mirror_source_segment(g, ru, rv, p_.dense_min_depth_m, a, b)) continue;
    double water[3];
    window_lab(ru, rv, hw, water);
    const double var_w = window_var(ru, rv, hw);
    const bool water_flat = var_w < min_var;
    const double mean_w = water_flat ? 0.0 : flipped_template(ru, rv, hw, tmpl);
    // From the sky end (b) toward the near end (a): the source must lie wholly
    // above the horizon and inside the image.
    const Eigen::Vector2d ab = a - b;
    const int steps = std::min(static_cast<int>(std::ceil(ab.norm())), p_.dense_max_steps);
    double best = 0.0;
    bool colour_match = false;
    for (int s = 0; s <= steps; ++s) {
      const Eigen::Vector2d q = steps > 0 ? b + ab * (static_cast<double>(s) / steps) : b;
      const int cu = nearest_px(q.x()), cv = nearest_px(q.y());
      if (cu < hw || cu >= w - hw || cv < hw || cv >= h - hw) continue;
      if (l.dot(Eigen::Vector3d(cu, cv + hw, 1.0)) < 0.0) break;  // reached the horizon
      const double var_s = window_var(cu, cv, hw);
      double src[3];
      window_lab(cu, cv, hw, src);
      if (water_flat || var_s < min_var) {
        if (consistent(water, src, p_.dense_flat_chroma_dn, p_.dense_flat_min_ratio)) {
          colour_match = true;
          break;
        }
        continue;
      }
      if (!consistent(water, src, p_.dense_ncc_chroma_dn, 0.0)) continue;
      best = std::max(best, correlate(tmpl, mean_w, cu, cv, hw) / (n * std::sqrt(var_w * var_s)));
    }
    if (best > p_.dense_ncc_threshold || colour_match) {
      if (label_[static_cast<std::size_t>(c)] == 4) --stats.novel;
      label_[static_cast<std::size_t>(c)] = 3;
      ++(colour_match ? stats.flat_reflections : stats.dense_reflections);
    }
  }
}

void RiverSegmenter::drop_unreflected_components(SegmentStats& stats) {
  // 4-connected components of the patches called river; a component with
  // fewer reflection matches than river_min_reflected_fraction of its patches
  // (and none) is set to P = 0.
  std::fill(component_.begin(), component_.end(), 0);
  const auto river = [&](int c) { return side_[static_cast<std::size_t>(c)] != 0 && prob_[static_cast<std::size_t>(c)] > 0.5f; };
  for (int seed = 0; seed < np_; ++seed) {
    if (component_[static_cast<std::size_t>(seed)] != 0 || !river(seed)) continue;
    int head = 0, tail = 0;
    int matched = 0;
    queue_[static_cast<std::size_t>(tail++)] = seed;
    component_[static_cast<std::size_t>(seed)] = 1;
    while (head < tail) {
      const int c = queue_[static_cast<std::size_t>(head++)];
      matched += label_[static_cast<std::size_t>(c)] == 3 ? 1 : 0;
      const int x = c % nx_, y = c / nx_;
      const int next[4] = {x > 0 ? c - 1 : -1, x + 1 < nx_ ? c + 1 : -1, y > 0 ? c - nx_ : -1, y + 1 < ny_ ? c + nx_ : -1};
      for (const int n : next) {
        if (n < 0 || component_[static_cast<std::size_t>(n)] != 0 || !river(n)) continue;
        component_[static_cast<std::size_t>(n)] = 1;
        queue_[static_cast<std::size_t>(tail++)] = n;
      }
    }
    if (matched > 0 && matched >= p_.river_min_reflected_fraction * tail) continue;
    // The queue still lists the component's patches.
    for (int i = 0; i < tail; ++i) prob_[static_cast<std::size_t>(queue_[static_cast<std::size_t>(i)])] = 0.0f;
    stats.dropped_patches += tail;
  }
}

bool RiverSegmenter::segment(const std::uint8_t* bgr, const Eigen::Vector3d& l, const WaterGeometry& geometry,
                             SegmentStats& stats) {
  stats = SegmentStats{};
  compute_planes(bgr);
  const int ps = p_.patch_px;
  const std::size_t dim = static_cast<std::size_t>(dim_);
  int na = 0, nb = 0;
  for (int c = 0; c < np_; ++c) {
    const int x0 = (c % nx_) * ps, y0 = (c / nx_) * ps;
    float* f = &feat_[static_cast<std::size_t>(c) * dim];
    describe(x0, y0, f);
    // Side from the patch's four corners.
    int below = 0;
    for (int k = 0; k < 4; ++k) {
      const double u = x0 - 0.5 + ((k & 1) ? ps : 0), v = y0 - 0.5 + ((k & 2) ? ps : 0);
      below += l.dot(Eigen::Vector3d(u, v, 1.0)) < 0.0 ? 1 : 0;
    }
    const std::uint8_t side = below == 0 ? 0 : (below == 4 ? 1 : 2);
    side_[static_cast<std::size_t>(c)] = side;
    label_[static_cast<std::size_t>(c)] = 0;
    if (side == 0) std::copy_n(f, dim, &gmm_x_[static_cast<std::size_t>(na++) * dim]);
  }
  stats.patches_above = na;
  // The above-horizon model; the below-horizon rows go after them in gmm_x_.
  const bool have_above = na >= kMinGmmSamples && above_.fit(gmm_x_.data(), na, p_.gmm_iterations, p_.gmm_var_floor);
  for (int c = 0; c < np_; ++c) {
    if (side_[static_cast<std::size_t>(c)] == 1) {
      std::copy_n(&feat_[static_cast<std::size_t>(c) * dim], dim, &gmm_x_[static_cast<std::size_t>(na + nb) * dim]);
      ++nb;
    }
  }
  stats.patches_below = nb;
  const bool have_below = nb >= kMinGmmSamples &&
                          below_.fit(&gmm_x_[static_cast<std::size_t>(na) * dim], nb, p_.gmm_iterations, p_.gmm_var_floor);
  const bool have_old = p_.adaptive && reservoir_.size() >= p_.reservoir_min &&
                        old_.fit(reservoir_.data(), reservoir_.size(), p_.gmm_iterations, p_.gmm_var_floor);
  stats.reservoir = reservoir_.size();

  // Training labels: above = non-river; confident below = river; novel below = non-river.
  for (int c = 0; c < np_; ++c) {
    const std::uint8_t side = side_[static_cast<std::size_t>(c)];
    const float* f = &feat_[static_cast<std::size_t>(c) * dim];
    float& pr = prob_[static_cast<std::size_t>(c)];
    pr = 0.0f;
    if (side == 0) {
      label_[static_cast<std::size_t>(c)] = 2;
      continue;
    }
    if (side != 1 || !have_below) continue;
    const double lb = below_.log_density(f);
    const double p_river = have_above ? 1.0 / (1.0 + std::exp(std::clamp(above_.log_density(f) - lb, -50.0, 50.0))) : 1.0;
    pr = static_cast<float>(p_river);
    if (have_old && lb - old_.log_density(f) > p_.novelty_threshold) {
      label_[static_cast<std::size_t>(c)] = 4;
      ++stats.novel;
    } else if (p_.gmm_positives && p_river > p_.river_confidence) {
      label_[static_cast<std::size_t>(c)] = 1;
    }
  }
  if ((p_.reflections || p_.dense_reflections) && na > 0 && nb > 0) build_integrals();
  if (p_.reflections && na > 0 && nb > 0) find_reflections(l, geometry, stats);
  if (p_.dense_reflections && na > 0 && nb > 0) find_dense_reflections(l, geometry, stats);
  if (!p_.gmm_positives) {
    // Too few reflection matches for an SVM (a frame with no mirror image in
    // it): this frame takes the paper's GMM-confident patches instead.
    int matched = 0;
    for (int c = 0; c < np_; ++c) matched += label_[static_cast<std::size_t>(c)] == 3 ? 1 : 0;
    if (matched < p_.min_reflection_examples) {
      stats.gmm_fallback = true;
      for (int c = 0; c < np_; ++c) {
        if (side_[static_cast<std::size_t>(c)] == 1 && label_[static_cast<std::size_t>(c)] == 0 &&
            prob_[static_cast<std::size_t>(c)] > p_.river_confidence)
          label_[static_cast<std::size_t>(c)] = 1;
      }
    }
  }

  // Standardize over the frame's patches for the SVM.
  for (std::size_t d = 0; d < dim; ++d) {
    double s = 0, ss = 0;
    for (int c = 0; c < np_; ++c) {
      const double v = feat_[static_cast<std::size_t>(c) * dim + d];
      s += v, ss += v * v;
    }
    const double m = s / np_;
    feat_mean_[d] = static_cast<float>(m);
    feat_std_[d] = static_cast<float>(std::sqrt(std::max(ss / np_ - m * m, 1e-6)));
  }
  int nt = 0;
  for (int c = 0; c < np_; ++c) {
    const std::uint8_t lab = label_[static_cast<std::size_t>(c)];
    if (lab == 0) continue;
    const bool pos = lab == 1 || lab == 3;
    (pos ? stats.positives : stats.negatives) += 1;
    const float* f = &feat_[static_cast<std::size_t>(c) * dim];
    float* z = &train_x_[static_cast<std::size_t>(nt) * dim];
    for (std::size_t d = 0; d < dim; ++d) z[d] = (f[d] - feat_mean_[d]) / feat_std_[d];
    train_y_[static_cast<std::size_t>(nt)] = pos ? 1 : -1;
    ++nt;
  }
  const bool trained = svm_.train(train_x_.data(), train_y_.data(), nt, p_.svm_c, p_.svm_epochs, rng_);
  if (trained) {
    svm_mean_ = feat_mean_;  // same sizes: no allocation
    svm_std_ = feat_std_;
    svm_ready_ = true;
  }
  stats.svm = trained;
  if (svm_ready_) {
    std::array<float, kMaxDim> z{};
    for (int c = 0; c < np_; ++c) {
      if (side_[static_cast<std::size_t>(c)] == 0) continue;
      const float* f = &feat_[static_cast<std::size_t>(c) * dim];
      for (std::size_t d = 0; d < dim; ++d) z[d] = (f[d] - svm_mean_[d]) / svm_std_[d];
      const double s = std::clamp(svm_.score(z.data()) * p_.svm_prob_scale, -50.0, 50.0);
      prob_[static_cast<std::size_t>(c)] = static_cast<float>(1.0 / (1.0 + std::exp(-s)));
    }
  }
  if (p_.reflection_floor > 0.0) {
    for (int c = 0; c < np_; ++c)
      if (label_[static_cast<std::size_t>(c)] == 3)
        prob_[static_cast<std::size_t>(c)] = std::max(prob_[static_cast<std::size_t>(c)], static_cast<float>(p_.reflection_floor));
  }
  // Only where the matches are the frame's river evidence (not with the GMM's examples).
  if (p_.river_needs_reflection && !p_.gmm_positives && !stats.gmm_fallback) drop_unreflected_components(stats);
  // Adaptive memory: this frame's river patches join the reservoir, then every
  // stored patch ages one frame (present next frame with probability lambda).
  if (p_.adaptive) {
    int river = 0;
    for (int c = 0; c < np_; ++c) river += side_[static_cast<std::size_t>(c)] == 1 && prob_[static_cast<std::size_t>(c)] > 0.5f ? 1 : 0;
    const double keep = river > 0 ? std::min(1.0, static_cast<double>(p_.reservoir_per_frame) / river) : 0.0;
    for (int c = 0; c < np_; ++c) {
      if (side_[static_cast<std::size_t>(c)] != 1 || prob_[static_cast<std::size_t>(c)] <= 0.5f) continue;
      if (rng_.uniform() < keep) reservoir_.add(&feat_[static_cast<std::size_t>(c) * dim], frame_);
    }
    reservoir_.age(p_.lambda, rng_);
  }
  ++frame_;
  return trained;
}

}  // namespace rivermap::modules
