#include "tools/calibrate_laser/calibrate_laser.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <algorithm>
#include <cmath>
#include <deque>
#include <filesystem>
#include <numbers>
#include <unordered_map>
#include <utility>

#include "idl/topics.hpp"
#include "platform/record/recording.hpp"

namespace rivermap::calibrate {

namespace {

using Vec3 = Eigen::Vector3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat6 = Eigen::Matrix<double, 6, 6>;

constexpr double kPi = std::numbers::pi;
constexpr double kDeg = kPi / 180.0;
constexpr double kNsPerS = 1e9;
constexpr double kMotionSpeed_mps = 0.3;        // the vehicle counts as flying above this
constexpr TimeNs kReadMargin_ns = 1'000'000'000;  // poses read past the last scan (interpolation)
// Neighbours count as another view when their sweep angle differs by this:
// they then see the surface through another orientation of T_m.
constexpr double kMinViewSeparation_rad = 30.0 * kDeg;
constexpr std::size_t kMinNeighbours = 8;
constexpr std::size_t kMaxNeighbours = 24;       // evenly thinned beyond this (cost, not accuracy)
constexpr double kMinSpread = 0.15;              // second plane axis sigma >= this * radius: not a line
constexpr double kMaxThicknessRatio = 0.25;      // plane normal sigma <= this * second axis sigma
constexpr double kMadToSigma = 1.4826;
constexpr double kMinHuberDelta_m = 0.01;        // ~ the range noise: never tighter
constexpr double kInlierCut_m = 0.1;             // residual statistics exclude gross outliers
constexpr double kLmLambdaStart = 1e-3;
constexpr int kLmMaxTries = 8;
constexpr double kConvergedRot_rad = 1e-6;
constexpr double kConvergedTrans_m = 1e-6;
constexpr std::size_t kJackknifeBlocks = 10;  // time blocks of the stretch (uncertainty)

// Correspondence of one query point: the plane of its other-view neighbours.
struct Corr {
  std::uint32_t query;
  std::uint32_t begin, end;  // neighbours in Problem::nbr
  Vec3 n;                    // unit plane normal (fixed within one correspondence set)
};
struct Problem {
  std::vector<Corr> corr;
  std::vector<std::uint32_t> nbr;
};

void world_points(const Dataset& d, const Mount& m, std::vector<Vec3>& w) {
  const Eigen::Matrix3d r = m.q.toRotationMatrix();
  w.resize(d.samples.size());
  for (std::size_t i = 0; i < d.samples.size(); ++i) {
    const Sample& s = d.samples[i];
    w[i] = s.o_m + s.m * (m.t_m + r * s.p_laser_m);
  }
}

std::uint64_t cell_key(const Vec3& p, double cell_m) {
  constexpr std::int64_t kBias = 1 << 20;
  constexpr std::uint64_t kMask = (1u << 21) - 1;
  auto c = [&](double v) {
    return static_cast<std::uint64_t>(static_cast<std::int64_t>(std::floor(v / cell_m)) + kBias) & kMask;
  };
  return (c(p.x()) << 42) | (c(p.y()) << 21) | c(p.z());
}

Problem build_problem(const Dataset& d, const std::vector<Vec3>& w, double radius_m, std::size_t max_queries) {
  Problem prob;
  const std::size_t n = w.size();
  std::vector<std::pair<std::uint64_t, std::uint32_t>> keyed(n);
  for (std::size_t i = 0; i < n; ++i) keyed[i] = {cell_key(w[i], radius_m), static_cast<std::uint32_t>(i)};
  std::sort(keyed.begin(), keyed.end());
  std::unordered_map<std::uint64_t, std::pair<std::uint32_t, std::uint32_t>> cells;
  cells.reserve(n / 4 + 1);
  for (std::size_t i = 0; i < n;) {
    std::size_t j = i;
    while (j < n && keyed[j].first == keyed[i].first) ++j;
    cells.emplace(keyed[i].first, std::make_pair(static_cast<std::uint32_t>(i), static_cast<std::uint32_t>(j)));
    i = j;
  }
  const std::size_t stride = std::max<std::size_t>(1, n / std::max<std::size_t>(1, max_queries));
  const double r2 = radius_m * radius_m;
  std::vector<std::uint32_t> cand;
  for (std::size_t qi = 0; qi < n; qi += stride) {
    const Vec3& p = w[qi];
    const double sweep = d.samples[qi].sweep_rad;
    cand.clear();
    const auto ix = static_cast<std::int64_t>(std::floor(p.x() / radius_m));
    const auto iy = static_cast<std::int64_t>(std::floor(p.y() / radius_m));
    const auto iz = static_cast<std::int64_t>(std::floor(p.z() / radius_m));
    for (std::int64_t dx = -1; dx <= 1; ++dx) {
      for (std::int64_t dy = -1; dy <= 1; ++dy) {
        for (std::int64_t dz = -1; dz <= 1; ++dz) {
          const Vec3 c((static_cast<double>(ix + dx) + 0.5) * radius_m, (static_cast<double>(iy + dy) + 0.5) * radius_m,
                       (static_cast<double>(iz + dz) + 0.5) * radius_m);
          const auto it = cells.find(cell_key(c, radius_m));
          if (it == cells.end()) continue;
          for (std::uint32_t k = it->second.first; k < it->second.second; ++k) {
            const std::uint32_t j = keyed[k].second;
            if ((w[j] - p).squaredNorm() > r2) continue;
            if (std::fabs(std::remainder(d.samples[j].sweep_rad - sweep, 2 * kPi)) < kMinViewSeparation_rad) continue;
            cand.push_back(j);
          }
        }
      }
    }
    if (cand.size() < kMinNeighbours) continue;
    if (cand.size() > kMaxNeighbours) {
      std::sort(cand.begin(), cand.end());  // deterministic thinning, spread over time
      for (std::size_t k = 0; k < kMaxNeighbours; ++k) cand[k] = cand[k * cand.size() / kMaxNeighbours];
      cand.resize(kMaxNeighbours);
    }
    Vec3 mean = Vec3::Zero();
    for (std::uint32_t j : cand) mean += w[j];
    mean /= static_cast<double>(cand.size());
    Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
    for (std::uint32_t j : cand) cov += (w[j] - mean) * (w[j] - mean).transpose();
    cov /= static_cast<double>(cand.size());
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es;
    es.computeDirect(cov);
    const Vec3 ev = es.eigenvalues();  // increasing
    if (ev(1) < (kMinSpread * radius_m) * (kMinSpread * radius_m)) continue;
    if (ev(0) > kMaxThicknessRatio * kMaxThicknessRatio * ev(1)) continue;
    const auto begin = static_cast<std::uint32_t>(prob.nbr.size());
    prob.nbr.insert(prob.nbr.end(), cand.begin(), cand.end());
    prob.corr.push_back(Corr{static_cast<std::uint32_t>(qi), begin, static_cast<std::uint32_t>(prob.nbr.size()),
                             es.eigenvectors().col(0).normalized()});
  }
  return prob;
}

void residuals(const Problem& prob, const std::vector<Vec3>& w, std::vector<double>& r) {
  r.resize(prob.corr.size());
  for (std::size_t k = 0; k < prob.corr.size(); ++k) {
    const Corr& c = prob.corr[k];
    Vec3 mean = Vec3::Zero();
    for (std::uint32_t b = c.begin; b < c.end; ++b) mean += w[prob.nbr[b]];
    mean /= static_cast<double>(c.end - c.begin);
    r[k] = c.n.dot(w[c.query] - mean);
  }
}

double huber(double r, double delta) {
  const double a = std::fabs(r);
  return a <= delta ? 0.5 * r * r : delta * (a - 0.5 * delta);
}
double huber_weight(double r, double delta) {
  const double a = std::fabs(r);
  return a <= delta ? 1.0 : delta / a;
}
double total_cost(const std::vector<double>& r, double delta) {
  double c = 0.0;
  for (double v : r) c += huber(v, delta);
  return c;
}

double median_abs(const std::vector<double>& r) {
  if (r.empty()) return 0.0;
  std::vector<double> a(r.size());
  for (std::size_t i = 0; i < r.size(); ++i) a[i] = std::fabs(r[i]);
  std::nth_element(a.begin(), a.begin() + static_cast<std::ptrdiff_t>(a.size() / 2), a.end());
  return a[a.size() / 2];
}

Residuals summarize(const std::vector<double>& r, double delta) {
  Residuals s;
  s.count = r.size();
  s.median_abs_m = median_abs(r);
  s.huber_delta_m = delta;
  double sum2 = 0.0;
  std::size_t inliers = 0;
  for (double v : r) {
    s.huber_cost += huber(v, delta);
    if (std::fabs(v) < kInlierCut_m) {
      sum2 += v * v;
      ++inliers;
    }
  }
  if (!r.empty()) s.huber_cost /= static_cast<double>(r.size());
  s.rms_m = inliers > 0 ? std::sqrt(sum2 / static_cast<double>(inliers)) : 0.0;
  return s;
}

// d(P_world)/d(phi, tau) projected on n, for one sample: [u x a, a] with
// a = M^T n, u = R p_laser (b = t + exp(phi) R p, db/dphi = -[u]x).
Vec6 jacobian_row(const Sample& s, const Eigen::Matrix3d& r, const Vec3& n) {
  const Vec3 a = s.m.transpose() * n;
  const Vec3 u = r * s.p_laser_m;
  Vec6 j;
  j.head<3>() = u.cross(a);
  j.tail<3>() = a;
  return j;
}

// Gauss-Newton normal equations at the current points (IRLS Huber weights).
// With `blocks`, also per time block of the query point (the jackknife).
struct Block {
  Mat6 h = Mat6::Zero();
  Vec6 g = Vec6::Zero();
};
void normal_equations(const Dataset& d, const Problem& prob, const Mount& m, const std::vector<double>& r, double delta,
                      Mat6& h, Vec6& g, double& weighted_r2, std::vector<Block>* blocks = nullptr) {
  const Eigen::Matrix3d rot = m.q.toRotationMatrix();
  h.setZero();
  g.setZero();
  weighted_r2 = 0.0;
  for (std::size_t k = 0; k < prob.corr.size(); ++k) {
    const Corr& c = prob.corr[k];
    Vec6 jn = Vec6::Zero();
    for (std::uint32_t b = c.begin; b < c.end; ++b) jn += jacobian_row(d.samples[prob.nbr[b]], rot, c.n);
    const Vec6 j = jacobian_row(d.samples[c.query], rot, c.n) - jn / static_cast<double>(c.end - c.begin);
    const double wt = huber_weight(r[k], delta);
    h.noalias() += wt * j * j.transpose();
    g.noalias() += wt * r[k] * j;
    weighted_r2 += wt * r[k] * r[k];
    if (blocks != nullptr && !blocks->empty()) {
      const double span = std::max(d.duration_s, 1e-9);
      const double u = std::max(0.0, d.samples[c.query].t_s / span);
      const auto b = std::min(blocks->size() - 1, static_cast<std::size_t>(u * static_cast<double>(blocks->size())));
      (*blocks)[b].h.noalias() += wt * j * j.transpose();
      (*blocks)[b].g.noalias() += wt * r[k] * j;
    }
  }
}

Mount apply(const Mount& m, const Vec6& x) {
  Mount out;
  const Vec3 phi = x.head<3>();
  const double angle = phi.norm();
  const Eigen::Quaterniond dq =
      angle > 0 ? Eigen::Quaterniond(Eigen::AngleAxisd(angle, phi / angle)) : Eigen::Quaterniond::Identity();
  out.q = (dq * m.q).normalized();
  out.t_m = m.t_m + x.tail<3>();
  return out;
}


bool to_pose(const msg::PoseEstimate& m, modules::BodyPose& out) {
  const auto& p = m.position_m();
  const auto& q = m.orientation_q();
  for (double v : p) if (!std::isfinite(v)) return false;
  for (double v : q) if (!std::isfinite(v)) return false;
  out.t_ns = static_cast<TimeNs>(m.timestamp_sample());
  out.p_m = Vec3(p[0], p[1], p[2]);
  out.q = Eigen::Quaterniond(q[0], q[1], q[2], q[3]).normalized();
  return true;
}

double speed_mps(const msg::PoseEstimate& m) {
  const auto& v = m.velocity_m_s();
  const Vec3 vel(v[0], v[1], v[2]);
  return vel.allFinite() ? vel.norm() : 0.0;
}

Mount mount_of(const std::array<double, 3>& t, const std::array<double, 4>& q) {
  return Mount{Vec3(t[0], t[1], t[2]), Eigen::Quaterniond(q[0], q[1], q[2], q[3]).normalized()};
}

}  // namespace

Status load_recording(const std::string& path, const LoadOptions& opt, Dataset& out) {
  out = Dataset{};
  const std::string gt_name(msgs::topic_info(msgs::TopicId::gt_pose).name);
  const std::string est_name(msgs::topic_info(msgs::TopicId::pose_highrate).name);
  if (!opt.pose_topic.empty() && opt.pose_topic != gt_name && opt.pose_topic != est_name) {
    return Status(ErrorCode::kInvalidArgument, "pose topic must be " + gt_name + " or " + est_name);
  }
  if (!(opt.duration_s > 0) || opt.step_stride < 1 || !(opt.min_range_m >= 0) || !(opt.max_range_m > opt.min_range_m)) {
    return Status(ErrorCode::kInvalidArgument, "bad stretch, stride or range limits");
  }
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) return Status(ErrorCode::kNotFound, path + ": no such file");
  record::McapInput in;
  if (Status st = in.open(path); !st) return st;

