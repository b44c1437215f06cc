// rivermap: the command line of the river-mapping perception stack.
#include <pthread.h>

#include <cstddef>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "tools/rivermap/cli.hpp"

namespace {

constexpr const char* kUsage = R"(usage: rivermap <command> [options]

commands:
  run [FILE.mcap] [--out DIR] [--config FILE] [--realtime [--timing OUT.json]] [--speed N] [--no-dds] [--no-products]
        replay a recording (default: the bundled mission) through the module graph
  info FILE.mcap
        topics, types, message counts, rates and time span of a recording
  record --topic T [--topic T ...] --out FILE.mcap [--duration S] [--config FILE]
        record live DDS topics
  sim --mission {smoke|river2km} [--seed N] [--duration S] --out FILE.mcap
        generate a river mission with ground truth
  safe-velocity [--lengths L] [--ranges R] [--confidence P] ... [--csv] [--png FILE]
        the laser detection model's maximum safe velocities (paper Fig. 8)
  eval RUN_DIR [--json] [--input FILE.mcap]
        grade a run's outputs against the ground truth of its recording
  import euroc DIR --out FILE.mcap
        convert a EuRoC ASL folder (stereo, IMU, ground truth) into a recording
  calibrate-laser FILE.mcap [--pose-topic T] [--start S] [--duration S] [--json]
        estimate the laser mount T_m from the crispness of the registered cloud
  probe URI [--count N] [--timeout S] [--out FILE.mcap] [--json]
        open one device (scip+serial, scip+tcp, aravis, v4l2, gpiod) and print what arrives
  fly --config FILE [--duration S] [--out DIR]
        drivers -> modules -> DDS at real time, devices from the config
  posegraph IN.g2o [--out OUT.g2o] [--json]
        optimize an SE3 pose graph with the estimator's LM / CHOLMOD core
  segment IMAGES_DIR --out DIR (--attitude FILE | --horizon ROW) [--gt MASKS_DIR]
        the river segmenter on a folder of images: masks, overlays, error table
  products RUN_DIR [--input FILE.mcap] [--no-cloud] [--no-octree]
        (re)write a run's mission products into RUN_DIR/products
  report RUN_DIR --out DIR
        the mission report: DIR/report.html with its figures

`rivermap <command> --help` describes each command.
exit codes: 0 ok, 1 job failed, 2 usage, 3 bad input file, 4 bad config, 5 device unavailable
)";

// Threads that do not choose a stack size (Fast DDS's, the replay feed's, the
// recorder's) get this one instead of RLIMIT_STACK's 8 MiB. Under the flight
// runtime's mlockall every byte of every stack is resident: 20 such threads
// held 160 MiB of a realtime replay's RSS. The module threads size their own
// stacks (platform/flight/thread_table.hpp).
constexpr std::size_t kDefaultThreadStackBytes = std::size_t{2} << 20;

// Before anything starts a thread: `run` and `fly`, the commands that can lock memory.
void set_default_thread_stack() {
  pthread_attr_t attr;
  if (pthread_attr_init(&attr) != 0) return;
  const int rc = pthread_attr_setstacksize(&attr, kDefaultThreadStackBytes) == 0 ? pthread_setattr_default_np(&attr) : -1;
  if (rc != 0) std::fprintf(stderr, "rivermap: could not set the default thread stack size; threads keep the system's\n");
  (void)pthread_attr_destroy(&attr);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2 || std::strcmp(argv[1], "--help") == 0 || std::strcmp(argv[1], "-h") == 0 ||
      std::strcmp(argv[1], "help") == 0) {
    std::fputs(kUsage, argc < 2 ? stderr : stdout);
    return argc < 2 ? rivermap::cli::kExitUsage : rivermap::cli::kExitOk;
  }
  const std::string command = argv[1];
  const std::vector<std::string> args(argv + 2, argv + argc);
  if (command == "run" || command == "fly") set_default_thread_stack();
  if (command == "run") return rivermap::cli::cmd_run(args);
  if (command == "info") return rivermap::cli::cmd_info(args);
  if (command == "record") return rivermap::cli::cmd_record(args);
  if (command == "sim") return rivermap::cli::cmd_sim(args);
  if (command == "safe-velocity") return rivermap::cli::cmd_safe_velocity(args);
  if (command == "eval") return rivermap::cli::cmd_eval(args);
  if (command == "import") return rivermap::cli::cmd_import(args);
  if (command == "calibrate-laser") return rivermap::cli::cmd_calibrate_laser(args);
  if (command == "probe") return rivermap::cli::cmd_probe(args);
  if (command == "fly") return rivermap::cli::cmd_fly(args);
  if (command == "posegraph") return rivermap::cli::cmd_posegraph(args);
  if (command == "segment") return rivermap::cli::cmd_segment(args);
  if (command == "products") return rivermap::cli::cmd_products(args);
  if (command == "report") return rivermap::cli::cmd_report(args);
  std::fprintf(stderr, "rivermap: unknown command '%s'\n%s", command.c_str(), kUsage);
  return rivermap::cli::kExitUsage;
}
