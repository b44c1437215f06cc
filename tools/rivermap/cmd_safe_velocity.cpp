// rivermap safe-velocity: the laser detection model's safe velocities
// (paper eq. 2-6) as a table, CSV, or the Fig. 8 plot.
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "modules/velocity_limits/detection_confidence.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {
namespace vl = velocity_limits;

constexpr const char* kSafeVelocityHelp = R"(usage: rivermap safe-velocity [--lengths L] [--ranges R] [--confidence P] [--cspace M]
                              [--reaction S] [--accel A] [--scan-rate HZ] [--sweep-rate HZ]
                              [--csv] [--png FILE]

The spinning laser's maximum safe velocity for a thin obstacle of each length
at each maximum laser range (Chambers et al., Section III, eq. 2-6, with
eq. 6's braking term v^2/a as printed). The defaults are the paper's Fig. 8.
  --lengths L      obstacle lengths [m]: START:END:STEP (END included) or a
                   comma list (default 0.1:1.0:0.05)
  --ranges R       maximum laser ranges D_0 [m], same forms (default 10,20,30)
  --confidence P   required detection probability, in (0, 1) (default 0.95)
  --cspace M       C-space expansion L_C [m] (default 0.5)
  --reaction S     reaction time t_a [s] (default 0.1)
  --accel A        maximum acceleration a [m/s^2] (default 5)
  --scan-rate HZ   laser line scans per second (default 40)
  --sweep-rate HZ  sweep motor revolutions per second (default 1)
  --csv            print obstacle_length_m,max_range_m,max_velocity_mps rows
  --png FILE       draw the plot (velocity vs length, one step line per range)
)";

// A list longer than this is a typo, not a plot.
constexpr std::size_t kMaxListValues = 10'000;
// Slack for START:END:STEP so that 0.1:1.0:0.05 ends on 1.0 despite rounding.
constexpr double kRangeEndSlack = 1e-9;

bool parse_number(const std::string& s, double& out) {
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return end != s.c_str() && *end == '\0' && std::isfinite(out);
}

// START:END:STEP (inclusive, values by index so they do not drift) or a comma
// list; every value > 0.
bool parse_list(const std::string& s, std::vector<double>& out) {
  out.clear();
  if (s.find(':') != std::string::npos) {
    const std::size_t c1 = s.find(':');
    const std::size_t c2 = s.find(':', c1 + 1);
    double start = 0.0, end = 0.0, step = 0.0;
    if (c2 == std::string::npos || !parse_number(s.substr(0, c1), start) ||
        !parse_number(s.substr(c1 + 1, c2 - c1 - 1), end) || !parse_number(s.substr(c2 + 1), step) || start <= 0.0 ||
        step <= 0.0 || end < start || (end - start) / step >= static_cast<double>(kMaxListValues)) {
      return false;
    }
    const auto n = static_cast<std::size_t>(std::floor((end - start) / step + kRangeEndSlack)) + 1;
    for (std::size_t i = 0; i < n; ++i) out.push_back(start + static_cast<double>(i) * step);
    return true;
  }
  std::size_t pos = 0;
  while (pos <= s.size() && out.size() < kMaxListValues) {
    const std::size_t comma = std::min(s.find(',', pos), s.size());
    double v = 0.0;
    if (!parse_number(s.substr(pos, comma - pos), v) || v <= 0.0) return false;
    out.push_back(v);
    pos = comma + 1;
  }
  return !out.empty() && pos > s.size();
}

struct Row {
  double length_m;
  double range_m;
  vl::SafeVelocity safe;
};

// ---- the plot ----

constexpr int kPlotWidth_px = 960;
constexpr int kPlotHeight_px = 640;
constexpr int kMarginLeft_px = 90;
constexpr int kMarginRight_px = 30;
constexpr int kMarginTop_px = 60;
constexpr int kMarginBottom_px = 70;
// Lengths sampled between the first and last for the step lines, so the k
// steps show where they are and not only at the table's lengths.
constexpr int kPlotSamples = 600;
const cv::Scalar kLineColours[] = {{200, 90, 30}, {40, 140, 40}, {30, 40, 210}, {160, 40, 160}, {20, 150, 200}, {90, 90, 90}};

double nice_tick(double span) {
  const double raw = span / 8.0;
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  for (const double m : {1.0, 2.0, 2.5, 5.0}) {
    if (m * mag >= raw) return m * mag;
  }
  return 10.0 * mag;
}

