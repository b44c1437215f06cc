// Shared by the CLI tests: a per-process temp dir and running a command (the
// rivermap binary) with its output captured.
#pragma once

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <cstdlib>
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

}  // namespace rivermap::test
