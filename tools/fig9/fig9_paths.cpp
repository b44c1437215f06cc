// fig9_paths: path figures of estimator runs against the ground truth, and
// their top view (paper Fig. 9).
//
//   fig9_paths --truth IN.mcap [--png OUT.png] [--csv DIR] [--title T] LABEL=RUN_DIR...
//
// Reads rt/gt/pose from IN.mcap and rt/estimation/pose from each
// RUN_DIR/outputs.mcap, and prints one line per run:
//   poses        estimates read
//   path_m       ground-truth path length over the estimate's time span
//   final_err_m  |p_est - p_gt| at the last estimate, no alignment
//   drift_pct    the last estimate's position error after aligning the first
//                estimate's pose (position and attitude) onto the truth at its
//                time, divided by path_m (dead-reckoning drift from a known start;
//                on an out-and-back mission the legs' errors partly cancel)
//   worst_pct    the largest start-aligned position error / true distance
//                travelled so far, over the estimates after the first 100 m
//                (drift at its worst point: a turnaround does not hide it)
// With --csv DIR, DIR/LABEL_error.csv has per estimate: t_s (from the first),
// the true distance so far, the error without alignment and start-aligned,
// the estimated and the true position.
// The PNG is the x-y (east-north) plane: the truth in black and each run as
// estimated (no alignment), with a start marker and a legend.
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "platform/record/recording.hpp"