std::string fmt(double v, double tick) {
  char buf[32];
  const int decimals = tick >= 1.0 ? 0 : std::min(3, static_cast<int>(std::ceil(-std::log10(tick) - 1e-9)));
  std::snprintf(buf, sizeof buf, "%.*f", decimals, v);
  return buf;
}

Status draw_plot(const std::string& path, const vl::DetectionParams& base, const std::vector<double>& lengths_m,
                 const std::vector<double>& ranges_m, const std::vector<Row>& rows) {
  const double x_lo = *std::min_element(lengths_m.begin(), lengths_m.end());
  const double x_hi = std::max(*std::max_element(lengths_m.begin(), lengths_m.end()), x_lo + 1e-3);
  // Step lines on a fine length grid.
  std::vector<std::vector<double>> fine(ranges_m.size());
  std::vector<double> fine_x(kPlotSamples + 1);
  for (int i = 0; i <= kPlotSamples; ++i) fine_x[i] = x_lo + (x_hi - x_lo) * i / kPlotSamples;
  double y_hi = 0.0;
  for (std::size_t r = 0; r < ranges_m.size(); ++r) {
    for (const double l : fine_x) {
      vl::DetectionParams p = base;
      p.obstacle_length_m = l;
      p.max_range_m = ranges_m[r];
      Result<vl::DetectionModel> m = vl::DetectionModel::create(p);
      if (!m) return m.status();
      fine[r].push_back(m->safe_velocity().velocity_m_s);
      y_hi = std::max(y_hi, fine[r].back());
    }
  }
  const double y_tick = nice_tick(std::max(y_hi, 0.1));
  y_hi = std::ceil(y_hi * 1.05 / y_tick) * y_tick;
  const double x_tick = nice_tick(x_hi - x_lo);
  const double x_axis_lo = std::floor(x_lo / x_tick) * x_tick;
  const double x_axis_hi = std::ceil(x_hi / x_tick - 1e-9) * x_tick;

  cv::Mat img(kPlotHeight_px, kPlotWidth_px, CV_8UC3, cv::Scalar(255, 255, 255));
  const int px0 = kMarginLeft_px, px1 = kPlotWidth_px - kMarginRight_px;
  const int py0 = kPlotHeight_px - kMarginBottom_px, py1 = kMarginTop_px;
  auto to_px = [&](double x, double y) {
    return cv::Point(static_cast<int>(std::lround(px0 + (x - x_axis_lo) / (x_axis_hi - x_axis_lo) * (px1 - px0))),
                     static_cast<int>(std::lround(py0 - y / y_hi * (py0 - py1))));
  };
  const cv::Scalar black(0, 0, 0), grid(225, 225, 225);
  const int font = cv::FONT_HERSHEY_SIMPLEX;
  // Grid, ticks, tick labels.
  for (double x = x_axis_lo; x <= x_axis_hi + x_tick * 1e-6; x += x_tick) {
    const cv::Point p = to_px(x, 0.0);
    cv::line(img, {p.x, py1}, {p.x, py0}, grid, 1);
    cv::line(img, {p.x, py0}, {p.x, py0 + 6}, black, 1);
    const std::string s = fmt(x, x_tick);
    int base_line = 0;
    const cv::Size sz = cv::getTextSize(s, font, 0.45, 1, &base_line);
    cv::putText(img, s, {p.x - sz.width / 2, py0 + 22}, font, 0.45, black, 1, cv::LINE_AA);
  }
  for (double y = 0.0; y <= y_hi + y_tick * 1e-6; y += y_tick) {
    const cv::Point p = to_px(x_axis_lo, y);
    cv::line(img, {px0, p.y}, {px1, p.y}, grid, 1);
    cv::line(img, {px0 - 6, p.y}, {px0, p.y}, black, 1);
    const std::string s = fmt(y, y_tick);
    int base_line = 0;
    const cv::Size sz = cv::getTextSize(s, font, 0.45, 1, &base_line);
    cv::putText(img, s, {px0 - 10 - sz.width, p.y + sz.height / 2}, font, 0.45, black, 1, cv::LINE_AA);
  }
  cv::rectangle(img, {px0, py1}, {px1, py0}, black, 1);
  // Axis labels; the y label is drawn flat and rotated into place.
  {
    const std::string xl = "obstacle length [m]";
    int bl = 0;
    const cv::Size sz = cv::getTextSize(xl, font, 0.6, 1, &bl);
    cv::putText(img, xl, {(px0 + px1 - sz.width) / 2, kPlotHeight_px - 20}, font, 0.6, black, 1, cv::LINE_AA);
    const std::string yl = "maximum safe velocity [m/s]";
    const cv::Size ysz = cv::getTextSize(yl, font, 0.6, 1, &bl);
    cv::Mat flat(ysz.height + bl + 4, ysz.width + 4, CV_8UC3, cv::Scalar(255, 255, 255));
    cv::putText(flat, yl, {2, ysz.height + 2}, font, 0.6, black, 1, cv::LINE_AA);
    cv::Mat up;
    cv::rotate(flat, up, cv::ROTATE_90_COUNTERCLOCKWISE);
    const int top = std::max(0, (py0 + py1 - up.rows) / 2);
    if (top + up.rows <= img.rows && up.cols + 12 <= px0) up.copyTo(img(cv::Rect(12, top, up.cols, up.rows)));
    char title[160];
    std::snprintf(title, sizeof title, "Safe velocity (eq. 6): confidence %.2f, L_C %.2g m, t_a %.2g s, a %.2g m/s^2, scan %.3g Hz, sweep %.3g Hz",
                  base.confidence, base.cspace_m, base.reaction_s, base.accel_m_s2, base.scan_rate_hz,
                  base.sweep_rate_hz);
    // Shrink the title until it fits over the axes.
    double title_scale = 0.55;
    while (title_scale > 0.3 && cv::getTextSize(title, font, title_scale, 1, &bl).width > px1 - px0) title_scale -= 0.05;
    cv::putText(img, title, {px0, 35}, font, title_scale, black, 1, cv::LINE_AA);
  }
  // Step lines (flat over each sample interval, vertical at the jump) and
  // the table's points on them.
  for (std::size_t r = 0; r < ranges_m.size(); ++r) {
    const cv::Scalar& c = kLineColours[r % std::size(kLineColours)];
    for (int i = 0; i < kPlotSamples; ++i) {
      cv::line(img, to_px(fine_x[i], fine[r][i]), to_px(fine_x[i + 1], fine[r][i]), c, 2, cv::LINE_AA);
      cv::line(img, to_px(fine_x[i + 1], fine[r][i]), to_px(fine_x[i + 1], fine[r][i + 1]), c, 2, cv::LINE_AA);
    }
    for (const Row& row : rows) {
      if (row.range_m == ranges_m[r]) cv::circle(img, to_px(row.length_m, row.safe.velocity_m_s), 3, c, -1, cv::LINE_AA);
    }
  }
  // Legend, top left inside the axes (the lines rise to the right).
  const int lx = px0 + 15, ly = py1 + 15;
  const int row_px = 24;
  cv::rectangle(img, {lx, ly}, {lx + 175, ly + 10 + row_px * static_cast<int>(ranges_m.size())}, black, 1);
  for (std::size_t r = 0; r < ranges_m.size(); ++r) {
    const int y = ly + 20 + row_px * static_cast<int>(r);
    const cv::Scalar& c = kLineColours[r % std::size(kLineColours)];
    cv::line(img, {lx + 10, y - 5}, {lx + 50, y - 5}, c, 2, cv::LINE_AA);
    char label[64];
    std::snprintf(label, sizeof label, "D_0 = %g m", ranges_m[r]);
    cv::putText(img, label, {lx + 60, y}, font, 0.5, black, 1, cv::LINE_AA);
  }
  try {
    if (!cv::imwrite(path, img)) return Status(ErrorCode::kIo, "cannot write " + path);
  } catch (const cv::Exception& e) {
    return Status(ErrorCode::kIo, "cannot write " + path + ": " + e.what());
  }
  return Status::ok();
}

}  // namespace

