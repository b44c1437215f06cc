#include "tools/import/euroc.hpp"

#include <sys/stat.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <numbers>
#include <sstream>
#include <string_view>

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "platform/clock/clock.hpp"
#include "platform/record/recording.hpp"

namespace rivermap::import {

namespace {

constexpr double kRadToDeg = 180.0 / std::numbers::pi;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr std::uint64_t kMissionStart_ns = kNsPerSecond;  // as the simulator
constexpr double kRotationOrthoTol = 1e-3;                // |R^T R - I| of a sensor.yaml T_BS
constexpr std::size_t kCamFields = 2, kImuFields = 7, kPoseFields = 8, kStateVelocityFields = 11;
constexpr std::size_t kUnpairedListed = 5;                // stamps named in the metadata

std::string at(const std::string& path, std::size_t line) { return path + ":" + std::to_string(line) + ": "; }

bool is_dir(const std::string& p) {
  struct stat sb{};
  return stat(p.c_str(), &sb) == 0 && S_ISDIR(sb.st_mode);
}
bool is_file(const std::string& p) {
  struct stat sb{};
  return stat(p.c_str(), &sb) == 0 && S_ISREG(sb.st_mode);
}

std::string_view trim(std::string_view s) {
  while (!s.empty() && (s.front() == ' ' || s.front() == '\t')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\t' || s.back() == '\r')) s.remove_suffix(1);
  return s;
}

bool parse_double(std::string_view s, double& out) {
  s = trim(s);
  const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), out);
  return ec == std::errc() && ptr == s.data() + s.size() && std::isfinite(out);
}

// "1403715274312143104" or "1403715274312143104.0000000000" (groundtruth_left_cam.csv).
bool parse_stamp(std::string_view s, std::uint64_t& out) {
  s = trim(s);
  const auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), out);
  if (ec != std::errc() || ptr == s.data()) return false;
  std::string_view rest(ptr, static_cast<std::size_t>(s.data() + s.size() - ptr));
  if (rest.empty()) return true;
  if (rest.front() != '.' || rest.size() < 2) return false;
  for (char c : rest.substr(1)) {
    if (c < '0' || c > '9') return false;
  }
  if (rest[1] >= '5') ++out;  // sub-nanosecond: round
  return true;
}

Result<std::string> read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return Status(ErrorCode::kNotFound, path + ": missing or unreadable");
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) return Status(ErrorCode::kIo, path + ": read error");
  return ss.str();
}

using RowFn = std::function<Status(std::size_t line, const std::vector<std::string_view>& fields)>;

// Calls fn for each data line of a EuRoC csv ('#' lines are headers, blank lines skipped).
Status for_each_csv_row(const std::string& path, std::size_t min_fields, const RowFn& fn) {
  Result<std::string> text = read_text(path);
  if (!text) return text.status();
  std::string_view all = *text;
  std::vector<std::string_view> fields;
  std::size_t line = 0, rows = 0;
  while (!all.empty()) {
    ++line;
    const std::size_t nl = all.find('\n');
    std::string_view l = trim(all.substr(0, nl));
    all = nl == std::string_view::npos ? std::string_view() : all.substr(nl + 1);
    if (l.empty() || l.front() == '#') continue;
    fields.clear();
    for (std::size_t start = 0;;) {
      const std::size_t comma = l.find(',', start);
      fields.push_back(trim(l.substr(start, comma == std::string_view::npos ? std::string_view::npos : comma - start)));
      if (comma == std::string_view::npos) break;
      start = comma + 1;
    }
    if (fields.size() < min_fields) {
      return Status(ErrorCode::kCorrupt, at(path, line) + std::to_string(fields.size()) + " fields, expected " +
                                             std::to_string(min_fields));
    }
    if (Status st = fn(line, fields); !st) return st;
    ++rows;
  }
  if (rows == 0) return Status(ErrorCode::kCorrupt, path + ": no data rows");
  return Status::ok();
}

// Stamps must rise strictly: EuRoC files are sorted, and pairing relies on it.
Status check_rising(const std::string& path, std::size_t line, std::uint64_t prev, std::uint64_t t, bool first) {
  if (!first && t <= prev) {
    return Status(ErrorCode::kCorrupt, at(path, line) + "timestamp " + std::to_string(t) +
                                           " not after the previous row's " + std::to_string(prev));
  }
  return Status::ok();
}

