// rivermap::vo — StereoScan-style stereo visual odometry (Geiger et al. 2011,
// the paper's ref. [20]), the algorithm behind modules/stereo_vo.
//
// Input per frame: a rectified 8-bit grey pair (left/right, row-major,
// stride = width), written by the caller into input_left()/input_right(), and
// its mid-exposure time. Rectified pinhole: fx, fy, cx, cy [px], baseline b [m]
// (right camera at +b along the left camera's x). Frames: optical, x right,
// y down, z forward.
//
// Per frame:
//   1. Features: libviso2's 5x5 blob and checkerboard-corner filter responses,
//      non-maximum suppression in (2 nms_radius + 1)^2 windows (separable max filter) -> four classes
//      (blob max/min, corner max/min), |response| >= detect_threshold. Each
//      feature gets a 32-byte descriptor: 3x3-Sobel du and dv at 16 sparse
//      offsets in an 11x11 window (bias invariant). Features are stored sorted
//      by class and 16 px search cell, so a window search touches few cells.
//   2. Start set: the starts_per_bucket strongest left features per bucket_px
//      bucket (even spatial spread).
//   3. Circular matching, minimum descriptor SAD at every link:
//      left_t -> right_t (same row +- row_tolerance, disparity in
//      [0, max_disparity]) -> right_t-1 (window of search_radius around the
//      position predicted by the filter's motion; match_radius_px without a
//      prediction) -> left_t-1 (same row) -> left_t (window around the start):
//      the circle must return to the start feature.
//   4. Sub-pixel: the right_t, left_t-1 and right_t-1 positions are aligned to
//      the 9x9 grey patch at the (integer) left_t feature by translational
//      Lucas-Kanade (zero-mean SSD), so all four observe the same scene point.
//      Rectified rows must then agree within epipolar_tolerance_px.
//   5. Triangulation of the t-1 pair: Z = fx b / d, X = (u - cx) Z / fx,
//      Y = (v - cy) Z / fy.
//   6. Motion T_t<-t-1 minimizing the reprojection error in both current
//      cameras (4 residuals per point), Gauss-Newton over 6 DOF (left
//      perturbation, translation first) inside RANSAC (3-point samples, fixed
//      iteration count, inlier when the 4-vector residual norm <=
//      inlier_threshold_px), then GN on all inliers (twice, inliers re-picked).
//      Measurement covariance sigma^2 (J^T J)^-1, sigma^2 from the residuals.
//   7. Framing Kalman filter (MotionFilter): constant acceleration on the
//      6-DOF velocity [m/s, rad/s] of the camera; the relative pose output is
//      the filtered velocity times dt, with covariance dt^2 P_vv.
// A frame that yields no motion (few features / matches, RANSAC failure)
// publishes the filter's prediction with its grown covariance.
//
// Memory: everything is allocated in configure() for a maximum image size
// (~ 10 bytes/px + strip buffers + 4 feature sets of max_features x 38 bytes:
// ~13 MB at 1024x768); process() never allocates.
// Speed (bench_stereo_vo, one core, CPU time): see the module header.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <array>
#include <cstdint>
#include <vector>