int cmd_safe_velocity(const std::vector<std::string>& args) {
  vl::DetectionParams base;
  std::vector<double> lengths_m, ranges_m;
  if (!parse_list("0.1:1.0:0.05", lengths_m) || !parse_list("10,20,30", ranges_m)) return kExitFailure;
  bool csv = false;
  std::string png;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has_value = i + 1 < args.size();
    double* field = nullptr;
    if (a == "--help" || a == "-h") {
      std::fputs(kSafeVelocityHelp, stdout);
      return kExitOk;
    } else if (a == "--csv") {
      csv = true;
      continue;
    } else if (!has_value) {
      std::fprintf(stderr, "rivermap safe-velocity: bad or incomplete option '%s'\n%s", a.c_str(), kSafeVelocityHelp);
      return kExitUsage;
    } else if (a == "--png") {
      png = args[++i];
      continue;
    } else if (a == "--lengths" || a == "--ranges") {
      if (!parse_list(args[i + 1], a == "--lengths" ? lengths_m : ranges_m)) {
        std::fprintf(stderr, "rivermap safe-velocity: bad value '%s' for %s (START:END:STEP or a comma list, all > 0)\n",
                     args[i + 1].c_str(), a.c_str());
        return kExitUsage;
      }
      ++i;
      continue;
    } else if (a == "--confidence") {
      field = &base.confidence;
    } else if (a == "--cspace") {
      field = &base.cspace_m;
    } else if (a == "--reaction") {
      field = &base.reaction_s;
    } else if (a == "--accel") {
      field = &base.accel_m_s2;
    } else if (a == "--scan-rate") {
      field = &base.scan_rate_hz;
    } else if (a == "--sweep-rate") {
      field = &base.sweep_rate_hz;
    } else {
      std::fprintf(stderr, "rivermap safe-velocity: bad or incomplete option '%s'\n%s", a.c_str(), kSafeVelocityHelp);
      return kExitUsage;
    }
    double v = 0.0;
    const bool in_range = parse_number(args[i + 1], v) && v > 0.0 && (field != &base.confidence || v < 1.0);
    if (!in_range) {
      std::fprintf(stderr, "rivermap safe-velocity: bad value '%s' for %s (%s)\n", args[i + 1].c_str(), a.c_str(),
                   field == &base.confidence ? "in (0, 1)" : "a number > 0");
      return kExitUsage;
    }
    *field = v;
    ++i;
  }

  std::vector<Row> rows;
  for (const double l : lengths_m) {
    for (const double r : ranges_m) {
      vl::DetectionParams p = base;
      p.obstacle_length_m = l;
      p.max_range_m = r;
      Result<vl::DetectionModel> m = vl::DetectionModel::create(p);
      if (!m) return fail("safe-velocity", m.status());
      rows.push_back({l, r, m->safe_velocity()});
    }
  }

  if (csv) {
    std::printf("obstacle_length_m,max_range_m,max_velocity_mps\n");
    for (const Row& row : rows) std::printf("%.6g,%.6g,%.2f\n", row.length_m, row.range_m, row.safe.velocity_m_s);
  } else {
    std::printf("maximum safe velocity [m/s] (k = sweeps to %.3g confidence at it)\n", base.confidence);
    std::printf("L_C %.3g m, t_a %.3g s, a %.3g m/s^2 (eq. 6 as printed: v^2/a), scan %.3g Hz, sweep %.3g Hz\n",
                base.cspace_m, base.reaction_s, base.accel_m_s2, base.scan_rate_hz, base.sweep_rate_hz);
    std::printf("%-10s", "length_m");
    for (const double r : ranges_m) {
      char head[32];
      std::snprintf(head, sizeof head, "D0=%gm", r);
      std::printf("  %11s", head);
    }
    std::printf("\n");
    for (std::size_t j = 0; j < lengths_m.size(); ++j) {
      std::printf("%-10.3g", lengths_m[j]);
      for (std::size_t r = 0; r < ranges_m.size(); ++r) {
        const Row& row = rows[j * ranges_m.size() + r];
        std::printf("  %5.2f (k=%2d)", row.safe.velocity_m_s, row.safe.sweeps);
      }
      std::printf("\n");
    }
  }

  if (!png.empty()) {
    if (const std::size_t slash = png.rfind('/'); slash != std::string::npos && slash > 0) {
      if (Status st = make_dirs(png.substr(0, slash)); !st) {
        fail("safe-velocity", st);
        return kExitFailure;  // a write error, not a bad input file
      }
    }
    if (Status st = draw_plot(png, base, lengths_m, ranges_m, rows); !st) {
      fail("safe-velocity", st);
      return kExitFailure;
    }
    std::fprintf(stderr, "wrote %s\n", png.c_str());
  }
  return kExitOk;
}

}  // namespace rivermap::cli
