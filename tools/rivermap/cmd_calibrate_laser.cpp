// rivermap calibrate-laser: estimate the laser mount T_m from a recording
// (tools/calibrate_laser/calibrate_laser.hpp has the method).
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "tools/calibrate_laser/calibrate_laser.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {
constexpr const char* kHelp = R"(usage: rivermap calibrate-laser FILE.mcap [--pose-topic T] [--start S] [--duration S]
                                [--stride N] [--max-range M] [--planes N]
                                [--axis-translation auto|free|held] [--use-water] [--json]

Estimates the laser mount T_m (sweep base <- laser) by maximising the
crispness of the registered cloud over a stretch of the recording: points seen
at different sweep angles must lie on the same local planes. Starts from the
hand-measured mount (rt/gt/laser_mount's nominal, else the config defaults)
and prints the estimate, its 1-sigma uncertainty, the residual before and
after, the error against the truth when rt/gt/laser_mount is recorded, and the
laser_registration config lines to paste.
options:
  --pose-topic T  rt/gt/pose or rt/estimation/pose_highrate (default: rt/gt/pose when recorded)
  --start S       stretch start [s] from the recording's start (default: where the vehicle starts moving)
  --duration S    stretch length [s] (default 25)
  --stride N      use every N-th step of each scan (default 2)
  --max-range M   ignore returns beyond M metres (default 30)
  --planes N      at most N query points (local planes) per round (default 150000)
  --axis-translation auto|free|held
                  the translation along the sweep axis, which only attitude changes
                  reveal: auto (default) estimates it unless its formal sigma exceeds
                  2 mm, then keeps the hand-measured value; free; held
  --use-water     also use water-surface returns (flat only in the simulator)
  --json          print one JSON object instead of the text report
)";

constexpr double kRadToDeg = 180.0 / 3.14159265358979323846;
constexpr double kMToMm = 1e3;

bool parse_number(const std::string& s, double& out) {
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return end != s.c_str() && *end == '\0' && std::isfinite(out);
}

std::string vec(const Eigen::Vector3d& v, const char* fmt = "%.6f") {
  std::string s = "[";
  for (int i = 0; i < 3; ++i) {
    char b[48];
    std::snprintf(b, sizeof b, fmt, v(i));
    s += b;
    s += i < 2 ? ", " : "]";
  }
  return s;
}
std::string quat(const Eigen::Quaterniond& q) {
  char b[128];
  std::snprintf(b, sizeof b, "[%.9f, %.9f, %.9f, %.9f]", q.w(), q.x(), q.y(), q.z());
  return b;
}
std::string num(double v, const char* fmt = "%.6g") {
  if (!std::isfinite(v)) return "null";
  char b[48];
  std::snprintf(b, sizeof b, fmt, v);
  return b;
}
std::string json_string(const std::string& s) {
  std::string o = "\"";
  for (char c : s) {
    if (c == '\n') {
      o += "\\n";
      continue;
    }
    if (c == '"' || c == '\\') o += '\\';
    if (static_cast<unsigned char>(c) >= 0x20) o += c;
  }
  return o + "\"";
}
std::string residuals_json(const calibrate::Residuals& r) {
  return "{\"count\": " + std::to_string(r.count) + ", \"rms_m\": " + num(r.rms_m) + ", \"median_abs_m\": " +
         num(r.median_abs_m) + ", \"huber_cost\": " + num(r.huber_cost) + "}";
}
std::string error_json(const calibrate::MountError& e) {
  return "{\"rotation_deg\": " + num(e.rotation_deg) + ", \"translation_mm\": " + num(e.translation_mm) +
         ", \"axis_mm\": " + num(e.axis_mm) + ", \"perpendicular_mm\": " + num(e.perpendicular_mm) + "}";
}
}  // namespace

