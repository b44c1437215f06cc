// rivermap segment: the river segmenter (modules/river_segmentation, paper
// Section IV) on a folder of ordinary images, in file-name order so that the
// adaptive appearance model (IV-B) carries its history from one image to the
// next. Writes a mask and a Fig. 4 style overlay per image and, with
// ground-truth masks, the error table against the "everything below the
// horizon is river" baseline.
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <Eigen/Geometry>
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "modules/river_segmentation/river_segmentation.hpp"
#include "modules/river_segmentation/segmenter.hpp"
#include "tools/rivermap/cli.hpp"
#include "tools/sim/camera_model.hpp"

namespace rivermap::cli {

namespace {
namespace fs = std::filesystem;
using modules::RiverSegmenter;
using modules::SegmenterParams;
using modules::SegmentStats;
using modules::WaterGeometry;

constexpr const char* kSegmentHelp = R"(usage: rivermap segment IMAGES_DIR --out DIR (--attitude FILE | --horizon ROW|FILE)
                        [--gt MASKS_DIR] [--fx PX] [--fy PX] [--cx PX] [--cy PX]
                        [--mount-pitch RAD] [--height M] [--threshold P]
                        [--no-adaptive] [--no-reflections]

Runs the river segmenter (Chambers et al. Section IV; modules/river_segmentation)
on every PNG/JPG in IMAGES_DIR, in file-name (byte) order, so that the
adaptive model remembers earlier images: name frames with zero-padded numbers.
Other files are skipped with a note. Each image is resized to the segmenter's
working size (640x480); the probability comes back bilinearly to the input size.
Writes, per image STEM:
  DIR/STEM_mask.png      8-bit, the input's size: 255 river, 0 not river
                         (P(river) > --threshold and below the horizon)
  DIR/STEM_overlay.png   P(river) tinted blue over the image, the mask outline
                         (white), the horizon (red), the training patches:
                         positives (green squares), negatives (red dots),
                         reflection matches (yellow squares), novelty
                         negatives (magenta squares)
and the table (printed and in DIR/errors.csv).
The horizon (exactly one of):
  --attitude FILE   CSV lines `stem,roll_rad,pitch_rad[,height_m]` (a `stem,...`
                    header and # comments allowed): the vehicle's attitude,
                    body FRD in a level frame, aerospace roll then pitch (pitch
                    > 0 nose up, roll > 0 right side down); the camera looks
                    along the body x axis pitched --mount-pitch down. The
                    horizon is the water plane's vanishing line from the
                    intrinsics. Every image needs a line.
  --horizon ROW     a level horizon at input row ROW [px] for every image, or a
                    CSV FILE of `stem,row_px` lines
  A horizon below the image means no water: the mask is empty (noted); one
  above it means no non-river examples: the segmenter falls back (noted).
Camera (input pixels; used for the attitude horizon and the reflection search):
  --fx/--fy PX      focal lengths (default: the simulated rig's 97 deg HFOV at
                    the input width, square pixels)
  --cx/--cy PX      principal point (default: the image centre)
  --mount-pitch RAD camera pitched down in the body (default 0.1396, the rig's 8 deg)
  --height M        camera above the water when the CSV has none (default 4)
Ground truth:
  --gt MASKS_DIR    STEM.png or STEM_mask.png, nonzero = river, the input's
                    size. Prints per image the % of pixels misclassified and
                    beside it the baseline (river = everything below the
                    horizon), then the mean over the images with a mask; an
                    image without one is noted and left out of the mean.
Other: --threshold P (default 0.5), --no-adaptive, --no-reflections (ablations;
without reflections the river examples are the paper's GMM-confident patches).
Exit 2 on a bad command line, 3 when a folder, an image, a mask or a CSV is
missing or unreadable (the message names it) or no image is found, 1 when an
output cannot be written.
)";

constexpr const char* kCmd = "segment";
constexpr double kDefaultHeight_m = 4.0;         // mid of the simulated 2.5-5.5 m flight band
constexpr double kDefaultThreshold = 0.5;        // P(river) above it: river
constexpr std::uint8_t kMaskRiver = 255;
constexpr double kHorizonEps = 1e-9;             // |l.y| below it (relative): no horizon row
// Overlay drawing.
constexpr double kTintAlpha = 0.6;               // blend weight of the tint at P = 1
const cv::Scalar kTintBgr(255, 96, 0);
const cv::Scalar kHorizonBgr(0, 0, 255);
const cv::Scalar kPositiveBgr(0, 220, 0);
const cv::Scalar kNegativeBgr(0, 0, 230);
const cv::Scalar kReflectionBgr(0, 230, 255);
const cv::Scalar kNoveltyBgr(255, 0, 255);
const cv::Scalar kOutlineBgr(255, 255, 255);
constexpr double kOverlayRefWidth_px = 640.0;    // line widths scale with the image past this
constexpr double kLegendScale = 0.45;
// Patch labels of RiverSegmenter::patch_label().
constexpr std::uint8_t kLabelPositive = 1, kLabelNegative = 2, kLabelReflection = 3, kLabelNovel = 4;

Status usage(const std::string& msg) { return Status(ErrorCode::kInvalidArgument, msg); }

bool parse_number(const std::string& s, double& out) {
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return !s.empty() && end != s.c_str() && *end == '\0' && std::isfinite(out);
}

// A module parameter's default (the module's table is the one source).
double module_default(std::string_view key) {
  for (const auto& p : modules::RiverSegmentation::kParams) {
    if (p.key == key) return std::strtod(std::string(p.default_value).c_str(), nullptr);
  }
  return 0.0;
}

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string trim(const std::string& s) {
  const std::size_t a = s.find_first_not_of(" \t\r");
  if (a == std::string::npos) return "";
  return s.substr(a, s.find_last_not_of(" \t\r") - a + 1);
}

struct Attitude {
  double roll_rad = 0.0, pitch_rad = 0.0;
  std::optional<double> height_m;
};

// stem -> numbers, from `stem,v1[,v2...]` lines; min_values..max_values numbers each.
Result<std::map<std::string, std::vector<double>>> read_stem_csv(const std::string& path, std::size_t min_values,
                                                                 std::size_t max_values) {
  std::ifstream in(path);
  if (!in) return Status(ErrorCode::kNotFound, path + ": cannot open");
  std::map<std::string, std::vector<double>> rows;
  std::string line;
  int line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    line = trim(line);
    if (line.empty() || line[0] == '#') continue;
    std::vector<std::string> f;
    std::stringstream ss(line);
    for (std::string cell; std::getline(ss, cell, ',');) f.push_back(trim(cell));
    if (rows.empty() && !f.empty() && lower(f[0]) == "stem") continue;  // header
    std::vector<double> v;
    bool ok = f.size() >= 1 + min_values && f.size() <= 1 + max_values && !f[0].empty();
    for (std::size_t i = 1; ok && i < f.size(); ++i) {
      double d = 0.0;
      ok = parse_number(f[i], d);
      v.push_back(d);
    }
    if (!ok) return Status(ErrorCode::kCorrupt, path + ": line " + std::to_string(line_no) + ": malformed");
    if (!rows.emplace(f[0], std::move(v)).second) {
      return Status(ErrorCode::kCorrupt, path + ": line " + std::to_string(line_no) + ": stem " + f[0] + " repeated");
    }
  }
  return rows;
}

struct Options {
  std::string images_dir, out_dir, attitude_path, horizon_arg, gt_dir;
  std::optional<double> fx, fy, cx, cy;
  double mount_pitch_rad = sim::kCameraPitchDown_rad;
  double height_m = kDefaultHeight_m;
  double threshold = kDefaultThreshold;
  bool adaptive = true, reflections = true;
};

// Per-image result, one table row.
struct Row {
  std::string stem;
  double horizon_row_px = std::nan("");
  double river_pct = 0.0;
  std::optional<double> error_pct, baseline_pct;
  SegmentStats stats;
  std::string note;
};

// world ENU <- optical for a level-frame attitude (yaw irrelevant: 0).
Eigen::Matrix3d world_from_camera(double roll_rad, double pitch_rad, double mount_pitch_down_rad) {
  Eigen::Matrix3d enu_from_ned;
  enu_from_ned << 0, 1, 0, 1, 0, 0, 0, 0, -1;
  const Eigen::Matrix3d ned_from_body = (Eigen::AngleAxisd(pitch_rad, Eigen::Vector3d::UnitY()) *
                                         Eigen::AngleAxisd(roll_rad, Eigen::Vector3d::UnitX()))
                                            .toRotationMatrix();
  // Optical x = body y, y = body z, z = body x, then pitched down about body y.
  Eigen::Matrix3d body_from_level_cam;
  body_from_level_cam << 0, 0, 1, 1, 0, 0, 0, 1, 0;
  const Eigen::Matrix3d mount = Eigen::AngleAxisd(-mount_pitch_down_rad, Eigen::Vector3d::UnitY()).toRotationMatrix();
  return enu_from_ned * ned_from_body * mount * body_from_level_cam;
}

// Horizon row at the centre column, NaN when the line is (nearly) vertical.
double horizon_row(const Eigen::Vector3d& l, int width_px) {
  if (std::fabs(l.y()) <= kHorizonEps * l.norm()) return std::nan("");
  return -(l.x() * 0.5 * (width_px - 1) + l.z()) / l.y();
}

bool below(const Eigen::Vector3d& l, double u, double v) { return l.x() * u + l.y() * v + l.z() < 0.0; }

// Nonzero in any channel = river.
cv::Mat river_of(const cv::Mat& m) {
  std::vector<cv::Mat> ch;
  cv::split(m, ch);
  cv::Mat out = ch[0] != 0;
  for (std::size_t i = 1; i < ch.size(); ++i) cv::bitwise_or(out, ch[i] != 0, out);
  return out;
}

std::optional<std::string> find_gt(const std::string& dir, const std::string& stem) {
  for (const char* suffix : {".png", "_mask.png"}) {
    const fs::path p = fs::path(dir) / (stem + suffix);
    std::error_code ec;
    if (fs::is_regular_file(p, ec)) return p.string();
  }
  return std::nullopt;
}

void draw_overlay(const cv::Mat& img, const cv::Mat& prob, const cv::Mat& mask, const Eigen::Vector3d& l,
                  const RiverSegmenter* seg, cv::Mat& out) {
  const int w = img.cols, h = img.rows;
  out = img.clone();
  for (int v = 0; v < h; ++v) {
    const float* p = prob.ptr<float>(v);
    cv::Vec3b* o = out.ptr<cv::Vec3b>(v);
    for (int u = 0; u < w; ++u) {
      const double a = kTintAlpha * p[u];
      for (int c = 0; c < 3; ++c) o[u][c] = cv::saturate_cast<std::uint8_t>((1 - a) * o[u][c] + a * kTintBgr[c]);
    }
  }
  const int thick = std::max(1, static_cast<int>(std::lround(w / kOverlayRefWidth_px)));
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(mask.clone(), contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
  cv::drawContours(out, contours, -1, kOutlineBgr, thick);
  if (seg != nullptr) {
    const SegmenterParams& sp = seg->params();
    const double sx = static_cast<double>(w) / sp.width_px, sy = static_cast<double>(h) / sp.height_px;
    const double ps = sp.patch_px;
    const auto labels = seg->patch_label();
    for (int c = 0; c < seg->patches_x() * seg->patches_y(); ++c) {
      const std::uint8_t lab = labels[static_cast<std::size_t>(c)];
      if (lab == 0) continue;
      const double x0 = (c % seg->patches_x()) * ps * sx, y0 = (c / seg->patches_x()) * ps * sy;
      const cv::Point a(static_cast<int>(std::lround(x0 + 2 * thick)), static_cast<int>(std::lround(y0 + 2 * thick)));
      const cv::Point b(static_cast<int>(std::lround(x0 + ps * sx - 2 * thick)),
                        static_cast<int>(std::lround(y0 + ps * sy - 2 * thick)));
      const cv::Point centre((a.x + b.x) / 2, (a.y + b.y) / 2);
      switch (lab) {
        case kLabelPositive: cv::rectangle(out, a, b, kPositiveBgr, thick); break;
        case kLabelNegative: cv::circle(out, centre, 2 * thick, kNegativeBgr, cv::FILLED); break;
        case kLabelReflection: cv::rectangle(out, a, b, kReflectionBgr, 2 * thick); break;
        case kLabelNovel: cv::rectangle(out, a, b, kNoveltyBgr, 2 * thick); break;
        default: break;
      }
    }
  }
  if (std::fabs(l.y()) > kHorizonEps * l.norm()) {
    const auto v_at = [&](double u) { return -(l.x() * u + l.z()) / l.y(); };
    // Clipped by OpenCV; far-off rows are clamped first so the ints do not overflow.
    const double lim = 4.0 * (w + h);
    const cv::Point a(0, static_cast<int>(std::clamp(v_at(0), -lim, lim)));
    const cv::Point b(w - 1, static_cast<int>(std::clamp(v_at(w - 1), -lim, lim)));
    cv::line(out, a, b, kHorizonBgr, thick, cv::LINE_AA);
  }
  const double scale = kLegendScale * thick;
  const int line_h = static_cast<int>(std::lround(18 * thick));
  const struct {
    const char* text;
    cv::Scalar colour;
  } legend[] = {{"P(river)", kTintBgr},        {"horizon", kHorizonBgr},           {"positive", kPositiveBgr},
                {"negative", kNegativeBgr},    {"reflection", kReflectionBgr},     {"novel", kNoveltyBgr}};
  int y = line_h;
  for (const auto& e : legend) {
    cv::putText(out, e.text, cv::Point(line_h / 2, y), cv::FONT_HERSHEY_SIMPLEX, scale, cv::Scalar(0, 0, 0), 3 * thick);
    cv::putText(out, e.text, cv::Point(line_h / 2, y), cv::FONT_HERSHEY_SIMPLEX, scale, e.colour, thick);
    y += line_h;
  }
}

std::string fmt_pct(const std::optional<double>& v) {
  if (!v) return "-";
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.2f", *v);
  return buf;
}

std::string csv_quote(const std::string& s) {
  std::string q(1, '"');
  for (char c : s) {
    if (c == '"') q.push_back('"');
    q.push_back(c);
  }
  q.push_back('"');
  return q;
}

int write_failure(const std::string& what) {
  std::fprintf(stderr, "rivermap segment: cannot write %s\n", what.c_str());
  return kExitFailure;
}

}  // namespace

int cmd_segment(const std::vector<std::string>& args) {
  Options o;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has_value = i + 1 < args.size();
    auto text = [&](std::string& out) {
      if (!has_value) return false;
      out = args[++i];
      return true;
    };
    auto number = [&](double& out) { return has_value && parse_number(args[++i], out); };
    double d = 0.0;
    if (a == "--help" || a == "-h") {
      std::fputs(kSegmentHelp, stdout);
      return kExitOk;
    } else if (a == "--out") {
      if (!text(o.out_dir)) return fail(kCmd, usage("--out wants a directory"));
    } else if (a == "--attitude") {
      if (!text(o.attitude_path)) return fail(kCmd, usage("--attitude wants a CSV file"));
    } else if (a == "--horizon") {
      if (!text(o.horizon_arg)) return fail(kCmd, usage("--horizon wants a row or a CSV file"));
    } else if (a == "--gt") {
      if (!text(o.gt_dir)) return fail(kCmd, usage("--gt wants a directory"));
    } else if (a == "--fx" || a == "--fy" || a == "--cx" || a == "--cy") {
      const bool focal = a == "--fx" || a == "--fy";
      if (!number(d) || (focal && !(d > 0))) return fail(kCmd, usage(a + (focal ? " wants a number > 0" : " wants a number")));
      (a == "--fx" ? o.fx : a == "--fy" ? o.fy : a == "--cx" ? o.cx : o.cy) = d;
    } else if (a == "--mount-pitch") {
      if (!number(o.mount_pitch_rad)) return fail(kCmd, usage("--mount-pitch wants radians"));
    } else if (a == "--height") {
      if (!number(o.height_m) || !(o.height_m > 0)) return fail(kCmd, usage("--height wants metres > 0"));
    } else if (a == "--threshold") {
      if (!number(o.threshold) || !(o.threshold > 0 && o.threshold < 1)) {
        return fail(kCmd, usage("--threshold wants a probability in (0, 1)"));
      }
    } else if (a == "--no-adaptive") {
      o.adaptive = false;
    } else if (a == "--no-reflections") {
      o.reflections = false;
    } else if (!a.empty() && a[0] == '-') {
      return fail(kCmd, usage("unknown option " + a));
    } else if (o.images_dir.empty()) {
      o.images_dir = a;
    } else {
      return fail(kCmd, usage("one IMAGES_DIR only"));
    }
  }
  if (o.images_dir.empty() || o.out_dir.empty()) {
    std::fputs(kSegmentHelp, stderr);
    return kExitUsage;
  }
  if (o.attitude_path.empty() == o.horizon_arg.empty()) {
    return fail(kCmd, usage("exactly one of --attitude FILE and --horizon ROW|FILE"));
  }

  // The horizon source.
  std::map<std::string, std::vector<double>> attitude_rows, horizon_rows;
  std::optional<double> constant_row;
  if (!o.attitude_path.empty()) {
    Result<std::map<std::string, std::vector<double>>> r = read_stem_csv(o.attitude_path, 2, 3);
    if (!r) return fail(kCmd, r.status());
    attitude_rows = std::move(*r);
  } else if (double row = 0.0; parse_number(o.horizon_arg, row)) {
    constant_row = row;
  } else {
    Result<std::map<std::string, std::vector<double>>> r = read_stem_csv(o.horizon_arg, 1, 1);
    if (!r) return fail(kCmd, r.status());
    horizon_rows = std::move(*r);
  }

  // The images, in file-name order.
  std::error_code ec;
  if (!fs::is_directory(o.images_dir, ec)) return fail(kCmd, Status(ErrorCode::kNotFound, o.images_dir + ": no such directory"));
  if (!o.gt_dir.empty() && !fs::is_directory(o.gt_dir, ec)) {
    return fail(kCmd, Status(ErrorCode::kNotFound, o.gt_dir + ": no such directory"));
  }
  std::vector<fs::path> images;
  for (fs::directory_iterator it(o.images_dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (!it->is_regular_file(ec)) continue;
    const std::string ext = lower(it->path().extension().string());
    if (ext == ".png" || ext == ".jpg" || ext == ".jpeg") {
      images.push_back(it->path());
    } else {
      std::fprintf(stderr, "rivermap segment: note: skipping %s (not a PNG/JPG)\n", it->path().filename().c_str());
    }
  }
  if (ec) return fail(kCmd, Status(ErrorCode::kIo, o.images_dir + ": " + ec.message()));
  if (images.empty()) return fail(kCmd, Status(ErrorCode::kNotFound, o.images_dir + ": no PNG/JPG images"));
  std::sort(images.begin(), images.end(), [](const fs::path& a, const fs::path& b) { return a.filename() < b.filename(); });
  if (Status st = make_dirs(o.out_dir); !st) return write_failure(o.out_dir + " (" + st.message() + ")");
  // The outputs are PNGs too: in IMAGES_DIR the next run would segment them.
  if (fs::equivalent(o.out_dir, o.images_dir, ec)) return fail(kCmd, usage("--out must not be IMAGES_DIR"));

  SegmenterParams sp;  // the module's defaults
  sp.adaptive = o.adaptive;
  sp.reflections = o.reflections;
  if (!o.reflections) {  // no match of either kind: the GMM gives the river examples
    sp.dense_reflections = false;
    sp.gmm_positives = true;
  }
  RiverSegmenter seg;
  if (!seg.configure(sp)) return fail(kCmd, Status(ErrorCode::kInternal, "segmenter rejected its parameters"));
  const double dark_dn = module_default("dark_mean_dn"), saturated_dn = module_default("saturated_mean_dn");
  const sim::StereoRig rig = sim::default_stereo_rig();

  std::vector<Row> rows;
  cv::Mat work;
  for (const fs::path& path : images) {
    Row row;
    row.stem = path.stem().string();
    const cv::Mat img = cv::imread(path.string(), cv::IMREAD_COLOR);
    if (img.empty()) return fail(kCmd, Status(ErrorCode::kCorrupt, path.string() + ": unreadable image"));
    const int w = img.cols, h = img.rows;

    // Camera at the input size.
    const double fx = o.fx.value_or(rig.cam.fx_px * w / rig.cam.width_px);
    const double fy = o.fy.value_or(o.fx ? fx : rig.cam.fy_px * w / rig.cam.width_px);
    const double cx = o.cx.value_or(0.5 * w - 0.5), cy = o.cy.value_or(0.5 * h - 0.5);
    Eigen::Matrix3d k_full;
    k_full << fx, 0, cx, 0, fy, cy, 0, 0, 1;
    double roll = 0.0, pitch = 0.0, mount = o.mount_pitch_rad, height = o.height_m;
    if (!attitude_rows.empty()) {
      const auto it = attitude_rows.find(row.stem);
      if (it == attitude_rows.end()) {
        return fail(kCmd, Status(ErrorCode::kNotFound, o.attitude_path + ": no line for " + row.stem));
      }
      roll = it->second[0], pitch = it->second[1];
      if (it->second.size() > 2) height = it->second[2];
      if (!(height > 0)) return fail(kCmd, Status(ErrorCode::kCorrupt, o.attitude_path + ": height_m of " + row.stem + " must be > 0"));
    } else {
      double r = 0.0;
      if (constant_row) {
        r = *constant_row;
      } else {
        const auto it = horizon_rows.find(row.stem);
        if (it == horizon_rows.end()) return fail(kCmd, Status(ErrorCode::kNotFound, o.horizon_arg + ": no line for " + row.stem));
        r = it->second[0];
      }
      // A level camera whose horizon is at row r: tilted up by atan((r - cy) / fy).
      pitch = std::atan((r - cy) / fy), mount = 0.0;
    }
    WaterGeometry full_geo{.k = k_full, .r_world_cam = world_from_camera(roll, pitch, mount), .height_m = height};
    const Eigen::Vector3d l = full_geo.horizon();
    row.horizon_row_px = horizon_row(l, w);

    int corners_below = 0;
    for (int k = 0; k < 4; ++k) corners_below += below(l, (k & 1) ? w - 0.5 : -0.5, (k & 2) ? h - 0.5 : -0.5) ? 1 : 0;
    const cv::Scalar mean_bgr = cv::mean(img);
    const double mean_dn = (mean_bgr[0] + mean_bgr[1] + mean_bgr[2]) / 3.0;

    cv::Mat prob(h, w, CV_32F, cv::Scalar(0));
    bool segmented = false;
    if (corners_below == 0) {
      row.note = "horizon below the image: no water in view, nothing segmented";
    } else if (mean_dn < dark_dn || mean_dn > saturated_dn) {
      row.note = mean_dn < dark_dn ? "black image: not segmented" : "saturated image: not segmented";
    } else {
      cv::resize(img, work, cv::Size(sp.width_px, sp.height_px), 0, 0, cv::INTER_LINEAR);
      // Working geometry: x_work = S x_full (pixel centres at integers).
      const double sx = static_cast<double>(sp.width_px) / w, sy = static_cast<double>(sp.height_px) / h;
      Eigen::Matrix3d s;
      s << sx, 0, 0.5 * sx - 0.5, 0, sy, 0.5 * sy - 0.5, 0, 0, 1;
      const WaterGeometry work_geo{.k = s * k_full, .r_world_cam = full_geo.r_world_cam, .height_m = height};
      const bool trained = seg.segment(work.ptr<std::uint8_t>(0), work_geo.horizon(), work_geo, row.stats);
      segmented = true;
      if (corners_below == 4) {
        row.note = "horizon above the image: no non-river examples, fallback model";
      } else if (!trained) {
        row.note = "no SVM this image (a class had no examples), fallback model";
      }
      // Bilinear over the patch centres (ps/2 - 0.5 + i ps in working px) to the input size.
      const std::span<const float> pp = seg.patch_probability();
      const int nx = seg.patches_x(), ny = seg.patches_y();
      const double ps = sp.patch_px;
      const auto cell = [&](int px, double scale, int n, int& i0, double& f) {
        const double g = std::clamp(((px + 0.5) * scale - 0.5 - (ps / 2 - 0.5)) / ps, 0.0, static_cast<double>(n - 1));
        i0 = std::min(static_cast<int>(g), n - 2);
        f = g - i0;
      };
      std::vector<int> ix(static_cast<std::size_t>(w));
      std::vector<double> fxs(static_cast<std::size_t>(w));
      for (int u = 0; u < w; ++u) cell(u, sx, nx, ix[static_cast<std::size_t>(u)], fxs[static_cast<std::size_t>(u)]);
      for (int v = 0; v < h; ++v) {
        int j = 0;
        double fyv = 0.0;
        cell(v, sy, ny, j, fyv);
        const float* r0 = &pp[static_cast<std::size_t>(j * nx)];
        const float* r1 = r0 + nx;
        float* out = prob.ptr<float>(v);
        for (int u = 0; u < w; ++u) {
          if (!below(l, u, v)) continue;  // above the horizon: not evaluated, not river
          const int i = ix[static_cast<std::size_t>(u)];
          const double f = fxs[static_cast<std::size_t>(u)];
          const double p = (r0[i] + (r0[i + 1] - r0[i]) * f) * (1 - fyv) + (r1[i] + (r1[i + 1] - r1[i]) * f) * fyv;
          out[u] = static_cast<float>(std::clamp(p, 0.0, 1.0));
        }
      }
    }
    const cv::Mat mask = prob > o.threshold;  // 0 / 255, 8-bit
    row.river_pct = 100.0 * cv::countNonZero(mask) / (static_cast<double>(w) * h);

    if (!o.gt_dir.empty()) {
      if (const std::optional<std::string> gt_path = find_gt(o.gt_dir, row.stem)) {
        const cv::Mat gt_raw = cv::imread(*gt_path, cv::IMREAD_UNCHANGED);
        if (gt_raw.empty()) return fail(kCmd, Status(ErrorCode::kCorrupt, *gt_path + ": unreadable mask"));
        if (gt_raw.cols != w || gt_raw.rows != h) {
          return fail(kCmd, Status(ErrorCode::kCorrupt, *gt_path + ": " + std::to_string(gt_raw.cols) + "x" +
                                                            std::to_string(gt_raw.rows) + ", the image is " +
                                                            std::to_string(w) + "x" + std::to_string(h)));
        }
        const cv::Mat gt = river_of(gt_raw);
        std::size_t errors = 0, baseline_errors = 0;
        for (int v = 0; v < h; ++v) {
          const std::uint8_t* g = gt.ptr<std::uint8_t>(v);
          const std::uint8_t* m = mask.ptr<std::uint8_t>(v);
          for (int u = 0; u < w; ++u) {
            const bool truth = g[u] != 0;
            errors += (m[u] != 0) != truth ? 1 : 0;
            baseline_errors += below(l, u, v) != truth ? 1 : 0;
          }
        }
        const double n = static_cast<double>(w) * h;
        row.error_pct = 100.0 * static_cast<double>(errors) / n;
        row.baseline_pct = 100.0 * static_cast<double>(baseline_errors) / n;
      } else {
        row.note += std::string(row.note.empty() ? "" : "; ") + "no ground-truth mask: left out of the mean";
      }
    }

    const std::string base = (fs::path(o.out_dir) / row.stem).string();
    cv::Mat overlay;
    draw_overlay(img, prob, mask, l, segmented ? &seg : nullptr, overlay);
    if (!cv::imwrite(base + "_mask.png", mask)) return write_failure(base + "_mask.png");
    if (!cv::imwrite(base + "_overlay.png", overlay)) return write_failure(base + "_overlay.png");
    if (!row.note.empty()) std::fprintf(stderr, "rivermap segment: note: %s: %s\n", row.stem.c_str(), row.note.c_str());
    rows.push_back(std::move(row));
  }

  // The table.
  double sum_err = 0.0, sum_base = 0.0;
  int n_gt = 0;
  for (const Row& r : rows) {
    if (r.error_pct) sum_err += *r.error_pct, sum_base += *r.baseline_pct, ++n_gt;
  }
  std::printf("%-24s %9s %11s %11s %8s %5s %5s %5s %5s  %s\n", "image", "error_%", "baseline_%", "horizon_px", "river_%",
              "pos", "neg", "refl", "novel", "note");
  const std::string csv_path = (fs::path(o.out_dir) / "errors.csv").string();
  std::ofstream csv(csv_path);
  csv << "image,error_pct,baseline_pct,horizon_row_px,river_pct,positives,negatives,reflections,novel,note\n";
  for (const Row& r : rows) {
    std::printf("%-24s %9s %11s %11.1f %8.2f %5d %5d %5d %5d  %s\n", r.stem.c_str(), fmt_pct(r.error_pct).c_str(),
                fmt_pct(r.baseline_pct).c_str(), r.horizon_row_px, r.river_pct, r.stats.positives, r.stats.negatives,
                r.stats.reflections, r.stats.novel, r.note.c_str());
    const auto csv_num = [](const std::optional<double>& v) { return v ? fmt_pct(v) : std::string(); };
    char buf[64];
    std::snprintf(buf, sizeof(buf), "%.1f,%.2f", r.horizon_row_px, r.river_pct);
    csv << csv_quote(r.stem) << ',' << csv_num(r.error_pct) << ',' << csv_num(r.baseline_pct) << ',' << buf << ','
        << r.stats.positives << ',' << r.stats.negatives << ',' << r.stats.reflections << ',' << r.stats.novel << ','
        << csv_quote(r.note) << '\n';
  }
  if (n_gt > 0) {
    const std::optional<double> me = sum_err / n_gt, mb = sum_base / n_gt;
    const std::string note = "mean of " + std::to_string(n_gt) + " of " + std::to_string(rows.size()) + " images";
    std::printf("%-24s %9s %11s %11s %8s %5s %5s %5s %5s  %s\n", "mean", fmt_pct(me).c_str(), fmt_pct(mb).c_str(), "",
                "", "", "", "", "", note.c_str());
    csv << "mean," << fmt_pct(me) << ',' << fmt_pct(mb) << ",,,,,,," << csv_quote(note) << '\n';
  } else if (!o.gt_dir.empty()) {
    std::printf("mean: no image has a ground-truth mask\n");
  }
  csv.close();
  if (!csv) return write_failure(csv_path);
  std::printf("wrote %zu masks and overlays and errors.csv to %s\n", rows.size(), o.out_dir.c_str());
  return kExitOk;
}

}  // namespace rivermap::cli
