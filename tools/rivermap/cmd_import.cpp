// rivermap import: convert a public dataset folder into a rivermap recording.
#include <cstdio>
#include <string>
#include <vector>

#include "tools/import/euroc.hpp"
#include "tools/rivermap/cli.hpp"

namespace rivermap::cli {

namespace {
constexpr const char* kImportHelp = R"(usage: rivermap import euroc DIR --out FILE.mcap [--left-cam-quat {cw|wc}]

Converts a EuRoC ASL folder (DIR/mav0 or DIR = mav0: cam0, cam1, imu0, their
sensor.yaml, ground truth when present) into rivermap topics:
  rt/sensors/stereo/{left,right}/camera_info  raw K, D (radtan); R, P from
                                     cv::stereoRectify (zero disparity, alpha 0)
  rt/sensors/stereo/image   raw MONO8 pairs (cam0 left, cam1 right), paired by
                            equal stamps; unpaired frames are reported, skipped
  rt/sensors/imu            imu0 as given, within the frames' time span
  rt/gt/pose                the body (= EuRoC IMU frame) in the world, from
                            state_groundtruth_estimate0, else from
                            groundtruth_left_cam.csv and cam0's extrinsics
Mission clock: EuRoC ns - first pair's stamp + 1 s.
options:
  --left-cam-quat cw|wc   how groundtruth_left_cam.csv's quaternions read:
                          camera-from-world (cw, default: what V1_01's file
                          holds) or world-from-camera (wc)
)";
}  // namespace

int cmd_import(const std::vector<std::string>& args) {
  std::string format, dir, out;
  import::EurocOptions opts;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has_value = i + 1 < args.size();
    if (a == "--help" || a == "-h") {
      std::fputs(kImportHelp, stdout);
      return kExitOk;
    } else if (a == "--out" && has_value) {
      out = args[++i];
    } else if (a == "--left-cam-quat" && has_value && (args[i + 1] == "cw" || args[i + 1] == "wc")) {
      opts.left_cam_quat = args[++i] == "cw" ? import::LeftCamQuat::kCameraFromWorld
                                             : import::LeftCamQuat::kWorldFromCamera;
    } else if (!a.empty() && a[0] != '-' && format.empty()) {
      format = a;
    } else if (!a.empty() && a[0] != '-' && dir.empty()) {
      dir = a;
    } else {
      std::fprintf(stderr, "rivermap import: bad or incomplete option '%s'\n%s", a.c_str(), kImportHelp);
      return kExitUsage;
    }
  }
  if (format != "euroc") {
    std::fprintf(stderr, "rivermap import: %s\n%s",
                 format.empty() ? "needs a format" : ("unknown format '" + format + "' (euroc)").c_str(),
                 kImportHelp);
    return kExitUsage;
  }
  if (dir.empty() || out.empty()) {
    std::fprintf(stderr, "rivermap import: needs DIR and --out\n%s", kImportHelp);
    return kExitUsage;
  }
  if (const std::size_t slash = out.rfind('/'); slash != std::string::npos && slash > 0) {
    if (Status st = make_dirs(out.substr(0, slash)); !st) return fail("import", st);
  }
  import::ImportReport rep;
  if (Status st = import::import_euroc(dir, out, opts, &rep); !st) return fail("import", st);
  const import::GravityCheck& g = rep.gravity;
  std::printf("dataset:   %s (EuRoC), mission clock = EuRoC ns - %llu + 1 s\n", rep.dataset.c_str(),
              static_cast<unsigned long long>(rep.t_first_euroc_ns));
  std::printf("stereo:    %zu pairs, baseline %.4f m", rep.stereo_pairs, rep.baseline_m);
  if (rep.unpaired_cam0 + rep.unpaired_cam1 > 0) {
    std::printf("; skipped unpaired frames: %zu cam0, %zu cam1", rep.unpaired_cam0, rep.unpaired_cam1);
  }
  std::printf("\nimu:       %zu samples at %.2f Hz (%zu outside the frames' span dropped)\n", rep.imu_samples,
              rep.imu_rate_hz, rep.imu_dropped);
  std::printf("gt pose:   %zu from %s", rep.gt_samples, import::gt_source_name(rep.gt_source));
  if (rep.gt_samples > 0) {
    std::printf("; moves %.2f mm at most (path %.2f mm), turns %.3f deg", 1e3 * rep.gt_max_displacement_m,
                1e3 * rep.gt_path_length_m, rep.gt_rotation_deg);
  }
  std::printf("\n");
  if (g.valid) {
    std::printf("gravity:   mean accelerometer vs ground-truth up: %.3f deg (|a| = %.4f m/s^2)\n", g.angle_deg,
                g.mean_accel_norm_m_s2);
  }
  if (g.left_cam_tested) {
    std::printf("left-cam quaternion: gravity off by %.2f deg read as R_CW, %.2f deg as R_WC; image down vs world "
                "down %.1f / %.1f deg\n",
                g.angle_if_r_cw_deg, g.angle_if_r_wc_deg, g.image_down_to_world_down_if_r_cw_deg,
                g.image_down_to_world_down_if_r_wc_deg);
  }
  std::printf("written:   %s\n", out.c_str());
  return kExitOk;
}

}  // namespace rivermap::cli