int cmd_calibrate_laser(const std::vector<std::string>& args) {
  calibrate::LoadOptions load;
  calibrate::SolveOptions solve;
  std::string path;
  bool json = false;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has_value = i + 1 < args.size();
    double v = 0.0;
    if (a == "--help" || a == "-h") {
      std::fputs(kHelp, stdout);
      return kExitOk;
    } else if (a == "--pose-topic" && has_value) {
      load.pose_topic = args[++i];
      if (load.pose_topic != "rt/gt/pose" && load.pose_topic != "rt/estimation/pose_highrate") {
        std::fprintf(stderr, "rivermap calibrate-laser: unknown pose topic '%s'\n%s", load.pose_topic.c_str(), kHelp);
        return kExitUsage;
      }
    } else if (a == "--start" && has_value && parse_number(args[i + 1], v) && v >= 0) {
      load.start_s = v;
      ++i;
    } else if (a == "--duration" && has_value && parse_number(args[i + 1], v) && v > 0) {
      load.duration_s = v;
      ++i;
    } else if (a == "--stride" && has_value && parse_number(args[i + 1], v) && v >= 1 && v <= 1000 &&
               v == std::floor(v)) {
      load.step_stride = static_cast<int>(v);
      ++i;
    } else if (a == "--max-range" && has_value && parse_number(args[i + 1], v) && v > load.min_range_m) {
      load.max_range_m = v;
      ++i;
    } else if (a == "--planes" && has_value && parse_number(args[i + 1], v) && v >= 100 && v <= 1e7 &&
               v == std::floor(v)) {
      solve.max_queries = static_cast<std::size_t>(v);
      ++i;
    } else if (a == "--axis-translation" && has_value) {
      const std::string& m = args[++i];
      if (m == "auto") {
        solve.axis_translation = calibrate::AxisTranslation::kAuto;
      } else if (m == "free") {
        solve.axis_translation = calibrate::AxisTranslation::kFree;
      } else if (m == "held") {
        solve.axis_translation = calibrate::AxisTranslation::kHeld;
      } else {
        std::fprintf(stderr, "rivermap calibrate-laser: --axis-translation auto, free or held\n%s", kHelp);
        return kExitUsage;
      }
    } else if (a == "--use-water") {
      load.use_water = true;
    } else if (a == "--json") {
      json = true;
    } else if (!a.starts_with("-") && path.empty()) {
      path = a;
    } else {
      std::fprintf(stderr, "rivermap calibrate-laser: bad or incomplete option '%s'\n%s", a.c_str(), kHelp);
      return kExitUsage;
    }
  }
  if (path.empty()) {
    std::fprintf(stderr, "rivermap calibrate-laser: needs FILE.mcap\n%s", kHelp);
    return kExitUsage;
  }
  const auto t0 = std::chrono::steady_clock::now();
  calibrate::Dataset data;
  if (Status st = calibrate::load_recording(path, load, data); !st) return fail("calibrate-laser", st);
  const double load_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const calibrate::Calibration cal = calibrate::calibrate(data, data.start, solve);
  const double total_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

  const calibrate::Mount& est = cal.estimate;
  const Eigen::Vector3d rpy = calibrate::rpy_deg(est.q);
  Eigen::Vector3d sigma_rot_deg, sigma_trans_mm, formal_rot_deg, formal_trans_mm;
  for (int k = 0; k < 3; ++k) {
    sigma_rot_deg(k) = std::sqrt(cal.covariance(k, k)) * kRadToDeg;
    sigma_trans_mm(k) = std::sqrt(cal.covariance(k + 3, k + 3)) * kMToMm;
    formal_rot_deg(k) = std::sqrt(cal.covariance_formal(k, k)) * kRadToDeg;
    formal_trans_mm(k) = std::sqrt(cal.covariance_formal(k + 3, k + 3)) * kMToMm;
  }
  const calibrate::MountError moved = calibrate::mount_error(est, data.start);
  const std::string snippet = "laser_registration:\n  mount_translation_m: " + vec(est.t_m, "%.6f") +
                              "\n  mount_rotation_q: " + quat(est.q) + "\n";

  if (json) {
    std::string o = "{";
    o += "\"file\": " + json_string(path);
    o += ", \"pose_topic\": " + json_string(data.pose_topic);
    o += ", \"start_s\": " + num(data.start_s) + ", \"duration_s\": " + num(data.duration_s);
    o += ", \"scans\": " + std::to_string(data.scans) + ", \"points\": " + std::to_string(data.samples.size());
    o += ", \"estimate\": {\"translation_m\": " + vec(est.t_m, "%.9f") + ", \"rotation_q\": " + quat(est.q) +
         ", \"rpy_deg\": " + vec(rpy, "%.6f") + "}";
    o += ", \"sigma\": {\"rotation_deg\": " + vec(sigma_rot_deg, "%.3g") + ", \"translation_mm\": " +
         vec(sigma_trans_mm, "%.3g") + ", \"weakest_direction\": " +
         vec(cal.weakest.head<3>(), "%.3f") + ", \"weakest_direction_translation\": " + vec(cal.weakest.tail<3>(), "%.3f") +
         ", \"weakest_sigma\": " + num(cal.weakest_sigma) + "}";
    o += ", \"sigma_formal\": {\"rotation_deg\": " + vec(formal_rot_deg, "%.3g") + ", \"translation_mm\": " +
         vec(formal_trans_mm, "%.3g") + "}";
    o += ", \"axis_translation_held\": " + std::string(cal.axis_translation_held ? "true" : "false");
    if (cal.axis_sigma_free_m > 0) o += ", \"axis_translation_sigma_free_mm\": " + num(cal.axis_sigma_free_m * kMToMm);
    o += ", \"start\": {\"translation_m\": " + vec(data.start.t_m, "%.9f") + ", \"rotation_q\": " + quat(data.start.q) + "}";
    o += ", \"change_from_start\": " + error_json(moved);
    o += ", \"residual_before\": " + residuals_json(cal.before) + ", \"residual_after\": " + residuals_json(cal.after);
    if (data.truth) {
      const calibrate::Mount biased = calibrate::absorb_encoder_bias(*data.truth, data.encoder_counts_per_rev);
      o += ", \"truth\": {\"translation_m\": " + vec(data.truth->t_m, "%.9f") + ", \"rotation_q\": " +
           quat(data.truth->q) + "}";
      o += ", \"error\": " + error_json(calibrate::mount_error(est, *data.truth));
      o += ", \"start_error\": " + error_json(calibrate::mount_error(data.start, *data.truth));
      o += ", \"error_vs_encoder_bias_absorbed\": " + error_json(calibrate::mount_error(est, biased));
    }
    o += ", \"config\": " + json_string(snippet);
    o += ", \"outer_iterations\": " + std::to_string(cal.outer_iterations);
    o += ", \"load_s\": " + num(load_s, "%.2f") + ", \"runtime_s\": " + num(total_s, "%.2f") + "}\n";
    std::fputs(o.c_str(), stdout);
    return kExitOk;
  }

  std::printf("stretch:    %.1f s from %.1f s, %zu scans, %zu returns, poses from %s\n", data.duration_s, data.start_s,
              data.scans, data.samples.size(), data.pose_topic.c_str());
  std::printf("start:      t_m %s m  q %s (hand-measured)\n", vec(data.start.t_m).c_str(), quat(data.start.q).c_str());
  std::printf("estimate:   t_m %s m  q (w,x,y,z) %s\n", vec(est.t_m).c_str(), quat(est.q).c_str());
  std::printf("            roll/pitch/yaw %s deg; moved %.4f deg, %.2f mm from the start\n", vec(rpy, "%.4f").c_str(),
              moved.rotation_deg, moved.translation_mm);
  std::printf("1-sigma:    rotation about base x/y/z %s deg, translation %s mm (block jackknife)\n",
              vec(sigma_rot_deg, "%.4f").c_str(), vec(sigma_trans_mm, "%.3f").c_str());
  std::printf("            formal (residuals as independent): %s deg, %s mm\n", vec(formal_rot_deg, "%.4f").c_str(),
              vec(formal_trans_mm, "%.3f").c_str());
  std::printf("            weakest direction (deg; mm) %s; %s: sigma %.3g\n",
              vec(cal.weakest.head<3>(), "%.2f").c_str(), vec(cal.weakest.tail<3>(), "%.2f").c_str(), cal.weakest_sigma);
  if (cal.axis_translation_held) {
    std::printf("            translation along the sweep axis (base x) held at the hand-measured value%s\n",
                cal.axis_sigma_free_m > 0 ? (": not observable in this stretch (formal sigma " +
                                             num(cal.axis_sigma_free_m * kMToMm, "%.2f") + " mm when free)")
                                                .c_str()
                                          : "");
  }
  std::printf("residual:   point-to-plane rms %.2f -> %.2f mm, median |r| %.2f -> %.2f mm (%zu planes, %d rounds)\n",
              cal.before.rms_m * kMToMm, cal.after.rms_m * kMToMm, cal.before.median_abs_m * kMToMm,
              cal.after.median_abs_m * kMToMm, cal.after.count, cal.outer_iterations);
  if (data.truth) {
    const calibrate::MountError e = calibrate::mount_error(est, *data.truth);
    const calibrate::MountError e0 = calibrate::mount_error(data.start, *data.truth);
    const calibrate::Mount biased = calibrate::absorb_encoder_bias(*data.truth, data.encoder_counts_per_rev);
    const calibrate::MountError eb = calibrate::mount_error(est, biased);
    std::printf("truth:      t_m %s m  q %s (rt/gt/laser_mount)\n", vec(data.truth->t_m).c_str(),
                quat(data.truth->q).c_str());
    std::printf("error:      %.4f deg, %.2f mm (along the sweep axis %.2f, across %.2f) (start: %.4f deg, %.2f mm)\n",
                e.rotation_deg, e.translation_mm, e.axis_mm, e.perpendicular_mm, e0.rotation_deg, e0.translation_mm);
    std::printf("            vs the truth with the encoder's half-count floor bias absorbed about base x: %.4f deg, %.2f mm\n",
                eb.rotation_deg, eb.translation_mm);
  }
  std::printf("time:       %.1f s (reading %.1f s)\n", total_s, load_s);
  std::printf("config:\n%s", snippet.c_str());
  return kExitOk;
}

}  // namespace rivermap::cli