  const auto duration_ns = static_cast<TimeNs>(opt.duration_s * kNsPerS);
  std::vector<modules::BodyPose> gt_poses, est_poses;
  std::deque<msg::LaserScan> scans;
  std::optional<msg::LaserMountTruth> truth;
  bool have_origin = false, have_begin = false;
  TimeNs origin_ns = 0, begin_ns = 0;
  std::size_t scans_seen = 0;
  runtime::InputSource::Item item{};
  msg::PoseEstimate pose;
  msg::LaserScan scan;
  while (in.next(item)) {
    if (!have_origin) {
      origin_ns = item.log_time_ns;
      have_origin = true;
      if (opt.start_s >= 0) {
        begin_ns = origin_ns + static_cast<TimeNs>(opt.start_s * kNsPerS);
        have_begin = true;
      }
    }
    if (have_begin && item.log_time_ns > begin_ns + duration_ns + kReadMargin_ns) break;
    const msgs::TopicCodec& codec = *msgs::topic_info(item.topic).codec;
    const bool is_gt = item.topic == msgs::TopicId::gt_pose, is_est = item.topic == msgs::TopicId::pose_highrate;
    if (is_gt || is_est) {
      if (Status st = codec.deserialize(item.cdr, &pose); !st) return st;
      modules::BodyPose bp;
      if (!to_pose(pose, bp)) continue;
      (is_gt ? gt_poses : est_poses).push_back(bp);
      // Auto start: the first pose (of the topic asked for, else any) above walking pace.
      const bool motion_topic = opt.pose_topic.empty() || opt.pose_topic == (is_gt ? gt_name : est_name);
      if (!have_begin && motion_topic && speed_mps(pose) > kMotionSpeed_mps) {
        begin_ns = bp.t_ns;
        have_begin = true;
        while (!scans.empty() && static_cast<TimeNs>(scans.front().timestamp_sample()) < begin_ns) scans.pop_front();
      }
    } else if (item.topic == msgs::TopicId::laser_scan) {
      if (Status st = codec.deserialize(item.cdr, &scan); !st) return st;
      ++scans_seen;
      const auto t = static_cast<TimeNs>(scan.timestamp_sample());
      if (have_begin) {
        if (t >= begin_ns && t < begin_ns + duration_ns) scans.push_back(scan);
      } else {
        // Not moving yet: keep the latest stretch in case it never does.
        scans.push_back(scan);
        while (static_cast<TimeNs>(scans.front().timestamp_sample()) + duration_ns <= t) scans.pop_front();
      }
    } else if (item.topic == msgs::TopicId::gt_laser_mount) {
      msg::LaserMountTruth m;
      if (Status st = codec.deserialize(item.cdr, &m); !st) return st;
      truth = m;
    } else if (item.topic == msgs::TopicId::sweep_encoder && out.encoder_counts_per_rev == 0) {
      msg::EncoderAngle e;
      if (Status st = codec.deserialize(item.cdr, &e); !st) return st;
      out.encoder_counts_per_rev = e.counts_per_rev();
    }
  }
  if (Status st = in.status(); !st) return st;
  if (scans_seen == 0) return Status(ErrorCode::kNotFound, path + ": no laser scans (rt/sensors/laser_scan)");
  if (scans.empty()) return Status(ErrorCode::kNotFound, path + ": no laser scans in the stretch asked for");
  const std::string topic = !opt.pose_topic.empty() ? opt.pose_topic : (!gt_poses.empty() ? gt_name : est_name);
  const std::vector<modules::BodyPose>& poses = topic == gt_name ? gt_poses : est_poses;
  if (poses.empty()) return Status(ErrorCode::kNotFound, path + ": no poses on " + topic);
  if (!have_begin) begin_ns = static_cast<TimeNs>(scans.front().timestamp_sample());