namespace {

using rivermap::Status;
using rivermap::msgs::TopicId;

struct Sample {
  std::int64_t t_ns = 0;
  Eigen::Vector3d p = Eigen::Vector3d::Zero();
  Eigen::Quaterniond q = Eigen::Quaterniond::Identity();
};

bool read_poses(const std::string& path, TopicId topic, std::vector<Sample>& out) {
  rivermap::record::McapInput in;
  if (Status st = in.open(path); !st) {
    std::fprintf(stderr, "fig9_paths: %s: %s\n", path.c_str(), st.message().c_str());
    return false;
  }
  rivermap::msg::PoseEstimate m;
  rivermap::runtime::InputSource::Item item{};
  const rivermap::msgs::TopicInfo& info = rivermap::msgs::topic_info(topic);
  while (in.next(item)) {
    if (item.topic != topic) continue;
    if (Status st = info.codec->deserialize(item.cdr, &m); !st) {
      std::fprintf(stderr, "fig9_paths: %s: %s\n", path.c_str(), st.message().c_str());
      return false;
    }
    Sample s;
    s.t_ns = static_cast<std::int64_t>(m.timestamp_sample());
    s.p = Eigen::Vector3d(m.position_m()[0], m.position_m()[1], m.position_m()[2]);
    s.q = Eigen::Quaterniond(m.orientation_q()[0], m.orientation_q()[1], m.orientation_q()[2], m.orientation_q()[3]);
    s.q.normalize();
    out.push_back(s);
  }
  std::stable_sort(out.begin(), out.end(), [](const Sample& a, const Sample& b) { return a.t_ns < b.t_ns; });
  return true;
}

// The truth at t (linear in position, slerp in attitude); false outside it.
bool truth_at(const std::vector<Sample>& gt, std::int64_t t, Sample& out) {
  if (gt.empty() || t < gt.front().t_ns || t > gt.back().t_ns) return false;
  auto it = std::lower_bound(gt.begin(), gt.end(), t, [](const Sample& s, std::int64_t v) { return s.t_ns < v; });
  if (it == gt.begin() || it->t_ns == t) {
    out = *it;
    return true;
  }
  const Sample& b = *it;
  const Sample& a = *(it - 1);
  const double u = static_cast<double>(t - a.t_ns) / static_cast<double>(b.t_ns - a.t_ns);
  out.t_ns = t;
  out.p = a.p + u * (b.p - a.p);
  out.q = a.q.slerp(u, b.q);
  return true;
}

struct Run {
  std::string label, dir;
  std::vector<Sample> est;
  double path_m = 0, final_err_m = 0, drift_pct = 0, worst_pct = 0;
  struct Row {
    double t_s, dist_m, err_m, err_aligned_m;
    Eigen::Vector3d est, truth;
  };
  std::vector<Row> rows;
  bool graded = false;
};

void grade(const std::vector<Sample>& gt, Run& r) {
  Sample first_gt, last_gt;
  const Sample* first = nullptr;
  const Sample* last = nullptr;
  for (const Sample& s : r.est) {
    Sample g;
    if (!truth_at(gt, s.t_ns, g)) continue;
    if (first == nullptr) {
      first = &s;
      first_gt = g;
    }
    last = &s;
    last_gt = g;
  }
  if (first == nullptr || last == first) return;
  double len = 0;
  Eigen::Vector3d prev = first_gt.p;
  for (const Sample& g : gt) {
    if (g.t_ns <= first->t_ns) continue;
    if (g.t_ns > last->t_ns) break;
    len += (g.p - prev).norm();
    prev = g.p;
  }
  len += (last_gt.p - prev).norm();
  r.path_m = len;
  r.final_err_m = (last->p - last_gt.p).norm();
  // T_align = T_gt(t0) * T_est(t0)^-1, applied to every estimate.
  const Eigen::Matrix3d R = (first_gt.q * first->q.conjugate()).toRotationMatrix();
  auto aligned = [&](const Sample& s) -> Eigen::Vector3d { return R * (s.p - first->p) + first_gt.p; };
  r.drift_pct = len > 0 ? 100.0 * (aligned(*last) - last_gt.p).norm() / len : 0.0;
  // The true distance so far, walking the truth alongside the estimates.
  std::size_t gi = 0;
  double dist = 0;
  Eigen::Vector3d at = first_gt.p;
  for (const Sample& s : r.est) {
    Sample g;
    if (s.t_ns < first->t_ns || !truth_at(gt, s.t_ns, g)) continue;
    while (gi < gt.size() && gt[gi].t_ns <= s.t_ns) {
      if (gt[gi].t_ns > first->t_ns) {
        dist += (gt[gi].p - at).norm();
        at = gt[gi].p;
      }
      ++gi;
    }
    const double d = dist + (g.p - at).norm();
    const double e = (s.p - g.p).norm(), ea = (aligned(s) - g.p).norm();
    r.rows.push_back({static_cast<double>(s.t_ns - first->t_ns) * 1e-9, d, e, ea, s.p, g.p});
    if (d >= 100.0) r.worst_pct = std::max(r.worst_pct, 100.0 * ea / d);
  }
  r.graded = true;
}

bool draw(const std::vector<Sample>& gt, const std::vector<Run>& runs, const std::string& title,
          const std::string& png) {
  constexpr int kW = 1400, kH = 1100, kLeft = 90, kRight = 30, kTop = 60, kBottom = 70;
  double x0 = 1e300, x1 = -1e300, y0 = 1e300, y1 = -1e300;
  auto extend = [&](const Eigen::Vector3d& p) {
    x0 = std::min(x0, p.x());
    x1 = std::max(x1, p.x());
    y0 = std::min(y0, p.y());
    y1 = std::max(y1, p.y());
  };
  for (const Sample& s : gt) extend(s.p);
  for (const Run& r : runs) {
    for (const Sample& s : r.est) extend(s.p);
  }
  if (!(x1 > x0) || !(y1 > y0)) return false;
  const double pad = 0.03 * std::max(x1 - x0, y1 - y0);
  x0 -= pad, x1 += pad, y0 -= pad, y1 += pad;
  const int pw = kW - kLeft - kRight, ph = kH - kTop - kBottom;
  const double scale = std::min(pw / (x1 - x0), ph / (y1 - y0));  // equal axes
  const double cx = 0.5 * (x0 + x1), cy = 0.5 * (y0 + y1);
  auto px = [&](const Eigen::Vector3d& p) {
    return cv::Point(static_cast<int>(std::lround(kLeft + pw / 2.0 + (p.x() - cx) * scale)),
                     static_cast<int>(std::lround(kTop + ph / 2.0 - (p.y() - cy) * scale)));
  };
  cv::Mat img(kH, kW, CV_8UC3, cv::Scalar(255, 255, 255));
  const cv::Scalar black(0, 0, 0), grid(225, 225, 225);
  const int font = cv::FONT_HERSHEY_SIMPLEX;
  // Grid every 1, 2 or 5 x 10^k m, about 8 lines across.
  const double span = std::max(pw, ph) / scale;
  const double raw = span / 8.0, mag = std::pow(10.0, std::floor(std::log10(raw)));
  const double step = raw / mag < 2 ? 2 * mag : (raw / mag < 5 ? 5 * mag : 10 * mag);
  const double vx0 = cx - pw / 2.0 / scale, vx1 = cx + pw / 2.0 / scale;
  const double vy0 = cy - ph / 2.0 / scale, vy1 = cy + ph / 2.0 / scale;
  for (double x = std::ceil(vx0 / step) * step; x <= vx1; x += step) {
    const cv::Point p = px(Eigen::Vector3d(x, vy0, 0));
    cv::line(img, {p.x, kTop}, {p.x, kTop + ph}, grid, 1);
    const std::string s = std::to_string(static_cast<long long>(std::lround(x)));
    int bl = 0;
    const cv::Size sz = cv::getTextSize(s, font, 0.45, 1, &bl);
    cv::putText(img, s, {p.x - sz.width / 2, kTop + ph + 20}, font, 0.45, black, 1, cv::LINE_AA);
  }
  for (double y = std::ceil(vy0 / step) * step; y <= vy1; y += step) {
    const cv::Point p = px(Eigen::Vector3d(vx0, y, 0));
    cv::line(img, {kLeft, p.y}, {kLeft + pw, p.y}, grid, 1);
    const std::string s = std::to_string(static_cast<long long>(std::lround(y)));
    int bl = 0;
    const cv::Size sz = cv::getTextSize(s, font, 0.45, 1, &bl);
    cv::putText(img, s, {kLeft - 8 - sz.width, p.y + sz.height / 2}, font, 0.45, black, 1, cv::LINE_AA);
  }
  cv::rectangle(img, {kLeft, kTop}, {kLeft + pw, kTop + ph}, black, 1);
  cv::putText(img, "east [m]", {kLeft + pw / 2 - 40, kH - 25}, font, 0.6, black, 1, cv::LINE_AA);
  cv::putText(img, "north [m]", {10, kTop - 15}, font, 0.6, black, 1, cv::LINE_AA);
  cv::putText(img, title, {kLeft + 120, 35}, font, 0.7, black, 1, cv::LINE_AA);
  const cv::Scalar colours[] = {{30, 40, 210}, {200, 90, 30}, {40, 150, 40}, {160, 40, 160}, {20, 150, 200}};
  auto polyline = [&](const std::vector<Sample>& v, const cv::Scalar& c, int thick) {
    for (std::size_t i = 1; i < v.size(); ++i) cv::line(img, px(v[i - 1].p), px(v[i].p), c, thick, cv::LINE_AA);
    if (!v.empty()) cv::circle(img, px(v.front().p), 6, c, 2, cv::LINE_AA);
  };
  polyline(gt, black, 3);
  for (std::size_t i = 0; i < runs.size(); ++i) polyline(runs[i].est, colours[i % std::size(colours)], 2);
  // Legend, top left inside the frame.
  int ly = kTop + 25;
  auto legend = [&](const std::string& text, const cv::Scalar& c) {
    cv::line(img, {kLeft + 15, ly - 5}, {kLeft + 55, ly - 5}, c, 3, cv::LINE_AA);
    cv::putText(img, text, {kLeft + 65, ly}, font, 0.55, black, 1, cv::LINE_AA);
    ly += 24;
  };
  legend("ground truth (circle: start)", black);
  for (std::size_t i = 0; i < runs.size(); ++i) {
    char buf[160];
    std::snprintf(buf, sizeof(buf), "%s (as estimated, no alignment)", runs[i].label.c_str());
    legend(buf, colours[i % std::size(colours)]);
  }
  return cv::imwrite(png, img);
}

}  // namespace

