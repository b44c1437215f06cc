// The real EuRoC V1_01 excerpt (../shared/data/euroc_v101_micro: 95 stereo
// pairs, 4.7 s, the MAV standing on the ground): the raw 752x480 MONO8 pairs
// are fed through the module with camera infos derived here from the two
// sensor.yaml files (radtan K, D; cv::stereoRectify from the T_BS of the two
// cameras gives R and P), so the module's rectification path is exercised.
// Reports the ATE of the chained left-camera positions against zero motion
// (the ground truth moves ~15 mm in all), the drift in mm/s, and the CPU time
// per frame (whole module step: rectification + odometry).
// Skips, with a message, when the data set is absent.
#include <gtest/gtest.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>

#include "modules/stereo_vo/stereo_vo.hpp"
#include "platform/runtime/replay_scheduler.hpp"

namespace rivermap::modules {
namespace {

constexpr double kLibviso2AteDefault_mm = 27.5;  // the anchor in issue 6, same 95 pairs, same machine

// The excerpt's folder (holding mav0/): RIVERMAP_EUROC_DIR, else the
// build's default beside the source tree (as tools/import's test).
std::string data_dir() {
  const char* e = std::getenv("RIVERMAP_EUROC_DIR");
  return std::string(e != nullptr && *e != '\0' ? e : RIVERMAP_EUROC_EXCERPT_DEFAULT) + "/mav0";
}

struct Cam {
  cv::Matx33d k;
  cv::Vec4d d;
  cv::Matx44d t_bs;
  cv::Size size;
};

bool load_cam(const std::string& path, Cam& c) {
  std::ifstream f(path);
  if (!f) return false;
  std::stringstream ss;
  std::string line;
  std::getline(f, line);  // "%YAML:1.0" (OpenCV style) is not a directive yaml-cpp accepts
  if (line.rfind("%YAML", 0) != 0) ss << line << "\n";
  ss << f.rdbuf();
  const YAML::Node n = YAML::Load(ss.str());
  const auto in = n["intrinsics"].as<std::vector<double>>();
  const auto dc = n["distortion_coefficients"].as<std::vector<double>>();
  const auto t = n["T_BS"]["data"].as<std::vector<double>>();
  const auto res = n["resolution"].as<std::vector<int>>();
  if (in.size() != 4 || dc.size() != 4 || t.size() != 16 || res.size() != 2) return false;
  c.k = cv::Matx33d(in[0], 0, in[2], 0, in[1], in[3], 0, 0, 1);
  c.d = cv::Vec4d(dc[0], dc[1], dc[2], dc[3]);
  for (int i = 0; i < 16; ++i) c.t_bs.val[i] = t[static_cast<std::size_t>(i)];
  c.size = cv::Size(res[0], res[1]);
  return true;
}

std::vector<std::uint64_t> stamps(const std::string& csv) {
  std::vector<std::uint64_t> out;
  std::ifstream f(csv);
  std::string line;
  while (std::getline(f, line)) {
    if (line.empty() || line[0] == '#') continue;
    out.push_back(std::stoull(line.substr(0, line.find(','))));
  }
  return out;
}

void fill_info(const Cam& c, const cv::Matx33d& r, const cv::Matx34d& p, bool right, msg::CameraInfo& m) {
  m.camera_frame(right ? msg::FRAME_CAMERA_RIGHT : msg::FRAME_CAMERA_LEFT);
  m.width_px(static_cast<std::uint16_t>(c.size.width));
  m.height_px(static_cast<std::uint16_t>(c.size.height));
  m.distortion_model(msg::DISTORTION_RADTAN);
  for (int i = 0; i < 9; ++i) m.k()[static_cast<std::size_t>(i)] = c.k.val[i];
  m.d({c.d[0], c.d[1], c.d[2], c.d[3], 0.0});
  for (int i = 0; i < 9; ++i) m.r()[static_cast<std::size_t>(i)] = r.val[i];
  for (int i = 0; i < 12; ++i) m.p()[static_cast<std::size_t>(i)] = p.val[i];
  m.t_body_camera_m({c.t_bs(0, 3), c.t_bs(1, 3), c.t_bs(2, 3)});
  Eigen::Matrix3d rb;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) rb(i, j) = c.t_bs(i, j);
  const Eigen::Quaterniond q(rb);
  m.q_body_camera({q.w(), q.x(), q.y(), q.z()});
}

double thread_cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return 1e3 * static_cast<double>(ts.tv_sec) + 1e-6 * static_cast<double>(ts.tv_nsec);
}

struct RunResult {
  double ate_mm = 0, drift_mm_s = 0, end_mm = 0, cpu_ms = 0, vo_cpu_ms = 0, inliers = 0;
  int pairs = 0, ok = 0;
};