Status parse_numbers(const std::string& path, std::size_t line, const std::vector<std::string_view>& f,
                     std::size_t first, std::size_t count, double* out) {
  for (std::size_t i = 0; i < count; ++i) {
    if (!parse_double(f[first + i], out[i])) {
      return Status(ErrorCode::kCorrupt, at(path, line) + "field " + std::to_string(first + i + 1) + " '" +
                                             std::string(f[first + i]) + "' is not a finite number");
    }
  }
  return Status::ok();
}

// yaml-cpp rejects OpenCV's "%YAML:1.0" directive; blank it, keeping line numbers.
std::string strip_opencv_directive(std::string text) {
  if (text.rfind("%YAML:", 0) == 0) {
    const std::size_t nl = text.find('\n');
    text.erase(0, nl == std::string::npos ? text.size() : nl);
  }
  return text;
}

std::vector<double> yaml_numbers(const YAML::Node& node, const std::string& key) {
  if (!node || !node.IsSequence()) {
    throw YAML::Exception(node ? node.Mark() : YAML::Mark::null_mark(), "'" + key + "' must be a list of numbers");
  }
  std::vector<double> v;
  for (const auto& n : node) v.push_back(n.as<double>());
  return v;
}

Result<CameraCalib> load_camera_yaml(const std::string& path) {
  Result<std::string> text = read_text(path);
  if (!text) return text.status();
  CameraCalib c;
  c.yaml_path = path;
  try {
    const YAML::Node root = YAML::Load(strip_opencv_directive(std::move(*text)));
    auto need = [&](const char* key) {
      const YAML::Node n = root[key];
      if (!n) throw YAML::Exception(YAML::Mark::null_mark(), std::string("missing key '") + key + "'");
      return n;
    };
    const std::string model = need("camera_model").as<std::string>();
    if (model != "pinhole") {
      return Status(ErrorCode::kUnsupported, path + ": camera_model '" + model + "', only pinhole is handled");
    }
    const std::string dist = need("distortion_model").as<std::string>();
    if (dist != "radial-tangential") {
      return Status(ErrorCode::kUnsupported,
                    path + ": distortion_model '" + dist + "', only radial-tangential is handled");
    }
    const std::vector<double> res = yaml_numbers(need("resolution"), "resolution");
    const std::vector<double> intr = yaml_numbers(need("intrinsics"), "intrinsics");
    const std::vector<double> d = yaml_numbers(need("distortion_coefficients"), "distortion_coefficients");
    const YAML::Node tbs = need("T_BS");
    const std::vector<double> t = yaml_numbers(tbs["data"], "T_BS.data");
    if (res.size() != 2 || res[0] < 1 || res[1] < 1 || res[0] > 65535 || res[1] > 65535) {
      return Status(ErrorCode::kCorrupt, path + ": resolution must be [width, height] in pixels");
    }
    if (intr.size() != 4 || !(intr[0] > 0) || !(intr[1] > 0)) {
      return Status(ErrorCode::kCorrupt, path + ": intrinsics must be [fu, fv, cu, cv] with fu, fv > 0");
    }
    if (d.size() != 4 && d.size() != 5) {
      return Status(ErrorCode::kCorrupt, path + ": distortion_coefficients must be k1 k2 p1 p2 [k3]");
    }
    if (t.size() != 16) return Status(ErrorCode::kCorrupt, path + ": T_BS.data must hold 16 numbers (4x4)");
    c.width_px = static_cast<int>(res[0]);
    c.height_px = static_cast<int>(res[1]);
    c.fx_px = intr[0];
    c.fy_px = intr[1];
    c.cx_px = intr[2];
    c.cy_px = intr[3];
    for (std::size_t i = 0; i < d.size(); ++i) c.radtan[i] = d[i];
    Eigen::Matrix4d m;
    for (int r = 0; r < 4; ++r) {
      for (int k = 0; k < 4; ++k) m(r, k) = t[static_cast<std::size_t>(4 * r + k)];
    }
    const Eigen::Matrix3d rot = m.topLeftCorner<3, 3>();
    if (!m.allFinite() || (rot.transpose() * rot - Eigen::Matrix3d::Identity()).norm() > kRotationOrthoTol ||
        rot.determinant() < 0 || (m.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).norm() > kRotationOrthoTol) {
      return Status(ErrorCode::kCorrupt, path + ": T_BS is not a rigid transform (rotation not orthonormal)");
    }
    // Re-orthonormalise through the quaternion so that later inverses are exact.
    c.T_body_camera.linear() = Eigen::Quaterniond(rot).normalized().toRotationMatrix();
    c.T_body_camera.translation() = m.topRightCorner<3, 1>();
  } catch (const YAML::Exception& e) {
    const std::string where = e.mark.is_null() ? path + ": " : at(path, static_cast<std::size_t>(e.mark.line) + 1);
    return Status(ErrorCode::kCorrupt, where + "bad yaml: " + e.msg);
  }
  return c;
}