  out.pose_topic = topic;
  out.start_s = static_cast<double>(begin_ns - origin_ns) / kNsPerS;
  if (truth) {
    out.geometry.t_body_base_m = Vec3(truth->t_body_base_m()[0], truth->t_body_base_m()[1], truth->t_body_base_m()[2]);
    const auto& q = truth->q_body_base();
    out.geometry.q_body_base = Eigen::Quaterniond(q[0], q[1], q[2], q[3]).normalized();
    out.start = mount_of(truth->t_nominal_m(), truth->q_nominal());
    out.truth = mount_of(truth->t_true_m(), truth->q_true());
  } else {
    out.start = Mount{out.geometry.t_base_laser_m, out.geometry.q_base_laser};
  }
  out.geometry.t_base_laser_m = out.start.t_m;
  out.geometry.q_base_laser = out.start.q;

  modules::PoseRing ring;
  ring.reserve(poses.size());
  for (const modules::BodyPose& p : poses) ring.push(p);  // false: out of order, skipped

  // register_scan() applies the filters (range, water) and the eq. 1
  // conventions; each kept return is then re-expressed with T_m left free.
  const modules::RegistrationFilter filter{.min_range_m = opt.min_range_m, .max_range_m = opt.max_range_m,
                                           .drop_water = !opt.use_water, .free_rays = false};
  const Eigen::Matrix3d r_bb = out.geometry.q_body_base.toRotationMatrix();
  const Eigen::Matrix3d r_start = out.start.q.toRotationMatrix();
  msg::PointCloud cloud;
  modules::RegistrationCounts counts;
  TimeNs last_ns = begin_ns;
  for (std::size_t k = 0; k < scans.size(); ++k) {
    const msg::LaserScan& s = scans[k];
    if (modules::check_scan(s) != modules::ScanCheck::kOk) continue;
    const double s0 = s.sweep_angle_start_rad();
    const double s1 = modules::unwrap_sweep_end(s0, s.sweep_angle_end_rad());
    if (modules::register_scan(s, out.geometry, s0, s1, ring, filter, cloud, counts) != modules::RegisterResult::kOk) {
      continue;  // no pose at its start (outside the pose topic's span)
    }
    ++out.scans;
    const std::size_t n = s.ranges_m().size();
    const double ds = n > 1 ? (s1 - s0) / static_cast<double>(n - 1) : 0.0;
    for (const msg::CloudPoint& cp : cloud.points()) {
      if (cp.kind() != msg::POINT_RETURN) continue;
      const auto i = static_cast<std::size_t>(cp.dt_ns()) / s.time_increment_ns();
      if ((i + k) % static_cast<std::size_t>(opt.step_stride) != 0) continue;
      const TimeNs t = static_cast<TimeNs>(s.timestamp_sample()) + static_cast<TimeNs>(cp.dt_ns());
      Vec3 p;
      Eigen::Quaterniond q;
      if (!ring.at(t, p, q)) continue;
      const double sweep = s0 + ds * static_cast<double>(i);
      const double mirror =
          static_cast<double>(s.angle_min_rad()) + static_cast<double>(i) * static_cast<double>(s.angle_increment_rad());
      const double range = s.ranges_m()[i];
      Sample smp;
      smp.m = q.toRotationMatrix() * r_bb * Eigen::AngleAxisd(sweep, Vec3::UnitX()).toRotationMatrix();
      smp.o_m = p + q * out.geometry.t_body_base_m;
      smp.p_laser_m = Vec3(range * std::cos(mirror), range * std::sin(mirror), 0.0);
      smp.t_s = static_cast<double>(t - begin_ns) / kNsPerS;
      smp.sweep_rad = std::fmod(sweep, 2 * kPi);
      const Vec3 w = smp.o_m + smp.m * (out.start.t_m + r_start * smp.p_laser_m);
      out.max_model_gap_m = std::max(out.max_model_gap_m, (w - Vec3(cp.x_m(), cp.y_m(), cp.z_m())).norm());
      out.samples.push_back(smp);
      last_ns = std::max(last_ns, t);
    }
  }
  out.duration_s = static_cast<double>(last_ns - begin_ns) / kNsPerS;
  if (out.samples.empty()) return Status(ErrorCode::kNotFound, path + ": no laser returns with a pose in the stretch");
  return Status::ok();
}