RunResult run(const std::string& yaml) {
  const std::string dir = data_dir();
  Cam c0, c1;
  EXPECT_TRUE(load_cam(dir + "/cam0/sensor.yaml", c0));
  EXPECT_TRUE(load_cam(dir + "/cam1/sensor.yaml", c1));
  // x_cam1 = R x_cam0 + T from the two body <- sensor transforms.
  const cv::Matx44d t10 = c1.t_bs.inv() * c0.t_bs;
  const cv::Matx33d r(t10(0, 0), t10(0, 1), t10(0, 2), t10(1, 0), t10(1, 1), t10(1, 2), t10(2, 0), t10(2, 1), t10(2, 2));
  const cv::Vec3d t(t10(0, 3), t10(1, 3), t10(2, 3));
  cv::Mat r1, r2, p1, p2, q;
  cv::stereoRectify(c0.k, c0.d, c1.k, c1.d, c0.size, r, t, r1, r2, p1, p2, q, cv::CALIB_ZERO_DISPARITY, 0);
  msg::CameraInfo left, right;
  fill_info(c0, cv::Matx33d(r1), cv::Matx34d(p1), false, left);
  fill_info(c1, cv::Matx33d(r2), cv::Matx34d(p2), true, right);

  Result<config::Config> cfg = config::Config::load_string(yaml, "euroc.yaml");
  EXPECT_TRUE(cfg.is_ok());
  StereoVo module;
  runtime::ReplayScheduler scheduler(*cfg);
  scheduler.add_module(module);
  EXPECT_TRUE(scheduler.configure().is_ok());
  const std::vector<std::uint64_t> s0 = stamps(dir + "/cam0/data.csv"), s1 = stamps(dir + "/cam1/data.csv");
  const TimeNs base = static_cast<TimeNs>(s0.front()) - kNsPerSecond;  // mission clock starts 1 s before
  EXPECT_TRUE(scheduler.inject(msgs::TopicId::camera_info_left, &left, 1).is_ok());
  EXPECT_TRUE(scheduler.inject(msgs::TopicId::camera_info_right, &right, 1).is_ok());
  msg::StereoImage img;
  for (msg::ImagePlane* pl : {&img.left(), &img.right()}) {
    pl->width_px(static_cast<std::uint16_t>(c0.size.width));
    pl->height_px(static_cast<std::uint16_t>(c0.size.height));
    pl->stride_bytes(static_cast<std::uint32_t>(c0.size.width));
    pl->encoding(msg::PIXEL_ENCODING_MONO8);
  }
  RunResult res;
  const vo::Rigid a = module.body_camera();  // body <- rectified left
  double sum2 = 0, cpu = 0, vo_cpu = 0, inl = 0, det = 0, mat = 0, mot = 0, feat = 0, matches = 0;
  int n = 0;
  Eigen::Vector3d last = Eigen::Vector3d::Zero();
  std::uint64_t t_first = 0, t_last = 0;
  for (std::uint64_t ts : s0) {
    if (!std::binary_search(s1.begin(), s1.end(), ts)) continue;
    const std::string name = std::to_string(ts) + ".png";
    const cv::Mat l = cv::imread(dir + "/cam0/data/" + name, cv::IMREAD_GRAYSCALE);
    const cv::Mat rr = cv::imread(dir + "/cam1/data/" + name, cv::IMREAD_GRAYSCALE);
    EXPECT_FALSE(l.empty() || rr.empty()) << name;
    if (l.empty() || rr.empty() || !l.isContinuous() || !rr.isContinuous()) continue;
    img.left().data().assign(l.data, l.data + l.total());
    img.right().data().assign(rr.data, rr.data + rr.total());
    const TimeNs t = static_cast<TimeNs>(ts) - base;
    img.timestamp_sample(static_cast<std::uint64_t>(t));
    const std::uint64_t published = module.counters().published;
    const double c_start = thread_cpu_ms();
    EXPECT_TRUE(scheduler.inject(msgs::TopicId::stereo_image, &img, t + kNsPerMs).is_ok());
    cpu += thread_cpu_ms() - c_start;
    ++res.pairs;
    if (t_first == 0) t_first = static_cast<std::uint64_t>(t);
    if (module.counters().published == published) continue;  // the first pair
    const msg::VisualOdometry& o = module.last_output();
    const vo::FrameResult& fr = module.odometry().last();
    vo_cpu += fr.cpu_detect_ms + fr.cpu_match_ms + fr.cpu_motion_ms;
    det += fr.cpu_detect_ms, mat += fr.cpu_match_ms, mot += fr.cpu_motion_ms, feat += fr.features_left, matches += fr.matches;
    res.ok += o.status() == msg::VO_STATUS_OK ? 1 : 0;
    inl += o.inlier_count();
    // Left camera k in left camera 0: A^-1 T_acc A.
    const Eigen::Quaterniond qa(o.accumulated_orientation_q()[0], o.accumulated_orientation_q()[1],
                                o.accumulated_orientation_q()[2], o.accumulated_orientation_q()[3]);
    const vo::Rigid acc{qa.toRotationMatrix(), Eigen::Vector3d(o.accumulated_position_m()[0], o.accumulated_position_m()[1],
                                                                o.accumulated_position_m()[2])};
    const Eigen::Vector3d p = (a.inverse() * acc * a).t;
    sum2 += p.squaredNorm();
    ++n;
    last = p;
    t_last = static_cast<std::uint64_t>(t);
  }
  // The first pair is at zero by definition and counts in the ATE.
  res.ate_mm = 1e3 * std::sqrt(sum2 / std::max(n + 1, 1));
  res.end_mm = 1e3 * last.norm();
  res.drift_mm_s = res.end_mm / std::max(1e-9 * static_cast<double>(t_last - t_first), 1e-9);
  res.cpu_ms = cpu / std::max(res.pairs, 1);
  res.vo_cpu_ms = vo_cpu / std::max(n, 1);
  res.inliers = inl / std::max(n, 1);
  std::string label = yaml.empty() ? "defaults" : yaml.substr(yaml.find('\n') + 1);
  std::replace(label.begin(), label.end(), '\n', ' ');
  std::printf("EuRoC V1_01 excerpt [%s]: %d pairs (%d OK of %d), ATE vs zero motion %.2f mm, end %.2f mm, drift %.2f mm/s, "
              "%.0f inliers, %.2f ms CPU per frame (module step incl. rectification; odometry %.2f ms)\n",
              label.c_str(), res.pairs, res.ok, n, res.ate_mm, res.end_mm, res.drift_mm_s,
              res.inliers, res.cpu_ms, res.vo_cpu_ms);
  std::printf("  per frame: detect %.2f ms (%.0f left features), match %.2f ms (%.0f circular matches), motion %.2f ms\n",
              det / std::max(n, 1), feat / std::max(n, 1), mat / std::max(n, 1), matches / std::max(n, 1), mot / std::max(n, 1));
  return res;
}