struct CamRows {
  std::vector<std::uint64_t> t_ns;
  std::vector<std::string> png;
};

Result<CamRows> load_cam_csv(const std::string& cam_dir) {
  const std::string path = cam_dir + "/data.csv";
  CamRows rows;
  Status st = for_each_csv_row(path, kCamFields, [&](std::size_t line, const std::vector<std::string_view>& f) {
    std::uint64_t t = 0;
    if (!parse_stamp(f[0], t)) return Status(ErrorCode::kCorrupt, at(path, line) + "bad timestamp '" + std::string(f[0]) + "'");
    if (Status s = check_rising(path, line, rows.t_ns.empty() ? 0 : rows.t_ns.back(), t, rows.t_ns.empty()); !s) return s;
    if (f[1].empty()) return Status(ErrorCode::kCorrupt, at(path, line) + "empty filename");
    rows.t_ns.push_back(t);
    rows.png.push_back(cam_dir + "/data/" + std::string(f[1]));
    return Status::ok();
  });
  if (!st) return st;
  return rows;
}

Result<std::vector<ImuSample>> load_imu_csv(const std::string& path) {
  std::vector<ImuSample> imu;
  Status st = for_each_csv_row(path, kImuFields, [&](std::size_t line, const std::vector<std::string_view>& f) {
    ImuSample s;
    if (!parse_stamp(f[0], s.t_euroc_ns)) return Status(ErrorCode::kCorrupt, at(path, line) + "bad timestamp '" + std::string(f[0]) + "'");
    if (Status c = check_rising(path, line, imu.empty() ? 0 : imu.back().t_euroc_ns, s.t_euroc_ns, imu.empty()); !c) return c;
    double v[6];
    if (Status c = parse_numbers(path, line, f, 1, 6, v); !c) return c;
    s.gyro_rad_s = {v[0], v[1], v[2]};
    s.accel_m_s2 = {v[3], v[4], v[5]};
    imu.push_back(s);
    return Status::ok();
  });
  if (!st) return st;
  return imu;
}

// Rows "t, px py pz, qw qx qy qz [, vx vy vz, ...]" as read; the quaternion is normalised.
Result<std::vector<GtSample>> load_pose_csv(const std::string& path) {
  std::vector<GtSample> gt;
  Status st = for_each_csv_row(path, kPoseFields, [&](std::size_t line, const std::vector<std::string_view>& f) {
    GtSample s;
    if (!parse_stamp(f[0], s.t_euroc_ns)) return Status(ErrorCode::kCorrupt, at(path, line) + "bad timestamp '" + std::string(f[0]) + "'");
    if (Status c = check_rising(path, line, gt.empty() ? 0 : gt.back().t_euroc_ns, s.t_euroc_ns, gt.empty()); !c) return c;
    double v[7];
    if (Status c = parse_numbers(path, line, f, 1, 7, v); !c) return c;
    const Eigen::Quaterniond q(v[3], v[4], v[5], v[6]);
    if (std::abs(q.norm() - 1.0) > kRotationOrthoTol * 10) {
      return Status(ErrorCode::kCorrupt, at(path, line) + "quaternion norm " + std::to_string(q.norm()) + ", not 1");
    }
    s.p_world_body_m = {v[0], v[1], v[2]};
    s.q_world_body = q.normalized();
    if (f.size() >= kStateVelocityFields) {
      double vel[3];
      if (Status c = parse_numbers(path, line, f, 8, 3, vel); !c) return c;
      s.v_world_m_s = {vel[0], vel[1], vel[2]};
    }
    gt.push_back(s);
    return Status::ok();
  });
  if (!st) return st;
  return gt;
}

Eigen::Quaterniond world_from_camera(const GtSample& row, LeftCamQuat reading) {
  return reading == LeftCamQuat::kCameraFromWorld ? row.q_world_body.conjugate() : row.q_world_body;
}

double angle_deg(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  return std::atan2(a.cross(b).norm(), a.dot(b)) * kRadToDeg;
}

void put(const Eigen::Quaterniond& q, std::array<double, 4>& out) { out = {q.w(), q.x(), q.y(), q.z()}; }

}  // namespace