namespace rivermap::vo {

using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector6d = Eigen::Matrix<double, 6, 1>;

struct Intrinsics {
  int width_px = 0, height_px = 0;
  double fx_px = 0, fy_px = 0, cx_px = 0, cy_px = 0;
  double baseline_m = 0;
};

struct Params {
  int nms_radius_px = 5;            // NMS half window (EuRoC sweep: 3 -> 5.5 mm ATE, 5 -> 4.1 mm, fewer features)
  int detect_threshold = 50;        // [filter units] min |blob| / |corner| response
  int bucket_px = 32;               // start-feature buckets
  int starts_per_bucket = 4;        // strongest left features started per bucket
  int max_features = 32768;         // per image (all classes)
  int max_disparity_px = 128;       // nearest depth fx b / 128: 0.42 m on the sim rig
  int row_tolerance_px = 1;         // stereo search rows +- this
  int search_radius_px = 48;        // temporal search around the predicted position
  int match_radius_px = 200;        // temporal search without a prediction
  int refine_radius_px = 4;         // LK patch half width (9x9)
  double epipolar_tolerance_px = 1.0;  // |v_left - v_right| after refinement
  double min_disparity_px = 0.5;
  int ransac_iterations = 64;       // P(no clean 3-sample) = (1 - 0.5^3)^64 = 0.02 % at 50 % inliers
  double inlier_threshold_px = 2.0;
  int gn_iterations = 20;           // refinement on all inliers
  int ransac_gn_iterations = 8;     // per 3-point sample (starts at the prediction)
  int min_matches = 20;             // circular matches needed to try RANSAC
  int min_inliers = 12;
  double min_sigma_px = 0.1;        // floor of the measurement noise estimate
  std::uint64_t seed = 1;           // RANSAC sampler (deterministic)
  // Framing Kalman filter.
  bool kalman = true;
  double jerk_sigma_m_s3 = 4.0;     // [m/s^3] white jerk of the translation
  double jerk_sigma_rad_s3 = 4.0;   // [rad/s^3] white jerk of the rotation
};

// A rigid transform p_a = r * p_b + t (a <- b).
struct Rigid {
  Eigen::Matrix3d r = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  Rigid inverse() const { return Rigid{r.transpose(), -(r.transpose() * t)}; }
  Rigid operator*(const Rigid& o) const { return Rigid{r * o.r, r * o.t + t}; }
  Eigen::Vector3d operator*(const Eigen::Vector3d& p) const { return r * p + t; }
};

// Exp / Log of SO(3) on rotation vectors.
Eigen::Matrix3d so3_exp(const Eigen::Vector3d& w);
Eigen::Vector3d so3_log(const Eigen::Matrix3d& r);
Eigen::Matrix3d skew(const Eigen::Vector3d& v);
// Adjoint of T for left perturbations ordered (translation, rotation):
// T Exp(d) = Exp(Ad_T d) T.
Matrix6d adjoint(const Rigid& t);

// --- Geometry (exposed for the tests) ---------------------------------------

// Point in the left camera from a rectified pair observation; false if d < min.
bool triangulate(const Intrinsics& k, double u_left, double v_left, double u_right, double min_disparity_px,
                 Eigen::Vector3d& p_m);
// Projects a left-camera point into (u_l, v_l, u_r, v_r) [px]; j = d(uv)/d(p).
// False when z <= 1 mm.
bool project_stereo(const Intrinsics& k, const Eigen::Vector3d& p_m, Eigen::Vector4d& uv,
                    Eigen::Matrix<double, 4, 3>* j);

// Reprojection of a previous-frame point through T_t<-t-1 into the current
// pair; j = d(uv)/d(delta) for the left perturbation T <- Exp(delta) T,
// delta = (translation, rotation). False when behind the camera.
bool reproject(const Intrinsics& k, const Rigid& cur_prev, const Eigen::Vector3d& p_prev_m, Eigen::Vector4d& uv,
               Eigen::Matrix<double, 4, 6>* j);

// One correspondence for motion estimation: a point of the previous left
// camera and its observation in the current pair.
struct StereoObservation {
  Eigen::Vector3d p_prev_m;
  Eigen::Vector4d uv_cur;  // u_l, v_l, u_r, v_r [px]
};

struct MotionEstimate {
  Rigid cur_prev;                 // T_t<-t-1
  Matrix6d covariance;            // of the left perturbation of cur_prev (translation, rotation)
  int inliers = 0;
  double rms_px = 0;
  bool ok = false;
};

// Gauss-Newton on the listed observations from `t` (updated in place);
// jtj receives J^T J at the solution. False on divergence / degeneracy.
bool gauss_newton(const Intrinsics& k, const StereoObservation* obs, const int* idx, int n, int iterations,
                  Rigid& t, Matrix6d* jtj, double* ssr);

// RANSAC (3-point) + GN + refinement. `initial` seeds every GN (the prediction).
// inlier_mask (size n) receives the final inliers. No allocation.
MotionEstimate estimate_motion(const Intrinsics& k, const Params& p, const StereoObservation* obs, int n,
                               const Rigid& initial, std::uint64_t& rng_state, int* scratch_idx,
                               std::uint8_t* inlier_mask);

// --- Framing Kalman filter ---------------------------------------------------

// State: camera velocity xi = (v [m/s], w [rad/s]) of T_t-1<-t per second, and
// its rate (constant acceleration, white jerk). 12 states, fixed size.
class MotionFilter {
 public:
  void configure(double jerk_sigma_m_s3, double jerk_sigma_rad_s3);
  void reset() { initialized_ = false; }
  bool initialized() const { return initialized_; }
  // Prediction over dt: relative motion (T_t-1<-t) and its covariance, not committed.
  void predict(double dt_s, Rigid& prev_cur, Matrix6d& cov) const;
  // Commits the prediction over dt and, when `meas` is given, fuses the
  // measured relative motion (covariance of its left perturbation).
  void update(double dt_s, const Rigid* meas_prev_cur, const Matrix6d* meas_cov);
  // Current filtered relative motion over dt and its covariance.
  void output(double dt_s, Rigid& prev_cur, Matrix6d& cov) const;

