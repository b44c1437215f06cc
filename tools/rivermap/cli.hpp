// Shared pieces of the rivermap command line: exit codes, argument parsing.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "platform/core/status.hpp"

namespace rivermap::cli {

// Exit codes, stable for scripts.
enum ExitCode : int {
  kExitOk = 0,
  kExitFailure = 1,     // the job ran and failed (module fault, write error)
  kExitUsage = 2,       // bad command line: unknown option, unknown topic
  kExitInput = 3,       // input file missing, unreadable, truncated beyond use or corrupt
  kExitConfig = 4,      // config rejected
  kExitDevice = 5,      // a device is absent, refused access, or is not the device its URI names
};

int exit_code_for(const Status& st);
// Prints "rivermap <cmd>: <message>" to stderr and returns the exit code.
int fail(std::string_view command, const Status& st);

int cmd_run(const std::vector<std::string>& args);
int cmd_info(const std::vector<std::string>& args);
int cmd_record(const std::vector<std::string>& args);
int cmd_sim(const std::vector<std::string>& args);
int cmd_safe_velocity(const std::vector<std::string>& args);
int cmd_eval(const std::vector<std::string>& args);
int cmd_import(const std::vector<std::string>& args);
int cmd_calibrate_laser(const std::vector<std::string>& args);
int cmd_probe(const std::vector<std::string>& args);
int cmd_fly(const std::vector<std::string>& args);
int cmd_posegraph(const std::vector<std::string>& args);
int cmd_segment(const std::vector<std::string>& args);
int cmd_products(const std::vector<std::string>& args);
int cmd_report(const std::vector<std::string>& args);

// The bundled default mission (the simulator's smoke mission, fixed seed):
// generated on first use and cached (RIVERMAP_CACHE_DIR, else
// $XDG_CACHE_HOME/rivermap, else ~/.cache/rivermap).
Result<std::string> default_mission_path(bool show_progress);

bool stderr_is_terminal();
// s as the inside of a JSON string: quotes, backslashes and control characters escaped.
std::string json_escape(std::string_view s);
// mkdir -p.
Status make_dirs(const std::string& dir);

// Writes RUN_DIR/products (tools/products/products.hpp) and prints what was
// made to stderr; the exit code (kExitFailure on a write error, kExitInput on
// a missing or corrupt outputs.mcap).
int write_products_step(const char* command, const std::string& run_dir, const std::string& input_mcap,
                        bool write_cloud, bool write_octree);

}  // namespace rivermap::cli