TEST(EurocVo, StationaryDriftOnTheRealExcerpt) {
  if (!std::filesystem::exists(data_dir() + "/cam0/data.csv")) {
    GTEST_SKIP() << "EuRoC excerpt not found at " << data_dir() << " (set RIVERMAP_EUROC_DIR)";
  }
  // Ground truth for context: how far the left camera really moved.
  {
    std::ifstream f(data_dir() + "/groundtruth_left_cam.csv");
    std::string line;
    std::vector<Eigen::Vector3d> p;
    while (std::getline(f, line)) {
      if (line.empty() || line[0] == '#') continue;
      std::stringstream ss(line);
      std::string tok;
      std::vector<double> v;
      while (std::getline(ss, tok, ',')) v.push_back(std::stod(tok));
      if (v.size() >= 4) p.emplace_back(v[1], v[2], v[3]);
    }
    if (!p.empty()) {
      double ate = 0, path = 0;
      for (std::size_t i = 0; i < p.size(); ++i) {
        ate += (p[i] - p.front()).squaredNorm();
        if (i > 0) path += (p[i] - p[i - 1]).norm();
      }
      std::printf("EuRoC ground truth: %zu poses, end %.1f mm from the start, path %.1f mm, RMS from start %.1f mm\n", p.size(),
                  1e3 * (p.back() - p.front()).norm(), 1e3 * path, 1e3 * std::sqrt(ate / static_cast<double>(p.size())));
    }
  }
  const RunResult r = run("");
  EXPECT_GE(r.pairs, 90);
  EXPECT_GE(r.ok, r.pairs * 9 / 10);
  EXPECT_LT(r.ate_mm, kLibviso2AteDefault_mm);  // at least libviso2's default accuracy
  // VO_EUROC_SWEEP="k: v,k: v;k: v" runs extra configurations (tuning aid).
  if (const char* sweep = std::getenv("VO_EUROC_SWEEP")) {
    const std::string all = sweep;
    for (std::size_t a = 0; a < all.size();) {
      std::size_t b = all.find(';', a);
      if (b == std::string::npos) b = all.size();
      std::string yaml = "stereo_vo:\n";
      const std::string item = all.substr(a, b - a);
      for (std::size_t c = 0; c < item.size();) {
        std::size_t e = item.find(',', c);
        if (e == std::string::npos) e = item.size();
        yaml += "  " + item.substr(c, e - c) + "\n";
        c = e + 1;
      }
      run(yaml);
      a = b + 1;
    }
  }
}

}  // namespace
}  // namespace rivermap::modules