const char* gt_source_name(GtSource s) {
  switch (s) {
    case GtSource::kStateEstimate: return "state_groundtruth_estimate0/data.csv";
    case GtSource::kLeftCam: return "groundtruth_left_cam.csv";
    case GtSource::kNone: break;
  }
  return "none";
}

Result<EurocDataset> load_euroc(const std::string& dir_in, const EurocOptions& options) {
  std::string dir = dir_in;
  while (dir.size() > 1 && dir.back() == '/') dir.pop_back();
  if (!is_dir(dir)) return Status(ErrorCode::kNotFound, dir_in + ": no such directory");
  EurocDataset ds;
  ds.mav0_dir = is_dir(dir + "/mav0") ? dir + "/mav0" : dir;
  {
    // The dataset's name: the folder above mav0 when DIR is mav0 itself.
    std::string named = ds.mav0_dir == dir && dir.size() >= 4 && dir.substr(dir.size() - 4) == "mav0"
                            ? dir.substr(0, dir.size() - 4)
                            : dir;
    while (named.size() > 1 && named.back() == '/') named.pop_back();
    const std::size_t slash = named.rfind('/');
    ds.name = slash == std::string::npos ? named : named.substr(slash + 1);
  }
  const std::string& m = ds.mav0_dir;
  for (const char* cam : {"cam0", "cam1", "imu0"}) {
    if (!is_dir(m + "/" + cam)) {
      return Status(ErrorCode::kNotFound, m + "/" + cam + ": missing (a EuRoC ASL folder has mav0/cam0, cam1, imu0)");
    }
  }
  Result<CameraCalib> c0 = load_camera_yaml(m + "/cam0/sensor.yaml");
  if (!c0) return c0.status();
  Result<CameraCalib> c1 = load_camera_yaml(m + "/cam1/sensor.yaml");
  if (!c1) return c1.status();
  ds.cam0 = std::move(*c0);
  ds.cam1 = std::move(*c1);

  Result<CamRows> r0 = load_cam_csv(m + "/cam0");
  if (!r0) return r0.status();
  Result<CamRows> r1 = load_cam_csv(m + "/cam1");
  if (!r1) return r1.status();
  // Pair frames with equal stamps (the VI-Sensor triggers both together).
  for (std::size_t i = 0, j = 0; i < r0->t_ns.size() || j < r1->t_ns.size();) {
    if (j == r1->t_ns.size() || (i < r0->t_ns.size() && r0->t_ns[i] < r1->t_ns[j])) {
      ds.unpaired_cam0_ns.push_back(r0->t_ns[i++]);
    } else if (i == r0->t_ns.size() || r1->t_ns[j] < r0->t_ns[i]) {
      ds.unpaired_cam1_ns.push_back(r1->t_ns[j++]);
    } else {
      ds.frames.push_back({r0->t_ns[i], r0->png[i], r1->png[j]});
      ++i;
      ++j;
    }
  }
  if (ds.frames.empty()) {
    return Status(ErrorCode::kCorrupt, m + "/cam0/data.csv and " + m +
                                           "/cam1/data.csv: no timestamp in common, no stereo pair");
  }
  for (const StereoFrame& f : ds.frames) {
    for (const std::string* png : {&f.left_png, &f.right_png}) {
      if (!is_file(*png)) {
        return Status(ErrorCode::kNotFound, *png + ": missing image of the pair at " + std::to_string(f.t_euroc_ns));
      }
    }
  }

  Result<std::vector<ImuSample>> imu = load_imu_csv(m + "/imu0/data.csv");
  if (!imu) return imu.status();
  ds.imu = std::move(*imu);

  const std::string state_csv = m + "/state_groundtruth_estimate0/data.csv";
  const std::string left_csv = m + "/groundtruth_left_cam.csv";
  if (is_file(left_csv)) {
    Result<std::vector<GtSample>> rows = load_pose_csv(left_csv);
    if (!rows) return rows.status();
    ds.left_cam_raw = std::move(*rows);
  }
  if (is_file(state_csv)) {
    Result<std::vector<GtSample>> rows = load_pose_csv(state_csv);
    if (!rows) return rows.status();
    ds.gt = std::move(*rows);
    ds.gt_source = GtSource::kStateEstimate;
  } else if (!ds.left_cam_raw.empty()) {
    // T_WB = T_WC * T_CB, with the left camera's extrinsics.
    const Eigen::Isometry3d T_cb = ds.cam0.T_body_camera.inverse();
    for (const GtSample& row : ds.left_cam_raw) {
      Eigen::Isometry3d T_wc = Eigen::Isometry3d::Identity();
      T_wc.linear() = world_from_camera(row, options.left_cam_quat).toRotationMatrix();
      T_wc.translation() = row.p_world_body_m;
      const Eigen::Isometry3d T_wb = T_wc * T_cb;
      GtSample s;
      s.t_euroc_ns = row.t_euroc_ns;
      s.p_world_body_m = T_wb.translation();
      s.q_world_body = Eigen::Quaterniond(T_wb.linear()).normalized();
      ds.gt.push_back(s);
    }
    ds.gt_source = GtSource::kLeftCam;
  }
  return ds;
}