 private:
  using Vector12d = Eigen::Matrix<double, 12, 1>;
  using Matrix12d = Eigen::Matrix<double, 12, 12>;
  void predicted(double dt_s, Vector12d& x, Matrix12d& p) const;
  Vector12d x_ = Vector12d::Zero();
  Matrix12d p_ = Matrix12d::Identity();
  double q_t_ = 1.0, q_r_ = 1.0;
  bool initialized_ = false;
};

// --- Odometry ----------------------------------------------------------------

enum class FrameStatus : std::uint8_t { kOk, kFirstFrame, kFewFeatures, kFewMatches, kRansacFailed };

struct FrameResult {
  FrameStatus status = FrameStatus::kFirstFrame;
  std::int64_t t_prev_ns = 0;     // the reference frame the motion is from
  Rigid prev_cur;                 // camera T_t-1<-t: filtered (or predicted on failure)
  Matrix6d covariance = Matrix6d::Identity();  // left perturbation of prev_cur, in camera t-1
  Rigid raw_prev_cur;             // unfiltered RANSAC/GN estimate (status kOk)
  int features_left = 0, features_right = 0, matches = 0, inliers = 0;
  double rms_px = 0;
  // [ms] thread CPU time of the stages (diagnostics; not used by the algorithm).
  double cpu_detect_ms = 0, cpu_match_ms = 0, cpu_motion_ms = 0;
};

struct Feature {
  std::int16_t u, v;
  std::int16_t response;
  std::uint8_t cls;
};

class StereoOdometry {
 public:
  static constexpr int kDescriptorBytes = 32;
  static constexpr int kCellPx = 16;
  static constexpr int kClasses = 4;
  static constexpr int kMaxStartsPerBucket = 16;
  static constexpr int kStripRows = 32;  // cache blocking of the filter and NMS passes

  // Allocates for images up to max_width x max_height. False on bad params.
  bool configure(const Params& p, int max_width_px, int max_height_px);
  // Sets the rectified camera (no allocation); resets the odometry.
  bool set_camera(const Intrinsics& k);
  const Intrinsics& camera() const { return k_; }
  const Params& params() const { return p_; }
  // The image kernels' SIMD twin (simd.hpp): the build's native one (SSE2 on
  // x86-64, NEON on aarch64) by default, or the portable reference. The
  // results are the same bit for bit; the tests run both.
  void use_portable_kernels(bool portable) { portable_kernels_ = portable; }
  const char* kernels() const;

