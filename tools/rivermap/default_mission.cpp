// The bundled default mission of `rivermap run`: the simulator's `smoke`
// mission with a fixed seed, generated on first use and cached.
#include <sys/stat.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <string>

#include "tools/rivermap/cli.hpp"
#include "tools/sim/sim.hpp"

namespace rivermap::cli {

namespace {
constexpr std::uint64_t kDefaultSeed = 20121;
// Changes whenever the simulator's output for the same seed does.
constexpr const char* kDefaultMissionVersion = "smoke-v6";
}  // namespace

Result<std::string> default_mission_path(bool show_progress) {
  std::string dir;
  if (const char* env = std::getenv("RIVERMAP_CACHE_DIR"); env != nullptr && *env != '\0') {
    dir = env;
  } else if (const char* xdg = std::getenv("XDG_CACHE_HOME"); xdg != nullptr && *xdg != '\0') {
    dir = std::string(xdg) + "/rivermap";
  } else if (const char* home = std::getenv("HOME"); home != nullptr && *home != '\0') {
    dir = std::string(home) + "/.cache/rivermap";
  } else {
    dir = ".rivermap-cache";
  }
  if (Status st = make_dirs(dir); !st) return st;
  const std::string path = dir + "/default-mission-" + kDefaultMissionVersion + "-seed" + std::to_string(kDefaultSeed) + ".mcap";
  struct stat sb{};
  if (stat(path.c_str(), &sb) == 0) return path;
  if (show_progress) std::fprintf(stderr, "generating the default mission (smoke, seed %llu) into %s\n",
                                  static_cast<unsigned long long>(kDefaultSeed), path.c_str());
  // Written aside and renamed, so that concurrent first runs never see half a file.
  const std::string tmp = path + ".tmp" + std::to_string(::getpid());
  sim::SimReport report;
  Status st = sim::simulate(sim::SimOptions{.mission = sim::Mission::kSmoke, .seed = kDefaultSeed}, tmp, &report);
  if (!st) {
    std::remove(tmp.c_str());
    return st;
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) return Status(ErrorCode::kIo, "cannot move " + tmp + " to " + path);
  return path;
}

}  // namespace rivermap::cli