Result<StereoCameraInfo> stereo_camera_info(const CameraCalib& left, const CameraCalib& right,
                                            std::uint64_t t_mission_ns) {
  if (left.width_px != right.width_px || left.height_px != right.height_px) {
    return Status(ErrorCode::kUnsupported, left.yaml_path + " and " + right.yaml_path + ": resolutions differ");
  }
  auto K = [](const CameraCalib& c) {
    return cv::Matx33d(c.fx_px, 0, c.cx_px, 0, c.fy_px, c.cy_px, 0, 0, 1);
  };
  auto D = [](const CameraCalib& c) { return cv::Matx<double, 5, 1>(c.radtan.data()); };
  // OpenCV's (R, T) map left-camera coordinates into the right camera: T_RL = T_RB * T_BL.
  const Eigen::Isometry3d T_rl = right.T_body_camera.inverse() * left.T_body_camera;
  const Eigen::Vector3d right_in_left = T_rl.inverse().translation();
  if (!(right_in_left.x() > 0) || std::abs(right_in_left.x()) < right_in_left.tail<2>().norm()) {
    return Status(ErrorCode::kUnsupported, right.yaml_path + ": cam1 is not to the right of cam0 (horizontal stereo)");
  }
  cv::Matx33d R;
  cv::Vec3d T;
  for (int r = 0; r < 3; ++r) {
    T[r] = T_rl.translation()[r];
    for (int k = 0; k < 3; ++k) R(r, k) = T_rl.linear()(r, k);
  }
  const cv::Size size(left.width_px, left.height_px);
  cv::Mat R1, R2, P1, P2, Q;
  // Zero disparity at infinity (the principal points coincide), alpha 0: the
  // rectified image holds valid pixels only, which VO wants (no black border
  // to detect corners on).
  constexpr double kAlphaValidOnly = 0.0;
  cv::stereoRectify(K(left), D(left), K(right), D(right), size, R, T, R1, R2, P1, P2, Q, cv::CALIB_ZERO_DISPARITY,
                    kAlphaValidOnly, size);
  StereoCameraInfo out;
  auto fill = [&](const CameraCalib& c, const cv::Mat& Rr, const cv::Mat& P, bool is_right, msg::CameraInfo& m) {
    m.timestamp_sample(t_mission_ns);
    m.timestamp(t_mission_ns);
    m.camera_frame(is_right ? msg::FRAME_CAMERA_RIGHT : msg::FRAME_CAMERA_LEFT);
    m.width_px(static_cast<std::uint16_t>(c.width_px));
    m.height_px(static_cast<std::uint16_t>(c.height_px));
    m.distortion_model(msg::DISTORTION_RADTAN);
    const cv::Matx33d k = K(c);
    for (int i = 0; i < 9; ++i) m.k()[static_cast<std::size_t>(i)] = k.val[i];
    for (std::size_t i = 0; i < 5; ++i) m.d()[i] = c.radtan[i];
    for (int i = 0; i < 9; ++i) m.r()[static_cast<std::size_t>(i)] = Rr.at<double>(i / 3, i % 3);
    for (int i = 0; i < 12; ++i) m.p()[static_cast<std::size_t>(i)] = P.at<double>(i / 4, i % 4);
    const Eigen::Vector3d t = c.T_body_camera.translation();
    m.t_body_camera_m({t.x(), t.y(), t.z()});
    put(Eigen::Quaterniond(c.T_body_camera.linear()).normalized(), m.q_body_camera());
  };
  fill(left, R1, P1, false, out.left);
  fill(right, R2, P2, true, out.right);
  out.baseline_m = -out.right.p()[3] / out.right.p()[0];
  return out;
}

