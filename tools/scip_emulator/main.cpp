// scip_emulator: a UTM-30LX on a pty and/or 127.0.0.1 TCP (see scip_emulator.hpp).
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <string_view>
#include <thread>

#include "tools/scip_emulator/scip_emulator.hpp"

namespace {
volatile std::sig_atomic_t g_stop = 0;
void on_signal(int) { g_stop = 1; }

void usage() {
  std::fprintf(stderr,
               "usage: scip_emulator [--no-pty] [--tcp-port N (0 = ephemeral)] [--start-ms N] [--timestamp-wrap]\n"
               "                     [--bad-checksum-every N] [--truncate-every N] [--stall-after N --stall-ms T]\n"
               "                     [--disconnect-after N] [--recording FILE.mcap [--max-scans N]]\n");
}
}  // namespace

int main(int argc, char** argv) {
  using namespace rivermap::tools::scip_emulator;
  EmulatorConfig cfg;
  std::string recording;
  std::uint32_t max_scans = 40 * 600;  // 10 min of scans
  for (int i = 1; i < argc; ++i) {
    const std::string_view a = argv[i];
    auto num = [&](std::uint32_t& out) {
      if (i + 1 >= argc) return false;
      char* end = nullptr;
      const unsigned long v = std::strtoul(argv[++i], &end, 10);
      if (*end != '\0' || v > 0xFFFFFFFFul) return false;
      out = static_cast<std::uint32_t>(v);
      return true;
    };
    std::uint32_t port = 0;
    bool ok = true;
    if (a == "--recording" && i + 1 < argc) {
      recording = argv[++i];
      continue;
    }
    if (a == "--max-scans") {
      ok = num(max_scans) && max_scans > 0;
      if (!ok) { usage(); return 2; }
      continue;
    }
    if (a == "--no-pty") cfg.pty = false;
    else if (a == "--tcp-port") { ok = num(port) && port <= 65535; cfg.tcp = true; cfg.tcp_port = static_cast<std::uint16_t>(port); }
    else if (a == "--start-ms") ok = num(cfg.start_time_ms);
    else if (a == "--timestamp-wrap") cfg.faults.timestamp_wrap = true;
    else if (a == "--bad-checksum-every") ok = num(cfg.faults.bad_checksum_every_n_lines);
    else if (a == "--truncate-every") ok = num(cfg.faults.truncate_every_n_scans);
    else if (a == "--stall-after") ok = num(cfg.faults.stall_after_scans);
    else if (a == "--stall-ms") ok = num(cfg.faults.stall_ms);
    else if (a == "--disconnect-after") ok = num(cfg.faults.disconnect_after_scans);
    else if (a == "--help" || a == "-h") { usage(); return 0; }
    else ok = false;
    if (!ok) { usage(); return 2; }
  }
  if (!recording.empty()) {
    auto rec = load_recorded_scans(recording, max_scans);
    if (!rec) {
      std::fprintf(stderr, "scip_emulator: %s\n", rec.status().to_string().c_str());
      return 3;
    }
    cfg.recording = *rec;
    std::printf("recording: %zu scans from %s\n", (*rec)->ranges_mm.size(), recording.c_str());
  }
  auto emu = Emulator::start(cfg);
  if (!emu) {
    std::fprintf(stderr, "scip_emulator: %s\n", emu.status().to_string().c_str());
    return 1;
  }
  if (cfg.pty) std::printf("pty: %s\n", (*emu)->pty_path().c_str());
  if (cfg.tcp) std::printf("tcp: 127.0.0.1:%u\n", static_cast<unsigned>((*emu)->tcp_port()));
  std::fflush(stdout);
  std::signal(SIGINT, on_signal);
  std::signal(SIGTERM, on_signal);
  while (!g_stop) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  (*emu)->stop();
  std::printf("scans sent: %llu\n", static_cast<unsigned long long>((*emu)->scans_sent()));
  return 0;
}