Residuals evaluate(const Dataset& data, const Mount& mount, double radius_m, double delta_m, std::size_t max_queries) {
  std::vector<Vec3> w;
  world_points(data, mount, w);
  const Problem prob = build_problem(data, w, radius_m, max_queries);
  std::vector<double> r;
  residuals(prob, w, r);
  if (!(delta_m > 0)) delta_m = std::max(kMinHuberDelta_m, SolveOptions{}.huber_k * kMadToSigma * median_abs(r));
  return summarize(r, delta_m);
}

namespace {

// Parameter 3 (tau_x, along the sweep axis) held at its start value.
constexpr int kAxisTranslation = 3;
void hold_axis(Mat6& h, Vec6& g, bool identity) {
  h.row(kAxisTranslation).setZero();
  h.col(kAxisTranslation).setZero();
  if (identity) h(kAxisTranslation, kAxisTranslation) = 1.0;
  g(kAxisTranslation) = 0.0;
}

Calibration solve(const Dataset& data, const Mount& start, const SolveOptions& opt, bool held) {
  Calibration out;
  out.axis_translation_held = held;
  Mount cur = start;
  std::vector<Vec3> w;
  std::vector<double> r, r_try;
  double radius = opt.radius_start_m;
  double delta = kMinHuberDelta_m;
  Problem prob;
  for (int outer = 0; outer < opt.max_outer; ++outer) {
    world_points(data, cur, w);
    prob = build_problem(data, w, radius, opt.max_queries);
    residuals(prob, w, r);
    if (prob.corr.size() < 6) break;
    delta = std::max(kMinHuberDelta_m, opt.huber_k * kMadToSigma * median_abs(r));
    double cost = total_cost(r, delta);
    double lambda = kLmLambdaStart;
    bool moved = false;
    Vec6 last_step = Vec6::Zero();
    for (int inner = 0; inner < opt.max_inner; ++inner) {
      Mat6 h;
      Vec6 g;
      double wr2 = 0.0;
      normal_equations(data, prob, cur, r, delta, h, g, wr2);
      if (held) hold_axis(h, g, true);
      bool accepted = false;
      for (int tries = 0; tries < kLmMaxTries && !accepted; ++tries) {
        Mat6 damped = h;
        damped.diagonal() += lambda * h.diagonal();
        const Vec6 x = damped.ldlt().solve(-g);
        const Mount cand = apply(cur, x);
        world_points(data, cand, w);
        residuals(prob, w, r_try);
        const double c = total_cost(r_try, delta);
        if (c < cost) {
          cur = cand;
          cost = c;
          r.swap(r_try);
          lambda = std::max(lambda / 3.0, 1e-9);
          accepted = true;
          moved = true;
          last_step = x;
        } else {
          lambda *= 4.0;
        }
      }
      const bool converged = last_step.head<3>().norm() < kConvergedRot_rad && last_step.tail<3>().norm() < kConvergedTrans_m;
      if (!accepted || converged) break;
    }
    out.outer_iterations = outer + 1;
    const bool at_final = radius <= opt.radius_final_m;
    radius = std::max(opt.radius_final_m, radius * opt.radius_shrink);
    if (at_final && (!moved || (last_step.head<3>().norm() < 10 * kConvergedRot_rad &&
                                last_step.tail<3>().norm() < 10 * kConvergedTrans_m))) {
      break;
    }
  }
  out.estimate = cur;

  // Covariance at the estimate, on a fresh correspondence set.
  world_points(data, cur, w);
  prob = build_problem(data, w, opt.radius_final_m, opt.max_queries);
  residuals(prob, w, r);
  Mat6 h;
  Vec6 g;
  double wr2 = 0.0;
  std::vector<Block> blocks(kJackknifeBlocks);
  normal_equations(data, prob, cur, r, delta, h, g, wr2, &blocks);
  if (held) {
    hold_axis(h, g, true);
    for (Block& b : blocks) hold_axis(b.h, b.g, false);
  }
  out.residual_count = prob.corr.size();
  if (prob.corr.size() > 6) {
    const double sigma2 = wr2 / static_cast<double>(prob.corr.size() - 6);
    out.covariance_formal = sigma2 * h.inverse();
    if (held) out.covariance_formal(kAxisTranslation, kAxisTranslation) = 0.0;
    // Delete-a-block jackknife of one Gauss-Newton step: the spread of the
    // estimate over stretches with one time block left out.
    std::vector<Vec6> steps;
    for (const Block& b : blocks) {
      if (b.h.trace() <= 0) continue;
      steps.push_back((h - b.h).ldlt().solve(-(g - b.g)));
    }
    const auto k = static_cast<double>(steps.size());
    if (steps.size() >= 3) {
      Vec6 mean = Vec6::Zero();
      for (const Vec6& x : steps) mean += x / k;
      for (const Vec6& x : steps) out.covariance += (k - 1) / k * (x - mean) * (x - mean).transpose();
    } else {
      out.covariance = out.covariance_formal;
    }
    Vec6 scale;
    scale << 1 / kDeg, 1 / kDeg, 1 / kDeg, 1e3, 1e3, 1e3;
    const Mat6 cov_scaled = scale.asDiagonal() * out.covariance * scale.asDiagonal();
    Eigen::SelfAdjointEigenSolver<Mat6> es(cov_scaled);
    out.weakest = es.eigenvectors().col(5);
    out.weakest_sigma = std::sqrt(std::max(0.0, es.eigenvalues()(5)));
  }
  out.before = evaluate(data, start, opt.radius_final_m, delta, opt.max_queries);
  out.after = evaluate(data, cur, opt.radius_final_m, delta, opt.max_queries);
  return out;
}

}  // namespace