Status import_euroc(const std::string& dir, const std::string& out_mcap, const EurocOptions& options,
                    ImportReport* report) {
  Result<EurocDataset> loaded = load_euroc(dir, options);
  if (!loaded) return loaded.status();
  const EurocDataset& ds = *loaded;
  ImportReport rep;
  rep.dataset = ds.name;
  rep.gt_source = ds.gt_source;
  rep.stereo_pairs = ds.frames.size();
  rep.unpaired_cam0 = ds.unpaired_cam0_ns.size();
  rep.unpaired_cam1 = ds.unpaired_cam1_ns.size();
  const std::uint64_t t_first = ds.frames.front().t_euroc_ns;
  const std::uint64_t t_last = ds.frames.back().t_euroc_ns;
  rep.t_first_euroc_ns = t_first;
  auto mission = [&](std::uint64_t t_euroc) { return t_euroc - t_first + kMissionStart_ns; };
  auto in_span = [&](std::uint64_t t) { return t >= t_first && t <= t_last; };

  std::vector<const ImuSample*> imu;
  for (const ImuSample& s : ds.imu) {
    if (in_span(s.t_euroc_ns)) imu.push_back(&s);
  }
  std::vector<const GtSample*> gt;
  for (const GtSample& s : ds.gt) {
    if (in_span(s.t_euroc_ns)) gt.push_back(&s);
  }
  rep.imu_samples = imu.size();
  rep.imu_dropped = ds.imu.size() - imu.size();
  rep.gt_samples = gt.size();
  rep.gt_dropped = ds.gt.size() - gt.size();
  if (imu.size() >= 2) {
    rep.imu_rate_hz = static_cast<double>(imu.size() - 1) * 1e9 /
                      static_cast<double>(imu.back()->t_euroc_ns - imu.front()->t_euroc_ns);
  }
  if (!gt.empty()) {
    const GtSample& g0 = *gt.front();
    for (std::size_t i = 0; i < gt.size(); ++i) {
      rep.gt_max_displacement_m =
          std::max(rep.gt_max_displacement_m, (gt[i]->p_world_body_m - g0.p_world_body_m).norm());
      if (i > 0) rep.gt_path_length_m += (gt[i]->p_world_body_m - gt[i - 1]->p_world_body_m).norm();
      rep.gt_rotation_deg =
          std::max(rep.gt_rotation_deg, g0.q_world_body.angularDistance(gt[i]->q_world_body) * kRadToDeg);
    }
  }
  // Gravity: the mean specific force is +g up in the body while the vehicle stands still.
  GravityCheck& g = rep.gravity;
  if (!imu.empty() && !gt.empty()) {
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    for (const ImuSample* s : imu) sum += s->accel_m_s2;
    const Eigen::Vector3d mean = sum / static_cast<double>(imu.size());
    g.valid = mean.norm() > 0;
    g.mean_accel_norm_m_s2 = mean.norm();
    g.up_body_imu = mean.normalized();
    g.up_body_gt = gt.front()->q_world_body.conjugate() * Eigen::Vector3d::UnitZ();
    g.angle_deg = angle_deg(g.up_body_imu, g.up_body_gt);
    // The left-camera file read both ways: which reading agrees with the IMU and the images?
    const GtSample* raw = nullptr;
    for (const GtSample& s : ds.left_cam_raw) {
      if (in_span(s.t_euroc_ns)) {
        raw = &s;
        break;
      }
    }
    if (raw != nullptr) {
      g.left_cam_tested = true;
      const Eigen::Matrix3d R_cb = ds.cam0.T_body_camera.linear().transpose();
      for (LeftCamQuat reading : {LeftCamQuat::kCameraFromWorld, LeftCamQuat::kWorldFromCamera}) {
        const Eigen::Matrix3d R_wc = world_from_camera(*raw, reading).toRotationMatrix();
        const Eigen::Matrix3d R_wb = R_wc * R_cb;
        const double a = angle_deg(R_wb * g.up_body_imu, Eigen::Vector3d::UnitZ());
        const double elev = 90.0 - angle_deg(R_wc * Eigen::Vector3d::UnitZ(), Eigen::Vector3d::UnitZ());
        const double down = angle_deg(R_wc * Eigen::Vector3d::UnitY(), -Eigen::Vector3d::UnitZ());
        if (reading == LeftCamQuat::kCameraFromWorld) {
          g.angle_if_r_cw_deg = a;
          g.optical_elevation_if_r_cw_deg = elev;
          g.image_down_to_world_down_if_r_cw_deg = down;
        } else {
          g.angle_if_r_wc_deg = a;
          g.optical_elevation_if_r_wc_deg = elev;
          g.image_down_to_world_down_if_r_wc_deg = down;
        }
      }
    }
  }

  Result<StereoCameraInfo> info = stereo_camera_info(ds.cam0, ds.cam1, kMissionStart_ns);
  if (!info) return info.status();
  rep.baseline_m = info->baseline_m;

  record::TopicWriter w;
  if (Status st = w.open(out_mcap, mcap::WriterOptions{.compression = mcap::Compression::kZstd}); !st) {
    return Status(st.code(), out_mcap + ": " + st.message());
  }
  {
    auto num = [](double v) {
      char b[32];
      std::snprintf(b, sizeof b, "%.4g", v);
      return std::string(b);
    };
    auto stamps = [](const std::vector<std::uint64_t>& v) {
      std::string s;
      for (std::size_t i = 0; i < v.size() && i < kUnpairedListed; ++i) {
        if (i > 0) s += ' ';
        s += std::to_string(v[i]);
      }
      if (v.size() > kUnpairedListed) s += " ...";
      return s;
    };
    std::string r_cw = options.left_cam_quat == LeftCamQuat::kCameraFromWorld
                           ? "groundtruth_left_cam.csv quaternions read as camera-from-world (R_CW)"
                           : "groundtruth_left_cam.csv quaternions read as world-from-camera (R_WC)";
    if (g.left_cam_tested) {
      r_cw += "; gravity vs IMU " + num(g.angle_if_r_cw_deg) + " deg if R_CW, " + num(g.angle_if_r_wc_deg) +
              " deg if R_WC; image down (+y) vs world down " +
              num(g.image_down_to_world_down_if_r_cw_deg) + " deg if R_CW, " +
              num(g.image_down_to_world_down_if_r_wc_deg) + " deg if R_WC (the floor is at the images' bottom); " +
              "optical axis elevation " + num(g.optical_elevation_if_r_cw_deg) +
              " deg either way (R(2,2) is the same in both readings, so it cannot tell them apart)";
    }
    const std::vector<std::pair<std::string, std::string>> meta{
        {"source", "euroc"},
        {"dataset", ds.name},
        {"path", ds.mav0_dir},
        {"stereo_pairs", std::to_string(rep.stereo_pairs)},
        {"unpaired_cam0", std::to_string(rep.unpaired_cam0) + (rep.unpaired_cam0 ? " (" + stamps(ds.unpaired_cam0_ns) + ")" : "")},
        {"unpaired_cam1", std::to_string(rep.unpaired_cam1) + (rep.unpaired_cam1 ? " (" + stamps(ds.unpaired_cam1_ns) + ")" : "")},
        {"imu_samples", std::to_string(rep.imu_samples)},
        {"imu_dropped_outside_frames", std::to_string(rep.imu_dropped)},
        {"gt_source", gt_source_name(ds.gt_source)},
        {"gt_samples", std::to_string(rep.gt_samples)},
        {"gt_left_cam_quaternion", r_cw},
        {"gravity_vs_gt_deg", g.valid ? num(g.angle_deg) : "n/a"},
        {"mission_clock", "t = EuRoC ns - " + std::to_string(t_first) + " + 1 s; publish time = sample time"},
        {"body_frame", "FRAME_BODY_FRD = the EuRoC body/IMU frame as-is (not forward-right-down: x up, z forward on V1_01)"},
        {"world_frame", "FRAME_WORLD_ENU = the ground truth's world, z up, x/y the room's axes"},
        {"rectification", "cv::stereoRectify, CALIB_ZERO_DISPARITY, alpha 0; baseline " + num(rep.baseline_m) + " m"},
    };
    if (Status st = w.add_metadata("rivermap.import", meta); !st) return st;
  }
  if (Status st = w.write(msgs::topics::camera_info_left, info->left); !st) return st;
  if (Status st = w.write(msgs::topics::camera_info_right, info->right); !st) return st;

  msg::StereoImage stereo;
  msg::Imu imu_msg;
  msg::PoseEstimate pose;
  const std::size_t bytes = static_cast<std::size_t>(ds.cam0.width_px) * static_cast<std::size_t>(ds.cam0.height_px);
  if (bytes > msg::IMAGE_MAX_BYTES) {
    return Status(ErrorCode::kUnsupported, ds.cam0.yaml_path + ": images larger than IMAGE_MAX_BYTES");
  }
  for (msg::ImagePlane* p : {&stereo.left(), &stereo.right()}) {
    p->width_px(static_cast<std::uint16_t>(ds.cam0.width_px));
    p->height_px(static_cast<std::uint16_t>(ds.cam0.height_px));
    p->encoding(msg::PIXEL_ENCODING_MONO8);
    p->stride_bytes(static_cast<std::uint32_t>(ds.cam0.width_px));
    p->exposure_us(std::numeric_limits<float>::quiet_NaN());
    p->gain_db(std::numeric_limits<float>::quiet_NaN());
    p->data().resize(bytes);
  }
  auto load_plane = [&](const std::string& png, msg::ImagePlane& p) -> Status {
    const cv::Mat img = cv::imread(png, cv::IMREAD_UNCHANGED);
    if (img.empty()) return Status(ErrorCode::kCorrupt, png + ": not a readable image");
    if (img.type() != CV_8UC1) return Status(ErrorCode::kUnsupported, png + ": not 8-bit grayscale (MONO8)");
    if (img.cols != p.width_px() || img.rows != p.height_px()) {
      return Status(ErrorCode::kCorrupt, png + ": " + std::to_string(img.cols) + "x" + std::to_string(img.rows) +
                                             ", sensor.yaml says " + std::to_string(p.width_px()) + "x" +
                                             std::to_string(p.height_px()));
    }
    for (int r = 0; r < img.rows; ++r) {
      std::copy_n(img.ptr<std::uint8_t>(r), img.cols, p.data().data() + static_cast<std::size_t>(r) * p.width_px());
    }
    return Status::ok();
  };

  // Merge the three streams in time; at equal times the IMU goes first, so a
  // frame finds the IMU sample of its own instant already there.
  std::size_t fi = 0, ii = 0, gi = 0;
  constexpr std::uint64_t kEnd = std::numeric_limits<std::uint64_t>::max();
  while (fi < ds.frames.size() || ii < imu.size() || gi < gt.size()) {
    const std::uint64_t tf = fi < ds.frames.size() ? ds.frames[fi].t_euroc_ns : kEnd;
    const std::uint64_t ti = ii < imu.size() ? imu[ii]->t_euroc_ns : kEnd;
    const std::uint64_t tg = gi < gt.size() ? gt[gi]->t_euroc_ns : kEnd;
    if (ti <= tf && ti <= tg) {
      const ImuSample& s = *imu[ii];
      imu_msg.timestamp_sample(mission(s.t_euroc_ns));
      imu_msg.timestamp(mission(s.t_euroc_ns));
      imu_msg.sample_seq(static_cast<std::uint32_t>(ii));
      imu_msg.angular_velocity_rad_s({s.gyro_rad_s.x(), s.gyro_rad_s.y(), s.gyro_rad_s.z()});
      imu_msg.linear_acceleration_m_s2({s.accel_m_s2.x(), s.accel_m_s2.y(), s.accel_m_s2.z()});
      imu_msg.temperature_c(std::numeric_limits<float>::quiet_NaN());
      if (Status st = w.write(msgs::topics::imu, imu_msg); !st) return st;
      ++ii;
    } else if (tg <= tf) {
      const GtSample& s = *gt[gi];
      pose.timestamp_sample(mission(s.t_euroc_ns));
      pose.timestamp(mission(s.t_euroc_ns));
      pose.source(msg::POSE_SOURCE_GROUND_TRUTH);
      pose.frame(msg::FRAME_WORLD_ENU);
      pose.position_m({s.p_world_body_m.x(), s.p_world_body_m.y(), s.p_world_body_m.z()});
      put(s.q_world_body, pose.orientation_q());
      pose.velocity_m_s({s.v_world_m_s.x(), s.v_world_m_s.y(), s.v_world_m_s.z()});
      pose.angular_velocity_rad_s({kNaN, kNaN, kNaN});
      pose.pose_covariance().fill(0.0);  // truth, as the simulator writes it
      pose.velocity_covariance_m2_s2().fill(s.v_world_m_s.allFinite() ? 0.0 : kNaN);
      if (Status st = w.write(msgs::topics::gt_pose, pose); !st) return st;
      ++gi;
    } else {
      const StereoFrame& f = ds.frames[fi];
      if (Status st = load_plane(f.left_png, stereo.left()); !st) return st;
      if (Status st = load_plane(f.right_png, stereo.right()); !st) return st;
      stereo.timestamp_sample(mission(f.t_euroc_ns));
      stereo.timestamp(mission(f.t_euroc_ns));
      stereo.frame_seq(static_cast<std::uint32_t>(fi));
      if (Status st = w.write(msgs::topics::stereo_image, stereo); !st) return st;
      ++fi;
    }
  }
  if (Status st = w.close(); !st) return Status(st.code(), out_mcap + ": " + st.message());
  if (report != nullptr) *report = rep;
  return Status::ok();
}

}  // namespace rivermap::import