  // The caller writes the current rectified grey pair here (stride = width).
  std::uint8_t* input_left() { return gray_l_[cur_].data(); }
  std::uint8_t* input_right() { return gray_r_[cur_].data(); }
  // Processes the pair in input_left/right taken at t_ns.
  const FrameResult& process(std::int64_t t_ns);
  // The prediction for a frame at t_ns that cannot be processed (blank,
  // frozen): the reference is kept, the filter is not changed.
  const FrameResult& predict_only(std::int64_t t_ns, FrameStatus status);
  void reset();

  const FrameResult& last() const { return res_; }
  // Features of the image in the current input slot (debug/tests).
  int feature_count(bool right) const { return sets_[cur_][right ? 1 : 0].n; }

 private:
  struct FeatureSet {
    int n = 0;
    std::vector<Feature> f;                 // sorted by (class, cell)
    std::vector<std::uint8_t> desc;         // n x 32, same order
    std::vector<int> cell_start;            // kClasses * cells + 1
  };
  struct Match {
    int lc, rc, rp, lp;                     // feature indices
    float u_rc, v_rc, u_lp, v_lp, u_rp, v_rp;  // refined positions
  };

  // The image kernels, on a SIMD twin of simd.hpp: Native, or Portable when
  // use_portable_kernels(true). Both give the same features bit for bit.
  template <class B>
  void filters_impl(const std::uint8_t* img);
  template <class B>
  void detect_impl(const std::uint8_t* img, FeatureSet& s);
  template <class B>
  int search_impl(const FeatureSet& s, const std::uint8_t* desc, int cls, int u0, int u1, int v0, int v1) const;
  void detect(const std::uint8_t* img, FeatureSet& s);
  int search(const FeatureSet& s, const std::uint8_t* desc, int cls, int u0, int u1, int v0, int v1) const;
  int match(const Rigid& pred_prev_cur, bool have_prediction);
  bool refine(const std::uint8_t* img, float& u, float& v) const;
  void prepare_template(const std::uint8_t* img, int u, int v);
  void finish(std::int64_t t_ns, const MotionEstimate* m);

  Params p_;
  Intrinsics k_;
  int max_w_ = 0, max_h_ = 0, cells_x_ = 0, cells_y_ = 0, buckets_x_ = 0, buckets_y_ = 0;
  int cur_ = 0;                              // slot of the current frame (images and sets)
  bool have_ref_ = false;
  bool portable_kernels_ = false;
  std::int64_t t_ref_ns_ = 0;
  std::array<std::vector<std::uint8_t>, 2> gray_l_, gray_r_;
  std::vector<std::uint8_t> du_, dv_;        // Sobel of the image being described
  std::vector<std::int16_t> h3_, h5_, h2_, blob_, corner_, tmp_, max_;  // h*, tmp, max: strips
  std::vector<Feature> raw_;                 // detections before sorting
  std::vector<int> cell_count_;
  std::array<std::array<FeatureSet, 2>, 2> sets_;  // [slot][left/right]
  std::vector<int> bucket_best_;             // buckets x kMaxStartsPerBucket
  std::vector<int> bucket_n_;
  std::vector<Match> matches_;
  std::vector<StereoObservation> obs_;
  std::vector<int> scratch_;
  std::vector<std::uint8_t> inlier_mask_;
  // LK template (left_t patch) and its inverse-compositional Hessian.
  std::vector<float> tmpl_, tgx_, tgy_;
  Eigen::Matrix2d tmpl_h_inv_ = Eigen::Matrix2d::Identity();
  float tmpl_mean_ = 0;
  bool tmpl_ok_ = false;
  std::uint64_t rng_ = 1;
  MotionFilter filter_;
  FrameResult res_;
};

}  // namespace rivermap::vo