Calibration calibrate(const Dataset& data, const Mount& start, const SolveOptions& opt) {
  if (opt.axis_translation == AxisTranslation::kHeld) return solve(data, start, opt, true);
  Calibration free = solve(data, start, opt, false);
  const double axis_sigma_m = std::sqrt(std::max(0.0, free.covariance_formal(kAxisTranslation, kAxisTranslation)));
  if (opt.axis_translation == AxisTranslation::kFree || axis_sigma_m <= opt.max_axis_sigma_m) return free;
  // Not determined by this stretch: an estimate there is noise (and can be
  // further off than the hand measurement), so keep the hand-measured value.
  Calibration held = solve(data, start, opt, true);
  held.axis_sigma_free_m = axis_sigma_m;
  return held;
}

MountError mount_error(const Mount& a, const Mount& b) {
  const Vec3 d = a.t_m - b.t_m;
  return MountError{Eigen::AngleAxisd(a.q.conjugate() * b.q).angle() / kDeg, d.norm() * 1e3, std::fabs(d.x()) * 1e3,
                    d.tail<2>().norm() * 1e3};
}

Mount absorb_encoder_bias(const Mount& truth, std::uint32_t counts_per_rev) {
  if (counts_per_rev == 0) return truth;
  const Eigen::Quaterniond rx(Eigen::AngleAxisd(kPi / counts_per_rev, Vec3::UnitX()));  // half a count
  return Mount{rx * truth.t_m, (rx * truth.q).normalized()};
}

Eigen::Vector3d rpy_deg(const Eigen::Quaterniond& q) {
  const Eigen::Matrix3d r = q.toRotationMatrix();
  const double pitch = std::asin(std::clamp(-r(2, 0), -1.0, 1.0));
  const double roll = std::atan2(r(2, 1), r(2, 2));
  const double yaw = std::atan2(r(1, 0), r(0, 0));
  return Vec3(roll, pitch, yaw) / kDeg;
}

}  // namespace rivermap::calibrate
