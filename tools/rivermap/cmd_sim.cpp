// rivermap sim: generate a river mission recording.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "tools/rivermap/cli.hpp"
#include "tools/sim/sim.hpp"

namespace rivermap::cli {

namespace {
constexpr const char* kSimHelp = R"(usage: rivermap sim --mission {smoke|river2km} [--seed N] [--duration S] [--gps-rate HZ]
                    [--camera-rate HZ] [--render-threads N] [--path-obstacles] [--calibration-sway S] --out FILE.mcap

Generates a mission in the procedural river world: every raw sensor topic at
its rate, as the drivers publish it, and the ground truth on rt/gt/*.
  smoke      about 300 m of river, one way (about 100 s)
  river2km   about 2 km: 1 km down the river and back (about 11 min)
options:
  --seed N        world and noise seed (default 1); the same seed, the same file
  --duration S    stop the mission after S seconds
  --gps-rate HZ   GPS fix rate, 0.2 to 4 (default 2)
  --camera-rate HZ  stereo trigger rate, 0.5 to 15 (default 5: the Bumblebee2
                  runs at 15 Hz, but rendering every frame takes about 3x as
                  long and 3x the disk; 15 renders the sensor's full rate)
  --render-threads N  threads that render each view, 1 to 64 (default 2)
  --path-obstacles  add 5-10 cm branches by the flight path, every 80-140 m:
                  across it 1.0-1.6 m above the vehicle, or from the bank to
                  0.9-1.4 m beside it (the world is otherwise the same)
  --calibration-sway S  after the first 2 s of hover, S seconds (10 to 120)
                  of swaying in place (+-20 deg roll, +-16 deg pitch) before
                  the flight: the motion `rivermap calibrate-laser` needs to
                  estimate the mount's offset along the sweep axis
)";

bool parse_number(const std::string& s, double& out) {
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return end != s.c_str() && *end == '\0';
}
}  // namespace

int cmd_sim(const std::vector<std::string>& args) {
  sim::SimOptions opts;
  std::string out;
  bool have_mission = false;
  for (std::size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    const bool has_value = i + 1 < args.size();
    double v = 0.0;
    if (a == "--help" || a == "-h") {
      std::fputs(kSimHelp, stdout);
      return kExitOk;
    } else if (a == "--mission" && has_value) {
      const std::string& m = args[++i];
      if (m == "smoke") {
        opts.mission = sim::Mission::kSmoke;
      } else if (m == "river2km") {
        opts.mission = sim::Mission::kRiver2km;
      } else {
        std::fprintf(stderr, "rivermap sim: unknown mission '%s' (smoke or river2km)\n", m.c_str());
        return kExitUsage;
      }
      have_mission = true;
    } else if (a == "--seed" && has_value && parse_number(args[i + 1], v) && v >= 0 && v == static_cast<double>(static_cast<std::uint64_t>(v))) {
      opts.seed = static_cast<std::uint64_t>(v);
      ++i;
    } else if (a == "--duration" && has_value && parse_number(args[i + 1], v) && v > 0) {
      opts.duration_limit_s = v;
      ++i;
    } else if (a == "--gps-rate" && has_value && parse_number(args[i + 1], v) && v >= 0.2 && v <= 4.0) {
      opts.gps_rate_hz = v;
      ++i;
    } else if (a == "--camera-rate" && has_value && parse_number(args[i + 1], v) && v >= 0.5 &&
               v <= sim::kCameraMaxRate_hz) {
      opts.camera_rate_hz = v;
      ++i;
    } else if (a == "--render-threads" && has_value && parse_number(args[i + 1], v) && v >= 1 && v <= 64 &&
               v == static_cast<double>(static_cast<int>(v))) {
      opts.render_threads = static_cast<int>(v);
      ++i;
    } else if (a == "--path-obstacles") {
      opts.path_obstacles = true;
    } else if (a == "--calibration-sway" && has_value && parse_number(args[i + 1], v) && v >= sim::kMinSway_s &&
               v <= sim::kMaxSway_s) {
      opts.calibration_sway_s = v;
      ++i;
    } else if (a == "--out" && has_value) {
      out = args[++i];
    } else {
      std::fprintf(stderr, "rivermap sim: bad or incomplete option '%s'\n%s", a.c_str(), kSimHelp);
      return kExitUsage;
    }
  }
  if (!have_mission || out.empty()) {
    std::fprintf(stderr, "rivermap sim: needs --mission and --out\n%s", kSimHelp);
    return kExitUsage;
  }
  if (const std::size_t slash = out.rfind('/'); slash != std::string::npos && slash > 0) {
    if (Status st = make_dirs(out.substr(0, slash)); !st) return fail("sim", st);
  }
  const auto t0 = std::chrono::steady_clock::now();
  sim::SimReport rep;
  if (Status st = sim::simulate(opts, out, &rep); !st) return fail("sim", Status(st.code(), out + ": " + st.message()));
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("mission:   %.1f s, %.1f m of river path\n", rep.mission_s, rep.path_length_m);
  std::printf("laser:     %llu scans, %llu returns, %llu without return\n", static_cast<unsigned long long>(rep.laser_scans),
              static_cast<unsigned long long>(rep.laser_returns), static_cast<unsigned long long>(rep.laser_no_returns));
  std::printf("imu:       %llu   encoder: %llu   altimeter: %llu   sync: %llu   gt pose: %llu\n",
              static_cast<unsigned long long>(rep.imu), static_cast<unsigned long long>(rep.encoder),
              static_cast<unsigned long long>(rep.altimeter), static_cast<unsigned long long>(rep.sync),
              static_cast<unsigned long long>(rep.gt_pose));
  std::printf("camera:    %llu stereo pairs at %.2f Hz (the sensor's full rate is %.0f Hz), with river masks\n",
              static_cast<unsigned long long>(rep.camera_frames), rep.camera_rate_hz, sim::kCameraMaxRate_hz);
  if (opts.path_obstacles) std::printf("path:      branches by the flight path: %d\n", rep.path_obstacles);
  std::printf("gps:       %llu fixes, %llu without a fix (canopy, bridge)\n", static_cast<unsigned long long>(rep.gps),
              static_cast<unsigned long long>(rep.gps_denied));
  std::printf("generated: %s in %.1f s (%.2f x real time)\n", out.c_str(), wall, rep.mission_s / wall);
  auto rate = [&](const char* name, double secs, std::uint64_t n) {
    std::printf("  %-10s %8.2f s  %10.1f messages/s  %6.2f x real time\n", name, secs, secs > 0 ? n / secs : 0.0,
                secs > 0 ? rep.mission_s / secs : 0.0);
  };
  rate("laser", rep.laser_s, rep.laser_scans);
  rate("camera", rep.camera_s, rep.camera_frames);
  std::printf("  (the camera renders on its own thread, beside the rest; the loop waited %.2f s for it)\n",
              rep.camera_wait_s);
  rate("imu", rep.imu_s, rep.imu);
  rate("gps", rep.gps_s, rep.gps);
  rate("altimeter", rep.altimeter_s, rep.altimeter);
  rate("sync", rep.sync_s, rep.sync);
  rate("gt pose", rep.gt_s, rep.gt_pose);
  return kExitOk;
}

}  // namespace rivermap::cli
