// Shared by the CLI tests: a per-process temp dir and running a command (the
// rivermap binary) with its output captured.
#pragma once

#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

namespace rivermap::test {

struct CliRun {
  int code;         // exit status; -1 when the command did not exit normally
  std::string out;  // stdout, and stderr when merged
};

// Runs `command` through the shell; stderr joins stdout when merge_stderr,
// else it is dropped (so that --json output parses cleanly).
inline CliRun run_command(const std::string& command, bool merge_stderr = true) {
  const std::string cmd = command + (merge_stderr ? " 2>&1" : " 2>/dev/null");
  FILE* p = popen(cmd.c_str(), "r");
  EXPECT_NE(p, nullptr) << cmd;
  std::string out;
  std::array<char, 4096> buf{};
  while (p != nullptr && std::fgets(buf.data(), buf.size(), p) != nullptr) out += buf.data();
  const int status = p != nullptr ? pclose(p) : -1;
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
}

// $TMPDIR (or /tmp)/rivermap_<tag>_<pid>, created on first use.
inline std::string temp_dir(const std::string& tag) {
  const char* base = std::getenv("TMPDIR");
  const std::string d = std::string(base != nullptr ? base : "/tmp") + "/rivermap_" + tag + "_" + std::to_string(::getpid());
  EXPECT_EQ(std::system(("mkdir -p '" + d + "'").c_str()), 0) << d;
  return d;
}

// A whole file as bytes ("" when it cannot be read).
inline std::string slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::ostringstream s;
  s << f.rdbuf();
  return s.str();
}

inline void write_file(const std::string& path, const std::string& content) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f << content;
  EXPECT_TRUE(f.good()) << path;
}

// The integer after the first `key` in a summary.json text; -1 when absent.
inline long json_number(const std::string& json, const std::string& key) {
  const std::size_t at = json.find(key);
  if (at == std::string::npos) return -1;
  return std::stol(json.substr(at + key.size()));
}

// A module's entry of summary.json ("" when it is not there).
inline std::string module_entry(const std::string& json, const std::string& name) {
  const std::size_t at = json.find("{\"name\": \"" + name + "\"");
  if (at == std::string::npos) return "";
  return json.substr(at, json.find('}', at) - at);
}

// "mtime:size" of a file, "none" when absent.
inline std::string file_stamp(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) return "none";
  return std::to_string(st.st_mtim.tv_sec) + "." + std::to_string(st.st_mtim.tv_nsec) + ":" + std::to_string(st.st_size);
}

// The run directory of `CLI run MISSION --no-dds` (products included), made
// once under a lock in base_dir and reused by every test process while the
// binary and the mission are unchanged; "" (with a failure recorded) when the
// run failed. Each ctest test is its own process: without it every test
// would replay the mission again.
inline std::string shared_mission_run(const std::string& base_dir, const std::string& cli, const std::string& mission) {
  EXPECT_EQ(std::system(("mkdir -p '" + base_dir + "'").c_str()), 0);
  const int lock = ::open((base_dir + "/.lock").c_str(), O_CREAT | O_RDWR | O_CLOEXEC, 0644);
  EXPECT_GE(lock, 0);
  if (lock >= 0) {
    EXPECT_EQ(::flock(lock, LOCK_EX), 0);
  }
  const std::string run = base_dir + "/run";
  const std::string stamp = file_stamp(cli) + " " + file_stamp(mission);
  std::ifstream old(base_dir + "/stamp");
  std::stringstream have;
  have << old.rdbuf();
  struct stat st {};
  std::string result = run;
  if (have.str() != stamp || ::stat((run + "/summary.json").c_str(), &st) != 0) {
    static_cast<void>(std::system(("rm -rf '" + run + "' '" + base_dir + "/stamp'").c_str()));
    const CliRun r = run_command("'" + cli + "' run '" + mission + "' --out '" + run + "' --no-dds");
    EXPECT_EQ(r.code, 0) << r.out;
    if (r.code == 0) {
      std::ofstream(base_dir + "/stamp", std::ios::trunc) << stamp;
    } else {
      result.clear();
    }
  }
  if (lock >= 0) static_cast<void>(::close(lock));  // releases the lock
  return result;
}

}  // namespace rivermap::test
