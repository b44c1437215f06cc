#include "modules/stereo_vo/stereo_odometry.hpp"

#include "modules/stereo_vo/simd.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <limits>

namespace rivermap::vo {

namespace {

constexpr double kMinDepth_m = 1e-3;
constexpr double kMaxGap_s = 1.0;           // a longer reference gap restarts the filter
constexpr double kNoPredictionVar = 1e4;    // [m^2, rad^2] covariance when nothing is known
constexpr int kBackRadius_px = 16;        // left_t-1 -> left_t window of the circle's last link
constexpr int kLkIterations = 6;
constexpr float kLkConverged_px = 0.02f;
constexpr float kLkMaxShift_px = 2.0f;      // refinement may move a match this far from its integer position
constexpr double kMinLkDet = 1e-6;
constexpr double kGnConverged2 = 1e-16;    // [m^2 + rad^2] squared step that ends Gauss-Newton

// 16 sparse offsets (du and dv at each) in an 11x11 window.
constexpr std::array<std::array<int, 2>, 16> kDescOffsets{{{-3, -5}, {3, -5}, {-5, -3}, {-1, -3}, {1, -3}, {5, -3},
                                                            {-3, -1}, {3, -1}, {-3, 1}, {3, 1}, {-5, 3}, {-1, 3},
                                                            {1, 3}, {5, 3}, {-3, 5}, {3, 5}}};
constexpr int kDescRadius = 5;

inline std::uint64_t splitmix(std::uint64_t& s) {
  std::uint64_t z = (s += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

double thread_cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return 1e3 * static_cast<double>(ts.tv_sec) + 1e-6 * static_cast<double>(ts.tv_nsec);
}


}  // namespace

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d s;
  s << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return s;
}

Eigen::Matrix3d so3_exp(const Eigen::Vector3d& w) {
  const double th = w.norm();
  if (th < 1e-12) return Eigen::Matrix3d::Identity() + skew(w);
  return Eigen::AngleAxisd(th, w / th).toRotationMatrix();
}

Eigen::Vector3d so3_log(const Eigen::Matrix3d& r) {
  const Eigen::AngleAxisd aa(r);
  return aa.angle() * aa.axis();
}

Matrix6d adjoint(const Rigid& t) {
  Matrix6d a = Matrix6d::Zero();
  a.topLeftCorner<3, 3>() = t.r;
  a.topRightCorner<3, 3>() = skew(t.t) * t.r;
  a.bottomRightCorner<3, 3>() = t.r;
  return a;
}

bool triangulate(const Intrinsics& k, double u_left, double v_left, double u_right, double min_disparity_px,
                 Eigen::Vector3d& p_m) {
  const double d = u_left - u_right;
  if (!(d >= min_disparity_px)) return false;
  const double z = k.fx_px * k.baseline_m / d;
  p_m = Eigen::Vector3d((u_left - k.cx_px) * z / k.fx_px, (v_left - k.cy_px) * z / k.fy_px, z);
  return true;
}

bool project_stereo(const Intrinsics& k, const Eigen::Vector3d& p, Eigen::Vector4d& uv,
                    Eigen::Matrix<double, 4, 3>* j) {
  if (!(p.z() > kMinDepth_m)) return false;
  const double iz = 1.0 / p.z();
  const double xr = p.x() - k.baseline_m;
  uv << k.fx_px * p.x() * iz + k.cx_px, k.fy_px * p.y() * iz + k.cy_px, k.fx_px * xr * iz + k.cx_px,
      k.fy_px * p.y() * iz + k.cy_px;
  if (j != nullptr) {
    const double iz2 = iz * iz;
    *j << k.fx_px * iz, 0, -k.fx_px * p.x() * iz2,  //
        0, k.fy_px * iz, -k.fy_px * p.y() * iz2,     //
        k.fx_px * iz, 0, -k.fx_px * xr * iz2,        //
        0, k.fy_px * iz, -k.fy_px * p.y() * iz2;
  }
  return true;
}

bool reproject(const Intrinsics& k, const Rigid& cur_prev, const Eigen::Vector3d& p_prev, Eigen::Vector4d& uv,
               Eigen::Matrix<double, 4, 6>* j) {
  const Eigen::Vector3d x = cur_prev * p_prev;
  if (j == nullptr) return project_stereo(k, x, uv, nullptr);
  Eigen::Matrix<double, 4, 3> jp;
  if (!project_stereo(k, x, uv, &jp)) return false;
  // d x / d delta = [I, -[x]_x] for x <- Exp(delta) x.
  j->leftCols<3>() = jp;
  j->rightCols<3>() = -jp * skew(x);
  return true;
}

bool gauss_newton(const Intrinsics& k, const StereoObservation* obs, const int* idx, int n, int iterations, Rigid& t,
                  Matrix6d* jtj_out, double* ssr_out) {
  Matrix6d jtj;
  Vector6d jtr;
  double ssr = 0;
  // One extra pass evaluates J^T J and the residuals at the solution.
  for (int it = 0; it <= iterations; ++it) {
    jtj.setZero();
    jtr.setZero();
    ssr = 0;
    int used = 0;
    for (int m = 0; m < n; ++m) {
      const StereoObservation& o = obs[idx[m]];
      Eigen::Vector4d uv;
      Eigen::Matrix<double, 4, 6> jm;
      if (!reproject(k, t, o.p_prev_m, uv, &jm)) continue;
      const Eigen::Vector4d r = o.uv_cur - uv;
      jtj.noalias() += jm.transpose() * jm;
      jtr.noalias() += jm.transpose() * r;
      ssr += r.squaredNorm();
      ++used;
    }
    if (used < 3) return false;
    if (it == iterations) break;
    const Eigen::LDLT<Matrix6d> ldlt(jtj);
    if (ldlt.info() != Eigen::Success || !ldlt.isPositive()) return false;
    const Vector6d d = ldlt.solve(jtr);
    if (!d.allFinite()) return false;
    const Eigen::Matrix3d dr = so3_exp(d.tail<3>());
    t.r = dr * t.r;
    t.t = dr * t.t + d.head<3>();
    if (d.squaredNorm() < kGnConverged2) {
      iterations = it + 1;  // converged: the next pass only evaluates
    }
  }
  if (!t.r.allFinite() || !t.t.allFinite()) return false;
  if (jtj_out != nullptr) *jtj_out = jtj;
  if (ssr_out != nullptr) *ssr_out = ssr;
  return true;
}

MotionEstimate estimate_motion(const Intrinsics& k, const Params& p, const StereoObservation* obs, int n,
                               const Rigid& initial, std::uint64_t& rng, int* scratch, std::uint8_t* mask) {
  MotionEstimate out;
  out.covariance = Matrix6d::Identity() * kNoPredictionVar;
  if (n < 3) return out;
  const double thr2 = p.inlier_threshold_px * p.inlier_threshold_px;
  const auto count = [&](const Rigid& t, std::uint8_t* m) {
    int c = 0;
    for (int i = 0; i < n; ++i) {
      Eigen::Vector4d uv;
      const bool in = project_stereo(k, t * obs[i].p_prev_m, uv, nullptr) && (obs[i].uv_cur - uv).squaredNorm() <= thr2;
      if (m != nullptr) m[i] = in ? 1 : 0;
      c += in ? 1 : 0;
    }
    return c;
  };
  int best = -1;
  Rigid best_t = initial;
  for (int it = 0; it < p.ransac_iterations; ++it) {
    int s[3];
    s[0] = static_cast<int>(splitmix(rng) % static_cast<std::uint64_t>(n));
    do s[1] = static_cast<int>(splitmix(rng) % static_cast<std::uint64_t>(n)); while (s[1] == s[0]);
    do s[2] = static_cast<int>(splitmix(rng) % static_cast<std::uint64_t>(n)); while (s[2] == s[0] || s[2] == s[1]);
    Rigid t = initial;
    if (!gauss_newton(k, obs, s, 3, p.ransac_gn_iterations, t, nullptr, nullptr)) continue;
    const int c = count(t, nullptr);
    if (c > best) best = c, best_t = t;
  }
  if (best < std::max(p.min_inliers, 3)) return out;
  // Refinement on all inliers; the inliers are re-picked once at the refined motion.
  Rigid t = best_t;
  Matrix6d jtj;
  double ssr = 0;
  int m = 0;
  for (int round = 0; round < 2; ++round) {
    count(t, mask);
    m = 0;
    for (int i = 0; i < n; ++i)
      if (mask[i]) scratch[m++] = i;
    if (m < std::max(p.min_inliers, 3)) return out;
    if (!gauss_newton(k, obs, scratch, m, p.gn_iterations, t, &jtj, &ssr)) return out;
  }
  const Eigen::LDLT<Matrix6d> ldlt(jtj);
  if (ldlt.info() != Eigen::Success || !ldlt.isPositive()) return out;
  const double dof = std::max(4.0 * m - 6.0, 1.0);
  const double sigma2 = std::max(ssr / dof, p.min_sigma_px * p.min_sigma_px);
  out.covariance = sigma2 * ldlt.solve(Matrix6d::Identity());
  out.cur_prev = t;
  out.inliers = m;
  out.rms_px = std::sqrt(ssr / std::max(4.0 * m, 1.0));
  out.ok = out.covariance.allFinite();
  return out;
}

// --- MotionFilter ------------------------------------------------------------

void MotionFilter::configure(double jerk_sigma_m_s3, double jerk_sigma_rad_s3) {
  q_t_ = jerk_sigma_m_s3 * jerk_sigma_m_s3;
  q_r_ = jerk_sigma_rad_s3 * jerk_sigma_rad_s3;
  initialized_ = false;
}

void MotionFilter::predicted(double dt, Vector12d& x, Matrix12d& p) const {
  Matrix12d f = Matrix12d::Identity();
  f.topRightCorner<6, 6>() = dt * Matrix6d::Identity();
  x = f * x_;
  Matrix12d q = Matrix12d::Zero();
  for (int i = 0; i < 6; ++i) {
    const double s = i < 3 ? q_t_ : q_r_;  // white jerk, integrated over dt
    q(i, i) = s * dt * dt * dt / 3.0;
    q(i, i + 6) = q(i + 6, i) = s * dt * dt / 2.0;
    q(i + 6, i + 6) = s * dt;
  }
  p = f * p_ * f.transpose() + q;
}

namespace {
void velocity_to_motion(const Vector6d& v, const Matrix6d& pv, double dt, Rigid& prev_cur, Matrix6d& cov) {
  prev_cur.t = v.head<3>() * dt;
  prev_cur.r = so3_exp(v.tail<3>() * dt);
  cov = dt * dt * pv;
}
}  // namespace

void MotionFilter::predict(double dt, Rigid& prev_cur, Matrix6d& cov) const {
  if (!initialized_) {
    prev_cur = Rigid{};
    cov = Matrix6d::Identity() * kNoPredictionVar;
    return;
  }
  Vector12d x;
  Matrix12d p;
  predicted(dt, x, p);
  velocity_to_motion(x.head<6>(), p.topLeftCorner<6, 6>(), dt, prev_cur, cov);
}

void MotionFilter::update(double dt, const Rigid* meas, const Matrix6d* meas_cov) {
  Vector6d z = Vector6d::Zero();
  Matrix6d rz = Matrix6d::Identity();
  if (meas != nullptr) {
    z.head<3>() = meas->t / dt;
    z.tail<3>() = so3_log(meas->r) / dt;
    rz = *meas_cov / (dt * dt);
  }
  if (!initialized_) {
    if (meas == nullptr) return;
    x_.setZero();
    x_.head<6>() = z;
    p_.setZero();
    p_.topLeftCorner<6, 6>() = rz;
    // Unknown acceleration at start: about what the jerk builds in one second.
    for (int i = 0; i < 6; ++i) p_(i + 6, i + 6) = i < 3 ? q_t_ : q_r_;
    initialized_ = true;
    return;
  }
  Vector12d x;
  Matrix12d p;
  predicted(dt, x, p);
  x_ = x, p_ = p;
  if (meas == nullptr) return;
  const Matrix6d s = p_.topLeftCorner<6, 6>() + rz;
  const Eigen::LDLT<Matrix6d> ldlt(s);
  if (ldlt.info() != Eigen::Success) return;
  const Eigen::Matrix<double, 12, 6> kg = p_.leftCols<6>() * ldlt.solve(Matrix6d::Identity());
  x_ += kg * (z - x_.head<6>());
  const Matrix12d ikh = Matrix12d::Identity() - [&] {
    Matrix12d m = Matrix12d::Zero();
    m.leftCols<6>() = kg;
    return m;
  }();
  p_ = ikh * p_ * ikh.transpose();
  p_.noalias() += kg * rz * kg.transpose();  // Joseph form: stays symmetric positive definite
}

void MotionFilter::output(double dt, Rigid& prev_cur, Matrix6d& cov) const {
  if (!initialized_) {
    prev_cur = Rigid{};
    cov = Matrix6d::Identity() * kNoPredictionVar;
    return;
  }
  velocity_to_motion(x_.head<6>(), p_.topLeftCorner<6, 6>(), dt, prev_cur, cov);
}

// --- StereoOdometry ----------------------------------------------------------

bool StereoOdometry::configure(const Params& p, int max_w, int max_h) {
  if (max_w < 64 || max_h < 64 || p.nms_radius_px < 1 || p.bucket_px < 8 || p.starts_per_bucket < 1 ||
      p.starts_per_bucket > kMaxStartsPerBucket || p.max_features < 16 || p.ransac_iterations < 1 ||
      p.refine_radius_px < 1 || p.min_inliers < 3) {
    return false;
  }
  p_ = p;
  max_w_ = max_w, max_h_ = max_h;
  const std::size_t px = static_cast<std::size_t>(max_w) * static_cast<std::size_t>(max_h);
  for (int s = 0; s < 2; ++s) {
    gray_l_[s].assign(px, 0);
    gray_r_[s].assign(px, 0);
  }
  du_.assign(px, 128), dv_.assign(px, 128);
  blob_.assign(px, 0), corner_.assign(px, 0);
  // Strip buffers (cache blocking): the horizontal sums with their 2-row halo,
  // the NMS row pass with its n-row halo.
  const std::size_t strip = static_cast<std::size_t>(max_w);
  h3_.assign(strip * (kStripRows + 4), 0), h5_.assign(strip * (kStripRows + 4), 0), h2_.assign(strip * (kStripRows + 4), 0);
  tmp_.assign(strip * static_cast<std::size_t>(kStripRows + 2 * p.nms_radius_px), 0);
  max_.assign(strip * static_cast<std::size_t>(kStripRows + 2 * p.nms_radius_px), 0);
  raw_.resize(static_cast<std::size_t>(p.max_features));
  const int max_cells = ((max_w + kCellPx - 1) / kCellPx) * ((max_h + kCellPx - 1) / kCellPx);
  cell_count_.assign(static_cast<std::size_t>(kClasses * max_cells + 1), 0);
  for (auto& slot : sets_) {
    for (FeatureSet& s : slot) {
      s.n = 0;
      s.f.resize(static_cast<std::size_t>(p.max_features));
      // +16: the SIMD loads of the last descriptor stay inside the buffer.
      s.desc.assign(static_cast<std::size_t>(p.max_features) * kDescriptorBytes + 16, 0);
      s.cell_start.assign(static_cast<std::size_t>(kClasses * max_cells + 1), 0);
    }
  }
  const int max_buckets = ((max_w + p.bucket_px - 1) / p.bucket_px) * ((max_h + p.bucket_px - 1) / p.bucket_px);
  bucket_best_.assign(static_cast<std::size_t>(max_buckets * kMaxStartsPerBucket), 0);
  bucket_n_.assign(static_cast<std::size_t>(max_buckets), 0);
  const std::size_t max_matches = static_cast<std::size_t>(max_buckets * p.starts_per_bucket);
  matches_.resize(max_matches);
  obs_.resize(max_matches);
  scratch_.assign(max_matches, 0);
  inlier_mask_.assign(max_matches, 0);
  const std::size_t patch = static_cast<std::size_t>((2 * p.refine_radius_px + 1) * (2 * p.refine_radius_px + 1));
  tmpl_.assign(patch, 0.f), tgx_.assign(patch, 0.f), tgy_.assign(patch, 0.f);
  filter_.configure(p.jerk_sigma_m_s3, p.jerk_sigma_rad_s3);
  rng_ = p.seed;
  k_ = Intrinsics{};
  return true;
}

bool StereoOdometry::set_camera(const Intrinsics& k) {
  if (k.width_px < 64 || k.height_px < 64 || k.width_px > max_w_ || k.height_px > max_h_ || !(k.fx_px > 0) ||
      !(k.fy_px > 0) || !(k.baseline_m > 0) || !std::isfinite(k.cx_px) || !std::isfinite(k.cy_px)) {
    return false;
  }
  k_ = k;
  cells_x_ = (k.width_px + kCellPx - 1) / kCellPx;
  cells_y_ = (k.height_px + kCellPx - 1) / kCellPx;
  buckets_x_ = (k.width_px + p_.bucket_px - 1) / p_.bucket_px;
  buckets_y_ = (k.height_px + p_.bucket_px - 1) / p_.bucket_px;
  reset();
  return true;
}

void StereoOdometry::reset() {
  have_ref_ = false;
  filter_.reset();
  res_ = FrameResult{};
  for (auto& slot : sets_)
    for (FeatureSet& s : slot) s.n = 0;
}

template <class B>
void StereoOdometry::filters_impl(const std::uint8_t* img) {
  // In strips of kStripRows: the horizontal sums of a strip (and its 2-row
  // halo) stay in cache instead of streaming three full images through memory.
  const int w = k_.width_px, h = k_.height_px;
  const int x_end = 2 + ((w - 4) / 8) * 8;  // 8 pixels at a time (simd.hpp); columns past it are never features
  const std::ptrdiff_t W = w;
  for (int y0 = 4; y0 < h - 4; y0 += kStripRows) {
    const int y1 = std::min(y0 + kStripRows, h - 4);
    for (int y = y0 - 2; y < y1 + 2; ++y) {
      const std::uint8_t* r = img + static_cast<std::ptrdiff_t>(y) * w;
      const std::size_t srow = static_cast<std::size_t>(y - y0 + 2) * w;
      std::int16_t* o2 = &h2_[srow];
      std::int16_t* o3 = &h3_[srow];
      std::int16_t* o5 = &h5_[srow];
      for (int x = 2; x + 8 <= x_end && x + 10 <= w; x += 8) {
        const typename B::V m2 = B::load_u8(r + x - 2), m1 = B::load_u8(r + x - 1), c = B::load_u8(r + x), p1 = B::load_u8(r + x + 1),
                      p2 = B::load_u8(r + x + 2);
        const typename B::V s2 = B::add(c, p1);
        const typename B::V s3 = B::add(s2, m1);
        B::store(o2 + x, s2);
        B::store(o3 + x, s3);
        B::store(o5 + x, B::add(s3, B::add(m2, p2)));
      }
    }
    for (int y = y0; y < y1; ++y) {
      const std::size_t row = static_cast<std::size_t>(y) * w;
      const std::size_t srow = static_cast<std::size_t>(y - y0 + 2) * w;
      const std::int16_t* h5 = &h5_[srow];
      const std::int16_t* h3 = &h3_[srow];
      const std::int16_t* h2 = &h2_[srow];
      const std::uint8_t* r = img + row;
      std::int16_t* ob = &blob_[row];
      std::int16_t* oc = &corner_[row];
      for (int x = 4; x + 8 <= w - 4; x += 8) {
        // libviso2 blob: -1 ring (5x5), +1 inner 3x3, +8 centre = -S5 + 2 S3 + 7 I.
        const typename B::V s5 = B::add(B::add(B::add(B::load(h5 + x - 2 * W), B::load(h5 + x - W)),
                                                       B::add(B::load(h5 + x), B::load(h5 + x + W))),
                                         B::load(h5 + x + 2 * W));
        const typename B::V s3 = B::add(B::add(B::load(h3 + x - W), B::load(h3 + x)), B::load(h3 + x + W));
        const typename B::V c = B::load_u8(r + x);
        const typename B::V c7 = B::sub(B::template shift_left<3>(c), c);
        B::store(ob + x, B::add(B::sub(B::add(s3, s3), s5), c7));
        // Checkerboard corner: -TL +TR +BL -BR of the 2x2 blocks around the centre.
        const typename B::V tl = B::add(B::load(h2 + x - 2 - 2 * W), B::load(h2 + x - 2 - W));
        const typename B::V tr = B::add(B::load(h2 + x + 1 - 2 * W), B::load(h2 + x + 1 - W));
        const typename B::V bl = B::add(B::load(h2 + x - 2 + W), B::load(h2 + x - 2 + 2 * W));
        const typename B::V br = B::add(B::load(h2 + x + 1 + W), B::load(h2 + x + 1 + 2 * W));
        B::store(oc + x, B::sub(B::add(tr, bl), B::add(tl, br)));
      }
    }
  }
}

template <class B>
void StereoOdometry::detect_impl(const std::uint8_t* img, FeatureSet& s) {
  const int w = k_.width_px, h = k_.height_px, n = p_.nms_radius_px, tau = p_.detect_threshold;
  filters_impl<B>(img);
  const int margin = std::max(n, 1) + 2 * p_.refine_radius_px + 4;  // descriptor, filters and LK stay inside
  int count = 0;
  const int cap = p_.max_features;
  // NMS as a separable (2n+1)^2 max / min filter, 8 lanes (max and min from
  // the same loads): a feature is a pixel equal to its window's maximum
  // (minimum) with response >= tau (<= -tau). Classes: 0/1 blob max/min,
  // 2/3 corner max/min.
  const typename B::V hi = B::set1(static_cast<std::int16_t>(tau - 1));
  const typename B::V lo = B::set1(static_cast<std::int16_t>(-(tau - 1)));
  const int x_end = margin + ((w - 2 * margin) / 8) * 8;  // SIMD span; the rest of a row is never a feature
  for (int type = 0; type < 2 && count < cap; ++type) {
    const std::int16_t* src = type == 0 ? blob_.data() : corner_.data();
    for (int sy0 = margin; sy0 < h - margin && count < cap; sy0 += kStripRows) {
    const int sy1 = std::min(sy0 + kStripRows, h - margin);
    for (int y = sy0 - n; y < sy1 + n; ++y) {
      const std::int16_t* r = src + static_cast<std::size_t>(y) * w;
      std::int16_t* tx = &tmp_[static_cast<std::size_t>(y - sy0 + n) * w];
      std::int16_t* tn = &max_[static_cast<std::size_t>(y - sy0 + n) * w];
      for (int x = margin; x < x_end; x += 8) {
        typename B::V vx = B::load(r + x - n), vn = vx;
        for (int k = -n + 1; k <= n; ++k) {
          const typename B::V l = B::load(r + x + k);
          vx = B::max(vx, l), vn = B::min(vn, l);
        }
        B::store(tx + x, vx);
        B::store(tn + x, vn);
      }
    }
    for (int y = sy0; y < sy1 && count < cap; ++y) {
      const std::int16_t* r = src + static_cast<std::size_t>(y) * w;
      const std::int16_t* tx0 = &tmp_[static_cast<std::size_t>(y - sy0) * w];
      const std::int16_t* tn0 = &max_[static_cast<std::size_t>(y - sy0) * w];
      for (int x = margin; x < x_end && count < cap; x += 8) {
        typename B::V vx = B::load(tx0 + x);
        typename B::V vn = B::load(tn0 + x);
        for (int k = 1; k <= 2 * n; ++k) {
          const std::ptrdiff_t o = static_cast<std::ptrdiff_t>(k) * w + x;
          vx = B::max(vx, B::load(tx0 + o));
          vn = B::min(vn, B::load(tn0 + o));
        }
        const typename B::V rv = B::load(r + x);
        const unsigned mx = B::equal_and_greater(rv, vx, hi);
        const unsigned mn = B::equal_and_less(rv, vn, lo);
        if ((mx | mn) == 0) continue;
        for (int q = 0; q < 8 && count < cap; ++q) {
          const unsigned bit = 1u << q;
          if (((mx | mn) & bit) == 0) continue;
          const int cls = 2 * type + ((mn & bit) ? 1 : 0);
          raw_[static_cast<std::size_t>(count++)] =
              Feature{static_cast<std::int16_t>(x + q), static_cast<std::int16_t>(y),
                      static_cast<std::int16_t>(std::abs(static_cast<int>(r[x + q]))), static_cast<std::uint8_t>(cls)};
        }
      }
    }
    }  // strips
  }
  // Counting sort by (class, cell).
  const int cells = cells_x_ * cells_y_;
  std::fill(cell_count_.begin(), cell_count_.begin() + kClasses * cells + 1, 0);
  const auto key = [&](const Feature& f) { return f.cls * cells + (f.v / kCellPx) * cells_x_ + f.u / kCellPx; };
  for (int i = 0; i < count; ++i) ++cell_count_[static_cast<std::size_t>(key(raw_[static_cast<std::size_t>(i)]) + 1)];
  for (int k = 0; k < kClasses * cells; ++k) cell_count_[static_cast<std::size_t>(k + 1)] += cell_count_[static_cast<std::size_t>(k)];
  std::copy(cell_count_.begin(), cell_count_.begin() + kClasses * cells + 1, s.cell_start.begin());
  for (int i = 0; i < count; ++i) {
    const Feature& f = raw_[static_cast<std::size_t>(i)];
    s.f[static_cast<std::size_t>(cell_count_[static_cast<std::size_t>(key(f))]++)] = f;
  }
  s.n = count;
  // Sobel (3x3) du, dv as bytes: (g + 1024) >> 3 covers +-1020 exactly (8 px at a time).
  const typename B::V bias = B::set1(1024);
  for (int y = 1; y < h - 1; ++y) {
    const std::uint8_t* a = img + static_cast<std::ptrdiff_t>(y - 1) * w;
    const std::uint8_t* b = a + w;
    const std::uint8_t* c = b + w;
    std::uint8_t* ou = &du_[static_cast<std::size_t>(y) * w];
    std::uint8_t* ov = &dv_[static_cast<std::size_t>(y) * w];
    for (int x = 1; x + 9 <= w; x += 8) {
      const typename B::V a0 = B::load_u8(a + x - 1), a1 = B::load_u8(a + x), a2 = B::load_u8(a + x + 1);
      const typename B::V b0 = B::load_u8(b + x - 1), b2 = B::load_u8(b + x + 1);
      const typename B::V c0 = B::load_u8(c + x - 1), c1 = B::load_u8(c + x), c2 = B::load_u8(c + x + 1);
      const typename B::V db = B::sub(b2, b0);
      const typename B::V gu = B::add(B::add(B::sub(a2, a0), B::sub(c2, c0)), B::add(db, db));
      const typename B::V gv = B::sub(B::add(B::add(c0, c2), B::add(c1, c1)),
                                       B::add(B::add(a0, a2), B::add(a1, a1)));
      const typename B::V u8 = B::template shift_right_arithmetic<3>(B::add(gu, bias)), v8 = B::template shift_right_arithmetic<3>(B::add(gv, bias));
      B::store_u8_saturated(ou + x, u8);
      B::store_u8_saturated(ov + x, v8);
    }
  }
  static_assert(kDescRadius + 1 <= 8, "descriptor inside the detection margin");
  for (int i = 0; i < count; ++i) {
    const Feature& f = s.f[static_cast<std::size_t>(i)];
    std::uint8_t* d = &s.desc[static_cast<std::size_t>(i) * kDescriptorBytes];
    for (std::size_t k = 0; k < kDescOffsets.size(); ++k) {
      const std::size_t a = static_cast<std::size_t>(f.v + kDescOffsets[k][1]) * w + static_cast<std::size_t>(f.u + kDescOffsets[k][0]);
      d[2 * k] = du_[a];
      d[2 * k + 1] = dv_[a];
    }
  }
}

template <class B>
int StereoOdometry::search_impl(const FeatureSet& s, const std::uint8_t* desc, int cls, int u0, int u1, int v0,
                           int v1) const {
  u0 = std::max(u0, 0), v0 = std::max(v0, 0);
  u1 = std::min(u1, k_.width_px - 1), v1 = std::min(v1, k_.height_px - 1);
  if (u0 > u1 || v0 > v1) return -1;
  const int cells = cells_x_ * cells_y_;
  int best = -1, best_sad = std::numeric_limits<int>::max();
  for (int cy = v0 / kCellPx; cy <= v1 / kCellPx; ++cy) {
    const int base = cls * cells + cy * cells_x_;
    const int a = s.cell_start[static_cast<std::size_t>(base + u0 / kCellPx)];
    const int b = s.cell_start[static_cast<std::size_t>(base + u1 / kCellPx + 1)];  // cells of a row are contiguous
    for (int i = a; i < b; ++i) {
      const Feature& f = s.f[static_cast<std::size_t>(i)];
      if (f.u < u0 || f.u > u1 || f.v < v0 || f.v > v1) continue;
      const int sad = B::sad32(desc, &s.desc[static_cast<std::size_t>(i) * kDescriptorBytes]);
      if (sad < best_sad) best_sad = sad, best = i;
    }
  }
  return best;
}

void StereoOdometry::detect(const std::uint8_t* img, FeatureSet& s) {
  if (portable_kernels_) {
    detect_impl<simd::Portable>(img, s);
  } else {
    detect_impl<simd::Native>(img, s);
  }
}

int StereoOdometry::search(const FeatureSet& s, const std::uint8_t* desc, int cls, int u0, int u1, int v0,
                           int v1) const {
  return portable_kernels_ ? search_impl<simd::Portable>(s, desc, cls, u0, u1, v0, v1)
                           : search_impl<simd::Native>(s, desc, cls, u0, u1, v0, v1);
}

const char* StereoOdometry::kernels() const { return portable_kernels_ ? simd::Portable::kName : simd::Native::kName; }

void StereoOdometry::prepare_template(const std::uint8_t* img, int u, int v) {
  const int r = p_.refine_radius_px, w = k_.width_px;
  double hxx = 0, hxy = 0, hyy = 0, sum = 0;
  std::size_t i = 0;
  for (int dy = -r; dy <= r; ++dy) {
    const std::uint8_t* row = img + static_cast<std::ptrdiff_t>(v + dy) * w + u;
    for (int dx = -r; dx <= r; ++dx, ++i) {
      const float gx = 0.5f * (row[dx + 1] - row[dx - 1]);
      const float gy = 0.5f * (row[dx + w] - row[dx - w]);
      tmpl_[i] = row[dx], tgx_[i] = gx, tgy_[i] = gy;
      hxx += gx * gx, hxy += gx * gy, hyy += gy * gy, sum += row[dx];
    }
  }
  tmpl_mean_ = static_cast<float>(sum / static_cast<double>(i));
  const double det = hxx * hyy - hxy * hxy;
  tmpl_ok_ = det > kMinLkDet * (hxx + hyy) * (hxx + hyy) && det > 0;
  if (tmpl_ok_) tmpl_h_inv_ << hyy / det, -hxy / det, -hxy / det, hxx / det;
}

bool StereoOdometry::refine(const std::uint8_t* img, float& u, float& v) const {
  if (!tmpl_ok_) return false;
  const int r = p_.refine_radius_px, w = k_.width_px, h = k_.height_px;
  const float u_start = u, v_start = v;
  for (int it = 0; it < kLkIterations; ++it) {
    if (u - r < 1 || v - r < 1 || u + r + 2 > w - 1 || v + r + 2 > h - 1) return false;
    // Every patch pixel has the same sub-pixel offset: one set of bilinear weights.
    const int x0 = static_cast<int>(std::floor(u)), y0 = static_cast<int>(std::floor(v));
    const float fx = u - static_cast<float>(x0), fy = v - static_cast<float>(y0);
    const float w00 = (1 - fx) * (1 - fy), w10 = fx * (1 - fy), w01 = (1 - fx) * fy, w11 = fx * fy;
    float sum = 0;
    std::size_t i = 0;
    float buf[(2 * 8 + 1) * (2 * 8 + 1)];
    const std::size_t np = tmpl_.size();
    if (np > sizeof(buf) / sizeof(buf[0])) return false;
    for (int dy = -r; dy <= r; ++dy) {
      const std::uint8_t* a = img + static_cast<std::ptrdiff_t>(y0 + dy) * w + x0;
      const std::uint8_t* b = a + w;
      for (int dx = -r; dx <= r; ++dx, ++i) {
        buf[i] = w00 * a[dx] + w10 * a[dx + 1] + w01 * b[dx] + w11 * b[dx + 1];
        sum += buf[i];
      }
    }
    const float mean = sum / static_cast<float>(np);
    float bx = 0, by = 0;
    for (i = 0; i < np; ++i) {
      const float e = (buf[i] - mean) - (tmpl_[i] - tmpl_mean_);
      bx += tgx_[i] * e, by += tgy_[i] * e;
    }
    const double sx = tmpl_h_inv_(0, 0) * bx + tmpl_h_inv_(0, 1) * by;
    const double sy = tmpl_h_inv_(1, 0) * bx + tmpl_h_inv_(1, 1) * by;
    u -= static_cast<float>(sx), v -= static_cast<float>(sy);
    if (std::fabs(u - u_start) > kLkMaxShift_px || std::fabs(v - v_start) > kLkMaxShift_px) return false;
    if (std::fabs(sx) < kLkConverged_px && std::fabs(sy) < kLkConverged_px) break;
  }
  return std::isfinite(u) && std::isfinite(v);
}

int StereoOdometry::match(const Rigid& pred, bool have_pred) {
  const FeatureSet& lc = sets_[cur_][0];
  const FeatureSet& rc = sets_[cur_][1];
  const FeatureSet& lp = sets_[1 - cur_][0];
  const FeatureSet& rp = sets_[1 - cur_][1];
  const std::uint8_t* img_lc = gray_l_[cur_].data();
  const std::uint8_t* img_rc = gray_r_[cur_].data();
  const std::uint8_t* img_lp = gray_l_[1 - cur_].data();
  const std::uint8_t* img_rp = gray_r_[1 - cur_].data();
  // Start set: the strongest features of each bucket.
  const int nb = buckets_x_ * buckets_y_, kb = p_.starts_per_bucket;
  std::fill(bucket_n_.begin(), bucket_n_.begin() + nb, 0);
  for (int i = 0; i < lc.n; ++i) {
    const Feature& f = lc.f[static_cast<std::size_t>(i)];
    const int b = (f.v / p_.bucket_px) * buckets_x_ + f.u / p_.bucket_px;
    int* best = &bucket_best_[static_cast<std::size_t>(b * kMaxStartsPerBucket)];
    int& nbest = bucket_n_[static_cast<std::size_t>(b)];
    int pos = nbest;
    while (pos > 0 && lc.f[static_cast<std::size_t>(best[pos - 1])].response < f.response) --pos;
    if (pos >= kb) continue;
    for (int q = std::min(nbest, kb - 1); q > pos; --q) best[q] = best[q - 1];
    best[pos] = i;
    nbest = std::min(nbest + 1, kb);
  }
  const int radius = have_pred ? p_.search_radius_px : p_.match_radius_px;
  const int tol = p_.row_tolerance_px, maxd = p_.max_disparity_px;
  int n = 0;
  for (int b = 0; b < nb; ++b) {
    for (int q = 0; q < bucket_n_[static_cast<std::size_t>(b)]; ++q) {
      const int i = bucket_best_[static_cast<std::size_t>(b * kMaxStartsPerBucket + q)];
      const Feature& f = lc.f[static_cast<std::size_t>(i)];
      const std::uint8_t* d_lc = &lc.desc[static_cast<std::size_t>(i) * kDescriptorBytes];
      const int j = search(rc, d_lc, f.cls, f.u - maxd, f.u, f.v - tol, f.v + tol);
      if (j < 0) continue;
      const Feature& fr = rc.f[static_cast<std::size_t>(j)];
      // Where the point was at t-1, from its disparity and the predicted motion.
      double ulp = f.u, vlp = f.v, urp = fr.u, vrp = fr.v;
      if (have_pred) {
        Eigen::Vector3d x;
        const double disp = std::max<double>(f.u - fr.u, p_.min_disparity_px);
        if (!triangulate(k_, f.u, f.v, f.u - disp, p_.min_disparity_px * 0.5, x)) continue;
        Eigen::Vector4d uv;
        if (!project_stereo(k_, pred * x, uv, nullptr)) continue;
        ulp = uv[0], vlp = uv[1], urp = uv[2], vrp = uv[3];
      }
      const int k = search(rp, &rc.desc[static_cast<std::size_t>(j) * kDescriptorBytes], f.cls,
                           static_cast<int>(std::lround(urp)) - radius, static_cast<int>(std::lround(urp)) + radius,
                           static_cast<int>(std::lround(vrp)) - radius, static_cast<int>(std::lround(vrp)) + radius);
      if (k < 0) continue;
      const Feature& fk = rp.f[static_cast<std::size_t>(k)];
      const int l = search(lp, &rp.desc[static_cast<std::size_t>(k) * kDescriptorBytes], f.cls, fk.u, fk.u + maxd,
                           fk.v - tol, fk.v + tol);
      if (l < 0) continue;
      const Feature& fl = lp.f[static_cast<std::size_t>(l)];
      // Back to t: the window around where the prediction maps left_t-1's
      // feature; with a prediction it must also agree with it (kBackRadius_px),
      // without one the window is the full temporal radius.
      const int cu = fl.u - static_cast<int>(std::lround(ulp)) + f.u;
      const int cv = fl.v - static_cast<int>(std::lround(vlp)) + f.v;
      const int rb = have_pred ? std::min(radius, kBackRadius_px) : radius;
      const int back = search(lc, &lp.desc[static_cast<std::size_t>(l) * kDescriptorBytes], f.cls, cu - rb, cu + rb,
                              cv - rb, cv + rb);
      if (back != i) continue;
      // Sub-pixel: everything aligned to the left_t patch.
      prepare_template(img_lc, f.u, f.v);
      Match m{i, j, k, l, static_cast<float>(fr.u), static_cast<float>(fr.v), static_cast<float>(fl.u),
              static_cast<float>(fl.v), static_cast<float>(fk.u), static_cast<float>(fk.v)};
      if (!refine(img_rc, m.u_rc, m.v_rc) || !refine(img_lp, m.u_lp, m.v_lp) || !refine(img_rp, m.u_rp, m.v_rp)) continue;
      if (std::fabs(m.v_rc - static_cast<float>(f.v)) > p_.epipolar_tolerance_px ||
          std::fabs(m.v_rp - m.v_lp) > p_.epipolar_tolerance_px) {
        continue;
      }
      if (static_cast<float>(f.u) - m.u_rc < p_.min_disparity_px || m.u_lp - m.u_rp < p_.min_disparity_px) continue;
      matches_[static_cast<std::size_t>(n++)] = m;
    }
  }
  return n;
}

void StereoOdometry::finish(std::int64_t t_ns, const MotionEstimate* m) {
  const double dt = static_cast<double>(t_ns - t_ref_ns_) * 1e-9;
  if (m != nullptr) {
    const Rigid prev_cur = m->cur_prev.inverse();
    // Left perturbation of the inverse: d' = -Ad_{T^-1} d.
    const Matrix6d ad = adjoint(prev_cur);
    const Matrix6d cov = ad * m->covariance * ad.transpose();
    filter_.update(dt, &prev_cur, &cov);
    res_.raw_prev_cur = prev_cur;
    if (p_.kalman) {
      filter_.output(dt, res_.prev_cur, res_.covariance);
    } else {
      res_.prev_cur = prev_cur, res_.covariance = cov;
    }
  } else {
    filter_.predict(dt, res_.prev_cur, res_.covariance);
    filter_.update(dt, nullptr, nullptr);
  }
  res_.t_prev_ns = t_ref_ns_;
  // The current frame becomes the reference.
  have_ref_ = true;
  t_ref_ns_ = t_ns;
  cur_ = 1 - cur_;
}

const FrameResult& StereoOdometry::predict_only(std::int64_t t_ns, FrameStatus status) {
  res_ = FrameResult{};
  res_.status = status;
  res_.t_prev_ns = have_ref_ ? t_ref_ns_ : t_ns;
  const double dt = have_ref_ ? static_cast<double>(t_ns - t_ref_ns_) * 1e-9 : 0.0;
  filter_.predict(std::max(dt, 0.0), res_.prev_cur, res_.covariance);
  if (!have_ref_) res_.covariance = Matrix6d::Identity() * kNoPredictionVar;
  return res_;
}

const FrameResult& StereoOdometry::process(std::int64_t t_ns) {
  FeatureSet& l = sets_[cur_][0];
  FeatureSet& r = sets_[cur_][1];
  const double c0 = thread_cpu_ms();
  detect(gray_l_[cur_].data(), l);
  detect(gray_r_[cur_].data(), r);
  const double c1 = thread_cpu_ms();
  const int nl = l.n, nr = r.n;
  if (nl < p_.min_matches || nr < p_.min_matches) {
    predict_only(t_ns, FrameStatus::kFewFeatures);  // the reference is kept
    res_.features_left = nl, res_.features_right = nr;
    return res_;
  }
  if (!have_ref_ || t_ns <= t_ref_ns_) {
    res_ = FrameResult{};
    res_.status = FrameStatus::kFirstFrame;
    res_.features_left = nl, res_.features_right = nr;
    res_.t_prev_ns = t_ns;
    filter_.reset();
    have_ref_ = true;
    t_ref_ns_ = t_ns;
    cur_ = 1 - cur_;
    return res_;
  }
  res_ = FrameResult{};
  res_.features_left = nl, res_.features_right = nr;
  const double dt = static_cast<double>(t_ns - t_ref_ns_) * 1e-9;
  if (dt > kMaxGap_s) filter_.reset();
  Rigid pred;
  Matrix6d pred_cov;
  filter_.predict(dt, pred, pred_cov);
  const int n = match(pred, filter_.initialized());
  const double c2 = thread_cpu_ms();
  res_.cpu_detect_ms = c1 - c0, res_.cpu_match_ms = c2 - c1;
  res_.matches = n;
  if (n < p_.min_matches) {
    res_.status = FrameStatus::kFewMatches;
    finish(t_ns, nullptr);
    return res_;
  }
  int no = 0;
  for (int i = 0; i < n; ++i) {
    const Match& m = matches_[static_cast<std::size_t>(i)];
    StereoObservation& o = obs_[static_cast<std::size_t>(no)];
    if (!triangulate(k_, m.u_lp, m.v_lp, m.u_rp, p_.min_disparity_px, o.p_prev_m)) continue;
    const Feature& f = sets_[cur_][0].f[static_cast<std::size_t>(m.lc)];
    o.uv_cur << f.u, f.v, m.u_rc, m.v_rc;
    ++no;
  }
  const MotionEstimate est =
      estimate_motion(k_, p_, obs_.data(), no, pred.inverse(), rng_, scratch_.data(), inlier_mask_.data());
  res_.cpu_motion_ms = thread_cpu_ms() - c2;
  if (!est.ok) {
    res_.status = FrameStatus::kRansacFailed;
    finish(t_ns, nullptr);
    return res_;
  }
  res_.status = FrameStatus::kOk;
  res_.inliers = est.inliers;
  res_.rms_px = est.rms_px;
  finish(t_ns, &est);
  return res_;
}

}  // namespace rivermap::vo