int main(int argc, char** argv) {
  std::string truth_path, png, csv_dir, title = "top view";
  std::vector<Run> runs;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const bool has_value = i + 1 < argc;
    if (a == "--help" || a == "-h") {
      std::puts("usage: fig9_paths --truth IN.mcap [--png OUT.png] [--csv DIR] [--title T] LABEL=RUN_DIR...");
      return 0;
    } else if (a == "--truth" && has_value) {
      truth_path = argv[++i];
    } else if (a == "--png" && has_value) {
      png = argv[++i];
    } else if (a == "--csv" && has_value) {
      csv_dir = argv[++i];
    } else if (a == "--title" && has_value) {
      title = argv[++i];
    } else if (!a.empty() && a[0] != '-' && a.find('=') != std::string::npos) {
      Run r;
      r.label = a.substr(0, a.find('='));
      r.dir = a.substr(a.find('=') + 1);
      runs.push_back(std::move(r));
    } else {
      std::fprintf(stderr, "fig9_paths: bad argument '%s' (--help)\n", a.c_str());
      return 2;
    }
  }
  if (truth_path.empty() || runs.empty()) {
    std::fprintf(stderr, "fig9_paths: needs --truth and at least one LABEL=RUN_DIR\n");
    return 2;
  }
  std::vector<Sample> gt;
  if (!read_poses(truth_path, TopicId::gt_pose, gt)) return 3;
  if (gt.empty()) {
    std::fprintf(stderr, "fig9_paths: %s has no rt/gt/pose\n", truth_path.c_str());
    return 3;
  }
  std::printf("%-12s %8s %10s %12s %10s %10s\n", "run", "poses", "path_m", "final_err_m", "drift_pct", "worst_pct");
  for (Run& r : runs) {
    if (!read_poses(r.dir + "/outputs.mcap", TopicId::pose, r.est)) return 3;
    grade(gt, r);
    if (r.graded) {
      std::printf("%-12s %8zu %10.1f %12.2f %10.3f %10.3f\n", r.label.c_str(), r.est.size(), r.path_m, r.final_err_m,
                  r.drift_pct, r.worst_pct);
    } else {
      std::printf("%-12s %8zu %10s %12s %10s %10s\n", r.label.c_str(), r.est.size(), "n/a", "n/a", "n/a", "n/a");
    }
  }
  if (!csv_dir.empty()) {
    for (const Run& r : runs) {
      const std::string path = csv_dir + "/" + r.label + "_error.csv";
      std::FILE* f = std::fopen(path.c_str(), "w");
      if (f == nullptr) {
        std::fprintf(stderr, "fig9_paths: cannot write %s\n", path.c_str());
        return 1;
      }
      std::fputs("t_s,dist_m,err_m,err_start_aligned_m,est_x_m,est_y_m,est_z_m,gt_x_m,gt_y_m,gt_z_m\n", f);
      for (const Run::Row& w : r.rows) {
        std::fprintf(f, "%.3f,%.2f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f,%.3f\n", w.t_s, w.dist_m, w.err_m, w.err_aligned_m,
                     w.est.x(), w.est.y(), w.est.z(), w.truth.x(), w.truth.y(), w.truth.z());
      }
      std::fclose(f);
    }
  }
  if (!png.empty()) {
    if (!draw(gt, runs, title, png)) {
      std::fprintf(stderr, "fig9_paths: could not write %s\n", png.c_str());
      return 1;
    }
    std::printf("plot: %s\n", png.c_str());
  }
  return 0;
}
